"""The limits every command passes on its way to an arm (applied in the agent).

A command is first clamped to the joint limits, then moved from the previous command by
no more than the joint's velocity allowance: a token bucket per joint that fills at
``dq_max`` [rad/s] of the arm's time and holds at most ``dq_max * burst_s``. Over any
stretch of T seconds a joint's command therefore moves at most ``dq_max * (T + burst_s)``
(a jump, a stale target or a wrong first command becomes a ramp at ``dq_max``), while
commands that arrive unevenly (network and scheduling jitter up to ``burst_s``) pass
unchanged as long as the trajectory itself is slower than ``dq_max`` (its unused
allowance fills the bucket). Non-finite commands
never get here: the agent refuses them. Standard library only.
"""

from __future__ import annotations

from typing import NamedTuple

from jaxsoft.bridge.arm import ArmInfo


class Limited(NamedTuple):
    """A command after the limits: ``q`` (n,) what the arm gets; ``clamped``: some joint
    was outside its limits; ``rate_limited``: some joint was slowed to ``dq_max``;
    ``allowance`` (n,) [rad]: what is left of each joint's velocity allowance."""

    q: tuple
    clamped: bool
    rate_limited: bool
    allowance: tuple


def _clip(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


def limit_command(info: ArmInfo, q, q_prev, allowance, dt: float, burst_s: float) -> Limited:
    """``q`` (n,) clamped to ``[q_min, q_max]``, then moved from ``q_prev`` (n,) by at most
    each joint's allowance (n,) [rad] after ``dt`` [s] >= 0 of refill at ``dq_max``,
    capped at ``dq_max * burst_s``. The result is within the limits whenever ``q_prev`` is.
    """
    clamped = rate_limited = False
    out, left = [], []
    for v, prev, a, lo, hi, vmax in zip(q, q_prev, allowance, info.q_min, info.q_max, info.dq_max):
        target = _clip(v, lo, hi)
        clamped |= target != v
        a = min(a + vmax * dt, vmax * burst_s)
        moved = _clip(target, prev - a, prev + a)
        rate_limited |= moved != target
        out.append(_clip(moved, lo, hi))
        left.append(max(a - abs(moved - prev), 0.0))
    return Limited(tuple(out), clamped, rate_limited, tuple(left))
