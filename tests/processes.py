"""Child processes of the tests (servers started for a module: roscore, the planner)."""

from __future__ import annotations

import signal
import subprocess


def interrupt(proc: subprocess.Popen, timeout_s: float) -> None:
    """Stop ``proc`` as Ctrl-C would (SIGINT, so it shuts down cleanly); kill it if it has
    not exited after ``timeout_s``."""
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
