"""A continuous refinement of one arm's design in the IK check, with optax under jit
(beyond the thesis; an option beside the sampled base search, ``SearchSettings(refine="optax")``).

The IK check's sampled search (:func:`jaxsoft.placement.ik_check.search_base`) plans
joint paths from a few dozen random bases per round. Here the arm's free design variables
u (its base, and its grasp where the task frees some) and its joint path q (K, n) are
optimised together, by gradient (Adam, :func:`optax.adam`, the whole loop one jitted
``lax.scan``), on a smooth surrogate of "follows the path, clear of everything":

- the tip's position and orientation errors at every pose, in units of 2 mm and 1 deg
  (squared, averaged over the poses);
- the joint steps between neighbouring poses, in units of the jump bound (squared);
- the clearance criteria of the arm (:mod:`jaxsoft.placement.clearance`: to the other
  arms' accepted paths, the object, the scene) as a softplus of their shortfall below
  ``margin + 3 cm`` (the exact IK path afterwards lies a few cm off the surrogate's), in
  units of 5 mm;
- minus a small weight times the mean log manipulability (away from singularities);
- a pull towards the starting design (the GA's), in units of the GA's perturbation sizes.

The joints stay within their limits by construction (q = mid + half tanh(v)); the start is
the path planned from the GA's base. The refined design is then checked like a candidate
of the sampled search (the planner from the refined base, started on the refined path's
first configuration so that it stays on that IK branch; every criterion); if it does not
follow, the sampled search runs from it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.placement.ik_check import (SEARCHES, SearchOutcome, _arm_scores, _rank, design_arm_bases, full_check,
                                        search_base, tracked_poses)
from jaxsoft.placement.result import SearchRound


@dataclass(frozen=True)
class SmoothSettings:
    """steps and learning_rate of Adam; the surrogate's unit sizes (module docstring) and weights."""

    steps: int = 600
    learning_rate: float = 0.02
    pos_unit_m: float = 0.002
    rot_unit_rad: float = math.radians(1.0)
    clearance_unit_m: float = 0.005
    clearance_extra_m: float = 0.03
    w_jump: float = 1.0
    w_clearance: float = 1.0
    w_manipulability: float = 0.01
    w_stay: float = 0.01


def _limits(robot):
    lo, hi = np.asarray(robot.q_min, np.float64), np.asarray(robot.q_max, np.float64)
    finite = np.isfinite(lo) & np.isfinite(hi)
    mid = np.where(finite, 0.5 * (lo + hi), 0.0)
    half = np.where(finite, 0.5 * (hi - lo), 1.0)
    return mid, half, finite


def refine_arm(prob, x: np.ndarray, q0: np.ndarray, settings: SmoothSettings = SmoothSettings()):
    """Optimise arm ``prob.arm``'s free variables of design x (D,) and its path q0 (K, n)
    on the surrogate (module docstring). Returns (the refined design (D,), its path (K, n),
    the surrogate's value at the start and the end)."""
    import optax

    from jaxsoft.geometry import rotation_error_vector
    from jaxsoft.kinematics import fk, jacobian
    from jaxsoft.metrics import manipulability
    from jaxsoft.placement.clearance import Clearance, _clearance
    from jaxsoft.placement.objective import design_bases, design_grasps

    obj, robot, s = prob.obj, prob.robot, settings
    idx = np.asarray(prob.idx)
    mid, half, finite = _limits(robot)
    v0 = np.where(finite, np.arctanh(np.clip((q0 - mid) / half, -0.999, 0.999)), q0)
    lo, hi = prob.lower[idx], prob.upper[idx]
    scale = np.where(prob.perturb[idx] > 0, prob.perturb[idx], 1.0)
    jump = float(prob.plan_kwargs.get("max_jump_rad", math.radians(20.0)))
    crit = [c for c in prob.criteria if isinstance(c, Clearance)]
    T_w_o = jnp.asarray(prob.task.object_poses, jnp.float32)
    x_full = jnp.asarray(x, jnp.float32)
    mid_j, half_j, fin_j = (jnp.asarray(a, jnp.float32) for a in (mid, half, finite))

    def unpack(p):
        xd = x_full.at[idx].set(jnp.clip(jnp.asarray(x, jnp.float32)[idx] + p["u"] * scale, lo, hi))
        q = jnp.where(fin_j, mid_j + half_j * jnp.tanh(p["v"]), p["v"])
        return xd, q

    def loss(p):
        xd, q = unpack(p)
        T_w_a = design_bases(obj, xd[None])[0, prob.arm]
        T_o_e = design_grasps(obj, xd[None])[0, prob.arm]
        T_des = T_w_o @ T_o_e  # (K, 4, 4)
        T_act = T_w_a @ fk(robot, q)
        pos = jnp.sum((T_act[:, :3, 3] - T_des[:, :3, 3]) ** 2, -1) / s.pos_unit_m ** 2
        rot = jnp.sum(rotation_error_vector(T_des[:, :3, :3], T_act[:, :3, :3]) ** 2, -1) / s.rot_unit_rad ** 2
        total = jnp.mean(pos + rot)
        total += s.w_jump * jnp.sum((q[1:] - q[:-1]) ** 2) / jump ** 2 if not prob.is_set else 0.0
        for c in crit:
            d = _clearance(c.body.capsules, robot, T_w_a, q, c.target, kind=c.kind, keep=c.keep)
            short = (c.margin + s.clearance_extra_m - jnp.minimum(d, 1.0)) / s.clearance_unit_m
            total += s.w_clearance * jnp.mean(jax.nn.softplus(short) ** 2)
        w = manipulability(jacobian(robot, q))
        total -= s.w_manipulability * jnp.mean(jnp.log(w + 1e-9))
        total += s.w_stay * jnp.sum(p["u"] ** 2)
        return total

    opt = optax.adam(s.learning_rate)

    @jax.jit
    def run(p):
        state = opt.init(p)

        def step(carry, _):
            p, state = carry
            val, g = jax.value_and_grad(loss)(p)
            upd, state = opt.update(g, state, p)
            return (optax.apply_updates(p, upd), state), val

        (p, _), vals = jax.lax.scan(step, (p, state), None, length=s.steps)
        return p, vals[0], loss(p)

    p0 = {"u": jnp.zeros(idx.size, jnp.float32), "v": jnp.asarray(v0, jnp.float32)}
    p, first, last = run(p0)
    xd, q = unpack(p)
    return np.asarray(xd, np.float64), np.asarray(q, np.float64), float(first), float(last)


def seeded_check(prob, x: np.ndarray, q_start: np.ndarray, key):
    """The IK check's full check of a path from design x (D,), its planner started at
    q_start (n,) (the refined path's first configuration, so it stays on that branch)."""
    from jaxsoft.placement.criteria import with_criteria
    from jaxsoft.tracking import check_paths, track_path

    T_w_a = design_arm_bases(prob, x[None])
    T_w_o, T_o_e = tracked_poses(prob, x[None])
    t = track_path(prob.robot, T_w_a, T_w_o, T_o_e, key=key, q_start=np.asarray(q_start, np.float32),
                   **prob.plan_kwargs)
    return with_criteria(check_paths(t), prob.criteria, prob.robot, t, T_w_a), np.asarray(t.q, np.float64)


def refine_then_search(prob, start, pen0: int, *, key, search, progress=None, cancel=None):
    """The IK check's search with the optax refinement first (module docstring): the
    refined design is fully checked; if it does not follow, the sampled search runs from
    it (or from ``start`` when the refinement made things worse)."""
    from jaxsoft.progress import report

    t0 = time.perf_counter()
    x1, q1, first, last = refine_arm(prob, start.x, start.q)
    if prob.is_set:
        checks, qs = full_check(prob, x1[None], jax.random.fold_in(key, 7919))
    else:  # the planner from the refined base, started on the refined path's branch
        checks, qs = seeded_check(prob, x1, q1[0], jax.random.fold_in(key, 7919))
    X = np.repeat(x1[None], search.n_sampled, 0)
    sc, pen = (np.asarray(v) for v in _arm_scores(prob.obj, jnp.asarray(X, prob.obj.p_w_e.dtype), prob.arm))
    c = checks[0]
    admissible = int(pen[0]) <= pen0
    rec = SearchRound(stage="optax", round=0, candidates=1, poses=prob.task.n_poses,
                      quick_best=float(c.coverage or 0.0), quick_mean=float(c.coverage or 0.0),
                      quick_incumbent=float(start.check.coverage or 0.0), full_checked=1,
                      best_coverage=float(c.coverage or 0.0))
    report(progress, "ik_check", prob.arm, prob.task.n_arms,
           f"IK check: arm {prob.name!r}, optax refinement (surrogate {first:.3g} -> {last:.3g}, "
           f"{time.perf_counter() - t0:.1f} s): {'follows' if c.follows else 'does not follow yet'}")
    best = start
    if admissible and _rank(c, float(sc[0])) < _rank(start.check, start.score):
        best = SearchOutcome(x1, c, qs[0], float(sc[0]), 1)
    if best.check.follows:
        return best, (rec,)
    found, rounds = search_base(prob, best, pen0, key=key, search=search, progress=progress, cancel=cancel)
    found = SearchOutcome(found.x, found.check, found.q, found.score, found.checked + 1)
    return found, (rec,) + tuple(rounds)


SEARCHES["optax"] = refine_then_search

__all__ = ["SmoothSettings", "refine_arm", "refine_then_search", "seeded_check"]
