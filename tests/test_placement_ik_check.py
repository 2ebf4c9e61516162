"""The IK check of a placement: an arm whose base leaves the path out of reach is moved to
one from which its planned joint path follows every pose; an arm that already follows is
left where it is; Pinocchio's FK of the returned joint path from the returned base meets
every pose, and the record reads back from its JSON."""

from __future__ import annotations

import json
import math

import jax
import numpy as np

from jaxsoft.geometry_np import orientation_error
from jaxsoft.kinematics import fk
from jaxsoft.placement.config import task_from_dict
from jaxsoft.placement.ik_check import SearchSettings, check_ik
from jaxsoft.placement.result import IKCheck
from jaxsoft.robot.registry import robot_urdf
from jaxsoft.robot.urdf import pin_model_from_urdf
from jaxsoft.tracking import load_arm_robot

from pin_reference import PinChain
from placement_stubs import uniform_objective  # every bin scores alike: only the IK check tells designs apart

K = 12  # as tests/test_verify.py: one compiled planner (8 paths of 12 poses) for both


def _task(kaa, T_w_o):
    arm = {"name": "kaa", "robot": "kaa", "limits": "sim", "grasp": {"xyz": [0.0, 0.0, 0.0]},
           "base": {"x": [-1.5, 1.5], "y": [-1.5, 1.5], "z": 0.0}}
    poses = [{"matrix": T.tolist()} for T in T_w_o]
    return task_from_dict({"name": "refine", "object_mass_kg": 0.0, "poses": {"kind": "list", "poses": poses},
                           "optimizer": {"perturb_m": 0.2}, "arms": [arm]})


def test_ik_check_moves_only_an_arm_that_cannot_follow(kaa):
    # The object path: the tip of Kaa (base at the origin) along a smooth joint path.
    q = np.linspace([0.1, 0.5, -0.2, -0.6, 0.2, 0.3], [0.4, 0.7, 0.1, -0.3, -0.1, 0.5], K).astype(np.float32)
    T_w_o = np.asarray(fk(kaa, q), np.float64)
    task = _task(kaa, T_w_o)
    obj = uniform_objective(task)
    lower, upper = np.array([-1.5, -1.5]), np.array([1.5, 1.5])
    perturb = np.array([0.2, 0.2])
    key = jax.random.key(0)
    # One planner call per round (8 paths) of 8 starts each: the run is a small part of the
    # test, the planner's compile the rest.
    search = SearchSettings(n_sampled=256, path_checked=8)
    fast = dict(n_starts=8)

    # From the origin the arm follows: nothing moves.
    ok = check_ik(task, obj, np.zeros(2), lower, upper, perturb, key=key, search=search, **fast)
    assert ok.follows and ok.arms[0].before.follows and ok.arms[0].candidates_checked == 0
    np.testing.assert_array_equal(ok.x, np.zeros(2))
    assert not ok.moved and not ok.arms[0].moved

    # 0.8 m back along -x the path is out of reach.
    far = np.array([-0.8, 0.0])
    ref = check_ik(task, obj, far, lower, upper, perturb, key=key, search=search, **fast)
    r = ref.arms[0]
    assert r.before.unreached_poses and not r.before.follows
    assert ref.follows and r.after.follows, ref.summary()
    assert r.candidates_checked > 0 and r.moved_m > 0.1
    assert np.all(ref.x >= lower) and np.all(ref.x <= upper)
    assert "moved" in ref.summary()
    np.testing.assert_array_equal(ref.x_ga, far)  # where the GA had put it, for a planner's arrow
    np.testing.assert_allclose(r.T_w_a_before[:2, 3], far, atol=1e-6)
    np.testing.assert_allclose(r.T_w_a_after[:2, 3], ref.x, atol=1e-6)
    d = json.loads(json.dumps(ref.to_dict()))  # result.json's ik_check entry
    assert d["follows"] and d["arms"][0]["before"]["unreached_poses"] == list(r.before.unreached_poses)
    back = IKCheck.from_dict(d)
    assert back.summary() == ref.summary() and back.follows
    np.testing.assert_array_equal(back.arms[0].q, r.q)

    # Checked independently: Pinocchio's FK of the returned joint path, from the returned base,
    # puts the tip on every pose (within the IK tolerances), with no joint jump.
    chain = PinChain(pin_model_from_urdf("kaa", xml=robot_urdf("kaa")), kaa.base_link, kaa.tip_link)
    assert r.q.shape == (K, kaa.n_joints)
    for k in range(K):
        T_w_e = r.T_w_a_after @ chain.fk(r.q[k])
        assert np.linalg.norm(T_w_e[:3, 3] - T_w_o[k, :3, 3]) < 1e-3
        assert orientation_error(T_w_e[:3, :3], T_w_o[k, :3, :3]) < math.radians(0.5)
    assert np.abs(np.diff(r.q, axis=0)).max() < math.radians(20.0)
    sim = load_arm_robot("kaa", "sim")  # the task's joint-limit set
    assert np.all(r.q >= np.asarray(sim.q_min) - 1e-6) and np.all(r.q <= np.asarray(sim.q_max) + 1e-6)


def test_designs_scored_and_placed_in_buckets_match_one_at_a_time(kaa):
    """The IK check scores candidate designs and places their bases in padded buckets of
    rows (one program per bucket): each row equals the design's own, asked alone, and the
    objective's own functions."""
    import jax.numpy as jnp

    from jaxsoft.placement.ik_check import _arm_scores, arm_problem, design_arm_bases
    from jaxsoft.placement.objective import arm_scores, design_bases

    q = np.linspace([0.1, 0.5, -0.2, -0.6, 0.2, 0.3], [0.4, 0.7, 0.1, -0.3, -0.1, 0.5], K).astype(np.float32)
    task = _task(kaa, np.asarray(fk(kaa, q), np.float64))
    obj = uniform_objective(task)
    prob = arm_problem(task, obj, 0, np.array([-1.5, -1.5]), np.array([1.5, 1.5]), np.array([0.2, 0.2]), {})
    X = np.random.default_rng(0).uniform(-1.5, 1.5, (19, 2))  # more than one bucket of 16
    T = design_arm_bases(prob, X)
    assert T.shape == (19, 4, 4)
    for i in range(len(X)):
        np.testing.assert_array_equal(design_arm_bases(prob, X[i:i + 1])[0], T[i])
    np.testing.assert_array_equal(T, np.asarray(design_bases(obj, jnp.asarray(X, jnp.float32)), np.float64)[:, 0])
    sc, pen = _arm_scores(obj, X, 0)
    ref_sc, ref_pen = (np.asarray(v) for v in arm_scores(obj, jnp.asarray(X, jnp.float32), 0))
    np.testing.assert_array_equal(sc, ref_sc)
    np.testing.assert_array_equal(pen, ref_pen)
    for i in (0, 18):
        one = _arm_scores(obj, X[i:i + 1], 0)
        assert (one[0][0], one[1][0]) == (sc[i], pen[i])
