"""The robot-side agent: one :class:`~jaxsoft.bridge.arm.Arm` served over UDP.

It runs next to the robot and relays authenticated commands to the arm's backend (the
simulated arm, ROS), and it is where safety lives, whatever the backend (``PROTOCOL.md``
specifies each rule):

- every datagram is framed and HMAC-authenticated; oversized, malformed and
  unauthenticated ones are dropped silently (no reply) and counted;
- each client opens a session (HELLO) whose id is fresh and random, so nothing recorded
  from an earlier session or an earlier run of the agent is accepted; within a session,
  sequence numbers must increase (replays and reordered packets are dropped) and time
  stamps must be recent and not go backwards (delayed packets are dropped);
- one session at a time controls the arm (the first to command it); commands are refused
  when non-finite or of the wrong size, else clamped to the joint limits and velocity
  limited (:mod:`jaxsoft.bridge.safety`; jitter up to ``max_age_s`` passes) and counted
  when that changed them;
- a watchdog stops the arm (the backend's ``stop``: hold the last safe command) when the
  controlling session sends no valid command for ``watchdog_s`` (default 100 ms), and
  releases control; the delay is reported;
- it binds 127.0.0.1 unless told otherwise, and every counter is readable (STATUS).

One thread, one socket, a selector. Standard library only (it runs under the robot
computer's system Python with rospy and without NumPy).
"""

from __future__ import annotations

import logging
import math
import os
import selectors
import socket
import time
from collections import OrderedDict
from dataclasses import dataclass

from jaxsoft.bridge.arm import Arm, all_finite
from jaxsoft.bridge.protocol import (ACK_CLAMPED, ACK_RATE_LIMITED, ACK_RESUMED, ACK_STOPPED, CLIENT_TYPES, COUNTERS,
                                     MAX_PING, NONCE_SIZE, Codec, ErrorCode, MsgType, PayloadError, Reject,
                                     pack_ack, pack_error, pack_hello_ack, pack_pong, pack_state, pack_status,
                                     unpack_command)
from jaxsoft.bridge.safety import limit_command

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class AgentConfig:
    """watchdog_s: stop the arm after this long without a valid command [s].
    max_age_s: drop packets whose time stamp is older (or further ahead) than this,
        relative to the session's clock offset estimate [s].
    max_sessions: sessions kept; the least recently used is closed beyond this.
    offset_window_s: the clock offset is the minimum delay over the last one or two
        windows of this length, so it follows a drifting client clock.
    """

    watchdog_s: float = 0.1
    max_age_s: float = 0.05
    max_sessions: int = 16
    offset_window_s: float = 5.0

    def __post_init__(self):
        from jaxsoft.errors import ConfigError

        for name in ("watchdog_s", "max_age_s", "offset_window_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError("agent", name, f"expected a positive number of seconds, got {v!r}")
        if self.max_sessions < 2:
            raise ConfigError("agent", "max_sessions", f"expected an integer >= 2, got {self.max_sessions!r}")


class _Session:
    __slots__ = ("id", "last_seq", "last_t_ns", "offset_ns", "win_min", "prev_min", "win_start")

    def __init__(self, sid: int, seq: int, t_ns: int, delay_ns: int, now: int):
        self.id, self.last_seq, self.last_t_ns = sid, seq, t_ns
        self.offset_ns = self.win_min = self.prev_min = delay_ns
        self.win_start = now

    def note_delay(self, delay_ns: int, now: int, window_ns: int) -> None:
        """Track the minimum of (receive time - time stamp) over the last 1-2 windows."""
        if now - self.win_start >= window_ns:
            self.prev_min, self.win_min, self.win_start = self.win_min, delay_ns, now
        elif delay_ns < self.win_min:
            self.win_min = delay_ns
        self.offset_ns = min(self.prev_min, self.win_min)


def bind_socket(host: str, port: int) -> socket.socket:
    """A non-blocking UDP socket bound to ``(host, port)`` (IPv4 or IPv6)."""
    from jaxsoft.errors import BridgeError

    try:
        family, _, _, _, addr = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
        sock = socket.socket(family, socket.SOCK_DGRAM)
    except OSError as exc:
        raise BridgeError(f"--bind {host}:{port}: {exc}") from None
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        sock.bind(addr)
    except OSError as exc:
        sock.close()
        raise BridgeError(f"--bind {host}:{port}: cannot listen there ({exc.strerror})") from None
    sock.setblocking(False)
    return sock


class Agent:
    """Serve ``arm`` on UDP at ``bind`` with the shared ``key``: :meth:`serve` runs until
    :meth:`shutdown` (from another thread or a signal handler) or ``KeyboardInterrupt``."""

    def __init__(self, arm: Arm, key: bytes, *, bind=("127.0.0.1", 0), config: AgentConfig = AgentConfig(),
                 clock=time.monotonic_ns):
        self.arm, self.info, self.config = arm, arm.info, config
        self._codec = Codec(key)
        self._clock = clock
        self.sock = bind_socket(*bind)
        self.counters = dict.fromkeys(COUNTERS, 0)
        self._sessions: OrderedDict[int, _Session] = OrderedDict()
        self._controller: int | None = None
        self._last_cmd_ns = 0
        self._holding = False
        self._q_prev = tuple(arm.read().q_cmd)
        self._allowance = (0.0,) * self.info.n_joints
        self._t_prev_arm = 0.0
        self._reply_seq = 0
        self._started_ns = clock()
        self.last_watchdog_delay_s = math.nan
        self._watchdog_ns = int(config.watchdog_s * 1e9)
        self._max_age_ns = int(config.max_age_s * 1e9)
        self._window_ns = int(config.offset_window_s * 1e9)
        self._stopping = False
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)

    @property
    def address(self) -> tuple:
        """``(host, port)`` the agent listens on."""
        return self.sock.getsockname()[:2]

    @property
    def holding(self) -> bool:
        return self._holding

    # --- the loop -----------------------------------------------------------------

    def serve(self) -> None:
        sel = selectors.DefaultSelector()
        sel.register(self.sock, selectors.EVENT_READ)
        sel.register(self._wake_r, selectors.EVENT_READ)
        buf = bytearray(1 << 16)
        try:
            while not self._stopping:
                for key, _ in sel.select(self._timeout()):
                    if key.fileobj is self.sock:
                        self._drain(buf)
                    else:
                        self._wake_r.recv(64)
                self._check_watchdog(self._clock())
        finally:
            sel.close()

    def shutdown(self) -> None:
        """Make :meth:`serve` return (thread- and signal-safe)."""
        self._stopping = True
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass

    def close(self) -> None:
        """Stop the arm (if someone controlled it) and close the sockets."""
        if self._controller is not None:
            self._stop_arm("agent closing")
        for s in (self.sock, self._wake_r, self._wake_w):
            s.close()

    def _timeout(self) -> float | None:
        if self._controller is None:
            return None
        return max(0.0, (self._last_cmd_ns + self._watchdog_ns - self._clock()) / 1e9)

    def _drain(self, buf: bytearray) -> None:
        view = memoryview(buf)
        while not self._stopping:  # a flood must not keep the agent from stopping
            try:
                n, addr = self.sock.recvfrom_into(buf)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. an ICMP error from an earlier reply: nothing to read now
                return
            self.counters["rx_packets"] += 1
            self.handle(bytes(view[:n]), addr)
            self._check_watchdog(self._clock())

    # --- packets ------------------------------------------------------------------

    def handle(self, data: bytes, addr) -> None:
        """Process one datagram from ``addr`` (the loop calls this; tests may too)."""
        now = self._clock()
        try:
            pkt = self._codec.decode(data)
        except Reject as r:
            self.counters[r.reason] += 1
            return
        if pkt.type == MsgType.HELLO:
            self._hello(pkt, addr, now)
            return
        s = self._sessions.get(pkt.session)
        if pkt.type not in CLIENT_TYPES:
            self.counters["drop_malformed"] += 1
            if s is not None:
                self._error(addr, pkt, ErrorCode.BAD_TYPE, f"type {pkt.type} is not a client message")
            return
        if s is None:
            self.counters["drop_unknown_session"] += 1
            self._error(addr, pkt, ErrorCode.UNKNOWN_SESSION, "unknown session: send HELLO")
            return
        if pkt.seq <= s.last_seq:
            self.counters["drop_replayed"] += 1
            self._error(addr, pkt, ErrorCode.REPLAYED, f"sequence {pkt.seq} not above {s.last_seq}")
            return
        delay = now - pkt.t_ns
        age = delay - s.offset_ns
        if pkt.t_ns < s.last_t_ns or age > self._max_age_ns or age < -self._max_age_ns:
            self.counters["drop_stale"] += 1
            self._error(addr, pkt, ErrorCode.STALE, f"time stamp {age / 1e6:+.1f} ms off the session's clock"
                        if pkt.t_ns >= s.last_t_ns else "time stamp before the previous packet's")
            return
        s.last_seq, s.last_t_ns = pkt.seq, pkt.t_ns
        s.note_delay(delay, now, self._window_ns)
        self._sessions.move_to_end(s.id)
        if pkt.type == MsgType.COMMAND:
            self._command(pkt, s, addr, now)
        elif pkt.payload and pkt.type != MsgType.PING:  # the other requests have no payload
            self.counters["drop_malformed"] += 1
        elif pkt.type == MsgType.STATE_REQUEST:
            self._state(pkt, addr)
        elif pkt.type == MsgType.STATUS_REQUEST:
            self.counters["requests"] += 1
            self._reply(addr, MsgType.STATUS, pkt.session, pack_status(
                pkt.seq, self.counters, self._holding, self._controller is not None,
                (now - self._started_ns) / 1e9, self.config.watchdog_s, self.last_watchdog_delay_s))
        elif pkt.type == MsgType.PING:
            if len(pkt.payload) > MAX_PING:
                self.counters["drop_malformed"] += 1
                return
            self.counters["requests"] += 1
            self._reply(addr, MsgType.PONG, pkt.session, pack_pong(pkt.seq, pkt.payload))
        else:  # STOP, BYE
            self.counters["stops"] += 1
            if self._controller is not None and (pkt.type == MsgType.STOP or self._controller == s.id):
                self._stop_arm(f"{MsgType(pkt.type).name} from session {s.id:016x}")
            if pkt.type == MsgType.BYE:
                del self._sessions[s.id]
            self._reply(addr, MsgType.ACK, pkt.session, pack_ack(pkt.seq, ACK_STOPPED, self._q_prev))

    def _hello(self, pkt, addr, now: int) -> None:
        if pkt.session != 0 or len(pkt.payload) != NONCE_SIZE:
            self.counters["drop_malformed"] += 1
            return
        sid = int.from_bytes(os.urandom(8), "big") | 1
        self._sessions[sid] = _Session(sid, pkt.seq, pkt.t_ns, now - pkt.t_ns, now)
        while len(self._sessions) > self.config.max_sessions:
            oldest = next(s for s in self._sessions if s != self._controller)
            del self._sessions[oldest]
        self.counters["sessions"] += 1
        log.info("session %016x opened from %s", sid, addr)
        self._reply(addr, MsgType.HELLO_ACK, sid, pack_hello_ack(pkt.seq, pkt.payload, self.info,
                                                                 self.config.watchdog_s, self.config.max_age_s))

    def _command(self, pkt, s: _Session, addr, now: int) -> None:
        try:
            q = unpack_command(pkt.payload)
        except PayloadError as exc:
            self.counters["drop_malformed"] += 1
            self._error(addr, pkt, ErrorCode.BAD_COMMAND, str(exc))
            return
        if len(q) != self.info.n_joints:
            self.counters["drop_bad_command"] += 1
            self._error(addr, pkt, ErrorCode.BAD_COMMAND, f"{len(q)} joints, the arm has {self.info.n_joints}")
            return
        if not all_finite(q):
            self.counters["drop_nonfinite"] += 1
            self._error(addr, pkt, ErrorCode.NON_FINITE, "non-finite joint position")
            return
        if self._controller not in (None, s.id):
            self.counters["drop_busy"] += 1
            self._error(addr, pkt, ErrorCode.BUSY, "another session controls the arm")
            return
        flags = 0
        t_arm = self.arm.time()
        if self._controller is None:  # take control: limit from what the arm executes now
            try:
                self._q_prev = tuple(self.arm.read().q_cmd)
            except Exception as exc:  # noqa: BLE001 - a backend failure must not kill the agent
                self._backend_failed(addr, pkt, "read", exc)
                return
            self._allowance = (0.0,) * self.info.n_joints
            dt = self.info.dt
            flags |= ACK_RESUMED if self._holding else 0
        else:
            dt = max(t_arm - self._t_prev_arm, 0.0)
        lim = limit_command(self.info, q, self._q_prev, self._allowance, dt, self.config.max_age_s)
        try:
            self.arm.send(lim.q, (pkt.t_ns + s.offset_ns) / 1e9)
        except Exception as exc:  # noqa: BLE001
            self._backend_failed(addr, pkt, "send", exc)
            return
        if self._controller is None:
            log.info("session %016x controls the arm", s.id)
        self._controller, self._holding = s.id, False
        self._q_prev, self._allowance, self._t_prev_arm, self._last_cmd_ns = lim.q, lim.allowance, t_arm, now
        self.counters["accepted"] += 1
        if lim.clamped:
            self.counters["clamped"] += 1
            flags |= ACK_CLAMPED
        if lim.rate_limited:
            self.counters["rate_limited"] += 1
            flags |= ACK_RATE_LIMITED
        self._reply(addr, MsgType.ACK, pkt.session, pack_ack(pkt.seq, flags, lim.q))

    def _state(self, pkt, addr) -> None:
        try:
            state = self.arm.read()
        except Exception as exc:  # noqa: BLE001
            self._backend_failed(addr, pkt, "read", exc)
            return
        self.counters["requests"] += 1
        self._reply(addr, MsgType.STATE, pkt.session,
                    pack_state(pkt.seq, state, self._holding, self._controller is not None))

    # --- watchdog and stop --------------------------------------------------------

    def _check_watchdog(self, now: int) -> None:
        if self._controller is not None and now - self._last_cmd_ns >= self._watchdog_ns:
            self.last_watchdog_delay_s = (now - self._last_cmd_ns) / 1e9
            self.counters["watchdog_trips"] += 1
            self._stop_arm(f"watchdog: no valid command for {self.last_watchdog_delay_s * 1e3:.1f} ms")

    def _stop_arm(self, why: str) -> None:
        try:
            self.arm.stop()
        except Exception as exc:  # noqa: BLE001
            self.counters["backend_errors"] += 1
            log.error("arm stop failed: %s", exc)
        self._controller, self._holding = None, True
        log.warning("%s: holding %s", why, ", ".join(f"{v:.4f}" for v in self._q_prev))

    # --- replies ------------------------------------------------------------------

    def _backend_failed(self, addr, pkt, what: str, exc: Exception) -> None:
        self.counters["backend_errors"] += 1
        log.error("arm %s failed: %s", what, exc)
        self._error(addr, pkt, ErrorCode.BACKEND, f"arm {what} failed: {exc}")

    def _error(self, addr, pkt, code: ErrorCode, message: str) -> None:
        self._reply(addr, MsgType.ERROR, pkt.session, pack_error(pkt.seq, code, message))

    def _reply(self, addr, type_: MsgType, session: int, payload: bytes) -> None:
        self._reply_seq += 1
        data = self._codec.encode(type_, session, self._reply_seq, self._clock(), payload)
        try:
            self.sock.sendto(data, addr)
        except OSError as exc:  # the client went away: nothing to tell it
            log.debug("reply to %s failed: %s", addr, exc)
