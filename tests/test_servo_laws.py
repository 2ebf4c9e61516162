"""The servo-law extension point: a new law is one module plus its registration.

The example law below (J^T with an integral term, a law with its own state) is all a
contributor writes; registering it makes it a choice of the command line, a table of the
gains file (validated from its declaration) and a law that ``servo_step`` runs under
jit and vmap, as the MJX rollout does.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsoft
from jaxsoft.control import laws
from jaxsoft.control.gains import load_servo_config
from jaxsoft.control.laws.base import LawInput, ServoLaw, gain, gains_class
from jaxsoft.control.servo import CONVERGED, JOINT, ServoConfig, servo_init, servo_step
from jaxsoft.errors import ConfigError
from jaxsoft.kinematics import jacobian


# --- the example law: this is the whole of what adding a law takes -----------------------
@gains_class
class IntegralGains:
    kp: object = gain("task", "N/m", "virtual spring of each task axis")
    ki: object = gain("task", "N/(m tick)", "integral gain of each task axis")
    kq: object = gain("joints", "rad / (N m)", "weight of each joint")
    leak: object = gain("scalar", "1", "fraction of the integral kept per tick", static=True, default=0.9)


def _init(config, q_cmd):
    return jnp.zeros(config.task_dim, q_cmd.dtype)  # the integral of dx


def _step(robot, config, integral, x: LawInput):
    g = config.gains
    integral = g.leak * integral + x.dx
    J = jacobian(robot, x.q)[:config.task_dim]
    return g.kq * (J.T @ (g.kp * x.dx + g.ki * integral)), integral


INTEGRAL = ServoLaw(name="integral", summary="J^T with a leaky integral term", gains=IntegralGains,
                    init=_init, step=_step)
# ------------------------------------------------------------------------------------------


@pytest.fixture
def integral_law():
    laws.register_law(INTEGRAL)
    yield INTEGRAL
    laws.unregister_law("integral")


GAINS = """
[king_louie]
position_only = true
tol_pos_m = 0.001
[king_louie.integral]
kp = [0.3, 0.3, 0.3]
ki = [0.01, 0.01, 0.01]
kq = [1.0, 1.0, 1.0, 1.0]
"""


def test_builtin_laws_registered():
    assert laws.law_names()[:2] == ("transpose", "dls")
    with pytest.raises(ConfigError, match="unknown servo law 'pid'; expected one of transpose, dls, mpc"):
        laws.get_law("pid")
    with pytest.raises(ValueError, match="already registered"):
        laws.register_law(laws.get_law("dls")._replace(summary="another"))


def test_registered_law_is_a_cli_choice(integral_law, capsys):
    from jaxsoft.cli.main import build_parser

    args = build_parser().parse_args(["servo", "--target", "0.5,0.2,0.1", "--method", "integral"])
    assert args.method == "integral"
    laws.unregister_law("integral")
    from jaxsoft.errors import UsageError

    with pytest.raises(UsageError) as exc:  # one line, exit code 2 in main()
        build_parser().parse_args(["servo", "--target", "0.5,0.2,0.1", "--method", "integral"])
    assert "invalid choice: 'integral' (choose from 'transpose', 'dls', 'mpc')" in str(exc.value)


def test_gains_file_table_from_the_declaration(integral_law, tmp_path, king_louie):
    path = tmp_path / "gains.toml"
    path.write_text(GAINS)
    config = load_servo_config(king_louie, "integral", path)
    assert config.law == "integral" and config.gains.leak == 0.9  # the declared default
    np.testing.assert_array_equal(config.gains.ki, np.float32([0.01] * 3))
    bad = {"ki = [0.01, 0.01, 0.01]": ("ki = [0.01, 0.01]", r"field 'ki': expected 3 finite numbers >= 0 \[N/\(m tick\)\]"),
           "kq = [1.0, 1.0, 1.0, 1.0]": ("kq = [1.0, 1.0, 1.0, 1.0]\nkx = 1", r"kx.*expected one of kp \[N/m\], ki"),
           "kp = [0.3, 0.3, 0.3]": ("", r"integral\.kp.*missing \(virtual spring")}
    for old, (new, message) in bad.items():
        path.write_text(GAINS.replace(old, new))
        with pytest.raises(ConfigError, match=message):
            load_servo_config(king_louie, "integral", path)


def test_law_runs_in_the_jitted_vmapped_servo_step(integral_law, tmp_path, king_louie):
    path = tmp_path / "gains.toml"
    path.write_text(GAINS)
    config = load_servo_config(king_louie, "integral", path).replace(joint_wait_s=0.05)
    q_t = jnp.asarray([0.3, -0.2, 0.4, 0.1], jnp.float32)
    T_des = jaxsoft.fk(king_louie, q_t)
    q0 = q_t + 0.05

    waiting = config.replace(joint_wait_s=5.0)

    @jax.jit  # one program for all three checks (op by op, the single steps took seconds)
    def run(q0):
        def tick(c, _):
            state, q = c
            q = q + 0.5 * (state.q_cmd - q)
            return (servo_step(king_louie, config, state, T_des, jaxsoft.fk(king_louie, q), q), q), state.law

        # waiting for the joints (phase JOINT), and vmapped over arms as the MJX rollout does
        s1 = servo_step(king_louie, waiting, servo_init(waiting, q0), T_des, jaxsoft.fk(king_louie, q0 + 0.2), q0 + 0.2)
        batch = jax.vmap(lambda q: servo_step(king_louie, config, servo_init(config, q), T_des,
                                              jaxsoft.fk(king_louie, q), q))(jnp.stack([q0, q0 + 0.01]))
        return jax.lax.scan(tick, (servo_init(config, q0), q0), None, length=600), s1, batch

    ((state, _), integrals), s1, batch = run(q0)
    assert int(state.phase) == CONVERGED
    assert np.abs(np.asarray(integrals)).max() > 0  # the law's own state was carried
    assert int(s1.phase) == JOINT and np.array_equal(np.asarray(s1.law), np.zeros(3))  # not updated while waiting
    assert batch.law.shape == (2, 3) and batch.q_cmd.shape == (2, 4)


def test_config_refuses_gains_of_another_law(king_louie):
    dls = load_servo_config(king_louie, "dls")
    with pytest.raises(ConfigError, match="expected TransposeGains for the transpose law, got DLSGains"):
        ServoConfig(gains=dls.gains, law="transpose", position_only=True).validate(king_louie)
    with pytest.raises(ConfigError, match="unknown servo law 'nope'"):
        dls.replace(law="nope").validate(king_louie)
