"""The shipped robots (files in ``jaxsoft/data/robots/``, the checkout's ``robots/``),
:func:`load_robot` and :func:`robot_path`.

A robot's file holds everything jaxsoft knows about it: its model (or the URDF it comes
from), its joint-limit sets, and the defaults other parts read with
:func:`robot_settings`: ``[table]`` (the workspace table's bounds, bins, joint step and
sampling; :func:`jaxsoft.tables.default_spec`) and ``[servo]`` (the hybrid servo's
settings and each servo law's gains; :func:`jaxsoft.control.gains.load_servo_config`).
Adding a robot is adding its file.
"""

from __future__ import annotations

import functools
import importlib.metadata
import logging
import tomllib
from pathlib import Path

import numpy as np

from jaxsoft.errors import ConfigError, InputDataError, ModelFileError, RobotNotFoundError
from jaxsoft.robot.model import Robot
from jaxsoft.robot.soft_arm import soft_arm_limits, soft_arm_urdf
from jaxsoft.robot.urdf import load_urdf
from jaxsoft.shipped import robots_dir

# The robot files are package data (jaxsoft/data/robots), so an installed wheel has them.
ROBOTS_DIR = robots_dir()

# The distribution whose URDFs robot_path() and load_robot() find by name or relative path.
URDF_PACKAGE = "example-robot-data"


def _robot_files() -> dict[str, Path]:
    return {p.stem: p for p in sorted(ROBOTS_DIR.glob("*.toml"))}


@functools.cache
def _read_params(path: Path) -> dict:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise ModelFileError(f"{path}: not valid TOML ({exc})") from None


def shipped_robots() -> dict[str, tuple[Path, str | None]]:
    """{robot name: (parameter file, URDF variant or None)} for every shipped robot."""
    out = {}
    for stem, path in _robot_files().items():
        params = _read_params(path)
        variants = params.get("variants")
        if variants:
            for v in variants:
                out[v] = (path, v)
        else:
            out[params.get("name", stem)] = (path, None)
    return out


def robot_settings(name: str, section: str) -> tuple[dict | None, str]:
    """A shipped robot's ``[section]`` table and the file it is in (for error messages).

    ``name`` is a shipped robot (a URDF variant reads ``[variants.NAME.section]`` if the
    file has one, else the file's ``[section]``) or the ``name`` of a robot file. Returns
    ``(None, "")`` for a robot that is not shipped and ``(None, path)`` for a file without
    that section.
    """
    shipped = shipped_robots()
    if name in shipped:
        path, variant = shipped[name]
    else:
        by_file = {_read_params(p).get("name", stem): p for stem, p in _robot_files().items()}
        if name not in by_file:
            return None, ""
        path, variant = by_file[name], None
    params = _read_params(path)
    table = params.get(section)
    if variant is not None:
        table = params["variants"][variant].get(section, table)
    if table is not None and not isinstance(table, dict):
        raise ConfigError(str(path), section, f"expected a table [{section}], got {table!r}")
    return table, str(path)


def package_data_path(package: str, relative: str) -> Path:
    """A file that an installed distribution ships (found through its metadata)."""
    try:
        dist = importlib.metadata.distribution(package)
    except importlib.metadata.PackageNotFoundError:
        raise ModelFileError(f"package {package!r} is not installed (pip install {package})") from None
    rel = relative.replace("\\", "/").lstrip("/")
    candidates = [f for f in (dist.files or []) if ("/" + str(f).replace("\\", "/")).endswith("/" + rel)]
    if not candidates:
        raise ModelFileError(f"package {package!r} has no file {relative!r}")
    return Path(dist.locate_file(candidates[0]))


@functools.cache
def _package_urdfs(package: str = URDF_PACKAGE) -> dict[str, tuple[Path, ...]]:
    """{file stem: URDF paths} of every URDF an installed distribution ships."""
    try:
        dist = importlib.metadata.distribution(package)
    except importlib.metadata.PackageNotFoundError:
        return {}
    out: dict[str, list] = {}
    for f in dist.files or []:
        if str(f).endswith(".urdf"):
            out.setdefault(Path(str(f)).stem, []).append(Path(dist.locate_file(f)))
    return {k: tuple(v) for k, v in sorted(out.items())}


def package_urdf_names() -> tuple[str, ...]:
    """Names (file stems) of the URDFs example-robot-data ships, that :func:`robot_path`
    and :func:`load_robot` take."""
    return tuple(_package_urdfs())


def robot_path(name: str) -> Path:
    """The URDF file of a robot: a shipped robot built from a URDF ("baxter_left"), a URDF
    that example-robot-data ships, by its file name ("panda", "kinova", "ur5_robot") or by
    its path inside the package ("panda_description/urdf/panda.urdf").

    The soft arms have no URDF file (theirs is generated from their robot file:
    ``jaxsoft robots --urdf kaa``). ModelFileError lists the names when none matches.
    """
    name = str(name)
    shipped = shipped_robots()
    if name in shipped:
        path, variant = shipped[name]
        params = _read_params(path)
        if params.get("kind") != "urdf":
            raise ModelFileError(f"{name} has no URDF file: its URDF is generated from {path} "
                                 f"(jaxsoft robots --urdf {name} prints it)")
        return package_data_path(params["urdf_package"], params["urdf_path"])
    if "/" in name or name.endswith(".urdf"):
        return package_data_path(URDF_PACKAGE, name)
    urdfs = _package_urdfs()
    stem = name[:-5] if name.endswith(".urdf") else name
    if stem in urdfs:
        if len(urdfs[stem]) > 1:
            rel = [str(p).split("/robots/", 1)[-1] for p in urdfs[stem]]
            raise ModelFileError(f"{len(rel)} URDFs of {URDF_PACKAGE} are called {stem}.urdf: give one of "
                                 f"{', '.join(rel)}")
        return urdfs[stem][0]
    raise ModelFileError(f"no robot {name!r}: give a shipped robot ({', '.join(sorted(shipped))}), a URDF of "
                         f"{URDF_PACKAGE} ({', '.join(urdfs) or 'not installed'}) or a path to a URDF file")


def _shipped_file(name: str) -> tuple[Path, str | None, dict]:
    """A shipped robot's file, its variant (a URDF robot's arm) and what the file holds."""
    path, variant = shipped_robots()[name]
    return path, variant, _read_params(path)


def limit_sets(name: str) -> dict[str, np.ndarray]:
    """Available joint-limit sets of a shipped soft arm, in degrees."""
    path, _, params = _shipped_file(name)
    if params.get("kind") == "soft_arm":
        return soft_arm_limits(params, str(path))
    return {}


@functools.cache
def _load_shipped(name: str, limits: str | None, base_link: str | None, tip_link: str | None) -> Robot:
    """A shipped robot, parsed once per machine: kept in the compilation cache's folder
    (``robots/``, keyed by the robot file, the URDF it names, the jaxsoft sources and
    Pinocchio's version) so that a later process skips Pinocchio's import and parse
    (0.15-0.3 s); not kept when the parse logged a warning (a later process would not
    repeat it) or with the compilation cache off."""
    import hashlib
    import pickle

    from jaxsoft.compile_cache import compilation_cache_dir, sources_digest

    path, variant, params = _shipped_file(name)
    folder = compilation_cache_dir()
    stored = None
    if folder is not None:
        urdf = package_data_path(params["urdf_package"], params["urdf_path"]) if params.get("kind") == "urdf" else None
        key = repr((name, limits, base_link, tip_link, str(path), path.read_bytes(), urdf.read_bytes() if urdf else b"",
                    sources_digest(), _pinocchio_version()))
        stored = folder / "robots" / f"{name}-{hashlib.sha256(key.encode()).hexdigest()[:32]}.pkl"
        try:
            robot = pickle.loads(stored.read_bytes())
            if isinstance(robot, Robot):
                return robot
        except (OSError, pickle.UnpicklingError, EOFError, AttributeError, ImportError):
            pass  # not stored yet (or a broken file): parse
    warnings = _Collect()
    logger = logging.getLogger("jaxsoft.robot")
    logger.addHandler(warnings)
    try:
        robot = _parse_shipped(name, limits, base_link, tip_link, path, variant, params)
    finally:
        logger.removeHandler(warnings)
    if stored is not None and not warnings.records:
        from jaxsoft.files import atomic_open

        try:
            stored.parent.mkdir(parents=True, exist_ok=True)
            with atomic_open(stored, "wb") as f:
                pickle.dump(robot, f)  # the user's own cache, like the compiled programs beside it
        except OSError as exc:
            logging.getLogger(__name__).info("robot %s not kept in %s: %s", name, stored.parent, exc)
    return robot


class _Collect(logging.Handler):
    """The warnings logged while a robot is parsed."""

    def __init__(self):
        super().__init__(level=logging.WARNING)
        self.records = []

    def emit(self, record):
        self.records.append(record)


def _pinocchio_version() -> str:
    try:
        return importlib.metadata.version("pin")
    except importlib.metadata.PackageNotFoundError:
        return "?"


def _parse_shipped(name: str, limits, base_link, tip_link, path: Path, variant, params) -> Robot:
    kind = params.get("kind")
    if kind == "soft_arm":
        robot = load_urdf(path, base_link or "base", tip_link or "tip", name=name,
                          xml=soft_arm_urdf(params, str(path)))
        sets = soft_arm_limits(params, str(path))
        chosen = limits or params.get("limits", {}).get("default", next(iter(sets)))
        if chosen not in sets:
            raise ConfigError(str(path), "limits", f"unknown joint-limit set {chosen!r}: choose one of {', '.join(sets)}")
        # The set lists the arm's joints j1..jn; a changed chain takes its own joints' entries.
        lim = np.deg2rad(sets[chosen])[[int(j[1:]) - 1 for j in robot.joint_names]]
        return robot.with_limits(-lim, lim, chosen)
    if kind == "urdf":
        urdf = package_data_path(params["urdf_package"], params["urdf_path"])
        v = params["variants"][variant]
        robot = load_urdf(urdf, base_link or v["base_link"], tip_link or v["tip_link"], name=name)
        if limits not in (None, "urdf"):
            raise ConfigError(str(path), "limits", f"unknown joint-limit set {limits!r}: choose one of urdf")
        return robot.replace(limit_set="urdf")
    raise ConfigError(str(path), "kind", f"expected 'soft_arm' or 'urdf', got {kind!r}")


def robot_urdf(name: str) -> str:
    """URDF text of a shipped robot (generated for the soft arms)."""
    path, _, params = _shipped_file(name)
    if params.get("kind") == "soft_arm":
        return soft_arm_urdf(params, str(path))
    return package_data_path(params["urdf_package"], params["urdf_path"]).read_text()


def load_robot(name_or_path: str | Path, base_link: str | None = None, tip_link: str | None = None,
               *, limits: str | None = None, joint_limits=None) -> Robot:
    """A robot arm as a :class:`Robot` (a serial chain, fixed joints folded in).

    ``name_or_path``: a shipped robot ("kaa", "king_louie", "baxter_left", "baxter_right");
    a URDF file; or a URDF of example-robot-data by name or by its path in that package
    (see :func:`robot_path`: "panda", "panda_description/urdf/panda.urdf").

    ``base_link``, ``tip_link``: the chain's ends. A shipped robot has its own (and takes
    others: ``load_robot("baxter_left", tip_link="left_hand")``); for a URDF the default
    base is its root link and the default tip the one leaf with the most movable joints
    below it (a ModelFileError lists the candidates when several tie).

    ``limits``: a named joint-limit set of a shipped soft arm (Kaa: "sim" = +-90 deg,
    "measured"); URDF arms have one set, "urdf" (their files' limits; continuous joints
    have none). ``joint_limits``: (n, 2) [lo, hi] per chain joint [rad] replacing them
    (limit set "config"; infinite values make a joint continuous).
    """
    robot = _load(str(name_or_path), base_link, tip_link, limits)
    if joint_limits is None:
        return robot
    lim = np.asarray(joint_limits, float)
    if lim.shape != (robot.n_joints, 2) or np.any(np.isnan(lim)) or not np.all(lim[:, 0] < lim[:, 1]):
        raise InputDataError(f"load_robot: joint_limits must be {robot.n_joints} pairs [lo, hi] with lo < hi "
                             f"[rad], one per joint of {robot.name} ({', '.join(robot.joint_names)}), got "
                             f"{lim.tolist()}")
    return robot.with_limits(lim[:, 0], lim[:, 1], "config")


def _load(name: str, base_link, tip_link, limits) -> Robot:
    shipped = shipped_robots()
    if name in shipped:
        return _load_shipped(name, limits, base_link, tip_link)
    if limits not in (None, "urdf"):
        raise ConfigError(name, "limits", f"unknown joint-limit set {limits!r}: a URDF has one, 'urdf' "
                          "(its own limits)")
    path = Path(name)
    if not path.exists() and (name.endswith(".urdf") or "/" in name):
        try:  # a path inside example-robot-data, e.g. panda_description/urdf/panda.urdf
            path = package_data_path(URDF_PACKAGE, name)
        except ModelFileError:
            pass  # load_urdf says the file does not exist
    elif not path.exists() and name in _package_urdfs():
        path = robot_path(name)
    if path.exists() or name.endswith(".urdf"):
        return load_urdf(path, base_link, tip_link).replace(limit_set="urdf")
    raise RobotNotFoundError(name, shipped)
