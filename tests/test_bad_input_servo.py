"""Issue 12, class 10: the servo on a target out of reach (Kaa, the issue's target, 137 mm
outside the nominal reach) settles at the nearest reachable pose, never worse than the IK
start, says so (phase OUT_OF_REACH) and stays still at the joint limits.

The loop is kinematic (the true arm, perturbed from the nominal model as ``jaxsoft servo``
draws it, follows the command exactly) so that one compiled scan checks every tick; the
reference for "nearest reachable" is the IK solved on the true arm itself.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsoft import kinematics as kin
from jaxsoft.bridge.sim_arm import sim_keys
from jaxsoft.control.gains import load_servo_config
from jaxsoft.control.laws.base import task_weights
from jaxsoft.control.servo import OUT_OF_REACH, SERVO, servo_init, servo_step, target_pose, task_error
from jaxsoft.ik import solve_ik
from jaxsoft.sim.error_model import ModelPerturbation, perturb_robot

TARGET = [1.2, 0.3, 0.4, 0.3, -0.2, 0.5]  # the issue's: 137 mm beyond Kaa's nominal reach
TICKS = 120  # 6 s at 20 Hz


def _run(robot, true, config, q0, reachable):
    T_des = jnp.asarray(target_pose(TARGET), jnp.float32)
    state = servo_init(config, jnp.asarray(q0, jnp.float32), reachable=reachable)._replace(
        phase=jnp.array(SERVO, jnp.int32))

    @jax.jit
    def scan(state):
        def tick(s, _):
            s = servo_step(robot, config, s, T_des, kin.fk(true, s.q_cmd), s.q_cmd)
            return s, (s.q_cmd, kin.fk(true, s.q_cmd))
        return jax.lax.scan(tick, state, None, length=TICKS)

    final, (q, T) = scan(state)
    w = np.asarray(task_weights(robot, config))
    err = np.linalg.norm(w * np.asarray(jax.vmap(lambda T: task_error(T_des, T, False))(T)), axis=-1)
    return final, np.asarray(q), err


@pytest.mark.parametrize("law", ["dls", "transpose"])
def test_unreachable_target_settles_at_the_nearest_pose(kaa, law):
    k_arm, _, k_ik = sim_keys(0)
    true = perturb_robot(kaa, ModelPerturbation.parse("0.02,2,2"), k_arm)  # as `jaxsoft servo --seed 0`
    config = load_servo_config(kaa, law)
    T_des = target_pose(TARGET)
    ik = solve_ik(kaa, jnp.asarray(T_des, jnp.float32), key=k_ik, q_init=np.zeros(6))
    assert not bool(ik.success) and float(ik.pos_err) > 0.1  # out of the nominal model's reach
    w = np.asarray(task_weights(kaa, config))
    e_start = np.linalg.norm(w * np.asarray(task_error(T_des, kin.fk(true, ik.q), False)))
    final, q, err = _run(kaa, true, config, ik.q, reachable=False)
    # never beyond the IK start's error (|W dx|, the IK's own measure), beyond the filter's lag
    assert err.max() <= e_start * 1.10, (err.max(), e_start)
    assert err[-1] <= e_start * 1.001
    # it says so, holds still, and stays inside the joint limits
    assert int(final.phase) == OUT_OF_REACH
    assert np.abs(np.diff(q[-40:], axis=0)).max() < 1e-6
    lo, hi = np.asarray(kaa.q_min), np.asarray(kaa.q_max)
    assert np.all(q >= lo - 1e-6) and np.all(q <= hi + 1e-6)
    if law == "dls":  # the default law reaches the nearest pose: within 5 % of IK solved on the true arm
        ik_true = solve_ik(true, jnp.asarray(T_des, jnp.float32), key=jax.random.key(5), q_init=ik.q)
        e_true = np.linalg.norm(w * np.asarray(task_error(T_des, kin.fk(true, ik_true.q), False)))
        assert err[-1] <= 1.05 * e_true, (err[-1], e_true)
        assert err[-1] < 0.95 * e_start  # and it did improve on the start


def test_cli_says_the_target_is_out_of_reach(capsys):
    """``jaxsoft servo`` on a King Louie target 70 mm outside its reach (IK on the nominal
    model and a joint grid agree) warns first and says so after the final error."""
    from jaxsoft.cli.main import main

    rc = main(["servo", "--robot", "king_louie", "--target", "0.6,0.2,0.1", "--duration", "0.5"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert "warning: the target is out of reach: IK on the nominal model missed it by 69." in captured.err
    lines = captured.out.strip().splitlines()
    assert lines[-2].startswith("final: ")
    assert lines[-1].startswith("the target is out of reach: this is the nearest reachable pose (IK start 69.")
