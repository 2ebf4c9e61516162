"""``jaxsoft stream``: play a joint trajectory file to an agent and report what arrived."""

from __future__ import annotations

import sys

from jaxsoft.validate import POSITIVE


def register(sub):
    p = sub.add_parser("stream", help="play a joint trajectory (CSV: t, q1..qn) to an agent",
                       description="Sends the trajectory to the agent at the arm's control rate (linear "
                                   "interpolation between rows), then asks the arm to hold, and prints what was "
                                   "sent, acknowledged and dropped (with the agent's reasons); exit status 1 when a "
                                   "command went unacknowledged. Times in seconds, joint positions in radians.")
    p.add_argument("trajectory", metavar="TRAJECTORY.csv", help="rows of t, q1, ..., qn (an optional header row)")
    p.add_argument("--agent", required=True, metavar="HOST:PORT", help="the agent (jaxsoft agent ...)")
    p.add_argument("--key-file", metavar="F", help="file holding the shared key (default: $JAXSOFT_AGENT_KEY)")
    p.add_argument("--rate", type=POSITIVE, metavar="HZ", help="command rate (default: the arm's)")
    p.set_defaults(func=run)


def run(args) -> int:
    import math

    import numpy as np

    from jaxsoft.bridge.client import connect_agent
    from jaxsoft.bridge.stream import play_trajectory
    from jaxsoft.bridge.trajectory import read_trajectory_csv
    from jaxsoft.errors import InputDataError

    traj = read_trajectory_csv(args.trajectory)
    if args.rate is not None and not (math.isfinite(args.rate) and 0 < args.rate <= 10000):
        raise InputDataError(f"--rate: expected 0 < Hz <= 10000, got {args.rate}")
    with connect_agent(args.agent, args.key_file, record_latency=True) as client:
        info = client.info
        if traj.n_joints != info.n_joints:
            raise InputDataError(f"{args.trajectory}: {traj.n_joints} joint columns, but {info.name} at {args.agent} "
                                 f"has {info.n_joints} joints ({', '.join(info.joint_names)})")
        outside = np.nonzero(np.any((traj.q < np.asarray(info.q_min)) | (traj.q > np.asarray(info.q_max)), axis=1))[0]
        if outside.size:
            print(f"warning: {outside.size} rows outside {info.name}'s joint limits (first: time "
                  f"{traj.t[outside[0]]:g} s); the agent clamps them", file=sys.stderr)
        start = np.degrees(np.max(np.abs(np.asarray(client.read().q_cmd) - traj.q[0])))
        if start > 1.0:
            print(f"note: the arm is {start:.1f} deg from the first row; the agent's velocity limit ramps it there",
                  file=sys.stderr)
        before = client.status().counters
        rate = args.rate or info.rate_hz
        print(f"streaming {traj.duration_s:.2f} s to {info.name} at {args.agent}, {rate:g} Hz", file=sys.stderr)
        from tqdm import tqdm

        with tqdm(total=int(traj.duration_s * rate) + 1, desc="jaxsoft stream", unit="cmd", file=sys.stderr,
                  mininterval=0.5, leave=False) as bar:
            played = play_trajectory(client, traj, rate_hz=rate, idle=client.poll, on_tick=lambda k, t: bar.update())
        client.flush(0.2)
        client.stop()  # hold the last point now, rather than through the watchdog
        after = client.status().counters
    st = client.stats
    drops = {k[5:]: after[k] - before[k] for k in after if k.startswith("drop_") and after[k] != before[k]}
    lat = np.asarray(client.latency_ns, float).reshape(-1, 2) / 1e6
    print(f"sent {st.sent}, acknowledged {st.acked}, refused {sum(st.refused.values())}"
          + (f" ({', '.join(f'{k} {v}' for k, v in st.refused.items())})" if st.refused else "")
          + f", unanswered {st.unanswered}, clamped {st.clamped}, rate-limited {st.rate_limited}")
    print(f"agent: accepted {after['accepted'] - before['accepted']}, dropped "
          + (", ".join(f"{k} {v}" for k, v in drops.items()) if drops else "none")
          + (f" (reconnected {st.reconnects}x, {st.unsent} not sent meanwhile)" if st.reconnects or st.unsent else ""))
    if lat.size:
        p50, p99 = np.percentile(lat[:, 0], [50, 99])
        print(f"latency to the arm: p50 {p50:.3f} ms, p99 {p99:.3f} ms, max {lat[:, 0].max():.3f} ms; "
              f"{played.duration_s:.2f} s wall, {played.overruns} late periods")
    return 0 if st.acked == st.sent else 1
