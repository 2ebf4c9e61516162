"""The link geometry of an arm, to draw it at any joint configuration.

Two sources, chosen by what the robot's model has:

- a URDF with visual elements (Baxter from example-robot-data): Pinocchio parses the
  visual geometry model (meshes through assimp, boxes, cylinders, spheres) and places every
  piece by its own forward kinematics of the *whole* URDF, with the arm's chain joints set
  from ``q`` and every other joint at its neutral value (Baxter's other arm, head, grippers);
- anything else (the soft arms Kaa and King Louie, whose models are segments with mass
  properties only): one capsule per segment, from joint i's origin to joint i+1's (the
  last to the tip), posed by :func:`jaxsoft.joint_frames`. The radius is the segment's
  own, recovered from its thin-walled hollow-cylinder inertia (``I_xx = m r^2``, the mass
  model of ``jaxsoft.robot.soft_arm``), kept within 1-20 cm for other models.

Every pose is expressed in the arm's base frame ``a`` (the frame placement moves), so a
drawing is ``T_w_a @ pose``. Meshes are decimated by vertex clustering so the browser
stays interactive in software rendering.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

SOFT_ARM_COLOR = (236, 232, 222)  # off-white fabric
DEFAULT_MESH_COLOR = (170, 170, 175)
MIN_RADIUS_M, MAX_RADIUS_M = 0.01, 0.2  # capsule radii (a URDF's inertia may say anything)
CLUSTER_CELL_M = 0.006  # vertex-clustering cell of the decimation [m]
MESH_CACHE_VERSION = 1  # bump when the cached parts change meaning


@dataclass(frozen=True)
class Part:
    """One rigid piece: ``vertices`` (V, 3) float32 in its own frame, ``faces`` (F, 3)
    int32, ``color`` RGB 0-255."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    color: tuple


class ArmGeometry:
    """The parts of an arm and their poses in the base frame at a configuration."""

    def __init__(self, robot_name: str, parts: tuple, kind: str):
        self.robot_name, self.parts, self.kind = robot_name, parts, kind

    def part_poses(self, q) -> np.ndarray:
        """``T_a_part`` (M, 4, 4) of every part at the arm's configuration q (n,)."""
        raise NotImplementedError

    @property
    def n_triangles(self) -> int:
        return int(sum(len(p.faces) for p in self.parts))


# ---------------------------------------------------------------- capsules (soft arms)


def capsule_mesh(length: float, radius: float, n_around: int = 16, n_cap: int = 4):
    """A capsule along +x from 0 to ``length`` with hemispherical ends.

    Returns (vertices (V, 3) float32, faces (F, 3) int32), outward-facing triangles.
    """
    # Profile (x, r) from the tip of the start cap to the tip of the end cap.
    a = np.linspace(-np.pi / 2, 0.0, n_cap + 1)
    start = np.stack([radius * np.sin(a), radius * np.cos(a)], -1)
    end = np.stack([length + radius * np.sin(-a[::-1]), radius * np.cos(-a[::-1])], -1)
    prof = np.concatenate([start, end])
    th = np.linspace(0.0, 2 * np.pi, n_around, endpoint=False)
    ring = np.stack([np.cos(th), np.sin(th)], -1)
    rows = len(prof)
    v = np.empty((rows, n_around, 3))
    v[..., 0] = prof[:, :1]
    v[..., 1] = prof[:, 1:] * ring[None, :, 0]
    v[..., 2] = prof[:, 1:] * ring[None, :, 1]
    i = np.arange(rows - 1)[:, None] * n_around
    j = np.arange(n_around)[None, :]
    a0, a1 = i + j, i + (j + 1) % n_around
    b0, b1 = a0 + n_around, a1 + n_around
    faces = np.concatenate([np.stack([a0, b0, a1], -1).reshape(-1, 3), np.stack([a1, b0, b1], -1).reshape(-1, 3)])
    return v.reshape(-1, 3).astype(np.float32), faces.astype(np.int32)


def segment_radii(robot) -> np.ndarray:
    """Per segment, the radius of the thin-walled cylinder its inertia describes
    (``I_xx = m r^2``), within [1 cm, 20 cm] (n,) [m]."""
    mass = np.maximum(np.asarray(robot.mass, float), 1e-9)
    ixx = np.asarray(robot.inertia, float)[:, 0, 0]
    return np.clip(np.sqrt(np.maximum(ixx, 0.0) / mass), MIN_RADIUS_M, MAX_RADIUS_M)


class CapsuleGeometry(ArmGeometry):
    """One capsule per segment, in the segment's joint frame."""

    def __init__(self, robot, color=SOFT_ARM_COLOR):
        self.robot = robot
        offsets = np.concatenate([np.asarray(robot.T_prev_joint, float)[1:, :3, 3],
                                  np.asarray(robot.T_last_tip, float)[None, :3, 3]])
        parts = []
        self._align = []
        for i, (d, r) in enumerate(zip(offsets, segment_radii(robot))):
            length = float(np.linalg.norm(d))
            v, f = capsule_mesh(max(length, 1e-3), float(r))
            parts.append(Part(f"segment{i + 1}", v, f, color))
            self._align.append(_x_to(d))
        self._align = np.stack(self._align)
        super().__init__(robot.name, tuple(parts), "capsules")

    def part_poses(self, q) -> np.ndarray:
        from jaxsoft import joint_frames

        frames = np.asarray(joint_frames(self.robot, np.asarray(q, np.float32)), float)[:-1]
        return frames @ self._align


def _x_to(d) -> np.ndarray:
    """A rotation (as 4x4) taking +x to the direction of d (identity for d along +x or 0)."""
    T = np.eye(4)
    n = np.linalg.norm(d)
    if n < 1e-9:
        return T
    u = d / n
    x = np.array([1.0, 0.0, 0.0])
    c = float(x @ u)
    if c > 1 - 1e-12:
        return T
    if c < -1 + 1e-12:
        T[:3, :3] = np.diag([-1.0, -1.0, 1.0])
        return T
    from jaxsoft.geometry_np import so3_exp

    axis = np.cross(x, u)
    T[:3, :3] = so3_exp(axis / np.linalg.norm(axis) * np.arccos(np.clip(c, -1.0, 1.0)))
    return T


# ------------------------------------------------------------- URDF meshes (Pinocchio)


class MeshGeometry(ArmGeometry):
    """The URDF's visual geometry, posed by Pinocchio's kinematics of the whole model.

    Each part hangs off a joint of the full model at a fixed placement, so its pose is
    ``inv(T_w_base) oMi[joint] T_joint_part``; the geometry model (and its mesh files) is
    only needed once, to build the parts (:func:`mesh_parts`, cached on disk).
    """

    def __init__(self, robot, model, parts, joints, placements):
        import pinocchio as pin

        self.robot, self._model, self._data = robot, model, model.createData()
        self._joints = np.asarray(joints, int)  # parent joint id of each part
        self._placements = np.asarray(placements, float)  # (M, 4, 4) part in its joint's frame
        self._q0 = pin.neutral(model)
        # Where each chain joint sits in the full configuration vector.
        self._iq = []
        for name in robot.joint_names:
            if not model.existJointName(name):
                raise ValueError(f"joint {name!r} of {robot.name} is not in {robot.source}")
            self._iq.append(model.joints[model.getJointId(name)].idx_q)
        self._iq = np.asarray(self._iq, int)
        self._base_frame = model.getFrameId(robot.base_link)
        super().__init__(robot.name, tuple(parts), "meshes")

    def _kinematics(self, q):
        """Pinocchio's placements of the whole model at the chain's q; returns inv(T_w_base)."""
        import pinocchio as pin

        qf = self._q0.copy()
        qf[self._iq] = np.asarray(q, float)
        pin.forwardKinematics(self._model, self._data, qf)
        pin.updateFramePlacements(self._model, self._data)
        return np.linalg.inv(self._data.oMf[self._base_frame].homogeneous)

    def part_poses(self, q) -> np.ndarray:
        T_base_w = self._kinematics(q)
        oMi = np.stack([self._data.oMi[int(j)].homogeneous for j in self._joints])
        return T_base_w @ oMi @ self._placements

    def frame_pose(self, frame: str, q) -> np.ndarray:
        """T_a_f (4, 4) of any frame of the URDF (e.g. the tip link) at the chain's q."""
        T_base_w = self._kinematics(q)
        return T_base_w @ self._data.oMf[self._model.getFrameId(frame)].homogeneous


def _mesh_of(geometry):
    """(vertices, faces) of a coal geometry (mesh or primitive), or None if unsupported."""
    import trimesh

    kind = type(geometry).__name__
    if hasattr(geometry, "num_tris") and geometry.num_tris > 0:
        v = np.asarray(geometry.vertices(), np.float64)
        f = np.array([[t[0], t[1], t[2]] for t in (geometry.tri_indices(i) for i in range(geometry.num_tris))],
                     np.int64)
        return v, f
    if kind == "Box":
        m = trimesh.creation.box(extents=2.0 * np.asarray(geometry.halfSide))
    elif kind == "Cylinder":
        m = trimesh.creation.cylinder(radius=geometry.radius, height=2.0 * geometry.halfLength, sections=16)
    elif kind == "Sphere":
        m = trimesh.creation.icosphere(subdivisions=1, radius=geometry.radius)
    elif kind == "Capsule":
        m = trimesh.creation.capsule(height=2.0 * geometry.halfLength, radius=geometry.radius, count=[12, 12])
    else:
        return None
    return np.asarray(m.vertices), np.asarray(m.faces)


def cluster_decimate(vertices, faces, cell: float = CLUSTER_CELL_M):
    """Vertex-clustering decimation: vertices in one cube of side ``cell`` merge into their
    mean, triangles that collapse are dropped. (V, 3), (F, 3) -> (V', 3) float32, (F', 3) int32."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    if len(v) == 0 or len(f) == 0:
        return v.astype(np.float32), f.astype(np.int32)
    keys = np.floor(v / cell).astype(np.int64)
    _, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    n = int(inverse.max()) + 1
    counts = np.bincount(inverse, minlength=n)[:, None]
    merged = np.stack([np.bincount(inverse, v[:, k], minlength=n) for k in range(3)], -1) / counts
    nf = inverse[f]
    keep = (nf[:, 0] != nf[:, 1]) & (nf[:, 1] != nf[:, 2]) & (nf[:, 0] != nf[:, 2])
    return merged.astype(np.float32), nf[keep].astype(np.int32)


def _color(geom_object) -> tuple:
    c = np.asarray(geom_object.meshColor, float)[:3]
    if not np.all(np.isfinite(c)) or np.allclose(c, 0.9) or np.allclose(c, 0.0):
        return DEFAULT_MESH_COLOR
    return tuple(int(round(255 * min(max(x, 0.0), 1.0))) for x in c)


def mesh_parts(urdf: Path, model):
    """The visual parts of a URDF: (parts, parent joint names, placements (M, 4, 4) in those
    joints' frames), meshes decimated; None if it has none or assimp cannot read them."""
    import pinocchio as pin

    # package:// URIs resolve against the folders above the file (example-robot-data keeps
    # its robots under <share>/example-robot-data/robots/...).
    dirs = [str(p) for p in urdf.parents]
    try:
        geom = pin.buildGeomFromUrdf(model, str(urdf), pin.GeometryType.VISUAL, package_dirs=dirs)
    except Exception:  # a mesh that assimp cannot read: draw capsules instead
        return None
    parts, joints, placements = [], [], []
    for g in geom.geometryObjects:
        mesh = _mesh_of(g.geometry)
        if mesh is None:
            continue
        v, f = mesh
        v = v * np.asarray(g.meshScale, float)
        if len(f) > 200:
            v, f = cluster_decimate(v, f)
        if len(f) == 0:
            continue
        parts.append(Part(g.name, v.astype(np.float32), f.astype(np.int32), _color(g)))
        joints.append(model.names[g.parentJoint])
        placements.append(g.placement.homogeneous)
    if not parts:
        return None
    return parts, joints, np.stack(placements)


def _mesh_cache_file(urdf: Path) -> Path:
    """Where the decimated parts of a URDF are cached: beside the workspace tables, keyed by
    the file, its size and time, and the decimation cell."""
    import hashlib

    from jaxsoft.tables.store import cache_dir

    st = urdf.stat()
    key = f"{urdf.resolve()}|{st.st_size}|{st.st_mtime_ns}|{CLUSTER_CELL_M}|{MESH_CACHE_VERSION}"
    return cache_dir() / "planner-meshes" / f"{urdf.stem}-{hashlib.sha256(key.encode()).hexdigest()[:16]}.npz"


def _read_cached(path: Path):
    try:
        with np.load(path, allow_pickle=False) as z:
            names, joints = list(z["names"]), list(z["joints"])
            colors = z["colors"]
            parts = [Part(str(n), z[f"v{i}"], z[f"f{i}"], tuple(int(c) for c in colors[i])) for i, n in enumerate(names)]
            return parts, [str(j) for j in joints], z["placements"]
    except (OSError, KeyError, ValueError):  # missing or damaged: rebuild it
        return None


def _write_cached(path: Path, parts, joints, placements) -> None:
    from jaxsoft.files import atomic_path

    arrays = {"names": np.array([p.name for p in parts]), "joints": np.array(joints),
              "colors": np.array([p.color for p in parts], np.int32), "placements": placements}
    for i, p in enumerate(parts):
        arrays[f"v{i}"], arrays[f"f{i}"] = p.vertices, p.faces
    try:
        with atomic_path(path, suffix=".npz") as tmp:
            np.savez(tmp, **arrays)
    except OSError:  # a read-only cache only costs the next start its time
        pass


def _mesh_geometry(robot):
    """A :class:`MeshGeometry` for a robot loaded from a URDF with visuals, else None."""
    source = Path(robot.source or "")
    if source.suffix.lower() != ".urdf" or not source.is_file():
        return None
    import pinocchio as pin

    model = pin.buildModelFromUrdf(str(source))  # it parsed once already: load_robot read it
    cache = _mesh_cache_file(source)
    found = _read_cached(cache) if cache.exists() else None
    if found is None:
        found = mesh_parts(source, model)
        if found is None:
            return None
        _write_cached(cache, *found)
    parts, joints, placements = found
    if not all(model.existJointName(j) or j == "universe" for j in joints):
        return None
    ids = [model.getJointId(j) if j != "universe" else 0 for j in joints]
    return MeshGeometry(robot, model, parts, ids, placements)


_GEOMETRIES: dict = {}


def arm_geometry(robot) -> ArmGeometry:
    """The geometry of a :class:`jaxsoft.Robot` (or a shipped robot's name), cached per
    model (source file and parameter fingerprint)."""
    if isinstance(robot, str):
        from jaxsoft import load_robot

        robot = load_robot(robot)
    key = (robot.source, robot.base_link, robot.tip_link, robot.fingerprint())
    if key not in _GEOMETRIES:
        _GEOMETRIES[key] = _mesh_geometry(robot) or CapsuleGeometry(robot)
    return _GEOMETRIES[key]


__all__ = ["ArmGeometry", "CapsuleGeometry", "MeshGeometry", "Part", "arm_geometry", "capsule_mesh",
           "cluster_decimate", "segment_radii"]
