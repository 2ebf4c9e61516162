"""The study database: one SQLite file, one row per finished run.

Why SQLite: embedded (a file, nothing to run), transactional, readable by any tool, and
safe for several writers at once. Settings: write-ahead log (``journal_mode=WAL``:
readers never block the writer), ``synchronous=FULL`` (a committed row survives a power
cut too; it costs one fsync per run, a run takes seconds), and ``BEGIN IMMEDIATE`` for
each write with a busy timeout, so two studies writing one file at once wait for each
other instead of failing or corrupting it.

Each record is written in one transaction when its run has finished: a process killed
at any moment leaves every earlier row whole and no partial one. Rows are unique by
(study, run_key), so a resumed study, or the same study started twice, never duplicates
a row: an ``ok`` row is never replaced; a ``failed`` one only by a retry of the run.
"""

from __future__ import annotations

import contextlib
import datetime
import json
import sqlite3
from pathlib import Path

from jaxsoft.errors import StudyDatabaseError
from jaxsoft.studies.record import FAILED, FIELDS, JSON_FIELDS, OK, RunRecord

SCHEMA_VERSION = 1
_INTEGER = {"seed", "population", "generations", "verify_perturb", "pid"}
_BOOL = {"ik_check", "feasible", "ik_follows"}
_REAL = {"perturb_m", "perturb_deg", "mutation_prob", "object_mass_kg", "score", "verify_pos_err_m",
         "verify_rot_err_deg", "perturbed_pos_err_m", "perturbed_rot_err_deg", "run_s"}
_NOT_NULL = {"study", "sweep", "run_key", "setting_key", "task_name", "task_path", "task_hash", "overrides", "seed",
             "status"}


def _column(name: str) -> str:
    typ = "INTEGER" if name in _INTEGER | _BOOL else "REAL" if name in _REAL else "TEXT"
    return f"{name} {typ}" + (" NOT NULL" if name in _NOT_NULL else "")


_SCHEMA = f"""
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS studies (
    name TEXT PRIMARY KEY, source TEXT, description TEXT, n_runs INTEGER, updated_at TEXT);
CREATE TABLE IF NOT EXISTS planned (study TEXT NOT NULL, run_key TEXT NOT NULL, PRIMARY KEY (study, run_key));
CREATE TABLE IF NOT EXISTS runs (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    {", ".join(_column(f) for f in FIELDS)},
    recorded_at TEXT NOT NULL,
    CHECK (status IN ('{OK}', '{FAILED}')),
    UNIQUE (study, run_key));
CREATE INDEX IF NOT EXISTS runs_setting ON runs (study, setting_key);
"""


class StudyStore(contextlib.AbstractContextManager):
    """A study database at ``path`` (created with its folder if missing).

    ``timeout_s``: how long a write waits for another writer before giving up.
    Use as a context manager, or call :meth:`close`.
    """

    def __init__(self, path, *, timeout_s: float = 60.0, create: bool = True):
        self.path = Path(path)
        if not create and not self.path.is_file():
            raise StudyDatabaseError(f"{self.path}: no such study database (run `jaxsoft study run` first)")
        if not create:
            _check_study_database(self.path)  # before anything writes: never turn a user's file into one
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            # isolation_level=None: no implicit transactions; every write opens its own.
            self._db = sqlite3.connect(self.path, timeout=timeout_s, isolation_level=None)
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=FULL")
            self._setup()
        except sqlite3.DatabaseError as exc:
            raise StudyDatabaseError(f"{self.path}: not a study database ({exc})") from None

    def _setup(self):
        with self._write():
            for statement in _SCHEMA.split(";"):  # idempotent (IF NOT EXISTS)
                if statement.strip():
                    self._db.execute(statement)
            row = self._db.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
            if row is None:
                self._db.execute("INSERT INTO meta VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))
            elif row[0] != str(SCHEMA_VERSION):
                raise StudyDatabaseError(f"{self.path}: study database schema {row[0]}, this jaxsoft reads "
                                         f"{SCHEMA_VERSION}: use another --db")

    def _write(self):
        return _Transaction(self._db, self.path)

    # ------------------------------------------------------------------ writing

    def register_study(self, name: str, *, source: str = "", description: str = "", run_keys=()) -> None:
        """Record (or update) a study's name, file and the run keys it plans (its latest file's)."""
        run_keys = list(run_keys)
        with self._write():
            self._db.execute(
                "INSERT INTO studies VALUES (?, ?, ?, ?, ?) ON CONFLICT (name) DO UPDATE SET source = excluded.source, "
                "description = excluded.description, n_runs = excluded.n_runs, updated_at = excluded.updated_at",
                (name, source, description, len(run_keys), _now()))
            self._db.execute("DELETE FROM planned WHERE study = ?", (name,))
            self._db.executemany("INSERT OR IGNORE INTO planned VALUES (?, ?)", [(name, k) for k in run_keys])

    def insert(self, record: RunRecord) -> bool:
        """Write one record in one transaction. Returns False when the run already has a
        row that stays: an ``ok`` row, or a ``failed`` one that ``record`` would not improve."""
        values = _to_row(record)
        with self._write():
            old = self._db.execute("SELECT status FROM runs WHERE study = ? AND run_key = ?",
                                   (record.study, record.run_key)).fetchone()
            if old is not None:
                if old[0] == OK or record.status == FAILED:
                    return False
                self._db.execute("DELETE FROM runs WHERE study = ? AND run_key = ?", (record.study, record.run_key))
            cols = ", ".join(FIELDS + ("recorded_at",))
            self._db.execute(f"INSERT INTO runs ({cols}) VALUES ({', '.join('?' * (len(FIELDS) + 1))})",
                             values + (_now(),))
        return True

    # ------------------------------------------------------------------ reading

    def finished_keys(self, study: str, *, include_failed: bool = True) -> set[str]:
        """run_keys of the study's rows (``ok`` ones, and ``failed`` ones unless excluded)."""
        q = "SELECT run_key FROM runs WHERE study = ?" + ("" if include_failed else f" AND status = '{OK}'")
        return {r[0] for r in self._db.execute(q, (study,))}

    def records(self, study: str | None = None) -> list[RunRecord]:
        """All rows (of one study), in the order they were written."""
        q = f"SELECT {', '.join(FIELDS)} FROM runs" + (" WHERE study = ?" if study else "") + " ORDER BY id"
        return [_from_row(r) for r in self._db.execute(q, (study,) if study else ())]

    def studies(self) -> list[dict]:
        """Per study: name, source (its latest study file), description, n_runs (that file's runs),
        done (of those, with a row), ok and failed (all its rows), last (time of the last row)."""
        out = []
        for name, source, desc, n_runs, updated in self._db.execute(
                "SELECT name, source, description, n_runs, updated_at FROM studies ORDER BY name"):
            ok, failed, last = self._db.execute(
                f"SELECT SUM(status = '{OK}'), SUM(status = '{FAILED}'), MAX(recorded_at) FROM runs WHERE study = ?",
                (name,)).fetchone()
            (done,) = self._db.execute("SELECT COUNT(*) FROM planned p JOIN runs r ON r.study = p.study AND "
                                       "r.run_key = p.run_key WHERE p.study = ?", (name,)).fetchone()
            out.append({"name": name, "source": source, "description": desc, "n_runs": n_runs, "done": int(done),
                        "ok": int(ok or 0), "failed": int(failed or 0), "last": last, "updated_at": updated})
        return out

    def integrity_check(self) -> str:
        """SQLite's own consistency check of the file ("ok" when sound)."""
        return self._db.execute("PRAGMA integrity_check").fetchone()[0]

    def close(self) -> None:
        self._db.close()

    def __exit__(self, *exc):  # __enter__ (AbstractContextManager) returns the store
        self.close()


class _Transaction:
    """``BEGIN IMMEDIATE`` ... ``COMMIT`` (``ROLLBACK`` on an exception)."""

    def __init__(self, db, path):
        self.db, self.path = db, path

    def __enter__(self):
        try:
            self.db.execute("BEGIN IMMEDIATE")
        except sqlite3.OperationalError as exc:
            raise StudyDatabaseError(f"{self.path}: cannot write ({exc}); another process holds the database") from None
        return self.db

    def __exit__(self, typ, exc, tb):
        self.db.execute("COMMIT" if typ is None else "ROLLBACK")
        return False


def _to_row(r: RunRecord) -> tuple:
    out = []
    for f in FIELDS:
        v = getattr(r, f)
        if f in JSON_FIELDS:
            v = None if v is None else json.dumps(v, separators=(",", ":"), allow_nan=True)
        elif f in _BOOL and v is not None:
            v = int(bool(v))
        out.append(v)
    return tuple(out)


def _from_row(row) -> RunRecord:
    d = {}
    for f, v in zip(FIELDS, row):
        if f in JSON_FIELDS:
            v = None if v is None else json.loads(v)
        elif f in _BOOL and v is not None:
            v = bool(v)
        d[f] = v
    return RunRecord(**d)


def _now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="milliseconds")


def _check_study_database(path: Path) -> None:
    """Raise StudyDatabaseError unless ``path`` is a SQLite file with a study schema (read
    only: an empty or foreign file is left exactly as it was)."""
    with open(path, "rb") as f:
        header = f.read(16)
    if header != b"SQLite format 3\x00":
        raise StudyDatabaseError(f"{path}: not a study database (not an SQLite file)")
    try:
        db = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True)
        try:
            db.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
        finally:
            db.close()
    except sqlite3.DatabaseError as exc:
        raise StudyDatabaseError(f"{path}: not a study database ({exc})") from None
