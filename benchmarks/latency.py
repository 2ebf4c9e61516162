"""What a user waits for (issue 13): each command timed as a whole process, from start to
exit, compiles included, against the code of the day the issue was filed, in the same run.

Commands (one repetition each by default: on a loaded 2-core machine the whole benchmark
takes about 15 minutes; the CPU seconds are the robust figure. ``--repeats N`` runs each
warm phase of startup, calibrate and servo N times, old and new alternating, and reports
the medians):

- ``jaxsoft --help``: start-up alone (Python, the CLI's imports), the floor under the rest.
- ``jaxsoft place configs/exp1_kaa_baxter.toml --out DIR --no-plots --quiet`` (IK check on,
  as a user runs it), with the workspace tables in the default user cache (prepared first,
  timed apart). DIR/result.json gives the stage timings and whether every arm follows.
- ``jaxsoft verify DIR --perturb 20 --no-plots --quiet`` on that placement.
- ``jaxsoft calibrate A.csv B.csv --json`` on 40 synthetic poses (OpenCV's protocol, the
  generator of benchmarks/calibration.py), accuracy against the true X.
- ``jaxsoft servo --robot kaa --target 1.2,0.3,0.4`` (20 s simulated, the default), and a
  2 s run warm: the difference is the cost of 18 simulated seconds once compiled.

Each runs cold (``JAXSOFT_COMPILE_CACHE`` a new, empty directory) and warm (the same
directory again), for two trees exported with ``git archive`` into a temporary folder: the
baseline (``--old``, default ace9a5d, the code when issue 13 was filed) and ``--new``
(default HEAD, not the shared working tree, which holds others' uncommitted edits). Each
runs from its own tree (its configs and robots) as ``python -m jaxsoft.cli.main``. Old and
new are interleaved per command (old cold, new cold, old warm, new warm) so that they see
the same load; ratios are new/old. Wall time by ``time.perf_counter``, the child's CPU
seconds (user + system) by ``getrusage(RUSAGE_CHILDREN)`` deltas, the load average before
and after each run.

Writes benchmarks/results/latency.json (``--out``) and prints a table. ``--only
calibrate,servo`` runs a subset (place is then prepared untimed when verify needs it).
"""

from __future__ import annotations

import argparse
import io
import json
import os
import platform
import re
import resource
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "results" / "latency.json"
OLD = "ace9a5d"
COMMANDS = ("startup", "place", "verify", "calibrate", "servo")
CONFIG = "configs/exp1_kaa_baxter.toml"
SERVO_TARGET = "1.2,0.3,0.4"
SERVO_S = 20.0
SERVO_SHORT_S = 2.0
N_POSES = 40
# issue 13's targets [s of process wall time]; servo: simulated seconds per real second
TARGETS = {"place_cold_s": 15.0, "place_warm_s": 5.0, "verify_s": 15.0, "calibrate_first_call_s": 3.0,
           "servo_realtime_factor": 20.0}


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def machine() -> dict:
    cpu = next((ln.split(":", 1)[1].strip() for ln in Path("/proc/cpuinfo").read_text().splitlines()
                if ln.startswith("model name")), platform.processor()) if Path("/proc/cpuinfo").exists() else ""
    import jax

    return {"platform": platform.platform(), "python": platform.python_version(), "cpu": cpu,
            "cpu_count": os.cpu_count(), "jax": jax.__version__, "niceness": os.nice(0)}


def export_tree(rev: str, root: Path) -> tuple[Path, str]:
    """The repository at ``rev`` exported into ``root`` (git archive: no shared git state
    is touched). Returns (the folder, the full commit hash)."""
    commit = subprocess.run(["git", "rev-parse", rev], cwd=ROOT, check=True, capture_output=True,
                            text=True).stdout.strip()
    data = subprocess.run(["git", "archive", commit], cwd=ROOT, check=True, capture_output=True).stdout
    root.mkdir(parents=True)
    with tarfile.open(fileobj=io.BytesIO(data)) as tar:
        tar.extractall(root, filter="data")
    return root, commit


def run_cli(tree: Path, args: list[str], compile_cache, timeout_s: float) -> dict:
    """``python -m jaxsoft.cli.main ARGS`` with ``tree`` first on the path, from ``tree``:
    wall [s] from start to exit, the child's CPU [s], the load average around it."""
    env = dict(os.environ, PYTHONPATH=str(tree), JAXSOFT_COMPILE_CACHE=str(compile_cache), JAX_PLATFORMS="cpu")
    cmd = [sys.executable, "-m", "jaxsoft.cli.main", *args]
    load0 = os.getloadavg()
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    try:
        p = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True, timeout=timeout_s)
        rc, out, err = p.returncode, p.stdout, p.stderr
    except subprocess.TimeoutExpired as e:
        rc, out, err = "timeout", (e.stdout or b"").decode(errors="replace"), (e.stderr or b"").decode(errors="replace")
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    user, sys_ = r1.ru_utime - r0.ru_utime, r1.ru_stime - r0.ru_stime
    rec = {"args": args, "rc": rc, "wall_s": wall, "cpu_s": user + sys_, "user_s": user, "sys_s": sys_,
           "loadavg_before": list(load0), "loadavg_after": list(os.getloadavg())}
    if rc not in (0, 1):  # verify exits 1 when a pose is off: a result, not a failure
        rec["stderr_tail"] = err[-1500:]
    rec["_stdout"] = out
    return rec


def place_args(out_dir: Path) -> list[str]:
    return ["place", CONFIG, "--out", str(out_dir), "--no-plots", "--quiet"]


def json_details(out_dir: Path, name: str, details) -> dict:
    """``details(d)`` of DIR/NAME's JSON ``d``, or ``{"error": ...}`` when the command left
    none to read (or a broken one)."""
    try:
        d = json.loads((out_dir / name).read_text())
    except (OSError, ValueError) as e:
        return {"error": f"{name}: {e}"}
    return details(d)


def place_details(out_dir: Path) -> dict:
    """Stage timings and the IK check's verdict from DIR/result.json."""
    return json_details(out_dir, "result.json", _place_summary)


def _place_summary(d: dict) -> dict:
    ik = d.get("ik_check") or {}
    arms = [{"arm": a.get("arm"), "follows": a.get("after", {}).get("follows"),
             "max_pos_err_mm": 1e3 * a["after"]["max_pos_err_m"] if "max_pos_err_m" in a.get("after", {}) else None,
             "max_rot_err_deg": a.get("after", {}).get("max_rot_err_deg"), "moved_m": a.get("moved_m"),
             "candidates_checked": a.get("candidates_checked")} for a in ik.get("arms", [])]
    return {"timings": d.get("timings"), "score": d.get("score"), "ik_check_follows": ik.get("follows"),
            "arms": arms}


def verify_details(out_dir: Path) -> dict:
    keys = ("timings", "follows", "all_reached", "max_pos_err_m", "max_rot_err_deg")
    return json_details(out_dir, "verify.json", lambda d: {k: d.get(k) for k in keys})


def calibrate_data(tmp: Path):
    """40 poses of OpenCV's hand-eye protocol as two pose CSVs; returns the true X (4, 4)."""
    from jaxsoft.calibration.csv_io import write_pose_csv
    from jaxsoft.calibration.simulate import opencv_protocol

    d = opencv_protocol(np.random.default_rng(N_POSES), n_poses=N_POSES)
    t = np.arange(N_POSES) * 0.1
    write_pose_csv(tmp / "a.csv", t, d.T_A_a)
    write_pose_csv(tmp / "b.csv", t, d.T_B_b)
    return np.asarray(d.X)


def calibrate_details(stdout: str, X_true) -> dict:
    """Accuracy of the printed X against the true one (rotation deg, translation mm)."""
    from jaxsoft.geometry_np import rotation_angle

    try:
        d = json.loads(stdout)
        X = np.asarray(d["X"], float)
    except (ValueError, KeyError, TypeError) as e:
        return {"error": f"calibrate --json output: {e}"}
    return {"rot_err_deg": float(np.degrees(rotation_angle(X[:3, :3].T @ X_true[:3, :3]))),
            "trans_err_mm": float(1e3 * np.linalg.norm(X[:3, 3] - X_true[:3, 3])), "status": d.get("status")}


def servo_details(stdout: str) -> dict:
    m = re.search(r"final: ([\d.]+) mm after ([\d.]+) s \((\w+)\)", stdout)
    return {"final_err_mm": float(m[1]), "simulated_s": float(m[2]), "status": m[3]} if m else {
        "error": "no 'final:' line in the output"}


def short(rec: dict) -> dict:
    return {k: v for k, v in rec.items() if not k.startswith("_")}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--old", default=OLD, help=f"baseline revision (default {OLD}, when issue 13 was filed)")
    p.add_argument("--new", default="HEAD", help="revision to measure (default HEAD)")
    p.add_argument("--only", default=",".join(COMMANDS), help="comma-separated subset of " + ", ".join(COMMANDS))
    p.add_argument("--timeout", type=float, default=420.0, help="seconds per command at most")
    p.add_argument("--repeats", type=int, default=1,
                   help="runs of each warm phase, old and new alternating (medians reported; cold runs once)")
    p.add_argument("--out", default=str(RESULTS), help="results JSON ('-' for none)")
    args = p.parse_args(argv)
    only = [c for c in COMMANDS if c in args.only.split(",")]
    bad = set(args.only.split(",")) - set(COMMANDS)
    if bad:
        p.error(f"--only: unknown {sorted(bad)}; choose from {', '.join(COMMANDS)}")

    t_start = time.perf_counter()
    tmp = Path(tempfile.mkdtemp(prefix="jaxsoft-latency-"))
    versions = ("old", "new")
    trees, commits = {}, {}
    for v, rev in (("old", args.old), ("new", args.new)):
        trees[v], commits[v] = export_tree(rev, tmp / v / "tree")
    log(f"trees: old {commits['old'][:9]}, new {commits['new'][:9]} in {tmp}")
    result = {"machine": machine(), "commits": commits, "repetitions": args.repeats, "targets": TARGETS,
              "notes": [
                  f"{args.repeats} repetition(s) of each warm phase, old and new alternating, medians of wall and "
                  "CPU seconds (each run in 'samples'); cold phases once (the whole run is ~15 min on the loaded "
                  "2-core VM with one repetition)",
                  "both trees exported by git archive and run as python -m jaxsoft.cli.main from their own folder "
                  "(their own configs and robots); the same flags for both: every flag used exists at the baseline",
                  "cold: JAXSOFT_COMPILE_CACHE a new empty directory; warm: that directory again; workspace "
                  "tables in the default user cache (JAXSOFT_CACHE), prepared first and timed apart",
                  "cpu_s is the child's user + system time (getrusage RUSAGE_CHILDREN deltas); XLA runs on both "
                  "cores, so cpu_s can exceed wall_s",
                  "servo target 1.2,0.3,0.4 (position only; --target is required); realtime factor = simulated "
                  "s / process wall s, marginal = 18 s / (wall of the 20 s run - wall of a 2 s run), both warm (and the same with CPU s)"],
              "runs": {}}
    runs = result["runs"]
    place_out = {v: tmp / v / "place" for v in versions}

    def cache(v, name):
        d = tmp / v / f"xla-{name}"
        d.mkdir(exist_ok=True)
        return d

    def one(cmd, v, phase, cli_args, cache_dir):
        """Run and record; a phase run again keeps every run in ``samples`` and reports the
        medians of wall and CPU seconds."""
        rec = run_cli(trees[v], cli_args, cache_dir, args.timeout)
        log(f"  {cmd:9s} {v} {phase:5s}: wall {rec['wall_s']:6.1f} s, cpu {rec['cpu_s']:6.1f} s, rc {rec['rc']}, "
            f"load {rec['loadavg_before'][0]:.1f} -> {rec['loadavg_after'][0]:.1f}")
        prev = runs.get(cmd, {}).get(v, {}).get(phase)
        samples = (prev["samples"] if prev else []) + [short(rec)]
        if len(samples) > 1:
            rec = dict(rec, samples=samples, wall_s=float(np.median([r["wall_s"] for r in samples])),
                       cpu_s=float(np.median([r["cpu_s"] for r in samples])))
        else:
            rec["samples"] = samples
        runs.setdefault(cmd, {}).setdefault(v, {})[phase] = rec
        return rec

    def repeats(phase):
        return range(1 if phase in ("cold", "once") else max(1, args.repeats))

    if "startup" in only:  # the floor under every command: Python, JAX and the CLI's imports
        for _ in repeats("warm"):
            for v in versions:
                one("startup", v, "warm", ["--help"], "off")

    # workspace tables (and, where the code caches it, their fold) into the user cache,
    # through the place command itself: short GA, no IK check, no persistent compile cache
    if "place" in only or "verify" in only:
        for v in versions:
            one("prepare_tables", v, "once", ["place", CONFIG, "--out", str(tmp / v / "prep"), "--no-plots", "--quiet",
                                              "--no-ik-check", "--generations", "2"], "off")

    if "place" in only or "verify" in only:
        caches = {v: cache(v, "place") for v in versions}
        phases = ("cold", "warm") if "place" in only else ("cold",)
        for phase in phases:
            for v in versions:
                rec = one("place" if "place" in only else "place_untimed", v, phase, place_args(place_out[v]),
                          caches[v])
                rec["result"] = place_details(place_out[v])

    if "verify" in only:
        caches = {v: cache(v, "verify") for v in versions}
        for phase in ("cold", "warm"):
            for v in versions:
                rec = one("verify", v, phase, ["verify", str(place_out[v]), "--perturb", "20", "--no-plots", "--quiet"],
                          caches[v])
                rec["result"] = verify_details(place_out[v])

    if "calibrate" in only:
        X_true = calibrate_data(tmp)
        caches = {v: cache(v, "calibrate") for v in versions}
        for phase in ("cold", "warm"):
            for _ in repeats(phase):
                for v in versions:
                    rec = one("calibrate", v, phase, ["calibrate", str(tmp / "a.csv"), str(tmp / "b.csv"), "--json"],
                              caches[v])
                    rec["result"] = calibrate_details(rec["_stdout"], X_true)

    if "servo" in only:
        caches = {v: cache(v, "servo") for v in versions}
        base = ["servo", "--robot", "kaa", "--target", SERVO_TARGET]
        for phase, dur in (("cold", SERVO_S), ("warm", SERVO_S), ("warm_2s", SERVO_SHORT_S)):
            for _ in repeats(phase):
                for v in versions:
                    rec = one("servo", v, phase, base + ["--duration", f"{dur:g}"], caches[v])
                    rec["result"] = servo_details(rec["_stdout"])
        for v in versions:
            r = runs["servo"][v]
            for phase in ("cold", "warm"):
                r[phase]["realtime_factor"] = SERVO_S / r[phase]["wall_s"]
            dw = r["warm"]["wall_s"] - r["warm_2s"]["wall_s"]
            r["marginal_realtime_factor"] = (SERVO_S - SERVO_SHORT_S) / dw if dw > 0 else None
            dc = r["warm"]["cpu_s"] - r["warm_2s"]["cpu_s"]
            r["marginal_realtime_factor_by_cpu"] = (SERVO_S - SERVO_SHORT_S) / dc if dc > 0 else None

    # ratios new/old
    ratios = {}
    for cmd, by_v in runs.items():
        if "old" in by_v and "new" in by_v:
            for phase in by_v["new"]:
                o, n = by_v["old"].get(phase), by_v["new"][phase]
                if isinstance(o, dict) and isinstance(n, dict) and o.get("rc") in (0, 1) and n.get("rc") in (0, 1):
                    ratios[f"{cmd}_{phase}"] = {"wall": n["wall_s"] / o["wall_s"], "cpu": n["cpu_s"] / o["cpu_s"]}
    result["ratios_new_over_old"] = ratios
    result["targets_met"] = targets_met(runs)
    result["total_s"] = time.perf_counter() - t_start
    for by_v in runs.values():
        for recs in by_v.values():
            for rec in recs.values():
                if isinstance(rec, dict):
                    rec.pop("_stdout", None)
    print_table(runs, ratios)
    print(f"targets (new, process wall): {json.dumps(result['targets_met'])}")
    print(f"total {result['total_s']:.0f} s")
    if args.out != "-":
        from jaxsoft.files import write_json_atomic

        write_json_atomic(result, args.out)
        log(f"wrote {args.out}")
    shutil.rmtree(tmp, ignore_errors=True)
    return 0


def targets_met(runs: dict) -> dict:
    """Issue 13's targets for the new code, by wall time (and, for reference, by CPU)."""
    out = {}
    new = {cmd: by_v.get("new", {}) for cmd, by_v in runs.items()}

    def check(name, rec, limit):
        if rec and rec.get("rc") in (0, 1):
            out[name] = {"limit_s": limit, "wall_s": rec["wall_s"], "met": rec["wall_s"] <= limit,
                         "cpu_s": rec["cpu_s"], "met_by_cpu": rec["cpu_s"] <= limit}

    check("place_cold", new.get("place", {}).get("cold"), TARGETS["place_cold_s"])
    check("place_warm", new.get("place", {}).get("warm"), TARGETS["place_warm_s"])
    for ph in ("cold", "warm"):
        check(f"verify_{ph}", new.get("verify", {}).get(ph), TARGETS["verify_s"])
        check(f"calibrate_{ph}", new.get("calibrate", {}).get(ph), TARGETS["calibrate_first_call_s"])
    s = new.get("servo", {})
    for ph in ("cold", "warm"):
        if s.get(ph, {}).get("realtime_factor") is not None:
            out[f"servo_{ph}_realtime_factor"] = {"limit": TARGETS["servo_realtime_factor"],
                                                  "value": s[ph]["realtime_factor"],
                                                  "met": s[ph]["realtime_factor"] >= TARGETS["servo_realtime_factor"]}
    for k in ("marginal_realtime_factor", "marginal_realtime_factor_by_cpu"):
        if s.get(k) is not None:
            out[f"servo_{k}"] = {"limit": TARGETS["servo_realtime_factor"], "value": s[k],
                                 "met": s[k] >= TARGETS["servo_realtime_factor"]}
    return out


def print_table(runs: dict, ratios: dict) -> None:
    print(f"{'command':15s} {'phase':8s} {'old wall':>9s} {'new wall':>9s} {'old cpu':>8s} {'new cpu':>8s} "
          f"{'wall n/o':>8s} {'cpu n/o':>8s} {'load old/new':>13s}")
    for cmd, by_v in runs.items():
        phases = list(dict.fromkeys([*by_v.get("old", {}), *by_v.get("new", {})]))
        for ph in phases:
            o, n = by_v.get("old", {}).get(ph), by_v.get("new", {}).get(ph)
            if not isinstance(o, dict) and not isinstance(n, dict):
                continue

            def f(r, k):
                return f"{r[k]:.1f}" + ("" if r["rc"] in (0, 1) else "!") if isinstance(r, dict) else "-"

            r = ratios.get(f"{cmd}_{ph}", {})
            lo = f"{o['loadavg_before'][0]:.1f}" if isinstance(o, dict) else "-"
            ln = f"{n['loadavg_before'][0]:.1f}" if isinstance(n, dict) else "-"
            print(f"{cmd:15s} {ph:8s} {f(o, 'wall_s'):>9s} {f(n, 'wall_s'):>9s} {f(o, 'cpu_s'):>8s} "
                  f"{f(n, 'cpu_s'):>8s} {r.get('wall', float('nan')):8.2f} {r.get('cpu', float('nan')):8.2f} "
                  f"{lo + '/' + ln:>13s}")
    for cmd, by_v in runs.items():
        for v, recs in by_v.items():
            for ph, rec in recs.items():
                if isinstance(rec, dict) and "result" in rec:
                    print(f"  {cmd} {v} {ph}: {json.dumps(rec['result'])}")
        if cmd == "servo":
            for v in by_v:
                print(f"  servo {v}: realtime factor cold {by_v[v]['cold'].get('realtime_factor', 0):.2f}, warm "
                      f"{by_v[v]['warm'].get('realtime_factor', 0):.2f}, marginal "
                      f"{by_v[v].get('marginal_realtime_factor') or float('nan'):.1f} (by CPU "
                      f"{by_v[v].get('marginal_realtime_factor_by_cpu') or float('nan'):.1f})")


if __name__ == "__main__":
    sys.exit(main())
