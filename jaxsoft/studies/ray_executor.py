"""The Ray executor: each run a Ray task, on a local Ray or an existing cluster.

Ray is the distributed engine (scheduling, retries, the object store); this module only
hands it the runs. The driver (this process) reads the workspace tables once and puts
them, with the loaded tasks and the tables folded once for all runs, in Ray's object store
(``ray.put``): every task gets the
same object references, so the tables travel to each node once and are read there
without a copy (NumPy buffers in shared memory), not shipped with every run. Each worker
process keeps the GA's compiled programs between its runs. Records come back to the
driver, which alone writes the database.

A worker that dies mid-run (killed, out of memory) is detected by Ray and its task run
again (``MAX_RETRIES``); only a run that fails that often is recorded as failed. With
``address`` (``--ray-address``), ``ray.init(address=...)`` joins a running cluster
("auto", "HOST:6379" or "ray://HOST:10001"); every node needs the same jaxsoft and JAX
installed. Without it a local Ray is started with ``workers`` CPUs (default: all) and
shut down at the end.
"""

from __future__ import annotations

import dataclasses
import logging
import os

import numpy as np

from jaxsoft.errors import Cancelled, ExecutorError
from jaxsoft.studies.run import execute_run, failed_record, prepare_folds

MAX_RETRIES = 3  # runs of a task whose worker died before it is recorded as failed
log = logging.getLogger(__name__)


def _ray():
    try:
        import ray
    except ImportError:
        raise ExecutorError("the Ray executor needs Ray: pip install 'jaxsoft[ray]' (or use executor 'local')") \
            from None
    return ray


def _remote_run(run, base_tasks, tables, folds, cache_dir, compile_cache_dir):
    """Body of one Ray task (module level, so workers import it instead of unpickling code)."""
    if compile_cache_dir:
        from jaxsoft.compile_cache import enable_compilation_cache

        enable_compilation_cache(compile_cache_dir)
    return execute_run(run, base_tasks[run.task.path], dict(tables), folds=dict(folds), cache_dir=cache_dir)


def _host_arrays(table):
    """The table with NumPy leaves (zero-copy in the object store), not JAX arrays."""
    import jax

    return jax.tree.map(np.asarray, table)


def check(ctx) -> None:
    _ray()


def execute(runs, ctx, emit) -> None:
    """Execute ``runs`` as Ray tasks; ``emit(record)`` is called (here) as each finishes."""
    import jax

    ray = _ray()
    own = not ray.is_initialized()
    if own:
        kw = dict(include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
        try:
            if ctx.ray_address:
                ray.init(address=ctx.ray_address, **kw)
            else:
                ray.init(num_cpus=ctx.workers or os.cpu_count(), **kw)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise ExecutorError(f"cannot start or reach Ray{' at ' + ctx.ray_address if ctx.ray_address else ''}: "
                                f"{' '.join(str(exc).split())}") from None
    try:
        # The driver folds each table once for all runs (a worker's runs cannot share a
        # dict of folds the way the local executor's do; folding was most of a run).
        prepare_folds(runs, ctx.base_tasks, ctx.tables, ctx.folds, cache_dir=ctx.cache_dir)
        folds = ray.put({k: dataclasses.replace(f, score=np.asarray(f.score), status=np.asarray(f.status))
                         for k, f in ctx.folds.items()})
        tables = ray.put({k: _host_arrays(t) for k, t in ctx.tables.items()})
        tasks = ray.put(ctx.base_tasks)
        remote = ray.remote(num_cpus=1, max_retries=MAX_RETRIES)(_remote_run)
        compile_cache = jax.config.jax_compilation_cache_dir or None
        limit = ctx.workers or len(runs)  # at most this many runs in flight (a cluster may have more CPUs)
        queue, pending = list(reversed(runs)), {}
        while queue or pending:
            if ctx.cancel is not None and ctx.cancel.is_set():
                for ref in pending:
                    ray.cancel(ref, force=True)
                raise Cancelled(f"study {runs[0].study}: cancelled")
            while queue and len(pending) < limit:
                run = queue.pop()
                pending[remote.remote(run, tasks, tables, folds, ctx.cache_dir, compile_cache)] = run
            done, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
            for ref in done:
                run = pending.pop(ref)
                try:
                    record = ray.get(ref)
                except ray.exceptions.RayError as exc:  # the worker died MAX_RETRIES + 1 times, or Ray failed
                    record = failed_record(run, ctx.base_tasks[run.task.path],
                                           f"ray: {type(exc).__name__}: {' '.join(str(exc).split())[:500]}")
                emit(record)
    finally:
        if own:
            ray.shutdown()
