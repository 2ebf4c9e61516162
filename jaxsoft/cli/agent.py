"""``jaxsoft agent``: serve one arm to jaxsoft over the network (the robot side of the bridge).

    jaxsoft agent --arm NAME --backend sim|ros [--bind 127.0.0.1:PORT] [--key-file F]
    jaxsoft agent status HOST:PORT [--key-file F]
    jaxsoft agent keygen FILE

Standard library only at import (this module also runs as ``python3 -m jaxsoft.cli.agent``
under the robot computer's system Python, which has rospy but no NumPy); ``--backend ros``
from an environment without rospy re-runs itself there.
"""

from __future__ import annotations

import argparse
import os
import sys

from jaxsoft.validate import POSITIVE, SEED, int_arg

ROS_PYTHON_ENV = "JAXSOFT_ROS_PYTHON"
DEFAULT_ROS_PYTHON = "/usr/bin/python3"


def register(sub):
    p = sub.add_parser("agent", help="serve an arm (simulated or ROS) to jaxsoft over UDP, with safety limits",
                       description="The robot-side agent of the hardware bridge: relays authenticated joint "
                                   "commands to an arm and enforces joint limits, a velocity limit and a watchdog. "
                                   "Protocol: jaxsoft/bridge/PROTOCOL.md. The shared key comes from --key-file or "
                                   "$JAXSOFT_AGENT_KEY, never from the command line.")
    configure(p)


def configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("--arm", metavar="NAME",
                   help="sim: a shipped robot (kaa, king_louie, baxter_left, ...) or a URDF; ros: an arm file "
                        "(TOML: joints, limits, rate, topics; see jaxsoft/bridge/arm_file.py)")
    p.add_argument("--backend", choices=("sim", "ros"), help="sim: the MuJoCo soft arm; ros: ROS 1 topics")
    p.add_argument("--bind", default="127.0.0.1:47300", metavar="HOST:PORT",
                   help="address to listen on (default 127.0.0.1:47300; port 0 picks a free one; another host "
                        "than 127.0.0.1 exposes the arm to that network)")
    p.add_argument("--key-file", metavar="F", help="file holding the shared key (default: $JAXSOFT_AGENT_KEY)")
    p.add_argument("--watchdog-ms", type=POSITIVE, default=100.0,
                   help="stop the arm after this long without a valid command (default 100)")
    p.add_argument("--max-age-ms", type=POSITIVE, default=50.0,
                   help="drop commands whose time stamp is older than this (default 50)")
    p.add_argument("--rt-priority", type=int_arg(0, 99), default=0, metavar="N",
                   help="after start-up, run under SCHED_FIFO priority N (1-99; Linux, root or CAP_SYS_NICE), so "
                        "other load on the robot computer cannot delay commands (default: normal priority)")
    s = p.add_argument_group("sim backend")
    s.add_argument("--lockstep", action="store_true",
                   help="one control tick per command (as fast as the client sends) instead of real time")
    s.add_argument("--seed", type=SEED, default=0, help="seed of the true arm and the noise (as jaxsoft servo)")
    s.add_argument("--model-error", default="0.02,2,2", metavar="LENGTH_M,OFFSET_DEG,TILT_DEG",
                   help="sigmas of the true arm's errors (as jaxsoft servo; 'none' for the exact model)")
    s.add_argument("--noise", default="0.001,0.5,0.2", metavar="POS_M,ROT_DEG,JOINT_DEG",
                   help="tip sensor and joint estimate noise (as jaxsoft servo)")
    s.add_argument("--dq-max-deg-s", type=POSITIVE, default=None,
                   help="joint velocity limit of the commands [deg/s] (default 90)")
    r = p.add_argument_group("ros backend")
    r.add_argument("--node-name", default="jaxsoft_agent", help="ROS node name (anonymous; default jaxsoft_agent)")
    p.set_defaults(func=run)
    actions = p.add_subparsers(dest="action", metavar="{status,keygen}")
    st = actions.add_parser("status", help="print an agent's counters (drops by kind, watchdog, clamps)")
    st.add_argument("address", metavar="HOST:PORT")
    st.add_argument("--key-file", metavar="F", help="file holding the shared key (default: $JAXSOFT_AGENT_KEY)")
    st.set_defaults(func=run_status)
    kg = actions.add_parser("keygen", help="write a new random key to FILE (mode 600)")
    kg.add_argument("file", metavar="FILE")
    kg.set_defaults(func=run_keygen)


def _make_arm(args):
    from jaxsoft.errors import InputDataError

    if args.backend == "ros":
        from jaxsoft.bridge.arm_file import load_arm_file
        from jaxsoft.bridge.ros_arm import RosArm

        return RosArm(load_arm_file(args.arm), node_name=args.node_name)
    import math

    from jaxsoft.bridge.sim_arm import SimArm
    from jaxsoft.cli.servo import _numbers  # the same --noise as jaxsoft servo
    from jaxsoft.robot.registry import load_robot
    from jaxsoft.sim.error_model import ModelPerturbation

    pos, rot, joint = _numbers(args.noise, "--noise", (3,))
    if min(pos, rot, joint) < 0:
        raise InputDataError(f"--noise: expected values >= 0, got {args.noise!r}")
    dq = args.dq_max_deg_s
    if dq is not None and not (math.isfinite(dq) and dq > 0):
        raise InputDataError(f"--dq-max-deg-s: expected a positive velocity, got {dq}")
    error = ModelPerturbation.parse(args.model_error)
    return SimArm.from_seed(load_robot(args.arm), seed=args.seed, model_error=error,
                            realtime=not args.lockstep, dq_max=None if dq is None else math.radians(dq),
                            pos_noise_m=pos, rot_noise_deg=rot, joint_noise_deg=joint)


def run(args) -> int:
    import logging
    import signal

    from jaxsoft.bridge.agent import Agent, AgentConfig
    from jaxsoft.bridge.keys import load_key
    from jaxsoft.bridge.protocol import parse_address
    from jaxsoft.errors import InputDataError

    if args.arm is None or args.backend is None:
        raise InputDataError("to run an agent give --arm NAME and --backend sim|ros "
                             "(or: jaxsoft agent status HOST:PORT, jaxsoft agent keygen FILE)")
    key = load_key(args.key_file)  # before anything slow: no key, no agent
    bind = parse_address(args.bind, "--bind")
    for name in ("watchdog_ms", "max_age_ms"):
        v = getattr(args, name)
        if not 0 < v <= 10000:
            raise InputDataError(f"--{name.replace('_', '-')}: expected 0 < milliseconds <= 10000, got {v}")
    if args.backend == "ros":
        from jaxsoft.bridge.ros_arm import missing_ros_package

        if missing_ros_package():
            return _rerun_under_ros_python(args)
    logging.basicConfig(level=logging.INFO, format="jaxsoft agent: %(message)s", stream=sys.stderr)
    arm = _make_arm(args)
    try:
        agent = Agent(arm, key, bind=bind, config=AgentConfig(watchdog_s=args.watchdog_ms / 1e3,
                                                              max_age_s=args.max_age_ms / 1e3))
    except BaseException:
        arm.close()
        raise
    # A short GIL switch interval: a simulator thread must not hold up a packet for 5 ms.
    sys.setswitchinterval(0.0005)
    if args.rt_priority:
        from jaxsoft.bridge.pacing import use_realtime_priority

        try:
            use_realtime_priority(args.rt_priority)
        except BaseException:
            agent.close()
            arm.close()
            raise
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: agent.shutdown())
    host, port = agent.address
    if host not in ("127.0.0.1", "::1", "localhost"):
        print(f"jaxsoft agent: warning: listening on {host}, reachable from other machines", file=sys.stderr)
    mode = ("lockstep" if arm.info.lockstep else "real time") + (f", SCHED_FIFO {args.rt_priority}"
                                                                  if args.rt_priority else "")
    print(f"jaxsoft agent: {arm.info.name} ({args.backend}, {mode}, {arm.info.n_joints} joints at "
          f"{arm.info.rate_hz:g} Hz), watchdog {args.watchdog_ms:g} ms, listening on {host}:{port}", flush=True)
    try:
        agent.serve()
    finally:
        counters = dict(agent.counters)
        agent.close()
        arm.close()
    drops = {k[5:]: v for k, v in counters.items() if k.startswith("drop_") and v}
    print(f"jaxsoft agent: stopped after {counters['accepted']} commands"
          + (f"; dropped {', '.join(f'{k} {v}' for k, v in drops.items())}" if drops else "; nothing dropped"),
          file=sys.stderr)
    return 0


def _rerun_under_ros_python(args) -> int:
    """Run this agent under the Python that has rospy, with only jaxsoft on its path."""
    import subprocess
    import tempfile
    from pathlib import Path

    import jaxsoft
    from jaxsoft.errors import ArmBackendError

    python = os.environ.get(ROS_PYTHON_ENV, DEFAULT_ROS_PYTHON)
    probe = "from jaxsoft.bridge.ros_arm import missing_ros_package as m; print(m() or '')"
    pkg = Path(jaxsoft.__file__).resolve().parent
    path_dir = Path(tempfile.mkdtemp(prefix="jaxsoft-ros-"))
    (path_dir / "jaxsoft").symlink_to(pkg)  # jaxsoft alone: not the venv's NumPy and JAX
    env = dict(os.environ, PYTHONPATH=str(path_dir))
    try:
        found = subprocess.run([python, "-c", probe], env=env, capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise ArmBackendError(f"the ros backend needs rospy, which this Python ({sys.executable}) lacks, and "
                              f"{python} (${ROS_PYTHON_ENV}) cannot run: {exc}") from None
    missing = found.stdout.strip() if found.returncode == 0 else "python3-rospy"
    if missing:
        raise ArmBackendError(f"the ros backend needs {missing}, missing in {sys.executable} and in {python} "
                              f"(${ROS_PYTHON_ENV}); Debian: apt-get install ros-core python3-rospy "
                              "python3-std-msgs python3-sensor-msgs")
    argv = [python, "-m", "jaxsoft.cli.agent", "--arm", str(Path(args.arm).resolve()), "--backend", "ros",
            "--bind", args.bind, "--watchdog-ms", str(args.watchdog_ms), "--max-age-ms", str(args.max_age_ms),
            "--node-name", args.node_name, "--rt-priority", str(args.rt_priority)]
    if args.key_file:
        argv += ["--key-file", str(Path(args.key_file).resolve())]
    sys.stdout.flush()
    sys.stderr.flush()
    os.execve(python, argv, env)  # the key stays in the environment or its file, never in argv
    return 0  # not reached


def run_status(args) -> int:
    import math

    from jaxsoft.bridge.client import connect_agent

    with connect_agent(args.address, args.key_file) as client:
        st = client.status()
        info = client.info
    state = "holding (stopped)" if st.holding else "commanded" if st.controlled else "idle"
    delay = "never" if math.isnan(st.last_watchdog_delay_s) else f"{st.last_watchdog_delay_s * 1e3:.1f} ms after " \
                                                                 "the last command"
    print(f"{info.name} at {args.address}: {state}, up {st.uptime_s:.1f} s, {info.n_joints} joints at "
          f"{info.rate_hz:g} Hz, watchdog {st.watchdog_s * 1e3:g} ms (last trip: {delay})")
    width = max(len(k) for k in st.counters)
    for name, value in st.counters.items():
        print(f"  {name:<{width}} {value}")
    return 0


def run_keygen(args) -> int:
    from jaxsoft.bridge.keys import write_new_key

    path = write_new_key(args.file)
    print(f"wrote a new key to {path} (mode 600); give it to the agent and its clients with --key-file {path}")
    return 0


def main(argv=None) -> int:
    """``python3 -m jaxsoft.cli.agent ...``: the agent without the rest of the jaxsoft CLI."""
    from jaxsoft.cli.options import run_command

    parser = argparse.ArgumentParser(prog="jaxsoft agent")
    configure(parser)
    args = parser.parse_args(argv)
    return run_command(lambda a: a.func(a), args, "jaxsoft agent", say_interrupted=False)


if __name__ == "__main__":
    sys.exit(main())
