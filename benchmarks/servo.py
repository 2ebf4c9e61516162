"""Servo benchmark (issue 7): hybrid task-space servoing on batches of perturbed soft arms.

For King Louie (position only) and Kaa (full pose): ``--arms`` true arms drawn with the
default model error (2 cm link lengths, 2 deg joint offsets, 2 deg axis tilts), each with
a reachable target (FK of the *true* arm at a random configuration within 60 % of the
limits), start at rest at q = 0. IK on the nominal model gives the first command. One MJX
rollout per method simulates every arm for ``--duration`` s (physics and joint control at
300 Hz, tip sensor at 100 Hz with 1 mm / 0.5 deg noise, joint estimates 0.2 deg):
IK + joint control only (the thesis's baseline), the thesis's J^T servo, and the damped
least-squares variant, on the same arms and targets. Reports median and p90 final errors,
95 % settling time and overshoot per axis, the servo step's cost against its 50 ms period,
and the simulator's throughput; writes benchmarks/results/servo.json and PNG plots.
Sized for the 2-core CPU: 100 arms x 3 modes per robot, 20 s each (see --help).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
from machine import machine_info

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
TARGETS = {"king_louie": {"servo_median_mm": 2.0, "servo_p90_mm": 5.0},
           "kaa": {"servo_median_mm": 5.0, "servo_median_deg": 0.5}}
THESIS = {"king_louie": {"ik_only_mm": 67.0, "servo_mm": 2.2, "overshoot_pct_xyz": [19.4, 16.5, 2.5],
                         "settling_s_xyz": [4.90, 10.71, 9.37]},
          "kaa": {"servo_within_mm": 30.0, "servo_within_deg": 2.0}}


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def pct(v, q) -> float:
    return float(np.percentile(np.asarray(v), q))


def step_response(t, y, y0, y_des, min_step):
    """95 % settling time [s] and overshoot [%] of each row of ``y`` (B, K) stepping from
    ``y0`` (B,) to ``y_des`` (B,); rows with a step below ``min_step`` give NaN."""
    step = y_des - y0
    big = np.abs(step) >= min_step
    s = np.where(big, step, 1.0)
    frac = (y - y0[:, None]) / s[:, None]  # 0 at the start, 1 at the target
    overshoot = np.maximum(frac.max(axis=1) - 1.0, 0.0) * 100.0
    outside = np.abs(frac - 1.0) > 0.05
    last = np.where(outside.any(axis=1), outside.shape[1] - 1 - np.argmax(outside[:, ::-1], axis=1), -1)
    settle = np.where(last + 1 < len(t), t[np.minimum(last + 1, len(t) - 1)], np.nan)  # NaN: never settled
    settle = np.where(last < 0, t[0], settle)
    return np.where(big, settle, np.nan), np.where(big, overshoot, np.nan)


def stats(v) -> dict:
    v = np.asarray(v, float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"n": 0}
    return {"median": float(np.median(v)), "p90": pct(v, 90), "n": int(v.size)}


def time_servo_step(robot, config, repeats: int) -> dict:
    """Median wall time of one jitted servo step (Jacobian and update) and of the
    :class:`HybridServo.update` call around it (input checks, transfers)."""
    import jax
    import jax.numpy as jnp

    from jaxsoft.control.servo import HybridServo, _servo_step_jit, servo_init
    from jaxsoft.kinematics import fk

    q = jnp.full(robot.n_joints, 0.3, jnp.float32)
    T = fk(robot, q)
    T_des = T.at[0, 3].add(0.01)
    cfg = config.replace(joint_wait_s=1e-3)
    state = servo_init(cfg, q)
    jax.block_until_ready(_servo_step_jit(robot, cfg, state, T_des, T, q))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(_servo_step_jit(robot, cfg, state, T_des, T, q))
        times.append(time.perf_counter() - t0)
    servo = HybridServo(robot, cfg)
    servo.start(np.asarray(T_des), np.asarray(q), key=jax.random.key(0), q_cmd=np.asarray(q))
    servo.update(np.asarray(T), np.asarray(q))
    wrapped = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        servo.update(np.asarray(T), np.asarray(q))
        wrapped.append(time.perf_counter() - t0)
    period = 1.0 / config.rate_hz
    return {"step_median_us": float(np.median(times) * 1e6), "update_median_us": float(np.median(wrapped) * 1e6),
            "period_ms": period * 1e3, "fraction_of_period": float(np.median(wrapped) / period)}


def time_plain_mujoco(name: str, seconds: float = 2.0) -> dict:
    """The obvious alternative to the MJX batch: one arm at a time in plain MuJoCo, stepped
    from Python with the same arm-side code and the servo (``SoftArmSim`` + ``HybridServo``)."""
    import jax

    import jaxsoft
    from jaxsoft.control.gains import load_servo_config
    from jaxsoft.control.servo import HybridServo
    from jaxsoft.sim.mujoco_sim import SoftArmSim
    from jaxsoft.sim.plant import default_plant

    robot = jaxsoft.load_robot(name)
    sim = SoftArmSim(robot, default_plant(robot), np.zeros(robot.n_joints), key=jax.random.key(0))
    servo = HybridServo(robot, load_servo_config(robot, "dls"))
    T = np.asarray(jaxsoft.fk(robot, np.full(robot.n_joints, 0.2)))
    q_cmd = servo.start(T, sim.q_est, key=jax.random.key(0), q_cmd=np.full(robot.n_joints, 0.2))
    for _ in range(15):  # compile
        sim.tick(q_cmd)
    servo.update(sim.T_sensor, sim.q_est)
    n = int(seconds * 20)
    t0 = time.perf_counter()
    for _ in range(n):
        for _ in range(15):
            sim.tick(q_cmd)
        q_cmd = servo.update(sim.T_sensor, sim.q_est)
    wall = time.perf_counter() - t0
    return {"simulated_s": n / 20, "wall_s": wall, "realtime_factor": n / 20 / wall, "loadavg": list(os.getloadavg())}


def run_robot(name: str, n_arms: int, duration: float, seed: int, plots: bool, chunk: int) -> dict:
    import jax
    import jax.numpy as jnp

    import jaxsoft
    from jaxsoft.control.gains import load_servo_config
    from jaxsoft.control.laws import law_names
    from jaxsoft.ik import solve_ik
    from jaxsoft.sim.batch import make_rollout, run_in_chunks
    from jaxsoft.sim.error_model import ModelPerturbation, perturb_robots
    from jaxsoft.sim.plant import default_plant

    robot = jaxsoft.load_robot(name)
    plant = default_plant(robot)
    error = ModelPerturbation()
    # The MPC has its own benchmark (benchmarks/mpc.py): its solver needs XLA's fusion,
    # which this rollout turns off for the physics.
    methods = tuple(m for m in law_names() if m != "mpc")
    configs = {m: load_servo_config(robot, m) for m in methods}
    position_only = configs[methods[0]].position_only
    key = jax.random.key(seed)
    k_arms, k_q, k_ik, k_sim = jax.random.split(key, 4)
    true = perturb_robots(robot, error, k_arms, n_arms)
    lo, hi = np.asarray(robot.q_min), np.asarray(robot.q_max)
    q_t = jax.random.uniform(k_q, (n_arms, robot.n_joints), jnp.float32, 0.6 * lo, 0.6 * hi)
    T_des = jax.vmap(jaxsoft.fk)(true, q_t)
    q0 = jnp.zeros((n_arms, robot.n_joints), jnp.float32)

    t0 = time.perf_counter()
    ik = jax.block_until_ready(solve_ik(robot, T_des, key=k_ik, q_init=q0, position_only=position_only))
    t_ik = time.perf_counter() - t0
    log(f"{name}: IK for {n_arms} targets in {t_ik:.1f} s, success {float(ik.success.mean()):.2f}")

    rollout = make_rollout(robot, plant, duration)
    # One rollout: IK-only and every servo law's worlds side by side on the same arms and targets.
    cfgs = tuple(configs[m] for m in methods)
    copies = lambda x: jnp.concatenate([x] * (len(methods) + 1))  # noqa: E731
    arms = jax.tree_util.tree_map(copies, true)
    mode = jnp.repeat(jnp.arange(-1, len(methods)), n_arms)
    out, chunked = run_in_chunks(rollout, cfgs, arms, copies(T_des), copies(q0), copies(ik.q), mode, k_sim,
                                 chunk=chunk, progress=lambda p: log(f"{name}: {p.stage} {p.message}"))
    t_compile, t_run = chunked["compile_s"], chunked["run_s"]
    worlds = int(mode.shape[0])
    timings = {"compile_s": t_compile, "run_s": t_run, "worlds": worlds, "chunk": chunked["chunk"],
               "simulated_s": duration,
               "physics_steps_per_s": worlds * duration * 300 / t_run,
               "realtime_factor": worlds * duration / t_run, "loadavg": list(os.getloadavg())}
    log(f"{name}: rollout of {worlds} worlds x {duration:g} s: compile {t_compile:.1f} s, run {t_run:.1f} s "
        f"({worlds * duration / t_run:.1f} x real time), load {os.getloadavg()}")
    out = jax.tree_util.tree_map(np.asarray, out)
    raw = {"t": out.t, "p_tip": out.p_tip, "r_tip": out.r_tip, "pos_err": out.pos_err, "rot_err": out.rot_err,
           "phase": out.phase, "mode": np.asarray(mode), "modes": np.asarray(("ik_only",) + methods),
           "T_des": np.asarray(T_des),
           "p_start": np.asarray(jax.vmap(jaxsoft.fk)(true, q0))[:, :3, 3]}
    # The raw series first, so the summary can be redone (--from-raw) without simulating again.
    raw_path = RESULTS / f"servo_{name}_raw.npz"
    from jaxsoft.files import atomic_path

    with atomic_path(raw_path, suffix=".tmp.npz") as tmp:
        np.savez_compressed(tmp, **raw)
    result = {"robot": name, "arms": n_arms, "position_only": position_only, "duration_s": duration,
              "ik": {"success_rate": float(np.mean(ik.success)), "time_s": t_ik,
                     "nominal_pos_err_mm": stats(np.asarray(ik.pos_err) * 1e3)},
              "model_error": vars(error), "plant": {k: v for k, v in vars(plant).items()
                                                    if not isinstance(v, np.ndarray)},
              "gains": {m: {k: np.asarray(v).tolist() for k, v in vars(c.gains).items()} for m, c in configs.items()},
              "timings": timings, "plain_mujoco": time_plain_mujoco(name),
              "servo_step": {meth: time_servo_step(robot, c, 200) for meth, c in configs.items()}}
    _write(result, RESULTS / f"servo_{name}_meta.json")
    return summarize(name, result, raw, plots)


def summarize(name: str, result: dict, raw: dict, plots: bool) -> dict:
    """Final errors, settling, overshoot per mode from the raw series of one robot."""
    from jaxsoft.control.servo import PHASE_NAMES

    n_arms, position_only = result["arms"], result["position_only"]

    class Run:
        def __init__(self, k):
            sl = raw["mode"] == k
            for f in ("p_tip", "r_tip", "pos_err", "rot_err", "phase"):
                setattr(self, f, raw[f][sl])

    names = [str(x) for x in raw["modes"]] if "modes" in raw else ["ik_only", "transpose", "dls"]
    runs = {name: Run(k) for k, name in enumerate(names, -1)}
    T_des_np = raw["T_des"]
    p_des = T_des_np[:, :3, 3]
    p_start = raw["p_start"]
    t = raw["t"]
    result["modes"] = {}
    for mode, r in runs.items():
        pe = r.pos_err[:, -1] * 1e3
        re = np.degrees(r.rot_err[:, -1])
        settle, over = [], []
        for i in range(3):
            s, o = step_response(t, r.p_tip[:, :, i], p_start[:, i], p_des[:, i], min_step=0.05)
            settle.append(stats(s))
            over.append(stats(o))
        phases = np.bincount(r.phase[:, -1], minlength=4)
        entry = {"final_pos_err_mm": stats(pe), "final_rot_err_deg": stats(re),
                 "settling_95_s_xyz": settle, "overshoot_pct_xyz": over,
                 "final_phase_counts": {PHASE_NAMES[k]: int(v) for k, v in enumerate(phases)}}
        # Time to reach and stay within 5 mm (and 1 deg for full pose): the servo's own speed.
        ok = r.pos_err * 1e3 <= 5.0
        if not position_only:
            ok &= np.degrees(r.rot_err) <= 1.0
        bad = ~ok
        last_bad = np.where(bad.any(1), bad.shape[1] - 1 - np.argmax(bad[:, ::-1], 1), -1)
        reach = np.where(last_bad + 1 < len(t), t[np.minimum(last_bad + 1, len(t) - 1)], np.nan)
        entry["time_to_within_5mm_s"] = stats(reach)
        entry["fraction_within_5mm_at_end"] = float(np.mean(~bad[:, -1]))
        result["modes"][mode] = entry
    m = result["modes"]
    tg = TARGETS[name]
    # target key -> (error, statistic): servo_median_mm, servo_p90_mm, servo_median_deg
    where = {"mm": "final_pos_err_mm", "deg": "final_rot_err_deg"}
    result["targets"] = tg
    result["targets_met"] = {law: {k: m[law][where[k.rsplit("_", 1)[1]]][k.split("_")[1]] <= v for k, v in tg.items()}
                             for law in m if law != "ik_only"}
    result["thesis"] = THESIS[name]
    if plots:
        result["plots"] = write_plots(name, runs, t, p_des, T_des_np, position_only)
    return result


def write_plots(name, runs, t, p_des, T_des, position_only) -> list[str]:
    from jaxsoft.control.plots import (plot_error_distributions, plot_orientation_response,
                                       plot_position_response)
    from jaxsoft.geometry import so3_log

    # The typical arm: the median final error of the J^T servo (the thesis's controller).
    e = runs["transpose"].pos_err[:, -1]
    i = int(np.argsort(e)[len(e) // 2])
    paths = []
    for mode in [m for m in runs if m != "ik_only"]:
        r = runs[mode]
        ph = r.phase[i]
        t_servo = float(t[np.argmax(ph > 0)]) if (ph > 0).any() else None
        p = RESULTS / f"servo_{name}_{mode}_position.png"
        plot_position_response(p, t, r.p_tip[i], p_des[i], p_ik=runs["ik_only"].p_tip[i], t_servo=t_servo,
                               title=f"{name}: arm {i} (median J^T error), {mode} servo vs IK only")
        paths.append(p.name)
        if not position_only:
            p = RESULTS / f"servo_{name}_{mode}_orientation.png"
            plot_orientation_response(p, t, r.r_tip[i], np.asarray(so3_log(T_des[i, :3, :3])), t_servo=t_servo,
                                      title=f"{name}: arm {i}, {mode} servo, tip axis-angle")
            paths.append(p.name)
    p = RESULTS / f"servo_{name}_final_errors.png"
    plot_error_distributions(p, {k: r.pos_err[:, -1] * 1e3 for k, r in runs.items()},
                             title=f"{name}: final position error over {len(e)} perturbed arms")
    paths.append(p.name)
    return paths


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--arms", type=int, default=100, help="perturbed arms per robot (default 100)")
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds per rollout (default 20)")
    ap.add_argument("--robots", default="king_louie,kaa")
    ap.add_argument("--chunk", type=int, default=60,
                    help="worlds per compiled rollout call (bounds memory; default 60)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument("--out", default=str(RESULTS / "servo.json"))
    ap.add_argument("--from-raw", action="store_true",
                    help="redo the summary and plots from the saved raw series (no simulation)")
    args = ap.parse_args(argv)
    RESULTS.mkdir(parents=True, exist_ok=True)
    results = {"benchmark": "servo", "machine": machine_info(), "loadavg_start": list(os.getloadavg()),
               "settings": {"arms": args.arms, "duration_s": args.duration, "seed": args.seed,
                            "physics": "MJX, implicitfast, 300 Hz (one physics step per joint-control tick)",
                            "servo_rate_hz": 20, "sensor_rate_hz": 100},
               "robots": {}}
    from tqdm import tqdm

    for name in tqdm(args.robots.split(","), desc="robots", file=sys.stderr):
        if args.from_raw:
            meta = json.loads((RESULTS / f"servo_{name}_meta.json").read_text())
            if "plain_mujoco" not in meta:  # results from before this was measured
                meta["plain_mujoco"] = time_plain_mujoco(name)
            raw = dict(np.load(RESULTS / f"servo_{name}_raw.npz"))
            results["robots"][name] = summarize(name, meta, raw, not args.no_plots)
        else:
            results["robots"][name] = run_robot(name, args.arms, args.duration, args.seed, not args.no_plots,
                                                args.chunk)
        _write(results, Path(args.out))  # partial results survive a later crash
    results["loadavg_end"] = list(os.getloadavg())
    _write(results, Path(args.out))
    for name, r in results["robots"].items():
        for mode, m in r["modes"].items():
            rot = "" if r["position_only"] else (f", rot median {m['final_rot_err_deg']['median']:.3f} deg "
                                                 f"p90 {m['final_rot_err_deg']['p90']:.3f}")
            print(f"{name:11s} {mode:9s} pos median {m['final_pos_err_mm']['median']:8.2f} mm "
                  f"p90 {m['final_pos_err_mm']['p90']:8.2f}{rot}")
        print(f"{name:11s} targets met: {r['targets_met']}; servo update "
              f"{r['servo_step']['dls']['update_median_us']:.0f} us of a 50 ms period")
        if "timings" in r and "plain_mujoco" in r:
            mjx_rt, plain_rt = r["timings"]["realtime_factor"], r["plain_mujoco"]["realtime_factor"]
            print(f"{name:11s} MJX batch {mjx_rt:.1f} x real time (arm-seconds per second) vs plain MuJoCo one arm "
                  f"at a time {plain_rt:.1f} x: ratio {mjx_rt / plain_rt:.1f}")
    print(f"wrote {args.out}")
    return 0


def _write(results, path: Path) -> None:
    from jaxsoft.files import write_json_atomic

    write_json_atomic(results, path, indent=2, default=float)


if __name__ == "__main__":
    sys.exit(main())
