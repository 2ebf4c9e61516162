"""The result of a carry: a frozen dataclass, its ``carry.json`` and a summary.

``DIR/carry.json`` has these stable keys::

    task, backend, seed, settings, scene, placement_source, warnings,
    arms [{name, robot, controller, T_w_a, T_o_e, path_check, q, q_cmd, tip, tip_true,
           stamp, force, torque, peak_force_n, peak_torque_nm}],
    t, phase, s, object {desired, measured, true}, internal_force_n, send_spread_s,
    fault (null or {k, t, arm, reason, signals, stop_s}), timings, metrics

Series have one row per control period run; a pose series is ``{"p": (K, 3) positions
[m], "r": (K, 3) rotation vectors [rad]}`` in the world; absent series are null.
``metrics`` is derived (:meth:`CarryResult.metrics`) and recomputed on reading.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jaxsoft.coordinated.faults import Fault
from jaxsoft.coordinated.plan import PHASES
from jaxsoft.errors import InputDataError
from jaxsoft.geometry_np import orientation_error, so3_exp, so3_log

REQUIRED_KEYS = ("task", "arms", "t", "phase", "object", "settings", "timings")


@dataclass(frozen=True)
class ArmRecord:
    """One arm through the carry (K control periods run).

    T_w_a, T_o_e (4, 4): placed base and grasp; path_check: the planner's check (dict);
    q, q_cmd: (K, n); tip: (K, 4, 4) tip tracker (world); tip_true: (K, 4, 4) or None;
    stamp: (K,) time stamp of each period's first command [s] (NaN where none was sent);
    force, torque: (K, 3) on the object at this gripper or None; peak_force_n,
    peak_torque_nm: the largest magnitude while the object moves and is held at the end
    (simulation) or None; attach_peak_force_n: the largest while the object is attached
    and the arms settle (the mismatch between the tips preloads the grippers).
    """

    name: str
    robot: str
    controller: str
    T_w_a: np.ndarray
    T_o_e: np.ndarray
    path_check: dict
    q: np.ndarray
    q_cmd: np.ndarray
    tip: np.ndarray
    tip_true: np.ndarray | None
    stamp: np.ndarray
    force: np.ndarray | None
    torque: np.ndarray | None
    peak_force_n: float | None
    peak_torque_nm: float | None
    attach_peak_force_n: float | None = None


@dataclass(frozen=True)
class CarryResult:
    """A whole carry: K control periods at times ``t`` (K,), their ``phase`` (K,) (index
    into PHASES) and path parameter ``s`` (K,); the object's desired, measured and true
    poses (K, 4, 4; measured or true may be None); every arm's :class:`ArmRecord`;
    ``internal_force_n`` (K,) or None; ``send_spread_s`` (K,): within each tick, how long
    the commands to all arms took to go out; ``fault``: a
    :class:`~jaxsoft.coordinated.faults.Fault` or None."""

    task: str
    backend: str
    seed: int
    settings: dict
    scene: dict
    placement_source: str
    warnings: tuple
    arms: tuple
    t: np.ndarray
    phase: np.ndarray
    s: np.ndarray
    object_desired: np.ndarray
    object_measured: np.ndarray | None
    object_true: np.ndarray | None
    internal_force_n: np.ndarray | None
    send_spread_s: np.ndarray
    fault: Fault | None
    timings: dict

    @property
    def names(self) -> tuple:
        return tuple(a.name for a in self.arms)

    def arm(self, name: str) -> ArmRecord:
        for a in self.arms:
            if a.name == name:
                return a
        raise KeyError(f"no arm {name!r}; the carry has {', '.join(self.names)}")

    def mask(self, phase: str) -> np.ndarray:
        return self.phase == PHASES.index(phase)

    def object_errors(self, source: str = "auto"):
        """(position error [m] (K,), orientation error [deg] (K,)) of the object against its
        desired pose, from the ``true`` pose (simulation), the ``measured`` tracker, or
        ``auto``: true where known, else measured. None when neither was recorded."""
        T = {"true": self.object_true, "measured": self.object_measured}.get(source)
        if source == "auto":
            T = self.object_true if self.object_true is not None else self.object_measured
        if T is None:
            return None
        D = self.object_desired[: len(T)]
        return (np.linalg.norm(T[:, :3, 3] - D[:, :3, 3], axis=-1),
                np.degrees(orientation_error(D[:, :3, :3], T[:, :3, :3])))

    def metrics(self) -> dict:
        """Maxima over the stream (the object's trajectory) and the hold, final errors, peak
        forces, the command stamps' agreement, the fault and the timings."""
        out = {"completed": self.fault is None and len(self.t) > 0 and int(self.phase[-1]) == PHASES.index("hold")}
        err = self.object_errors()
        if err is not None:
            pe, re = err
            for ph in ("stream", "hold"):
                m = self.mask(ph)[: len(pe)]
                out[f"{ph}_max_pos_m"] = float(pe[m].max()) if m.any() else None
                out[f"{ph}_max_rot_deg"] = float(re[m].max()) if m.any() else None
            out["final_pos_m"], out["final_rot_deg"] = float(pe[-1]), float(re[-1])
            out["object_source"] = "true" if self.object_true is not None else "measured"
        stamps = np.stack([a.stamp for a in self.arms])
        ok = np.all(np.isfinite(stamps), axis=0)
        out["stamp_spread_max_s"] = float(np.max(stamps[:, ok].max(0) - stamps[:, ok].min(0))) if ok.any() else None
        out["send_spread_max_s"] = float(np.max(self.send_spread_s)) if len(self.send_spread_s) else None
        out["peak_force_n"] = {a.name: a.peak_force_n for a in self.arms}
        out["peak_torque_nm"] = {a.name: a.peak_torque_nm for a in self.arms}
        out["attach_peak_force_n"] = {a.name: a.attach_peak_force_n for a in self.arms}
        if self.internal_force_n is not None:
            m = self.phase[: len(self.internal_force_n)] >= PHASES.index("stream")
            out["internal_force_max_n"] = float(self.internal_force_n[m].max()) if m.any() else None
        out["fault"] = None if self.fault is None else self.fault.to_dict()
        return out

    def to_dict(self) -> dict:
        return {
            "task": self.task, "backend": self.backend, "seed": self.seed, "settings": self.settings,
            "scene": self.scene, "placement_source": self.placement_source, "warnings": list(self.warnings),
            "arms": [{"name": a.name, "robot": a.robot, "controller": a.controller, "T_w_a": _mat(a.T_w_a),
                      "T_o_e": _mat(a.T_o_e), "path_check": a.path_check, "q": _rows(a.q), "q_cmd": _rows(a.q_cmd),
                      "tip": _poses(a.tip), "tip_true": _poses(a.tip_true), "stamp": _rows(a.stamp, 9),
                      "force": _rows(a.force), "torque": _rows(a.torque), "peak_force_n": a.peak_force_n,
                      "peak_torque_nm": a.peak_torque_nm, "attach_peak_force_n": a.attach_peak_force_n}
                     for a in self.arms],
            "t": _rows(self.t), "phase": [int(p) for p in self.phase], "phases": list(PHASES), "s": _rows(self.s),
            "object": {"desired": _poses(self.object_desired), "measured": _poses(self.object_measured),
                       "true": _poses(self.object_true)},
            "internal_force_n": _rows(self.internal_force_n), "send_spread_s": _rows(self.send_spread_s, 9),
            "fault": None if self.fault is None else self.fault.to_dict(),
            "timings": {k: float(v) for k, v in self.timings.items()},
            "metrics": self.metrics(),
        }

    @classmethod
    def from_dict(cls, d: dict, source: str = "<dict>") -> "CarryResult":
        missing = [k for k in REQUIRED_KEYS if k not in d]
        if missing:
            raise InputDataError(f"{source}: not a carry result, missing keys {', '.join(missing)}")
        try:
            arms = tuple(ArmRecord(
                name=a["name"], robot=a["robot"], controller=a["controller"], T_w_a=np.asarray(a["T_w_a"], float),
                T_o_e=np.asarray(a["T_o_e"], float), path_check=a.get("path_check") or {},
                q=np.asarray(a["q"], float), q_cmd=np.asarray(a["q_cmd"], float), tip=_unposes(a["tip"]),
                tip_true=_unposes(a.get("tip_true")), stamp=np.asarray(a["stamp"], float),
                force=_unrows(a.get("force")), torque=_unrows(a.get("torque")), peak_force_n=a.get("peak_force_n"),
                peak_torque_nm=a.get("peak_torque_nm"), attach_peak_force_n=a.get("attach_peak_force_n"))
                for a in d["arms"])
            obj = d["object"]
            return cls(task=d["task"], backend=d.get("backend", ""), seed=int(d.get("seed", 0)), settings=d["settings"],
                       scene=d.get("scene") or {}, placement_source=d.get("placement_source", ""),
                       warnings=tuple(d.get("warnings", ())), arms=arms, t=np.asarray(d["t"], float),
                       phase=np.asarray(d["phase"], np.int32), s=np.asarray(d.get("s", []), float),
                       object_desired=_unposes(obj["desired"]), object_measured=_unposes(obj.get("measured")),
                       object_true=_unposes(obj.get("true")), internal_force_n=_unrows(d.get("internal_force_n")),
                       send_spread_s=np.asarray(d.get("send_spread_s", []), float),
                       fault=None if d.get("fault") is None else Fault.from_dict(d["fault"]),
                       timings=dict(d["timings"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise InputDataError(f"{source}: malformed carry result ({type(exc).__name__}: {exc})") from None

    def summary(self) -> str:
        """Human-readable: what ran, the object's errors, forces, stamps, the fault, timings."""
        m = self.metrics()
        st = self.settings
        lines = [f"carry {self.task} ({self.backend}, seed {self.seed}): {st.get('duration_s', 0):g} s trajectory, "
                 f"control at {st.get('rate_hz', 0):g} Hz, arms " +
                 ", ".join(f"{a.name} ({a.robot}, {a.controller})" for a in self.arms)]
        if "stream_max_pos_m" in m and m["stream_max_pos_m"] is not None:
            lines.append(f"object error ({m['object_source']}) during the trajectory: max {m['stream_max_pos_m'] * 1e3:.1f}"
                         f" mm, {m['stream_max_rot_deg']:.2f} deg; at the end {m['final_pos_m'] * 1e3:.1f} mm, "
                         f"{m['final_rot_deg']:.2f} deg")
        if any(v is not None for v in m["peak_force_n"].values()):
            lines.append("peak gripper force / torque while carrying: " + ", ".join(
                f"{n} {m['peak_force_n'][n]:.1f} N / {m['peak_torque_nm'][n]:.2f} N m" for n in self.names
                if m["peak_force_n"][n] is not None)
                + (f"; squeeze max {m['internal_force_max_n']:.1f} N" if m.get("internal_force_max_n") is not None
                   else ""))
        if m["stamp_spread_max_s"] is not None:
            lines.append(f"command time stamps: arms agree within {m['stamp_spread_max_s'] * 1e3:.3f} ms; sending to "
                         f"all arms took at most {m['send_spread_max_s'] * 1e3:.3f} ms per tick")
        if self.fault is not None:
            f = self.fault
            lines.append(f"FAULT at t {f.t:.2f} s: arm {f.arm!r}: {f.reason}; every arm stopped within "
                         f"{max(f.stop_s.values()) * 1e3:.3f} ms of the detection")
        elif not m["completed"]:
            lines.append("the carry did not complete")
        tm = self.timings
        lines.append("time: " + ", ".join(f"{k[:-2] if k.endswith('_s') else k} {v:.1f} s" for k, v in tm.items()))
        for w in self.warnings:
            lines.append("warning: " + w)
        return "\n".join(lines)


def _mat(T):
    return None if T is None else np.asarray(T, float).tolist()


def _rows(a, digits: int = 6):
    """Rounded nested lists; NaN (e.g. no command sent in a period) as null (JSON has no NaN)."""
    if a is None:
        return None
    a = np.round(np.asarray(a, float), digits)
    return np.where(np.isfinite(a), a, None).tolist() if not np.all(np.isfinite(a)) else a.tolist()


def _poses(T):
    if T is None:
        return None
    T = np.asarray(T, float)
    return {"p": _rows(T[:, :3, 3], 7), "r": _rows(so3_log(T[:, :3, :3]), 7)}


def _unrows(a):
    return None if a is None else np.asarray(a, float)  # null -> NaN


def _unposes(d):
    if d is None:
        return None
    p, r = np.asarray(d["p"], float).reshape(-1, 3), np.asarray(d["r"], float).reshape(-1, 3)
    T = np.tile(np.eye(4), (len(p), 1, 1))
    T[:, :3, :3] = so3_exp(r)
    T[:, :3, 3] = p
    return T


def write_carry(result: CarryResult, out_dir) -> Path:
    """Write ``out_dir/carry.json`` atomically. Returns its path."""
    from jaxsoft.files import write_json_atomic

    path = Path(out_dir) / "carry.json"
    write_json_atomic(result.to_dict(), path, indent=None)
    return path


def read_carry(path) -> CarryResult:
    """A :class:`CarryResult` from ``carry.json`` (the file or its folder)."""
    path = Path(path)
    if path.is_dir():
        path = path / "carry.json"
    from jaxsoft.reading import read_json

    if not path.exists():
        raise InputDataError(f"{path}: no such file (run `jaxsoft carry CONFIG --out DIR` first)")
    return CarryResult.from_dict(read_json(path, "a carry result (carry.json)"), str(path))


__all__ = ["ArmRecord", "CarryResult", "read_carry", "write_carry"]
