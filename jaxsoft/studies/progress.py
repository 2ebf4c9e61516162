"""Progress of a study: the event :func:`jaxsoft.run_study` sends its ``progress`` callback.

The library never prints; the command line draws these events as a bar, a notebook may
log them, a planner may forward them.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

from jaxsoft.studies.record import RunRecord


class StudyProgress(NamedTuple):
    """One progress event of a study.

    stage: "prepare" (loading tasks and tables) or "runs" (from the first run on);
    done: runs finished so far, skipped ones included; total: runs in the study;
    skipped: runs already in the database when the study started (resume);
    failed: runs that failed in this session; best_score: the best score of any ``ok``
    row of the study so far (None before the first); elapsed_s: since the study started;
    eta_s: expected seconds until the last run finishes, from this session's throughput
    (None before the first run finishes); last: the record that just finished (None for
    events that report something else); message: a human-readable line (may be empty).
    """

    study: str
    stage: str
    done: int
    total: int
    skipped: int
    failed: int
    best_score: float | None
    elapsed_s: float
    eta_s: float | None
    last: RunRecord | None = None
    message: str = ""

    @property
    def finished(self) -> bool:
        return self.done >= self.total


StudyProgressFn = Callable[[StudyProgress], None]
