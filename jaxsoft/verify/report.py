"""The result of verifying a placement: per arm its tracking of the poses (a path: one
joint path; a set: each pose on its own) and its check, for a set the paths planned
through it (thesis exp. 6: the corner-to-corner diagonals), optionally the perturbation
study; ``verify.json`` is :meth:`VerifyReport.to_dict`."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from jaxsoft.tracking import ArmTracking, PathCheck, check_path, poses_text
from jaxsoft.verify.perturb import PerturbationStudy

# Thesis Sec. 4.3, experiment 6 (the 0.5 m cube): of the four corner-to-corner paths, three
# stayed within 8.5 deg of orientation error, one reached 18 deg (Kaa, in one corner).
THESIS_EXP6_DIAGONALS = "three of four within 8.5 deg, one at 18 deg (Kaa)"


@dataclass(frozen=True)
class ArmReport:
    """One arm: its name, its tracking from the placed base (batch shape (K,)), whether the
    poses were a path or a set, the poses failing per-pose criteria ((name, poses), ...),
    and the :class:`~jaxsoft.tracking.PathCheck` of all that."""

    arm: str
    tracking: ArmTracking
    kind: str = "path"
    failed: tuple = ()

    @property
    def robot(self) -> str:
        return self.tracking.robot

    @property
    def check(self) -> PathCheck:
        return check_path(self.tracking, self.kind).with_failures(self.failed)

    def pose_rows(self) -> list[dict]:
        t = self.tracking
        return [{"index": k, "reached": bool(t.reached[k]), "pos_err_m": float(t.pos_err[k]),
                 "rot_err_deg": float(np.degrees(t.rot_err[k])), "jump_deg": float(np.degrees(t.jump[k])),
                 "manipulability": float(t.manipulability[k]), "q": [float(x) for x in t.q[k]],
                 "p_desired": [float(x) for x in t.p_des[k]], "p_achieved": [float(x) for x in t.p_act[k]]}
                for k in range(t.q.shape[0])]

    def to_dict(self) -> dict:
        return {"arm": self.arm, "robot": self.robot} | self.check.to_dict() | {"poses": self.pose_rows()}

    @classmethod
    def from_dict(cls, d: dict) -> ArmReport:
        """Inverse of :meth:`to_dict`: the tracking from the pose rows."""
        rows = d["poses"]
        col = lambda key: np.asarray([r[key] for r in rows], float)  # noqa: E731
        jumps = set(d["jumps_at_poses"])
        t = ArmTracking(robot=d["robot"], q=col("q"), reached=np.asarray([r["reached"] for r in rows], bool),
                        smooth=np.asarray([k not in jumps for k in range(len(rows))], bool),
                        jump=np.radians(col("jump_deg")), pos_err=col("pos_err_m"), rot_err=np.radians(col("rot_err_deg")),
                        manipulability=col("manipulability"), p_des=col("p_desired"), p_act=col("p_achieved"))
        failed = tuple((str(k), tuple(int(i) for i in v)) for k, v in dict(d.get("failed") or {}).items() if v)
        return cls(arm=d["arm"], tracking=t, kind=str(d.get("kind", "path")), failed=failed)


class _AllArms:
    """The worst of the per-arm checks of a report whose ``arms`` are :class:`ArmReport` objects."""

    arms: tuple

    @property
    def max_pos_err_m(self) -> float:
        return max(a.check.max_pos_err_m for a in self.arms)

    @property
    def max_rot_err_deg(self) -> float:
        return max(a.check.max_rot_err_deg for a in self.arms)

    @property
    def all_reached(self) -> bool:
        return all(a.check.all_reached for a in self.arms)

    @property
    def follows(self) -> bool:
        """Every arm reaches every pose without a joint jump."""
        return all(a.check.follows for a in self.arms)


@dataclass(frozen=True)
class PathReport(_AllArms):
    """A path planned through a set (a grid's diagonal, or a task's [[check.paths]]): its
    name and one :class:`ArmReport` per arm (a joint path along it)."""

    name: str
    arms: tuple

    @property
    def n_poses(self) -> int:
        return int(self.arms[0].tracking.reached.shape[0])

    def to_dict(self) -> dict:
        return {"name": self.name, "n_poses": self.n_poses, "max_pos_err_m": self.max_pos_err_m,
                "max_rot_err_deg": self.max_rot_err_deg, "arms": [a.to_dict() for a in self.arms]}

    @classmethod
    def from_dict(cls, d: dict) -> PathReport:
        return cls(name=str(d["name"]), arms=tuple(ArmReport.from_dict(a) for a in d["arms"]))


@dataclass(frozen=True)
class VerifyReport(_AllArms):
    """Verification of a placement (:func:`jaxsoft.verify.verify_placement`).

    source: the placement's file or name; n_poses: K; settings: the seed and the joint-path
    planner's options; arms: one :class:`ArmReport` per arm; timings [s]; perturbation:
    the study, if one was run; plots: the PNG files written; kind: "path" or "set" (the
    task's poses); paths: for a set, a :class:`PathReport` per path planned through it;
    clearance: the smallest clearance along the poses per arm pair and per arm against the
    object and the scene (:class:`jaxsoft.collision.ClearanceSummary`; None: not checked).
    """

    source: str
    n_poses: int
    settings: dict
    arms: tuple
    timings: dict
    perturbation: PerturbationStudy | None = None
    plots: tuple = field(default=())
    kind: str = "path"
    paths: tuple = ()
    clearance: object = None

    def to_dict(self) -> dict:
        out = {"source": self.source, "kind": self.kind, "n_poses": self.n_poses, "settings": dict(self.settings),
               "arms": [a.to_dict() for a in self.arms], "max_pos_err_m": self.max_pos_err_m,
               "max_rot_err_deg": self.max_rot_err_deg, "all_reached": self.all_reached, "follows": self.follows}
        if self.paths:
            out["paths"] = [p.to_dict() for p in self.paths]
        if self.clearance is not None:
            out["clearance"] = self.clearance.to_dict()
        if self.perturbation is not None:
            out["perturb"] = self.perturbation.to_dict([a.check for a in self.arms])
        out["timings"] = {k: float(v) for k, v in self.timings.items()}
        if self.plots:
            out["plots"] = [str(p) for p in self.plots]
        return out

    @classmethod
    def from_dict(cls, d: dict) -> VerifyReport:
        """Inverse of :meth:`to_dict` (e.g. of a ``verify.json``)."""
        from jaxsoft.collision import ClearanceSummary

        return cls(source=d["source"], n_poses=int(d["n_poses"]), settings=dict(d.get("settings", {})),
                   arms=tuple(ArmReport.from_dict(a) for a in d["arms"]), timings=dict(d.get("timings", {})),
                   perturbation=PerturbationStudy.from_dict(d["perturb"]) if d.get("perturb") else None,
                   plots=tuple(d.get("plots", ())), kind=str(d.get("kind", "path")),
                   paths=tuple(PathReport.from_dict(p) for p in d.get("paths", [])),
                   clearance=ClearanceSummary.from_dict(d["clearance"]) if d.get("clearance") else None)

    def summary(self, verbose: bool = False) -> str:
        """Human-readable summary: a table per arm, a set's paths beside the thesis's
        numbers, the perturbation study, timings. Missed poses as counts and ranges
        (``verbose``: every range)."""
        K = self.n_poses
        what = "a set: each pose on its own" if self.kind == "set" else "a path"
        lines = [f"verify {self.source}: {K:,} poses ({what})"]
        lines.extend(_arm_table(self.arms, verbose))
        if self.clearance is not None and self.clearance.all:
            lines.append("smallest clearance along the poses (capsules; contact below "
                         f"{1e3 * self.clearance.margin_m:g} mm):")
            lines += ["  " + ln for ln in self.clearance.text().splitlines()]
        if self.paths:
            lines.append(f"paths through the set (joint paths planned along each; thesis exp. 6: "
                         f"{THESIS_EXP6_DIAGONALS}):")
            lines.append(f"  {'path':<30}{'arm':<10}{'reached':>10}{'max pos mm':>12}{'max rot deg':>13}"
                         f"{'max jump deg':>14}")
            for p in self.paths:
                for a in p.arms:
                    c = a.check
                    n = p.n_poses
                    lines.append(f"  {p.name:<30}{a.arm:<10}{n - len(c.unreached_poses):>6}/{n:<3}"
                                 f"{1e3 * c.max_pos_err_m:>12.2f}{c.max_rot_err_deg:>13.2f}{c.max_jump_deg:>14.1f}")
            worst = sorted(p.max_rot_err_deg for p in self.paths)
            lines.append("  worst orientation error per path [deg]: " + ", ".join(f"{w:.2f}" for w in worst))
        if self.perturbation is not None:
            lines.extend(self._perturbation_lines())
        t = self.timings
        lines.append(f"time: {'solve' if self.kind == 'set' else 'plan'} {t['plan_s']:.1f} s"
                     + (f", paths {t['paths_s']:.1f} s" if "paths_s" in t else "")
                     + (f", perturbation {t['perturb_s']:.1f} s" if "perturb_s" in t else ""))
        return "\n".join(lines)

    def _perturbation_lines(self) -> list[str]:
        p = self.perturbation.to_dict([a.check for a in self.arms])
        al = p["all_arms"]

        def dist(d, scale=1.0):
            return f"{scale * d['median']:.3f}", f"{scale * d['p10']:.3f}", f"{scale * d['p90']:.3f}"

        pm, p10, p90 = dist(al["perturbed_max_pos_err_m"], 1e3)
        rm, r10, r90 = dist(al["perturbed_max_rot_err_deg"])
        lines = [f"perturbation study: {p['n']} designs, offsets up to {p['max_m']:g} m and {p['max_deg']:g} deg",
                 f"  worst position error: optimum {1e3 * al['optimum_max_pos_err_m']:.3f} mm, perturbed median "
                 f"{pm} mm (p10 {p10}, p90 {p90})",
                 f"  worst orientation error: optimum {al['optimum_max_rot_err_deg']:.3f} deg, perturbed median "
                 f"{rm} deg (p10 {r10}, p90 {r90})"]
        for name, a in p["arms"].items():
            lines.append(f"  {name}: min manipulability optimum {a['optimum']['min_manipulability']:.3g}, perturbed "
                         f"median {a['perturbed']['min_manipulability']['median']:.3g}; unreached poses optimum "
                         f"{a['optimum']['unreached_poses']}, perturbed median {a['perturbed']['unreached_poses']['median']:g}")
        return lines


def _arm_table(arms, verbose: bool) -> list[str]:
    lines = [f"{'arm':<12}{'robot':<14}{'reached':>11}{'max pos mm':>12}{'mean pos mm':>13}"
             f"{'max rot deg':>13}{'max jump deg':>14}{'min w':>9}"]
    for a in arms:
        c = a.check
        K = c.n_poses
        # a set's smallest can be tiny (a pose at the edge of the workspace): significant digits
        w = "" if c.min_manipulability is None else f"{c.min_manipulability:>9.3g}"
        lines.append(f"{a.arm:<12}{a.robot:<14}{K - len(c.missed_poses):>6}/{K:<4}{1e3 * c.max_pos_err_m:>12.3f}"
                     f"{1e3 * c.mean_pos_err_m:>13.3f}{c.max_rot_err_deg:>13.3f}{c.max_jump_deg:>14.1f}{w}")
        if c.unreached_poses:
            lines.append(f"  NOT REACHED (IK tolerance): {poses_text(c.unreached_poses, verbose=verbose)}")
        for name, poses in c.failed:
            lines.append(f"  {name} below its floor: {poses_text(poses, verbose=verbose)}")
        if c.jumps_at_poses:
            lines.append(f"  joint jumps above the bound: {poses_text(c.jumps_at_poses, verbose=verbose)}")
    return lines
