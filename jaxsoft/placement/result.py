"""The result of a placement run: frozen dataclasses, their ``result.json`` and summaries.

One convention for every result type here: ``to_dict()`` (plain JSON data),
``from_dict(d)`` (its inverse) and ``summary()`` (text). ``DIR/result.json`` is
``PlacementResult.to_dict()``, with these stable keys (read by ``jaxsoft verify DIR``)::

    score, feasible, arms [{name, robot, limits, T_o_e}], bases [{arm, xyz, euler_xzx_deg,
    matrix (T_w_a), free}], grasps [{arm, offsets {dx, dy, dz [m], rx_deg, ry_deg, rz_deg},
    T_o_e (the optimised grasp), free}], object_poses (K 4x4 T_w_o), object_mass_kg, weight_per_arm_n,
    poses [{index, arms [{arm, status, manipulability, score}]}], never_reached
    [{index, arm}], fractions {arm: {direct, neighbour, penalty}}, history {max, mean},
    settings, seed, timings {tables_s, fold_s, compile_s, optimize_s[, ik_check_s]},
    n_evaluated, w_scale, warnings, ik_check (null, or :meth:`IKCheck.to_dict`), task (the
    task config, :func:`jaxsoft.placement.config.task_to_dict`, plus its source)[, pareto
    (:meth:`jaxsoft.placement.pareto.ParetoFront.to_dict`: the front this design was picked from)]

``arms[].T_o_e`` is the task's grasp; ``grasps[].T_o_e`` the design's (the same unless
``[arms.grasp_offset]`` freed or offset it), which verification tracks.

``status`` is one of "direct", "face", "edge", "corner", "penalty", "outside";
``manipulability`` is the scaled score term (each arm's table maximum is 1; neighbour
rings already include their 3/4, 1/2, 1/4 factor; 0 when penalised) and ``score`` the
term itself (the penalty where penalised).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jaxsoft.errors import ConfigError, InputDataError
from jaxsoft.files import write_json_atomic
from jaxsoft.geometry_np import pose_xyz_euler
from jaxsoft.placement.config import exact_degrees, grasp_offsets_dict, task_from_dict, task_to_dict
from jaxsoft.placement.status import PoseStatus, is_neighbour, is_penalised
from jaxsoft.placement.task import PlacementTask
from jaxsoft.tracking import PathCheck, poses_text

REQUIRED_KEYS = ("score", "arms", "bases", "object_poses", "object_mass_kg", "poses", "settings", "seed", "timings")
MATRIX_ATOL = 1e-6  # a base's matrix and its xyz / Euler angles must agree this well [m, rad]



@dataclass(frozen=True)
class SearchRound:
    """One round of the IK check's base search (:func:`jaxsoft.placement.ik_check.search_base`):
    its stage ("local" for a path; "coarse" over the whole box, then "fine", for a set),
    number, candidate bases, poses of its quick check, the quick check's best and mean
    fraction over the candidates and the incumbent's, how many candidates got the full
    check, and the best base's coverage of all poses after the round."""

    stage: str
    round: int
    candidates: int
    poses: int
    quick_best: float
    quick_mean: float
    quick_incumbent: float
    full_checked: int
    best_coverage: float

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "SearchRound":
        return cls(stage=str(d["stage"]), round=int(d["round"]), candidates=int(d["candidates"]),
                   poses=int(d["poses"]), quick_best=float(d["quick_best"]), quick_mean=float(d["quick_mean"]),
                   quick_incumbent=float(d["quick_incumbent"]), full_checked=int(d["full_checked"]),
                   best_coverage=float(d["best_coverage"]))

    def text(self) -> str:
        if self.stage in ("local", "optax"):  # a path: every candidate's joint path planned
            return (f"{self.stage} round {self.round + 1}: {self.candidates} candidate paths planned, the best reaches "
                    f"{100 * self.quick_best:.0f} % of the {self.poses} poses (mean {100 * self.quick_mean:.0f} %); "
                    f"best so far {100 * self.best_coverage:.0f} %")
        return (f"{self.stage} round {self.round + 1}: {self.candidates} candidates x {self.poses:,} poses, "
                f"best reaches {100 * self.quick_best:.0f} % of them (mean {100 * self.quick_mean:.0f} %, "
                f"current base {100 * self.quick_incumbent:.0f} %); {self.full_checked} fully checked, "
                f"best so far covers {100 * self.best_coverage:.1f} % of all poses")


@dataclass(frozen=True)
class ArmIKCheck:
    """What the IK check did to one arm (:mod:`jaxsoft.placement.ik_check`): its check
    from the GA's base (``before``) and from the returned one (``after``), both bases
    T_w_a (4, 4) and how far apart they are [m, deg], the arm's score at both, how many
    candidate bases were fully checked, the configurations q (K, n) from the returned base
    (a path's joint path, a set's per-pose solutions) and the search's rounds."""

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
    search: tuple = ()
    T_o_e_before: np.ndarray | None = None  # the arm's grasps, when the task frees some grasp variable
    T_o_e_after: np.ndarray | None = None

    @property
    def moved(self) -> bool:
        return not (np.array_equal(self.T_w_a_before, self.T_w_a_after)
                    and np.array_equal(self.T_o_e_before, self.T_o_e_after))

    def to_dict(self) -> dict:
        return {"arm": self.arm, "before": self.before.to_dict(), "after": self.after.to_dict(),
                "moved_m": self.moved_m, "moved_deg": self.moved_deg, "score_before": self.score_before,
                "score_after": self.score_after, "candidates_checked": self.candidates_checked,
                "T_w_a_before": _mat(self.T_w_a_before), "T_w_a_after": _mat(self.T_w_a_after),
                "q": _mat(self.q), "search": [r.to_dict() for r in self.search]} | (
                    {} if self.T_o_e_after is None else {"T_o_e_before": _mat(self.T_o_e_before),
                                                         "T_o_e_after": _mat(self.T_o_e_after)})

    @classmethod
    def from_dict(cls, d: dict) -> "ArmIKCheck":
        return cls(arm=str(d["arm"]), before=PathCheck.from_dict(d["before"]), after=PathCheck.from_dict(d["after"]),
                   moved_m=float(d["moved_m"]), moved_deg=float(d["moved_deg"]),
                   score_before=float(d["score_before"]), score_after=float(d["score_after"]),
                   candidates_checked=int(d["candidates_checked"]),
                   T_w_a_before=np.array(d["T_w_a_before"], float), T_w_a_after=np.array(d["T_w_a_after"], float),
                   q=np.array(d["q"], float), search=tuple(SearchRound.from_dict(r) for r in d.get("search", [])),
                   **{k: np.array(d[k], float) for k in ("T_o_e_before", "T_o_e_after") if d.get(k) is not None})

    def summary(self, verbose: bool = False) -> str:
        """One line: passed, moved and passed, or no base found (missed poses as counts
        and ranges; ``verbose``: every range)."""
        a = self.after
        is_set = a.kind == "set"
        ok = "reaches every pose" if is_set else "follows"
        errs = f"(max {1e3 * a.max_pos_err_m:.2f} mm, {a.max_rot_err_deg:.2f} deg)"
        if self.before.follows:
            what = (f"reaches all {a.n_poses:,} poses of the set" if is_set and a.n_poses else
                    "reaches every pose of the set" if is_set else "follows the path")
            return f"IK check: {self.arm!r} {what} {errs}"
        head = f"IK check: {self.arm!r} from the GA's base {failing_text(self.before, verbose)}; "
        stages = _stage_counts(self.search)
        if a.follows:
            return head + (f"moved {1e2 * self.moved_m:.1f} cm / {self.moved_deg:.1f} deg{self._grasp_text()} after "
                           f"{self.candidates_checked} candidates{stages} (score {self.score_before:.2f} -> "
                           f"{self.score_after:.2f}): {ok} {errs}")
        moved = (f"moved {1e2 * self.moved_m:.1f} cm / {self.moved_deg:.1f} deg{self._grasp_text()} to the best found"
                 if self.moved else "kept (nothing better found)")
        return head + (f"NO base found that {'reaches every pose' if is_set else 'follows it'} "
                       f"({self.candidates_checked} checked{stages}); {moved}: {failing_text(a, verbose)}")


    def _grasp_text(self) -> str:
        """", grasp moved 12.0 mm / 3.0 deg" when the check moved the arm's grasp, else ""."""
        if self.T_o_e_after is None or np.array_equal(self.T_o_e_before, self.T_o_e_after):
            return ""
        from jaxsoft.geometry_np import rotation_angle

        G0, G1 = np.asarray(self.T_o_e_before, float), np.asarray(self.T_o_e_after, float)
        return (f", grasp moved {1e3 * np.linalg.norm(G1[:3, 3] - G0[:3, 3]):.1f} mm / "
                f"{np.degrees(rotation_angle(G0[:3, :3].T @ G1[:3, :3])):.1f} deg")


def _stage_counts(rounds) -> str:
    if not rounds:
        return ""
    counts: dict[str, int] = {}
    for r in rounds:
        counts[r.stage] = counts.get(r.stage, 0) + 1
    return " in " + ", ".join(f"{n} {s} round{'s' if n > 1 else ''}" for s, n in counts.items())


@dataclass(frozen=True)
class IKCheck:
    """Result of :func:`jaxsoft.placement.ik_check.check_ik`: the design x (D,) it returns,
    the GA's design x_ga (D,) it started from, one :class:`ArmIKCheck` per arm, its time [s]
    and the returned design's clearances along the paths (a
    :class:`jaxsoft.collision.ClearanceSummary`: per arm pair, per arm against the object
    and the scene; None when not checked)."""

    x: np.ndarray
    x_ga: np.ndarray
    arms: tuple[ArmIKCheck, ...]
    time_s: float
    clearance: object = None

    @property
    def follows(self) -> bool:
        """Every arm meets every pose from the returned design (a path: follows it)."""
        return all(a.after.follows for a in self.arms)

    @property
    def moved(self) -> bool:
        return not np.array_equal(self.x, self.x_ga)

    def to_dict(self) -> dict:
        return {"follows": self.follows, "time_s": self.time_s, "x": [float(v) for v in self.x],
                "x_ga": [float(v) for v in self.x_ga], "arms": [a.to_dict() for a in self.arms],
                "clearance": None if self.clearance is None else self.clearance.to_dict()}

    @classmethod
    def from_dict(cls, d: dict) -> "IKCheck":
        from jaxsoft.collision import ClearanceSummary

        c = d.get("clearance")
        return cls(x=np.array(d["x"], float), x_ga=np.array(d["x_ga"], float),
                   arms=tuple(ArmIKCheck.from_dict(a) for a in d["arms"]), time_s=float(d["time_s"]),
                   clearance=None if c is None else ClearanceSummary.from_dict(c))

    def summary(self, verbose: bool = False) -> str:
        """One line per arm (``verbose``: every missed pose range), then the clearances."""
        lines = [a.summary(verbose) for a in self.arms]
        if self.clearance is not None and self.clearance.all:
            lines.append("smallest clearance along the paths:")
            lines += ["  " + ln for ln in self.clearance.text().splitlines()]
        return "\n".join(lines)


def failing_text(c: PathCheck, verbose: bool = False) -> str:
    """What a check misses, in words ("follows" when nothing): counts and ranges of poses,
    never hundreds of numbers (``verbose``: every range)."""
    parts = []
    if c.kind == "set" and c.n_poses:
        met = c.n_poses - len(c.missed_poses)
        parts.append(f"reaches {met:,}/{c.n_poses:,} poses ({100 * met / c.n_poses:.1f} %)")
    if c.unreached_poses:
        parts.append(f"misses {poses_text(c.unreached_poses, verbose=verbose)} by up to "
                     f"{1e3 * c.max_pos_err_m:.1f} mm / {c.max_rot_err_deg:.1f} deg")
    for name, poses in c.failed:
        parts.append(f"{name} below its floor at {poses_text(poses, verbose=verbose)}")
    if c.jumps_at_poses:
        parts.append(f"joint jumps at {poses_text(c.jumps_at_poses, verbose=verbose)}")
    return "; ".join(parts) if c.missed_poses or c.jumps_at_poses else "follows"


@dataclass(frozen=True)
class PlacementResult:
    """best_x (D,) free variables of the best design; base_vars (A, 6) its x, y, z [m] and
    XZX a, b, c [rad] per arm; status (K, A) int (:class:`PoseStatus` values) and values
    (K, A) its score terms; max_history, mean_history (G,) per generation; ever_reached
    (K, A) bool: some evaluated design reached pose k with arm i; n_evaluated designs;
    grasp_vars (A, 6) the design's grasp variables (dx, dy, dz [m], rx, ry, rz [rad];
    None: all 0); pareto: the front the design was picked from (``place --pareto``)."""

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
    grasp_vars: np.ndarray | None = None
    pareto: object = None  # a jaxsoft.placement.pareto.ParetoFront

    @property
    def bases(self) -> np.ndarray:
        """T_w_a (A, 4, 4) of the best design."""
        return np.stack([pose_xyz_euler(v[:3], v[3:]) for v in self.base_vars])

    @property
    def penalised(self) -> np.ndarray:
        """(K, A) bool: pose k and arm i score the penalty in the best design."""
        return self.values < 0

    @property
    def grasp_values(self) -> np.ndarray:
        """(A, 6) the design's grasp variables (zeros when the result has none)."""
        return np.zeros((self.task.n_arms, 6)) if self.grasp_vars is None else np.asarray(self.grasp_vars, float)

    @property
    def grasps(self) -> np.ndarray:
        """T_o_e (A, 4, 4) of the best design: each arm's grasp offset by its grasp variables."""
        return np.stack([a.grasp_at(g) for a, g in zip(self.task.arms, self.grasp_values)])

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

    def arm_rows(self) -> list:
        """Per arm (task order): (its :class:`~jaxsoft.placement.task.ArmSpec`, base variables (6,): x, y, z [m] then
        a, b, c [rad], [a, b, c] in degrees, its :meth:`fractions`), what a summary shows."""
        fr = self.fractions()
        return [(a, v, [math.degrees(x) for x in v[3:]], fr[a.name]) for a, v in zip(self.task.arms, self.base_vars)]

    def to_dict(self) -> dict:
        t, s = self.task, self.task.settings
        manip = np.where(self.values >= 0, self.values, 0.0)
        return {
            "score": float(self.score),
            "feasible": self.feasible,
            "arms": [_arm_entry(a) for a in t.arms],
            "bases": [{"arm": a.name, "xyz": [float(x) for x in v[:3]],
                       "euler_xzx_deg": [exact_degrees(float(x)) for x in v[3:]], "matrix": _mat(T),
                       "free": [b.name for b in a.base if b.free]}
                      for a, v, T in zip(t.arms, self.base_vars, self.bases)],
            "grasps": [{"arm": a.name, "offsets": grasp_offsets_dict(g), "T_o_e": _mat(T),
                        "free": [v.name for v in a.grasp_vars if v.free]}
                       for a, g, T in zip(t.arms, self.grasp_values, self.grasps)],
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
            "task": task_to_dict(t) | {"source": t.source},
        } | ({} if self.pareto is None else {"pareto": self.pareto.to_dict()})

    @classmethod
    def from_dict(cls, d: dict, source: str = "<dict>") -> "PlacementResult":
        """The result of a ``to_dict()`` / result.json (``source`` names it in errors):
        the task is rebuilt from its config, a base whose matrix contradicts its xyz and
        Euler angles is refused with :class:`InputDataError` naming the field."""
        missing = [k for k in REQUIRED_KEYS + ("task", "history", "n_evaluated", "w_scale", "weight_per_arm_n")
                   if k not in d]
        if missing:
            raise InputDataError(f"{source}: not a placement result, missing keys {', '.join(missing)}")
        task = _task_of(d, source)
        try:
            base_vars = np.stack([_base_vars(d["bases"], j, a.name, source) for j, a in enumerate(task.arms)])
            status, values = _pose_table(d["poses"], task, source)
            never = {(int(e["index"]), str(e["arm"])) for e in d.get("never_reached", [])}
            ik = d.get("ik_check")
            grasp_vars = _grasp_vars(d.get("grasps"), task, source)
            pareto = None
            if d.get("pareto") is not None:
                from jaxsoft.placement.pareto import ParetoFront

                pareto = ParetoFront.from_dict(d["pareto"])
            return cls(
                task=task, best_x=np.concatenate([v[a.free_mask] for v, a in zip(base_vars, task.arms)]
                                                 + [g[a.grasp_free_mask] for g, a in zip(grasp_vars, task.arms)]),
                score=float(d["score"]), base_vars=base_vars, status=status, values=values,
                max_history=np.array(d["history"]["max"], float), mean_history=np.array(d["history"]["mean"], float),
                ever_reached=np.array([[(k, a.name) not in never for a in task.arms] for k in range(task.n_poses)]),
                n_evaluated=int(d["n_evaluated"]), population=int(d["settings"].get("population_run",
                                                                                 task.settings.population)),
                timings={k: float(v) for k, v in d["timings"].items()}, w_scale=[float(x) for x in d["w_scale"]],
                weight_per_arm_n=float(d["weight_per_arm_n"]), warnings=tuple(str(w) for w in d.get("warnings", [])),
                ik_check=None if ik is None else IKCheck.from_dict(ik),
                grasp_vars=None if d.get("grasps") is None else grasp_vars, pareto=pareto)
        except InputDataError:
            raise
        except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
            raise InputDataError(f"{source}: not a valid placement result ({type(exc).__name__}: {exc})") from None

    def summary(self, verbose: bool = False) -> str:
        """Human-readable summary: bases, score, reach fractions, timings, the IK check
        (missed poses as counts and ranges; ``verbose``: every range)."""
        t = self.task
        lines = [f"placement of {t.n_arms} arms over {t.n_poses} object poses ({t.name}), "
                 f"mass {t.object_mass_kg:g} kg ({self.weight_per_arm_n:.2f} N per arm)"]
        lines.append(f"{'arm':<12}{'robot':<14}{'x m':>8}{'y m':>8}{'z m':>8}{'a deg':>8}{'b deg':>8}{'c deg':>8}"
                     f"{'direct':>8}{'neigh.':>8}{'penal.':>8}")
        for a, v, deg, f in self.arm_rows():
            lines.append(f"{a.name:<12}{a.robot_label[:13]:<14}{v[0]:>8.3f}{v[1]:>8.3f}{v[2]:>8.3f}"
                         f"{deg[0]:>8.1f}{deg[1]:>8.1f}{deg[2]:>8.1f}"
                         f"{100 * f['direct']:>7.0f}%{100 * f['neighbour']:>7.0f}%{100 * f['penalty']:>7.0f}%")
        for a, g in zip(t.arms, self.grasp_values):
            if a.grasp_offset:  # the grasp has variables: say where the design holds the object
                parts = [f"{v.name} {1e3 * x:+.1f} mm" if v.name[0] == "d" else f"{v.name} {math.degrees(x):+.1f} deg"
                         for v, x in zip(a.grasp_vars, g) if v.free or x]
                lines.append(f"grasp of {a.name}: " + ", ".join(parts) + " (offsets of its T_o_e along / about "
                             "the object's axes)")
        n_terms = t.n_poses * t.n_arms
        lines.append(f"score {self.score:.3f} (max possible {n_terms}: {t.n_poses} poses x {t.n_arms} arms x 1); "
                     f"{self.n_evaluated} designs evaluated")
        tm = self.timings
        lines.append(f"time: tables {tm['tables_s']:.1f} s, fold {tm['fold_s']:.1f} s, compile "
                     f"{tm['compile_s']:.1f} s, optimize {tm['optimize_s']:.1f} s")
        if "ik_check_s" in tm:
            lines[-1] += f", IK check {tm['ik_check_s']:.1f} s"
        if self.ik_check is not None:
            lines.append(self.ik_check.summary(verbose))
        never = self.never_reached()
        if never:
            lines.append("NOT REACHABLE: no evaluated design reaches " + _pairs_text(never, verbose)
                         + "; the score is not a meaningful best")
        elif not self.feasible:
            pen = [(int(k), t.arms[i].name) for k, i in zip(*np.nonzero(self.penalised))]
            lines.append("best design still penalised at " + _pairs_text(pen, verbose))
        for w in self.warnings:
            lines.append("warning: " + w)
        return "\n".join(lines)


def _pairs_text(pairs, verbose: bool = False) -> str:
    by_arm: dict[str, list[int]] = {}
    for k, n in pairs:
        by_arm.setdefault(n, []).append(k)
    return "; ".join(f"arm {n!r}: {poses_text(ks, verbose=verbose)}" for n, ks in by_arm.items())


def _arm_entry(a) -> dict:
    """An arm of result.json's "arms": what verification loads its robot from."""
    d = {"name": a.name, "robot": a.robot, "limits": _limits_name(a), "T_o_e": _mat(a.T_o_e)}
    d |= {k: getattr(a, k) for k in ("base_link", "tip_link") if getattr(a, k)}
    if a.joint_limits is not None:
        d["joint_limits_deg"] = [[exact_degrees(lo), exact_degrees(hi)] for lo, hi in a.joint_limits]
    return d


def _limits_name(arm) -> str:
    if arm.limits:
        return arm.limits
    return arm.load_robot().limit_set


def _mat(T) -> list:
    return [[float(x) for x in row] for row in np.asarray(T)]


def write_result(result: PlacementResult, out_dir) -> Path:
    """Write ``out_dir/result.json`` atomically (temp file + os.replace). Returns its path."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "result.json"
    write_json_atomic(result.to_dict(), path)
    return path


def read_result(path) -> PlacementResult:
    """The :class:`PlacementResult` in a result.json (a file or the directory holding it);
    every field checked, errors name the file and the field."""
    from jaxsoft.reading import read_json

    path = _result_path(path)
    data = read_json(path, what="a placement result.json (from `jaxsoft place CONFIG --out DIR`)")
    return PlacementResult.from_dict(data, source=str(path))


def _result_path(path) -> Path:
    path = Path(path)
    return path / "result.json" if path.is_dir() else path


def _task_of(d: dict, source: str) -> PlacementTask:
    t = d["task"]
    if not isinstance(t, dict):
        raise InputDataError(f"{source}: field 'task': expected the task config (a table), got {t!r}")
    try:
        # The task keeps the source it was loaded from; errors name the result file.
        return task_from_dict({k: v for k, v in t.items() if k != "source"}, source=str(t.get("source", source)),
                              default_name="task")
    except ConfigError as exc:
        raise InputDataError(f"{source}: field 'task.{exc.field}': {exc.problem}") from None


def _base_vars(bases, j: int, arm: str, source: str) -> np.ndarray:
    """(6,) x, y, z [m], a, b, c [rad] of ``bases[j]`` (arm ``arm``), checked against its matrix."""
    if not isinstance(bases, list) or j >= len(bases) or bases[j].get("arm") != arm:
        raise InputDataError(f"{source}: field 'bases[{j}]': expected the base of arm {arm!r} (bases in arm order)")
    b = bases[j]
    v = np.concatenate([np.array(b["xyz"], float), [math.radians(float(e)) for e in b["euler_xzx_deg"]]])
    if v.shape != (6,):
        raise InputDataError(f"{source}: field 'bases[{j}]': xyz and euler_xzx_deg need 3 numbers each")
    T = np.array(b["matrix"], float)
    if T.shape != (4, 4):
        raise InputDataError(f"{source}: field 'bases[{j}].matrix': expected a 4x4 matrix, got shape {T.shape}")
    err = float(np.abs(pose_xyz_euler(v[:3], v[3:]) - T).max())
    if not err <= MATRIX_ATOL:
        raise InputDataError(f"{source}: field 'bases[{j}].matrix': contradicts its xyz and euler_xzx_deg (by up "
                             f"to {err:.3g}); edit both or neither")
    return v


def _grasp_vars(grasps, task: PlacementTask, source: str) -> np.ndarray:
    """(A, 6) grasp variables [m, rad] of result.json's ``grasps`` (absent: an older result,
    the task's fixed values), each checked against its T_o_e."""
    from jaxsoft.placement.config import GRASP_KEYS

    if grasps is None:
        return np.array([[v.value for v in a.grasp_vars] for a in task.arms])
    if not isinstance(grasps, list) or len(grasps) != task.n_arms:
        raise InputDataError(f"{source}: field 'grasps': expected {task.n_arms} entries (one per arm, in arm order)")
    out = []
    for j, (a, e) in enumerate(zip(task.arms, grasps)):
        if not isinstance(e, dict) or e.get("arm") != a.name:
            raise InputDataError(f"{source}: field 'grasps[{j}]': expected the grasp of arm {a.name!r}")
        off = e["offsets"]
        g = np.array([math.radians(float(off[k])) if k.endswith("_deg") else float(off[k]) for k in GRASP_KEYS])
        T = np.array(e["T_o_e"], float)
        err = float(np.abs(a.grasp_at(g) - T).max()) if T.shape == (4, 4) else math.inf
        if not err <= MATRIX_ATOL:
            raise InputDataError(f"{source}: field 'grasps[{j}].T_o_e': contradicts the task's grasp offset by its "
                                 f"offsets (by up to {err:.3g}); edit both or neither")
        out.append(g)
    return np.stack(out)


def _pose_table(poses, task: PlacementTask, source: str) -> tuple[np.ndarray, np.ndarray]:
    """(status (K, A) int8, values (K, A)) from result.json's ``poses``."""
    if not isinstance(poses, list) or len(poses) != task.n_poses:
        raise InputDataError(f"{source}: field 'poses': expected {task.n_poses} entries (one per object pose)")
    status = np.empty((task.n_poses, task.n_arms), np.int8)
    values = np.empty((task.n_poses, task.n_arms))
    for k, p in enumerate(poses):
        for i, e in enumerate(p["arms"]):
            try:
                status[k, i] = PoseStatus.from_label(e["status"])
            except ValueError as exc:
                raise InputDataError(f"{source}: field 'poses[{k}].arms[{i}].status': {exc}") from None
            values[k, i] = float(e["score"])
    return status, values
