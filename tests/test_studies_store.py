"""The study database: one row per run, never duplicated, never partial; several writers at once."""

from __future__ import annotations

import multiprocessing
import os
import sqlite3
import subprocess
import sys
import time

import pytest
from test_studies_support import killed_rows

from jaxsoft.errors import StudyDatabaseError
from jaxsoft.studies import RunRecord, StudyStore


def record(study="s", key="k0", status="ok", seed=0, score=1.0, **kw):
    return RunRecord(study=study, sweep="main", run_key=key, setting_key="set", task_name="t", task_path="t.toml",
                     task_hash="h", overrides={"population": 8}, seed=seed, status=status,
                     score=score if status == "ok" else None, error=None if status == "ok" else "boom",
                     bases=[{"arm": "kaa", "xyz": [0.1, 0.2, 0.3], "euler_xzx_deg": [0.0, 45.0, 0.0]}],
                     history_max=[0.5, float(score)], timings={"optimize_s": 0.25}, feasible=True, **kw)


def test_round_trip_and_uniqueness(tmp_path):
    with StudyStore(tmp_path / "db.sqlite") as store:
        r = record(verify={"arms": [{"arm": "kaa", "max_pos_err_m": 1e-4}]}, verify_pos_err_m=1e-4)
        assert store.insert(r)
        assert not store.insert(record(score=2.0))  # an ok row stays
        assert store.records() == [r]
        # A failed run is replaced by a later success (a retry), never the other way round.
        assert store.insert(record(key="k1", status="failed"))
        assert not store.insert(record(key="k1", status="failed"))
        assert store.insert(record(key="k1", score=3.0))
        assert not store.insert(record(key="k1", status="failed"))
        assert [x.score for x in store.records()] == [1.0, 3.0]
        assert store.finished_keys("s") == {"k0", "k1"}
        assert store.records("other") == []
        store.register_study("s", source="s.toml", run_keys=["k0", "k1", "k2", "k3", "k4"])
        (st,) = store.studies()
        assert (st["name"], st["n_runs"], st["done"], st["ok"], st["failed"]) == ("s", 5, 2, 2, 0)
        store.register_study("s", source="t.toml", run_keys=["k1", "k9"])  # another file of the study: its runs
        (st,) = store.studies()
        assert (st["source"], st["n_runs"], st["done"], st["ok"]) == ("t.toml", 2, 1, 2)
        assert store.integrity_check() == "ok"
    with sqlite3.connect(tmp_path / "db.sqlite") as db:
        assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"


def test_not_a_database(tmp_path):
    bad = tmp_path / "notes.sqlite"
    bad.write_text("hello, this is not SQLite " * 100)
    with pytest.raises(StudyDatabaseError, match="not a study database"):
        StudyStore(bad)
    with pytest.raises(StudyDatabaseError, match="no such study database"):
        StudyStore(tmp_path / "missing.sqlite", create=False)
    # Reading (report, status) never turns a user's file into a database: an empty file,
    # a text file and another program's SQLite database are refused and left as they were.
    empty, other = tmp_path / "empty.sqlite", tmp_path / "other.sqlite"
    empty.touch()
    with sqlite3.connect(other) as db:
        db.execute("CREATE TABLE notes (text)")
    for path in (empty, bad, other):
        before = path.read_bytes()
        with pytest.raises(StudyDatabaseError, match="not a study database"):
            StudyStore(path, create=False)
        assert path.read_bytes() == before


def _writer(path, study, n):
    with StudyStore(path) as store:
        for i in range(n):
            store.insert(record(study=study, key=f"k{i}", seed=i, score=float(i)))


def test_two_studies_write_one_database_at_once(tmp_path):
    path = tmp_path / "db.sqlite"
    ctx = multiprocessing.get_context("spawn")
    procs = [ctx.Process(target=_writer, args=(path, name, 150)) for name in ("a", "b", "a")]  # "a" twice
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
        assert p.exitcode == 0
    with StudyStore(path) as store:
        assert store.integrity_check() == "ok"
        for name in ("a", "b"):
            rows = store.records(name)
            assert sorted(r.seed for r in rows) == list(range(150))  # all there, none twice
            assert all(r.score == float(r.seed) and r.bases == record().bases for r in rows)


WRITE_FOREVER = """
import sys
from test_studies_store import record
from jaxsoft.studies import StudyStore
store = StudyStore(sys.argv[1])
i = 0
while True:
    store.insert(record(key=f"k{i}", seed=i, score=float(i), result={"pad": "x" * 20000}))
    i += 1
"""


def test_sigkill_mid_write_leaves_only_whole_rows(tmp_path):
    path = tmp_path / "db.sqlite"
    env = dict(os.environ, PYTHONPATH=os.path.dirname(__file__) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    for delay in (0.4, 0.7):
        proc = subprocess.Popen([sys.executable, "-c", WRITE_FOREVER, str(path)], env=env)
        deadline = time.time() + 60
        while time.time() < deadline:
            if path.exists():
                with StudyStore(path) as store:
                    if len(store.finished_keys("s")) >= 20 * (delay > 0.5) + 20:
                        break
            time.sleep(0.05)
        time.sleep(delay)
        rows = killed_rows(proc, path)
        assert rows and len({r.run_key for r in rows}) == len(rows)
        assert all(r.score == float(r.seed) and r.result["pad"] == "x" * 20000 for r in rows)
        assert sorted(r.seed for r in rows) == list(range(len(rows)))  # nothing lost in between
