"""``jaxsoft check``: FK and Jacobian of a robot against Pinocchio on random configurations."""

from __future__ import annotations

import time

import numpy as np

from jaxsoft.cli.options import add_robot
from jaxsoft.validate import SEED, int_arg

MAX_N = 1_000_000  # Pinocchio's side runs in a Python loop (~2e4 configurations/s): a minute at most


def register(sub):
    p = sub.add_parser("check", help="check FK/Jacobian/gravity of a robot against Pinocchio",
                       description="Compare jaxsoft's JAX kinematics with Pinocchio on random configurations.")
    add_robot(p, default="all", help="robot name or URDF path (default: every shipped robot)")
    p.add_argument("-n", type=int_arg(1, MAX_N), default=1000, metavar="N",
                   help=f"number of random configurations (default 1000, at most {MAX_N:,})")
    p.add_argument("--seed", type=SEED, default=0)
    p.set_defaults(func=run)


def check_robot(name: str, base_link, tip_link, n: int, seed: int) -> dict:
    import jax
    import pinocchio as pin

    from jaxsoft import kinematics as kin
    from jaxsoft.robot.registry import load_robot, robot_urdf, shipped_robots
    from jaxsoft.robot.urdf import link_frame_id, pin_configuration, pin_model_from_urdf, reduced_chain_model

    robot = load_robot(name, base_link, tip_link)
    if name in shipped_robots():
        model = pin_model_from_urdf(name, xml=robot_urdf(name))
    else:
        model = pin_model_from_urdf(robot.source)
    red = reduced_chain_model(model, robot.base_link, robot.tip_link, name)
    data = red.createData()
    fb, ft = link_frame_id(red, robot.base_link), link_frame_id(red, robot.tip_link)
    lo, hi = robot.sampling_limits()  # one turn for a continuous joint
    q = np.random.default_rng(seed).uniform(lo, hi, size=(n, robot.n_joints))
    t0 = time.perf_counter()
    T, J = jax.block_until_ready(jax.jit(lambda q: (kin.fk(robot, q), kin.jacobian(robot, q)))(q))
    t_jax = time.perf_counter() - t0
    err_T = err_J = 0.0
    for i in range(n):
        q_pin = pin_configuration(red, q[i])
        pin.framesForwardKinematics(red, data, q_pin)
        oMb = data.oMf[fb]
        T_ref = (oMb.inverse() * data.oMf[ft]).homogeneous
        Jw = pin.computeFrameJacobian(red, data, q_pin, ft, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        R = oMb.rotation.T
        J_ref = np.vstack([R @ Jw[:3], R @ Jw[3:]])
        err_T = max(err_T, float(np.abs(np.asarray(T[i]) - T_ref).max()))
        err_J = max(err_J, float(np.abs(np.asarray(J[i]) - J_ref).max()))
    return {"robot": robot.name, "n": n, "fk_max_abs_err": err_T, "jacobian_max_abs_err": err_J,
            "jax_seconds_incl_compile": t_jax}


def run(args) -> int:
    from jaxsoft.robot.registry import shipped_robots

    names = sorted(shipped_robots()) if args.robot == "all" else [args.robot]
    print(f"FK and Jacobian vs Pinocchio on {args.n} random configurations (float32):")
    worst = 0.0
    for name in names:
        r = check_robot(name, args.base_link, args.tip_link, args.n, args.seed)
        worst = max(worst, r["fk_max_abs_err"], r["jacobian_max_abs_err"])
        print(f"  {r['robot']:<14} FK max |err| {r['fk_max_abs_err']:.1e}   "
              f"Jacobian max |err| {r['jacobian_max_abs_err']:.1e}   "
              f"(JAX {r['jax_seconds_incl_compile']:.2f} s incl. compile)")
    ok = worst <= 1e-5
    print("OK: all within 1e-5" if ok else f"FAILED: worst error {worst:.1e} > 1e-5")
    return 0 if ok else 1
