"""Multi-objective placement end to end (``jaxsoft place --pareto``): a task's ``[pareto]``
objectives, NSGA-II (:mod:`jaxsoft.placement.pareto`) over the same design vector as the
single-objective GA (bases, then free grasps), the front as data (:class:`ParetoFront`, in
``result.json`` under ``pareto``), and a design picked from it (by index or by weights)
that then goes through the IK check like a single-objective result (:func:`place_pareto`,
:func:`pick_design`). :class:`ParetoFront` lives in :mod:`jaxsoft.placement.pareto`
(``result.json`` reads it back without this module).

The objectives (all maximised) are named in ``[pareto] objectives``: ``"score"`` is
Algorithm 5 plus the task's ``[[terms]]`` that are not objectives of their own (the
single-objective GA's number); any other name is a registered design term kind, taken
from the task's ``[[terms]]`` (its first entry of that kind) or with its default fields.
The picked design's result reports the single-objective score (Algorithm 5 and the task's
``[[terms]]``), and its IK check ranks candidate bases by it, as for ``jaxsoft place``.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import numpy as np

from jaxsoft.placement.ga import compile_program, program_args
from jaxsoft.placement.pareto import ParetoFront, PlacementObjectives, pareto_program, pick, run_pareto
from jaxsoft.placement.task import PARETO_SCORE, ParetoSettings, PlacementTask
from jaxsoft.progress import CancelFlag, ProgressFn, check_cancelled, report


def objective_terms(task: PlacementTask, settings: ParetoSettings):
    """(the positions of the objectives' design terms in the Pareto run's objective, in
    ``settings.objectives`` order; the terms that objective adds to the task's): each
    objective is the task's first ``[[terms]]`` entry of its kind, else the kind with its
    default fields. The Pareto run's design terms are the task's design terms, then the added."""
    from jaxsoft.placement.terms import DesignTerm, term_class

    own = [t for t in task.terms if isinstance(t, DesignTerm)]
    positions, extra = [], []
    for name in settings.objectives:
        if name == PARETO_SCORE:
            continue
        j = next((j for j, t in enumerate(own) if getattr(t, "kind", None) == name), None)
        if j is None:
            j = len(own) + len(extra)
            extra.append(term_class(name)())
        positions.append(j)
    return tuple(positions), tuple(extra)


def pareto_settings(task: PlacementTask, population: int | None = None, generations: int | None = None):
    """The task's ``[pareto]`` settings (defaults where it has none), with overrides."""
    s = task.pareto or ParetoSettings()
    return dataclasses.replace(s, population=population or s.population, generations=generations or s.generations)


def place_pareto(task: PlacementTask, *, cache_dir=None, progress: ProgressFn | None = None,
                 cancel: CancelFlag | None = None, tables=None, folds: dict | None = None,
                 population: int | None = None, generations: int | None = None, index: int | None = None,
                 weights=None, ik_check: bool = True, criteria: tuple = (), chunk_generations: int | None = 10):
    """The Pareto front of a task's ``[pareto]`` objectives (NSGA-II) and the design picked
    from it (``index``, else ``weights``, else ``[pareto] weights``, else equal weights),
    checked by IK: a :class:`~jaxsoft.placement.result.PlacementResult` of the picked
    design whose ``pareto`` is the :class:`ParetoFront`. ``population``/``generations``
    override ``[pareto]``'s; the other arguments as :func:`~jaxsoft.placement.pipeline.place`.
    The result's histories are empty (NSGA-II has no single best per generation: the
    front's size per generation is in the front)."""
    from jaxsoft.placement.pipeline import prepare_objective

    ps = pareto_settings(task, population, generations)
    separate, extra = objective_terms(task, ps)
    _check_pick(ps, index, weights)
    prep = prepare_objective(task, cache_dir=cache_dir, progress=progress, tables=tables, folds=folds,
                             extra_terms=extra)
    ext = prep.extended if extra else prep.obj  # the objective with every objective's term
    score_fn = PlacementObjectives(separate=separate, with_score=PARETO_SCORE in ps.objectives)
    # PlacementObjectives' columns: the score first, then the separate terms.
    cols = ([PARETO_SCORE] if PARETO_SCORE in ps.objectives else []) + [n for n in ps.objectives if n != PARETO_SCORE]
    check_cancelled(cancel, "place --pareto")
    t2 = time.perf_counter()
    prog = pareto_program(score_fn, ps.population, ps.generations, chunk_generations)
    args = program_args(prep.lower, prep.upper, prep.perturb, task.settings.mutation_prob)
    prog = compile_program(prog, ext, *args, progress=progress,
                           message=f"compiling NSGA-II (population {ps.population}, {ps.generations} generations, "
                                   f"objectives {', '.join(cols)})")
    t3 = time.perf_counter()
    res = run_pareto(score_fn, ext, *args[:3], key=jax.random.key(task.settings.seed), population=ps.population,
                     generations=ps.generations, mutation_prob=args[3], progress=progress, cancel=cancel, program=prog)
    t4 = time.perf_counter()
    perm = [cols.index(n) for n in ps.objectives]  # back to the config's order
    front = make_front(task, ps, np.asarray(res.front_x, np.float64), np.asarray(res.front, np.float64)[:, perm],
                       res.front_size_history, res.n_evaluated)
    front = choose(front, index=index, weights=weights if weights is not None else (ps.weights or None))
    report(progress, "optimize", ps.generations, ps.generations, f"Pareto front: {len(front)} designs; picked "
                                                                 f"design {front.picked}")
    return _picked_result(task, prep, front, ik_check=ik_check, criteria=criteria, progress=progress, cancel=cancel,
                          flags=np.asarray(res.flags) > 0, timings=prep.timings | {"compile_s": t3 - t2,
                                                                                   "optimize_s": t4 - t3})


def _check_pick(ps: ParetoSettings, index, weights) -> None:
    """Refuse a pick that cannot work before the run, not after it."""
    from jaxsoft.errors import InputDataError

    if index is not None and weights is not None:
        raise InputDataError("pick a design of the front by index or by weights, not both")
    if weights is not None:
        w = np.asarray(weights, float)
        if w.shape != (len(ps.objectives),) or np.any(w < 0) or not np.all(np.isfinite(w)) or not w.sum() > 0:
            raise InputDataError(f"weights: expected {len(ps.objectives)} numbers >= 0, not all 0, one per objective "
                                 f"({', '.join(ps.objectives)}), got {list(weights)}")


def make_front(task: PlacementTask, ps: ParetoSettings, X, F, history, n_evaluated) -> ParetoFront:
    """A :class:`ParetoFront` of designs X (N, D) with objectives F (N, M) (nothing picked yet)."""
    from jaxsoft.placement.pipeline import _full_vars

    return ParetoFront(objectives=tuple(ps.objectives), F=F, X=X,
                       base_vars=np.array([_full_vars(task, x) for x in X]).reshape(len(X), task.n_arms, 6),
                       grasp_vars=np.array([_full_vars(task, x, grasps=True) for x in X]).reshape(len(X), task.n_arms, 6),
                       arms=tuple(a.name for a in task.arms), picked=0, picked_by="index", weights=(),
                       population=ps.population, generations=ps.generations,
                       front_size_history=np.asarray(history, int), n_evaluated=int(n_evaluated))


def choose(front: ParetoFront, *, index: int | None = None, weights=None) -> ParetoFront:
    """The front with a design picked: ``index`` (negative counts from the end), or the
    largest weighted sum of the objectives scaled to [0, 1] over the front (``weights``,
    one per objective, >= 0; default equal). Raises IndexError / ValueError naming the
    valid range."""
    from jaxsoft.errors import InputDataError

    if index is not None and weights is not None:
        raise InputDataError("pick a design of the front by index or by weights, not both")
    try:
        if index is not None:
            return dataclasses.replace(front, picked=pick(front.F, index=int(index)), picked_by="index", weights=())
        w = tuple(float(x) for x in (weights if weights is not None else np.ones(front.F.shape[1])))
        return dataclasses.replace(front, picked=pick(front.F, w), picked_by="weights", weights=w)
    except (IndexError, ValueError) as exc:
        raise InputDataError(f"{exc} (objectives: {', '.join(front.objectives)})") from None


def pick_design(task: PlacementTask, front: ParetoFront, *, index: int | None = None, weights=None,
                cache_dir=None, progress: ProgressFn | None = None, cancel: CancelFlag | None = None,
                tables=None, folds: dict | None = None, ik_check: bool = True, criteria: tuple = (),
                ik_kwargs: dict | None = None):
    """Another design of a front (from :func:`place_pareto`, or a result.json's ``pareto``
    read back with :func:`~jaxsoft.placement.result.read_result`), picked by ``index`` or
    ``weights`` and checked by IK (``ik_kwargs``: more arguments of
    :func:`~jaxsoft.placement.ik_check.check_ik`), without running NSGA-II again: its
    :class:`~jaxsoft.placement.result.PlacementResult`."""
    from jaxsoft.placement.pipeline import prepare_objective

    if tuple(front.arms) != tuple(a.name for a in task.arms) or front.X.shape[1] != task.n_free:
        raise ValueError(f"the front's designs ({front.X.shape[1]} variables, arms {', '.join(front.arms)}) are not "
                         f"designs of task {task.name!r} ({task.n_free} free variables)")
    front = choose(front, index=index, weights=weights)
    prep = prepare_objective(task, cache_dir=cache_dir, progress=progress, tables=tables, folds=folds)
    K, A = task.n_poses, task.n_arms
    return _picked_result(task, prep, front, ik_check=ik_check, criteria=criteria, progress=progress, cancel=cancel,
                          flags=np.ones((K, A), bool), timings=prep.timings | {"compile_s": 0.0, "optimize_s": 0.0},
                          ik_kwargs=ik_kwargs)


def _picked_result(task, prep, front: ParetoFront, *, ik_check, criteria, progress, cancel, flags, timings,
                   ik_kwargs=None):
    from jaxsoft.placement.pipeline import checked_result, design_report, design_terms_total

    x = np.asarray(front.X[front.picked], np.float64)
    score = float(design_report(prep.obj, prep.folded, x)[1].sum()) + design_terms_total(prep.obj, x)
    result = checked_result(task, prep, x, score, ik_check=ik_check, criteria=criteria, progress=progress,
                            cancel=cancel, timings=timings, ik_kwargs=ik_kwargs, max_history=np.zeros(0),
                            mean_history=np.zeros(0),
                            ever_reached=flags, n_evaluated=front.n_evaluated, population=front.population)
    return dataclasses.replace(result, pareto=front)


__all__ = ["ParetoFront", "choose", "make_front", "objective_terms", "pareto_settings", "pick_design", "place_pareto"]
