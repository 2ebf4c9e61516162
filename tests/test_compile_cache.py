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
