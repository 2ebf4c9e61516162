"""``RosArm``: an arm on ROS 1 topics (rospy), as an :class:`~jaxsoft.bridge.arm.Arm`.

Commands go out on ``command_topic`` as

- ``std_msgs/Float64MultiArray`` (``data`` = the n joint positions [rad], in the arm
  file's joint order, empty ``layout``): what a ros_control
  ``position_controllers/JointGroupPositionController`` takes;
- or ``baxter_core_msgs/JointCommand`` (Baxter's SDK, ``/robot/limb/<side>/joint_command``):
  ``mode = 1`` (POSITION_MODE), ``command`` = the positions, ``names`` = the joint names
  (``left_s0 .. left_w2``). Debian does not package baxter_core_msgs: it must be on the
  robot computer's Python path (it is on a Baxter workstation).

Joint state comes from ``state_topic`` (``sensor_msgs/JointState``), matched by name
when the message has names (Baxter's ``/robot/joint_states`` carries both arms and the
head), by position otherwise; the optional ``tip_topic`` (``geometry_msgs/PoseStamped``,
in the arm's base frame, e.g. a calibrated Vive tracker) gives the tip pose.

rospy lives in the system Python (Debian: python3-rospy, python3-std-msgs,
python3-sensor-msgs), so this module uses only the standard library besides it.
"""

from __future__ import annotations

import sys
import threading
import time

from jaxsoft.bridge.arm import ArmInfo, JointState, checked_command
from jaxsoft.bridge.arm_file import ArmSpec
from jaxsoft.errors import ArmBackendError

BAXTER_POSITION_MODE = 1
ROS_PACKAGES = {"rospy": "python3-rospy", "std_msgs": "python3-std-msgs", "sensor_msgs": "python3-sensor-msgs",
                "geometry_msgs": "python3-geometry-msgs"}


def missing_ros_package() -> str | None:
    """The Debian package to install for the first ROS module this Python lacks, or None."""
    import importlib.util

    for module, package in ROS_PACKAGES.items():
        if importlib.util.find_spec(module) is None:
            return package
    return None


def quaternion_pose(p, q) -> tuple:
    """(4, 4) pose (4 tuples of 4) from a position (x, y, z) and a unit quaternion (x, y, z, w)."""
    x, y, z, w = q
    n = (x * x + y * y + z * z + w * w) ** 0.5 or 1.0
    x, y, z, w = x / n, y / n, z / n, w / n
    return ((1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w), float(p[0])),
            (2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w), float(p[1])),
            (2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y), float(p[2])),
            (0.0, 0.0, 0.0, 1.0))


class RosArm:
    """The arm of ``spec`` (an arm file with a ``[ros]`` table) on ROS 1.

    Starts a rospy node (``node_name``, anonymous) and waits up to ``state_timeout_s``
    for the first JointState: the agent needs to know where the arm is before it limits
    commands from there.
    """

    def __init__(self, spec: ArmSpec, *, node_name: str = "jaxsoft_agent", state_timeout_s: float = 10.0):
        if spec.ros is None:
            raise ArmBackendError(f"{spec.source}: the ros backend needs a [ros] table (command_topic, state_topic)")
        missing = missing_ros_package()
        if missing:
            raise ArmBackendError(f"the ros backend needs {missing} in this Python ({sys.executable}); Debian: "
                                  "apt-get install ros-core python3-rospy python3-std-msgs python3-sensor-msgs")
        import rospy
        from sensor_msgs.msg import JointState as JointStateMsg

        self._info: ArmInfo = spec.info
        self.topics = spec.ros
        if spec.ros.command_type == "std_msgs/Float64MultiArray":
            from std_msgs.msg import Float64MultiArray

            self._msg_type = Float64MultiArray
            self._message = lambda q: Float64MultiArray(data=list(q))
        else:
            try:
                from baxter_core_msgs.msg import JointCommand
            except ImportError:
                raise ArmBackendError(f"{spec.source}: command_type baxter_core_msgs/JointCommand needs the "
                                      "baxter_core_msgs package (Baxter's SDK) on this Python's path") from None
            names = list(spec.info.joint_names)
            self._msg_type = JointCommand
            self._message = lambda q: JointCommand(mode=BAXTER_POSITION_MODE, command=list(q), names=names)
        self._rospy = rospy
        self._state = None  # (t, q, dq)
        self._tip = None
        self._index = None  # (message names, indices of our joints)
        self._ready = threading.Event()
        rospy.init_node(node_name, anonymous=True, disable_signals=True)
        self._sub = rospy.Subscriber(spec.ros.state_topic, JointStateMsg, self._on_state, queue_size=10)
        self._tip_sub = None
        if spec.ros.tip_topic:
            from geometry_msgs.msg import PoseStamped

            self._tip_sub = rospy.Subscriber(spec.ros.tip_topic, PoseStamped, self._on_tip, queue_size=10)
        self._pub = rospy.Publisher(spec.ros.command_topic, self._msg_type, queue_size=10)
        if not self._ready.wait(state_timeout_s):
            self.close()
            raise ArmBackendError(f"no sensor_msgs/JointState with joints {', '.join(spec.info.joint_names)} on "
                                  f"{spec.ros.state_topic} within {state_timeout_s:g} s (is the arm's driver running, "
                                  f"ROS_MASTER_URI right?)")
        self._q_cmd = self._state[1]

    @property
    def info(self) -> ArmInfo:
        return self._info

    def _on_state(self, msg) -> None:
        names = tuple(msg.name)
        n = self._info.n_joints
        if names:
            if self._index is None or self._index[0] != names:
                where = {name: i for i, name in enumerate(names)}
                if not all(j in where for j in self._info.joint_names):
                    return  # not (all of) our joints: e.g. another arm's state on a shared topic
                self._index = (names, [where[j] for j in self._info.joint_names])
            idx = self._index[1]
        elif len(msg.position) == n:
            idx = range(n)
        else:
            return
        try:
            q = tuple(float(msg.position[i]) for i in idx)
            dq = tuple(float(msg.velocity[i]) for i in idx) if len(msg.velocity) == len(msg.position) else None
        except IndexError:
            return
        self._state = (time.monotonic(), q, dq)
        self._ready.set()

    def _on_tip(self, msg) -> None:
        p, o = msg.pose.position, msg.pose.orientation
        self._tip = quaternion_pose((p.x, p.y, p.z), (o.x, o.y, o.z, o.w))

    def send(self, q, t: float | None = None) -> None:
        q = checked_command(self._info, q)
        self._pub.publish(self._message(q))
        self._q_cmd = q

    def read(self) -> JointState:
        t, q, dq = self._state
        return JointState(t, q, self._q_cmd, dq, self._tip, None)

    def time(self) -> float:
        return time.monotonic()

    def stop(self) -> None:
        """Publish the last command once more: position controllers hold it."""
        self._pub.publish(self._message(self._q_cmd))

    def close(self) -> None:
        for s in (self._sub, self._tip_sub, getattr(self, "_pub", None)):
            if s is not None:
                s.unregister()
