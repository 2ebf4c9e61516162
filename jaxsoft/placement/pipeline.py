"""A placement task end to end (:func:`place`): robots -> workspace tables -> the objective
(tables folded with the task's bin terms, plus its design terms) -> the chunked GA -> the
IK check -> a :class:`~jaxsoft.placement.result.PlacementResult`."""

from __future__ import annotations

import dataclasses
import logging
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.placement.ga import compile_program, ga_program, population_for, program_args, run_ga
from jaxsoft.placement.objective import (FoldedTable, channels_needed, design_term_values, fold_bin_scores,
                                         make_objective, pose_bins_of_designs, pose_values, score_population,
                                         weight_per_arm)
from jaxsoft.placement.result import PlacementResult
from jaxsoft.placement.status import PoseStatus
from jaxsoft.placement.task import BASE_VARS, PlacementTask
from jaxsoft.placement.terms import BinTerm, DesignTerm
from jaxsoft.progress import CancelFlag, ProgressFn, check_cancelled, report
from jaxsoft.sizes import check_fits

log = logging.getLogger(__name__)

GA_CHUNK = 10  # generations per GA call: progress and cancel points (the result does not depend on it)


def arm_table_key(arm):
    """(robot, limits, chain, limit override, spec overrides): arms with the same key share one table."""
    return (arm.robot, arm.limits, arm.base_link, arm.tip_link, arm.joint_limits, arm.table)


def arm_table_spec(arm, robot):
    """The table spec of an arm: its robot's default spec with the arm's overrides."""
    from jaxsoft.tables import default_spec

    return dataclasses.replace(default_spec(robot.name, robot), **dict(arm.table))


def load_arm_tables(task: PlacementTask, *, cache_dir=None, progress: ProgressFn | None = None, tables=None,
                    keys=None):
    """The workspace table of every distinct arm kind: ({key: Table}, {key: Robot}).

    ``tables`` may give some tables already in memory ({key: Table}); the others come from
    the cache or are built (``jaxsoft.tables.get_table``). ``keys`` (optional): load only
    these :func:`arm_table_key` s (the robots of all are returned).
    """
    from jaxsoft.tables import get_table

    tables = dict(tables or {})
    robots = {}
    for arm in task.arms:
        key = arm_table_key(arm)
        if key in robots:
            continue
        robot = arm.load_robot()
        robots[key] = robot
        if key not in tables and (keys is None or key in keys):
            tables[key] = get_table(robot, arm_table_spec(arm, robot), cache_dir=cache_dir, progress=progress)
    return tables, robots


def _table_files(task: PlacementTask, cache_dir) -> dict:
    """{table key: the table's cache file} of a task's arms."""
    from jaxsoft.tables.store import cache_path

    out = {}
    for arm in task.arms:
        key = arm_table_key(arm)
        if key not in out:
            robot = arm.load_robot()
            out[key] = cache_path(robot, arm_table_spec(arm, robot), cache_dir)
    return out


def _fold_disk_key(task: PlacementTask, table_key) -> dict:
    from jaxsoft.placement.folds import disk_key

    fk = fold_key(task, table_key)
    return disk_key(*fk[1:])


def table_keys(task: PlacementTask) -> list:
    """The distinct :func:`arm_table_key` s of a task's arms, in arm order."""
    return list(dict.fromkeys(arm_table_key(a) for a in task.arms))


def fold_key(task: PlacementTask, table_key) -> tuple:
    """What a folded table depends on: the table, the load per arm, the penalty, the
    centre rule and the bin terms (a key of the ``folds`` cache)."""
    s = task.settings
    return (table_key, weight_per_arm(task.object_mass_kg, task.n_arms), s.penalty, s.center_rule,
            tuple(x for x in task.terms if isinstance(x, BinTerm)))


def build_objective(task: PlacementTask, tables: dict, *, chunk=None, folds: dict | None = None,
                    design_terms: tuple | None = None):
    """Fold the tables for the task's load and assemble the objective (Algorithm 5 and the
    task's other terms: bin terms folded into the tables, design terms in the objective).

    ``folds`` (optional, {:func:`fold_key`: FoldedTable}) is read and filled: a study that
    runs many seeds of one task folds each table once (tables are then needed only for
    the folds it does not hold). ``design_terms``: the objective's design terms (default:
    the task's; the multi-objective GA adds its objectives').

    The design vector holds every arm's free base variables, then every arm's free grasp
    variables (``[arms.grasp_offset]``).

    Returns (objective, folded tables in objective order, lower (D,), upper (D,), perturb (D,)).
    """
    s = task.settings
    weight = weight_per_arm(task.object_mass_kg, task.n_arms)
    keys = table_keys(task)
    folds = {} if folds is None else folds
    folded = []
    for key in keys:
        fk = fold_key(task, key)
        if fk not in folds:
            t = tables[key]
            folds[fk] = fold_bin_scores(t.reached, t.w_max, t.payload_at_w, t.spec, weight_per_arm_n=weight,
                                        penalty=s.penalty, center_rule=s.center_rule, terms=fk[-1])
        folded.append(folds[fk])
    table_of_arm = [keys.index(arm_table_key(a)) for a in task.arms]
    fixed = np.array([[v.value for v in a.base] for a in task.arms])
    free = np.array([a.free_mask for a in task.arms])
    grasp_fixed = np.array([[v.value for v in a.grasp_vars] for a in task.arms])
    grasp_free = np.array([a.grasp_free_mask for a in task.arms])
    if design_terms is None:
        design_terms = tuple(x for x in task.terms if isinstance(x, DesignTerm))
    design_terms = tuple(t.for_task(task) for t in design_terms)  # e.g. the clearance term's geometry
    obj = make_objective(folded, table_of_arm, task.object_poses, np.stack([a.T_o_e for a in task.arms]),
                         fixed, free, penalty=s.penalty, chunk=chunk, design_terms=tuple(design_terms),
                         grasp_fixed=grasp_fixed, grasp_free=grasp_free)
    # The design vector: every arm's free base variables, then every arm's free grasp variables.
    free_vars = [v for a in task.arms for v in a.base if v.free] + [v for a in task.arms for v in a.grasp_vars
                                                                    if v.free]
    lower = np.array([v.lower for v in free_vars])
    upper = np.array([v.upper for v in free_vars])
    perturb = np.array([s.perturb_m if v.name in ("x", "y", "z", "dx", "dy", "dz") else math.radians(s.perturb_deg)
                        for v in free_vars])
    return obj, folded, lower, upper, perturb


def attach_channels(obj, task, tables: dict | None = None, *, cache_dir=None, progress: ProgressFn | None = None):
    """The objective ``obj`` of ``task`` with the channels its design terms read (``obj``
    itself when they read none). ``tables``: {arm_table_key: Table} already in memory;
    the others are loaded (from the cache, or built)."""
    from jaxsoft.placement.channels import fill_value, table_channel
    from jaxsoft.tables.store import cache_path

    names = channels_needed(obj)
    if not names:
        return obj
    tables, robots = load_arm_tables(task, cache_dir=cache_dir, progress=progress, tables=tables)
    weight = weight_per_arm(task.object_mass_kg, task.n_arms)
    channels = {}
    for name in names:
        per_table = []
        for k in table_keys(task):
            path = cache_path(robots[k], tables[k].spec, cache_dir)
            flat, vals = table_channel(name, tables[k], weight, robot=robots[k],
                                       cache_path=path if path.exists() else None, progress=progress)
            if not flat.size:  # no bin holds a value: one entry that matches no bin
                flat = np.array([-1], np.int32)
                vals = np.asarray(fill_value(name, weight), np.float32)[None]
            per_table.append((jnp.asarray(flat), jnp.asarray(vals)))
        channels[name] = tuple(per_table)
    fill = []
    for n in names:
        v = np.asarray(fill_value(n, weight), float)
        fill.append((n, tuple(v.tolist()) if v.ndim else float(v)))
    return obj.replace(channels=channels, channel_fill=tuple(fill))


def _read_folds(task: PlacementTask, folds: dict, keys: list, files: dict, progress) -> set:
    """Fill ``folds`` from the folds cached beside the tables of ``keys``; returns the keys found."""
    from jaxsoft.placement.folds import load_fold

    found = set()
    for k in keys:
        if k not in files:
            continue
        f = load_fold(files[k], _fold_disk_key(task, k))
        if f is not None:
            folds[fold_key(task, k)] = f
            found.add(k)
            report(progress, "fold", 0, 1, f"folded table of {k[0]} read from {files[k].parent}")
    return found


def design_terms_total(obj, x) -> float:
    """The design terms' sum for one design x (D,) (0 without design terms)."""
    if not obj.design_terms:
        return 0.0
    per_arm, coupled = _design_terms(obj, jnp.asarray(x, obj.p_w_e.dtype)[None])
    return float(per_arm.sum() + coupled.sum())


_design_terms = jax.jit(design_term_values)


@jax.jit
def _bins_and_values(obj, x):
    flat, inside = pose_bins_of_designs(obj, x)
    return flat, inside, pose_values(obj, x)


def design_report(obj, folded: list[FoldedTable], x):
    """Per pose and arm of one design x (D,): (status (K, A) int8 :class:`PoseStatus`
    values, value (K, A) float)."""
    flat, inside, vals = _bins_and_values(obj, jax.device_put(np.asarray(x, obj.p_w_e.dtype)[None]))
    vals = np.asarray(vals)[0]
    flat, inside = np.asarray(flat)[0], np.asarray(inside)[0]
    status = np.empty(flat.shape, np.int8)
    for i, t in enumerate(obj.table_of_arm):
        st = folded[t].status[np.where(inside[:, i], flat[:, i], 0)]
        status[:, i] = np.where(inside[:, i], st, PoseStatus.OUTSIDE)
    return status, vals


# The GA's size (jaxsoft.sizes), estimated before any table is loaded. Memory: the
# population, children and selection buffers ((6 D + 16) floats per design, twice), one
# step of the chunked objective (at least 8 designs x K poses x A arms, ~256 bytes each)
# and the grasped poses (two 4x4 float32 per pose and arm). Time: pose-arm evaluations at
# 5e6/s (exp. 1 on a loaded 2-core CPU: 3000 x 200 x 19 x 2 in 3.0 s, 7.6e6/s).
GA_RATE = 5e6
GA_KNOB = "lower the population or the generations ([optimizer], --population, --generations) or the number of poses"


def ga_estimate(task: PlacementTask, population: int, generations: int):
    """Memory [bytes] and time [s] of the GA of ``task`` (a :class:`jaxsoft.sizes.Estimate`)."""
    from jaxsoft.sizes import Estimate

    K, A, D = task.n_poses, task.n_arms, max(1, task.n_free)
    evals = K * A
    nbytes = 2 * population * (6 * D + 16) * 4 + max(8 * evals, 1 << 18) * 256 + evals * 128
    return Estimate(f"the GA (population {population:,}, {generations:,} generations, {K:,} poses x {A} arms)",
                    float(nbytes), population * generations * evals / GA_RATE)


def place(task: PlacementTask, *, cache_dir=None, progress: ProgressFn | None = None,
          cancel: CancelFlag | None = None, tables=None, folds: dict | None = None, mesh=None, chunk=None,
          chunk_generations: int | None = GA_CHUNK, ik_check: bool = True, cache_folds: bool = True,
          criteria: tuple = ()) -> PlacementResult:
    """Optimise the base poses of a task's arms (Algorithms 4-5 and the GA of Sec. 4.2.3).

    With ``ik_check`` (default) the best design is then checked by IK: every arm's joint path
    along the object path (a set of poses: every pose on its own), with the task's per-pose
    criteria and ``criteria`` (:mod:`jaxsoft.placement.criteria`); the bases of arms that
    fail are moved to ones that pass (:mod:`jaxsoft.placement.ik_check`); ``result.ik_check``
    says what happened.

    ``progress`` receives :class:`jaxsoft.progress.Progress` events for the stages
    "tables", "fold", "compile", "optimize" (after every ``chunk_generations``
    generations: the result does not depend on it) and "ik_check"; ``cancel`` (e.g. a
    ``threading.Event``) is checked between stages and GA chunks and raises
    :class:`jaxsoft.errors.Cancelled` once set. ``tables`` ({:func:`arm_table_key`: Table})
    and ``folds`` ({:func:`fold_key`: FoldedTable}, filled as folded) may hold tables and
    folded tables from earlier runs. With ``cache_folds`` (default) a table read from the
    cache is folded once and the fold is stored beside it (:mod:`jaxsoft.placement.folds`):
    a later run reads the fold instead of the table. ``chunk``: designs scored per step of
    the objective's loop (default: by size).
    """
    s = task.settings
    estimate = check_fits(ga_estimate(task, s.population, s.generations), GA_KNOB)  # before any table is loaded
    prep = prepare_objective(task, cache_dir=cache_dir, progress=progress, tables=tables, folds=folds, chunk=chunk,
                             cache_folds=cache_folds)
    obj, lower, upper, perturb = prep.obj, prep.lower, prep.upper, prep.perturb
    check_cancelled(cancel, "place")
    t2 = time.perf_counter()
    population = population_for(mesh, s.population)
    prog = ga_program(score_population, population, s.generations, chunk_generations, mesh)
    args = program_args(lower, upper, perturb, s.mutation_prob)
    prog = compile_program(prog, obj, *args, progress=progress,
                           message=f"compiling the GA (population {population}, {s.generations} generations, "
                                   f"{task.n_poses} poses x {task.n_arms} arms; {estimate.text()})")
    t3 = time.perf_counter()
    report(progress, "optimize", 0, s.generations, "optimising ...")
    res = run_ga(score_population, obj, *args[:3], key=jax.random.key(s.seed), population=population,
                 generations=s.generations, mutation_prob=args[3], program=prog, progress=progress, cancel=cancel)
    res = jax.block_until_ready(res)
    t4 = time.perf_counter()
    return checked_result(task, prep, np.asarray(res.best_x, np.float64), float(res.best_score),
                          ik_check=ik_check, criteria=criteria, progress=progress, cancel=cancel,
                          max_history=np.asarray(res.max_history, np.float64),
                          mean_history=np.asarray(res.mean_history, np.float64),
                          ever_reached=np.asarray(res.flags) > 0, n_evaluated=int(population * (s.generations + 1)),
                          population=population,
                          timings=prep.timings | {"compile_s": t3 - t2, "optimize_s": t4 - t3})


@dataclasses.dataclass(frozen=True)
class PreparedObjective:
    """A task's objective ready for a GA (:func:`prepare_objective`): the objective, its
    folded tables, the design vector's bounds and perturbation sizes (D,), the time spent
    on tables and folding, and ``extended``: the objective with more design terms (the
    multi-objective GA's objectives), or None."""

    obj: object
    folded: list
    lower: np.ndarray
    upper: np.ndarray
    perturb: np.ndarray
    timings: dict
    extended: object = None


def prepare_objective(task: PlacementTask, *, cache_dir=None, progress: ProgressFn | None = None, tables=None,
                      folds: dict | None = None, chunk=None, cache_folds: bool = True,
                      extra_terms: tuple = ()) -> PreparedObjective:
    """Tables (from ``tables``, the folds cache, the table cache, or built), folded for the
    task, and the objective with the channels its design terms read (:func:`place`'s
    first stages; ``extra_terms``: design terms of an ``extended`` objective besides)."""
    t0 = time.perf_counter()
    folds = {} if folds is None else folds
    given = set(tables or {})  # tables in memory: folded here, never cached (not the files' contents)
    missing = [k for k in table_keys(task) if fold_key(task, k) not in folds]
    files = _table_files(task, cache_dir) if cache_folds and missing else {}
    from_disk = _read_folds(task, folds, [k for k in missing if k not in given], files, progress)
    missing = [k for k in missing if k not in from_disk]
    if missing:
        tables, _ = load_arm_tables(task, cache_dir=cache_dir, progress=progress, tables=tables, keys=missing)
    t1 = time.perf_counter()
    if missing:
        report(progress, "fold", 0, 1, f"folding Algorithm 5 into the tables ({task.object_mass_kg:g} kg)")
    obj, folded, lower, upper, perturb = build_objective(task, tables, chunk=chunk, folds=folds)
    obj = attach_channels(obj, task, tables, cache_dir=cache_dir, progress=progress)  # what design terms read
    extended = None
    if extra_terms:
        own = tuple(x for x in task.terms if isinstance(x, DesignTerm))  # build_objective fits each to the task
        extended = build_objective(task, tables, chunk=chunk, folds=folds, design_terms=own + tuple(extra_terms))[0]
        extended = attach_channels(extended, task, tables, cache_dir=cache_dir, progress=progress)
    del tables  # the folded scores are all the GA needs: free the raw tables (ours, if loaded here)
    for k in missing:
        if k in files and k not in given:  # folded from a cached table: cache the fold beside it
            from jaxsoft.placement.folds import save_fold

            save_fold(files[k], _fold_disk_key(task, k), folds[fold_key(task, k)])
    t2 = time.perf_counter()
    report(progress, "fold", 1, 1)
    return PreparedObjective(obj, folded, lower, upper, perturb, {"tables_s": t1 - t0, "fold_s": t2 - t1}, extended)


def checked_result(task: PlacementTask, prep: PreparedObjective, best_x, score: float, *, ik_check: bool = True,
                   criteria: tuple = (), progress: ProgressFn | None = None, cancel: CancelFlag | None = None,
                   timings: dict, ik_kwargs: dict | None = None, **fields) -> PlacementResult:
    """The :class:`PlacementResult` of design ``best_x`` (D,) (scored ``score`` by the GA),
    after the IK check (with ``ik_check``; it may move bases and grasps, and the score is
    then recomputed; ``ik_kwargs``: more arguments of
    :func:`~jaxsoft.placement.ik_check.check_ik`, e.g. ``search``); ``fields``: the GA's
    own (histories, evaluations, population)."""
    obj, folded = prep.obj, prep.folded
    t4 = time.perf_counter()
    checked = None
    if ik_check:
        from jaxsoft.placement.ik_check import check_ik

        check_cancelled(cancel, "place (before the IK check)")
        what = "every arm's reach of each pose (a set)" if task.is_set else "every arm's joint path"
        report(progress, "ik_check", 0, task.n_arms, f"IK check of {what} ...")
        checked = check_ik(task, obj, best_x, prep.lower, prep.upper, prep.perturb,
                           key=jax.random.key(task.settings.seed + 1), criteria=tuple(criteria), progress=progress,
                           cancel=cancel, **(ik_kwargs or {}))
        best_x = checked.x
    t5 = time.perf_counter()
    status, values = design_report(obj, folded, best_x)
    if checked is not None and checked.moved:  # the refined design's score, from its per-pose values
        score = float(values.sum()) + design_terms_total(obj, best_x)
    warnings = []
    if task.object_mass_kg > 0:
        for a in task.arms:
            if a.tilts:
                warnings.append(f"arm {a.name!r} may tilt its base: the table payloads assume an upright base, "
                                "so the load check is not valid for tilted designs")
    return PlacementResult(
        task=task, best_x=best_x, score=score,
        base_vars=np.asarray(_full_vars(task, best_x)), grasp_vars=_full_vars(task, best_x, grasps=True),
        status=status, values=values, timings=timings | ({"ik_check_s": t5 - t4} if ik_check else {}),
        w_scale=[folded[t].w_scale for t in obj.table_of_arm],
        weight_per_arm_n=weight_per_arm(task.object_mass_kg, task.n_arms),
        warnings=tuple(warnings), ik_check=checked, **fields)


def _full_vars(task: PlacementTask, x, grasps: bool = False) -> np.ndarray:
    """(A, 6) base variables (x, y, z, a, b, c) of a design vector of free variables, or
    with ``grasps`` its grasp variables (dx, dy, dz, rx, ry, rz; after the bases in x)."""
    out, j = [], 0 if not grasps else sum(int(a.free_mask.sum()) for a in task.arms)
    for a in task.arms:
        row = []
        for v in (a.grasp_vars if grasps else a.base):
            if v.free:
                row.append(float(x[j]))
                j += 1
            else:
                row.append(v.value)
        out.append(row)
    assert len(BASE_VARS) == 6
    return np.array(out)


__all__ = ["place", "attach_channels", "build_objective", "checked_result", "load_arm_tables", "design_report",
           "prepare_objective", "PreparedObjective"]
