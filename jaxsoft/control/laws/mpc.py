"""Task-space model predictive control (the thesis's Sec. 6.1 proposal) as a servo law.

Each servo tick it predicts the tip over the next ``horizon`` ticks from the nominal
kinematics, a low-order model of each joint's response to its command (fitted from step
responses or a lab's log: :mod:`jaxsoft.control.response_model`), the measured tip
offset and an integral of the measured tip error (offset-free: a constant model error
leaves no steady error), and plans the commands that track the reference's next poses, smoothly and
inside the joint and rate limits, with a fixed number of Gauss-Newton iterations
(:mod:`jaxsoft.control.mpc`). The step it returns is the plan's first command minus the
command in force. The hybrid servo around it keeps its duties (the safety limit on a
tick's step, which is also the plan's rate limit, joint limits, tolerances, bad
feedback); the robot file's ``[servo.mpc]`` table sets ``joint_wait_s = 0``, since the
MPC models the joints' response instead of waiting for it, and ``settle_samples = 20``
(1 s in tolerance; King Louie 40, which lowered its final step error: its plan drives the
joints past the target while their controller removes the sag, so a few ticks in
tolerance can end it mid-way).

The servo does not hold the MPC's command while the measured error is within tolerance
(``holds_in_tolerance = False``): the J^T and DLS laws' hold keeps their correction while
the feed-forward path moves on, but the MPC's command is absolute, so holding it stopped
the arm on a moving reference whenever the noisy error dipped under ``tol_pos_m`` (King
Louie, 1 mm: a third of the ticks), which was the MPC's start-of-motion error; it filters
the tracker's noise itself. The tolerance still counts the ticks that end a step
(``settle_samples``).

Joint feed-forward: along a planned trajectory the caller may give the law, each tick,
the planner's joint path for the next ticks (the ``q_ff`` the hybrid servo adds its
correction to) with :func:`jaxsoft.control.mpc.with_joint_path` on the law's state
(``servo_state.law``) before the servo step; the plan then follows the path's motion
as its prior (``path_weight``) and the tip feedback corrects the rest. The command stays
the MPC's own (absolute): the caller sends it as is, without adding the path.
"""

from __future__ import annotations

from jaxsoft.control.laws.base import LawInput, ServoLaw, gain, gains_class
from jaxsoft.control.mpc.controller import mpc_init, mpc_tick


@gains_class
class MPCGains:
    """The MPC's joint-response model, horizon and weights (units as in the gains file)."""

    tau_s: object = gain("joints", "s", "joint response: lag of the bladders' pressure", positive=True)
    omega_rad_s: object = gain("joints", "rad/s", "joint response: natural frequency", positive=True)
    zeta: object = gain("joints", "1", "joint response: damping ratio", positive=True)
    horizon: object = gain("scalar", "ticks", "predicted servo ticks", static=True, integer=True, positive=True,
                           default=12)
    iterations: object = gain("scalar", "1", "Gauss-Newton iterations per tick (fixed: constant time)",
                              static=True, integer=True, positive=True, default=3)
    pos_scale_m: object = gain("scalar", "m", "a tip position error of this size costs 1 per tick", positive=True,
                               default=0.001)
    rot_scale_deg: object = gain("scalar", "deg", "a tip rotation error of this size costs 1 per tick",
                                 positive=True, default=0.5)
    robust_scale: object = gain("scalar", "1", "tracking errors beyond this many scales cost linearly (pseudo-Huber)",
                                positive=True, default=10.0)
    terminal_weight: object = gain("scalar", "1", "extra weight of the last predicted tick's tracking", default=4.0)
    first_weight: object = gain("scalar", "1", "tracking weight of the first tick; ramps to 1 at the last",
                                default=0.1)
    du_scale_deg: object = gain("scalar", "deg", "a command change of this size per tick costs 1", positive=True,
                                default=1.5)
    drive_scale_deg: object = gain("scalar", "deg", "a command this far off the plan's last (steady) one costs 1",
                                   positive=True, default=2.0)
    path_weight: object = gain("scalar", "1", "fraction of a given joint path's motion (the feed-forward) the plan "
                               "follows at no cost: the two costs above count against it (0: ignore a path)",
                               default=1.0)
    limit_scale_deg: object = gain("scalar", "deg", "past a joint or rate limit by this much costs 1 (stiff)",
                                   positive=True, default=0.1)
    damping: object = gain("scalar", "1", "Levenberg damping, relative to the Gauss-Newton diagonal", default=1e-3)
    approach_time_constant_s: object = gain("scalar", "s", "the plan closes the tip's error at this rate (0: at once)",
                                            default=0.15)
    approach_large_time_constant_s: object = gain("scalar", "s", "... and an error well beyond approach_error_m (a "
                                                  "step's approach) at this rate (0: at once)", default=0.15)
    approach_error_m: object = gain("scalar", "m", "tip position errors below this are closed at "
                                    "approach_time_constant_s (noise is not chased), beyond it at "
                                    "approach_large_time_constant_s (weight |e|^2 / (|e|^2 + this^2))",
                                    positive=True, default=0.003)
    offset_time_constant_s: object = gain("scalar", "s", "low-pass of the measured tip offset", positive=True,
                                          default=0.3)
    offset_fast_error_m: object = gain("scalar", "m", "a tip offset that jumps by more than this (the model error "
                                       "changing along a step's motion) is followed at once: the low-pass's gain "
                                       "blends to 1 by |d|^2 / (|d|^2 + this^2) of the part of its change d beyond the noise "
                                       "gate (jaxsoft.control.mpc.model.gated_weight; 0: off)", default=0.0)
    sensor_latency_s: object = gain("scalar", "s", "age of the tip measurement against the joint measurement",
                                    default=0.01)
    joint_noise_deg: object = gain("scalar", "deg", "observer: sigma of a joint-angle measurement", positive=True,
                                   default=0.2)
    disturbance_deg: object = gain("scalar", "deg", "observer: sigma of the joint model's error per tick",
                                   positive=True, default=0.05)
    observer_fast_error_deg: object = gain("scalar", "deg", "observer: a joint's measurement this far off its "
                                           "prediction (a swing its model misses: the arm's coupled dynamics in a "
                                           "step) is followed with the gain for a model error of this size per tick, "
                                           "blended by r^2 / (r^2 + this^2) of the part of the miss r beyond the "
                                           "noise gate (jaxsoft.control.mpc.model.gated_weight; 0: off)", default=0.0)
    bias_drift_deg: object = gain("scalar", "deg", "observer: sigma of a joint's bias random walk per tick",
                                  positive=True, default=0.02)
    bias_time_constant_s: object = gain("scalar", "s", "a joint's bias (sag) decays at this rate (the joint "
                                        "controller's integral)", positive=True, default=0.8)
    integral_time_constant_s: object = gain("scalar", "s", "integral of the measured tip error, which shifts the "
                                            "reference: constant errors vanish at this rate (0: off)", default=1.0)
    integral_band_m: object = gain("scalar", "m", "the integral accumulates only while the tip is this close to the "
                                   "reference ...", positive=True, default=0.02)
    integral_band_m_s: object = gain("scalar", "m/s", "... and its speed this close to the reference's "
                                     "(a steady error; no wind-up on a step)", positive=True,
                                     default=0.015)


def _step(robot, config, state, x: LawInput):
    u, state = mpc_tick(robot, config, state, x.T_ref, x.T_meas, x.q, x.q_cmd, x.dx)
    return u - x.q_cmd, state


MPC = ServoLaw(name="mpc", summary="task-space model predictive control (joint-response model, fixed-cost solver)",
               gains=MPCGains, init=mpc_init, step=_step, holds_in_tolerance=False)
