"""``jaxsoft servo``: one simulated soft arm servoing to a target (Algorithm 3), error over time."""

from __future__ import annotations

import sys

from jaxsoft.validate import SEED, float_arg


class _LawNames:
    """The registered servo laws as argparse ``choices``, read only when needed (the
    registry imports JAX; building the parser of every command must not)."""

    def _names(self):
        from jaxsoft.control.laws import law_names

        return law_names()

    def __contains__(self, name):
        return name in self._names()

    def __iter__(self):
        return iter(self._names())


def register(sub):
    p = sub.add_parser("servo", help="servo a simulated soft arm to a target (hybrid task-space servo)",
                       description="IK on the nominal model, joint control at 300 Hz, then the hybrid task-space "
                                   "servo at 20 Hz (thesis Algorithm 3) on a simulated soft arm whose true geometry "
                                   "differs from the model. Prints the true tip error over time.")
    p.add_argument("--robot", default="kaa", help="shipped robot (default kaa)")
    p.add_argument("--target", required=True, metavar="X,Y,Z[,RX,RY,RZ]",
                   help="target tip position [m] in the base frame, optionally a rotation vector [rad]; "
                        "position only when omitted")
    p.add_argument("--model-error", default="0.02,2,2", metavar="LENGTH_M,OFFSET_DEG,TILT_DEG",
                   help="sigmas of link length, joint zero offset and axis tilt errors of the true arm "
                        "(default 0.02,2,2; 'none' for the exact model; or length=..,offset=..,tilt=..)")
    p.add_argument("--noise", default="0.001,0.5,0.2", metavar="POS_M,ROT_DEG,JOINT_DEG",
                   help="tip sensor position/rotation RMS noise and joint-estimate sigma (default 0.001,0.5,0.2)")
    p.add_argument("--method", choices=_LawNames(), default="dls", metavar="LAW",
                   help="servo law, one of %(choices)s (jaxsoft.control.laws; default %(default)s)")
    p.add_argument("--no-servo", action="store_true", help="IK and joint control only (the thesis's baseline)")
    p.add_argument("--duration", type=float_arg(0, 600, lo_open=True), default=20.0,
                   help="simulated seconds (default 20, at most 600)")
    p.add_argument("--gains", metavar="FILE",
                   help="gains file with a [ROBOT] table replacing the robot file's [servo] (default: the robot file)")
    p.add_argument("--seed", type=SEED, default=0, help="seed of the true arm and the noise")
    p.add_argument("--plot", metavar="DIR", help="write response plots (PNG) and the time series (CSV) to DIR")
    p.add_argument("--agent", metavar="HOST:PORT",
                   help="servo the arm of this agent (jaxsoft agent ...) instead of one simulated here; the "
                        "agent's own --seed, --model-error and --noise then make its arm")
    p.add_argument("--key-file", metavar="F", help="with --agent: the shared key (default: $JAXSOFT_AGENT_KEY)")
    p.set_defaults(func=run)


def _numbers(text: str, what: str, sizes) -> list[float]:
    from jaxsoft.errors import InputDataError

    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise InputDataError(f"{what}: expected comma-separated numbers, got {text!r}") from None
    if len(values) not in sizes:
        raise InputDataError(f"{what}: expected {' or '.join(map(str, sizes))} numbers, got {len(values)} in {text!r}")
    import math

    if not all(math.isfinite(v) for v in values):
        raise InputDataError(f"{what}: non-finite value in {text!r}")
    return values


def run(args) -> int:
    import numpy as np

    from jaxsoft.bridge.servo_loop import run_servo
    from jaxsoft.bridge.sim_arm import SimArm, sim_keys
    from jaxsoft.control.gains import load_servo_config
    from jaxsoft.control.servo import HybridServo, target_pose
    from jaxsoft.errors import InputDataError
    from jaxsoft.geometry_np import orientation_error, so3_log  # per sample: NumPy, not eager JAX dispatches
    from jaxsoft.robot.registry import load_robot
    from jaxsoft.sim.error_model import ModelPerturbation

    target = _numbers(args.target, "--target", (3, 6))
    pos_noise, rot_noise, joint_noise = _numbers(args.noise, "--noise", (3,))
    if min(pos_noise, rot_noise, joint_noise) < 0:
        raise InputDataError(f"--noise: expected values >= 0, got {args.noise!r}")
    if args.plot:  # before the work, not after it
        from jaxsoft.files import check_output_dir

        check_output_dir(args.plot, "--plot")
    error = ModelPerturbation.parse(args.model_error)
    robot = load_robot(args.robot)
    config = load_servo_config(robot, args.method, args.gains)
    position_only = len(target) == 3
    if not position_only and robot.n_joints < 6:
        raise InputDataError(f"--target: {robot.name} has {robot.n_joints} joints and servos position only; "
                             "give x,y,z")
    if position_only:
        config = config.position_only_version()
    T_des = target_pose(target)
    _, _, k_ik = sim_keys(args.seed)
    if args.agent:  # the same loop, on the agent's arm
        from jaxsoft.bridge.client import connect_agent

        arm = connect_agent(args.agent, args.key_file, timeout_s=2.0)
        if arm.info.name != robot.name:
            arm.close()
            raise InputDataError(f"--agent {args.agent} drives {arm.info.name}, but --robot is {robot.name}")
        where = f"the agent at {args.agent}"
    else:  # lockstep: the simulation advances one 300 Hz tick per command
        arm = SimArm.from_seed(robot, seed=args.seed, model_error=error, pos_noise_m=pos_noise,
                               rot_noise_deg=rot_noise, joint_noise_deg=joint_noise)
        where = f"model error {error}"
    servo = HybridServo(robot, config)
    print(f"{robot.name}: {args.method} servo, {where}, target {target}", file=sys.stderr)
    rows = []
    t_servo = []
    print(f"{'t [s]':>7} {'phase':>10} {'pos err [mm]':>13}" + ("" if position_only else f" {'rot err [deg]':>14}"))

    def show(sample) -> None:
        if not rows and servo.out_of_reach:
            print(f"warning: the target is out of reach: IK on the nominal model missed it by "
                  f"{float(servo.ik.pos_err) * 1e3:.1f} mm; servoing to the nearest reachable pose", file=sys.stderr)
        if not t_servo and not args.no_servo and sample.phase != "joint":
            t_servo.append(sample.t)
        # the true tip where the arm is simulated, else the tracker's
        T = np.asarray(sample.state.T_true if sample.state.T_true is not None else sample.state.T_tip)
        pe = float(np.linalg.norm(T[:3, 3] - T_des[:3, 3]))
        re = float(orientation_error(T_des[:3, :3], T[:3, :3]))
        rows.append((sample.t, *T[:3, 3], *np.asarray(so3_log(T[:3, :3])), pe, re))
        if len(rows) % int(config.rate_hz / 2) == 0 or len(rows) == n_servo:
            line = f"{sample.t:7.2f} {sample.phase:>10} {pe * 1e3:13.2f}"
            print(line if position_only else line + f" {np.degrees(re):14.3f}", flush=True)

    n_servo = int(np.ceil(args.duration * config.rate_hz))
    try:
        run_servo(arm, servo, T_des, key=k_ik, duration_s=args.duration, servo_rate_hz=config.rate_hz,
                  servo=not args.no_servo, on_sample=show, idle=arm.poll if args.agent else None)
    finally:
        arm.close()
    final = rows[-1]
    print(f"final: {final[-2] * 1e3:.2f} mm" + ("" if position_only else f", {np.degrees(final[-1]):.3f} deg")
          + (f" after {final[0]:.1f} s ({servo.phase})" if not args.no_servo else " (IK + joint control only)"))
    if servo.out_of_reach:
        print("the target is out of reach: this is the nearest reachable pose (IK start "
              f"{float(servo.ik.pos_err) * 1e3:.1f} mm" + ("" if position_only else
                                                         f", {np.degrees(float(servo.ik.rot_err)):.2f} deg") + ")")
    if args.plot:
        _write_plots(args, rows, T_des, t_servo[0] if t_servo else None, position_only, robot.name)
    return 0


def _write_plots(args, rows, T_des, t_servo, position_only, name) -> None:
    from pathlib import Path

    import numpy as np

    from jaxsoft.control.plots import plot_orientation_response, plot_position_response
    from jaxsoft.files import atomic_open
    from jaxsoft.geometry import so3_log

    out = Path(args.plot)
    out.mkdir(parents=True, exist_ok=True)
    a = np.asarray(rows)
    title = f"{name}, {args.method}, model error {args.model_error}"
    plot_position_response(out / "servo_position.png", a[:, 0], a[:, 1:4], T_des[:3, 3], t_servo=t_servo, title=title)
    if not position_only:
        plot_orientation_response(out / "servo_orientation.png", a[:, 0], a[:, 4:7],
                                  np.asarray(so3_log(T_des[:3, :3])), t_servo=t_servo, title=title)
    with atomic_open(out / "servo_response.csv") as f:
        np.savetxt(f, a, delimiter=",", fmt="%.7g", header="t_s,x_m,y_m,z_m,rx_rad,ry_rad,rz_rad,pos_err_m,rot_err_rad",
                   comments="")
    print(f"wrote {out}/servo_position.png" + ("" if position_only else ", servo_orientation.png")
          + ", servo_response.csv", file=sys.stderr)
