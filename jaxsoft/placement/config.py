"""The placement task config format (TOML): read (:func:`load_task`, :func:`task_from_dict`)
and written (:func:`task_to_dict`, :func:`save_task`; load, save, load gives the same task).

A task names its arms (robot, joint-limit set, optional table-spec overrides), each arm's
six base variables (x, y, z [m] and intrinsic XZX Euler angles a, b, c [deg in the file,
rad here]; each fixed to a value or free within bounds), the grasp ``T_o_e`` of each arm,
the object mass and the object poses ``T_w_o`` (an explicit list, a start-to-end path,
or a workspace grid), plus the genetic algorithm's settings. Configs are parsed once,
here, into the frozen dataclasses of :mod:`jaxsoft.placement.task`; the library never
reads TOML elsewhere. Every error names the file and the field
(:class:`jaxsoft.errors.ConfigError`).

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
    # as = "set"                      # optional: "path" (ordered: the IK check plans one joint path and
    #                                 #   counts jumps) or "set" (a workspace: each pose reachable on its
    #                                 #   own); default "set" for a grid, "path" for a path or a list

    [check]                           # optional: what the IK check and `jaxsoft verify` ask of each pose
    min_manipulability = 0.0          # beyond IK within tolerances and joint limits (0: no floor)
    min_payload_n = 0.0               # vertical tip force the configuration must hold [N] (0: none)
    diagonal_poses = 19               # a grid set: poses of each corner-to-corner path verify plans (0: none)
    [[check.paths]]                   # more paths verify plans through a set (optional, repeatable)
    name = "front edge"
    start = { xyz = [...] }
    end = { xyz = [...] }
    n = 19

    [collision]                       # optional: obstacles, the object's box, a contact margin
    margin_m = 0.02                   #   (jaxsoft.collision.scene); arm-arm contact is always checked
    [[collision.obstacles]]
    kind = "box"                      # "box" (center, size_m) | "table" | "floor" (z_m)
    center = { xyz = [0.6, 0.0, -0.2] }
    size_m = [0.8, 1.2, 0.05]

    [optimizer]                       # optional; every key optional
    population = 3000
    generations = 200
    perturb_m = 0.1                   # perturbation bound of x, y, z (Table 4.2)
    perturb_deg = 10.0                # perturbation bound of the Euler angles
    mutation_prob = 0.3333333         # per variable
    penalty = -100.0
    center_rule = "algorithm5"        # or "fallthrough" (see objective.py)

    [pareto]                          # optional: `jaxsoft place --pareto` (NSGA-II), every key optional
    objectives = ["score", "path_payload", "path_manipulability"]   # "score" (Algorithm 5 + the other
    #                                 #   [[terms]]) and registered design-term kinds (their [[terms]]
    #                                 #   entry, else their defaults); all maximised, at least 2
    population = 400
    generations = 100
    weights = [1.0, 1.0, 1.0]         # which design of the front the IK check gets (objectives scaled
    #                                 #   to [0, 1] over the front; default equal)

    [[arms]]
    name = "kaa"
    robot = "kaa"                     # a load_robot name, or a URDF path (relative: to this file)
    limits = "sim"                    # optional joint-limit set
    # base_link = "base"              # optional: the chain's ends in the URDF (default: the
    # tip_link = "tip"                #   robot's own; a URDF with several chains needs them)
    # joint_limits_deg = [[-90, 90], ...]   # optional: one [lo, hi] per chain joint
    grasp = { xyz = [0, -0.25, 0], euler_xzx_deg = [0, 90, 0] }   # T_o_e (or { matrix = 4x4 })
    [arms.base]                       # each: a number (fixed) or [min, max] (free)
    x = [-2.0, 0.0]
    y = [-2.0, 0.0]
    z = 0.0
    a_deg = 0.0
    b_deg = [-180.0, 180.0]           # with a = c = 0, b is the yaw about the vertical
    c_deg = 0.0
    allow_tilt = false                # see below
    [arms.grasp_offset]               # optional: grasp variables, co-optimised with the bases (default all 0)
    dy = [-0.1, 0.1]                  # offsets of T_o_e along the object's x, y, z axes [m]: dx, dy, dz
    ry_deg = [-30.0, 30.0]            # rotations about the object's x, y, z axes through the grasp point
    #                                 #   [deg]: rx_deg, ry_deg, rz_deg (R = Rz Ry Rx R_o_e); number = fixed
    [arms.table]                      # optional overrides of the robot's default TableSpec
    d_xyz_m = 0.1                     # or [dx, dy, dz]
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
import json
import math
from pathlib import Path

import numpy as np

from jaxsoft.collision.scene import CollisionSettings, collision_from_dict, collision_to_dict
from jaxsoft.errors import ConfigError
from jaxsoft.files import atomic_open
from jaxsoft.geometry_np import is_rigid, matrix_to_euler_xzx, pose_xyz_euler
from jaxsoft.placement.poses import PoseGrid, PoseList, PosePath
from jaxsoft.placement.task import (BASE_VARS, GRASP_VARS, PARETO_SCORE, POSE_ORDERS, ArmSpec, BaseVariable,
                                   CheckSettings, GASettings, NamedPath, ParetoSettings, PlacementTask, check_settings)
from jaxsoft.validate import number, required_fields, table_fields, unique_names

BASE_KEYS = ("x", "y", "z", "a_deg", "b_deg", "c_deg")  # config keys of BASE_VARS (angles in degrees)
GRASP_KEYS = ("dx", "dy", "dz", "rx_deg", "ry_deg", "rz_deg")  # config keys of GRASP_VARS ([arms.grasp_offset])

_TOP = {"name", "description", "object_mass_kg", "seed", "poses", "optimizer", "arms", "terms", "check", "collision",
        "pareto"}
_OPT = tuple(f.name for f in dataclasses.fields(GASettings) if f.name != "seed")  # seed is top-level
_ARM = {"name", "robot", "limits", "grasp", "grasp_offset", "base", "table", "base_link", "tip_link",
        "joint_limits_deg"}
_BASE = set(BASE_KEYS) | {"allow_tilt"}
_TABLE = {"d_xyz_m": "d_xyz", "d_rot_deg": "d_rot", "dq_deg": "dq", "sampling": "sampling",
          "n_samples": "n_samples", "seed": "seed", "lower_m": "lower", "upper_m": "upper"}


def load_task(path: str | Path) -> PlacementTask:
    """Parse and validate a task config file (TOML), given as a path or as the name of a
    shipped config (``load_task("exp1_kaa_baxter")``; see :func:`jaxsoft.shipped.config_path`)."""
    from jaxsoft.shipped import config_path

    path = config_path(path)
    return task_from_dict(read_toml(path), source=str(path), default_name=path.stem)


def read_toml(path: str | Path) -> dict:
    """The data of a TOML file; a missing or malformed file is a :class:`ConfigError`
    naming it (for every config format built on the task's)."""
    from jaxsoft.reading import read_toml as read

    return read(path)


def task_from_dict(data: dict, source: str = "<dict>", default_name: str = "task") -> PlacementTask:
    """Build a validated :class:`PlacementTask` from parsed TOML data."""
    table_fields(data, _TOP, source, "")
    name = _get(data, "name", str, source, "name", default_name)
    description = _get(data, "description", str, source, "description", "")
    mass = _number(data, "object_mass_kg", source, "object_mass_kg")
    if mass < 0:
        raise ConfigError(source, "object_mass_kg", f"must be >= 0, got {mass}")
    seed = _get(data, "seed", int, source, "seed", 0)
    settings = _parse_optimizer(data.get("optimizer", {}), source, seed)
    if "poses" not in data:
        raise ConfigError(source, "poses", "missing: give the object poses ([poses] with kind = path|list|grid)")
    pose_set = _parse_poses(data["poses"], source)
    poses_as = _parse_poses_as(data["poses"], source)
    check = _parse_check(data.get("check", {}), source)
    arms_data = data.get("arms")
    if arms_data is not None and not isinstance(arms_data, list):
        raise ConfigError(source, "arms", f"expected [[arms]] tables (a list of tables), got {type(arms_data).__name__}")
    if not arms_data:
        raise ConfigError(source, "arms", "missing: give at least one [[arms]] table")
    arms = tuple(_parse_arm(a, source, i) for i, a in enumerate(arms_data))
    unique_names([a.name for a in arms], source, lambda i: f"arms[{i}].name", "arm")
    if not any(a.free_mask.any() or a.grasp_free_mask.any() for a in arms):
        raise ConfigError(source, "arms[*].base", "no free base or grasp variable: give at least one as [min, max]")
    if mass > 0:
        for i, a in enumerate(arms):
            if a.tilts and not a.allow_tilt:
                raise ConfigError(
                    source, f"arms[{i}].base.a_deg/c_deg",
                    f"arm {a.name!r} can tilt its base (a or c free or nonzero) while object_mass_kg > 0: the "
                    "tables' payload assumes an upright base (gravity along -z); fix a_deg = c_deg = 0, set "
                    "object_mass_kg = 0 to score manipulability only, or set allow_tilt = true to accept a "
                    "flagged result")
    terms = _parse_terms(data.get("terms", []), source)
    collision = collision_from_dict(data.get("collision", {}), source, _parse_pose)
    pareto = _parse_pareto(data["pareto"], source) if "pareto" in data else None
    return PlacementTask(name=name, arms=arms, object_poses=pose_set.poses(), object_mass_kg=float(mass),
                         settings=settings, description=description, source=source, pose_set=pose_set,
                         terms=terms, poses_as=poses_as, check=check, collision=collision, pareto=pareto)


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


def _number(d, key, source, fieldname, default=None) -> float:
    if key not in d:
        if default is None:
            raise ConfigError(source, fieldname, "missing")
        return float(default)
    return number(d[key], fieldname, source)


def _vector(v, n, source, fieldname) -> np.ndarray:
    if not isinstance(v, list) or len(v) != n:
        raise ConfigError(source, fieldname, f"expected a list of {n} numbers, got {v!r}")
    return np.array([number(x, f"{fieldname}[{i}]", source) for i, x in enumerate(v)])


def _parse_optimizer(d, source, seed) -> GASettings:
    table_fields(d, _OPT, source, "optimizer.")
    dflt = GASettings()
    kw = {}
    for k in ("population", "generations"):
        kw[k] = _get(d, k, int, source, f"optimizer.{k}", getattr(dflt, k))
    for k in ("perturb_m", "perturb_deg", "mutation_prob", "penalty"):
        kw[k] = _number(d, k, source, f"optimizer.{k}", getattr(dflt, k))
    kw["center_rule"] = _get(d, "center_rule", str, source, "optimizer.center_rule", dflt.center_rule)
    s = GASettings(seed=seed, **kw)
    check_settings(s, source)
    return s


def _parse_pose(d, source, fieldname) -> np.ndarray:
    """A pose given as ``{xyz, euler_xzx_deg}`` or ``{matrix}`` -> (4, 4) rigid transform."""
    if not isinstance(d, dict):
        raise ConfigError(source, fieldname, f"expected a table {{xyz, euler_xzx_deg}} or {{matrix}}, got {d!r}")
    if "matrix" in d:
        table_fields(d, {"matrix"}, source, fieldname + ".")
        m = d["matrix"]
        if not isinstance(m, list) or len(m) != 4:
            raise ConfigError(source, fieldname + ".matrix", "expected 4 rows of 4 numbers")
        T = np.stack([_vector(r, 4, source, f"{fieldname}.matrix[{i}]") for i, r in enumerate(m)])
        if not is_rigid(T):
            raise ConfigError(source, fieldname + ".matrix",
                              "not a rigid transform (needs an orthonormal rotation with det +1 and last row 0 0 0 1)")
        return T
    table_fields(d, {"xyz", "euler_xzx_deg"}, source, fieldname + ".")
    xyz = _vector(d.get("xyz", [0.0, 0.0, 0.0]), 3, source, fieldname + ".xyz")
    eul = np.deg2rad(_vector(d.get("euler_xzx_deg", [0.0, 0.0, 0.0]), 3, source, fieldname + ".euler_xzx_deg"))
    return pose_xyz_euler(xyz, eul)


def _parse_poses(d, source):
    table_fields(d, {"kind", "start", "end", "n", "poses", "center", "size_m", "as"}, source, "poses.")
    kind = _get(d, "kind", str, source, "poses.kind", "")
    if kind == "path":
        table_fields(d, {"kind", "start", "end", "n", "as"}, source, "poses.")
        required_fields(d, ("start", "end", "n"), source, "poses.", "a path needs start, end and n")
        n = _get(d, "n", int, source, "poses.n")
        if n < 1:
            raise ConfigError(source, "poses.n", f"must be >= 1, got {n}")
        _check_pose_count(n, source)
        return PosePath(_parse_pose(d["start"], source, "poses.start"), _parse_pose(d["end"], source, "poses.end"), n)
    if kind == "list":
        table_fields(d, {"kind", "poses", "as"}, source, "poses.")
        lst = d.get("poses")
        if not isinstance(lst, list) or not lst:
            raise ConfigError(source, "poses.poses", "expected a non-empty list of poses")
        return PoseList(np.stack([_parse_pose(p, source, f"poses.poses[{i}]") for i, p in enumerate(lst)]))
    if kind == "grid":
        table_fields(d, {"kind", "center", "size_m", "n", "as"}, source, "poses.")
        required_fields(d, ("center", "size_m", "n"), source, "poses.", "a grid needs center, size_m and n")
        center = _parse_pose(d["center"], source, "poses.center")
        size = _vector(d["size_m"], 3, source, "poses.size_m")
        if np.any(size < 0):
            raise ConfigError(source, "poses.size_m", f"sizes must be >= 0, got {size.tolist()}")
        n = d["n"]
        if not (isinstance(n, list) and len(n) == 3 and all(isinstance(v, int) and not isinstance(v, bool)
                                                             and v >= 1 for v in n)):
            raise ConfigError(source, "poses.n", f"expected 3 integers >= 1, got {n!r}")
        _check_pose_count(math.prod(n), source)
        return PoseGrid(center, tuple(size.tolist()), tuple(n))
    raise ConfigError(source, "poses.kind", f"expected one of path, list, grid, got {kind!r}")


def _parse_poses_as(d, source) -> str:
    v = _get(d, "as", str, source, "poses.as", "")
    if v and v not in POSE_ORDERS:
        raise ConfigError(source, "poses.as", f"expected one of {', '.join(POSE_ORDERS)} (a path: ordered, the joint "
                                              f"path must be continuous; a set: each pose on its own), got {v!r}")
    return v


_CHECK = {"min_manipulability", "min_payload_n", "diagonal_poses", "paths"}


def _parse_check(d, source) -> CheckSettings:
    """``[check]``: per-pose floors of the IK check and the paths verification plans."""
    table_fields(d, _CHECK, source, "check.")
    dflt = CheckSettings()
    kw = {}
    for k in ("min_manipulability", "min_payload_n"):
        kw[k] = _number(d, k, source, f"check.{k}", getattr(dflt, k))
        if kw[k] < 0:
            raise ConfigError(source, f"check.{k}", f"must be >= 0 (0: no floor), got {kw[k]:g}")
    n = _get(d, "diagonal_poses", int, source, "check.diagonal_poses", dflt.diagonal_poses)
    if n != 0 and n < 2:
        raise ConfigError(source, "check.diagonal_poses", f"must be 0 (no diagonal paths) or >= 2, got {n}")
    paths = d.get("paths", [])
    if not isinstance(paths, list) or not all(isinstance(x, dict) for x in paths):
        raise ConfigError(source, "check.paths", "expected [[check.paths]] tables (name, start, end, n)")
    out = []
    for i, x in enumerate(paths):
        f = f"check.paths[{i}]"
        table_fields(x, {"name", "start", "end", "n"}, source, f + ".")
        required_fields(x, ("start", "end", "n"), source, f + ".", "a path needs start, end and n")
        m = _get(x, "n", int, source, f"{f}.n")
        if m < 2:
            raise ConfigError(source, f"{f}.n", f"must be >= 2, got {m}")
        name = _get(x, "name", str, source, f"{f}.name", f"path {i + 1}")
        if name in [p.name for p in out]:
            raise ConfigError(source, f"{f}.name", f"duplicate path name {name!r}")
        out.append(NamedPath(name, PosePath(_parse_pose(x["start"], source, f"{f}.start"),
                                            _parse_pose(x["end"], source, f"{f}.end"), m)))
    return CheckSettings(diagonal_poses=n, paths=tuple(out), **kw)


def _check_pose_count(k: int, source: str) -> None:
    """Refuse more object poses than memory holds (each a float64 4x4) before making them."""
    from jaxsoft.sizes import Estimate, check_fits

    check_fits(Estimate(f"{source}: field 'poses.n': {k:,} object poses", 128.0 * k, 0.0), "give fewer poses")


def _parse_arm(d, source, i) -> ArmSpec:
    p = f"arms[{i}]."
    table_fields(d, _ARM, source, p)
    robot = _resolve_robot(_get(d, "robot", str, source, p + "robot"), source)
    check_robot_name(robot, source, p + "robot")
    name = _get(d, "name", str, source, p + "name", Path(robot).stem if robot.endswith(".urdf") else robot)
    limits = d.get("limits")
    if limits is not None and not isinstance(limits, str):
        raise ConfigError(source, p + "limits", f"expected a string, got {limits!r}")
    chain = {k: _get(d, k, str, source, p + k, "") or None for k in ("base_link", "tip_link")}
    joint_limits = None
    if "joint_limits_deg" in d:
        v = d["joint_limits_deg"]
        f = p + "joint_limits_deg"
        if not isinstance(v, list) or not v:
            raise ConfigError(source, f, f"expected one [lo, hi] pair per joint, got {v!r}")
        pairs = [_vector(x, 2, source, f"{f}[{j}]") for j, x in enumerate(v)]
        for j, (lo, hi) in enumerate(pairs):
            if not lo < hi:
                raise ConfigError(source, f"{f}[{j}]", f"expected lo < hi, got [{lo:g}, {hi:g}]")
        joint_limits = tuple((math.radians(lo), math.radians(hi)) for lo, hi in pairs)
    if "grasp" not in d:
        raise ConfigError(source, p + "grasp", "missing: give T_o_e as { xyz, euler_xzx_deg } or { matrix }")
    T_o_e = _parse_pose(d["grasp"], source, p + "grasp")
    if "base" not in d:
        raise ConfigError(source, p + "base", "missing: give x, y, z, a_deg, b_deg, c_deg (number = fixed, "
                                              "[min, max] = free)")
    b = d["base"]
    table_fields(b, _BASE, source, p + "base.")
    base = _parse_variables(b, BASE_VARS, BASE_KEYS, source, p + "base.")
    grasp_offset = ()
    if "grasp_offset" in d:
        g = d["grasp_offset"]
        table_fields(g, set(GRASP_KEYS), source, p + "grasp_offset.")
        grasp_offset = _parse_variables(g, GRASP_VARS, GRASP_KEYS, source, p + "grasp_offset.")
        if not any(v.free or v.value for v in grasp_offset):  # all fixed at 0: the grasp as given
            grasp_offset = ()
    allow_tilt = _get(b, "allow_tilt", bool, source, p + "base.allow_tilt", False)
    table = []
    t = d.get("table", {})
    table_fields(t, set(_TABLE), source, p + "table.")
    for key, spec_field in _TABLE.items():
        if key not in t:
            continue
        f = f"{p}table.{key}"
        v = t[key]
        if key in ("lower_m", "upper_m"):
            v = tuple(_vector(v, 3, source, f).tolist())
        elif key == "d_xyz_m":  # one size for x, y, z, or three
            v = tuple(_vector(v, 3, source, f).tolist()) if isinstance(v, list) else (number(v, f, source),) * 3
            if min(v) <= 0:
                raise ConfigError(source, f, f"bin sizes must be > 0 m, got {list(v)}")
        elif key in ("n_samples", "seed"):
            v = _get(t, key, int, source, f)
        elif key == "sampling":
            v = _get(t, key, str, source, f)
        else:
            v = number(v, f, source)
            if v <= 0:
                raise ConfigError(source, f, f"must be > 0, got {v}")
            if key.endswith("_deg"):
                v = math.radians(v)
        table.append((spec_field, v))
    arm = ArmSpec(name=name, robot=robot, limits=limits, T_o_e=T_o_e, base=base, table=tuple(table),
                  allow_tilt=allow_tilt, joint_limits=joint_limits, grasp_offset=grasp_offset, **chain)
    loaded = None
    if chain["base_link"] or chain["tip_link"] or joint_limits is not None or robot.endswith(".urdf"):
        loaded = _check_arm_robot(arm, source, p)
    elif limits is not None:
        _check_limit_set(robot, limits, source, p + "limits")
    if table:  # the overrides against the robot's default spec, reported here (not as "table spec")
        from jaxsoft.tables.spec import default_spec, replace_spec

        replace_spec(default_spec(loaded.name if loaded else robot, loaded), dict(table), source,
                     {f: f"{p}table.{k}" for k, f in _TABLE.items()})
    return arm


# Largest magnitude of a design variable in a config: a base or grasp offset beyond a
# kilometre, or an angle beyond two turns, is a typo (and 1e300 overflows the GA's float32).
MAX_VARIABLE_M, MAX_VARIABLE_DEG = 1000.0, 720.0


def _parse_variables(d: dict, names, keys, source: str, prefix: str) -> tuple[BaseVariable, ...]:
    """Design variables from a table of ``keys`` (missing: fixed at 0): a number is fixed,
    [min, max] free (min == max: fixed there); a key ending in _deg is in degrees (SI here)."""
    out = []
    for var, key in zip(names, keys):
        f = prefix + key
        v = d.get(key, 0.0)
        deg = key.endswith("_deg")
        to_si = math.radians if deg else float
        values = _vector(v, 2, source, f) if isinstance(v, list) else [number(v, f, source)]
        limit = MAX_VARIABLE_DEG if deg else MAX_VARIABLE_M
        if max(abs(x) for x in values) > limit:
            raise ConfigError(source, f, f"expected values within +-{limit:g} {'deg' if deg else 'm'}, "
                                         f"got {', '.join(f'{x:g}' for x in values)}")
        if isinstance(v, list):
            lo, hi = values
            if lo > hi:
                raise ConfigError(source, f, f"bounds [min, max] with min > max: [{lo:g}, {hi:g}]")
            out.append(BaseVariable(var, to_si(lo), to_si(hi), lo < hi))
        else:
            x = to_si(values[0])
            out.append(BaseVariable(var, x, x, False))
    return tuple(out)


def grasp_offsets_dict(g) -> dict:
    """Grasp variables g (6,) [m, rad] as result files write them: {dx, dy, dz [m], rx_deg,
    ry_deg, rz_deg} (the keys of ``[arms.grasp_offset]``)."""
    return {k: (exact_degrees(float(v)) if k.endswith("_deg") else float(v)) for k, v in zip(GRASP_KEYS, g)}


def _variables_dict(variables, keys) -> dict:
    """The config table of design variables (inverse of :func:`_parse_variables`)."""
    out = {}
    for v, key in zip(variables, keys):
        conv = exact_degrees if key.endswith("_deg") else float
        out[key] = [conv(v.lower), conv(v.upper)] if v.free else conv(v.value)
    return out


_PARETO = {"objectives", "population", "generations", "weights"}


def pareto_objective_kinds() -> tuple[str, ...]:
    """The names a ``[pareto]`` objective may take: "score" and the registered design terms."""
    from jaxsoft.placement.terms import DesignTerm, term_class, term_kinds

    return (PARETO_SCORE,) + tuple(k for k in term_kinds() if issubclass(term_class(k), DesignTerm))


def _parse_pareto(d, source) -> ParetoSettings:
    """``[pareto]``: the objectives by name, NSGA-II's sizes, the default pick's weights."""
    from jaxsoft import validate

    table_fields(d, _PARETO, source, "pareto.")
    dflt = ParetoSettings()
    objectives = d.get("objectives", list(dflt.objectives))
    choices = pareto_objective_kinds()
    if not isinstance(objectives, list) or not all(isinstance(o, str) for o in objectives):
        raise ConfigError(source, "pareto.objectives", f"expected a list of names (of {', '.join(choices)}), "
                                                       f"got {objectives!r}")
    for i, o in enumerate(objectives):
        if o not in choices:
            raise ConfigError(source, f"pareto.objectives[{i}]", f"unknown objective {o!r}: choose from "
                                                                 f"{', '.join(choices)}")
        if o in objectives[:i]:
            raise ConfigError(source, f"pareto.objectives[{i}]", f"objective {o!r} given twice")
    if len(objectives) < 2:
        raise ConfigError(source, "pareto.objectives", f"a front needs at least 2 objectives, got {objectives!r}")
    kw = {k: _get(d, k, int, source, f"pareto.{k}", getattr(dflt, k)) for k in ("population", "generations")}
    validate.integer(kw["population"], "pareto.population", source, lo=4)
    validate.integer(kw["generations"], "pareto.generations", source, lo=1)
    weights = ()
    if "weights" in d:
        w = _vector(d["weights"], len(objectives), source, "pareto.weights")
        if np.any(w < 0) or not w.sum() > 0:
            raise ConfigError(source, "pareto.weights", f"expected numbers >= 0, not all 0, got {w.tolist()}")
        weights = tuple(float(x) for x in w)
    return ParetoSettings(objectives=tuple(objectives), weights=weights, **kw)


def _check_limit_set(robot: str, limits: str, source: str, fieldname: str) -> None:
    """A shipped robot's joint-limit set by name (errors name the user's file, not the robot's)."""
    from jaxsoft.robot.registry import limit_sets, shipped_robots

    if robot not in shipped_robots():
        return
    choices = list(limit_sets(robot)) or ["urdf"]
    if limits not in choices:
        raise ConfigError(source, fieldname, f"unknown joint-limit set {limits!r} of {robot}: choose one of "
                                             f"{', '.join(choices)}")


def _resolve_robot(robot: str, source: str) -> str:
    """A relative URDF path resolved against the config file's folder (when it is there)."""
    if not robot.endswith(".urdf") or Path(robot).is_absolute() or not Path(source).is_file():
        return robot
    candidate = Path(source).parent / robot
    return str(candidate.resolve()) if candidate.exists() else robot


def _check_arm_robot(arm: ArmSpec, source: str, p: str):
    """Load the arm's robot now, so a bad URDF, link or limit override is reported against
    this file and field rather than half-way through a run. Returns the robot."""
    from jaxsoft.errors import JaxsoftError, LinkNotFoundError, ModelFileError

    if arm.limits is not None:
        _check_limit_set(arm.robot, arm.limits, source, p + "limits")
    try:
        robot = dataclasses.replace(arm, joint_limits=None).load_robot()
    except LinkNotFoundError as exc:
        which = "tip_link" if str(exc).startswith("tip") else "base_link"
        raise ConfigError(source, p + which, str(exc)) from None
    except (ModelFileError, JaxsoftError) as exc:
        raise ConfigError(source, p + "robot", str(exc)) from None
    if arm.joint_limits is not None:
        n = robot.n_joints
        if len(arm.joint_limits) != n:
            raise ConfigError(source, p + "joint_limits_deg", f"expected {n} [lo, hi] pairs, one per joint of "
                              f"{arm.robot_label} ({', '.join(robot.joint_names)}), got {len(arm.joint_limits)}")
        if any(robot.prismatic):
            raise ConfigError(source, p + "joint_limits_deg", f"{arm.robot_label} has prismatic joints, whose "
                              "limits are lengths: give the limits in its URDF instead")
    return robot


def _parse_terms(lst, source) -> tuple:
    """``[[terms]]``: each a table with the ``kind`` of a registered term and its fields."""
    from jaxsoft.placement.terms import term_class, term_kinds

    if not isinstance(lst, list) or not all(isinstance(t, dict) for t in lst):
        raise ConfigError(source, "terms", "expected [[terms]] tables (each with a kind and its fields)")
    out = []
    for i, d in enumerate(lst):
        kind = _get(d, "kind", str, source, f"terms[{i}].kind")
        cls = term_class(kind)
        if cls is None:
            raise ConfigError(source, f"terms[{i}].kind", f"unknown objective term {kind!r}: registered terms are "
                                                          f"{', '.join(term_kinds()) or '(none)'}")
        out.append(cls.from_config(d, source, f"terms[{i}]."))
    return tuple(out)


def check_robot_name(robot: str, source: str, fieldname: str) -> None:
    """Raise :class:`ConfigError` unless ``robot`` is a shipped robot or a URDF path."""
    from jaxsoft.robot.registry import shipped_robots

    from jaxsoft.robot.registry import package_urdf_names

    names = shipped_robots()
    if robot in names or robot.lower().endswith(".urdf") or robot in package_urdf_names():
        return
    raise ConfigError(source, fieldname, f"unknown robot {robot!r}: choose one of {', '.join(sorted(names))}, "
                                         "a URDF of example-robot-data by name (jaxsoft.robot_path) or a path "
                                         "to a URDF file")


# ---------------------------------------------------------------------------- writing

def task_to_dict(task: PlacementTask) -> dict:
    """The config dict of ``task``: what :func:`task_from_dict` parses back to the same task
    (poses and grasps as exact matrices, angles in degrees that convert back exactly)."""
    s = task.settings
    d = {"name": task.name}
    if task.description:
        d["description"] = task.description
    d |= {"object_mass_kg": float(task.object_mass_kg), "seed": int(s.seed), "poses": _poses_dict(task),
          "optimizer": {k: getattr(s, k) for k in _OPT}}
    if task.poses_as:
        d["poses"]["as"] = task.poses_as
    d["arms"] = [_arm_dict(a) for a in task.arms]
    if task.terms:
        d["terms"] = [t.to_config() for t in task.terms]
    if task.check != CheckSettings():
        c = task.check
        d["check"] = {"min_manipulability": c.min_manipulability, "min_payload_n": c.min_payload_n,
                      "diagonal_poses": c.diagonal_poses}
        if c.paths:
            d["check"]["paths"] = [{"name": p.name, "start": _pose_dict(p.path.T_start),
                                    "end": _pose_dict(p.path.T_end), "n": int(p.path.n)} for p in c.paths]
    if task.collision != CollisionSettings():
        d["collision"] = collision_to_dict(task.collision, _pose_dict)
    if task.pareto is not None:
        pa = task.pareto
        d["pareto"] = {"objectives": list(pa.objectives), "population": int(pa.population),
                       "generations": int(pa.generations)}
        if pa.weights:
            d["pareto"]["weights"] = [float(w) for w in pa.weights]
    return d


def save_task(task: PlacementTask, path) -> Path:
    """Write ``task`` as a TOML config to ``path`` atomically; :func:`load_task` reads it
    back to the same task (but for its ``source``). Returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path, "w") as f:
        f.write(to_toml(task_to_dict(task)))
    return path


def _pose_dict(T) -> dict:
    """{xyz, euler_xzx_deg} where those parse back to exactly T (the usual case for poses
    that were given so), else {matrix}."""
    T = np.asarray(T, float)
    xyz = [float(x) for x in T[:3, 3]]
    deg = [float(np.round(math.degrees(e), 9)) for e in matrix_to_euler_xzx(T[:3, :3])]
    if np.array_equal(pose_xyz_euler(np.array(xyz), np.deg2rad(deg)), T):
        return {"xyz": xyz, "euler_xzx_deg": deg}
    return {"matrix": [[float(x) for x in row] for row in T]}


def _poses_dict(task: PlacementTask) -> dict:
    ps = task.pose_set
    if ps is None or not np.array_equal(ps.poses(), task.object_poses):  # poses given (or changed) as a list
        ps = PoseList(task.object_poses)
    if isinstance(ps, PosePath):
        return {"kind": "path", "start": _pose_dict(ps.T_start), "end": _pose_dict(ps.T_end), "n": int(ps.n)}
    if isinstance(ps, PoseGrid):
        return {"kind": "grid", "center": _pose_dict(ps.T_center), "size_m": [float(v) for v in ps.size_m],
                "n": [int(v) for v in ps.n]}
    return {"kind": "list", "poses": [_pose_dict(T) for T in ps.T_w_o]}


def exact_degrees(rad: float) -> float:
    """Degrees that ``math.radians`` turns back into exactly ``rad`` (the parser's conversion),
    so that a saved task loads as it was."""
    d = math.degrees(rad)
    for c in (d, *_float_neighbours(d, 8)):
        if math.radians(c) == rad:
            return c
    return d


def _float_neighbours(x: float, n: int):
    up = down = x
    for _ in range(n):
        up, down = math.nextafter(up, math.inf), math.nextafter(down, -math.inf)
        yield up
        yield down


def _arm_dict(a: ArmSpec) -> dict:
    d = {"name": a.name, "robot": a.robot}
    if a.limits is not None:
        d["limits"] = a.limits
    for key in ("base_link", "tip_link"):
        if getattr(a, key):
            d[key] = getattr(a, key)
    if a.joint_limits is not None:
        d["joint_limits_deg"] = [[exact_degrees(lo), exact_degrees(hi)] for lo, hi in a.joint_limits]
    d["grasp"] = _pose_dict(a.T_o_e)
    base = _variables_dict(a.base, BASE_KEYS)
    if a.allow_tilt:
        base["allow_tilt"] = True
    d["base"] = base
    if a.grasp_offset:
        d["grasp_offset"] = _variables_dict(a.grasp_offset, GRASP_KEYS)
    field_key = {f: k for k, f in _TABLE.items()}
    table = {}
    for f, v in a.table:
        key = field_key[f]
        if key.endswith("_deg"):
            v = exact_degrees(v)
        elif isinstance(v, tuple):
            v = [float(x) for x in v]
        table[key] = v
    if table:
        d["table"] = table
    return d


_INLINE_KEYS = {"matrix", "xyz", "euler_xzx_deg"}  # a pose: written inline, { matrix = [...] }


def to_toml(data: dict) -> str:
    """TOML text of a config dict (tables, arrays of tables, inline poses; the subset of TOML
    that task configs use). tomllib reads it back to ``data``."""
    lines: list[str] = []
    _toml_table(lines, data, ())
    return "\n".join(lines).lstrip("\n") + "\n"


def _is_table(v) -> bool:
    return isinstance(v, dict) and not set(v) <= _INLINE_KEYS


def _is_table_array(v) -> bool:
    return isinstance(v, list) and bool(v) and all(_is_table(x) for x in v)


def _toml_table(lines, d: dict, path: tuple, header: str | None = None) -> None:
    if header:
        lines.extend(["", header])
    for k, v in d.items():
        if not (_is_table(v) or _is_table_array(v)):
            lines.append(f"{k} = {_toml_value(v)}")
    for k, v in d.items():
        name = ".".join((*path, k))
        if _is_table(v):
            _toml_table(lines, v, (*path, k), f"[{name}]")
        elif _is_table_array(v):
            for item in v:
                _toml_table(lines, item, (*path, k), f"[[{name}]]")


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        if not math.isfinite(v):
            raise ValueError(f"cannot write the non-finite number {v} to a task config")
        return repr(float(v))
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)  # a JSON string is a TOML basic string
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    if isinstance(v, (list, tuple)):
        if v and all(isinstance(x, dict) for x in v):  # inline poses: one per line
            return "[\n" + "".join(f"  {_toml_value(x)},\n" for x in v) + "]"
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to a task config")
