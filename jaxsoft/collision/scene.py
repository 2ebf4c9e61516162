"""What the arms must stay clear of: scene obstacles and the object's shape.

A task config's ``[collision]`` table (parsed here into frozen data; the task parser
calls :func:`collision_from_dict`)::

    [collision]
    margin_m = 0.02                  # clearance below this counts as contact (default 0)
    object = { size_m = [0.05, 1.0, 0.02] }   # the object as a box in its frame (optional;
                                     #   xyz / euler_xzx_deg place it, default centred)
    [[collision.obstacles]]
    kind = "floor"                   # the half-space below z_m
    z_m = -0.9
    [[collision.obstacles]]
    kind = "box"
    name = "shelf"                   # optional, for reports
    center = { xyz = [0.6, 0.0, -0.2], euler_xzx_deg = [0, 0, 0] }
    size_m = [0.8, 1.2, 0.05]
    [[collision.obstacles]]
    kind = "table"                   # a table top: a box whose top face is at top_z_m
    center_xy_m = [0.8, 0.0]
    size_m = [1.2, 0.8]              # x, y extent
    top_z_m = -0.3
    thickness_m = 0.05               # optional (default 0.05)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jaxsoft.collision.shapes import Boxes, HalfSpaces
from jaxsoft.errors import ConfigError
from jaxsoft.validate import number, required_fields, table_fields, unique_names

OBSTACLE_KINDS = ("box", "table", "floor")


@dataclass(frozen=True)
class Obstacle:
    """One obstacle: ``kind`` "box" (T_w_b (4, 4), size_m (3,)) or "floor" (z_m); a
    "table" is stored as the box it is. ``name`` for reports."""

    kind: str
    name: str
    T_w_b: tuple = ()      # 4 rows of 4 floats (a box)
    size_m: tuple = ()     # (3,) full sizes (a box)
    z_m: float = 0.0       # a floor


@dataclass(frozen=True)
class CollisionSettings:
    """A task's collision data: obstacles, the object's box (T_o_b 4x4 rows, size_m) or
    none, and the margin [m] below which a clearance counts as contact."""

    obstacles: tuple[Obstacle, ...] = ()
    object_T_o_b: tuple | None = None
    object_size_m: tuple | None = None
    margin_m: float = 0.0

    @property
    def has_object(self) -> bool:
        return self.object_size_m is not None

    def boxes(self) -> Boxes:
        """The box obstacles (B,) (a table is a box)."""
        bx = [o for o in self.obstacles if o.kind == "box"]
        if not bx:
            return Boxes(np.zeros((0, 4, 4), np.float32), np.zeros((0, 3), np.float32))
        return Boxes(np.array([o.T_w_b for o in bx], np.float32), 0.5 * np.array([o.size_m for o in bx], np.float32))

    def halfspaces(self) -> HalfSpaces:
        """The floors (H,) as half-spaces z <= z_m."""
        fl = [o for o in self.obstacles if o.kind == "floor"]
        n = np.tile(np.array([0.0, 0.0, 1.0], np.float32), (len(fl), 1))
        return HalfSpaces(n, np.array([o.z_m for o in fl], np.float32))

    def object_box(self, T_w_o) -> Boxes | None:
        """The object's box at poses T_w_o (K, 4, 4), or None."""
        if not self.has_object:
            return None
        T = np.asarray(T_w_o, np.float64) @ np.asarray(self.object_T_o_b, np.float64)
        half = np.broadcast_to(0.5 * np.asarray(self.object_size_m, np.float64), T.shape[:-2] + (3,))
        return Boxes(T.astype(np.float32), half.astype(np.float32))

    @property
    def obstacle_names(self) -> tuple[str, ...]:
        return tuple(o.name for o in self.obstacles)


def _vec(v, n, source, f) -> tuple:
    if not isinstance(v, list) or len(v) != n:
        raise ConfigError(source, f, f"expected a list of {n} numbers, got {v!r}")
    return tuple(number(x, f"{f}[{i}]", source) for i, x in enumerate(v))


def _sizes(v, n, source, f) -> tuple:
    s = _vec(v, n, source, f)
    if min(s) <= 0:
        raise ConfigError(source, f, f"sizes must be > 0 m, got {list(s)}")
    return s


def collision_from_dict(d: dict, source: str, parse_pose) -> CollisionSettings:
    """Parse a ``[collision]`` table (module docstring). ``parse_pose(d, source, field)``
    turns a ``{xyz, euler_xzx_deg}`` / ``{matrix}`` table into a (4, 4) pose (the task
    parser's, so poses read the same everywhere)."""
    p = "collision."
    table_fields(d, {"margin_m", "object", "obstacles"}, source, p)
    margin = number(d.get("margin_m", 0.0), p + "margin_m", source)
    if margin < 0:
        raise ConfigError(source, p + "margin_m", f"must be >= 0, got {margin}")
    T_o_b = size = None
    if "object" in d:
        o = d["object"]
        table_fields(o, {"size_m", "xyz", "euler_xzx_deg", "matrix"}, source, p + "object.")
        if "size_m" not in o:
            raise ConfigError(source, p + "object.size_m", "missing: the object's box sizes [x, y, z] in metres")
        size = _sizes(o["size_m"], 3, source, p + "object.size_m")
        pose = {k: v for k, v in o.items() if k != "size_m"}
        T_o_b = tuple(map(tuple, np.asarray(parse_pose(pose, source, p + "object") if pose else np.eye(4)).tolist()))
    lst = d.get("obstacles", [])
    if not isinstance(lst, list) or not all(isinstance(x, dict) for x in lst):
        raise ConfigError(source, p + "obstacles", "expected [[collision.obstacles]] tables")
    obstacles = []
    for i, o in enumerate(lst):
        obstacles.append(_obstacle(o, source, f"{p}obstacles[{i}].", parse_pose, i))
    unique_names([o.name for o in obstacles], source, lambda i: f"{p}obstacles[{i}].name", "obstacle")
    return CollisionSettings(tuple(obstacles), T_o_b, size, margin)


def _obstacle(o: dict, source: str, p: str, parse_pose, i: int) -> Obstacle:
    kind = o.get("kind")
    if kind not in OBSTACLE_KINDS:
        raise ConfigError(source, p + "kind", f"expected one of {', '.join(OBSTACLE_KINDS)}, got {kind!r}")
    name = o.get("name", f"{kind}{i}")
    if not isinstance(name, str) or not name:
        raise ConfigError(source, p + "name", f"expected a non-empty string, got {name!r}")
    if kind == "floor":
        table_fields(o, {"kind", "name", "z_m"}, source, p)
        return Obstacle("floor", name, z_m=number(o.get("z_m", 0.0), p + "z_m", source))
    if kind == "box":
        table_fields(o, {"kind", "name", "center", "size_m"}, source, p)
        required_fields(o, ("center", "size_m"), source, p, "a box needs center and size_m")
        T = np.asarray(parse_pose(o["center"], source, p + "center"), float)
        return Obstacle("box", name, tuple(map(tuple, T.tolist())), _sizes(o["size_m"], 3, source, p + "size_m"))
    table_fields(o, {"kind", "name", "center_xy_m", "size_m", "top_z_m", "thickness_m"}, source, p)
    required_fields(o, ("center_xy_m", "size_m", "top_z_m"), source, p,
                    "a table needs center_xy_m, size_m [x, y] and top_z_m")
    cx, cy = _vec(o["center_xy_m"], 2, source, p + "center_xy_m")
    sx, sy = _sizes(o["size_m"], 2, source, p + "size_m")
    top = number(o["top_z_m"], p + "top_z_m", source)
    th = number(o.get("thickness_m", 0.05), p + "thickness_m", source)
    if th <= 0:
        raise ConfigError(source, p + "thickness_m", f"must be > 0, got {th}")
    T = np.eye(4)
    T[:3, 3] = (cx, cy, top - 0.5 * th)
    return Obstacle("box", name, tuple(map(tuple, T.tolist())), (sx, sy, th))


def collision_to_dict(c: CollisionSettings, pose_dict) -> dict:
    """The ``[collision]`` table that :func:`collision_from_dict` parses back to ``c``
    (a table top is written as the box it is). ``pose_dict(T)`` writes a (4, 4) pose."""
    d: dict = {}
    if c.margin_m:
        d["margin_m"] = float(c.margin_m)
    if c.has_object:
        d["object"] = {"size_m": [float(v) for v in c.object_size_m]} | pose_dict(np.asarray(c.object_T_o_b))
    obstacles = []
    for o in c.obstacles:
        if o.kind == "floor":
            obstacles.append({"kind": "floor", "name": o.name, "z_m": float(o.z_m)})
        else:
            obstacles.append({"kind": "box", "name": o.name, "center": pose_dict(np.asarray(o.T_w_b)),
                              "size_m": [float(v) for v in o.size_m]})
    if obstacles:
        d["obstacles"] = obstacles
    return d
