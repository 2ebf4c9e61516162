"""``jaxsoft servo``: one simulated soft arm servoing to a target (Algorithm 3), error over time."""

from __future__ import annotations

import sys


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
    p.add_argument("--duration", type=float, default=20.0, help="simulated seconds (default 20)")
    p.add_argument("--gains", metavar="FILE",
                   help="gains file with a [ROBOT] table replacing the robot file's [servo] (default: the robot file)")
    p.add_argument("--seed", type=int, default=0, help="seed of the true arm and the noise")
    p.add_argument("--plot", metavar="DIR", help="write response plots (PNG) and the time series (CSV) to DIR")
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
    import jax
    import numpy as np

    from jaxsoft.control.gains import load_servo_config
    from jaxsoft.control.servo import HybridServo, target_pose
    from jaxsoft.errors import ConfigError, InputDataError
    from jaxsoft.geometry import orientation_error, so3_log
    from jaxsoft.robot.registry import load_robot
    from jaxsoft.sim.error_model import ModelError, perturb_robot
    from jaxsoft.sim.mujoco_sim import SoftArmSim
    from jaxsoft.sim.plant import CONTROL_RATE_HZ, default_plant

    target = _numbers(args.target, "--target", (3, 6))
    pos_noise, rot_noise, joint_noise = _numbers(args.noise, "--noise", (3,))
    if min(pos_noise, rot_noise, joint_noise) < 0:
        raise InputDataError(f"--noise: expected values >= 0, got {args.noise!r}")
    if not (0 < args.duration <= 600):
        raise InputDataError(f"--duration: expected 0 < seconds <= 600, got {args.duration}")
    error = ModelError.parse(args.model_error)
    robot = load_robot(args.robot)
    config = load_servo_config(robot, args.method, args.gains)
    position_only = len(target) == 3
    if not position_only and robot.n_joints < 6:
        raise InputDataError(f"--target: {robot.name} has {robot.n_joints} joints and servos position only; "
                             "give x,y,z")
    if position_only:
        config = config.position_only_version()
    T_des = target_pose(target)
    plant = default_plant(robot, pos_noise_m=pos_noise, rot_noise_deg=rot_noise, joint_noise_deg=joint_noise)
    key = jax.random.key(args.seed)
    k_arm, k_sim, k_ik = jax.random.split(key, 3)
    true = perturb_robot(robot, error, k_arm)
    q0 = np.zeros(robot.n_joints)
    sim = SoftArmSim(true, plant, q0, key=k_sim)
    servo = HybridServo(robot, config)
    print(f"{robot.name}: {args.method} servo, model error {error}, target {target}", file=sys.stderr)
    q_cmd = servo.start(T_des, sim.q_est, key=k_ik)
    if not bool(servo.ik.success):
        print(f"warning: IK on the nominal model missed the target by {float(servo.ik.pos_err) * 1e3:.1f} mm "
              "(outside the model's reach?); servoing anyway", file=sys.stderr)
    ticks_per_servo = int(round(CONTROL_RATE_HZ / config.rate_hz))
    n_servo = int(np.ceil(args.duration * config.rate_hz))
    rows = []
    t_servo = None
    print(f"{'t [s]':>7} {'phase':>10} {'pos err [mm]':>13}" + ("" if position_only else f" {'rot err [deg]':>14}"))
    for k in range(n_servo):
        for _ in range(ticks_per_servo):
            sim.tick(q_cmd)
        if not args.no_servo:
            q_cmd = servo.update(sim.T_sensor, sim.q_est)
            if t_servo is None and servo.phase != "joint":
                t_servo = sim.time
        T = sim.T_true
        pe = float(np.linalg.norm(T[:3, 3] - T_des[:3, 3]))
        re = float(orientation_error(T_des[:3, :3], T[:3, :3]))
        rows.append((sim.time, *T[:3, 3], *np.asarray(so3_log(T[:3, :3])), pe, re))
        if (k + 1) % int(config.rate_hz / 2) == 0 or k == n_servo - 1:
            phase = "ik-only" if args.no_servo else servo.phase
            line = f"{sim.time:7.2f} {phase:>10} {pe * 1e3:13.2f}"
            print(line if position_only else line + f" {np.degrees(re):14.3f}", flush=True)
    final = rows[-1]
    print(f"final: {final[-2] * 1e3:.2f} mm" + ("" if position_only else f", {np.degrees(final[-1]):.3f} deg")
          + (f" after {final[0]:.1f} s ({servo.phase})" if not args.no_servo else " (IK + joint control only)"))
    if args.plot:
        _write_plots(args, rows, T_des, t_servo, position_only, robot.name)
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
