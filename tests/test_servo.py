"""Hybrid servo (Algorithm 3): convergence on exact and perturbed arms, limits, bad input, config."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsoft
from conftest import random_q
from jaxsoft.control.gains import load_servo_config
from jaxsoft.control.servo import (CONVERGED, JOINT, SERVO, HybridServo, servo_init, servo_step, task_error)
from jaxsoft.errors import ConfigError, InputDataError
from jaxsoft.geometry import orientation_error, so3_exp
from jaxsoft.robot.registry import robot_settings, shipped_robots
from jaxsoft.sim.error_model import ModelPerturbation, perturb_robot

step = jax.jit(servo_step)
SERVO_ROBOTS = [name for name in shipped_robots() if robot_settings(name, "servo")[0] is not None]


@functools.partial(jax.jit, static_argnames=("ticks",))
def _kinematic_rollout(nominal, true, config, q_cmd0, T_des, lag, ticks):
    def tick(c, _):
        state, q = c
        q = q + lag * (state.q_cmd - q)
        return (servo_step(nominal, config, state, T_des, jaxsoft.fk(true, q), q), q), None

    (state, q), _ = jax.lax.scan(tick, (servo_init(config, q_cmd0), q_cmd0), None, length=ticks)
    return state, jaxsoft.fk(true, q)


def kinematic_servo(nominal, true, config, q_cmd0, T_des, ticks=2400, lag=0.5):
    """Servo an arm whose joints follow the command with a first-order lag per tick and
    whose tip is measured exactly: the controller alone, no simulator (one jitted scan)."""
    state, T = _kinematic_rollout(nominal, true, config, jnp.asarray(q_cmd0, jnp.float32),
                                  jnp.asarray(T_des, jnp.float32), lag, ticks)
    return state, np.asarray(T)


def loose(config):
    """J^T converges slowly along the arm's weak directions (the benchmark measures how
    slowly): test it to 3 mm / 0.5 deg (the thesis reached 2.2 mm on King Louie) with a
    longer timeout. Kaa's J^T gains are small, since larger ones make its strong directions
    oscillate: from a 3 deg error on every joint it takes about 100 s."""
    if config.law == "transpose":
        return config.replace(tol_pos_m=3e-3, tol_rot_rad=float(np.deg2rad(0.5)), timeout_s=115.0)
    return config


@pytest.mark.parametrize("method", ["transpose", "dls"])
@pytest.mark.parametrize("name", SERVO_ROBOTS)
def test_converges_on_exact_model(name, method):
    robot = jaxsoft.load_robot(name)
    config = loose(load_servo_config(robot, method))
    q_t = random_q(robot, 1, seed=3)[0] * 0.5
    T_des = np.asarray(jaxsoft.fk(robot, q_t))
    q0 = q_t + np.deg2rad(3.0) * np.sign(np.sin(np.arange(robot.n_joints) + 1.0))  # a wrong start
    state, T = kinematic_servo(robot, robot, config, q0, T_des)
    assert int(state.phase) == CONVERGED
    assert np.linalg.norm(T[:3, 3] - T_des[:3, 3]) <= config.tol_pos_m * 1.01
    if not config.position_only:
        assert float(orientation_error(T_des[:3, :3], T[:3, :3])) <= config.tol_rot_rad * 1.01


@pytest.mark.parametrize("method", ["transpose", "dls"])
def test_converges_on_perturbed_kaa(kaa, method):
    config = loose(load_servo_config(kaa, method))
    true = perturb_robot(kaa, ModelPerturbation(), jax.random.key(5))
    q_t = random_q(kaa, 1, seed=4)[0] * 0.5
    T_des = np.asarray(jaxsoft.fk(true, q_t))
    # Start where the nominal model puts the tip on the target (IK's answer; exact here):
    # the joint offsets the true arm has make that command miss by centimetres.
    q0 = q_t.copy()
    for _ in range(50):  # Gauss-Newton on the nominal model from the true arm's angles
        e = np.asarray(task_error(jnp.asarray(T_des, jnp.float32), jaxsoft.fk(kaa, jnp.asarray(q0, jnp.float32)), False))
        q0 = q0 + np.linalg.lstsq(np.asarray(jaxsoft.jacobian(kaa, jnp.asarray(q0, jnp.float32))), e, rcond=None)[0]
    before = np.linalg.norm(np.asarray(jaxsoft.fk(true, q0))[:3, 3] - T_des[:3, 3])
    state, T = kinematic_servo(kaa, true, config, q0, T_des)
    after = np.linalg.norm(T[:3, 3] - T_des[:3, 3])
    assert before > 0.02  # the model error is worth servoing
    if method == "transpose":
        # The thesis's J^T is slow along Kaa's weak directions (benchmarks/servo.py): it has
        # removed most of the error within the test's 60 s, not all.
        assert after < before / 5
        return
    assert int(state.phase) == CONVERGED and after <= config.tol_pos_m * 1.01
    assert float(orientation_error(T_des[:3, :3], T[:3, :3])) <= config.tol_rot_rad * 1.01


def test_hybrid_servo_with_ik_on_perturbed_king_louie(king_louie):
    """The whole object: IK on the nominal model, wait for the joints, servo, stop."""
    config = load_servo_config(king_louie, "dls")
    true = perturb_robot(king_louie, ModelPerturbation(), jax.random.key(1))
    q_t = random_q(king_louie, 1, seed=2)[0] * 0.5
    p_des = np.asarray(jaxsoft.fk(true, q_t))[:3, 3]
    servo = HybridServo(king_louie, config)
    q = np.zeros(king_louie.n_joints)
    q_cmd = servo.start(p_des, q, key=jax.random.key(0))
    ik_err = np.linalg.norm(np.asarray(jaxsoft.fk(true, q_cmd))[:3, 3] - p_des)
    assert servo.ik.success and servo.phase == "joint"
    phases = set()
    for _ in range(600):
        q = q + 0.3 * (q_cmd - q)
        q_cmd = servo.update(np.asarray(jaxsoft.fk(true, q)), q)
        phases.add(servo.phase)
        if servo.done:
            break
    err = np.linalg.norm(np.asarray(jaxsoft.fk(true, q))[:3, 3] - p_des)
    assert servo.phase == "converged" and {"joint", "servo"} <= phases
    assert ik_err > 0.01 and err <= config.tol_pos_m * 1.2


def test_command_clamped_at_joint_limits(king_louie):
    """A target beyond reach drives joints to their limits, and never past them."""
    config = load_servo_config(king_louie, "transpose").replace(joint_wait_s=0.05)
    T_des = np.eye(4)
    T_des[:3, 3] = [3.0, 0.0, 0.0]  # three times the reach, straight ahead
    q0 = np.deg2rad([80.0, 80.0, 0.0, 80.0])
    state = servo_init(config, jnp.asarray(q0, jnp.float32))
    lo, hi = np.asarray(king_louie.q_min), np.asarray(king_louie.q_max)
    hit = np.zeros(4, bool)
    for _ in range(200):
        q = np.asarray(state.q_cmd)
        state = step(king_louie, config, state, jnp.asarray(T_des, jnp.float32), jaxsoft.fk(king_louie, q), q)
        qc = np.asarray(state.q_cmd)
        assert np.all(qc >= lo - 1e-6) and np.all(qc <= hi + 1e-6)
        hit |= np.isclose(qc, lo, atol=1e-6) | np.isclose(qc, hi, atol=1e-6)
    assert hit.any()
    assert int(state.phase) == SERVO  # never within tolerance: it keeps trying until timeout


def test_timeout(king_louie):
    config = load_servo_config(king_louie, "dls").replace(timeout_s=0.5, joint_wait_s=0.05)
    T_des = np.eye(4)
    T_des[:3, 3] = [3.0, 0.0, 0.0]
    state = servo_init(config, jnp.zeros(4))
    for _ in range(20):
        q = np.asarray(state.q_cmd)
        state = step(king_louie, config, state, jnp.asarray(T_des, jnp.float32), jaxsoft.fk(king_louie, q), q)
    assert int(state.phase) == 3  # TIMEOUT


def test_waits_for_joints(kaa):
    """Line 5: no servo step while the joints are away from the IK command."""
    config = load_servo_config(kaa, "dls")
    q_cmd = jnp.asarray(random_q(kaa, 1, seed=1)[0] * 0.5, jnp.float32)
    state = servo_init(config, q_cmd)
    far = q_cmd + 0.2
    T_des = jaxsoft.fk(kaa, q_cmd) @ jnp.diag(jnp.array([1.0, 1, 1, 1]))
    state = step(kaa, config, state, T_des, jaxsoft.fk(kaa, far), far)
    assert int(state.phase) == JOINT and np.array_equal(np.asarray(state.q_cmd), np.asarray(q_cmd))


def test_refuses_nan_targets_and_feedback(kaa):
    servo = HybridServo(kaa, load_servo_config(kaa, "dls"))
    q = np.zeros(6)
    with pytest.raises(InputDataError, match="non-finite"):
        servo.start([1.0, np.nan, 0.2], q, key=jax.random.key(0), q_cmd=q)
    with pytest.raises(InputDataError, match="joint estimates"):
        servo.start([1.0, 0.0, 0.2, 0, 0, 0], np.full(6, np.nan), key=jax.random.key(0), q_cmd=q)
    with pytest.raises(InputDataError, match="start"):
        servo.update(np.eye(4), q)
    servo.start([1.0, 0.0, 0.2, 0, 0, 0], q, key=jax.random.key(0), q_cmd=q)
    T_bad = np.eye(4)
    T_bad[0, 3] = np.nan
    with pytest.raises(InputDataError, match="tip pose"):
        servo.update(T_bad, q)
    with pytest.raises(InputDataError, match="joint estimates"):
        servo.update(np.eye(4), [0.0, 0, 0, np.inf, 0, 0])
    with pytest.raises(InputDataError, match="joint estimates"):
        servo.update(np.eye(4), np.zeros(5))


def test_pure_step_holds_command_on_nan_feedback(kaa):
    config = load_servo_config(kaa, "dls").replace(joint_wait_s=0.05)
    q = jnp.asarray(random_q(kaa, 1, seed=7)[0] * 0.3, jnp.float32)
    state = servo_init(config, q)
    T = jaxsoft.fk(kaa, q)
    T_des = T.at[0, 3].add(0.05)
    T_nan = T.at[1, 1].set(jnp.nan)
    for _ in range(3):
        state = step(kaa, config, state, T_des, T_nan, q)
    assert int(state.faults) == 3 and np.array_equal(np.asarray(state.q_cmd), np.asarray(q))
    state = step(kaa, config, state, T_des, T, q)
    assert not np.array_equal(np.asarray(state.q_cmd), np.asarray(q))  # servoing once feedback is sane


def test_task_error_rotation_takes_actual_to_desired():
    rng = np.random.default_rng(0)
    R_act, R_des = (np.asarray(so3_exp(jnp.asarray(rng.normal(size=3)))) for _ in range(2))
    T_a, T_d = np.eye(4), np.eye(4)
    T_a[:3, :3], T_d[:3, :3] = R_act, R_des
    T_a[:3, 3], T_d[:3, 3] = [0.1, 0.2, 0.3], [0.4, 0.1, -0.2]
    dx = np.asarray(task_error(jnp.asarray(T_d), jnp.asarray(T_a), False))
    np.testing.assert_allclose(dx[:3], [0.3, -0.1, -0.5], atol=1e-6)
    np.testing.assert_allclose(np.asarray(so3_exp(jnp.asarray(dx[3:]))) @ R_act, R_des, atol=1e-5)
    assert task_error(jnp.asarray(T_d), jnp.asarray(T_a), True).shape == (3,)


def test_gains_file_validation(tmp_path, kaa, king_louie):
    from jaxsoft.control.laws import law_names

    assert {"kaa", "king_louie"} <= set(SERVO_ROBOTS)
    for robot in map(jaxsoft.load_robot, SERVO_ROBOTS):
        for method in law_names():
            c = load_servo_config(robot, method)
            assert c.law == method and c.position_only == (robot.n_joints < 6)
    good = (tmp_path / "g.toml")
    good.write_text("[kaa]\nrate_hz = 20.0\n[kaa.dls]\nkp = [1,1,1,1,1,1]\nkd = [0,0,0,0,0,0]\nkq = [1,1,1,1,1,1]\n")
    assert load_servo_config(kaa, "dls", good).rate_hz == 20.0
    cases = {
        "[kaa]\nspeed = 3\n[kaa.dls]\nkp=[1,1,1,1,1,1]\nkd=[0,0,0,0,0,0]\nkq=[1,1,1,1,1,1]\n": "kaa.speed",
        "[kaa.dls]\nkp=[1,1,1]\nkd=[0,0,0,0,0,0]\nkq=[1,1,1,1,1,1]\n": "kp",
        "[kaa.dls]\nkp=[1,1,1,1,1,1]\nkd=[0,0,0,0,0,0]\n": "kq",
        "[kaa.dls]\nkp=[1,1,1,1,1,-1]\nkd=[0,0,0,0,0,0]\nkq=[1,1,1,1,1,1]\n": "kp",
        "[kaa]\nrate_hz = 'fast'\n": "rate_hz",
        "[king_louie]\n": "kaa",
    }
    for text, field in cases.items():
        bad = tmp_path / "bad.toml"
        bad.write_text(text)
        with pytest.raises(ConfigError, match=field):
            load_servo_config(kaa, "dls", bad)
    with pytest.raises(ConfigError, match="position_only"):
        load_servo_config(king_louie, "dls").replace(position_only=False).validate(king_louie)


@pytest.mark.parametrize("argv, message", [
    (["--robot", "kaa", "--target", "1,nan,0.2"], "non-finite"),
    (["--robot", "kaa", "--target", "1,0"], "3 or 6 numbers"),
    (["--robot", "king_louie", "--target", "0.6,0.2,0.1,0,0,0"], "position only"),
    (["--robot", "kaa", "--target", "1,0,0.2", "--model-error", "1,2"], "model-error"),
    (["--robot", "kaa", "--target", "1,0,0.2", "--noise", "0.001,-1,0"], "noise"),
])
def test_cli_refuses_bad_input(argv, message, capsys):
    from jaxsoft.cli.main import main

    assert main(["servo", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]


def test_cli_servo_success_path(tmp_path, capsys):
    """``jaxsoft servo`` end to end on a short run: IK, joint control, the servo, the report and the plots."""
    from jaxsoft.cli.main import main

    out = tmp_path / "plots"
    # 0.7,0.2,0.1 is inside King Louie's reach (0.6,0.2,0.1 is not: 70 mm from the
    # nearest reachable point, by IK and by a 41^4 joint grid; tests/test_bad_input_servo.py).
    rc = main(["servo", "--robot", "king_louie", "--target", "0.7,0.2,0.1", "--duration", "1.0", "--method", "dls",
               "--plot", str(out)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    lines = captured.out.strip().splitlines()
    assert lines[0].split() == ["t", "[s]", "phase", "pos", "err", "[mm]"] and lines[-1].startswith("final: ")
    assert "out of reach" not in captured.out + captured.err
    assert "king_louie: dls servo" in captured.err
    rows = np.loadtxt(out / "servo_response.csv", delimiter=",", skiprows=1)
    assert rows.shape == (20, 9) and np.all(np.isfinite(rows))  # 1 s at 20 Hz
    assert (out / "servo_position.png").stat().st_size > 0 and not list(out.glob("*.tmp*"))
