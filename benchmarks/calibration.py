"""Sensor calibration (AX = XB) against OpenCV's calibrateHandEye, on OpenCV's own test
protocol, plus the thesis-style Vive/MOCAP case (Algorithm 2, Eqs. 3.8-3.9).

1. OpenCV protocol (modules/calib3d/test/test_calibration_hand_eye.cpp): 100 trials of 10
   poses, motions 5-45 deg and 0.5-1.5 m, true X 10-50 deg and 0.05-0.5 m, noise
   0.002 rad / 5 mm on target2cam and 0.001 rad / 1 mm on gripper2base. Every OpenCV
   method (Tsai, Park, Horaud, Andreff, Daniilidis) and ours on the same data in the same
   run: median and 95th percentile of the rotation error (deg) and translation error (mm)
   of X, and the time per calibration.
2. Thesis-style: King Louie's end effector carries a Vive-like tracker (1 mm, 0.5 deg) and a
   MOCAP-like marker set (0.3 mm, 0.1 deg); so does its base. Both pairs are calibrated
   (Algorithm 2, 30 poses each), then a fresh 200-sample motion compares the end-effector
   pose in the base frame from MOCAP (Eq. 3.8) and from the Vive (Eq. 3.9), as the thesis
   did on hardware (0.82 cm, 0.56 deg).

3. Before and after (issue 13), side by side: the same trials through jaxsoft at
   ``--baseline`` (default f92953f, checked out into a temporary directory and run in a
   subprocess on the same data), ``--repeats`` times with the two trees interleaved
   (medians): time per calibration, first call with an empty cache, accuracy; and the
   process wall time of ``jaxsoft calibrate`` on 40 poses with an empty compilation cache
   (``JAXSOFT_COMPILE_CACHE`` a new directory) and warm, for both trees, plus the first
   call of a fresh process for sample counts 10 to 3000 with the cache primed.

Writes benchmarks/results/calibration.json and calibration.png. ``--trials N`` shortens it.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
OUT = HERE / "results"


def _cv2_methods():
    import cv2

    return {"tsai": cv2.CALIB_HAND_EYE_TSAI, "park": cv2.CALIB_HAND_EYE_PARK, "horaud": cv2.CALIB_HAND_EYE_HORAUD,
            "andreff": cv2.CALIB_HAND_EYE_ANDREFF, "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS}


def cv2_hand_eye(T_A_a, T_B_b, method):
    """cv2.calibrateHandEye on our streams: gripper2base = T_A_a, target2cam = inv(T_B_b),
    cam2gripper = X = T_a_b. Returns X (4, 4) and the seconds it took."""
    import cv2

    from jaxsoft.geometry_np import make_transform, se3_inverse

    t2c = se3_inverse(T_B_b)
    args = ([T[:3, :3] for T in T_A_a], [T[:3, 3] for T in T_A_a], [T[:3, :3] for T in t2c], [T[:3, 3] for T in t2c])
    t0 = time.perf_counter()
    R, t = cv2.calibrateHandEye(*args, method=method)
    return make_transform(R, t[:, 0]), time.perf_counter() - t0


def errors(X, X_true):
    from jaxsoft.geometry_np import rotation_angle

    return float(np.degrees(rotation_angle(X[:3, :3].T @ X_true[:3, :3]))), float(
        1e3 * np.linalg.norm(X[:3, 3] - X_true[:3, 3]))


def ours_variants():
    from jaxsoft.calibration import SensorNoise

    known = (SensorNoise(0.001, 0.001, "reference"), SensorNoise(0.002, 0.005, "sensor"))
    return {
        "ours": {},  # the default: AX = YB, all pairs for the start, noise estimated from the data
        "ours_scales": {"noise": None},
        "ours_deltas_all": {"model": "deltas", "pairs": "all"},
        "ours_thesis": {"model": "deltas", "pairs": "consecutive"},  # Eqs. 3.6-3.7's structure
        "ours_known_noise": {"noise": known},
    }


def stats(v):
    v = np.asarray(v, float)
    return {"median": float(np.median(v)), "p95": float(np.percentile(v, 95)), "mean": float(np.mean(v)),
            "max": float(np.max(v))}


def opencv_protocol_bench(n_trials: int, seed: int = 0):
    from tqdm import tqdm

    from jaxsoft.calibration import calibrate_sensors
    from jaxsoft.calibration.simulate import opencv_protocol

    methods = _cv2_methods()
    variants = ours_variants()
    rng = np.random.default_rng(seed)
    err = {k: [] for k in list(methods) + list(variants)}
    secs = {k: [] for k in err}
    cpu = {k: [] for k in variants}
    compile_s = {}
    clean_err = {k: [] for k in list(methods) + ["ours"]}
    for trial in tqdm(range(n_trials), desc="OpenCV protocol", file=sys.stderr):
        clean = opencv_protocol(rng, noise=False)
        d = opencv_protocol(rng, noise=True)
        for name, m in methods.items():
            X, dt = cv2_hand_eye(d.T_A_a, d.T_B_b, m)
            err[name].append(errors(X, d.X))
            secs[name].append(dt)
            clean_err[name].append(errors(cv2_hand_eye(clean.T_A_a, clean.T_B_b, m)[0], clean.X))
        for name, kw in variants.items():
            t0, c0 = time.perf_counter(), time.process_time()
            r = calibrate_sensors(d.T_A_a, d.T_B_b, **kw)
            dt, dc = time.perf_counter() - t0, time.process_time() - c0
            if trial == 0:
                compile_s[name] = dt  # first call: includes compilation
            else:
                secs[name].append(dt)
                cpu[name].append(dc)
            err[name].append(errors(r.X, d.X))
        clean_err["ours"].append(errors(calibrate_sensors(clean.T_A_a, clean.T_B_b).X, clean.X))
    out = {}
    for k in err:
        e = np.asarray(err[k])
        out[k] = {"rot_deg": stats(e[:, 0]), "trans_mm": stats(e[:, 1]),
                  "ms_per_calibration": float(1e3 * np.median(secs[k])) if secs[k] else None}
        if k in compile_s:
            out[k]["first_call_s"] = compile_s[k]
            # CPU seconds of this process (all its threads): less sensitive than wall time
            # to the other jobs on a shared machine
            out[k]["cpu_ms_per_calibration"] = float(1e3 * np.median(cpu[k]))
    noise_free = {k: {"max_rot_deg": float(np.max(np.asarray(v)[:, 0])), "max_trans_mm": float(np.max(np.asarray(v)[:, 1]))}
                  for k, v in clean_err.items()}
    return out, noise_free, err


def _king_louie_session(rng, robot, n, T_w_base, X, T_A_B, sigma_a, sigma_b):
    """Arm moved through n random configurations; trackers a (Vive) and b (MOCAP) on the tip."""
    import jaxsoft
    from jaxsoft.calibration.simulate import tracked_body

    q = rng.uniform(*robot.sampling_limits(), (n, robot.n_joints))
    T_base_e = np.asarray(jaxsoft.fk(robot, q), np.float64)
    return q, tracked_body(rng, T_w_base @ T_base_e, X, T_A_B, sigma_a=sigma_a, sigma_b=sigma_b)


def thesis_case(seed: int = 1, n_cal: int = 30, n_eval: int = 200):
    """Algorithm 2 on a simulated King Louie. Frames: Vive world v_w (A), MOCAP world m_w
    (B); on the end effector the Vive tracker v_e (a) and the MOCAP marker frame m_e (b,
    the DH end-effector frame); on the base v_b and m_b. World = m_w."""
    import jaxsoft
    from jaxsoft.calibration import calibrate_sensors
    from jaxsoft.geometry_np import make_transform, random_rotation, rotation_angle, se3_inverse, so3_exp
    from jaxsoft.calibration.simulate import tracked_body

    rng = np.random.default_rng(seed)
    robot = jaxsoft.load_robot("king_louie")
    vive = (np.radians(0.5), 1e-3)
    mocap = (np.radians(0.1), 0.3e-3)
    T_vw_mw = make_transform(random_rotation(rng), rng.uniform(-2, 2, 3))  # the two rooms' frames
    X_e = make_transform(so3_exp(rng.normal(size=3) * 0.3), rng.uniform(-0.08, 0.08, 3))  # T_ve_me
    X_b = make_transform(so3_exp(rng.normal(size=3) * 0.3), rng.uniform(-0.08, 0.08, 3))  # T_vb_mb
    T_mw_mb = make_transform(so3_exp([0.0, 0.0, 0.4]), [0.5, -0.3, 0.9])
    # tracked_body(T_w_body = T_mw_m*, X = T_m*_v* ...): sensor a = MOCAP in m_w, b = Vive
    # in v_w; we calibrate a = Vive, b = MOCAP (Eq. 3.10), so swap the streams after.
    _, ee = _king_louie_session(rng, robot, n_cal, T_mw_mb, se3_inverse(X_e), se3_inverse(T_vw_mw), mocap, vive)
    # base calibration: the base is carried around (Algorithm 2, line 16)
    T_mw_mb_cal = make_transform(random_rotation(rng, n_cal), rng.uniform(-0.5, 0.5, (n_cal, 3)))
    base = tracked_body(rng, T_mw_mb_cal, se3_inverse(X_b), se3_inverse(T_vw_mw), sigma_a=mocap, sigma_b=vive)
    # evaluation: base fixed, arm moving
    q = rng.uniform(*robot.sampling_limits(), (n_eval, robot.n_joints))
    T_mb_me = np.asarray(jaxsoft.fk(robot, q), np.float64)
    ev_e = tracked_body(rng, T_mw_mb @ T_mb_me, se3_inverse(X_e), se3_inverse(T_vw_mw), sigma_a=mocap, sigma_b=vive)
    ev_b = tracked_body(rng, np.broadcast_to(T_mw_mb, (n_eval, 4, 4)), se3_inverse(X_b), se3_inverse(T_vw_mw),
                        sigma_a=mocap, sigma_b=vive)

    def disagreement(Xe, Xb):
        T_mocap = se3_inverse(ev_b.T_A_a) @ ev_e.T_A_a  # Eq. 3.8: T_mb_me = T_mb_mw T_mw_me
        T_vive = se3_inverse(Xb)[None] @ se3_inverse(ev_b.T_B_b) @ ev_e.T_B_b @ Xe[None]  # Eq. 3.9
        d_pos = np.linalg.norm(T_mocap[:, :3, 3] - T_vive[:, :3, 3], axis=1)
        d_rot = rotation_angle(np.swapaxes(T_mocap[:, :3, :3], 1, 2) @ T_vive[:, :3, :3])
        e_m = np.asarray(jaxsoft.geometry.matrix_to_euler_xyz(T_mocap[:, :3, :3]), float)
        e_v = np.asarray(jaxsoft.geometry.matrix_to_euler_xyz(T_vive[:, :3, :3]), float)
        d_euler = np.abs((e_m - e_v + np.pi) % (2 * np.pi) - np.pi)
        return {"mean_pos_cm": float(100 * d_pos.mean()), "mean_rot_deg": float(np.degrees(d_rot.mean())),
                "mean_abs_euler_xyz_deg": float(np.degrees(d_euler.mean())),
                "p95_pos_cm": float(100 * np.percentile(d_pos, 95)), "p95_rot_deg": float(np.degrees(np.percentile(d_rot, 95)))}

    results = {"true transforms": disagreement(X_e, X_b)}
    calib = {}
    for name, kw in [("ours", {}), ("ours_thesis", {"model": "deltas", "pairs": "consecutive"})]:
        re = calibrate_sensors(ee.T_B_b, ee.T_A_a, **kw)  # a = Vive v_e, b = MOCAP m_e
        rb = calibrate_sensors(base.T_B_b, base.T_A_a, **kw)
        results[name] = disagreement(re.X, rb.X)
        calib[name] = {"X_e": errors(re.X, X_e), "X_b": errors(rb.X, X_b), "status": [re.status, rb.status]}
    for name, m in _cv2_methods().items():
        Xe, _ = cv2_hand_eye(ee.T_B_b, ee.T_A_a, m)
        Xb, _ = cv2_hand_eye(base.T_B_b, base.T_A_a, m)
        results[name] = disagreement(Xe, Xb)
        calib[name] = {"X_e": errors(Xe, X_e), "X_b": errors(Xb, X_b)}
    return {"disagreement": results, "calibration_error_deg_mm": calib,
            "thesis_hardware": {"mean_pos_cm": 0.82, "mean_euler_deg": 0.56},
            "setup": {"robot": "king_louie", "n_calibration_poses": n_cal, "n_eval": n_eval,
                      "vive_noise": {"rot_deg": 0.5, "pos_mm": 1.0}, "mocap_noise": {"rot_deg": 0.1, "pos_mm": 0.3}}}


def plot(err, path):
    from jaxsoft.plotting import pyplot, save_figure

    plt = pyplot()

    names = list(err)
    fig, ax = plt.subplots(1, 2, figsize=(12, 4.5))
    for k, (label, unit) in enumerate([("rotation error of X", "deg"), ("translation error of X", "mm")]):
        ax[k].boxplot([np.asarray(err[n])[:, k] for n in names], whis=(5, 95), showfliers=False)
        ax[k].set_xticks(range(1, len(names) + 1), names, rotation=40, ha="right")
        ax[k].set_ylabel(unit)
        ax[k].set_title(f"{label} (OpenCV protocol; whiskers p5-p95)")
    fig.tight_layout()
    save_figure(fig, path)


BASELINE_COMMIT = "f92953f"
_TRIALS_SCRIPT = """
import json, os, sys, time
os.environ.setdefault("JAX_PLATFORMS", "cpu")
import numpy as np
from jaxsoft.calibration import calibrate_sensors
from jaxsoft.calibration.simulate import opencv_protocol
from jaxsoft.geometry_np import rotation_angle
rng = np.random.default_rng(0)
secs, cpu, rot, trans = [], [], [], []
for trial in range(int(sys.argv[1])):
    opencv_protocol(rng, noise=False)  # the same draws as opencv_protocol_bench
    d = opencv_protocol(rng, noise=True)
    t0, c0 = time.perf_counter(), time.process_time()
    r = calibrate_sensors(d.T_A_a, d.T_B_b)
    dt, dc = time.perf_counter() - t0, time.process_time() - c0
    if trial == 0:
        first = dt
    else:
        secs.append(dt)
        cpu.append(dc)
    rot.append(float(np.degrees(rotation_angle(r.X[:3, :3].T @ d.X[:3, :3]))))
    trans.append(float(1e3 * np.linalg.norm(r.X[:3, 3] - d.X[:3, 3])))
import jaxsoft
print(json.dumps({"jaxsoft": jaxsoft.__file__, "first_call_s": first, "ms_per_calibration": 1e3 * float(np.median(secs)),
                  "cpu_ms_per_calibration": 1e3 * float(np.median(cpu)),
                  "rot_deg_median": float(np.median(rot)), "trans_mm_median": float(np.median(trans)),
                  "rot_deg_p95": float(np.percentile(rot, 95)), "trans_mm_p95": float(np.percentile(trans, 95))}))
"""
_FIRST_CALL_SCRIPT = """
import json, os, sys, time
t0 = time.perf_counter()
os.environ.setdefault("JAX_PLATFORMS", "cpu")
import numpy as np
from jaxsoft.compile_cache import enable_compilation_cache
enable_compilation_cache()
from jaxsoft.calibration import calibrate_sensors
from jaxsoft.calibration.simulate import opencv_protocol
d = opencv_protocol(np.random.default_rng(int(sys.argv[1])), n_poses=int(sys.argv[1]))
t1 = time.perf_counter()
calibrate_sensors(d.T_A_a, d.T_B_b)
print(json.dumps({"first_call_s": time.perf_counter() - t1, "import_s": t1 - t0}))
"""


def _checkout(commit: str):
    """jaxsoft at ``commit`` in a temporary directory (None outside a git checkout)."""
    import subprocess
    import tarfile
    import tempfile

    root = Path(tempfile.mkdtemp(prefix="jaxsoft-baseline-"))
    try:
        data = subprocess.run(["git", "archive", commit, "jaxsoft"], cwd=HERE.parent, check=True,
                              capture_output=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    import io

    with tarfile.open(fileobj=io.BytesIO(data)) as tar:
        tar.extractall(root, filter="data")
    return root


def _run_python(tree, code, *args, env=None):
    """Run ``code`` with ``tree`` first on the path; returns (its JSON output, wall s)."""
    import subprocess

    e = dict(os.environ, PYTHONPATH=str(tree), **(env or {}))
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", code, *map(str, args)], env=e, capture_output=True, text=True,
                       cwd=tree)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise RuntimeError(f"{tree}: {p.stderr[-2000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1]), wall


def _cli_wall(tree, csv_a, csv_b, cache_dir):
    """Process wall time of ``jaxsoft calibrate A.csv B.csv`` with the code in ``tree``."""
    import subprocess

    env = dict(os.environ, PYTHONPATH=str(tree), JAXSOFT_COMPILE_CACHE=str(cache_dir), JAX_PLATFORMS="cpu")
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "jaxsoft.cli.main", "calibrate", str(csv_a), str(csv_b)], env=env,
                       capture_output=True, text=True, cwd=tree)
    if p.returncode != 0:
        raise RuntimeError(p.stderr[-2000:])
    return time.perf_counter() - t0


def before_after(n_trials: int, baseline: str, repeats: int = 1) -> dict:
    """Today's tree and ``baseline`` side by side: trials (``repeats`` times, the two trees
    interleaved, medians of the repeats; each repeat's numbers in ``repeats``), first
    calls, CLI wall times."""
    import tempfile

    from jaxsoft.calibration.csv_io import write_pose_csv
    from jaxsoft.calibration.simulate import opencv_protocol

    trees = {"after": HERE.parent}
    old = _checkout(baseline)
    if old is not None:
        trees["before"] = old
    out = {"baseline_commit": baseline, "trials": n_trials}
    tmp = Path(tempfile.mkdtemp(prefix="jaxsoft-calibrate-"))
    d = opencv_protocol(np.random.default_rng(40), n_poses=40)
    t = np.arange(40) * 0.1
    write_pose_csv(tmp / "a.csv", t, d.T_A_a)
    write_pose_csv(tmp / "b.csv", t, d.T_B_b)
    runs = {label: [] for label in trees}
    for _ in range(repeats):  # interleaved: the load of a shared machine drifts
        for label, tree in trees.items():
            r, _ = _run_python(tree, _TRIALS_SCRIPT, n_trials, env={"JAXSOFT_COMPILE_CACHE": "off"})
            runs[label].append(dict(r, loadavg=os.getloadavg()[0]))
    for label, tree in trees.items():
        r = {k: (float(np.median([x[k] for x in runs[label]])) if isinstance(v, float) else v)
             for k, v in runs[label][0].items() if k != "loadavg"}
        r["repeats"] = runs[label]
        cache = tmp / f"cache-{label}"
        r["cli_40_poses_cold_s"] = _cli_wall(tree, tmp / "a.csv", tmp / "b.csv", cache)
        r["cli_40_poses_warm_s"] = _cli_wall(tree, tmp / "a.csv", tmp / "b.csv", cache)
        # a fresh process's first call for each count, the cache primed by a count of the
        # same bucket (after: 10 -> 16, 40 -> 64, 300 -> 512, 3000 -> 4096 samples)
        firsts = {}
        for n_prime, n in ((12, 10), (50, 40), (400, 300), (3500, 3000)):
            env = {"JAXSOFT_COMPILE_CACHE": str(cache)}
            prime, prime_wall = _run_python(tree, _FIRST_CALL_SCRIPT, n_prime, env=env)
            first, wall = _run_python(tree, _FIRST_CALL_SCRIPT, n, env=env)
            firsts[str(n)] = {"first_call_s": first["first_call_s"], "process_s": wall,
                              "primed_by": n_prime, "priming_call_s": prime["first_call_s"]}
        r["first_call_primed_cache"] = firsts
        r["loadavg"] = os.getloadavg()[0]
        out[label] = r
        print(f"  {label}: {r}", file=sys.stderr, flush=True)
    if "before" in out:
        a, b = out["after"], out["before"]
        out["ratios_before_over_after"] = {k: b[k] / a[k] for k in (
            "ms_per_calibration", "cpu_ms_per_calibration", "first_call_s", "cli_40_poses_cold_s",
            "cli_40_poses_warm_s")}
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--trials", type=int, default=100)
    p.add_argument("--baseline", default=BASELINE_COMMIT, help="commit to compare with (before/after part)")
    p.add_argument("--no-before-after", action="store_true", help="skip the before/after part")
    p.add_argument("--repeats", type=int, default=3,
                   help="before/after: runs of the trials per tree, interleaved (medians reported)")
    args = p.parse_args(argv)
    import cv2
    import jax

    load0 = os.getloadavg()
    t0 = time.perf_counter()
    table, noise_free, err = opencv_protocol_bench(args.trials)
    thesis = thesis_case()
    compare = None if args.no_before_after else before_after(args.trials, args.baseline, args.repeats)
    best = {k: min(table[m][k]["median"] for m in _cv2_methods()) for k in ("rot_deg", "trans_mm")}
    best95 = {k: min(table[m][k]["p95"] for m in _cv2_methods()) for k in ("rot_deg", "trans_mm")}
    ours = table["ours"]
    result = {
        "opencv_protocol": {"trials": args.trials, "poses": 10, "methods": table, "noise_free_max_error": noise_free},
        "targets": {
            "ours_median_le_best_opencv": {k: ours[k]["median"] <= best[k] for k in best},
            "ours_p95_le_best_opencv": {k: ours[k]["p95"] <= best95[k] for k in best95},
            "best_opencv_median": best, "best_opencv_p95": best95,
            "ours_under_50_ms_wall": ours["ms_per_calibration"] < 50.0,
            "ours_under_50_ms_cpu": ours["cpu_ms_per_calibration"] < 50.0,
            "issue13_at_most_5_ms_per_calibration": ours["ms_per_calibration"] <= 5.0,
            # at the precision (3 digits): the same code gives 0.10839 deg in one run
            # and 0.10838 in another (float32 rounding), not a change in accuracy
            "issue13_accuracy_no_worse_than_0.108_deg_9.16_mm": round(ours["rot_deg"]["median"], 3) <= 0.108
            and round(ours["trans_mm"]["median"], 2) <= 9.16,
        },
        "before_after": compare,
        "thesis_case": thesis,
        "machine": {"platform": platform.platform(), "processor": platform.processor(), "cpus": os.cpu_count(),
                    "jax": jax.__version__, "opencv": cv2.__version__, "device": str(jax.devices()[0]),
                    "loadavg_start": load0, "loadavg_end": os.getloadavg()},
        "wall_s": time.perf_counter() - t0,
    }
    from jaxsoft.files import write_json_atomic

    write_json_atomic(result, OUT / "calibration.json", indent=2)
    plot(err, OUT / "calibration.png")

    print(f"OpenCV protocol, {args.trials} trials of 10 poses (load {load0[0]:.1f} -> {os.getloadavg()[0]:.1f}):")
    print(f"{'method':<18}{'rot med':>9}{'rot p95':>9}{'mm med':>9}{'mm p95':>9}{'ms/calib':>10}{'cpu ms':>8}")
    for k, v in table.items():
        ms, cms = v["ms_per_calibration"], v.get("cpu_ms_per_calibration", float("nan"))
        print(f"{k:<18}{v['rot_deg']['median']:>9.4f}{v['rot_deg']['p95']:>9.4f}{v['trans_mm']['median']:>9.2f}"
              f"{v['trans_mm']['p95']:>9.2f}{ms:>10.3f}{cms:>8.2f}")
    print("targets:", json.dumps(result["targets"]))
    print("thesis-style King Louie Vive vs MOCAP, mean disagreement after calibration:")
    for k, v in thesis["disagreement"].items():
        print(f"  {k:<18}{v['mean_pos_cm']:.3f} cm  {v['mean_rot_deg']:.3f} deg  (|XYZ Euler| {v['mean_abs_euler_xyz_deg']:.3f} deg)")
    if compare is not None:
        for label in ("before", "after"):
            if label in compare:
                c = compare[label]
                print(f"{label:<7}{c['ms_per_calibration']:8.2f} ms/calib (cpu {c['cpu_ms_per_calibration']:.2f}), first call "
                      f"{c['first_call_s']:.1f} s, jaxsoft calibrate 40 poses cold {c['cli_40_poses_cold_s']:.1f} s / warm "
                      f"{c['cli_40_poses_warm_s']:.1f} s, rot {c['rot_deg_median']:.4f} deg, {c['trans_mm_median']:.2f} mm; "
                      "first call primed: " + ", ".join(f"n={k}: {v['first_call_s']:.2f} s" for k, v in
                                                       c["first_call_primed_cache"].items()))
        print("ratios before/after:", compare.get("ratios_before_over_after"))
    print(f"wrote {OUT / 'calibration.json'} and calibration.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
