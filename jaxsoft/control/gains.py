"""Servo gains per robot from ``configs/servo_gains.toml`` (validated, unknown fields refused).

Layout: a table per robot with the shared settings, and a sub-table per method
(``transpose``, ``dls``) with ``kp``, ``kd``, ``kq`` (and ``dls_damping_m``). Angles in
the file are in degrees (fields ending in ``_deg``); :class:`ServoConfig` is SI.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np

from jaxsoft.control.servo import METHODS, ServoConfig
from jaxsoft.errors import ConfigError

DEFAULT_GAINS = Path(__file__).resolve().parents[2] / "configs" / "servo_gains.toml"

_SHARED = {"position_only": bool, "rate_hz": float, "joint_tol_deg": float, "joint_wait_s": float,
           "tol_pos_m": float, "tol_rot_deg": float, "settle_samples": int, "timeout_s": float,
           "dq_max_deg": float}
_METHOD = {"kp": list, "kd": list, "kq": list, "dls_damping_m": float}


def _typed(source, where, key, value, kind):
    if kind is bool:
        ok = isinstance(value, bool)
    elif kind is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif kind is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    else:
        ok = isinstance(value, list) and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
    if not ok:
        raise ConfigError(source, f"{where}.{key}", f"expected {kind.__name__}, got {value!r}")
    return value


def load_servo_config(robot, method: str = "transpose", path: str | Path | None = None) -> ServoConfig:
    """The :class:`ServoConfig` of ``robot`` (by its name) and ``method`` from the gains file."""
    path = Path(path) if path is not None else DEFAULT_GAINS
    source = str(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(source, "-", "file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(source, "-", f"not valid TOML ({exc})") from None
    if method not in METHODS:
        raise ConfigError(source, "method", f"expected one of {', '.join(METHODS)}, got {method!r}")
    name = robot.name
    if name not in data:
        raise ConfigError(source, name, f"no gains for this robot; the file has {', '.join(sorted(data))}")
    table = data[name]
    kw = {}
    for key, value in table.items():
        if key in METHODS:
            continue
        if key not in _SHARED:
            raise ConfigError(source, f"{name}.{key}", f"unknown field; expected one of {', '.join(sorted(_SHARED))}, "
                              f"{', '.join(METHODS)}")
        kw[key] = _typed(source, name, key, value, _SHARED[key])
    if method not in table:
        raise ConfigError(source, f"{name}.{method}", "missing: gains for this method")
    sub = table[method]
    for key, value in sub.items():
        if key not in _METHOD:
            raise ConfigError(source, f"{name}.{method}.{key}", f"unknown field; expected one of {', '.join(_METHOD)}")
        _typed(source, f"{name}.{method}", key, value, _METHOD[key])
    for key in ("kp", "kd", "kq"):
        if key not in sub:
            raise ConfigError(source, f"{name}.{method}.{key}", "missing")
    settings = dict(
        kp=np.asarray(sub["kp"], np.float32), kd=np.asarray(sub["kd"], np.float32), kq=np.asarray(sub["kq"], np.float32),
        method=method, position_only=kw.get("position_only", robot.n_joints < 6))
    conv = {"rate_hz": ("rate_hz", 1.0), "joint_tol_deg": ("joint_tol", np.pi / 180), "joint_wait_s": ("joint_wait_s", 1.0),
            "tol_pos_m": ("tol_pos", 1.0), "tol_rot_deg": ("tol_rot", np.pi / 180), "settle_samples": ("settle_samples", None),
            "timeout_s": ("timeout_s", 1.0), "dq_max_deg": ("dq_max", np.pi / 180)}
    for key, (field, scale) in conv.items():
        if key in kw:
            settings[field] = kw[key] if scale is None else float(kw[key]) * scale
    if "dls_damping_m" in sub:
        settings["dls_damping"] = float(sub["dls_damping_m"])
    return ServoConfig(**settings).validate(robot, f"{source} [{name}.{method}]")
