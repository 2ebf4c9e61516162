"""``jaxsoft verify DIR``: plan joint paths from a placement and measure the tracking (Sec. 4.3)."""

from __future__ import annotations

import json
import math

from jaxsoft.cli.options import add_output_flags
from jaxsoft.validate import NON_NEGATIVE, POSITIVE, SEED, int_arg


def register(sub):
    p = sub.add_parser(
        "verify", help="check a placement: joint paths along the object path and their tracking errors",
        description="Plan each arm's joint path along the object path from the placed bases (IK seeded by the "
                    "previous pose), report the position and orientation error of FK of that path at every pose, "
                    "and write DIR/verify.json and DIR/verify_*.png. A workspace set is solved pose by pose, then "
                    "its corner-to-corner paths (and the task's [[check.paths]]) are planned and reported beside "
                    "the thesis's numbers. Exit code 1 when some pose is off by more than --max-pos-err-m.")
    p.add_argument("dir", metavar="DIR", help="placement output directory (holds result.json)")
    p.add_argument("--perturb", type=int_arg(0, 100_000), default=0, metavar="N",
                   help="also plan from N randomly perturbed bases and compare (thesis Figs. 4.19-4.21)")
    p.add_argument("--perturb-m", type=NON_NEGATIVE, help="largest offset of x, y, z [m] (default: the placement's, else 0.1)")
    p.add_argument("--perturb-deg", type=NON_NEGATIVE, help="largest offset of the angles [deg] (default: the placement's, else 10)")
    p.add_argument("--seed", type=SEED, default=0, help="seed of the IK restarts and the perturbations")
    p.add_argument("--max-jump-deg", type=POSITIVE, default=20.0, help="joint change between poses reported as a jump")
    p.add_argument("--max-pos-err-m", type=NON_NEGATIVE, default=0.01, help="acceptance bound on the position error [m]")
    p.add_argument("--restarts", type=int_arg(1, 4096), default=16, help="IK attempts per pose at most")
    p.add_argument("--rot-weight", type=POSITIVE, metavar="M_PER_RAD",
                   help="IK weight of the orientation error against position (default: a third of the arm's "
                        "reach); a small value makes unreachable poses trade orientation for position")
    add_output_flags(p, json_help="print verify.json to stdout instead of the summary", verbose=True)
    p.set_defaults(func=run)


def run(args) -> int:
    from jaxsoft.cli.progress_view import progress_output
    from jaxsoft.files import check_output_dir
    from jaxsoft.verify import verify_dir

    check_output_dir(args.dir, "DIR")  # verify.json and the plots go there: checked before the work
    with progress_output("verify", quiet=args.quiet or args.json) as progress:
        report = verify_dir(args.dir, seed=args.seed, perturb=args.perturb, perturb_m=args.perturb_m,
                            perturb_deg=args.perturb_deg, plots=not args.no_plots, progress=progress,
                            max_jump_rad=math.radians(args.max_jump_deg), n_restarts=args.restarts,
                            rot_weight=args.rot_weight)
    if args.json:
        print(json.dumps(report.to_dict(), indent=1))
    else:
        print(report.summary(verbose=args.verbose))
        print(f"wrote {args.dir.rstrip('/')}/verify.json" + "".join(f", {p}" for p in report.plots))
    return 1 if report.max_pos_err_m > args.max_pos_err_m else 0
