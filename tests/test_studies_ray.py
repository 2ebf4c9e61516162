"""The Ray executor on a local Ray with 2 CPUs: the same rows as the local executor for the
same seeds, and a Ray worker SIGKILLed mid-run costs nothing (Ray runs the task again)."""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import pytest
from test_studies_support import cache  # noqa: F401 (a fixture)
from test_studies_support import task_folder, write_study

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
    return task_folder(tmp_path_factory, "ray")


def rows(db):
    with StudyStore(db) as store:
        return {r.run_key: r for r in store.records()}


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


def test_ray_gives_the_local_rows_even_with_a_worker_sigkilled_mid_run(local_ray, folder, cache, tmp_path,
                                                                        monkeypatch):
    path = write_study(folder, STUDY.format(name="same", seeds=4, population=8), name="same")
    puts, killed = [], []
    put = ray.put
    monkeypatch.setattr(ray, "put", lambda value, **kw: puts.append(type(value)) or put(value, **kw))

    def killer():  # a worker's first run compiles the GA for seconds: kill it then, mid-run
        deadline = time.time() + 120
        while time.time() < deadline and not killed:
            for pid in _ray_tasks_running():
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
                break
            time.sleep(0.02)

    t = threading.Thread(target=killer)
    t.start()
    out = run_study(path, executor="ray", workers=2, db=tmp_path / "ray.sqlite", cache_dir=cache)
    t.join()
    assert killed, "no Ray worker was found running a study task"
    assert (out.ran, out.failed) == (4, 0)  # the killed run was run again
    assert puts == [dict, dict, dict]  # the folds, the tables and the tasks, once each for all 4 runs
    run_study(path, db=tmp_path / "local.sqlite", cache_dir=cache)
    a, b = rows(tmp_path / "ray.sqlite"), rows(tmp_path / "local.sqlite")
    assert set(a) == set(b) and len(a) == 4 and sorted(r.seed for r in a.values()) == [0, 1, 2, 3]
    for k in a:
        assert a[k].ok and b[k].ok
        assert (a[k].score, a[k].bases, a[k].history_max, a[k].history_mean) == \
               (b[k].score, b[k].bases, b[k].history_max, b[k].history_mean)
    pids = {r.pid for r in a.values()}
    assert os.getpid() not in pids and killed[0] not in pids  # Ray's workers ran them; the killed one none
    # No worker read a table itself: they all came from the object store.
    assert all(r.result["tables_read"] == 0 for r in a.values())
    assert all(r.result["tables_read"] == 0 for r in b.values())  # the local runs share the tables read once
    with StudyStore(tmp_path / "ray.sqlite") as store:
        assert store.integrity_check() == "ok"
