"""Clearances of the arms along a joint path: arm-arm, arm-object and arm-scene, per pose.

:func:`path_clearance` places every arm's capsules at every pose (its base pose and joint
path) and takes, in one jitted program batched over any leading shape (candidate designs),
the signed distance of every capsule pair that matters:

- arm-arm: every capsule of arm i against every capsule of arm j (i < j);
- arm-object: every capsule of an arm but those holding the object
  (:attr:`ArmCapsules.holds`) against the object's box at that pose;
- arm-scene: every capsule against every box obstacle, and every capsule that moves
  (not fixed to the base: a robot stands on the floor) against every floor.

:func:`clearance_summary` reduces one design's clearances to the report: the minimum
clearance per arm pair, per arm against the object and the scene, where along the path
and between which capsules (or obstacle) it occurs.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.collision.arm_model import BASE_FRAME, ArmCapsules, arm_capsules, posed_capsules, posed_capsules_jit
from jaxsoft.collision.distance import capsule_box, capsule_capsule, capsule_halfspace
from jaxsoft.collision.scene import CollisionSettings
from jaxsoft.collision.shapes import Boxes, Capsules, HalfSpaces


# One design's full distance arrays for the summary (compiled once per shape).
_cc, _cb, _ch = (jax.jit(f) for f in (capsule_capsule, capsule_box, capsule_halfspace))


class ArmBody(NamedTuple):
    """An arm's robot (a :class:`~jaxsoft.robot.model.Robot`) and its capsules."""

    robot: object
    capsules: ArmCapsules


def arm_bodies(arms) -> list[ArmBody]:
    """The :class:`ArmBody` of each of a task's arms (:class:`~jaxsoft.placement.task.ArmSpec` s)."""
    out = []
    for a in arms:
        robot = a.load_robot()
        out.append(ArmBody(robot, arm_capsules(robot, a.robot)))
    return out


class PathClearance(NamedTuple):
    """Signed clearances [m] per pose (negative: penetration), for designs of any leading
    shape (...): arm_arm (..., K, A, A) (symmetric; +inf on the diagonal), arm_object
    (..., K, A) and arm_scene (..., K, A) (+inf where there is nothing to touch)."""

    arm_arm: jax.Array
    arm_object: jax.Array
    arm_scene: jax.Array

    def min_over_path(self):
        """(arm_arm (..., A, A), arm_object (..., A), arm_scene (..., A)) minimised over poses."""
        return self.arm_arm.min(-3), self.arm_object.min(-2), self.arm_scene.min(-2)

    def min_clearance(self):
        """The smallest clearance of each design (...), over poses, arms and pair kinds."""
        aa, ao, asc = self.min_over_path()
        return jnp.minimum(jnp.minimum(aa.min((-2, -1)), ao.min(-1)), asc.min(-1))


def _masked_min(d, mask, axis):
    return jnp.min(jnp.where(mask, d, jnp.inf), axis=axis)


@functools.partial(jax.jit, static_argnames=("arm_of", "holds", "moving"))
def _pair_distances(caps: Capsules, obj: Boxes | None, boxes: Boxes, floors: HalfSpaces, arm_of: tuple,
                    holds: tuple, moving: tuple):
    """Per-pose clearances of the posed capsules of all arms (a, b (..., K, C, 3); capsule
    c belongs to arm ``arm_of[c]``): one distance call per kind of pair, so one compile."""
    arm_of, holds, moving = np.asarray(arm_of), np.asarray(holds), np.asarray(moving)
    A = int(arm_of.max()) + 1
    K = caps.a.shape[-3]
    shape = caps.a.shape[:-2]  # (..., K)
    inf = jnp.full(shape, jnp.inf, caps.a.dtype)
    d = capsule_capsule(Capsules(caps.a[..., :, None, :], caps.b[..., :, None, :], caps.radius[:, None]),
                        Capsules(caps.a[..., None, :, :], caps.b[..., None, :, :], caps.radius[None, :]))
    rows = [[inf] * A for _ in range(A)]
    for i in range(A):
        for j in range(i + 1, A):
            rows[i][j] = rows[j][i] = d[..., arm_of == i, :][..., arm_of == j].min((-2, -1))
    arm_arm = jnp.stack([jnp.stack(r, -1) for r in rows], -2)
    # The object's box at each pose and the scene's boxes, in one call: (K, 1 + B) boxes.
    B = boxes.half.shape[0]
    T_all, half_all = [], []
    if obj is not None:
        T_all.append(obj.T_w_b[:, None])
        half_all.append(obj.half[:, None])
    if B:
        T_all.append(jnp.broadcast_to(boxes.T_w_b, (K, B, 4, 4)))
        half_all.append(jnp.broadcast_to(boxes.half, (K, B, 3)))
    ao, asc = [inf] * A, [inf] * A
    if T_all:
        allb = Boxes(jnp.concatenate(T_all, 1)[:, None], jnp.concatenate(half_all, 1)[:, None])  # (K, 1, nb)
        db = capsule_box(Capsules(caps.a[..., None, :], caps.b[..., None, :], caps.radius[:, None]), allb)
        for i in range(A):
            mine = arm_of == i
            if obj is not None:
                ao[i] = _masked_min(db[..., 0], mine & ~holds, -1)
            if B:
                asc[i] = db[..., mine, int(obj is not None):].min((-2, -1))
    if floors.offset.shape[0]:
        df = capsule_halfspace(Capsules(caps.a[..., None, :], caps.b[..., None, :], caps.radius[:, None]), floors).min(-1)
        for i in range(A):
            if (moving & (arm_of == i)).any():
                asc[i] = jnp.minimum(asc[i], _masked_min(df, moving & (arm_of == i), -1))
    return PathClearance(arm_arm, jnp.stack(ao, -1), jnp.stack(asc, -1))


def path_clearance(bodies: list[ArmBody], T_w_a, qs, T_w_o, collision: CollisionSettings) -> PathClearance:
    """Clearances along the path of every arm.

    bodies: an :class:`ArmBody` per arm (A); T_w_a (..., A, 4, 4) base poses; qs: per arm
    its joint path (..., K, n_i); T_w_o (K, 4, 4) the object poses; collision: the
    obstacles and the object's box.
    """
    T_w_a = jnp.asarray(T_w_a, jnp.float32)
    posed = [posed_capsules(b.capsules, b.robot, T_w_a[..., i, None, :, :], jnp.asarray(q, jnp.float32))
             for i, (b, q) in enumerate(zip(bodies, qs))]
    caps = Capsules(jnp.concatenate([c.a for c in posed], -2), jnp.concatenate([c.b for c in posed], -2),
                    jnp.concatenate([jnp.asarray(c.radius) for c in posed]))
    arm_of = tuple(i for i, b in enumerate(bodies) for _ in range(b.capsules.n))
    holds = tuple(h for b in bodies for h in b.capsules.holds)
    moving = tuple(f != BASE_FRAME for b in bodies for f in b.capsules.frame)
    return _pair_distances(caps, collision.object_box(T_w_o), collision.boxes(), collision.halfspaces(),
                           arm_of, holds, moving)


# --------------------------------------------------------------------------- reports

@dataclass(frozen=True)
class PairClearance:
    """The smallest clearance [m] between two things along the path, the pose index where
    it occurs and what touches there (capsule or obstacle names)."""

    a: str
    b: str
    clearance_m: float
    pose: int
    where: tuple[str, str]

    def to_dict(self) -> dict:
        return {"a": self.a, "b": self.b, "clearance_m": self.clearance_m, "pose": self.pose,
                "where": list(self.where)}

    @classmethod
    def from_dict(cls, d: dict) -> "PairClearance":
        return cls(str(d["a"]), str(d["b"]), float(d["clearance_m"]), int(d["pose"]), tuple(d["where"]))


@dataclass(frozen=True)
class ClearanceSummary:
    """One design's clearances along its path: per arm pair, per arm against the object
    and against the scene (entries only where there is something to touch), and the
    margin [m] below which a clearance counts as contact."""

    arm_pairs: tuple[PairClearance, ...]
    arm_object: tuple[PairClearance, ...]
    arm_scene: tuple[PairClearance, ...]
    margin_m: float = 0.0

    @property
    def all(self) -> tuple[PairClearance, ...]:
        return self.arm_pairs + self.arm_object + self.arm_scene

    @property
    def min_clearance_m(self) -> float:
        return min((p.clearance_m for p in self.all), default=float("inf"))

    @property
    def collides(self) -> bool:
        return any(p.clearance_m < self.margin_m for p in self.all)

    def colliding(self) -> tuple[PairClearance, ...]:
        return tuple(p for p in self.all if p.clearance_m < self.margin_m)

    def to_dict(self) -> dict:
        return {"margin_m": self.margin_m, "collides": self.collides,
                "min_clearance_m": _finite_or_none(self.min_clearance_m),
                "arm_pairs": [p.to_dict() for p in self.arm_pairs],
                "arm_object": [p.to_dict() for p in self.arm_object],
                "arm_scene": [p.to_dict() for p in self.arm_scene]}

    @classmethod
    def from_dict(cls, d: dict) -> "ClearanceSummary":
        return cls(*(tuple(PairClearance.from_dict(x) for x in d[k]) for k in ("arm_pairs", "arm_object", "arm_scene")),
                   margin_m=float(d.get("margin_m", 0.0)))

    def text(self) -> str:
        """One line per entry: 'kaa - baxter: 0.214 m at pose 7 (link3 / left_upper_elbow_0)'."""
        lines = []
        for p in self.all:
            flag = "  CONTACT" if p.clearance_m < self.margin_m else ""
            lines.append(f"{p.a} - {p.b}: {p.clearance_m:.3f} m at pose {p.pose} ({p.where[0]} / {p.where[1]}){flag}")
        return "\n".join(lines)


def _finite_or_none(x: float):
    return float(x) if np.isfinite(x) else None


def clearance_summary(bodies: list[ArmBody], names, T_w_a, qs, T_w_o, collision: CollisionSettings) -> ClearanceSummary:
    """The :class:`ClearanceSummary` of one design: T_w_a (A, 4, 4), qs per arm (K, n_i)."""
    T_w_a = np.asarray(T_w_a, np.float32)
    caps = [jax.tree_util.tree_map(np.asarray, posed_capsules_jit(b.capsules, b.robot, jax.device_put(T_w_a[i]),
                                                                  jax.device_put(np.asarray(q, np.float32))))
            for i, (b, q) in enumerate(zip(bodies, qs))]  # a, b (K, C_i, 3)
    A = len(bodies)
    pairs, objs, scenes = [], [], []
    for i in range(A):
        for j in range(i + 1, A):
            d = np.asarray(_cc(Capsules(caps[i].a[:, :, None], caps[i].b[:, :, None], caps[i].radius[:, None]),
                                           Capsules(caps[j].a[:, None], caps[j].b[:, None], caps[j].radius[None])))
            k, ci, cj = np.unravel_index(int(np.argmin(d)), d.shape)
            pairs.append(PairClearance(names[i], names[j], float(d[k, ci, cj]), int(k),
                                       (bodies[i].capsules.names[ci], bodies[j].capsules.names[cj])))
    obj = collision.object_box(T_w_o)
    boxes, floors = collision.boxes(), collision.halfspaces()
    box_names = [o.name for o in collision.obstacles if o.kind == "box"]
    floor_names = [o.name for o in collision.obstacles if o.kind == "floor"]
    for i, (b, c) in enumerate(zip(bodies, caps)):
        keep = ~np.asarray(b.capsules.holds)
        if obj is not None and keep.any():
            d = np.asarray(_cb(c, Boxes(obj.T_w_b[:, None], obj.half[:, None])))
            d = np.where(keep, d, np.inf)
            k, ci = np.unravel_index(int(np.argmin(d)), d.shape)
            objs.append(PairClearance(names[i], "object", float(d[k, ci]), int(k), (b.capsules.names[ci], "object")))
        cands = []
        if len(box_names):
            d = np.asarray(_cb(Capsules(c.a[..., None, :], c.b[..., None, :], c.radius[:, None]), boxes))
            cands.append((d, box_names))
        moving = np.array([f != BASE_FRAME for f in b.capsules.frame])
        if len(floor_names) and moving.any():
            d = np.asarray(_ch(Capsules(c.a[..., None, :], c.b[..., None, :], c.radius[:, None]), floors))
            cands.append((np.where(moving[:, None], d, np.inf), floor_names))
        if cands:
            best = min(cands, key=lambda dn: float(dn[0].min()))
            d, nm = best
            k, ci, o = np.unravel_index(int(np.argmin(d)), d.shape)
            scenes.append(PairClearance(names[i], nm[o], float(d[k, ci, o]), int(k), (b.capsules.names[ci], nm[o])))
    return ClearanceSummary(tuple(pairs), tuple(objs), tuple(scenes), float(collision.margin_m))
