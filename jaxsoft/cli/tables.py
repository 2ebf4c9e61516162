"""``jaxsoft tables``: build a workspace table (into the cache or a file) and inspect one."""

from __future__ import annotations

import json
import math
import time

from jaxsoft.cli.options import add_actions, add_cache_dir, add_robot
from jaxsoft.validate import COUNT, FINITE, POSITIVE, SEED, float_arg


def register(sub):
    p = sub.add_parser("tables", help="build or inspect workspace tables (Algorithm 4)",
                       description="Build an arm's workspace table (FK, manipulability and payload binned "
                                   "over a joint grid), or show what a saved table holds.")
    tsub = add_actions(p, "tables_command", "ACTION")
    b = tsub.add_parser("build", help="build a table into the cache (or --out FILE)",
                        description="Build a workspace table. Spec options default to the robot's default "
                                    "spec (Table 4.1 for kaa and baxter_*).")
    add_robot(b, required=True, help="robot name or URDF path")
    b.add_argument("--limits", help="joint-limit set (kaa: sim, measured)")
    b.add_argument("--lower", type=FINITE, nargs=3, metavar=("X", "Y", "Z"), help="lower Cartesian bounds [m]")
    b.add_argument("--upper", type=FINITE, nargs=3, metavar=("X", "Y", "Z"), help="upper Cartesian bounds [m]")
    b.add_argument("--d-xyz", type=POSITIVE, nargs="+", metavar="M", help="position bin size(s) [m], one or three")
    b.add_argument("--d-rot-deg", type=float_arg(0, 360, lo_open=True), help="orientation bin size [deg], must divide 360")
    b.add_argument("--dq-deg", type=float_arg(0, 360, lo_open=True), help="joint step of the grid [deg]")
    b.add_argument("--sampling", choices=("grid", "random", "sobol", "product"))
    b.add_argument("--n-samples", type=COUNT, help="configurations for the sampling modes")
    b.add_argument("--seed", type=SEED)
    b.add_argument("--method", choices=("auto", "factorized", "direct"), default="auto")
    b.add_argument("--out", help="write the table to this file (.jxtable) instead of the cache")
    add_cache_dir(b)
    b.add_argument("--force", action="store_true",
                   help="rebuild even if the cache holds the table (a damaged cached table is always rebuilt)")
    b.add_argument("--max-hours", type=POSITIVE, default=24.0 * 7,
                   help="refuse a build estimated to take longer (default a week); builds that do not fit in "
                        "memory are always refused, with the estimate")
    b.add_argument("--no-progress", action="store_true")
    b.set_defaults(func=run_build)
    i = tsub.add_parser("info", help="show a saved table's spec, robot and statistics")
    i.add_argument("file")
    i.add_argument("--json", action="store_true", help="print JSON")
    i.set_defaults(func=run_info)
    p.set_defaults(func=lambda args: 0)


FLAGS = {"lower": "--lower", "upper": "--upper", "d_xyz": "--d-xyz", "d_rot": "--d-rot-deg", "dq": "--dq-deg",
         "sampling": "--sampling", "n_samples": "--n-samples", "seed": "--seed"}  # TableSpec field -> flag


def spec_from_args(args, robot):
    """The robot's default spec with the given command-line fields replaced."""
    from jaxsoft.errors import ConfigError
    from jaxsoft.tables.spec import default_spec, replace_spec

    d = {}
    if args.lower:
        d["lower"] = args.lower
    if args.upper:
        d["upper"] = args.upper
    if args.d_xyz:
        if len(args.d_xyz) not in (1, 3):
            raise ConfigError("command line", "--d-xyz", f"give one or three sizes, got {len(args.d_xyz)}")
        d["d_xyz"] = args.d_xyz * 3 if len(args.d_xyz) == 1 else args.d_xyz
    if args.d_rot_deg is not None:
        d["d_rot"] = math.radians(args.d_rot_deg)
    if args.dq_deg is not None:
        d["dq"] = math.radians(args.dq_deg)
    if args.sampling:
        d["sampling"] = args.sampling
    if args.n_samples is not None:
        d["n_samples"] = args.n_samples
    if args.seed is not None:
        d["seed"] = args.seed
    spec = replace_spec(default_spec(robot.name, robot), d, "command line", FLAGS)
    if args.n_samples is not None and spec.sampling == "grid":  # the grid would ignore it
        raise ConfigError("command line", "--n-samples", "applies to --sampling random, sobol or product; "
                          "the grid's size is set by --dq-deg")
    return spec


def _load_robot(args):
    """The robot of the flags; a bad --limits is reported against the flag, not the robot file."""
    from jaxsoft.errors import ConfigError
    from jaxsoft.robot.registry import load_robot

    try:
        return load_robot(args.robot, args.base_link, args.tip_link, **({"limits": args.limits} if args.limits else {}))
    except ConfigError as exc:
        if args.limits and exc.field == "limits":
            raise ConfigError("command line", "--limits", f"{exc.problem} (robot {args.robot})") from None
        raise


def run_build(args) -> int:
    from jaxsoft.files import check_output_dir, check_output_file
    from jaxsoft.sizes import check_fits
    from jaxsoft.tables.build import KNOB, build_table, estimate_build
    from jaxsoft.tables.store import cache_dir, cache_path, read_cached, save_table

    if args.out:
        check_output_file(args.out, "--out")
    else:
        check_output_dir(cache_dir(args.cache_dir), "--cache-dir" if args.cache_dir else "table cache")
    robot = _load_robot(args)
    spec = spec_from_args(args, robot)
    path = args.out or cache_path(robot, spec, args.cache_dir)
    n = spec.n_configurations(robot)
    # the cache's rule (tables.store.read_cached): a valid table is kept, a damaged one rebuilt
    if not args.out and not args.force and read_cached(path, robot, spec) is not None:
        print(f"{path}: already built (use --force to rebuild)")
        return 0
    estimate = check_fits(estimate_build(robot, spec, args.method), KNOB, max_seconds=args.max_hours * 3600)
    print(f"building {robot.name} table: {n:,} configurations ({spec.sampling}), {spec.size:,} bins {spec.shape}, "
          f"{estimate.text()}")
    t0 = time.perf_counter()
    table = build_table(robot, spec, progress=not args.no_progress, method=args.method,
                        max_seconds=args.max_hours * 3600)
    dt = time.perf_counter() - t0
    path = save_table(table, path)
    s = table.summary()
    print(f"built in {dt:.1f} s ({n / dt:,.0f} configurations/s): {s['bins_reached']:,} bins reached, "
          f"{s['configurations_outside_bounds']:,} configurations outside the bounds")
    print(f"saved {path}")
    return 0


def run_info(args) -> int:
    from jaxsoft.tables.store import load_table

    t0 = time.perf_counter()
    table = load_table(args.file)
    s = table.summary() | {"file": str(args.file), "load_s": round(time.perf_counter() - t0, 3)}
    if args.json:
        print(json.dumps(s, indent=2))
        return 0
    sp = s["spec"]
    print(f"{s['file']}: {s['robot']} (fingerprint {s['robot_fingerprint']}), spec {s['spec_hash']}")
    print(f"  bounds {sp['lower']} .. {sp['upper']} m, bins {sp['d_xyz']} m, {math.degrees(sp['d_rot']):g} deg; "
          f"shape {tuple(s['shape'])} = {s['bins']:,} bins")
    mode = sp["sampling"] + (f", {sp['n_samples']:,} samples, seed {sp['seed']}" if sp["sampling"] != "grid"
                             else f", dq {math.degrees(sp['dq']):g} deg")
    print(f"  {s['configurations']:,} configurations ({mode}); {s['configurations_outside_bounds']:,} outside the bounds")
    print(f"  {s['bins_reached']:,} bins reached; w_max up to {s['w_max_max']:.4g} (mean {s['w_max_mean']:.4g}); "
          f"median payload at w_max {s['payload_at_w_median_n']:.4g} N")
    print(f"  payload assumes gravity {s['gravity_base']} in the base frame; loaded in {s['load_s']:.2f} s")
    return 0
