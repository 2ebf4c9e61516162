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
