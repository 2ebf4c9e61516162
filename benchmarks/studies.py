"""Batch-study benchmark (issue 15): N runs of thesis experiment 1 (population 3000, 200
generations, seeds 0..N-1, no IK check) three ways, each as the command a user types:

- ``jaxsoft study run`` on the local executor: one process; tables read once, the GA
  compiled once, N runs;
- N separate ``jaxsoft place`` processes (the obvious alternative: each pays Python and JAX
  start-up, the tables, the fold and a compile, the compile from JAX's persistent cache
  after the first, as the CLI sets it up); only ``--separate`` of them are run and the
  total is extrapolated from their median (said so in the results);
- ``jaxsoft study run --executor ray --workers 2``: a local Ray with 2 workers.

All read the tables from the user's table cache (built first if missing, timed apart) and
each starts with an empty compilation cache. Results: benchmarks/results/studies.json.

    python benchmarks/studies.py [--runs 100] [--separate 5] [--no-ray] [--ray-runs N]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from machine import machine_info

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "results" / "studies.json"
TASK = ROOT / "configs" / "exp1_kaa_baxter.toml"
JAXSOFT = [sys.executable, "-m", "jaxsoft.cli.main"]


def prepare_tables() -> float:
    """Read (or build, the first time) exp. 1's tables in the user's table cache; returns the seconds."""
    import jaxsoft
    from jaxsoft.studies.run import arm_tables

    t = time.perf_counter()
    arm_tables(jaxsoft.load_task(TASK), {})
    return time.perf_counter() - t


def _children_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def timed(cmd, env, ok_codes=(0,)) -> tuple[float, float]:
    """(wall seconds, CPU seconds) of ``cmd``. The CPU time is the one to compare on a
    shared machine: the wall time also counts the time other jobs held the cores (the CPU
    seconds of Ray's workers are not counted: they are not our children)."""
    t, c = time.perf_counter(), _children_cpu_s()
    proc = subprocess.run(cmd, env=env, check=False, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    dt, dc = time.perf_counter() - t, _children_cpu_s() - c
    if proc.returncode not in ok_codes:
        raise SystemExit(f"{' '.join(cmd[2:])} failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
    return dt, dc


def study_file(folder: Path, runs: int) -> Path:
    path = folder / "bench.toml"
    path.write_text(f'name = "bench"\nseeds = {runs}\n[overrides]\nik_check = false\npopulation = 3000\n'
                    f'generations = 200\n[[sweeps]]\ntasks = ["{TASK}"]\n')
    return path


def run_study_cli(folder: Path, runs: int, env, extra=()) -> dict:
    from jaxsoft.studies import StudyStore

    db = folder / f"study-{'-'.join(extra) or 'local'}.sqlite"
    wall, cpu = timed(JAXSOFT + ["study", "run", str(study_file(folder, runs)), "--db", str(db), "--quiet", *extra],
                      env)
    with StudyStore(db, create=False) as store:
        rows = store.records()
    ok = [r for r in rows if r.ok]
    run_s = [r.run_s for r in rows]
    return {"wall_s": wall, "cpu_s": cpu, "runs": len(rows), "ok": len(ok), "per_run_s_median": statistics.median(run_s),
            "first_run_s": run_s[0], "compile_s_first": rows[0].timings.get("compile_s"),
            "fold_s_median": statistics.median(r.timings.get("fold_s", 0.0) for r in ok),
            "optimize_s_median": statistics.median(r.timings.get("optimize_s", 0.0) for r in ok),
            "scores": {r.seed: r.score for r in ok}, "loadavg": list(os.getloadavg())}


def separate_places(folder: Path, n: int, env) -> dict:
    times, cpus = [], []
    for seed in range(n):
        wall, cpu = timed(JAXSOFT + ["place", str(TASK), "--seed", str(seed), "--no-ik-check", "--no-plots",
                                     "--quiet", "--out", str(folder / f"place{seed}")], env)
        times.append(wall)
        cpus.append(cpu)
        print(f"  jaxsoft place seed {seed}: {wall:.1f} s ({cpu:.1f} s CPU)", flush=True)
    scores = {}
    for seed in range(n):
        scores[seed] = json.loads((folder / f"place{seed}" / "result.json").read_text())["score"]
    return {"measured": n, "wall_s": times, "cpu_s": cpus, "first_s": times[0], "median_s": statistics.median(times),
            "first_cpu_s": cpus[0], "median_after_first_cpu_s": statistics.median(cpus[1:]) if n > 1 else cpus[0],
            "median_after_first_s": statistics.median(times[1:]) if n > 1 else times[0], "scores": scores,
            "loadavg": list(os.getloadavg())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=100, help="runs of each study (default 100)")
    ap.add_argument("--separate", type=int, default=5, help="separate jaxsoft place processes to time (default 5)")
    ap.add_argument("--no-ray", action="store_true", help="skip the Ray executor")
    ap.add_argument("--ray-runs", type=int, default=None, help="runs of the Ray study (default: --runs)")
    args = ap.parse_args(argv)
    out = {"benchmark": "studies", "task": str(TASK.relative_to(ROOT)), "population": 3000, "generations": 200,
           "ik_check": False, "runs": args.runs, "machine": machine_info(), "loadavg_start": list(os.getloadavg())}
    with tempfile.TemporaryDirectory(prefix="jaxsoft-bench-studies-") as tmp:
        tmp = Path(tmp)
        out["tables_prepare_s"] = prepare_tables()

        def env_for(name):
            return dict(os.environ, JAX_PLATFORMS="cpu", JAXSOFT_COMPILE_CACHE=str(tmp / f"xla-{name}"))

        print(f"jaxsoft study run, local executor, {args.runs} runs ...", flush=True)
        out["local"] = run_study_cli(tmp, args.runs, env_for("local"))
        print(f"  {out['local']['wall_s']:.1f} s", flush=True)
        print(f"{args.separate} separate jaxsoft place processes ...", flush=True)
        sep = separate_places(tmp, args.separate, env_for("separate"))
        # First process compiles (and fills the compilation cache); the others load it.
        sep["extrapolated_total_s"] = sep["first_s"] + (args.runs - 1) * sep["median_after_first_s"]
        sep["extrapolated_total_cpu_s"] = sep["first_cpu_s"] + (args.runs - 1) * sep["median_after_first_cpu_s"]
        sep["extrapolated"] = args.separate < args.runs
        out["separate_place"] = sep
        print(f"  extrapolated to {args.runs}: {sep['extrapolated_total_s']:.1f} s", flush=True)
        if not args.no_ray:
            ray_runs = args.ray_runs or args.runs
            print(f"jaxsoft study run --executor ray --workers 2, {ray_runs} runs ...", flush=True)
            out["ray_2_workers"] = run_study_cli(tmp, ray_runs, env_for("ray"),
                                                 ("--executor", "ray", "--workers", "2"))
            print(f"  {out['ray_2_workers']['wall_s']:.1f} s", flush=True)
    loc = out["local"]
    out["ratios"] = {"separate_over_local": out["separate_place"]["extrapolated_total_s"] / loc["wall_s"],
                     "separate_over_local_cpu": out["separate_place"]["extrapolated_total_cpu_s"] / loc["cpu_s"]}
    same = [s for s, v in out["separate_place"]["scores"].items() if abs(v - loc["scores"].get(s, float("nan"))) < 1e-9]
    out["checks"] = {"separate_equals_local_scores": len(same) == len(out["separate_place"]["scores"])}
    if "ray_2_workers" in out:
        # per run: the Ray study may have fewer runs (--ray-runs)
        out["ratios"]["ray_over_local_per_run"] = ((out["ray_2_workers"]["wall_s"] / out["ray_2_workers"]["runs"])
                                                   / (loc["wall_s"] / loc["runs"]))
        ray = out["ray_2_workers"]["scores"]
        out["checks"]["ray_equals_local_scores"] = all(loc["scores"].get(k) == v for k, v in ray.items())
    out["loadavg_end"] = list(os.getloadavg())
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    from jaxsoft.files import write_json_atomic

    write_json_atomic(out, RESULTS)
    print(json.dumps({k: out[k] for k in ("ratios", "checks")}, indent=1))
    print(f"wrote {RESULTS}")
    ok = all(out["checks"].values()) and loc["ok"] == args.runs
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
