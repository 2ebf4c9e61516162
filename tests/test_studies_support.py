"""Helpers shared by the study tests (no tests here): tiny task configs whose coarse tables
build in seconds, so the study tests never wait for the full Table 4.1 tables; the table
cache they share (the fixture ``cache``); a study database read after its writer was
SIGKILLed."""

from __future__ import annotations

import os
import signal
import textwrap
from pathlib import Path

import pytest

from jaxsoft.studies import StudyStore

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


def task_folder(tmp_path_factory, prefix: str) -> Path:
    """A new folder for a test module, holding the task tiny.toml (write_task's defaults)."""
    folder = tmp_path_factory.mktemp(prefix)
    write_task(folder, "tiny")
    return folder


def study_head(name: str, seeds: int = 3) -> str:
    """A study file's top: its name, ``seeds`` seeds and no IK check by default (the study
    tests never wait for one); its sweeps follow."""
    return f'name = "{name}"\nseeds = {seeds}\n[overrides]\nik_check = false\n'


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


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """The study tests' table cache, one folder for the session (a fixture: import it)."""
    return shared_tmp(tmp_path_factory, "studies-tables")


def killed_rows(proc, db) -> list:
    """SIGKILL ``proc``, a process writing the study database ``db``; the rows it left,
    after SQLite's integrity check of the file passed."""
    proc.send_signal(signal.SIGKILL)
    proc.wait(30)
    with StudyStore(db) as store:
        assert store.integrity_check() == "ok"
        return store.records()
