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


# --- Programs compiled once, loaded without tracing or lowering --------------------------
#
# The persistent cache above saves XLA's compile, but every process still traces and
# lowers each jitted function before it can look the program up (and hashes the lowered
# module to find it): for the IK solver, the path planner or the servo step that is
# 0.05-0.5 s each on a 2-core machine, most of a warm command's fixed cost. :func:`cached_jit`
# stores the *compiled* executable itself (``jax.experimental.serialize_executable``,
# pickled beside the compile cache), keyed by the function, the jaxsoft sources, the JAX
# and jaxlib versions, the backend, the host CPU's features, the static arguments and the
# argument shapes; a later process deserialises it and calls it: no trace, no lowering, no
# cache-key hash (and no LAPACK set-up, which imports SciPy, for programs without LAPACK
# calls). It is the program ``jax.jit`` compiles, so the same numbers. Anything it cannot
# store (a serialisation error) is compiled in-process as ``jax.jit`` would, and a stored
# file that does not load is compiled again.

AOT_SUBDIR = "aot"
_source_digest: str | None = None


def sources_digest() -> str:
    """Digest of every jaxsoft source file (a changed line anywhere invalidates the stored programs)."""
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


@functools.cache
def _host_digest() -> str:
    """The backend, the CPU and the XLA flags the executables were compiled for (machine
    code: a cache folder shared with another CPU or other compiler options must not hand
    it this one's programs)."""
    import hashlib

    import jax

    backend = jax.devices()[0].client
    flags = ""
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((line for line in f if line.startswith(("flags", "Features"))), "")
    except OSError:
        pass
    import platform

    # XLA_FLAGS: compiler options (the tests compile with --xla_backend_optimization_level=0)
    text = repr((jax.__version__, jax.lib.__version__, backend.platform, backend.platform_version,
                 jax.devices()[0].device_kind, platform.machine(), flags, os.environ.get("XLA_FLAGS", "")))
    return hashlib.sha256(text.encode()).hexdigest()


def _aot_dir() -> Path | None:
    import jax

    d = jax.config.jax_compilation_cache_dir
    return Path(d) / AOT_SUBDIR if d else None


class _CachedJit:
    """``jax.jit(fun, static_argnames=...)`` whose compiled programs persist (see above).

    Per call: the program of the last call with the same static arguments runs if it takes
    the arguments (a compiled program checks their structure, shapes and dtypes, as
    ``jax.jit`` does; like it, it takes a Python scalar for a float32 scalar); otherwise the
    signature (pytree structure, static arguments, each leaf's shape and dtype) picks this
    process's compiled program, and a new signature loads the stored one or lowers and
    compiles it and stores it. Inside another trace (a vmap, a jit around it) or with the cache off it is
    plain ``jax.jit``. Static arguments may be given by keyword or by position."""

    def __init__(self, fun, static_argnames=()):
        import inspect

        import jax

        self._fun = fun
        self._static = tuple(static_argnames)
        self._static_set = frozenset(self._static)
        self._jit = jax.jit(fun, static_argnames=self._static)
        self._name = f"{fun.__module__}.{fun.__qualname__}"
        code = getattr(fun, "__code__", None)  # two lambdas of a module share a name, not a line
        self._where = f"{code.co_filename}:{code.co_firstlineno}" if code is not None else ""
        self._compiled: dict = {}  # signature -> compiled program
        self._last: dict = {}  # static arguments -> the program of the last call with them
        self._jit_ran = False  # whether self._jit ran (its cache also holds the programs lowered here)
        positional = (inspect.Parameter.POSITIONAL_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)
        params = list(inspect.signature(fun).parameters.values())
        self._static_pos = tuple((i, p.name) for i, p in enumerate(params)
                                 if p.name in self._static and p.kind in positional)
        functools.update_wrapper(self, fun)

    def lower(self, *args, **kwargs):
        return self._jit.lower(*args, **kwargs)

    def _cache_size(self) -> int:
        """Programs compiled or loaded in this process (stored ones, and jax.jit's where it ran)."""
        return len(self._compiled) + (self._jit._cache_size() if self._jit_ran else 0)

    def __call__(self, *args, **kwargs):
        # Per call, so cheap: one config read (not _aot_dir's Path, 11 us of a 0.2 ms IK solve).
        config = _jax().config
        if not config.jax_compilation_cache_dir or not outside_traces():
            self._jit_ran = True
            return self._jit(*args, **kwargs)
        dyn_args, dyn_kwargs, static = self._split_static(args, kwargs) if self._static else (args, kwargs, ())
        last = self._last.get(static)
        if last is not None:  # the program of the last call with these static arguments, most often the one
            try:
                return last(*dyn_args, **dyn_kwargs)
            except TypeError:  # another structure, shape or dtype (the program checks its arguments)
                pass
        leaves, treedef, sig = self._signature(dyn_args, dyn_kwargs, static)
        compiled = self._compiled.get(sig)
        if compiled is None:
            compiled = self._compiled[sig] = self._load_or_compile(args, kwargs, static, leaves, treedef)
        self._last[static] = compiled
        return compiled(*dyn_args, **dyn_kwargs)

    @staticmethod
    def _signature(dyn_args, dyn_kwargs, static):
        """(leaves, treedef, the signature that picks the compiled program) of a call's dynamic arguments."""
        leaves, treedef = _flatten((dyn_args, dyn_kwargs))
        return leaves, treedef, (treedef, static, _jax().config.jax_enable_x64, tuple(map(_leaf_signature, leaves)))

    def _split_static(self, args, kwargs):
        """(args, kwargs) without the static arguments, and those as sorted (name, value) pairs."""
        names = self._static_set
        static = sorted((k, v) for k, v in kwargs.items() if k in names) if kwargs else []
        if static:
            kwargs = {k: v for k, v in kwargs.items() if k not in names}
        if self._static_pos and len(args) > self._static_pos[0][0]:  # given by position
            drop = {i: name for i, name in self._static_pos if i < len(args)}
            static = sorted(static + [(name, args[i]) for i, name in drop.items()])
            args = tuple(a for i, a in enumerate(args) if i not in drop)
        return args, kwargs, tuple(static)

    def is_stored(self, *args, **kwargs) -> bool:
        """Whether the program of this call is in this process or stored (a caller that
        compiles a program ahead of its first use, so that no compile comes in the middle
        of a loop, can skip running it then: a later process loads it in milliseconds)."""
        if not _jax().config.jax_compilation_cache_dir or not outside_traces():
            return False
        dyn_args, dyn_kwargs, static = self._split_static(args, kwargs) if self._static else (args, kwargs, ())
        leaves, treedef, sig = self._signature(dyn_args, dyn_kwargs, static)
        if sig in self._compiled:
            return True
        try:
            import pickle

            return _program_path(_aot_dir(), pickle.loads(self._pointer(static, leaves, treedef).read_bytes())).exists()
        except Exception:  # noqa: BLE001 - no pointer, or a broken one
            return False

    def _pointer(self, static, leaves, treedef) -> Path:
        """The file naming the stored program of a signature."""
        import hashlib

        import jax

        avals = tuple(str(_jax_core().shaped_abstractify(x)) for x in leaves)
        key_text = repr((self._name, self._where, sources_digest(), _host_digest(), bool(jax.config.jax_enable_x64),
                         str(treedef), repr(static), avals))
        return _aot_dir() / f"{self._fun.__qualname__}-{hashlib.sha256(key_text.encode()).hexdigest()[:32]}.pkl"

    def _load_or_compile(self, args, kwargs, static, leaves, treedef):
        """The compiled program of the call ``(args, kwargs)`` (static arguments included),
        whose dynamic leaves are ``leaves`` in ``treedef``: loaded from the stored files,
        else lowered and then loaded (the same program stored under other sources) or
        compiled, and stored."""
        import hashlib
        import logging
        import pickle

        log = logging.getLogger(__name__)
        directory = _aot_dir()
        pointer = self._pointer(static, leaves, treedef)
        try:
            if pointer.exists():
                return _load_program(directory, pickle.loads(pointer.read_bytes()), treedef)
        except Exception as exc:  # noqa: BLE001 - a stale or broken file: lower again
            log.info("%s: stored program %s not loaded (%s: %s)", self._name, pointer.name, type(exc).__name__, exc)
        lowered = self._jit.lower(*args, **kwargs)
        text = lowered.as_text()
        # the output structure pickled (a PyTreeDef pickles, its node classes by reference);
        # "lapack": the program calls LAPACK, whose entry points a process sets up when it
        # lowers a LAPACK call (the loaded program is not lowered: _load_program does it)
        meta = {"function": self._name, "out": lowered.out_tree, "lapack": "lapack" in text,
                "program": hashlib.sha256((_host_digest() + text).encode()).hexdigest()[:40]}
        try:
            compiled = _load_program(directory, meta, treedef)  # lowered the same under other sources
        except Exception:  # noqa: BLE001 - not stored yet
            compiled = _compile_and_store(lowered, directory, meta, treedef, log)
        from jaxsoft.files import atomic_open

        try:
            with atomic_open(pointer, "wb") as f:
                pickle.dump(meta, f)
        except Exception as exc:  # noqa: BLE001 - an unpicklable output structure, a full disk
            log.info("%s: %s not written (%s: %s)", self._name, pointer.name, type(exc).__name__, exc)
        return compiled


def _program_path(directory: Path, meta: dict) -> Path:
    return directory / "programs" / f"{meta['program']}.exe"


def _load_program(directory: Path, meta: dict, in_tree):
    """The stored executable of ``meta`` (a pointer file's content) as a ``jax.stages.Compiled``."""
    import pickle

    import jax
    from jax.experimental import serialize_executable

    stored = pickle.loads(_program_path(directory, meta).read_bytes())
    if meta.get("lapack", True):  # without it the program's LAPACK calls jump to null (a segfault)
        from jax._src.lax.linalg import initialize_lapack

        initialize_lapack()
    by_id = {d.id: d for d in jax.devices()}
    return serialize_executable.deserialize_and_load(stored["exe"], in_tree, meta["out"],
                                                     execution_devices=[by_id[i] for i in stored["devices"]])


def _compile_and_store(lowered, directory: Path, meta: dict, in_tree, log):
    """``lowered`` compiled, and stored under ``meta["program"]``. Compiled afresh, past JAX's
    persistent cache: an executable that cache hands back serialises without parts of its
    code (a later process's call failed with "Function ... not found")."""
    import pickle

    from jax._src import compilation_cache
    from jax._src.config import enable_compilation_cache as jax_cache_on
    from jax.experimental import serialize_executable

    compilation_cache.reset_cache()  # JAX decides once whether the cache is used: decide again
    try:
        with jax_cache_on(False):
            compiled = lowered.compile()
    finally:
        compilation_cache.reset_cache()
    try:
        exe, tree, _ = serialize_executable.serialize(compiled)
        if tree != in_tree:
            raise TypeError(f"input structure {tree} is not the call's {in_tree}")
        from jaxsoft.files import atomic_open

        path = _program_path(directory, meta)
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_open(path, "wb") as f:
            # pickled: the file is this user's own cache, like the compiled programs beside it
            pickle.dump({"exe": exe, "devices": [d.id for d in compiled.runtime_executable().local_devices()]}, f)
    except Exception as exc:  # noqa: BLE001 - never worse than jax.jit
        log.info("%s: compiled program not stored (%s: %s)", meta["function"], type(exc).__name__, exc)
    return compiled


def _leaf_signature(x):
    """What of an argument leaf selects the compiled program: shape and dtype (and weak
    type). A NumPy array's own dtype (jit narrows 64-bit ones unless x64: the call's
    signature holds that flag)."""
    if type(x) is _np().ndarray:
        return x.shape, x.dtype
    aval = getattr(x, "aval", None)  # a jax.Array
    if aval is not None:
        return aval.shape, aval.dtype, aval.weak_type
    return _jax_core().shaped_abstractify(x)  # Python and NumPy scalars


@functools.cache
def _np():
    import numpy

    return numpy


def _flatten(tree):
    return _jax().tree_util.tree_flatten(tree)


@functools.cache
def _jax_core():
    from jax._src import core

    return core


def outside_traces() -> bool:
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


def device_arrays(tree):
    """``tree`` with its NumPy leaves placed on the device once, in the dtype jit would
    convert them to (float64 -> float32 unless x64), so that a program called many times
    with the same arguments (a robot, gains) does not convert and copy them every call
    (Kaa's servo step: 0.58-0.71 -> 0.42-0.50 ms at load 14). The same values as jit's own
    conversion, so the same results."""
    jax = _jax()

    def put(x):
        if type(x) is _np().ndarray:
            return jax.device_put(x.astype(jax.dtypes.canonicalize_dtype(x.dtype), copy=False))
        return x

    return jax.tree_util.tree_map(put, tree)


def cached_jit(fun=None, *, static_argnames=()):
    """``jax.jit`` whose compiled programs persist across processes (module section
    above); use as ``@cached_jit`` or ``@cached_jit(static_argnames=(...))``."""
    if fun is None:
        return lambda f: _CachedJit(f, static_argnames)
    return _CachedJit(fun, static_argnames)
