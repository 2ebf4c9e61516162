"""The planner's wiring without a browser: a real viser server in this process, its gizmo
and GUI handlers called as a client's events would call them (browser-tests.md: drag
gizmos on the Python side), the workspace table cloud, loading a shipped config."""

from __future__ import annotations

import math
import time
from types import SimpleNamespace

import numpy as np
import pytest
from task_toml import arm, folder_with, path_task


pytestmark = pytest.mark.usefixtures("own_table_cache")  # tables and mesh caches in a temporary folder

TASK = path_task("planner_app", 0.4, 3, "{ xyz = [0.5, 0.0, 0.0] }", "{ xyz = [0.6, 0.1, 0.1] }", seed=2,
                 population=16, generations=4) + arm(
    "louie", "king_louie", "{ xyz = [0.0, 0.0, 0.0] }",
    {"x": "[-0.2, 0.2]", "y": "[-0.2, 0.2]", "z": "0.0", "b_deg": "[-45.0, 45.0]"}, table={"dq_deg": "30.0"})


@pytest.fixture(scope="module")
def planner(tmp_path_factory):
    from app.planner import Planner

    d = folder_with(tmp_path_factory, "planner_app", "task.toml", TASK)
    p = Planner(d / "task.toml", port=0, state_file=d / "state.json", cache_dir=d / "tables")
    yield p
    p.close()


def client_event(target, phase="end"):
    """What viser hands a callback for a client's change (``client`` set, unlike our own syncs)."""
    return SimpleNamespace(client=object(), client_id=1, target=target, phase=phase)


def test_it_listens_on_loopback_and_reports_its_port(planner):
    st = planner.state()
    assert planner.host == "127.0.0.1" and st["url"] == f"http://127.0.0.1:{planner.port}" and planner.port > 0
    assert st["task"] == "planner_app" and st["message_kind"] == "info"


def test_dragging_a_base_edits_the_task(planner):
    from app.session import base_pose
    from app.scene import wxyz

    g = planner.view.base_gizmos[0]
    T = base_pose([0.1, -0.05, 0.0, 0.0, math.radians(30.0), 0.0])
    g.position, g.wxyz = T[:3, 3], wxyz(T)
    planner._base_dragged(client_event(g), 0)
    base = planner.session.config["arms"][0]["base"]
    assert base["x"] == pytest.approx([-0.1, 0.3]) and base["b_deg"] == pytest.approx([-15.0, 75.0])
    np.testing.assert_allclose(planner.session.design[0], [0.1, -0.05, 0.0, 0.0, math.radians(30.0), 0.0], atol=1e-6)
    assert planner.state()["message_kind"] == "info"


def test_a_bad_drag_shows_the_message_and_snaps_back(planner):
    from app.scene import wxyz
    from app.session import base_pose

    before = repr(planner.session.config)
    g = planner.view.base_gizmos[0]
    T = base_pose([0.0, 0.0, 0.0, math.radians(20.0), 0.0, 0.0])  # a tilted base with a load: refused
    g.position, g.wxyz = T[:3, 3], wxyz(T)
    planner._base_dragged(client_event(g), 0)
    st = planner.state()
    assert st["message_kind"] == "error" and "tilt" in st["message"]
    assert repr(planner.session.config) == before
    np.testing.assert_allclose(g.wxyz, wxyz(planner.session.bases()[0]), atol=1e-9)  # the gizmo went back


def test_dragging_the_path_end_and_a_grasp(planner):
    from app.scene import wxyz
    from app.session import base_pose

    g = planner.view.path_gizmos["end"]
    T = base_pose([0.65, 0.05, 0.15, 0.0, 0.0, 0.0])
    g.position, g.wxyz = T[:3, 3], wxyz(T)
    planner._path_dragged(client_event(g), "end")
    np.testing.assert_allclose(planner.session.task.object_poses[-1], T, atol=1e-6)
    g = planner.view.grasp_gizmos[0]
    T_w_o = planner.session.task.object_poses[0]
    G = T_w_o @ base_pose([0.0, 0.0, 0.05, 0.0, 0.0, 0.0])
    g.position, g.wxyz = G[:3, 3], wxyz(G)
    planner._grasp_dragged(client_event(g), 0)
    np.testing.assert_allclose(planner.session.task.arms[0].T_o_e[:3, 3], [0.0, 0.0, 0.05], atol=1e-6)


def test_number_fields_edit_through_the_library(planner):
    planner.num_mass.value = -2.0  # our own sync (no client): ignored
    assert planner.session.task.object_mass_kg == 0.4
    planner._edit(lambda: planner.session.set_mass(-2.0))
    assert planner.state()["message_kind"] == "error" and planner.num_mass.value == 0.4


def test_workspace_table_cloud_follows_the_payload_slider(planner):
    planner.cb_table.value = True  # a server-side set runs the callback too: the table loads in the worker
    t_end = time.monotonic() + 120
    while planner.jobs.busy and time.monotonic() < t_end:
        time.sleep(0.1)
    st = planner.state()
    assert st["message_kind"] != "error", st["message"]
    n0 = st["table"]["points"]
    assert n0 > 0 and 0 in planner.view.clouds
    planner.sl_payload.value = round(planner.sl_payload.max / 2, 2)  # half the heaviest payload: fewer bins
    assert 0 < planner.state()["table"]["points"] < n0
    planner.cb_table.value = False
    assert not planner.view.clouds


def test_load_a_shipped_config_from_the_list(planner):
    planner.dd_config.value = "exp1_kaa_baxter"
    planner._guard(lambda: planner.load(planner.dd_config.value))
    st = planner.state()
    assert st["task"] == "exp1_kaa_baxter" and st["n_poses"] == 19
    assert [len(p) for p in planner.view.parts][1] > 10  # Baxter's meshes
    assert len(planner._var_gui) == 2 and planner._var_gui[1][0][0].value  # baxter x free


def test_play_moves_the_arms_along_their_joint_paths(planner):
    """Play advances the time slider, and the arms follow the joint paths (synthetic paths
    here: planning them is the browser test's part)."""
    from jaxsoft.tracking import ArmTracking

    s = planner.session
    K = s.task.n_poses
    tracks = {}
    for arm, geo in zip(s.task.arms, planner._geometries):
        n = geo.robot.n_joints
        q = np.linspace(np.zeros(n), np.full(n, 0.5), K)
        z = np.zeros(K)
        tracks[arm.name] = ArmTracking(geo.robot.name, q, np.ones(K, bool), np.ones(K, bool), z, z + 1e-4, z, z + 0.1,
                                       np.zeros((K, 3)), np.zeros((K, 3)))
    with s.lock:
        s.tracks = tracks
    planner.num_speed.value = 20.0
    planner._toggle_play()
    time.sleep(0.6)
    planner._toggle_play()
    st = planner.state()
    assert st["t"] > 0 and not planner._playing.is_set()
    name = s.task.arms[0].name
    np.testing.assert_allclose(st["q"][name], s.joint_state(st["t"])[name], atol=1e-9)
    assert np.max(np.abs(st["q"][name])) > 0
    assert "Pose" in planner.md_errors.content and "0.10 mm" in planner.md_errors.content


def test_ik_check_moves_are_drawn(planner):
    A, B = np.eye(4), np.eye(4)
    B[:3, 3] = (0.1, 0.0, 0.0)
    planner.view.set_moves([(0, A, B, "IK check moved louie: 10.0 cm / 0.0 deg")])
    assert len(planner.view.moves) == 3  # the line, the GA's base, the label
    planner.view.set_moves([])
    assert planner.view.moves == []


def test_it_starts_without_a_task_and_loads_one_from_a_file(tmp_path):
    from app.planner import Planner

    (tmp_path / "task.toml").write_text(TASK)
    p = Planner(None, port=0, state_file=tmp_path / "state.json")
    try:
        assert "task" not in p.state()
        p.txt_config.value = str(tmp_path / "task.toml")
        p._guard(lambda: p.load(p.txt_config.value))
        assert p.state()["task"] == "planner_app"
        p._guard(lambda: p.load(str(tmp_path / "nope.toml")))  # a bad file: the message, the task stays
        st = p.state()
        assert st["task"] == "planner_app" and st["message_kind"] == "error" and "nope.toml" in st["message"]
    finally:
        p.close()
