"""A cheap clearance term for the GA (beyond the thesis): keeps obviously colliding designs
out before the IK check's exact capsule check (:mod:`jaxsoft.placement.clearance`).

Inside the GA there are no joint paths, only bases and tip targets, so each arm is
represented by what it occupies whatever its joints do, plus a coarse reach:

- its *bodies* (:func:`body_capsules`): a capsule enclosing each geometry fixed to the
  base (a pedestal, a torso) and a vertical capsule holding those moving with the first joint only, swept
  about that joint's axis (a soft arm's first link);
- its *coarse arm* at each pose: a capsule from the top of its first-joint body (the
  shoulder) to the tip target of that pose, of the arm's median link radius.

The term is ``-weight`` times the sum of the shortfalls [m] below ``margin_m`` of the
clearances: body to body of different arms; body to every box obstacle; at every pose,
each coarse arm to every box obstacle and to the other arms' bodies, and each tip target
(a ball of the tip link's radius) to every floor.
The coarse arms and tips are checked at ``max_poses`` evenly spaced poses of the path (default
6; the ends included): the term's cost grows with them. A design with no shortfall scores 0, so the term changes nothing where arms are clear.
Coupled (arm pairs), so the IK check ranks a moved arm with the whole term.

The arms' geometry and the task's obstacles are filled in by :meth:`Clearance.for_task`
(the pipeline does it when it builds the objective); in a config only the weight and
margin are given::

    [[terms]]
    kind = "clearance"
    weight = 1000.0     # score per metre of shortfall (Algorithm 5 scores <= 1 per pose and arm)
    margin_m = 0.02
    max_poses = 6       # poses at which the coarse arms are checked
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import jax.numpy as jnp
import numpy as np

from jaxsoft.collision.arm_model import BASE_FRAME, _cover
from jaxsoft.collision.distance import capsule_box, capsule_capsule
from jaxsoft.collision.shapes import Boxes, Capsules
from jaxsoft.placement.terms.base import DesignTerm

_BOUND = ("bodies", "arm_radius", "tip_radius", "boxes", "floors")  # filled in by for_task, not config fields


def body_capsules(capsules, robot) -> tuple[tuple[float, ...], ...]:
    """Capsules (ax, ay, az, bx, by, bz, r) in the base frame [m] holding what of the arm
    stays put whatever its joints do: one per geometry fixed to the base (a pedestal, a
    torso: a mesh's grid of capsules enclosed in one along its principal axis), and one
    vertical capsule holding those moving with the first joint only,
    swept about its axis (a tilted axis: a ball about the joint's origin), last."""
    frame = np.asarray(capsules.frame)
    a, b, rad = (np.asarray(v, float) for v in (capsules.a, capsules.b, capsules.radius))
    out = []
    groups: dict[str, list[int]] = {}  # one geometry of the model (a mesh's grid of capsules) per group
    for i in np.nonzero(frame == BASE_FRAME)[0]:
        groups.setdefault(capsules.names[i].split("[")[0], []).append(i)
    for g in groups.values():
        if len(g) == 1:
            out.append(tuple(float(v) for v in (*a[g[0]], *b[g[0]], rad[g[0]])))
            continue
        # The capsule along the group's principal axis enclosing its capsules' ends and their
        # balls (sampled at six points each).
        ends, rr = np.concatenate([a[g], b[g]]), np.concatenate([rad[g], rad[g]])
        pts = (ends[:, None] + rr[:, None, None] * np.concatenate([np.eye(3), -np.eye(3), np.zeros((1, 3))])[None])
        pts = pts.reshape(-1, 3)
        c = pts.mean(0)
        u = np.linalg.svd(pts - c, full_matrices=False)[2][0]
        p0, p1, r = _cover(pts, c, u)
        out.append((*(float(v) for v in p0), *(float(v) for v in p1), float(r)))
    first = frame == 0
    if first.any():
        T0 = np.asarray(robot.T_prev_joint[0], float)
        c = T0[:3, 3]
        axis = T0[:3, :3] @ np.asarray(robot.axis[0], float)
        ends = np.concatenate([a[first], b[first]]) @ T0[:3, :3].T + c
        rr = np.concatenate([rad[first], rad[first]])
        if np.linalg.norm(np.cross(axis, [0.0, 0.0, 1.0])) < 1e-6 and not robot.prismatic[0]:
            r = float((np.linalg.norm(ends[:, :2] - c[:2], axis=1) + rr).max())
            lo, hi = float((ends[:, 2] - rr).min()), float((ends[:, 2] + rr).max())
            half = max(0.5 * (hi - lo) - r, 0.0)
            mid = 0.5 * (lo + hi)
            out.append((float(c[0]), float(c[1]), mid - half, float(c[0]), float(c[1]), mid + half, r))
        else:
            r = float((np.linalg.norm(ends - c, axis=1) + rr).max())
            out.append((*(float(v) for v in c), *(float(v) for v in c), r))
    return tuple(out)


def arm_geometry(capsules, robot) -> tuple[tuple, float, float]:
    """(body capsules (:func:`body_capsules`), median link radius, tip link radius) [m]."""
    r = np.asarray(capsules.radius, float)
    moving = np.array([f >= 0 for f in capsules.frame])
    holding = np.asarray(capsules.holds, bool)
    links = r[moving & ~holding] if (moving & ~holding).any() else r
    tip = r[holding].max() if holding.any() else float(r.min())
    return body_capsules(capsules, robot), float(np.median(links)), float(tip)


@dataclass(frozen=True)
class Clearance(DesignTerm):
    """``-weight`` times the clearance shortfalls below ``margin_m`` (module docstring)."""

    weight: float = 1000.0
    margin_m: float = 0.0
    max_poses: int = 6  # the coarse arms are checked at this many poses of the path at most (evenly spaced)
    # Filled in by for_task (hashable tuples): per arm its body capsules ((ax, ay, az, bx, by,
    # bz, r) in the base frame, ...) and radii; boxes ((16 floats of T_w_b, 3 half sizes), ...); floors (z, ...).
    bodies: tuple = ()
    arm_radius: tuple = ()
    tip_radius: tuple = ()
    boxes: tuple = ()
    floors: tuple = ()
    kind = "clearance"
    separable = False

    def __post_init__(self):
        if not self.weight >= 0 or not self.margin_m >= 0:
            raise ValueError(f"weight and margin_m must be >= 0, got {self.weight}, {self.margin_m}")
        if isinstance(self.max_poses, bool) or not isinstance(self.max_poses, int) or self.max_poses < 2:
            raise ValueError(f"max_poses must be an integer >= 2, got {self.max_poses!r}")

    @classmethod
    def from_config(cls, d: dict, source: str = "<dict>", prefix: str = "terms[0]."):
        from jaxsoft.errors import ConfigError

        for k in _BOUND:
            if k in d:
                raise ConfigError(source, prefix + k, "unknown field of term 'clearance': expected one of margin_m, "
                                                      "max_poses, weight (the arms' geometry comes from the task)")
        return super().from_config(d, source, prefix)

    def to_config(self) -> dict:
        return {"kind": self.kind, "weight": self.weight, "margin_m": self.margin_m, "max_poses": self.max_poses}

    def for_task(self, task) -> "Clearance":
        """The term with the task's arms' geometry and obstacles filled in."""
        from jaxsoft.collision import arm_capsules

        geo = []
        for a in task.arms:
            robot = a.load_robot()
            geo.append(arm_geometry(arm_capsules(robot, a.robot), robot))
        col = task.collision
        b = col.boxes()
        boxes = tuple((tuple(float(v) for v in np.asarray(T).ravel()), tuple(float(v) for v in h))
                      for T, h in zip(np.asarray(b.T_w_b), np.asarray(b.half)))
        floors = tuple(float(o.z_m) for o in col.obstacles if o.kind == "floor")
        return dataclasses.replace(self, bodies=tuple(g[0] for g in geo), arm_radius=tuple(g[1] for g in geo),
                                   tip_radius=tuple(g[2] for g in geo), boxes=boxes, floors=floors)

    def values(self, design):
        if not self.bodies:
            raise ValueError("the clearance term has no geometry: build the objective with place() / "
                             "build_objective (they call Clearance.for_task)")
        P, A = design.base_vars.shape[:2]
        dtype = design.R_w_a.dtype
        owner = np.array([i for i, bs in enumerate(self.bodies) for _ in bs])
        bod = np.array([b for bs in self.bodies for b in bs], float).reshape(-1, 7)  # (N, 7)
        r_b = jnp.asarray(bod[:, 6], dtype)
        p_w_a = design.base_vars[..., :3][:, owner]  # (P, N, 3)
        R = design.R_w_a[:, owner]  # (P, N, 3, 3)

        def at(local):  # points (N, 3) in their arm's base frame -> world (P, N, 3)
            return p_w_a + jnp.einsum("pnij,nj->pni", R, jnp.asarray(local, dtype))

        lo, hi = at(bod[:, :3]), at(bod[:, 3:6])
        # The shoulder: the top of each arm's last body (the first joint's), in the world (P, A, 3).
        last = np.array([np.nonzero(owner == i)[0][-1] for i in range(A)])
        top = bod[:, 3:6] + np.array([0.0, 0.0, 1.0]) * bod[:, 6:7]
        shoulder = at(top)[:, last]
        tips = design.p_w_e if design.p_w_e.ndim == 4 else jnp.broadcast_to(design.p_w_e, (P,) + design.p_w_e.shape)
        K = tips.shape[-2]
        if K > self.max_poses:  # the coarse arms at a few poses: the term's cost grows with them
            tips = tips[..., np.unique(np.linspace(0, K - 1, max(self.max_poses, 2)).round().astype(int)), :]
        coarse = Capsules(jnp.broadcast_to(shoulder[:, :, None], tips.shape), tips,
                          jnp.asarray(self.arm_radius, dtype)[:, None])  # (P, A, K)
        m = self.margin_m
        short = jnp.zeros((P,), dtype)
        iu, ju = np.triu_indices(len(owner), 1)
        pair = owner[iu] != owner[ju]
        if pair.any():  # bodies of different arms
            iu, ju = iu[pair], ju[pair]
            d = capsule_capsule(Capsules(lo[:, iu], hi[:, iu], r_b[iu]), Capsules(lo[:, ju], hi[:, ju], r_b[ju]))
            short += jnp.maximum(m - d, 0.0).sum(-1)
            # Each coarse arm against the other arms' bodies, at every pose: (P, A, K, N).
            d = capsule_capsule(Capsules(coarse.a[..., None, :], coarse.b[..., None, :], coarse.radius[..., None]),
                                Capsules(lo[:, None, None], hi[:, None, None], r_b))
            other = np.arange(A)[:, None, None] != owner  # (A, 1, N)
            short += jnp.where(other, jnp.maximum(m - d, 0.0), 0.0).sum((-3, -2, -1))
        if self.boxes:
            boxes = Boxes(jnp.asarray(np.array([b[0] for b in self.boxes]).reshape(-1, 4, 4), dtype),
                          jnp.asarray(np.array([b[1] for b in self.boxes]), dtype))
            d = capsule_box(Capsules(lo[..., None, :], hi[..., None, :], r_b[:, None]), boxes)  # (P, N, B)
            short += jnp.maximum(m - d, 0.0).sum((-2, -1))
            d = capsule_box(Capsules(coarse.a[..., None, :], coarse.b[..., None, :], coarse.radius[..., None]),
                            boxes)  # (P, A, K, B)
            short += jnp.maximum(m - d, 0.0).sum((-3, -2, -1))
        if self.floors:
            z = jnp.asarray(self.floors, dtype)
            d = tips[..., 2:3] - z - jnp.asarray(self.tip_radius, dtype)[:, None, None]  # (P, A, K, H)
            short += jnp.maximum(m - d, 0.0).sum((-3, -2, -1))
        return -self.weight * short
