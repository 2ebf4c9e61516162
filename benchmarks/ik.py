"""IK benchmark on TRAC-IK's protocol (Beeson & Ames 2015): random reachable poses (FK of
uniformly random configurations within the joint limits), seed at the middle of the
joint range, success = position error <= 1e-4 m and orientation error <= 1e-3 rad.

TRAC-IK reports 99.62 % success and 0.43 ms mean per solve on Baxter (one thread, C++).
Our targets: >= 99.5 % on Baxter, Kaa and Kinova (continuous joints), <= 0.2 ms mean per solve with 1000 solved in
one batch on this CPU. Errors are re-measured with Pinocchio's float64 FK of the returned
configurations, independently of the solver. Also measured: what float32 resolves
(float32 FK of the true configuration vs float64), success at tighter tolerances, the
latency of one solve at a time, and the solver's batch-last chain kernel against the
vmapped kinematics module in the same process.

Writes benchmarks/results/ik.json.
"""

from __future__ import annotations

import os
import platform
import sys
import time
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.geometry_np import orientation_error  # atan2 form: accurate near 0, unlike arccos of the trace

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))

N_POSES = 10_000
BATCH = 1000
ROBOTS = ["baxter_left", "kaa", "kinova"]
# Robots that are not shipped: (URDF in example-robot-data, base link, tip link). Kinova's
# Jaco 2 has three continuous joints (seeded at 0, sampled over one turn).
URDF_ROBOTS = {"kinova": ("kinova", "j2s6s200_link_base", "j2s6s200_end_effector")}


def _load(name: str):
    import jaxsoft

    if name in URDF_ROBOTS:
        urdf, base, tip = URDF_ROBOTS[name]
        return jaxsoft.load_robot(jaxsoft.robot_path(urdf), base, tip)
    return jaxsoft.load_robot(name)


def _pin_errors(name, robot, q, T_des):
    from pin_reference import PinChain

    from jaxsoft.robot.registry import robot_path, robot_urdf
    from jaxsoft.robot.urdf import pin_model_from_urdf

    if name in URDF_ROBOTS:
        model = pin_model_from_urdf(robot_path(URDF_ROBOTS[name][0]))
    else:
        model = pin_model_from_urdf(name, xml=robot_urdf(name))
    ref = PinChain(model, robot.base_link, robot.tip_link)
    T = np.stack([ref.fk(np.asarray(qi, float)) for qi in q])
    pos = np.linalg.norm(T[:, :3, 3] - T_des[:, :3, 3], axis=-1)
    return pos, orientation_error(T_des[:, :3, :3], T[:, :3, :3]), T


def _timed(f, cpu=None):
    t, c = time.perf_counter(), time.process_time()
    out = jax.block_until_ready(f())
    if cpu is not None:
        cpu.append(time.process_time() - c)  # CPU time of all our threads: less sensitive to load
    return out, time.perf_counter() - t


def bench_robot(name: str) -> dict:
    from jaxsoft import kinematics as kin
    from jaxsoft.ik import solve_ik

    robot = _load(name)
    rng = np.random.default_rng(2015)
    lo, hi = robot.sampling_limits()  # one turn for a continuous joint
    q_true = rng.uniform(lo, hi, size=(N_POSES, robot.n_joints))
    # Targets in float64 (Pinocchio) so float32 rounding of the solver is part of the error.
    _, _, T64 = _pin_errors(name, robot, q_true, np.tile(np.eye(4), (N_POSES, 1, 1)))
    T32 = T64.astype(np.float32)
    # What float32 resolves: float32 FK of the exact configuration vs the float64 pose.
    T_fk32 = np.asarray(kin.fk(robot, q_true.astype(np.float32)), float)
    floor_pos = np.linalg.norm(T_fk32[:, :3, 3] - T64[:, :3, 3], axis=-1)
    floor_rot = orientation_error(T64[:, :3, :3], T_fk32[:, :3, :3])

    key = jax.random.PRNGKey(0)
    _, compile_s = _timed(lambda: solve_ik(robot, T32[:BATCH], key=key))
    results, batch_s, batch_cpu_s = [], [], []
    for b in range(N_POSES // BATCH):
        sl = slice(b * BATCH, (b + 1) * BATCH)
        res, dt = _timed(lambda: solve_ik(robot, T32[sl], key=jax.random.fold_in(key, b)), batch_cpu_s)
        results.append(jax.tree_util.tree_map(np.asarray, res))
        batch_s.append(dt)
        print(f"  {name} batch {b}: {dt * 1e3:.0f} ms, success {res.success.mean():.4f}, load {os.getloadavg()[0]:.1f}",
              file=sys.stderr, flush=True)
    res = jax.tree_util.tree_map(lambda *x: np.concatenate(x), *results)
    pos, rot, _ = _pin_errors(name, robot, res.q, T64)
    success_pin = (pos <= 1e-4) & (rot <= 1e-3)
    within = bool(np.all((res.q >= robot.q_min - 1e-6) & (res.q <= robot.q_max + 1e-6)))

    # The same poses with twice the restarts: the failures are targets near joint limits.
    more, more_s = [], 0.0
    solve_ik(robot, T32[:BATCH], key=key, n_restarts=32)  # compile first
    for b in range(N_POSES // BATCH):
        sl = slice(b * BATCH, (b + 1) * BATCH)
        r32, dt = _timed(lambda: solve_ik(robot, T32[sl], key=jax.random.fold_in(key, b), n_restarts=32))
        more.append(np.asarray(r32.success))
        more_s += dt

    # One solve at a time (latency; 200 targets after a compile for batch size 1).
    solve_ik(robot, T32[:1], key=key)
    t = time.perf_counter()
    for i in range(200):
        jax.block_until_ready(solve_ik(robot, T32[i:i + 1], key=jax.random.fold_in(key, i)))
    single_ms = (time.perf_counter() - t) / 200 * 1e3

    # Tighter tolerances on the first batch: what float32 allows the solver to reach.
    tight = {}
    for tp, tr in ((1e-5, 1e-4), (1e-6, 1e-5)):
        r = solve_ik(robot, T32[:BATCH], key=key, tol_pos_m=tp, tol_rot_rad=tr)
        tight[f"{tp:g}m_{tr:g}rad"] = float(np.mean(np.asarray(r.success)))

    # Kernel: the solver's batch-last chain vs the vmapped kinematics module (FK + Jacobian).
    from jaxsoft.ik import fk_jacobian_batch_last

    qk = jnp.asarray(rng.uniform(lo, hi, size=(65536, robot.n_joints)), jnp.float32)
    f_chain = jax.jit(lambda r, q: fk_jacobian_batch_last(r, q.T))
    f_kin = jax.jit(lambda r, q: (kin.fk(r, q), kin.jacobian(r, q)))
    kern = {}
    for label, f in (("ik_chain", f_chain), ("kinematics_fk_plus_jacobian", f_kin)):
        jax.block_until_ready(f(robot, qk))
        ts = []
        for _ in range(5):
            ts.append(_timed(lambda: f(robot, qk))[1])
        kern[label + "_us"] = float(np.median(ts) / qk.shape[0] * 1e6)

    return {
        "robot": name,
        "limits": robot.limit_set,
        "n_poses": N_POSES,
        "batch": BATCH,
        "success_rate": float(np.mean(res.success)),
        "success_rate_pinocchio_float64": float(np.mean(success_pin)),
        "solver_and_pinocchio_agree": float(np.mean(success_pin == res.success)),
        "within_limits": within,
        "mean_ms_per_solve": float(np.sum(batch_s) / N_POSES * 1e3),
        "batch_s": [float(x) for x in batch_s],
        "median_batch_ms_per_solve": float(np.median(batch_s) / BATCH * 1e3),
        "cpu_ms_per_solve": float(np.sum(batch_cpu_s) / N_POSES * 1e3),
        "single_solve_ms": single_ms,
        "compile_s": compile_s,
        "iterations_mean": float(np.mean(res.iterations)),
        "iterations_p50": float(np.median(res.iterations)),
        "iterations_p99": float(np.percentile(res.iterations, 99)),
        "attempts_mean": float(np.mean(res.attempts)),
        "success_rate_32_restarts": float(np.mean(np.concatenate(more))),
        "mean_ms_per_solve_32_restarts": float(more_s / N_POSES * 1e3),
        "solved_by_first_attempt": float(np.mean(res.success & (res.attempts == 1))),
        "pos_err_p99_m": float(np.percentile(pos[success_pin], 99)) if success_pin.any() else None,
        "rot_err_p99_rad": float(np.percentile(rot[success_pin], 99)) if success_pin.any() else None,
        "float32_floor": {"pos_m_max": float(floor_pos.max()), "pos_m_p50": float(np.median(floor_pos)),
                          "rot_rad_max": float(floor_rot.max()), "rot_rad_p50": float(np.median(floor_rot))},
        "success_at_tighter_tolerances": tight,
        "kernel_65536_configs": kern | {"speedup": kern["kinematics_fk_plus_jacobian_us"] / kern["ik_chain_us"]},
    }


def main() -> int:
    names = sys.argv[1:] or ROBOTS  # e.g. `python benchmarks/ik.py kinova`: those only, in ik_kinova.json
    out = {"benchmark": "ik", "protocol": "TRAC-IK: FK of random in-limit configurations, mid-range seed, "
                                          "success pos <= 1e-4 m and rot <= 1e-3 rad",
           "reference": {"trac_ik_baxter_success": 0.9962, "trac_ik_baxter_mean_ms": 0.43},
           "targets": {"success": 0.995, "mean_ms_per_solve_batch_1000": 0.2},
           "machine": {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
                       "cpus": os.cpu_count(), "jax": jax.__version__, "device": str(jax.devices()[0])},
           "loadavg_start": list(os.getloadavg()), "robots": []}
    for name in names:
        r = bench_robot(name)
        r["loadavg"] = list(os.getloadavg())
        out["robots"].append(r)
        print(f"{name}: success {100 * r['success_rate']:.2f} % (Pinocchio check {100 * r['success_rate_pinocchio_float64']:.2f} %), "
              f"{r['mean_ms_per_solve']:.3f} ms/solve in batches of {BATCH} (median batch {r['median_batch_ms_per_solve']:.3f}, "
              f"CPU {r['cpu_ms_per_solve']:.3f}), "
              f"one at a time {r['single_solve_ms']:.2f} ms, iterations mean {r['iterations_mean']:.1f}, "
              f"attempts mean {r['attempts_mean']:.2f}; with 32 restarts {100 * r['success_rate_32_restarts']:.2f} %; float32 floor {r['float32_floor']['pos_m_max']:.1e} m / "
              f"{r['float32_floor']['rot_rad_max']:.1e} rad; tighter: {r['success_at_tighter_tolerances']}; "
              f"kernel speedup {r['kernel_65536_configs']['speedup']:.1f}x; load {r['loadavg'][0]:.1f}", flush=True)
    out["loadavg_end"] = list(os.getloadavg())
    from jaxsoft.files import write_json_atomic

    stem = "ik" if names == ROBOTS else "ik_" + "_".join(names)
    path = write_json_atomic(out, HERE / "results" / f"{stem}.json")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
