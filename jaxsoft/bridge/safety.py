"""The limits every command passes on its way to an arm (applied in the agent).

A command is first clamped to the joint limits, then moved from the previous command by
at most ``dq_max * dt`` per joint (a velocity limit on the command, so a jump, a stale
target or a wrong first command becomes a ramp), where ``dt`` is the arm's time since the
previous command, capped at ``max_dt`` (the watchdog period: a client that pauses longer
has been stopped anyway). Non-finite commands never get here: the agent refuses them.
Standard library only.
"""

from __future__ import annotations

from typing import NamedTuple

from jaxsoft.bridge.arm import ArmInfo


class Limited(NamedTuple):
    """A command after the limits: ``q`` (n,) what the arm gets; ``clamped``: some joint
    was outside its limits; ``rate_limited``: some joint was slowed to ``dq_max``."""

    q: tuple
    clamped: bool
    rate_limited: bool


def _clip(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


def limit_command(info: ArmInfo, q, q_prev, dt: float) -> Limited:
    """``q`` (n,) clamped to ``[q_min, q_max]``, then within ``dq_max * dt`` of ``q_prev`` (n,).

    ``dt`` [s] >= 0. The result is within the limits whenever ``q_prev`` is.
    """
    clamped = rate_limited = False
    out = []
    for v, prev, lo, hi, vmax in zip(q, q_prev, info.q_min, info.q_max, info.dq_max):
        target = _clip(v, lo, hi)
        clamped |= target != v
        step = vmax * dt
        moved = _clip(target, prev - step, prev + step)
        rate_limited |= moved != target
        out.append(_clip(moved, lo, hi))
    return Limited(tuple(out), clamped, rate_limited)
