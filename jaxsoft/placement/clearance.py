"""Collisions in the IK check and in verification (beyond the thesis): the arms' joint
paths checked for arm-arm, arm-object and arm-scene contact at every pose, as per-pose
criteria (:mod:`jaxsoft.placement.criteria`), so that a pose in contact is missed like an
unreached one and a colliding design is refined like one that misses a pose.

Contact couples the arms, and the IK check refines one arm at a time (in task order, each
from the design the previous ones left). :class:`ClearanceCheck` therefore gives arm ``i``
criteria against what is already decided: the scene's obstacles, the object's box along
the path, and the *accepted* joint paths of the arms checked before it (their bases and
configurations pose by pose). A candidate base of arm ``i`` is thus judged against the
others' paths as they will be, and the first arm in task order keeps its base when two
arms would touch (the later one moves). Verification knows every arm's path and checks
each arm against all the others.

Each criterion computes, in one jitted program per shape, the signed capsule distances
(:mod:`jaxsoft.collision.distance`) of the arm's capsules posed along its candidate paths
(batched over candidate bases and poses) to one thing: ``clearance to 'kaa'`` (another
arm), ``clearance to the object``, ``clearance to the scene``; a pose passes when its
clearance is at least the task's ``[collision] margin_m``. :meth:`ClearanceCheck.summary`
reports one design's smallest clearance per arm pair and per arm against the object and
the scene (:class:`jaxsoft.collision.ClearanceSummary`).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.collision import (ArmBody, Boxes, Capsules, ClearanceSummary, CollisionSettings, HalfSpaces,
                               arm_capsules, capsule_box, capsule_capsule, capsule_halfspace, clearance_summary,
                               posed_capsules)
from jaxsoft.collision.arm_model import BASE_FRAME, posed_capsules_jit
from jaxsoft.compile_cache import cached_jit
from jaxsoft.ik import batch_bucket
from jaxsoft.placement.criteria import PoseCriterion


ROW_BUCKET = 16  # bases per call of _clearance are padded to at least this many (as the IK check's designs)


# traced once per machine (compile_cache.cached_jit): it was traced in every process, 0.1-0.3 s each
@cached_jit(static_argnames=("kind", "keep"))
def _clearance(model, robot, T_w_a, q, target, *, kind: str, keep: tuple):
    """(..., K) smallest signed distance [m] of the arm's capsules (those with ``keep``)
    posed at bases T_w_a (..., 4, 4) and configurations q (..., K, n) to ``target``: another
    arm's posed capsules (a, b (K, C', 3)), the object's boxes (K,) or the scene (boxes (B,),
    half-spaces (H,))."""
    caps = posed_capsules(model, robot, T_w_a[..., None, :, :], q)  # a, b (..., K, C, 3)
    keep = np.asarray(keep)
    a, b, r = caps.a[..., keep, :], caps.b[..., keep, :], jnp.asarray(caps.radius)[keep]
    if kind == "arm":
        d = capsule_capsule(Capsules(a[..., :, None, :], b[..., :, None, :], r[:, None]),
                            Capsules(target.a[:, None], target.b[:, None], target.radius[None]))
        return d.min((-2, -1))
    if kind == "object":
        box = Boxes(target.T_w_b[:, None], target.half[:, None])  # (K, 1): one box per pose
        return capsule_box(Capsules(a, b, r), box).min(-1)
    boxes, floors, moving = target
    out = jnp.full(a.shape[:-2], jnp.inf, a.dtype)
    if boxes.half.shape[0]:
        out = jnp.minimum(out, capsule_box(Capsules(a[..., None, :], b[..., None, :], r[:, None]), boxes).min((-2, -1)))
    if floors.offset.shape[0]:
        d = capsule_halfspace(Capsules(a[..., None, :], b[..., None, :], r[:, None]), floors).min(-1)
        out = jnp.minimum(out, jnp.where(jnp.asarray(moving), d, jnp.inf).min(-1))
    return out


class Clearance(PoseCriterion):
    """One arm's clearance at each pose to one thing (module docstring): ``kind`` "arm"
    (target: the other arm's capsules posed along its path, a, b (K, C', 3)), "object"
    (the object's boxes (K,)) or "scene" ((boxes, half-spaces, moving mask)); passes where
    the clearance is at least ``margin`` [m]. ``name``: "clearance to ...", what the IK
    check and verify report the poses under."""

    def __init__(self, body: ArmBody, kind: str, target, label: str, margin: float, keep: tuple):
        self.body, self.kind, self.target, self.margin, self.keep = body, kind, target, float(margin), keep
        self.label = label
        self.name = f"clearance to {label}"

    def clearance(self, robot, q, T_w_a) -> np.ndarray:
        """(..., K) signed clearance [m] of configurations q (..., K, n) from bases T_w_a (..., 4, 4)."""
        q = np.asarray(q, np.float32)
        batch, (K, n) = q.shape[:-2], q.shape[-2:]
        T = np.broadcast_to(np.asarray(T_w_a, np.float32), batch + (4, 4)).reshape(-1, 4, 4)
        q = q.reshape(-1, K, n)
        C = len(q)  # the bases padded to a bucket (copies of the last): one program per bucket and K
        pad = max(ROW_BUCKET, batch_bucket(C)) - C
        T, q = (np.concatenate([a, np.repeat(a[-1:], pad, 0)]) for a in (T, q))
        d = _clearance(self.body.capsules, robot, jax.device_put(T), jax.device_put(q), self.target, kind=self.kind,
                       keep=self.keep)
        return np.asarray(d)[:C].reshape(batch + (K,))

    def passes(self, robot, tracking, T_w_a):
        return self.clearance(robot, tracking.q, T_w_a) >= self.margin

    def on_poses(self, poses) -> "Clearance":
        """The criterion for a subset of the poses (indices; the IK check's quick check of a set)."""
        p = np.asarray(poses)
        if self.kind == "scene":
            return self
        t = self.target
        target = Capsules(t.a[p], t.b[p], t.radius) if self.kind == "arm" else Boxes(t.T_w_b[p], t.half[p])
        return Clearance(self.body, self.kind, target, self.label, self.margin, self.keep)


class ClearanceCheck:
    """The collision criteria and clearance report of a task's arms (module docstring).

    ``names``: the arms' names; ``bodies``: their :class:`ArmBody` (robot and capsules);
    ``T_w_o`` (K, 4, 4) the object poses; ``collision``: obstacles, the object's box, margin.
    """

    def __init__(self, names, bodies, T_w_o, collision: CollisionSettings):
        self.names, self.bodies, self.collision = tuple(names), list(bodies), collision
        self.T_w_o = np.asarray(T_w_o, np.float64)

    @classmethod
    def of_arms(cls, arms, T_w_o, collision: CollisionSettings | None, robots=None) -> "ClearanceCheck | None":
        """For arms with ``name``, ``robot`` and ``load_robot()`` (task arms or placed arms);
        None when there is nothing to collide with (one arm, no obstacle, no object box)."""
        collision = collision or CollisionSettings()
        if len(arms) < 2 and not collision.obstacles and not collision.has_object:
            return None
        robots = robots or [a.load_robot() for a in arms]
        bodies = [ArmBody(r, arm_capsules(r, a.robot)) for a, r in zip(arms, robots)]
        return cls([a.name for a in arms], bodies, T_w_o, collision)

    @classmethod
    def of_task(cls, task) -> "ClearanceCheck | None":
        return cls.of_arms(task.arms, task.object_poses, task.collision)

    def posed(self, i: int, T_w_a, q) -> Capsules:
        """Arm i's capsules along its path: a, b (K, C, 3), radius (C,), numpy."""
        c = posed_capsules_jit(self.bodies[i].capsules, self.bodies[i].robot,
                               jax.device_put(np.asarray(T_w_a, np.float32)), jax.device_put(np.asarray(q, np.float32)))
        return Capsules(np.asarray(c.a), np.asarray(c.b), np.asarray(c.radius))

    def criteria(self, i: int, others: dict) -> tuple[Clearance, ...]:
        """Arm i's criteria: against the scene and the object, and against each arm j in
        ``others`` ({j: (T_w_a (4, 4), q (K, n_j))}, the paths already decided)."""
        body, col = self.bodies[i], self.collision
        n = body.capsules.n
        everything = (True,) * n
        out = []
        for j, (T, q) in sorted(others.items()):
            if j != i:
                out.append(Clearance(body, "arm", self.posed(j, T, q), repr(self.names[j]), col.margin_m, everything))
        keep = tuple(not h for h in body.capsules.holds)
        if col.has_object and any(keep):
            out.append(Clearance(body, "object", col.object_box(self.T_w_o), "the object", col.margin_m, keep))
        boxes, floors = col.boxes(), col.halfspaces()
        moving = tuple(f != BASE_FRAME for f in body.capsules.frame)
        if boxes.half.shape[0] or (floors.offset.shape[0] and any(moving)):
            out.append(Clearance(body, "scene", (boxes, floors, np.asarray(moving)), "the scene", col.margin_m,
                                 everything))
        return tuple(out)

    def summary(self, T_w_a, qs) -> ClearanceSummary:
        """One design's clearances: T_w_a (A, 4, 4), qs per arm (K, n_i)."""
        return clearance_summary(self.bodies, self.names, T_w_a, qs, self.T_w_o, self.collision)


__all__ = ["Clearance", "ClearanceCheck"]
