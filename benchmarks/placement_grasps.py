"""Grasps co-optimised with the bases, and a Pareto front (issue 19), on thesis experiment 1.

Part 1, ``grasps``: experiment 1 (or ``--config``, e.g. the board trajectories of Ch. 5) (``configs/exp1_kaa_baxter.toml``, Kaa + Baxter) with the
thesis's fixed grasps against the same task with each arm's grasp freed
(``[arms.grasp_offset]``: dy in [-0.1, 0.1] m along the board, ry in [-30, 30] deg about
it), over seeds: the GA's best score, the score after the IK check, whether the IK check
had to move anything, and the verified tracking (``jaxsoft verify``'s planner from the
placed bases and grasps: max position / orientation error and largest joint step per
arm). Part 2, ``front``: the Pareto front of experiment 1 with 2-3 objectives
(``place_pareto``), its size, extremes and hypervolume, and the design picked by equal
weights after its IK check.

Everything runs in one process (tables from the cache, each program compiled once);
wall and CPU seconds (this process and its children, resource.getrusage) are recorded
with the load average. Writes benchmarks/results/placement_grasps.json (parts merged
into an existing file). ``--seeds N`` (default 10), ``--part grasps|front|compare|all``
(compare: the two stored fronts against one reference point, no run).
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import numpy as np
from machine import loadavg, machine_info

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "results" / "placement_grasps.json"
FREE_GRASP = {"dy": [-0.1, 0.1], "ry_deg": [-30.0, 30.0]}


def cpu_s() -> float:
    r = [resource.getrusage(w) for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
    return sum(x.ru_utime + x.ru_stime for x in r)


def exp1(free_grasps: bool, seed: int, config: str = "exp1_kaa_baxter"):
    """The task ``config`` (default experiment 1) with its seed, its grasps fixed or freed."""
    from jaxsoft.placement.config import load_task, task_from_dict, task_to_dict

    task = load_task(ROOT / "configs" / f"{config}.toml")
    d = task_to_dict(task)
    d["seed"] = seed
    if free_grasps:
        for arm in d["arms"]:
            arm["grasp_offset"] = dict(FREE_GRASP)
    return task_from_dict(d, source=task.source)


def verified(result, seed: int) -> dict:
    import jax

    from jaxsoft.verify import placement_from_result, verify_placement

    t0 = time.perf_counter()
    rep = verify_placement(placement_from_result(result), key=jax.random.key(seed))
    arms = {}
    for a in rep.arms:
        c = a.check
        arms[a.arm] = {"all_reached": c.all_reached, "continuous": c.continuous, "max_pos_err_mm": 1e3 * c.max_pos_err_m,
                       "max_rot_err_deg": c.max_rot_err_deg, "max_jump_deg": c.max_jump_deg}
    return {"arms": arms, "max_pos_err_mm": max(v["max_pos_err_mm"] for v in arms.values()),
            "max_rot_err_deg": max(v["max_rot_err_deg"] for v in arms.values()),
            "all_follow": all(v["all_reached"] and v["continuous"] for v in arms.values()),
            "verify_s": time.perf_counter() - t0}


def run_grasps(seeds: int, progress, save=lambda part: None, config: str = "exp1_kaa_baxter", start: int = 0,
               earlier: tuple = ()) -> dict:
    """Seeds start .. start + seeds - 1 of ``config``, fixed and free grasps; ``earlier``:
    rows of other seeds (a previous run) kept and summarised with them."""
    from jaxsoft.placement.pipeline import place

    runs = [r for r in earlier if not start <= r["seed"] < start + seeds]
    for seed in range(start, start + seeds):
        for free in (False, True):
            task = exp1(free, seed, config)
            t0, c0, l0 = time.perf_counter(), cpu_s(), loadavg()[0]
            res = place(task)
            t1, c1 = time.perf_counter(), cpu_s()
            v = verified(res, seed)
            row = {"seed": seed, "grasps": "free" if free else "fixed (thesis)",
                   "ga_score": float(res.max_history[-1]), "score": float(res.score),
                   "ik_check_follows": bool(res.ik_check.follows), "ik_check_moved": bool(res.ik_check.moved),
                   "grasp_offsets": {a.name: {"dy_mm": 1e3 * float(g[1]), "ry_deg": float(np.degrees(g[4]))}
                                     for a, g in zip(task.arms, res.grasp_values)},
                   "place_s": t1 - t0, "place_cpu_s": c1 - c0, "timings": res.timings, "load_1min": l0} | v
            runs.append(row)
            progress(f"seed {seed} grasps {row['grasps']}: GA {row['ga_score']:.3f}, after IK check {row['score']:.3f}, "
                     f"verify max {row['max_pos_err_mm']:.3f} mm / {row['max_rot_err_deg']:.3f} deg "
                     f"({row['place_s']:.0f} s + {row['verify_s']:.0f} s, load {l0})")
            save({"config": config, "free_grasp_variables": FREE_GRASP, "runs": runs, "complete": False})
    runs.sort(key=lambda r: (r["seed"], r["grasps"] != "fixed (thesis)"))
    return {"config": config, "free_grasp_variables": FREE_GRASP, "runs": runs, "summary": summarise(runs)}


def summarise(runs) -> dict:
    summary = {}
    for kind in ("fixed (thesis)", "free"):
        rows = [r for r in runs if r["grasps"] == kind]
        col = lambda k: np.array([r[k] for r in rows], float)  # noqa: E731
        summary[kind] = {"n": len(rows),
                         **{f"{k}_median": float(np.median(col(k))) for k in ("ga_score", "score", "max_pos_err_mm",
                                                                              "max_rot_err_deg", "place_s", "place_cpu_s")},
                         **{f"{k}_min_max": [float(col(k).min()), float(col(k).max())] for k in ("ga_score", "score")},
                         "max_pos_err_mm_max": float(col("max_pos_err_mm").max()),
                         "max_rot_err_deg_max": float(col("max_rot_err_deg").max()),
                         "all_follow": int(sum(r["all_follow"] for r in rows)),
                         "ik_check_moved": int(sum(r["ik_check_moved"] for r in rows))}
    return summary


def run_front(progress, objectives, population: int, generations: int) -> dict:
    from jaxsoft.placement.front import place_pareto
    from jaxsoft.placement.pareto import hypervolume, nondominated
    from jaxsoft.placement.task import ParetoSettings
    import dataclasses

    out = {}
    for free in (False, True):
        task = exp1(free, 0)
        task = dataclasses.replace(task, pareto=ParetoSettings(objectives=tuple(objectives), population=population,
                                                               generations=generations))
        t0, c0, l0 = time.perf_counter(), cpu_s(), loadavg()[0]
        res = place_pareto(task)
        t1, c1 = time.perf_counter(), cpu_s()
        fr = res.pareto
        F = np.asarray(fr.F, float)
        ref = F.min(0) - 0.05 * np.maximum(F.max(0) - F.min(0), 1e-9)
        v = verified(res, 0)
        key = "free grasps" if free else "fixed grasps (thesis)"
        out[key] = {"objectives": list(fr.objectives), "population": population, "generations": generations,
                    "front_size": int(len(F)), "non_dominated": bool(np.all(nondominated(F))),
                    "extremes": {n: {"max": float(F[:, m].max()), "min": float(F[:, m].min())}
                                 for m, n in enumerate(fr.objectives)},
                    "hypervolume_above_ref": float(hypervolume(F, ref)), "ref": ref.tolist(),
                    "picked": fr.picked, "picked_objectives": F[fr.picked].tolist(), "picked_score": float(res.score),
                    "picked_ik_check_follows": bool(res.ik_check.follows), "time_s": t1 - t0, "cpu_s": c1 - c0,
                    "timings": res.timings, "load_1min": l0, "front": F.tolist()} | {"picked_verify": v}
        progress(f"front ({key}): {len(F)} designs, {t1 - t0:.0f} s, picked {fr.picked}: "
                 f"{dict(zip(fr.objectives, np.round(F[fr.picked], 3)))}")
    return out


def compare_fronts(front: dict) -> dict:
    """The two fronts against one reference point (below both): hypervolumes, and how many
    designs of each the other front dominates."""
    from jaxsoft.placement.pareto import hypervolume

    a, b = (np.asarray(front[k]["front"], float) for k in ("fixed grasps (thesis)", "free grasps"))
    both = np.concatenate([a, b])
    ref = both.min(0) - 0.05 * np.maximum(both.max(0) - both.min(0), 1e-9)

    def beaten(X, Y):  # designs of X that some design of Y dominates
        return int(sum(bool(np.any(np.all(Y >= x, 1) & np.any(Y > x, 1))) for x in X))

    return {"ref": ref.tolist(), "hypervolume_fixed": float(hypervolume(a, ref)),
            "hypervolume_free": float(hypervolume(b, ref)), "hypervolume_union": float(hypervolume(both, ref)),
            "fixed_dominated_by_free": beaten(a, b), "free_dominated_by_fixed": beaten(b, a),
            "note": "hypervolumes of 3 objectives are Monte Carlo (2^20 samples, ~0.1 %)"}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--start", type=int, default=0, help="first seed (rows of other seeds already stored are kept)")
    ap.add_argument("--config", default="exp1_kaa_baxter", help="the task of part grasps (a configs/ name)")
    ap.add_argument("--part", choices=("grasps", "front", "compare", "all"), default="all")
    ap.add_argument("--objectives", default="score,path_manipulability,path_payload")
    ap.add_argument("--population", type=int, default=400)
    ap.add_argument("--generations", type=int, default=100)
    args = ap.parse_args(argv)

    def progress(msg):
        print(msg, file=sys.stderr, flush=True)

    data = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    t0, c0 = time.perf_counter(), cpu_s()
    key = "grasps" if args.config == "exp1_kaa_baxter" else f"grasps_{args.config}"

    def save(part):
        data[key] = part
        RESULTS.parent.mkdir(parents=True, exist_ok=True)
        RESULTS.write_text(json.dumps(data, indent=1) + "\n")

    if args.part in ("grasps", "all"):
        save(run_grasps(args.seeds, progress, save, args.config, args.start, tuple(data.get(key, {}).get("runs", ()))))
    if args.part in ("front", "all"):
        data["front"] = run_front(progress, args.objectives.split(","), args.population, args.generations)
    if args.part in ("front", "compare", "all"):
        data["front_comparison"] = compare_fronts(data["front"])
        progress(f"fronts compared: {data['front_comparison']}")
    data.setdefault("parts", {})[args.part if args.part != "grasps" else key] = {"wall_s": time.perf_counter() - t0, "cpu_s": cpu_s() - c0,
                                               "machine": machine_info(), "loadavg_end": loadavg()}
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(data, indent=1) + "\n")
    progress(f"wrote {RESULTS}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
