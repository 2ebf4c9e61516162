"""``jaxsoft.run_study``: run a study's missing runs on an executor, into its database."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

from jaxsoft.errors import ConfigError
from jaxsoft.studies.executors import Execution, get_executor
from jaxsoft.studies.progress import StudyProgress
from jaxsoft.studies.run import load_base_tasks, prepare_tables
from jaxsoft.studies.spec import Study, load_study, study_runs
from jaxsoft.studies.store import StudyStore

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class StudyOutcome:
    """What :func:`run_study` did: ``total`` runs in the study, ``skipped`` (already in the
    database), ``ran`` and ``failed`` in this call, the best ``ok`` score of the study
    (None if none), the database and the wall time [s]."""

    study: str
    db: Path
    total: int
    skipped: int
    ran: int
    failed: int
    best_score: float | None
    elapsed_s: float


def default_db(study: Study) -> Path:
    """``runs/studies/<study name>.sqlite`` (relative to the working directory)."""
    return Path("runs") / "studies" / f"{study.name}.sqlite"


def run_study(study, *, executor: str = "local", db=None, workers: int | None = None, progress=None,
              ray_address: str | None = None, cache_dir=None, retry_failed: bool = False,
              cancel=None) -> StudyOutcome:
    """Run every run of ``study`` (a :class:`Study` or a study file) not yet in ``db``.

    executor: "local" (this process, one run at a time) or "ray" (each run a Ray task;
    ``workers`` CPUs of a local Ray, or the cluster at ``ray_address``). db: the SQLite
    file (default :func:`default_db`); rows already there are skipped (resume), failed
    ones too unless ``retry_failed``. progress: called with a
    :class:`~jaxsoft.studies.progress.StudyProgress` after each run (and while tables
    load). cancel: a flag with ``is_set()``, checked between runs (raises
    :class:`jaxsoft.errors.Cancelled`). Each finished run is written in its own
    transaction, so an interrupted study loses nothing that finished.
    """
    if not isinstance(study, Study):
        study = load_study(study)
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ConfigError("run_study", "workers", f"must be an integer >= 1, got {workers!r}")
    backend = get_executor(executor)
    ctx = Execution(base_tasks={}, cache_dir=None if cache_dir is None else str(cache_dir), workers=workers,
                    ray_address=ray_address, cancel=cancel)
    backend.check(ctx)
    db = Path(db) if db is not None else default_db(study)
    runs = study_runs(study)
    t0 = time.perf_counter()
    with StudyStore(db) as store:
        store.register_study(study.name, source=study.source, description=study.description,
                             run_keys=[r.run_key for r in runs])
        finished = store.finished_keys(study.name, include_failed=not retry_failed)
        todo = [r for r in runs if r.run_key not in finished]
        keys = {r.run_key for r in runs}
        scores = [r.score for r in store.records(study.name) if r.ok and r.run_key in keys]
        tracker = _Tracker(study.name, len(runs), len(runs) - len(todo), max(scores, default=None), progress, t0)
        tracker.message(f"{len(runs)} runs, {len(runs) - len(todo)} already in {db}, {len(todo)} to run "
                        f"({executor} executor)")
        if todo:
            ctx.base_tasks = load_base_tasks(todo)
            prepare_tables(todo, ctx.base_tasks, ctx.tables, cache_dir=ctx.cache_dir,
                           progress=None if progress is None else tracker.table_event)
            tracker.start()

            def emit(record):
                store.insert(record)
                tracker.finished(record)

            backend.execute(todo, ctx, emit)
    return StudyOutcome(study=study.name, db=db, total=len(runs), skipped=tracker.skipped, ran=tracker.ran,
                        failed=tracker.failed, best_score=tracker.best, elapsed_s=time.perf_counter() - t0)


class _Tracker:
    """Counts, best score and ETA of a running study; sends the progress events."""

    def __init__(self, study, total, skipped, best, progress, t0):
        self.study, self.total, self.skipped, self.best = study, total, skipped, best
        self.progress, self.t0 = progress, t0
        self.ran = self.failed = 0
        self.t_runs = None

    def start(self):
        self.t_runs = time.perf_counter()
        self._send()

    def _send(self, last=None, message=""):
        if self.progress is None:
            return
        now = time.perf_counter()
        eta = None
        if self.ran and self.t_runs is not None:
            eta = (self.total - self.skipped - self.ran) * (now - self.t_runs) / self.ran
        stage = "prepare" if self.t_runs is None else "runs"
        self.progress(StudyProgress(self.study, stage, self.skipped + self.ran, self.total, self.skipped, self.failed,
                                    self.best, now - self.t0, eta, last, message))

    def message(self, text):
        self._send(message=text)

    def table_event(self, ev):
        """A :class:`jaxsoft.progress.Progress` event of the table loading, as a message."""
        if ev.message:
            self._send(message=ev.message)

    def finished(self, record):
        self.ran += 1
        if record.ok:
            self.best = record.score if self.best is None else max(self.best, record.score)
        else:
            self.failed += 1
            log.info("study %s: run %s (%s, seed %d) failed: %s", self.study, record.run_key[:8],
                        record.task_path, record.seed, record.error)
        self._send(last=record)
