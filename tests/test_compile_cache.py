"""The persistent compilation cache: where it goes, how to turn it off."""

from __future__ import annotations

import jax

from jaxsoft.compile_cache import compilation_cache_dir, enable_compilation_cache


def test_cache_dir_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("JAXSOFT_COMPILE_CACHE", "off")
    assert compilation_cache_dir() is None and enable_compilation_cache() is None
    monkeypatch.setenv("JAXSOFT_COMPILE_CACHE", str(tmp_path / "xla"))
    assert compilation_cache_dir() == tmp_path / "xla"
    monkeypatch.delenv("JAXSOFT_COMPILE_CACHE")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert compilation_cache_dir() == tmp_path / "jaxsoft" / "xla"
    for on in ("on", "ON", "1", "yes", "true"):  # the default folder, not a folder named "on"
        monkeypatch.setenv("JAXSOFT_COMPILE_CACHE", on)
        assert compilation_cache_dir() == tmp_path / "jaxsoft" / "xla"


def test_enable_sets_jax_config(tmp_path):
    before = jax.config.jax_compilation_cache_dir
    try:
        assert enable_compilation_cache(tmp_path / "c") == tmp_path / "c"
        assert (tmp_path / "c").is_dir() and jax.config.jax_compilation_cache_dir == str(tmp_path / "c")
    finally:
        jax.config.update("jax_compilation_cache_dir", before)


def test_library_turns_the_cache_on_at_first_use(tmp_path):
    """From Python, not only from the command line: on at the first use of the API, in
    $JAXSOFT_COMPILE_CACHE; "off" opts out; a folder the user gave JAX wins."""
    import os
    import subprocess
    import sys

    code = ("import jaxsoft, jax; jaxsoft.load_robot; print(jax.config.jax_compilation_cache_dir)")
    env = {k: v for k, v in os.environ.items() if k not in ("JAXSOFT_COMPILE_CACHE", "JAX_COMPILATION_CACHE_DIR")}

    def run(**extra):
        out = subprocess.run([sys.executable, "-c", code], env=env | extra, capture_output=True, text=True, check=True)
        return out.stdout.strip()

    assert run(JAXSOFT_COMPILE_CACHE=str(tmp_path / "xla")) == str(tmp_path / "xla")
    assert (tmp_path / "xla").is_dir()
    assert run(JAXSOFT_COMPILE_CACHE="off") == "None"
    assert run(JAXSOFT_COMPILE_CACHE=str(tmp_path / "xla"), JAX_COMPILATION_CACHE_DIR=str(tmp_path / "mine")) == str(
        tmp_path / "mine")


def run_json(code: str, cache: str, *args: str) -> dict:
    """``python -c code args`` with ``JAXSOFT_COMPILE_CACHE=cache`` (and no JAX cache folder
    of the caller's): the JSON of its last printed line; its stderr in the failure."""
    import json
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"} | {"JAXSOFT_COMPILE_CACHE": cache}
    out = subprocess.run([sys.executable, "-c", code, *args], env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_cached_jit_exports_once_and_loads_without_tracing(tmp_path):
    """cached_jit: the first process traces and compiles the program and stores it, a
    second one loads it without tracing the function; the results equal jax.jit's bit for
    bit (a typed key, a static argument, a named tuple, a dict and None in the output);
    inside vmap, and with the cache off, it is plain jax.jit."""
    code = """
import json, typing, jax, jax.numpy as jnp, numpy as np
from jaxsoft.compile_cache import cached_jit, enable_compilation_cache
enable_compilation_cache()
class Out(typing.NamedTuple):
    y: jax.Array
    extra: dict
traced = []
def f(x, key, *, n):
    traced.append(1)
    return Out(jnp.sin(x) * n + jax.random.normal(key, x.shape), {"s": jnp.sum(x), "none": None})
g = cached_jit(f, static_argnames=("n",))
x, key = np.linspace(0, 1, 5, dtype=np.float32), jax.random.key(3)
out = g(x, key, n=2)
n_traced = len(traced)
ref = jax.jit(f, static_argnames=("n",))(x, key, n=2)
same = bool(np.array_equal(out.y, ref.y) and out.extra["s"] == ref.extra["s"] and out.extra["none"] is None)
batched = jax.vmap(lambda v: g(v, key, n=2).y)(np.stack([x, x]))
print(json.dumps({"traced": n_traced, "same": same, "type": type(out).__name__,
                  "vmap": bool(np.array_equal(batched[1], ref.y))}))
"""
    def run(cache):
        return run_json(code, cache)

    first = run(str(tmp_path / "xla"))
    assert first == {"traced": 1, "same": True, "type": "Out", "vmap": True}
    assert len(list((tmp_path / "xla" / "aot").glob("f-*.pkl"))) == 1
    assert len(list((tmp_path / "xla" / "aot" / "programs").glob("*.exe"))) == 1
    assert run(str(tmp_path / "xla")) == {"traced": 0, "same": True, "type": "Out", "vmap": True}


def test_cached_jit_without_a_cache_is_jax_jit():
    import jax.numpy as jnp

    from jaxsoft.compile_cache import cached_jit

    traced = []

    def f(x, *, n):
        traced.append(1)
        return jnp.cos(x) * n

    g = cached_jit(f, static_argnames=("n",))
    before = jax.config.jax_compilation_cache_dir
    try:
        jax.config.update("jax_compilation_cache_dir", None)
        assert float(g(jnp.float32(0.0), n=3)) == 3.0 and float(g(jnp.float32(0.5), n=3)) == float(jnp.cos(0.5) * 3)
        assert len(traced) == 1 and g._cache_size() == 1
    finally:
        jax.config.update("jax_compilation_cache_dir", before)


def test_cached_jit_stores_a_complete_program_when_jax_cache_has_it(tmp_path):
    """A program already in JAX's persistent cache (compiled there by plain jax.jit) is
    compiled afresh for cached_jit's store: JAX hands its cached executables back in a form
    whose serialisation misses parts of the code (a later process's call failed with
    "Function ... not found"). The later process loads it, does not trace, and gets
    jax.jit's numbers; arguments of another shape, dtype or structure, and static
    arguments given by position or keyword, each get their own program; is_stored tells
    whether a call's program is stored, without loading it."""
    code = """
import json, sys, jax, jax.numpy as jnp, numpy as np
from jaxsoft.compile_cache import cached_jit, enable_compilation_cache
enable_compilation_cache()
traced = []
def f(x, n, y):
    traced.append(1)
    return jnp.where(x > 0.5, jnp.cos(x * n), jnp.sin(x) + y), (jnp.argmax(x) + n).astype(jnp.float32)
ref = jax.jit(f, static_argnames=("n",))
if sys.argv[1] == "jit":
    ref(np.linspace(0, 1, 7, dtype=np.float32), 3, np.float32(2.0))
    print(json.dumps({}))
    sys.exit()
g = cached_jit(f, static_argnames=("n",))
stored = g.is_stored(np.linspace(0, 1, 7, dtype=np.float32), 3, np.float32(2.0))
untouched = g._cache_size() == 0  # is_stored loads nothing
calls = [((np.linspace(0, 1, 7, dtype=np.float32), 3, np.float32(2.0)), {}),
         ((np.linspace(0, 1, 9, dtype=np.float32),), {"n": 3, "y": np.float32(2.0)}),
         ((np.linspace(0, 1, 7, dtype=np.float32),), {"n": 4, "y": np.float32(2.0)}),
         ((np.arange(7, dtype=np.int32), 3, np.float32(2.0)), {}),
         ((np.linspace(0, 1, 7, dtype=np.float32), 3, np.float32(2.0)), {})]
same = []
for a, k in calls:
    out, want = g(*a, **k), ref(*a, **k)
    same.append(all(o.dtype == w.dtype and np.array_equal(o, w) for o, w in zip(out, want)))
print(json.dumps({"traced": len(traced), "same": same, "programs": g._cache_size(), "stored": stored,
                  "untouched": untouched, "stored_now": g.is_stored(np.arange(9, dtype=np.float32), n=3, y=2.0)}))
"""
    def run(mode):
        return run_json(code, str(tmp_path / "xla"), mode)

    run("jit")  # JAX's cache holds the first call's program
    first = run("cached")
    assert first["same"] == [True] * 5 and first["programs"] == 4 and not first["stored"] and first["untouched"]
    assert not first["stored_now"]  # y a Python float: another signature
    later = run("cached")
    assert later == {"traced": 4, "same": [True] * 5, "programs": 4, "stored": True, "untouched": True,
                     "stored_now": False}  # only ref traced, never g


def test_cached_jit_program_with_lapack_loads_in_a_new_process(tmp_path):
    """A stored program that calls LAPACK (an SVD here, as the calibration's) runs in a
    process that never lowered a LAPACK call (its entry points are set up on load: they
    were null, and the call segfaulted); one without LAPACK does not import SciPy."""
    code = """
import json, sys, jax, jax.numpy as jnp, numpy as np
from jaxsoft.compile_cache import cached_jit, enable_compilation_cache
enable_compilation_cache()
g = cached_jit(lambda a: jnp.linalg.svd(a)[1])
h = cached_jit(lambda a: jnp.sin(a) * 2)
x = np.diag(np.float32([3, 2, 1]))
y = h(x).tolist()
print(json.dumps({"scipy_after_h": "scipy.linalg" in sys.modules, "sv": g(x).tolist(), "h": y}))
"""
    first = run_json(code, str(tmp_path / "xla"))
    assert first["sv"] == [3.0, 2.0, 1.0]
    later = run_json(code, str(tmp_path / "xla"))
    assert later == first | {"scipy_after_h": False}
