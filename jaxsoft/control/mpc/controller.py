"""One tick of the task-space MPC: estimate, solve the horizon problem, command.

Every tick (the servo's 20 Hz):
1. Joints: the joint model's prediction from the last tick under the command that was in
   force, corrected by the measured angles with the steady-state Kalman gain (a miss far
   beyond the noise, ``observer_fast_error_deg``, with a faster one); the state
   carries a bias per joint (what gravity holds a joint off its command), held over the
   horizon.
2. Tip offset: the measured tip pose against the nominal model at the estimated angles
   when the tip was measured (``sensor_latency_s`` ago), low-passed (a change beyond the
   noise gate, a chi-square test against the change's spread under the tracker's noise,
   followed at once on the scale of ``offset_fast_error_m``): the hybrid servo's
   correction, as a model term.
3. Integral of the measured tip error (the target now minus the measured pose), while the
   tip is near the reference and moves with it (a steady error, not a step's approach, which would wind
   it up): the reference is shifted by it, so any constant error the
   model leaves (a joint that holds a sag its model expects to vanish, a tip offset that
   lags) is driven to zero (offset-free MPC by integral action; off with
   ``integral_time_constant_s = 0``).
4. Horizon problem over the next N commands: tracking of the (shifted) reference's next N
   poses, approached from the tip's pose now (a large error, a step's, at its own rate:
   ``approach_large_time_constant_s``); smoothness; joint and rate limits. Warm-started
   from the last plan shifted by one tick and solved by a fixed number of Gauss-Newton
   steps (:mod:`~jaxsoft.control.mpc.solver`), so the time per tick is constant.
   With a joint path for the tick (:func:`with_joint_path`: the planner's feed-forward
   along the reference, the one the hybrid servo adds its correction to), the plan's
   smoothness is measured against the path's motion (``path_weight``), so the plan moves
   with the path at no cost and the tip feedback corrects what the nominal path gets
   wrong; the warm start's new last tick continues along the path.
5. The plan's first command is the new command; the rest is the next tick's warm start.
   A joint path is used for the tick it was given for (the state returns with it held).

:func:`mpc_tick` is pure and jittable (vmap it over arms); it knows nothing of the
simulator. The servo law :data:`jaxsoft.control.laws.mpc.MPC` runs it inside the hybrid
servo's step (which limits the step, clamps to the joint limits and handles bad feedback).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxsoft.control.mpc.model import (PredictionModel, approach_weights, observer_gain_for, offset_spread0,
                                      offset_step, prediction_model)
from jaxsoft.control.mpc.prediction import (HorizonProblem, approach_goal, predicted_tip, tip_offset)
from jaxsoft.control.mpc.solver import gauss_newton
from jaxsoft.errors import InputDataError
from jaxsoft.geometry import so3_exp
from jaxsoft.kinematics import jacobian


class MPCState(NamedTuple):
    """What the MPC carries between ticks (one arm; a batch adds leading axes).

    model: the compiled :class:`~jaxsoft.control.mpc.model.PredictionModel` (constant);
    plan: (N, n) the planned commands from the next tick on (the warm start); x: (n, 4)
    the joint state (angle model and bias) at the last tick; offset: (6,) tip offset
    (position [m], rotation vector [rad]); integral: (6,) the integrated tip error that
    shifts the reference (same units); started: () bool, false until the first tick;
    path: (N + 1, n) the joint path [rad] at the command in force and at the plan's N
    ticks, for this tick (:func:`with_joint_path`; held, i.e. constant: no feed-forward);
    spread: () [m^2] the tip offset's noise spread, its fast follower's gate
    (:func:`~.model.offset_step`).
    """

    model: PredictionModel
    plan: jax.Array
    x: jax.Array
    offset: jax.Array
    integral: jax.Array
    started: jax.Array
    path: jax.Array
    spread: jax.Array


def rest_state(q):
    """The joint state at rest on ``q`` (..., n), no bias: (..., n, 4)."""
    q = jnp.asarray(q)
    z = jnp.zeros_like(q)
    return jnp.stack([q, q, z, z], -1)


def mpc_init(config, q_cmd) -> MPCState:
    """State before the first tick, with ``q_cmd`` (n,) about to be sent (e.g. the IK
    command for the target, or the joints' angles); the plan starts as ``q_cmd`` held.
    ``config``: a ServoConfig whose gains are the MPC's."""
    q_cmd = jnp.asarray(q_cmd)
    model = prediction_model(config.gains, config.dt)
    N = config.gains.horizon
    return MPCState(model=model, plan=jnp.broadcast_to(q_cmd, (N,) + q_cmd.shape),
                    x=rest_state(q_cmd), offset=jnp.zeros(6, q_cmd.dtype), integral=jnp.zeros(6, q_cmd.dtype),
                    started=jnp.array(False), path=jnp.broadcast_to(q_cmd, (N + 1,) + q_cmd.shape),
                    spread=offset_spread0(model).astype(q_cmd.dtype))


def with_joint_path(state: MPCState, q_path) -> MPCState:
    """The state with the joint path for the next tick: ``q_path`` (L, n) [rad], the
    feed-forward (the planner's joint path along the reference, on the nominal model) at
    the command in force (row 0) and at each following tick, cut to the horizon's N + 1
    rows or padded with its last. Call it before each tick that has one (the tick uses it
    and returns the state with it held); the hybrid servo's ``q_ff(t)`` at the same ticks."""
    N1, n = state.path.shape
    q_path = jnp.asarray(q_path, state.path.dtype)
    if q_path.ndim != 2 or q_path.shape[0] < 1 or q_path.shape[1] != n:
        raise InputDataError(f"with_joint_path: q_path must have shape (L, {n}) with L >= 1, got {q_path.shape}")
    L = q_path.shape[0]
    if L >= N1:
        q_path = q_path[:N1]
    else:
        q_path = jnp.concatenate([q_path, jnp.broadcast_to(q_path[-1], (N1 - L,) + q_path.shape[1:])])
    return state._replace(path=q_path)


def reference_window(horizon: int, T_ref):
    """The horizon's reference (N, 4, 4) from (H, 4, 4) poses at the next H ticks: cut to
    N, or padded with the last pose (a fixed target is ``T_des[None]``)."""
    H = T_ref.shape[0]
    if H >= horizon:
        return T_ref[:horizon]
    return jnp.concatenate([T_ref, jnp.broadcast_to(T_ref[-1], (horizon - H, 4, 4))])


def _first_state(model: PredictionModel, u, q):
    """The joint state at the first feedback ``q`` (n,), one tick after the command ``u``
    (n,) was sent to joints at rest: at rest one tick ago on ``q0`` with
    ``q = (1 - g) q0 + g u`` (g: the first tick's step response)."""
    g = model.G[:, 0, 0]
    q0 = (q - g * u) / jnp.maximum(1.0 - g, 1e-6)
    return jnp.einsum("jab,jb->ja", model.A, rest_state(q0)) + model.B * u[:, None]


def estimate_joints(model: PredictionModel, x, started, u_prev, q_est):
    """The joint state (n, 4) at this tick: the model's prediction from the last tick's
    ``x`` under the command ``u_prev`` (n,) in force (before the first tick, ``started``
    false: :func:`_first_state`), corrected by the measured angles ``q_est`` (n,) with the
    observer's gain for how far they miss it (:func:`~.model.observer_gain_for`)."""
    x_pred = jnp.where(started, jnp.einsum("jab,jb->ja", model.A, x) + model.B * u_prev[:, None],
                       _first_state(model, u_prev, q_est))
    miss = q_est - x_pred[:, 1]
    return x_pred + observer_gain_for(model, miss) * miss[:, None]


def shift_reference(T_ref, s):
    """The poses (N, 4, 4) moved by ``s`` (6,): positions plus ``s[:3]``, rotations turned by
    ``exp(s[3:])`` (in the base frame, as the tip offset)."""
    R = jnp.einsum("ab,kbc->kac", so3_exp(s[3:]), T_ref[:, :3, :3])
    return T_ref.at[:, :3, :3].set(R).at[:, :3, 3].add(s[:3])


def integrate_error(model: PredictionModel, integral, dx, position_only: bool, steady):
    """The tip-error integral (6,) after one tick with the measured error ``dx`` (3,) or (6,)
    (target minus measurement): ``integral + gain * dx`` when ``steady``, held otherwise."""
    e = dx if not position_only else jnp.concatenate([dx, jnp.zeros(3, dx.dtype)])
    return integral + jnp.where(steady, model.integral_gain * e, 0.0)


def tracks_reference(robot, config, x, T_ref, dx):
    """Whether the tip is near the reference (within ``integral_band_m``) and moves with it
    (its speed off the reference's by less than ``integral_band_m_s``): an error then is a
    steady one (a model error), which the integral should remove; one the tip is still
    closing (a step's approach) is not, and integrating it would wind up. Tip speed: the
    nominal Jacobian times the observer's joint speeds; the reference's: its next two poses."""
    v_tip = jacobian(robot, x[:, 1])[:3] @ x[:, 2]
    v_ref = (T_ref[min(1, T_ref.shape[0] - 1), :3, 3] - T_ref[0, :3, 3]) / config.dt
    g = config.gains
    return (jnp.linalg.norm(dx[:3]) < g.integral_band_m) & (jnp.linalg.norm(v_tip - v_ref) < g.integral_band_m_s)


def mpc_tick(robot, config, state: MPCState, T_ref, T_meas, q_est, u_prev, dx=None):
    """One MPC tick. Pure; jit and vmap it. Returns (new command (n,), new state).

    Args:
        robot: the *nominal* model (kinematics and joint limits).
        config: the ServoConfig (MPC gains; ``dq_max_rad`` is the rate limit).
        T_ref: (H, 4, 4) the reference at the next H ticks.
        T_meas: (4, 4) measured tip pose in the base frame (finite).
        q_est: (n,) measured joint angles (finite).
        u_prev: (n,) the command in force since the last tick.
        dx: (m,) the measured error to the target now (target minus measurement; the
            servo's ``dx``), for the integral; None: no integral this tick.
    """
    g, model = config.gains, state.model
    # 1. Joint state: predict under the command that was in force, correct.
    x = estimate_joints(model, state.x, state.started, u_prev, q_est)
    # 2. Tip offset at the angles when the tip was measured, low-passed.
    d = tip_offset(robot, x[:, 1] - x[:, 2] * g.sensor_latency_s, T_meas, config.position_only)
    offset, spread = offset_step(model, state.offset, d, state.spread)
    offset, spread = jnp.where(state.started, offset, d), jnp.where(state.started, spread, state.spread)
    # 3. The integral of the measured error.
    integral = state.integral if dx is None else integrate_error(
        model, state.integral, dx, config.position_only, tracks_reference(robot, config, x, T_ref, dx))
    # 4. The horizon problem, warm-started.
    q_min, q_max = jnp.asarray(robot.q_min, q_est.dtype), jnp.asarray(robot.q_max, q_est.dtype)
    T_win = shift_reference(reference_window(g.horizon, T_ref), integral)
    T_now = predicted_tip(robot, x[:, 1], offset, config.position_only)
    T_goal = approach_goal(T_win, T_now, approach_weights(model, T_now[:3, 3] - T_win[0, :3, 3]))
    path = state.path
    U = gauss_newton(HorizonProblem(robot, config, model, x, u_prev, offset, T_goal, q_min, q_max, path), state.plan)
    # 5. The first command now, the rest as the next warm start (its new last tick moved
    # on as the path's last tick moves); the path held until the next one is given.
    tail = U[-1] + g.path_weight * (path[-1] - path[-2])
    return U[0], MPCState(model, jnp.concatenate([U[1:], tail[None]]), x, offset, integral, jnp.array(True),
                          jnp.broadcast_to(path[-1], path.shape), spread)
