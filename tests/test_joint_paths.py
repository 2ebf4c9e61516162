"""Joint paths: continuous on a straight line, FK of the path checked with Pinocchio,
within limits, unreachable poses reported, jumps reported, batches of paths."""

from __future__ import annotations

import math

import jax
import numpy as np
import pytest

from jaxsoft import kinematics as kin
from jaxsoft.errors import InputDataError
from jaxsoft.joint_paths import JointPath, plan_joint_path
from jaxsoft.robot.registry import robot_urdf
from jaxsoft.robot.urdf import pin_model_from_urdf
from jaxsoft.tracking import check_path

from pin_reference import PinChain

K = 12  # poses per path (one compile per robot and batch size)


def _line(robot, q_mid, delta):
    """K tip poses on a straight line through FK(q_mid), fixed orientation."""
    T0 = np.array(kin.fk(robot, np.asarray(q_mid, np.float32)), float)
    T = np.repeat(T0[None], K, 0)
    T[:, :3, 3] += np.linspace(-0.5, 0.5, K)[:, None] * np.asarray(delta)
    return T


def test_straight_line_is_continuous_and_within_limits(kaa):
    T = _line(kaa, [0.2, 0.5, -0.4, 0.6, 0.3, -0.2], [0.0, 0.2, 0.15])
    path = plan_joint_path(kaa, T, key=jax.random.PRNGKey(0))
    assert isinstance(path, JointPath) and path.q.shape == (K, 6)
    assert bool(np.all(path.reached)) and bool(np.all(path.smooth))
    # 2.3 cm between poses: a few degrees of joint motion, never a branch change.
    assert float(np.max(path.jump[1:])) < math.radians(10)
    q = np.asarray(path.q, float)
    assert np.all(q >= kaa.q_min - 1e-6) and np.all(q <= kaa.q_max + 1e-6)
    ref = PinChain(pin_model_from_urdf("kaa", xml=robot_urdf("kaa")), kaa.base_link, kaa.tip_link)
    T_pin = np.stack([ref.fk(qk) for qk in q])
    assert np.max(np.linalg.norm(T_pin[:, :3, 3] - T[:, :3, 3], axis=-1)) <= 1.05e-4
    rep = check_path(path).to_dict()
    assert rep["all_reached"] and rep["continuous"] and rep["unreached_poses"] == []
    # Seeded by the previous solution, each step needs only a few iterations.
    assert float(np.mean(path.iterations[1:])) < 15


def test_unreachable_poses_are_reported(kaa):
    T = _line(kaa, [0.2, 0.5, -0.4, 0.6, 0.3, -0.2], [0.0, 0.2, 0.15])
    T[5:7, :3, 3] = [6.0, 0.0, 0.0]  # 3x the reach away
    path = plan_joint_path(kaa, T, key=jax.random.PRNGKey(1))
    reached = np.asarray(path.reached)
    assert not reached[5] and not reached[6]
    assert reached[:5].all() and reached[7:].all()
    assert np.all(np.asarray(path.pos_err)[5:7] > 1.0)
    rep = check_path(path).to_dict()
    assert rep["unreached_poses"] == [5, 6] and not rep["all_reached"]
    q = np.asarray(path.q, float)
    assert np.all(q >= kaa.q_min - 1e-6) and np.all(q <= kaa.q_max + 1e-6)


def test_jumps_are_reported_and_q_start_counts(kaa):
    qa = np.array([0.8, 0.6, -0.7, 0.9, 0.5, -0.6], np.float32)
    qb = -qa
    Ta, Tb = (np.array(kin.fk(kaa, q), float) for q in (qa, qb))
    T = np.stack([Ta] * (K // 2) + [Tb] * (K - K // 2))
    path = plan_joint_path(kaa, T, q_start=qa, key=jax.random.PRNGKey(2))
    assert bool(np.all(path.reached))
    jump = np.asarray(path.jump)
    assert jump[0] < 1e-3  # q_start is already a solution of the first pose
    k = K // 2
    assert jump[k] > math.radians(20) and not bool(path.smooth[k])
    assert check_path(path).to_dict()["jumps_at_poses"] == [k]


def test_batch_of_paths_and_position_only(kaa, king_louie):
    T = _line(kaa, [0.2, 0.5, -0.4, 0.6, 0.3, -0.2], [0.0, 0.2, 0.15])
    shifts = np.array([0.0, 0.02, -0.02])
    Tb = np.repeat(T[None], 3, 0)
    Tb[:, :, 0, 3] += shifts[:, None]
    paths = plan_joint_path(kaa, Tb, key=jax.random.PRNGKey(3), n_starts=8)  # each a compile of its own: few starts
    assert paths.q.shape == (3, K, 6) and paths.reached.shape == (3, K)
    assert bool(np.all(paths.reached)) and bool(np.all(paths.smooth[0]))
    # A shifted line may leave the branch it started on (a 6-joint arm folds at the edge
    # of a branch's workspace): then the jump must be where the IK needed a restart.
    restarted = np.asarray(paths.iterations) > 20
    assert np.all(np.asarray(paths.smooth) | restarted)
    fk = np.asarray(kin.fk(kaa, paths.q))
    assert np.max(np.linalg.norm(fk[..., :3, 3] - Tb[..., :3, 3], axis=-1)) <= 1.05e-4
    # King Louie (4 joints) follows the positions of a line; orientation is free.
    T = _line(king_louie, [0.3, 0.4, -0.3, 0.6], [0.1, 0.2, 0.1])
    T[:, :3, :3] = np.eye(3)
    path = plan_joint_path(king_louie, T, key=jax.random.PRNGKey(4), n_starts=8)
    assert bool(np.all(path.reached)) and bool(np.all(path.smooth))


def test_bad_input(kaa):
    with pytest.raises(InputDataError, match=r"T_a_e_path must have shape"):
        plan_joint_path(kaa, np.eye(4), key=jax.random.PRNGKey(0))
    with pytest.raises(InputDataError, match=r"q_start must have shape"):
        plan_joint_path(kaa, np.eye(4)[None], q_start=np.zeros(3), key=jax.random.PRNGKey(0))


def test_best_start_prefers_fewest_failures_then_least_travel():
    from jaxsoft.joint_paths import _best_start

    # 2 poses, 1 path, 3 plans: plan 0 misses a pose, plans 1 and 2 do not; plan 2 travels less.
    K, P, S, n = 2, 1, 3, 2
    q = np.arange(K * P * S * n, dtype=np.float32).reshape(K, P * S, n)
    reached = np.array([[True, True, True], [False, True, True]])
    jump = np.array([[0.0, 0.0, 0.0], [0.1, 0.5, 0.2]], np.float32)
    path = JointPath(q=q, reached=reached, pos_err=np.zeros((K, S)), rot_err=np.zeros((K, S)), jump=jump,
                     smooth=jump <= 0.3, iterations=np.zeros((K, S), np.int32))
    best = _best_start(path, P, S)
    assert best.q.shape == (K, P, n)
    np.testing.assert_array_equal(best.q[:, 0], q[:, 2])
    # Plan 1 jumps (0.5 > 0.3): a jump counts as a failure, so plan 2 wins even over less travel.
    jump[1] = [0.1, 0.05, 0.5]
    path = path._replace(jump=jump, smooth=jump <= 0.3)
    np.testing.assert_array_equal(_best_start(path, P, S).q[:, 0], q[:, 1])


def test_multi_start_plans_are_no_worse_than_one(kaa):
    T = _line(kaa, [0.2, 0.5, -0.4, 0.6, 0.3, -0.2], [0.0, 0.2, 0.15])
    one = plan_joint_path(kaa, T, key=jax.random.PRNGKey(3), n_starts=1)
    many = plan_joint_path(kaa, T, key=jax.random.PRNGKey(3), n_starts=8)
    failing = lambda p: int(np.sum(~np.asarray(p.reached) | ~np.asarray(p.smooth)))  # noqa: E731
    assert failing(many) <= failing(one) and failing(many) == 0


def test_max_unreached_stops_a_path_that_cannot_do_better(kaa):
    # Poses 5 and 6 out of reach: with max_unreached=0 planning stops once every start has
    # missed pose 5 (those that have wait for the others); the poses not planned by then
    # count as unreached.
    T = _line(kaa, [0.2, 0.5, -0.4, 0.6, 0.3, -0.2], [0.0, 0.2, 0.15])
    T[5:7, :3, 3] = [6.0, 0.0, 0.0]
    full = plan_joint_path(kaa, T, key=jax.random.PRNGKey(1))
    cut = plan_joint_path(kaa, T, key=jax.random.PRNGKey(1), max_unreached=0)
    assert np.asarray(full.reached)[7:].all() and np.asarray(cut.reached)[:5].all()
    assert not np.asarray(cut.reached)[5:7].any() and not np.asarray(cut.reached)[-1]
    assert int(cut.iterations[-1]) == 0 and int(np.sum(cut.iterations)) < int(np.sum(full.iterations))
    # A bound the path meets changes nothing it reports.
    two = plan_joint_path(kaa, T, key=jax.random.PRNGKey(1), max_unreached=2)
    np.testing.assert_array_equal(np.asarray(two.reached), np.asarray(full.reached))


def test_padding_paths_are_not_planned_and_starts_share_one_program(kaa):
    T = _line(kaa, [0.2, 0.5, -0.4, 0.6, 0.3, -0.2], [0.0, 0.2, 0.15])
    Tb = np.repeat(T[None], 2, 0)
    both = plan_joint_path(kaa, Tb, key=jax.random.PRNGKey(5), n_starts=8)
    first = plan_joint_path(kaa, Tb, key=jax.random.PRNGKey(5), n_starts=8, paths=1)
    assert bool(np.all(first.reached[0])) and not np.any(first.reached[1])  # path 1: padding
    assert int(np.sum(first.iterations[1])) == 0 and int(np.sum(both.iterations[1])) > 0
    one = plan_joint_path(kaa, Tb, key=jax.random.PRNGKey(5), n_starts=1, start_slots=8)
    assert bool(np.all(one.reached)) and bool(np.all(one.smooth))
