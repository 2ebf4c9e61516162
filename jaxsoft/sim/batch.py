"""Hundreds of perturbed soft arms servoing at once: one vmapped MJX rollout.

Every world is the same MuJoCo scene (built from the nominal robot) with its own true
geometry (``body_pos``, ``body_quat``, ``jnt_axis``, tip site), target, start, IK command
and random key. Per world the rollout scans 20 Hz servo ticks; each runs
``300 / rate_hz`` joint-controller ticks (:func:`jaxsoft.sim.plant.control_tick`, then
``physics_substeps`` MJX steps) and then one :func:`jaxsoft.control.servo.servo_step`
on the nominal model, fed by the held tip sensor sample and the joint estimates. Worlds
with ``servo_on`` false keep the IK command: IK plus joint control only, the thesis's
baseline. Shapes are static; one compile per (robot, plant, config, duration).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.control.servo import ServoConfig, ServoState, servo_init, servo_step
from jaxsoft.geometry import make_transform, orientation_error, so3_log
from jaxsoft.robot.model import Robot
from jaxsoft.sim.mjcf import geometry_fields, mj_model
from jaxsoft.sim.plant import CONTROL_RATE_HZ, SoftArmPlant, control_tick, plant_init


class RolloutLog(NamedTuple):
    """Per servo tick (20 Hz) of every world: batch (B,), ticks (K,).

    t: (K,) time at the end of each tick [s]; p_tip: (B, K, 3) true tip position;
    r_tip: (B, K, 3) true tip rotation vector; pos_err: (B, K) |p_des - p| [m];
    rot_err: (B, K) angle of R_des^T R [rad]; phase: (B, K) servo phase;
    q_cmd: (B, K, n) joint command; final: the servo state at the end (leaves (B, ...)).
    """

    t: jax.Array
    p_tip: jax.Array
    r_tip: jax.Array
    pos_err: jax.Array
    rot_err: jax.Array
    phase: jax.Array
    q_cmd: jax.Array
    final: ServoState


def _tip(d):
    return make_transform(d.site_xmat[0], d.site_xpos[0])


def make_rollout(nominal: Robot, plant: SoftArmPlant, config: ServoConfig, duration_s: float):
    """A jitted ``rollout(true_arms, T_des, q_start, q_ik, servo_on, key) -> RolloutLog``.

    true_arms: Robot with leaves (B, ...) (:func:`jaxsoft.sim.error_model.perturb_robots`);
    T_des (B, 4, 4); q_start, q_ik (B, n); servo_on (B,) bool; key: one jax.random key.
    """
    from mujoco import mjx

    ratio = CONTROL_RATE_HZ / config.rate_hz
    if abs(ratio - round(ratio)) > 1e-9:
        from jaxsoft.errors import ConfigError

        raise ConfigError("servo config", "rate_hz", f"must divide {CONTROL_RATE_HZ:g} Hz, got {config.rate_hz!r}")
    ticks_per_servo = int(round(ratio))
    n_servo = int(np.ceil(duration_s * config.rate_hz))
    mx = mjx.put_model(mj_model(nominal, plant))
    substeps = int(plant.physics_substeps)

    def world(geom, T_des, q_start, q_ik, servo_on, key):
        m = mx.tree_replace(geom)
        d = mjx.make_data(m).replace(qpos=q_start, ctrl=q_start)
        d = mjx.forward(m, d)
        ps = plant_init(q_start, _tip(d))
        ss = servo_init(config, q_ik)

        def servo_tick(carry, k):
            d, ps, ss = carry

            def ctrl_tick(c, j):
                d, ps = c
                tick = k * ticks_per_servo + j
                ps = control_tick(plant, ps, ss.q_cmd, d.qpos, _tip(d), jax.random.fold_in(key, tick), tick)
                d = d.replace(ctrl=ps.theta_p)
                for _ in range(substeps):
                    d = mjx.step(m, d)
                return (d, ps), None

            (d, ps), _ = jax.lax.scan(ctrl_tick, (d, ps), jnp.arange(ticks_per_servo))
            new = servo_step(nominal, config, ss, T_des, ps.T_sensor, ps.q_est)
            ss = new._replace(q_cmd=jnp.where(servo_on, new.q_cmd, ss.q_cmd))
            # site_x* lag the integration by one physics step; the log uses fresh kinematics.
            T = _tip(mjx.kinematics(m, d))
            out = (T[:3, 3], so3_log(T[:3, :3]), jnp.linalg.norm(T_des[:3, 3] - T[:3, 3]),
                   orientation_error(T_des[:3, :3], T[:3, :3]), ss.phase, ss.q_cmd)
            return (d, ps, ss), out

        (d, ps, ss), out = jax.lax.scan(servo_tick, (d, ps, ss), jnp.arange(n_servo))
        return out, ss

    @jax.jit
    def rollout(true_arms, T_des, q_start, q_ik, servo_on, key):
        geom = geometry_fields(true_arms)
        keys = jax.random.split(key, T_des.shape[0])
        (p, r, pe, re, ph, qc), final = jax.vmap(world)(geom, T_des, q_start, q_ik, servo_on, keys)
        t = (jnp.arange(n_servo) + 1) / config.rate_hz
        return RolloutLog(t, p, r, pe, re, ph, qc, final)

    return rollout
