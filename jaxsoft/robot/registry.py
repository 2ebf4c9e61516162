"""The shipped robots (files in ``robots/``) and :func:`load_robot`.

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
import tomllib
from pathlib import Path

import numpy as np

from jaxsoft.errors import ConfigError, ModelFileError, RobotNotFoundError
from jaxsoft.robot.model import Robot
from jaxsoft.robot.soft_arm import soft_arm_limits, soft_arm_urdf
from jaxsoft.robot.urdf import load_urdf, pin_model_from_urdf, robot_from_pin_model


# The model files live in robots/ at the top of the repository (the package is installed
# editable from its checkout by `make`).
ROBOTS_DIR = Path(__file__).resolve().parents[2] / "robots"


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
    candidates = [f for f in (dist.files or []) if str(f).replace("\\", "/").endswith(relative)]
    if not candidates:
        raise ModelFileError(f"package {package!r} has no file {relative!r}")
    return Path(dist.locate_file(candidates[0]))


def limit_sets(name: str) -> dict[str, np.ndarray]:
    """Available joint-limit sets of a shipped soft arm, in degrees."""
    path, variant = shipped_robots()[name]
    params = _read_params(path)
    if params.get("kind") == "soft_arm":
        return soft_arm_limits(params, str(path))
    return {}


@functools.cache
def _load_shipped(name: str, limits: str | None) -> Robot:
    path, variant = shipped_robots()[name]
    params = _read_params(path)
    kind = params.get("kind")
    if kind == "soft_arm":
        model = pin_model_from_urdf(path, xml=soft_arm_urdf(params, str(path)))
        robot = robot_from_pin_model(model, "base", "tip", name=name, source=str(path))
        sets = soft_arm_limits(params, str(path))
        chosen = limits or params.get("limits", {}).get("default", next(iter(sets)))
        if chosen not in sets:
            raise ConfigError(str(path), "limits", f"unknown joint-limit set {chosen!r}: choose one of {', '.join(sets)}")
        lim = np.deg2rad(sets[chosen])
        return robot.with_limits(-lim, lim, chosen)
    if kind == "urdf":
        urdf = package_data_path(params["urdf_package"], params["urdf_path"])
        v = params["variants"][variant]
        model = pin_model_from_urdf(urdf)
        robot = robot_from_pin_model(model, v["base_link"], v["tip_link"], name=name, source=str(urdf))
        if limits not in (None, "urdf"):
            raise ConfigError(str(path), "limits", f"unknown joint-limit set {limits!r}: choose one of urdf")
        return robot.replace(limit_set="urdf")
    raise ConfigError(str(path), "kind", f"expected 'soft_arm' or 'urdf', got {kind!r}")


def robot_urdf(name: str) -> str:
    """URDF text of a shipped robot (generated for the soft arms)."""
    path, variant = shipped_robots()[name]
    params = _read_params(path)
    if params.get("kind") == "soft_arm":
        return soft_arm_urdf(params, str(path))
    return package_data_path(params["urdf_package"], params["urdf_path"]).read_text()


def load_robot(name_or_path: str | Path, base_link: str | None = None, tip_link: str | None = None,
               *, limits: str | None = None) -> Robot:
    """A shipped robot by name ("kaa", "king_louie", "baxter_left", "baxter_right"),
    optionally with a named joint-limit set (Kaa: "sim" = +-90 deg, "measured"), or
    the serial chain ``base_link -> tip_link`` of any URDF file (fixed joints folded in).
    """
    name = str(name_or_path)
    shipped = shipped_robots()
    if name in shipped and base_link is None and tip_link is None:
        return _load_shipped(name, limits)
    if name.lower().endswith(".urdf") or Path(name).exists():
        return load_urdf(name, base_link, tip_link)
    raise RobotNotFoundError(name, shipped)
