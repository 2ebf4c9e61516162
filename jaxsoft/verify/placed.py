"""What verification needs from a placement: its arms at their bases, the object poses
(a path or a set), the paths to plan through a set and the per-pose criteria, taken from
a :class:`~jaxsoft.placement.result.PlacementResult` (in memory, or read from a
``result.json``, every field checked, errors naming the file and the field)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jaxsoft.robot.registry import load_robot
from jaxsoft.tracking import ArmTracking, reach_poses, track_paths


@dataclass(frozen=True)
class PlacedArm:
    """One arm of a placement: names, grasp ``T_o_e`` (4, 4: the design's, optimised
    grasp variables included), base ``T_w_a`` (4, 4), its six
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
    """Arms and object poses T_w_o (K, 4, 4) of a placement; ``pose_order`` "path" (ordered:
    one joint path) or "set" (each pose on its own); ``paths``: ((name, T_w_o (K', 4, 4)), ...)
    planned through a set (a grid's corner-to-corner diagonals and the task's own);
    ``criteria``: per-pose criteria (:mod:`jaxsoft.placement.criteria`); its perturbation
    sizes [m, deg] when it has them (the study's defaults)."""

    arms: tuple
    object_poses: np.ndarray
    source: str
    perturb_m: float | None = None
    perturb_deg: float | None = None
    pose_order: str = "path"
    paths: tuple = ()
    criteria: tuple = ()
    collision: object = None  # the task's jaxsoft.collision.CollisionSettings (None: arm-arm contact only)

    @property
    def is_set(self) -> bool:
        return self.pose_order == "set"


def track_arm(arm: PlacedArm, T_w_o, *, key, T_w_a=None, as_set: bool = False, robot=None,
              **plan_kwargs) -> ArmTracking:
    """A placed arm's tracking of the poses T_w_o (K, 4, 4) from base(s) ``T_w_a`` (4, 4)
    or (C, 4, 4) (default: the placed base): a joint path (:func:`jaxsoft.tracking.track_paths`;
    T_w_o may also be (C, K, 4, 4), a path per base) or, ``as_set``, each pose on its own
    (:func:`jaxsoft.tracking.reach_poses`)."""
    robot = robot or arm.load_robot()
    T = np.asarray(arm.T_w_a if T_w_a is None else T_w_a, float)
    one = T.ndim == 2
    fn = reach_poses if as_set else track_paths
    t = fn(robot, T.reshape(-1, 4, 4), T_w_o, arm.T_o_e, key=key, **plan_kwargs)
    return t.base(0) if one else t


def placement_from_result(result) -> Placement:
    """The :class:`Placement` of a :class:`~jaxsoft.placement.result.PlacementResult`."""
    from jaxsoft.placement.criteria import task_criteria

    task = result.task
    # The design's grasps (the task's, offset by the optimised grasp variables where free).
    arms = tuple(PlacedArm(name=a.name, robot=a.robot, limits=a.limits, T_o_e=np.asarray(G, float),
                           T_w_a=np.asarray(T, float), base_vars=np.asarray(v, float),
                           free=tuple(b.name for b in a.base if b.free), base_link=a.base_link,
                           tip_link=a.tip_link, joint_limits=a.joint_limits)
                 for a, T, v, G in zip(task.arms, result.bases, result.base_vars, result.grasps))
    return Placement(arms=arms, object_poses=np.asarray(task.object_poses, float), source=task.source or task.name,
                     perturb_m=task.settings.perturb_m, perturb_deg=task.settings.perturb_deg,
                     pose_order=task.pose_order, paths=tuple((p.name, p.poses()) for p in task.verify_paths()),
                     criteria=task_criteria(task), collision=task.collision)


def read_placement(path) -> Placement:
    """The :class:`Placement` in ``DIR/result.json`` (or the file itself); errors name the
    file and the field (:func:`jaxsoft.placement.result.read_result`)."""
    from jaxsoft.placement.result import read_result

    p = Path(path)
    placement = placement_from_result(read_result(p))
    source = str(p / "result.json" if p.is_dir() else p)
    return Placement(**{**placement.__dict__, "source": source})
