"""Grasps co-optimised with the bases (issue 19): ``[arms.grasp_offset]`` in the config
(round trip, bad inputs), the GA moving a grasp, the IK check searching an arm's grasp
variables, and the result and ``jaxsoft verify`` tracking the moved grasp; the tip targets
checked independently (SciPy's rotations composed in plain NumPy, Pinocchio's FK)."""

from __future__ import annotations

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from jaxsoft.errors import ConfigError
from jaxsoft.kinematics import fk
from jaxsoft.placement.config import load_task, save_task, task_from_dict, task_to_dict
from jaxsoft.placement.ik_check import SearchSettings, check_ik
from jaxsoft.placement.objective import FoldedTable
from jaxsoft.placement.pipeline import arm_table_key, build_objective, fold_key, place
from jaxsoft.placement.result import read_result, write_result
from jaxsoft.robot.registry import robot_urdf
from jaxsoft.robot.urdf import pin_model_from_urdf
from jaxsoft.tables import TableSpec
from jaxsoft.tables.query import bin_index, flat_index
from jaxsoft.verify import read_placement, verify_placement

from pin_reference import PinChain

K = 12  # as tests/test_verify.py and test_placement_ik_check.py: one compiled planner for all


def ref_grasp(T_o_e, g):
    """The grasp T_o_e offset by g = (dx, dy, dz, rx, ry, rz): an independent composition
    (SciPy's extrinsic xyz angles are Rz Ry Rx about the fixed object axes)."""
    T = np.array(T_o_e, float)
    T[:3, :3] = Rotation.from_euler("xyz", g[3:]).as_matrix() @ T[:3, :3]
    T[:3, 3] += g[:3]
    return T


# ------------------------------------------------------------------------ the config

def _exp1_dict(**grasp_offsets):
    d = task_to_dict(load_task("exp1_kaa_baxter"))
    for arm, off in grasp_offsets.items():
        d["arms"][["kaa", "baxter"].index(arm)]["grasp_offset"] = off
    return d


def test_grasp_offset_and_pareto_round_trip(tmp_path):
    d = _exp1_dict(kaa={"dy": [-0.1, 0.1], "ry_deg": [-30.0, 30.0], "rz_deg": 5.0}, baxter={"dx": 0.02})
    d["pareto"] = {"objectives": ["score", "path_manipulability"], "population": 64, "generations": 5,
                   "weights": [1.0, 2.0]}
    task = task_from_dict(d, source="exp1.toml")
    kaa, baxter = task.arms
    dy, ry, rz = kaa.grasp_vars[1], kaa.grasp_vars[4], kaa.grasp_vars[5]
    assert dy.free and (dy.lower, dy.upper) == (-0.1, 0.1)
    assert ry.free and ry.upper == pytest.approx(math.radians(30.0))  # degrees in the file, radians inside
    assert not rz.free and rz.value == pytest.approx(math.radians(5.0))
    assert list(kaa.grasp_free_mask) == [False, True, False, False, True, False]
    assert not baxter.grasp_free_mask.any() and baxter.grasp_vars[0].value == 0.02
    assert task.n_free == 4 + 3 + 2  # bases, then grasps
    assert task.pareto.objectives == ("score", "path_manipulability") and task.pareto.weights == (1.0, 2.0)
    back = load_task(save_task(task, tmp_path / "t.toml"))
    assert task_to_dict(back) == task_to_dict(task)
    assert back.arms[0].grasp_offset == kaa.grasp_offset and back.pareto == task.pareto
    # No table (or every variable fixed at 0): the grasp as given, and nothing written.
    plain = task_from_dict(_exp1_dict(kaa={"dx": 0.0}))
    assert plain.arms[0].grasp_offset == () and "grasp_offset" not in task_to_dict(plain)["arms"][0]
    # Only grasp variables free is a task too.
    d = _exp1_dict(kaa={"dy": [-0.1, 0.1]})
    for arm in d["arms"]:
        arm["base"] = {k: (v[0] if isinstance(v, list) else v) for k, v in arm["base"].items()}
    assert task_from_dict(d).n_free == 1


@pytest.mark.parametrize("offset, field, message", [
    ({"dy": [-0.1, 0.0, 0.1]}, "arms[0].grasp_offset.dy", "list of 2 numbers"),
    ({"ry_deg": [30.0, -30.0]}, "arms[0].grasp_offset.ry_deg", "min > max"),
    ({"roll_deg": 10.0}, "arms[0].grasp_offset.roll_deg", "dx, dy, dz, rx_deg, ry_deg, rz_deg"),
    ({"dz": "up"}, "arms[0].grasp_offset.dz", "finite number"),
    ({"dy": [-1e300, 1e300]}, "arms[0].grasp_offset.dy", r"within \+-1000 m"),  # overflows float32
    ({"rx_deg": 1e6}, "arms[0].grasp_offset.rx_deg", r"within \+-720 deg"),
    (5, "arms[0].grasp_offset", "expected a table"),
])
def test_bad_grasp_offsets_name_the_field(offset, field, message):
    with pytest.raises(ConfigError, match=message) as e:
        task_from_dict(_exp1_dict(kaa=offset), source="exp1.toml")
    assert e.value.field == field and "exp1.toml" in str(e.value)


@pytest.mark.parametrize("pareto, field, message", [
    ({"objectives": ["score", "speed"]}, "pareto.objectives[1]", "path_manipulability"),
    ({"objectives": ["score"]}, "pareto.objectives", "at least 2"),
    ({"objectives": ["score", "score"]}, "pareto.objectives[1]", "twice"),
    ({"objectives": ["score", "path_payload"], "weights": [1.0]}, "pareto.weights", "list of 2 numbers"),
    ({"weights": [0.0, 0.0, 0.0]}, "pareto.weights", "not all 0"),
    ({"population": 2}, "pareto.population", ">= 4"),
    ({"size": 2}, "pareto.size", "generations, objectives, population, weights"),
])
def test_bad_pareto_tables_name_the_field(pareto, field, message):
    d = _exp1_dict()
    d["pareto"] = pareto
    with pytest.raises(ConfigError, match=message) as e:
        task_from_dict(d, source="exp1.toml")
    assert e.value.field == field


# ------------------------------------------------- the GA, the IK check and verify

# Fine bins (5 cm, one orientation bin) that score 1 only where the tip is on the path
# with the true grasp: the GA can place only the grasp (the base is fixed).
SPEC = TableSpec(lower=(-2.5, -2.5, -2.5), upper=(2.5, 2.5, 2.5), d_xyz=(0.05, 0.05, 0.05), d_rot=2 * math.pi)
G_TRUE = np.array([-0.15, 0.0, 0.0, 0.0, 0.0, 0.0])  # the grasp offset that makes the path reachable


def _grasp_task(kaa):
    """Kaa at the origin (fixed), its tip along a near-straight joint path at the edge of its
    2 m reach. The object is held 0.15 m further out along the tip's x axis than the
    nominal grasp (identity) says: with the nominal grasp every target lies out of reach,
    with dx = -0.15 m on the path. Free: the grasp's dx in [-0.3, 0.3] m."""
    q = np.linspace([0.05, 0.05, 0.0, 0.0, 0.0, 0.0], [0.25, 0.1, 0.05, 0.05, 0.0, 0.0], K).astype(np.float32)
    T_w_e = np.asarray(fk(kaa, q), np.float64)
    T_w_o = T_w_e @ np.linalg.inv(ref_grasp(np.eye(4), G_TRUE))
    arm = {"name": "kaa", "robot": "kaa", "limits": "sim", "grasp": {"xyz": [0.0, 0.0, 0.0]},
           "base": {"x": 0.0, "y": 0.0, "z": 0.0}, "grasp_offset": {"dx": [-0.3, 0.3]}}
    task = task_from_dict({"name": "grasps", "object_mass_kg": 0.0, "seed": 3,
                           "poses": {"kind": "list", "poses": [{"matrix": T.tolist()} for T in T_w_o]},
                           "optimizer": {"population": 64, "generations": 15}, "arms": [arm]})
    score = np.zeros(SPEC.size, np.float32)
    idx, _, inside = bin_index(SPEC, jnp.asarray(T_w_e[:, :3, 3]), jnp.zeros((K, 3)))
    assert np.all(inside)
    score[np.asarray(flat_index(SPEC, idx))] = 1.0
    folded = FoldedTable(score=score, status=np.zeros(SPEC.size, np.int8), spec=SPEC, w_scale=1.0,
                         weight_per_arm_n=0.0)
    return task, T_w_o, {fold_key(task, arm_table_key(task.arms[0])): folded}


@pytest.fixture(scope="module")
def grasp_case(kaa):
    task, T_w_o, folds = _grasp_task(kaa)
    return task, T_w_o, folds, place(task, folds=dict(folds), ik_check=False)


def test_ga_moves_the_grasp_and_the_result_records_it(grasp_case, tmp_path):
    task, T_w_o, folds, res = grasp_case
    assert res.feasible and res.score == pytest.approx(K)  # every pose in its rewarded bin
    dx = res.grasp_vars[0, 0]
    assert abs(dx - G_TRUE[0]) < 0.06 and res.best_x.shape == (1,) and res.best_x[0] == dx
    np.testing.assert_allclose(res.grasps[0], ref_grasp(np.eye(4), res.grasp_vars[0]), atol=1e-12)
    d = json.loads(json.dumps(res.to_dict()))
    assert d["grasps"][0]["offsets"]["dx"] == dx and d["grasps"][0]["free"] == ["dx"]
    assert d["arms"][0]["T_o_e"] == np.eye(4).tolist()  # the task's grasp stays as given
    write_result(res, tmp_path)
    back = read_result(tmp_path)
    np.testing.assert_array_equal(back.grasps, res.grasps)
    np.testing.assert_array_equal(back.best_x, res.best_x)
    assert "grasp of kaa: dx" in back.summary()
    d["grasps"][0]["T_o_e"][0][3] += 0.01  # a grasp that contradicts its offsets is refused
    (tmp_path / "result.json").write_text(json.dumps(d))
    with pytest.raises(Exception, match=r"grasps\[0\]\.T_o_e"):
        read_result(tmp_path)


@pytest.mark.slow  # the planner compile: ~10 s CPU
def test_ik_check_searches_the_grasp_and_verify_tracks_it(grasp_case, tmp_path, kaa):
    task, T_w_o, folds, res = grasp_case
    obj, _, lower, upper, perturb = build_objective(task, {}, folds=dict(folds))
    assert obj.grasps_free and lower.tolist() == [-0.3] and perturb.tolist() == [0.1]
    chain = PinChain(pin_model_from_urdf("kaa", xml=robot_urdf("kaa")), kaa.base_link, kaa.tip_link)
    # From the nominal grasp (dx = 0) every pose is out of reach: the check moves the grasp.
    ik = check_ik(task, obj, np.zeros(1), lower, upper, perturb, key=jax.random.key(0),
                  search=SearchSettings(n_sampled=256, path_checked=8), n_starts=8)
    a = ik.arms[0]
    assert a.before.unreached_poses and ik.follows, ik.summary()
    assert a.moved and a.moved_m == 0.0 and abs(ik.x[0] - G_TRUE[0]) < 0.05
    assert f"grasp moved {1e3 * abs(ik.x[0]):.1f} mm / 0.0 deg" in ik.summary()
    np.testing.assert_allclose(a.T_o_e_before, np.eye(4), atol=1e-12)
    T_o_e = ref_grasp(np.eye(4), np.r_[ik.x, np.zeros(5)])
    np.testing.assert_allclose(a.T_o_e_after, T_o_e, atol=1e-12)
    for k in range(K):  # Pinocchio's FK of the checked joint path meets the moved grasp's targets
        T_w_e = chain.fk(a.q[k])
        assert np.linalg.norm(T_w_e[:3, 3] - (T_w_o[k] @ T_o_e)[:3, 3]) < 1e-3
    # Verify reads the design's grasp from result.json and tracks it.
    r = res.__class__(**{**res.__dict__, "best_x": ik.x, "grasp_vars": np.r_[ik.x, np.zeros(5)][None],
                         "ik_check": ik})
    write_result(r, tmp_path)
    placement = read_placement(tmp_path)
    np.testing.assert_allclose(placement.arms[0].T_o_e, T_o_e, atol=1e-12)
    rep = verify_placement(placement, key=jax.random.key(1), n_restarts=4)
    arm = rep.arms[0]
    np.testing.assert_allclose(arm.tracking.p_des, (T_w_o @ T_o_e)[:, :3, 3], atol=1e-9)
    assert arm.check.all_reached and arm.check.max_pos_err_m < 1.1e-4
    for k in range(K):
        T_w_e = chain.fk(arm.tracking.q[k])
        assert np.linalg.norm(T_w_e[:3, 3] - (T_w_o[k] @ T_o_e)[:3, 3]) < 2e-4


# ------------------------------------------------------------- jaxsoft place --pareto

def test_pareto_objectives_are_the_tasks_terms_then_defaults():
    from jaxsoft.placement.front import objective_terms, pareto_settings
    from jaxsoft.placement.terms import PathManipulability

    d = _exp1_dict()
    d["terms"] = [{"kind": "path_payload", "weight_per_n": 0.5}]
    d["pareto"] = {"objectives": ["path_manipulability", "score", "path_payload"]}
    task = task_from_dict(d)
    positions, extra = objective_terms(task, pareto_settings(task, generations=3))
    # The run's design terms: the task's (path_payload, position 0), then the added default.
    assert positions == (1, 0) and extra == (PathManipulability(),)
    assert pareto_settings(task, generations=3).generations == 3 and pareto_settings(task).population == 400


def dominated(F) -> np.ndarray:
    """(N,) bool: some other row is >= in every objective and > in one (plain NumPy, maximised)."""
    F = np.asarray(F, float)
    out = np.zeros(len(F), bool)
    for i in range(len(F)):
        for j in range(len(F)):
            if i != j and np.all(F[j] >= F[i]) and np.any(F[j] > F[i]):
                out[i] = True
    return out


@pytest.mark.slow  # coarse tables built, NSGA-II and the planner compiled
def test_cli_pareto_writes_a_front_and_picks_by_index_and_weights(tmp_path, capsys):
    from jaxsoft.cli.main import main as cli_main
    from jaxsoft.placement.config import to_toml
    from jaxsoft.placement.front import pick_design

    d = _exp1_dict()
    d["arms"] = d["arms"][:1]  # Kaa alone, coarse tables (built into the test's cache in seconds)
    d["arms"][0]["table"] = {"dq_deg": 45.0, "d_xyz_m": 0.4, "d_rot_deg": 90.0}
    d["poses"]["n"] = K
    d["pareto"] = {"objectives": ["score", "path_manipulability", "path_payload"], "population": 32,
                   "generations": 8}
    cfg = tmp_path / "pareto.toml"
    cfg.write_text(to_toml(d))
    common = ["--cache-dir", str(tmp_path / "tables"), "--quiet"]
    assert cli_main(["place", str(cfg), "--pareto", "--no-ik-check", "--out", str(tmp_path / "a")] + common) == 0
    out = capsys.readouterr().out
    assert "Pareto front:" in out and "picked design" in out
    data = json.loads((tmp_path / "a" / "result.json").read_text())
    front = data["pareto"]
    names = front["objectives"]
    F = np.array([[e["objectives"][n] for n in names] for e in front["designs"]])
    assert names == ["score", "path_manipulability", "path_payload"] and len(F) >= 1
    assert not dominated(F).any()  # every reported design is non-dominated
    scaled = (F - F.min(0)) / np.where(F.max(0) > F.min(0), F.max(0) - F.min(0), 1.0)
    assert front["picked"] == {"index": int(np.argmax(scaled.sum(1))), "by": "weights", "weights": [1.0, 1.0, 1.0]}
    picked = front["designs"][front["picked"]["index"]]
    assert data["bases"][0]["xyz"] == picked["bases"][0]["xyz"]  # no IK check: the picked design as it is
    assert (tmp_path / "a" / "front.png").stat().st_size > 10_000 and (tmp_path / "a" / "scene.png").exists()

    # Picking again from the written front, by index (in Python) and by weights (the CLI);
    # the picked design goes through the IK check (one small search round here).
    last = len(F) - 1
    task = load_task(cfg)
    b = pick_design(task, read_result(tmp_path / "a").pareto, index=last, cache_dir=tmp_path / "tables",
                    ik_kwargs=dict(search=SearchSettings(rounds=1, n_sampled=256, path_checked=8), n_starts=8))
    assert b.pareto.picked == last and b.pareto.picked_by == "index" and b.ik_check is not None
    assert b.ik_check.x_ga.tolist() == front["designs"][last]["x"]
    assert cli_main(["place", str(cfg), "--pareto", "--front", str(tmp_path / "a"), "--weights", "0,1,0",
                     "--no-ik-check", "--out", str(tmp_path / "c")] + common) == 0
    c = json.loads((tmp_path / "c" / "result.json").read_text())
    assert c["pareto"]["picked"]["index"] == int(np.argmax(F[:, 1])) and c["pareto"]["picked"]["by"] == "weights"
    capsys.readouterr()

    # Bad picks: one line each, exit 2.
    for argv, word in ((["--pick", "1"], "--pareto"), (["--pareto", "--front", str(tmp_path / "a"), "--pick",
                                                        str(len(F))], "out of range"),
                       (["--pareto", "--front", str(tmp_path / "a"), "--weights", "1,1"], "3 finite numbers"),
                       (["--pareto", "--weights", "1,-1,0"], ">= 0")):
        assert cli_main(["place", str(cfg), "--out", str(tmp_path / "x")] + argv + common) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and word in err, err
