"""Placement tasks: typed task objects and their TOML config format (thesis Sec. 4.2.2).

A task names its arms (robot, joint-limit set, optional table-spec overrides), each arm's
six base variables (x, y, z [m] and intrinsic XZX Euler angles a, b, c [deg in the file,
rad here]; each fixed to a value or free within bounds), the grasp ``T_o_e`` of each arm,
the object mass and the object poses ``T_w_o`` (an explicit list, a start-to-end path,
or a workspace grid), plus the genetic algorithm's settings. Configs are parsed once,
here, into frozen dataclasses; the library never reads TOML elsewhere. Every error names
the file and the field (:class:`jaxsoft.errors.ConfigError`).

The file format (all sections but ``[optimizer]`` and ``[[arms]].table`` required)::

    name = "exp1_kaa_baxter"          # optional (default: the file's stem)
    description = "..."               # optional
    object_mass_kg = 1.0
    seed = 0                          # optional (default 0)

    [poses]                           # the object poses T_w_o
    kind = "path"                     # "path" | "list" | "grid"
    start = { xyz = [0.0, 0.0, 0.3], euler_xzx_deg = [0, 0, 0] }
    end   = { xyz = [0.4, 0.0, 0.8], euler_xzx_deg = [0, 0, 0] }
    n = 19
    # kind = "list":  poses = [ { xyz = [...], euler_xzx_deg = [...] } or { matrix = 4x4 }, ... ]
    # kind = "grid":  center = { xyz, euler_xzx_deg }, size_m = [0.5, 0.5, 0.5], n = [11, 11, 11]

    [optimizer]                       # optional; every key optional
    population = 3000
    generations = 200
    perturb_m = 0.1                   # perturbation bound of x, y, z (Table 4.2)
    perturb_deg = 10.0                # perturbation bound of the Euler angles
    mutation_prob = 0.3333333         # per variable
    penalty = -100.0
    center_rule = "algorithm5"        # or "fallthrough" (see objective.py)

    [[arms]]
    name = "kaa"
    robot = "kaa"                     # a load_robot name or a URDF path
    limits = "sim"                    # optional joint-limit set
    grasp = { xyz = [0, -0.25, 0], euler_xzx_deg = [0, 90, 0] }   # T_o_e (or { matrix = 4x4 })
    [arms.base]                       # each: a number (fixed) or [min, max] (free)
    x = [-2.0, 0.0]
    y = [-2.0, 0.0]
    z = 0.0
    a_deg = 0.0
    b_deg = [-180.0, 180.0]           # with a = c = 0, b is the yaw about the vertical
    c_deg = 0.0
    allow_tilt = false                # see below
    [arms.table]                      # optional overrides of the robot's default TableSpec
    d_xyz_m = 0.1
    d_rot_deg = 30.0
    dq_deg = 10.0
    sampling = "grid"
    n_samples = 1000000
    seed = 0
    lower_m = [-0.4, -1.5, -1.4]
    upper_m = [2.0, 1.5, 1.4]

The tables' payload assumes gravity along -z of the arm base. A base that can tilt (a or
c free, or fixed so that the base z axis is not vertical) together with a nonzero object
mass is refused unless ``allow_tilt = true``, in which case the result is flagged.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from jaxsoft.errors import ConfigError

# Base variables in design-vector order: translation [m], then XZX Euler angles [rad].
BASE_VARS = ("x", "y", "z", "a", "b", "c")
BASE_KEYS = ("x", "y", "z", "a_deg", "b_deg", "c_deg")


@dataclass(frozen=True)
class BaseVariable:
    """One base variable: fixed (``lower == upper == value``) or free in ``[lower, upper]``.

    SI units: metres for x, y, z and radians for a, b, c.
    """

    name: str
    lower: float
    upper: float
    free: bool

    @property
    def value(self) -> float:
        return self.lower


@dataclass(frozen=True)
class ArmSpec:
    """One arm of a task: which robot, where its base may go and how it grasps the object.

    ``T_o_e`` (4, 4) is the grasp (end effector in the object frame); ``base`` the six
    variables in :data:`BASE_VARS` order; ``table`` overrides of the robot's default
    table spec (TableSpec field name -> value, SI units).
    """

    name: str
    robot: str
    limits: str | None
    T_o_e: np.ndarray
    base: tuple[BaseVariable, ...]
    table: tuple[tuple[str, object], ...] = ()
    allow_tilt: bool = False

    @property
    def free_mask(self) -> np.ndarray:
        return np.array([v.free for v in self.base])

    @property
    def tilts(self) -> bool:
        """Whether some base pose in the design space has a non-vertical z axis."""
        a, c = self.base[3], self.base[5]
        if a.free or c.free:
            return True
        # R = Rx(a) Rz(b) Rx(c): its z axis is Rx(a) Rz(b) (0, -sin c, cos c), vertical
        # (+z) for every b exactly when cos a * cos c = 1.
        return abs(math.cos(a.value) * math.cos(c.value) - 1.0) > 1e-9


@dataclass(frozen=True)
class GASettings:
    """Genetic-algorithm settings (Sec. 4.2.3, Table 4.2) and the objective's constants."""

    population: int = 3000
    generations: int = 200
    perturb_m: float = 0.1
    perturb_deg: float = 10.0
    mutation_prob: float = 1.0 / 3.0
    penalty: float = -100.0
    center_rule: str = "algorithm5"
    seed: int = 0


@dataclass(frozen=True)
class PlacementTask:
    """A whole placement problem. ``object_poses`` is ``T_w_o``, shape (K, 4, 4)."""

    name: str
    arms: tuple[ArmSpec, ...]
    object_poses: np.ndarray
    object_mass_kg: float
    settings: GASettings = field(default_factory=GASettings)
    description: str = ""
    source: str = ""
    poses_kind: str = "list"

    @property
    def n_arms(self) -> int:
        return len(self.arms)

    @property
    def n_poses(self) -> int:
        return int(self.object_poses.shape[0])

    @property
    def n_free(self) -> int:
        return int(sum(a.free_mask.sum() for a in self.arms))

    def with_settings(self, **changes) -> "PlacementTask":
        """The task with some optimizer settings replaced (CLI overrides), validated."""
        changes = {k: v for k, v in changes.items() if v is not None}
        settings = dataclasses.replace(self.settings, **changes)
        _check_settings(settings, self.source or "<overrides>", prefix="")
        return dataclasses.replace(self, settings=settings)


# ---------------------------------------------------------------------------- parsing

_TOP = {"name", "description", "object_mass_kg", "seed", "poses", "optimizer", "arms"}
_OPT = {"population", "generations", "perturb_m", "perturb_deg", "mutation_prob", "penalty", "center_rule"}
_ARM = {"name", "robot", "limits", "grasp", "base", "table"}
_BASE = set(BASE_KEYS) | {"allow_tilt"}
_TABLE = {"d_xyz_m": "d_xyz", "d_rot_deg": "d_rot", "dq_deg": "dq", "sampling": "sampling",
          "n_samples": "n_samples", "seed": "seed", "lower_m": "lower", "upper_m": "upper"}
CENTER_RULES = ("algorithm5", "fallthrough")


def load_task(path: str | Path) -> PlacementTask:
    """Parse and validate a task config file (TOML)."""
    path = Path(path)
    src = str(path)
    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(src, "<file>", "no such file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(src, "<file>", f"not valid TOML ({exc})") from None
    return task_from_dict(data, source=src, default_name=path.stem)


def task_from_dict(data: dict, source: str = "<dict>", default_name: str = "task") -> PlacementTask:
    """Build a validated :class:`PlacementTask` from parsed TOML data."""
    _no_unknown(data, _TOP, source, "")
    name = _get(data, "name", str, source, "name", default_name)
    description = _get(data, "description", str, source, "description", "")
    mass = _number(data, "object_mass_kg", source, "object_mass_kg")
    if mass < 0:
        raise ConfigError(source, "object_mass_kg", f"must be >= 0, got {mass}")
    seed = _get(data, "seed", int, source, "seed", 0)
    settings = _parse_optimizer(data.get("optimizer", {}), source, seed)
    if "poses" not in data:
        raise ConfigError(source, "poses", "missing: give the object poses ([poses] with kind = path|list|grid)")
    kind, poses = _parse_poses(data["poses"], source)
    arms_data = data.get("arms")
    if not isinstance(arms_data, list) or not arms_data:
        raise ConfigError(source, "arms", "missing: give at least one [[arms]] table")
    arms = tuple(_parse_arm(a, source, i) for i, a in enumerate(arms_data))
    names = [a.name for a in arms]
    for i, n in enumerate(names):
        if n in names[:i]:
            raise ConfigError(source, f"arms[{i}].name", f"duplicate arm name {n!r}")
    if not any(a.free_mask.any() for a in arms):
        raise ConfigError(source, "arms[*].base", "no free base variable: give at least one as [min, max]")
    if mass > 0:
        for i, a in enumerate(arms):
            if a.tilts and not a.allow_tilt:
                raise ConfigError(
                    source, f"arms[{i}].base.a_deg/c_deg",
                    f"arm {a.name!r} can tilt its base (a or c free or nonzero) while object_mass_kg > 0: the "
                    "tables' payload assumes an upright base (gravity along -z); fix a_deg = c_deg = 0, set "
                    "object_mass_kg = 0 to score manipulability only, or set allow_tilt = true to accept a "
                    "flagged result")
    return PlacementTask(name=name, arms=arms, object_poses=poses, object_mass_kg=float(mass),
                         settings=settings, description=description, source=source, poses_kind=kind)


def _no_unknown(d, allowed, source, prefix):
    if not isinstance(d, dict):
        raise ConfigError(source, prefix.rstrip(".") or "<top>", f"expected a table, got {type(d).__name__}")
    for k in d:
        if k not in allowed:
            raise ConfigError(source, f"{prefix}{k}", f"unknown field: expected one of {', '.join(sorted(allowed))}")


def _get(d, key, typ, source, fieldname, default=None):
    if key not in d:
        if default is None:
            raise ConfigError(source, fieldname, "missing")
        return default
    v = d[key]
    if typ is int and (isinstance(v, bool) or not isinstance(v, int)):
        raise ConfigError(source, fieldname, f"expected an integer, got {v!r}")
    if typ is bool and not isinstance(v, bool):
        raise ConfigError(source, fieldname, f"expected true or false, got {v!r}")
    if typ is str and not isinstance(v, str):
        raise ConfigError(source, fieldname, f"expected a string, got {v!r}")
    return v


def _as_float(v, source, fieldname) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ConfigError(source, fieldname, f"expected a finite number, got {v!r}")
    return float(v)


def _number(d, key, source, fieldname, default=None) -> float:
    if key not in d:
        if default is None:
            raise ConfigError(source, fieldname, "missing")
        return float(default)
    return _as_float(d[key], source, fieldname)


def _vector(v, n, source, fieldname) -> np.ndarray:
    if not isinstance(v, list) or len(v) != n:
        raise ConfigError(source, fieldname, f"expected a list of {n} numbers, got {v!r}")
    return np.array([_as_float(x, source, f"{fieldname}[{i}]") for i, x in enumerate(v)])


def _check_settings(s: GASettings, source: str, prefix: str = "optimizer."):
    def bad(f, problem):
        raise ConfigError(source, prefix + f, problem)

    for f in ("population", "generations"):
        v = getattr(s, f)
        if isinstance(v, bool) or not isinstance(v, int):
            bad(f, f"expected an integer, got {v!r}")
    if s.population < 4:
        bad("population", f"must be >= 4, got {s.population}")
    if s.generations < 1:
        bad("generations", f"must be >= 1, got {s.generations}")
    if s.perturb_m < 0 or s.perturb_deg < 0:
        bad("perturb_m" if s.perturb_m < 0 else "perturb_deg", "must be >= 0")
    if not 0.0 <= s.mutation_prob <= 1.0:
        bad("mutation_prob", f"must be in [0, 1], got {s.mutation_prob}")
    # Scaled manipulabilities lie in [0, 1] (each arm's maximum is 1), so the thesis's rule
    # "penalty at least an order of magnitude above the largest manipulability" is <= -10.
    if s.penalty > -10.0:
        bad("penalty", f"must be <= -10 (10x the largest scaled manipulability, 1), got {s.penalty}")
    if s.center_rule not in CENTER_RULES:
        bad("center_rule", f"expected one of {', '.join(CENTER_RULES)}, got {s.center_rule!r}")


def _parse_optimizer(d, source, seed) -> GASettings:
    _no_unknown(d, _OPT, source, "optimizer.")
    dflt = GASettings()
    kw = {}
    for k in ("population", "generations"):
        kw[k] = _get(d, k, int, source, f"optimizer.{k}", getattr(dflt, k))
    for k in ("perturb_m", "perturb_deg", "mutation_prob", "penalty"):
        kw[k] = _number(d, k, source, f"optimizer.{k}", getattr(dflt, k))
    kw["center_rule"] = _get(d, "center_rule", str, source, "optimizer.center_rule", dflt.center_rule)
    s = GASettings(seed=seed, **kw)
    _check_settings(s, source)
    return s


def _parse_pose(d, source, fieldname) -> np.ndarray:
    """A pose given as ``{xyz, euler_xzx_deg}`` or ``{matrix}`` -> (4, 4) rigid transform."""
    from jaxsoft.geometry_np import is_rigid

    if not isinstance(d, dict):
        raise ConfigError(source, fieldname, f"expected a table {{xyz, euler_xzx_deg}} or {{matrix}}, got {d!r}")
    if "matrix" in d:
        _no_unknown(d, {"matrix"}, source, fieldname + ".")
        m = d["matrix"]
        if not isinstance(m, list) or len(m) != 4:
            raise ConfigError(source, fieldname + ".matrix", "expected 4 rows of 4 numbers")
        T = np.stack([_vector(r, 4, source, f"{fieldname}.matrix[{i}]") for i, r in enumerate(m)])
        if not is_rigid(T, atol=1e-5):
            raise ConfigError(source, fieldname + ".matrix",
                              "not a rigid transform (needs an orthonormal rotation with det +1 and last row 0 0 0 1)")
        return T
    _no_unknown(d, {"xyz", "euler_xzx_deg"}, source, fieldname + ".")
    xyz = _vector(d.get("xyz", [0.0, 0.0, 0.0]), 3, source, fieldname + ".xyz")
    eul = np.deg2rad(_vector(d.get("euler_xzx_deg", [0.0, 0.0, 0.0]), 3, source, fieldname + ".euler_xzx_deg"))
    return pose_xyz_euler(xyz, eul)


def pose_xyz_euler(xyz, euler_xzx) -> np.ndarray:
    """(4, 4) float64 transform from a translation [m] and XZX Euler angles [rad]."""
    from jaxsoft.geometry import euler_xzx_to_matrix

    T = np.eye(4)
    T[:3, :3] = np.asarray(euler_xzx_to_matrix(np.asarray(euler_xzx, np.float32)), np.float64)
    # Re-orthonormalise the float32 result so it is rigid to float64 precision.
    u, _, vt = np.linalg.svd(T[:3, :3])
    T[:3, :3] = u @ vt
    T[:3, 3] = xyz
    return T


def _parse_poses(d, source):
    _no_unknown(d, {"kind", "start", "end", "n", "poses", "center", "size_m"}, source, "poses.")
    kind = _get(d, "kind", str, source, "poses.kind", "")
    if kind == "path":
        _no_unknown(d, {"kind", "start", "end", "n"}, source, "poses.")
        for k in ("start", "end", "n"):
            if k not in d:
                raise ConfigError(source, f"poses.{k}", "missing (a path needs start, end and n)")
        n = _get(d, "n", int, source, "poses.n")
        if n < 1:
            raise ConfigError(source, "poses.n", f"must be >= 1, got {n}")
        return kind, path_poses(_parse_pose(d["start"], source, "poses.start"),
                                _parse_pose(d["end"], source, "poses.end"), n)
    if kind == "list":
        _no_unknown(d, {"kind", "poses"}, source, "poses.")
        lst = d.get("poses")
        if not isinstance(lst, list) or not lst:
            raise ConfigError(source, "poses.poses", "expected a non-empty list of poses")
        return kind, np.stack([_parse_pose(p, source, f"poses.poses[{i}]") for i, p in enumerate(lst)])
    if kind == "grid":
        _no_unknown(d, {"kind", "center", "size_m", "n"}, source, "poses.")
        for k in ("center", "size_m", "n"):
            if k not in d:
                raise ConfigError(source, f"poses.{k}", "missing (a grid needs center, size_m and n)")
        center = _parse_pose(d["center"], source, "poses.center")
        size = _vector(d["size_m"], 3, source, "poses.size_m")
        if np.any(size < 0):
            raise ConfigError(source, "poses.size_m", f"sizes must be >= 0, got {size.tolist()}")
        n = d["n"]
        if not (isinstance(n, list) and len(n) == 3 and all(isinstance(v, int) and not isinstance(v, bool)
                                                             and v >= 1 for v in n)):
            raise ConfigError(source, "poses.n", f"expected 3 integers >= 1, got {n!r}")
        return kind, grid_poses(center, size, tuple(n))
    raise ConfigError(source, "poses.kind", f"expected one of path, list, grid, got {kind!r}")


def path_poses(T_start: np.ndarray, T_end: np.ndarray, n: int) -> np.ndarray:
    """n poses from start to end: translation interpolated linearly, rotation by slerp.

    (4, 4) x2 -> (n, 4, 4), float64. For n = 1 the start pose.
    """
    from scipy.spatial.transform import Rotation, Slerp

    s = np.linspace(0.0, 1.0, n) if n > 1 else np.zeros(1)
    rots = Rotation.from_matrix(np.stack([T_start[:3, :3], T_end[:3, :3]]))
    out = np.tile(np.eye(4), (n, 1, 1))
    out[:, :3, :3] = Slerp([0.0, 1.0], rots)(s).as_matrix()
    out[:, :3, 3] = (1.0 - s)[:, None] * T_start[:3, 3] + s[:, None] * T_end[:3, 3]
    return out


def grid_poses(T_center: np.ndarray, size: np.ndarray, n: tuple[int, int, int]) -> np.ndarray:
    """A workspace grid: n[0] x n[1] x n[2] positions spanning a box of ``size`` [m]
    centred at T_center's position (world axes), all with T_center's orientation.
    Returns (prod(n), 4, 4) with x slowest, z fastest."""
    axes = [np.linspace(-s / 2, s / 2, k) if k > 1 else np.zeros(1) for s, k in zip(size, n)]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    out = np.tile(T_center, (g.shape[0], 1, 1))
    out[:, :3, 3] = T_center[:3, 3] + g
    return out


def _parse_arm(d, source, i) -> ArmSpec:
    p = f"arms[{i}]."
    _no_unknown(d, _ARM, source, p)
    robot = _get(d, "robot", str, source, p + "robot")
    _check_robot_name(robot, source, p + "robot")
    name = _get(d, "name", str, source, p + "name", robot)
    limits = d.get("limits")
    if limits is not None and not isinstance(limits, str):
        raise ConfigError(source, p + "limits", f"expected a string, got {limits!r}")
    if "grasp" not in d:
        raise ConfigError(source, p + "grasp", "missing: give T_o_e as { xyz, euler_xzx_deg } or { matrix }")
    T_o_e = _parse_pose(d["grasp"], source, p + "grasp")
    if "base" not in d:
        raise ConfigError(source, p + "base", "missing: give x, y, z, a_deg, b_deg, c_deg (number = fixed, "
                                              "[min, max] = free)")
    b = d["base"]
    _no_unknown(b, _BASE, source, p + "base.")
    base = []
    for var, key in zip(BASE_VARS, BASE_KEYS):
        f = f"{p}base.{key}"
        v = b.get(key, 0.0)
        to_si = math.radians if key.endswith("_deg") else float
        if isinstance(v, list):
            lo, hi = _vector(v, 2, source, f)
            if lo > hi:
                raise ConfigError(source, f, f"bounds [min, max] with min > max: [{lo:g}, {hi:g}]")
            base.append(BaseVariable(var, to_si(lo), to_si(hi), lo < hi))
        else:
            x = to_si(_as_float(v, source, f))
            base.append(BaseVariable(var, x, x, False))
    allow_tilt = _get(b, "allow_tilt", bool, source, p + "base.allow_tilt", False)
    table = []
    t = d.get("table", {})
    _no_unknown(t, set(_TABLE), source, p + "table.")
    for key, spec_field in _TABLE.items():
        if key not in t:
            continue
        f = f"{p}table.{key}"
        v = t[key]
        if key in ("lower_m", "upper_m"):
            v = tuple(_vector(v, 3, source, f).tolist())
        elif key in ("n_samples", "seed"):
            v = _get(t, key, int, source, f)
        elif key == "sampling":
            v = _get(t, key, str, source, f)
        else:
            v = _as_float(v, source, f)
            if v <= 0:
                raise ConfigError(source, f, f"must be > 0, got {v}")
            if key.endswith("_deg"):
                v = math.radians(v)
        table.append((spec_field, v))
    return ArmSpec(name=name, robot=robot, limits=limits, T_o_e=T_o_e, base=tuple(base),
                   table=tuple(table), allow_tilt=allow_tilt)


def _check_robot_name(robot, source, fieldname):
    from jaxsoft.robot.registry import shipped_robots

    names = shipped_robots()
    if robot in names or robot.lower().endswith(".urdf"):
        return
    raise ConfigError(source, fieldname, f"unknown robot {robot!r}: choose one of {', '.join(sorted(names))} "
                                         "or give a path to a URDF file")
