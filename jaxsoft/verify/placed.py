"""What verification needs from a placement: its arms at their bases and the object path,
read from a ``result.json`` (every field checked, errors name the file and the field) or
taken from a :class:`~jaxsoft.placement.result.PlacementResult` in memory."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jaxsoft.errors import InputDataError
from jaxsoft.geometry_np import is_rigid, matrix_to_euler_xzx
from jaxsoft.placement.task import BASE_VARS  # xyz [m], XZX Euler angles (result.json: degrees)
from jaxsoft.robot.registry import load_robot
from jaxsoft.tracking import ArmTracking, track_path


@dataclass(frozen=True)
class PlacedArm:
    """One arm of a placement: names, grasp ``T_o_e`` (4, 4), base ``T_w_a`` (4, 4), its six
    base variables (x, y, z [m], XZX a, b, c [rad]) and which of them were free."""

    name: str
    robot: str
    limits: str | None
    T_o_e: np.ndarray
    T_w_a: np.ndarray
    base_vars: np.ndarray
    free: tuple
    base_link: str | None = None   # the chain, when the task chose one
    tip_link: str | None = None
    joint_limits: tuple | None = None  # ((lo, hi) [rad] per joint) replacing the limit set's

    def load_robot(self):
        return load_robot(self.robot, self.base_link, self.tip_link,
                          limits=None if self.limits in (None, "urdf") else self.limits, joint_limits=self.joint_limits)


@dataclass(frozen=True)
class Placement:
    """Arms and object poses T_w_o (K, 4, 4) of a placement; its perturbation sizes [m, deg]
    when it has them (the study's defaults)."""

    arms: tuple
    object_poses: np.ndarray
    source: str
    perturb_m: float | None = None
    perturb_deg: float | None = None


def track_arm(arm: PlacedArm, T_w_o, *, key, T_w_a=None, **plan_kwargs) -> ArmTracking:
    """:func:`jaxsoft.tracking.track_path` of a placed arm from base(s) ``T_w_a`` (..., 4, 4)
    (default: the placed base)."""
    robot = arm.load_robot()
    return track_path(robot, arm.T_w_a if T_w_a is None else T_w_a, T_w_o, arm.T_o_e, key=key, **plan_kwargs)


def placement_from_result(result) -> Placement:
    """The :class:`Placement` of a :class:`~jaxsoft.placement.result.PlacementResult`."""
    task = result.task
    arms = tuple(PlacedArm(name=a.name, robot=a.robot, limits=a.limits, T_o_e=np.asarray(a.T_o_e, float),
                           T_w_a=np.asarray(T, float), base_vars=np.asarray(v, float),
                           free=tuple(b.name for b in a.base if b.free), base_link=a.base_link,
                           tip_link=a.tip_link, joint_limits=a.joint_limits)
                 for a, T, v in zip(task.arms, result.bases, result.base_vars))
    return Placement(arms=arms, object_poses=np.asarray(task.object_poses, float), source=task.source or task.name,
                     perturb_m=task.settings.perturb_m, perturb_deg=task.settings.perturb_deg)


def _matrix(value, where: str) -> np.ndarray:
    try:
        T = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputDataError(f"{where}: expected a 4x4 matrix of numbers") from None
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InputDataError(f"{where}: expected a finite 4x4 matrix, got shape {T.shape}")
    if not is_rigid(T):
        raise InputDataError(f"{where}: not a rigid transform (rotation not orthonormal or last row not 0 0 0 1)")
    return T


def _bases_by_arm(path, bases) -> dict:
    out = {}
    for j, b in enumerate(bases):
        if not isinstance(b, dict) or "arm" not in b or "matrix" not in b:
            raise InputDataError(f"{path}: field 'bases[{j}]': expected an object with 'arm' and 'matrix'")
        out[b["arm"]] = (j, b)
    return out


def _placed_arm(path, i: int, a, bases: dict) -> PlacedArm:
    for key in ("name", "robot", "T_o_e"):
        if not isinstance(a, dict) or key not in a:
            raise InputDataError(f"{path}: field 'arms[{i}]': missing '{key}'")
    if a["name"] not in bases:
        raise InputDataError(f"{path}: field 'bases': no entry for arm {a['name']!r}")
    j, b = bases[a["name"]]
    T_w_a = _matrix(b["matrix"], f"{path}: field 'bases[{j}].matrix'")
    try:
        xyz = np.asarray(b.get("xyz", T_w_a[:3, 3]), float)
        euler = (np.radians(np.asarray(b["euler_xzx_deg"], float)) if "euler_xzx_deg" in b
                 else matrix_to_euler_xzx(T_w_a[:3, :3]))
    except (TypeError, ValueError):
        xyz = euler = None
    if xyz is None or xyz.shape != (3,) or euler.shape != (3,):
        raise InputDataError(f"{path}: field 'bases[{j}]': xyz and euler_xzx_deg must have 3 numbers each")
    base_vars = np.concatenate([xyz, euler])
    free = tuple(b.get("free", BASE_VARS))
    bad = [v for v in free if v not in BASE_VARS]
    if bad:
        raise InputDataError(f"{path}: field 'bases[{j}].free': unknown variables {bad}, expected some of {BASE_VARS}")
    chain = {k: a.get(k) for k in ("base_link", "tip_link")}
    if not all(v is None or isinstance(v, str) for v in chain.values()):
        raise InputDataError(f"{path}: field 'arms[{i}]': base_link and tip_link must be strings")
    lim = a.get("joint_limits_deg")
    if lim is not None:
        try:
            lim = np.radians(np.asarray(lim, float))
        except (TypeError, ValueError):
            lim = None
        if lim is None or lim.ndim != 2 or lim.shape[1:] != (2,):
            raise InputDataError(f"{path}: field 'arms[{i}].joint_limits_deg': expected [lo, hi] pairs")
        lim = tuple(map(tuple, lim.tolist()))
    return PlacedArm(name=a["name"], robot=a["robot"], limits=a.get("limits"),
                     T_o_e=_matrix(a["T_o_e"], f"{path}: field 'arms[{i}].T_o_e'"), T_w_a=T_w_a,
                     base_vars=base_vars, free=free, joint_limits=lim, **chain)


def read_placement(path) -> Placement:
    """Parse ``DIR/result.json`` (or the file itself); errors name the file and the field."""
    from jaxsoft.placement.result import read_result_data  # existence, JSON and the stable keys

    path = Path(path)
    if path.is_dir():
        path = path / "result.json"
    data = read_result_data(path)
    for key in ("arms", "bases", "object_poses"):
        if key not in data:
            raise InputDataError(f"{path}: not a placement result, missing key '{key}'")
    if not isinstance(data["arms"], list) or not data["arms"]:
        raise InputDataError(f"{path}: field 'arms': expected a non-empty list")
    bases = _bases_by_arm(path, data["bases"])
    arms = tuple(_placed_arm(path, i, a, bases) for i, a in enumerate(data["arms"]))
    poses = data["object_poses"]
    if not isinstance(poses, list) or not poses:
        raise InputDataError(f"{path}: field 'object_poses': expected a non-empty list of 4x4 matrices")
    T_w_o = np.stack([_matrix(T, f"{path}: field 'object_poses[{k}]'") for k, T in enumerate(poses)])
    settings = data.get("settings") or {}
    return Placement(arms=arms, object_poses=T_w_o, source=str(path), perturb_m=settings.get("perturb_m"),
                     perturb_deg=settings.get("perturb_deg"))
