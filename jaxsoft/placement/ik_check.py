"""The IK check of a placement: the tables' verdict, confirmed by IK (and repaired).

The objective (Algorithm 5) judges reachability by 6-D bins (default 0.1 m and 30 deg), so
a design it rates "reached" can still miss a pose by centimetres once the arm has to hit
it exactly within its joint limits, or reach every pose only by flipping a wrist between
two of them. The thesis found this afterwards (Sec. 4.3); here it is checked before the
result is written and, where it fails, repaired (beyond the thesis).

What is checked depends on the task's poses (``task.pose_order``):

- a **path** (ordered): each arm's joint path along the object path, planned by
  :func:`jaxsoft.tracking.track_path` (the planner ``jaxsoft verify`` uses too). The arm
  *follows* when IK meets its tolerances at every pose and no joint changes by more than
  the jump bound between neighbouring poses;
- a **set** (a workspace): every pose solved on its own (:func:`jaxsoft.tracking.reach_poses`,
  all poses of all candidate bases in few batched calls); no continuity between unrelated
  poses. The arm *reaches the set* when IK meets its tolerances at every pose.

Either way every pose must also pass the task's per-pose criteria
(:mod:`jaxsoft.placement.criteria`: manipulability and payload floors, and any passed in)
and keep the arm clear of the scene, the object and the arms checked before it
(:mod:`jaxsoft.placement.clearance`: a pose in contact is missed like an unreached one).

An arm that fails gets its own base variables searched (and its grasp variables, where
``[arms.grasp_offset]`` frees some: they are per arm too), in rounds. Each round samples
``n_sampled`` candidate bases (uniform in a box), ranks them by the arm's part of the
score (:func:`arm_scores`, admissible: no more table-penalised poses than before) and takes
``n_checked`` of them (half the best-scoring, half drawn from the rest: the bins' ranking
says little about joint limits). A path's candidates are planned (the best-scoring
``path_checked``; each only until every plan of it misses more poses than the best so
far, and none once a follower scores above the rest: exact savings, the same best; a
round's mean coverage then counts the poses not planned as missed); a set's are first ranked by a quick IK check (how much of a subsample
of the poses they reach, the poses the best base so far misses over-represented) and the
best few get the full check. A path is searched
locally (a box around the best base so far, doubling every round); a set may need its base
moved far, so it is searched in stages: ``coarse`` rounds over the arm's whole search
box, then ``fine`` rounds in a box that halves around the best so far. The best base
found wins: one that follows (for a path, the best-scoring of those), else the one
closest to following (fewest missed poses, then jumps, then error). Each round's
candidates and coverage are recorded and reported.

Arms are checked in task order, each from the design the previous ones left.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import jax
import numpy as np

from jaxsoft.compile_cache import cached_jit
from jaxsoft.geometry_np import rotation_angle
from jaxsoft.placement.clearance import ClearanceCheck
from jaxsoft.placement.criteria import PoseCriterion, task_criteria, with_criteria
from jaxsoft.placement.objective import PlacementObjective, arm_scores, design_bases
from jaxsoft.placement.poses import PoseGrid
from jaxsoft.placement.result import ArmIKCheck, IKCheck, SearchRound, failing_text
from jaxsoft.placement.task import PlacementTask
from jaxsoft.progress import CancelFlag, ProgressFn, check_cancelled, report
from jaxsoft.tracking import PathCheck, check_paths, reach_poses, track_paths

log = logging.getLogger(__name__)

# Compiled once per machine (the traces persist, compile_cache.cached_jit), the arm a traced
# index (one program for every arm), the designs in buckets of rows (one program per bucket):
# eager operations here compiled one small program each, 124 of them, seconds with an empty
# compilation cache and 1-2 s even from a warm one.
_arm_scores_jit = cached_jit(arm_scores)
_design_bases = cached_jit(design_bases)
ROW_BUCKET = 16  # designs per call of the small programs below are padded to a multiple of this


def _rows(n: int) -> int:
    """The padded row count of ``n`` designs: at least :data:`ROW_BUCKET`, else :func:`jaxsoft.ik.batch_bucket`."""
    from jaxsoft.ik import batch_bucket

    return max(ROW_BUCKET, batch_bucket(n))


def _pad_rows(X, dtype) -> tuple[jax.Array, int]:
    """Designs X (C, D) padded with copies of the last to :func:`_rows` (C) rows, as ``dtype``."""
    X = np.asarray(X)
    C = len(X)
    # converted on the host: a device-side conversion is one more small compile
    return jax.device_put(np.concatenate([X, np.repeat(X[-1:], _rows(C) - C, 0)]).astype(np.dtype(dtype))), C


def _arm_scores(obj: PlacementObjective, X, arm: int):
    """:func:`~jaxsoft.placement.objective.arm_scores` of designs X (C, D): (scores (C,), penalised poses (C,))."""
    Xp, C = _pad_rows(X, obj.p_w_e.dtype)
    sc, pen = _arm_scores_jit(obj, Xp, np.int32(arm))
    return np.asarray(sc)[:C], np.asarray(pen)[:C]


@dataclass(frozen=True)
class SearchSettings:
    """How hard the IK check searches for a base that passes (module docstring).

    rounds: local rounds of a path (the box doubles every round) and fine rounds of a set
    (the box halves, from 2**(rounds-1) perturbation sizes down to one); coarse_rounds: a
    set's rounds over the whole search box first; n_sampled: candidates scored by the
    objective per round; n_checked: of those, how many a set's round gives the quick IK
    check; n_full: how many of those get the full check; path_checked: how many a path's
    round plans (the best-scoring first; planner calls of 8); n_subsample: poses of a set's quick
    check (None: as many as fill one IK call with the candidates and the incumbent);
    quick_iters: IK iterations per attempt in it (the full check uses the planner's);
    refine: "sampled" (the rounds above) or "optax" (first a continuous refinement of the
    arm's design and path by gradient, :mod:`jaxsoft.placement.smooth_refine`, then the
    rounds from there if it does not follow); any name in :data:`SEARCHES`.
    """

    rounds: int = 4
    n_sampled: int = 2048
    n_checked: int = 31
    path_checked: int = 16
    coarse_rounds: int = 2
    n_full: int = 2
    n_subsample: int | None = None
    quick_iters: int = 40
    refine: str = "sampled"

    def subsample_size(self) -> int:
        from jaxsoft.tracking import SET_CHUNK

        return self.n_subsample or max(8, SET_CHUNK // (self.n_checked + 1))


@dataclass(frozen=True)
class ArmProblem:
    """Everything one arm's check and search use: its index and robot, the task (object
    poses, grasp, whether they are a path or a set), which entries of the design vector
    are its free variables (idx), the search box and perturbation sizes (D,), the IK
    settings (``plan_kwargs``: tolerances, restarts, jump bound) and the per-pose criteria."""

    task: PlacementTask
    obj: PlacementObjective
    arm: int
    robot: object
    idx: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    perturb: np.ndarray
    plan_kwargs: dict
    criteria: tuple = ()

    @property
    def is_set(self) -> bool:
        return self.task.is_set

    @property
    def name(self) -> str:
        return self.task.arms[self.arm].name


@dataclass(frozen=True)
class SearchOutcome:
    """Where one arm's search stands: the design x (D,), the check and configurations q
    (K, n) from it, the arm's score there, and how many candidate bases were fully checked."""

    x: np.ndarray
    check: PathCheck
    q: np.ndarray
    score: float
    checked: int


def check_ik(task: PlacementTask, obj: PlacementObjective, x, lower, upper, perturb, *, key,
             search: SearchSettings = SearchSettings(), jump_margin: float = 0.75,
             criteria: tuple[PoseCriterion, ...] = (), collisions: bool = True,
             progress: ProgressFn | None = None, cancel: CancelFlag | None = None, **plan_kwargs) -> IKCheck:
    """Check that every arm meets the object poses from design ``x`` (a path: follows it;
    a set: reaches every pose) and move the bases of the arms that do not (module docstring).

    Args:
        task: the placement task (arms, grasps, object poses, path or set, [check]); obj: its objective.
        x: (D,) the design (free variables); lower, upper, perturb: (D,) the search box and
            the GA's perturbation sizes.
        key: ``jax.random`` key (candidates and IK restarts).
        search: how many rounds and candidates the search of a failing arm uses.
        jump_margin: the check bounds joint jumps by this fraction of ``max_jump_rad``.
        criteria: per-pose criteria beyond the task's own ``[check]`` floors.
        collisions: check contact along the paths (:mod:`jaxsoft.placement.clearance`:
            arm-arm, and arm-object and arm-scene where the task's ``[collision]`` gives
            them) and report the clearances (``IKCheck.clearance``).
        progress: "ik_check" events, one per arm and one per search round; cancel:
            checked between arms and rounds.
        plan_kwargs: passed to :func:`jaxsoft.joint_paths.plan_joint_path` (tolerances,
            max_jump_rad, n_restarts, ...) and, for a set, to :func:`jaxsoft.ik.solve_ik`.

    Returns:
        :class:`~jaxsoft.placement.result.IKCheck`: the design and what happened to each arm.
    """
    t0 = time.perf_counter()
    plan_kwargs = _with_jump_margin(plan_kwargs, jump_margin)
    criteria = task_criteria(task) + tuple(criteria)
    coupled = ClearanceCheck.of_task(task) if collisions else None
    x_ga = np.asarray(x, np.float64)
    x = x_ga.copy()
    reports = []
    for i in range(task.n_arms):
        check_cancelled(cancel, "the IK check")
        # Contact: against the scene, the object and the paths of the arms accepted before this one.
        mine = () if coupled is None else coupled.criteria(i, {j: (a.T_w_a_after, a.q) for j, a in enumerate(reports)})
        prob = arm_problem(task, obj, i, lower, upper, perturb, plan_kwargs, criteria + mine)
        r, x = check_arm(prob, x, key=jax.random.fold_in(key, i), search=search, progress=progress, cancel=cancel)
        reports.append(r)
        report(progress, "ik_check", i + 1, task.n_arms, r.summary())
    clearance = None if coupled is None else coupled.summary([a.T_w_a_after for a in reports], [a.q for a in reports])
    return IKCheck(x=x, x_ga=x_ga, arms=tuple(reports), time_s=time.perf_counter() - t0, clearance=clearance)


def _with_jump_margin(plan_kwargs: dict, jump_margin: float) -> dict:
    # A margin on the jump bound: the planner's restarts are random, and ``jaxsoft verify``
    # draws other numbers than this check, so a path that only just passes here may not there.
    from jaxsoft.joint_paths import DEFAULT_MAX_JUMP_RAD

    plan_kwargs = dict(plan_kwargs)
    return {"max_jump_rad": jump_margin * plan_kwargs.pop("max_jump_rad", DEFAULT_MAX_JUMP_RAD)} | plan_kwargs


def arm_problem(task: PlacementTask, obj: PlacementObjective, arm: int, lower, upper, perturb,
                plan_kwargs: dict, criteria: tuple = ()) -> ArmProblem:
    """The :class:`ArmProblem` of arm ``arm``."""
    spec = task.arms[arm]
    free = np.asarray(obj.free).reshape(obj.n_arms, 6)[arm]
    idx = np.asarray(obj.src).reshape(obj.n_arms, 6)[arm][free]
    if obj.grasps_free:  # the arm's free grasp variables are searched with its base
        g_free = np.asarray(obj.grasp_free).reshape(obj.n_arms, 6)[arm]
        idx = np.concatenate([idx, np.asarray(obj.grasp_src).reshape(obj.n_arms, 6)[arm][g_free]])
    return ArmProblem(task, obj, arm, spec.load_robot(), idx,
                      *(np.asarray(a, np.float64) for a in (lower, upper, perturb)), plan_kwargs, tuple(criteria))


def check_arm(prob: ArmProblem, x: np.ndarray, *, key, search: SearchSettings = SearchSettings(),
              progress: ProgressFn | None = None, cancel: CancelFlag | None = None) -> tuple[ArmIKCheck, np.ndarray]:
    """Check one arm from design x (D,) and, if it fails, search its base.
    Returns (what happened, the design with this arm's base as found)."""
    what = "its poses" if prob.is_set else "its joint path"
    report(progress, "ik_check", prob.arm, prob.task.n_arms,
           f"IK check: arm {prob.name!r}: {what} from the GA's base ({prob.task.n_poses:,} poses) ...")
    before, before_q = full_check(prob, x[None], jax.random.fold_in(key, 0))
    before, before_q = before[0], before_q[0]
    # Scored in the candidates' batch shape (search.n_sampled rows): one compiled program.
    X0 = np.repeat(x[None], search.n_sampled, 0)
    sc0, pen0 = _arm_scores(prob.obj, X0, prob.arm)
    score0, pen0 = float(sc0[0]), int(pen0[0])
    found, rounds = SearchOutcome(x, before, before_q, score0, 0), ()
    if not before.follows and prob.idx.size:
        verb = "reach every pose" if prob.is_set else "follow the path"
        msg = (f"IK check: arm {prob.name!r} does not {verb} from the GA's base ({failing_text(before)}); "
               f"searching {'the whole box, then nearby' if prob.is_set else 'nearby bases'}")
        log.info(msg)
        report(progress, "ik_check", prob.arm, prob.task.n_arms, msg)
        if search.refine not in SEARCHES:
            raise ValueError(f"unknown base search {search.refine!r}: expected one of {', '.join(sorted(SEARCHES))}")
        found, rounds = SEARCHES[search.refine](prob, found, pen0, key=key, search=search, progress=progress,
                                                cancel=cancel)
    T0, T1 = design_arm_bases(prob, np.stack([x, found.x]))
    G0, G1 = design_arm_grasps(prob, np.stack([x, found.x]))
    return ArmIKCheck(arm=prob.name, before=before, after=found.check,
                      moved_m=float(np.linalg.norm(T1[:3, 3] - T0[:3, 3])),
                      moved_deg=float(np.degrees(rotation_angle(T0[:3, :3].T @ T1[:3, :3]))),
                      score_before=score0, score_after=found.score, candidates_checked=found.checked,
                      T_w_a_before=T0, T_w_a_after=T1, q=found.q, search=rounds,
                      **({"T_o_e_before": G0, "T_o_e_after": G1} if prob.obj.grasps_free else {})), found.x


def stages(prob: ArmProblem, search: SearchSettings) -> list[tuple[str, float | None]]:
    """The search's rounds as (stage, box scale in perturbation sizes, None = the whole box)."""
    if prob.is_set:
        return ([("coarse", None)] * search.coarse_rounds
                + [("fine", 2.0 ** (search.rounds - 1 - r)) for r in range(search.rounds)])
    return [("local", 2.0 ** r) for r in range(search.rounds)]


def search_base(prob: ArmProblem, start: SearchOutcome, pen0: int, *, key, search: SearchSettings,
                progress: ProgressFn | None = None,
                cancel: CancelFlag | None = None) -> tuple[SearchOutcome, tuple[SearchRound, ...]]:
    """Move the arm's base until it passes (module docstring): (the best found, ``start``
    if nothing is better; the record of every round)."""
    best, checked, rounds = start, 0, []
    plan = stages(prob, search)
    for r, (stage, scale) in enumerate(plan):
        check_cancelled(cancel, "the IK check")
        X, sc = candidate_designs(prob, best.x, pen0, key=key, round_=r, search=search, scale=scale,
                                  n=search.n_checked if prob.is_set else search.path_checked)
        if not len(X):
            continue
        kr = jax.random.fold_in(key, r + 1)
        if prob.is_set:
            poses = subsample(prob, best.check, search.subsample_size(), jax.random.fold_in(kr, 1))
            # The incumbent is scored on the same poses, so a quick fraction above it means progress.
            frac = quick_check(prob, np.concatenate([best.x[None], X]), poses, jax.random.fold_in(kr, 2), search)
            inc, frac = frac[0], frac[1:]
            pick = np.lexsort((-sc, -frac))[:search.n_full]
        else:  # a path is short: plan them (the planner alone: one compiled program per robot)
            poses, inc, frac = None, float(best.check.coverage or 0.0), None
            pick = np.arange(len(X))
        if prob.is_set:
            best, checks = _take_better(prob, best, X, sc, pick, jax.random.fold_in(kr, 3), checked)
        else:
            best, checks, pick = _plan_candidates(prob, best, X, sc, jax.random.fold_in(kr, 3), checked)
        checked += len(pick)
        best = SearchOutcome(best.x, best.check, best.q, best.score, checked)
        if frac is None:  # a path: the fraction of its poses each planned path reaches
            frac = np.array([1.0 - len(c.unreached_poses) / prob.task.n_poses for c in checks])
        rec = SearchRound(stage=stage, round=r, candidates=len(X),
                          poses=len(poses) if poses is not None else prob.task.n_poses, quick_best=float(frac.max()),
                          quick_mean=float(frac.mean()), quick_incumbent=float(inc), full_checked=len(pick),
                          best_coverage=float(best.check.coverage or 0.0))
        rounds.append(rec)
        report(progress, "ik_check", prob.arm, prob.task.n_arms, f"IK check: arm {prob.name!r}, {rec.text()}")
        if best.check.follows:
            break
    return best, tuple(rounds)


def _take_better(prob: ArmProblem, best: SearchOutcome, X, sc, pick, key, checked: int,
                 **plan_kwargs) -> tuple[SearchOutcome, list[PathCheck]]:
    """Fully check candidates X[pick] and keep the best of them and ``best`` (:func:`_rank`):
    (the best, the candidates' checks)."""
    checks, qs = full_check(prob, X[pick], key, **plan_kwargs)
    for j, c, q in zip(pick, checks, qs):
        if _rank(c, sc[j]) < _rank(best.check, best.score):
            best = SearchOutcome(X[j], c, q, float(sc[j]), checked + len(pick))
    return best, checks


def _plan_candidates(prob: ArmProblem, best: SearchOutcome, X, sc, key,
                     checked: int) -> tuple[SearchOutcome, list[PathCheck], np.ndarray]:
    """A path's round: plan candidates X (C, D) with scores sc (C,), in planner calls of
    :data:`~jaxsoft.tracking.PATH_CHUNK`, and keep the best (:func:`_rank`). Exact savings:
    a path is planned only until each of its plans misses more poses than the best so far
    (then it cannot rank above it), and once the best follows, the candidates left whose
    score is not above its own are not planned (a follower ranks by score). Returns (the
    best, the checks of the candidates planned, their indices)."""
    from jaxsoft.tracking import PATH_CHUNK

    checks, planned = [], []
    for c, start in enumerate(range(0, len(X), PATH_CHUNK)):
        part = np.arange(start, min(start + PATH_CHUNK, len(X)))
        if best.check.follows:
            part = part[sc[part] > best.score]
        if not part.size:
            continue
        best, got = _take_better(prob, best, X, sc, part, jax.random.fold_in(key, c), checked + len(planned),
                                 max_unreached=len(best.check.missed_poses))
        checks += got
        planned += list(part)
    return best, checks, np.asarray(planned, int)


# How a failing arm's base is searched, by SearchSettings.refine: name -> a function with
# search_base's signature (jaxsoft.placement.smooth_refine adds "optax").
SEARCHES = {"sampled": search_base}


def _rank(c: PathCheck, score: float) -> tuple:
    """Smaller is better: fewest missed poses, then jumps, then (a follower) the higher
    score, (else) the smaller worst error."""
    head = (len(c.missed_poses), len(c.jumps_at_poses))
    return head + ((0.0, -score) if c.follows else (c.max_pos_err_m, -score))


def candidate_designs(prob: ArmProblem, center: np.ndarray, pen0: int, *, key, round_: int,
                      search: SearchSettings, scale: float | None = 1.0,
                      n: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Round ``round_``'s candidate designs for the arm: (X (C, D), their arm scores (C,)),
    C <= n (default ``search.n_checked``), sampled uniformly in the perturbation box times
    ``scale`` around ``center`` (None: the arm's whole search box)."""
    n = search.n_checked if n is None else n
    idx = prob.idx
    u = np.asarray(jax.random.uniform(jax.random.fold_in(key, 1000 + round_), (search.n_sampled, idx.size),
                                      minval=-1.0, maxval=1.0), np.float64)
    X = np.repeat(center[None], search.n_sampled, 0)
    lo, hi = prob.lower[idx], prob.upper[idx]
    if scale is None:
        X[:, idx] = lo + 0.5 * (u + 1.0) * (hi - lo)
    else:
        X[:, idx] = np.clip(center[idx] + u * prob.perturb[idx] * scale, lo, hi)
    sc, pen = _arm_scores(prob.obj, X, prob.arm)
    admissible = np.nonzero(pen <= max(pen0, int(pen.min())))[0]
    # Half the best by score, half drawn from the rest: the bins' ranking says little
    # about which bases keep the joints clear of their limits.
    order = admissible[np.argsort(-sc[admissible])]
    n_top = min(n // 2, order.size)
    rest = order[n_top:]
    pick = np.asarray(jax.random.permutation(jax.random.fold_in(key, 2000 + round_), rest.size))
    top = np.concatenate([order[:n_top], rest[pick[:n - n_top]]])
    return X[top], sc[top]


def subsample(prob: ArmProblem, check: PathCheck, n: int, key) -> np.ndarray:
    """Pose indices of a set's quick check, sorted: a grid's corners, up to half the poses
    ``check`` (the best base so far) misses, the rest evenly spread over the set."""
    K = prob.task.n_poses
    if K <= n:
        return np.arange(K)
    picked = list(grid_corners(prob.task.pose_set)) if isinstance(prob.task.pose_set, PoseGrid) else []
    missed = np.setdiff1d(np.asarray(check.missed_poses, int), picked)
    if missed.size:
        perm = np.asarray(jax.random.permutation(key, missed.size))
        picked += list(missed[perm[:max(0, n // 2 - len(picked))]])
    rest = np.setdiff1d(np.arange(K), picked)
    need = max(0, n - len(picked))
    picked += list(rest[np.linspace(0, rest.size - 1, need).round().astype(int)]) if need and rest.size else []
    return np.unique(np.asarray(picked, int))


def grid_corners(grid: PoseGrid) -> tuple[int, ...]:
    """Indices of a grid's (up to 8) corner poses (x slowest, z fastest, as grid_poses)."""
    nx, ny, nz = grid.n
    return tuple(sorted({ix * ny * nz + iy * nz + iz for ix in (0, nx - 1) for iy in (0, ny - 1)
                         for iz in (0, nz - 1)}))


def design_arm_bases(prob: ArmProblem, X) -> np.ndarray:
    """The arm's base T_w_a (C, 4, 4) in designs X (C, D), float64."""
    Xp, C = _pad_rows(X, prob.obj.p_w_e.dtype)
    return np.asarray(_design_bases(prob.obj, Xp), np.float64)[:C, prob.arm]


def design_arm_grasps(prob: ArmProblem, X) -> np.ndarray:
    """The arm's grasp T_o_e (C, 4, 4) in designs X (C, D), float64 (the task's grasp
    offset by the design's grasp variables, :meth:`~jaxsoft.placement.task.ArmSpec.grasp_at`)."""
    spec, obj, X = prob.task.arms[prob.arm], prob.obj, np.asarray(X, np.float64)
    if not obj.grasps_free:
        return np.repeat(np.asarray(spec.grasp_at([v.value for v in spec.grasp_vars]))[None], len(X), 0)
    rows = slice(6 * prob.arm, 6 * prob.arm + 6)
    free = np.asarray(obj.grasp_free)[rows]
    g = np.where(free, X[:, np.asarray(obj.grasp_src)[rows]], np.asarray(obj.grasp_fixed, np.float64)[rows])
    return np.stack([spec.grasp_at(row) for row in g])


def tracked_poses(prob: ArmProblem, X, poses=None) -> tuple[np.ndarray, np.ndarray]:
    """What the arm tracks in designs X (C, D): (object poses, grasp) for the tracking
    functions. With every grasp fixed these are the task's object poses (K', 4, 4) and
    the arm's grasp; with free grasps the tip targets per design, T_w_o[k] T_o_e[c]
    (C, K', 4, 4), and the identity grasp. ``poses``: indices of a subset of the poses."""
    T_w_o = prob.task.object_poses if poses is None else prob.task.object_poses[poses]
    T_o_e = design_arm_grasps(prob, X)
    if not prob.obj.grasps_free:
        return T_w_o, T_o_e[0]
    return np.asarray(T_w_o, float)[None] @ T_o_e[:, None], np.eye(4)


def full_check(prob: ArmProblem, X, key, **plan_kwargs) -> tuple[list[PathCheck], np.ndarray]:
    """The check of the arm from its base in each design X (C, D): a path's joint paths or
    a set's poses one by one, with the per-pose criteria: (a PathCheck per design,
    configurations q (C, K, n)). ``plan_kwargs``: more arguments of the path planner
    (``max_unreached``)."""
    T_w_a = design_arm_bases(prob, X)
    T_w_o, T_o_e = tracked_poses(prob, X)
    if prob.is_set:
        t = reach_poses(prob.robot, T_w_a, T_w_o, T_o_e, key=key, **prob.plan_kwargs)
        checks = check_paths(t, "set")
    else:
        t = track_paths(prob.robot, T_w_a, T_w_o, T_o_e, key=key, **(prob.plan_kwargs | plan_kwargs))
        checks = check_paths(t)
    return with_criteria(checks, prob.criteria, prob.robot, t, T_w_a), np.asarray(t.q, np.float64)


def quick_check(prob: ArmProblem, X, poses, key, search: SearchSettings) -> np.ndarray:
    """Fraction (C,) of the poses (indices; None: all, with the full IK settings) that the
    arm reaches from its base in each design X (C, D), each on its own, criteria included."""
    T_w_a = design_arm_bases(prob, X)
    kw = dict(prob.plan_kwargs)
    T_w_o, T_o_e = tracked_poses(prob, X, poses)
    if poses is not None:
        kw["max_iters"] = min(int(kw.get("max_iters", 100)), search.quick_iters)
    t = reach_poses(prob.robot, T_w_a, T_w_o, T_o_e, key=key, retries=0, **kw)
    ok = np.asarray(t.reached, bool).copy()
    for crit in prob.criteria:
        crit = crit if poses is None else crit.on_poses(poses)
        ok &= np.asarray(crit.passes(prob.robot, t, T_w_a), bool)
    return ok.mean(-1)


__all__ = ["ArmProblem", "SearchOutcome", "SearchSettings", "check_ik", "check_arm", "search_base",
           "candidate_designs", "design_arm_grasps", "full_check", "quick_check", "stages", "subsample",
           "tracked_poses"]
