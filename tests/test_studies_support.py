"""Helpers shared by the study tests (no tests here): tiny task configs whose coarse tables
build in seconds, so the study tests never wait for the full Table 4.1 tables."""

from __future__ import annotations

import os
import textwrap
from pathlib import Path

# One Kaa arm, a 4-pose path; a coarse table (30 deg joint grid: 118 k configurations,
# 90 deg orientation bins) so a fresh CI machine builds it in a few seconds.
KAA_TASK = """
name = "{name}"
object_mass_kg = {mass}
[poses]
kind = "path"
n = 4
start = {{ xyz = [0.0, 0.0, -0.1], euler_xzx_deg = [0.0, 0.0, 0.0] }}
end = {{ xyz = [0.2, 0.0, 0.2], euler_xzx_deg = [0.0, 0.0, 0.0] }}
[optimizer]
population = {population}
generations = {generations}
[[arms]]
name = "kaa"
robot = "kaa"
limits = "sim"
grasp = {{ xyz = [0.0, -0.25, 0.0], euler_xzx_deg = [0.0, 90.0, 0.0] }}
[arms.base]
x = [-1.5, 1.5]
y = [-1.5, 1.5]
z = [-0.5, 0.5]
b_deg = [-180.0, 180.0]
[arms.table]
dq_deg = 30.0
d_rot_deg = 90.0
"""


def write_task(folder, name="tiny", *, mass=0.5, population=8, generations=6) -> Path:
    path = Path(folder) / f"{name}.toml"
    path.write_text(KAA_TASK.format(name=name, mass=mass, population=population, generations=generations))
    return path


def write_study(folder, text: str, name="study") -> Path:
    path = Path(folder) / f"{name}.toml"
    path.write_text(textwrap.dedent(text))
    return path


def shared_tmp(tmp_path_factory, name: str) -> Path:
    """A folder shared by the pytest-xdist workers of one session (tables built once)."""
    base = tmp_path_factory.getbasetemp()
    root = base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base
    path = root / name
    path.mkdir(parents=True, exist_ok=True)
    return path
