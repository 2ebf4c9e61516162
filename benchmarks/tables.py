"""Workspace-table benchmark (issue 3): build rate, memory, load time, and the baselines.

Prints and writes benchmarks/results/tables.json with, measured in this run:
- Kaa's default table (Table 4.1: 6 joints, +-90 deg, 10 deg steps, 19^6 = 47 M
  configurations): configurations per second for the whole pipeline (FK, Jacobian,
  manipulability, gravity torques, payload, binning, scatter), cold (incl. compile and
  buffer set-up) and warm, and peak resident memory, each build in its own process;
- the straightforward alternatives on the same machine: a Python loop over Pinocchio calls
  (forwardKinematics, frame Jacobian, computeGeneralizedGravity, then w, F_max and the
  bin in NumPy) on a sample of the grid, and the direct JAX pipeline (a vmap of the
  per-configuration chain) on a 10^6 grid, with the ratios;
- Baxter's default table (a product design of Sobol points), and the rate of Baxter's
  factorized grid build (20 deg grid), from which the full 10 deg grid's time follows;
- coverage of the product design vs an i.i.d. Sobol sample of the same size;
- loading the saved Kaa table (fresh process, median of 3);
- whether Baxter's tip lies on its last joint axis (the "last-joint trick" premise).
Timings on shared machines are noisy: the load average is printed next to each figure.
Run: .venv/bin/python benchmarks/tables.py [--quick]
"""

from __future__ import annotations

import json
import math
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from machine import machine_info, loadavg, write_results

HERE = Path(__file__).resolve().parent
OUT = HERE / "results" / "tables.json"


def peak_rss_mb() -> float:
    """This process's peak resident memory: VmHWM, which (unlike ru_maxrss) starts afresh at
    exec instead of inheriting the parent's high-water mark."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


# ----------------------------------------------------------------- child: one build, own RSS


def child_build(name: str, spec_json: str | None, warm: bool, save: str | None) -> dict:
    import jax

    import jaxsoft
    from jaxsoft.tables import TableSpec, build_table, default_spec, save_table

    robot = jaxsoft.load_robot(name)
    spec = TableSpec.from_dict(json.loads(spec_json)) if spec_json else default_spec(name)
    out = {"robot": name, "sampling": spec.sampling, "configurations": spec.n_configurations(robot),
           "bins": spec.size, "loadavg_before": loadavg()}

    def timed_build():
        t0 = time.perf_counter()
        table = build_table(robot, spec, progress=False)
        jax.block_until_ready(table.w_max)
        return table, time.perf_counter() - t0

    table, out["cold_s"] = timed_build()
    out["bins_reached"] = table.n_reached
    if warm:
        del table  # free the cold build's table: the peak RSS is of one table
        table, out["warm_s"] = timed_build()
    if save:
        save_table(table, save)
    out["peak_rss_mb"] = peak_rss_mb()
    out["loadavg_after"] = loadavg()
    return out


def child_load(path: str) -> dict:
    import jax

    from jaxsoft.tables import load_table

    jax.numpy.zeros(1).block_until_ready()  # JAX start-up is not part of loading
    t0 = time.perf_counter()
    table = load_table(path)
    jax.block_until_ready(table.w_max)
    return {"load_s": time.perf_counter() - t0, "loadavg": loadavg()}


def in_child(*args) -> dict:
    env = dict(os.environ, JAX_PLATFORMS=os.environ.get("JAX_PLATFORMS", ""))
    res = subprocess.run([sys.executable, __file__, "--child", *args], capture_output=True, text=True, env=env)
    if res.returncode:
        raise RuntimeError(f"child {args} failed:\n{res.stderr[-3000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


# ------------------------------------------------------------------------------ baselines


def pinocchio_loop(name: str, n: int) -> dict:
    """The straightforward alternative: one Python iteration per configuration."""
    import numpy as np
    import pinocchio as pin

    import jaxsoft
    from jaxsoft.robot.registry import robot_urdf, shipped_robots
    from jaxsoft.robot.urdf import pin_model_from_urdf, reduced_chain_model
    from jaxsoft.tables import default_spec

    robot = jaxsoft.load_robot(name)
    spec = default_spec(name)
    model = pin_model_from_urdf(name, xml=robot_urdf(name)) if name in shipped_robots() else pin_model_from_urdf(name)
    red = reduced_chain_model(model, robot.base_link, robot.tip_link, name)
    data = red.createData()
    fb, ft = red.getFrameId(robot.base_link), red.getFrameId(robot.tip_link)
    pin.framesForwardKinematics(red, data, pin.neutral(red))
    oMb = data.oMf[fb].copy()
    Rb = oMb.rotation.T
    red.gravity.linear = oMb.rotation @ np.array([0.0, 0.0, -9.81])
    axes = spec.joint_grid(robot.q_min, robot.q_max)
    rng = np.random.default_rng(0)
    qs = np.stack([a[rng.integers(0, len(a), n)] for a in axes], -1)
    tau_max = np.asarray(robot.tau_max)
    lower, d, dr, shape = np.array(spec.lower), np.array(spec.d_xyz), spec.d_rot, spec.shape
    table = {}
    t0 = time.perf_counter()
    for q in qs:
        pin.forwardKinematics(red, data, q)
        pin.updateFramePlacements(red, data)
        T = oMb.inverse() * data.oMf[ft]
        J = pin.computeFrameJacobian(red, data, q, ft, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        J = np.vstack([Rb @ J[:3], Rb @ J[3:]])
        tau_g = pin.computeGeneralizedGravity(red, data, q)
        w = math.sqrt(max(np.linalg.det(J @ J.T), 0.0))
        tau_1 = np.abs(J[2])
        margin = tau_max - np.abs(tau_g)
        f = 0.0 if (margin < 0).any() else float(np.min(np.where(tau_1 > 1e-9, margin / np.maximum(tau_1, 1e-12), np.inf)))
        r = pin.log3(T.rotation)
        idx = np.floor(np.concatenate([(T.translation - lower) / d, (r + math.pi) / dr]) + 0.5).astype(int)
        idx[3:] %= shape[3]
        if np.all((idx[:3] >= 0) & (idx[:3] < shape[:3])):
            key = tuple(idx)
            if key not in table or w > table[key][0]:
                table[key] = (w, f)
    dt = time.perf_counter() - t0
    return {"robot": name, "configurations": n, "seconds": dt, "configs_per_s": n / dt, "loadavg": loadavg()}


def direct_vs_factorized(quick: bool) -> dict:
    """The direct JAX pipeline and the factorized one on the same 20 deg Kaa grid (1 M)."""
    import jax

    import jaxsoft
    from jaxsoft.tables import TableSpec, default_spec
    from jaxsoft.tables.build import build_table_direct, build_table_factorized

    robot = jaxsoft.load_robot("kaa")
    spec = TableSpec(**{**default_spec("kaa").to_dict(), "dq": math.radians(30 if quick else 20)})
    out = {"spec_dq_deg": math.degrees(spec.dq), "configurations": spec.n_configurations(robot)}
    for label, fn in (("direct", build_table_direct), ("factorized", build_table_factorized)):
        fn(robot, spec, progress=False)  # compile
        t0 = time.perf_counter()
        t = fn(robot, spec, progress=False)
        jax.block_until_ready(t.w_max)
        out[f"{label}_warm_s"] = time.perf_counter() - t0
        out[f"{label}_configs_per_s"] = out["configurations"] / out[f"{label}_warm_s"]
        out[f"{label}_reached"] = t.n_reached
    out["ratio_factorized_over_direct"] = out["factorized_configs_per_s"] / out["direct_configs_per_s"]
    out["loadavg"] = loadavg()
    return out


def coverage(n: int) -> dict:
    """Bins reached by n configurations of the product design vs n i.i.d. Sobol ones (Baxter)."""
    import jaxsoft
    from jaxsoft.tables import TableSpec, build_table, default_spec

    robot = jaxsoft.load_robot("baxter_left")
    base = default_spec("baxter_left").to_dict()
    out = {"samples": n}
    for mode in ("product", "sobol"):
        t0 = time.perf_counter()
        t = build_table(robot, TableSpec(**{**base, "sampling": mode, "n_samples": n}), progress=False)
        out[f"{mode}_reached"] = t.n_reached
        out[f"{mode}_s"] = time.perf_counter() - t0
    out["loadavg"] = loadavg()
    return out


def baxter_tip_on_last_axis() -> dict:
    import numpy as np

    import jaxsoft

    b = jaxsoft.load_robot("baxter_left")
    p = np.asarray(b.T_last_tip)[:3, 3]
    a = np.asarray(b.axis)[-1]
    com = np.asarray(b.com)[-1]
    off_tip = float(np.linalg.norm(p - a * (p @ a)))
    off_com = float(np.linalg.norm(com - a * (com @ a)))
    return {"tip_offset_from_last_axis_m": off_tip, "last_body_com_offset_from_axis_m": off_com,
            "last_body_mass_kg": float(np.asarray(b.mass)[-1]),
            "max_gravity_torque_change_from_last_joint_nm": float(np.asarray(b.mass)[-1] * 9.81 * off_com),
            "note": "the build does not rely on it: the last joint is part of every factorized suffix"}


# ----------------------------------------------------------------------------------- main


def with_rates(build: dict, *runs: str) -> dict:
    """``build`` (a child's result) with ``RUN_configs_per_s`` for each of ``runs`` (cold, warm)."""
    for run in runs:
        build[f"{run}_configs_per_s"] = build["configurations"] / build[f"{run}_s"]
    return build


def record(res: dict, key: str, value: dict, line: str) -> None:
    """``res[key] = value``, and ``line`` printed at once (the whole run takes minutes)."""
    res[key] = value
    print(line, flush=True)


def main(argv) -> int:
    if argv and argv[0] == "--child":
        kind = argv[1]
        if kind == "build":
            res = child_build(argv[2], argv[3] or None, argv[4] == "warm", argv[5] or None)
        else:
            res = child_load(argv[2])
        print(json.dumps(res))
        return 0
    quick = "--quick" in argv
    import jaxsoft  # noqa: F401
    from jaxsoft.tables import TableSpec, default_spec

    res = {"machine": machine_info()}
    print(f"machine: {res['machine']}", flush=True)
    tmp = Path(tempfile.mkdtemp(prefix="jaxsoft-bench-"))
    kaa_file = str(tmp / "kaa.jxtable")

    kaa = with_rates(in_child("build", "kaa", "", "warm", kaa_file), "cold", "warm")
    record(res, "kaa_default", kaa,
           f"kaa default table: {kaa['configurations']:,} configurations, cold {kaa['cold_s']:.1f} s "
           f"({kaa['cold_configs_per_s'] / 1e6:.2f} M/s), warm {kaa['warm_s']:.1f} s "
           f"({kaa['warm_configs_per_s'] / 1e6:.2f} M/s), peak RSS {kaa['peak_rss_mb']:.0f} MB, "
           f"{kaa['bins_reached']:,} bins reached; load {kaa['loadavg_before']} -> {kaa['loadavg_after']}")

    loads = [in_child("load", kaa_file) for _ in range(3)]
    file_mb = os.path.getsize(kaa_file) / 1e6
    shutil.rmtree(tmp, ignore_errors=True)
    kl = {"runs_s": [x["load_s"] for x in loads], "median_s": sorted(x["load_s"] for x in loads)[1],
          "file_mb": file_mb, "loadavg": loads[-1]["loadavg"]}
    record(res, "kaa_load", kl, f"load saved kaa table ({kl['file_mb']:.0f} MB): median {kl['median_s']:.2f} s "
                                f"of {['%.2f' % x for x in kl['runs_s']]}; load {loads[-1]['loadavg']}")

    pin_n = 500 if quick else 3000
    pl = pinocchio_loop("kaa", pin_n)
    pl["ratio_table_warm_over_loop"] = kaa["warm_configs_per_s"] / pl["configs_per_s"]
    pl["ratio_table_cold_over_loop"] = kaa["cold_configs_per_s"] / pl["configs_per_s"]
    record(res, "pinocchio_loop", pl,
           f"Python loop over Pinocchio (kaa, {pin_n} grid configurations): {pl['configs_per_s']:,.0f} configs/s; "
           f"table build is {pl['ratio_table_cold_over_loop']:.0f}x (cold) / {pl['ratio_table_warm_over_loop']:.0f}x "
           f"(warm) faster; load {pl['loadavg']}")

    dv = direct_vs_factorized(quick)
    record(res, "direct_vs_factorized", dv,
           f"kaa {dv['spec_dq_deg']:g} deg grid ({dv['configurations']:,}): direct JAX pipeline "
           f"{dv['direct_configs_per_s'] / 1e6:.2f} M/s, factorized {dv['factorized_configs_per_s'] / 1e6:.2f} M/s "
           f"({dv['ratio_factorized_over_direct']:.1f}x); load {dv['loadavg']}")

    bax = with_rates(in_child("build", "baxter_left", "", "cold", ""), "cold")
    record(res, "baxter_default", bax,
           f"baxter default table ({bax['sampling']}, {bax['configurations']:,} configurations): cold "
           f"{bax['cold_s']:.1f} s ({bax['cold_configs_per_s'] / 1e6:.2f} M/s), peak RSS {bax['peak_rss_mb']:.0f} MB, "
           f"{bax['bins_reached']:,} bins reached; load {bax['loadavg_after']}")
    res["kaa_plus_baxter_default_build_s"] = kaa["cold_s"] + bax["cold_s"]

    import jaxsoft as js

    baxter = js.load_robot("baxter_left")
    full = TableSpec(**{**default_spec("baxter_left").to_dict(), "sampling": "grid", "n_samples": 0})
    coarse = TableSpec(**{**full.to_dict(), "dq": math.radians(40 if quick else 20)})
    bg = with_rates(in_child("build", "baxter_left", json.dumps(coarse.to_dict()), "cold", ""), "cold")
    n_full = full.n_configurations(baxter)
    bg["full_10deg_configurations"] = n_full
    bg["full_10deg_estimated_s"] = n_full / bg["cold_configs_per_s"]
    record(res, "baxter_grid", bg,
           f"baxter {math.degrees(coarse.dq):g} deg grid ({bg['configurations']:,}): {bg['cold_s']:.1f} s "
           f"({bg['cold_configs_per_s'] / 1e6:.2f} M/s, peak RSS {bg['peak_rss_mb']:.0f} MB); the full 10 deg grid "
           f"({n_full:,}) would take ~{bg['full_10deg_estimated_s'] / 60:.0f} min here")

    cov = coverage(200_000 if quick else 2_000_000)
    record(res, "coverage", cov,
           f"coverage, baxter, {cov['samples']:,} configurations: product design {cov['product_reached']:,} bins "
           f"({cov['product_s']:.1f} s), i.i.d. Sobol {cov['sobol_reached']:,} bins ({cov['sobol_s']:.1f} s)")

    ax = baxter_tip_on_last_axis()
    record(res, "baxter_last_axis", ax,
           f"baxter tip {ax['tip_offset_from_last_axis_m']:.1e} m from the last axis; last body's "
           f"centre of mass {ax['last_body_com_offset_from_axis_m'] * 1e3:.1f} mm off it")
    res["targets"] = {
        "kaa_cold_ge_3M_per_s": kaa["cold_configs_per_s"] >= 3e6,
        "ratio_vs_pinocchio_ge_75": pl["ratio_table_cold_over_loop"] >= 75,
        "peak_rss_lt_2GB": max(kaa["peak_rss_mb"], bax["peak_rss_mb"]) < 2048,
        "kaa_load_lt_1s": res["kaa_load"]["median_s"] < 1.0,
    }
    res["machine"]["loadavg_end"] = loadavg()
    print(f"targets: {res['targets']}")
    write_results(res, OUT, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
