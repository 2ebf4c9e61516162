"""Atomic file writes: a crash or an error never leaves a half-written file behind.

Everything the package writes (tables, results, reports, CSVs, plots, benchmark results)
goes to a temporary file in the target's folder first and is moved into place with
``os.replace`` only once complete.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path


@contextlib.contextmanager
def atomic_path(path, suffix: str = ".tmp"):
    """Yield a temporary path next to ``path`` (its folder created); on success it replaces
    ``path``, on an exception it is removed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=suffix)
    os.close(fd)
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


@contextlib.contextmanager
def atomic_open(path, mode: str = "w", **open_kwargs):
    """``open`` for writing, atomically (see :func:`atomic_path`); the data is fsynced."""
    with atomic_path(path) as tmp:
        with open(tmp, mode, **open_kwargs) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())


def write_json_atomic(data, path, *, indent: int = 1, default=None) -> Path:
    """Write ``data`` as JSON to ``path`` atomically. Returns the path."""
    with atomic_open(path) as f:
        json.dump(data, f, indent=indent, default=default)
    return Path(path)
