"""Shipped robot models, the mass model (Eqs. 4.2-4.3), URDF loading errors, and the CLI."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import jaxsoft
from jaxsoft.errors import ConfigError, LinkNotFoundError, ModelFileError, RobotNotFoundError
from jaxsoft.robot.soft_arm import segment_mass_model

from conftest import KINOVA_CHAIN, kinova_urdf, panda_urdf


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

    assert ROBOTS_DIR.parts[-3:] == ("jaxsoft", "data", "robots")  # package data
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
    for table_line, match in (("d_rot_deg = 360.0\nbins = 3", r"field 'table\.bins': unknown field"),
                              ("d_rot_deg = 7.0", r"field 'table\.d_rot_deg': must divide 2 pi")):
        (tmp_path / "my_arm.toml").write_text(text.replace("d_rot_deg = 360.0", table_line))
        registry._read_params.cache_clear()
        with pytest.raises(ConfigError, match=r"my_arm\.toml: " + match):
            default_spec("my_arm")
    registry._read_params.cache_clear()


# ------------------------------------------------------------------ loading the way people try it

_ARM = """<?xml version="1.0"?>
<robot name="arm">
  <link name="base"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><origin xyz="0 0 0.3"/>
    <axis xyz="{axis}"/><limit lower="-2" upper="2" effort="{effort}" velocity="1"/></joint>
  <link name="l1"><inertial><mass value="{mass}"/><inertia ixx="0.1" iyy="0.1" izz="0.1" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="j2" type="{type2}"><parent link="l1"/><child link="l2"/><origin xyz="0.4 0 0"/>
    <axis xyz="0 1 0"/>{limit2}</joint>
  <link name="l2"><inertial><mass value="1"/><inertia ixx="0.1" iyy="0.1" izz="0.1" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="tool" type="fixed"><parent link="l2"/><child link="tool"/><origin xyz="0.3 0 0"/></joint>
  <link name="tool"/>
  <joint name="side" type="fixed"><parent link="l1"/><child link="camera"/><origin xyz="0.1 0 0"/></joint>
  <link name="camera"/>
</robot>
"""


def _arm(tmp_path, axis="0 0 1", effort="10", mass="1", type2="revolute",
         limit2='<limit lower="-2" upper="2" effort="5" velocity="1"/>'):
    path = tmp_path / "arm.urdf"
    path.write_text(_ARM.format(axis=axis, effort=effort, mass=mass, type2=type2, limit2=limit2))
    return str(path)


def test_impossible_urdf_numbers_are_refused(tmp_path):
    robot = jaxsoft.load_robot(_arm(tmp_path))
    assert robot.joint_names == ("j1", "j2") and robot.tip_link == "tool"  # the deeper leaf, not 'camera'
    for kw, what in ((dict(mass="-1"), r"link 'l1': mass -1 kg is negative"),
                     (dict(axis="0 0 0"), r"joint 'j1': axis xyz = 0 0 0 has length zero"),
                     (dict(effort="0"), r"joint 'j1': effort limit 0 is not positive"),
                     (dict(mass="nan"), r"link 'l1': mass: expected 1 finite numbers")):
        with pytest.raises(ModelFileError, match=r"arm\.urdf: " + what):
            jaxsoft.load_robot(_arm(tmp_path, **kw))


def test_doubtful_urdf_numbers_are_warned(tmp_path, caplog):
    with caplog.at_level("WARNING", logger="jaxsoft"):
        robot = jaxsoft.load_robot(_arm(tmp_path, type2="continuous", limit2=""))  # no <limit> at all
    assert "joint 'j2' has no effort limit" in caplog.text
    assert np.isinf(robot.tau_max[1]) and robot.continuous == (False, True)


def test_default_tip_is_the_end_of_the_longest_chain_or_an_error_listing_ties():
    # Baxter: the last body in file order is a sonar ring; its two arms tie, so: the list.
    with pytest.raises(ModelFileError, match=r"baxter\.urdf: 4 links end a chain of 8 joints from 'base': "
                                             r"l_gripper_l_finger_tip, .*choose one with tip_link"):
        jaxsoft.load_robot(str(jaxsoft.robot_path("baxter")))
    with pytest.raises(ModelFileError, match="j2s6s200_end_effector, j2s6s200_link_finger_tip_1"):
        jaxsoft.load_robot(str(kinova_urdf()))


def test_a_shipped_robot_takes_other_chain_ends():
    hand = jaxsoft.load_robot("baxter_left", base_link="base", tip_link="left_hand_link")
    gripper = jaxsoft.load_robot("baxter_left")
    assert hand.name == "baxter_left" and hand.tip_link == "left_hand_link" and hand.n_joints == 7
    assert hand.fingerprint() != gripper.fingerprint()
    # The spelling: not a link of this URDF, and the message says which is.
    with pytest.raises(LinkNotFoundError, match=r"tip link 'left_hand' is not a link of .*baxter\.urdf: "
                                                r"valid links are left_hand_link"):
        jaxsoft.load_robot("baxter_left", base_link="base", tip_link="left_hand")
    # A soft arm's chain keeps its limit set's entries for the joints on it.
    short = jaxsoft.load_robot("kaa", tip_link="link4", limits="measured")
    np.testing.assert_allclose(np.rad2deg(short.q_max), [35, 45, 57, 75])
    with pytest.raises(LinkNotFoundError, match=r"kaa\.toml: valid links are"):
        jaxsoft.load_robot("kaa", tip_link="x")


def test_robot_path_and_package_paths():
    panda = jaxsoft.robot_path("panda")
    assert panda.is_file() and panda.as_posix().endswith("panda_description/urdf/panda.urdf")
    assert jaxsoft.robot_path("panda_description/urdf/panda.urdf") == panda
    assert jaxsoft.robot_path("baxter_left").name == "baxter.urdf"
    robot = jaxsoft.load_robot("panda_description/urdf/panda.urdf", "panda_link0", "panda_hand")
    assert robot.n_joints == 7 and robot.source == str(panda)
    k = jaxsoft.load_robot("kinova", *KINOVA_CHAIN)  # example-robot-data's name
    assert k.continuous == (True, False, False, True, False, True)
    with pytest.raises(ModelFileError, match=r"kaa has no URDF file: .*jaxsoft robots --urdf kaa"):
        jaxsoft.robot_path("kaa")
    with pytest.raises(ModelFileError, match=r"no robot 'pandaa'.*panda, panda_collision"):
        jaxsoft.robot_path("pandaa")
    with pytest.raises(ConfigError, match=r"unknown joint-limit set 'sim': a URDF has one, 'urdf'"):
        jaxsoft.load_robot("panda", "panda_link0", "panda_hand", limits="sim")


def test_joint_limit_override():
    from jaxsoft.errors import InputDataError

    lim = np.radians([[-10, 10]] * 6)
    robot = jaxsoft.load_robot("kaa", joint_limits=lim)
    assert robot.limit_set == "config" and np.allclose(robot.q_max, np.radians(10))
    with pytest.raises(InputDataError, match=r"6 pairs \[lo, hi\]"):
        jaxsoft.load_robot("kaa", joint_limits=lim[:5])


def test_shipped_robots_are_kept_across_processes(tmp_path):
    """A shipped robot is parsed once per machine: the next process (the same cache
    folder) loads it without importing Pinocchio, equal to a parse field by field; with
    the compilation cache off it is parsed every time."""
    code = """
import json, sys, numpy as np
from jaxsoft.robot.registry import load_robot
robots = [load_robot(n) for n in ("kaa", "baxter_left")] + [load_robot("kaa", limits="measured", tip_link="link4")]
print(json.dumps({"pinocchio": "pinocchio" in sys.modules,
                  "robots": [{k: (np.asarray(v).tolist() if hasattr(v, "shape") else v) for k, v in r.__dict__.items()}
                             for r in robots]}))
"""
    from test_compile_cache import run_json

    def run(cache):
        return run_json(code, cache)

    first = run(str(tmp_path / "xla"))
    assert first["pinocchio"] and len(list((tmp_path / "xla" / "robots").glob("*.pkl"))) == 3
    later = run(str(tmp_path / "xla"))
    assert not later["pinocchio"] and later["robots"] == first["robots"]
    off = run("off")
    assert off["pinocchio"] and off["robots"] == first["robots"]
