"""The local executor: every run in this process, one after the other.

Nothing is started and nothing is shipped: the workspace tables are read (or built) once,
into the executor's table dict, and every run of the study uses them; the GA's compiled
program is reused by every run of the same shape (population, generations, arms, poses).
JAX already uses every core of the machine for one run, so one run at a time is the
fastest way to use one machine (see benchmarks/studies.py).
"""

from __future__ import annotations

from jaxsoft.errors import ExecutorError
from jaxsoft.progress import check_cancelled
from jaxsoft.studies.run import execute_run


def check(ctx) -> None:
    if ctx.workers not in (None, 1):
        raise ExecutorError(f"the local executor runs one run at a time (it uses every core for it), got "
                            f"workers = {ctx.workers}: use executor 'ray' for several workers")
    if ctx.ray_address:
        raise ExecutorError("a Ray address needs executor 'ray'")


def execute(runs, ctx, emit) -> None:
    """Execute ``runs`` here; ``emit(record)`` is called as each finishes."""
    for run in runs:
        check_cancelled(ctx.cancel, f"study {run.study}")
        emit(execute_run(run, ctx.base_tasks[run.task.path], ctx.tables, folds=ctx.folds, cache_dir=ctx.cache_dir,
                         cancel=ctx.cancel))
