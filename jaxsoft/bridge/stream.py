"""Play a joint trajectory to an :class:`~jaxsoft.bridge.arm.Arm` at the arm's rate."""

from __future__ import annotations

import math
import time
from typing import NamedTuple

from jaxsoft.bridge.arm import Arm
from jaxsoft.bridge.pacing import Pacer
from jaxsoft.bridge.trajectory import JointTrajectory
from jaxsoft.errors import InputDataError


class Played(NamedTuple):
    """commands: sent; duration_s: wall time of the stream; overruns: periods the loop was
    late by more than a period."""

    commands: int
    duration_s: float
    overruns: int


def play_trajectory(arm: Arm, trajectory: JointTrajectory, *, rate_hz: float | None = None, idle=None,
                    on_tick=None) -> Played:
    """Send ``trajectory`` sampled every ``1 / rate_hz`` s (the arm's rate by default),
    paced in real time (not on a lockstep arm), from t = 0 to its end inclusive.

    idle: called with a time to wait [s] between commands (default sleep); on_tick: called
    with (k, t) after each command (progress).
    """
    info = arm.info
    if trajectory.n_joints != info.n_joints:
        raise InputDataError(f"trajectory has {trajectory.n_joints} joints, {info.name} has {info.n_joints}")
    rate = info.rate_hz if rate_hz is None else float(rate_hz)
    n = int(math.floor(trajectory.duration_s * rate + 1e-9)) + 1
    pacer = None if info.lockstep else Pacer(rate, idle=idle)
    t_start = time.monotonic()
    for k in range(n):
        if pacer is not None:
            pacer.wait()
        arm.send(trajectory.sample(k / rate), time.monotonic())
        if on_tick is not None:
            on_tick(k, k / rate)
    return Played(n, time.monotonic() - t_start, 0 if pacer is None else pacer.overruns)
