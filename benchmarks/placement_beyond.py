"""Placement beyond the thesis (issue 19): collisions and the optax refinement.

- ``ga_time``: experiment 1's GA (its config: population 3000, 200 generations) with and
  without the ``clearance`` design term, in this one process, alternating, compile and
  optimise timed apart (wall and CPU seconds), and the IK check (collisions on) of both
  GA designs;
- ``clearances``: experiments 1 and 5 placed (GA, then the IK check with the collision
  check off and on): the smallest clearance per arm pair and per arm against the object
  and the scene, the IK check's time and what it did;
- ``collision_task``: the small tasks of tests/test_placement_clearance.py where the
  unconstrained optimum collides: two Kaas whose best bases coincide (the GA with and
  without the clearance term; their first links' clearance by point sampling over both
  first joints), and two Kaas 0.16 m apart on parallel paths (the IK check with and
  without the collision check; the arms' clearance along the paths by point sampling);
- ``refinement``: the IK check's base search of experiments 1 and 5 from the same GA
  design, sampled (the default) against ``refine = "optax"`` (needs optax importable):
  time, whether every arm follows, scores, how far the bases moved.

Writes benchmarks/results/placement_beyond.json. Run it with ``nice``; a few minutes on
2 cores. ``--quick``: a smaller GA (population 1000, 60 generations) and experiment 1 only.
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "results" / "placement_beyond.json"
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(ROOT / "tests"))  # the collision tasks are the tests' own


def cpu_s() -> float:
    self, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return self.ru_utime + self.ru_stime + kids.ru_utime + kids.ru_stime


def timed(fn, *a, **kw):
    w, c = time.perf_counter(), cpu_s()
    out = fn(*a, **kw)
    return out, {"wall_s": round(time.perf_counter() - w, 3), "cpu_s": round(cpu_s() - c, 3)}


def load(name: str, quick: bool):
    from jaxsoft.placement.config import load_task

    task = load_task(ROOT / "configs" / f"{name}.toml")
    return task.with_settings(population=1000, generations=60) if quick else task


def with_clearance_term(task):
    import dataclasses

    from jaxsoft.placement.terms import Clearance

    return dataclasses.replace(task, terms=task.terms + (Clearance(),))


def ga_time(quick: bool) -> dict:
    """The GA of experiment 1 with and without the clearance term, alternating."""
    from jaxsoft.placement.pipeline import place

    base = load("exp1_kaa_baxter", quick)
    runs = []
    for rep in range(2):
        for label, task in (("without", base), ("with", with_clearance_term(base))):
            r, t = timed(place, task, ik_check=False)
            runs.append({"term": label, "repetition": rep, "compile_s": r.timings["compile_s"],
                         "optimize_s": r.timings["optimize_s"], "score": r.score,
                         "x": [float(v) for v in r.best_x]} | t)
    # The IK check (collisions on) of each GA design: does the term's design need moving?
    from jaxsoft.placement.pipeline import prepare_objective

    prep = prepare_objective(base)
    checked = {}
    for label in ("without", "with"):
        x = np.array(next(r["x"] for r in runs if r["term"] == label))
        chk, t = _ik(base, prep, x)
        checked[label] = _ik_entry(chk, t) | {"clearance": chk.clearance.to_dict()}
    med = {k: float(np.median([r["optimize_s"] for r in runs if r["term"] == k])) for k in ("without", "with")}
    comp = {k: float(np.median([r["compile_s"] for r in runs if r["term"] == k])) for k in ("without", "with")}
    return {"task": base.name, "population": base.settings.population, "generations": base.settings.generations,
            "runs": runs, "ik_check_of_the_ga_design": checked, "optimize_s_median": med, "compile_s_median": comp,
            "optimize_ratio_with_over_without": med["with"] / med["without"],
            "compile_ratio_with_over_without": comp["with"] / comp["without"]}


def _ik(task, prep, x, **kw):
    import jax

    from jaxsoft.placement.ik_check import check_ik

    return timed(check_ik, task, prep.obj, x, prep.lower, prep.upper, prep.perturb,
                 key=jax.random.key(task.settings.seed + 1), **kw)


def _ik_entry(chk, t) -> dict:
    return {"follows": chk.follows, "x": [float(v) for v in chk.x],
            "arms": [{"arm": a.arm, "follows_before": a.before.follows, "follows_after": a.after.follows,
                      "failed_before": dict(a.before.failed), "moved_m": a.moved_m, "moved_deg": a.moved_deg,
                      "score_before": a.score_before, "score_after": a.score_after,
                      "candidates_checked": a.candidates_checked, "search": [r.stage for r in a.search]}
                     for a in chk.arms],
            "score_after": float(sum(a.score_after for a in chk.arms))} | t


def clearances_and_refinement(names, quick: bool, optax_ok: bool) -> tuple[dict, dict]:
    from jaxsoft.placement.clearance import ClearanceCheck
    from jaxsoft.placement.ik_check import SearchSettings
    from jaxsoft.placement.pipeline import place, prepare_objective

    clear, refine = {}, {}
    for name in names:
        task = load(name, quick)
        ga, t_ga = timed(place, task, ik_check=False)
        prep = prepare_objective(task)
        x = np.asarray(ga.best_x, np.float64)
        off, t_off = _ik(task, prep, x, collisions=False)
        cc = ClearanceCheck.of_task(task)
        s_off = cc.summary([a.T_w_a_after for a in off.arms], [a.q for a in off.arms])
        on, t_on = _ik(task, prep, x)
        clear[name] = {"ga_score": ga.score, "ga": t_ga, "ga_x": [float(v) for v in x],
                       "without_collision_check": _ik_entry(off, t_off) | {"clearance": s_off.to_dict()},
                       "with_collision_check": _ik_entry(on, t_on) | {"clearance": on.clearance.to_dict()}}
        refine[name] = {"sampled": clear[name]["with_collision_check"]}
        if optax_ok:
            opt, t_opt = _ik(task, prep, x, search=SearchSettings(refine="optax"))
            refine[name]["optax"] = _ik_entry(opt, t_opt) | {"clearance": opt.clearance.to_dict()}
            # A second run: the compile of the refinement is cached within the process.
            opt2, t_opt2 = _ik(task, prep, x, search=SearchSettings(refine="optax"))
            refine[name]["optax_warm"] = _ik_entry(opt2, t_opt2)
    return clear, refine


def collision_task() -> dict:
    """The tests' two small tasks whose unconstrained optimum collides."""
    import jax

    from jaxsoft.geometry_np import pose_xyz_euler
    from jaxsoft.placement.config import task_from_dict
    from jaxsoft.placement.ga import run_ga
    from jaxsoft.placement.ik_check import SearchSettings, check_ik
    from jaxsoft.placement.objective import design_term_columns, pose_values, score_population
    from jaxsoft.robot.registry import load_robot
    from test_placement_clearance import (D, _bump_config, _bump_objective, _first_links_clearance, _pair_task,
                                          sampled_arm_clearance)

    kaa = load_robot("kaa")
    out = {}
    task = task_from_dict(_bump_config())
    term_obj = _bump_objective(task, *task.terms)
    bump = {}
    for label, terms in (("unconstrained", ()), ("constrained", task.terms)):
        obj = _bump_objective(task, *terms)
        res, t = timed(run_ga, score_population, obj, np.full(4, -1.0), np.full(4, 1.0), np.full(4, 0.1),
                       key=jax.random.key(0), population=128, generations=30)
        x = np.asarray(res.best_x, np.float64)
        X = jax.numpy.asarray(x[None], jax.numpy.float32)
        bases = [pose_xyz_euler(np.r_[x[2 * i:2 * i + 2], 0.0], np.zeros(3)) for i in range(2)]
        bump[label] = {"x": [float(v) for v in x], "score": float(res.best_score),
                       "table_score": float(np.asarray(pose_values(term_obj, X).sum())),
                       "clearance_term": float(design_term_columns(term_obj, X)[0][0]),
                       "base_distance_m": float(np.linalg.norm(x[:2] - x[2:])),
                       "first_links_clearance_m_point_sampled": _first_links_clearance(kaa, bases)} | t
    out["two_kaas_same_best_base"] = bump
    task, obj = _pair_task(kaa)
    x = np.array([0.0, D])
    box = (np.array([-1.5, -1.5]), np.array([1.5, 1.5]), np.array([0.2, 0.2]))
    pair = {}
    for label, col in (("unconstrained", False), ("constrained", True)):
        chk, t = timed(check_ik, task, obj, x, *box, key=jax.random.key(0), collisions=col, n_starts=8,
                       search=SearchSettings(n_sampled=256, path_checked=8))
        pair[label] = {"x": [float(v) for v in chk.x], "follows": chk.follows,
                       "clearance_m_reported": None if chk.clearance is None else chk.clearance.arm_pairs[0].clearance_m,
                       "clearance_m_point_sampled": sampled_arm_clearance(kaa, chk.arms)} | t
    out["two_kaas_side_by_side"] = pair
    return out


def main(argv=None) -> int:
    from jaxsoft.compile_cache import enable_compilation_cache
    from jaxsoft.files import write_json_atomic
    from machine import machine_info, write_results

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--only", choices=("ga_time", "clearances", "collision_task"),
                    help="rerun one part, merged into the results file")
    args = ap.parse_args(argv)
    enable_compilation_cache()
    try:
        import optax  # noqa: F401

        optax_ok = True
    except ImportError:
        optax_ok = False
    out = {"machine_start": machine_info(), "quick": args.quick, "optax_available": optax_ok}
    t0, c0 = time.perf_counter(), cpu_s()
    parts = [args.only] if args.only else ["collision_task", "ga_time", "clearances"]
    for part in parts:
        print(f"[placement_beyond] {part} ...", flush=True)
        if part == "ga_time":
            out["ga_time"] = ga_time(args.quick)
        elif part == "collision_task":
            out["collision_task"] = collision_task()
        else:
            names = ["exp1_kaa_baxter"] + ([] if args.quick else ["exp5_rotating_path"])
            out["clearances"], out["refinement"] = clearances_and_refinement(names, args.quick, optax_ok)
        print(f"[placement_beyond] {part} done at {time.perf_counter() - t0:.0f} s", flush=True)
        if not args.only:  # what is done so far, in case a later part fails
            write_json_atomic(out | {"partial": True}, RESULTS, default=float)
    out.pop("partial", None)
    out["total"] = {"wall_s": time.perf_counter() - t0, "cpu_s": cpu_s() - c0}
    out["machine_end"] = machine_info()
    if args.only:  # merged into the results file: that part rerun, the others kept
        import json

        old = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
        rerun = {k: out[k] for k in ("ga_time", "collision_task", "clearances", "refinement") if k in out}
        out = old | rerun | {f"machine_{args.only}": out["machine_start"], f"total_{args.only}": out["total"],
                             "rerun": sorted(set(old.get("rerun", [])) | {args.only})}
    write_results(out, RESULTS, default=float)  # NumPy / JAX scalars as floats
    return 0


if __name__ == "__main__":
    sys.exit(main())
