"""Simulated soft arm: MJCF vs FK (nominal and perturbed, MuJoCo and MJX), error model,
compliant joints and the joint controller, sensor noise."""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsoft
from conftest import random_q
from jaxsoft.errors import ConfigError
from jaxsoft.geometry import orientation_error, rotation_angle
from jaxsoft.sim.batch import compiler_options
from jaxsoft.sim.error_model import ModelPerturbation, perturb_robot, perturb_robots
from jaxsoft.sim.mjcf import geometry_fields, mj_model
from jaxsoft.sim.mujoco_sim import SoftArmSim
from jaxsoft.sim.plant import default_plant, noisy_pose


def _site_pose(model, data):
    T = np.eye(4)
    T[:3, :3] = data.site_xmat[0].reshape(3, 3)
    T[:3, 3] = data.site_xpos[0]
    return T


@pytest.mark.parametrize("name", ["kaa", "baxter_left"])
def test_mujoco_model_matches_fk(name):
    import mujoco

    robot = jaxsoft.load_robot(name)
    for arm in (robot, perturb_robot(robot, ModelPerturbation(), jax.random.key(3))):
        model = mj_model(arm, default_plant(robot))
        data = mujoco.MjData(model)
        for q in random_q(robot, 5, seed=1):
            data.qpos[:] = q
            mujoco.mj_kinematics(model, data)
            T = np.asarray(jaxsoft.fk(arm, jnp.asarray(q, jnp.float32)))
            np.testing.assert_allclose(_site_pose(model, data), T, atol=2e-5)


def test_mjx_batched_geometry_matches_fk(kaa):
    """Each MJX world carries its own true geometry (the fields the rollout replaces)."""
    from mujoco import mjx

    arms = perturb_robots(kaa, ModelPerturbation(), jax.random.key(0), 4)
    mx = mjx.put_model(mj_model(kaa, default_plant(kaa)))
    q = jnp.asarray(random_q(kaa, 4, seed=2), jnp.float32)

    # As the rollout (15x faster compile), and LLVM unoptimised: half the compile again,
    # for a one-off call.
    @partial(jax.jit, compiler_options=dict(compiler_options(), xla_backend_optimization_level=0))
    def tip(geom, q):
        m = mx.tree_replace(geom)
        d = mjx.kinematics(m, mjx.make_data(m).replace(qpos=q))
        return d.site_xpos[0], d.site_xmat[0]

    p, R = jax.vmap(tip)(geometry_fields(arms), q)
    T = jax.vmap(jaxsoft.fk)(arms, q)
    np.testing.assert_allclose(p, T[:, :3, 3], atol=2e-5)
    np.testing.assert_allclose(R, T[:, :3, :3], atol=2e-5)


def test_error_model_statistics_and_seed(kaa):
    same = perturb_robot(kaa, ModelPerturbation(0, 0, 0), jax.random.key(0))
    for x, y in zip(jax.tree_util.tree_leaves(same), jax.tree_util.tree_leaves(kaa)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), atol=1e-7)
    err = ModelPerturbation(0.02, 2.0, 3.0)
    a, b = (perturb_robots(kaa, err, jax.random.key(7), 400) for _ in range(2))
    assert a.fingerprint() == b.fingerprint()  # same seed, same arms
    axis = np.asarray(a.axis)
    np.testing.assert_allclose(np.linalg.norm(axis, axis=-1), 1.0, atol=1e-5)
    tilt = np.degrees(np.arccos(np.clip(np.sum(axis * np.asarray(kaa.axis), -1), -1, 1)))
    # |N(0, s)| has mean s sqrt(2/pi).
    assert abs(tilt.mean() - 3.0 * np.sqrt(2 / np.pi)) < 0.2
    lengths = np.linalg.norm(np.asarray(a.T_prev_joint)[:, 1:, :3, 3], axis=-1)
    nominal = np.linalg.norm(np.asarray(kaa.T_prev_joint)[1:, :3, 3], axis=-1)
    assert abs((lengths - nominal).std() - 0.02) < 0.002
    np.testing.assert_allclose(np.asarray(a.T_prev_joint)[:, 0, :3, 3], 0.0, atol=1e-7)  # base placement kept
    # A zero offset at joint i equals commanding q_i + offset on the nominal geometry.
    only_offset = perturb_robot(kaa, ModelPerturbation(0, 2.0, 0), jax.random.key(1))
    R = np.asarray(only_offset.T_prev_joint)[:, :3, :3] @ np.swapaxes(np.asarray(kaa.T_prev_joint)[:, :3, :3], -1, -2)
    offsets = np.asarray(rotation_angle(jnp.asarray(R)))
    assert np.all(offsets > 0) and np.all(offsets < np.deg2rad(10))


def test_model_error_parse():
    assert ModelPerturbation.parse("none").is_zero
    assert ModelPerturbation.parse("0.01,1,2") == ModelPerturbation(0.01, 1.0, 2.0)
    assert ModelPerturbation.parse("tilt=4") == ModelPerturbation(axis_tilt_sigma_deg=4.0)
    for bad in ("1,2", "width=3", "a,b,c", "-1,0,0"):
        with pytest.raises(ConfigError):
            ModelPerturbation.parse(bad)


def test_plant_validation(kaa):
    with pytest.raises(ConfigError, match="sensor_rate_hz"):
        default_plant(kaa, sensor_rate_hz=70.0)
    with pytest.raises(ConfigError, match="pos_noise_m"):
        default_plant(kaa, pos_noise_m=-1.0)


def test_sensor_noise_has_the_configured_size():
    T = jnp.eye(4)
    keys = jax.random.split(jax.random.key(0), 4000)
    S = jax.jit(jax.vmap(lambda k: noisy_pose(T, k, 1e-3, 0.5)))(keys)
    rms_p = float(jnp.sqrt(jnp.mean(jnp.sum(S[:, :3, 3] ** 2, -1))))
    rms_r = float(jnp.sqrt(jnp.mean(jnp.degrees(rotation_angle(S[:, :3, :3])) ** 2)))
    assert abs(rms_p - 1e-3) < 0.05e-3 and abs(rms_r - 0.5) < 0.03


def test_zero_error_zero_noise_arm_settles_on_nominal_fk(king_louie):
    """No model error, no noise: the joint PI removes the gravity sag and the tip ends at
    FK of the nominal model; without the PI's integral the arm sags below it."""
    plant = default_plant(king_louie).noiseless()
    q_cmd = np.deg2rad([20.0, -30.0, 10.0, 40.0])
    T_fk = np.asarray(jaxsoft.fk(king_louie, q_cmd))
    sim = SoftArmSim(king_louie, plant, np.zeros(4), key=jax.random.key(0))
    for _ in range(2400):  # 8 s at 300 Hz
        sim.tick(q_cmd)
    T = sim.T_true
    assert np.linalg.norm(T[:3, 3] - T_fk[:3, 3]) < 3e-4
    assert float(orientation_error(jnp.asarray(T_fk[:3, :3]), jnp.asarray(T[:3, :3]))) < np.deg2rad(0.1)
    np.testing.assert_allclose(sim.q_est, sim.q_true)  # noiseless estimates
    np.testing.assert_allclose(sim.T_sensor[:3, 3], T[:3, 3], atol=1e-3)

    from dataclasses import replace

    sagging = SoftArmSim(king_louie, replace(plant, joint_ki=0.0, joint_kp=0.0), np.zeros(4), key=jax.random.key(0))
    for _ in range(900):
        sagging.tick(q_cmd)
    assert sagging.T_true[2, 3] < T_fk[2, 3] - 0.01  # gravity pulls the tip down by centimetres
    # ... and not instantly: the response to the step takes time.
    fresh = SoftArmSim(king_louie, plant, np.zeros(4), key=jax.random.key(0))
    for _ in range(15):
        fresh.tick(q_cmd)
    assert np.abs(fresh.q_true - q_cmd).max() > np.deg2rad(5)


def test_mjx_rollout_smoke(king_louie, monkeypatch):
    """make_rollout on 2 worlds for a few servo ticks (one compile): shapes, finite logs,
    IK-only worlds hold their command, and a world follows the config its mode names
    whatever that config's place in the tuple (the other config's state does not leak)."""
    from jaxsoft.control.gains import load_servo_config
    from jaxsoft.sim import batch
    from jaxsoft.sim.batch import make_rollout

    # LLVM unoptimised for a 3-tick rollout: a quarter less compile, the same numbers.
    monkeypatch.setattr(batch, "CPU_COMPILER_OPTIONS", {**batch.CPU_COMPILER_OPTIONS,
                                                        "xla_backend_optimization_level": 0})

    rollout = make_rollout(king_louie, default_plant(king_louie), duration_s=0.15)  # 3 servo ticks
    arms = perturb_robots(king_louie, ModelPerturbation(), jax.random.key(0), 2)
    q_start = jnp.zeros((2, 4), jnp.float32)
    q_ik = jnp.full((2, 4), 0.2, jnp.float32)
    T_des = jax.vmap(jaxsoft.fk)(arms, q_ik)
    fast = load_servo_config(king_louie, "dls").replace(joint_wait_s=0.05)
    slow = fast.replace_gains(kp=fast.gains.kp / 4)  # traced gains: the same compiled rollout
    key = jax.random.key(1)
    log = rollout((fast, slow), arms, T_des, q_start, q_ik, jnp.array([-1, 1]), key)
    swapped = rollout((slow, fast), arms, T_des, q_start, q_ik, jnp.array([1, 0]), key)
    assert log.t.shape == (3,) and log.p_tip.shape == (2, 3, 3) and log.q_cmd.shape == (2, 3, 4)
    assert len(log.final) == 2 and log.final[1].q_cmd.shape == (2, 4)
    assert np.all(np.isfinite(np.asarray(log.pos_err))) and np.all(np.isfinite(np.asarray(log.rot_err)))
    np.testing.assert_array_equal(np.asarray(log.q_cmd[0]), np.broadcast_to(q_ik[0], (3, 4)))  # IK only holds
    assert not np.array_equal(np.asarray(log.q_cmd[1, -1]), np.asarray(q_ik[1]))  # the servo moved the command
    np.testing.assert_array_equal(np.asarray(swapped.q_cmd[1]), np.asarray(log.q_cmd[1]))
    np.testing.assert_array_equal(np.asarray(swapped.p_tip[1]), np.asarray(log.p_tip[1]))
    assert not np.array_equal(np.asarray(swapped.q_cmd[0]), np.asarray(log.q_cmd[0]))  # world 0 now servos (fast)


def test_run_in_chunks_pads_joins_and_reports():
    """run_in_chunks with a stand-in rollout (no MJX): 5 worlds in chunks of 2 (the last
    padded), the log joined in world order, one compile, progress events instead of prints."""
    from jaxsoft.sim.batch import RolloutLog, run_in_chunks

    compiles = []

    class Rollout:
        def lower(self, configs, arms, T_des, q_start, q_ik, mode, key):
            compiles.append(T_des.shape)
            return self

        def compile(self):
            def run(configs, arms, T_des, q_start, q_ik, mode, key):
                k = T_des.shape[0]
                z = jnp.zeros((k, 1))
                return RolloutLog(jnp.arange(1.0), T_des[:, None, :3, 3], z[..., None], z + mode[:, None], z, z,
                                  q_ik[:, None], ())
            return run

    events = []
    T_des = jnp.broadcast_to(jnp.eye(4), (5, 4, 4)).at[:, 0, 3].set(jnp.arange(5.0))
    log, timing = run_in_chunks(Rollout(), (), jnp.zeros(5), T_des, jnp.zeros((5, 2)), jnp.ones((5, 2)),
                                jnp.arange(5), jax.random.key(0), chunk=2, progress=events.append)
    assert compiles == [(2, 4, 4)] and timing["chunks"] == 3 and timing["chunk"] == 2
    np.testing.assert_array_equal(np.asarray(log.p_tip[:, 0, 0]), np.arange(5.0))
    np.testing.assert_array_equal(np.asarray(log.pos_err[:, 0]), np.arange(5.0))
    assert [(e.stage, e.done, e.total) for e in events] == [("compile", 0, 0), ("rollout", 1, 3), ("rollout", 2, 3),
                                                            ("rollout", 3, 3)]
    assert events[-1].message == "5 of 5 worlds"
