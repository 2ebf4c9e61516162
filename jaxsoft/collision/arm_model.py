"""Collision models of arms: capsules fixed to the chain's frames.

An :class:`ArmCapsules` lists capsules, each fixed to one frame of the arm's chain (the
base, a joint's frame after its motion, or the tip, as
:func:`jaxsoft.kinematics.joint_frames` gives them); :func:`posed_capsules` places them
for joint configurations and base poses. Where the capsules come from
(:func:`arm_capsules` picks):

- a soft arm (robot file with ``[geometry] link_radius_m``): each inflated link as a
  capsule from its joint to the next, of the link's real radius;
- a URDF with collision geometry (Baxter, from example-robot-data): Pinocchio's collision
  model of the chain's bodies and of the bodies fixed to the base (cylinders, capsules
  and spheres exactly; boxes and meshes by enclosing capsules along their longest
  principal axis, one per cell of a small grid over the cross-section); side branches off the base (Baxter's other
  arm, its head) are left out;
- anything else: fitted from the model, a capsule from each joint to the next, its
  radius that of a solid cylinder with the link's smallest principal inertia
  (``r = sqrt(2 I_min / m)``, clipped to [2, 15] cm).

Capsules on the chain's last joint (and the tip) hold the object: :attr:`ArmCapsules.holds`
marks them, and the arm-object check leaves them out.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.collision.shapes import Capsules
from jaxsoft.compile_cache import cached_jit
from jaxsoft.robot.model import Robot, register_dataclass

log = logging.getLogger(__name__)

BASE_FRAME = -1  # a capsule fixed to the arm's base (it does not move with any joint)
FITTED_RADIUS_M = (0.02, 0.15)  # clip range of fitted link radii


@dataclass(frozen=True)
class ArmCapsules:
    """One arm's capsules. Leaves: a, b (C, 3) ends in their frame [m], radius (C,) [m].
    Static: frame (C,) ints (:data:`BASE_FRAME`, a joint index 0..n-1, or n = the tip),
    names (C,), holds (C,) bools (holds the object: left out of the arm-object check),
    source (where the model came from, for reports)."""

    a: jax.Array
    b: jax.Array
    radius: jax.Array
    frame: tuple = field(metadata=dict(static=True), default=())
    names: tuple = field(metadata=dict(static=True), default=())
    holds: tuple = field(metadata=dict(static=True), default=())
    source: str = field(metadata=dict(static=True), default="")

    @property
    def n(self) -> int:
        return len(self.frame)

    def swept_cylinder(self, robot: Robot) -> tuple[float, float, float]:
        """(radius, z_lo, z_hi) [m] of a vertical cylinder about the base's z axis (in the
        base frame) that holds the capsules fixed to the base and those moving with the
        first joint only, for every value of that joint: whatever the other joints do,
        this much of the arm stays there. (A tilted first axis: a sphere about the
        joint's origin bounds those capsules instead.)"""
        T0 = np.asarray(robot.T_prev_joint[0], float)
        c = T0[:3, 3]
        axis = T0[:3, :3] @ np.asarray(robot.axis[0], float)
        vertical = bool(np.linalg.norm(np.cross(axis, [0.0, 0.0, 1.0])) < 1e-6) and not robot.prismatic[0]
        r, lo, hi = 0.0, np.inf, -np.inf
        for i, f in enumerate(self.frame):
            if f not in (BASE_FRAME, 0):
                continue
            rad = float(self.radius[i])
            for end in (np.asarray(self.a[i], float), np.asarray(self.b[i], float)):
                if f == BASE_FRAME:
                    r, lo, hi = max(r, np.hypot(*end[:2]) + rad), min(lo, end[2] - rad), max(hi, end[2] + rad)
                    continue
                p = T0[:3, :3] @ end + c
                if vertical:  # turning about a vertical axis keeps the distance from it and the height
                    r = max(r, np.hypot(*c[:2]) + np.hypot(*(p[:2] - c[:2])) + rad)
                    lo, hi = min(lo, p[2] - rad), max(hi, p[2] + rad)
                else:
                    ext = np.linalg.norm(p - c) + rad
                    r, lo, hi = max(r, np.hypot(*c[:2]) + ext), min(lo, c[2] - ext), max(hi, c[2] + ext)
        if not np.isfinite(lo):
            lo = hi = 0.0
        return float(r), float(lo), float(hi)


register_dataclass(ArmCapsules)


def make_arm_capsules(a, b, radius, frame, names, n_joints: int, source: str) -> ArmCapsules:
    frame = tuple(int(f) for f in frame)
    holds = tuple(f >= n_joints - 1 for f in frame)
    return ArmCapsules(np.asarray(a, np.float32).reshape(-1, 3), np.asarray(b, np.float32).reshape(-1, 3),
                       np.asarray(radius, np.float32).reshape(-1), frame, tuple(names), holds, source)


def chain_capsules(robot: Robot, radius, source: str = "chain") -> ArmCapsules:
    """A capsule per joint, from its origin to the next joint's (the last to the tip), in
    the joint's frame; ``radius`` () or (n,) [m]."""
    n = robot.n_joints
    T = np.asarray(robot.T_prev_joint, float)
    ends = [T[i + 1, :3, 3] for i in range(n - 1)] + [np.asarray(robot.T_last_tip, float)[:3, 3]]
    r = np.broadcast_to(np.asarray(radius, float), (n,))
    return make_arm_capsules(np.zeros((n, 3)), np.stack(ends), r, range(n), [f"link{i + 1}" for i in range(n)],
                             n, source)


def fitted_radii(robot: Robot) -> np.ndarray:
    """(n,) link radii [m] from the links' inertias: a solid cylinder of mass m has axial
    moment m r^2 / 2, so r = sqrt(2 I_min / m), clipped to :data:`FITTED_RADIUS_M`."""
    m = np.maximum(np.asarray(robot.mass, float), 1e-9)
    i_min = np.linalg.eigvalsh(np.asarray(robot.inertia, float))[:, 0]
    return np.clip(np.sqrt(2.0 * np.maximum(i_min, 0.0) / m), *FITTED_RADIUS_M)


def soft_arm_capsules(robot: Robot, link_radius_m, source: str) -> ArmCapsules:
    """The inflated links of a soft arm as capsules of their real radius (n,) [m]."""
    r = np.asarray(link_radius_m, float)
    if r.shape != (robot.n_joints,):
        # A chain other than the file's (another tip): the links of its joints, j1..jn named.
        r = r[[int(j[1:]) - 1 for j in robot.joint_names]]
    return chain_capsules(robot, r, source)


# --------------------------------------------------------------- URDF collision geometry

MESH_CAPSULE_RADIUS_M = 0.15  # a mesh or box is covered by capsules of about this radius at most
_MAX_CELLS = 4  # per cross-section axis
_SAMPLE_STEP_M = 0.02  # surface samples of meshes and boxes


def _cover(pts: np.ndarray, c: np.ndarray, u: np.ndarray):
    """The capsule (a, b, r) along direction u through c that encloses points (N, 3) with
    the smallest radius, its ends pulled in as far as the points allow."""
    t = (pts - c) @ u
    d = np.linalg.norm((pts - c) - t[:, None] * u, axis=1)
    r = float(d.max())
    slack = np.sqrt(np.maximum(r * r - d * d, 0.0))
    lo, hi = float((t + slack).min()), float((t - slack).max())
    if lo > hi:
        lo = hi = 0.5 * (lo + hi)
    return c + lo * u, c + hi * u, r


def capsules_of_points(pts: np.ndarray, max_radius: float = MESH_CAPSULE_RADIUS_M) -> list:
    """Capsules [(a, b, r), ...] covering surface points (N, 3): along the points' longest
    principal axis, one per cell of a grid over the cross-section (at most 4 x 4 cells,
    sized so the capsules' radii stay near ``max_radius``), each enclosing its cell's points."""
    c = pts.mean(0)
    _, _, vt = np.linalg.svd(pts - c, full_matrices=False)
    ext = np.ptp((pts - c) @ vt.T, axis=0)
    order = np.argsort(-ext)
    u, v, w = vt[order[0]], vt[order[1]], vt[order[2]]
    sv, sw = (pts - c) @ v, (pts - c) @ w
    nv = int(min(_MAX_CELLS, max(1, np.ceil(np.ptp(sv) / (np.sqrt(2) * max_radius)))))
    nw = int(min(_MAX_CELLS, max(1, np.ceil(np.ptp(sw) / (np.sqrt(2) * max_radius)))))
    iv = np.minimum(((sv - sv.min()) / max(np.ptp(sv), 1e-12) * nv).astype(int), nv - 1)
    iw = np.minimum(((sw - sw.min()) / max(np.ptp(sw), 1e-12) * nw).astype(int), nw - 1)
    out = []
    for a in range(nv):
        for b in range(nw):
            cell = pts[(iv == a) & (iw == b)]
            if len(cell):
                cc = c + v * (sv.min() + (a + 0.5) * np.ptp(sv) / nv) + w * (sw.min() + (b + 0.5) * np.ptp(sw) / nw)
                out.append(_cover(cell, cc, u))
    return out


def _triangle_samples(V: np.ndarray, F: np.ndarray, step: float = _SAMPLE_STEP_M) -> np.ndarray:
    """Points on triangles (vertices V (N, 3), faces F (M, 3)) no further than ~step apart."""
    out = [V]
    for f in F:
        p0, p1, p2 = V[f]
        n = int(np.ceil(max(np.linalg.norm(p1 - p0), np.linalg.norm(p2 - p0), np.linalg.norm(p2 - p1)) / step))
        if n < 2:
            continue
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = i + j <= n
        s, t = i[keep] / n, j[keep] / n
        out.append(p0 + s[:, None] * (p1 - p0) + t[:, None] * (p2 - p0))
    return np.concatenate(out)


def _box_samples(half, step: float = _SAMPLE_STEP_M) -> np.ndarray:
    """Points on a box's surface, no further than ~step apart."""
    half = np.asarray(half, float)
    axes = [np.linspace(-h, h, max(2, int(np.ceil(2 * h / step)) + 1)) for h in half]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    on = np.any(np.isclose(np.abs(g), half), axis=1)
    return g[on]


def geometry_capsules(geometry) -> list | None:
    """[(a, b, r), ...] in the geometry's own frame of a coal shape, or None for an unknown shape."""
    kind = type(geometry).__name__
    if kind in ("Cylinder", "Capsule"):
        h = float(geometry.halfLength)
        return [(np.array([0.0, 0.0, -h]), np.array([0.0, 0.0, h]), float(geometry.radius))]
    if kind == "Sphere":
        return [(np.zeros(3), np.zeros(3), float(geometry.radius))]
    if kind == "Box":
        return capsules_of_points(_box_samples(geometry.halfSide))
    if hasattr(geometry, "vertices") and getattr(geometry, "num_vertices", 0):
        V = np.asarray(geometry.vertices(), float)
        F = np.array([[int(t[0]), int(t[1]), int(t[2])] for t in (geometry.tri_indices(k)
                                                                  for k in range(geometry.num_tris))], int)
        return capsules_of_points(_triangle_samples(V, F.reshape(-1, 3)))
    return None


def urdf_capsules(robot: Robot, urdf: str | Path) -> ArmCapsules | None:
    """The collision geometry of a URDF chain (module docstring), or None when the file
    has none for the chain's bodies."""
    import pinocchio as pin

    from jaxsoft.robot.urdf import _quiet_native_stderr, chain_joint_ids, link_frame, pin_model_from_urdf

    urdf = str(urdf)
    model = pin_model_from_urdf(urdf)
    try:
        with _quiet_native_stderr():
            geom = pin.buildGeomFromUrdf(model, urdf, pin.GeometryType.COLLISION,
                                         package_dirs=[str(p) for p in Path(urdf).resolve().parents])
    except Exception as exc:  # a mesh that cannot be loaded: no URDF geometry, fit the links instead
        log.warning("%s: cannot load its collision geometry (%s); fitting capsules to the links", urdf, exc)
        return None
    chain = chain_joint_ids(model, robot.base_link, robot.tip_link, urdf)
    base_joint = link_frame(model, robot.base_link).parentJoint
    lock = [j for j in range(1, model.njoints) if j not in chain]
    red, rgeom = pin.buildReducedModel(model, geom, lock, pin.neutral(model)) if lock else (model, geom)
    T_base_inv = link_frame(red, robot.base_link).placement.inverse()
    a, b, r, frame, names = [], [], [], [], []
    for g0, g in zip(geom.geometryObjects, rgeom.geometryObjects):
        j = g0.parentJoint
        while j not in chain and j != base_joint and j != 0:
            j = model.parents[j]
        if j not in chain and g0.parentJoint != base_joint:
            continue  # a side branch off the base (another arm, a head): not this arm's
        caps = geometry_capsules(g.geometry)
        if caps is None:
            log.warning("%s: collision geometry %r of type %s is not supported; left out", urdf, g.name,
                        type(g.geometry).__name__)
            continue
        placement = g.placement if g.parentJoint else T_base_inv * g.placement
        M = placement.homogeneous
        for k, (ca, cb, cr) in enumerate(caps):
            if cr < 0.005 and np.allclose(ca, cb):
                continue  # the millimetre placeholder spheres some URDFs give massless links
            a.append(M[:3, :3] @ ca + M[:3, 3])
            b.append(M[:3, :3] @ cb + M[:3, 3])
            r.append(cr)
            frame.append(g.parentJoint - 1 if g.parentJoint else BASE_FRAME)
            names.append(g.name if len(caps) == 1 else f"{g.name}[{k}]")
    if not any(f != BASE_FRAME for f in frame):
        return None
    return make_arm_capsules(a, b, r, frame, names, robot.n_joints, f"{urdf} (collision geometry)")


_CACHE: dict = {}


def arm_capsules(robot: Robot, robot_name: str | None = None) -> ArmCapsules:
    """The collision model of an arm (module docstring: soft arm, URDF geometry, or fitted).

    ``robot_name``: the name it was loaded by (a shipped robot, a URDF path or name);
    default ``robot.name``.
    """
    name = robot_name or robot.name
    key = (name, robot.fingerprint())
    if key not in _CACHE:  # a mesh fit takes a second or two: once per robot and process
        _CACHE[key] = _arm_capsules(robot, name)
    return _CACHE[key]


def _arm_capsules(robot: Robot, name: str) -> ArmCapsules:
    from jaxsoft.robot.registry import robot_settings

    geometry, path = robot_settings(name, "geometry")
    if geometry is not None and "link_radius_m" in geometry:
        return soft_arm_capsules(robot, geometry["link_radius_m"], f"{path} [geometry] link_radius_m")
    urdf = _urdf_file(robot, name)
    if urdf is not None:
        caps = urdf_capsules(robot, urdf)
        if caps is not None:
            return caps
    return chain_capsules(robot, fitted_radii(robot), "fitted to the links (inertia radii)")


def _urdf_file(robot: Robot, name: str) -> Path | None:
    from jaxsoft.errors import ModelFileError
    from jaxsoft.robot.registry import robot_path

    if robot.source.endswith(".urdf") and Path(robot.source).is_file():
        return Path(robot.source)
    try:
        return robot_path(name)
    except ModelFileError:
        return None


def posed_capsules(model: ArmCapsules, robot: Robot, T_w_a, q) -> Capsules:
    """The arm's capsules in the world: T_w_a (..., 4, 4) base poses, q (..., n) joint
    configurations (broadcast) -> Capsules with a, b (..., C, 3), radius (C,)."""
    from jaxsoft.kinematics import joint_frames

    q = jnp.asarray(q)
    frames = joint_frames(robot, q)  # (..., n+1, 4, 4): joints, then the tip
    eye = jnp.broadcast_to(jnp.eye(4, dtype=frames.dtype), frames.shape[:-3] + (1, 4, 4))
    frames = jnp.concatenate([eye, frames], -3)  # index f + 1: the base first
    T = frames[..., np.asarray(model.frame) + 1, :, :]  # (..., C, 4, 4)
    T = jnp.asarray(T_w_a, frames.dtype)[..., None, :, :] @ T
    local = Capsules(jnp.asarray(model.a, frames.dtype), jnp.asarray(model.b, frames.dtype), model.radius)
    return local.transformed(T)


# posed_capsules as one program per robot and shape, traced once per machine
# (compile_cache.cached_jit): eager, each call compiled a dozen small programs
posed_capsules_jit = cached_jit(posed_capsules)
