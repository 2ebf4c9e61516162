"""The Ray executor on a local Ray with 2 CPUs: the same rows as the local executor for the
same seeds, and a Ray worker SIGKILLed mid-run costs nothing (Ray runs the task again)."""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import pytest
from test_studies_support import shared_tmp, write_study, write_task

from jaxsoft.studies import StudyStore, run_study

ray = pytest.importorskip("ray", reason="the Ray executor needs Ray (pip install 'jaxsoft[ray]')")

STUDY = """
name = "{name}"
seeds = {seeds}
[[sweeps]]
tasks = ["tiny.toml"]
overrides = {{ ik_check = false, population = {population} }}
"""


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray for the module (run_study uses it and leaves it running)."""
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level="warning")
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    d = tmp_path_factory.mktemp("ray")
    write_task(d, "tiny")
    return d


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return shared_tmp(tmp_path_factory, "studies-tables")


def rows(db):
    with StudyStore(db) as store:
        return {r.run_key: r for r in store.records()}


def test_ray_and_local_give_the_same_rows(local_ray, folder, cache, tmp_path):
    path = write_study(folder, STUDY.format(name="same", seeds=4, population=8), name="same")
    out = run_study(path, executor="ray", workers=2, db=tmp_path / "ray.sqlite", cache_dir=cache)
    assert (out.ran, out.failed) == (4, 0)
    run_study(path, db=tmp_path / "local.sqlite", cache_dir=cache)
    a, b = rows(tmp_path / "ray.sqlite"), rows(tmp_path / "local.sqlite")
    assert set(a) == set(b) and len(a) == 4
    for k in a:
        assert a[k].ok and b[k].ok
        assert (a[k].score, a[k].bases, a[k].history_max, a[k].history_mean) == \
               (b[k].score, b[k].bases, b[k].history_max, b[k].history_mean)
    assert {r.pid for r in a.values()}.isdisjoint({os.getpid()})  # they ran in Ray's workers
    assert all(r.timings["tables_s"] < 1.0 for r in a.values())  # the tables came from the object store


def _ray_tasks_running() -> list[int]:
    """PIDs of Ray workers executing a study run (their process title names the task)."""
    pids = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                if (p / "cmdline").read_bytes().startswith(b"ray::_remote_run"):
                    pids.append(int(p.name))
            except OSError:
                pass
    return pids


def test_sigkill_of_a_ray_worker_mid_run(local_ray, folder, cache, tmp_path):
    # A new population: each worker's first run compiles for seconds, long enough to kill it mid-run.
    path = write_study(folder, STUDY.format(name="killed", seeds=6, population=12), name="killed")
    killed = []

    def killer():
        deadline = time.time() + 120
        while time.time() < deadline and not killed:
            for pid in _ray_tasks_running():
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
                break
            time.sleep(0.05)

    t = threading.Thread(target=killer)
    t.start()
    out = run_study(path, executor="ray", db=tmp_path / "k.sqlite", cache_dir=cache)
    t.join()
    assert killed, "no Ray worker was found running a study task"
    got = rows(tmp_path / "k.sqlite")
    assert (out.ran, out.failed, len(got)) == (6, 0, 6)  # the killed run was run again
    assert sorted(r.seed for r in got.values()) == list(range(6)) and all(r.ok for r in got.values())
    assert killed[0] not in {r.pid for r in got.values()}  # it died before finishing any run
    with StudyStore(tmp_path / "k.sqlite") as store:
        assert store.integrity_check() == "ok"
