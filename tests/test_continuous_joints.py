"""Continuous joints end to end, on Kinova's Jaco 2 (kinova.urdf of example-robot-data,
chain j2s6s200_link_base -> j2s6s200_end_effector; joints 1, 4 and 6 are continuous):
loading, kinematics against Pinocchio beyond a turn, the table's full turn, IK on the
TRAC-IK protocol, a joint path through +-pi, the MuJoCo model, placement and verification."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsoft
from jaxsoft import kinematics as kin
from jaxsoft.geometry_np import orientation_error
from jaxsoft.robot.urdf import pin_model_from_urdf
from jaxsoft.tables import TableSpec
from jaxsoft.tables.build import build_table_direct, build_table_factorized

from conftest import KINOVA_CHAIN, kinova_urdf, random_q
from pin_reference import PinChain

CONTINUOUS = (True, False, False, True, False, True)


@pytest.fixture(scope="module")
def kinova():
    return jaxsoft.load_robot(str(kinova_urdf()), *KINOVA_CHAIN)


@pytest.fixture(scope="module")
def ref():
    return PinChain(pin_model_from_urdf(str(kinova_urdf())), *KINOVA_CHAIN)


def test_loads_with_continuous_joints(kinova):
    assert kinova.continuous == CONTINUOUS and kinova.n_joints == 6
    c = np.asarray(CONTINUOUS)
    assert np.all(np.isinf(kinova.q_min[c])) and np.all(np.isinf(kinova.q_max[c]))
    assert np.all(np.isfinite(kinova.q_min[~c])) and np.all(kinova.q_min[~c] < kinova.q_max[~c])
    lo, hi = kinova.sampling_limits()
    np.testing.assert_allclose(lo[c], -np.pi), np.testing.assert_allclose(hi[c], np.pi)
    np.testing.assert_allclose(lo[~c], kinova.q_min[~c])
    # Giving every joint stops makes it an ordinary revolute chain.
    stopped = kinova.with_limits(lo, hi, "turn")
    assert not any(stopped.continuous) and stopped.fingerprint() != kinova.fingerprint()


def test_kinematics_match_pinocchio_beyond_a_turn(kinova, ref):
    q = random_q(kinova, 200, seed=4)
    q[:, np.asarray(CONTINUOUS)] += np.random.default_rng(5).integers(-3, 4, (200, 3)) * 2 * np.pi + 0.1
    T_ref = np.stack([ref.fk(x) for x in q])
    J_ref = np.stack([ref.jacobian(x) for x in q])
    g_ref = np.stack([ref.gravity(x) for x in q])
    with jax.enable_x64(True):
        T, J, g = kin.fk_jacobian_gravity(kinova, jnp.asarray(q))
        assert T.dtype == jnp.float64
    assert np.abs(np.asarray(T) - T_ref).max() < 1e-10
    assert np.abs(np.asarray(J) - J_ref).max() < 1e-10
    assert np.abs(np.asarray(g) - g_ref).max() < 1e-10 * max(1.0, np.abs(g_ref).max())


def test_table_grid_is_one_full_turn(kinova):
    spec = TableSpec(lower=(-1.2, -1.2, -1.0), upper=(1.2, 1.2, 1.3), d_xyz=(0.3, 0.3, 0.3),
                     d_rot=math.radians(90), dq=math.radians(60))
    grids = spec.joint_grid(kinova.q_min, kinova.q_max)
    for g, cont in zip(grids, CONTINUOUS):
        if cont:  # -pi, -pi + 60 deg, ..., 120 deg: pi (= -pi) not twice
            np.testing.assert_allclose(g, -np.pi + np.radians(60) * np.arange(6))
    # dq that does not divide a turn: even steps no larger than dq, still no endpoint twice.
    g7 = TableSpec(dq=math.radians(7)).joint_grid([-np.inf], [np.inf])[0]
    assert len(g7) == 52 and np.all(np.diff(g7) <= math.radians(7)) and g7[-1] < np.pi - 1e-3
    assert spec.n_configurations(kinova) == math.prod(len(g) for g in grids)
    # The two build pipelines (the factorized chain and the kinematics module) agree.
    fast = build_table_factorized(kinova, spec, progress=False)
    direct = build_table_direct(kinova, spec, progress=False)
    assert fast.n_configurations == direct.n_configurations and fast.n_outside == direct.n_outside == 0
    agree = np.mean(np.asarray(fast.reached) == np.asarray(direct.reached))
    assert agree > 0.999 and int(np.sum(fast.reached)) > 100


def test_default_table_bounds_hold_the_whole_workspace(kinova, tmp_path):
    # A joint 1 m above the base: a box centred on the base would cut the workspace off.
    urdf = tmp_path / "tall.urdf"
    urdf.write_text(_TALL)
    tall = jaxsoft.load_robot(str(urdf))
    for robot in (kinova, tall):
        spec = jaxsoft.default_spec(robot.name, robot)
        p = np.asarray(kin.fk(robot, random_q(robot, 20000, seed=6)))[:, :3, 3]
        assert np.all(p >= np.asarray(spec.lower) - 1e-6) and np.all(p <= np.asarray(spec.upper) + 1e-6), robot.name
    assert jaxsoft.default_spec(tall.name, tall).upper[2] >= 1.5


def test_ik_on_the_trac_ik_protocol(kinova, ref):
    """Random reachable poses, seed at the middle of the range (0 for a continuous joint),
    1e-4 m and 1e-3 rad, errors re-measured by Pinocchio. (benchmarks/ik.py measures the
    rate on 10,000 poses.)"""
    q_true = random_q(kinova, 300, seed=2015)
    # One more target, solved in the same batch (one compile): from a start near +pi the
    # answer is the angle near the start, not its twin near -pi.
    q_goal = q_true[0].copy()
    q_goal[0] = 3.3 - 2 * np.pi
    q_true = np.vstack([q_true, q_goal])
    T = np.stack([ref.fk(x) for x in q_true])
    lo, hi = kinova.sampling_limits()
    q_init = np.tile(np.where(np.asarray(CONTINUOUS), 0.0, 0.5 * (lo + hi)), (len(q_true), 1))
    q_init[-1] = q_goal
    q_init[-1, 0] = 3.0
    res = jaxsoft.solve_ik(kinova, T.astype(np.float32), key=jax.random.PRNGKey(0), q_init=q_init)
    assert bool(res.success[-1]) and abs(float(res.q[-1, 0]) - 3.3) < 1e-2
    q = np.asarray(res.q, float)[:-1]
    T_got = np.stack([ref.fk(x) for x in q])
    pos = np.linalg.norm(T_got[:, :3, 3] - T[:-1, :3, 3], axis=-1)
    rot = orientation_error(T[:-1, :3, :3], T_got[:, :3, :3])
    ok = (pos <= 1e-4) & (rot <= 1e-3)
    assert np.mean(np.asarray(res.success[:-1])) >= 0.985 and np.mean(ok) >= 0.98
    # Continuous joints come back within half a turn of the start (0), stopped ones in limits.
    c = np.asarray(CONTINUOUS)
    assert np.all(np.abs(q[:, c]) <= np.pi + 1e-5)
    assert np.all((q[:, ~c] >= kinova.q_min[~c] - 1e-6) & (q[:, ~c] <= kinova.q_max[~c] + 1e-6))


def test_path_through_pi_goes_the_short_way(kinova):
    """The wrist and the base joint turn through +-pi: no 2 pi jump, no unwinding."""
    K = 9
    q_a = np.array([2.7, 2.9, 2.2, 2.6, 3.0, 2.8])
    q_b = q_a + np.array([0.9, 0.2, 0.1, 0.9, 0.1, 0.9])  # joints 1, 4, 6 end past pi
    qs = q_a + np.linspace(0, 1, K)[:, None] * (q_b - q_a)
    T = np.asarray(kin.fk(kinova, qs.astype(np.float32)))
    path = jaxsoft.plan_joint_path(kinova, T, q_start=q_a, key=jax.random.PRNGKey(2))
    q = np.asarray(path.q)
    assert np.all(np.asarray(path.reached)) and np.all(np.asarray(path.smooth))
    assert float(np.max(path.jump)) < 0.3
    c = np.asarray(CONTINUOUS)
    assert np.all(np.diff(q[:, c], axis=0) > 0)  # kept turning the same way ...
    np.testing.assert_allclose(q[-1, c], q_b[c], atol=2e-2)  # ... to past pi, not to q_b - 2 pi


def test_mujoco_model_has_unlimited_hinges(kinova):
    import mujoco

    from jaxsoft.sim.mjcf import mj_model
    from jaxsoft.sim.plant import default_plant

    model = mj_model(kinova, default_plant(kinova))
    assert not np.any(model.jnt_limited)
    data = mujoco.MjData(model)
    q = np.array([4.0, 2.0, 3.0, -5.0, 3.0, 7.5])  # continuous joints beyond a turn
    data.qpos[:] = q
    mujoco.mj_kinematics(model, data)
    with jax.enable_x64(True):
        T = np.asarray(kin.fk(kinova, jnp.asarray(q)))
    np.testing.assert_allclose(data.site_xpos[0], T[:3, 3], atol=1e-9)


def test_place_and_verify(kinova, tmp_path):
    from jaxsoft.placement.config import task_from_dict
    from jaxsoft.verify import placement_from_result, verify_placement

    task = task_from_dict({
        "name": "kinova_task", "object_mass_kg": 0.5,
        "poses": {"kind": "path", "n": 5, "start": {"xyz": [0.0, 0.0, 0.3], "euler_xzx_deg": [0, 0, 0]},
                  "end": {"xyz": [0.2, 0.0, 0.4], "euler_xzx_deg": [0, 0, 0]}},
        "optimizer": {"population": 32, "generations": 3},
        "arms": [{"robot": str(kinova_urdf()), "base_link": KINOVA_CHAIN[0], "tip_link": KINOVA_CHAIN[1],
                  "grasp": {"xyz": [0, 0, 0], "euler_xzx_deg": [0, 180, 0]},
                  "base": {"x": [-0.8, 0.8], "y": [-0.8, 0.8], "z": 0.0, "b_deg": [-180, 180]},
                  "table": {"sampling": "product", "n_samples": 50_000, "d_xyz_m": 0.15, "d_rot_deg": 60.0}}],
    }, source="kinova test")
    assert task.arms[0].load_robot().continuous == CONTINUOUS
    result = jaxsoft.place(task, cache_dir=tmp_path, ik_check=False)
    assert "kinova" in result.summary()
    report = verify_placement(placement_from_result(result), key=jax.random.PRNGKey(3), n_starts=8)
    assert report.all_reached and report.max_pos_err_m < 2e-4 and report.arms[0].check.continuous
    q = np.asarray(report.arms[0].tracking.q)
    assert q.shape == (5, 6) and np.all(np.isfinite(q))


_TALL = """<?xml version="1.0"?>
<robot name="tall">
  <link name="base"/>
  <joint name="j1" type="continuous"><parent link="base"/><child link="l1"/>
    <origin xyz="0 0 1.0"/><axis xyz="0 0 1"/><limit effort="10" velocity="1"/></joint>
  <link name="l1"><inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/>
    <origin xyz="0 0 0"/><axis xyz="0 1 0"/><limit lower="-3" upper="3" effort="10" velocity="1"/></joint>
  <link name="l2"><inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="tool" type="fixed"><parent link="l2"/><child link="tip"/><origin xyz="0.5 0 0"/></joint>
  <link name="tip"/>
</robot>
"""
