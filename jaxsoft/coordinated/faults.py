"""Fault detection during a carry: what the runner checks every control period once the
object is attached, and which arm it blames.

The thesis saw Kaa's valves fail mid-trajectory and the board leave its path (Fig. 5.7);
with no force control nothing stopped the arms. Here every check that exceeds its
:class:`~jaxsoft.coordinated.settings.FaultLimits` is a :class:`FaultSignal`; any signal
stops every arm before the next command. Signals that belong to one arm (its tip off its
target, its joints off their command, its tip tracker disagreeing with the board's) name
it; the object's error and the squeeze belong to no arm, and then the arm whose tip is
furthest off its target (relative to the limit) is blamed.

Not all arm signals are equal evidence. Joints off their command and a tip off its target
say that this arm does not do what it is told. A tip tracker disagreeing with the board's
says only that the board turned or slipped in that gripper, and when one arm sags the board
turns in the grip of the *other* (the failing arm's tip goes along with the board): blamed
on the disagreement, a limp or stuck Kaa was reported as a Baxter fault. So the blame goes
to the largest "not following" signal when there is one; otherwise (a disagreement, the
object, the squeeze) to the arm whose tip is furthest off its target, the one that left
its path. (A grip that slips with both arms on their targets is then blamed on the arm with
the larger residual: the fault is still detected and every arm stopped.)
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from jaxsoft.geometry_np import orientation_error


class FaultSignal(NamedTuple):
    """One check over its limit: ``signal`` name, the ``arm`` it belongs to (None: the
    object), the measured ``value`` and the ``limit`` (SI units, degrees for ``*_deg``)."""

    signal: str
    arm: str | None
    value: float
    limit: float

    def text(self) -> str:
        unit = {"m": "m", "deg": "deg", "n": "N"}[self.signal.rsplit("_", 1)[-1]]
        who = f"{self.arm}: " if self.arm else ""
        return f"{who}{self.signal} {self.value:.3g} {unit} > {self.limit:.3g} {unit}"


class Fault(NamedTuple):
    """A detected fault: at period ``k`` (time ``t`` [s] on the runner's clock), blamed on
    ``arm``, for ``signals``; ``stop_s`` per arm: when its stop was issued, relative to the
    detection [s] (all within one control period when the runner works)."""

    k: int
    t: float
    arm: str
    signals: tuple
    stop_s: dict

    @property
    def reason(self) -> str:
        return "; ".join(s.text() for s in self.signals)

    def to_dict(self) -> dict:
        return {"k": self.k, "t": self.t, "arm": self.arm, "reason": self.reason,
                "signals": [s._asdict() for s in self.signals], "stop_s": dict(self.stop_s)}

    @classmethod
    def from_dict(cls, d: dict) -> "Fault":
        return cls(int(d["k"]), float(d["t"]), str(d["arm"]),
                   tuple(FaultSignal(s["signal"], s["arm"], float(s["value"]), float(s["limit"])) for s in d["signals"]),
                   {k: float(v) for k, v in d["stop_s"].items()})


def check(limits, names, *, T_w_o_des, T_w_o_meas, T_w_e_meas, T_w_e_des, T_o_e, q, q_cmd,
          internal_force=None) -> tuple:
    """Every check of one control period -> the signals over their limits (may be empty).

    T_w_o_des (4, 4), T_w_o_meas (4, 4) or None (no object tracker); T_w_e_meas,
    T_w_e_des, T_o_e: per arm (4, 4) (tip tracker and Eq. 5.1 target in the world, grasp);
    q, q_cmd: per arm (n,); internal_force: [N] or None where not sensed.
    """
    out = []

    def over(signal, arm, value, limit):
        if limit is not None and np.isfinite(value) and value > limit:
            out.append(FaultSignal(signal, arm, float(value), float(limit)))

    if T_w_o_meas is not None:
        over("object_pos_m", None, np.linalg.norm(T_w_o_meas[:3, 3] - T_w_o_des[:3, 3]), limits.object_pos_m)
        over("object_rot_deg", None, np.degrees(orientation_error(T_w_o_des[:3, :3], T_w_o_meas[:3, :3])),
             limits.object_rot_deg)
    for i, name in enumerate(names):
        over("tip_pos_m", name, np.linalg.norm(T_w_e_meas[i][:3, 3] - T_w_e_des[i][:3, 3]), limits.tip_pos_m)
        over("joint_deg", name, np.degrees(np.max(np.abs(np.asarray(q[i]) - np.asarray(q_cmd[i])))), limits.joint_deg)
        if T_w_o_meas is not None:
            T_grasp = T_w_o_meas @ T_o_e[i]
            over("disagreement_pos_m", name, np.linalg.norm(T_w_e_meas[i][:3, 3] - T_grasp[:3, 3]),
                 limits.disagreement_pos_m)
            over("disagreement_rot_deg", name,
                 np.degrees(orientation_error(T_grasp[:3, :3], T_w_e_meas[i][:3, :3])), limits.disagreement_rot_deg)
    if internal_force is not None:
        over("internal_force_n", None, internal_force, limits.internal_force_n)
    return tuple(out)


FOLLOWING = ("joint_deg", "tip_pos_m")  # an arm not following its own command (module docstring)


def blame(signals, names, T_w_e_meas, T_w_e_des, limits) -> str:
    """The arm a fault is blamed on: the largest "not following" signal (:data:`FOLLOWING`)
    relative to its limit; with none, the arm whose tip is furthest off its target
    (T_w_e_meas, T_w_e_des: per arm (4, 4), world frame)."""
    following = [s for s in signals if s.arm is not None and s.signal in FOLLOWING]
    if following:
        return max(following, key=lambda s: s.value / s.limit).arm
    err = [np.linalg.norm(T_w_e_meas[i][:3, 3] - T_w_e_des[i][:3, 3]) for i in range(len(names))]
    return names[int(np.argmax(err))]


__all__ = ["FOLLOWING", "Fault", "FaultSignal", "blame", "check"]
