"""Many simulated trials of one carry as one batched MJX rollout.

The benchmark's ten trials per experiment differ only in their seeds (true geometry,
base placement, tracker offsets, noise), so they can run as one vmapped program instead
of ten runs of the runner over a :class:`~jaxsoft.coordinated.rig.SimRig`. The program is
the same carry, written once: the scene's MJCF, :func:`jaxsoft.sim.multi_arm.arm_side`
(joint PI, pressure lag, trackers, encoders) every 300 Hz tick, the grippers'
:func:`~jaxsoft.sim.scene.coupling_wrench` every physics step on fresh kinematics, the
controllers' ``update`` every control period and ``command`` every tick, the plan's
timeline, the attach step, and the same random keys (:func:`trial_keys`), so a trial
here and in the runner sees the same noise. What differs is the arithmetic (MJX float32
against MuJoCo float64), and that faults are not simulated here (the runner detects them).
"""

from __future__ import annotations

import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.coordinated.control import path_window, target_window
from jaxsoft.coordinated.plan import CarryPlan
from jaxsoft.coordinated.rig import home_configuration, trial_keys


class TrialLog(NamedTuple):
    """Per trial (B) and control period (K), what the runner would record (world frame).

    T_w_o_true, T_w_o_meas: (B, K, 4, 4) the board, true and its tracker; T_w_e_true,
    T_w_e_meas: (B, K, A, 4, 4) the tips; q, q_cmd: tuple per arm of (B, K, n) joint
    estimates and the command executing; peak_force, peak_torque: (B, K, A) the grippers' peaks in the period before each
    reading; internal_force: (B, K) the squeeze at each reading [N].
    """

    T_w_o_true: jax.Array
    T_w_o_meas: jax.Array
    T_w_e_true: jax.Array
    T_w_e_meas: jax.Array
    q: tuple
    q_cmd: tuple
    peak_force: jax.Array
    peak_torque: jax.Array
    internal_force: jax.Array


def _site_pose(d, s):
    from jaxsoft.geometry import make_transform

    return make_transform(d.site_xmat[s].reshape(3, 3), d.site_xpos[s])


class PlanArrays(NamedTuple):
    """The traced part of a plan: per arm (K, n) feed-forward and (K, 4, 4) Eq. 5.1 targets.
    Plans of one scene with the same number of periods share a compile."""

    q_ff: tuple
    T_a_e: tuple

    @classmethod
    def of(cls, plan: CarryPlan) -> "PlanArrays":
        return cls(tuple(jnp.asarray(q, jnp.float32) for q in plan.q_ff),
                   tuple(jnp.asarray(T, jnp.float32) for T in plan.T_a_e))


def make_trials_rollout(scene, plan: CarryPlan, controllers: dict):
    """A jitted ``rollout(truths, sim_keys, servo_on, plan_arrays) -> TrialLog`` for a batch
    of trials of plans shaped like ``plan`` (its timeline's phases and length are static).

    truths: a :class:`~jaxsoft.sim.scene.SceneTruth` with leaves (B, ...); sim_keys: (B,)
    keys (the second of :func:`~jaxsoft.coordinated.rig.trial_keys`); servo_on: (B,) bool:
    False keeps every controller's state at its start (a hybrid controller then commands
    the joint path alone: the open-loop baseline, in the same program); plan_arrays:
    :class:`PlanArrays`. The arms start at rest at
    :func:`~jaxsoft.coordinated.rig.home_configuration` (as a SimRig's do).
    """
    from mujoco import mjx

    from jaxsoft.sim.batch import compiler_options
    from jaxsoft.sim.multi_arm import arm_side
    from jaxsoft.sim.plant import CONTROL_RATE_HZ, plant_init
    from jaxsoft.sim.scene import (TRUTH_FIELDS, Wrench, applied_forces, best_fit_object, coupling_wrench,
                                   internal_force, scene_model, tracker_sample, truth_fields)

    m, lay = scene_model(scene)
    mx = mjx.put_model(m)
    nominal = {k: np.asarray(getattr(m, k)) for k in TRUTH_FIELDS}
    rootid = np.asarray(m.body_rootid)
    nbody = int(m.nbody)
    A = len(scene.arms)
    names = plan.names
    if names != tuple(a.name for a in scene.arms):
        raise ValueError(f"plan arms {names} differ from the scene's {[a.name for a in scene.arms]}")
    ticks = int(round(CONTROL_RATE_HZ / plan.settings.rate_hz))
    every = scene.tracker.every
    substeps = int(scene.physics_substeps)
    K = plan.n_periods
    ctrl = [controllers[n] for n in names]
    params = [jax.tree_util.tree_map(jnp.asarray, c.params) for c in ctrl]
    T_a_w = jnp.asarray(np.stack([np.linalg.inv(a.T_w_a) for a in plan.arms]), jnp.float32)
    T_o_e = jnp.asarray(np.stack([a.T_o_e for a in plan.arms]), jnp.float32)
    q_home = [jnp.asarray(home_configuration(a.robot), jnp.float32) for a in scene.arms]
    running = tuple(a.soft for a in scene.arms)
    qpos_idx = [np.asarray(ix) for ix in lay.qpos]
    act_idx = [np.asarray(ix) for ix in lay.actuators]
    b_q, b_v = lay.board_qpos, lay.board_dof
    k_servo, k_attach = plan.k_servo, plan.k_attach
    windows = [jnp.asarray(target_window(K, c.horizon)) for c in ctrl]
    paths = [jnp.asarray(path_window(K, c.horizon)) for c in ctrl]

    def true_poses(d):
        return jnp.stack([_site_pose(d, lay.board_site)] + [_site_pose(d, s) for s in lay.tip_site])

    def park(d, T):
        from jaxsoft.geometry import matrix_to_quat

        qpos = d.qpos.at[b_q:b_q + 3].set(T[:3, 3]).at[b_q + 3:b_q + 7].set(matrix_to_quat(T[:3, :3]))
        return d.replace(qpos=qpos, qvel=d.qvel.at[b_v:b_v + 6].set(0.0))

    def physics_step(m, d, attached):
        # mj_step split as in the plain simulator: the coupling acts on this step's kinematics.
        d = mjx.fwd_position(m, d)
        d = mjx.fwd_velocity(m, d)
        w = coupling_wrench(scene.coupling, lay, rootid, d.site_xpos, d.site_xmat, d.cvel, d.subtree_com, attached)
        d = d.replace(xfrc_applied=applied_forces(lay, w, d.site_xpos, d.xipos, nbody))
        d = mjx.fwd_actuation(m, d)
        d = mjx.fwd_acceleration(m, d)
        d = d.replace(qacc=d.qacc_smooth)  # no constraints: contacts off, no limits, no equalities
        return mjx.implicit(m, d), w

    def world(truth, key, servo_on, arrays):
        q_ff, T_a_e = arrays
        m_t = mx.tree_replace(truth_fields(scene, lay, truth, nominal))
        d = mjx.make_data(m_t)
        qpos, ctrl0 = d.qpos, d.ctrl
        for i in range(A):
            qpos = qpos.at[qpos_idx[i]].set(q_home[i])
            ctrl0 = ctrl0.at[act_idx[i]].set(q_home[i])
        d = mjx.kinematics(m_t, d.replace(qpos=qpos, ctrl=ctrl0))
        tips = jnp.stack([_site_pose(d, s) for s in lay.tip_site])
        T_park = best_fit_object(tips, T_o_e)
        d = mjx.forward(m_t, park(d, T_park))
        k_init, key = jax.random.split(key)
        T0 = true_poses(d)
        samples = jax.vmap(lambda T, b, k: tracker_sample(scene.tracker, T, b, k))(
            T0, truth.bias, jax.random.split(k_init, A + 1))
        plants = tuple(plant_init(q_home[i], T0[1 + i]) if running[i] else None for i in range(A))
        states = tuple(c.init(p, q[0]) for c, p, q in zip(ctrl, params, q_ff))
        zero = jnp.zeros((A, 3), jnp.float32)
        carry0 = (d, plants, samples, tuple(q_home), tuple(q_home), states, jnp.float32(0.0), T_park,
                  jnp.zeros(A), jnp.zeros(A), zero, zero)

        def period(carry, k):
            d, plants, samples, q_est, q_cmd, states, attached, T_park, pk_f, pk_t, f_now, t_now = carry
            # The reading of period k, and the controllers' update with its Eq. 5.1 targets.
            T_tip = T_a_w @ samples[1:]  # each arm's tracker in its (placed) base frame
            upd = []
            for i in range(A):
                new = ctrl[i].update(params[i], states[i], T_a_e[i][k], T_a_e[i][windows[i][k]], T_tip[i], q_est[i],
                                     q_ff[i][paths[i][k]])
                on = (k >= k_servo) & servo_on
                upd.append(jax.tree_util.tree_map(lambda a, b: jnp.where(on, a, b), new, states[i]))
            states = tuple(upd)
            T_true = true_poses(d)
            out = (T_true[0], samples[0], T_true[1:], samples[1:], q_est, q_cmd, pk_f, pk_t,
                   internal_force(Wrench(f_now, t_now)))
            # Step 4: the board is connected where the tips hold it.
            attach_now = (k == k_attach) & (attached == 0)
            T_fit = best_fit_object(T_true[1:], T_o_e)
            T_park = jnp.where(attach_now, T_fit, T_park)
            d = jax.tree_util.tree_map(lambda a, b: jnp.where(attach_now, a, b), park(d, T_fit), d)
            attached = jnp.where(attach_now, 1.0, attached)
            k1 = jnp.minimum(k + 1, K - 1)

            def tick(c, j):
                d, plants, samples, q_est, _, pk_f, pk_t, f_now, t_now = c
                frac = (j + 1.0) / ticks
                cmds = tuple(ctrl[i].command(params[i], states[i], (1 - frac) * q_ff[i][k] + frac * q_ff[i][k1])
                             for i in range(A))
                n = k * ticks + j
                q_true = tuple(d.qpos[qpos_idx[i]] for i in range(A))
                plants, ctl, q_est, samples = arm_side(scene, plants, cmds, q_true, true_poses(d), samples,
                                                       truth.bias, key, n, n % every == 0, running=running)
                c_ = d.ctrl
                for i in range(A):
                    if ctl[i] is not None:
                        c_ = c_.at[act_idx[i]].set(ctl[i])
                d = d.replace(ctrl=c_)
                def substep(c, _):
                    d, pk_f, pk_t, f_now, t_now = c
                    d = jax.tree_util.tree_map(lambda a, b: jnp.where(attached > 0, a, b), d, park(d, T_park))
                    d, w = physics_step(m_t, d, attached)
                    pk_f = jnp.maximum(pk_f, jnp.linalg.norm(w.force, axis=-1))
                    pk_t = jnp.maximum(pk_t, jnp.linalg.norm(w.torque, axis=-1))
                    return (d, pk_f, pk_t, w.force, w.torque), None

                (d, pk_f, pk_t, f_now, t_now), _ = jax.lax.scan(substep, (d, pk_f, pk_t, f_now, t_now), None,
                                                                 length=substeps)
                return (d, plants, samples, q_est, cmds, pk_f, pk_t, f_now, t_now), None

            c0 = (d, plants, samples, q_est, q_cmd, jnp.zeros(A), jnp.zeros(A), f_now, t_now)
            (d, plants, samples, q_est, q_cmd, pk_f, pk_t, f_now, t_now), _ = jax.lax.scan(tick, c0,
                                                                                          jnp.arange(ticks))
            return (d, plants, samples, q_est, q_cmd, states, attached, T_park, pk_f, pk_t, f_now, t_now), out

        _, out = jax.lax.scan(period, carry0, jnp.arange(K))
        return out

    def rollout(truths, keys, servo_on, arrays):
        return TrialLog(*jax.vmap(world, (0, 0, 0, None))(truths, keys, servo_on, arrays))

    return jax.jit(rollout, compiler_options=compiler_options())


def run_trials(scene, plan: CarryPlan, controllers: dict, seeds, *, servo_on=None, rollout=None, progress=None):
    """The trials ``seeds`` of ``plan`` as one batch (``servo_on``: (B,) bool, default all
    True; ``rollout``: a compiled or jitted rollout to reuse). Returns (TrialLog as NumPy,
    timings {compile_s, run_s, trials, simulated_s})."""
    from jaxsoft.progress import report
    from jaxsoft.sim.scene import draw_truth

    seeds = [int(s) for s in seeds]
    keys = [trial_keys(s) for s in seeds]
    truths = jax.vmap(lambda k: draw_truth(scene, k))(jnp.stack([k[0] for k in keys]))
    sim_keys = jnp.stack([k[1] for k in keys])
    servo_on = jnp.ones(len(seeds), bool) if servo_on is None else jnp.asarray(servo_on, bool)
    arrays = PlanArrays.of(plan)
    rollout = rollout or make_trials_rollout(scene, plan, controllers)
    t0 = time.perf_counter()
    if hasattr(rollout, "lower"):
        report(progress, "compile", 0, 0, f"compiling the rollout of {len(seeds)} trials")
        rollout = rollout.lower(truths, sim_keys, servo_on, arrays).compile()
    t1 = time.perf_counter()
    report(progress, "rollout", 0, 1, f"simulating {len(seeds)} trials of {plan.t[-1]:.1f} s")
    log = jax.device_get(jax.block_until_ready(rollout(truths, sim_keys, servo_on, arrays)))
    t2 = time.perf_counter()
    report(progress, "rollout", 1, 1, f"{len(seeds)} trials in {t2 - t1:.1f} s")
    return log, {"compile_s": t1 - t0, "run_s": t2 - t1, "trials": len(seeds), "simulated_s": float(plan.t[-1]),
                 "compiled": rollout}


__all__ = ["PlanArrays", "TrialLog", "make_trials_rollout", "run_trials"]
