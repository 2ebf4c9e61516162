"""IK check and refinement of a placement: the tables' verdict, confirmed by joint paths.

The objective (Algorithm 5) judges reachability by 6-D bins (default 0.1 m and 30 deg), so
a design it rates "reached" can still miss a pose by centimetres once the arm has to hit
it exactly within its joint limits, or reach every pose only by flipping a wrist between
two of them. The thesis found this afterwards (Sec. 4.3); here it is checked before the
result is written and, where it fails, repaired (beyond the thesis):

1. Plan each arm's joint path along the object path from the GA's design
   (:func:`jaxsoft.verify.track_arm`, the same planner and measurement ``jaxsoft verify``
   uses). An arm *follows* the path when IK meets its tolerances at every pose and no
   joint changes by more than the jump bound between neighbouring poses.
2. For an arm that does not, search its own base variables only: the objective is a sum
   of per-arm terms (each arm's base affects only its own column), so one arm can be moved
   without touching the others' scores. Each round samples candidates uniformly around
   the current centre (the GA's perturbation sizes, doubled every round), ranks them by
   the arm's table score (no more penalised poses than before), and plans paths for the
   best ``n_checked`` of them in one batched call. The best-scoring candidate that follows
   the path wins; if none does, the candidate with the fewest failing poses becomes the
   next centre.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.placement.objective import PlacementObjective, arm_scores, design_bases
from jaxsoft.placement.task import BASE_VARS
from jaxsoft.progress import ProgressFn, report

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ArmCheck:
    """IK check of one arm's path from one base: poses where IK missed its tolerances,
    poses entered with a joint jump above the bound, and the worst errors of FK of the
    planned path [m, deg]."""

    unreached: tuple
    jumps: tuple
    max_pos_err_m: float
    max_rot_err_deg: float

    @property
    def follows(self) -> bool:
        return not self.unreached and not self.jumps

    def to_dict(self) -> dict:
        return {"follows": self.follows, "unreached_poses": list(self.unreached), "jumps_at_poses": list(self.jumps),
                "max_pos_err_m": self.max_pos_err_m, "max_rot_err_deg": self.max_rot_err_deg}


@dataclass(frozen=True)
class ArmRefinement:
    """What the check and refinement did to one arm: its check at the GA's design
    (``before``) and at the returned one (``after``), how far the base moved [m, deg],
    the arm's table score at both, and how many candidate bases were path-checked."""

    arm: str
    before: ArmCheck
    after: ArmCheck
    moved_m: float
    moved_deg: float
    score_before: float
    score_after: float
    candidates_checked: int

    def to_dict(self) -> dict:
        return {"arm": self.arm, "before": self.before.to_dict(), "after": self.after.to_dict(),
                "moved_m": self.moved_m, "moved_deg": self.moved_deg, "score_before": self.score_before,
                "score_after": self.score_after, "candidates_checked": self.candidates_checked}


@dataclass(frozen=True)
class Refinement:
    """Result of :func:`refine_design`: the design x (D,) and one :class:`ArmRefinement` per arm."""

    x: np.ndarray
    arms: tuple
    time_s: float

    @property
    def follows(self) -> bool:
        return all(a.after.follows for a in self.arms)

    def to_dict(self) -> dict:
        return {"follows": self.follows, "time_s": self.time_s, "arms": [a.to_dict() for a in self.arms]}


_arm_scores = jax.jit(arm_scores, static_argnames=("arm",))


def _checks(tracking) -> list:
    """ArmCheck per base of an ArmTracking with batch shape (C, K)."""
    out = []
    for c in range(tracking.reached.shape[0]):
        out.append(ArmCheck(unreached=tuple(int(k) for k in np.nonzero(~tracking.reached[c])[0]),
                            jumps=tuple(int(k) for k in np.nonzero(~tracking.smooth[c])[0]),
                            max_pos_err_m=float(tracking.pos_err[c].max()),
                            max_rot_err_deg=float(np.degrees(tracking.rot_err[c].max()))))
    return out


def _placed_arm(arm_spec, T_w_a):
    from jaxsoft.verify import PlacedArm

    return PlacedArm(name=arm_spec.name, robot=arm_spec.robot, limits=arm_spec.limits, T_o_e=arm_spec.T_o_e,
                     T_w_a=T_w_a, base_vars=np.zeros(6), free=BASE_VARS)


def refine_design(task, obj: PlacementObjective, x, lower, upper, perturb, *, key, rounds: int = 4,
                  n_sampled: int = 2048, n_checked: int = 32, jump_margin: float = 0.75,
                  progress: ProgressFn | None = None, **plan_kwargs) -> Refinement:
    """Check that every arm follows the object path from design ``x`` and move the bases
    of the arms that do not (module docstring).

    Args:
        task: the :class:`~jaxsoft.placement.task.PlacementTask` (arms, grasps, object poses).
        obj: its objective; x (D,) the design (free variables); lower, upper, perturb (D,)
            the search box and the GA's perturbation sizes.
        key: ``jax.random`` key (candidates and IK restarts).
        rounds: search rounds per failing arm (the sampling box doubles every round).
        n_sampled: candidates scored by the tables per round; n_checked: of those, the
            best-scoring ones whose paths are planned.
        jump_margin: the check bounds joint jumps by this fraction of ``max_jump_rad``.
        plan_kwargs: passed to :func:`jaxsoft.joint_paths.plan_joint_path` (tolerances, max_jump_rad).

    Returns:
        :class:`Refinement` (the refined design and what happened to each arm).
    """
    from jaxsoft.joint_paths import DEFAULT_MAX_JUMP_RAD
    from jaxsoft.verify import track_arm

    t0 = time.perf_counter()
    # A margin on the jump bound: the planner's restarts are random, and ``jaxsoft verify``
    # draws other numbers than this check, so a path that only just passes here may not there.
    plan_kwargs = {"max_jump_rad": jump_margin * plan_kwargs.pop("max_jump_rad", DEFAULT_MAX_JUMP_RAD)} | plan_kwargs
    x = np.asarray(x, np.float64).copy()
    lower, upper, perturb = (np.asarray(a, np.float64) for a in (lower, upper, perturb))
    free = np.asarray(obj.free).reshape(obj.n_arms, 6)
    src = np.asarray(obj.src).reshape(obj.n_arms, 6)
    dtype = obj.p_w_e.dtype

    def bases(X, i):
        return np.asarray(design_bases(obj, jnp.asarray(X, dtype)), np.float64)[:, i]

    def check(X, i, k):
        t = track_arm(_placed_arm(task.arms[i], None), task.object_poses, key=k, T_w_a=bases(X, i), **plan_kwargs)
        return _checks(t)

    def candidates(center, i, idx, pen0, k, r):
        """Round r's bases for arm i: (X (C, D) designs, their table scores (C,))."""
        u = np.asarray(jax.random.uniform(jax.random.fold_in(k, 1000 + r), (n_sampled, idx.size),
                                          minval=-1.0, maxval=1.0), np.float64) * perturb[idx] * 2.0 ** r
        X = np.repeat(center[None], n_sampled, 0)
        X[:, idx] = np.clip(center[idx] + u, lower[idx], upper[idx])
        sc, pen = (np.asarray(v) for v in _arm_scores(obj, jnp.asarray(X, dtype), i))
        admissible = np.nonzero(pen <= pen0)[0]
        # Half the best by table score, half drawn from the rest: the bins' ranking says
        # little about which bases keep the joints clear of their limits.
        order = admissible[np.argsort(-sc[admissible])]
        n_top = min(n_checked // 2, order.size)
        rest = order[n_top:]
        pick = np.asarray(jax.random.permutation(jax.random.fold_in(k, 2000 + r), rest.size))
        top = np.concatenate([order[:n_top], rest[pick[:n_checked - n_top]]])
        return X[top], sc[top]

    def search(x, i, idx, before, pen0, k):
        """Move arm i's base until its path follows: (x, check, table score, n checked)."""
        best = (x, before, None)
        center, center_bad, checked = x, _badness(before), 0
        for r in range(rounds):
            X, sc = candidates(center, i, idx, pen0, k, r)
            if not len(X):
                continue
            cands = check(X, i, jax.random.fold_in(k, r + 1))
            checked += len(X)
            ok = [j for j, c in enumerate(cands) if c.follows]
            if ok:
                j = max(ok, key=lambda j: sc[j])
                return X[j], cands[j], float(sc[j]), checked
            # None follows: the one closest to it (poses reached first, then jumps) is
            # the next centre.
            j = min(range(len(cands)), key=lambda j: (_badness(cands[j]), -sc[j]))
            if _badness(cands[j]) < center_bad:
                center, center_bad = X[j], _badness(cands[j])
                best = (center, cands[j], float(sc[j]))
        return (*best, checked)

    reports = []
    for i, arm in enumerate(task.arms):
        k_arm = jax.random.fold_in(key, i)
        before = check(x[None], i, jax.random.fold_in(k_arm, 0))[0]
        sc0, pen0 = _arm_scores(obj, jnp.asarray(x[None], dtype), i)
        s0, pen0 = float(sc0[0]), int(pen0[0])
        idx = src[i][free[i]]
        new_x, after, score, checked = x, before, s0, 0
        if not before.follows and idx.size:
            msg = (f"IK check: arm {arm.name!r} does not follow the path from the GA's base "
                   f"({_failing_text(before)}); searching nearby bases")
            log.info(msg)
            report(progress, "ik_check", i, task.n_arms, msg)
            new_x, after, score, checked = search(x, i, idx, before, pen0, k_arm)
            score = s0 if score is None else score
        T0, T1 = bases(x[None], i)[0], bases(new_x[None], i)[0]
        moved_deg = math.degrees(math.acos(np.clip((np.trace(T0[:3, :3].T @ T1[:3, :3]) - 1) / 2, -1.0, 1.0)))
        reports.append(ArmRefinement(arm=arm.name, before=before, after=after,
                                     moved_m=float(np.linalg.norm(T1[:3, 3] - T0[:3, 3])), moved_deg=moved_deg,
                                     score_before=s0, score_after=score, candidates_checked=checked))
        x = new_x
        report(progress, "ik_check", i + 1, task.n_arms)
    return Refinement(x=x, arms=tuple(reports), time_s=time.perf_counter() - t0)


def _badness(c: ArmCheck) -> tuple:
    return (len(c.unreached), len(c.jumps), c.max_pos_err_m)


def _failing_text(c: ArmCheck) -> str:
    parts = []
    if c.unreached:
        parts.append(f"misses poses {list(c.unreached)} by up to {1e3 * c.max_pos_err_m:.1f} mm / "
                     f"{c.max_rot_err_deg:.1f} deg")
    if c.jumps:
        parts.append(f"joint jumps at poses {list(c.jumps)}")
    return "; ".join(parts) or "follows"


def refinement_text(ref: Refinement) -> list:
    """Summary lines, one per arm."""
    lines = []
    for a in ref.arms:
        if a.before.follows:
            lines.append(f"IK check: {a.arm!r} follows the path (max {1e3 * a.after.max_pos_err_m:.2f} mm, "
                         f"{a.after.max_rot_err_deg:.2f} deg)")
            continue
        head = f"IK check: {a.arm!r} from the GA's base {_failing_text(a.before)}; "
        if a.after.follows:
            lines.append(head + f"moved {1e2 * a.moved_m:.1f} cm / {a.moved_deg:.1f} deg (table score "
                         f"{a.score_before:.2f} -> {a.score_after:.2f}): follows (max {1e3 * a.after.max_pos_err_m:.2f} mm, "
                         f"{a.after.max_rot_err_deg:.2f} deg)")
        else:
            lines.append(head + f"NO base found that follows it ({a.candidates_checked} checked); best: "
                         f"{_failing_text(a.after)}")
    return lines
