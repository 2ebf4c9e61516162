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
from machine import write_results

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



# ---------------------------------------------------------------------------------------
# Peers, side by side in one process, on TRAC-IK's protocol: the same 2000 targets (float64
# FK of uniform in-limit configurations), seeds at mid-range, every answer re-checked by
# Pinocchio in float64 (pos <= 1e-4 m, rot <= 1e-3 rad) and within the joint limits.

PEER_ROBOTS = {"baxter_left": ("baxter_left", None, None), "panda": ("panda", "panda_link0", "panda_hand")}
PEER_TARGETS = 2000
PEER_SINGLE_CALLS = 300  # one target per call: latency (median of these)
IKPY_TARGETS = 300  # ikpy takes ~10 ms a target
BASELINE_COMMIT = "f92953f"  # "today's code" of issue 13: its jaxsoft/ik.py runs beside ours
PASSES = 3  # batched passes over the targets
LIMIT_SLACK = 1e-6  # [rad]: float32 answers clipped at float32 limits


def _kinematic_urdf(robot) -> str:
    """The robot's URDF without visual and collision elements (peers would look for the
    meshes' packages), written to a temporary file; the chain is unchanged."""
    import re
    import tempfile

    from jaxsoft.robot.urdf import urdf_text

    xml = re.sub(r"<(visual|collision)\b.*?</\1>", "", urdf_text(robot.source), flags=re.S)
    f = tempfile.NamedTemporaryFile("w", suffix=".urdf", delete=False)
    f.write(xml)
    f.close()
    return f.name


def _baseline_ik():
    """jaxsoft/ik.py at BASELINE_COMMIT as a module (None outside a git checkout)."""
    import importlib.util
    import subprocess
    import tempfile

    try:
        src = subprocess.run(["git", "show", f"{BASELINE_COMMIT}:jaxsoft/ik.py"], cwd=HERE.parent, check=True,
                             capture_output=True, text=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    path = Path(tempfile.mkdtemp()) / "ik_baseline.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("ik_baseline", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


class _Check:
    """Pinocchio float64 re-check of answers (n, q) against the float64 targets."""

    def __init__(self, robot, T64):
        from pin_reference import PinChain

        from jaxsoft.robot.urdf import pin_model_from_urdf

        self.ref = PinChain(pin_model_from_urdf(robot.source), robot.base_link, robot.tip_link)
        self.T64, self.lo, self.hi = T64, np.asarray(robot.q_min), np.asarray(robot.q_max)

    def success(self, q, idx=None):
        T_des = self.T64 if idx is None else self.T64[idx]
        q = np.asarray(q, float)
        T = np.stack([self.ref.fk(qi) for qi in q])
        pos = np.linalg.norm(T[:, :3, 3] - T_des[:, :3, 3], axis=-1)
        rot = orientation_error(T_des[:, :3, :3], T[:, :3, :3])
        within = np.all((q >= self.lo - LIMIT_SLACK) & (q <= self.hi + LIMIT_SLACK), axis=-1)
        return (pos <= 1e-4) & (rot <= 1e-3) & within


def _jax_solvers(solvers: dict, robot, T32, check, key, batch, **kw) -> dict:
    """jaxsoft solve_ik versions (ours, the baseline) batched and one target per call,
    interleaved pass by pass and call by call so that both see the same machine load."""
    n = T32.shape[0]
    out = {}
    for label, solve_ik in solvers.items():
        _, c_batch = _timed(lambda: solve_ik(robot, T32[:batch], key=key, **kw))
        _, c_single = _timed(lambda: solve_ik(robot, T32[:1], key=key, **kw))
        out[label] = {"compile_s_batch": c_batch, "compile_s_single": c_single, "passes": [], "cpu": [],
                      "single": []}
    for _ in range(PASSES):  # the median pass: one slow batch on a shared machine is noise
        for label, solve_ik in solvers.items():
            qs, secs, cpu = [], [], []
            for b in range(0, n, batch):
                res, dt = _timed(lambda: solve_ik(robot, T32[b:b + batch], key=jax.random.fold_in(key, b), **kw), cpu)
                qs.append(np.asarray(res.q))
                secs.append(dt)
            out[label]["passes"].append(sum(secs))
            out[label]["cpu"].append(sum(cpu))
            out[label]["q"] = np.concatenate(qs)
    for i in range(PEER_SINGLE_CALLS):
        for label, solve_ik in solvers.items():
            out[label]["single"].append(_timed(lambda: solve_ik(robot, T32[i:i + 1], key=key, **kw))[1])
    results = {}
    for label, o in out.items():
        ok = check.success(o["q"])
        single = np.asarray(o["single"])
        results[label] = {
            "success": float(ok.mean()), "batch": batch,
            "ms_per_solve_batched": 1e3 * float(np.median(o["passes"])) / n,
            "ms_per_solve_batched_passes": [1e3 * x / n for x in o["passes"]],
            "cpu_ms_per_solve_batched": 1e3 * float(np.median(o["cpu"])) / n,
            "single_ms_median": 1e3 * float(np.median(single)), "single_ms_mean": 1e3 * float(np.mean(single)),
            "single_ms_p90": 1e3 * float(np.percentile(single, 90)),
            "compile_s_batch": o["compile_s_batch"], "compile_s_single": o["compile_s_single"]}
        r = results[label]
        print(f"  {label}: success {100 * r['success']:.2f} %, {r['ms_per_solve_batched']:.4f} ms/solve batched, "
              f"single median {r['single_ms_median']:.3f} ms; load {os.getloadavg()[0]:.1f}", file=sys.stderr,
              flush=True)
    return results


def _rtb_ik_lm(robot, urdf, T64, check, mid):
    import roboticstoolbox as rtb

    ets = rtb.Robot.URDF(urdf).ets(start=robot.base_link, end=robot.tip_link)
    k = 0
    for e in ets:  # number the chain's joints 0..n-1 (they keep the whole robot's indices)
        if e.isjoint:
            e.jindex, k = k, k + 1
    ets = rtb.ETS(list(ets))
    # tol bounds E = 0.5 |e|^2: 1e-9 keeps |e| <= 4.5e-5 (m, rad), inside both tolerances
    qs, secs = [], []
    for T in T64:
        t = time.perf_counter()
        sol = ets.ik_LM(T, q0=mid, tol=1e-9)
        secs.append(time.perf_counter() - t)
        qs.append(sol.q)
    ok = check.success(np.stack(qs))
    return {"success": float(ok.mean()), "ms_per_solve": 1e3 * float(np.mean(secs)),
            "single_ms_median": 1e3 * float(np.median(secs)), "settings": "ik_LM(q0=mid, tol=1e-9), defaults"}


def _pytorch_kinematics(robot, urdf, T64, check, mid):
    import pytorch_kinematics as pk
    import torch

    torch.set_num_threads(1)  # as the others: on a shared 2-core machine more threads only spin
    chain = pk.build_serial_chain_from_urdf(open(urdf, "rb").read(), robot.tip_link, robot.base_link)
    chain = chain.to(dtype=torch.float32)
    lim = torch.tensor(np.stack([robot.q_min, robot.q_max], -1), dtype=torch.float32)
    rng = np.random.default_rng(0)
    retry = np.concatenate([mid[None], rng.uniform(*robot.sampling_limits(), (15, robot.n_joints))])
    ik = pk.PseudoInverseIK(chain, retry_configs=torch.tensor(retry, dtype=torch.float32), joint_limits=lim,
                            early_stopping_any_converged=True, pos_tolerance=1e-4, rot_tolerance=1e-3)
    target = pk.Transform3d(matrix=torch.tensor(T64, dtype=torch.float32))
    ik.solve(pk.Transform3d(matrix=torch.tensor(T64[:8], dtype=torch.float32)))  # warm up
    t = time.perf_counter()
    sol = ik.solve(target)
    dt = time.perf_counter() - t
    conv = sol.converged.numpy()
    err = np.where(conv, 0.0, (sol.err_pos + sol.err_rot).numpy())
    best = np.argmin(err, axis=1)
    q = sol.solutions.numpy()[np.arange(len(T64)), best]
    ok = check.success(q)
    return {"success": float(ok.mean()), "ms_per_solve": 1e3 * dt / len(T64), "torch": torch.__version__,
            "threads": torch.get_num_threads(),
            "settings": "PseudoInverseIK defaults, 16 retries (mid-range + 15 uniform), early stop, one batch"}


def _ikpy(robot, urdf, T64, check, mid):
    import warnings

    import ikpy.chain

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        elements = _chain_elements(urdf, robot)
        links = ikpy.chain.Chain.from_urdf_file(urdf, base_elements=elements).links
        names = [link.name for link in links]
        links = links[:names.index(elements[-2]) + 1]  # ikpy goes on past the tip link
        names = names[:len(links)]
        chain = ikpy.chain.Chain(links, active_links_mask=[name in robot.joint_names for name in names])
    idx = [names.index(j) for j in robot.joint_names]
    q_full = np.zeros(len(names))
    q_full[idx] = mid
    qs, secs = [], []
    n = min(IKPY_TARGETS, len(T64))
    for T in T64[:n]:
        t = time.perf_counter()
        sol = chain.inverse_kinematics_frame(T, initial_position=q_full, orientation_mode="all")
        secs.append(time.perf_counter() - t)
        qs.append(np.asarray(sol)[idx])
    ok = check.success(np.stack(qs), np.arange(n))
    return {"success": float(ok.mean()), "ms_per_solve": 1e3 * float(np.mean(secs)), "n_targets": n,
            "settings": "inverse_kinematics_frame(orientation_mode='all'), mid-range start"}


def _chain_elements(urdf, robot) -> list[str]:
    """ikpy's base_elements: link, joint, link, ... from the base link to the tip link."""
    import xml.etree.ElementTree as ET

    joints = {j.find("child").get("link"): (j.get("name"), j.find("parent").get("link"))
              for j in ET.parse(urdf).getroot().findall("joint")}  # not those inside transmissions
    path, link = [robot.tip_link], robot.tip_link
    while link != robot.base_link:
        joint, link = joints[link]
        path += [joint, link]
    return path[::-1]


PEERS = {"roboticstoolbox_ik_LM": _rtb_ik_lm, "pytorch_kinematics": _pytorch_kinematics, "ikpy": _ikpy}


def bench_peers(label: str, n_targets: int = PEER_TARGETS, n_restarts: int = 32) -> dict:
    import jaxsoft
    from jaxsoft.ik import solve_ik

    name, base, tip = PEER_ROBOTS[label]
    robot = jaxsoft.load_robot(name, base, tip) if base else jaxsoft.load_robot(name)
    rng = np.random.default_rng(2015)
    q_true = rng.uniform(*robot.sampling_limits(), size=(n_targets, robot.n_joints))
    check = _Check(robot, None)
    T64 = np.stack([check.ref.fk(q) for q in q_true])
    check.T64 = T64
    T32 = T64.astype(np.float32)
    mid = 0.5 * np.add(*robot.sampling_limits())
    urdf = _kinematic_urdf(robot)
    out = {"robot": label, "chain": f"{robot.base_link} -> {robot.tip_link}", "n_targets": n_targets, "solvers": {}}
    key = jax.random.PRNGKey(0)
    sv = out["solvers"]
    batch = min(BATCH, n_targets)
    solvers = {"jaxsoft": solve_ik}
    base_ik = _baseline_ik()
    if base_ik is not None:
        solvers["jaxsoft_before"] = base_ik.solve_ik
    sv.update(_jax_solvers(solvers, robot, T32, check, key, batch, n_restarts=n_restarts))
    sv["jaxsoft"]["n_restarts"] = n_restarts
    if "jaxsoft_before" in sv:
        sv["jaxsoft_before"].update(commit=BASELINE_COMMIT, n_restarts=n_restarts)
    for peer, fn in PEERS.items():
        try:
            sv[peer] = fn(robot, urdf, T64, check, mid)
        except ImportError as e:
            sv[peer] = {"skipped": f"not installed ({e.name}): pip install -e '.[bench]'"}
        print(f"  {peer}: {sv[peer]}; load {os.getloadavg()[0]:.1f}", file=sys.stderr, flush=True)
        sv[peer]["loadavg"] = os.getloadavg()[0]
    ours, lm = sv["jaxsoft"], sv.get("roboticstoolbox_ik_LM", {})
    if "success" in lm:
        out["vs_ik_LM"] = {"success_ours_minus_ik_LM": ours["success"] - lm["success"],
                           "batched_speedup": lm["ms_per_solve"] / ours["ms_per_solve_batched"],
                           "single_call_ms_ours": ours["single_ms_median"],
                           "single_call_ms_ik_LM": lm["single_ms_median"]}
    if "jaxsoft_before" in sv:
        b = sv["jaxsoft_before"]
        out["vs_before"] = {"batched_speedup": b["ms_per_solve_batched"] / ours["ms_per_solve_batched"],
                            "single_speedup": b["single_ms_median"] / ours["single_ms_median"]}
    return out

def main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--parts", default="protocol,peers", help="comma-separated: protocol (shipped robots, "
                    f"{N_POSES} poses), peers (TRAC-IK protocol beside other solvers)")
    ap.add_argument("--peer-targets", type=int, default=PEER_TARGETS)
    ap.add_argument("--peer-robots", default=",".join(PEER_ROBOTS))
    ap.add_argument("--restarts", type=int, default=32, help="our n_restarts in the peers section")
    args = ap.parse_args(argv)
    parts = set(args.parts.split(","))
    out = {"benchmark": "ik", "protocol": "TRAC-IK: FK of random in-limit configurations, mid-range seed, "
                                          "success pos <= 1e-4 m and rot <= 1e-3 rad",
           "reference": {"trac_ik_baxter_success": 0.9962, "trac_ik_baxter_mean_ms": 0.43},
           "targets": {"success": 0.995, "mean_ms_per_solve_batch_1000": 0.2,
                       "peers": "success >= ik_LM's on both robots, >= 2x faster per solve batched, "
                                "one target per call <= 0.2 ms"},
           "machine": {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
                       "cpus": os.cpu_count(), "jax": jax.__version__, "device": str(jax.devices()[0])},
           "loadavg_start": list(os.getloadavg()), "robots": []}
    if "protocol" in parts:
        for name in ROBOTS:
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
    if "peers" in parts:
        out["peers"] = []
        for label in args.peer_robots.split(","):
            r = bench_peers(label, args.peer_targets, args.restarts)
            r["loadavg"] = list(os.getloadavg())
            out["peers"].append(r)
            print(f"{label} ({r['n_targets']} targets, load {r['loadavg'][0]:.1f}):", flush=True)
            for k, v in r["solvers"].items():
                if "skipped" in v:
                    print(f"  {k:<24} {v['skipped']}")
                    continue
                ms = v.get("ms_per_solve_batched", v.get("ms_per_solve"))
                single = v.get("single_ms_median")
                print(f"  {k:<24} success {100 * v['success']:6.2f} %  {ms:8.4f} ms/solve"
                      + (f"  single call {single:.3f} ms" if single is not None else ""), flush=True)
            for k in ("vs_ik_LM", "vs_before"):
                if k in r:
                    print(f"  {k}: {r[k]}", flush=True)
    out["loadavg_end"] = list(os.getloadavg())
    write_results(out, HERE / "results" / "ik.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
