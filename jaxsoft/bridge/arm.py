"""The ``Arm`` interface: everything jaxsoft needs to drive one arm, simulated or real.

An arm takes joint position commands stamped with a time, reports its joint state (and a
tip pose where it has a tracker), and knows its joint limits, velocity limits and control
rate. The servo loop, the stream player and the multi-arm runner use only this interface,
so the same code drives the in-process simulation, an agent over the network, or ROS.

The types are plain tuples of floats (standard library only): the robot-side agent runs
under a system Python without NumPy. ``np.asarray(state.q)`` and
``np.asarray(state.T_tip)`` give (n,) and (4, 4) arrays.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Protocol, runtime_checkable

Vector = tuple  # tuple[float, ...]
Pose = tuple  # 4 rows of 4 floats: a homogeneous transform T_a_e (base -> tip)


class ArmInfo(NamedTuple):
    """What a caller needs to know before commanding an arm.

    name: the arm's name (a shipped robot, or the arm file's ``name``).
    joint_names: (n,) names, in command order.
    q_min, q_max: (n,) joint limits [rad] (or [m] for prismatic joints).
    dq_max: (n,) joint velocity limits [rad/s] the agent enforces on the command.
    rate_hz: the arm's control rate: commands are expected this often.
    has_tip: the arm reports a tip pose (a tracker) in ``JointState.T_tip``.
    lockstep: the arm advances one control tick per command (a simulation run as fast as
        possible); callers then do not wait between commands.
    """

    name: str
    joint_names: tuple
    q_min: Vector
    q_max: Vector
    dq_max: Vector
    rate_hz: float
    has_tip: bool = False
    lockstep: bool = False

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def dt(self) -> float:
        """One control period [s]."""
        return 1.0 / self.rate_hz


class JointState(NamedTuple):
    """One reading of an arm.

    t: the arm's clock at the reading [s] (simulated time for a simulation, the local
        monotonic clock for a real arm).
    q: (n,) measured (estimated) joint positions [rad].
    q_cmd: (n,) the command the arm is executing now, after the agent's limits.
    dq: (n,) joint velocities [rad/s] where the arm reports them, else None.
    T_tip: (4, 4) measured tip pose in the base frame (the tracker, noisy), else None.
    T_true: (4, 4) true tip pose, only from a simulation (for evaluation: a controller
        must not read it), else None.
    """

    t: float
    q: Vector
    q_cmd: Vector
    dq: Vector | None = None
    T_tip: Pose | None = None
    T_true: Pose | None = None


@runtime_checkable
class Arm(Protocol):
    """One arm. Backends: :class:`~jaxsoft.bridge.sim_arm.SimArm` (MuJoCo, in-process),
    :class:`~jaxsoft.bridge.client.AgentClient` (an agent over the network),
    :class:`~jaxsoft.bridge.ros_arm.RosArm` (ROS 1)."""

    @property
    def info(self) -> ArmInfo: ...

    def send(self, q, t: float | None = None) -> None:
        """Command joint positions ``q`` (n,) [rad], stamped ``t`` (the caller's
        ``time.monotonic()`` when it issued the command; now when None). Does not wait."""

    def read(self) -> JointState:
        """The latest joint state (and tip pose)."""

    def time(self) -> float:
        """The arm's clock [s]: the clock of ``JointState.t``; advances one control period
        per command on a lockstep arm."""

    def stop(self) -> None:
        """Hold the current command (the backend's safe stop)."""

    def close(self) -> None:
        """Stop and release the arm (threads, sockets, ROS topics)."""


def pose_rows(T) -> Pose:
    """A (4, 4) pose (NumPy array or nested sequence) as 4 tuples of 4 floats."""
    return tuple(tuple(float(v) for v in row) for row in T)


def pose_from_3x4(values) -> Pose:
    """The first three rows of a pose, 12 floats row-major, completed with ``0 0 0 1``."""
    v = [float(x) for x in values]
    return (tuple(v[0:4]), tuple(v[4:8]), tuple(v[8:12]), (0.0, 0.0, 0.0, 1.0))


def pose_3x4(T) -> list:
    """The first three rows of a (4, 4) pose as 12 floats, row-major (the wire layout)."""
    return [float(v) for row in list(T)[:3] for v in row]


def all_finite(values) -> bool:
    return all(math.isfinite(v) for v in values)


def checked_command(info: ArmInfo, q) -> tuple:
    """A joint command q (n,) [rad] as floats, checked against the arm's joint count:
    every backend's ``send`` refuses a wrong length or a non-finite position the same way."""
    from jaxsoft.errors import InputDataError

    q = tuple(float(v) for v in q)
    if len(q) != info.n_joints or not all_finite(q):
        raise InputDataError(f"command for {info.name}: expected {info.n_joints} finite joint positions, "
                             f"got {list(q)}")
    return q
