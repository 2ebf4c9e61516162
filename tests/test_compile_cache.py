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
