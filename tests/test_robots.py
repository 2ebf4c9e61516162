"""Shipped robot models, the mass model (Eqs. 4.2-4.3), URDF loading errors, and the CLI."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import jaxsoft
from jaxsoft.errors import ConfigError, LinkNotFoundError, ModelFileError, RobotNotFoundError
from jaxsoft.robot.soft_arm import segment_mass_model

from conftest import panda_urdf


def test_kaa_limit_sets():
    sim = jaxsoft.load_robot("kaa")
    measured = jaxsoft.load_robot("kaa", limits="measured")
    np.testing.assert_allclose(np.rad2deg(sim.q_max), 90.0)
    np.testing.assert_allclose(np.rad2deg(measured.q_max), [35, 45, 57, 75, 80, 60])
    np.testing.assert_allclose(measured.q_min, -measured.q_max)
    assert sim.fingerprint() != measured.fingerprint()
    assert abs(sim.reach - 2.0) < 1e-9 and sim.n_joints == 6


def test_king_louie_and_baxter():
    kl = jaxsoft.load_robot("king_louie")
    assert kl.n_joints == 4 and abs(kl.reach - 1.0) < 1e-9
    b = jaxsoft.load_robot("baxter_left")
    assert b.n_joints == 7
    np.testing.assert_allclose(b.tau_max, [50, 50, 50, 50, 15, 15, 15])
    assert b.joint_names[0] == "left_s0"


def test_mass_model_matches_eq_4_2_by_hand():
    # One segment: joint 1 (0.2 m, 1 kg), link 1 m of 0.5 kg with 2 hoses of 0.1 kg/m,
    # joint 2 (0.4 m, 2 kg). Eq. 4.2 by hand:
    m = 0.5 + 0.5 + 0.2 + 1.0
    p = (0.5 * 0.05 + 0.7 * 0.5 + 1.0 * (1.0 - 0.1)) / m
    segs = segment_mass_model([1.0, 1.0], [0.2, 0.4], [1.0, 2.0], [0.5, 0.5], [2, 2], 0.1, 0.0, [0.1, 0.1])
    assert abs(segs[0].mass - m) < 1e-12
    assert abs(segs[0].com_x - p) < 1e-12


def test_kaa_mass_comes_from_the_mass_model(kaa):
    import tomllib

    from jaxsoft.robot.registry import ROBOTS_DIR

    params = tomllib.loads((ROBOTS_DIR / "kaa.toml").read_text())
    mm, g = params["mass_model"], params["geometry"]
    total = (sum(mm["joint_mass_kg"]) - mm["joint_mass_kg"][0] / 2 + sum(mm["link_mass_kg"])
             + sum(n * mm["hose_density_kg_per_m"] * l for n, l in zip(mm["hoses_per_link"], g["link_length_m"]))
             + mm["tip_mass_kg"])
    assert abs(float(np.sum(kaa.mass)) - total) < 1e-9


def test_unknown_robot_lists_choices():
    with pytest.raises(RobotNotFoundError, match="kaa.*king_louie"):
        jaxsoft.load_robot("kaaa")


def test_unknown_link_lists_links():
    with pytest.raises(LinkNotFoundError, match="panda_link0"):
        jaxsoft.load_robot(str(panda_urdf()), "panda_link0", "no_such_link")


def test_missing_and_malformed_urdf(tmp_path):
    with pytest.raises(ModelFileError, match="does not exist"):
        jaxsoft.load_robot(str(tmp_path / "none.urdf"))
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'></robot")
    with pytest.raises(ModelFileError, match="bad.urdf"):
        jaxsoft.load_robot(str(bad))


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "jaxsoft.cli.main", *args], capture_output=True, text=True)


def test_cli_robots_and_one_line_errors(tmp_path):
    out = _cli("robots")
    assert out.returncode == 0 and "kaa" in out.stdout and "baxter_left" in out.stdout
    err = _cli("check", "--robot", "nope")
    assert err.returncode == 2
    assert len(err.stderr.strip().splitlines()) == 1 and "kaa" in err.stderr
    bad = tmp_path / "bad.urdf"
    bad.write_text("not xml")
    err = _cli("check", "--robot", str(bad))
    assert err.returncode == 2 and len(err.stderr.strip().splitlines()) == 1


def test_every_subcommand_has_help():
    from jaxsoft.cli.main import _subcommand_modules

    for name in _subcommand_modules():
        out = _cli(name, "--help")
        assert out.returncode == 0, name
        assert "usage" in out.stdout


def test_import_is_fast_and_light():
    code = ("import time, sys; t = time.perf_counter(); import jaxsoft; dt = time.perf_counter() - t; "
            "heavy = [m for m in ('jax', 'pinocchio', 'mujoco', 'viser', 'cv2', 'ray') if m in sys.modules]; "
            "print(dt, heavy)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    dt, heavy = out.stdout.split(" ", 1)
    assert float(dt) < 0.5 and heavy.strip() == "[]"


def test_every_public_name_resolves():
    import jaxsoft

    for name in jaxsoft.__all__:
        assert getattr(jaxsoft, name) is not None, name


def test_robot_files_carry_table_and_servo_defaults():
    from jaxsoft.control.gains import load_servo_config
    from jaxsoft.robot.registry import robot_settings, shipped_robots
    from jaxsoft.tables import default_spec

    for name in shipped_robots():
        table, source = robot_settings(name, "table")
        assert table is not None and source.endswith(".toml"), name  # every shipped robot has its table defaults
        spec = default_spec(name)
        assert spec.d_xyz == (0.1, 0.1, 0.1) and abs(spec.dq - np.deg2rad(10.0)) < 1e-12
        if robot_settings(name, "servo")[0] is None:
            with pytest.raises(ConfigError, match=rf"no servo gains for {name}: add a \[servo\] table"):
                load_servo_config(jaxsoft.load_robot(name), "dls")


def test_adding_a_robot_is_adding_its_file(tmp_path, monkeypatch):
    """A new robot file is a robot, with its table defaults and servo gains; nothing else changes."""
    from jaxsoft.control.gains import load_servo_config
    from jaxsoft.robot import registry
    from jaxsoft.tables import default_spec

    text = (registry.ROBOTS_DIR / "king_louie.toml").read_text().replace('name = "king_louie"', 'name = "my_arm"')
    for f in registry.ROBOTS_DIR.glob("*.toml"):
        (tmp_path / f.name).write_text(f.read_text())
    (tmp_path / "my_arm.toml").write_text(text.replace("dq_deg = 10.0", "dq_deg = 20.0"))
    monkeypatch.setattr(registry, "ROBOTS_DIR", tmp_path)
    assert "my_arm" in registry.shipped_robots()
    robot = jaxsoft.load_robot("my_arm")
    assert robot.name == "my_arm" and robot.n_joints == 4
    assert abs(default_spec("my_arm").dq - np.deg2rad(20.0)) < 1e-12
    config = load_servo_config(robot, "dls")
    assert config.position_only and config.gains.kp.shape == (3,)
    (tmp_path / "my_arm.toml").write_text(text.replace("d_rot_deg = 360.0", "d_rot_deg = 360.0\nbins = 3"))
    registry._read_params.cache_clear()
    with pytest.raises(ConfigError, match=r"my_arm\.toml: field 'table\.bins': unknown field"):
        default_spec("my_arm")
    (tmp_path / "my_arm.toml").write_text(text.replace("d_rot_deg = 360.0", "d_rot_deg = 7.0"))
    registry._read_params.cache_clear()
    with pytest.raises(ConfigError, match=r"my_arm\.toml: field 'table\.d_rot_deg': must divide 2 pi"):
        default_spec("my_arm")
    registry._read_params.cache_clear()
