"""The perturbation study (thesis Figs. 4.19-4.21): how well the arms follow the path from
randomly perturbed bases, against the placement itself. Beyond the thesis, the study says
how often a perturbed design does worse, per arm and over all arms."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from jaxsoft.geometry_np import pose_xyz_euler
from jaxsoft.placement.task import BASE_VARS
from jaxsoft.tracking import ArmTracking, PathCheck
from jaxsoft.verify.placed import Placement


def perturb_bases(placement: Placement, n: int, *, key, max_m: float = 0.1, max_deg: float = 10.0) -> np.ndarray:
    """``n`` random perturbations of every arm's base: each free variable offset uniformly,
    up to ``max_m`` (x, y, z) and ``max_deg`` (XZX angles). Returns T_w_a (n, A, 4, 4)."""
    import jax

    A = len(placement.arms)
    u = np.asarray(jax.random.uniform(key, (n, A, 6), minval=-1.0, maxval=1.0), float)
    scale = np.array([max_m] * 3 + [math.radians(max_deg)] * 3)
    mask = np.array([[v in arm.free for v in BASE_VARS] for arm in placement.arms], float)  # (A, 6)
    v = np.stack([arm.base_vars for arm in placement.arms]) + u * scale * mask  # (n, A, 6)
    return pose_xyz_euler(v[..., :3], v[..., 3:])


@dataclass(frozen=True)
class PerturbedArm:
    """One arm's numbers over the N perturbed designs, each (N,): its worst position [m]
    and orientation [deg] error along the path, its unreached poses (a count) and its
    smallest manipulability."""

    arm: str
    max_pos_err_m: np.ndarray
    max_rot_err_deg: np.ndarray
    unreached_poses: np.ndarray
    min_manipulability: np.ndarray

    @classmethod
    def from_tracking(cls, arm: str, t: ArmTracking) -> PerturbedArm:
        """From the arm's tracking of batch shape (N, K)."""
        return cls(arm=arm, max_pos_err_m=t.pos_err.max(-1), max_rot_err_deg=np.degrees(t.rot_err.max(-1)),
                   unreached_poses=(~t.reached).sum(-1), min_manipulability=t.manipulability.min(-1))


def _distribution(x) -> dict:
    x = np.asarray(x, float)
    return {"median": float(np.median(x)), "p10": float(np.percentile(x, 10)), "p90": float(np.percentile(x, 90)),
            "min": float(x.min()), "max": float(x.max()), "all": [float(v) for v in x]}


@dataclass(frozen=True)
class PerturbationStudy:
    """N perturbed designs: the offsets' bounds [m, deg], the bases T_w_a (N, A, 4, 4) and
    one :class:`PerturbedArm` per arm. The comparison with the placement itself (its
    :class:`~jaxsoft.tracking.PathCheck` per arm) is derived in :meth:`to_dict`."""

    max_m: float
    max_deg: float
    bases: np.ndarray
    arms: tuple

    @property
    def n(self) -> int:
        return int(self.bases.shape[0])

    def worst_over_arms(self) -> tuple[np.ndarray, np.ndarray]:
        """Per design (N,): the worst position [m] and orientation [deg] error of any arm."""
        return (np.max([a.max_pos_err_m for a in self.arms], 0), np.max([a.max_rot_err_deg for a in self.arms], 0))

    def to_dict(self, optimum: list[PathCheck]) -> dict:
        """verify.json's ``perturb`` entry; ``optimum``: the placement's check per arm."""
        arms = {}
        for o, p in zip(optimum, self.arms):
            arms[p.arm] = {
                "optimum": {"max_pos_err_m": o.max_pos_err_m, "max_rot_err_deg": o.max_rot_err_deg,
                            "unreached_poses": len(o.unreached_poses), "min_manipulability": o.min_manipulability},
                "perturbed": {"max_pos_err_m": _distribution(p.max_pos_err_m),
                              "max_rot_err_deg": _distribution(p.max_rot_err_deg),
                              "unreached_poses": _distribution(p.unreached_poses),
                              "min_manipulability": _distribution(p.min_manipulability)},
                "fraction_perturbed_worse_pos": float(np.mean(p.max_pos_err_m > o.max_pos_err_m)),
                "fraction_perturbed_worse_rot": float(np.mean(p.max_rot_err_deg > o.max_rot_err_deg)),
            }
        opt_pos = max(o.max_pos_err_m for o in optimum)
        opt_rot = max(o.max_rot_err_deg for o in optimum)
        pos, rot = self.worst_over_arms()
        return {
            "n": self.n, "max_m": self.max_m, "max_deg": self.max_deg,
            "bases": [[np.asarray(T).tolist() for T in design] for design in self.bases],
            "arms": arms,
            "all_arms": {
                "optimum_max_pos_err_m": opt_pos, "optimum_max_rot_err_deg": opt_rot,
                "perturbed_max_pos_err_m": _distribution(pos), "perturbed_max_rot_err_deg": _distribution(rot),
                "optimum_better_than_median_pos": bool(opt_pos < np.median(pos)),
                "optimum_better_than_median_rot": bool(opt_rot < np.median(rot)),
            },
        }

    @classmethod
    def from_dict(cls, d: dict) -> PerturbationStudy:
        """Inverse of :meth:`to_dict` (the distributions' ``all`` lists are the data)."""
        arms = tuple(PerturbedArm(arm=name, **{k: np.asarray(a["perturbed"][k]["all"], float)
                                               for k in ("max_pos_err_m", "max_rot_err_deg", "min_manipulability")},
                                  unreached_poses=np.asarray(a["perturbed"]["unreached_poses"]["all"], int))
                     for name, a in d["arms"].items())
        return cls(max_m=float(d["max_m"]), max_deg=float(d["max_deg"]),
                   bases=np.asarray(d["bases"], float).reshape(-1, len(arms), 4, 4), arms=arms)
