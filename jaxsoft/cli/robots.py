"""``jaxsoft robots``: the shipped robots with DoF, joint limits, torque limits and reach.

The JSON holds no infinities: a continuous joint's limits are ``null`` (and its entry in
``continuous`` true), a joint without a torque limit has ``null``.
"""

from __future__ import annotations

import json

import numpy as np


def register(sub):
    p = sub.add_parser("robots", help="list the shipped robots",
                       description="List the shipped robots with DoF, joint limits, torque limits and reach.")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--urdf", metavar="NAME", help="print the URDF of one robot (generated for the soft arms)")
    p.set_defaults(func=run)


def robot_summary(name: str) -> dict:
    from jaxsoft.robot.registry import limit_sets, load_robot

    robot = load_robot(name)
    sets = {k: v.tolist() for k, v in limit_sets(name).items()}
    limits = [[round(float(a), 1), round(float(b), 1)] if np.isfinite(a) and np.isfinite(b) else None
              for a, b in zip(np.rad2deg(robot.q_min), np.rad2deg(robot.q_max))]
    return {
        "name": name,
        "dof": robot.n_joints,
        "joints": list(robot.joint_names),
        "joint_limits_deg": {robot.limit_set: limits},
        "continuous": list(robot.continuous),
        "limit_sets_deg": sets,
        "torque_limits_nm": [float(t) if np.isfinite(t) else None for t in robot.tau_max],
        "mass_kg": round(float(np.sum(robot.mass)), 3),
        "reach_m": round(robot.reach, 3),
        "base_link": robot.base_link,
        "tip_link": robot.tip_link,
        "source": robot.source,
    }


def run(args) -> int:
    from jaxsoft.robot.registry import ModelFileError, robot_urdf, shipped_robots

    names = sorted(shipped_robots())
    if args.urdf is not None:
        if args.urdf not in names:
            raise ModelFileError(f"unknown robot {args.urdf!r}: choose one of {', '.join(names)}")
        print(robot_urdf(args.urdf), end="")
        return 0
    rows = [robot_summary(n) for n in names]
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(f"{'robot':<14}{'DoF':>4}{'reach m':>9}{'mass kg':>9}  joint limits deg / torque limits N m")
    for r in rows:
        (set_name, lim), = r["joint_limits_deg"].items()
        lims = " ".join("continuous" if ab is None else f"[{ab[0]:g},{ab[1]:g}]" for ab in lim)
        print(f"{r['name']:<14}{r['dof']:>4}{r['reach_m']:>9.2f}{r['mass_kg']:>9.2f}  {set_name}: {lims}")
        print(f"{'':<36}torque: {' '.join('none' if t is None else f'{t:g}' for t in r['torque_limits_nm'])}")
        others = [k for k in r["limit_sets_deg"] if k != set_name]
        if others:
            print(f"{'':<36}other limit sets: " + ", ".join(
                f"{k} +-{r['limit_sets_deg'][k]}" for k in others))
    return 0
