"""The result of a placement run: a frozen dataclass, its ``result.json`` and a summary.

``DIR/result.json`` has these stable keys (read by ``jaxsoft verify DIR``)::

    score, feasible, arms [{name, robot, limits, T_o_e}], bases [{arm, xyz, euler_xzx_deg,
    matrix (T_w_a)}], object_poses (K 4x4 T_w_o), object_mass_kg, weight_per_arm_n,
    poses [{index, arms [{arm, status, manipulability, score}]}], never_reached
    [{index, arm}], fractions {arm: {direct, neighbour, penalty}}, history {max, mean},
    settings, seed, timings {tables_s, fold_s, compile_s, optimize_s[, ik_check_s]},
    n_evaluated, warnings, ik_check (null, or {follows, time_s, arms [{arm, before, after,
    moved_m, moved_deg, score_before, score_after, candidates_checked}]}), task {name,
    description, source}

``status`` is one of "direct", "face", "edge", "corner", "penalty", "outside";
``manipulability`` is the scaled score term (each arm's table maximum is 1; neighbour
rings already include their 3/4, 1/2, 1/4 factor; 0 when penalised) and ``score`` the
term itself (the penalty where penalised).
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jaxsoft.errors import InputDataError
from jaxsoft.files import write_json_atomic
from jaxsoft.placement.status import PoseStatus, is_neighbour, is_penalised
from jaxsoft.geometry_np import pose_xyz_euler
from jaxsoft.placement.task import PlacementTask
from jaxsoft.tracking import PathCheck

REQUIRED_KEYS = ("score", "arms", "bases", "object_poses", "object_mass_kg", "poses", "settings", "seed", "timings")



@dataclass(frozen=True)
class ArmIKCheck:
    """What the IK check did to one arm (:mod:`jaxsoft.placement.ik_check`): its path check
    from the GA's base (``before``) and from the returned one (``after``), both bases
    T_w_a (4, 4) and how far apart they are [m, deg], the arm's score at both, how many
    candidate bases were path-checked, and the planned joint path q (K, n) from the
    returned base."""

    arm: str
    before: PathCheck
    after: PathCheck
    moved_m: float
    moved_deg: float
    score_before: float
    score_after: float
    candidates_checked: int
    T_w_a_before: np.ndarray
    T_w_a_after: np.ndarray
    q: np.ndarray

    @property
    def moved(self) -> bool:
        return not np.array_equal(self.T_w_a_before, self.T_w_a_after)

    def to_dict(self) -> dict:
        return {"arm": self.arm, "before": self.before.to_dict(), "after": self.after.to_dict(),
                "moved_m": self.moved_m, "moved_deg": self.moved_deg, "score_before": self.score_before,
                "score_after": self.score_after, "candidates_checked": self.candidates_checked,
                "T_w_a_before": _mat(self.T_w_a_before), "T_w_a_after": _mat(self.T_w_a_after),
                "q": _mat(self.q)}

    @classmethod
    def from_dict(cls, d: dict) -> "ArmIKCheck":
        return cls(arm=str(d["arm"]), before=PathCheck.from_dict(d["before"]), after=PathCheck.from_dict(d["after"]),
                   moved_m=float(d["moved_m"]), moved_deg=float(d["moved_deg"]),
                   score_before=float(d["score_before"]), score_after=float(d["score_after"]),
                   candidates_checked=int(d["candidates_checked"]),
                   T_w_a_before=np.array(d["T_w_a_before"], float), T_w_a_after=np.array(d["T_w_a_after"], float),
                   q=np.array(d["q"], float))

    def summary(self) -> str:
        """One line: followed, moved and followed, or no base found."""
        a = self.after
        follows = f"follows (max {1e3 * a.max_pos_err_m:.2f} mm, {a.max_rot_err_deg:.2f} deg)"
        if self.before.follows:
            return f"IK check: {self.arm!r} {follows.replace('follows', 'follows the path', 1)}"
        head = f"IK check: {self.arm!r} from the GA's base {failing_text(self.before)}; "
        if a.follows:
            return head + (f"moved {1e2 * self.moved_m:.1f} cm / {self.moved_deg:.1f} deg (score "
                           f"{self.score_before:.2f} -> {self.score_after:.2f}): {follows}")
        return head + f"NO base found that follows it ({self.candidates_checked} checked); best: {failing_text(a)}"


@dataclass(frozen=True)
class IKCheck:
    """Result of :func:`jaxsoft.placement.ik_check.check_ik`: the design x (D,) it returns,
    the GA's design x_ga (D,) it started from, one :class:`ArmIKCheck` per arm, and its time [s]."""

    x: np.ndarray
    x_ga: np.ndarray
    arms: tuple[ArmIKCheck, ...]
    time_s: float

    @property
    def follows(self) -> bool:
        """Every arm follows the object path from the returned design."""
        return all(a.after.follows for a in self.arms)

    @property
    def moved(self) -> bool:
        return not np.array_equal(self.x, self.x_ga)

    def to_dict(self) -> dict:
        return {"follows": self.follows, "time_s": self.time_s, "x": [float(v) for v in self.x],
                "x_ga": [float(v) for v in self.x_ga], "arms": [a.to_dict() for a in self.arms]}

    @classmethod
    def from_dict(cls, d: dict) -> "IKCheck":
        return cls(x=np.array(d["x"], float), x_ga=np.array(d["x_ga"], float),
                   arms=tuple(ArmIKCheck.from_dict(a) for a in d["arms"]), time_s=float(d["time_s"]))

    def summary(self) -> str:
        """One line per arm."""
        return "\n".join(a.summary() for a in self.arms)


def failing_text(c: PathCheck) -> str:
    """What a path misses, in words ("follows" when nothing)."""
    parts = []
    if c.unreached_poses:
        parts.append(f"misses poses {list(c.unreached_poses)} by up to {1e3 * c.max_pos_err_m:.1f} mm / "
                     f"{c.max_rot_err_deg:.1f} deg")
    if c.jumps_at_poses:
        parts.append(f"joint jumps at poses {list(c.jumps_at_poses)}")
    return "; ".join(parts) or "follows"


@dataclass(frozen=True)
class PlacementResult:
    """best_x (D,) free variables of the best design; base_vars (A, 6) its x, y, z [m] and
    XZX a, b, c [rad] per arm; status (K, A) int (:class:`PoseStatus` values) and values
    (K, A) its score terms; max_history, mean_history (G,) per generation; ever_reached
    (K, A) bool: some evaluated design reached pose k with arm i; n_evaluated designs."""

    task: PlacementTask
    best_x: np.ndarray
    score: float
    base_vars: np.ndarray
    status: np.ndarray
    values: np.ndarray
    max_history: np.ndarray
    mean_history: np.ndarray
    ever_reached: np.ndarray
    n_evaluated: int
    population: int
    timings: dict
    w_scale: list
    weight_per_arm_n: float
    warnings: tuple = ()
    ik_check: IKCheck | None = None  # when place() checked the joint paths

    @property
    def bases(self) -> np.ndarray:
        """T_w_a (A, 4, 4) of the best design."""
        return np.stack([pose_xyz_euler(v[:3], v[3:]) for v in self.base_vars])

    @property
    def penalised(self) -> np.ndarray:
        """(K, A) bool: pose k and arm i score the penalty in the best design."""
        return self.values < 0

    @property
    def feasible(self) -> bool:
        """Every pose reached by every arm (directly or via neighbours) in the best design."""
        return not bool(self.penalised.any())

    def never_reached(self) -> list[tuple[int, str]]:
        """(pose index, arm name) pairs that no evaluated design reached."""
        names = [a.name for a in self.task.arms]
        return [(int(k), names[i]) for k, i in zip(*np.nonzero(~self.ever_reached))]

    def fractions(self) -> dict:
        """Per arm: fraction of poses reached directly, via neighbours, penalised/outside."""
        out = {}
        for i, a in enumerate(self.task.arms):
            st = self.status[:, i]
            K = max(len(st), 1)
            out[a.name] = {"direct": float(np.sum(st == PoseStatus.DIRECT) / K),
                           "neighbour": float(np.sum(is_neighbour(st)) / K),
                           "penalty": float(np.sum(is_penalised(st)) / K)}
        return out

    def to_dict(self) -> dict:
        t, s = self.task, self.task.settings
        manip = np.where(self.values >= 0, self.values, 0.0)
        return {
            "score": float(self.score),
            "feasible": self.feasible,
            "arms": [{"name": a.name, "robot": a.robot, "limits": _limits_name(a), "T_o_e": _mat(a.T_o_e)}
                     for a in t.arms],
            "bases": [{"arm": a.name, "xyz": [float(x) for x in v[:3]],
                       "euler_xzx_deg": [float(math.degrees(x)) for x in v[3:]], "matrix": _mat(T),
                       "free": [b.name for b in a.base if b.free]}
                      for a, v, T in zip(t.arms, self.base_vars, self.bases)],
            "object_poses": [_mat(T) for T in t.object_poses],
            "object_mass_kg": float(t.object_mass_kg),
            "weight_per_arm_n": float(self.weight_per_arm_n),
            "poses": [{"index": k, "arms": [{"arm": a.name, "status": PoseStatus(self.status[k, i]).label,
                                             "manipulability": float(manip[k, i]),
                                             "score": float(self.values[k, i])}
                                            for i, a in enumerate(t.arms)]}
                      for k in range(t.n_poses)],
            "never_reached": [{"index": k, "arm": n} for k, n in self.never_reached()],
            "fractions": self.fractions(),
            "history": {"max": self.max_history.tolist(), "mean": self.mean_history.tolist()},
            "settings": dataclasses.asdict(s) | {"population_run": int(self.population)},
            "seed": int(s.seed),
            "timings": {k: float(v) for k, v in self.timings.items()},
            "n_evaluated": int(self.n_evaluated),
            "w_scale": [float(x) for x in self.w_scale],
            "warnings": list(self.warnings),
            "ik_check": None if self.ik_check is None else self.ik_check.to_dict(),
            "task": {"name": t.name, "description": t.description, "source": t.source,
                     "poses_kind": t.poses_kind},
        }

    def summary(self) -> str:
        """Human-readable summary: bases, score, reach fractions, timings."""
        t = self.task
        lines = [f"placement of {t.n_arms} arms over {t.n_poses} object poses ({t.name}), "
                 f"mass {t.object_mass_kg:g} kg ({self.weight_per_arm_n:.2f} N per arm)"]
        lines.append(f"{'arm':<12}{'robot':<14}{'x m':>8}{'y m':>8}{'z m':>8}{'a deg':>8}{'b deg':>8}{'c deg':>8}"
                     f"{'direct':>8}{'neigh.':>8}{'penal.':>8}")
        fr = self.fractions()
        for a, v in zip(t.arms, self.base_vars):
            f = fr[a.name]
            deg = [math.degrees(x) for x in v[3:]]
            lines.append(f"{a.name:<12}{a.robot:<14}{v[0]:>8.3f}{v[1]:>8.3f}{v[2]:>8.3f}"
                         f"{deg[0]:>8.1f}{deg[1]:>8.1f}{deg[2]:>8.1f}"
                         f"{100 * f['direct']:>7.0f}%{100 * f['neighbour']:>7.0f}%{100 * f['penalty']:>7.0f}%")
        n_terms = t.n_poses * t.n_arms
        lines.append(f"score {self.score:.3f} (max possible {n_terms}: {t.n_poses} poses x {t.n_arms} arms x 1); "
                     f"{self.n_evaluated} designs evaluated")
        tm = self.timings
        lines.append(f"time: tables {tm['tables_s']:.1f} s, fold {tm['fold_s']:.1f} s, compile "
                     f"{tm['compile_s']:.1f} s, optimize {tm['optimize_s']:.1f} s")
        if "ik_check_s" in tm:
            lines[-1] += f", IK check {tm['ik_check_s']:.1f} s"
        if self.ik_check is not None:
            lines.append(self.ik_check.summary())
        never = self.never_reached()
        if never:
            lines.append("NOT REACHABLE: no evaluated design reaches " + _pairs_text(never)
                         + "; the score is not a meaningful best")
        elif not self.feasible:
            pen = [(int(k), t.arms[i].name) for k, i in zip(*np.nonzero(self.penalised))]
            lines.append("best design still penalised at " + _pairs_text(pen))
        for w in self.warnings:
            lines.append("warning: " + w)
        return "\n".join(lines)


def _pairs_text(pairs) -> str:
    by_arm: dict[str, list[int]] = {}
    for k, n in pairs:
        by_arm.setdefault(n, []).append(k)
    return "; ".join(f"arm {n!r} poses {_ranges(ks)}" for n, ks in by_arm.items())


def _ranges(ks) -> str:
    ks = sorted(ks)
    out, start = [], ks[0]
    for a, b in zip(ks, ks[1:] + [None]):
        if b != a + 1:
            out.append(f"{start}" if start == a else f"{start}-{a}")
            start = b
    return ",".join(out)


def _limits_name(arm) -> str:
    if arm.limits:
        return arm.limits
    from jaxsoft.robot.registry import load_robot

    return load_robot(arm.robot).limit_set


def _mat(T) -> list:
    return [[float(x) for x in row] for row in np.asarray(T)]


def write_result(result: PlacementResult, out_dir) -> Path:
    """Write ``out_dir/result.json`` atomically (temp file + os.replace). Returns its path."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "result.json"
    write_json_atomic(result.to_dict(), path)
    return path


def read_result(path) -> dict:
    """Read a result.json (a file or the directory holding it) and check its keys."""
    path = Path(path)
    if path.is_dir():
        path = path / "result.json"
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputDataError(f"{path}: no such file (run `jaxsoft place CONFIG --out DIR` first)") from None
    except json.JSONDecodeError as exc:
        raise InputDataError(f"{path}: not valid JSON ({exc})") from None
    missing = [k for k in REQUIRED_KEYS if k not in data]
    if missing:
        raise InputDataError(f"{path}: not a placement result, missing keys {', '.join(missing)}")
    return data
