"""Sizes of the work a user asks for: estimated before anything is allocated, refused with
the estimate and the setting to change when it cannot fit.

A command given ``--dq-deg 0.01`` or a population of 10^9 would otherwise try to allocate
terabytes (an out-of-memory traceback after a long wait) or run for years. Each caller
estimates its own memory (bytes) and time (seconds, from the throughput measured in
``benchmarks/``, on this machine's kind of CPU) and calls :func:`check_fits`.
"""

from __future__ import annotations

import os
from typing import NamedTuple

from jaxsoft.errors import TooLargeError

MEMORY_FRACTION = 0.8  # of the memory available now that one computation may plan to use
DEFAULT_MAX_SECONDS = 7 * 24 * 3600.0  # longer than a week is a mistake, not a plan


class Estimate(NamedTuple):
    """What a computation will take (``what`` names it in messages)."""

    what: str
    nbytes: float
    seconds: float

    def text(self) -> str:
        """``~1.2 GB of memory, ~3 min`` for progress lines."""
        return f"~{format_bytes(self.nbytes)} of memory, ~{format_duration(self.seconds)}"


def available_memory() -> int:
    """Bytes of memory available to a new allocation: the accelerator's limit when JAX
    runs on one, else the host's available memory (``MemAvailable``), else its total."""
    try:
        import jax

        dev = jax.devices()[0]
        if dev.platform != "cpu":
            stats = dev.memory_stats() or {}
            if "bytes_limit" in stats:
                return int(stats["bytes_limit"]) - int(stats.get("bytes_in_use", 0))
    except Exception:  # noqa: BLE001 - no JAX backend: the host's memory decides
        pass
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return 1 << 62  # unknown: do not refuse on memory


def format_bytes(n: float) -> str:
    for unit, size in (("PB", 1e15), ("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= size:
            return f"{n / size:.3g} {unit}" if n < 1e18 else f"{n:.2e} bytes"
    return f"{n:.0f} bytes"


def format_duration(s: float) -> str:
    for unit, size in (("years", 365.25 * 86400), ("days", 86400), ("h", 3600), ("min", 60)):
        if s >= size:
            v = s / size
            return f"{v:.3g} {unit}" if v < 1e6 else f"{v:.1e} {unit}"
    return f"{s:.2g} s"


def check_fits(estimate: Estimate, knob: str, *, memory: float | None = None,
               max_seconds: float | None = DEFAULT_MAX_SECONDS) -> Estimate:
    """Raise :class:`TooLargeError` when ``estimate`` needs more than
    :data:`MEMORY_FRACTION` of ``memory`` (default :func:`available_memory`) or more than
    ``max_seconds``; the message gives the estimate and ``knob`` (what to change).
    Returns the estimate."""
    memory = available_memory() if memory is None else memory
    if estimate.nbytes > MEMORY_FRACTION * memory:
        raise TooLargeError(f"{estimate.what} would need ~{format_bytes(estimate.nbytes)} of memory, "
                            f"{format_bytes(memory)} is available: {knob}")
    if max_seconds is not None and estimate.seconds > max_seconds:
        raise TooLargeError(f"{estimate.what} would take ~{format_duration(estimate.seconds)} "
                            f"(limit {format_duration(max_seconds)}): {knob}")
    return estimate
