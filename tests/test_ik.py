"""IK: random reachable poses for each shipped robot (checked with Pinocchio's FK), joint
limits, position-only mode, unreachable targets, batch shapes, jit, the float64 path, and
the batch-last chain against jaxsoft.kinematics.

Every solve uses at most 8 targets so each robot compiles one lane buffer (fast tests).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsoft
from jaxsoft import kinematics as kin
from jaxsoft.errors import InputDataError
from jaxsoft.ik import fk_jacobian_batch_last, solve_ik
from jaxsoft.robot.registry import robot_urdf
from jaxsoft.robot.urdf import pin_model_from_urdf

from conftest import random_q
from pin_reference import PinChain

B = 8  # targets per solve


def _pin(robot, name):
    return PinChain(pin_model_from_urdf(name, xml=robot_urdf(name)), robot.base_link, robot.tip_link)


def _pose_errors(T_des, T_act):
    pos = np.linalg.norm(T_des[..., :3, 3] - T_act[..., :3, 3], axis=-1)
    Rd = np.einsum("...ji,...jk->...ik", T_des[..., :3, :3], T_act[..., :3, :3])
    cos = np.clip((np.trace(Rd, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    return pos, np.arccos(cos)


def _within_limits(robot, q, slack=1e-6):
    q = np.asarray(q, float)
    return bool(np.all(q >= np.asarray(robot.q_min) - slack) and np.all(q <= np.asarray(robot.q_max) + slack))


@pytest.mark.parametrize("name", ["kaa", "king_louie", "baxter_left"])
def test_random_reachable_poses_solved(name):
    robot = jaxsoft.load_robot(name)
    q_true = random_q(robot, B, seed=11)
    T = np.array(kin.fk(robot, q_true.astype(np.float32)), float)
    res = solve_ik(robot, T, key=jax.random.PRNGKey(0))
    assert res.q.shape == (B, robot.n_joints) and res.success.shape == (B,)
    assert bool(np.all(res.success)), (np.asarray(res.pos_err), np.asarray(res.rot_err))
    assert _within_limits(robot, res.q)
    # Independent check: Pinocchio's FK of the returned configurations (float64).
    ref = _pin(robot, name)
    T_pin = np.stack([ref.fk(np.asarray(q, float)) for q in np.asarray(res.q)])
    pos, rot = _pose_errors(T, T_pin)
    assert np.all(pos <= 1e-4 + 2e-6)
    if robot.n_joints >= 6:
        assert np.all(rot <= 1e-3 + 2e-5)
    # The reported errors are the errors of the returned q.
    np.testing.assert_allclose(np.asarray(res.pos_err), pos, atol=3e-6)
    assert np.all(np.asarray(res.iterations) >= 0) and np.all(np.asarray(res.attempts) >= 1)


def test_position_only_mode(kaa, king_louie):
    # King Louie defaults to position-only (4 joints); orientation is not constrained.
    q_true = random_q(king_louie, B, seed=3)
    T = np.array(kin.fk(king_louie, q_true.astype(np.float32)))
    T[:, :3, :3] = np.eye(3)  # an orientation the arm generally cannot reach
    res = solve_ik(king_louie, T, key=jax.random.PRNGKey(1))
    assert bool(np.all(res.success)) and np.all(np.asarray(res.pos_err) <= 1e-4)
    assert _within_limits(king_louie, res.q)
    # Kaa asked explicitly for position only: position converges, orientation is free.
    q_true = random_q(kaa, B, seed=4)
    T = np.array(kin.fk(kaa, q_true.astype(np.float32)))
    T[:, :3, :3] = np.eye(3)
    res_pos = solve_ik(kaa, T, key=jax.random.PRNGKey(2), position_only=True)
    assert bool(np.all(res_pos.success)) and np.all(np.asarray(res_pos.pos_err) <= 1e-4)
    assert float(np.mean(res_pos.rot_err)) > 1e-2  # orientation really was ignored


def test_unreachable_targets_are_reported(kaa):
    q_true = random_q(kaa, B, seed=5)
    T = np.array(kin.fk(kaa, q_true.astype(np.float32)))
    T[:3, :3, 3] *= 3.0 + kaa.reach  # well beyond the reach
    T[3, :3, :3] = T[3, :3, :3] @ np.diag([1.0, -1.0, -1.0])  # reachable position, flipped orientation
    T[3, :3, 3] = 0.0  # at the first joint: only reachable folded, if at all
    res = solve_ik(kaa, T, key=jax.random.PRNGKey(3))
    succ = np.asarray(res.success)
    assert not succ[:3].any(), "unreachable poses must not be reported as solved"
    assert np.all(np.asarray(res.pos_err)[:3] > 0.5)
    assert np.all(np.asarray(res.attempts)[:3] == 16)  # every restart was tried
    # Whatever the hard one gave, success is exactly "within tolerance".
    ok = (np.asarray(res.pos_err) <= 1e-4) & (np.asarray(res.rot_err) <= 1e-3)
    np.testing.assert_array_equal(succ, ok)
    assert succ[4:].all()  # the reachable ones in the same batch are unaffected
    assert _within_limits(kaa, res.q)


def test_seed_at_solution_needs_no_iterations_and_batch_shapes(kaa):
    q_true = random_q(kaa, B, seed=6).astype(np.float32)
    T = np.array(kin.fk(kaa, q_true)).reshape(2, 4, 4, 4)
    res = solve_ik(kaa, T, key=jax.random.PRNGKey(4), q_init=q_true.reshape(2, 4, 6))
    assert res.q.shape == (2, 4, 6) and res.pos_err.shape == (2, 4)
    assert bool(np.all(res.success)) and np.all(np.asarray(res.iterations) == 0)
    np.testing.assert_allclose(np.asarray(res.q).reshape(B, 6), q_true, atol=1e-6)


def test_same_key_same_result(kaa):
    # (Tracing under an outer jit is covered by plan_joint_path, which calls the solver
    # inside a jitted lax.scan: tests/test_joint_paths.py.)
    T = np.asarray(kin.fk(kaa, random_q(kaa, B, seed=7).astype(np.float32)))
    a = solve_ik(kaa, T, key=jax.random.PRNGKey(5))
    b = solve_ik(kaa, T, key=jax.random.PRNGKey(5))
    np.testing.assert_array_equal(np.asarray(a.q), np.asarray(b.q))
    assert bool(np.all(a.success))


def test_float64_path_meets_tight_tolerances(baxter):
    with jax.enable_x64(True):
        robot = baxter.astype(jnp.float64)
        q_true = random_q(baxter, B, seed=8)
        T = kin.fk(robot, jnp.asarray(q_true))
        res = solve_ik(robot, T, key=jax.random.PRNGKey(6), tol_pos_m=1e-9, tol_rot_rad=1e-9)
        assert res.q.dtype == jnp.float64
        assert bool(np.all(res.success))
        ref = _pin(baxter, "baxter_left")
        T_pin = np.stack([ref.fk(np.asarray(q)) for q in np.asarray(res.q)])
        pos, rot = _pose_errors(np.asarray(T), T_pin)
        assert np.all(pos <= 1e-8) and np.all(rot <= 1e-7)


@pytest.mark.parametrize("name", ["kaa", "king_louie", "baxter_left"])
def test_chain_matches_kinematics(name):
    robot = jaxsoft.load_robot(name)
    q = jnp.asarray(random_q(robot, B, seed=9), jnp.float32)  # B: FK already compiled
    R, p, J = jax.jit(lambda r, q: fk_jacobian_batch_last(r, q.T))(robot, q)
    T = kin.fk(robot, q)
    np.testing.assert_allclose(np.moveaxis(np.asarray(R), -1, 0), T[:, :3, :3], atol=2e-6)
    np.testing.assert_allclose(np.asarray(p).T, T[:, :3, 3], atol=2e-6)
    np.testing.assert_allclose(np.moveaxis(np.asarray(J), -1, 0), kin.jacobian(robot, q), atol=5e-6)


def test_bad_input_is_a_clear_error(kaa):
    with pytest.raises(InputDataError, match=r"T_target must have shape"):
        solve_ik(kaa, np.zeros((3, 3)), key=jax.random.PRNGKey(0))
    with pytest.raises(InputDataError, match=r"q_init must have shape \(\.\.\., 6\)"):
        solve_ik(kaa, np.eye(4), key=jax.random.PRNGKey(0), q_init=np.zeros(4))


def test_bucket_sizes():
    from jaxsoft.ik import MAX_BATCH_BUCKET, batch_bucket

    assert [batch_bucket(n) for n in (0, 1, 2, 3, 5, 8, 9, 1000, 4096)] == [1, 1, 2, 4, 8, 8, 16, 1024, 4096]
    assert batch_bucket(MAX_BATCH_BUCKET + 1) == 2 * MAX_BATCH_BUCKET


def test_counts_within_a_bucket_do_not_recompile(kaa):
    """Batch sizes 5..8 share the program of 8 targets, restart counts 9..16 that of 16;
    tolerances and iteration limits are arguments. The padding never runs: an unreachable
    target gets exactly n_restarts attempts, and the others are solved."""
    from jaxsoft.ik import _solve_bucket

    T = np.array(kin.fk(kaa, random_q(kaa, B, seed=12).astype(np.float32)))
    solve_ik(kaa, T, key=jax.random.PRNGKey(0))
    compiled = _solve_bucket._cache_size()
    T[0, :3, 3] = 3.0 + kaa.reach
    for n, restarts in ((5, 16), (7, 9), (6, 12)):
        res = solve_ik(kaa, T[:n], key=jax.random.PRNGKey(n), n_restarts=restarts, tol_pos_m=2e-4, max_iters=80)
        assert res.q.shape == (n, 6)
        assert int(res.attempts[0]) == restarts and not res.success[0]
        assert bool(np.all(res.success[1:])) and np.all(res.pos_err[1:] <= 2e-4)
    assert _solve_bucket._cache_size() == compiled


@pytest.mark.parametrize("name", ["kaa", "baxter_left"])
def test_one_target_in_two_programs_matches_the_one_program(name):
    """A single target runs its first attempt alone and the restarts only when it fails
    (ik._solve_one): the result is bit for bit that of the one-program solver
    (ik._solve_bucket) for targets met from the start, met only after restarts, and never
    met; and a target met from the start costs one attempt."""
    from jaxsoft.ik import _solve_bucket, _solve_one

    robot = jaxsoft.load_robot(name)
    T = np.array(kin.fk(robot, random_q(robot, 6, seed=21).astype(np.float32)))
    T[5, :3, 3] *= 3.0  # out of reach: every restart runs
    q_mid = np.float32(0.5) * (np.asarray(robot.q_min, np.float32) + np.asarray(robot.q_max, np.float32))
    params = np.array([1.0, np.nan, 1e-4, 1e-3, 0.0], np.float32)
    counts = np.array([1, 16, 100, 10], np.int32)
    key = jax.random.PRNGKey(4)
    attempts = []
    for i in range(len(T)):
        args = (robot, T[i:i + 1], q_mid[None], params, counts, key)
        one = _solve_one(*args, n_slots=16, position_only=False)
        ref = _solve_bucket(*args, n_slots=16, position_only=False)
        for field in one._fields:
            np.testing.assert_array_equal(np.asarray(getattr(one, field)), np.asarray(getattr(ref, field)), err_msg=field)
        attempts.append(int(one.attempts[0]))
    assert attempts[5] == 16 and min(attempts) == 1 and 1 < max(attempts[:5]) < 16  # all three kinds
    T_start = np.asarray(kin.fk(robot, q_mid[None]))
    res = solve_ik(robot, T_start, key=key)
    assert int(res.attempts[0]) == 1 and bool(res.success[0])


@pytest.mark.parametrize("stored", [False, True])
def test_first_single_call_compiles_the_restarts_too(kaa, monkeypatch, stored):
    """The restarts' program runs with the first call of a signature (a compile expected
    there), not first at the first target that needs a restart, mid servo loop; unless it
    is stored (compile_cache: it then loads in milliseconds when a restart needs it)."""
    import jaxsoft.ik as ik

    calls = []
    real = ik._after_first_attempt

    class Counted:  # the restarts' program, counting its runs, stored or not
        def is_stored(self, *a, **k):
            return stored

        def __call__(self, *a, **k):
            calls.append(1)
            return real(*a, **k)

    monkeypatch.setattr(ik, "_RESTARTS_COMPILED", set())
    monkeypatch.setattr(ik, "_after_first_attempt", Counted())
    q_mid = 0.5 * (np.asarray(kaa.q_min) + np.asarray(kaa.q_max))
    T_start = np.asarray(kin.fk(kaa, q_mid[None].astype(np.float32)))
    for _ in range(3):
        assert int(solve_ik(kaa, T_start, key=jax.random.PRNGKey(0)).attempts[0]) == 1
    ahead = 0 if stored else 1
    assert len(calls) == ahead
    T_far = T_start.copy()
    T_far[0, :3, 3] = 3.0 + kaa.reach
    assert int(solve_ik(kaa, T_far, key=jax.random.PRNGKey(0), n_restarts=16).attempts[0]) == 16
    assert len(calls) == ahead + 1
