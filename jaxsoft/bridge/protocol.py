"""The agent wire protocol, version 1 (specified in ``PROTOCOL.md`` next to this file).

UDP datagrams: a 32-byte header, a payload of at most ``MAX_PAYLOAD`` bytes, and an
HMAC-SHA256 over header and payload. Big-endian (network order) integers, IEEE 754
binary64 floats, SI units (rad, m, s). This module only packs and parses; the rules on
sessions, sequence numbers, time stamps and limits live in :mod:`jaxsoft.bridge.agent`.
Standard library only.
"""

from __future__ import annotations

import hashlib
import hmac
import struct
from enum import IntEnum
from typing import NamedTuple

from jaxsoft.bridge.arm import ArmInfo, JointState, pose_3x4, pose_from_3x4

MAGIC = b"JS"
VERSION = 1
HEADER = struct.Struct("!2sBBHHQQq")  # magic, version, type, flags, length, session, seq, t_ns
HEADER_SIZE = HEADER.size  # 32
MAC_SIZE = 32
MAX_PAYLOAD = 1024
MAX_DATAGRAM = HEADER_SIZE + MAX_PAYLOAD + MAC_SIZE  # 1088
MAX_JOINTS = 32
NONCE_SIZE = 16
MAX_PING = 64


class MsgType(IntEnum):
    HELLO = 1  # client -> agent: open a session
    HELLO_ACK = 2  # agent -> client: the session and the arm's description
    COMMAND = 3  # client -> agent: joint positions
    ACK = 4  # agent -> client: a command (or STOP / BYE) applied
    STATE_REQUEST = 5
    STATE = 6
    STATUS_REQUEST = 7
    STATUS = 8
    PING = 9
    PONG = 10
    STOP = 11  # client -> agent: hold now and give up control
    ERROR = 12  # agent -> client: an authenticated packet was refused
    BYE = 13  # client -> agent: close the session


CLIENT_TYPES = frozenset({MsgType.HELLO, MsgType.COMMAND, MsgType.STATE_REQUEST, MsgType.STATUS_REQUEST,
                          MsgType.PING, MsgType.STOP, MsgType.BYE})
AGENT_TYPES = frozenset({MsgType.HELLO_ACK, MsgType.ACK, MsgType.STATE, MsgType.STATUS, MsgType.PONG,
                         MsgType.ERROR})


class ErrorCode(IntEnum):
    UNKNOWN_SESSION = 1  # no such session (the agent restarted, or the session was evicted): HELLO again
    REPLAYED = 2  # sequence number not above the session's last
    STALE = 3  # time stamp too old, too far ahead, or before the previous packet's
    NON_FINITE = 4  # NaN or inf in a command
    BAD_COMMAND = 5  # wrong joint count or payload layout
    BUSY = 6  # another session controls the arm
    BACKEND = 7  # the arm backend failed to take the command
    BAD_TYPE = 8  # not a client message type


# Status counters, in wire order (new counters are only ever appended).
COUNTERS = (
    "rx_packets",  # every datagram received
    "accepted",  # commands passed to the arm
    "drop_oversized",  # datagram longer than MAX_DATAGRAM
    "drop_malformed",  # too short, bad magic/version/length/flags/type, bad payload layout
    "drop_auth",  # HMAC mismatch
    "drop_unknown_session",
    "drop_replayed",  # sequence number not increasing
    "drop_stale",  # time stamp too old, in the future, or going backwards
    "drop_nonfinite",  # NaN / inf in a command
    "drop_bad_command",  # authenticated command with the wrong joint count
    "drop_busy",  # command from a session that does not hold control
    "clamped",  # accepted commands with a joint clamped to its limits
    "rate_limited",  # accepted commands slowed to the velocity limit
    "watchdog_trips",  # no valid command for watchdog_s: the arm was stopped
    "stops",  # STOP / BYE messages (the arm stops if someone controlled it)
    "sessions",  # HELLOs answered
    "backend_errors",  # the backend raised on send / stop / read
    "requests",  # STATE, STATUS and PING answered
)

# ACK flags
ACK_CLAMPED, ACK_RATE_LIMITED, ACK_RESUMED, ACK_STOPPED = 1, 2, 4, 8
# STATE flags
STATE_DQ, STATE_TIP, STATE_TRUE, STATE_HOLDING, STATE_CONTROLLED = 1, 2, 4, 8, 16
# STATUS flags
STATUS_HOLDING, STATUS_CONTROLLED = 1, 2
# HELLO_ACK flags
INFO_TIP, INFO_LOCKSTEP = 1, 2


class Packet(NamedTuple):
    type: int
    session: int
    seq: int
    t_ns: int
    payload: bytes


class Reject(Exception):
    """A datagram that fails framing or authentication; ``reason`` is its counter."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


class PayloadError(ValueError):
    """An authenticated packet whose payload does not have the layout of its type."""


class Codec:
    """Frames and authenticates datagrams with one shared key."""

    def __init__(self, key: bytes):
        self._mac = hmac.new(key, digestmod=hashlib.sha256)

    def _digest(self, data) -> bytes:
        m = self._mac.copy()
        m.update(data)
        return m.digest()

    def encode(self, type_: int, session: int, seq: int, t_ns: int, payload: bytes = b"") -> bytes:
        if len(payload) > MAX_PAYLOAD:
            raise ValueError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
        head = HEADER.pack(MAGIC, VERSION, int(type_), 0, len(payload), session, seq, t_ns)
        body = head + payload
        return body + self._digest(body)

    def decode(self, data: bytes) -> Packet:
        """The packet in ``data``, or :class:`Reject` (oversized, malformed, auth)."""
        n = len(data)
        if n > MAX_DATAGRAM:
            raise Reject("drop_oversized")
        if n < HEADER_SIZE + MAC_SIZE:
            raise Reject("drop_malformed")
        magic, version, type_, flags, length, session, seq, t_ns = HEADER.unpack_from(data)
        if magic != MAGIC or version != VERSION or length != n - HEADER_SIZE - MAC_SIZE:
            raise Reject("drop_malformed")
        view = memoryview(data)
        if not hmac.compare_digest(self._digest(view[:-MAC_SIZE]), view[-MAC_SIZE:]):
            raise Reject("drop_auth")
        if flags != 0:
            raise Reject("drop_malformed")
        return Packet(type_, session, seq, t_ns, bytes(view[HEADER_SIZE:-MAC_SIZE]))


# --- payloads -------------------------------------------------------------------------

def _doubles(count: int) -> struct.Struct:
    return _DOUBLES[count]


_DOUBLES = [struct.Struct(f"!{k}d") for k in range(3 * MAX_JOINTS + 1)]
_U16 = struct.Struct("!H")
_U64 = struct.Struct("!Q")
_HELLO_ACK = struct.Struct(f"!Q{NONCE_SIZE}sHBBddd")
_ACK = struct.Struct("!QBBH")
_STATE = struct.Struct("!QBBHd")
_STATUS = struct.Struct("!QBBHddd")
_ERROR = struct.Struct("!QHH")


def pack_command(q) -> bytes:
    q = [float(v) for v in q]
    if not 1 <= len(q) <= MAX_JOINTS:
        raise ValueError(f"a command has 1 to {MAX_JOINTS} joints, got {len(q)}")
    return _U16.pack(len(q)) + _doubles(len(q)).pack(*q)


def unpack_command(payload: bytes) -> tuple:
    if len(payload) < 2:
        raise PayloadError("command shorter than its joint count")
    (n,) = _U16.unpack_from(payload)
    if not 1 <= n <= MAX_JOINTS or len(payload) != 2 + 8 * n:
        raise PayloadError(f"command of {len(payload)} bytes does not hold {n} joints")
    return _doubles(n).unpack_from(payload, 2)


class HelloAck(NamedTuple):
    ref_seq: int
    nonce: bytes
    info: ArmInfo
    watchdog_s: float
    max_age_s: float


def pack_hello_ack(ref_seq: int, nonce: bytes, info: ArmInfo, watchdog_s: float, max_age_s: float) -> bytes:
    n = info.n_joints
    flags = (INFO_TIP if info.has_tip else 0) | (INFO_LOCKSTEP if info.lockstep else 0)
    text = "\n".join((info.name, *info.joint_names)).encode()
    return (_HELLO_ACK.pack(ref_seq, nonce, n, flags, 0, float(info.rate_hz), watchdog_s, max_age_s)
            + _doubles(3 * n).pack(*info.q_min, *info.q_max, *info.dq_max) + _U16.pack(len(text)) + text)


def unpack_hello_ack(payload: bytes) -> HelloAck:
    try:
        ref_seq, nonce, n, flags, _, rate, watchdog_s, max_age_s = _HELLO_ACK.unpack_from(payload)
        if not 1 <= n <= MAX_JOINTS:
            raise PayloadError(f"hello ack with {n} joints")
        off = _HELLO_ACK.size
        lims = _doubles(3 * n).unpack_from(payload, off)
        off += 24 * n
        (length,) = _U16.unpack_from(payload, off)
        if len(payload) != off + 2 + length:
            raise PayloadError("hello ack length mismatch")
        names = payload[off + 2:].decode().split("\n")
    except (struct.error, UnicodeDecodeError) as exc:
        raise PayloadError(f"hello ack: {exc}") from None
    if len(names) != n + 1:
        raise PayloadError("hello ack: joint names do not match the joint count")
    info = ArmInfo(names[0], tuple(names[1:]), lims[:n], lims[n:2 * n], lims[2 * n:], rate,
                   bool(flags & INFO_TIP), bool(flags & INFO_LOCKSTEP))
    return HelloAck(ref_seq, nonce, info, watchdog_s, max_age_s)


class Ack(NamedTuple):
    ref_seq: int
    flags: int
    q: tuple  # what the arm got


def pack_ack(ref_seq: int, flags: int, q) -> bytes:
    q = tuple(q)
    return _ACK.pack(ref_seq, flags, 0, len(q)) + _doubles(len(q)).pack(*q)


def unpack_ack(payload: bytes) -> Ack:
    try:
        ref_seq, flags, _, n = _ACK.unpack_from(payload)
        if n > MAX_JOINTS or len(payload) != _ACK.size + 8 * n:
            raise PayloadError("ack length mismatch")
        return Ack(ref_seq, flags, _doubles(n).unpack_from(payload, _ACK.size))
    except struct.error as exc:
        raise PayloadError(f"ack: {exc}") from None


def pack_state(ref_seq: int, state: JointState, holding: bool, controlled: bool) -> bytes:
    n = len(state.q)
    flags = ((STATE_DQ if state.dq is not None else 0) | (STATE_TIP if state.T_tip is not None else 0)
             | (STATE_TRUE if state.T_true is not None else 0) | (STATE_HOLDING if holding else 0)
             | (STATE_CONTROLLED if controlled else 0))
    values = [*state.q, *state.q_cmd]
    if state.dq is not None:
        values += state.dq
    for T in (state.T_tip, state.T_true):
        if T is not None:
            values += pose_3x4(T)
    return _STATE.pack(ref_seq, flags, 0, n, float(state.t)) + struct.pack(f"!{len(values)}d", *values)


class StateReply(NamedTuple):
    ref_seq: int
    state: JointState
    holding: bool
    controlled: bool


def _unpack_tail(payload: bytes, head: struct.Struct, count: int, code: str, what: str) -> tuple:
    """The ``count`` 8-byte values (struct ``code``: d or Q) that follow ``head`` and end the
    payload; a payload of any other length is refused (``what`` names the message)."""
    if len(payload) != head.size + 8 * count:
        raise PayloadError(f"{what} length mismatch")
    return struct.unpack_from(f"!{count}{code}", payload, head.size)


def unpack_state(payload: bytes) -> StateReply:
    try:
        ref_seq, flags, _, n, t = _STATE.unpack_from(payload)
        count = 2 * n + (n if flags & STATE_DQ else 0) + 12 * (bool(flags & STATE_TIP) + bool(flags & STATE_TRUE))
        if n > MAX_JOINTS:
            raise PayloadError("state length mismatch")
        v = _unpack_tail(payload, _STATE, count, "d", "state")
    except struct.error as exc:
        raise PayloadError(f"state: {exc}") from None
    q, q_cmd, off = v[:n], v[n:2 * n], 2 * n
    dq = T_tip = T_true = None
    if flags & STATE_DQ:
        dq, off = v[off:off + n], off + n
    if flags & STATE_TIP:
        T_tip, off = pose_from_3x4(v[off:off + 12]), off + 12
    if flags & STATE_TRUE:
        T_true = pose_from_3x4(v[off:off + 12])
    return StateReply(ref_seq, JointState(t, q, q_cmd, dq, T_tip, T_true), bool(flags & STATE_HOLDING),
                      bool(flags & STATE_CONTROLLED))


class Status(NamedTuple):
    """The agent's counters (name -> count, in :data:`COUNTERS` order) and state."""

    ref_seq: int
    counters: dict
    holding: bool
    controlled: bool
    uptime_s: float
    watchdog_s: float
    last_watchdog_delay_s: float  # NaN until the watchdog first trips


def pack_status(ref_seq: int, counters, holding: bool, controlled: bool, uptime_s: float, watchdog_s: float,
                last_delay_s: float) -> bytes:
    values = [int(counters[name]) for name in COUNTERS]
    flags = (STATUS_HOLDING if holding else 0) | (STATUS_CONTROLLED if controlled else 0)
    return (_STATUS.pack(ref_seq, flags, 0, len(values), uptime_s, watchdog_s, last_delay_s)
            + struct.pack(f"!{len(values)}Q", *values))


def unpack_status(payload: bytes) -> Status:
    try:
        ref_seq, flags, _, count, uptime, watchdog_s, delay = _STATUS.unpack_from(payload)
        values = _unpack_tail(payload, _STATUS, count, "Q", "status")
    except struct.error as exc:
        raise PayloadError(f"status: {exc}") from None
    # An agent may send more counters than this client knows: keep them by position.
    counters = {COUNTERS[i] if i < len(COUNTERS) else f"counter_{i}": v for i, v in enumerate(values)}
    return Status(ref_seq, counters, bool(flags & STATUS_HOLDING), bool(flags & STATUS_CONTROLLED), uptime,
                  watchdog_s, delay)


class ErrorReply(NamedTuple):
    ref_seq: int
    code: int
    message: str


def pack_error(ref_seq: int, code: int, message: str) -> bytes:
    text = message.encode()[:512]
    return _ERROR.pack(ref_seq, int(code), len(text)) + text


def unpack_error(payload: bytes) -> ErrorReply:
    try:
        ref_seq, code, length = _ERROR.unpack_from(payload)
        if len(payload) != _ERROR.size + length:
            raise PayloadError("error length mismatch")
        return ErrorReply(ref_seq, code, payload[_ERROR.size:].decode(errors="replace"))
    except struct.error as exc:
        raise PayloadError(f"error: {exc}") from None


def pack_pong(ref_seq: int, data: bytes) -> bytes:
    return _U64.pack(ref_seq) + data


def unpack_ref(payload: bytes) -> int:
    """The ``ref_seq`` every agent reply starts with."""
    if len(payload) < 8:
        raise PayloadError("reply shorter than its ref_seq")
    return _U64.unpack_from(payload)[0]


# --- addresses ------------------------------------------------------------------------

DEFAULT_PORT = 47300


def parse_address(text: str, what: str = "address", default_port: int | None = None) -> tuple:
    """``"HOST:PORT"`` (``"[::1]:PORT"`` for IPv6; the port may be left out when
    ``default_port`` is given) -> ``(host, port)``. Raises InputDataError."""
    from jaxsoft.errors import InputDataError

    text = text.strip()
    if text.startswith("["):  # [IPv6]:PORT
        host, _, rest = text[1:].partition("]")
        port = rest[1:] if rest.startswith(":") else rest
    elif text.count(":") == 1:
        host, port = text.split(":")
    else:  # a host alone (or a bare IPv6 address)
        host, port = text, ""
    if not port and default_port is not None:
        port = str(default_port)
    if not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise InputDataError(f"{what}: expected HOST:PORT (e.g. 127.0.0.1:{DEFAULT_PORT}), got {text!r}")
    return host, int(port)
