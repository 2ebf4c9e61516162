"""Tracking an object path with one arm: its tip targets, the planned joint path from a
base, and how well FK of that path follows (thesis Sec. 4.3, Eq. 4.6 / 5.1).

This is what the placement's IK check (``jaxsoft.placement.ik_check``) and ``jaxsoft verify``
share; it sits below both. For an arm with base ``T_w_a`` and grasp ``T_o_e``, the tip must
follow ``T_a_e[k] = inv(T_w_a) T_w_o[k] T_o_e``. The joint path comes from
:func:`jaxsoft.joint_paths.plan_joint_path`; the errors are measured independently of the IK,
from :func:`jaxsoft.kinematics.fk` of the planned configurations composed with the base in
float64: position ``|p_des - p_act|`` and orientation, the angle of ``R_des^T R_act``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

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
    """Whether one arm follows the path from one base, and by how much it misses.

    unreached_poses: poses where IK missed its tolerances; jumps_at_poses: poses entered
    with a joint change above the bound; max/mean position error [m], max/mean orientation
    error [deg] and the largest joint change [deg] of FK of the planned path; the smallest
    manipulability along it (None for a bare :class:`~jaxsoft.joint_paths.JointPath`, whose
    errors are the IK's own).
    """

    unreached_poses: tuple
    jumps_at_poses: tuple
    max_pos_err_m: float
    mean_pos_err_m: float
    max_rot_err_deg: float
    mean_rot_err_deg: float
    max_jump_deg: float
    min_manipulability: float | None

    @property
    def all_reached(self) -> bool:
        return not self.unreached_poses

    @property
    def continuous(self) -> bool:
        return not self.jumps_at_poses

    @property
    def follows(self) -> bool:
        """Every pose reached within the IK tolerances and none entered by a jump."""
        return self.all_reached and self.continuous

    def to_dict(self) -> dict:
        return {"follows": self.follows, "all_reached": self.all_reached,
                "unreached_poses": list(self.unreached_poses), "continuous": self.continuous,
                "jumps_at_poses": list(self.jumps_at_poses), "max_jump_deg": self.max_jump_deg,
                "max_pos_err_m": self.max_pos_err_m, "mean_pos_err_m": self.mean_pos_err_m,
                "max_rot_err_deg": self.max_rot_err_deg, "mean_rot_err_deg": self.mean_rot_err_deg,
                "min_manipulability": self.min_manipulability}

    @classmethod
    def from_dict(cls, d: dict) -> PathCheck:
        """Inverse of :meth:`to_dict` (derived keys such as ``follows`` are recomputed)."""
        w = d.get("min_manipulability")
        return cls(unreached_poses=tuple(int(k) for k in d["unreached_poses"]),
                   jumps_at_poses=tuple(int(k) for k in d["jumps_at_poses"]),
                   min_manipulability=None if w is None else float(w),
                   **{f: float(d[f]) for f in ("max_pos_err_m", "mean_pos_err_m", "max_rot_err_deg",
                                               "mean_rot_err_deg", "max_jump_deg")})


def check_path(t: ArmTracking | JointPath) -> PathCheck:
    """The :class:`PathCheck` of one path (batch shape (K,)): a tracking (errors measured
    by FK) or a planned :class:`~jaxsoft.joint_paths.JointPath` (the IK's own errors)."""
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
                     min_manipulability=None if w is None else float(np.min(w)))


def check_paths(t: ArmTracking) -> list[PathCheck]:
    """One :class:`PathCheck` per base of a tracking with batch shape (C, K)."""
    if t.reached.ndim != 2:
        raise ValueError(f"check_paths: expected a tracking from C bases (C, K), got batch shape {t.reached.shape}")
    return [check_path(t.base(c)) for c in range(t.reached.shape[0])]


def load_arm_robot(robot: str, limits: str | None) -> Robot:
    """An arm's robot from its name and joint-limit set as a placement stores them
    (``limits`` None or "urdf": the URDF's own limits)."""
    from jaxsoft.robot.registry import load_robot

    return load_robot(robot, limits=None if limits in (None, "urdf") else limits)


def tip_targets(T_w_a, T_w_o, T_o_e) -> np.ndarray:
    """Eq. 4.6 / 5.1: ``T_a_e[k] = inv(T_w_a) T_w_o[k] T_o_e``, float64.

    T_w_a (..., 4, 4) bases, T_w_o (K, 4, 4) object poses, T_o_e (4, 4) grasp ->
    (..., K, 4, 4) tip poses in each base's frame.
    """
    return np.einsum("...ij,kjl,lm->...kim", se3_inverse(T_w_a), np.asarray(T_w_o, float), np.asarray(T_o_e, float))


def track_path(robot: Robot, T_w_a, T_w_o, T_o_e, *, key, **plan_kwargs) -> ArmTracking:
    """Plan ``robot``'s joint path along the object poses from base(s) ``T_w_a`` and
    measure how well FK of it follows.

    Args:
        robot: the arm.
        T_w_a: (..., 4, 4) bases; leading dimensions are independent bases planned together.
        T_w_o: (K, 4, 4) object poses in path order; T_o_e: (4, 4) the grasp.
        key: ``jax.random`` key of the IK restarts.
        plan_kwargs: passed to :func:`jaxsoft.joint_paths.plan_joint_path` (``tol_pos_m``,
            ``tol_rot_rad``, ``max_jump_rad``, ...).

    Returns:
        :class:`ArmTracking` with batch shape (..., K).
    """
    from jaxsoft.kinematics import fk, jacobian
    from jaxsoft.metrics import manipulability
    from jaxsoft.joint_paths import plan_joint_path

    T_w_a = np.asarray(T_w_a, float)
    T_w_o, T_o_e = np.asarray(T_w_o, float), np.asarray(T_o_e, float)
    T_a_e = tip_targets(T_w_a, T_w_o, T_o_e)
    path = plan_joint_path(robot, T_a_e.astype(np.float32), key=key, **plan_kwargs)
    q = np.asarray(path.q)
    # Measured independently of the IK: FK of the path, composed with the base in float64.
    T_w_act = np.einsum("...ij,...kjl->...kil", T_w_a, np.asarray(fk(robot, q), float))
    T_w_des = np.broadcast_to(np.einsum("kij,jl->kil", T_w_o, T_o_e), T_w_act.shape)
    pos_err = np.linalg.norm(T_w_des[..., :3, 3] - T_w_act[..., :3, 3], axis=-1)
    rot_err = orientation_error(T_w_des[..., :3, :3], T_w_act[..., :3, :3])
    w = np.asarray(manipulability(jacobian(robot, q)), float)
    return ArmTracking(robot=robot.name, q=q, reached=np.asarray(path.reached), smooth=np.asarray(path.smooth),
                       jump=np.asarray(path.jump, float), pos_err=pos_err, rot_err=rot_err, manipulability=w,
                       p_des=T_w_des[..., :3, 3], p_act=T_w_act[..., :3, 3])
