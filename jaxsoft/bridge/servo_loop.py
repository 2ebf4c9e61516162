"""Close a task-space servo law (the hybrid servo of Algorithm 3, or any law with its
``start`` / ``update`` interface) over any :class:`~jaxsoft.bridge.arm.Arm`.

The arm's joint controller runs at the arm's rate (300 Hz) and the servo at its own
(20 Hz, thesis Fig. 3.6): every control period the loop sends the current joint command
(so the agent's watchdog sees a live stream), and every ``rate_hz / servo_rate_hz``
periods it reads the tip pose and joint estimates and lets the law move the command. On a
lockstep arm (a simulation run as fast as possible) it does not wait, so in-process and
through an agent the same seed gives the same run; otherwise a :class:`Pacer` keeps time.
"""

from __future__ import annotations

import math
import time
from typing import NamedTuple, Protocol

import numpy as np

from jaxsoft.bridge.arm import Arm, JointState
from jaxsoft.bridge.pacing import Pacer
from jaxsoft.errors import InputDataError


class ServoLaw(Protocol):
    """What the loop needs of a servo law (:class:`jaxsoft.control.servo.HybridServo`)."""

    def start(self, target, q_est, *, key) -> np.ndarray: ...

    def update(self, T_meas, q_est) -> np.ndarray: ...

    @property
    def phase(self) -> str: ...

    @property
    def done(self) -> bool: ...


class ServoSample(NamedTuple):
    """One servo tick: ``t`` [s] since the start on the arm's clock, the law's ``phase``,
    ``q_cmd`` (n,) the command it returned, ``state`` the reading it was given."""

    t: float
    phase: str
    q_cmd: np.ndarray
    state: JointState


class ServoRun(NamedTuple):
    samples: tuple  # of ServoSample
    overruns: int  # control periods the loop was late by more than a period (0 on lockstep arms)


def run_servo(arm: Arm, law: ServoLaw, target, *, key, duration_s: float, servo_rate_hz: float,
              servo: bool = True, on_sample=None, idle=None) -> ServoRun:
    """Servo ``arm`` to ``target`` for ``duration_s`` [s].

    Args:
        law: started here with the arm's joint estimates (IK on its nominal model).
        target: (4, 4) or (x, y, z[, rx, ry, rz]) in the arm's base frame.
        key: the law's random key (IK starts).
        servo: False keeps the first (IK) command: the thesis's baseline.
        on_sample: called with each :class:`ServoSample` (progress).
        idle: called with a time to wait [s] between control periods (default sleep;
            an :class:`~jaxsoft.bridge.client.AgentClient`'s ``poll``).
    """
    info = arm.info
    if not info.has_tip:
        raise InputDataError(f"servo on {info.name}: the arm reports no tip pose (a tracker) to servo on")
    ticks_per_servo = int(round(info.rate_hz / servo_rate_hz))
    if ticks_per_servo < 1 or abs(ticks_per_servo * servo_rate_hz - info.rate_hz) > 1e-6 * info.rate_hz:
        raise InputDataError(f"servo rate {servo_rate_hz:g} Hz must divide {info.name}'s control rate "
                             f"{info.rate_hz:g} Hz")
    state = arm.read()
    q_cmd = law.start(target, np.asarray(state.q), key=key)
    t0 = state.t
    pacer = None if info.lockstep else Pacer(info.rate_hz, idle=idle)
    samples = []
    for _ in range(int(math.ceil(duration_s * servo_rate_hz - 1e-9))):
        for _ in range(ticks_per_servo):
            if pacer is not None:
                pacer.wait()
            arm.send(q_cmd, time.monotonic())
        state = arm.read()
        if servo:
            q_cmd = law.update(np.asarray(state.T_tip), np.asarray(state.q))
        sample = ServoSample(state.t - t0, "ik-only" if not servo else law.phase, np.asarray(q_cmd), state)
        samples.append(sample)
        if on_sample is not None:
            on_sample(sample)
    return ServoRun(tuple(samples), 0 if pacer is None else pacer.overruns)
