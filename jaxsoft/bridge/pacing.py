"""A fixed-rate clock for loops that stream commands (300 Hz to an arm).

Ticks are scheduled on the monotonic clock, so a slow iteration does not shift the ones
after it; an iteration later than a whole period is counted as an overrun and the
schedule restarts from now (it does not send a burst to catch up). Standard library only.
"""

from __future__ import annotations

import time


class Pacer:
    """``wait()`` returns at ``start + k / rate_hz`` for k = 1, 2, ...; ``idle(seconds)``
    (default ``time.sleep``) is called while waiting, e.g. to take in network replies."""

    def __init__(self, rate_hz: float, *, idle=None, clock=time.monotonic):
        if not rate_hz > 0:
            raise ValueError(f"rate must be positive, got {rate_hz!r}")
        self.period = 1.0 / rate_hz
        self._idle = idle or time.sleep
        self._clock = clock
        self.next = clock()
        self.ticks = 0
        self.overruns = 0

    def wait(self) -> float:
        """Wait for the next tick; returns its scheduled time (clock seconds)."""
        self.next += self.period
        while True:
            left = self.next - self._clock()
            if left <= 0:
                break
            self._idle(left)
        if -left > self.period:
            self.overruns += 1
            self.next = self._clock()
        self.ticks += 1
        return self.next


def use_realtime_priority(priority: int) -> None:
    """Run every thread of this process under SCHED_FIFO at ``priority`` (1-99), as a
    robot computer runs its control processes, so other load cannot delay a command by a
    scheduler time slice. Call it after start-up (JAX compiles must not run at real-time
    priority). Linux; needs root or CAP_SYS_NICE. Raises BridgeError otherwise."""
    import os

    from jaxsoft.errors import BridgeError

    if not hasattr(os, "sched_setscheduler") or not os.path.isdir("/proc/self/task"):
        raise BridgeError("real-time priority needs Linux (SCHED_FIFO)")
    if not 1 <= priority <= 99:
        raise BridgeError(f"real-time priority: expected 1 to 99, got {priority}")
    try:
        for tid in os.listdir("/proc/self/task"):
            os.sched_setscheduler(int(tid), os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        raise BridgeError("real-time priority needs root or CAP_SYS_NICE (e.g. setcap cap_sys_nice+ep on the "
                          "Python binary, or run the agent from a systemd unit with CPUSchedulingPolicy=fifo)") from None
    except ProcessLookupError:  # a thread that just ended
        pass
