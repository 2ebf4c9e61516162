"""Hundreds of perturbed soft arms servoing at once: one vmapped MJX rollout.

Every world is the same MuJoCo scene (built from the nominal robot) with its own true
geometry (``body_pos``, ``body_quat``, ``jnt_axis``, tip site), target, start, IK command
and random key. Per world the rollout scans 20 Hz servo ticks; each scans the tip sensor
periods in it (one :func:`~jaxsoft.sim.plant.sample_tip`, then ``300 / sensor_rate_hz``
joint ticks, :func:`~jaxsoft.sim.plant.joint_tick` and ``physics_substeps`` MJX steps
each) and then runs one :func:`jaxsoft.control.servo.servo_step`
on the nominal model, fed by the held tip sensor sample and the joint estimates. Worlds
run the servo config their ``mode`` names, or (mode -1) keep the IK command: IK plus
joint control only, the thesis's baseline. Several configs (servo laws: J^T and DLS)
share one rollout: every world carries a servo state per config (each law its own state)
and steps them all (cheap next to the physics); the command of the config its mode names
drives the joints, the others hold theirs. One compile serves all. Shapes are static;
one compile per (robot, plant, the configs' static settings, duration).

:func:`make_world_stepper` is the same physics without the controller, one servo period
per call, for controllers compiled on their own.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.control.servo import ServoConfig, ServoState, servo_init, servo_step
from jaxsoft.geometry import make_transform, orientation_error, so3_log
from jaxsoft.progress import ProgressFn, report
from jaxsoft.robot.model import Robot
from jaxsoft.sim.mjcf import geometry_fields, mj_model
from jaxsoft.sim.plant import CONTROL_RATE_HZ, SoftArmPlant, joint_tick, plant_init, sample_tip


class RolloutLog(NamedTuple):
    """Per servo tick (20 Hz) of every world: batch (B,), ticks (K,).

    t: (K,) time at the end of each tick [s]; p_tip: (B, K, 3) true tip position;
    r_tip: (B, K, 3) true tip rotation vector; pos_err: (B, K) |p_des - p| [m];
    rot_err: (B, K) angle of R_des^T R [rad]; phase: (B, K) servo phase;
    q_cmd: (B, K, n) joint command; final: per config, its servo state at the end
    (leaves (B, ...); meaningful in the worlds whose mode ran it).
    """

    t: jax.Array
    p_tip: jax.Array
    r_tip: jax.Array
    pos_err: jax.Array
    rot_err: jax.Array
    phase: jax.Array
    q_cmd: jax.Array
    final: tuple[ServoState, ...]


# XLA's CPU loop fusion evaluates each output element of a fused kernel from scratch; in
# MJX's kinematics every body's pose reads all components of its parent's, so on a chain
# with a traced (per-world) geometry the recomputation grows geometrically with depth (Kaa's
# 6 bodies far more than King Louie's 4), in run time and in compile time. Without the
# fusion pass Kaa's rollout runs tens of times faster and compiles in tens of seconds where it
# did not finish; benchmarks/servo.py measures it (the README's servo section has the
# figures). GPU compiles keep their fusion.
CPU_COMPILER_OPTIONS = {"xla_disable_hlo_passes": "fusion"}


def compiler_options() -> dict:
    """XLA options for compiling a rollout on the default backend."""
    return dict(CPU_COMPILER_OPTIONS) if jax.default_backend() == "cpu" else {}


def _tip(d):
    return make_transform(d.site_xmat[0], d.site_xpos[0])


def _ticks_per_servo(plant: SoftArmPlant, rate_hz: float) -> int:
    """300 Hz joint ticks per servo tick (a whole number of tip sensor periods)."""
    ratio = CONTROL_RATE_HZ / rate_hz
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) % plant.sensor_every:
        from jaxsoft.errors import ConfigError

        raise ConfigError("servo config", "rate_hz", f"must divide {CONTROL_RATE_HZ:g} Hz and the sensor rate "
                          f"{plant.sensor_rate_hz:g} Hz, got {rate_hz!r}")
    return int(round(ratio))


def _world_start(m, q_start):
    """One world at rest at ``q_start`` (n,): (MJX data, plant state)."""
    from mujoco import mjx

    d = mjx.make_data(m).replace(qpos=q_start, ctrl=q_start)
    # The tip pose is all the start needs (kinematics, not a whole forward pass, which
    # the rollout would compile twice): each mjx.step runs its own forward pass from the
    # state (qpos, qvel, ctrl), and only mjx.step sets the solver's warm start.
    d = mjx.kinematics(m, d)
    return d, plant_init(q_start, _tip(d))


def _servo_period(m, plant: SoftArmPlant, substeps: int, samples_per_servo: int, d, ps, q_cmd, key, k):
    """One servo period of one world under the command ``q_cmd`` (n,): each tip sensor
    period samples the tip, then runs its 300 Hz joint ticks (joint PI, pressure lag,
    ``substeps`` MJX steps each). ``key``: the world's key, ``k``: the servo tick."""
    from mujoco import mjx

    per_sample = plant.sensor_every
    k_T, k_q = jax.random.split(jax.random.fold_in(key, k))
    # All of this servo period's noise at once (fewer, larger RNG calls).
    q_noise = jax.random.normal(k_q, (samples_per_servo, per_sample) + q_cmd.shape, q_cmd.dtype)
    T_keys = jax.random.split(k_T, samples_per_servo)

    def sensor_period(c, xs):
        d, ps = c
        k_s, noise = xs
        ps = sample_tip(plant, ps, _tip(d), k_s)

        def joint(c, z):
            d, ps = c
            ps = joint_tick(plant, ps, q_cmd, d.qpos, z)
            d = d.replace(ctrl=ps.theta_p)
            for _ in range(substeps):
                d = mjx.step(m, d)
            return (d, ps), None

        return jax.lax.scan(joint, (d, ps), noise)[0], None

    return jax.lax.scan(sensor_period, (d, ps), (T_keys, q_noise))[0]


def make_rollout(nominal: Robot, plant: SoftArmPlant, duration_s: float):
    """A jitted ``rollout(configs, true_arms, T_des, q_start, q_ik, mode, key) -> RolloutLog``.

    configs: a tuple of :class:`ServoConfig` with the same rate and task dimension (gains
    are traced: new gains do not recompile, a new law or rate does); true_arms: Robot
    with leaves (B, ...) (:func:`jaxsoft.sim.error_model.perturb_robots`); T_des (B, 4, 4);
    q_start, q_ik (B, n); mode (B,) int: index into configs, or -1 for IK only; key: one
    jax.random key.
    """
    from mujoco import mjx

    mx = mjx.put_model(mj_model(nominal, plant))
    substeps = int(plant.physics_substeps)

    @partial(jax.jit, compiler_options=compiler_options())
    def rollout(configs: tuple, true_arms, T_des, q_start, q_ik, mode, key):
        return _rollout(mx, nominal, plant, substeps, duration_s, tuple(configs), true_arms, T_des, q_start, q_ik,
                        mode, key)

    return rollout


def _rollout(mx, nominal, plant, substeps, duration_s, configs, true_arms, T_des, q_start, q_ik, mode, key):
    from mujoco import mjx

    config = configs[0]
    if any(c.rate_hz != config.rate_hz or c.task_dim != config.task_dim for c in configs):
        from jaxsoft.errors import ConfigError

        raise ConfigError("servo config", "rate_hz", "configs in one rollout must share rate and task dimension")

    samples_per_servo = _ticks_per_servo(plant, config.rate_hz) // plant.sensor_every
    n_servo = int(np.ceil(duration_s * config.rate_hz))

    def world(geom, T_des, q_start, q_ik, mode, key):
        m = mx.tree_replace(geom)
        d, ps = _world_start(m, q_start)
        ss = tuple(servo_init(c, q_ik) for c in configs)
        active = jnp.maximum(mode, 0)  # whose phase and command a world logs (mode -1: config 0's)

        def select(states):
            out = states[0]
            for i, other in enumerate(states[1:], 1):
                out = jax.tree_util.tree_map(lambda a, b: jnp.where(active == i, b, a), out, other)
            return out

        def servo_tick(carry, k):
            d, ps, ss = carry
            q_cmd = select(tuple(s.q_cmd for s in ss))
            d, ps = _servo_period(m, plant, substeps, samples_per_servo, d, ps, q_cmd, key, k)
            steps = [servo_step(nominal, c, s, T_des, ps.T_sensor, ps.q_est) for c, s in zip(configs, ss)]
            # A config moves its command only in the worlds it drives; IK only (mode -1):
            # config 0's bookkeeping runs, the command stays.
            ss = tuple(new._replace(q_cmd=jnp.where(mode == i, new.q_cmd, old.q_cmd))
                       for i, (new, old) in enumerate(zip(steps, ss)))
            shown = select(tuple((s.phase, s.q_cmd) for s in ss))
            # site_x* lag the integration by one physics step; the log uses fresh kinematics.
            T = _tip(mjx.kinematics(m, d))
            out = (T[:3, 3], so3_log(T[:3, :3]), jnp.linalg.norm(T_des[:3, 3] - T[:3, 3]),
                   orientation_error(T_des[:3, :3], T[:3, :3])) + shown
            return (d, ps, ss), out

        (d, ps, ss), out = jax.lax.scan(servo_tick, (d, ps, ss), jnp.arange(n_servo))
        return out, ss

    geom = geometry_fields(true_arms)
    keys = jax.random.split(key, T_des.shape[0])
    (p, r, pe, re, ph, qc), final = jax.vmap(world)(geom, T_des, q_start, q_ik, jnp.asarray(mode), keys)
    t = (jnp.arange(n_servo) + 1) / config.rate_hz
    return RolloutLog(t, p, r, pe, re, ph, qc, final)


def run_in_chunks(rollout, configs: tuple, true_arms, T_des, q_start, q_ik, mode, key, *, chunk: int = 24,
                  progress: ProgressFn | None = None):
    """Run ``rollout`` (from :func:`make_rollout`) over B worlds, ``chunk`` at a time.

    Chunks of one static size (the last one padded by repeating its final world) compile
    once and bound the memory (with XLA's CPU fusion pass on, compile time also grew with
    the batch: see ``CPU_COMPILER_OPTIONS``). World keys come from ``fold_in(key, chunk
    index)``, so results depend on ``chunk``.

    ``progress`` gets a ``"compile"`` event, then a ``"rollout"`` event after each chunk.
    Returns (RolloutLog with leaves (B, ...), timings {compile_s, run_s, chunks, chunk}).
    """
    import time

    B = int(T_des.shape[0])
    chunk = max(1, min(int(chunk), B))
    n = -(-B // chunk)
    pad = n * chunk - B
    worlds = (true_arms, T_des, q_start, q_ik, jnp.asarray(mode))
    if pad:
        worlds = jax.tree_util.tree_map(lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], pad, 0)]), worlds)

    def part(c):
        return jax.tree_util.tree_map(lambda x: x[c * chunk:(c + 1) * chunk], worlds)

    t0 = time.perf_counter()
    report(progress, "compile", 0, 0, f"compiling the rollout ({chunk} worlds per chunk)")
    compiled = rollout.lower(configs, *part(0), jax.random.fold_in(key, 0)).compile()
    t1 = time.perf_counter()
    logs = []
    for c in range(n):
        logs.append(jax.block_until_ready(compiled(configs, *part(c), jax.random.fold_in(key, c))))
        report(progress, "rollout", c + 1, n, f"{min((c + 1) * chunk, B)} of {B} worlds")
    t2 = time.perf_counter()
    t = logs[0].t
    joined = jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs)[:B], *(log._replace(t=None) for log in logs))
    return joined._replace(t=t), {"compile_s": t1 - t0, "run_s": t2 - t1, "chunks": n, "chunk": chunk}


class Worlds(NamedTuple):
    """The physics side of B worlds between servo ticks (leaves (B, ...)): the MJX data,
    the arm-side plant state (its ``T_sensor`` and ``q_est`` are what a controller reads),
    and each world's random key."""

    data: object
    plant: object
    key: jax.Array


class WorldStepper(NamedTuple):
    """Many worlds' physics advanced one servo period per call, compiled apart from any
    controller (:func:`make_world_stepper`)."""

    start: object
    period: object
    rate_hz: float


def make_world_stepper(nominal: Robot, plant: SoftArmPlant, rate_hz: float = 20.0) -> WorldStepper:
    """The physics of :func:`make_rollout` without the controller, for a controller that
    runs as its own compiled program: one that needs XLA's fusion, which the physics'
    compile turns off (the task-space MPC's solver ran 27x slower without it), or one
    driven by data outside the rollout (a reference that moves, a planned joint path).

    ``start(true_arms, q_start (B, n), key) -> Worlds`` puts every world at rest;
    ``period(true_arms, worlds, q_cmd (B, n), k) -> (Worlds, T_true (B, 4, 4))`` runs servo
    period ``k`` (0, 1, ...) under the commands and returns the true tip poses at its end.
    Same physics, sensors and noise as :func:`make_rollout` (the same functions; world
    keys split from ``key`` as there); jitted, vmapped over the worlds.
    """
    from mujoco import mjx

    mx = mjx.put_model(mj_model(nominal, plant))
    substeps = int(plant.physics_substeps)
    samples = _ticks_per_servo(plant, rate_hz) // plant.sensor_every

    @partial(jax.jit, compiler_options=compiler_options())
    def start(true_arms, q_start, key):
        d, ps = jax.vmap(lambda geom, q: _world_start(mx.tree_replace(geom), q))(geometry_fields(true_arms), q_start)
        return Worlds(d, ps, jax.random.split(key, q_start.shape[0]))

    @partial(jax.jit, compiler_options=compiler_options(), donate_argnums=1)
    def period(true_arms, worlds, q_cmd, k):
        def one(geom, d, ps, q, key):
            m = mx.tree_replace(geom)
            d, ps = _servo_period(m, plant, substeps, samples, d, ps, q, key, k)
            # site_x* lag the integration by one physics step; the truth uses fresh kinematics.
            return d, ps, _tip(mjx.kinematics(m, d))

        d, ps, T = jax.vmap(one)(geometry_fields(true_arms), worlds.data, worlds.plant, q_cmd, worlds.key)
        return Worlds(d, ps, worlds.key), T

    return WorldStepper(start, period, float(rate_hz))
