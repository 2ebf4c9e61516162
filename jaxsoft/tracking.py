"""Tracking object poses with one arm: its tip targets, the joint configurations from a
base, and how well FK of them meets the poses (thesis Sec. 4.3, Eq. 4.6 / 5.1).

This is what the placement's IK check (``jaxsoft.placement.ik_check``) and ``jaxsoft verify``
share; it sits below both. For an arm with base ``T_w_a`` and grasp ``T_o_e``, the tip must
reach ``T_a_e[k] = inv(T_w_a) T_w_o[k] T_o_e``. The poses are either

- a **path** (:func:`track_path`): ordered, the joint path from
  :func:`jaxsoft.joint_paths.plan_joint_path` (each IK seeded by the previous pose), and a
  joint change above a bound between neighbours is a jump; or
- a **set** (:func:`reach_poses`): a workspace, each pose solved on its own by
  :func:`jaxsoft.ik.solve_ik` (all poses of all bases in as few calls as fit in memory),
  with no continuity between unrelated poses.

Either way the errors are measured independently of the IK, from FK of the configurations
composed with the base in float64: position ``|p_des - p_act|`` and orientation, the angle
of ``R_des^T R_act``; :func:`check_path` condenses one base's tracking into a
:class:`PathCheck`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING

import jax
import numpy as np

from jaxsoft.geometry_np import orientation_error, se3_inverse
from jaxsoft.robot.model import Robot

if TYPE_CHECKING:
    from jaxsoft.joint_paths import JointPath


@dataclass(frozen=True)
class ArmTracking:
    """Tracking of one arm along the path, for bases of batch shape (...).

    robot: the arm's robot name. q: (..., K, n); reached, smooth: (..., K) bool (IK
    tolerance met; joint change within the bound); jump: (..., K) [rad]; pos_err [m],
    rot_err [rad], manipulability: (..., K); p_des, p_act: (..., K, 3) tip positions in the
    world.
    """

    robot: str
    q: np.ndarray
    reached: np.ndarray
    smooth: np.ndarray
    jump: np.ndarray
    pos_err: np.ndarray
    rot_err: np.ndarray
    manipulability: np.ndarray
    p_des: np.ndarray
    p_act: np.ndarray

    @property
    def batch_shape(self) -> tuple:
        """Leading base dimensions (...), without the pose axis K."""
        return self.reached.shape[:-1]

    def base(self, index) -> ArmTracking:
        """The tracking from one base: ``index`` into the leading base dimensions."""
        return ArmTracking(self.robot, *(np.asarray(getattr(self, f))[index] for f in _ARRAY_FIELDS))


_ARRAY_FIELDS = ("q", "reached", "smooth", "jump", "pos_err", "rot_err", "manipulability", "p_des", "p_act")


@dataclass(frozen=True)
class PathCheck:
    """Whether one arm meets the poses from one base, and by how much it misses.

    unreached_poses: poses where IK missed its tolerances; jumps_at_poses: poses entered
    with a joint change above the bound (a path only); max/mean position error [m],
    max/mean orientation error [deg] and the largest joint change [deg] of FK of the
    configurations; the smallest manipulability among them (None for a bare
    :class:`~jaxsoft.joint_paths.JointPath`, whose errors are the IK's own).
    failed: ((criterion, poses), ...) poses reached that fail a further per-pose criterion
    (a manipulability or payload floor, ...); kind: "path" (ordered, continuity checked)
    or "set" (each pose on its own); n_poses: K (None when not recorded).
    """

    unreached_poses: tuple
    jumps_at_poses: tuple
    max_pos_err_m: float
    mean_pos_err_m: float
    max_rot_err_deg: float
    mean_rot_err_deg: float
    max_jump_deg: float
    min_manipulability: float | None
    failed: tuple = ()
    kind: str = "path"
    n_poses: int | None = None

    @property
    def all_reached(self) -> bool:
        return not self.unreached_poses

    @property
    def continuous(self) -> bool:
        return not self.jumps_at_poses

    @property
    def missed_poses(self) -> tuple:
        """Poses unreached or failing a criterion (sorted, each once)."""
        return tuple(sorted(set(self.unreached_poses).union(*(p for _, p in self.failed))))

    @property
    def follows(self) -> bool:
        """Every pose reached within the IK tolerances (and every criterion), none entered by a jump."""
        return not self.missed_poses and self.continuous

    @property
    def coverage(self) -> float | None:
        """Fraction of the poses met (None when n_poses is not known)."""
        return None if not self.n_poses else 1.0 - len(self.missed_poses) / self.n_poses

    def with_failures(self, failed: tuple) -> PathCheck:
        """This check with per-pose criterion failures ((name, poses), ...) recorded."""
        return dataclasses.replace(self, failed=tuple((str(n), tuple(int(k) for k in p)) for n, p in failed if len(p)))

    def to_dict(self) -> dict:
        d = {"kind": self.kind, "follows": self.follows, "all_reached": self.all_reached,
             "unreached_poses": list(self.unreached_poses), "continuous": self.continuous,
             "jumps_at_poses": list(self.jumps_at_poses), "max_jump_deg": self.max_jump_deg,
             "max_pos_err_m": self.max_pos_err_m, "mean_pos_err_m": self.mean_pos_err_m,
             "max_rot_err_deg": self.max_rot_err_deg, "mean_rot_err_deg": self.mean_rot_err_deg,
             "min_manipulability": self.min_manipulability,
             "failed": {n: list(p) for n, p in self.failed}}
        if self.n_poses is not None:
            d |= {"n_poses": self.n_poses, "coverage": self.coverage}
        return d

    @classmethod
    def from_dict(cls, d: dict) -> PathCheck:
        """Inverse of :meth:`to_dict` (derived keys such as ``follows`` are recomputed)."""
        w = d.get("min_manipulability")
        n = d.get("n_poses")
        return cls(unreached_poses=tuple(int(k) for k in d["unreached_poses"]),
                   jumps_at_poses=tuple(int(k) for k in d["jumps_at_poses"]),
                   min_manipulability=None if w is None else float(w),
                   failed=tuple((str(k), tuple(int(i) for i in v)) for k, v in dict(d.get("failed") or {}).items()),
                   kind=str(d.get("kind", "path")), n_poses=None if n is None else int(n),
                   **{f: float(d[f]) for f in ("max_pos_err_m", "mean_pos_err_m", "max_rot_err_deg",
                                               "mean_rot_err_deg", "max_jump_deg")})


def check_path(t: ArmTracking | JointPath, kind: str = "path") -> PathCheck:
    """The :class:`PathCheck` of one base (batch shape (K,)): a tracking (errors measured
    by FK) or a planned :class:`~jaxsoft.joint_paths.JointPath` (the IK's own errors);
    ``kind`` "set" for a tracking of :func:`reach_poses`."""
    reached, smooth = np.asarray(t.reached), np.asarray(t.smooth)
    if reached.ndim != 1:
        raise ValueError(f"check_path: expected one path (K,), got batch shape {reached.shape}; use check_paths")
    pos, rot, jump = (np.asarray(a, float) for a in (t.pos_err, t.rot_err, t.jump))
    w = getattr(t, "manipulability", None)
    return PathCheck(unreached_poses=tuple(int(k) for k in np.nonzero(~reached)[0]),
                     jumps_at_poses=tuple(int(k) for k in np.nonzero(~smooth)[0]),
                     max_pos_err_m=float(pos.max()), mean_pos_err_m=float(pos.mean()),
                     max_rot_err_deg=float(np.degrees(rot.max())), mean_rot_err_deg=float(np.degrees(rot.mean())),
                     max_jump_deg=float(np.degrees(jump.max())),
                     min_manipulability=None if w is None else float(np.min(w)), kind=kind,
                     n_poses=int(reached.size))


def check_paths(t: ArmTracking, kind: str = "path") -> list[PathCheck]:
    """One :class:`PathCheck` per base of a tracking with batch shape (C, K)."""
    if t.reached.ndim != 2:
        raise ValueError(f"check_paths: expected a tracking from C bases (C, K), got batch shape {t.reached.shape}")
    return [check_path(t.base(c), kind) for c in range(t.reached.shape[0])]


def poses_text(poses, *, verbose: bool = False, max_ranges: int = 6) -> str:
    """Pose indices as a count and ranges: "3 poses (4-6)", "312 poses (0-10, 45, ...
    and 40 more ranges)"; ``verbose``: every range. Never hundreds of numbers on a line
    unless asked for."""
    ks = sorted(int(k) for k in poses)
    if not ks:
        return "no poses"
    runs, start = [], ks[0]
    for a, b in zip(ks, ks[1:] + [None]):
        if b != a + 1:
            runs.append(f"{start}" if start == a else f"{start}-{a}")
            start = b
    shown = runs if verbose or len(runs) <= max_ranges else runs[:max_ranges]
    more = len(runs) - len(shown)
    tail = f", ... and {more} more range{'s' if more > 1 else ''}" if more else ""
    return f"{len(ks)} pose{'s' if len(ks) > 1 else ''} ({', '.join(shown)}{tail})"


def load_arm_robot(robot: str, limits: str | None) -> Robot:
    """An arm's robot from its name and joint-limit set as a placement stores them
    (``limits`` None or "urdf": the URDF's own limits)."""
    from jaxsoft.robot.registry import load_robot

    return load_robot(robot, limits=None if limits in (None, "urdf") else limits)


def tip_targets(T_w_a, T_w_o, T_o_e) -> np.ndarray:
    """Eq. 4.6 / 5.1: ``T_a_e[k] = inv(T_w_a) T_w_o[k] T_o_e``, float64.

    T_w_a (..., 4, 4) bases, T_w_o (K, 4, 4) object poses (or (..., K, 4, 4): each base
    its own poses), T_o_e (4, 4) grasp -> (..., K, 4, 4) tip poses in each base's frame.
    """
    return se3_inverse(np.asarray(T_w_a, float))[..., None, :, :] @ np.asarray(T_w_o, float) @ np.asarray(T_o_e, float)


def track_path(robot: Robot, T_w_a, T_w_o, T_o_e, *, key, **plan_kwargs) -> ArmTracking:
    """Plan ``robot``'s joint path along the object poses from base(s) ``T_w_a`` and
    measure how well FK of it follows.

    Args:
        robot: the arm.
        T_w_a: (..., 4, 4) bases; leading dimensions are independent bases planned together.
        T_w_o: (K, 4, 4) object poses in path order (or (..., K, 4, 4): a path per base);
            T_o_e: (4, 4) the grasp.
        key: ``jax.random`` key of the IK restarts.
        plan_kwargs: passed to :func:`jaxsoft.joint_paths.plan_joint_path` (``tol_pos_m``,
            ``tol_rot_rad``, ``max_jump_rad``, ...).

    Returns:
        :class:`ArmTracking` with batch shape (..., K).
    """
    from jaxsoft.joint_paths import plan_joint_path

    T_w_a = np.asarray(T_w_a, float)
    T_w_o, T_o_e = np.asarray(T_w_o, float), np.asarray(T_o_e, float)
    T_a_e = tip_targets(T_w_a, T_w_o, T_o_e)
    path = plan_joint_path(robot, T_a_e.astype(np.float32), key=key, **plan_kwargs)
    return measure(robot, T_w_a, T_w_o, T_o_e, np.asarray(path.q), np.asarray(path.reached),
                   np.asarray(path.smooth), np.asarray(path.jump, float))


PATH_CHUNK = 8  # paths per planner call of track_paths (padded, the padding not planned): one compiled planner per robot and K
SET_CHUNK = 1024  # IK targets per solve_ik call of reach_poses: one compiled program per robot


def track_paths(robot: Robot, T_w_a, T_w_o, T_o_e, *, key, **plan_kwargs) -> ArmTracking:
    """:func:`track_path` from bases T_w_a (C, 4, 4), in planner calls of exactly
    :data:`PATH_CHUNK` bases (the last padded by repeating its last base), so any number of
    bases uses one compiled planner per robot and path length (the placement's IK check
    and ``jaxsoft verify`` share it): a tracking of batch shape (C, K). T_w_o: (K, 4, 4) the
    object path of every base, or (C, K, 4, 4) a path per base (e.g. several paths from one
    base, planned together)."""
    T_w_a = np.asarray(T_w_a, float).reshape(-1, 4, 4)
    T_w_o = np.asarray(T_w_o, float)
    per_base = T_w_o.ndim == 4
    parts = []
    for c, start in enumerate(range(0, len(T_w_a), PATH_CHUNK)):
        chunk = T_w_a[start:start + PATH_CHUNK]
        m = len(chunk)
        pad = lambda a: np.concatenate([a, np.repeat(a[-1:], PATH_CHUNK - m, 0)])  # noqa: E731
        poses = pad(T_w_o[start:start + PATH_CHUNK]) if per_base else T_w_o
        t = track_path(robot, pad(chunk), poses, T_o_e, key=jax.random.fold_in(key, c), paths=m, **plan_kwargs)
        parts.append(t.base(slice(0, m)))
    if len(parts) == 1:
        return parts[0]
    return ArmTracking(parts[0].robot, *(np.concatenate([getattr(p, f) for p in parts]) for f in _ARRAY_FIELDS))


def reach_poses(robot: Robot, T_w_a, T_w_o, T_o_e, *, key, chunk: int = SET_CHUNK, retries: int = 2,
                progress=None, **ik_kwargs) -> ArmTracking:
    """Solve every object pose on its own (a workspace set) from base(s) ``T_w_a`` and
    measure FK of the solutions: no continuity between poses (``smooth`` all True, ``jump`` 0).

    Args:
        robot: the arm. T_w_a: (..., 4, 4) bases; T_w_o: (K, 4, 4) object poses (any
            order); T_o_e: (4, 4) the grasp. key: ``jax.random`` key of the IK restarts.
        chunk: every :func:`jaxsoft.ik.solve_ik` call gets exactly this many targets (all
            poses of all bases, in order; the last call padded with the tip pose of the
            mid-range configuration, started there, so solved at once): one compiled
            program per robot serves every set size and number of bases.
        retries: the poses IK missed are solved again this many times with fresh random
            restarts (the same program), so a pose counts as unreached only when
            ``(1 + retries) * n_restarts`` attempts all failed.
        progress: called as ``progress(done, total)`` [targets] after each call, if given.
        ik_kwargs: passed to :func:`jaxsoft.ik.solve_ik` (``n_restarts``, ``max_iters``,
            ``tol_pos_m``, ``tol_rot_rad``, ``rot_weight``, ...; each pose starts from the
            middle of the joint range).

    Returns:
        :class:`ArmTracking` with batch shape (..., K).
    """
    ik_kwargs = {k: v for k, v in ik_kwargs.items() if k not in ("max_jump_rad", "restart_spread_rad", "n_starts")}
    T_w_a = np.asarray(T_w_a, float)
    T_w_o, T_o_e = np.asarray(T_w_o, float), np.asarray(T_o_e, float)
    T_a_e = tip_targets(T_w_a, T_w_o, T_o_e)
    shape = T_a_e.shape[:-2]
    flat = T_a_e.reshape(-1, 4, 4).astype(np.float32)
    M, n = flat.shape[0], robot.n_joints
    q, ok = _solve_chunks(robot, flat, key, chunk, ik_kwargs, progress)
    for r in range(retries):
        miss = np.nonzero(~ok)[0]
        if not miss.size:
            break
        q2, ok2 = _solve_chunks(robot, flat[miss], jax.random.fold_in(key, 1_000_000 + r), chunk, ik_kwargs, None)
        q[miss[ok2]], ok[miss[ok2]] = q2[ok2], True
    q = q.reshape(shape + (n,))
    ok = ok.reshape(shape)
    return measure(robot, T_w_a, T_w_o, T_o_e, q, ok, np.ones(shape, bool), np.zeros(shape))


def _solve_chunks(robot: Robot, flat, key, chunk: int, ik_kwargs: dict, progress) -> tuple[np.ndarray, np.ndarray]:
    """solve_ik of targets (M, 4, 4) in calls of exactly ``chunk`` (reach_poses): (q (M, n), success (M,))."""
    from jaxsoft.ik import solve_ik

    M, n = flat.shape[0], robot.n_joints
    lo, hi = robot.sampling_limits()
    q_mid = (0.5 * (np.asarray(lo, float) + np.asarray(hi, float))).astype(np.float32)
    T_mid = _fk_manipulability(robot, q_mid[None])[0][0].astype(np.float32)
    q = np.empty((M, n), np.float32)
    ok = np.empty(M, bool)
    for c, start in enumerate(range(0, M, chunk)):
        m = min(chunk, M - start)
        T = np.broadcast_to(T_mid, (chunk, 4, 4)).copy()
        T[:m] = flat[start:start + m]
        res = solve_ik(robot, T, key=jax.random.fold_in(key, c), q_init=np.broadcast_to(q_mid, (chunk, n)),
                       **ik_kwargs)
        q[start:start + m], ok[start:start + m] = res.q[:m], res.success[:m]
        if progress is not None:
            progress(start + m, M)
    return q, ok


def measure(robot: Robot, T_w_a, T_w_o, T_o_e, q, reached, smooth, jump) -> ArmTracking:
    """The :class:`ArmTracking` of configurations q (..., K, n) from bases T_w_a (..., 4, 4):
    FK composed with the base in float64 against the desired tip poses, and the
    manipulability, independently of how q was found (``reached``, ``smooth``, ``jump``
    (..., K) as the solver reported them)."""
    T_w_a = np.asarray(T_w_a, float)
    T_w_o, T_o_e = np.asarray(T_w_o, float), np.asarray(T_o_e, float)
    T_a_act, w = _fk_manipulability(robot, np.asarray(q))
    T_w_act = np.einsum("...ij,...kjl->...kil", T_w_a, T_a_act)
    T_w_des = np.broadcast_to(T_w_o @ T_o_e, T_w_act.shape)
    pos_err = np.linalg.norm(T_w_des[..., :3, 3] - T_w_act[..., :3, 3], axis=-1)
    rot_err = orientation_error(T_w_des[..., :3, :3], T_w_act[..., :3, :3])
    return ArmTracking(robot=robot.name, q=np.asarray(q), reached=np.asarray(reached, bool),
                       smooth=np.asarray(smooth, bool), jump=np.asarray(jump, float), pos_err=pos_err, rot_err=rot_err,
                       manipulability=w, p_des=T_w_des[..., :3, 3], p_act=T_w_act[..., :3, 3])


def _fk_manipulability(robot: Robot, q) -> tuple[np.ndarray, np.ndarray]:
    """FK (..., 4, 4) and manipulability (...) of q (..., n) (taken as float32, as the
    solvers return them), in float64 NumPy: the chain of :mod:`jaxsoft.kinematics` (each
    joint's ``T_prev_joint`` then its motion, then ``T_last_tip``), the geometric Jacobian
    from its frames and :func:`jaxsoft.metrics.manipulability`'s formula. A compiled
    program per robot took 1.5-2 s to compile with an empty compilation cache (and a load
    from a warm one) for the few hundred configurations of an IK check; here a few ms."""
    from jaxsoft.geometry_np import so3_exp

    q = np.asarray(np.asarray(q, np.float32), np.float64)
    batch, n = q.shape[:-1], q.shape[-1]
    T = np.broadcast_to(np.eye(4), batch + (4, 4))
    frames, axes = [], []
    for i in range(n):
        axis = np.asarray(robot.axis[i], np.float64)
        motion = np.broadcast_to(np.eye(4), batch + (4, 4)).copy()
        if robot.prismatic[i]:
            motion[..., :3, 3] = axis * q[..., i, None]
        else:
            motion[..., :3, :3] = so3_exp(axis * q[..., i, None])
        T = T @ np.asarray(robot.T_prev_joint[i], np.float64) @ motion
        frames.append(T)
        axes.append(axis)
    tip = T @ np.asarray(robot.T_last_tip, np.float64)
    J = np.zeros(batch + (6, n))
    for i, (F, axis) in enumerate(zip(frames, axes)):
        z = F[..., :3, :3] @ axis
        if robot.prismatic[i]:
            J[..., :3, i] = z
        else:
            J[..., :3, i] = np.cross(z, tip[..., :3, 3] - F[..., :3, 3])
            J[..., 3:, i] = z
    if n < 6:  # as jaxsoft.metrics.manipulability: position rows only
        J = J[..., :3, :]
    if J.shape[-2] == n:
        w = np.abs(np.linalg.det(J))
    else:
        w = np.sqrt(np.maximum(np.linalg.det(J @ np.swapaxes(J, -1, -2)), 0.0))
    return tip, w
