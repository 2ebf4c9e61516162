"""The bridge's pieces without a network: the wire format, the command limits, the key,
the arm file, trajectory files, addresses, the standard-library-only rule, CLI errors."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxsoft.bridge.arm import ArmInfo, JointState, pose_rows
from jaxsoft.bridge.arm_file import load_arm_file
from jaxsoft.bridge.keys import ENV_KEY, load_key, write_new_key
from jaxsoft.bridge.protocol import (COUNTERS, HEADER, MAC_SIZE, MAGIC, MAX_DATAGRAM, VERSION, Codec, MsgType,
                                     PayloadError, Reject, pack_ack, pack_command, pack_hello_ack, pack_state,
                                     pack_status, parse_address, unpack_ack, unpack_command, unpack_hello_ack,
                                     unpack_state, unpack_status)
from jaxsoft.bridge.safety import limit_command
from jaxsoft.bridge.trajectory import read_trajectory_csv
from jaxsoft.errors import AgentKeyError, ConfigError, InputDataError

KEY = b"k" * 32
INFO = ArmInfo("arm", ("a", "b", "c"), (-1.0, -2.0, -0.5), (1.0, 2.0, 0.5), (1.0, 0.5, 2.0), 300.0, True, False)


# --- framing --------------------------------------------------------------------------

def test_codec_round_trip_and_every_rejection():
    codec = Codec(KEY)
    data = codec.encode(MsgType.COMMAND, 7, 42, 123456789, pack_command([0.5, -1.0, 2.0]))
    pkt = codec.decode(data)
    assert (pkt.type, pkt.session, pkt.seq, pkt.t_ns) == (MsgType.COMMAND, 7, 42, 123456789)
    assert unpack_command(pkt.payload) == (0.5, -1.0, 2.0)
    assert len(data) == 32 + 2 + 24 + MAC_SIZE

    def reason(raw):
        with pytest.raises(Reject) as e:
            codec.decode(raw)
        return e.value.reason

    assert reason(Codec(b"x" * 32).encode(MsgType.COMMAND, 7, 43, 1, b"")) == "drop_auth"
    flipped = bytearray(data)
    flipped[40] ^= 1  # one bit of the payload
    assert reason(bytes(flipped)) == "drop_auth"
    assert reason(data[:-1]) == "drop_malformed"  # length field no longer matches
    assert reason(data[:20]) == "drop_malformed"  # shorter than a header and a MAC
    assert reason(b"XX" + data[2:]) == "drop_malformed"
    head = HEADER.pack(MAGIC, VERSION + 1, MsgType.COMMAND, 0, 0, 7, 44, 1)
    assert reason(head + codec._digest(head)) == "drop_malformed"  # a future version
    head = HEADER.pack(MAGIC, VERSION, MsgType.COMMAND, 1, 0, 7, 44, 1)
    assert reason(head + codec._digest(head)) == "drop_malformed"  # reserved flags set, even signed
    big = HEADER.pack(MAGIC, VERSION, MsgType.COMMAND, 0, MAX_DATAGRAM, 7, 45, 1) + bytes(MAX_DATAGRAM)
    assert reason(big + codec._digest(big)) == "drop_oversized"
    with pytest.raises(ValueError):
        codec.encode(MsgType.COMMAND, 7, 46, 1, bytes(MAX_DATAGRAM))


def test_the_test_vector_of_protocol_md():
    from pathlib import Path

    import jaxsoft.bridge

    text = (Path(jaxsoft.bridge.__file__).parent / "PROTOCOL.md").read_text()
    block = text.split("### Test vector", 1)[1].split("```", 2)[1]
    data = bytes.fromhex("".join(block.split()))
    codec = Codec(b"example-key-0123456789")
    assert data == codec.encode(MsgType.COMMAND, 0x0123456789ABCDEF, 2, 1_000_000_000, pack_command([0.5, -0.25]))
    assert unpack_command(codec.decode(data).payload) == (0.5, -0.25)


def test_payloads_round_trip():
    ack = unpack_ack(pack_ack(9, 3, (0.1, 0.2, 0.3)))
    assert ack == (9, 3, (0.1, 0.2, 0.3))
    hello = unpack_hello_ack(pack_hello_ack(5, b"n" * 16, INFO, 0.1, 0.05))
    assert hello.info == INFO and hello.nonce == b"n" * 16 and (hello.watchdog_s, hello.max_age_s) == (0.1, 0.05)
    T, T2 = np.eye(4), np.eye(4)
    T[:3, 3], T2[:3, 3] = [1.0, 2.0, 3.0], [-1.0, 0.5, 0.25]
    T2[:2, :2] = [[0.0, -1.0], [1.0, 0.0]]
    for state in (JointState(1.5, (0.1, 0.2, 0.3), (0.0, 0.1, 0.2)),
                  JointState(2.0, (0.1, 0.2, 0.3), (0.0, 0.1, 0.2), (1.0, 2.0, 3.0), pose_rows(T), pose_rows(T2))):
        reply = unpack_state(pack_state(11, state, True, False))
        assert reply.state == state and reply.holding and not reply.controlled and reply.ref_seq == 11
    counters = {name: i for i, name in enumerate(COUNTERS)}
    status = unpack_status(pack_status(3, counters, False, True, 12.5, 0.1, math.nan))
    assert status.counters == counters and status.controlled and math.isnan(status.last_watchdog_delay_s)
    for bad in (pack_command([1.0])[:-1], b"\x00\x00", b"\x00\x21" + bytes(33 * 8)):
        with pytest.raises(PayloadError):
            unpack_command(bad)
    with pytest.raises(PayloadError):
        unpack_state(pack_state(1, JointState(0.0, (1.0,), (1.0,)), False, False)[:-3])


# --- limits ---------------------------------------------------------------------------

finite = st.floats(-10, 10, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(q=st.lists(finite, min_size=3, max_size=3), frac=st.lists(st.floats(0, 1), min_size=3, max_size=3),
       fill=st.lists(st.floats(0, 1), min_size=3, max_size=3), dt=st.floats(0, 0.2), burst=st.floats(0.001, 0.2))
def test_limit_command_properties(q, frac, fill, dt, burst):
    lo, hi, vmax = (np.asarray(v) for v in (INFO.q_min, INFO.q_max, INFO.dq_max))
    prev = lo + np.asarray(frac) * (hi - lo)  # the arm is within its limits
    allowance = np.asarray(fill) * vmax * burst
    out, clamped, rate_limited, left = limit_command(INFO, q, prev, allowance, dt, burst)
    out, q, left = np.asarray(out), np.asarray(q), np.asarray(left)
    a = np.minimum(allowance + vmax * dt, vmax * burst)  # the bucket after dt, never above its size
    assert np.all(out >= lo) and np.all(out <= hi)
    assert np.all(np.abs(out - prev) <= a + 1e-12)
    assert clamped == bool(np.any((q < lo) | (q > hi)))
    target = np.clip(q, lo, hi)
    # The closest command to the clamped target within each joint's allowance.
    np.testing.assert_array_equal(out, np.where(np.abs(target - prev) <= a, target, prev + np.sign(target - prev) * a))
    assert rate_limited == bool(np.any(out != target))
    np.testing.assert_allclose(left, a - np.abs(out - prev), atol=1e-12)
    assert np.all(left >= 0)


def test_limit_command_ramps_a_jump_and_passes_jitter():
    """A jump of 1 rad on a joint limited to 0.5 rad/s, commanded every 1/300 s, becomes a
    2 s ramp; a trajectory at 0.4 rad/s whose commands arrive in pairs (0 and 2/300 s
    apart: jitter within the 50 ms bucket) passes unchanged."""
    q, allowance, n = (0.0, 0.0, 0.0), (0.0,) * 3, 0
    while q[1] < 1.0:
        q, _, limited, allowance = limit_command(INFO, (0.0, 1.0, 0.0), q, allowance, 1 / 300, 0.05)
        n += 1
        assert limited or q[1] == 1.0
    assert n == 600
    limited_at = []
    for k in range(1, 901):
        dt = 1 / 300 if k <= 300 else (0.0 if k % 2 else 2 / 300)  # regular for 1 s, then in pairs
        target = (0.0, 1.0 - 0.4 * k / 300, 0.0)
        q, _, limited, allowance = limit_command(INFO, target, q, allowance, dt, 0.05)
        if limited:
            limited_at.append(k)
    assert not [k for k in limited_at if k > 300] and q[1] == pytest.approx(1.0 - 0.4 * 3)


# --- key ------------------------------------------------------------------------------

def test_key_from_file_or_environment_and_refusals(tmp_path):
    with pytest.raises(AgentKeyError, match="no key"):
        load_key(None, environ={})
    assert load_key(None, environ={ENV_KEY: "  an environment key, long enough \n"}) == b"an environment key, long enough"
    with pytest.raises(AgentKeyError, match="too short"):
        load_key(None, environ={ENV_KEY: "short"})
    path = write_new_key(tmp_path / "k")
    assert (path.stat().st_mode & 0o777) == 0o600 and len(load_key(path, environ={})) == 64
    with pytest.raises(AgentKeyError, match="exists already"):
        write_new_key(path)
    path.chmod(0o644)
    with pytest.raises(AgentKeyError, match="chmod 600"):
        load_key(path, environ={})
    with pytest.raises(AgentKeyError, match="cannot read"):
        load_key(tmp_path / "missing", environ={ENV_KEY: "the environment is not a fallback for a bad file"})


# --- arm file -------------------------------------------------------------------------

ARM = """name = "kaa"
joint_names = ["j1", "j2"]
q_min_deg = [-35, -45]
q_max_deg = [35, 45]
dq_max_deg_s = 30
rate_hz = 300
[ros]
command_topic = "/kaa/command"
state_topic = "/kaa/joint_states"
"""


def test_arm_file_and_its_errors(tmp_path):
    path = tmp_path / "arm.toml"
    path.write_text(ARM)
    spec = load_arm_file(path)
    assert spec.info.joint_names == ("j1", "j2") and spec.info.rate_hz == 300 and not spec.info.has_tip
    np.testing.assert_allclose(spec.info.q_max, np.radians([35, 45]))
    np.testing.assert_allclose(spec.info.dq_max, np.radians([30, 30]))
    assert spec.ros.command_type == "std_msgs/Float64MultiArray"
    for change, field in [("rate_hz = 300", "rate_hz = -1"), ("q_max_deg = [35, 45]", "q_max_deg = [35]"),
                          ("q_max_deg = [35, 45]", "q_max_deg = [-40, 45]"), ('"/kaa/command"', '"kaa/command"'),
                          ("rate_hz = 300", "rate_hz = 300\ncolour = 1"), ("dq_max_deg_s = 30", "dq_max_deg_s = 0"),
                          ('state_topic = "/kaa/joint_states"', 'command_type = "my_msgs/Thing"\nstate_topic = "/s"')]:
        path.write_text(ARM.replace(change, field))
        with pytest.raises(ConfigError, match=str(path)):
            load_arm_file(path)


# --- trajectories and addresses -------------------------------------------------------

def test_trajectory_csv_and_its_errors(tmp_path):
    path = tmp_path / "traj.csv"
    path.write_text("t,q1,q2\n1.0,0,0\n2.0,1,-1\n3.0,1,1\n")
    traj = read_trajectory_csv(path)
    np.testing.assert_array_equal(traj.t, [0, 1, 2])
    np.testing.assert_allclose(traj.sample(0.5), [0.5, -0.5])
    np.testing.assert_allclose(traj.sample(9.0), [1, 1])
    for text, match in [("0,0,0\n1,1\n", "row 2: expected 3 columns"), ("0,0,0\n1,x,0\n", "row 2, column 2"),
                        ("0,0,0\n1,nan,0\n", "non-finite"), ("0,0,0\n1,0,0\n1,0,0\n", "row 3: time 1"),
                        ("0,0,0\n", "at least 2 rows")]:
        path.write_text(text)
        with pytest.raises(InputDataError, match=match):
            read_trajectory_csv(path)
    with pytest.raises(InputDataError, match="no such file"):
        read_trajectory_csv(tmp_path / "none.csv")


def test_parse_address():
    assert parse_address("127.0.0.1:47300") == ("127.0.0.1", 47300)
    assert parse_address("[::1]:5") == ("::1", 5)
    assert parse_address("localhost", default_port=47300) == ("localhost", 47300)
    for bad in ("127.0.0.1", "host:port", ":5", "1.2.3.4:70000"):
        with pytest.raises(InputDataError, match="HOST:PORT"):
            parse_address(bad)


# --- the agent side runs without NumPy ------------------------------------------------

def test_agent_side_imports_only_the_standard_library():
    code = ("import sys\n"
            "import jaxsoft.bridge.agent, jaxsoft.bridge.client, jaxsoft.bridge.ros_arm, jaxsoft.bridge.arm_file\n"
            "import jaxsoft.bridge.pacing, jaxsoft.cli.agent\n"
            "heavy = sorted(m for m in sys.modules if m.split('.')[0] in ('numpy', 'jax', 'mujoco', 'pinocchio'))\n"
            "print(heavy)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


# --- command-line errors --------------------------------------------------------------

def _jaxsoft(capsys, *args) -> tuple:
    """Run the CLI in this process: (exit code, stderr)."""
    from jaxsoft.cli.main import main

    capsys.readouterr()
    rc = main(list(args))
    return rc, capsys.readouterr().err


def test_cli_user_errors_are_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv(ENV_KEY, raising=False)
    rc, err = _jaxsoft(capsys, "agent", "--arm", "kaa", "--backend", "sim")
    assert rc == 2 and "no key" in err and len(err.strip().splitlines()) == 1
    key = write_new_key(tmp_path / "k")
    rc, err = _jaxsoft(capsys, "agent", "--arm", "kaa", "--backend", "sim", "--key-file", str(key), "--bind", "nowhere")
    assert rc == 2 and "HOST:PORT" in err
    rc, err = _jaxsoft(capsys, "agent", "status", "127.0.0.1:9", "--key-file", str(key))
    assert rc == 2 and "no answer" in err and len(err.strip().splitlines()) == 1
    bad = tmp_path / "t.csv"
    bad.write_text("0,0\n1,zero\n")
    rc, err = _jaxsoft(capsys, "stream", str(bad), "--agent", "127.0.0.1:9", "--key-file", str(key))
    assert rc == 2 and "row 2, column 2" in err
