"""Hybrid task-space servoing (thesis Sec. 3.2, Algorithm 3, Eqs. 3.12-3.16, Fig. 3.6).

IK on the nominal model gives the first joint command; once the joints are within a
tolerance of it, every servo tick (20 Hz) measures the tip pose and moves the command:

    dx     = x_des - x_act            (position, then the rotation vector of the error)
    dx_dot = (dx[k] - dx[k-1]) / dt
    dq     = K_q J^T (K_p dx + K_d dx_dot)          (Eq. 3.15, J: nominal geometric Jacobian)
    q_cmd  = clamp(q_cmd + dq)                      (Eq. 3.16, clamped to the joint limits)

until the error is within tolerance (Algorithm 3, line 10: the loop runs *while* the error
exceeds it) or the servo times out. Arms with fewer than six joints servo position only
(3x3 gains, the top three rows of J). The line computing ``dq`` is a *servo law*, chosen
by name from :mod:`jaxsoft.control.laws`: ``transpose`` (Eq. 3.15 above, the thesis) or
``dls`` (``J^T`` replaced by the damped least-squares inverse); this module owns the rest
of Algorithm 3 for every law (phases, errors, tolerances, the step limit, joint limits).

The controller knows nothing of the simulator: :func:`servo_step` maps (state, target,
measured tip pose, estimated joints) to a new state holding the joint command. It is pure
and jittable, so the MJX benchmark vmaps it over hundreds of arms, and
:class:`HybridServo` wraps it for one arm (a real one through the hardware bridge): it
runs the IK, checks the feedback and keeps the state.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.compile_cache import cached_jit, device_arrays
from jaxsoft.control.laws import LawInput, gain_specs, get_law
from jaxsoft.control.laws.base import gain_problem, task_weights
from jaxsoft.errors import ConfigError, InputDataError
from jaxsoft.geometry import rotation_error_vector
from jaxsoft.kinematics import clamp_to_limits
from jaxsoft.robot.model import Robot, register_dataclass

# Phases of Algorithm 3, and OUT_OF_REACH: a target the IK could not reach, at whose
# nearest reachable pose the servo has settled (it holds the best command).
JOINT, SERVO, CONVERGED, TIMEOUT, OUT_OF_REACH = 0, 1, 2, 3, 4
PHASE_NAMES = ("joint", "servo", "converged", "timeout", "out of reach")

# The servo's guard on targets out of reach (every law; only where the IK could not
# reach the target, ServoState.reachable False). The error is the IK's, |W dx|
# (jaxsoft.control.laws.base.task_weights), low-passed over ticks (ERROR_FILTER of the new
# measurement each tick) against sensor noise. When it exceeds the first servo tick's
# (the IK start's) by more than REGRESS (relative, and at least 2 tol_pos_m), the command
# returns to the best one so far and the step is halved (down to MIN_STEP_SCALE), so the
# error cannot grow beyond the start's; each tick without a regression restores 10 %.
# Such a target whose error has not improved by IMPROVEMENT (relative, and at least
# tol_pos_m) for STALL_S seconds of servoing is out of reach: the servo holds the best
# command and ends.
ERROR_FILTER = 0.5
REGRESS = 0.05
IMPROVEMENT = 0.01
STALL_S = 2.0
MIN_STEP_SCALE = 1.0 / 64


@dataclass(frozen=True)
class ServoConfig:
    """A servo law, its gains and the settings of Algorithm 3 for one robot (a pytree:
    the law's traced gains are its leaves, everything else is static).

    law: name of a registered servo law (:func:`jaxsoft.control.laws.law_names`);
    gains: that law's gains (its ``gains`` class: K_p, K_d, K_q, ... with m = 6 task
    axes, or 3 when position_only, and n joints).
    Static: position_only, rate_hz (servo ticks per second, 20 in the thesis),
    joint_tol_rad (the joints' error to the command before servoing starts),
    joint_wait_s (servo anyway after this long), tol_pos_m, tol_rot_rad, settle_samples
    (ticks in a row within tolerance that end the servo), timeout_s (of the servo phase),
    dq_max_rad (per tick: a safety limit on the command's step, whatever the law).
    """

    gains: Any
    law: str = field(default="dls", metadata=dict(static=True))
    position_only: bool = field(default=False, metadata=dict(static=True))
    rate_hz: float = field(default=20.0, metadata=dict(static=True))
    joint_tol_rad: float = field(default=float(np.deg2rad(1.5)), metadata=dict(static=True))
    joint_wait_s: float = field(default=5.0, metadata=dict(static=True))
    tol_pos_m: float = field(default=1e-3, metadata=dict(static=True))
    tol_rot_rad: float = field(default=float(np.deg2rad(0.3)), metadata=dict(static=True))
    settle_samples: int = field(default=3, metadata=dict(static=True))
    timeout_s: float = field(default=30.0, metadata=dict(static=True))
    dq_max_rad: float = field(default=float(np.deg2rad(2.0)), metadata=dict(static=True))

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def task_dim(self) -> int:
        return 3 if self.position_only else 6

    def replace(self, **changes) -> "ServoConfig":
        return dataclasses.replace(self, **changes)

    def replace_gains(self, **changes) -> "ServoConfig":
        """A copy with some of the law's gains changed (``config.replace_gains(kp=...)``)."""
        return dataclasses.replace(self, gains=dataclasses.replace(self.gains, **changes))

    def position_only_version(self) -> "ServoConfig":
        """The same servo on position alone: the task-sized gains cut to their position rows."""
        if self.position_only:
            return self
        cut = {k: getattr(self.gains, k)[:3] for k, s in gain_specs(type(self.gains)).items() if s.size == "task"}
        return self.replace(position_only=True).replace_gains(**cut)

    def validate(self, robot: Robot, source: str = "servo config") -> "ServoConfig":
        """Law, gains (shapes against the robot, signs) and settings; returns self. Raises ConfigError."""
        m, n = self.task_dim, robot.n_joints
        law = get_law(self.law, source)
        if not isinstance(self.gains, law.gains):
            raise ConfigError(source, "gains", f"expected {law.gains.__name__} for the {law.name} law, "
                              f"got {type(self.gains).__name__}")
        if not self.position_only and n < 6:
            raise ConfigError(source, "position_only", f"{robot.name} has {n} < 6 joints: it can servo position only")
        for name, spec in gain_specs(law.gains).items():
            problem = gain_problem(spec, getattr(self.gains, name), m, n)
            if problem:
                raise ConfigError(source, name, f"{problem} for {robot.name}")
        for name in ("rate_hz", "joint_tol_rad", "tol_pos_m", "tol_rot_rad", "timeout_s", "dq_max_rad"):
            v = getattr(self, name)
            if not np.isfinite(v) or v <= 0:
                raise ConfigError(source, name, f"expected a positive number, got {v!r}")
        if self.settle_samples < 1:
            raise ConfigError(source, "settle_samples", f"expected an integer >= 1, got {self.settle_samples!r}")
        return self


register_dataclass(ServoConfig)  # its one leaf: the gains


class ServoState(NamedTuple):
    """Everything the servo carries between ticks (one arm; a batch adds leading axes).

    q_cmd: (n,) joint command; dx: (m,) last task-space error; dx_prev_valid: () bool;
    phase: () int32 (JOINT, SERVO, CONVERGED, TIMEOUT); in_tol: () int32 ticks in a row
    within tolerance; t: () time since start [s]; t_servo: () time in the servo phase [s];
    faults: () int32 ticks skipped for non-finite feedback; law: the servo law's own
    state (``()`` for the stateless laws). The guard on targets out of reach (see
    ``REGRESS``): err: () low-passed error |W dx|; err_start: () its value at the first
    servo tick; err_best: () the lowest so far and q_best: (n,) the command then; stall:
    () int32 servo ticks since it last improved; step_scale: () factor on the law's step;
    reachable: () bool, whether the IK reached the target (False: a stall ends the servo
    as OUT_OF_REACH).
    """

    q_cmd: jax.Array
    dx: jax.Array
    dx_prev_valid: jax.Array
    phase: jax.Array
    in_tol: jax.Array
    t: jax.Array
    t_servo: jax.Array
    faults: jax.Array
    law: Any = ()
    err: Any = None
    err_start: Any = None
    err_best: Any = None
    q_best: Any = None
    stall: Any = None
    step_scale: Any = None
    reachable: Any = None


def servo_init(config: ServoConfig, q_cmd, reachable=True) -> ServoState:
    """State at the start of Algorithm 3 with the IK command ``q_cmd`` (n,) (line 3).
    ``reachable``: whether the IK reached the target (False lets the servo end as
    OUT_OF_REACH once it stops improving)."""
    q_cmd = jnp.asarray(q_cmd)
    z = jnp.zeros((), q_cmd.dtype)
    inf = jnp.full((), jnp.inf, q_cmd.dtype)
    return ServoState(q_cmd=q_cmd, dx=jnp.zeros(config.task_dim, q_cmd.dtype), dx_prev_valid=jnp.array(False),
                      phase=jnp.array(JOINT, jnp.int32), in_tol=jnp.array(0, jnp.int32), t=z, t_servo=z,
                      faults=jnp.array(0, jnp.int32), law=get_law(config.law).init(config, q_cmd),
                      err=inf, err_start=inf, err_best=inf, q_best=q_cmd, stall=jnp.array(0, jnp.int32),
                      step_scale=jnp.ones((), q_cmd.dtype), reachable=jnp.asarray(reachable, bool))


def task_error(T_des, T_act, position_only: bool):
    """dx = x_des - x_act: position, then the rotation vector with exp(dx_r) R_act = R_des.

    (4, 4) x2 -> (3,) or (6,), in the base frame (the frame of J's rows).
    """
    dp = T_des[..., :3, 3] - T_act[..., :3, 3]
    if position_only:
        return dp
    return jnp.concatenate([dp, rotation_error_vector(T_des[..., :3, :3], T_act[..., :3, :3])], -1)


def servo_step(robot: Robot, config: ServoConfig, state: ServoState, T_des, T_meas, q_est, T_ref=None) -> ServoState:
    """One servo tick of Algorithm 3 (lines 5-17). Pure; jit and vmap it.

    Args:
        robot: the *nominal* model (its Jacobian and limits are used).
        T_des: (4, 4) target tip pose in the base frame.
        T_meas: (4, 4) measured tip pose (the pose sensor, in the base frame).
        q_est: (n,) estimated joint angles.
        T_ref: (H, 4, 4) the reference at the next H servo ticks, for laws that predict
            (default: the fixed target, ``T_des[None]``).
    Non-finite feedback skips the tick (the command is held) and counts a fault; the
    :class:`HybridServo` wrapper refuses it outright.
    """
    dt = config.dt
    finite = jnp.all(jnp.isfinite(T_meas)) & jnp.all(jnp.isfinite(q_est))
    T_meas = jnp.where(finite, T_meas, T_des)
    q_est = jnp.where(finite, q_est, state.q_cmd)
    t = state.t + dt

    # Line 5: wait for the joints (or give up waiting after joint_wait_s).
    joints_ready = (jnp.max(jnp.abs(q_est - state.q_cmd)) <= config.joint_tol_rad) | (t >= config.joint_wait_s)
    phase = jnp.where((state.phase == JOINT) & joints_ready & finite, SERVO, state.phase)
    servoing = phase == SERVO

    # Lines 6-8 / 15-17: the task-space error and its finite difference.
    dx = task_error(T_des, T_meas, config.position_only)
    dx_dot = jnp.where(state.dx_prev_valid, (dx - state.dx) / dt, 0.0)
    in_tol = jnp.linalg.norm(dx[:3]) <= config.tol_pos_m
    if not config.position_only:
        in_tol &= jnp.linalg.norm(dx[3:]) <= config.tol_rot_rad
    # Lines 10-14: the law's step, limited; move only while the error exceeds the tolerance.
    # (A law that does not hold in tolerance, the MPC, moves every servo tick: see ServoLaw.)
    T_ref = T_des[None] if T_ref is None else T_ref
    law = get_law(config.law)
    dq, law_state = law.step(robot, config, state.law, LawInput(q_est, state.q_cmd, dx, dx_dot, T_des, T_meas, T_ref))
    keep = servoing & finite
    guard = _guard(robot, config, state, dx, keep)
    dq = jnp.clip(dq * guard.step_scale, -config.dq_max_rad, config.dq_max_rad)
    move = keep & ~guard.regress & (~in_tol if law.holds_in_tolerance else True)
    q_from = jnp.where(guard.regress, guard.q_best, state.q_cmd)  # back to the best command
    q_cmd = jnp.where(move, clamp_to_limits(robot, q_from + dq), q_from)

    count = jnp.where(keep, jnp.where(in_tol, state.in_tol + 1, 0), state.in_tol)
    t_servo = jnp.where(servoing, state.t_servo + dt, state.t_servo)
    phase = jnp.where(servoing & (count >= config.settle_samples), CONVERGED, phase)
    out_of_reach = (phase == SERVO) & ~state.reachable & (guard.stall * dt >= STALL_S)
    q_cmd = jnp.where(out_of_reach, guard.q_best, q_cmd)
    phase = jnp.where(out_of_reach, OUT_OF_REACH, phase)
    phase = jnp.where((phase == SERVO) & (t_servo >= config.timeout_s), TIMEOUT, phase)
    return ServoState(
        q_cmd=q_cmd,
        dx=jnp.where(keep, dx, state.dx),
        dx_prev_valid=state.dx_prev_valid | keep,
        phase=phase.astype(jnp.int32),
        in_tol=count.astype(jnp.int32),
        t=t,
        t_servo=t_servo,
        faults=state.faults + (~finite).astype(jnp.int32),
        law=jax.tree_util.tree_map(lambda new, old: jnp.where(keep, new, old), law_state, state.law),
        err=guard.err, err_start=guard.err_start, err_best=guard.err_best, q_best=guard.q_best,
        stall=guard.stall, step_scale=guard.step_scale, reachable=state.reachable,
    )


class _Guard(NamedTuple):
    err: jax.Array
    err_start: jax.Array
    err_best: jax.Array
    q_best: jax.Array
    stall: jax.Array
    step_scale: jax.Array
    regress: jax.Array


def _guard(robot, config, state, dx, keep) -> _Guard:
    """The guard on targets out of reach (see ``REGRESS``) after a measurement ``dx``
    (used when ``keep``: servoing with finite feedback)."""
    e_now = jnp.linalg.norm(task_weights(robot, config).astype(dx.dtype) * dx)
    first = ~jnp.isfinite(state.err)
    err = jnp.where(first, e_now, (1 - ERROR_FILTER) * state.err + ERROR_FILTER * e_now)
    err_start = jnp.where(first, err, state.err_start)
    better = err < state.err_best
    improved = err < state.err_best - jnp.maximum(IMPROVEMENT * state.err_best, config.tol_pos_m)
    # Only for a target the IK could not reach: a reachable one may leave its start error
    # behind for good reasons (a reference that moves, a step the arm has yet to follow).
    regress = ~state.reachable & ~first & (err > err_start + jnp.maximum(REGRESS * err_start, 2 * config.tol_pos_m))
    scale = jnp.where(regress, jnp.maximum(state.step_scale / 2, MIN_STEP_SCALE),
                      jnp.minimum(state.step_scale * 1.1, 1.0))
    pick = lambda new, old: jnp.where(keep, new, old)  # noqa: E731
    return _Guard(err=pick(err, state.err), err_start=pick(err_start, state.err_start),
                  err_best=pick(jnp.minimum(err, state.err_best), state.err_best),
                  q_best=pick(jnp.where(better, state.q_cmd, state.q_best), state.q_best),
                  stall=pick(jnp.where(improved, 0, state.stall + 1), state.stall).astype(jnp.int32),
                  step_scale=pick(scale, state.step_scale), regress=keep & regress)


_servo_step_jit = cached_jit(servo_step)  # traced once per machine (jaxsoft.compile_cache)
_servo_init_jit = cached_jit(servo_init)  # one program, not a dozen eager ops


def target_pose(target) -> np.ndarray:
    """A (4, 4) target from a pose or from ``(x, y, z[, rx, ry, rz])`` (rotation vector, rad)."""
    from jaxsoft.geometry_np import make_transform, so3_exp  # NumPy: eager JAX compiled ~36 ops (~1.8 s)

    a = np.asarray(target, float)
    if a.shape == (4, 4):
        T = a
    elif a.shape in ((3,), (6,)):
        r = a[3:] if a.shape == (6,) else np.zeros(3)
        T = make_transform(so3_exp(r), a[:3])
    else:
        raise InputDataError(f"servo target: expected a (4, 4) pose or 3 or 6 numbers, got shape {a.shape}")
    if not np.all(np.isfinite(T)):
        raise InputDataError(f"servo target: non-finite values in {a.tolist()}")
    return T


class HybridServo:
    """Algorithm 3 for one arm: feedback in, joint command out; no simulator inside.

    >>> servo = HybridServo(nominal_robot, config)
    >>> q_cmd = servo.start(T_des, q_est, key=jax.random.key(0))   # IK on the nominal model
    >>> while not servo.done:                                       # every 1 / config.rate_hz s
    ...     q_cmd = servo.update(T_meas, q_est)                     # send q_cmd to the joints
    """

    def __init__(self, robot: Robot, config: ServoConfig):
        self.robot = robot
        self.config = config.validate(robot)
        self._robot_in, self._config_in = device_arrays((robot, self.config))  # the step's inputs, converted once
        self.state: ServoState | None = None
        self.T_des: np.ndarray | None = None
        self.ik = None
        self._T_des32 = None  # T_des as the step takes it
        self._host = (None, 0, True)  # (state, its phase, its reachable) read back once per state

    def start(self, target, q_est, *, key, q_cmd=None) -> np.ndarray:
        """Lines 1-4: IK for ``target`` on the nominal model (seeded at ``q_est``), or the given
        ``q_cmd``; returns the first joint command."""
        T_des = target_pose(target)
        q_est = self._check_joints(q_est)
        if q_cmd is None:
            from jaxsoft.ik import solve_ik

            self.ik = solve_ik(self.robot, np.asarray(T_des, np.float32), key=key, q_init=q_est,
                               position_only=self.config.position_only)
            q_cmd = np.asarray(self.ik.q)
        self.T_des = T_des
        self._T_des32 = jax.device_put(np.asarray(T_des, np.float32))
        self.state = _servo_init_jit(self._config_in, np.asarray(q_cmd, np.float32),
                                     self.ik is None or bool(self.ik.success))
        return np.asarray(self.state.q_cmd)

    def update(self, T_meas, q_est) -> np.ndarray:
        """One servo tick with the latest tip pose (4, 4) and joint estimates (n,)."""
        if self.state is None:
            raise InputDataError("servo: call start(target, q_est) before update()")
        T_meas = np.asarray(T_meas, float)
        if T_meas.shape != (4, 4) or not np.all(np.isfinite(T_meas)):
            raise InputDataError(f"servo feedback: tip pose must be a finite (4, 4) matrix, got {T_meas.tolist()}")
        q_est = self._check_joints(q_est)
        # NumPy float32 in (the same rounding as an eager convert, without its dispatch)
        self.state = _servo_step_jit(self._robot_in, self._config_in, self.state, self._T_des32,
                                     T_meas.astype(np.float32), q_est.astype(np.float32))
        return np.asarray(self.state.q_cmd)

    def _check_joints(self, q_est) -> np.ndarray:
        q = np.asarray(q_est, float)
        n = self.robot.n_joints
        if q.shape != (n,) or not np.all(np.isfinite(q)):
            raise InputDataError(f"servo feedback: joint estimates must be {n} finite numbers, got {q.tolist()}")
        return q

    def _read_back(self) -> tuple:
        """(phase, reachable) of the current state, read from the device once per state."""
        if self._host[0] is not self.state:
            phase, reachable = jax.device_get((self.state.phase, self.state.reachable))
            self._host = (self.state, int(phase), bool(reachable))
        return self._host[1:]

    @property
    def phase(self) -> str:
        return PHASE_NAMES[self._read_back()[0]] if self.state is not None else "idle"

    @property
    def done(self) -> bool:
        return self.state is not None and self._read_back()[0] in (CONVERGED, TIMEOUT, OUT_OF_REACH)

    @property
    def out_of_reach(self) -> bool:
        """The IK could not reach the target (the servo then settles at the nearest
        reachable pose, ending as OUT_OF_REACH once it stops improving)."""
        return self.state is not None and not self._read_back()[1]
