"""Batched inverse kinematics: damped least squares (Levenberg-Marquardt) with restarts.

The servo controller (Algorithm 3, line 1) starts from an IK solution on the nominal
model, and the placement check (Sec. 4.3) plans joint paths by IK; the thesis used
TRAC-IK. This module solves any number of targets in one jitted call:

* Each attempt is Levenberg-Marquardt on the weighted pose error
  ``e = (w_p (p_des - p), w_r log(R_des R^T))`` (position then rotation vector, base frame)
  with the geometric Jacobian: ``dq = J^T (J J^T + lam I)^-1 e`` (the m x m form, m = 3 or
  6, solved by Gauss-Jordan elimination over the batch), ``lam`` shrunk after an accepted
  step and grown after a rejected one. Every iterate stays within the joint limits:
  joints at a limit whose step points outward are frozen and the step re-solved without
  them (projected Gauss-Newton), then the step is clipped.
* Every target owns ``n_restarts`` attempt slots: slot 0 starts at ``q_init`` (default the
  middle of the joint range), the others at uniform random configurations within limits (or,
  with ``restart_spread_rad``, half of them near ``q_init``);
  the random ones run only once the first has failed.
* Work is scheduled in rounds of a few iterations over a compacted buffer of lanes: each
  round gathers the unfinished attempts of the unconverged targets (breadth first, so a
  target's next restart runs only once every target has had its earlier ones), runs them,
  and scatters them back. The buffer size is chosen per round from a few static sizes, so
  the cost follows the number of targets still unsolved rather than the hardest one, and a
  few hard targets get their restarts in parallel. No shapes depend on data.
* A target succeeds when some attempt reaches ``pos_err <= tol_pos_m`` and (unless
  ``position_only``) ``rot_err <= tol_rot_rad``; among successful attempts the one closest to
  the start configuration is kept (so a path planner seeded with the previous solution
  does not jump to another branch), otherwise the attempt with the least weighted error.
* Continuous joints (infinite limits) are never clamped; their distance to the start is
  measured round the circle and the returned angle is the one within half a turn of the
  start configuration, so a path seeded by its previous pose goes the short way round.
"""

from __future__ import annotations

import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.compile_cache import cached_jit
from jaxsoft.errors import InputDataError
from jaxsoft.geometry import orientation_error, rotation_error_vector, skew, wrap_angle
from jaxsoft.linalg import spd_solve
from jaxsoft.robot.model import Robot

# Attempt status per slot (_PADDING: a slot of a padded target or beyond n_restarts, never run).
_UNSTARTED, _RUNNING, _CONVERGED, _FAILED, _PADDING = 0, 1, 2, 3, 4

_LAM0 = 0.1         # initial damping, in units of reach^2 (tuned on Baxter and Kaa: 0.1-1 alike)
_LAM_DOWN = 0.3     # damping factor after an accepted step
_LAM_UP = 8.0       # and after a rejected one
_LAM_MAX = 1e6      # damping beyond which the attempt has stalled (steps ~ 0)
_STALL_RATIO = 0.9  # cost still above this fraction of its start after a full round: stalled, restart
_MIN_LANES = 8      # smallest lane buffer: parallel restarts for the last few targets
# An attempt converges at this fraction of the tolerances, so the float32 answer still meets
# them when re-checked in float64 (float32 FK is good to ~1e-6 m / rad; the margin costs
# at most one Levenberg-Marquardt iteration, the step being quadratic there).
_CONVERGE_FRACTION = 0.9
# Static sizes of solve_ik's compiled programs: a batch of B targets runs in the program for
# the next power of two (then the next multiple of the largest), n_restarts in the one for
# the next power of two; the extra targets and slots are padding that never runs.
MAX_BATCH_BUCKET = 4096
# Lane buffers up to this size skip the re-solve for blocked joints when no lane is blocked
# (the same step; one target at a time that is the common case). Larger buffers always have
# a blocked lane somewhere, and the conditional would only cost.
_SKIP_RESOLVE_MAX_LANES = 8


class IKResult(NamedTuple):
    """Result of :func:`solve_ik` for targets of batch shape (...).

    q: (..., n) joint configuration within limits (the best attempt).
    success: (...) bool, whether the tolerances were met.
    pos_err: (...) position error |p_des - p(q)| [m].
    rot_err: (...) orientation error, angle of R_des^T R(q) [rad] (reported also when
        ``position_only``, where it is not part of ``success``).
    iterations: (...) int32 Levenberg-Marquardt iterations spent on the target, all attempts.
    attempts: (...) int32 attempts started (1 = solved, or failed, from the start configuration).
    """

    q: jax.Array
    success: jax.Array
    pos_err: jax.Array
    rot_err: jax.Array
    iterations: jax.Array
    attempts: jax.Array


def fk_jacobian_batch_last(robot: Robot, qT):
    """Tip rotation, position and geometric Jacobian of L configurations, batch last: the
    kernel of the IK (public for the benchmarks and for solvers built on it).

    qT: (n, L) -> R (3, 3, L), p (3, L), J (6, n, L) with rows (v, w) in the base frame:
    the same quantities as :func:`jaxsoft.kinematics.fk` and :func:`~jaxsoft.kinematics.jacobian`
    (tested against them). Batch last, small einsums, a ``lax.scan`` over the joints: it
    ran 3.7-5.9x faster than the vmapped 4x4 form of the kinematics module, where XLA
    recomputes the chain inside every consumer (``benchmarks/ik.py``, kernel row), about 2x
    faster than the same code unrolled over the joints, and it compiles in a fraction of
    the time, which matters because the solver holds several copies of it.
    """
    dt = qT.dtype
    Tl = jnp.asarray(robot.T_last_tip, dt)
    ax = jnp.asarray(robot.axis, dt)
    pris = jnp.asarray([bool(x) for x in robot.prismatic] or [False] * robot.n_joints, dt)
    R = jnp.broadcast_to(jnp.eye(3, dtype=dt)[:, :, None], (3, 3) + qT.shape[1:])
    p = jnp.zeros((3,) + qT.shape[1:], dt)

    def joint(carry, x):
        R, p = carry
        T, a, K, is_p, q = x
        p = p + jnp.einsum("ikl,k->il", R, T[:3, 3])
        R = jnp.einsum("ikl,kj->ijl", R, T[:3, :3])
        z = jnp.einsum("ikl,k->il", R, a)
        origin = p
        # R exp(q [a]x) = R + sin q (R K) + (1 - cos q) (R K) K  (Rodrigues, K = [a]x)
        RK = jnp.einsum("ikl,kj->ijl", R, K)
        s, c1 = (1.0 - is_p) * jnp.sin(q), (1.0 - is_p) * (1.0 - jnp.cos(q))
        R = R + s * RK + c1 * jnp.einsum("ikl,kj->ijl", RK, K)
        p = p + is_p * q * z
        return (R, p), (z, origin)

    xs = (jnp.asarray(robot.T_prev_joint, dt), ax, skew(ax), pris, qT)
    (R, p), (Z, O) = jax.lax.scan(joint, (R, p), xs)
    p = p + jnp.einsum("ikl,k->il", R, Tl[:3, 3])
    R = jnp.einsum("ikl,kj->ijl", R, Tl[:3, :3])
    Z = jnp.moveaxis(Z, 0, 1)                 # (3, n, L) joint axes in the base frame
    D = p[:, None] - jnp.moveaxis(O, 0, 1)    # (3, n, L) joint origin -> tip
    Jv = jnp.stack([Z[1] * D[2] - Z[2] * D[1], Z[2] * D[0] - Z[0] * D[2], Z[0] * D[1] - Z[1] * D[0]])
    if any(robot.prismatic):
        is_p = pris[:, None] > 0
        Jv, Z = jnp.where(is_p, Z, Jv), jnp.where(is_p, 0.0, Z)
    return R, p, jnp.concatenate([Jv, Z])


class _Problem(NamedTuple):
    """What every lane needs besides its own state (arrays, so values never recompile)."""

    robot: Robot
    w: jax.Array        # (m,) residual weights
    tol_pos_m: jax.Array
    tol_rot_rad: jax.Array


def _evaluate(prob: _Problem, p_des, R_des, qT, position_only: bool):
    """Weighted residual and Jacobian of lanes, and their errors.

    p_des (3, L), R_des (L, 3, 3), qT (n, L) -> e (m, L), J (m, n, L), cost, pos_err,
    rot_err, ok (L,). The rotation residual is ``log(R_des R^T)``; its derivative is
    -J_w up to terms that vanish at the solution, so Gauss-Newton converges there.
    """
    R, p, J = fk_jacobian_batch_last(prob.robot, qT)
    e_p = p_des - p
    pos_err = jnp.sqrt(jnp.sum(e_p * e_p, 0))
    e_r = jnp.moveaxis(rotation_error_vector(R_des, jnp.moveaxis(R, -1, 0)), -1, 0)
    rot_err = jnp.sqrt(jnp.sum(e_r * e_r, 0))  # |log(R_des R^T)| = angle of R_des^T R
    m = 3 if position_only else 6
    e = jnp.concatenate([e_p, e_r])[:m] * prob.w[:, None]
    J = J[:m] * prob.w[:, None, None]
    cost = jnp.sum(e * e, 0)
    ok = pos_err <= _CONVERGE_FRACTION * prob.tol_pos_m
    if not position_only:
        ok = ok & (rot_err <= _CONVERGE_FRACTION * prob.tol_rot_rad)
    return e, J, cost, pos_err, rot_err, ok


def _lm_step(e, J, lam):
    """Damped least-squares step dq = J^T (J J^T + lam I)^-1 e. (m,L), (m,n,L), (L,) -> (n,L)."""
    m = J.shape[0]
    A = jnp.einsum("anl,bnl->abl", J, J) + lam * jnp.eye(m, dtype=J.dtype)[:, :, None]
    x = spd_solve(A, e)
    return jnp.einsum("anl,al->nl", J, x)


def _run_lanes(prob: _Problem, T_des, q, lam, iters, status, *, max_iters: int, round_iters: int,
               position_only: bool):
    """Up to ``round_iters`` LM iterations on L lanes; lanes not RUNNING/UNSTARTED stay as they are.

    T_des (L,4,4), q (L,n), lam, iters, status (L,). Returns the lanes' (q, lam, iters,
    status, cost).
    """
    robot = prob.robot
    qT = q.T
    lo = jnp.asarray(robot.q_min, q.dtype)[:, None]
    hi = jnp.asarray(robot.q_max, q.dtype)[:, None]
    p_des = T_des[:, :3, 3].T
    R_des = T_des[:, :3, :3]
    # Each lane first re-evaluates its start (k = 0: a zero step, since e = J = 0, always
    # accepted, not counted), so one compiled LM body serves fresh and resumed attempts.
    m = 3 if position_only else 6
    e = jnp.zeros((m,) + qT.shape[1:], q.dtype)
    J = jnp.zeros((m,) + qT.shape, q.dtype)
    cost = jnp.full(qT.shape[1:], jnp.inf, q.dtype)
    live = (status == _UNSTARTED) | (status == _RUNNING)
    status = jnp.where(live, _RUNNING, status)

    def cond(c):
        k, status = c[0], c[5]
        return (k <= round_iters) & jnp.any(status == _RUNNING)

    def body(c):
        k, qT, lam, iters, e, status, J, cost, cost0 = c
        active = status == _RUNNING
        first = k == 0
        dq = _lm_step(e, J, lam)
        # Joints at a limit whose step points outward are frozen and the step re-solved
        # without them, so the other joints make up for them (projected Gauss-Newton);
        # plain clipping would drop their share of the step and stall near limits.
        blocked = ((qT <= lo) & (dq < 0)) | ((qT >= hi) & (dq > 0))
        if qT.shape[1] <= _SKIP_RESOLVE_MAX_LANES:  # a few lanes: skipped when none is blocked
            dq = jax.lax.cond(jnp.any(blocked & active[None]),
                              lambda: _lm_step(e, jnp.where(blocked[None], 0.0, J), lam), lambda: dq)
        else:
            dq = _lm_step(e, jnp.where(blocked[None], 0.0, J), lam)
        q_c = jnp.clip(qT + dq, lo, hi)
        e_c, J_c, cost_c, _, _, ok_c = _evaluate(prob, p_des, R_des, q_c, position_only)
        acc = active & ((cost_c < cost) | first)
        qT = jnp.where(acc, q_c, qT)
        e = jnp.where(acc, e_c, e)
        J = jnp.where(acc, J_c, J)
        cost = jnp.where(acc, cost_c, cost)
        cost0 = jnp.where(first, cost_c, cost0)
        step = active & ~first
        lam = jnp.where(step, jnp.where(acc, jnp.maximum(lam * _LAM_DOWN, 1e-12), lam * _LAM_UP), lam)
        iters = iters + step.astype(iters.dtype)
        failed = (lam > _LAM_MAX) | (iters >= max_iters)
        new = jnp.where(acc & ok_c, _CONVERGED, jnp.where(failed, _FAILED, _RUNNING))
        status = jnp.where(active, new, status)
        return k + 1, qT, lam, iters, e, status, J, cost, cost0

    k, qT, lam, iters, e, status, J, cost, cost0 = jax.lax.while_loop(
        cond, body, (jnp.int32(0), qT, lam, iters, e, status, J, cost, cost))
    # Too little progress over a full round: a local minimum or a limit; restart elsewhere.
    stalled = (status == _RUNNING) & (k > round_iters) & (cost > _STALL_RATIO * cost0)
    status = jnp.where(stalled, _FAILED, status)
    return qT.T, lam, iters, status, cost


def _lane_sizes(n_targets: int, n_slots: int) -> tuple[int, ...]:
    """Static lane-buffer sizes, largest first: B, B/8, B/64, ... down to a few lanes."""
    top = max(n_targets, min(_MIN_LANES, n_targets * n_slots))
    sizes = [top]
    while sizes[-1] // 8 >= _MIN_LANES:
        sizes.append(sizes[-1] // 8)
    floor = min(_MIN_LANES, n_targets * n_slots)
    if sizes[-1] > floor:
        sizes.append(floor)
    return tuple(sizes)


class _Slots(NamedTuple):
    """State of every attempt slot: (B, R) arrays (q: (B, R, n))."""

    q: jax.Array
    lam: jax.Array
    iters: jax.Array
    status: jax.Array
    cost: jax.Array


def _restart_seeds(robot: Robot, q_start, key, spread, n_restarts: int):
    """Start configurations of every slot (B, R, n): slot 0 at ``q_start`` (clipped to the
    limits), the others uniform within the limits or, for the first half when ``spread`` >
    0 [rad], normal around ``q_start`` with that deviation."""
    B, n = q_start.shape
    R = n_restarts
    dtype = q_start.dtype
    lo = jnp.asarray(robot.q_min, dtype)
    hi = jnp.asarray(robot.q_max, dtype)
    # Random seeds need finite bounds (continuous joints): one turn either way.
    lo_s, hi_s = jnp.maximum(lo, -jnp.pi), jnp.minimum(hi, jnp.pi)
    k_uniform, k_local = jax.random.split(key)
    u = jax.random.uniform(k_uniform, (B, R, n), dtype)
    seeds = lo_s + u * (hi_s - lo_s)
    # Restarts near the start configuration find a solution on the same branch when the
    # attempt from the start itself stalls (at a limit, say): what a path planner wants.
    near = jnp.clip(q_start[:, None] + spread * jax.random.normal(k_local, (B, R, n), dtype), lo, hi)
    local = (jnp.arange(R) <= R // 2)[None, :, None] & (spread > 0)
    seeds = jnp.where(local, near, seeds)
    return seeds.at[:, 0].set(jnp.clip(q_start, lo, hi))


def _initial_slots(robot: Robot, seeds, n_valid, n_restarts) -> _Slots:
    """Slots of the first ``n_valid`` targets' first ``n_restarts`` attempts (traced counts)
    start unstarted; the others are padding of the static shapes and never run."""
    B, R = seeds.shape[:2]
    dtype = seeds.dtype
    live = (jnp.arange(B) < n_valid)[:, None] & (jnp.arange(R) < n_restarts)[None]
    return _Slots(q=seeds, lam=jnp.full((B, R), _LAM0, dtype) * _reach(robot).astype(dtype) ** 2,
                  iters=jnp.zeros((B, R), jnp.int32), status=jnp.where(live, _UNSTARTED, _PADDING).astype(jnp.int32),
                  cost=jnp.full((B, R), jnp.inf, dtype))


def _needs_work(status):
    """(B, R) bool: slots to run next. Restarts wait until the attempt from the start
    configuration has failed, so an easy target (a path step seeded by the previous
    solution) costs one attempt."""
    R = status.shape[1]
    solved = jnp.any(status == _CONVERGED, axis=1, keepdims=True)
    first_failed = status[:, :1] == _FAILED
    eligible = (jnp.arange(R) == 0)[None] | first_failed
    return (~solved) & (status <= _RUNNING) & eligible


def _round(prob: _Problem, T_des, slots: _Slots, n_lanes: int, *, max_iters: int, round_iters: int,
           position_only: bool) -> _Slots:
    """One scheduling round on a buffer of ``n_lanes`` lanes: gather the slots that need
    work (breadth first: a target's r-th restart after every target's earlier ones), run
    them for a round of iterations and scatter them back."""
    B, R = slots.status.shape
    big = jnp.int32(B * R + 1)
    target_of = jnp.repeat(jnp.arange(B, dtype=jnp.int32), R)  # flat slot -> target
    slot_rank = jnp.tile(jnp.arange(R, dtype=jnp.int32), B) * B + target_of  # breadth first
    need = _needs_work(slots.status).reshape(-1)
    neg, idx = jax.lax.top_k(-jnp.where(need, slot_rank, big), n_lanes)
    valid = -neg < big
    lq, llam, lit, lst = (x.reshape((B * R,) + x.shape[2:])[idx] for x in slots[:4])
    lst = jnp.where(valid, lst, _FAILED)  # padding lanes do nothing
    lanes = _run_lanes(prob, T_des[target_of[idx]], lq, llam, lit, lst, max_iters=max_iters,
                       round_iters=round_iters, position_only=position_only)
    dst = jnp.where(valid, idx, B * R)  # out of range: dropped

    def put(x, v):
        flat = x.reshape((B * R,) + x.shape[2:])
        return flat.at[dst].set(v, mode="drop").reshape(x.shape)

    return _Slots(*(put(x, v) for x, v in zip(slots, lanes)))


def _run_rounds(prob: _Problem, T_des, slots: _Slots, **kw) -> _Slots:
    """Rounds until no slot needs work, each on the smallest static lane buffer that holds
    every open target (the largest if none does). A single target also has a one-lane
    buffer for the rounds where only one of its attempts can run (the first, from its
    start configuration: a servo's or planner's solve one target at a time)."""
    B, R = slots.status.shape
    sizes = _lane_sizes(B, R)
    single = B == 1 and sizes[-1] > 1
    if single:
        sizes = sizes + (1,)
    branches = [partial(_round, prob, T_des, n_lanes=M, **kw) for M in sizes]
    sizes_arr = jnp.asarray(sizes, jnp.int32)

    def body(s):
        need = _needs_work(s.status)
        n_open = jnp.sum(jnp.any(need, axis=1)).astype(jnp.int32)
        branch = jnp.clip(jnp.sum(sizes_arr >= n_open) - 1, 0, len(sizes) - 1)
        if single:
            branch = jnp.where(jnp.sum(need) <= 1, len(sizes) - 1, jnp.minimum(branch, len(sizes) - 2))
        return jax.lax.switch(branch, branches, s)

    return jax.lax.while_loop(lambda s: jnp.any(_needs_work(s.status)), body, slots)


def _best_attempts(prob: _Problem, T_des, seeds, slots: _Slots, position_only: bool) -> IKResult:
    """Per target: the converged attempt closest to its start, else the started attempt
    with the least weighted error; errors re-evaluated at the chosen configuration, and
    success is whether they are within the tolerances."""
    robot = prob.robot
    conv = slots.status == _CONVERGED
    d = slots.q - seeds[:, :1]
    continuous = any(robot.continuous)  # static: other robots keep the same program
    if continuous:
        d = jnp.where(jnp.asarray(robot.continuous), wrap_angle(d), d)
    dist = jnp.sum(d ** 2, -1)
    started = (slots.status != _UNSTARTED) & (slots.status != _PADDING)
    fallback = jnp.argmin(jnp.where(started, slots.cost, jnp.inf), axis=1)
    best = jnp.where(jnp.any(conv, 1), jnp.argmin(jnp.where(conv, dist, jnp.inf), axis=1), fallback)
    q_best = jnp.take_along_axis(slots.q, best[:, None, None], 1)[:, 0]
    if continuous:  # the angle within half a turn of the start
        q0 = seeds[:, 0]
        q_best = jnp.where(jnp.asarray(robot.continuous), q0 + wrap_angle(q_best - q0), q_best)
    R, p, _ = fk_jacobian_batch_last(robot, q_best.T)
    pos_err = jnp.linalg.norm(T_des[:, :3, 3] - p.T, axis=-1)
    rot_err = orientation_error(T_des[:, :3, :3], jnp.moveaxis(R, -1, 0))
    success = pos_err <= prob.tol_pos_m
    if not position_only:
        success = success & (rot_err <= prob.tol_rot_rad)
    return IKResult(
        q=q_best,
        success=success,
        pos_err=pos_err,
        rot_err=rot_err,
        iterations=jnp.sum(slots.iters, 1).astype(jnp.int32),
        attempts=jnp.sum(started, 1).astype(jnp.int32),
    )


@partial(jax.jit, static_argnames=("n_restarts", "max_iters", "round_iters", "position_only"))
def solve_ik_flat(robot: Robot, T_des, q_start, w, tol_pos_m, tol_rot_rad, restart_spread_rad, *, key,
                  n_restarts: int, max_iters: int, round_iters: int, position_only: bool) -> IKResult:
    """The jitted core of :func:`solve_ik` for B flat targets, on explicit arrays, for use
    inside other jitted programs (the joint-path planner's ``lax.scan``).

    Args:
        robot: the chain. T_des: (B, 4, 4) targets in the base frame. q_start: (B, n)
            start of each target's first attempt.
        w: (m,) residual weights (:func:`ik_weights`; m = 3 when ``position_only``, else 6).
        tol_pos_m, tol_rot_rad, restart_spread_rad: scalars, as in :func:`solve_ik`.
        key: ``jax.random`` key of the restarts.
        n_restarts, max_iters, round_iters, position_only: static, as in :func:`solve_ik`.

    Returns:
        :class:`IKResult` of (B, ...) arrays.
    """
    return _solve(robot, T_des, q_start, w, tol_pos_m, tol_rot_rad, restart_spread_rad, key, T_des.shape[0],
                  n_restarts, max_iters, round_iters, n_slots=n_restarts, position_only=position_only)


def _solve(robot: Robot, T_des, q_start, w, tol_pos_m, tol_rot_rad, restart_spread_rad, key, n_valid, n_restarts,
           max_iters, round_iters, *, n_slots: int, position_only: bool) -> IKResult:
    """The solver on B targets with ``n_slots`` attempt slots each, of which the first
    ``n_valid`` targets and ``n_restarts`` slots are real (the counts may be traced)."""
    prob = _Problem(robot, w, tol_pos_m, tol_rot_rad)
    seeds = _restart_seeds(robot, q_start, key, restart_spread_rad, n_slots)
    slots = _run_rounds(prob, T_des, _initial_slots(robot, seeds, n_valid, n_restarts), max_iters=max_iters,
                        round_iters=round_iters, position_only=position_only)
    return _best_attempts(prob, T_des, seeds, slots, position_only)


def batch_bucket(n: int) -> int:
    """The static size that ``n`` targets (or restarts) are padded to: the next power of two
    up to :data:`MAX_BATCH_BUCKET`, then the next multiple of it. Any count within one
    bucket reuses one compiled program."""
    if n <= MAX_BATCH_BUCKET:
        return 1 << max(0, int(n) - 1).bit_length()
    return -(-int(n) // MAX_BATCH_BUCKET) * MAX_BATCH_BUCKET


@cached_jit(static_argnames=("n_slots", "position_only"))  # traced once per machine, not per process
def _solve_bucket(robot: Robot, T_des, q_start, params, counts, key, *, n_slots: int, position_only: bool) -> IKResult:
    """solve_ik's compiled program for one bucket of sizes: everything but the shapes and
    ``position_only`` is an argument, so new tolerances, weights, counts within the bucket
    or iteration limits never recompile. T_des (B, 4, 4), q_start (B, n), params (5,) =
    (pos_weight, rot_weight or NaN for the default, tol_pos_m, tol_rot_rad,
    restart_spread_rad), counts (4,) int32 = (targets, n_restarts, max_iters, round_iters);
    ``n_slots`` (static) is the bucket of n_restarts (``key`` draws the seeds of all slots)."""
    w = _problem(robot, params, T_des.dtype, position_only).w
    return _solve(robot, T_des, q_start, w, params[2], params[3], params[4], key, counts[0], counts[1], counts[2],
                  counts[3], n_slots=n_slots, position_only=position_only)


# One target (the servo's and the planner's case) runs in two programs, with the result of
# _solve_bucket: the attempt from the start configuration alone, and only when it fails
# the restarts' machinery (seeds, slot scheduling, choosing among attempts), which was half
# of such a call (Baxter, 32 restarts, a target at the start: 0.28 against 0.12 ms with 1
# restart). A lax.cond between the two inside one program cost 0.06 ms by itself on CPU.

def _problem(robot: Robot, params, dtype, position_only: bool) -> _Problem:
    rw = jnp.where(jnp.isnan(params[1]), default_rot_weight(robot).astype(dtype), params[1])
    return _Problem(robot, ik_weights(robot, dtype, params[0], rw, position_only), params[2], params[3])


@cached_jit(static_argnames=("position_only",))
def _first_attempt(robot: Robot, T_des, q_start, params, counts, *, position_only: bool):
    """Attempt 0 of one target (B = 1) on one lane, in rounds, exactly as
    :func:`_run_rounds` runs it while the restarts wait: (its slot (1, 1), the result if it
    converged)."""
    prob = _problem(robot, params, T_des.dtype, position_only)
    lo, hi = jnp.asarray(robot.q_min, q_start.dtype), jnp.asarray(robot.q_max, q_start.dtype)
    seed0 = jnp.clip(q_start, lo, hi)[:, None]  # slot 0 of _restart_seeds
    first = _initial_slots(robot, seed0, counts[0], jnp.minimum(counts[1], 1))

    def round_(s):  # _round on its one lane: its gather and scatter are copies here
        lanes = _run_lanes(prob, T_des, s.q[:, 0], s.lam[:, 0], s.iters[:, 0], s.status[:, 0], max_iters=counts[2],
                           round_iters=counts[3], position_only=position_only)
        return _Slots(*(x[:, None] for x in lanes))

    first = jax.lax.while_loop(lambda s: jnp.any(_needs_work(s.status)), round_, first)
    return first, _pack_one(_best_attempts(prob, T_des, seed0, first, position_only), first.status)


def _pack_one(res: IKResult, status) -> jax.Array:
    """One target's result and its first slot's status as one row (n + 6,) of q's dtype:
    q, pos_err, rot_err, success, iterations, attempts, status. The host then converts one
    array instead of seven (2-3 us each of a ~0.2 ms call); the counts are small integers,
    exact in float32."""
    d = res.q.dtype
    tail = [res.pos_err[0], res.rot_err[0], res.success[0].astype(d), res.iterations[0].astype(d),
            res.attempts[0].astype(d), status[0, 0].astype(d)]
    return jnp.concatenate([res.q[0], jnp.stack(tail)])


def _unpack_one(row: np.ndarray, n: int) -> tuple[IKResult, int]:
    """:func:`_pack_one`'s row -> (the IKResult of batch (1,), as NumPy, the first slot's status)."""
    return IKResult(q=row[None, :n], success=row[n + 2:n + 3] != 0, pos_err=row[n:n + 1], rot_err=row[n + 1:n + 2],
                    iterations=row[n + 3:n + 4].astype(np.int32), attempts=row[n + 4:n + 5].astype(np.int32)), \
        int(row[n + 5])


@cached_jit(static_argnames=("n_slots", "position_only"))
def _after_first_attempt(robot: Robot, T_des, q_start, params, counts, key, first: _Slots, *, n_slots: int,
                         position_only: bool) -> IKResult:
    """The rounds of :func:`_solve_bucket` from the point where attempt 0 (``first``,
    from :func:`_first_attempt`) failed."""
    prob = _problem(robot, params, T_des.dtype, position_only)
    seeds = _restart_seeds(robot, q_start, key, params[4], n_slots)
    slots = _initial_slots(robot, seeds, counts[0], counts[1])
    slots = _Slots(*(x.at[:, :1].set(f) for x, f in zip(slots, first)))
    slots = _run_rounds(prob, T_des, slots, max_iters=counts[2], round_iters=counts[3], position_only=position_only)
    return _best_attempts(prob, T_des, seeds, slots, position_only)


_RESTARTS_COMPILED: set = set()  # signatures of _solve_one whose restart program has run once


def _solve_one(robot: Robot, T_des, q_start, params, counts, key, *, n_slots: int, position_only: bool) -> IKResult:
    """:func:`_solve_bucket` for one target, in :func:`_first_attempt` and, when that
    fails, :func:`_after_first_attempt`. The first call of a signature runs both unless
    the restarts' program is stored (:meth:`~jaxsoft.compile_cache.cached_jit` ``is_stored``),
    so that both compile then, when a compile is expected, and not at the first target
    that needs a restart (in the middle of a servo loop, say)."""
    first, row = _first_attempt(robot, T_des, q_start, params, counts, position_only=position_only)
    res, status = _unpack_one(np.asarray(row), robot.n_joints)
    if n_slots == 1:
        return res
    signature = (jax.tree_util.tree_structure(robot), T_des.dtype, n_slots, position_only)
    after = None
    if signature not in _RESTARTS_COMPILED:
        # A stored program loads in milliseconds at the first real restart: run it ahead
        # only when it would compile.
        if not _after_first_attempt.is_stored(robot, T_des, q_start, params, counts, key, first, n_slots=n_slots,
                                              position_only=position_only):
            after = _after_first_attempt(robot, T_des, q_start, params, counts, key, first, n_slots=n_slots,
                                         position_only=position_only)
        _RESTARTS_COMPILED.add(signature)
    if status == _CONVERGED:
        return res
    return after if after is not None else _after_first_attempt(robot, T_des, q_start, params, counts, key, first,
                                                                n_slots=n_slots, position_only=position_only)


def _reach(robot: Robot):
    """Sum of the link offsets (as ``Robot.reach``) in jnp, so a traced robot works too."""
    Tp = jnp.asarray(robot.T_prev_joint)
    return jnp.sum(jnp.linalg.norm(Tp[1:, :3, 3], axis=-1)) + jnp.linalg.norm(jnp.asarray(robot.T_last_tip)[:3, 3])


def default_rot_weight(robot: Robot):
    """Residual weight of the rotation error [m/rad]: a third of the arm's reach.

    A radian of tip rotation then weighs like a third of a reach of tip travel, which keeps
    both parts of the Gauss-Newton system on the same scale for arms of any size.
    """
    return jnp.maximum(_reach(robot), 1e-3) / 3.0


def ik_weights(robot: Robot, dtype, pos_weight=1.0, rot_weight=None, position_only: bool = False):
    """Residual weights (3,) or (6,): position rows, then rotation rows unless position-only."""
    rw = default_rot_weight(robot) if rot_weight is None else rot_weight
    parts = [jnp.full(3, pos_weight, dtype)]
    if not position_only:
        parts.append(jnp.full(3, rw, dtype))
    return jnp.concatenate(parts)


def solve_ik(robot: Robot, T_target, *, key, q_init=None, n_restarts: int = 16, max_iters: int = 100,
             position_only: bool | None = None, pos_weight: float = 1.0, rot_weight: float | None = None,
             tol_pos_m: float = 1e-4, tol_rot_rad: float = 1e-3, round_iters: int = 10,
             restart_spread_rad: float = 0.0) -> IKResult:
    """Joint configurations that put the tip at ``T_target`` (poses ``T_a_e`` in the base frame).

    Args:
        robot: the chain (its limits are respected by every iterate).
        T_target: (..., 4, 4) desired tip poses in the base frame.
        key: ``jax.random`` key for the random restarts.
        q_init: (..., n) or (n,) start configuration of the first attempt; default the
            middle of the joint range (TRAC-IK's benchmark seed).
        n_restarts: attempts per target at most (the first from ``q_init``, the rest random).
        max_iters: LM iterations per attempt at most.
        position_only: solve for position alone (default: when the arm has fewer than 6 joints).
        pos_weight, rot_weight: residual weights [1/m-ish, m/rad]; rot_weight defaults to
            :func:`default_rot_weight`.
        tol_pos_m, tol_rot_rad: success tolerances [m, rad] (TRAC-IK's 1e-4 m and 1e-3 rad by default;
            float32 resolves both with room to spare, see the benchmark).
        round_iters: iterations per scheduling round (a tuning knob, not a result parameter).
        restart_spread_rad: when > 0 [rad], half of the restarts start near ``q_init`` (normal
            with this deviation) instead of anywhere within the limits.

    Returns:
        :class:`IKResult` of NumPy arrays with batch shape (...). The call compiles one
        program per bucket of sizes (:func:`batch_bucket` of the number of targets and of
        ``n_restarts``: 1, 2, 4, ... 4096, then multiples of 4096) and per ``position_only``;
        other counts, tolerances, weights and iteration limits reuse it. A single target
        runs its first attempt in a program of its own and the restarts only if that fails
        (the same result, in less than half the time when the start is near a solution). Under ``jit``
        (traced robot, targets or key) it is the same solver on the traced arrays, returning
        JAX arrays, with the counts and ``position_only`` static.
    """
    n = robot.n_joints
    if n_restarts < 1 or max_iters < 1 or round_iters < 1:
        raise InputDataError(f"solve_ik: n_restarts, max_iters and round_iters must be >= 1, got "
                             f"{n_restarts}, {max_iters}, {round_iters}")
    if _traced(robot, key, T_target, q_init, pos_weight, rot_weight, tol_pos_m, tol_rot_rad, restart_spread_rad):
        return _solve_ik_traced(robot, T_target, key, q_init, int(n_restarts), int(max_iters), position_only,
                                pos_weight, rot_weight, tol_pos_m, tol_rot_rad, int(round_iters), restart_spread_rad)
    # One target at a time is the servo's and the planner's case: host-side NumPy here (no
    # eager JAX operations, each a dispatch of tens of microseconds), one compiled call.
    T_target = np.asarray(T_target)
    _check_target_shape(T_target)
    dtype = jax.dtypes.canonicalize_dtype(T_target.dtype if np.issubdtype(T_target.dtype, np.floating)
                                          else np.float32)
    batch = T_target.shape[:-2]
    B = math.prod(batch)
    Bp = batch_bucket(B)
    T_pad = np.empty((Bp, 4, 4), dtype)
    T_pad[:B] = T_target.reshape(B, 4, 4)
    if Bp > B:
        T_pad[B:] = np.eye(4)
    q_pad = np.empty((Bp, n), dtype)
    mid, robot = _per_robot(robot)
    if q_init is None:
        q_pad[:] = mid
    else:
        q0 = np.asarray(q_init, dtype)
        _check_q_init_shape(q0, robot)
        q_pad[:B] = np.broadcast_to(q0, batch + (n,)).reshape(B, n)
        q_pad[B:] = q_pad[0] if B else 0.0
    if position_only is None:
        position_only = n < 6
    params = np.array([pos_weight, np.nan if rot_weight is None else rot_weight, tol_pos_m, tol_rot_rad,
                       restart_spread_rad], dtype)
    counts = np.array([B, n_restarts, max_iters, round_iters], np.int32)
    solve = _solve_one if Bp == 1 else _solve_bucket
    res = solve(robot, T_pad, q_pad, params, counts, key, n_slots=batch_bucket(int(n_restarts)),
                position_only=bool(position_only))
    return IKResult(*(np.asarray(x)[:B].reshape(batch + x.shape[1:]) for x in res))


def _traced(robot: Robot, *xs) -> bool:
    """Whether the robot's leaves or any of ``xs`` (arrays, numbers, None) is a JAX tracer:
    solve_ik called inside jit or vmap. (Flattening all of them as one tree was 7 us of a
    single-target call.)"""
    Tracer = jax.core.Tracer
    return any(isinstance(x, Tracer) for x in xs) or any(isinstance(x, Tracer) for x in jax.tree_util.tree_leaves(robot))


def _check_target_shape(T_target) -> None:
    """Raise unless ``T_target`` (NumPy or JAX) has shape (..., 4, 4)."""
    if T_target.ndim < 2 or T_target.shape[-2:] != (4, 4):
        raise InputDataError(f"solve_ik: T_target must have shape (..., 4, 4), got {T_target.shape}")


def _check_q_init_shape(q0, robot: Robot) -> None:
    """Raise unless ``q0`` (NumPy or JAX) has shape (..., n), one value per joint of ``robot``."""
    n = robot.n_joints
    if q0.shape[-1:] != (n,):
        raise InputDataError(f"solve_ik: q_init must have shape (..., {n}) for {robot.name}, got {q0.shape}")


_PER_ROBOT: dict = {}  # id(robot) -> (robot, its mid-range, its arrays on the device)


def _per_robot(robot: Robot) -> tuple[np.ndarray, Robot]:
    """The robot's default start (n,) (the middle of the joint range, 0 for a continuous
    joint; read-only) and the robot with its leaves on the device, kept per robot object
    (it is frozen): a single-target call otherwise spends 5 us on the NumPy and 10-15 us
    copying the robot's NumPy leaves to the device on every call."""
    hit = _PER_ROBOT.get(id(robot))
    if hit is not None and hit[0] is robot:  # the robot is held, so its id is not reused
        return hit[1], hit[2]
    lo, hi = np.asarray(robot.q_min, np.float64), np.asarray(robot.q_max, np.float64)
    with np.errstate(invalid="ignore"):
        mid = 0.5 * (lo + hi)
    mid = np.where(np.isfinite(mid), mid, 0.0)
    mid.flags.writeable = False
    if len(_PER_ROBOT) >= 16:
        _PER_ROBOT.clear()
    _PER_ROBOT[id(robot)] = (robot, mid, jax.device_put(robot))
    return mid, _PER_ROBOT[id(robot)][2]


def _solve_ik_traced(robot, T_target, key, q_init, n_restarts, max_iters, position_only, pos_weight, rot_weight,
                     tol_pos_m, tol_rot_rad, round_iters, restart_spread_rad) -> IKResult:
    """solve_ik inside another jitted function: the same solver on the traced arrays."""
    T_target = jnp.asarray(T_target)
    _check_target_shape(T_target)
    if not jnp.issubdtype(T_target.dtype, jnp.floating):
        T_target = T_target.astype(jnp.float32)
    n = robot.n_joints
    dtype = T_target.dtype
    batch = T_target.shape[:-2]
    if q_init is None:
        q0 = 0.5 * (jnp.asarray(robot.q_min, dtype) + jnp.asarray(robot.q_max, dtype))
        q0 = jnp.where(jnp.isfinite(q0), q0, 0.0)
    else:
        q0 = jnp.asarray(q_init, dtype)
        _check_q_init_shape(q0, robot)
    q0 = jnp.broadcast_to(q0, batch + (n,))
    if position_only is None:
        position_only = n < 6
    w = ik_weights(robot, dtype, pos_weight, rot_weight, position_only)
    B = math.prod(batch)
    res = solve_ik_flat(robot, T_target.reshape(B, 4, 4), q0.reshape(B, n), w, jnp.asarray(tol_pos_m, dtype),
                        jnp.asarray(tol_rot_rad, dtype), jnp.asarray(restart_spread_rad, dtype), key=key,
                        n_restarts=n_restarts, max_iters=max_iters, round_iters=round_iters,
                        position_only=bool(position_only))
    return jax.tree_util.tree_map(lambda x: x.reshape(batch + x.shape[1:]), res)
