"""The TOML description of a real arm for the agent: joints, limits, rate, ROS topics.

A real arm's limits are the hardware's (for Kaa the measured ones, thesis Sec. 5.3), not
the simulation's, so they are written out here rather than taken from the robot model;
the file is read with the standard library only (the ROS agent has no NumPy)::

    name = "kaa"                            # the robot model jaxsoft plans with
    joint_names = ["j1", "j2", "j3", "j4", "j5", "j6"]
    q_min_deg = [-35, -45, -57, -75, -80, -60]
    q_max_deg = [35, 45, 57, 75, 80, 60]
    dq_max_deg_s = 30                       # one number, or one per joint
    rate_hz = 300                           # the rate commands are sent at

    [ros]
    command_topic = "/kaa/joint_position_controller/command"
    command_type = "std_msgs/Float64MultiArray"   # or "baxter_core_msgs/JointCommand"
    state_topic = "/kaa/joint_states"             # sensor_msgs/JointState
    tip_topic = "/vive/kaa_tip"                   # optional: geometry_msgs/PoseStamped in the arm's base frame
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import NamedTuple

from jaxsoft.bridge.arm import ArmInfo
from jaxsoft.bridge.protocol import MAX_JOINTS
from jaxsoft.errors import ConfigError

COMMAND_TYPES = ("std_msgs/Float64MultiArray", "baxter_core_msgs/JointCommand")
_TOP = {"name": str, "joint_names": list, "q_min_deg": list, "q_max_deg": list, "dq_max_deg_s": (int, float, list),
        "rate_hz": (int, float), "ros": dict}
_ROS = {"command_topic": str, "command_type": str, "state_topic": str, "tip_topic": str}


class RosTopics(NamedTuple):
    command_topic: str
    command_type: str
    state_topic: str
    tip_topic: str | None = None


class ArmSpec(NamedTuple):
    info: ArmInfo
    ros: RosTopics | None
    source: str


def _number_list(source, field, value, n):
    if not (isinstance(value, list) and len(value) == n
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)):
        raise ConfigError(source, field, f"expected {n} finite numbers (one per joint), got {value!r}")
    return [float(v) for v in value]


def load_arm_file(path) -> ArmSpec:
    """Read and validate an arm file; raises ConfigError naming the file and field."""
    from jaxsoft.reading import read_toml

    source = str(path)
    data = read_toml(path, "an arm file (TOML)")
    for key, value in data.items():
        if key not in _TOP:
            raise ConfigError(source, key, f"unknown field; expected one of {', '.join(_TOP)}")
        if not isinstance(value, _TOP[key]) or isinstance(value, bool):
            raise ConfigError(source, key, f"wrong type: got {value!r}")
    for key in ("name", "joint_names", "q_min_deg", "q_max_deg", "dq_max_deg_s", "rate_hz"):
        if key not in data:
            raise ConfigError(source, key, "missing")
    names = data["joint_names"]
    n = len(names)
    if not (1 <= n <= MAX_JOINTS and all(isinstance(v, str) and v and "\n" not in v for v in names)
            and len(set(names)) == n):
        raise ConfigError(source, "joint_names", f"expected 1 to {MAX_JOINTS} distinct names, got {names!r}")
    lo = _number_list(source, "q_min_deg", data["q_min_deg"], n)
    hi = _number_list(source, "q_max_deg", data["q_max_deg"], n)
    for i, (a, b) in enumerate(zip(lo, hi)):
        if not a < b:
            raise ConfigError(source, "q_min_deg", f"joint {names[i]}: minimum {a:g} deg must be below maximum {b:g}")
    dq = data["dq_max_deg_s"]
    dq = _number_list(source, "dq_max_deg_s", dq if isinstance(dq, list) else [dq] * n, n)
    if min(dq) <= 0:
        raise ConfigError(source, "dq_max_deg_s", f"expected positive velocities [deg/s], got {data['dq_max_deg_s']!r}")
    rate = float(data["rate_hz"])
    if not (math.isfinite(rate) and 0 < rate <= 10000):
        raise ConfigError(source, "rate_hz", f"expected a rate in (0, 10000] Hz, got {data['rate_hz']!r}")
    ros = None
    if "ros" in data:
        table = data["ros"]
        for key, value in table.items():
            if key not in _ROS:
                raise ConfigError(source, f"ros.{key}", f"unknown field; expected one of {', '.join(_ROS)}")
            if not isinstance(value, str):
                raise ConfigError(source, f"ros.{key}", f"expected a string, got {value!r}")
            if key != "command_type" and not value.startswith("/"):
                raise ConfigError(source, f"ros.{key}", f"expected a topic name starting with '/', got {value!r}")
        ctype = table.get("command_type", COMMAND_TYPES[0])
        if ctype not in COMMAND_TYPES:
            raise ConfigError(source, "ros.command_type", f"expected one of {', '.join(COMMAND_TYPES)}, got {ctype!r}")
        for key in ("command_topic", "state_topic"):
            if key not in table:
                raise ConfigError(source, f"ros.{key}", "missing")
        ros = RosTopics(table["command_topic"], ctype, table["state_topic"], table.get("tip_topic"))
    rad = math.pi / 180
    info = ArmInfo(data["name"], tuple(names), tuple(v * rad for v in lo), tuple(v * rad for v in hi),
                   tuple(v * rad for v in dq), rate, has_tip=ros is not None and ros.tip_topic is not None)
    return ArmSpec(info, ros, source)
