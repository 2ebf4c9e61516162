"""Where a study's runs execute: the executor registry (the extension point).

An executor is a module with two functions: ``check(ctx)`` raises
:class:`~jaxsoft.errors.ExecutorError` for options it cannot take (called before
anything runs), and ``execute(runs, ctx, emit)`` runs every
:class:`~jaxsoft.studies.spec.RunSpec` in ``runs`` somewhere (each through
:func:`jaxsoft.studies.run.execute_run`) and calls ``emit(record)`` in the calling
process as each run finishes, in any order; :func:`jaxsoft.run_study` writes the records.
``ctx`` is an :class:`Execution`. A new backend (a batch queue, a process pool) is one
such module and one line in :data:`EXECUTORS`.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field

from jaxsoft.errors import ExecutorError

# name -> module, imported only when chosen (Ray is an optional dependency)
EXECUTORS = {
    "local": "jaxsoft.studies.local",
    "ray": "jaxsoft.studies.ray_executor",
}


@dataclass
class Execution:
    """What an executor gets besides the runs.

    base_tasks: {task path: PlacementTask, or the error loading it}; tables: {table key:
    Table} already read for the runs (executors may add to it); folds: {fold key:
    FoldedTable}, filled as runs fold their tables (a run that differs from an earlier one
    only in seed or GA settings folds nothing: the fold was most of a run's time);
    cache_dir: the table cache;
    workers: how many runs at once (None: the executor's default); ray_address: a Ray
    cluster to join (None: start a local one); cancel: a flag (``is_set()``) checked
    between runs.
    """

    base_tasks: dict
    tables: dict = field(default_factory=dict)
    folds: dict = field(default_factory=dict)
    cache_dir: str | None = None
    workers: int | None = None
    ray_address: str | None = None
    cancel: object = None


def get_executor(name: str):
    """The executor module registered as ``name`` (with ``check`` and ``execute``)."""
    if name not in EXECUTORS:
        raise ExecutorError(f"unknown executor {name!r}: choose one of {', '.join(EXECUTORS)}")
    return importlib.import_module(EXECUTORS[name])
