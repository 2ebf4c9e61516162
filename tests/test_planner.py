"""The planner without a browser: its session model (edits validated by the library,
unchanged on error), the arms' link geometry against independent kinematics, the
workspace point cloud against a brute-force projection, and the command line."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from task_toml import KAA_ARM, arm, path_task

import jaxsoft
from jaxsoft.errors import ConfigError


pytestmark = pytest.mark.usefixtures("own_table_cache")  # tables and mesh caches in a temporary folder

TASK = path_task("planner_unit", 0.5, 4, "{ xyz = [0.0, 0.0, 0.0], euler_xzx_deg = [0.0, 0.0, 0.0] }",
                 "{ xyz = [0.3, 0.0, 0.2], euler_xzx_deg = [0.0, 0.0, 0.0] }", seed=1, population=16,
                 generations=4) + KAA_ARM + arm("louie", "king_louie", "{ xyz = [0.0, 0.25, 0.0] }",
                                                {"x": "[0.0, 1.0]", "y": "0.8", "z": "0.0", "b_deg": "-90.0"})


@pytest.fixture
def config(tmp_path):
    p = tmp_path / "unit.toml"
    p.write_text(TASK)
    return p


@pytest.fixture
def session(config):
    from app.session import PlannerSession

    return PlannerSession(config)


# ----------------------------------------------------------------------------- session


def test_load_gives_the_library_task_and_the_initial_design(session, config):
    task = jaxsoft.load_task(config)
    assert session.task.name == task.name and session.task.n_arms == 2
    np.testing.assert_allclose(session.task.object_poses, task.object_poses)
    # Free variables start in the middle of their bounds, fixed ones at their values.
    np.testing.assert_allclose(session.design[0], [-1.0, -1.0, 0.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(session.design[1], [0.5, 0.8, 0.0, 0.0, -math.pi / 2, 0.0])


def _far_grasp():
    T = np.eye(4)
    T[:3, 3] = (0.0, 9.0, 0.0)  # King Louie (about 1 m) from x in [0, 1], y = 0.8: out of reach
    return T


@pytest.mark.parametrize("edit, field, problem", [
    (lambda s: s.set_mass(-1.0), "object_mass_kg", ">= 0"),
    (lambda s: s.set_base_variable(0, 0, True, 0.5, 0.0), "arms[0].base.x", "min > max"),
    (lambda s: s.set_setting("population", 2), "optimizer.population", ">= 4"),
    (lambda s: s.set_setting("perturb_m", -0.1), "optimizer.perturb_m", ">= 0"),
    (lambda s: s.set_grasp(1, _far_grasp()), "arms[*].grasp", "beyond its reach"),
])
def test_bad_edits_raise_the_library_error_and_change_nothing(session, edit, field, problem):
    before_cfg, before_task, before_design = repr(session.config), session.task, session.design.copy()
    with pytest.raises(ConfigError) as exc:
        edit(session)
    assert exc.value.field == field and problem in str(exc.value)
    assert repr(session.config) == before_cfg and session.task is before_task
    np.testing.assert_array_equal(session.design, before_design)


def test_edits_go_through_the_library_and_reach_the_task(session):
    session.set_mass(2.0)
    session.set_base_variable(0, 0, True, -1.5, -0.5)
    session.set_base_variable(1, 1, False, 0.6)
    session.set_setting("generations", 7)
    t = session.task
    assert t.object_mass_kg == 2.0 and t.settings.generations == 7
    assert (t.arms[0].base[0].lower, t.arms[0].base[0].upper, t.arms[0].base[0].free) == (-1.5, -0.5, True)
    assert (t.arms[1].base[1].value, t.arms[1].base[1].free) == (0.6, False)
    assert -1.5 <= session.design[0, 0] <= -0.5 and session.design[1, 1] == 0.6


def test_moving_a_base_keeps_the_widths_and_fixed_angles(session):
    from app.session import base_pose

    v = np.array([-0.7, -1.2, 0.0, 0.0, math.radians(-150.0), 0.0])
    session.move_base(0, base_pose(v))
    base = session.config["arms"][0]["base"]
    assert base["x"] == pytest.approx([-1.7, 0.3]) and base["y"] == pytest.approx([-2.2, -0.2])
    assert base["b_deg"] == [-180.0, 180.0]  # a full turn stays one
    assert base.get("a_deg", 0.0) == 0.0 and base.get("c_deg", 0.0) == 0.0  # not rewritten as (180, 150, 180)
    np.testing.assert_allclose(session.design[0], v, atol=1e-9)


def test_path_ends_and_grasps_move(session):
    from app.session import base_pose

    T = base_pose([0.1, 0.2, 0.3, 0.0, 0.0, 0.0])
    session.set_path_end("end", T)
    np.testing.assert_allclose(session.task.object_poses[-1], T, atol=1e-9)
    G = base_pose([0.0, 0.3, 0.05, 0.0, 0.0, 0.0])
    session.set_grasp(1, G)
    np.testing.assert_allclose(session.task.arms[1].T_o_e, G, atol=1e-9)
    with pytest.raises(ConfigError):
        session.set_path_end("center", T)  # a path has no centre


def test_saved_config_round_trips(session, tmp_path):
    from app.session import PlannerSession

    session.set_mass(1.25)
    session.set_base_variable(0, 4, True, -90.0, 45.0)
    out = session.save_config(tmp_path / "saved.toml")
    again = PlannerSession(out)
    a, b = session.task, again.task
    assert b.object_mass_kg == 1.25 and b.settings == a.settings
    for x, y in zip(a.arms, b.arms):
        assert (x.name, x.robot, x.limits, x.base, x.table) == (y.name, y.robot, y.limits, y.base, y.table)
        np.testing.assert_allclose(x.T_o_e, y.T_o_e, atol=1e-9)
    np.testing.assert_allclose(a.object_poses, b.object_poses, atol=1e-9)
    assert again.config == session.config  # load, save, load: the same task


def test_shipped_configs_are_listed_and_load(session):
    from app.session import shipped_configs

    names = shipped_configs()
    assert "exp1_kaa_baxter" in names
    session.load("exp1_kaa_baxter")
    assert session.task.name == "exp1_kaa_baxter" and [a.name for a in session.task.arms] == ["kaa", "baxter"]
    with pytest.raises(ConfigError, match="not the name of a shipped config"):
        session.load("no_such_config")
    assert session.task.name == "exp1_kaa_baxter"


def test_xzx_near_picks_the_triple_closest_to_the_reference():
    from app.session import xzx_near
    from jaxsoft.geometry_np import euler_xzx_to_matrix

    rng = np.random.default_rng(0)
    for _ in range(50):
        e = rng.uniform(-3.0, 3.0, 3)
        R = euler_xzx_to_matrix(e)
        got = xzx_near(R, e + rng.normal(0, 0.05, 3))
        np.testing.assert_allclose(euler_xzx_to_matrix(got), R, atol=1e-9)
        np.testing.assert_allclose(got, e, atol=1e-6)


# ---------------------------------------------------------------------------- geometry


def test_baxter_meshes_are_posed_by_pinocchio_as_jaxsoft_fk():
    """The meshes are placed by Pinocchio's kinematics of the whole URDF: the tip frame it
    gives must be jaxsoft's FK of the chain (independent implementations)."""
    from app.visuals import MeshGeometry, arm_geometry

    geo = arm_geometry("baxter_left")
    assert isinstance(geo, MeshGeometry) and geo.n_triangles > 20_000
    assert any("gripper" in p.name for p in geo.parts) and any("pedestal" in p.name for p in geo.parts)
    robot = geo.robot
    rng = np.random.default_rng(1)
    for q in rng.uniform(np.asarray(robot.q_min), np.asarray(robot.q_max), (3, robot.n_joints)):
        np.testing.assert_allclose(geo.frame_pose(robot.tip_link, q), np.asarray(jaxsoft.fk(robot, q), float),
                                   atol=2e-5)
        P = geo.part_poses(q)
        assert P.shape == (len(geo.parts), 4, 4)


@pytest.mark.parametrize("name", ["kaa", "king_louie"])
def test_soft_arm_capsules_run_from_joint_to_joint(name):
    from app.visuals import CapsuleGeometry, arm_geometry

    geo = arm_geometry(name)
    assert isinstance(geo, CapsuleGeometry)
    robot = geo.robot
    q = np.random.default_rng(2).uniform(np.asarray(robot.q_min), np.asarray(robot.q_max))
    frames = np.asarray(jaxsoft.joint_frames(robot, q), float)  # joints, then the tip
    for j, (part, P) in enumerate(zip(geo.parts, geo.part_poses(q))):
        length = float(part.vertices[:, 0].max() - part.vertices[:, 0].min())
        radius = float(np.abs(part.vertices[:, 1]).max())
        start, end = P[:3, 3], P[:3, 3] + P[:3, 0] * (length - 2 * radius)
        np.testing.assert_allclose(start, frames[j, :3, 3], atol=1e-5)
        np.testing.assert_allclose(end, frames[j + 1, :3, 3], atol=1e-5)
    # Radii from the segments' thin-walled inertia: robots/kaa.toml's link_radius_m.
    if name == "kaa":
        radii = [float(np.abs(p.vertices[:, 1]).max()) for p in geo.parts]
        np.testing.assert_allclose(radii, [0.10, 0.10, 0.09, 0.08, 0.07, 0.06], rtol=1e-3)


def test_cluster_decimation_keeps_the_shape():
    import trimesh

    from app.visuals import cluster_decimate

    m = trimesh.creation.icosphere(subdivisions=5, radius=0.1)
    v, f = cluster_decimate(m.vertices, m.faces, cell=0.01)
    assert len(f) < len(m.faces) / 4 and len(f) > 100
    assert np.all((f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2]))
    r = np.linalg.norm(v, axis=1)
    assert np.all(np.abs(r - 0.1) < 0.01)


# --------------------------------------------------------------------------- workspace


def test_workspace_cloud_matches_a_brute_force_projection():
    import dataclasses

    from app.workspace import GRAVITY, workspace_cloud

    robot = jaxsoft.load_robot("king_louie")
    spec = dataclasses.replace(jaxsoft.default_spec("king_louie", robot), dq=math.radians(20.0))
    table = jaxsoft.build_table(robot, spec, progress=False)
    cloud = workspace_cloud(table)
    shape = spec.n_pos + (-1,)
    reached = np.asarray(table.reached).reshape(shape)
    w = np.asarray(table.w_max).reshape(shape) / np.asarray(table.w_max).max()
    f = np.asarray(table.payload_at_w).reshape(shape)
    for kg in (0.0, 0.5, 1.0, 3.0):
        ok = reached & (f > kg * GRAVITY)
        ref = np.where(ok, w, 0.0).max(-1)
        pts, got = cloud.points(kg, max_points=10**7)
        assert len(pts) == int((ref > 0).sum())
        idx = np.round((pts - np.asarray(spec.lower)) / np.asarray(spec.d_xyz)).astype(int)
        np.testing.assert_allclose(got, ref[tuple(idx.T)], rtol=1e-6)
    few, _ = cloud.points(0.0, max_points=50)
    assert len(few) == 50


# ---------------------------------------------------------------------------------- CLI


def test_cli_lists_the_planner_and_refuses_bad_input(tmp_path, capsys):
    from jaxsoft.cli.main import main

    with pytest.raises(SystemExit) as exc:
        main(["planner", "--help"])
    out = capsys.readouterr().out
    assert exc.value.code == 0 and "127.0.0.1" in out and "--port" in out and "SSH tunnel" in " ".join(out.split())
    assert main(["planner", str(tmp_path / "missing.toml"), "--port", "0"]) == 2
    err = capsys.readouterr().err
    assert "missing.toml" in err and "no such file" in err and len(err.strip().splitlines()) == 1
    assert main(["planner", "--port", "70000"]) == 2
    assert "--port" in capsys.readouterr().err


def test_decimated_meshes_are_cached_on_disk():
    from pathlib import Path

    from app.visuals import _mesh_cache_file, _mesh_geometry

    robot = jaxsoft.load_robot("baxter_left")
    cache = _mesh_cache_file(Path(robot.source))
    cache.unlink(missing_ok=True)
    built = _mesh_geometry(robot)  # from the URDF's meshes, then written to the cache
    assert cache.exists()
    again = _mesh_geometry(robot)  # from the cache
    assert [p.name for p in again.parts] == [p.name for p in built.parts]
    for a, b in zip(again.parts, built.parts):
        np.testing.assert_array_equal(a.vertices, b.vertices)
        np.testing.assert_array_equal(a.faces, b.faces)
        assert a.color == b.color
    q = np.asarray(robot.q_min) * 0.3 + np.asarray(robot.q_max) * 0.7
    np.testing.assert_allclose(again.part_poses(q), built.part_poses(q), atol=1e-12)


# ---------------------------------------------------------------------------- read-outs


def test_result_read_outs_say_what_the_result_holds(tmp_path):
    from app.readouts import ik_moves, progress_text, result_text
    from jaxsoft.placement import ArmIKCheck, IKCheck
    from jaxsoft.progress import Progress
    from jaxsoft.tracking import PathCheck
    from test_planner_app import TASK as LOUIE_TASK  # one King Louie arm, a coarse table

    (tmp_path / "t.toml").write_text(LOUIE_TASK)
    r = jaxsoft.place(jaxsoft.load_task(tmp_path / "t.toml"), cache_dir=tmp_path / "tables", ik_check=False)
    text = result_text(r)
    assert f"Score {r.score:.3f}" in text and "**louie**" in text and "IK check" not in text
    assert progress_text(Progress("optimize", 4, 6, "", 1.5, 0.25)) == "generation **4** / 6, best **1.500**, mean 0.250"
    ok = PathCheck((), (), 1e-5, 1e-6, 0.01, 0.001, 3.0, 0.1)
    bad = PathCheck((2,), (), 0.03, 0.01, 2.0, 1.0, 3.0, 0.1)
    A, B = np.eye(4), np.eye(4)
    B[0, 3] = 0.12
    moved = ArmIKCheck("louie", bad, ok, 0.12, 0.0, 1.0, 0.9, 32, A, B, np.zeros((3, 4)))
    r2 = dataclasses.replace(r, ik_check=IKCheck(r.best_x, r.best_x, (moved,), 1.0))
    assert "moved 12.0 cm" in result_text(r2)
    (i, T0, T1, label), = ik_moves(r2)
    assert i == 0 and T1[0, 3] == 0.12 and "12.0 cm" in label
    assert ik_moves(r) == []
