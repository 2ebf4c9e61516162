"""``jaxsoft study run|status|report``: batch placement studies (sweeps of tasks, settings, seeds)."""

from __future__ import annotations

import json
import sys

from jaxsoft.cli.options import add_actions, add_cache_dir, add_output_flags
from jaxsoft.validate import COUNT


def register(sub):
    from jaxsoft.studies.executors import EXECUTORS

    p = sub.add_parser(
        "study", help="batch placement studies: sweeps of tasks, settings and seeds, resumable, in SQLite",
        description="Run a study file's sweeps (tasks x overrides x seeds) on this machine or on Ray, into a SQLite "
                    "database that a rerun resumes; show its status; report statistics per setting and plots.")
    s = add_actions(p, "study_command", "SUBCOMMAND")

    r = s.add_parser("run", help="run the runs of a study file that are not in the database yet",
                     description="Run every run of STUDY that is not in the database yet (a killed or interrupted "
                                 "study resumes where it stopped). Exit code 1 when some run failed.")
    r.add_argument("study", metavar="STUDY.toml", help="study file, e.g. studies/thesis_parameters.toml")
    r.add_argument("--executor", default="local", choices=list(EXECUTORS),
                   help="local: this process, one run at a time (default); ray: each run a Ray task")
    r.add_argument("--ray-address", metavar="ADDR",
                   help="join a running Ray cluster (auto, HOST:6379 or ray://HOST:10001) instead of starting a local "
                        "one; implies --executor ray")
    r.add_argument("--workers", type=COUNT, metavar="N", help="Ray: runs at once (default: all CPUs of the local Ray)")
    r.add_argument("--db", metavar="PATH", help="study database (default: runs/studies/<study name>.sqlite)")
    add_cache_dir(r)
    r.add_argument("--retry-failed", action="store_true", help="run failed runs again (default: keep their rows)")
    r.add_argument("--dry-run", action="store_true", help="list the sweeps and how many runs are left; run nothing")
    r.add_argument("--quiet", action="store_true", help="no progress output on stderr")
    r.set_defaults(func=run)

    st = s.add_parser("status", help="runs finished, failed and left per study in a database")
    st.add_argument("db", metavar="DB", help="study database (.sqlite)")
    st.add_argument("--json", action="store_true", help="print JSON")
    st.set_defaults(func=status)

    rp = s.add_parser("report", help="statistics per setting across seeds, plots, CSV of all rows",
                      description="Per setting (task x overrides): best / median / worst / spread of the score and "
                                  "the verified tracking error across seeds, and run time. --out writes report.json, "
                                  "report.txt and the plots (score against population and perturbation, convergence "
                                  "bands across seeds, verified errors); --csv writes every row.")
    rp.add_argument("db", metavar="DB", help="study database (.sqlite)")
    rp.add_argument("--study", metavar="NAME", help="only this study (default: every study in the database)")
    rp.add_argument("--out", metavar="DIR", help="write report.json, report.txt and the plots here")
    rp.add_argument("--csv", metavar="FILE", help="write every row as CSV")
    add_output_flags(rp, json_help="print the report as JSON instead of the table",
                     plots_help="with --out: skip the PNG plots", quiet=False)
    rp.set_defaults(func=report)


def run(args) -> int:
    from jaxsoft.studies import load_study, run_study

    study = load_study(args.study)
    executor = "ray" if args.ray_address else args.executor
    if args.dry_run:
        return _dry_run(study, args.db)
    render = None if args.quiet else _ProgressBar()
    try:
        out = run_study(study, executor=executor, db=args.db, workers=args.workers, progress=render,
                        ray_address=args.ray_address, cache_dir=args.cache_dir, retry_failed=args.retry_failed)
    finally:
        if render is not None:
            render.close()
    best = "none" if out.best_score is None else f"{out.best_score:.3f}"
    print(f"study {out.study}: {out.total} runs, {out.skipped} already in the database, {out.ran} run now "
          f"({out.failed} failed) in {_duration(out.elapsed_s)}; best score {best}")
    print(f"database {out.db}; see `jaxsoft study report {out.db}`")
    from jaxsoft.studies import StudyStore

    with StudyStore(out.db, create=False) as store:
        failed = [s["failed"] for s in store.studies() if s["name"] == out.study]
    return 1 if failed and failed[0] else 0


def _dry_run(study, db) -> int:
    from jaxsoft.studies import StudyStore, default_db, study_runs

    runs = study_runs(study)
    path = db or default_db(study)
    done = set()
    try:
        with StudyStore(path, create=False) as store:
            done = store.finished_keys(study.name)
    except Exception:  # noqa: BLE001 - no database yet: nothing done
        pass
    for sw in study.sweeps:
        mine = [r for r in runs if r.sweep == sw.name]
        left = sum(r.run_key not in done for r in mine)
        print(f"sweep {sw.name}: {len(sw.tasks)} tasks x {len(sw.settings)} settings x {len(sw.seeds)} seeds = "
              f"{len(mine)} runs, {left} left")
        for o in sw.settings:
            print("  " + o.text())
    print(f"study {study.name}: {len(runs)} runs, {sum(r.run_key not in done for r in runs)} left ({path})")
    return 0


def status(args) -> int:
    from jaxsoft.studies import StudyStore

    with StudyStore(args.db, create=False) as store:
        studies = store.studies()
    if args.json:
        print(json.dumps(studies, indent=1))
        return 0
    if not studies:
        print(f"{args.db}: no studies")
    for s in studies:
        print(f"{s['name']}: {s['done']}/{s['n_runs']} runs of {s['source']} done, {s['n_runs'] - s['done']} left; "
              f"{s['ok'] + s['failed']} rows ({s['ok']} ok, {s['failed']} failed), the last at {s['last'] or '-'}")
    return 0


def report(args) -> int:
    from pathlib import Path

    from jaxsoft.errors import ConfigError
    from jaxsoft.files import atomic_open, write_json_atomic
    from jaxsoft.studies import StudyStore
    from jaxsoft.studies.report import study_report, write_csv

    with StudyStore(args.db, create=False) as store:
        names = [s["name"] for s in store.studies()]
        if args.study and args.study not in names:
            raise ConfigError("--study", "NAME", f"no study {args.study!r} in {args.db}: it has {', '.join(names)}")
        records = store.records(args.study)
    rep = study_report(records)
    written = []
    if args.csv:
        written.append(write_csv(records, args.csv))
    if args.out:
        out = Path(args.out)
        written.append(write_json_atomic(rep.to_dict(), out / "report.json"))
        with atomic_open(out / "report.txt") as f:
            f.write(rep.text() + "\n")
        written.append(out / "report.txt")
        if not args.no_plots:
            from jaxsoft.studies.report_plots import write_report_plots

            written.extend(write_report_plots(records, out))
    print(json.dumps(rep.to_dict(), indent=1) if args.json else rep.text())
    if written:
        print("wrote " + ", ".join(str(p) for p in written), file=sys.stderr if args.json else sys.stdout)
    return 0


class _ProgressBar:
    """Draws :class:`jaxsoft.studies.StudyProgress` events: messages as lines, runs as a bar."""

    def __init__(self):
        self.bar = None

    def __call__(self, ev):
        from tqdm import tqdm

        if ev.message:
            self._write(f"jaxsoft study: {ev.message}")
        if ev.stage != "runs":
            return
        if self.bar is None:
            self.bar = tqdm(total=ev.total, initial=ev.skipped, desc=f"study {ev.study}", unit="run", file=sys.stderr,
                            bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}{postfix}]")
        best = "-" if ev.best_score is None else f"{ev.best_score:.3f}"
        eta = "" if ev.eta_s is None else f", ETA {_duration(ev.eta_s)}"
        self.bar.set_postfix_str(f"best {best}, failed {ev.failed}{eta}", refresh=False)
        self.bar.update(ev.done - self.bar.n)
        if ev.last is not None and not ev.last.ok:
            self._write(f"jaxsoft study: run failed ({ev.last.task_path}, seed {ev.last.seed}): {ev.last.error}")

    def _write(self, line):
        if self.bar is not None:
            self.bar.write(line, file=sys.stderr)
        else:
            print(line, file=sys.stderr, flush=True)

    def close(self):
        if self.bar is not None:
            self.bar.close()


def _duration(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s" if s >= 60 else f"{s}s"
