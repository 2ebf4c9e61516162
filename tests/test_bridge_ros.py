"""The agent's ROS 1 backend against a real roscore on a free loopback port (issue 16).

A stand-in for the arm's driver (a rospy node under the system Python) publishes
``sensor_msgs/JointState`` (with another joint mixed in, as Baxter's joint_states has) and a
tip ``geometry_msgs/PoseStamped``, and records the ``std_msgs/Float64MultiArray``
commands it receives. ``jaxsoft agent --backend ros`` (started from this environment, which
has no rospy, so it re-runs itself under the system Python) relays a client's commands:
the node must receive exactly what the client sent, in order, and the client must read back
the node's joint state and tip pose. Needs Debian's ros-core, python3-rospy,
python3-std-msgs and python3-sensor-msgs; without them this file skips, naming the package.
"""

from __future__ import annotations

import json
import os
import select
import shutil
import socket
import subprocess
import time

import numpy as np
import pytest

from jaxsoft.bridge.client import AgentClient
from processes import interrupt
from test_bridge import AgentProcess, agent_env

ROS_PYTHON = os.environ.get("JAXSOFT_ROS_PYTHON", "/usr/bin/python3")
APT = "apt-get install ros-core python3-rospy python3-std-msgs python3-sensor-msgs"


def _missing() -> str | None:
    if shutil.which("roscore") is None:
        return "ros-core (no roscore on PATH)"
    if not os.path.exists(ROS_PYTHON):
        return f"python3 (no {ROS_PYTHON}; set JAXSOFT_ROS_PYTHON)"
    probe = ("import importlib.util as u\n"
             "for m, p in [('rospy', 'python3-rospy'), ('std_msgs', 'python3-std-msgs'), "
             "('sensor_msgs', 'python3-sensor-msgs'), ('geometry_msgs', 'python3-geometry-msgs')]:\n"
             "    if u.find_spec(m) is None:\n        print(p); break\n")
    out = subprocess.run([ROS_PYTHON, "-c", probe], capture_output=True, text=True, timeout=60)
    return out.stdout.strip() or (None if out.returncode == 0 else "python3-rospy")


MISSING = _missing()
pytestmark = pytest.mark.skipif(MISSING is not None, reason=f"needs the Debian package {MISSING}: {APT}")

POSITIONS = [0.10, -0.20, 0.30, -0.15, 0.25, 0.05]
VELOCITIES = [0.01, 0.02, 0.03, 0.04, 0.05, 0.06]
TIP = ((0.7, -0.1, 0.4), (0.0, 0.0, 0.38268343236508984, 0.9238795325112867))  # 45 deg about z

FAKE_ARM = """
import json, sys, threading, time
import rospy
from std_msgs.msg import Float64MultiArray
from sensor_msgs.msg import JointState
from geometry_msgs.msg import PoseStamped
positions, velocities, (p, o) = json.loads(sys.argv[1])
rospy.init_node("fake_arm", anonymous=True, disable_signals=True)
sub = rospy.Subscriber("/test_arm/command", Float64MultiArray,
                       lambda m: print("cmd " + json.dumps(list(m.data)), flush=True), queue_size=1000)
pub = rospy.Publisher("/test_arm/joint_states", JointState, queue_size=10)
tip = rospy.Publisher("/test_arm/tip", PoseStamped, queue_size=10)
done = threading.Event()
threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
print("ready", flush=True)
connected = False
while not done.is_set():
    m = JointState(name=["head_pan"] + [f"j{i + 1}" for i in range(6)], position=[9.0] + positions,
                   velocity=[0.0] + velocities)
    m.header.stamp = rospy.Time.now()
    pub.publish(m)
    t = PoseStamped()
    t.pose.position.x, t.pose.position.y, t.pose.position.z = p
    t.pose.orientation.x, t.pose.orientation.y, t.pose.orientation.z, t.pose.orientation.w = o
    tip.publish(t)
    if not connected and sub.get_num_connections() > 0:
        connected = True
        print("connected", flush=True)
    time.sleep(0.02)
print("done", flush=True)
"""

ARM_FILE = """
name = "test_arm"
joint_names = ["j1", "j2", "j3", "j4", "j5", "j6"]
q_min_deg = [-90, -90, -90, -90, -90, -90]
q_max_deg = [90, 90, 90, 90, 90, 90]
dq_max_deg_s = 60
rate_hz = 100

[ros]
command_topic = "/test_arm/command"
command_type = "std_msgs/Float64MultiArray"
state_topic = "/test_arm/joint_states"
tip_topic = "/test_arm/tip"
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def ros_env(tmp_path_factory):
    """A private roscore on a free loopback port; the environment that points at it."""
    port = _free_port()
    logs = tmp_path_factory.mktemp("roslog")
    env = agent_env(ROS_MASTER_URI=f"http://127.0.0.1:{port}", ROS_HOSTNAME="127.0.0.1", ROS_LOG_DIR=str(logs),
                    ROS_HOME=str(logs))
    core = subprocess.Popen(["roscore", "-p", str(port)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            env=env, text=True)
    deadline = time.monotonic() + 60
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            break
        except OSError:
            if core.poll() is not None or time.monotonic() > deadline:
                core.kill()
                pytest.fail(f"roscore did not start: {core.stderr.read()[-2000:]}")
            time.sleep(0.1)
    yield env
    interrupt(core, 15)


def _expect(proc, word: str, timeout_s: float = 60) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if line.strip() == word:
            return
        if not line and proc.poll() is not None:
            break
    pytest.fail(f"fake arm node: no {word!r} ({proc.stderr.read()[-2000:] if proc.poll() is not None else ''})")


def _prime(client, node, timeout_s: float = 60) -> None:
    """Send the present positions every 0.1 s until the fake arm prints one."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        client.send(POSITIONS)
        client.poll(0.01)
        if select.select([node.stdout], [], [], 0.1)[0]:
            line = node.stdout.readline()
            if line.startswith("cmd "):
                return
    pytest.fail("no command reached the fake arm over ROS")


def test_ros_backend_publishes_commands_and_reads_joint_state(ros_env, tmp_path):
    key_file = tmp_path / "agent.key"
    key_file.write_text("ros-test-key-0123456789abcdef\n")
    key_file.chmod(0o600)
    arm_file = tmp_path / "test_arm.toml"
    arm_file.write_text(ARM_FILE)
    node = subprocess.Popen([ROS_PYTHON, "-c", FAKE_ARM, json.dumps([POSITIONS, VELOCITIES, TIP])], env=ros_env,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    agent = None
    try:
        _expect(node, "ready")
        # This test is about the ROS plumbing, not timing: a loaded CI machine may hold a
        # datagram past the default 50 ms age limit (tests/test_bridge.py tests that limit).
        agent = AgentProcess(["--arm", str(arm_file), "--backend", "ros", "--max-age-ms", "2000"], key_file,
                             env=ros_env)
        _expect(node, "connected")
        client = AgentClient(agent.address, key_file.read_text().strip().encode(), timeout_s=2.0)
        assert client.info.name == "test_arm" and client.info.rate_hz == 100 and client.info.has_tip
        state = client.read()
        np.testing.assert_array_equal(state.q, POSITIONS)  # matched by name past head_pan
        np.testing.assert_array_equal(state.dq, VELOCITIES)
        T = np.asarray(state.T_tip)
        np.testing.assert_allclose(T[:3, 3], TIP[0], atol=1e-12)
        c = np.cos(np.pi / 4)
        np.testing.assert_allclose(T[:3, :3], [[c, -c, 0], [c, c, 0], [0, 0, 1]], atol=1e-12)
        # Hold commands (the present positions) until one comes out at the arm: a ROS
        # publisher drops what it publishes before the TCPROS link to the subscriber is up,
        # which on a loaded machine can be after the subscriber already counts it.
        _prime(client, node)
        # 50 commands at 100 Hz, a slow ramp (within the 60 deg/s limit: sent as is).
        sent = [[v + 0.0002 * k * (j + 1) for j, v in enumerate(POSITIONS)] for k in range(1, 51)]
        for q in sent:
            client.send(q)
            client.poll(0.01)
        client.flush(0.5)
        assert client.stats.clamped == 0 and client.stats.rate_limited == 0
        assert client.stats.acked == client.stats.sent  # the hold commands and the 50
        client.close()  # BYE: the agent stops the arm (re-publishes the last command)
        time.sleep(0.3)
    finally:
        if agent is not None:
            agent.stop()
        out, err = node.communicate(input="", timeout=30)
    got = [json.loads(line[4:]) for line in out.splitlines() if line.startswith("cmd ")]
    # Every stop (the BYE at the end; the watchdog too, if this machine kept the client
    # from sending for 100 ms) re-publishes the last command: a repeat, nothing else.
    collapsed = [q for k, q in enumerate(got) if k == 0 or q != got[k - 1]]
    while collapsed and collapsed[0] == POSITIONS:  # the hold commands still in flight
        collapsed.pop(0)
    assert collapsed == sent, f"{len(got)} commands received"
    assert len(got) > len(sent) and got[-1] == sent[-1]
