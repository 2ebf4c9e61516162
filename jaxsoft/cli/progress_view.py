"""How the command line shows the library's progress events and log records (stderr).

The library reports through :class:`jaxsoft.progress.Progress` callbacks and ``logging``;
this module is the command line's renderer of both: each event with a message becomes a
``jaxsoft COMMAND: message`` line, counted stages (GA generations, arms checked) a tqdm
bar with the best and mean score, and warnings from the ``jaxsoft`` loggers a
``jaxsoft COMMAND: warning: ...`` line.
"""

from __future__ import annotations

import contextlib
import logging
import sys

from jaxsoft.progress import Progress

BAR_STAGES = ("optimize",)  # stages drawn as a bar (the others print their messages)


class ProgressPrinter:
    """A :data:`jaxsoft.progress.ProgressFn` that writes ``PREFIX: ...`` lines and bars."""

    def __init__(self, prefix: str, file=None, bar_stages=BAR_STAGES):
        self.prefix, self.file, self.bar_stages = prefix, file or sys.stderr, tuple(bar_stages)
        self._bar, self._bar_stage = None, None

    def __call__(self, ev: Progress) -> None:
        if ev.stage in self.bar_stages and ev.total > 0:
            self._update_bar(ev)
        elif ev.message:
            self.close()
            print(f"{self.prefix}: {ev.message}", file=self.file, flush=True)

    def _update_bar(self, ev: Progress) -> None:
        from tqdm import tqdm

        if self._bar is None or self._bar_stage != ev.stage:
            self.close()
            if ev.message:
                print(f"{self.prefix}: {ev.message}", file=self.file, flush=True)
            self._bar = tqdm(total=ev.total, desc=f"{self.prefix}: {ev.stage}", unit="gen", file=self.file,
                             mininterval=0.2, leave=True)
            self._bar_stage = ev.stage
        if ev.best is not None:
            self._bar.set_postfix_str(f"best {ev.best:.3f}, mean {ev.mean:.3f}", refresh=False)
        self._bar.update(ev.done - self._bar.n)
        if ev.finished:
            self.close()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
        self._bar, self._bar_stage = None, None


class _PrefixHandler(logging.Handler):
    def __init__(self, prefix: str, printer: ProgressPrinter | None):
        super().__init__(logging.WARNING)
        self.prefix, self.printer = prefix, printer

    def emit(self, record: logging.LogRecord) -> None:
        if self.printer is not None:
            self.printer.close()
        print(f"{self.prefix}: {record.levelname.lower()}: {record.getMessage()}", file=sys.stderr, flush=True)


@contextlib.contextmanager
def progress_output(command: str, quiet: bool = False):
    """Yield the progress callback for ``jaxsoft COMMAND`` (None when ``quiet``) and show
    the ``jaxsoft`` loggers' warnings with the same prefix while the block runs."""
    prefix = f"jaxsoft {command}"
    printer = None if quiet else ProgressPrinter(prefix)
    handler = _PrefixHandler(prefix, printer)
    logger = logging.getLogger("jaxsoft")
    logger.addHandler(handler)
    try:
        yield printer
    finally:
        logger.removeHandler(handler)
        if printer is not None:
            printer.close()
