"""Workspace sets in the IK check (issue 20): a 3 x 3 x 3 grid checked as a set has no
"joint jumps" between unrelated poses (its raster order as a path has), and verify plans
its corner-to-corner diagonals (the thesis's check of exp. 6); a corner out of
reach from the GA's base is covered by the staged search (checked with Pinocchio); missed
poses are reported as counts and ranges, the full list only when asked for."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from jaxsoft.geometry_np import orientation_error
from jaxsoft.kinematics import fk
from jaxsoft.placement.config import task_from_dict
from jaxsoft.placement.ik_check import SearchSettings, check_ik, grid_corners
from jaxsoft.placement.result import ArmIKCheck, failing_text
from jaxsoft.robot.registry import robot_urdf
from jaxsoft.robot.urdf import pin_model_from_urdf
from jaxsoft.tracking import PathCheck, poses_text
from jaxsoft.verify import PlacedArm, Placement, VerifyReport, verify_placement

from pin_reference import PinChain
from placement_stubs import uniform_objective  # every bin scores alike: only the IK check tells designs apart

# A Kaa configuration whose tip pose is the centre of a 0.16 m grid that Kaa (base at the
# origin) reaches at all 27 poses, orientation fixed; from a base 0.15 m lower it misses
# exactly one corner.
Q0 = [-0.62, -0.84, 0.71, 0.72, 0.75, -0.06]
SIZE = 0.16


# The raster path and the diagonals verify plans have 27 poses each, 4 starts per path:
# one compiled planner for both.
N_PATH = 27
FAST = dict(n_starts=4)


def _task(kaa, poses_as=None):
    T0 = np.asarray(fk(kaa, np.array(Q0, np.float32)), float)
    poses = {"kind": "grid", "center": {"matrix": T0.tolist()}, "size_m": [SIZE] * 3, "n": [3, 3, 3]}
    if poses_as:
        poses["as"] = poses_as
    arm = {"name": "kaa", "robot": "kaa", "limits": "sim", "grasp": {"xyz": [0.0, 0.0, 0.0]},
           "base": {"x": [-0.5, 0.5], "y": [-0.5, 0.5], "z": [-0.5, 0.5]}}
    return task_from_dict({"name": "grid", "object_mass_kg": 0.0, "poses": poses,
                           "optimizer": {"perturb_m": 0.1}, "arms": [arm], "check": {"diagonal_poses": N_PATH}})


def _objective(task):
    return uniform_objective(task)


BOX = (np.full(3, -0.5), np.full(3, 0.5), np.full(3, 0.1))  # lower, upper, perturb (D = 3: x, y, z)


def test_a_grid_is_a_set_and_its_raster_order_is_not_a_path(kaa):
    task = _task(kaa)
    assert task.poses_kind == "grid" and task.is_set  # a grid is a set unless the config says otherwise
    obj = _objective(task)
    key = jax.random.key(0)
    ok = check_ik(task, obj, np.zeros(3), *BOX, key=key)
    a = ok.arms[0]
    assert ok.follows and a.before.kind == "set" and a.before.follows and a.candidates_checked == 0
    assert a.before.jumps_at_poses == () and a.before.coverage == 1.0 and a.q.shape == (27, 6)
    assert "reaches all 27 poses of the set" in a.summary()
    # The same 27 poses as a path in raster order (x slowest, z fastest): the planner has
    # to jump where one grid row ends and the next begins; nothing was ever wrong there.
    as_path = _task(kaa, "path")
    assert not as_path.is_set
    raster = check_ik(as_path, _objective(as_path), np.zeros(3), *BOX, key=key, search=SearchSettings(rounds=0),
                      **FAST)
    r = raster.arms[0]
    assert r.before.kind == "path" and r.before.jumps_at_poses and not raster.follows
    assert "joint jumps at" in r.summary()
    # Verified as the thesis verified exp. 6: each pose on its own, then the four
    # corner-to-corner paths through the grid's box as joint paths, beside its numbers.
    assert [p.name for p in task.verify_paths()][0] == "diagonal x-y-z- -> x+y+z+" and not as_path.verify_paths()
    placement = Placement(arms=(PlacedArm("kaa", "kaa", "sim", task.arms[0].T_o_e, a.T_w_a_after, np.zeros(6),
                                          ("x", "y", "z")),), object_poses=task.object_poses, source="grid",
                          pose_order="set", paths=tuple((p.name, p.poses()) for p in task.verify_paths()))
    rep = verify_placement(placement, key=key, **FAST)
    assert rep.kind == "set" and rep.arms[0].check.kind == "set" and rep.all_reached
    assert rep.arms[0].check.jumps_at_poses == ()
    assert [p.n_poses for p in rep.paths] == [N_PATH] * 4
    for p in rep.paths:  # the diagonals stay inside the reachable box: every pose reached
        c = p.arms[0].check
        assert c.kind == "path" and c.all_reached and p.max_pos_err_m < 1.5e-4, p.name
        T = p.arms[0].tracking  # the diagonal runs corner to corner
        np.testing.assert_allclose(np.abs(T.p_des[-1] - T.p_des[0]), SIZE, atol=1e-9)
    text = rep.summary()
    assert "thesis exp. 6" in text and "8.5 deg" in text and "diagonal x+y+z- -> x-y-z+" in text
    assert VerifyReport.from_dict(rep.to_dict()).summary() == text


def test_search_covers_a_corner_out_of_reach_from_the_gas_base(kaa):
    task = _task(kaa)
    obj = _objective(task)
    x_ga = np.array([0.0, 0.0, -0.15])
    res = check_ik(task, obj, x_ga, *BOX, key=jax.random.key(1))
    r = res.arms[0]
    corners = set(grid_corners(task.pose_set))
    missed = set(r.before.missed_poses)
    assert missed and missed <= corners, r.before  # from the GA's base: a corner only
    assert res.follows and r.after.follows and r.after.coverage == 1.0, res.summary()
    assert r.moved and r.candidates_checked > 0 and r.search and r.search[0].stage == "coarse"
    assert r.search[-1].best_coverage == 1.0
    assert np.all(res.x >= BOX[0]) and np.all(res.x <= BOX[1])
    assert "reaches every pose" in r.summary() and "coarse round" in r.summary()
    # Checked independently: Pinocchio's FK of the returned configurations, from the
    # returned base, puts the tip on every pose within the IK tolerances.
    chain = PinChain(pin_model_from_urdf("kaa", xml=robot_urdf("kaa")), kaa.base_link, kaa.tip_link)
    for k, T_w_o in enumerate(task.object_poses):
        T_w_e = r.T_w_a_after @ chain.fk(r.q[k])
        assert np.linalg.norm(T_w_e[:3, 3] - T_w_o[:3, 3]) < 1.5e-4
        assert orientation_error(T_w_e[:3, :3], T_w_o[:3, :3]) < 1.5e-3
    back = ArmIKCheck.from_dict(r.to_dict())
    assert back.summary() == r.summary() and back.search == r.search


def _check(unreached, n=1331, **kw):
    return PathCheck(tuple(unreached), (), 0.12, 0.01, 11.0, 1.0, 0.0, 0.01, kind="set", n_poses=n, **kw)


def test_missed_poses_are_counts_and_ranges_never_hundreds_of_numbers():
    assert poses_text([]) == "no poses"
    assert poses_text([5]) == "1 pose (5)"
    assert poses_text([3, 4, 5, 9]) == "4 poses (3-5, 9)"
    scattered = list(range(0, 600, 2))  # 300 poses, 300 ranges
    short = poses_text(scattered)
    assert short.startswith("300 poses (0, 2, 4, 6, 8, 10, ... and 294 more ranges)")
    full = poses_text(scattered, verbose=True)
    assert full.count(",") == 299 and "more" not in full
    c = _check(scattered, failed=(("manipulability", (1, 3)),))
    assert c.missed_poses == tuple(sorted(set(scattered) | {1, 3})) and c.coverage == pytest.approx(1 - 302 / 1331)
    text = failing_text(c)
    assert text.startswith("reaches 1,029/1,331 poses (77.3 %); misses 300 poses (0, 2, 4")
    assert "manipulability below its floor at 2 poses (1, 3)" in text
    assert len(text) < 300 and sum(ch.isdigit() for ch in text) < 120
    assert "and 294 more ranges" not in failing_text(c, verbose=True)
    assert "598" in failing_text(c, verbose=True) and "598" not in text
    # the record reads back with its criteria failures and kind
    back = PathCheck.from_dict(c.to_dict())
    assert back == c and back.to_dict()["coverage"] == pytest.approx(c.coverage)
