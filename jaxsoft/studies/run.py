"""One run of a study: a task with its overrides and seed, placed (and verified) into a record.

The executors call :func:`execute_run` wherever the run happens (this process, a Ray
worker); it never raises for a run that fails: a bad task config, an override the task
cannot take, an unreachable task or an error inside the placement all become a failed
:class:`~jaxsoft.studies.record.RunRecord` with the error, so the rest of the study goes
on. Only an interrupt (or a killed process) stops it, and then nothing is recorded: the
run is redone when the study resumes.

Workspace tables come from a dict shared by all runs of the executor ({table key: Table},
filled on first use), so a table is read or built once per process, not per run, and so
are its folds (a dict beside it, keyed by table and the task's fold settings); the
GA's compiled program is cached by shape inside :func:`jaxsoft.place`, so runs that differ
only in seed, perturbation sizes, mutation probability or object mass never recompile.
"""

from __future__ import annotations

import datetime
import hashlib
import json
import logging
import os
import socket
import time

from jaxsoft.errors import Cancelled, ConfigError, JaxsoftError
from jaxsoft.files import plain_data
from jaxsoft.studies.record import FAILED, OK, RunRecord
from jaxsoft.studies.spec import Overrides, RunSpec

log = logging.getLogger(__name__)


def load_base_tasks(runs) -> dict:
    """{task path: PlacementTask, or the one-line error that stopped it from loading}."""
    from jaxsoft.placement import load_task

    out = {}
    for r in runs:
        if r.task.path not in out:
            try:
                out[r.task.path] = load_task(r.task.path)
            except JaxsoftError as exc:
                out[r.task.path] = str(exc)
    return out


def apply_overrides(task, overrides: Overrides, seed: int):
    """The task with a run's overrides (GA settings, seed, object mass, arm mix) applied.

    Goes through the task's config dict (``task_to_dict`` / ``task_from_dict``), so the
    changed task passes every check a task config does (robot names, a base that may tilt
    under a load, the settings' ranges); an error names the task file and the field.
    """
    from jaxsoft.placement import task_from_dict, task_to_dict

    d = task_to_dict(task)
    d["seed"] = int(seed)
    d["optimizer"] |= overrides.settings
    if overrides.object_mass_kg is not None:
        d["object_mass_kg"] = float(overrides.object_mass_kg)
    names = [a["name"] for a in d["arms"]]
    for swap in overrides.arms:
        if swap.arm not in names:
            raise ConfigError(task.source or task.name, "arms", f"the study overrides arm {swap.arm!r}, but the task "
                                                                f"has no such arm: its arms are {', '.join(names)}")
        arm = d["arms"][names.index(swap.arm)]
        if swap.robot and swap.robot != arm["robot"]:
            arm["robot"] = swap.robot
            arm.pop("limits", None)  # another robot: its default limit set unless one is named
        if swap.limits:
            arm["limits"] = swap.limits
    try:
        return task_from_dict(d, source=task.source or task.name, default_name=task.name)
    except ConfigError as exc:
        raise ConfigError(exc.source, exc.field, f"{exc.problem} (with the study's overrides "
                                                 f"{overrides.text()})") from None


def arm_tables(task, shared: dict, *, cache_dir=None, progress=None) -> dict:
    """The tables ``task``'s arms need, from ``shared`` ({key: Table}) or read/built into it."""
    from jaxsoft.placement import load_arm_tables

    tables, _ = load_arm_tables(task, cache_dir=cache_dir, progress=progress, tables=shared)
    for k, v in tables.items():
        shared.setdefault(k, v)
    return tables


def prepare_tables(runs, base_tasks: dict, shared: dict, *, cache_dir=None, progress=None) -> None:
    """Read (or build) into ``shared`` every table the runs need, once each.

    A run whose task or overrides cannot give tables is left alone here: it fails the
    same way when it runs, and is recorded then.
    """
    seen = set()
    for run in runs:
        base = base_tasks[run.task.path]
        key = (run.task.path, run.overrides.arms)
        if isinstance(base, str) or key in seen:
            continue
        seen.add(key)
        try:
            arm_tables(apply_overrides(base, run.overrides, run.seed), shared, cache_dir=cache_dir, progress=progress)
        except JaxsoftError as exc:
            log.info("tables for %s not loaded: %s", run.task.label, exc)


def prepare_folds(runs, base_tasks: dict, tables: dict, folds: dict, *, cache_dir=None) -> None:
    """Fold into ``folds`` ({fold key: FoldedTable}) the tables of every run, once per fold
    key (runs that differ in seed or GA settings share one), from ``tables`` (filled by
    :func:`prepare_tables`). For executors whose workers cannot share a dict (Ray): the
    driver folds once and every worker reads the folds. A run that cannot fold is left
    alone: it fails when it runs, and is recorded then."""
    from jaxsoft.placement.pipeline import build_objective, fold_key, table_keys

    for run in runs:
        base = base_tasks[run.task.path]
        if isinstance(base, str):
            continue
        try:
            task = apply_overrides(base, run.overrides, run.seed)
            if all(fold_key(task, k) in folds for k in table_keys(task)):
                continue
            build_objective(task, arm_tables(task, tables, cache_dir=cache_dir), folds=folds)
        except JaxsoftError as exc:
            log.info("tables of %s not folded: %s", run.task.label, exc)


def _identity(run: RunSpec, base_task) -> dict:
    import jax

    import jaxsoft

    return dict(study=run.study, sweep=run.sweep, run_key=run.run_key, setting_key=run.setting_key,
                task_name=base_task.name if not isinstance(base_task, str) else run.task.path.stem,
                task_path=run.task.label, task_hash=run.task_hash, overrides=run.overrides.to_dict(), seed=run.seed,
                jaxsoft_version=jaxsoft.__version__, jax_version=jax.__version__, host=socket.gethostname(),
                pid=os.getpid())


def failed_record(run: RunSpec, base_task, error: str, *, started_at: str = "", run_s: float = 0.0,
                  **fields) -> RunRecord:
    """The record of a run that failed with ``error`` (one line)."""
    return RunRecord(**_identity(run, base_task), status=FAILED, error=error, started_at=started_at or _now(),
                     finished_at=_now(), run_s=run_s, **fields)


def execute_run(run: RunSpec, base_task, tables: dict, *, folds: dict | None = None, cache_dir=None,
                cancel=None) -> RunRecord:
    """Place (and verify) one run; ``base_task`` is its loaded task (or the error loading it).

    ``tables`` is the executor's shared table dict (see :func:`arm_tables`), ``folds`` its
    shared dict of folded tables (:func:`jaxsoft.place`'s ``folds``; None: fold here); ``cancel``
    (``is_set()``) stops the placement between GA chunks (raises ``Cancelled``).
    """
    import jaxsoft

    started = _now()
    t0 = time.perf_counter()
    if isinstance(base_task, str):  # the task config did not load: its error says why
        return failed_record(run, base_task, base_task, started_at=started)
    settings = {}
    try:
        task = apply_overrides(base_task, run.overrides, run.seed)
        settings = _effective(task, run.overrides)
        t_tab, n_shared = time.perf_counter(), len(tables)
        tabs = arm_tables(task, tables, cache_dir=cache_dir)
        tables_s, tables_read = time.perf_counter() - t_tab, len(tables) - n_shared
        result = jaxsoft.place(task, tables=tabs, folds=folds, cache_dir=cache_dir, progress=None, cancel=cancel,
                               ik_check=run.overrides.run_ik_check)
    except (KeyboardInterrupt, Cancelled):
        raise
    except Exception as exc:  # noqa: BLE001 - a failing run is recorded, the study goes on
        return failed_record(run, base_task, _one_line(exc), started_at=started, run_s=time.perf_counter() - t0,
                             **settings)
    d = result.to_dict()
    timings = {k: float(v) for k, v in d["timings"].items()} | {"tables_s": tables_s}
    fields = dict(settings, score=float(d["score"]), feasible=bool(d["feasible"]),
                  bases=[{k: b[k] for k in ("arm", "xyz", "euler_xzx_deg")} for b in d["bases"]],
                  history_max=d["history"]["max"], history_mean=d["history"]["mean"],
                  result={k: d[k] for k in ("fractions", "never_reached", "ik_check", "warnings", "n_evaluated")}
                  | {"tables_read": tables_read},
                  ik_follows=None if d["ik_check"] is None else bool(d["ik_check"]["follows"]))
    status, error = OK, None
    if d["never_reached"]:
        status = FAILED
        error = ("unreachable: no evaluated design reaches " +
                 ", ".join(f"arm {p['arm']!r} pose {p['index']}" for p in d["never_reached"][:6]) +
                 (" ..." if len(d["never_reached"]) > 6 else ""))
    elif run.overrides.run_verify:
        t_ver = time.perf_counter()
        try:
            fields |= _verify(result, run.seed, run.overrides.verify_perturb or 0)
        except (KeyboardInterrupt, Cancelled):
            raise
        except Exception as exc:  # noqa: BLE001
            status, error = FAILED, "verify: " + _one_line(exc)
        timings["verify_s"] = time.perf_counter() - t_ver
    return RunRecord(**_identity(run, base_task), status=status, error=error, timings=timings,
                     run_s=time.perf_counter() - t0, started_at=started, finished_at=_now(), **fields)


GA_SETTINGS = ("population", "generations", "perturb_m", "perturb_deg", "mutation_prob")


def problem_key(task) -> str:
    """Hash of what a task asks (its config without name, description, seed and GA settings)."""
    from jaxsoft.placement import task_to_dict

    d = task_to_dict(task)
    for k in ("name", "description", "seed"):
        d.pop(k, None)
    d["optimizer"] = {k: v for k, v in d["optimizer"].items() if k not in GA_SETTINGS}
    return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _effective(task, overrides: Overrides) -> dict:
    s = task.settings
    return dict(problem_key=problem_key(task), population=int(s.population), generations=int(s.generations),
                perturb_m=float(s.perturb_m), perturb_deg=float(s.perturb_deg), mutation_prob=float(s.mutation_prob),
                object_mass_kg=float(task.object_mass_kg),
                arms=[{"name": a.name, "robot": a.robot, "limits": a.limits} for a in task.arms],
                ik_check=overrides.run_ik_check,
                verify_perturb=(overrides.verify_perturb or 0) if overrides.run_verify else None)


def _verify(result, seed: int, n_perturb: int) -> dict:
    """The verification of a result (``jaxsoft verify``'s, in memory), condensed for a row:
    per-arm checks and the perturbation summary, without the per-pose rows and bases."""
    import jax

    from jaxsoft.verify import placement_from_result, verify_placement

    rep = verify_placement(placement_from_result(result), key=jax.random.key(seed), perturb=n_perturb)
    d = rep.to_dict()
    out = {"arms": [{k: v for k, v in a.items() if k != "poses"} for a in d["arms"]],
           "max_pos_err_m": d["max_pos_err_m"], "max_rot_err_deg": d["max_rot_err_deg"],
           "all_reached": d["all_reached"], "follows": d.get("follows"), "timings": d["timings"]}
    fields = {"verify_pos_err_m": float(rep.max_pos_err_m), "verify_rot_err_deg": float(rep.max_rot_err_deg)}
    p = d.get("perturb")
    if p:
        out["perturb"] = {k: v for k, v in p.items() if k != "bases"}
        fields["perturbed_pos_err_m"] = float(p["all_arms"]["perturbed_max_pos_err_m"]["median"])
        fields["perturbed_rot_err_deg"] = float(p["all_arms"]["perturbed_max_rot_err_deg"]["median"])
    return fields | {"verify": plain_data(out)}


def _one_line(exc: BaseException) -> str:
    msg = " ".join(str(exc).split())
    return msg if isinstance(exc, JaxsoftError) else f"{type(exc).__name__}: {msg}"


def _now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="milliseconds")
