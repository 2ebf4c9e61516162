"""The IK check of a placement: the tables' verdict, confirmed by joint paths (and repaired).

The objective (Algorithm 5) judges reachability by 6-D bins (default 0.1 m and 30 deg), so
a design it rates "reached" can still miss a pose by centimetres once the arm has to hit
it exactly within its joint limits, or reach every pose only by flipping a wrist between
two of them. The thesis found this afterwards (Sec. 4.3); here it is checked before the
result is written and, where it fails, repaired (beyond the thesis):

1. Plan each arm's joint path along the object path from the GA's design
   (:func:`jaxsoft.tracking.track_path`, the planner and measurement ``jaxsoft verify``
   uses too). An arm *follows* the path when IK meets its tolerances at every pose and no
   joint changes by more than the jump bound between neighbouring poses.
2. For an arm that does not, search its own base variables only. Each round samples
   candidates uniformly around the current centre (the GA's perturbation sizes, doubled
   every round), ranks them by the arm's part of the score (:func:`arm_scores`: its pose
   values and separable terms, coupled terms whole; no more penalised poses than before),
   and plans paths for ``n_checked`` of them in one batched call. The best-scoring
   candidate that follows the path wins; if none does, the candidate closest to following
   (fewest missed poses, then jumps, then error) becomes the next centre.

Arms are checked in task order, each from the design the previous ones left.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.geometry_np import rotation_angle
from jaxsoft.placement.objective import PlacementObjective, arm_scores, design_bases
from jaxsoft.placement.result import ArmIKCheck, IKCheck, failing_text
from jaxsoft.placement.task import PlacementTask
from jaxsoft.progress import CancelFlag, ProgressFn, check_cancelled, report
from jaxsoft.tracking import PathCheck, check_paths, track_path

log = logging.getLogger(__name__)

_arm_scores = jax.jit(arm_scores, static_argnames=("arm",))


@dataclass(frozen=True)
class SearchSettings:
    """How hard the IK check searches for a base that follows (module docstring).

    rounds: search rounds per failing arm (the sampling box doubles every round);
    n_sampled: candidates scored by the objective per round; n_checked: of those, how many
    get their paths planned (half the best-scoring, half drawn from the rest).
    """

    rounds: int = 4
    n_sampled: int = 2048
    n_checked: int = 32


@dataclass(frozen=True)
class ArmProblem:
    """Everything one arm's check and search use: its index and robot, the object path and
    grasp, which entries of the design vector are its free variables (idx), the search box
    and perturbation sizes (D,), and the path planner's keyword arguments."""

    task: PlacementTask
    obj: PlacementObjective
    arm: int
    robot: object
    idx: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    perturb: np.ndarray
    plan_kwargs: dict


def check_ik(task: PlacementTask, obj: PlacementObjective, x, lower, upper, perturb, *, key,
             search: SearchSettings = SearchSettings(), jump_margin: float = 0.75,
             progress: ProgressFn | None = None, cancel: CancelFlag | None = None, **plan_kwargs) -> IKCheck:
    """Check that every arm follows the object path from design ``x`` and move the bases
    of the arms that do not (module docstring).

    Args:
        task: the placement task (arms, grasps, object poses); obj: its objective.
        x: (D,) the design (free variables); lower, upper, perturb: (D,) the search box and
            the GA's perturbation sizes.
        key: ``jax.random`` key (candidates and IK restarts).
        search: how many rounds and candidates the search of a failing arm uses.
        jump_margin: the check bounds joint jumps by this fraction of ``max_jump_rad``.
        progress: "ik_check" events, one per arm; cancel: checked between arms and rounds.
        plan_kwargs: passed to :func:`jaxsoft.joint_paths.plan_joint_path` (tolerances, max_jump_rad).

    Returns:
        :class:`~jaxsoft.placement.result.IKCheck`: the design and what happened to each arm.
    """
    t0 = time.perf_counter()
    plan_kwargs = _with_jump_margin(plan_kwargs, jump_margin)
    x_ga = np.asarray(x, np.float64)
    x = x_ga.copy()
    reports = []
    for i in range(task.n_arms):
        check_cancelled(cancel, "the IK check")
        prob = arm_problem(task, obj, i, lower, upper, perturb, plan_kwargs)
        r, x = check_arm(prob, x, key=jax.random.fold_in(key, i), search=search, progress=progress, cancel=cancel)
        reports.append(r)
        report(progress, "ik_check", i + 1, task.n_arms)
    return IKCheck(x=x, x_ga=x_ga, arms=tuple(reports), time_s=time.perf_counter() - t0)


def _with_jump_margin(plan_kwargs: dict, jump_margin: float) -> dict:
    # A margin on the jump bound: the planner's restarts are random, and ``jaxsoft verify``
    # draws other numbers than this check, so a path that only just passes here may not there.
    from jaxsoft.joint_paths import DEFAULT_MAX_JUMP_RAD

    plan_kwargs = dict(plan_kwargs)
    return {"max_jump_rad": jump_margin * plan_kwargs.pop("max_jump_rad", DEFAULT_MAX_JUMP_RAD)} | plan_kwargs


def arm_problem(task: PlacementTask, obj: PlacementObjective, arm: int, lower, upper, perturb,
                plan_kwargs: dict) -> ArmProblem:
    """The :class:`ArmProblem` of arm ``arm``."""
    spec = task.arms[arm]
    free = np.asarray(obj.free).reshape(obj.n_arms, 6)[arm]
    idx = np.asarray(obj.src).reshape(obj.n_arms, 6)[arm][free]
    return ArmProblem(task, obj, arm, spec.load_robot(), idx,
                      *(np.asarray(a, np.float64) for a in (lower, upper, perturb)), plan_kwargs)


def check_arm(prob: ArmProblem, x: np.ndarray, *, key, search: SearchSettings = SearchSettings(),
              progress: ProgressFn | None = None, cancel: CancelFlag | None = None) -> tuple[ArmIKCheck, np.ndarray]:
    """Check one arm from design x (D,) and, if it does not follow, search its base.
    Returns (what happened, the design with this arm's base as found)."""
    name = prob.task.arms[prob.arm].name
    before, before_q = plan_paths(prob, x[None], jax.random.fold_in(key, 0))
    before, before_q = before[0], before_q[0]
    sc0, pen0 = (np.asarray(v) for v in _arm_scores(prob.obj, jnp.asarray(x[None], prob.obj.p_w_e.dtype), prob.arm))
    score0, pen0 = float(sc0[0]), int(pen0[0])
    found = SearchOutcome(x, before, before_q, score0, 0)
    if not before.follows and prob.idx.size:
        msg = (f"IK check: arm {name!r} does not follow the path from the GA's base ({failing_text(before)}); "
               "searching nearby bases")
        log.info(msg)
        report(progress, "ik_check", prob.arm, prob.task.n_arms, msg)
        found = search_base(prob, found, pen0, key=key, search=search, cancel=cancel)
    T0, T1 = design_arm_bases(prob, np.stack([x, found.x]))
    return ArmIKCheck(arm=name, before=before, after=found.check, moved_m=float(np.linalg.norm(T1[:3, 3] - T0[:3, 3])),
                      moved_deg=float(np.degrees(rotation_angle(T0[:3, :3].T @ T1[:3, :3]))),
                      score_before=score0, score_after=found.score, candidates_checked=found.checked,
                      T_w_a_before=T0, T_w_a_after=T1, q=found.q), found.x


@dataclass(frozen=True)
class SearchOutcome:
    """Where one arm's search stands: the design x (D,), the check and joint path q (K, n)
    from it, the arm's score there, and how many candidate bases were path-checked."""

    x: np.ndarray
    check: PathCheck
    q: np.ndarray
    score: float
    checked: int


def search_base(prob: ArmProblem, start: SearchOutcome, pen0: int, *, key, search: SearchSettings,
                cancel: CancelFlag | None = None) -> SearchOutcome:
    """Move the arm's base until its path follows (module docstring, step 2); the best
    found (``start`` if nothing is better)."""
    best, center, checked = start, start.x, 0
    for r in range(search.rounds):
        check_cancelled(cancel, "the IK check")
        X, sc = candidate_designs(prob, center, pen0, key=key, round_=r, search=search)
        if not len(X):
            continue
        checks, qs = plan_paths(prob, X, jax.random.fold_in(key, r + 1))
        checked += len(X)
        ok = [j for j, c in enumerate(checks) if c.follows]
        if ok:
            j = max(ok, key=lambda j: sc[j])
            return SearchOutcome(X[j], checks[j], qs[j], float(sc[j]), checked)
        j = min(range(len(checks)), key=lambda j: (badness(checks[j]), -sc[j]))
        if badness(checks[j]) < badness(best.check):  # closest to following: the next centre
            center = X[j]
            best = SearchOutcome(X[j], checks[j], qs[j], float(sc[j]), checked)
    return SearchOutcome(best.x, best.check, best.q, best.score, checked)


def candidate_designs(prob: ArmProblem, center: np.ndarray, pen0: int, *, key, round_: int,
                      search: SearchSettings) -> tuple[np.ndarray, np.ndarray]:
    """Round ``round_``'s candidate designs for the arm: (X (C, D), their arm scores (C,)),
    C <= n_checked, sampled in the perturbation box times 2**round_ around ``center``."""
    idx = prob.idx
    u = np.asarray(jax.random.uniform(jax.random.fold_in(key, 1000 + round_), (search.n_sampled, idx.size),
                                      minval=-1.0, maxval=1.0), np.float64) * prob.perturb[idx] * 2.0 ** round_
    X = np.repeat(center[None], search.n_sampled, 0)
    X[:, idx] = np.clip(center[idx] + u, prob.lower[idx], prob.upper[idx])
    sc, pen = (np.asarray(v) for v in _arm_scores(prob.obj, jnp.asarray(X, prob.obj.p_w_e.dtype), prob.arm))
    admissible = np.nonzero(pen <= pen0)[0]
    # Half the best by score, half drawn from the rest: the bins' ranking says little
    # about which bases keep the joints clear of their limits.
    order = admissible[np.argsort(-sc[admissible])]
    n_top = min(search.n_checked // 2, order.size)
    rest = order[n_top:]
    pick = np.asarray(jax.random.permutation(jax.random.fold_in(key, 2000 + round_), rest.size))
    top = np.concatenate([order[:n_top], rest[pick[:search.n_checked - n_top]]])
    return X[top], sc[top]


def design_arm_bases(prob: ArmProblem, X) -> np.ndarray:
    """The arm's base T_w_a (C, 4, 4) in designs X (C, D), float64."""
    return np.asarray(design_bases(prob.obj, jnp.asarray(X, prob.obj.p_w_e.dtype)), np.float64)[:, prob.arm]


def plan_paths(prob: ArmProblem, X, key) -> tuple[list[PathCheck], np.ndarray]:
    """Plan the arm's joint path from its base in each design X (C, D): (a PathCheck per
    design, joint paths q (C, K, n))."""
    spec = prob.task.arms[prob.arm]
    t = track_path(prob.robot, design_arm_bases(prob, X), prob.task.object_poses, spec.T_o_e, key=key,
                   **prob.plan_kwargs)
    return check_paths(t), np.asarray(t.q, np.float64)


def badness(c: PathCheck) -> tuple:
    """How far a path is from following: (poses missed, jumps, worst error [m])."""
    return (len(c.unreached_poses), len(c.jumps_at_poses), c.max_pos_err_m)


__all__ = ["ArmProblem", "SearchOutcome", "SearchSettings", "check_ik", "check_arm", "search_base",
           "candidate_designs", "plan_paths"]
