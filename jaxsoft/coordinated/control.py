"""What each arm runs during a carry: a trajectory controller, chosen by name per arm.

Every controller turns the planned joint path (the feed-forward ``q_ff``, from the joint
planner on the nominal model) and, every control period, the arm's Eq. 5.1 target and
its feedback into joint commands:

- ``joint``: the joint path itself, open loop in task space. Baxter in the thesis (its
  SDK's joint position controller); for a soft arm, the baseline without servoing.
- ``hybrid``: the joint path plus a task-space correction that the hybrid servo
  (Algorithm 3's servo step, :func:`jaxsoft.control.servo.servo_step`, with its law, e.g.
  J^T or DLS) integrates every control period from the tip tracker:
  ``q_cmd = clamp(q_ff(t) + offset)``, ``offset <- servo_step(q_cmd) - q_ff(t)``. On a
  fixed target it is Algorithm 3; along a trajectory the planner carries the motion and
  the servo removes what the model gets wrong (Kaa in the thesis, Sec. 5.3).
- ``servo``: the servo law's command alone, held between control periods (no joint path
  added): for a law that plans the motion itself from the reference ahead (the MPC), to
  which a feed-forward would add the motion twice.

Every update sees the target now and the window of the next ``horizon`` targets (the
law's ``horizon`` gain where it has one; the servo step's ``T_ref``), and the joint path
at this period and at the same next ``horizon`` periods: a predictive law that takes a
joint path (the MPC's ``with_joint_path``) gets it; the others use its first row.

A controller is three pure functions of explicit parameters and state (jit and vmap them):
``init``, ``update`` (each control period: the target and the feedback) and ``command``
(each arm tick: the feed-forward interpolated at the arm's rate). The runner calls them for one
arm over the :class:`~jaxsoft.bridge.arm.Arm` interface; the batched MJX rollout scans
the same functions. New controllers register with :func:`register_controller`.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from jaxsoft.errors import ConfigError
from jaxsoft.kinematics import clamp_to_limits
from jaxsoft.robot.model import Robot


class ArmController(NamedTuple):
    """One arm's trajectory controller: pure functions of explicit ``params`` (a pytree: the
    nominal Robot and, for a servoing controller, its ServoConfig), so one compile serves
    every instance with the same structure.

    init(params, q_ff0 (n,)) -> state;
    update(params, state, T_des (4, 4), T_ref (H, 4, 4), T_meas (4, 4), q_est (n,), q_ff (1 + H, n)) -> state,
        poses in the base frame, T_ref the targets of the next H control periods, q_ff the
        joint path at this period and at those H (:func:`path_window`);
    command(params, state, q_ff (n,)) -> q_cmd (n,).
    name: the registered name; horizon: H (static).
    """

    name: str
    params: Any
    init: Callable
    update: Callable
    command: Callable
    horizon: int = 1

    @property
    def robot(self) -> Robot:
        return self.params[0]

    @property
    def servo(self):
        """The ServoConfig the controller servos with, or None."""
        return self.params[1]


def _joint_init(params, q_ff0):
    return jnp.zeros((), jnp.int32)


def _joint_update(params, state, T_des, T_ref, T_meas, q_est, q_ff):
    return state


def _joint_command(params, state, q_ff):
    return clamp_to_limits(params[0], q_ff)


def joint_controller(robot: Robot, servo=None) -> ArmController:
    """The planned joint path, clamped to the limits; no feedback."""
    return ArmController("joint", (robot, None), _joint_init, _joint_update, _joint_command)


class HybridState(NamedTuple):
    """servo: the servo's state (its q_cmd is the last command it computed); offset: (n,)
    the task-space correction accumulated on top of the planned joint path."""

    servo: Any
    offset: jax.Array


def _hybrid_init(params, q_ff0):
    from jaxsoft.control.servo import SERVO, servo_init

    q = jnp.asarray(q_ff0, jnp.float32)
    s = servo_init(params[1], q)
    return HybridState(s._replace(phase=jnp.asarray(SERVO, jnp.int32)), jnp.zeros_like(q))


def _hybrid_command(params, state, q_ff):
    return clamp_to_limits(params[0], q_ff + state.offset)


def _hybrid_update(params, state, T_des, T_ref, T_meas, q_est, q_ff):
    from jaxsoft.control.servo import servo_step

    robot, config = params
    q_now = q_ff[0]
    s = state.servo._replace(q_cmd=_hybrid_command(params, state, q_now))
    new = servo_step(robot, config, s, T_des, T_meas, q_est, T_ref)
    return HybridState(new, new.q_cmd - q_now)


def _servo_command(params, state, q_ff):
    return state.servo.q_cmd


def _servo_update(params, state, T_des, T_ref, T_meas, q_est, q_ff):
    from jaxsoft.control.servo import servo_step

    robot, config = params
    s = state.servo
    if hasattr(s.law, "path"):  # a law that plans along a joint path (the MPC): its feed-forward
        from jaxsoft.control.mpc import with_joint_path

        s = s._replace(law=with_joint_path(s.law, q_ff))
    return HybridState(servo_step(robot, config, s, T_des, T_meas, q_est, T_ref), state.offset)


def _servoing(robot: Robot, servo, name: str):
    if servo is None:
        raise ConfigError("carry", "controllers", f"the {name} controller of {robot.name} needs servo gains")
    # Servo for the whole carry: never stop as converged or timed out.
    config = servo.replace(settle_samples=2**30, timeout_s=1e9)
    return config, int(getattr(config.gains, "horizon", 1))


def hybrid_controller(robot: Robot, servo) -> ArmController:
    """The joint path plus the hybrid servo's integrated correction (module docstring).

    ``servo`` is the arm's :class:`~jaxsoft.control.servo.ServoConfig`; it servos for the
    whole carry and starts at once: the runner waits for the joints before it starts.
    """
    config, horizon = _servoing(robot, servo, "hybrid")
    return ArmController("hybrid", (robot, config), _hybrid_init, _hybrid_update, _hybrid_command, horizon)


def servo_controller(robot: Robot, servo) -> ArmController:
    """The servo law's own command, no joint path added (module docstring)."""
    config, horizon = _servoing(robot, servo, "servo")
    return ArmController("servo", (robot, config), _hybrid_init, _servo_update, _servo_command, horizon)


_CONTROLLERS: dict[str, Callable] = {"joint": joint_controller, "hybrid": hybrid_controller,
                                     "servo": servo_controller}


def register_controller(name: str, factory: Callable) -> None:
    """Add a controller: ``factory(robot, servo_config) -> ArmController`` (e.g. an MPC);
    its functions should be module-level so that instances share their compiles."""
    if name in _CONTROLLERS and _CONTROLLERS[name] is not factory:
        raise ValueError(f"carry controller {name!r} is already registered")
    _CONTROLLERS[name] = factory


def controller_names() -> tuple:
    return tuple(_CONTROLLERS)


def target_window(K: int, horizon: int):
    """(K, horizon) period indices of each period's window of next targets: k + 1 ... k +
    horizon, held at the last period (the reference ahead of a predictive law)."""
    import numpy as np

    return np.minimum(np.arange(K)[:, None] + 1 + np.arange(horizon)[None], K - 1)


def path_window(K: int, horizon: int):
    """(K, 1 + horizon) period indices of each period's joint-path window: k, then
    :func:`target_window`'s k + 1 ... k + horizon."""
    import numpy as np

    return np.concatenate([np.arange(K)[:, None], target_window(K, horizon)], 1)


def make_controller(name: str, robot: Robot, servo=None, source: str = "carry") -> ArmController:
    """The controller called ``name`` for ``robot``; ConfigError listing the valid names."""
    if name not in _CONTROLLERS:
        raise ConfigError(source, "controllers", f"unknown controller {name!r} for {robot.name}; expected one of "
                          f"{', '.join(_CONTROLLERS)}")
    return _CONTROLLERS[name](robot, servo)


__all__ = ["ArmController", "HybridState", "controller_names", "hybrid_controller", "joint_controller",
           "make_controller", "path_window", "register_controller", "servo_controller", "target_window"]
