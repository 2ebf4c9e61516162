"""Saving, loading and caching tables: round trip, refusal of truncated, corrupted and
mismatched files with one clear message, atomic writes, the cache, and the CLI."""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
import pytest

import jaxsoft
from jaxsoft.cli.main import main as cli
from jaxsoft.errors import TableFileError
from jaxsoft.tables import Table, TableSpec, build_table, get_table, load_table, save_table
from jaxsoft.tables import store
from jaxsoft.tables.store import cache_dir, cache_path

SPEC = TableSpec(lower=(-1.1, -1.1, -1.1), upper=(1.1, 1.1, 1.1), d_xyz=(0.2, 0.2, 0.2), d_rot=2 * math.pi,
                 dq=math.radians(20))


@pytest.fixture(scope="module")
def table(king_louie):
    return build_table(king_louie, SPEC, progress=False)


def synthetic(spec=None, seed=0):
    """A table with random values (no build), for the file-format tests."""
    spec = spec or TableSpec(lower=(0, 0, 0), upper=(1, 1, 1), d_xyz=(0.1, 0.1, 0.1), d_rot=math.radians(60))
    rng = np.random.default_rng(seed)
    reached = rng.random(spec.size) < 0.1
    val = lambda scale: jnp.asarray(np.where(reached, rng.random(spec.size) * scale, 0).astype(np.float32))
    hits = jnp.asarray(np.where(reached, rng.integers(1, 50, spec.size), 0).astype(np.int32))
    return Table(reached=jnp.asarray(reached), w_max=val(0.3), payload_at_w=val(20), payload_best=val(30), hits=hits,
                 spec=spec, robot_name="kaa", robot_fingerprint="0123456789abcdef", n_configurations=1000,
                 n_outside=17)


def assert_same(a, b):
    assert a.spec == b.spec and a.robot_name == b.robot_name and a.robot_fingerprint == b.robot_fingerprint
    assert a.gravity_base == b.gravity_base and a.n_configurations == b.n_configurations and a.n_outside == b.n_outside
    for name in ("reached", "w_max", "payload_at_w", "payload_best", "hits"):
        np.testing.assert_array_equal(np.asarray(getattr(a, name)), np.asarray(getattr(b, name)))


def test_round_trip(tmp_path, table, king_louie):
    path = save_table(table, tmp_path / "kl.jxtable")
    assert_same(table, load_table(path, robot=king_louie, spec=SPEC))
    assert [p.name for p in tmp_path.iterdir()] == ["kl.jxtable"]  # no temporary file left behind
    assert table.n_reached > 50


def test_truncated_file_is_refused(tmp_path):
    path = save_table(synthetic(), tmp_path / "t.jxtable")
    data = path.read_bytes()
    for cut in (len(data) // 2, len(data) - 10, 100):
        bad = tmp_path / f"cut{cut}.jxtable"
        bad.write_bytes(data[:cut])
        with pytest.raises(TableFileError, match=str(bad.name)) as exc:
            load_table(bad)
        assert "\n" not in str(exc.value)


def test_corrupted_file_is_refused(tmp_path):
    path = save_table(synthetic(), tmp_path / "t.jxtable")
    data = bytearray(path.read_bytes())
    for pos in (40, 200, len(data) // 3, len(data) // 2, 2 * len(data) // 3):  # header, then arrays
        bad = tmp_path / f"flip{pos}.jxtable"
        d = bytearray(data)
        d[pos] ^= 0xFF
        bad.write_bytes(bytes(d))
        with pytest.raises(TableFileError, match="corrupted|checksum|truncated|not a jaxsoft"):
            load_table(bad)


def test_tampered_values_fail_the_checksum(tmp_path):
    """One value changed in the arrays region (header intact): the arrays' CRC-32 catches it."""
    path = save_table(synthetic(), tmp_path / "t.jxtable")
    data = bytearray(path.read_bytes())
    data[-8] ^= 0x01
    bad = tmp_path / "tampered.jxtable"
    bad.write_bytes(bytes(data))
    with pytest.raises(TableFileError, match="checksum"):
        load_table(bad)
    (tmp_path / "long.jxtable").write_bytes(path.read_bytes() + b"x")
    with pytest.raises(TableFileError, match="after the arrays"):
        load_table(tmp_path / "long.jxtable")


def test_not_a_table_and_missing_file(tmp_path):
    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(3))
    with pytest.raises(TableFileError, match="not a jaxsoft table"):
        load_table(other)
    with pytest.raises(TableFileError, match="no such table file"):
        load_table(tmp_path / "missing.jxtable")
    text = tmp_path / "text.jxtable"
    text.write_text("hello")
    with pytest.raises(TableFileError, match="not a jaxsoft table"):
        load_table(text)


def test_mismatched_robot_or_spec_is_refused(tmp_path, table, king_louie):
    path = save_table(table, tmp_path / "kl.jxtable")
    with pytest.raises(TableFileError, match="fingerprint"):
        load_table(path, robot=jaxsoft.load_robot("kaa"))
    with pytest.raises(TableFileError, match="fingerprint"):  # same arm, other joint limits
        half = king_louie.with_limits(np.asarray(king_louie.q_min) * 0.5, np.asarray(king_louie.q_max) * 0.5, "half")
        load_table(path, robot=half)
    with pytest.raises(TableFileError, match="another spec"):
        load_table(path, spec=TableSpec(**{**SPEC.to_dict(), "d_xyz": (0.1, 0.1, 0.1)}))


def test_failed_write_leaves_no_partial_file(tmp_path, monkeypatch):
    path = tmp_path / "t.jxtable"
    save_table(synthetic(seed=1), path)
    before = path.read_bytes()

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(store.os, "fsync", boom)
    with pytest.raises(OSError):
        save_table(synthetic(seed=2), path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["t.jxtable"]


def test_cache_builds_once_then_loads(tmp_path, king_louie, monkeypatch, caplog):
    calls, events = [], []
    real = store.load_table
    monkeypatch.setattr(store, "load_table", lambda *a, **k: calls.append(1) or real(*a, **k))
    t1 = get_table(king_louie, SPEC, cache_dir=tmp_path)
    path = cache_path(king_louie, SPEC, tmp_path)
    assert path.exists() and king_louie.fingerprint() in path.name and SPEC.spec_hash() in path.name
    assert not calls
    t2 = get_table(king_louie, SPEC, cache_dir=tmp_path, progress=events.append)
    assert calls == [1]
    assert_same(t1, t2)
    # one event as it starts reading, one when done; both name the robot
    assert [(e.stage, e.done, e.total) for e in events] == [("tables", 0, 1), ("tables", 1, 1)]
    assert all(king_louie.name in e.message for e in events) and "cache" in events[-1].message
    # a corrupted cache file is rebuilt, not used, and the library says so through logging
    path.write_bytes(path.read_bytes()[:200])
    with caplog.at_level("WARNING", logger="jaxsoft.tables.store"):
        t3 = get_table(king_louie, SPEC, cache_dir=tmp_path)
    assert_same(t1, t3)
    assert "rebuilding" in caplog.text and "truncated" in caplog.text
    load_table(path, robot=king_louie, spec=SPEC)


def test_cache_directory_default_and_override(tmp_path, monkeypatch):
    monkeypatch.delenv("JAXSOFT_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "xdg" / "jaxsoft" / "tables"
    monkeypatch.setenv("JAXSOFT_CACHE", str(tmp_path / "env"))
    assert cache_dir() == tmp_path / "env"
    assert cache_dir(tmp_path / "arg") == tmp_path / "arg"


def test_cli_build_and_info(tmp_path, capsys):
    out = tmp_path / "kl.jxtable"
    rc = cli(["tables", "build", "--robot", "king_louie", "--d-xyz", "0.2", "--dq-deg", "20", "--out", str(out),
              "--no-progress"])
    assert rc == 0 and out.exists()
    assert "bins reached" in capsys.readouterr().out
    assert cli(["tables", "info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "king_louie" in text and "bins reached" in text
    assert cli(["tables", "info", str(out), "--json"]) == 0
    import json

    info = json.loads(capsys.readouterr().out)
    assert info["configurations"] == 10_000 and info["spec"]["sampling"] == "grid"
    # a bad file or a bad option: one line, exit code 2
    out.write_bytes(out.read_bytes()[:300])
    assert cli(["tables", "info", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and str(out) in err
    assert cli(["tables", "build", "--robot", "kaa", "--d-rot-deg", "25"]) == 2
    assert "command line: field '--d-rot-deg'" in capsys.readouterr().err  # the flag, not the spec's field
