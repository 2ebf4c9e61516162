"""``jaxsoft calibrate A.csv B.csv``: the transform between two pose sensors on one body.

Each file holds one sensor's poses in its own reference frame (``t, x, y, z, qw, qx, qy,
qz``); rows are paired by timestamp, and the result is ``X = T_a_b`` (sensor b in sensor
a's frame), ``T_A_B`` (Eq. 3.3), residuals, the observability diagnostic and a status.
Exit code 0 for ``ok`` or ``warning``; 1 for ``inconsistent`` (the fit does not explain the
data: the report lists the likely causes) and, with ``--allow-degenerate``, ``degenerate``;
2 for bad input (one line naming the file and row).
"""

from __future__ import annotations

import dataclasses
import json
import sys

from jaxsoft.validate import SEED, float_arg, int_arg

MAX_RESTARTS = 10_000  # each start is refined in one vmapped call: memory grows with the count


def register(sub):
    p = sub.add_parser(
        "calibrate", help="find the transform between two pose sensors on one rigid body (AX = XB)",
        description="Calibrate sensor b against sensor a from two pose streams recorded while moving the body "
                    "they share (thesis Sec. 3.1). CSV rows: t, x, y, z, qw, qx, qy, qz (s, m, unit quaternion).")
    p.add_argument("a_csv", metavar="A.csv", help="poses of sensor a in its reference frame A")
    p.add_argument("b_csv", metavar="B.csv", help="poses of sensor b in its reference frame B")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--tolerance", type=float_arg(0), default=0.01, metavar="S",
                   help="pair rows whose timestamps differ by at most S seconds (default 0.01)")
    p.add_argument("--model", choices=["poses", "deltas"], default="poses",
                   help="poses: AX = YB on the samples (default); deltas: AX = XB on motions (thesis)")
    p.add_argument("--pairs", choices=["all", "consecutive"], default=None,
                   help="motions between all pairs of samples or consecutive ones "
                        "(default: all pairs, of 400 evenly spaced samples beyond 400)")
    p.add_argument("--robust", choices=["none", "huber", "cauchy"], default="none", help="robust loss")
    p.add_argument("--screw-tol-deg", type=float_arg(0, 180, lo_open=True), default=None, metavar="DEG",
                   help="reject motions whose rotation angles differ by more than DEG between the sensors")
    p.add_argument("--min-motion-deg", type=float_arg(0, 180), default=1.0, metavar="DEG",
                   help="ignore motions rotating less than DEG (default 1)")
    p.add_argument("--restarts", type=int_arg(1, MAX_RESTARTS), default=50,
                   help=f"refinement starts (default 50, as the thesis; at most {MAX_RESTARTS:,})")
    p.add_argument("--seed", type=SEED, default=0, help="seed of the random restarts")
    p.add_argument("--allow-degenerate", action="store_true",
                   help="print a result with status 'degenerate' instead of failing (exit code 1)")
    p.set_defaults(func=run)


def run(args) -> int:
    from jaxsoft.calibration import calibrate_sensors, pair_by_time, read_pose_csv
    from jaxsoft.errors import InputDataError

    a = read_pose_csv(args.a_csv)
    b = read_pose_csv(args.b_csv)
    paired = pair_by_time(a, b, args.tolerance)
    n = paired.T_A_a.shape[0]
    if n < 3:
        raise InputDataError(
            f"only {n} rows of {args.a_csv} ({len(a.t)} rows) and {args.b_csv} ({len(b.t)} rows) pair up within "
            f"{args.tolerance:g} s: need at least 3 (check the time bases or raise --tolerance)")
    pairs = args.pairs or "auto"
    if sys.stderr.isatty():  # one jitted call, no steps to count: say what the wait is
        print(f"calibrating {n} paired samples (the first run for a range of sample counts compiles, "
              "once: later runs read the compile cache) ...", file=sys.stderr, flush=True)
    res = calibrate_sensors(
        paired.T_A_a, paired.T_B_b, model=args.model, pairs=pairs, n_restarts=args.restarts,
        key=args.seed, robust=args.robust, screw_tol_deg=args.screw_tol_deg,
        min_motion_deg=args.min_motion_deg, strict=not args.allow_degenerate, names=(args.a_csv, args.b_csv))
    if res.status == "inconsistent":  # with the timestamps: is one clock offset?
        from jaxsoft.calibration.consistency import time_offset

        lag = time_offset(a, b, args.tolerance, (args.a_csv, args.b_csv))
        if lag:
            res = dataclasses.replace(res, warnings=(lag,) + res.warnings)
    warnings = list(a.warnings) + list(b.warnings)
    if paired.dropped_a or paired.dropped_b:
        warnings.append(f"unpaired samples dropped: {paired.dropped_a} of {len(a.t)} in {args.a_csv}, "
                        f"{paired.dropped_b} of {len(b.t)} in {args.b_csv} (tolerance {args.tolerance:g} s)")
    status = res.status if res.status != "ok" or not warnings else "warning"
    if args.json:
        out = res.to_dict()
        out.update(status=status, warnings=warnings + out["warnings"], paired=n,
                   dropped={"a": paired.dropped_a, "b": paired.dropped_b},
                   files={"a": args.a_csv, "b": args.b_csv})
        print(json.dumps(out, indent=2))
    else:
        print(f"paired samples     {n} ({args.a_csv}, {args.b_csv})")
        print(res.summary(warnings))
    return 1 if res.status in ("degenerate", "inconsistent") else 0
