"""Bridge benchmark (issue 16): the agent over loopback, under load and under attack.

1. Streaming: two agents (separate processes, the simulated Kaa and King Louie in real
   time), one client streaming a joint trajectory to both at 300 Hz, synchronously, for
   ``--duration`` s (60): commands sent, acknowledged, accepted, dropped; one-way latency
   from the client's send to the arm (the ACK's time stamp minus the command's: one clock
   on one machine) and the round trip, p50 / p99 / max; CPU share of each agent process
   and of its network thread alone. Twice: at normal priority, where on a shared machine
   the other load decides the tail, and with the agents (``jaxsoft agent --rt-priority``)
   and the client at SCHED_FIFO priority 10, as on a robot computer. Targets (the second
   pass): no loss, p99 < 2 ms.
2. Fuzz: ``--fuzz`` (100,000) random and mutated datagrams against a live agent: random
   bytes, bit flips, truncations, re-signed packets with bad versions, flags, types,
   sessions, sequence numbers, time stamps, joint counts, NaN / inf, replays, and valid
   commands mixed in. The fuzzer predicts each datagram's fate from PROTOCOL.md and
   checks the agent's counters and its ACKs against it: nothing accepted that should not
   be, everything valid accepted, and the agent alive at the end.
3. Servo: the hybrid servo (Kaa, DLS, seed 0) in-process and through an agent (lockstep
   and real time), final true tip error; the spread over sensor-noise draws of the same
   true arm (in-process) is the noise it is compared with.

Writes benchmarks/results/bridge.json. ``--quick`` for a short smoke run.
"""

from __future__ import annotations

import argparse
import hashlib
import hmac
import math
import os
import platform
import random
import selectors
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "results"
TARGETS = {"loss": 0, "p99_ms": 2.0}


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def pct(v, q) -> float:
    return float(np.percentile(np.asarray(v, float), q))


# --- agents in child processes --------------------------------------------------------

class Agent:
    """``jaxsoft agent`` in a child process (time to listening measured)."""

    def __init__(self, args: list, key_file: Path):
        env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONUNBUFFERED="1")
        env.pop("JAXSOFT_AGENT_KEY", None)
        t0 = time.perf_counter()
        self.proc = subprocess.Popen([sys.executable, "-m", "jaxsoft.cli.main", "agent", *args, "--key-file",
                                      str(key_file), "--bind", "127.0.0.1:0"], stdout=subprocess.PIPE,
                                     stderr=subprocess.DEVNULL, text=True, cwd=ROOT, env=env)
        line = ""
        while "listening on" not in line:
            line = self.proc.stdout.readline()
            if not line and self.proc.poll() is not None:
                raise RuntimeError(f"agent {args} did not start")
        self.start_s = time.perf_counter() - t0
        host, port = line.rsplit("listening on ", 1)[1].strip().rsplit(":", 1)
        self.address = (host, int(port))

    @property
    def pid(self) -> int:
        return self.proc.pid

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def cpu_seconds(pid: int, tid: int | None = None) -> float:
    """User + system CPU time of a process (or one of its threads) from /proc."""
    path = f"/proc/{pid}/stat" if tid is None else f"/proc/{pid}/task/{tid}/stat"
    fields = Path(path).read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


# --- 1. streaming ---------------------------------------------------------------------

def stream_two_arms(agents: list, key: bytes, duration_s: float, rate_hz: float) -> dict:
    from jaxsoft.bridge.client import AgentClient
    from jaxsoft.bridge.pacing import Pacer

    clients = [AgentClient(a.address, key, timeout_s=2.0, record_latency=True) for a in agents]
    sel = selectors.DefaultSelector()
    for c in clients:
        sel.register(c.sock, selectors.EVENT_READ)

    def idle(left: float) -> None:  # take in both arms' ACKs as they arrive
        sel.select(left)
        for c in clients:
            c.poll(0)

    starts = [np.asarray(c.read().q_cmd) for c in clients]
    before = [c.status().counters for c in clients]
    cpu0 = [(cpu_seconds(a.pid), cpu_seconds(a.pid, a.pid)) for a in agents]
    me0 = time.process_time()
    load0 = os.getloadavg()
    pacer = Pacer(rate_hz, idle=idle)
    n = int(duration_s * rate_hz)
    skew = []  # time stamps of one tick agree across arms by construction; the send times:
    t_start = time.perf_counter()
    for k in range(n):
        pacer.wait()
        t = time.monotonic()
        phase = 2 * np.pi * 0.2 * k / rate_hz
        for c, q0 in zip(clients, starts):
            c.send(q0 + np.radians(10.0) * np.sin(phase + np.arange(len(q0))), t)
        skew.append(time.monotonic() - t)
        if k % int(rate_hz) == 0:
            log(f"  stream {k / rate_hz:5.1f} / {duration_s:g} s")
    wall = time.perf_counter() - t_start
    for c in clients:
        c.flush(0.5)
    cpu1 = [(cpu_seconds(a.pid), cpu_seconds(a.pid, a.pid)) for a in agents]
    me1 = time.process_time()
    after = [c.status().counters for c in clients]
    arms = []
    for c, a, b0, b1, (p0, m0), (p1, m1) in zip(clients, agents, before, after, cpu0, cpu1):
        lat = np.asarray(c.latency_ns, float) / 1e6
        st = c.stats
        drops = {k: b1[k] - b0[k] for k in b1 if k.startswith("drop_")}
        arms.append({
            "arm": c.info.name, "sent": st.sent, "acked": st.acked, "refused": dict(st.refused),
            "unanswered": st.unanswered, "accepted_by_agent": b1["accepted"] - b0["accepted"], "drops": drops,
            "lost": st.sent - (b1["accepted"] - b0["accepted"]), "clamped": st.clamped, "rate_limited": st.rate_limited,
            "one_way_ms": {"p50": pct(lat[:, 0], 50), "p99": pct(lat[:, 0], 99), "max": float(lat[:, 0].max())},
            "round_trip_ms": {"p50": pct(lat[:, 1], 50), "p99": pct(lat[:, 1], 99), "max": float(lat[:, 1].max())},
            "agent_cpu_share": (p1 - p0) / wall, "agent_network_thread_cpu_share": (m1 - m0) / wall,
            "agent_start_s": a.start_s})
    for c in clients:
        c.close()
    one_way = np.concatenate([np.asarray(c.latency_ns, float)[:, 0] / 1e6 for c in clients])
    return {"rate_hz": rate_hz, "duration_s": duration_s, "wall_s": wall, "late_periods": pacer.overruns,
            "send_skew_across_arms_ms": {"p50": pct(skew, 50) * 1e3, "p99": pct(skew, 99) * 1e3,
                                         "max": float(np.max(skew)) * 1e3},
            "client_cpu_share": (me1 - me0) / wall, "loadavg_before": list(load0), "loadavg_after": list(os.getloadavg()),
            "arms": arms, "lost_total": sum(a["lost"] for a in arms),
            "one_way_ms_all": {"p50": pct(one_way, 50), "p99": pct(one_way, 99), "max": float(one_way.max())}}


def stream_pass(key_file: Path, key: bytes, duration_s: float, rate_hz: float, rt_priority: int) -> dict:
    """Start the two agents (at SCHED_FIFO ``rt_priority`` if not 0, and this process too),
    stream, stop them."""
    from jaxsoft.bridge.pacing import use_realtime_priority

    extra = ["--rt-priority", str(rt_priority)] if rt_priority else []
    how = f"SCHED_FIFO {rt_priority}" if rt_priority else "normal priority"
    log(f"starting two agents (Kaa, King Louie; simulated, real time; {how})")
    agents = [Agent(["--arm", name, "--backend", "sim", *extra], key_file) for name in ("kaa", "king_louie")]
    try:
        if rt_priority:
            use_realtime_priority(rt_priority)
        log(f"streaming to both at {rate_hz:g} Hz for {duration_s:g} s ({how})")
        return {**stream_two_arms(agents, key, duration_s, rate_hz), "rt_priority": rt_priority}
    finally:
        if rt_priority:
            for tid in os.listdir("/proc/self/task"):
                os.sched_setscheduler(int(tid), os.SCHED_OTHER, os.sched_param(0))
        for a in agents:
            a.stop()


# --- 2. fuzz --------------------------------------------------------------------------

class Fuzzer:
    """Sends random and mutated datagrams to one agent and predicts, from PROTOCOL.md
    alone (its own framing and MAC code, not the agent's), what the agent must do."""

    CLIENT = {1, 3, 5, 7, 9, 11, 13}

    def __init__(self, address, key: bytes, n_joints: int, q_mid, seed: int):
        self.key, self.n, self.q_mid = key, n_joints, np.asarray(q_mid)
        self.rng = random.Random(seed)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.sock.connect(address)
        self.sock.settimeout(5.0)
        self.expected = Counter()
        self.valid_seqs: set[int] = set()  # commands that must be accepted
        self.acked: set[int] = set()
        self.kinds = Counter()
        self.seq = 0  # the last sequence number used
        self.consumed = 0  # the last one the agent took for our session
        self.last_t = 0
        self.syncs = 0
        self.sent_valid: list[bytes] = []
        self.hellos_since_use = 0
        self.session = self._hello()

    # framing (an independent implementation of PROTOCOL.md section 3)
    def frame(self, type_, session, seq, t_ns, payload=b"", version=1, flags=0, key=None) -> bytes:
        head = struct.pack("!2sBBHHQQq", b"JS", version, type_, flags, len(payload), session, seq, t_ns)
        return head + payload + hmac.new(key or self.key, head + payload, hashlib.sha256).digest()

    def classify_unsigned(self, data: bytes) -> str:
        """What PROTOCOL.md's receive checks say of bytes not built to be valid."""
        if len(data) > 1088:
            return "drop_oversized"
        if len(data) < 64:
            return "drop_malformed"
        magic, version, _, flags, length = struct.unpack_from("!2sBBHH", data)
        if magic != b"JS" or version != 1 or length != len(data) - 64:
            return "drop_malformed"
        mac = hmac.new(self.key, data[:-32], hashlib.sha256).digest()
        if not hmac.compare_digest(mac, data[-32:]):
            return "drop_auth"
        raise AssertionError("a mutated datagram carries a valid MAC")

    def now(self) -> int:
        return time.monotonic_ns()

    def _next(self) -> tuple[int, int]:
        """A sequence number and time stamp the agent will take as in order (consumed)."""
        self.seq += 1
        self.consumed = self.seq
        t = max(self.now(), self.last_t)
        self.last_t = t
        self.hellos_since_use = 0
        return self.seq, t

    def _hello(self) -> int:
        seq, t = self._next()
        self.sock.send(self.frame(1, 0, seq, t, os.urandom(16)))
        data = self.sock.recv(65536)
        return struct.unpack_from("!Q", data, 8)[0]

    def command(self, q) -> bytes:
        return struct.pack(f"!H{len(q)}d", len(q), *q)

    def valid_command(self) -> bytes:
        seq, t = self._next()
        q = self.q_mid + np.radians(5.0) * np.array([self.rng.uniform(-1, 1) for _ in range(self.n)])
        self.valid_seqs.add(seq)
        self.expected["accepted"] += 1
        data = self.frame(3, self.session, seq, t, self.command(q))
        self.sent_valid.append(data)
        return data

    def one(self) -> tuple[str, bytes]:
        """One datagram and its kind; updates the expected counters."""
        r = self.rng.random()
        rng = self.rng
        if r < 0.20:  # random bytes
            data = os.urandom(rng.choice([rng.randrange(0, 64), rng.randrange(64, 1100), rng.randrange(1089, 1500)]))
            self.expected[self.classify_unsigned(data)] += 1
            return "random", data
        if r < 0.35:  # bit flips in a well-formed, signed packet (not sent unmutated)
            orig = self.frame(3, self.session, self.seq + 1, self.now(), self.command(self.q_mid))
            data = bytearray(orig)
            for _ in range(rng.randint(1, 8)):
                data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
            data = bytes(data) if bytes(data) != orig else orig[:-1]  # flips that cancelled out
            self.expected[self.classify_unsigned(data)] += 1
            return "bitflip", data
        if r < 0.43:  # truncated or extended
            data = self.frame(3, self.session, self.seq + 1, self.now(), self.command(self.q_mid))
            data = data[:rng.randrange(len(data))] if rng.random() < 0.5 else data + os.urandom(rng.randint(1, 1100))
            self.expected[self.classify_unsigned(data)] += 1
            return "length", data
        if r < 0.48:  # the wrong key
            data = self.frame(3, self.session, self.seq + 1, self.now(), self.command(self.q_mid), key=os.urandom(32))
            self.expected["drop_auth"] += 1
            return "wrong_key", data
        if r < 0.55:  # re-signed, with a bad version or flags (checked before anything else)
            if rng.random() < 0.5:
                data = self.frame(3, self.session, self.seq + 1, self.now(), b"", version=rng.choice([0, 2, 255]))
            else:
                data = self.frame(3, self.session, self.seq + 1, self.now(), b"", flags=rng.randrange(1, 65536))
            self.expected["drop_malformed"] += 1
            return "version_flags", data
        if r < 0.59:  # re-signed, a type that is not a client message
            t = rng.choice([0, 2, 4, 6, 8, 10, 12, 14, 99, 255])
            data = self.frame(t, self.session, self.seq + 1, self.now())
            self.expected["drop_malformed"] += 1
            return "type", data
        if r < 0.63:  # a session the agent does not have
            data = self.frame(3, rng.getrandbits(64) | 2, self.seq + 1, self.now(), self.command(self.q_mid))
            self.expected["drop_unknown_session"] += 1
            return "session", data
        if r < 0.67:  # an old sequence number
            data = self.frame(3, self.session, rng.randint(0, self.consumed), self.now(), self.command(self.q_mid))
            self.expected["drop_replayed"] += 1
            return "seq", data
        if r < 0.71:  # a time stamp far in the past or the future (not consumed)
            t = self.now() + rng.choice([-1, 1]) * rng.randint(5_000_000_000, 10**12)
            data = self.frame(3, self.session, self.seq + 1, t, self.command(self.q_mid))
            self.expected["drop_stale"] += 1
            return "time", data
        if r < 0.74 and self.sent_valid:  # an exact replay of an accepted command
            self.expected["drop_replayed"] += 1
            return "replay", rng.choice(self.sent_valid)
        if r < 0.80:  # in order and signed, a bad command: consumes its sequence number
            seq, t = self._next()
            choice = rng.random()
            if choice < 0.4:
                q = list(self.q_mid)
                q[rng.randrange(self.n)] = rng.choice([math.nan, math.inf, -math.inf])
                self.expected["drop_nonfinite"] += 1
                return "nonfinite", self.frame(3, self.session, seq, t, self.command(q))
            if choice < 0.7:
                m = rng.choice([k for k in range(1, 33) if k != self.n])
                self.expected["drop_bad_command"] += 1
                return "joint_count", self.frame(3, self.session, seq, t, self.command([0.0] * m))
            payload = os.urandom(rng.randint(0, 300))
            n_field = struct.unpack_from("!H", payload)[0] if len(payload) >= 2 else 0
            if not (1 <= n_field <= 32 and len(payload) == 2 + 8 * n_field):
                self.expected["drop_malformed"] += 1
            elif n_field != self.n:
                self.expected["drop_bad_command"] += 1
            elif not all(math.isfinite(v) for v in struct.unpack_from(f"!{n_field}d", payload, 2)):
                self.expected["drop_nonfinite"] += 1
            else:  # random bytes that make a valid command: it must be accepted
                self.expected["accepted"] += 1
                self.valid_seqs.add(seq)
            return "payload", self.frame(3, self.session, seq, t, payload)
        if r < 0.86:  # requests, some with a payload they must not have
            seq, t = self._next()
            t_ = rng.choice([5, 7, 9])
            payload = b"" if rng.random() < 0.7 else os.urandom(rng.randint(1, 100))
            bad = payload and (t_ != 9 or len(payload) > 64)
            self.expected["drop_malformed" if bad else "requests"] += 1
            return "request", self.frame(t_, self.session, seq, t, payload)
        if r < 0.88:  # HELLOs: new sessions, or malformed ones
            if self.hellos_since_use >= 8:  # keep our session among the agent's 16
                return self.one()
            self.hellos_since_use += 1
            self.seq += 1
            if rng.random() < 0.5:
                self.expected["sessions"] += 1
                return "hello", self.frame(1, 0, self.seq, self.now(), os.urandom(16))
            self.expected["drop_malformed"] += 1
            bad = (self.frame(1, 0, self.seq, self.now(), os.urandom(rng.choice([0, 15, 17, 64])))
                   if rng.random() < 0.5 else self.frame(1, self.session, self.seq, self.now(), os.urandom(16)))
            return "hello_bad", bad
        if r < 0.89:  # STOP: the arm holds, control is released
            seq, t = self._next()
            self.expected["stops"] += 1
            return "stop", self.frame(11, self.session, seq, t)
        return "valid", self.valid_command()

    def run(self, n_packets: int, burst: int = 100) -> dict:
        sent = 0
        t0 = time.perf_counter()
        while sent < n_packets:
            for _ in range(min(burst, n_packets - sent)):
                kind, data = self.one()
                self.kinds[kind] += 1
                self.sock.send(data)
                sent += 1
            self.sync()
            if sent % 20000 < burst:
                log(f"  fuzz {sent} / {n_packets}")
        wall = time.perf_counter() - t0
        return {"datagrams": sent, "wall_s": wall, "per_second": sent / wall, "kinds": dict(self.kinds)}

    def sync(self) -> None:
        """PING and wait for its PONG: the agent has processed everything before it."""
        seq, t = self._next()
        self.expected["requests"] += 1
        self.syncs += 1
        self.sock.send(self.frame(9, self.session, seq, t, b"sync"))
        while True:
            data = self.sock.recv(65536)
            type_, session = data[3], struct.unpack_from("!Q", data, 8)[0]
            if session != self.session:
                continue
            ref = struct.unpack_from("!Q", data, 32)[0]
            if type_ == 4 and not data[40] & 8:  # an ACK of a command (not of a STOP)
                self.acked.add(ref)
            elif type_ == 10 and ref == seq:
                return


def fuzz(agent: Agent, key: bytes, n_packets: int) -> dict:
    from jaxsoft.bridge.client import AgentClient

    with AgentClient(agent.address, key, timeout_s=5.0) as c:
        info, q_mid = c.info, c.read().q_cmd
        before = c.status().counters
    fz = Fuzzer(agent.address, key, info.n_joints, q_mid, seed=16)
    run = fz.run(n_packets)
    alive = agent.proc.poll() is None
    with AgentClient(agent.address, key, timeout_s=5.0) as c:
        after = c.status().counters
    d = {k: after[k] - before[k] for k in after}
    # the status clients' own packets: the first one's BYE, the second one's HELLO and STATUS
    for k, v in (("rx_packets", 3), ("stops", 1), ("sessions", 1), ("requests", 1)):
        d[k] -= v
    expected = dict(fz.expected)
    expected["sessions"] = expected.get("sessions", 0) + 1  # the fuzzer's own HELLO
    expected["rx_packets"] = run["datagrams"] + fz.syncs + 1
    keys = sorted(set(expected) | {k for k in d if k.startswith("drop_")} | {"accepted", "requests", "stops"})
    mismatched = {k: {"expected": expected.get(k, 0), "agent": d.get(k, 0)} for k in keys
                  if expected.get(k, 0) != d.get(k, 0)}
    accepted_wrongly = sorted(fz.acked - fz.valid_seqs)
    missed = sorted(fz.valid_seqs - fz.acked)
    accounted = sum(d[k] for k in d if k.startswith("drop_")) + d["accepted"] + d["sessions"] + d["requests"] + d["stops"]
    return {**run, "alive": alive, "agent_counters_delta": d, "expected": {k: expected.get(k, 0) for k in keys},
            "mismatched": mismatched, "accepted_wrongly": len(accepted_wrongly), "valid_missed": len(missed),
            "valid_sent": len(fz.valid_seqs), "rx_accounted": accounted == d["rx_packets"],
            "watchdog_trips": d["watchdog_trips"], "clamped": d["clamped"], "rate_limited": d["rate_limited"]}


# --- 3. servo in-process and through an agent -----------------------------------------

SERVO_Q_DEG = [20.0, 25.0, -20.0, 30.0, 15.0, -20.0]


def servo_runs(key_file: Path, key: bytes, duration_s: float, noise_draws: int) -> dict:
    import jax

    import jaxsoft
    from jaxsoft.bridge.client import AgentClient
    from jaxsoft.bridge.servo_loop import run_servo
    from jaxsoft.bridge.sim_arm import SimArm, sim_keys
    from jaxsoft.control.gains import load_servo_config
    from jaxsoft.control.servo import HybridServo
    from jaxsoft.geometry import orientation_error
    from jaxsoft.sim.error_model import ModelPerturbation, perturb_robot
    from jaxsoft.sim.mujoco_sim import SoftArmSim
    from jaxsoft.sim.plant import default_plant

    robot = jaxsoft.load_robot("kaa")
    config = load_servo_config(robot, "dls")
    target = np.asarray(jaxsoft.fk(robot, np.radians(SERVO_Q_DEG)), float)
    k_arm, k_sim, k_ik = sim_keys(0)

    def final_error(arm, **kw) -> dict:
        t0 = time.perf_counter()
        run = run_servo(arm, HybridServo(robot, config), target, key=k_ik, duration_s=duration_s,
                        servo_rate_hz=config.rate_hz, **kw)
        T = np.asarray(run.samples[-1].state.T_true)
        return {"pos_err_mm": float(np.linalg.norm(T[:3, 3] - target[:3, 3]) * 1e3),
                "rot_err_deg": float(np.degrees(orientation_error(target[:3, :3], T[:3, :3]))),
                "phase": run.samples[-1].phase, "wall_s": time.perf_counter() - t0, "late_periods": run.overruns}

    out = {"robot": "kaa", "method": "dls", "seed": 0, "duration_s": duration_s, "target_q_deg": SERVO_Q_DEG}
    log("  servo in-process (lockstep)")
    arm = SimArm.from_seed(robot, seed=0, model_error=ModelPerturbation())
    out["in_process"] = final_error(arm)
    true = perturb_robot(robot, ModelPerturbation(), k_arm)
    draws = []
    for i in range(noise_draws):  # the same true arm, other sensor noise
        log(f"  servo in-process, noise draw {i + 1}")
        sim = SoftArmSim(true, default_plant(robot), np.zeros(robot.n_joints), key=jax.random.fold_in(k_sim, i + 1))
        draws.append(final_error(SimArm(sim)))
    out["in_process_other_noise"] = {
        "pos_err_mm": [d["pos_err_mm"] for d in draws], "rot_err_deg": [d["rot_err_deg"] for d in draws],
        "pos_err_mm_std": float(np.std([d["pos_err_mm"] for d in draws] + [out["in_process"]["pos_err_mm"]])),
        "rot_err_deg_std": float(np.std([d["rot_err_deg"] for d in draws] + [out["in_process"]["rot_err_deg"]]))}
    for mode, extra in (("agent_lockstep", ["--lockstep"]), ("agent_realtime", [])):
        log(f"  servo through an agent ({mode})")
        agent = Agent(["--arm", "kaa", "--backend", "sim", "--seed", "0", *extra], key_file)
        try:
            with AgentClient(agent.address, key, timeout_s=5.0) as client:
                out[mode] = final_error(client, idle=client.poll)
                out[mode]["agent_start_s"] = agent.start_s
                out[mode]["agent_counters"] = client.status().counters
        finally:
            agent.stop()
    s = out["in_process_other_noise"]
    out["within_noise"] = all(abs(out[m]["pos_err_mm"] - out["in_process"]["pos_err_mm"]) <= 3 * s["pos_err_mm_std"]
                              + 0.05 for m in ("agent_lockstep", "agent_realtime"))
    return out


def fuzz_summary(f: dict) -> tuple[dict, str]:
    """The fuzz part's targets (name -> met) and its line in the log."""
    targets = {"fuzz_nothing_wrongly_accepted": f["accepted_wrongly"] == 0 and not f["mismatched"],
               "fuzz_agent_alive": f["alive"]}
    return targets, (f"fuzz: {f['datagrams']} datagrams at {f['per_second']:.0f}/s, wrongly accepted "
                     f"{f['accepted_wrongly']}, valid missed {f['valid_missed']} of {f['valid_sent']}, counter "
                     f"mismatches {f['mismatched'] or 'none'}, alive {f['alive']}")


def servo_summary(v: dict) -> tuple[dict, str]:
    """The servo part's target (name -> met) and its line in the log."""
    return {"servo_within_noise": v["within_noise"]}, (
        f"servo final error: in-process {v['in_process']['pos_err_mm']:.2f} mm / "
        f"{v['in_process']['rot_err_deg']:.3f} deg; agent lockstep {v['agent_lockstep']['pos_err_mm']:.2f} / "
        f"{v['agent_lockstep']['rot_err_deg']:.3f}; agent real time {v['agent_realtime']['pos_err_mm']:.2f} / "
        f"{v['agent_realtime']['rot_err_deg']:.3f}; noise std {v['in_process_other_noise']['pos_err_mm_std']:.2f} mm")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=60.0, help="streaming seconds (default 60)")
    ap.add_argument("--rate", type=float, default=300.0, help="command rate per arm [Hz] (default 300)")
    ap.add_argument("--fuzz", type=int, default=100_000, help="fuzz datagrams (default 100,000)")
    ap.add_argument("--servo-duration", type=float, default=20.0, help="servo run seconds (default 20)")
    ap.add_argument("--noise-draws", type=int, default=4, help="in-process noise draws for the servo (default 4)")
    ap.add_argument("--quick", action="store_true", help="5 s stream, 5,000 fuzz datagrams, 5 s servo")
    ap.add_argument("--parts", default="stream,fuzz,servo", help="which parts to run (default all three)")
    ap.add_argument("--rt-priority", type=int, default=10,
                    help="stream a second time with the agents (jaxsoft agent --rt-priority) and this client at "
                         "SCHED_FIFO priority N, as on a robot computer (root or CAP_SYS_NICE; 0: skip; default 10)")
    ap.add_argument("--out", default=str(RESULTS / "bridge.json"))
    args = ap.parse_args(argv)
    if args.quick:
        args.duration, args.fuzz, args.servo_duration, args.noise_draws = 5.0, 5000, 5.0, 1
    from jaxsoft.bridge.keys import write_new_key
    from jaxsoft.errors import BridgeError
    from jaxsoft.files import write_json_atomic

    tmp = Path(tempfile.mkdtemp(prefix="jaxsoft-bench-"))
    key_file = write_new_key(tmp / "agent.key")
    key = key_file.read_text().strip().encode()
    results = {"benchmark": "bridge", "machine": {"platform": platform.platform(), "cpu_count": os.cpu_count(),
                                                  "python": platform.python_version()},
               "loadavg_start": list(os.getloadavg()), "targets": TARGETS,
               "settings": {"duration_s": args.duration, "rate_hz": args.rate, "fuzz_datagrams": args.fuzz,
                            "servo_duration_s": args.servo_duration, "transport": "UDP over loopback, HMAC-SHA256"}}
    out = Path(args.out)
    parts = set(args.parts.split(","))
    if "stream" in parts:
        results["stream"] = stream_pass(key_file, key, args.duration, args.rate, 0)
        write_json_atomic(results, out)
        if args.rt_priority:
            try:
                results["stream_rt"] = stream_pass(key_file, key, args.duration, args.rate, args.rt_priority)
            except (BridgeError, RuntimeError) as exc:
                results["stream_rt"] = {"skipped": str(exc)}
        write_json_atomic(results, out)
    if "fuzz" in parts:
        # Its own agent, with a 2 s time stamp tolerance: the fuzzer's oracle must not depend
        # on how long this shared machine keeps a process waiting.
        log(f"fuzzing a King Louie agent with {args.fuzz} datagrams")
        fuzz_agent = Agent(["--arm", "king_louie", "--backend", "sim", "--max-age-ms", "2000"], key_file)
        try:
            results["fuzz"] = fuzz(fuzz_agent, key, args.fuzz)
        finally:
            fuzz_agent.stop()
        write_json_atomic(results, out)
    if "servo" in parts:
        log("servo in-process and through agents")
        results["servo"] = servo_runs(key_file, key, args.servo_duration, args.noise_draws)
    results["loadavg_end"] = list(os.getloadavg())
    met = {}
    for name in ("stream", "stream_rt"):
        s = results.get(name, {})
        if "arms" not in s:
            continue
        if name == "stream_rt":  # the deployment PROTOCOL.md and the README recommend: the targets
            met.update(no_loss=s["lost_total"] == 0, p99_under_2ms=s["one_way_ms_all"]["p99"] < 2.0)
        for a in s["arms"]:
            log(f"{a['arm']:11s} {'SCHED_FIFO' if s['rt_priority'] else 'normal':10s} sent {a['sent']} acked "
                f"{a['acked']} accepted {a['accepted_by_agent']} lost {a['lost']}; one-way p50 "
                f"{a['one_way_ms']['p50']:.3f} p99 {a['one_way_ms']['p99']:.3f} max {a['one_way_ms']['max']:.3f} ms; "
                f"agent CPU {a['agent_cpu_share'] * 100:.1f} % (network thread "
                f"{a['agent_network_thread_cpu_share'] * 100:.1f} %); load {s['loadavg_before'][0]:.1f}")
    for part, summary in (("fuzz", fuzz_summary), ("servo", servo_summary)):
        if part in results:
            targets, line = summary(results[part])
            met.update(targets)
            log(line)
    results["targets_met"] = met
    write_json_atomic(results, out)
    log(f"targets met: {met}")
    return 0 if all(results["targets_met"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
