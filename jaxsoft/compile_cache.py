"""JAX's persistent compilation cache, so a second run does not compile again.

XLA compiles are the slowest part of a short run on CPU (the IK path planner, the GA, the
calibration refinement: seconds to a minute each); the cache stores the compiled programs
on disk, keyed by program and JAX version. The command line turns it on for every
subcommand; library users call :func:`enable_compilation_cache` themselves.
"""

from __future__ import annotations

import os
from pathlib import Path

ENV = "JAXSOFT_COMPILE_CACHE"  # a directory, or "off"


def compilation_cache_dir() -> Path | None:
    """$JAXSOFT_COMPILE_CACHE (None when "off"), else $XDG_CACHE_HOME/jaxsoft/xla
    (default ~/.cache/jaxsoft/xla)."""
    env = os.environ.get(ENV, "")
    if env.lower() in ("off", "0", "no", "false"):
        return None
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "jaxsoft" / "xla"


def enable_compilation_cache(path=None, min_compile_time_s: float = 1.0) -> Path | None:
    """Cache compiled programs that took at least ``min_compile_time_s`` to compile in
    ``path`` (default :func:`compilation_cache_dir`). Returns the directory, or None when
    turned off."""
    import jax

    path = Path(path) if path is not None else compilation_cache_dir()
    if path is None:
        return None
    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_time_s))
    return path
