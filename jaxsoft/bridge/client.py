"""``AgentClient``: an arm behind an agent (:mod:`jaxsoft.bridge.agent`), as an
:class:`~jaxsoft.bridge.arm.Arm`.

``send`` does not wait: it sends one COMMAND datagram and takes in whatever replies have
arrived (ACKs, ERRORs), so a 300 Hz loop never blocks on the network. Only on a lockstep
arm (a simulation that advances one tick per command) it waits for the ACK, so a client
running as fast as it can never queues more than one command (which would go stale). ``read``,
``status``, ``ping`` and ``stop`` wait for their reply (``timeout_s``). When the agent
says the session is unknown (it restarted) or cannot be reached, the client opens a new
session by itself: commands sent meanwhile are counted as ``unsent``. Standard library only.
"""

from __future__ import annotations

import contextlib
import os
import selectors
import socket
import time
from dataclasses import dataclass, field

from jaxsoft.bridge.arm import ArmInfo, JointState, all_finite
from jaxsoft.bridge.protocol import (ACK_CLAMPED, ACK_RATE_LIMITED, MAX_DATAGRAM, NONCE_SIZE, Codec, ErrorCode,
                                     MsgType, PayloadError, Reject, Status, pack_command, unpack_ack,
                                     unpack_error, unpack_hello_ack, unpack_ref, unpack_state, unpack_status)
from jaxsoft.errors import AgentUnreachableError, BridgeError, InputDataError

RECONNECT_EVERY_S = 0.1


@dataclass
class ClientStats:
    """What a client sent and heard back. ``refused``: error code name -> count of commands
    the agent refused; ``unsent``: commands not sent for want of a session."""

    sent: int = 0
    acked: int = 0
    clamped: int = 0
    rate_limited: int = 0
    unsent: int = 0
    reconnects: int = 0
    refused: dict = field(default_factory=dict)

    @property
    def unanswered(self) -> int:
        """Commands with neither an ACK nor an ERROR (lost, or still in flight)."""
        return self.sent - self.acked - sum(self.refused.values())


class AgentClient(contextlib.AbstractContextManager):
    """Connect to the agent at ``address`` (host, port) with the shared ``key``.

    ``record_latency``: keep, per acknowledged command, the one-way latency (the agent's
    time stamp on its ACK minus the command's: meaningful when both share a clock, as on
    one machine) and the round trip, in ``latency_ns`` as (one_way, round_trip) pairs.
    """

    def __init__(self, address, key: bytes, *, timeout_s: float = 1.0, record_latency: bool = False,
                 clock=time.monotonic_ns):
        self.address = (address[0], int(address[1]))
        self.timeout_s = float(timeout_s)
        self._codec = Codec(key)
        self._clock = clock
        try:
            family, _, _, _, addr = socket.getaddrinfo(*self.address, type=socket.SOCK_DGRAM)[0]
            self.sock = socket.socket(family, socket.SOCK_DGRAM)
            self.sock.connect(addr)  # connected: ICMP "port unreachable" surfaces as an error
        except OSError as exc:
            raise AgentUnreachableError(f"agent {self._where}: {exc}") from None
        self.sock.setblocking(False)
        self._sel = selectors.DefaultSelector()
        self._sel.register(self.sock, selectors.EVENT_READ)
        self._buf = bytearray(1 << 16)
        self._seq = 0
        self.session: int | None = None
        self.hello = None
        self._nonce = b""
        self._reply_floor = 0
        self._last_hello_ns = 0
        self._pending: dict[int, tuple[int, int]] = {}  # command seq -> (sent at, time stamp)
        self._replies: dict[int, tuple[int, object]] = {}  # request seq -> (type, parsed reply)
        self.stats = ClientStats()
        self.record_latency = record_latency
        self.latency_ns: list[tuple[int, int]] = []
        self.last_ack = None
        self.connect()

    @property
    def _where(self) -> str:
        return f"{self.address[0]}:{self.address[1]}"

    @property
    def info(self) -> ArmInfo:
        return self.hello.info

    # --- session ------------------------------------------------------------------

    def connect(self) -> None:
        """Open a session (HELLO); raises AgentUnreachableError when no agent answers."""
        deadline = self._clock() + int(self.timeout_s * 1e9)
        while self._clock() < deadline:
            self._send_hello()
            if self._wait(lambda: self.session is not None, min(0.2, self.timeout_s)):
                return
        raise AgentUnreachableError(
            f"no answer from an agent at {self._where} within {self.timeout_s:g} s: is it running "
            "(jaxsoft agent ...), and does it use the same key?")

    def _send_hello(self) -> None:
        self.session = None
        self._nonce = os.urandom(NONCE_SIZE)
        self._last_hello_ns = self._clock()
        self._transmit(MsgType.HELLO, 0, self._nonce)

    def _transmit(self, type_: MsgType, session: int, payload: bytes, t_ns: int | None = None) -> int:
        self._seq += 1
        data = self._codec.encode(type_, session, self._seq, self._clock() if t_ns is None else t_ns, payload)
        try:
            self.sock.send(data)
        except OSError:  # the agent is not there (yet): the next HELLO will tell
            self.session = None
        return self._seq

    # --- the Arm interface --------------------------------------------------------

    def send(self, q, t: float | None = None) -> None:
        """Send one joint command (n,) [rad] stamped ``t`` (``time.monotonic()`` seconds)."""
        q = tuple(float(v) for v in q)
        if self.hello is not None and len(q) != self.info.n_joints:
            raise InputDataError(f"command for {self.info.name}: expected {self.info.n_joints} joint positions, "
                                 f"got {len(q)}")
        if not all_finite(q):
            raise InputDataError(f"command for {self.info.name}: non-finite joint position in {list(q)}")
        self._drain()
        if self.session is None:
            self.stats.unsent += 1
            if self._clock() - self._last_hello_ns > RECONNECT_EVERY_S * 1e9:
                self._send_hello()
            return
        t_ns = self._clock() if t is None else int(t * 1e9)
        sent_at = self._clock()
        seq = self._transmit(MsgType.COMMAND, self.session, pack_command(q), t_ns)
        self._pending[seq] = (sent_at, t_ns)
        if len(self._pending) > 4096:  # unanswered ones: forget the oldest
            self._pending.pop(next(iter(self._pending)))
        self.stats.sent += 1
        if self.info.lockstep:
            self._wait(lambda: seq not in self._pending or self.session is None, self.timeout_s)

    def read(self) -> JointState:
        return self.read_full().state

    def read_full(self):
        """The STATE reply: ``.state`` (JointState), ``.holding``, ``.controlled``."""
        return self._request(MsgType.STATE_REQUEST, MsgType.STATE)

    def time(self) -> float:
        """This machine's monotonic clock [s] (the clock of the commands' time stamps)."""
        return self._clock() / 1e9

    def stop(self) -> None:
        """Ask the agent to hold the arm now and release control."""
        self._request(MsgType.STOP, MsgType.ACK)

    def close(self) -> None:
        """Close the session (the agent stops the arm if this client controlled it)."""
        try:
            if self.session is not None:
                self._request(MsgType.BYE, MsgType.ACK, attempts=1)
        except BridgeError:
            pass
        finally:
            self._sel.close()
            self.sock.close()

    def __exit__(self, *exc):  # __enter__ (AbstractContextManager) returns the client
        self.close()

    # --- requests -----------------------------------------------------------------

    def status(self) -> Status:
        """The agent's counters and watchdog state."""
        return self._request(MsgType.STATUS_REQUEST, MsgType.STATUS)

    def ping(self) -> float:
        """Round trip time [s] of a PING."""
        t0 = self._clock()
        self._request(MsgType.PING, MsgType.PONG)
        return (self._clock() - t0) / 1e9

    def poll(self, timeout_s: float) -> None:
        """Take in replies for ``timeout_s`` (use it as a :class:`~jaxsoft.bridge.pacing.Pacer`'s
        ``idle``, so ACKs are timed when they arrive, not at the next send)."""
        self._wait(lambda: False, timeout_s)

    def flush(self, timeout_s: float = 0.1) -> None:
        """Wait up to ``timeout_s`` for the replies to the commands in flight."""
        self._wait(lambda: not self._pending, timeout_s)

    def _request(self, type_: MsgType, expect: MsgType, attempts: int = 3):
        for _ in range(attempts):
            if self.session is None:
                self.connect()
            seq = self._transmit(type_, self.session, b"")
            if self._wait(lambda: seq in self._replies or self.session is None, self.timeout_s / attempts):
                if seq in self._replies:
                    got, reply = self._replies.pop(seq)
                    if got == MsgType.ERROR and reply.code == ErrorCode.STALE:
                        continue  # it waited too long somewhere: ask again
                    if got == MsgType.ERROR:
                        raise BridgeError(f"agent {self._where} refused {type_.name}: {reply.message}")
                    if got != expect:
                        raise BridgeError(f"agent {self._where} answered {type_.name} with {MsgType(got).name}")
                    return reply
        raise AgentUnreachableError(f"no answer from the agent at {self._where} to {type_.name} within "
                                    f"{self.timeout_s:g} s")

    # --- replies ------------------------------------------------------------------

    def _wait(self, done, timeout_s: float) -> bool:
        deadline = self._clock() + int(timeout_s * 1e9)
        while True:
            self._drain()
            if done():
                return True
            left = (deadline - self._clock()) / 1e9
            if left <= 0:
                return False
            self._sel.select(left)

    def _drain(self) -> None:
        while True:
            try:
                n = self.sock.recv_into(self._buf)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionRefusedError:  # nobody listens there: reconnect when it is back
                self.session = None
                continue
            except OSError:
                return
            self._on_datagram(bytes(memoryview(self._buf)[:n]))

    def _on_datagram(self, data: bytes) -> None:
        if len(data) > MAX_DATAGRAM:
            return
        try:
            pkt = self._codec.decode(data)
        except Reject:
            return
        now = self._clock()
        try:
            if pkt.type == MsgType.HELLO_ACK:
                hello = unpack_hello_ack(pkt.payload)
                if hello.nonce == self._nonce and self.session is None and pkt.session:
                    if self.hello is not None:
                        self.stats.reconnects += 1
                        self._pending.clear()
                    self.session, self.hello, self._reply_floor = pkt.session, hello, pkt.seq
                return
            if pkt.session != self.session or self.session is None:
                return
            if pkt.type == MsgType.ERROR:
                err = unpack_error(pkt.payload)
                if err.code == ErrorCode.UNKNOWN_SESSION:  # the agent restarted: open a new session
                    self.session = None
                    return
            if pkt.seq <= self._reply_floor:  # a replayed reply
                return
            self._reply_floor = pkt.seq
            if pkt.type == MsgType.ACK:
                ack = unpack_ack(pkt.payload)
                sent = self._pending.pop(ack.ref_seq, None)
                if sent is None:
                    self._replies[ack.ref_seq] = (pkt.type, ack)  # STOP / BYE
                    return
                self.last_ack = ack
                self.stats.acked += 1
                self.stats.clamped += bool(ack.flags & ACK_CLAMPED)
                self.stats.rate_limited += bool(ack.flags & ACK_RATE_LIMITED)
                if self.record_latency:
                    self.latency_ns.append((pkt.t_ns - sent[1], now - sent[0]))
            elif pkt.type == MsgType.ERROR:
                if self._pending.pop(err.ref_seq, None) is not None:
                    name = ErrorCode(err.code).name if err.code in ErrorCode._value2member_map_ else str(err.code)
                    self.stats.refused[name] = self.stats.refused.get(name, 0) + 1
                else:
                    self._replies[err.ref_seq] = (pkt.type, err)
            elif pkt.type == MsgType.STATE:
                reply = unpack_state(pkt.payload)
                self._replies[reply.ref_seq] = (pkt.type, reply)
            elif pkt.type == MsgType.STATUS:
                reply = unpack_status(pkt.payload)
                self._replies[reply.ref_seq] = (pkt.type, reply)
            elif pkt.type == MsgType.PONG:
                self._replies[unpack_ref(pkt.payload)] = (pkt.type, None)
        except PayloadError:
            return
        if len(self._replies) > 64:
            self._replies.pop(next(iter(self._replies)))


def connect_agent(address: str, key_file=None, *, timeout_s: float = 1.0, **kwargs) -> AgentClient:
    """An :class:`AgentClient` for ``"HOST:PORT"`` with the key from ``key_file`` or the
    environment (:func:`~jaxsoft.bridge.keys.load_key`)."""
    from jaxsoft.bridge.keys import load_key
    from jaxsoft.bridge.protocol import parse_address

    return AgentClient(parse_address(address, "--agent"), load_key(key_file), timeout_s=timeout_s, **kwargs)
