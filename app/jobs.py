"""Long work off the GUI thread: one job at a time (optimising, planning paths, loading a
table), cancellable, its errors turned into the one-line messages the GUI shows."""

from __future__ import annotations

import logging
import threading
import time
import traceback

from jaxsoft.errors import Cancelled, JaxsoftError

log = logging.getLogger(__name__)


class JobRunner:
    """Runs ``fn(cancel)`` in a daemon thread, one job at a time.

    ``on_done(name, value, error)`` is called from the worker thread when the job ends:
    ``error`` is None on success, else a one-line message (a library error's own message;
    "cancelled"; or, for a bug, the exception type and message, with the traceback logged).
    """

    def __init__(self, on_done):
        self._on_done = on_done
        self._lock = threading.Lock()
        self._thread = None
        self._cancel = threading.Event()
        self.name = None
        self.started = None

    @property
    def busy(self) -> str | None:
        """The name of the running job, or None."""
        with self._lock:
            return self.name if self._thread is not None and self._thread.is_alive() else None

    def start(self, name: str, fn) -> bool:
        """Start job ``name``; False (and nothing started) if another job is running."""
        with self._lock:
            if self._thread is not None and self._thread.is_alive():
                return False
            self._cancel = threading.Event()
            self.name, self.started = name, time.perf_counter()
            self._thread = threading.Thread(target=self._run, args=(name, fn, self._cancel), daemon=True,
                                            name=f"planner-{name}")
            self._thread.start()
            return True

    def cancel(self) -> bool:
        """Ask the running job to stop (it stops at its next check). False if none runs."""
        with self._lock:
            if self._thread is None or not self._thread.is_alive():
                return False
            self._cancel.set()
            return True

    def wait(self, timeout: float | None = None) -> None:
        t = self._thread
        if t is not None:
            t.join(timeout)

    def _run(self, name, fn, cancel):
        value, error = None, None
        try:
            value = fn(cancel)  # a job that stops early raises Cancelled
        except Cancelled:
            error = "cancelled"
        except JaxsoftError as exc:
            error = str(exc)
        except Exception as exc:  # a bug: keep the GUI alive, say what happened, log the traceback
            log.error("planner job %s failed:\n%s", name, traceback.format_exc())
            error = f"{type(exc).__name__}: {exc}"
        try:
            self._on_done(name, value, error)
        except Exception:
            log.error("planner job %s: completion handler failed:\n%s", name, traceback.format_exc())
