"""JAX's persistent compilation cache, so a second run does not compile again.

XLA compiles are the slowest part of a short run on CPU (the IK path planner, the GA, the
calibration refinement: seconds to a minute each); the cache stores the compiled programs
on disk, keyed by program and JAX version.

It is on by default: the command line turns it on for every subcommand, and the library
once, on first use (:func:`enable_on_first_use`, run when ``jaxsoft.<name>`` of the public
API is first resolved and when the robot model is first imported), in
:func:`compilation_cache_dir`. Opt out with ``JAXSOFT_COMPILE_CACHE=off``; a cache folder
already set in JAX (``jax.config.update("jax_compilation_cache_dir", ...)`` or
``JAX_COMPILATION_CACHE_DIR``) is left as it is; :func:`enable_compilation_cache` picks a
folder explicitly. JAX reads the setting at its first compile, so it must be set before
that.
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


def enable_compilation_cache(path=None, min_compile_time_s: float = 0.0) -> Path | None:
    """Cache compiled programs that took at least ``min_compile_time_s`` to compile in
    ``path`` (default :func:`compilation_cache_dir`). Returns the directory, or None when
    turned off.

    The default caches every program: the small ones (a servo step, 0.1-0.5 s to compile;
    the eager operations around the kernels, 30-50 ms each) add up to seconds per command
    on a 2-core machine, and a cache hit costs milliseconds (``jaxsoft servo`` with a warm
    cache: 2.6 -> 1.6 CPU s past the imports, against the former threshold of 1 s)."""
    import jax

    path = Path(path) if path is not None else compilation_cache_dir()
    if path is None:
        return None
    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_time_s))
    return path


_first_use_done = False  # the one piece of process state: enable_on_first_use runs once


def enable_on_first_use() -> None:
    """Turn the cache on once per process, unless opted out (``JAXSOFT_COMPILE_CACHE=off``)
    or JAX already has a cache folder (the user's choice wins). Never raises: a cache
    that cannot be set up (a read-only home, say) only costs compile time, and is logged."""
    global _first_use_done
    if _first_use_done:
        return
    _first_use_done = True
    try:
        import jax

        if jax.config.jax_compilation_cache_dir:
            return
        enable_compilation_cache()
    except Exception as exc:  # noqa: BLE001 - see the docstring
        import logging

        logging.getLogger(__name__).warning("compilation cache not enabled: %s", exc)
