"""``jaxsoft place CONFIG``: optimise the base poses of a multi-arm task (thesis Ch. 4)."""

from __future__ import annotations

import argparse
import json
import math
import os

from jaxsoft.cli.options import add_cache_dir, add_output_flags
from jaxsoft.validate import COUNT, FRACTION, NON_NEGATIVE, SEED, int_arg


def weights_arg(text: str) -> tuple:
    """``--weights 1,0.5,2``: numbers >= 0 (how many the front needs is checked with it)."""
    try:
        w = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected numbers separated by commas (one per objective), got {text}") from None
    if any(not math.isfinite(x) or x < 0 for x in w) or not sum(w) > 0:
        raise argparse.ArgumentTypeError(f"expected finite numbers >= 0, not all 0, got {text}")
    return w


def register(sub):
    p = sub.add_parser(
        "place", help="optimise the base poses of several arms for an object path or workspace",
        description="Multi-arm base placement (thesis Ch. 4): workspace tables, the Algorithm 5 objective and "
                    "a jitted genetic algorithm. Writes DIR/result.json, DIR/convergence.png and DIR/scene.png.")
    p.add_argument("config", help="task config (TOML), e.g. configs/exp1_kaa_baxter.toml")
    p.add_argument("--out", metavar="DIR", help="output directory (default: runs/<task name>)")
    p.add_argument("--population", type=int_arg(4), help="override optimizer.population")
    p.add_argument("--generations", type=COUNT, help="override optimizer.generations")
    p.add_argument("--seed", type=SEED, help="override the seed")
    p.add_argument("--perturb-m", type=NON_NEGATIVE, help="override optimizer.perturb_m")
    p.add_argument("--perturb-deg", type=NON_NEGATIVE, help="override optimizer.perturb_deg")
    p.add_argument("--mutation-prob", type=FRACTION, help="override optimizer.mutation_prob")
    add_cache_dir(p)
    p.add_argument("--no-ik-check", action="store_true",
                   help="skip the IK check of the best design (every arm's joint path, or for a set every pose) "
                        "and moving the bases that fail it")
    p.add_argument("--pareto", action="store_true",
                   help="several objectives at once ([pareto] objectives; NSGA-II): writes the Pareto front to "
                        "result.json ('pareto') and DIR/front.png; the design picked from it gets the IK check")
    p.add_argument("--pick", type=int_arg(), metavar="N",
                   help="with --pareto: pick design N of the front (0 first; default: by weights)")
    p.add_argument("--weights", type=weights_arg, metavar="A,B,...",
                   help="with --pareto: pick the design with the largest weighted sum of the objectives, each scaled "
                        "to [0, 1] over the front (one weight >= 0 per objective; default [pareto] weights, else equal)")
    p.add_argument("--front", metavar="DIR",
                   help="with --pareto: pick from the front in DIR/result.json instead of running NSGA-II again")
    add_output_flags(p, json_help="print the result JSON to stdout instead of the summary", verbose=True)
    p.set_defaults(func=run)


def run(args) -> int:
    from jaxsoft.cli.progress_view import progress_output
    from jaxsoft.placement.pipeline import place
    from jaxsoft.files import check_output_dir
    from jaxsoft.errors import UsageError
    from jaxsoft.placement.result import read_result, write_result
    from jaxsoft.placement.config import load_task

    task = load_task(args.config).with_settings(
        population=args.population, generations=args.generations, seed=args.seed, perturb_m=args.perturb_m,
        perturb_deg=args.perturb_deg, mutation_prob=args.mutation_prob)
    if not args.pareto and (args.pick is not None or args.weights is not None or args.front):
        raise UsageError("--pick, --weights and --front choose a design of a Pareto front: add --pareto")
    out = check_output_dir(args.out or os.path.join("runs", task.name), "--out")  # before the work, not after
    with progress_output("place", quiet=args.quiet or args.json) as progress:
        if args.pareto:
            from jaxsoft.placement.front import pick_design, place_pareto

            pick = dict(index=args.pick, weights=args.weights, cache_dir=args.cache_dir, progress=progress,
                        ik_check=not args.no_ik_check)
            if args.front:
                front = read_result(args.front).pareto
                if front is None:
                    raise UsageError(f"--front {args.front}: its result.json holds no Pareto front (not a --pareto run)")
                result = pick_design(task, front, **pick)
            else:
                result = place_pareto(task, population=args.population, generations=args.generations, **pick)
        else:
            result = place(task, cache_dir=args.cache_dir, progress=progress, ik_check=not args.no_ik_check)
    path = write_result(result, out)
    plots = []
    if not args.no_plots:
        from jaxsoft.placement.plots import write_plots

        plots = write_plots(result, out)
    if args.json:
        print(json.dumps(result.to_dict(), indent=1))
    else:
        if result.pareto is not None:
            print(result.pareto.summary())
        print(result.summary(verbose=args.verbose))
        print(f"wrote {path}" + "".join(f", {p}" for p in plots))
    # A task that no design can reach finished, but its "best" means nothing: exit 1.
    return 1 if result.never_reached() else 0
