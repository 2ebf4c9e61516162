"""Placement benchmark (issue 4): GA run times of thesis experiments 1, 4 and 6, the
largest population in 4 GB, and quality over 10 seeds on experiment 1.

Tables are loaded from the cache (built first if missing; that time is reported apart).
For each experiment: population 3000, 200 generations, compile and optimise timed apart;
also the folded objective's scoring rate against the obvious alternative (Algorithm 5
evaluated per pose with its 26 neighbour gathers, no folding), measured in the same
process, and the GA with its population sharded over two CPU host devices against one.
The GA in chunks of generations (with progress events) is timed against one call.
Writes benchmarks/results/placement.json. ``--quick`` runs a reduced version,
``--ga-only`` only experiment 1's timings (printed, nothing written).
"""

from __future__ import annotations

import os

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=2")

import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from machine import machine_info, write_results

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "results" / "placement.json"
TARGETS_S = {"exp1_kaa_baxter": 5.0, "exp4_four_kaa": 10.0, "exp6_workspace": 60.0}


def load(name: str):
    from jaxsoft.placement.config import load_task

    return load_task(ROOT / "configs" / f"{name}.toml")


def unfolded_scores(obj, folded_tables, raw, x, weight, penalty):
    """The obvious alternative: Algorithm 5 per pose and arm straight from the table arrays
    (centre bin, then 6 face / 12 edge / 8 corner neighbour gathers), no folding."""
    import jax.numpy as jnp

    from jaxsoft.placement.objective import pose_bins_of_designs
    from jaxsoft.tables import CORNER, EDGE, FACE, neighbour_bins

    flat, inside = pose_bins_of_designs(obj, x)
    total = 0.0
    for i, t in enumerate(obj.table_of_arm):
        reached, w, f = raw[t]
        fl = flat[..., i]
        ok_c = reached[fl] & (f[fl] > weight)
        val = jnp.where(ok_c, w[fl], penalty)
        nb = neighbour_bins(obj.specs[i], fl)
        ok = reached[nb] & (f[nb] > weight)
        wn = jnp.where(ok, w[nb], 0.0)
        ring_val = jnp.full(fl.shape, penalty)
        for ring, factor in ((CORNER, 0.25), (EDGE, 0.5), (FACE, 0.75)):
            c = ok[..., ring].sum(-1)
            ring_val = jnp.where(c > 0, factor * wn[..., ring].sum(-1) / jnp.maximum(c, 1), ring_val)
        val = jnp.where(reached[fl], val, ring_val)
        total = total + jnp.where(inside[..., i], val, penalty).sum(-1)
    return total


def time_call(f, *args, n=3):
    import jax

    jax.block_until_ready(f(*args))
    t0 = time.perf_counter()
    for _ in range(n):
        jax.block_until_ready(f(*args))
    return (time.perf_counter() - t0) / n


def bench_experiment(name: str, tables: dict, population: int, generations: int, mesh_compare: bool) -> dict:
    import jax
    import jax.numpy as jnp

    from jaxsoft.placement.ga import population_mesh
    from jaxsoft.placement.objective import score_population, weight_per_arm
    from jaxsoft.placement.pipeline import arm_table_key, build_objective, place

    task = load(name).with_settings(population=population, generations=generations)
    res = place(task, tables=tables, ik_check=False)
    out = {"population": population, "generations": generations, "n_poses": task.n_poses, "n_arms": task.n_arms,
           "n_free": task.n_free, "best_score": res.score, "max_score": task.n_poses * task.n_arms,
           "feasible": res.feasible, "timings_s": res.timings, "loadavg": list(os.getloadavg()),
           "target_optimize_s": TARGETS_S.get(name),
           "bases": [{"arm": a.name, "xyz": v[:3].tolist(), "euler_xzx_deg": np.degrees(v[3:]).tolist()}
                     for a, v in zip(task.arms, res.base_vars)]}
    out["meets_target"] = out["target_optimize_s"] is None or res.timings["optimize_s"] <= out["target_optimize_s"]
    print(f"{name}: optimize {res.timings['optimize_s']:.2f} s (target {TARGETS_S.get(name)} s), compile "
          f"{res.timings['compile_s']:.1f} s, fold {res.timings['fold_s']:.1f} s, score {res.score:.2f} / "
          f"{out['max_score']}, load {os.getloadavg()[0]:.1f}", flush=True)

    # Scoring rate: folded (one gather) vs unfolded (27 gathers + neighbour rule), same designs.
    obj, folded, lo, hi, _ = build_objective(task, tables)
    keys = list(dict.fromkeys(arm_table_key(a) for a in task.arms))
    raw = [(jnp.asarray(tables[k].reached), jnp.asarray(tables[k].w_max * folded[j].w_scale),
            jnp.asarray(tables[k].payload_at_w)) for j, k in enumerate(keys)]
    P = min(population, 3000)
    x = jax.random.uniform(jax.random.key(1), (P, len(lo)), jnp.float32, jnp.asarray(lo, jnp.float32),
                           jnp.asarray(hi, jnp.float32))
    weight = weight_per_arm(task.object_mass_kg, task.n_arms)
    t_fold = time_call(jax.jit(lambda o, x: score_population(o, x)[0]), obj, x)
    xs = x[:256]
    t_unf = time_call(jax.jit(lambda o, r, x: unfolded_scores(o, None, r, x, weight, task.settings.penalty)),
                      obj, raw, xs) * (P / 256)
    evals = P * task.n_poses * task.n_arms
    out["scoring"] = {"designs": P, "folded_s": t_fold, "unfolded_s": t_unf, "speedup": t_unf / t_fold,
                      "folded_pose_evals_per_s": evals / t_fold, "loadavg": list(os.getloadavg())}
    print(f"  scoring {P} designs: folded {t_fold * 1e3:.1f} ms, unfolded {t_unf * 1e3:.1f} ms "
          f"({t_unf / t_fold:.1f}x), {evals / t_fold / 1e6:.0f} M pose-evals/s", flush=True)

    # The GA in chunks of generations (progress and cancel points) against one call, same
    # process, alternating; the results must be identical.
    from jaxsoft.placement.pipeline import GA_CHUNK

    runs = {"one_call": [], f"chunks_of_{GA_CHUNK}": []}
    for _ in range(3):
        for label, c in (("one_call", None), (f"chunks_of_{GA_CHUNK}", GA_CHUNK)):
            r = place(task, tables=tables, ik_check=False, chunk_generations=c,
                      progress=(lambda e: None) if c else None)
            assert r.score == res.score and np.array_equal(r.best_x, res.best_x), "chunked GA differs"
            runs[label].append(r.timings["optimize_s"])
    out["chunked_ga"] = {"optimize_s": runs, "min_ratio_chunked_vs_one_call":
                         min(runs[f"chunks_of_{GA_CHUNK}"]) / min(runs["one_call"]), "loadavg": list(os.getloadavg())}
    print(f"  GA in chunks of {GA_CHUNK} generations: optimize min {min(runs[f'chunks_of_{GA_CHUNK}']):.2f} s vs "
          f"{min(runs['one_call']):.2f} s in one call (same result)", flush=True)

    if mesh_compare and len(jax.devices()) >= 2:
        mesh = population_mesh(jax.devices()[:2])
        r2 = place(task, tables=tables, mesh=mesh, ik_check=False)
        out["sharded_2_cpu_devices"] = {"optimize_s": r2.timings["optimize_s"], "compile_s": r2.timings["compile_s"],
                                        "best_score": r2.score,
                                        "ratio_vs_one_device": r2.timings["optimize_s"] / res.timings["optimize_s"],
                                        "loadavg": list(os.getloadavg())}
        print(f"  sharded over 2 CPU devices: optimize {r2.timings['optimize_s']:.2f} s "
              f"({out['sharded_2_cpu_devices']['ratio_vs_one_device']:.2f}x of one device)", flush=True)
    return out


def quality(tables: dict, seeds: int, generations: int) -> dict:
    from jaxsoft.placement.pipeline import place

    out = {}
    for pop in (3000, 30):
        runs = []
        for seed in range(seeds):
            task = load("exp1_kaa_baxter").with_settings(population=pop, generations=generations, seed=seed)
            r = place(task, tables=tables, ik_check=False)
            runs.append({"seed": seed, "score": r.score, "optimize_s": r.timings["optimize_s"],
                         "base_vars": r.base_vars.tolist()})
        scores = np.array([r["score"] for r in runs])
        bv = np.array([r["base_vars"] for r in runs])  # (seeds, A, 6)
        yaw = np.degrees(bv[..., 4])
        yaw_spread = np.degrees(np.abs(np.angle(np.exp(1j * np.radians(yaw - yaw[:1])))).max(0))
        out[f"population_{pop}"] = {
            "best_score_median": float(np.median(scores)), "best_score_min": float(scores.min()),
            "best_score_max": float(scores.max()), "best_score_std": float(scores.std()),
            "xyz_std_m": bv[..., :3].std(0).tolist(), "yaw_max_dev_from_seed0_deg": yaw_spread.tolist(),
            "runs": runs, "loadavg": list(os.getloadavg())}
        print(f"quality exp1, population {pop}, {seeds} seeds: best score median {np.median(scores):.2f} "
              f"(min {scores.min():.2f}, max {scores.max():.2f}); base xyz std "
              f"{np.round(bv[..., :3].std(0), 3).tolist()} m", flush=True)
    out["population_3000_beats_30_on_median"] = (out["population_3000"]["best_score_median"]
                                                 > out["population_30"]["best_score_median"])
    return out


MEM_CHILD = r"""
import os, sys, resource, time
os.environ["XLA_FLAGS"] = ""
import jax, jax.numpy as jnp
from jaxsoft.placement.config import load_task
from jaxsoft.placement.pipeline import place
task = load_task(sys.argv[1]).with_settings(population=int(sys.argv[2]), generations=int(sys.argv[3]))
r = place(task, ik_check=False)
print("RESULT", resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024, r.timings["optimize_s"], r.score)
"""


def memory(populations, generations: int) -> dict:
    rows = []
    for P in populations:
        proc = subprocess.run([sys.executable, "-c", MEM_CHILD, str(ROOT / "configs" / "exp1_kaa_baxter.toml"),
                               str(P), str(generations)], capture_output=True, text=True)
        line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT")]
        if proc.returncode or not line:
            rows.append({"population": P, "ok": False, "error": proc.stderr.strip().splitlines()[-1:]})
            print(f"memory: population {P}: failed ({proc.stderr.strip().splitlines()[-1:]})", flush=True)
            continue
        _, rss, t_opt, score = line[0].split()
        rows.append({"population": P, "ok": True, "peak_rss_bytes": int(rss), "optimize_s": float(t_opt),
                     "generations": generations, "best_score": float(score), "loadavg": list(os.getloadavg())})
        print(f"memory: population {P}: peak RSS {int(rss) / 2**30:.2f} GiB (tables included), "
              f"{generations} generations in {float(t_opt):.1f} s", flush=True)
    fits = [r["population"] for r in rows if r["ok"] and r["peak_rss_bytes"] <= 4 * 2**30]
    return {"runs": rows, "largest_tested_within_4GiB": max(fits) if fits else None,
            "note": "peak RSS of the whole process: JAX runtime, both tables as loaded and folded, GA state"}


def main(argv) -> int:
    quick = "--quick" in argv
    ga_only = "--ga-only" in argv  # exp. 1's GA part only (timings, scoring, chunked GA); writes nothing
    import jax

    from jaxsoft.cli.progress_view import ProgressPrinter
    from jaxsoft.placement.pipeline import load_arm_tables

    print_progress = ProgressPrinter("benchmarks/placement")
    t0 = time.perf_counter()
    tables = {}
    for name in ("exp1_kaa_baxter",) if ga_only else ("exp1_kaa_baxter", "exp4_four_kaa", "exp6_workspace"):
        tables, _ = load_arm_tables(load(name), tables=tables, progress=print_progress)
    t_tables = time.perf_counter() - t0
    print(f"tables ready in {t_tables:.1f} s (from the cache or built)", flush=True)
    gens = 20 if quick else 200
    out = {"machine": machine_info(), "quick": quick, "tables_s": t_tables, "experiments": {}}
    if ga_only:
        print(json.dumps(bench_experiment("exp1_kaa_baxter", tables, 3000, gens, mesh_compare=False), indent=1))
        return 0
    for name in ("exp1_kaa_baxter", "exp4_four_kaa", "exp6_workspace"):
        out["experiments"][name] = bench_experiment(name, tables, 3000, gens, mesh_compare=True)
    out["quality"] = quality(tables, seeds=3 if quick else 10, generations=gens)
    del tables
    out["memory"] = memory([100_000] if quick else [100_000, 1_000_000, 3_000_000], generations=3)
    out["loadavg_end"] = list(os.getloadavg())
    write_results(out, RESULTS)
    _ = jax
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
