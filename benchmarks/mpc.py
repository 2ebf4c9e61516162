"""MPC benchmark (issue 18): the task-space MPC against the hybrid servo's J^T and DLS laws.

On the simulated soft arms of the servo benchmark (MJX, 300 Hz joint control and physics,
tip tracker at 100 Hz with 1 mm / 0.5 deg noise, joint estimates 0.2 deg, perturbed true
geometry), for King Louie (position only) and Kaa (full pose):

1. fit: the MPC's joint-response model identified from a staircase of joint steps on the
   simulated nominal arm, logged to CSV and fitted from the file as a lab would
   (``response_model.fit_response``), against the values in the robot file;
2. steps: ``--arms`` perturbed arms, one reachable target each, 20 s: IK + joint control
   only, J^T, DLS and MPC on the same arms; final error and 95 % settling time per axis;
3. trajectories: Ch. 5's trajectory 1 (0.4 m in x, 0.1 m up) and 2 (0.4 m in x and in y)
   over 10 s and 30 s, the tip kept at its start orientation, from a start pose the arm
   holds; DLS and J^T run the thesis's scheme (the planner's joint path on the nominal
   model as feed-forward plus the servo's correction), MPC tracks the reference window
   with the same joint path as the feed-forward of its plan (``with_joint_path``);
   the median over arms of the tip error at each tick and its maximum over the motion;
4. robustness: steps and trajectory 1 (10 s) with twice the model error, and with twice
   the tracker and joint-sensor noise;
5. unreachable: a target beyond the arm's reach: the final distance against the nearest
   pose the true arm can reach, and the error's spread and trend over the last 5 s;
6. cost: the jitted MPC step's time (median and maximum over calls) and its compile time.

The physics of every world runs in one compiled program per servo period
(``jaxsoft.sim.batch.make_world_stepper``) and each law's controller in its own (the
MPC's solver needs XLA's fusion, which the physics' compile turns off). Writes
benchmarks/results/mpc.json and mpc_*.png; ``--arms``, ``--traj-arms`` size it.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from functools import cache, partial
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from machine import machine_info  # noqa: E402
from servo import stats, step_response  # noqa: E402  (one definition of these)

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
LAWS = ("transpose", "dls", "mpc")  # compared; "ik_only" is the open-loop baseline
TRAJECTORIES = {"traj1": [0.4, 0.0, 0.1], "traj2": [0.4, 0.4, 0.0]}  # tip displacement [m], Ch. 5
HOLD_S = 5.0  # the arm holds the start pose this long before the trajectory, and the end pose after
# (5 s: every law has settled at the start, so the maximum over the motion measures the tracking)
# The thesis's board errors (Kaa + Baxter, Sec. 5.3): max of the median over 10 trials for
# trajectory 1, the maximum of its one run for trajectory 2.
THESIS_MM = {"traj1_30s": 75.0, "traj1_10s": 100.0, "traj2_30s": 120.0, "traj2_10s": 140.0}


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# --- 1. the joint-response model from a staircase log ---------------------------------------

def staircase_log(robot, plant, seed: int, rate_hz: float = 50.0, hold_s: float = 1.5, steps: int = 12):
    """Commands and measured joint angles of the simulated nominal arm (plain MuJoCo, the
    noisy joint estimates a lab would log) under random steps of every joint at once."""
    import jax

    from jaxsoft.control.response_model import ResponseLog
    from jaxsoft.sim.mujoco_sim import SoftArmSim

    n = robot.n_joints
    rng = np.random.default_rng(seed)
    hi = 0.5 * np.asarray(robot.q_max)
    levels = [np.zeros(n)]
    for _ in range(steps):
        levels.append(np.clip(levels[-1] + rng.choice([-1, 1], n) * np.deg2rad(rng.uniform(5, 25, n)), -hi, hi))
    every = int(round(300 / rate_hz))
    hold = int(round(hold_s * 300))
    sim = SoftArmSim(robot, plant, np.zeros(n), key=jax.random.key(seed))
    t, u, q = [], [], []
    for k in range(hold * len(levels)):
        cmd = levels[k // hold]
        if k % every == 0:
            t.append(sim.time)
            u.append(cmd)
            q.append(sim.q_est)
        sim.tick(cmd)
    return ResponseLog(np.asarray(t), np.asarray(u), np.asarray(q), f"{robot.name} staircase")


def fit_robot(name: str, seed: int) -> dict:
    import jaxsoft
    from jaxsoft.control.gains import load_servo_config
    from jaxsoft.control.response_model import fit_response, read_response_csv, write_response_csv
    from jaxsoft.sim.plant import default_plant

    robot = jaxsoft.load_robot(name)
    t0 = time.perf_counter()
    path = write_response_csv(RESULTS / f"mpc_{name}_response_log.csv", staircase_log(robot, default_plant(robot), seed))
    t_sim = time.perf_counter() - t0
    t0 = time.perf_counter()
    fit = fit_response(read_response_csv(path, n_joints=robot.n_joints))
    t_fit = time.perf_counter() - t0
    used = load_servo_config(robot, "mpc").gains
    fitted = fit.model.to_dict()
    diff = {k: float(np.max(np.abs(np.asarray(v) / np.asarray(getattr(used, k)) - 1.0))) for k, v in fitted.items()}
    log(f"{name}: response fitted from {path.name} in {t_fit:.1f} s; RMS residual "
        f"{np.degrees(fit.rms_rad).round(2).tolist()} deg; largest relative difference to the robot file {diff}")
    return {"log": path.name, "samples": int(len(read_response_csv(path).t_s)), "simulate_s": t_sim, "fit_s": t_fit,
            "fitted": fitted, "rms_residual_deg": np.degrees(fit.rms_rad).tolist(),
            "robot_file": {k: np.asarray(getattr(used, k)).tolist() for k in fitted},
            "max_relative_difference": diff}


def toml_lines(fit: dict) -> str:
    return "\n".join(f"{k} = [{', '.join(f'{v:.3g}' for v in vals)}]" for k, vals in fit["fitted"].items())


# --- the stepped rollout: physics per servo period, one controller per law -----------------

def _control(nominal, config, state, offset, q_ff, T_ref, q_path, k, T_meas, q_est):
    """One servo tick of one world: the command is the feed-forward joint path plus the
    correction the servo integrates (the thesis's Ch. 5 scheme; a fixed path is the plain
    hybrid servo). ``T_ref`` (K + H, 4, 4): the reference at every tick; ``q_path``
    (K + H + 1, n): the planner's joint path at every tick, which the MPC gets as its
    feed-forward window (``jaxsoft.control.mpc.with_joint_path``: the path at the command
    in force, tick k, and the next H ticks) while its world's ``q_ff`` is held (it sends
    its own command, not a correction on top of the path)."""
    import jax

    from jaxsoft.control.mpc import with_joint_path
    from jaxsoft.control.servo import servo_step
    from jaxsoft.kinematics import clamp_to_limits

    H = getattr(config.gains, "horizon", 1)
    T_now = jax.lax.dynamic_index_in_dim(T_ref, k, keepdims=False)
    window = jax.lax.dynamic_slice_in_dim(T_ref, k + 1, H)
    state = state._replace(q_cmd=clamp_to_limits(nominal, q_ff + offset))
    if config.law == "mpc":
        state = state._replace(law=with_joint_path(state.law, jax.lax.dynamic_slice_in_dim(q_path, k, H + 1)))
    new = servo_step(nominal, config, state, T_now, T_meas, q_est, window)
    return new, new.q_cmd - q_ff


@cache
def _control_batch():
    """``_control`` vmapped over worlds and jitted once: the nominal robot and the config
    are arguments (traced gains, static structure), so variants of a law with other gain
    values share its compile."""
    import jax

    return jax.jit(jax.vmap(_control, (None, None, 0, 0, 0, 0, 0, None, 0, 0)))


def run_worlds(nominal, plant, laws, true_arms, q_start, q_ff, offset0, T_ref, ticks: int, key, configs: dict,
               progress: str = "", reachable: bool = True, q_path=None) -> dict:
    """Simulate every world for ``ticks`` servo ticks under its law ("ik_only": the
    feed-forward path alone). laws: (B,) names; true_arms: Robot with leaves (B, ...);
    q_start (B, n): the joints at rest there at the start; q_ff (B, K, n): feed-forward
    joint path, row k commanded after tick k (a constant for MPC worlds and step targets);
    offset0 (B, n): the servo's correction at the start (the first command is
    ``q_ff[:, 0] + offset0``); T_ref (B, K + H, 4, 4): the reference at the end of each
    tick; ``reachable``: whether the IK reached the targets (False: the servo's guard on
    targets out of reach is on, as HybridServo turns it on when its IK misses); q_path
    (B, K, n): the joint path the MPC worlds get as feed-forward (default ``q_ff``; a
    held path is none). Returns numpy logs (B, K, ...) and timings."""
    import jax
    import jax.numpy as jnp

    from jaxsoft.control.servo import servo_init
    from jaxsoft.geometry import orientation_error, so3_log
    from jaxsoft.sim.batch import make_world_stepper

    laws = np.asarray(laws)
    B = len(laws)
    stepper = make_world_stepper(nominal, plant)
    q_ff = jnp.asarray(q_ff, jnp.float32)
    T_ref = jnp.asarray(T_ref, jnp.float32)
    H = horizon(configs)
    q_path = q_ff if q_path is None else jnp.asarray(q_path, jnp.float32)
    q_path = jnp.concatenate([q_path, jnp.repeat(q_path[:, -1:], H + 1, 1)], 1)  # held past the end
    groups = {}
    for law in dict.fromkeys(laws.tolist()):
        idx = np.nonzero(laws == law)[0]
        if law == "ik_only":
            groups[law] = (idx, None, None, None)
            continue
        step = partial(_control_batch(), nominal, configs[law])
        offset = jnp.asarray(offset0[idx], jnp.float32)
        state = jax.vmap(lambda q: servo_init(configs[law], q, reachable))(q_ff[idx, 0] + offset)
        groups[law] = (idx, step, state, offset)
    t0 = time.perf_counter()
    worlds = stepper.start(true_arms, jnp.asarray(q_start, jnp.float32), key)
    q_cmd = q_ff[:, 0] + jnp.asarray(offset0, jnp.float32)
    K = q_ff.shape[1]
    p_log, r_log, pe_log, re_log = [], [], [], []
    t_ctrl = {law: 0.0 for law in groups}
    t_first = None
    for k in range(ticks):
        worlds, T = stepper.period(true_arms, worlds, q_cmd, k)
        cmds = []
        ff = q_ff[:, min(k + 1, K - 1)]  # the path where the next period ends
        for law, (idx, step, state, offset) in groups.items():
            if step is None:
                cmds.append((idx, ff[idx] + jnp.asarray(offset0[idx], jnp.float32)))
                continue
            a = time.perf_counter()
            state, offset = step(state, offset, ff[idx], T_ref[idx], q_path[idx], k, worlds.plant.T_sensor[idx],
                                 worlds.plant.q_est[idx])
            t_ctrl[law] += time.perf_counter() - a
            groups[law] = (idx, step, state, offset)
            cmds.append((idx, state.q_cmd))
        q_cmd = jnp.zeros_like(q_cmd)
        for idx, c in cmds:
            q_cmd = q_cmd.at[idx].set(c)
        T_now = T_ref[:, k]
        p_log.append(T[:, :3, 3])
        r_log.append(so3_log(T[:, :3, :3]))
        pe_log.append(jnp.linalg.norm(T_now[:, :3, 3] - T[:, :3, 3], axis=-1))
        re_log.append(orientation_error(T_now[:, :3, :3], T[:, :3, :3]))
        if k == 0:
            jax.block_until_ready(q_cmd)
            t_first = time.perf_counter() - t0
        if progress and (k + 1) % 100 == 0:
            log(f"  {progress}: tick {k + 1}/{ticks}")
    out = {name: np.asarray(jnp.stack(v, 1)) for name, v in
           (("p_tip", p_log), ("r_tip", r_log), ("pos_err", pe_log), ("rot_err", re_log))}
    wall = time.perf_counter() - t0
    out["timings"] = {"wall_s": wall, "first_tick_s (compiles)": t_first, "worlds": B, "ticks": ticks,
                      "arm_seconds_per_s": B * ticks / 20.0 / max(wall - t_first, 1e-9),
                      "controller_s": t_ctrl}
    return out


VARIANTS: dict = {}  # --variants: "LAW:NAME" -> {"gains": {...}, "config": {...}} (experiments only)


def configs_for(robot, endless: bool) -> dict:
    """The robot file's servo configs per law (and any --variants of them); ``endless``:
    servo the whole run (a trajectory is never 'converged', and the servo starts at once,
    as at a held start pose)."""
    from jaxsoft.control.gains import load_servo_config

    out = {}
    for law in LAWS + tuple(VARIANTS):
        base, _, _ = law.partition(":")
        c = load_servo_config(robot, base)
        if law in VARIANTS:
            c = c.replace(**VARIANTS[law].get("config", {})).replace_gains(**VARIANTS[law].get("gains", {}))
        if endless:
            c = c.replace(settle_samples=10**9, timeout_s=1e9, joint_wait_s=0.0)
        out[law] = c
    return out


def horizon(configs) -> int:
    return max(getattr(c.gains, "horizon", 1) for c in configs.values())


# --- 2. steps --------------------------------------------------------------------------------

def step_targets(robot, true, n_arms: int, key):
    """A reachable target per arm (FK of the true arm within 60 % of the limits) and the
    nominal IK command for it, from rest at q = 0 (the servo benchmark's set-up)."""
    import jax
    import jax.numpy as jnp

    import jaxsoft
    from jaxsoft.ik import solve_ik

    k_q, k_ik = jax.random.split(key)
    lo, hi = np.asarray(robot.q_min), np.asarray(robot.q_max)
    q_t = jax.random.uniform(k_q, (n_arms, robot.n_joints), jnp.float32, 0.6 * lo, 0.6 * hi)
    T_des = np.asarray(jax.vmap(jaxsoft.fk)(true, q_t))
    ik = solve_ik(robot, jnp.asarray(T_des), key=k_ik, q_init=jnp.zeros((n_arms, robot.n_joints)),
                  position_only=robot.n_joints < 6)
    return T_des, np.asarray(ik.q)


def run_steps(robot, plant, true, n_arms, duration, key, laws=("ik_only",) + LAWS, label="steps"):
    import jax

    import jaxsoft

    k_t, k_sim = jax.random.split(key)
    T_des, q_ik = step_targets(robot, true, n_arms, k_t)
    configs = configs_for(robot, endless=False)
    H, ticks, n = horizon(configs), int(round(duration * 20)), robot.n_joints
    L = len(laws)
    rep = lambda x: np.concatenate([x] * L)  # noqa: E731
    arms = jax.tree_util.tree_map(lambda x: np.concatenate([np.asarray(x)] * L), true)
    q0 = np.zeros((n_arms * L, n), np.float32)
    # The servo starts from the IK command (Algorithm 3, line 4): the world's feed-forward.
    q_ff = np.broadcast_to(rep(q_ik)[:, None], (n_arms * L, ticks, n))
    T_ref = np.broadcast_to(rep(T_des)[:, None], (n_arms * L, ticks + H, 4, 4))
    names = np.repeat(np.asarray(laws), n_arms)
    out = run_worlds(robot, plant, names, arms, q0, q_ff, np.zeros_like(q0), T_ref, ticks, k_sim, configs,
                     progress=f"{robot.name} {label}")
    # The servo's own start: its command is the IK command, not q = 0 (offset = 0 at tick 0).
    p_start = np.asarray(jax.vmap(jaxsoft.fk)(true, np.zeros((n_arms, n), np.float32)))[:, :3, 3]
    t = (np.arange(ticks) + 1) / 20.0
    res = {"timings": out["timings"], "modes": {}}
    for i, law in enumerate(laws):
        sl = slice(i * n_arms, (i + 1) * n_arms)
        pe, re = out["pos_err"][sl] * 1e3, np.degrees(out["rot_err"][sl])
        settle = [step_response(t, out["p_tip"][sl, :, a], p_start[:, a], T_des[:, a, 3], 0.05)[0] for a in range(3)]
        settle_all = np.stack(settle)
        moved = np.isfinite(settle_all) | (np.abs(T_des[:, :3, 3] - p_start).T >= 0.05)
        # The slowest axis of each arm (an axis that moved and never settled counts as never).
        per_arm = np.where(moved.any(0), np.max(np.where(moved, np.nan_to_num(settle_all, nan=np.inf), -np.inf), 0),
                           np.nan)
        res["modes"][law] = {"final_pos_err_mm": stats(pe[:, -1]), "final_rot_err_deg": stats(re[:, -1]),
                             "settling_95_s_xyz": [stats(s) for s in settle],
                             "settling_95_s_slowest_axis": stats(per_arm),
                             "never_settled_axes": int(sum(np.isnan(s[np.abs(T_des[:, a, 3] - p_start[:, a]) >= 0.05]).sum()
                                                       for a, s in enumerate(settle))),
                             "median_pos_err_mm_at_s": {f"{x:g}": float(np.median(pe[:, int(x * 20) - 1]))
                                                        for x in (0.5, 1, 2, 5, 10, duration) if x <= duration}}
    res["series"] = {"t": t, "p_tip": out["p_tip"], "pos_err": out["pos_err"], "T_des": T_des, "p_start": p_start,
                     "laws": list(laws)}
    return res


# --- 3. trajectories -----------------------------------------------------------------------------

def trajectory_worlds(robot, true, n_arms: int, delta, duration: float, key, margin: int = 6):
    """Start poses the arms can hold and a straight tip path by ``delta`` (3,) [m] in the
    base frame, orientation kept, at constant speed over ``duration`` (between holds of
    HOLD_S): per arm the reference at every servo tick, the nominal planner's joint path
    (the feed-forward of the hybrid servo) and the start configuration. The path runs
    along +delta or -delta, whichever brings the tip nearer the base (from a start near
    the stretched-out arm, +0.4 m in x leaves the reach). Arms whose path the nominal
    planner cannot follow (or leaves the limits) are replaced."""
    import jax
    import jax.numpy as jnp

    import jaxsoft
    from jaxsoft.joint_paths import plan_joint_path

    n = robot.n_joints
    lo, hi = np.asarray(robot.q_min), np.asarray(robot.q_max)
    B = margin * n_arms
    k_q, k_plan = jax.random.split(key)
    q_home = np.asarray(jax.random.uniform(k_q, (B, n), jnp.float32, 0.6 * lo, 0.6 * hi))
    arms = jax.tree_util.tree_map(lambda x: np.concatenate([np.asarray(x)] * margin)[:B], true)
    T0 = np.asarray(jax.vmap(jaxsoft.fk)(arms, jnp.asarray(q_home)))
    base = np.asarray(robot.T_prev_joint)[0, :3, 3]
    inward = np.sum((T0[:, :3, 3] - base) * np.asarray(delta), -1) <= 0
    delta = np.where(inward[:, None], 1.0, -1.0) * np.asarray(delta, float)[None]  # (B, 3)
    s = np.linspace(0.0, 1.0, 19)  # 19 poses define a path (Sec. 4.3)
    path = np.broadcast_to(T0[:, None], (B, 19, 4, 4)).copy()
    path[:, :, :3, 3] += s[None, :, None] * delta[:, None, :]
    plan = plan_joint_path(robot, path, q_start=q_home, key=k_plan)  # on the branch the arm holds
    ok = np.asarray(plan.reached.all(-1) & plan.smooth.all(-1))
    # The true arm must reach it too: the planned path on the true arm stays near the poses.
    keep = np.nonzero(ok)[0][:n_arms]
    if len(keep) == 0:
        raise RuntimeError(f"{robot.name}: none of {B} start poses can follow the path")
    if len(keep) < n_arms:  # fewer arms (the result records how many)
        log(f"  {robot.name}: only {len(keep)} of {B} start poses can follow the path; running {len(keep)} arms")
    # Absolute world index -> arm of `true` (arms repeat), so each run uses distinct arms first.
    sel = lambda x: np.asarray(x)[keep]  # noqa: E731
    ticks = int(round((duration + 2 * HOLD_S) * 20))
    t = (np.arange(ticks + 40) + 1) / 20.0
    frac = np.clip((t - HOLD_S) / duration, 0.0, 1.0)
    T_ref = np.broadcast_to(T0[keep][:, None], (len(keep), len(t), 4, 4)).copy()
    T_ref[:, :, :3, 3] += frac[None, :, None] * delta[keep][:, None, :]
    q_path = np.asarray(plan.q)[keep]                                  # (B, 19, n)
    q_ff = np.stack([np.stack([np.interp(frac[:ticks], s, q_path[b, :, j]) for j in range(n)], -1)
                     for b in range(len(keep))])
    return (jax.tree_util.tree_map(sel, arms), q_home[keep], q_ff, T_ref, ticks, frac[:ticks])


def run_trajectory(robot, plant, true, n_arms, delta, duration, key, laws=("ik_only",) + LAWS, label=""):
    import jax

    k_w, k_sim = jax.random.split(key)
    arms, q_home, q_ff, T_ref, ticks, frac = trajectory_worlds(robot, true, n_arms, delta, duration, k_w)
    n_arms = len(q_home)
    configs = configs_for(robot, endless=True)
    H = horizon(configs)
    T_ref = T_ref[:, :ticks + H]
    L = len(laws)
    rep = lambda x: np.concatenate([x] * L)  # noqa: E731
    names = np.repeat(np.asarray(laws), n_arms)
    # The MPC sends its own command: its world's feed-forward is held, and it gets the
    # planner's joint path as the feed-forward of its plan instead (path_weight 0: none).
    ff = rep(q_ff)
    mpc = np.char.startswith(names.astype(str), "mpc")
    ff[mpc] = rep(q_home)[mpc][:, None]
    # The arm holds its start pose, servoed there: the correction is what takes the
    # path's start to the held configuration.
    out = run_worlds(robot, plant, names, jax.tree_util.tree_map(rep, arms), rep(q_home), ff, rep(q_home) - ff[:, 0],
                     rep(T_ref), ticks, k_sim, configs, progress=f"{robot.name} {label}", q_path=rep(q_ff))
    t = (np.arange(ticks) + 1) / 20.0
    moving = (t > HOLD_S) & (t <= HOLD_S + duration)
    res = {"duration_s": duration, "delta_m": list(delta), "arms": n_arms, "timings": out["timings"], "modes": {}}
    for i, law in enumerate(laws):
        sl = slice(i * n_arms, (i + 1) * n_arms)
        pe, re = out["pos_err"][sl] * 1e3, np.degrees(out["rot_err"][sl])
        med, p90 = np.median(pe, 0), np.percentile(pe, 90, 0)
        res["modes"][law] = {"max_median_pos_err_mm": float(med[moving].max()),
                             # when the maximum falls (a start transient, or a noise peak) and the
                             # median's mean over the motion (less sensitive to one peak of few arms)
                             "t_of_max_median_s": float(t[moving][np.argmax(med[moving])]),
                             "mean_median_pos_err_mm": float(med[moving].mean()),
                             "max_p90_pos_err_mm": float(p90[moving].max()),
                             "max_median_rot_err_deg": float(np.median(re, 0)[moving].max()),
                             "median_pos_err_at_start_mm": float(med[int(HOLD_S * 20) - 1]),
                             "max_median_pos_err_end_hold_mm": float(med[t > HOLD_S + duration].max()),
                             "final_median_pos_err_mm": float(med[-1])}
    res["series"] = {"t": t, "median_pos_err_mm": {law: np.median(out["pos_err"][i * n_arms:(i + 1) * n_arms] * 1e3, 0)
                                                   for i, law in enumerate(laws)}}
    return res


# --- 5. unreachable --------------------------------------------------------------------------------

def nearest_reachable(true_arm, robot, p_goal, key, n_starts: int = 64, iters: int = 300):
    """The distance from ``p_goal`` (3,) to the nearest tip position the true arm reaches
    within its limits: projected gradient descent on |FK(q) - p|^2 from many starts."""
    import jax
    import jax.numpy as jnp

    import jaxsoft

    lo, hi = jnp.asarray(robot.q_min), jnp.asarray(robot.q_max)
    f = lambda q: jnp.sum((jaxsoft.fk(true_arm, q)[:3, 3] - p_goal) ** 2)  # noqa: E731
    g = jax.jit(jax.vmap(jax.value_and_grad(f)))
    q = jax.random.uniform(key, (n_starts, robot.n_joints), jnp.float32, lo, hi)
    lr = 0.05
    for _ in range(iters):
        v, d = g(q)
        q = jnp.clip(q - lr * d / jnp.maximum(jnp.linalg.norm(d, axis=-1, keepdims=True), 1e-3), lo, hi)
        lr *= 0.99
    return float(jnp.sqrt(jnp.min(g(q)[0])))


def run_unreachable(robot, plant, true, n_arms, duration, key, laws=("dls", "mpc")):
    """A target 30 % beyond the arm's reach along the direction of a reachable one."""
    import jax
    import jax.numpy as jnp

    from jaxsoft.ik import solve_ik

    k_t, k_ik, k_sim, k_near = jax.random.split(key, 4)
    T_des, _ = step_targets(robot, true, n_arms, k_t)
    reach = float(np.sum(np.linalg.norm(np.asarray(robot.T_prev_joint)[1:, :3, 3], axis=-1))
                  + np.linalg.norm(np.asarray(robot.T_last_tip)[:3, 3]))
    far = T_des.copy()
    p = far[:, :3, 3] - np.asarray(robot.T_prev_joint)[0, :3, 3]
    far[:, :3, 3] = np.asarray(robot.T_prev_joint)[0, :3, 3] + p / np.linalg.norm(p, axis=-1, keepdims=True) * 1.3 * reach
    q_ik = np.asarray(solve_ik(robot, jnp.asarray(far), key=k_ik, q_init=jnp.zeros((n_arms, robot.n_joints)),
                               position_only=True).q)
    configs = configs_for(robot, endless=True)
    H, ticks, n, L = horizon(configs), int(round(duration * 20)), robot.n_joints, len(laws)
    rep = lambda x: np.concatenate([x] * L)  # noqa: E731
    names = np.repeat(np.asarray(laws), n_arms)
    # Position only for both robots: a pose beyond reach has no orientation to keep.
    configs = {k: (c.position_only_version() if c.law != "mpc" else c.replace(position_only=True)) for k, c in
               configs.items()}
    out = run_worlds(robot, plant, names, jax.tree_util.tree_map(rep, true), np.zeros((n_arms * L, n), np.float32),
                     np.broadcast_to(rep(q_ik)[:, None], (n_arms * L, ticks, n)), np.zeros((n_arms * L, n)),
                     np.broadcast_to(rep(far)[:, None], (n_arms * L, ticks + H, 4, 4)), ticks, k_sim, configs,
                     progress=f"{robot.name} unreachable", reachable=False)
    near = np.array([nearest_reachable(jax.tree_util.tree_map(lambda x: x[i], true), robot,
                                       jnp.asarray(far[i, :3, 3]), jax.random.fold_in(k_near, i)) for i in range(n_arms)])
    t = (np.arange(ticks) + 1) / 20.0
    last = t > duration - 5.0
    res = {"reach_m": reach, "overshoot_of_reach": 0.3, "nearest_reachable_mm": stats(near * 1e3), "modes": {}}
    for i, law in enumerate(laws):
        sl = slice(i * n_arms, (i + 1) * n_arms)
        pe = out["pos_err"][sl]
        p = out["p_tip"][sl]
        spread = np.sqrt(np.mean(np.sum((p[:, last] - p[:, last].mean(1, keepdims=True)) ** 2, -1), 1))
        slope = np.polyfit(t[last], pe[:, last].T, 1)[0]
        res["modes"][law] = {"final_excess_mm": stats((pe[:, -1] - near) * 1e3),
                             "tip_spread_last_5s_mm": stats(spread * 1e3),
                             "error_trend_last_5s_mm_per_s": stats(slope * 1e3),
                             "max_abs_trend_mm_per_s": float(np.max(np.abs(slope)) * 1e3)}
    res["series"] = {"t": t, "pos_err_all": out["pos_err"], "near": near}
    return res


# --- 6. cost ---------------------------------------------------------------------------------

def time_mpc_step(robot, repeats: int = 300) -> dict:
    """The jitted servo step with the MPC law on one arm: its compile time (on this
    process's first compile of it, the persistent cache set aside) and the wall time per
    call (median, 99th percentile, maximum), against the DLS step, same inputs."""
    import jax
    import jax.numpy as jnp

    import jaxsoft
    from jaxsoft.control.gains import load_servo_config
    from jaxsoft.control.servo import servo_init, servo_step

    q = jnp.full(robot.n_joints, 0.3, jnp.float32)
    T = jaxsoft.fk(robot, q)
    T_des = T.at[0, 3].add(0.02)
    out = {}
    for law in ("dls", "mpc"):
        config = load_servo_config(robot, law).replace(joint_wait_s=0.0)
        state = servo_init(config, q)
        f = jax.jit(partial(servo_step, robot, config))
        t0, c0 = time.perf_counter(), time.process_time()
        compiled = f.lower(state, T_des, T, q).compile()  # fresh: main() turns the persistent cache off
        t_compile, c_compile = time.perf_counter() - t0, time.process_time() - c0
        state = jax.block_until_ready(compiled(state, T_des, T, q))
        times = []
        for i in range(repeats):
            noisy = T.at[:3, 3].add(1e-3 * np.sin(i))  # a different input every call
            t0 = time.perf_counter()
            state = jax.block_until_ready(compiled(state, T_des, noisy, q))
            times.append(time.perf_counter() - t0)
        times = np.asarray(times) * 1e3
        out[law] = {"compile_s": t_compile, "compile_cpu_s": c_compile, "step_median_ms": float(np.median(times)),
                    "step_p99_ms": float(np.percentile(times, 99)), "step_max_ms": float(times.max()),
                    "period_ms": 1e3 / config.rate_hz}
    out["loadavg"] = list(os.getloadavg())
    return out


# --- plots -----------------------------------------------------------------------------------------

def write_plots(name, steps, trajs, unreach) -> list[str]:
    from jaxsoft.control.plots import plot_error_distributions
    from jaxsoft.plotting import pyplot, save_figure

    plt = pyplot()
    paths = []
    colors = {"ik_only": "grey", "transpose": "tab:purple", "dls": "tab:blue", "mpc": "tab:red"}
    if steps is not None:
        paths += _step_plots(plt, save_figure, plot_error_distributions, name, steps, colors)
    if trajs:
        paths.append(_trajectory_plot(plt, save_figure, name, trajs, colors))
    if unreach is not None:
        paths.append(_unreachable_plot(plt, save_figure, name, unreach, colors))
    return paths


def _step_plots(plt, save_figure, plot_error_distributions, name, steps, colors) -> list[str]:
    paths = []
    s = steps["series"]
    laws = s["laws"]
    n_arms = s["pos_err"].shape[0] // len(laws)
    i = int(np.argsort(s["pos_err"][laws.index("dls") * n_arms:(laws.index("dls") + 1) * n_arms, -1])[n_arms // 2])
    fig, (ax, ax_e) = plt.subplots(2, 1, figsize=(7, 6.5), sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    for li, law in enumerate(laws):
        w = li * n_arms + i
        for a, ls in zip(range(3), ("-", "--", ":")):
            ax.plot(s["t"], s["p_tip"][w, :, a], color=colors[law], ls=ls, lw=1.5 if law == "mpc" else 1,
                    label=f"{law} {'xyz'[a]}" if a == 0 else None)
        ax_e.semilogy(s["t"], 1e3 * np.maximum(s["pos_err"][w], 1e-5), color=colors[law], label=law)
    for a in range(3):
        ax.axhline(s["T_des"][i, a, 3], color="k", lw=0.6, ls=("-", "--", ":")[a])
    ax.set_xlim(0, min(8.0, s["t"][-1]))
    ax.set_ylabel("tip x (-), y (--), z (:) [m]")
    ax.set_title(f"{name}: step response of one perturbed arm (median DLS error), every law")
    ax.legend(fontsize=7, ncol=4)
    ax_e.set_ylabel("|p - p_d| [mm]")
    ax_e.set_xlabel("time [s]")
    ax_e.grid(alpha=0.3, which="both")
    p = RESULTS / f"mpc_{name}_step_response.png"
    save_figure(fig, p, bbox_inches="tight")
    paths.append(p.name)
    p = RESULTS / f"mpc_{name}_final_errors.png"
    plot_error_distributions(p, {law: s["pos_err"][li * n_arms:(li + 1) * n_arms, -1] * 1e3
                                 for li, law in enumerate(laws)},
                             title=f"{name}: final position error over {n_arms} perturbed arms")
    paths.append(p.name)
    return paths


def _trajectory_plot(plt, save_figure, name, trajs, colors) -> str:
    fig, axes = plt.subplots(len(trajs), 1, figsize=(7, 2.2 * len(trajs)), sharex=False)
    for ax, (key, tr) in zip(np.atleast_1d(axes), trajs.items()):
        for law, med in tr["series"]["median_pos_err_mm"].items():
            ax.plot(tr["series"]["t"], med, color=colors[law], label=law, lw=1.5 if law == "mpc" else 1)
        ax.axvspan(HOLD_S, HOLD_S + tr["duration_s"], color="k", alpha=0.05)
        ax.set_ylabel("median [mm]")
        ax.set_title(f"{name} {key}: median tip error over {tr['arms']} arms (shaded: moving)", fontsize=9)
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
    np.atleast_1d(axes)[0].legend(fontsize=7, ncol=4)
    np.atleast_1d(axes)[-1].set_xlabel("time [s]")
    p = RESULTS / f"mpc_{name}_trajectories.png"
    save_figure(fig, p, bbox_inches="tight")
    return p.name


def _unreachable_plot(plt, save_figure, name, unreach, colors) -> str:
    fig, ax = plt.subplots(figsize=(7, 3.5))
    u = unreach["series"]
    na = len(u["near"])
    for li, law in enumerate(unreach["modes"]):
        pe = unreach["series"]["pos_err_all"][li * na:(li + 1) * na]
        ax.plot(u["t"], np.median((pe - u["near"][:, None]) * 1e3, 0), color=colors[law], label=law)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("median error - nearest reachable [mm]")
    ax.set_title(f"{name}: target 30 % beyond reach ({na} arms)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    p = RESULTS / f"mpc_{name}_unreachable.png"
    save_figure(fig, p, bbox_inches="tight")
    return p.name


# --- the run ---------------------------------------------------------------------------------------

def _strip(d):
    """A result without its time series (those go to the raw .npz)."""
    return {k: _strip(v) if isinstance(v, dict) else v for k, v in d.items() if k != "series"}


def checks(r: dict) -> dict:
    """The issue's targets, measured (True: met)."""
    out = {}
    if "steps" in r and {"mpc", "dls"} <= set(r["steps"]["modes"]):
        m = r["steps"]["modes"]
        out["step_final_error_no_worse_than_dls"] = (m["mpc"]["final_pos_err_mm"]["median"]
                                                     <= m["dls"]["final_pos_err_mm"]["median"])
        out["step_settling_2x_shorter_than_dls"] = all(
            m["mpc"]["settling_95_s_xyz"][a]["median"] <= 0.5 * m["dls"]["settling_95_s_xyz"][a]["median"]
            for a in range(3))
    for key, tr in r.get("trajectories", {}).items():
        m = tr["modes"]
        if not {"mpc", "dls"} <= set(m):
            continue
        out[f"{key}_max_median_at_most_half_of_dls"] = (m["mpc"]["max_median_pos_err_mm"]
                                                        <= 0.5 * m["dls"]["max_median_pos_err_mm"])
    for key, rb in r.get("robustness", {}).items():
        m = rb["steps"]["modes"]
        out[f"{key}_step_beats_dls"] = (m["mpc"]["final_pos_err_mm"]["median"] <= m["dls"]["final_pos_err_mm"]["median"]
                                       and m["mpc"]["settling_95_s_slowest_axis"]["median"]
                                       < m["dls"]["settling_95_s_slowest_axis"]["median"])
        if "traj1_10s" in rb:
            t = rb["traj1_10s"]["modes"]
            out[f"{key}_traj1_10s_beats_dls"] = t["mpc"]["max_median_pos_err_mm"] < t["dls"]["max_median_pos_err_mm"]
    if "unreachable" in r:
        m = r["unreachable"]["modes"]["mpc"]
        # Settled (tip spread under 1 mm RMS) with a flat error (under 0.1 mm/s on every arm).
        out["unreachable_no_oscillation"] = m["tip_spread_last_5s_mm"]["p90"] < 1.0
        out["unreachable_no_growing_error"] = m["max_abs_trend_mm_per_s"] < 0.1
    if "cost" in r:
        out["step_time_under_5ms"] = r["cost"]["mpc"]["step_median_ms"] < 5.0
    return out


def run_robot(name, args, key) -> tuple[dict, dict]:
    import dataclasses

    import jax

    import jaxsoft
    from jaxsoft.sim.error_model import ModelPerturbation, perturb_robots
    from jaxsoft.sim.plant import default_plant

    robot = jaxsoft.load_robot(name)
    plant = default_plant(robot)
    error = ModelPerturbation()
    k_arms, k_steps, k_traj, k_rob, k_un = jax.random.split(key, 5)
    true = perturb_robots(robot, error, k_arms, args.arms)
    r = {"robot": name, "position_only": robot.n_joints < 6, "model_error": dataclasses.asdict(error),
         "plant": {k: v for k, v in vars(plant).items() if not isinstance(v, np.ndarray)}}
    raw = {}
    parts = set(args.parts.split(","))
    if "fit" in parts:
        r["fit"] = fit_robot(name, args.seed)
    if "cost" in parts:
        r["cost"] = time_mpc_step(robot)
        log(f"{name}: MPC step {r['cost']['mpc']['step_median_ms']:.2f} ms median "
            f"(max {r['cost']['mpc']['step_max_ms']:.2f}), compile {r['cost']['mpc']['compile_s']:.1f} s; "
            f"DLS step {r['cost']['dls']['step_median_ms']:.3f} ms")
    if "steps" in parts:
        res = run_steps(robot, plant, true, args.arms, args.duration, k_steps, laws=args.laws)
        raw["steps"] = res["series"]
        r["steps"] = res
    trajs = {}
    if "traj" in parts:
        n_tr = min(args.traj_arms, args.arms)
        sub = jax.tree_util.tree_map(lambda x: x[:n_tr], true)
        for i, (tname, delta) in enumerate(TRAJECTORIES.items()):
            for duration in (10.0, 30.0):
                key_t = f"{tname}_{duration:g}s"
                if key_t not in args.trajectories:
                    continue
                res = run_trajectory(robot, plant, sub, n_tr, delta, duration, jax.random.fold_in(k_traj, 2 * i + int(duration)),
                                     laws=args.laws, label=key_t)
                trajs[key_t] = res
                log(f"{name} {key_t}: max median tip error " + ", ".join(
                    f"{law} {m['max_median_pos_err_mm']:.1f} mm" for law, m in res["modes"].items()))
        r["trajectories"] = trajs
    if "robust" in parts:
        r["robustness"] = {}
        n_rb = min(args.robust_arms, args.arms)
        noisy = dataclasses.replace(plant, pos_noise_m=2 * plant.pos_noise_m, rot_noise_deg=2 * plant.rot_noise_deg,
                                    joint_noise_deg=2 * plant.joint_noise_deg)
        worse = ModelPerturbation(2 * error.link_length_sigma_m, 2 * error.joint_offset_sigma_deg,
                                  2 * error.axis_tilt_sigma_deg)
        cases = {"model_error_x2": lambda: (perturb_robots(robot, worse, k_arms, n_rb), plant),
                 "noise_x2": lambda: (jax.tree_util.tree_map(lambda x: x[:n_rb], true), noisy)}
        laws = ("dls", "mpc") + tuple(VARIANTS)  # the MPC's variants (experiments) beside the robot file's
        for label in args.robust_cases:
            arms, pl = cases[label]()
            st = run_steps(robot, pl, arms, n_rb, args.duration, jax.random.fold_in(k_rob, 0), laws=laws, label=label)
            r["robustness"][label] = {"steps": _strip(st)}
            finals = ", ".join(f"{k} {v['final_pos_err_mm']['median']:.2f} mm" for k, v in st["modes"].items())
            log(f"{name} {label}: step final median {finals}")
            if args.robust_traj:
                tr = run_trajectory(robot, pl, jax.tree_util.tree_map(lambda x: x[:min(n_rb, args.traj_arms)], arms),
                                    min(n_rb, args.traj_arms), TRAJECTORIES["traj1"], 10.0,
                                    jax.random.fold_in(k_rob, 1), laws=laws, label=f"{label} traj1")
                r["robustness"][label]["traj1_10s"] = _strip(tr)
                maxima = ", ".join(f"{k} {v['max_median_pos_err_mm']:.1f} mm" for k, v in tr["modes"].items())
                log(f"{name} {label}: traj1 10 s max median {maxima}")
    unreach = None
    if "unreach" in parts:
        unreach = run_unreachable(robot, plant, jax.tree_util.tree_map(lambda x: x[:args.unreach_arms], true),
                                  min(args.unreach_arms, args.arms), args.duration, k_un)
        r["unreachable"] = unreach
    if args.plots and ("steps" in r or trajs or unreach is not None):  # the plots of the parts run
        r["plots"] = write_plots(name, r.get("steps"), trajs, unreach)
    r["targets_met"] = checks(r)
    return _strip(r), raw


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--arms", type=int, default=100, help="perturbed arms per robot for the steps (default 100)")
    ap.add_argument("--traj-arms", type=int, default=30, help="arms per trajectory run (default 30)")
    ap.add_argument("--robust-arms", type=int, default=30, help="arms per robustness run (default 30)")
    ap.add_argument("--unreach-arms", type=int, default=20, help="arms with an unreachable target (default 20)")
    ap.add_argument("--robust-cases", default="model_error_x2,noise_x2",
                    help="the robust part's cases run (default both)")
    ap.add_argument("--no-robust-traj", dest="robust_traj", action="store_false",
                    help="the robust part without its trajectory-1 runs (steps only)")
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds of a step run (default 20)")
    ap.add_argument("--robots", default="king_louie,kaa")
    ap.add_argument("--parts", default="fit,cost,steps,traj,robust,unreach")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--trajectories", default="traj1_10s,traj1_30s,traj2_10s,traj2_30s",
                    help="the traj part's cases run (default all four; each keeps its own seed)")
    ap.add_argument("--no-plots", dest="plots", action="store_false")
    ap.add_argument("--fit-only", action="store_true",
                    help="fit the joint-response models and print them as [servo.mpc] lines")
    ap.add_argument("--laws", default=",".join(("ik_only",) + LAWS),
                    help="laws compared in the step runs (and, without ik_only/transpose, the trajectories)")
    ap.add_argument("--variants", default="{}", metavar="JSON",
                    help='experiments: extra laws {"mpc:NAME": {"gains": {...}, "config": {...}}} run beside the '
                         'others (recorded in the results)')
    ap.add_argument("--out", default=str(RESULTS / "mpc.json"))
    ap.add_argument("--merge", action="store_true",
                    help="keep the other robots (and this robot's other parts) already in --out")
    args = ap.parse_args(argv)
    # Compile times are part of the result: no persistent-cache reads (before jaxsoft is imported).
    os.environ["JAXSOFT_COMPILE_CACHE"] = "off"
    import json

    VARIANTS.update(json.loads(args.variants))
    args.laws = tuple(args.laws.split(",")) + tuple(VARIANTS)
    known = [f"{t}_{d}s" for t in TRAJECTORIES for d in (10, 30)]
    args.trajectories = tuple(args.trajectories.split(","))
    args.robust_cases = tuple(args.robust_cases.split(","))
    if set(args.robust_cases) - {"model_error_x2", "noise_x2"}:
        ap.error(f"--robust-cases: unknown {sorted(set(args.robust_cases) - {'model_error_x2', 'noise_x2'})}")
    if set(args.trajectories) - set(known):
        ap.error(f"--trajectories: unknown {sorted(set(args.trajectories) - set(known))}; expected some of "
                 f"{','.join(known)}")
    RESULTS.mkdir(parents=True, exist_ok=True)
    import jax

    if args.fit_only:
        for name in args.robots.split(","):
            print(f"# {name}\n{toml_lines(fit_robot(name, args.seed))}")
        return 0
    results = {"benchmark": "mpc", "machine": machine_info(), "loadavg_start": list(os.getloadavg()),
               "settings": {k: v for k, v in vars(args).items() if k not in ("out", "fit_only")},
               "thesis_mm": THESIS_MM, "robots": {}}
    from jaxsoft.files import atomic_path

    if args.merge and Path(args.out).exists():
        import json as _json

        old = _json.loads(Path(args.out).read_text())
        results["robots"] = old.get("robots", {})
        results["runs"] = old.get("runs", [{k: old.get(k) for k in ("machine", "loadavg_start", "loadavg_end",
                                                                    "settings")}])
    all_robots = ("king_louie", "kaa")  # the key of a robot is its index here, whichever robots run
    for name in args.robots.split(","):
        t0 = time.perf_counter()
        i = all_robots.index(name) if name in all_robots else len(all_robots) + args.robots.split(",").index(name)
        r, raw = run_robot(name, args, jax.random.fold_in(jax.random.key(args.seed), i))
        r["wall_s"] = time.perf_counter() - t0
        r["settings_by_part"] = {part: results["settings"] for part in args.parts.split(",")}
        before = results["robots"].get(name, {})
        merged = {**before, **r}
        merged["settings_by_part"] = {**before.get("settings_by_part", {}), **r["settings_by_part"]}
        merged["targets_met"] = checks(merged)
        results["robots"][name] = merged
        if raw:  # (a run without the steps keeps the last series)
            with atomic_path(RESULTS / f"mpc_{name}_raw.npz", suffix=".tmp.npz") as tmp:
                    np.savez_compressed(tmp, **{f"{part}_{k}": np.asarray(v) for part, s in raw.items()
                                            for k, v in s.items() if not isinstance(v, (dict, list))})
        _write(results, Path(args.out))  # partial results survive a later crash
    results["loadavg_end"] = list(os.getloadavg())
    if args.merge:
        results.setdefault("runs", []).append({k: results[k] for k in ("machine", "loadavg_start", "loadavg_end",
                                                                      "settings")})
    _write(results, Path(args.out))
    for name, r in results["robots"].items():
        if "steps" in r:
            for law, m in r["steps"]["modes"].items():
                print(f"{name:11s} step {law:9s} final median {m['final_pos_err_mm']['median']:7.2f} mm "
                      f"p90 {m['final_pos_err_mm']['p90']:7.2f}; 95% settling x/y/z "
                      + "/".join(f"{s.get('median', float('nan')):.2f}" for s in m["settling_95_s_xyz"]) + " s")
        for key, tr in r.get("trajectories", {}).items():
            print(f"{name:11s} {key:10s} max median tip error " + ", ".join(
                f"{law} {m['max_median_pos_err_mm']:.1f}" for law, m in tr["modes"].items()) + " mm")
        print(f"{name:11s} targets met: {r['targets_met']}")
    print(f"wrote {args.out}")
    return 0


def _write(results, path: Path) -> None:
    from jaxsoft.files import write_json_atomic

    write_json_atomic(results, path, indent=2, default=float)


if __name__ == "__main__":
    sys.exit(main())
