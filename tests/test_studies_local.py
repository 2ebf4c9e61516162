"""A real study on the local executor: every run recorded once (failures with their error),
resume, no recompile across seeds, the report equal to a recomputation from the rows, the
CLI, and a SIGKILL of the study process that loses nothing."""

from __future__ import annotations

import csv
import dataclasses
import math
import sqlite3
import statistics
import subprocess
import sys
import threading
import time

import jax
import numpy as np
import pytest
from test_studies_support import cache  # noqa: F401 (a fixture)
from test_studies_support import killed_rows, study_head, task_folder, write_study, write_task

import jaxsoft
import jaxsoft.placement
from jaxsoft.cli.main import main
from jaxsoft.errors import Cancelled, ConfigError
from jaxsoft.studies import StudyStore, load_study, run_study, study_runs
from jaxsoft.studies.report import study_report, write_csv
from jaxsoft.studies.report_plots import write_report_plots
from jaxsoft.studies.run import apply_overrides
from jaxsoft.studies.spec import ArmSwap, Overrides

STUDY = study_head("local") + """[[sweeps]]
name = "pop"
tasks = ["tiny.toml"]
grid = { population = [8, 12] }
[[sweeps]]
name = "mix"
tasks = ["tiny.toml"]
seeds = [0]
settings = [{ object_mass_kg = 0.0 }, { arms = { kaa = { limits = "measured" } } },
            { arms = { nope = { robot = "kaa" } } }]
[[sweeps]]
name = "bad"
tasks = ["broken.toml", "far.toml"]
seeds = [0]
"""
N_RUNS = 6 + 3 + 2


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    d = task_folder(tmp_path_factory, "study")
    (d / "broken.toml").write_text(write_task(d, "tmp").read_text().replace("population = 8", "population = 2"))
    far = write_task(d, "far").read_text().replace("[0.0, 0.0, -0.1]", "[20.0, 0.0, -0.1]")
    (d / "far.toml").write_text(far.replace("[0.2, 0.0, 0.2]", "[20.2, 0.0, 0.2]"))
    write_study(d, STUDY)
    return d


@pytest.fixture(scope="module")
def done(folder, cache):
    """The study run once: its outcome, progress events and the XLA compiles during each run."""
    events, compiles = [], []

    def listener(name, secs, **kw):
        if name.endswith("backend_compile_duration"):
            compiles.append(name)

    jax.monitoring.register_event_duration_secs_listener(listener)
    per_run = []

    def progress(ev):
        events.append(ev)
        if ev.last is not None:
            per_run.append(len(compiles))

    try:
        out = run_study(folder / "study.toml", db=folder / "db.sqlite", cache_dir=cache, progress=progress)
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)
    return out, events, np.diff([0] + per_run)


def records(folder):
    with StudyStore(folder / "db.sqlite") as store:
        return store.records("local")


def test_every_run_recorded_once_failures_with_their_error(folder, done):
    out, events, _ = done
    assert (out.total, out.ran, out.skipped, out.failed) == (N_RUNS, N_RUNS, 0, 3)
    rows = records(folder)
    assert len(rows) == N_RUNS and len({r.run_key for r in rows}) == N_RUNS
    assert {r.run_key for r in rows} == {r.run_key for r in study_runs(load_study(folder / "study.toml"))}
    by = {(r.sweep, r.task_path, str(r.overrides), r.seed): r for r in rows}
    ok = [r for r in rows if r.ok]
    assert len(ok) == 8 and all(math.isfinite(r.score) and r.bases and len(r.history_max) == 6 for r in ok)
    assert all(r.result["tables_read"] == 0 for r in ok)  # every table read once, before the runs
    assert {r.population for r in rows if r.sweep == "pop"} == {8, 12}
    assert by[("mix", "tiny.toml", str({"object_mass_kg": 0.0, "ik_check": False}), 0)].object_mass_kg == 0.0
    measured = by[("mix", "tiny.toml", str({"ik_check": False, "arms": {"kaa": {"limits": "measured"}}}), 0)]
    assert measured.ok and measured.arms == [{"name": "kaa", "robot": "kaa", "limits": "measured"}]
    failed = {r.task_path + str(r.overrides.get("arms", "")): r.error for r in rows if not r.ok}
    assert "no such arm" in failed["tiny.toml{'nope': {'robot': 'kaa'}}"]
    assert failed["broken.toml"].startswith(str(folder / "broken.toml") + ": field 'optimizer.population'")
    assert failed["far.toml"].startswith("unreachable")
    assert all(r.jax_version == jax.__version__ and r.jaxsoft_version == jaxsoft.__version__ for r in rows)
    # Progress: every run once, counts and the best score as the rows say.
    runs = [e for e in events if e.last is not None]
    assert [e.done for e in runs] == list(range(1, N_RUNS + 1)) and runs[-1].failed == 3
    assert runs[-1].best_score == max(r.score for r in ok) and runs[-1].eta_s == 0.0
    assert all(e.eta_s is not None and e.eta_s >= 0 for e in runs)


def test_no_recompile_across_seeds_and_overrides(done):
    _, _, compiles = done
    # Runs in order: pop 8 seeds 0-2, pop 12 seeds 0-2, mass 0, measured limits, ... .
    assert compiles[0] > 0 and compiles[3] > 0  # first run of each GA shape compiles
    assert list(compiles[[1, 2, 4, 5, 6, 7]]) == [0] * 6, compiles  # seeds, mass, another table: none


def test_resume_skips_finished_runs(folder, done, cache):
    before = records(folder)
    again = run_study(folder / "study.toml", db=folder / "db.sqlite", cache_dir=cache)
    assert (again.ran, again.skipped) == (0, N_RUNS)
    retry = run_study(folder / "study.toml", db=folder / "db.sqlite", cache_dir=cache, retry_failed=True)
    assert (retry.ran, retry.failed, retry.skipped) == (3, 3, N_RUNS - 3)
    assert records(folder) == before  # failed again: the rows stay as they were, none added


def test_report_equals_a_recomputation_from_the_rows(folder, done):
    rep = study_report(records(folder))
    with sqlite3.connect(folder / "db.sqlite") as db:
        rows = db.execute("SELECT setting_key, status, score, run_s FROM runs WHERE study = 'local'").fetchall()
    groups = {}
    for key, status, score, run_s in rows:
        groups.setdefault(key, []).append((status, score, run_s))
    assert {s.setting_key for s in rep.settings} == set(groups) and rep.n_rows == len(rows) == N_RUNS
    for s in rep.settings:
        g = groups[s.setting_key]
        scores = [sc for st, sc, _ in g if st == "ok"]
        assert (s.n_ok, s.n_failed) == (len(scores), len(g) - len(scores))
        assert s.run_s_total == pytest.approx(sum(r for _, _, r in g), rel=1e-12)
        if scores:
            assert s.score_best == max(scores) and s.score_worst == min(scores)
            assert s.score_median == pytest.approx(statistics.median(scores), rel=1e-12)
            assert s.score_std == (pytest.approx(statistics.stdev(scores), rel=1e-9) if len(scores) > 1 else None)
        else:
            assert s.score_best is None and s.score_median is None
    assert rep.n_failed == 3 and len(rep.failures) == 3
    assert "every setting: ik_check=false" in rep.text()


def test_csv_and_plots(folder, done, tmp_path):
    rows = records(folder)
    write_csv(rows, tmp_path / "runs.csv")
    with open(tmp_path / "runs.csv", newline="") as f:
        table = list(csv.DictReader(f))
    assert len(table) == len(rows)
    for line, r in zip(table, rows):
        assert line["run_key"] == r.run_key and line["status"] == r.status
        assert (float(line["score"]) == r.score) if r.score is not None else line["score"] == ""
        assert (line["error"] == "") == r.ok
    paths = write_report_plots(rows, tmp_path)
    assert {p.name for p in paths} == {"score_vs_population.png", "convergence.png"}
    assert all(p.stat().st_size > 10_000 for p in paths)


def test_cli(folder, done, cache, tmp_path, capsys):
    db = str(folder / "db.sqlite")
    assert main(["study", "status", db]) == 0
    assert "11/11 runs of " in (out := capsys.readouterr().out) and "done, 0 left; 11 rows (8 ok, 3 failed)" in out
    assert main(["study", "report", db, "--out", str(tmp_path / "rep"), "--csv", str(tmp_path / "r.csv")]) == 0
    assert "pop/tiny population=12" in capsys.readouterr().out
    assert {p.name for p in (tmp_path / "rep").iterdir()} >= {"report.json", "report.txt", "convergence.png"}
    # Resume through the CLI: nothing to run, exit 1 because the study has failed runs.
    assert main(["study", "run", str(folder / "study.toml"), "--db", db, "--cache-dir", str(cache), "--quiet"]) == 1
    assert "11 runs, 11 already in the database, 0 run now" in capsys.readouterr().out
    assert main(["study", "run", str(folder / "study.toml"), "--db", db, "--dry-run"]) == 0
    assert "sweep mix: 1 tasks x 3 settings x 1 seeds = 3 runs, 0 left" in capsys.readouterr().out
    # User errors: one line, exit 2.
    assert main(["study", "run", str(folder / "nope.toml")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nope.toml" in err and "no such file" in err
    assert main(["study", "report", str(tmp_path / "none.sqlite")]) == 2
    assert main(["study", "run", str(folder / "study.toml"), "--db", db, "--workers", "2"]) == 2
    assert "local executor runs one run at a time" in capsys.readouterr().err


def test_apply_overrides(folder):
    task = jaxsoft.load_task(folder / "tiny.toml")
    t = apply_overrides(task, Overrides(population=16, perturb_deg=30.0, arms=(ArmSwap("kaa", robot="king_louie"),)),
                        seed=5)
    assert (t.settings.population, t.settings.perturb_deg, t.settings.seed) == (16, 30.0, 5)
    # Another robot without a limit set named gets its own default set, not Kaa's "sim".
    assert (t.arms[0].robot, t.arms[0].limits) == ("king_louie", None)
    assert task.arms[0].robot == "kaa" and task.settings.seed == 0  # the task itself is unchanged
    arm = task.arms[0]
    base = list(arm.base)
    base[3] = dataclasses.replace(base[3], lower=0.0, upper=1.0, free=True)  # a free: the base may tilt
    tilted = dataclasses.replace(task, object_mass_kg=0.0, arms=(dataclasses.replace(arm, base=tuple(base)),))
    with pytest.raises(ConfigError, match="can tilt its base.*with the study's overrides object_mass_kg=1"):
        apply_overrides(tilted, Overrides(object_mass_kg=1.0), seed=0)
    with pytest.raises(ConfigError, match="optimizer.population': expected an integer >= 4, got 2"):
        apply_overrides(task, Overrides(population=2), seed=0)
    with pytest.raises(ConfigError, match="no such arm: its arms are kaa"):
        apply_overrides(task, Overrides(arms=(ArmSwap("baxter", limits="urdf"),)), seed=0)
    # Nothing else changes: the overridden task's config is the task's but for the overrides.
    same = apply_overrides(task, Overrides(), seed=0)
    assert jaxsoft.placement.task_to_dict(same) == jaxsoft.placement.task_to_dict(task)


def test_verification_recorded(folder, cache, tmp_path):
    path = write_study(folder, """
        name = "verified"
        [[sweeps]]
        tasks = ["tiny.toml"]
        overrides = { ik_check = false, verify = true }
    """, name="verified")
    out = run_study(path, db=tmp_path / "v.sqlite", cache_dir=cache)
    assert out.failed == 0
    with StudyStore(tmp_path / "v.sqlite") as store:
        (r,) = store.records()
    assert r.verify_perturb == 0 and "verify_s" in r.timings and r.perturbed_pos_err_m is None
    arms = r.verify["arms"]
    assert r.verify_pos_err_m == max(a["max_pos_err_m"] for a in arms) and r.verify_pos_err_m >= 0
    assert r.verify_rot_err_deg == max(a["max_rot_err_deg"] for a in arms)
    assert len(r.verify["arms"][0]["unreached_poses"]) < 4 and "poses" not in r.verify["arms"][0]
    rep = study_report([r])
    assert rep.settings[0].pos_err_median_m == r.verify_pos_err_m


def test_cancel_stops_between_runs_and_keeps_the_finished_ones(folder, done, cache, tmp_path):
    path = write_study(folder, KILL_STUDY.replace('"killed"', '"cancelled"'), name="cancelled")
    flag = threading.Event()
    with pytest.raises(Cancelled):
        run_study(path, db=tmp_path / "c.sqlite", cache_dir=cache, cancel=flag,
                  progress=lambda ev: flag.set() if ev.last is not None else None)
    with StudyStore(tmp_path / "c.sqlite") as store:
        (row,) = store.records()
    assert row.ok and row.seed == 0


KILL_STUDY = """
name = "killed"
[[sweeps]]
tasks = ["tiny.toml"]
seeds = 60
overrides = { ik_check = false }
"""


def test_sigkill_mid_study_then_resume(folder, done, cache, tmp_path):
    path = write_study(folder, KILL_STUDY, name="killed")
    db = tmp_path / "k.sqlite"
    proc = subprocess.Popen([sys.executable, "-m", "jaxsoft.cli.main", "study", "run", str(path), "--db", str(db),
                             "--cache-dir", str(cache), "--quiet"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 120
    n = 0
    while time.time() < deadline and proc.poll() is None and n < 3:
        time.sleep(0.02)
        if db.exists():
            with StudyStore(db) as store:
                n = len(store.finished_keys("killed"))
    assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
    before = killed_rows(proc, db)
    assert 3 <= len(before) < 60 and all(r.ok and math.isfinite(r.score) and r.bases for r in before)
    assert len({r.run_key for r in before}) == len(before)
    out = run_study(path, db=db, cache_dir=cache)
    assert (out.skipped, out.ran, out.failed) == (len(before), 60 - len(before), 0)
    with StudyStore(db) as store:
        after = store.records()
    assert len(after) == 60 and sorted(r.seed for r in after) == list(range(60))  # none lost, none twice
    assert after[:len(before)] == before  # the rows from before the kill untouched


def test_runs_share_their_folds(folder, cache):
    """A run that differs from an earlier one only in seed reuses its folded tables (the
    fold was most of a run's time) and gets the score of a run that folds its own."""
    from jaxsoft.studies.run import execute_run, load_base_tasks

    runs = [r for r in study_runs(load_study(folder / "study.toml")) if r.sweep == "pop" and r.overrides.population == 8]
    base = load_base_tasks(runs)
    tables, folds = {}, {}
    first = execute_run(runs[0], base[runs[0].task.path], tables, folds=folds, cache_dir=cache)
    kept = {k: id(v) for k, v in folds.items()}
    second = execute_run(runs[1], base[runs[1].task.path], tables, folds=folds, cache_dir=cache)
    alone = execute_run(runs[1], base[runs[1].task.path], {}, cache_dir=cache)
    assert first.ok and second.ok and runs[0].seed != runs[1].seed
    assert kept and {k: id(v) for k, v in folds.items()} == kept  # nothing folded again
    assert second.score == alone.score and second.bases == alone.bases
