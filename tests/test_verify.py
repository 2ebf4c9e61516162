"""Placement verification on a small result directory written here (a full result.json, as
``jaxsoft place`` writes it): per-pose errors checked against Pinocchio, unreachable arm
reported, perturbation study, plots, CLI exit codes and one-line errors; a workspace set
verified pose by pose with its corner-to-corner paths, and missed poses as ranges."""

from __future__ import annotations

import json
import math

import jax
import numpy as np
import pytest

from jaxsoft import kinematics as kin
from jaxsoft.cli.main import main
from jaxsoft.errors import InputDataError
from jaxsoft.placement.config import task_from_dict
from jaxsoft.placement.result import PlacementResult, write_result
from jaxsoft.robot.registry import robot_urdf
from jaxsoft.robot.urdf import pin_model_from_urdf
from jaxsoft.tracking import tip_targets
from jaxsoft.verify import VerifyReport, perturb_bases, read_placement, verify_dir

from pin_reference import PinChain

K = 12


def _yaw(T, deg):
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    R = np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])
    return R @ T


def _write_result(tmp_path, kaa, far_arm=True):
    """A full result.json (what ``jaxsoft place`` writes): Kaa's base at (1, 2, 0.5) yawed
    30 deg; the object follows a straight reachable line (FK of Kaa through the base, grasp
    offset); a second Kaa placed 10 m away (unreachable; the same robot, so no second compile)."""
    T_w_a = _yaw(np.eye(4), 30.0)
    T_w_a[:3, 3] = [1.0, 2.0, 0.5]
    T_o_e = np.eye(4)
    T_o_e[:3, 3] = [0.0, -0.25, 0.0]
    T_a_e0 = np.array(kin.fk(kaa, np.array([0.2, 0.5, -0.4, 0.6, 0.3, -0.2], np.float32)), float)
    T_w_o0 = T_w_a @ T_a_e0 @ np.linalg.inv(T_o_e)
    poses = np.repeat(T_w_o0[None], K, 0)
    # The line of test_joint_paths in Kaa's base frame (offset in the world by R_w_a d).
    poses[:, :3, 3] += np.linspace(-0.5, 0.5, K)[:, None] * (T_w_a[:3, :3] @ np.array([0.0, 0.2, 0.15]))
    arms = [{"name": "kaa", "robot": "kaa", "limits": "sim", "grasp": {"matrix": T_o_e.tolist()},
             "base": {"x": [0.0, 2.0], "y": [1.0, 3.0], "z": [0.0, 1.0], "b_deg": [-180.0, 180.0]}}]
    base_vars = [[1.0, 2.0, 0.5, 0.0, math.radians(30.0), 0.0]]
    if far_arm:
        arms.append({"name": "far", "robot": "kaa", "limits": "sim", "grasp": {"xyz": [0.0, 0.0, 0.0]},
                     "base": {"x": [10.0, 12.0], "y": [1.0, 3.0], "z": 0.5, "b_deg": [-180.0, 180.0]}})
        base_vars.append([11.0, 2.0, 0.5, 0.0, 0.0, 0.0])
    task = task_from_dict({"name": "verify", "object_mass_kg": 1.0,
                           "poses": {"kind": "list", "poses": [{"matrix": T.tolist()} for T in poses]},
                           "optimizer": {"perturb_m": 0.1, "perturb_deg": 10.0}, "arms": arms})
    write_result(_result(task, np.array(base_vars)), tmp_path)
    return T_w_a, T_o_e, poses


def _result(task, base_vars):
    """A PlacementResult at the given bases (as place() returns, without a GA run)."""
    K, A = task.n_poses, task.n_arms
    return PlacementResult(task=task, best_x=np.concatenate([v[a.free_mask] for v, a in zip(base_vars, task.arms)]),
                           score=1.0, base_vars=base_vars, status=np.zeros((K, A), np.int8),
                           values=np.full((K, A), 0.5), max_history=np.zeros(1), mean_history=np.zeros(1),
                           ever_reached=np.ones((K, A), bool), n_evaluated=1, population=1,
                           timings={"tables_s": 0.0, "fold_s": 0.0, "compile_s": 0.0, "optimize_s": 0.0},
                           w_scale=[1.0] * A, weight_per_arm_n=4.9)


def test_verify_dir_reports_errors_perturbation_and_plots(tmp_path, kaa):
    T_w_a, T_o_e, poses = _write_result(tmp_path, kaa)
    events = []
    # 4 IK attempts per pose (the far arm spends them all at every pose), as the CLI test's
    # --restarts 4: one compiled planner for the file.
    typed = verify_dir(tmp_path, perturb=3, progress=events.append, n_restarts=4)
    report = typed.to_dict()
    on_disk = json.loads((tmp_path / "verify.json").read_text())
    assert on_disk == json.loads(json.dumps(report))
    # verify.json reads back into the same report (and the same summary).
    assert VerifyReport.from_dict(on_disk).summary() == typed.summary()
    assert [e.stage for e in events if e.finished] == ["verify", "verify_perturb"]
    assert on_disk["arms"][0]["max_pos_err_m"] == report["arms"][0]["max_pos_err_m"]
    kaa_rep, far_rep = report["arms"]
    assert kaa_rep["all_reached"] and kaa_rep["continuous"] and len(kaa_rep["poses"]) == K
    assert kaa_rep["max_pos_err_m"] <= 1.05e-4 and kaa_rep["max_rot_err_deg"] <= math.degrees(1e-3) + 1e-3
    # Independent check of the reported errors: Pinocchio FK of the reported joint path.
    ref = PinChain(pin_model_from_urdf("kaa", xml=robot_urdf("kaa")), kaa.base_link, kaa.tip_link)
    for row, T_w_o in zip(kaa_rep["poses"], poses):
        T_w_e = T_w_a @ ref.fk(np.asarray(row["q"]))
        T_des = T_w_o @ T_o_e
        assert abs(np.linalg.norm(T_w_e[:3, 3] - T_des[:3, 3]) - row["pos_err_m"]) < 2e-6
        np.testing.assert_allclose(row["p_desired"], T_des[:3, 3], atol=1e-9)
    # The arm 10 m away reaches nothing, and says so.
    assert not far_rep["all_reached"] and far_rep["unreached_poses"] == list(range(K))
    assert far_rep["max_pos_err_m"] > 5.0 and report["max_pos_err_m"] == far_rep["max_pos_err_m"]
    p = report["perturb"]
    assert p["n"] == 3 and p["max_m"] == 0.1 and len(p["bases"]) == 3
    assert len(p["arms"]["kaa"]["perturbed"]["max_pos_err_m"]["all"]) == 3
    assert 0.0 <= p["arms"]["kaa"]["fraction_perturbed_worse_pos"] <= 1.0
    for name in ("verify_path_kaa.png", "verify_path_far.png", "verify_perturb.png"):
        assert (tmp_path / name).stat().st_size > 10_000
    assert not list(tmp_path.glob("*.tmp*"))


def test_perturb_bases_changes_only_free_variables(tmp_path, kaa):
    _write_result(tmp_path, kaa)
    placement = read_placement(tmp_path)
    bases = perturb_bases(placement, 64, key=jax.random.PRNGKey(0), max_m=0.1, max_deg=10.0)
    assert bases.shape == (64, 2, 4, 4)
    d_kaa = bases[:, 0, :3, 3] - placement.arms[0].T_w_a[:3, 3]
    assert np.all(np.abs(d_kaa) <= 0.1 + 1e-9) and np.std(d_kaa[:, 2]) > 0.01  # z free for Kaa
    d_far = bases[:, 1, :3, 3] - placement.arms[1].T_w_a[:3, 3]
    assert np.all(np.abs(d_far[:, 2]) < 1e-9)  # z fixed for the other arm
    yaw = np.degrees(np.arctan2(bases[:, 0, 1, 0], bases[:, 0, 0, 0])) - 30.0
    assert np.all(np.abs(yaw) <= 10.0 + 1e-6) and np.std(yaw) > 1.0
    assert np.allclose(bases[:, :, 2, 2], 1.0)  # only yaw is free: z stays vertical


def test_tip_targets_is_eq_4_6(kaa):
    rng = np.random.default_rng(0)
    from jaxsoft.geometry_np import pose_xyz_euler

    T_w_a = pose_xyz_euler(rng.normal(size=3), rng.normal(size=3))
    T_w_o = np.stack([pose_xyz_euler(rng.normal(size=3), rng.normal(size=3)) for _ in range(4)])
    T_o_e = pose_xyz_euler(rng.normal(size=3), rng.normal(size=3))
    expect = np.stack([np.linalg.inv(T_w_a) @ T @ T_o_e for T in T_w_o])
    np.testing.assert_allclose(tip_targets(T_w_a, T_w_o, T_o_e), expect, atol=1e-12)


FAST = ("--restarts", "4")


def test_cli_exit_codes_and_errors(tmp_path, kaa, capsys):
    _write_result(tmp_path, kaa)
    assert main(["verify", str(tmp_path), "--no-plots", "--quiet", *FAST]) == 1  # the far arm misses by metres
    out = capsys.readouterr().out
    assert "NOT REACHED" in out and "verify.json" in out
    good = tmp_path / "good"
    good.mkdir()
    _write_result(good, kaa, far_arm=False)
    assert main(["verify", str(good), "--no-plots", "--json", *FAST]) == 0
    assert json.loads(capsys.readouterr().out)["arms"][0]["all_reached"]
    # The success path as a user sees it: the summary on stdout, progress on stderr.
    assert main(["verify", str(good), "--no-plots", *FAST]) == 0
    cap = capsys.readouterr()
    assert f"{K}/{K}" in cap.out and "NOT REACHED" not in cap.out
    assert "jaxsoft verify: planning the joint path of arm 'kaa'" in cap.err
    # Bad input: one line, exit code 2, naming the file and the field.
    assert main(["verify", str(tmp_path / "missing")]) == 2
    assert "no such file" in capsys.readouterr().err
    data = json.loads((good / "result.json").read_text())
    data["bases"][0]["matrix"][0][0] = 5.0
    (good / "result.json").write_text(json.dumps(data))
    assert main(["verify", str(good)]) == 2
    err = capsys.readouterr().err
    assert "bases[0].matrix" in err and "result.json" in err and err.count("\n") == 1
    with pytest.raises(InputDataError, match="missing keys"):
        (good / "result.json").write_text(json.dumps({"arms": []}))
        read_placement(good)
