"""Servo settings and gains of a robot: its file's ``[servo]`` table, or a gains file.

Layout: the settings every law shares, and a sub-table per servo law (its name in
:mod:`jaxsoft.control.laws`) with that law's gains, named as the law's gains class
declares them (for ``transpose`` and ``dls``: ``kp``, ``kd``, ``kq``, and ``damping_m``
for ``dls``). A robot file (``robots/NAME.toml``) has them as ``[servo]`` and
``[servo.LAW]``; a user's gains file as ``[NAME]`` and ``[NAME.LAW]`` for each robot it
tunes, and replaces the robot file's table. A law's table may also set a shared setting
for that law alone (the MPC acts from the first tick: ``joint_wait_s = 0``). Angles are
in degrees (fields ending in ``_deg``); :class:`ServoConfig` is SI with units in its
field names. Everything is validated; unknown fields are refused with the valid ones
listed.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from jaxsoft.control.laws import gain_specs, get_law, law_names
from jaxsoft.control.servo import ServoConfig
from jaxsoft.errors import ConfigError

# Shared settings: file key -> (ServoConfig field, type, scale to SI; None keeps the value).
_SHARED = {"position_only": ("position_only", bool, None), "rate_hz": ("rate_hz", float, 1.0),
           "joint_tol_deg": ("joint_tol_rad", float, np.pi / 180), "joint_wait_s": ("joint_wait_s", float, 1.0),
           "tol_pos_m": ("tol_pos_m", float, 1.0), "tol_rot_deg": ("tol_rot_rad", float, np.pi / 180),
           "settle_samples": ("settle_samples", int, None), "timeout_s": ("timeout_s", float, 1.0),
           "dq_max_deg": ("dq_max_rad", float, np.pi / 180)}


def _typed(source, where, value, kind):
    if kind is bool:
        ok = isinstance(value, bool)
    elif kind is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif kind is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    else:
        ok = isinstance(value, list) and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
    if not ok:
        raise ConfigError(source, where, f"expected {'a list of numbers' if kind is list else kind.__name__}, "
                          f"got {value!r}")
    return value


def read_gains_file(path: str | Path) -> dict:
    """The parsed TOML of a gains file (errors name the file)."""
    from jaxsoft.reading import read_toml

    return read_toml(path, "a gains file (TOML)")


def config_from_table(robot, law: str, table: dict, source: str, where: str) -> ServoConfig:
    """The :class:`ServoConfig` of ``robot`` and ``law`` from one robot's gains table
    (``where`` is the table's name in ``source``, for errors)."""
    spec = get_law(law, source, "method")
    laws = law_names()
    settings = {}
    for key, value in table.items():
        if key in laws:
            continue
        if key not in _SHARED:
            raise ConfigError(source, f"{where}.{key}", f"unknown field; expected one of {', '.join(sorted(_SHARED))}, "
                              f"or a servo law's table ({', '.join(laws)})")
        name, kind, scale = _SHARED[key]
        value = _typed(source, f"{where}.{key}", value, kind)
        settings[name] = value if scale is None else float(value) * scale
    settings.setdefault("position_only", robot.n_joints < 6)
    if law not in table:
        raise ConfigError(source, f"{where}.{law}", "missing: gains for this servo law")
    fields = gain_specs(spec.gains)
    sub = table[law]
    if not isinstance(sub, dict):
        raise ConfigError(source, f"{where}.{law}", f"expected a table of gains, got {sub!r}")
    gains = {}
    for key, value in sub.items():
        if key in _SHARED:  # a law's table may override a shared setting for that law
            name, kind, scale = _SHARED[key]
            value = _typed(source, f"{where}.{law}.{key}", value, kind)
            settings[name] = value if scale is None else float(value) * scale
            continue
        if key not in fields:
            raise ConfigError(source, f"{where}.{law}.{key}", "unknown field; expected one of "
                              + ", ".join(f"{k} [{s.unit}]" for k, s in fields.items())
                              + f", or a shared setting ({', '.join(sorted(_SHARED))})")
        g = fields[key]
        kind = list if g.size != "scalar" else (int if g.integer else float)
        value = _typed(source, f"{where}.{law}.{key}", value, kind)
        gains[key] = value if g.static else np.asarray(value, np.float32)
    for key in (f.name for f in dataclasses.fields(spec.gains) if f.default is dataclasses.MISSING):
        if key not in gains:
            raise ConfigError(source, f"{where}.{law}.{key}", f"missing ({fields[key].doc} [{fields[key].unit}])")
    config = ServoConfig(gains=spec.gains(**gains), law=law, **settings)
    return config.validate(robot, f"{source} [{where}.{law}]")


def load_servo_config(robot, method: str = "dls", path: str | Path | None = None) -> ServoConfig:
    """The :class:`ServoConfig` of ``robot`` and servo law ``method``: from the robot
    file's ``[servo]`` table, or from the gains file ``path`` (its ``[robot.name]`` table)."""
    if path is None:
        from jaxsoft.robot.registry import robot_settings

        table, source = robot_settings(robot.name, "servo")
        get_law(method, source or robot.name, "method")
        if table is None:
            raise ConfigError(source or robot.name, "servo", f"no servo gains for {robot.name}: add a [servo] table "
                              f"to its robot file, or give a gains file with a [{robot.name}] table (--gains)")
        return config_from_table(robot, method, table, source, "servo")
    source = str(path)
    data = read_gains_file(path)
    get_law(method, source, "method")
    if robot.name not in data:
        raise ConfigError(source, robot.name, f"no gains for this robot; the file has {', '.join(sorted(data))}")
    if not isinstance(data[robot.name], dict):
        raise ConfigError(source, robot.name, f"expected a table [{robot.name}] of servo settings, got "
                                              f"{data[robot.name]!r}")
    return config_from_table(robot, method, data[robot.name], source, robot.name)
