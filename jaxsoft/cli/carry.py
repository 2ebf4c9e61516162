"""``jaxsoft carry CONFIG``: place, plan and carry an object with several arms (thesis Ch. 5)."""

from __future__ import annotations

import json
import os
import sys

from jaxsoft.cli.options import add_cache_dir, add_output_flags
from jaxsoft.validate import POSITIVE, SEED


def register(sub):
    p = sub.add_parser(
        "carry", help="carry an object with several arms at once (place, plan, move to start, stream)",
        description="The coordinated carry of thesis Sec. 5.3: optimise the base placement of a task (or load one), "
                    "plan every arm's joint trajectory, move the arms to the start, attach the object and stream the "
                    "trajectory to all arms on one clock (Eq. 5.1 targets, soft arms servoing, rigid arms on their "
                    "joint controllers), recording the object and the tips and stopping every arm on a fault. "
                    "Writes DIR/carry.json and DIR/carry.png.")
    p.add_argument("config", help="task config (TOML) with an optional [carry] table, e.g. configs/board_traj1.toml")
    p.add_argument("--placement", metavar="RESULT.json", help="use this placement result instead of optimising one")
    p.add_argument("--duration", type=POSITIVE, metavar="S", help="trajectory duration [s] (default 30, or [carry])")
    p.add_argument("--rate", type=POSITIVE, metavar="HZ", help="control rate: targets, servo, fault checks (default 20)")
    p.add_argument("--backend", choices=("sim", "agents"), default="sim",
                   help="sim: the simulated arms in-process; agents: the simulated arms behind local network agents")
    p.add_argument("--out", metavar="DIR", help="output directory (default: runs/<task name>-carry)")
    p.add_argument("--seed", type=SEED, help="simulated trial: true geometry, base placement, tracker offsets, noise")
    p.add_argument("--controller", action="append", default=[], metavar="ARM=NAME",
                   help="an arm's controller: hybrid (servo) or joint (open loop); repeatable")
    p.add_argument("--open-loop", action="store_true", help="every arm on its joint path (no servo): the baseline")
    p.add_argument("--servo-law", help="the soft arms' servo law (default dls; transpose is the thesis's J^T)")
    p.add_argument("--fault", metavar="ARM:T_S[:KIND]", action="append", default=[],
                   help="inject a valve fault on a simulated soft arm at T_S [s] of the run: limp (default) or stuck")
    p.add_argument("--exact", action="store_true", help="simulate without model, base or tracker errors (noise stays)")
    add_cache_dir(p, help="table cache directory (when the placement is optimised)")
    add_output_flags(p, json_help="print the result's metrics as JSON instead of the summary",
                     plots_help="skip the PNG plot")
    p.set_defaults(func=run)


def _faults(specs):
    from jaxsoft.errors import InputDataError
    from jaxsoft.sim.multi_arm import Fault

    out = []
    for spec in specs:
        parts = spec.split(":")
        try:
            if len(parts) not in (2, 3):
                raise ValueError
            out.append(Fault(parts[0], float(parts[1]), *(parts[2:] or ["limp"])))
        except ValueError:
            raise InputDataError(f"--fault {spec!r}: expected ARM:T_S or ARM:T_S:KIND (e.g. kaa:12:limp)") from None
    return tuple(out)


def _controllers(specs, open_loop, task):
    from jaxsoft.errors import InputDataError

    names = [a.name for a in task.arms]
    out = {n: "joint" for n in names} if open_loop else {}
    for spec in specs:
        arm, sep, name = spec.partition("=")
        if not sep or arm not in names:
            raise InputDataError(f"--controller {spec!r}: expected ARM=NAME with ARM one of {', '.join(names)}")
        out[arm] = name
    return out


def run(args) -> int:
    from jaxsoft.cli.progress_view import progress_output
    from jaxsoft.coordinated.api import SimOptions, carry
    from jaxsoft.coordinated.result import write_carry
    from jaxsoft.coordinated.settings import load_carry_config

    task, settings = load_carry_config(args.config)
    controllers = dict(settings.controllers) | _controllers(args.controller, args.open_loop, task)
    settings = settings.replace(duration_s=args.duration, rate_hz=args.rate, servo_law=args.servo_law,
                                controllers=tuple(sorted(controllers.items())))
    out = args.out or os.path.join("runs", f"{task.name}-carry")
    from jaxsoft.files import check_output_dir

    check_output_dir(out, "--out")  # before the carry runs, not after
    sim = SimOptions(exact=args.exact, faults=_faults(args.fault))
    with progress_output("carry", quiet=args.quiet or args.json) as progress:
        result = carry(task, placement=args.placement, settings=settings, backend=args.backend,
                       seed=args.seed if args.seed is not None else settings.seed, sim=sim, out_dir=out,
                       progress=progress, cache_dir=args.cache_dir)
    path = write_carry(result, out)
    written = [str(path)]
    if not args.no_plots:
        from jaxsoft.coordinated.plots import plot_run

        written.append(str(plot_run(result, os.path.join(out, "carry.png"))))
    if args.json:
        print(json.dumps(result.metrics(), indent=1))
    else:
        print(result.summary())
        print("wrote " + ", ".join(written))
    if result.fault is not None:
        print(f"jaxsoft carry: stopped by a fault: {result.fault.arm}: {result.fault.reason}", file=sys.stderr)
        return 1
    return 0
