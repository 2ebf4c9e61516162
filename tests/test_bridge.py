"""The hardware bridge over loopback, with the agent as a separate process driving the
simulated soft arm (issue 16): a 300 Hz stream arrives in order and is followed; a killed
client trips the watchdog in time; bad packets are dropped, counted and move nothing; a
command beyond a limit is clamped; the agent restarts and the client reconnects.

One agent (King Louie, real time, exact model, no noise so "did not move" is exact) serves
the tests in file order; the last one restarts it. The agent starts in about 5-15 s (JAX
compiles the simulator), the tests themselves take a few seconds.
"""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from jaxsoft.bridge.client import AgentClient
from jaxsoft.bridge.protocol import (HEADER, MAGIC, NONCE_SIZE, VERSION, Codec, MsgType, pack_command,
                                     unpack_hello_ack)
from jaxsoft.bridge.stream import play_trajectory
from jaxsoft.bridge.trajectory import JointTrajectory

ROOT = Path(__file__).resolve().parents[1]
START_TIMEOUT_S = 180


def agent_env(**extra) -> dict:
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONUNBUFFERED="1", **extra)
    env.pop("JAXSOFT_AGENT_KEY", None)
    return env


class AgentProcess:
    """``jaxsoft agent ...`` in a child process; ``address`` once it listens."""

    def __init__(self, args: list, key_file: Path, bind: str = "127.0.0.1:0", python=sys.executable,
                 module="jaxsoft.cli.main", env=None):
        self.args, self.key_file, self.python, self.module = list(args), key_file, python, module
        self.env = env or agent_env()
        self.start(bind)

    def start(self, bind: str) -> None:
        cmd = [self.python, "-m", self.module, *(["agent"] if self.module == "jaxsoft.cli.main" else []),
               *self.args, "--key-file", str(self.key_file), "--bind", bind]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
                                     env=self.env)
        deadline = time.monotonic() + START_TIMEOUT_S
        line = ""
        while time.monotonic() < deadline:
            line = self.proc.stdout.readline()
            if "listening on" in line or not line and self.proc.poll() is not None:
                break
        if "listening on" not in line:
            self.proc.kill()
            raise RuntimeError(f"agent did not start: {line!r} {self.proc.stderr.read()[-3000:]}")
        host, port = line.rsplit("listening on ", 1)[1].strip().rsplit(":", 1)
        self.address = (host, int(port))

    def stop(self, sig=signal.SIGTERM) -> str:
        """Signal the agent, wait for it; returns its stderr."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            _, err = self.proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            _, err = self.proc.communicate()
        return err


@pytest.fixture(scope="module")
def key_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("bridge") / "agent.key"
    path.write_text("0123456789abcdef0123456789abcdef\n")
    path.chmod(0o600)
    return path


@pytest.fixture(scope="module")
def key(key_file):
    return key_file.read_text().strip().encode()


@pytest.fixture(scope="module")
def agent(key_file, tmp_path_factory):
    # A 500 ms time stamp tolerance (default 50): on a loaded 2-core test machine a process
    # can wait longer than 50 ms for the CPU, and these tests are about order, not the clock.
    # A compilation cache of its own: the restarted agent (the last test) loads the
    # simulator's compiled steps instead of compiling them again.
    cache = tmp_path_factory.mktemp("xla")
    a = AgentProcess(["--arm", "king_louie", "--backend", "sim", "--model-error", "none", "--noise", "0,0,0",
                      "--max-age-ms", "500"], key_file, env=agent_env(JAXSOFT_COMPILE_CACHE=str(cache)))
    yield a
    a.stop()


@pytest.fixture
def client(agent, key):
    c = AgentClient(agent.address, key, timeout_s=2.0, record_latency=True)
    yield c
    c.close()


def smooth_move(q0, dq, duration_s, rate_hz=300.0) -> JointTrajectory:
    """A cosine ramp from ``q0`` by ``dq`` over ``duration_s`` (zero velocity at both ends)."""
    t = np.arange(0.0, duration_s + 1e-9, 1.0 / rate_hz)
    s = 0.5 * (1.0 - np.cos(np.pi * t / duration_s))
    return JointTrajectory(t, np.asarray(q0)[None] + s[:, None] * np.asarray(dq)[None])


def hold(client, q, seconds: float) -> None:
    hold_traj = JointTrajectory(np.array([0.0, seconds]), np.stack([q, q]))
    play_trajectory(client, hold_traj, idle=client.poll)
    client.flush(0.2)


def deltas(before: dict, after: dict) -> dict:
    return {k: after[k] - before[k] for k in after if after[k] != before[k]}


def test_300hz_trajectory_arrives_in_order_and_is_followed(client):
    before = client.status().counters
    q0 = np.asarray(client.read().q_cmd)
    traj = smooth_move(q0, [0.3, -0.25, 0.35, -0.2], 1.5)
    seen = []

    def sample(k, t):
        if k % 10 == 0:
            seen.append((t, client.read().q))

    played = play_trajectory(client, traj, idle=client.poll, on_tick=sample)
    # Hold the end point until the arm is there (within 1.5 deg, the servo's joint
    # tolerance; about a second; settling to 0.1 deg takes about 3 s). In wall time: a
    # loaded machine slows the real-time simulation down.
    t_end = time.monotonic()
    while np.degrees(np.max(np.abs(np.asarray(client.read().q) - traj.q[-1]))) >= 1.5:
        assert time.monotonic() - t_end < 10.0, "the arm does not reach the end of the trajectory"
        hold(client, traj.q[-1], 0.1)
    client.flush(0.2)
    after = client.status().counters
    st = client.stats
    assert played.commands == 451
    # Every command acknowledged, none refused; the agent took all of them, so none came
    # out of order (a reordered one would have been dropped as replayed or stale).
    assert st.sent == st.acked and not st.refused and st.unanswered == 0, st
    d = deltas(before, after)
    assert d["accepted"] == st.sent
    assert not {k for k in d if k.startswith("drop_")}, d
    assert st.clamped == 0
    np.testing.assert_array_equal(client.last_ack.q, traj.q[-1])  # applied as sent
    # The soft arm follows: during the move within a few degrees of the command (its
    # joint controller lags; the move is 11-20 deg per joint).
    err = [np.max(np.abs(np.asarray(q) - traj.sample(t))) for t, q in seen]
    assert np.degrees(max(err)) < 10.0, np.degrees(err)
    lat_ms = np.asarray(client.latency_ns)[:, 0] / 1e6
    assert np.median(lat_ms) < 5.0


CLIENT_SCRIPT = """
import sys, time
from jaxsoft.bridge.client import AgentClient
c = AgentClient((sys.argv[1], int(sys.argv[2])), sys.argv[3].encode(), timeout_s=5)
q = c.read().q_cmd
print("streaming", flush=True)
t = time.monotonic()
while True:
    t += 1 / 300
    time.sleep(max(0.0, t - time.monotonic()))
    c.send(q)
"""


def test_sigkill_of_the_client_trips_the_watchdog_in_time(agent, client, key):
    before = client.status()
    streamer = subprocess.Popen([sys.executable, "-c", CLIENT_SCRIPT, *map(str, agent.address), key.decode()],
                                stdout=subprocess.PIPE, text=True, cwd=ROOT, env=agent_env())
    try:
        assert streamer.stdout.readline().strip() == "streaming"
        deadline = time.monotonic() + 10
        while client.status().counters["accepted"] < before.counters["accepted"] + 60:
            assert time.monotonic() < deadline, "the streaming client's commands do not arrive"
            time.sleep(0.02)
        assert client.status().controlled
        streamer.send_signal(signal.SIGKILL)
        killed = time.monotonic()
        streamer.wait(5)
        while (st := client.status()).counters["watchdog_trips"] == before.counters["watchdog_trips"]:
            assert time.monotonic() - killed < 2.0, "the watchdog did not trip"
            time.sleep(0.005)
    finally:
        streamer.kill()
        streamer.wait()
    assert st.holding and not st.controlled
    assert st.counters["watchdog_trips"] == before.counters["watchdog_trips"] + 1
    # 100 ms after the last valid command, plus the agent's wake-up (about 1 ms; tens of
    # ms on a loaded 2-core machine at normal priority).
    assert 0.100 <= st.last_watchdog_delay_s < 0.150, st.last_watchdog_delay_s
    held = client.read().q_cmd
    time.sleep(0.2)
    assert client.read().q_cmd == held


def _raw_session(addr, codec: Codec):
    """A UDP socket with an open session: (socket, session id, next sequence number)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.connect(addr)
    sock.settimeout(2.0)
    nonce = os.urandom(NONCE_SIZE)
    sock.send(codec.encode(MsgType.HELLO, 0, 1, time.monotonic_ns(), nonce))
    data = sock.recv(65536)
    session = codec.decode(data).session
    assert unpack_hello_ack(codec.decode(data).payload).nonce == nonce
    return sock, session


def test_bad_packets_are_dropped_counted_and_do_not_move_the_arm(agent, client, key):
    hold(client, client.read().q_cmd, 0.3)
    client.stop()
    time.sleep(0.5)  # settle
    before_state = client.read()
    before = client.status().counters
    codec = Codec(key)
    sock, session = _raw_session(agent.address, codec)
    q_held = before_state.q_cmd
    target = [v + 0.3 for v in q_held]  # what each bad packet asks for
    now = time.monotonic_ns
    sends = []

    def cmd(seq, q=target, t_ns=None, codec_=codec, session_=session):
        """A command packet, stamped when it is sent (packets built ahead would go stale)."""
        return lambda: codec_.encode(MsgType.COMMAND, session_, seq, now() if t_ns is None else t_ns,
                                     pack_command(q))

    good = cmd(10, q_held)()  # one valid command (to hold still): replayed below
    sends += [good]
    sends += [cmd(11, codec_=Codec(b"not the agent's key, guessed!!"))]  # unauthenticated
    sends += [b"JS\x01", os.urandom(200), lambda: b"XX" + cmd(12)()[2:], lambda: cmd(13)()[:-1],  # malformed:
              lambda: HEADER.pack(MAGIC, VERSION, 3, 0, 999, session, 14, now()) + bytes(32)]  # short, noise,
    # magic, truncated, length field
    big = HEADER.pack(MAGIC, VERSION, MsgType.COMMAND, 0, 2000, session, 15, now()) + bytes(2000)
    sends += [big + codec._digest(big)]  # oversized, even with a valid MAC
    sends += [good, good, cmd(9, target)]  # replayed (twice), and an old sequence number
    sends += [cmd(20, target, t_ns=now() - 2_000_000_000)]  # stale: 2 s old
    sends += [cmd(21, [math.nan, *target[1:]]), cmd(22, [*target[:-1], math.inf]), cmd(23, [-math.inf] * 4)]
    sends += [cmd(24, target[:3])]  # 3 joints for a 4-joint arm
    sends += [cmd(25, target, session_=session ^ 0xFFFF)]  # no such session
    for data in sends:
        sock.send(data() if callable(data) else data)
        time.sleep(0.002)
    time.sleep(0.2)
    after = client.status().counters
    sock.close()
    d = deltas(before, after)
    expected = {"rx_packets": len(sends) + 2, "accepted": 1, "sessions": 1, "requests": 1, "drop_auth": 1,
                "drop_malformed": 5, "drop_oversized": 1, "drop_replayed": 3, "drop_stale": 1, "drop_nonfinite": 3,
                "drop_bad_command": 1, "drop_unknown_session": 1, "watchdog_trips": 1}
    # (rx: the HELLO and the status request; the valid command's session trips the watchdog)
    assert d == expected
    after_state = client.read()
    assert after_state.q_cmd == q_held  # the arm's command never changed
    assert np.max(np.abs(np.subtract(after_state.q, before_state.q))) < np.radians(0.2)


def test_command_beyond_a_joint_limit_is_clamped(client):
    info = client.info
    q = list(client.read().q_cmd)
    q_bad = list(q)
    q_bad[0] = info.q_max[0] + 0.5
    q_bad[1] = info.q_min[1] - 1.0
    before = client.status().counters
    steps = []

    def check(k, t):
        if client.last_ack is not None:
            steps.append(client.last_ack.q)

    # About 1.5 s at 300 Hz: the velocity limit (90 deg/s) ramps the command to the limit.
    play_trajectory(client, JointTrajectory(np.array([0.0, 1.5]), np.array([q_bad, q_bad])), idle=client.poll,
                    on_tick=check)
    client.flush(0.2)
    after = client.status().counters
    st = client.stats
    assert st.acked == st.sent and st.clamped == st.sent
    assert after["clamped"] - before["clamped"] == st.sent
    assert after["rate_limited"] > before["rate_limited"]
    assert client.last_ack.q[0] == info.q_max[0] and client.last_ack.q[1] == info.q_min[1]
    assert client.last_ack.q[2:] == tuple(q[2:])
    a = np.asarray(steps)
    assert np.all(a <= np.asarray(info.q_max)) and np.all(a >= np.asarray(info.q_min))
    time.sleep(0.3)
    assert client.read().q[0] > q[0] + np.radians(30)  # the arm went towards the limit
    hold(client, q, 1.5)  # back to where it was
    client.stop()


def test_agent_restart_and_reconnect(agent, client, key):
    q = client.read().q_cmd
    codec = Codec(key)
    sock, session = _raw_session(agent.address, codec)
    captured = codec.encode(MsgType.COMMAND, session, 5, time.monotonic_ns(), pack_command(q))
    agent.stop(signal.SIGKILL)
    t_kill = time.monotonic()
    client.send(q)  # nobody listens: the client notices and keeps trying
    agent.start(f"{agent.address[0]}:{agent.address[1]}")  # the same port
    acked_before = client.stats.acked
    deadline = time.monotonic() + 30
    while client.stats.reconnects == 0 or client.stats.acked < acked_before + 30:
        assert time.monotonic() < deadline, f"no reconnect: {client.stats}"
        client.send(q)
        client.poll(1 / 300)
    assert client.stats.reconnects == 1 and client.stats.unsent >= 1
    st = client.status()
    assert st.uptime_s < time.monotonic() - t_kill  # a new agent
    assert st.counters["accepted"] >= 30 and st.controlled
    sock.send(captured)  # a packet from the old agent's session is refused by the new one
    time.sleep(0.1)
    assert client.status().counters["drop_unknown_session"] == st.counters["drop_unknown_session"] + 1
    sock.close()


@pytest.mark.parametrize("seed", [0, 7, -3, 2**31 - 1, 2**31 + 5])
def test_sim_keys_are_eager_jaxs_split_of_the_seed(seed):
    """sim_keys runs one stored program for int32 seeds and eager JAX beyond: the keys are
    jax.random.split(jax.random.key(seed), 3) either way (the seeded runs do not change)."""
    import jax

    from jaxsoft.bridge.sim_arm import sim_keys

    want = [jax.random.key_data(k).tolist() for k in jax.random.split(jax.random.key(seed), 3)]
    assert [jax.random.key_data(k).tolist() for k in sim_keys(seed)] == want
