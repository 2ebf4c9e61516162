"""Folded tables cached beside their tables: a second run reads the fold instead of the
table and scores bit for bit as a fresh fold; another load, a rebuilt table or a damaged
fold file is never read as a hit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from jaxsoft.placement.config import task_from_dict
from jaxsoft.placement.folds import disk_key, pack, unpack
from jaxsoft.placement.objective import fold_bin_scores
from jaxsoft.placement.pipeline import arm_table_spec, place
from jaxsoft.robot.registry import load_robot
from jaxsoft.tables import Table, save_table
from jaxsoft.tables.store import cache_path, derived_path

D_ROT = math.radians(120)  # three orientation bins per axis: the neighbour rings matter


def _task(mass=1.0):
    arm = {"robot": "king_louie", "grasp": {"xyz": [0.0, 0.0, 0.0]},
           "base": {"x": [-1.0, 1.0], "y": [-1.0, 1.0], "z": 0.0},
           "table": {"lower_m": [-1.0, -1.0, -1.0], "upper_m": [1.0, 1.0, 1.0], "d_xyz_m": 0.2,
                     "d_rot_deg": math.degrees(D_ROT)}}
    return task_from_dict({"name": "folds", "object_mass_kg": mass,
                           "poses": {"kind": "list", "poses": [{"xyz": [0.1, 0.0, 0.0]}, {"xyz": [0.3, 0.1, 0.1]}]},
                           "optimizer": {"population": 16, "generations": 2},
                           "arms": [dict(arm, name="left")]})


def _table(spec, seed=0):
    rng = np.random.default_rng(seed)
    reached = rng.random(spec.size) < 0.3
    w = np.where(reached, rng.random(spec.size), 0.0).astype(np.float32)
    f = np.where(reached, rng.random(spec.size) * 20.0, 0.0).astype(np.float32)
    robot = load_robot("king_louie")
    return Table(reached=reached, w_max=w, payload_at_w=f, payload_best=f, hits=reached.astype(np.int32), spec=spec,
                 robot_name=robot.name, robot_fingerprint=robot.fingerprint())


@pytest.fixture
def cached_table(tmp_path):
    task = _task()
    robot = task.arms[0].load_robot()
    spec = arm_table_spec(task.arms[0], robot)
    path = cache_path(robot, spec, tmp_path)
    save_table(_table(spec), path)
    return tmp_path, path


def _stages(events):
    return [(e.stage, e.message) for e in events if e.message]


def test_second_run_reads_the_fold_not_the_table(cached_table):
    cache, table_path = cached_table
    task = _task()
    ev1, ev2 = [], []
    first = place(task, cache_dir=cache, ik_check=False, progress=ev1.append)
    assert any("reading" in m for s, m in _stages(ev1) if s == "tables")
    assert any(s == "fold" and "folding" in m for s, m in _stages(ev1))
    files = list(cache.glob("*.jxderived"))
    assert len(files) == 1 and files[0].name.startswith(table_path.stem + ".fold-")
    second = place(task, cache_dir=cache, ik_check=False, progress=ev2.append)
    assert not [s for s, _ in _stages(ev2) if s == "tables"]  # the table was not read
    assert any(s == "fold" and "read from" in m for s, m in _stages(ev2))
    np.testing.assert_array_equal(second.values, first.values)
    assert second.score == first.score and second.w_scale == first.w_scale
    np.testing.assert_array_equal(second.status, first.status)


def test_pack_round_trip_is_bit_identical():
    task = _task()
    spec = arm_table_spec(task.arms[0], task.arms[0].load_robot())
    t = _table(spec, seed=3)
    f = fold_bin_scores(t.reached, t.w_max, t.payload_at_w, spec, weight_per_arm_n=9.81, penalty=-100.0)
    arrays, meta = pack(f, -100.0)
    assert arrays["score"].size < spec.size  # only the bins that are not the penalty
    g = unpack(arrays, meta)
    np.testing.assert_array_equal(g.score, f.score)
    np.testing.assert_array_equal(g.status, f.status)
    assert g.spec == f.spec and g.w_scale == f.w_scale


def test_other_load_rebuilt_table_or_damage_is_never_a_hit(cached_table, caplog):
    cache, table_path = cached_table
    task = _task()
    place(task, cache_dir=cache, ik_check=False)
    # another object mass: another fold (and file)
    ev = []
    place(_task(mass=3.0), cache_dir=cache, ik_check=False, progress=ev.append)
    assert any(s == "fold" and "folding" in m for s, m in _stages(ev))
    assert len(list(cache.glob("*.jxderived"))) == 2
    # the table rebuilt with other contents: its old folds are stale
    spec = arm_table_spec(task.arms[0], task.arms[0].load_robot())
    save_table(_table(spec, seed=1), table_path)
    ev = []
    res = place(task, cache_dir=cache, ik_check=False, progress=ev.append)
    assert any(s == "fold" and "folding" in m for s, m in _stages(ev))
    # a damaged fold file: refolded (with a warning), then rewritten and read again
    w = 9.81 * 1.0
    fold_file = derived_path(table_path, "fold", disk_key(w, task.settings.penalty, task.settings.center_rule, ()))
    data = bytearray(fold_file.read_bytes())
    data[-5] ^= 0xFF
    fold_file.write_bytes(bytes(data))
    ev = []
    again = place(task, cache_dir=cache, ik_check=False, progress=ev.append)
    assert "damaged" in caplog.text
    assert any(s == "fold" and "folding" in m for s, m in _stages(ev))
    np.testing.assert_array_equal(again.values, res.values)
    ev = []
    place(task, cache_dir=cache, ik_check=False, progress=ev.append)
    assert any(s == "fold" and "read from" in m for s, m in _stages(ev))
