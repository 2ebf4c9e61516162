"""Progress events and cancellation for long library calls (tables, the GA, the IK check).

The library never prints: a long call takes ``progress: ProgressFn | None`` and calls it
with a :class:`Progress` event at every step it can report (a table loaded or built, a
chunk of GA generations, an arm checked). Whoever called it decides what to do with the
events: the command line draws them as ``jaxsoft place: ...`` lines and tqdm bars, the
planner sends them to the browser, a study logs them. Nothing here is global.

A call that can be stopped also takes ``cancel``: any object with ``is_set() -> bool``
(``threading.Event`` is one), checked between steps; a set one makes the call raise
:class:`jaxsoft.errors.Cancelled` and leave nothing half-done behind.
"""

from __future__ import annotations

from typing import Callable, NamedTuple, Protocol

from jaxsoft.errors import Cancelled

# The stages a placement reports, in pipeline order (other calls may use their own names).
STAGES = ("tables", "fold", "compile", "optimize", "ik_check")


class Progress(NamedTuple):
    """One progress event.

    stage: what is running ("tables", "fold", "compile", "optimize", "ik_check", ...).
    done, total: steps of that stage finished and expected (0 and 0 for a stage with no
        count, e.g. a compile); ``done == total`` ends the stage.
    message: a human-readable line (may be empty).
    best, mean: the GA's best and mean score after ``done`` generations (else None).
    """

    stage: str
    done: int
    total: int
    message: str = ""
    best: float | None = None
    mean: float | None = None

    @property
    def finished(self) -> bool:
        return self.done >= self.total


ProgressFn = Callable[[Progress], None]


class CancelFlag(Protocol):
    """What ``cancel=`` accepts: ``threading.Event`` or anything with ``is_set()``."""

    def is_set(self) -> bool: ...


def report(progress: ProgressFn | None, stage: str, done: int = 0, total: int = 0, message: str = "",
           best: float | None = None, mean: float | None = None) -> None:
    """Call ``progress`` with one event, if there is a callback."""
    if progress is not None:
        progress(Progress(stage, int(done), int(total), message, best, mean))


def check_cancelled(cancel: CancelFlag | None, what: str) -> None:
    """Raise :class:`Cancelled` if ``cancel`` is set; ``what`` names the work stopped."""
    if cancel is not None and cancel.is_set():
        raise Cancelled(f"{what}: cancelled")


__all__ = ["STAGES", "CancelFlag", "Cancelled", "Progress", "ProgressFn", "check_cancelled", "report"]
