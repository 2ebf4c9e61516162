"""TOML text shared by the task-config tests (test_placement_task, test_planner,
test_planner_app, test_planner_browser): a task's head (:func:`path_task`: name, mass,
an object path, optimizer sizes), its arms (:func:`arm`), and the Kaa arm most of their
tasks carry (:data:`KAA_ARM`). The text is what a user would write, one field a line, so
that tests can edit it with ``str.replace``. Also the file errors every TOML config reader
shares (:func:`check_toml_file_errors`)."""

from __future__ import annotations

from pathlib import Path

import pytest

from jaxsoft.errors import ConfigError


def path_task(name: str, object_mass_kg: float, n: int, start: str, end: str, *, description: str | None = None,
              seed: int | None = None, population: int | None = None, generations: int | None = None) -> str:
    """A task's top-level fields, its ``[poses]`` path of ``n`` poses from ``start`` to ``end``
    (inline pose tables, e.g. ``{ xyz = [0.0, 0.0, 0.0] }``) and, with ``population``, an
    ``[optimizer]`` table; the arms follow (:func:`arm`)."""
    lines = [f'name = "{name}"']
    if description is not None:
        lines.append(f'description = "{description}"')
    lines.append(f"object_mass_kg = {object_mass_kg}")
    if seed is not None:
        lines.append(f"seed = {seed}")
    lines += ["", "[poses]", 'kind = "path"', f"n = {n}", f"start = {start}", f"end = {end}"]
    if population is not None:
        lines += ["", "[optimizer]", f"population = {population}", f"generations = {generations}"]
    return "\n" + "\n".join(lines) + "\n"


def arm(name: str, robot: str, grasp: str, base: dict, *, limits: str | None = None, table: dict | None = None) -> str:
    """An ``[[arms]]`` table: ``grasp`` an inline pose table, ``base`` and ``table`` (its
    ``[arms.table]``, when given) field -> TOML value text, in order; ``limits`` the
    joint-limit set (the robot file's default without)."""
    lines = ["", "[[arms]]", f'name = "{name}"', f'robot = "{robot}"']
    if limits is not None:
        lines.append(f'limits = "{limits}"')
    lines += [f"grasp = {grasp}", "[arms.base]"] + [f"{k} = {v}" for k, v in base.items()]
    if table is not None:
        lines += ["[arms.table]"] + [f"{k} = {v}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


def kaa_arm(limits: str | None = None, table: dict | None = None) -> str:
    """Kaa holding the object from -y (the gripper turned 90 deg about the object's z), its
    base upright on the floor anywhere in x, y in [-2, 0] m, at any heading; with the
    joint-limit set ``limits`` (the robot file's default without) and ``table``."""
    return arm("kaa", "kaa", "{ xyz = [0.0, -0.25, 0.0], euler_xzx_deg = [0.0, 90.0, 0.0] }",
               {"x": "[-2.0, 0.0]", "y": "[-2.0, 0.0]", "z": "0.0", "b_deg": "[-180.0, 180.0]"},
               limits=limits, table=table)


KAA_ARM = kaa_arm()


def folder_with(tmp_path_factory, prefix: str, file_name: str, text: str) -> Path:
    """A new folder for a test module holding one config file ``file_name`` with ``text``."""
    folder = tmp_path_factory.mktemp(prefix)
    (folder / file_name).write_text(text)
    return folder


def check_toml_file_errors(load, missing, broken) -> None:
    """``load`` (a TOML config reader) refuses a ``missing`` file and a ``broken`` one (not
    TOML) with a :class:`ConfigError` saying so."""
    with pytest.raises(ConfigError, match="no such file"):
        load(missing)
    with pytest.raises(ConfigError, match="not valid TOML"):
        load(broken)
