"""End to end on a small synthetic table: place() -> result.json (stable keys) -> plots,
the CLI, and a task no design can reach (it finishes and names the poses and arms)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from jaxsoft.cli.main import main as cli_main
from jaxsoft.placement.pipeline import arm_table_key, place
from jaxsoft.placement.plots import write_plots
from jaxsoft.placement.result import read_result, write_result
from jaxsoft.placement.config import task_from_dict, task_to_dict
from jaxsoft.tables import Table, TableSpec

SPEC = TableSpec(lower=(-1.0, -1.0, -1.0), upper=(1.0, 1.0, 1.0), d_xyz=(0.1, 0.1, 0.1), d_rot=2 * math.pi)


def synthetic_table():
    """King-Louie-like: one orientation bin, reached within 0.8 m of the base, manipulability
    largest at 0.5 m, payload 20 N everywhere."""
    nx, ny, nz, nr, _, _ = SPEC.shape
    c = [SPEC.lower[k] + np.arange(n) * SPEC.d_xyz[k] for k, n in enumerate((nx, ny, nz))]
    r = np.sqrt(c[0][:, None, None] ** 2 + c[1][None, :, None] ** 2 + c[2][None, None, :] ** 2)
    reached = np.broadcast_to((r <= 0.8)[..., None, None, None], SPEC.shape).reshape(-1)
    w = np.where(reached, np.broadcast_to(np.exp(-(r - 0.5) ** 2 / 0.1)[..., None, None, None], SPEC.shape).reshape(-1),
                 0.0).astype(np.float32)
    f = np.where(reached, 20.0, 0.0).astype(np.float32)
    return Table(reached=reached, w_max=w, payload_at_w=f, payload_best=f, hits=reached.astype(np.int32),
                 spec=SPEC, robot_name="king_louie")


def task_dict(far=False):
    poses = [{"xyz": [0.0, 0.0, 0.0]}, {"xyz": [0.2, 0.0, 0.1]}, {"xyz": [0.4, 0.0, 0.2]}]
    if far:
        poses[2] = {"xyz": [9.0, 0.0, 0.0]}  # 9 m away: outside every base's reach (same shapes: no recompile)
    arm = {"robot": "king_louie", "grasp": {"xyz": [0.0, 0.0, 0.0]},
           "base": {"x": [-1.5, 1.5], "y": [-1.5, 1.5], "z": 0.0}}
    return {"name": "synthetic", "object_mass_kg": 1.0,
            "poses": {"kind": "list", "poses": poses},
            "optimizer": {"population": 64, "generations": 15},
            "arms": [dict(arm, name="left", grasp={"xyz": [0.0, -0.1, 0.0]}),
                     dict(arm, name="right", grasp={"xyz": [0.0, 0.1, 0.0]})]}


@pytest.fixture(scope="module")
def tables():
    t = synthetic_table()
    task = task_from_dict(task_dict())
    return {arm_table_key(a): t for a in task.arms}


def test_place_result_json_and_plots(tables, tmp_path):
    task = task_from_dict(task_dict())
    events = []
    res = place(task, tables=tables, ik_check=False, progress=events.append)
    # progress: every stage in pipeline order, the GA's ending with its best score
    stages = list(dict.fromkeys(e.stage for e in events))
    assert stages == ["fold", "compile", "optimize"]
    last = [e for e in events if e.stage == "optimize"][-1]
    assert last.finished and last.done == task.settings.generations
    assert last.best == pytest.approx(res.max_history[-1]) and last.mean == pytest.approx(res.mean_history[-1])
    assert res.feasible and not res.never_reached()
    assert res.score > 0.5 * task.n_poses * task.n_arms  # both arms find bases in reach
    path = write_result(res, tmp_path)
    data = json.loads(path.read_text())
    assert data == json.loads(json.dumps(res.to_dict()))
    # result.json reads back into the same result: its task too, the summary, to_dict again
    back = read_result(tmp_path)
    assert back.to_dict() == data and back.summary() == res.summary()
    np.testing.assert_array_equal(back.best_x, res.best_x)
    np.testing.assert_array_equal(back.base_vars, res.base_vars)
    np.testing.assert_array_equal(back.status, res.status)
    assert task_to_dict(back.task) == task_to_dict(task) and back.task.source == task.source
    for key in ("score", "arms", "bases", "object_poses", "object_mass_kg", "poses", "settings", "seed", "timings"):
        assert key in data
    assert set(data["timings"]) >= {"tables_s", "compile_s", "optimize_s"}
    b = data["bases"][0]
    assert b["arm"] == "left" and len(b["xyz"]) == 3 and len(b["euler_xzx_deg"]) == 3
    T = np.array(b["matrix"])
    np.testing.assert_allclose(T[:3, 3], b["xyz"])
    assert data["poses"][0]["arms"][0]["status"] == "direct"
    assert data["score"] == pytest.approx(sum(a["score"] for p in data["poses"] for a in p["arms"]), rel=1e-5)
    # the stored bases reproduce each pose's tip in the arm frame within the table bounds
    T_w_o = np.array(data["object_poses"])
    T_a_e = np.linalg.inv(T) @ T_w_o @ np.array(data["arms"][0]["T_o_e"])
    assert np.all(np.abs(T_a_e[:, :3, 3]) < 1.0)
    pngs = write_plots(res, tmp_path)
    assert all(p.stat().st_size > 1000 for p in pngs)
    assert "left" in res.summary() and "optimize" in res.summary()


def test_folds_are_reused_across_runs(tables):
    from jaxsoft.placement.pipeline import fold_key

    task = task_from_dict(task_dict())
    folds = {}
    first = place(task, tables=tables, folds=folds, ik_check=False)
    assert list(folds) == [fold_key(task, arm_table_key(task.arms[0]))]  # both arms share one table
    cached = next(iter(folds.values()))
    # another seed: no table needed (none given), the fold is the cached one
    second = place(task.with_settings(seed=1), folds=folds, ik_check=False)
    assert next(iter(folds.values())) is cached and len(folds) == 1
    assert second.w_scale == first.w_scale and second.score > 0.5 * task.n_poses * task.n_arms


def test_result_json_that_contradicts_itself_is_refused(tables, tmp_path):
    from jaxsoft.errors import InputDataError
    from jaxsoft.placement.result import PlacementResult

    res = place(task_from_dict(task_dict()), tables=tables, ik_check=False)
    d = json.loads(json.dumps(res.to_dict()))
    moved = json.loads(json.dumps(d))
    moved["bases"][1]["xyz"][0] += 0.05  # the matrix still says where it was
    with pytest.raises(InputDataError, match=r"run\.json: field 'bases\[1\]\.matrix': contradicts"):
        PlacementResult.from_dict(moved, source="run.json")
    bad = json.loads(json.dumps(d))
    bad["poses"][0]["arms"][1]["status"] = "reached"
    with pytest.raises(InputDataError, match=r"'poses\[0\]\.arms\[1\]\.status'.*direct, face"):
        PlacementResult.from_dict(bad, source="run.json")
    bad = json.loads(json.dumps(d))
    bad["task"]["arms"][0]["robot"] = "kraken"
    with pytest.raises(InputDataError, match=r"field 'task\.arms\[0\]\.robot'"):
        PlacementResult.from_dict(bad, source="run.json")
    (tmp_path / "result.json").write_text(json.dumps({"score": 1.0}))
    with pytest.raises(InputDataError, match="missing keys"):
        read_result(tmp_path)


def test_unreachable_task_finishes_and_names_poses(tables):
    task = task_from_dict(task_dict(far=True))
    res = place(task, tables=tables, ik_check=False)
    assert not res.feasible
    assert sorted(res.never_reached()) == [(2, "left"), (2, "right")]
    text = res.summary()
    # misses as counts and ranges (issue 20), per arm
    assert "NOT REACHABLE" in text and "arm 'left': 1 pose (2); arm 'right': 1 pose (2)" in text
    d = res.to_dict()
    assert d["never_reached"] == [{"index": 2, "arm": "left"}, {"index": 2, "arm": "right"}]
    assert d["poses"][2]["arms"][0]["status"] == "outside"
    assert d["poses"][0]["arms"][0]["status"] == "direct"  # the reachable poses are still reached


def test_cli_progress_printer_lines_and_bar():
    import io

    from jaxsoft.cli.progress_view import ProgressPrinter
    from jaxsoft.progress import Progress

    out = io.StringIO()
    show = ProgressPrinter("jaxsoft place", file=out)
    show(Progress("tables", 0, 1, "table of kaa: read from the cache"))
    show(Progress("fold", 1, 1))  # no message: nothing to print
    for g in (0, 10, 20):
        show(Progress("optimize", g, 20, "optimising ..." if g == 0 else "", best=1.5 * g, mean=0.5 * g))
    show(Progress("ik_check", 0, 2, "IK check of every arm's joint path ..."))
    text = out.getvalue()
    assert text.startswith("jaxsoft place: table of kaa: read from the cache\n")
    assert "jaxsoft place: optimising ..." in text and "20/20" in text and "best 30.000, mean 10.000" in text
    assert text.rstrip().endswith("jaxsoft place: IK check of every arm's joint path ...")


def test_cli_errors_are_one_line(tmp_path, capsys):
    p = tmp_path / "bad.toml"
    p.write_text('object_mass_kg = "heavy"\n')
    assert cli_main(["place", str(p)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "object_mass_kg" in err and str(p) in err


def test_pose_status_names_and_groups():
    from jaxsoft.placement.status import PoseStatus, is_neighbour, is_penalised

    assert [s.label for s in PoseStatus] == ["direct", "face", "edge", "corner", "penalty", "outside"]
    assert all(PoseStatus.from_label(s.label) is s for s in PoseStatus)
    with pytest.raises(ValueError, match="direct, face"):
        PoseStatus.from_label("reached")
    st = np.arange(6, dtype=np.int8)
    assert is_neighbour(st).tolist() == [False, True, True, True, False, False]
    assert is_penalised(st).tolist() == [False, False, False, False, True, True]
