"""The machine a benchmark ran on, recorded in every results file (these VMs are shared
and noisy: the load average belongs beside every time), and writing the results file."""

from __future__ import annotations

import os
import platform
from pathlib import Path


def cpu_model() -> str:
    info = Path("/proc/cpuinfo")
    if info.exists():
        for line in info.read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def loadavg() -> list:
    """The 1, 5 and 15 minute load averages, rounded."""
    return [round(x, 2) for x in os.getloadavg()]


def machine_info() -> dict:
    """Platform, CPU, Python, JAX and its devices, XLA flags, niceness and the load now."""
    import jax

    return {"platform": platform.platform(), "python": platform.python_version(), "cpu": cpu_model(),
            "cpu_count": os.cpu_count(), "jax": jax.__version__, "devices": [str(d) for d in jax.devices()],
            "xla_flags": os.environ.get("XLA_FLAGS", ""), "niceness": os.nice(0), "loadavg": loadavg()}


def write_results(results: dict, path, **json_kwargs) -> Path:
    """Write ``results`` to the JSON file ``path`` atomically (``json_kwargs``: indent,
    default, as :func:`jaxsoft.files.write_json_atomic`) and print where."""
    from jaxsoft.files import write_json_atomic

    path = write_json_atomic(results, path, **json_kwargs)
    print(f"wrote {path}", flush=True)
    return path
