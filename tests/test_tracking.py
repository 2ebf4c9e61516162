"""Tracking an object path: tip targets (Eq. 4.6), the measured errors of a planned path
checked against Pinocchio FK and Jacobian of the same joint path composed with the base in
float64 (independent of the solver and of jaxsoft's kinematics), batches of bases, and the
per-path check."""

from __future__ import annotations

import json
import math

import jax
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from jaxsoft import kinematics as kin
from jaxsoft.robot.registry import robot_urdf
from jaxsoft.robot.urdf import pin_model_from_urdf
from jaxsoft.tracking import ArmTracking, PathCheck, check_path, check_paths, load_arm_robot, tip_targets, track_path

from pin_reference import PinChain

K = 12  # as tests/test_joint_paths.py and tests/test_verify.py: the planner compiles once


def _base(xyz, yaw_deg):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", yaw_deg, degrees=True).as_matrix()
    T[:3, 3] = xyz
    return T


def _object_path(kaa, T_w_a, T_o_e):
    """Object poses whose grasp follows FK of Kaa along a straight joint-space line."""
    q = np.linspace([0.2, 0.5, -0.4, 0.6, 0.3, -0.2], [0.4, 0.3, -0.2, 0.4, 0.5, 0.0], K).astype(np.float32)
    T_a_e = np.asarray(kin.fk(kaa, q), float)
    return T_w_a @ T_a_e @ np.linalg.inv(T_o_e)


def test_tip_targets_batch_shapes():
    rng = np.random.default_rng(1)
    T_w_a = np.stack([_base(rng.normal(size=3), d) for d in (0.0, 40.0, -75.0)]).reshape(3, 1, 4, 4)
    T_w_o = np.stack([_base(rng.normal(size=3), d) for d in (10.0, 20.0)])
    T_o_e = _base([0.0, 0.1, 0.0], 90.0)
    out = tip_targets(T_w_a, T_w_o, T_o_e)
    assert out.shape == (3, 1, 2, 4, 4) and out.dtype == np.float64
    for i in range(3):
        for k in range(2):
            np.testing.assert_allclose(out[i, 0, k], np.linalg.inv(T_w_a[i, 0]) @ T_w_o[k] @ T_o_e, atol=1e-12)
    # each base its own object poses (several paths from one base, planned together)
    own = np.stack([T_w_o, T_w_o[::-1], T_w_o[:1].repeat(2, 0)])  # (3, K, 4, 4)
    out = tip_targets(T_w_a[:, 0], own, T_o_e)
    assert out.shape == (3, 2, 4, 4)
    for i in range(3):
        np.testing.assert_allclose(out[i], tip_targets(T_w_a[i, 0], own[i], T_o_e), atol=1e-12)


def test_tracking_errors_match_pinocchio(kaa):
    robot = load_arm_robot("kaa", "sim")
    T_o_e = _base([0.0, -0.25, 0.0], 0.0)
    T_w_a = _base([1.0, 2.0, 0.5], 30.0)
    T_w_o = _object_path(kaa, T_w_a, T_o_e)
    # Two bases in one call: the one the path was made from, and one 3 m away (unreachable).
    bases = np.stack([T_w_a, _base([4.0, 2.0, 0.5], 30.0)])
    t = track_path(robot, bases, T_w_o, T_o_e, key=jax.random.key(0))
    assert t.batch_shape == (2,) and t.q.shape == (2, K, 6) and t.pos_err.shape == (2, K)
    ref = PinChain(pin_model_from_urdf("kaa", xml=robot_urdf("kaa")), kaa.base_link, kaa.tip_link)
    T_w_des = T_w_o @ T_o_e
    for b in range(2):
        for k in range(K):
            q = np.asarray(t.q[b, k], float)
            T_w_e = bases[b] @ ref.fk(q)
            pos = np.linalg.norm(T_w_e[:3, 3] - T_w_des[k, :3, 3])
            rot = Rotation.from_matrix(T_w_des[k, :3, :3].T @ T_w_e[:3, :3]).magnitude()
            # float32 FK of the planned q against float64 Pinocchio: a few 1e-7.
            assert abs(t.pos_err[b, k] - pos) < 2e-6 and abs(t.rot_err[b, k] - rot) < 1e-5
            np.testing.assert_allclose(t.p_act[b, k], T_w_e[:3, 3], atol=2e-6)
            np.testing.assert_allclose(t.p_des[b, k], T_w_des[k, :3, 3], atol=1e-12)
            J = ref.jacobian(q)
            assert t.manipulability[b, k] == pytest.approx(abs(np.linalg.det(J)), rel=1e-3, abs=1e-7)
    # From its own base the arm follows (IK tolerances 1e-4 m, 1e-3 rad); from 3 m away not.
    near, far = check_paths(t)
    assert near.follows and near.max_pos_err_m <= 1.05e-4 and near.max_rot_err_deg <= math.degrees(1e-3) + 1e-3
    assert not far.all_reached and far.unreached_poses == tuple(range(K)) and far.max_pos_err_m > 0.5
    assert check_path(t.base(0)) == near


def _tracking(reached, smooth, pos, rot, jump, w):
    K = len(reached)
    return ArmTracking(robot="r", q=np.zeros((K, 2)), reached=np.asarray(reached), smooth=np.asarray(smooth),
                       jump=np.asarray(jump, float), pos_err=np.asarray(pos, float), rot_err=np.asarray(rot, float),
                       manipulability=np.asarray(w, float), p_des=np.zeros((K, 3)), p_act=np.zeros((K, 3)))


def test_path_check_by_hand_and_round_trip():
    t = _tracking([True, False, True], [True, True, False], [1e-4, 0.2, 3e-4], [0.0, math.pi / 2, 0.1],
                  [0.0, 0.1, math.pi], [0.5, 0.1, 0.3])
    c = check_path(t)
    assert c.unreached_poses == (1,) and c.jumps_at_poses == (2,)
    assert not c.follows and not c.all_reached and not c.continuous
    assert c.max_pos_err_m == pytest.approx(0.2) and c.mean_pos_err_m == pytest.approx((1e-4 + 0.2 + 3e-4) / 3)
    assert c.max_rot_err_deg == pytest.approx(90.0) and c.max_jump_deg == pytest.approx(180.0)
    assert c.min_manipulability == pytest.approx(0.1)
    d = json.loads(json.dumps(c.to_dict()))
    assert d["follows"] is False and d["unreached_poses"] == [1]
    assert PathCheck.from_dict(d) == c
    ok = check_path(_tracking([True] * 2, [True] * 2, [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [1.0, 1.0]))
    assert ok.follows and ok.to_dict()["follows"] is True


def test_check_wants_one_path_or_a_batch_of_paths():
    t = _tracking([True] * 2, [True] * 2, [0.0] * 2, [0.0] * 2, [0.0] * 2, [1.0] * 2)
    with pytest.raises(ValueError, match="check_paths"):
        check_path(ArmTracking("r", *(np.stack([getattr(t, f)] * 3) for f in
                                      ("q", "reached", "smooth", "jump", "pos_err", "rot_err", "manipulability",
                                       "p_des", "p_act"))))
    with pytest.raises(ValueError, match=r"\(C, K\)"):
        check_paths(t)


@pytest.mark.parametrize("name", ["kaa", "baxter_left", "king_louie"])  # 6, 7 and 4 joints: det, JJ^T, position rows
def test_measured_fk_and_manipulability_match_pinocchio(name):
    """The measurement's FK and manipulability (float64 NumPy, tracking._fk_manipulability)
    against Pinocchio's FK and Jacobian in float64, batched over leading dimensions."""
    from jaxsoft.tracking import _fk_manipulability

    robot = load_arm_robot(name, None)
    lo, hi = robot.sampling_limits()
    q = np.random.default_rng(3).uniform(lo, hi, (2, 5, robot.n_joints)).astype(np.float32)
    T, w = _fk_manipulability(robot, q)
    assert T.shape == (2, 5, 4, 4) and w.shape == (2, 5)
    ref = PinChain(pin_model_from_urdf(name, xml=robot_urdf(name)), robot.base_link, robot.tip_link)
    for idx in np.ndindex(2, 5):
        qi = np.asarray(q[idx], float)
        np.testing.assert_allclose(T[idx], ref.fk(qi), atol=1e-12)
        J = ref.jacobian(qi)
        if robot.n_joints < 6:
            J = J[:3]
        expect = abs(np.linalg.det(J)) if J.shape[0] == J.shape[1] else math.sqrt(max(np.linalg.det(J @ J.T), 0.0))
        assert w[idx] == pytest.approx(expect, rel=1e-9, abs=1e-12)
