"""The carry's timeline (thesis Sec. 5.3, steps 2-5): every arm's joint path from the
planner, and at each control period the desired object pose, each arm's feed-forward
joint command and its Eq. 5.1 target.

Phases on one clock, in control periods of ``1 / rate_hz``:
``move`` (each arm from where it stands to the path's start, a minimum-jerk joint
motion), ``settle`` (servo at the start), ``attach`` (the board is connected at the first
period of this phase; servo on), ``stream`` (the object moves along its path over
``duration_s`` with the time law), ``hold`` (the end pose). The joint paths are planned
once, along ``plan_poses`` object poses (:func:`jaxsoft.tracking.track_path`, the
placement's own planner, on each arm's nominal model), and sampled at the time law.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from jaxsoft.coordinated.settings import CarrySettings
from jaxsoft.errors import InputDataError
from jaxsoft.geometry_np import so3_exp, so3_log

PHASES = ("move", "settle", "attach", "stream", "hold")


@dataclass(frozen=True)
class PlannedArm:
    """One arm's plan: names, base ``T_w_a`` and grasp ``T_o_e`` (4, 4), the joint path
    ``q_path`` (P, n) at the planned object poses and its check (a
    :class:`~jaxsoft.tracking.PathCheck`: unreached poses, jumps, FK errors)."""

    name: str
    robot: str
    limits: str | None
    T_w_a: np.ndarray
    T_o_e: np.ndarray
    q_path: np.ndarray
    check: object


@dataclass(frozen=True)
class CarryPlan:
    """The whole timeline; K control periods, A arms (in ``arms`` order).

    t: (K,) [s] from the start of the procedure; phase: (K,) int index into PHASES;
    s: (K,) path parameter in [0, 1]; T_w_o: (K, 4, 4) desired object pose; q_ff: tuple of
    (K, n_i) feed-forward joint commands; T_a_e: tuple of (K, 4, 4) Eq. 5.1 targets in each
    arm's base frame; object_path: (P, 4, 4) the poses the planner visited.
    """

    arms: tuple
    settings: CarrySettings
    t: np.ndarray
    phase: np.ndarray
    s: np.ndarray
    T_w_o: np.ndarray
    q_ff: tuple
    T_a_e: tuple
    object_path: np.ndarray
    plan_s: float = 0.0

    @property
    def n_periods(self) -> int:
        return int(self.t.shape[0])

    @property
    def names(self) -> tuple:
        return tuple(a.name for a in self.arms)

    def first(self, phase: str) -> int:
        """Index of the first period of ``phase``."""
        idx = np.nonzero(self.phase == PHASES.index(phase))[0]
        return int(idx[0]) if idx.size else self.n_periods

    @property
    def k_servo(self) -> int:
        """First period in which the servos run (after the move)."""
        return self.first("settle") if self.first("settle") < self.n_periods else self.first("attach")

    @property
    def k_attach(self) -> int:
        return self.first("attach")

    @property
    def k_stream(self) -> int:
        return self.first("stream")

    @property
    def warnings(self) -> tuple:
        out = []
        for a in self.arms:
            c = a.check
            if not c.all_reached:
                out.append(f"arm {a.name!r}: the planner missed poses {list(c.unreached_poses)} of the path on the "
                           f"nominal model (up to {c.max_pos_err_m * 1e3:.1f} mm, {c.max_rot_err_deg:.2f} deg): the "
                           "controllers start from a joint path that is off there")
            if not c.continuous:
                out.append(f"arm {a.name!r}: the joint path jumps at poses {list(c.jumps_at_poses)} "
                           f"(up to {c.max_jump_deg:.1f} deg)")
        return tuple(out)


def time_law(u, law: str):
    """Path parameter s(u) for normalised time u in [0, 1]: linear, or minimum jerk
    (``10 u^3 - 15 u^4 + 6 u^5``: zero velocity and acceleration at both ends)."""
    u = np.clip(np.asarray(u, float), 0.0, 1.0)
    if law == "linear":
        return u
    return u**3 * (10.0 - 15.0 * u + 6.0 * u * u)


def interpolate_poses(T, s) -> np.ndarray:
    """Poses at path parameters ``s`` (M,) in [0, 1] along ``T`` (P, 4, 4) (uniform in the
    pose index): translation linear, rotation geodesic between neighbours. -> (M, 4, 4)."""
    T = np.asarray(T, float)
    P = T.shape[0]
    x = np.clip(np.asarray(s, float), 0.0, 1.0) * (P - 1)
    i = np.minimum(np.floor(x).astype(int), max(P - 2, 0))
    f = x - i
    j = np.minimum(i + 1, P - 1)
    out = np.tile(np.eye(4), (len(x), 1, 1))
    out[:, :3, 3] = (1 - f)[:, None] * T[i, :3, 3] + f[:, None] * T[j, :3, 3]
    R0 = T[i, :3, :3]
    dr = so3_log(np.swapaxes(R0, -1, -2) @ T[j, :3, :3])
    out[:, :3, :3] = R0 @ so3_exp(f[:, None] * dr)
    return out


def interpolate_rows(q, s) -> np.ndarray:
    """Rows of ``q`` (P, n) linearly interpolated at path parameters ``s`` (M,) -> (M, n)."""
    q = np.asarray(q, float)
    x = np.clip(np.asarray(s, float), 0.0, 1.0) * (q.shape[0] - 1)
    grid = np.arange(q.shape[0])
    return np.stack([np.interp(x, grid, q[:, j]) for j in range(q.shape[1])], -1)


def timeline(settings: CarrySettings):
    """(t (K,), phase (K,), s (K,)) of the procedure at the control rate."""
    st = settings
    bounds = np.cumsum([0.0, st.move_s, st.settle_s, st.attached_s, st.duration_s, st.hold_s])
    n = int(round(bounds[-1] * st.rate_hz)) + 1
    t = np.arange(n) / st.rate_hz
    eps = 1e-9
    phase = np.searchsorted(bounds[1:-1], t + eps, side="right")
    # The attach phase always exists (even with attached_s = 0): the board is connected there.
    s = time_law((t - bounds[3]) / st.duration_s, st.time_law)
    return t, phase.astype(np.int32), s


def plan_carry(placement, settings: CarrySettings, q_home: dict, *, robots: dict | None = None,
               dq_max: dict | None = None, key=None, progress=None) -> CarryPlan:
    """Plan the carry of a placement (:class:`jaxsoft.verify.placed.Placement`: ``arms``
    with name, robot, limits, T_w_a, T_o_e and ``load_robot()``, and ``object_poses`` (K, 4, 4)).

    q_home: each arm's joint angles now (name -> (n,)), where its move starts.
    robots: the model each arm is planned on (name -> Robot; default the placement's:
        :func:`jaxsoft.coordinated.api.arm_robots` gives soft arms their limit margin).
    dq_max: each arm's joint velocity limits (name -> (n,) [rad/s], its ``ArmInfo.dq_max``):
        the move to the start is lengthened beyond ``settings.move_s`` where an arm would
        need more than 80 % of them (``plan.settings.move_s`` is what was planned).
    key: the planner's restarts (default from ``settings.seed``). progress: a
    :data:`jaxsoft.progress.ProgressFn` (stage "plan", one step per arm).
    """
    import jax

    from jaxsoft.progress import report
    from jaxsoft.tracking import check_path, tip_targets, track_path

    t0 = time.perf_counter()
    key = jax.random.key(settings.seed) if key is None else key
    s_plan = np.linspace(0.0, 1.0, settings.plan_poses)
    object_path = interpolate_poses(placement.object_poses, s_plan)
    n_arms = len(placement.arms)
    paths = []
    for i, a in enumerate(placement.arms):
        report(progress, "plan", i, n_arms, f"joint path of {a.name} along {settings.plan_poses} object poses")
        robot = robots[a.name] if robots else a.load_robot()
        if a.name not in q_home:
            raise InputDataError(f"plan_carry: no current joint angles for arm {a.name!r}")
        q0 = np.asarray(q_home[a.name], float)
        if q0.shape != (robot.n_joints,) or not np.all(np.isfinite(q0)):
            raise InputDataError(f"plan_carry: arm {a.name!r} ({robot.name}) needs {robot.n_joints} finite joint "
                                 f"angles, got {q0.tolist()}")
        tracking = track_path(robot, a.T_w_a, object_path, a.T_o_e, key=jax.random.fold_in(key, i))
        q_start = np.clip(np.asarray(tracking.q, float)[0], robot.q_min, robot.q_max)
        if dq_max is not None and a.name in dq_max:
            # Minimum jerk peaks at 15/8 of the mean speed: keep it within 80 % of the limit.
            need = 1.875 * np.max(np.abs(q_start - q0) / (0.8 * np.asarray(dq_max[a.name], float)))
            if need > settings.move_s:
                settings = settings.replace(move_s=float(np.ceil(need * settings.rate_hz) / settings.rate_hz))
        paths.append((a, robot, q0, q_start, tracking))
    t, phase, s = timeline(settings)
    T_w_o = interpolate_poses(placement.object_poses, s)
    k_move_end = int(np.searchsorted(t, settings.move_s - 1e-9))
    arms, q_ff, T_a_e = [], [], []
    for a, robot, q0, q_start, tracking in paths:
        q_path = np.asarray(tracking.q, float)
        arms.append(PlannedArm(a.name, a.robot, a.limits, np.asarray(a.T_w_a, float), np.asarray(a.T_o_e, float),
                               q_path, check_path(tracking)))
        q = interpolate_rows(q_path, s)
        # The move: minimum jerk in joint space from where the arm stands to the path's start.
        u = time_law(t[:k_move_end] / max(settings.move_s, 1e-9), "minjerk")
        q[:k_move_end] = q0 + u[:, None] * (q_start - q0)
        q_ff.append(q)
        T_a_e.append(tip_targets(a.T_w_a, T_w_o, a.T_o_e))
    report(progress, "plan", n_arms, n_arms, "joint paths planned")
    return CarryPlan(arms=tuple(arms), settings=settings, t=t, phase=phase, s=s, T_w_o=T_w_o, q_ff=tuple(q_ff),
                     T_a_e=tuple(T_a_e), object_path=object_path, plan_s=time.perf_counter() - t0)


__all__ = ["CarryPlan", "PHASES", "PlannedArm", "interpolate_poses", "interpolate_rows", "plan_carry", "time_law",
           "timeline"]
