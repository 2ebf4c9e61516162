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

import functools
import os
from pathlib import Path

from jaxsoft.files import cache_folder

ENV = "JAXSOFT_COMPILE_CACHE"  # a directory, or "off"


def compilation_cache_dir() -> Path | None:
    """$JAXSOFT_COMPILE_CACHE (None when "off"), else $XDG_CACHE_HOME/jaxsoft/xla
    (default ~/.cache/jaxsoft/xla; also for "on", which is no folder name: it made ./on)."""
    env = os.environ.get(ENV, "")
    if env.lower() in ("off", "0", "no", "false"):
        return None
    if env.lower() in ("on", "1", "yes", "true"):
        env = ""
    return cache_folder("xla", env)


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


# --- Programs exported once, loaded without tracing --------------------------------------
#
# The persistent cache above saves XLA's compile, but every process still traces and
# lowers each jitted function before it can look the program up: for the IK solver, the
# path planner or the servo step that is 0.3-3 s each on a 2-core machine, most of a warm
# command's fixed cost. :func:`cached_jit` stores the lowered program (``jax.export``,
# StableHLO, pickled) beside the compile cache, keyed by the function, the jaxsoft sources, the JAX
# version, the static arguments and the argument shapes; a later process deserialises it
# and compiles it (a compile-cache hit) without tracing. The same program, so the same
# numbers. Anything it cannot handle (an output pytree other than tuples, lists, dicts,
# None and named tuples; an export error) falls back to ``jax.jit`` for that signature.

AOT_SUBDIR = "aot"
_source_digest: str | None = None


def _sources_digest() -> str:
    """Digest of every jaxsoft source file (a changed line anywhere invalidates the exports)."""
    global _source_digest
    if _source_digest is None:
        import hashlib

        h = hashlib.sha256()
        root = Path(__file__).resolve().parent
        for p in sorted(root.rglob("*.py")):
            h.update(str(p.relative_to(root)).encode())
            h.update(p.read_bytes())
        _source_digest = h.hexdigest()
    return _source_digest


def _aot_dir() -> Path | None:
    import jax

    d = jax.config.jax_compilation_cache_dir
    return Path(d) / AOT_SUBDIR if d else None


def _describe(treedef):
    """A JSON-able description of an output pytree structure (None where not describable)."""
    import jax

    dummy = jax.tree_util.tree_unflatten(treedef, [0] * treedef.num_leaves)

    def walk(x):
        if isinstance(x, int) and not isinstance(x, bool) and x == 0:
            return "*"
        if x is None:
            return ["none"]
        if isinstance(x, tuple) and hasattr(type(x), "_fields"):
            t = type(x)
            return ["nt", t.__module__, t.__qualname__, [walk(v) for v in x]]
        if isinstance(x, (tuple, list)):
            return ["tuple" if isinstance(x, tuple) else "list", [walk(v) for v in x]]
        if isinstance(x, dict) and all(isinstance(k, str) for k in x):
            return ["dict", [[k, walk(x[k])] for k in sorted(x)]]
        raise TypeError(f"cannot describe {type(x).__name__} in an exported output")

    spec = walk(dummy)
    if _rebuild(spec) != treedef:
        raise TypeError("output structure does not round-trip")
    return spec


def _rebuild(spec):
    """The treedef of a :func:`_describe` description."""
    import importlib

    import jax

    def build(s):
        if s == "*":
            return 0
        kind = s[0]
        if kind == "none":
            return None
        if kind == "nt":
            cls = importlib.import_module(s[1])
            for part in s[2].split("."):
                cls = getattr(cls, part)
            return cls(*[build(v) for v in s[3]])
        if kind in ("tuple", "list"):
            items = [build(v) for v in s[1]]
            return tuple(items) if kind == "tuple" else items
        if kind == "dict":
            return {k: build(v) for k, v in s[1]}
        raise TypeError(f"unknown structure {kind!r}")

    return jax.tree_util.tree_structure(build(spec))


class _CachedJit:
    """``jax.jit(fun, static_argnames=...)`` whose lowered programs persist (see above).

    Calls go through a ``jax.jit`` of :meth:`_call_exported` (JAX's own dispatch: no
    overhead per call); only when that traces, for a new signature, is the exported
    program looked up, loaded or made, and embedded. Inside another trace (a vmap, a jit
    around it) it is plain ``jax.jit``."""

    def __init__(self, fun, static_argnames=()):
        import jax

        self._fun = fun
        self._static = tuple(static_argnames)
        self._jit = jax.jit(fun, static_argnames=self._static)
        self._dispatch = jax.jit(self._call_exported, static_argnames=self._static)
        self._name = f"{fun.__module__}.{fun.__qualname__}"
        functools.update_wrapper(self, fun)

    def lower(self, *args, **kwargs):
        return self._jit.lower(*args, **kwargs)

    def _cache_size(self) -> int:
        """Programs compiled in this process (as ``jax.jit``'s)."""
        return self._dispatch._cache_size() + self._jit._cache_size()

    def __call__(self, *args, **kwargs):
        # Per call, so cheap: one config read (not _aot_dir's Path, 11 us of a 0.2 ms IK solve).
        if not _jax().config.jax_compilation_cache_dir or not _trace_state_clean():
            return self._jit(*args, **kwargs)
        return self._dispatch(*args, **kwargs)

    def _call_exported(self, *args, **kwargs):
        """Traced by ``self._dispatch`` once per signature: the exported program of it."""
        import jax

        static = {k: kwargs.pop(k) for k in self._static if k in kwargs}
        leaves, treedef = jax.tree_util.tree_flatten((args, kwargs))
        avals = tuple((tuple(x.aval.shape), x.aval.dtype, bool(getattr(x.aval, "weak_type", False))) for x in leaves)
        loaded = self._load_or_export(_aot_dir(), treedef, static, avals)
        if loaded is None:
            return self._fun(*args, **kwargs, **static)
        exported, out_tree = loaded
        return jax.tree_util.tree_unflatten(out_tree, exported.call(*leaves))

    def _load_or_export(self, directory: Path, treedef, static: dict, avals):
        import dataclasses
        import hashlib
        import json
        import logging
        import pickle

        import jax

        key_text = repr((self._name, _sources_digest(), jax.__version__, jax.lib.__version__,
                         bool(jax.config.jax_enable_x64), str(treedef), repr(sorted(static.items())), avals))
        stem = f"{self._fun.__qualname__}-{hashlib.sha256(key_text.encode()).hexdigest()[:32]}"
        blob_path, meta_path = directory / f"{stem}.bin", directory / f"{stem}.json"
        try:
            if blob_path.exists() and meta_path.exists():
                meta = json.loads(meta_path.read_text())
                return pickle.loads(blob_path.read_bytes()), _rebuild(meta["out"])
            exported, out_tree = self._export(treedef, static, avals)
            spec = _describe(out_tree)
            from jaxsoft.files import atomic_open, write_json_atomic

            with atomic_open(blob_path, "wb") as f:
                # pickled: jax.export's own serialisation needs the flatbuffers package;
                # the file is this user's own cache, like the compiled programs beside it
                pickle.dump(dataclasses.replace(exported, _get_vjp=None), f)
            write_json_atomic({"function": self._name, "out": spec}, meta_path)  # last: marks it complete
            return exported, out_tree
        except Exception as exc:  # noqa: BLE001 - never worse than jax.jit
            logging.getLogger(__name__).info("%s: not exported (%s: %s); using jax.jit", self._name,
                                             type(exc).__name__, exc)
            return None

    def _export(self, treedef, static, avals):
        import jax

        holder = []

        def flat_fun(*flat):
            args, kwargs = jax.tree_util.tree_unflatten(treedef, flat)
            out_leaves, out_tree = jax.tree_util.tree_flatten(self._fun(*args, **kwargs, **static))
            holder.append(out_tree)
            return out_leaves

        specs = [jax.ShapeDtypeStruct(shape, dtype, weak_type=weak) for shape, dtype, weak in avals]
        exported = jax.export.export(jax.jit(flat_fun))(*specs)
        return exported, holder[-1]


def _trace_state_clean() -> bool:
    """True outside any JAX trace (jit, vmap, grad)."""
    return _trace_state_probe()()


@functools.cache
def _trace_state_probe():
    """JAX's trace-state test, imported once (each call's import cost 1.5 us)."""
    try:
        from jax._src.core import trace_state_clean
    except ImportError:  # a JAX without it: assume a trace, i.e. plain jax.jit
        return lambda: False
    return trace_state_clean


@functools.cache
def _jax():
    """The jax module, imported on first use (this module is imported before JAX is needed)."""
    import jax

    return jax


def cached_jit(fun=None, *, static_argnames=()):
    """``jax.jit`` whose traced and lowered programs persist across processes (module
    section above); use as ``@cached_jit`` or ``@cached_jit(static_argnames=(...))``."""
    if fun is None:
        return lambda f: _CachedJit(f, static_argnames)
    return _CachedJit(fun, static_argnames)
