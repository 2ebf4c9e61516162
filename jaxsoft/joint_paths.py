"""Joint paths along a sequence of tip poses (the thesis's placement check, Sec. 4.3).

IK at each pose is seeded with the solution at the previous pose, so consecutive
configurations stay on one branch of the inverse kinematics: the attempt from the seed
comes first, and restarts (half near the previous solution, half anywhere within the
limits) run only when it fails; of the converged attempts the earliest is kept (the one
from the seed, when it converges). Without a start configuration, the path is planned from
several solutions of the first pose and the one that follows best is kept.

Every path advances on its own (:func:`_plan`): one compiled loop of Levenberg-Marquardt
iterations (:mod:`jaxsoft.ik`'s steps) on a pool of lanes, each running one attempt of one
path at that path's pose. A path moves to its next pose as soon as it meets the current
one, so no pose waits for the slowest of the paths, and lanes freed by finished paths take
up the restarts of the paths at a hard pose, in parallel. Any number of paths (the same
object path from many perturbed bases) are planned together.

Nothing is hidden: every pose reports whether IK met the tolerances (an unreachable pose
keeps the best effort within limits and ``reached = False``) and the largest joint change
from the previous pose, checked against a bound.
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
from jaxsoft.geometry import wrap_angle
from jaxsoft.ik import default_rot_weight, ik_weights
from jaxsoft.robot.model import Robot

DEFAULT_MAX_JUMP_RAD = math.radians(20.0)  # a larger change between neighbouring poses is a jump
DEFAULT_RESTART_SPREAD_RAD = math.radians(10.0)  # half the restarts start this close to the previous pose's q
# The planner's lanes: its LM iterations cost in proportion to them, busy or not, and paths
# wait for a free one (exp 1's IK check: 64 lanes 7.6 CPU s, 32: 10.3, 256: 10.9).
N_LANES = 64
_SUB_ITERS = 4  # LM iterations between the planner's bookkeeping steps
_RUN, _CONV, _FAIL, _IDLE = 0, 1, 2, 3  # a lane's attempt (_Workers.status)


class JointPath(NamedTuple):
    """A planned joint path for tip poses of batch shape (..., K).

    q: (..., K, n) configuration at each pose (within joint limits).
    reached: (..., K) bool, IK met the tolerances at the pose.
    pos_err: (..., K) position error of FK(q) [m].
    rot_err: (..., K) orientation error of FK(q), angle of R_des^T R [rad].
    jump: (..., K) largest |q_k - q_{k-1}| over the joints [rad or m]; at k = 0 from
        ``q_start`` (0 when none was given).
    smooth: (..., K) bool, ``jump <= max_jump_rad``.
    iterations: (..., K) int32 IK iterations spent at the pose.
    """

    q: jax.Array
    reached: jax.Array
    pos_err: jax.Array
    rot_err: jax.Array
    jump: jax.Array
    smooth: jax.Array
    iterations: jax.Array


class _Paths(NamedTuple):
    """Per path of :func:`_plan` (L = P * S: P paths from S starts): its pose k, the
    pose's seed (the previous pose's q), attempts started and failed at it, the best
    failed attempt (q, cost, errors), the failing poses so far, and the outputs (L, K, ...)."""

    k: jax.Array
    seed: jax.Array
    started: jax.Array
    ended: jax.Array
    fb_q: jax.Array
    fb_cost: jax.Array
    fb_err: jax.Array
    failing: jax.Array
    unreached: jax.Array
    out_q: jax.Array
    out_reached: jax.Array
    out_err: jax.Array
    out_jump: jax.Array
    out_iters: jax.Array
    iters: jax.Array


class _Workers(NamedTuple):
    """Per lane of :func:`_plan`: the attempt it runs (its path, L = idle; the
    attempt's index r at the path's pose), the iterate q, damping, iterations, iterations in
    the round, cost and its value at the round's start, errors, and residual and Jacobian
    at q (batch last); ``fresh``: the attempt starts with its next iteration; status:
    running, converged, failed or idle."""

    owner: jax.Array
    r: jax.Array
    q: jax.Array
    lam: jax.Array
    it: jax.Array
    j: jax.Array
    cost: jax.Array
    cost0: jax.Array
    err: jax.Array
    e: jax.Array
    J: jax.Array
    fresh: jax.Array
    status: jax.Array


@cached_jit(static_argnames=("batch", "n_starts", "n_lanes", "position_only"))
def _plan(robot, T, q_start, has_start, key, pos_weight, rot_weight, tol_pos_m, tol_rot_rad, max_jump_rad,
                spread_rad, counts, *, batch, n_starts, n_lanes, position_only):
    """The planner with every path on its own pose. One ``lax.while_loop`` of
    Levenberg-Marquardt iterations on L lanes (as many as paths x starts); each lane runs
    one attempt of one path at that path's pose. A path whose attempt meets its pose moves
    on to the next at once (seeded by the solution), so no pose waits for the slowest
    path; lanes freed by paths that are done take up the restarts of paths whose attempt
    from the seed failed (breadth first, as :func:`jaxsoft.ik.solve_ik`), so the hard
    poses get their restarts in parallel. A path that already fails at more poses than a
    finished plan of the same path (another start) stops: it can no longer be chosen.
    T (P, K, 4, 4), q_start (P, n), counts (6,) int32 = (paths, n_restarts, max_iters,
    round_iters, max_unreached, starts): the first ``paths`` are planned from their first
    ``starts`` starts, the rest are padding that never runs.
    -> JointPath of batch + (K, ...)."""
    from jaxsoft.ik import _LAM0, _LAM_DOWN, _LAM_MAX, _LAM_UP, _STALL_RATIO, _Problem, _evaluate, _lm_step, _reach

    P, K = T.shape[:2]
    n = robot.n_joints
    S = n_starts
    L = P * S
    dtype = T.dtype
    n_valid, R, max_iters, round_iters, max_unreached, n_used = (counts[i] for i in range(6))
    lo, hi = jnp.asarray(robot.q_min, dtype), jnp.asarray(robot.q_max, dtype)
    lo_s, hi_s = jnp.maximum(lo, -jnp.pi), jnp.minimum(hi, jnp.pi)  # random seeds: finite bounds
    mid = jnp.where(jnp.isfinite(lo + hi), 0.5 * (lo + hi), 0.0)
    rw = jnp.where(rot_weight < 0, default_rot_weight(robot).astype(dtype), rot_weight)
    prob = _Problem(robot, ik_weights(robot, dtype, pos_weight, rw, position_only), tol_pos_m, tol_rot_rad)
    lam0 = _LAM0 * _reach(robot).astype(dtype) ** 2
    continuous = jnp.asarray(robot.continuous) if any(robot.continuous) else None
    m = 3 if position_only else 6
    big = jnp.int32(2 ** 30)

    q0 = jnp.where(has_start, q_start, mid)
    key, k_starts = jax.random.split(key)
    if S > 1:  # start 0 from q0, the others anywhere within the limits
        starts = lo_s + jax.random.uniform(k_starts, (P, S, n), dtype) * (hi_s - lo_s)
        q0 = starts.at[:, 0].set(q0)
    q0 = q0.reshape(L, n)
    group = jnp.arange(L) // S  # the path (of P) each of the L plans belongs to
    T_l = jnp.repeat(T, S, axis=0)  # (L, K, 4, 4)
    ids = jnp.arange(L)

    def seg_min(x, owner):
        return jax.ops.segment_min(x, owner, num_segments=L + 1)[:L]

    planned = (group < n_valid) & (jnp.arange(L) % S < n_used)
    paths = _Paths(k=jnp.where(planned, 0, K).astype(jnp.int32), seed=q0, started=jnp.zeros(L, jnp.int32),
                   ended=jnp.zeros(L, jnp.int32), fb_q=q0, fb_cost=jnp.full(L, jnp.inf, dtype),
                   fb_err=jnp.full((L, 2), jnp.inf, dtype), failing=jnp.zeros(L, jnp.int32), unreached=jnp.zeros(L, jnp.int32),
                   out_q=jnp.broadcast_to(jnp.clip(q0, lo, hi)[:, None], (L, K, n)),
                   out_reached=jnp.zeros((L, K), bool), out_err=jnp.full((L, K, 2), jnp.inf, dtype),
                   out_jump=jnp.zeros((L, K), dtype), out_iters=jnp.zeros((L, K), jnp.int32),
                   iters=jnp.zeros(L, jnp.int32))
    W = min(n_lanes, L)
    wid = jnp.arange(W)
    idle = _Workers(owner=jnp.full(W, L, jnp.int32), r=jnp.zeros(W, jnp.int32), q=jnp.zeros((W, n), dtype),
                    lam=jnp.full(W, lam0, dtype), it=jnp.zeros(W, jnp.int32), j=jnp.zeros(W, jnp.int32),
                    cost=jnp.full(W, jnp.inf, dtype), cost0=jnp.full(W, jnp.inf, dtype),
                    err=jnp.full((W, 2), jnp.inf, dtype), e=jnp.zeros((m, W), dtype), J=jnp.zeros((m, n, W), dtype),
                    fresh=jnp.zeros(W, bool), status=jnp.full(W, _IDLE, jnp.int32))

    def assign(paths: _Paths, w: _Workers, step):
        """Idle lanes take the attempts paths wait for: first every path's attempt from its
        seed, then the restarts of paths whose attempt from the seed failed; plans that
        already miss more than max_unreached poses last (the sooner the others miss as
        many, the sooner their path stops)."""
        live = paths.k < K
        want0 = (live & (paths.started == 0)).astype(jnp.int32)
        want_r = jnp.where(live & (paths.ended >= 1), jnp.maximum(R - paths.started, 0), 0)
        ok = paths.unreached <= max_unreached
        want = jnp.concatenate([want0 * ok, want_r * ok, want0 * ~ok, want_r * ~ok])
        cum = jnp.cumsum(want)
        free = w.owner >= L
        rank = jnp.cumsum(free.astype(jnp.int32)) - 1
        take = free & (rank < cum[-1])
        seg = jnp.clip(jnp.searchsorted(cum, rank, side="right"), 0, 4 * L - 1)
        path = jnp.where(take, seg % L, L)
        pc = jnp.minimum(path, L - 1)
        r = jnp.where(seg % (2 * L) < L, 0, paths.started[pc] + rank - (cum[seg] - want[seg]))
        started = paths.started + jax.ops.segment_sum(take.astype(jnp.int32), path, num_segments=L + 1)[:L]
        seed = paths.seed[pc]
        first = (paths.k[pc] == 0) & ~has_start
        spread = jnp.where(first, 0.0, spread_rad)
        restart = take & (r > 0)

        def draws():
            kk = jax.random.fold_in(key, step)
            u = lo_s + jax.random.uniform(kk, (W, n), dtype) * (hi_s - lo_s)
            near = jnp.clip(seed + spread[:, None] * jax.random.normal(jax.random.fold_in(kk, 1), (W, n), dtype),
                            lo, hi)
            return jnp.where(((r <= R // 2) & (spread > 0))[:, None], near, u)

        q_new = jnp.where(restart[:, None], jax.lax.cond(jnp.any(restart), draws, lambda: seed), jnp.clip(seed, lo, hi))
        t = take[:, None]
        w = _Workers(owner=jnp.where(take, path, w.owner), r=jnp.where(take, r, w.r), q=jnp.where(t, q_new, w.q),
                     lam=jnp.where(take, lam0, w.lam), it=jnp.where(take, 0, w.it), j=jnp.where(take, 0, w.j),
                     cost=jnp.where(take, jnp.inf, w.cost), cost0=w.cost0, err=w.err,
                     e=jnp.where(take, 0.0, w.e), J=jnp.where(take, 0.0, w.J), fresh=take,
                     status=jnp.where(take, _RUN, w.status))
        return paths._replace(started=started), w

    def lm(c):
        """One Levenberg-Marquardt iteration of every running lane (solve_ik's step)."""
        w, p_des, R_des, t = c
        active = w.status == _RUN
        qT = w.q.T
        # A fresh attempt takes a zero step (e = J = 0): its start is evaluated and accepted.
        dq = _lm_step(w.e, w.J, w.lam)
        blocked = ((qT <= lo[:, None]) & (dq < 0)) | ((qT >= hi[:, None]) & (dq > 0))
        dq = _lm_step(w.e, jnp.where(blocked[None], 0.0, w.J), w.lam)
        q_c = jnp.clip(qT + dq, lo[:, None], hi[:, None])
        e_c, J_c, cost_c, pos_c, rot_c, ok_c = _evaluate(prob, p_des, R_des, q_c, position_only)
        acc = active & ((cost_c < w.cost) | w.fresh)
        cost = jnp.where(acc, cost_c, w.cost)
        cost0 = jnp.where(w.fresh, cost_c, w.cost0)
        stepped = active & ~w.fresh
        lam = jnp.where(stepped, jnp.where(acc, jnp.maximum(w.lam * _LAM_DOWN, 1e-12), w.lam * _LAM_UP), w.lam)
        it = w.it + stepped.astype(jnp.int32)
        j = jnp.where(w.fresh, 0, w.j + 1)
        round_end = j >= round_iters  # rounds of round_iters iterations, as solve_ik's: a stall
        stalled = round_end & (cost > _STALL_RATIO * cost0)
        converged = acc & ok_c
        failed = active & ~converged & ((lam > _LAM_MAX) | (it >= max_iters) | stalled)
        status = jnp.where(converged, _CONV, jnp.where(failed, _FAIL, w.status))
        w = _Workers(w.owner, w.r, jnp.where(acc[:, None], q_c.T, w.q), lam, it, jnp.where(round_end, 0, j), cost,
                     jnp.where(round_end, cost, cost0), jnp.where(acc[:, None], jnp.stack([pos_c, rot_c], -1), w.err),
                     jnp.where(acc, e_c, w.e), jnp.where(acc, J_c, w.J), jnp.zeros(W, bool), status)
        return w, p_des, R_des, t + 1

    def cond(c):
        return jnp.any(c[0].k < K)

    def body(c):
        paths, w, step = c
        oc = jnp.minimum(w.owner, L - 1)
        T_k = T_l[oc, jnp.minimum(paths.k[oc], K - 1)]
        # A few iterations between the bookkeeping below (which costs more than one).
        w, _, _, _ = jax.lax.while_loop(lambda c: (c[3] < _SUB_ITERS) & jnp.any(c[0].status == _RUN), lm,
                                        (w, T_k[:, :3, 3].T, T_k[:, :3, :3], jnp.int32(0)))
        active = w.owner < L
        converged, failed = w.status == _CONV, w.status == _FAIL
        q, err, cost = w.q, w.err, w.cost

        # Per path: the converged attempt with the lowest index, else the failures.
        owner = jnp.where(active, w.owner, L)
        r_conv = seg_min(jnp.where(converged, w.r, big), owner)
        solved = r_conv < big
        win = converged & (w.r == r_conv[oc])
        dst = jnp.where(win, w.owner, L)
        q_conv = paths.fb_q.at[dst].set(q, mode="drop")
        err_conv = paths.fb_err.at[dst].set(err, mode="drop")
        c_fail = seg_min(jnp.where(failed, cost, jnp.inf), owner)
        lane_fail = seg_min(jnp.where(failed & (cost == c_fail[oc]), wid, big), owner)
        better = c_fail < paths.fb_cost
        lf = jnp.minimum(lane_fail, W - 1)
        fb_q = jnp.where(better[:, None], q[lf], paths.fb_q)
        fb_err = jnp.where(better[:, None], err[lf], paths.fb_err)
        fb_cost = jnp.minimum(c_fail, paths.fb_cost)
        ended = paths.ended + jax.ops.segment_sum(failed.astype(jnp.int32), owner, num_segments=L + 1)[:L]
        live = paths.k < K
        done = live & (solved | (ended >= R))
        q_rec = jnp.where(solved[:, None], q_conv, fb_q)
        if continuous is not None:  # the angle within half a turn of the pose's seed
            q_rec = jnp.where(continuous, paths.seed + wrap_angle(q_rec - paths.seed), q_rec)
        err_rec = jnp.where(solved[:, None], err_conv, fb_err)
        reached = solved | (err_rec[:, 0] <= tol_pos_m)
        if not position_only:
            reached = solved | (reached & (err_rec[:, 1] <= tol_rot_rad))
        jump = jnp.max(jnp.abs(q_rec - paths.seed), axis=-1)
        jump = jnp.where((paths.k == 0) & ~has_start, 0.0, jump)
        at = jnp.where(done, paths.k, K)  # out of range: dropped
        failing = paths.failing + (done & (~reached | (jump > max_jump_rad))).astype(jnp.int32)
        unreached = paths.unreached + (done & ~reached).astype(jnp.int32)
        k = paths.k + done.astype(jnp.int32)
        # A plan failing at more poses than a finished plan of its path can no longer win;
        # a path all of whose plans miss more than max_unreached poses is not needed.
        fin = jnp.where(k >= K, failing, big)
        hopeless = jax.ops.segment_min(unreached, group, num_segments=P)[group] > max_unreached
        k = jnp.where((failing > jax.ops.segment_min(fin, group, num_segments=P)[group]) | hopeless, K, k)
        moved = k != paths.k
        # Lanes whose attempt ended, or whose path moved on, are free.
        free = ~active | converged | failed | moved[oc]
        iters = paths.iters + jax.ops.segment_sum(jnp.where(free, w.it, 0), owner, num_segments=L + 1)[:L]
        paths = _Paths(k=k, seed=jnp.where(done[:, None], q_rec, paths.seed),
                       started=jnp.where(moved, 0, paths.started), ended=jnp.where(moved, 0, ended),
                       fb_q=fb_q, fb_cost=jnp.where(moved, jnp.inf, fb_cost), fb_err=fb_err, failing=failing, unreached=unreached,
                       out_q=paths.out_q.at[ids, at].set(q_rec, mode="drop"),
                       out_reached=paths.out_reached.at[ids, at].set(reached, mode="drop"),
                       out_err=paths.out_err.at[ids, at].set(err_rec, mode="drop"),
                       out_jump=paths.out_jump.at[ids, at].set(jump, mode="drop"),
                       out_iters=paths.out_iters.at[ids, at].set(iters, mode="drop"),
                       iters=jnp.where(moved, 0, iters))
        w = w._replace(owner=jnp.where(free, L, w.owner), status=jnp.where(free, _IDLE, w.status))
        paths, w = assign(paths, w, step)
        return paths, w, step + 1

    paths, w = assign(paths, idle, jnp.int32(-1))
    paths, _, _ = jax.lax.while_loop(cond, body, (paths, w, jnp.int32(0)))
    path = JointPath(q=paths.out_q, reached=paths.out_reached, pos_err=paths.out_err[..., 0],
                     rot_err=paths.out_err[..., 1], jump=paths.out_jump, smooth=paths.out_jump <= max_jump_rad,
                     iterations=paths.out_iters)
    path = jax.tree_util.tree_map(lambda x: jnp.moveaxis(x, 0, 1), path)  # (K, L, ...)
    if S > 1:
        path = _best_start(path, P, S)
    return jax.tree_util.tree_map(lambda x: jnp.moveaxis(x, 0, 1).reshape(batch + (K,) + x.shape[2:]), path)


def plan_joint_path(robot: Robot, T_a_e_path, q_start=None, *, key, max_jump_rad: float = DEFAULT_MAX_JUMP_RAD,
                    n_restarts: int = 16, max_iters: int = 100, position_only: bool | None = None,
                    pos_weight: float = 1.0, rot_weight: float | None = None, tol_pos_m: float = 1e-4,
                    tol_rot_rad: float = 1e-3, round_iters: int = 10,
                    restart_spread_rad: float = DEFAULT_RESTART_SPREAD_RAD, n_starts: int = 32,
                    max_unreached: int | None = None, start_slots: int | None = None,
                    paths: int | None = None) -> JointPath:
    """Joint path through tip poses ``T_a_e_path`` (base frame), each IK seeded by the last.

    Args:
        robot: the arm.
        T_a_e_path: (..., K, 4, 4) tip poses in the arm's base frame, in path order; leading
            dimensions are independent paths planned together.
        q_start: (..., n) or (n,) configuration before the first pose (e.g. the arm's current
            one); default: the path is planned from ``n_starts`` solutions of the first pose
            (from the middle of the joint range and from random configurations) and the
            best is kept: fewest unreached poses and jumps, then least joint travel. Which
            IK branch the path starts on decides whether a joint runs into its limit
            half-way (a wrist roll turning with the object, say).
        key: ``jax.random`` key for the IK restarts.
        max_jump_rad: bound on the largest joint change between consecutive poses [rad]; larger
            changes are reported in ``JointPath.smooth``.
        n_restarts, max_iters, position_only, pos_weight, rot_weight, tol_pos_m, tol_rot_rad,
        round_iters: as :func:`jaxsoft.ik.solve_ik`.
        restart_spread_rad: half of the restarts at a pose start near the previous pose's
            solution (normal, this deviation [rad]), so a stalled attempt is retried on the
            same branch before anywhere else; 0: all restarts anywhere within the limits.
        max_unreached: planning a path stops once every plan of it (each start) has missed
            more than this many poses (its result then counts the poses not planned as
            unreached): a caller that only needs paths better than a known one (the
            placement's base search) saves the rest. Default: every pose is planned.
        start_slots: plan in the compiled program for this many starts (default
            ``n_starts``), so a plan from fewer starts (a first try from one) reuses it.
        paths: plan only the first this many paths of the (flattened) batch; the others
            are padding of a fixed batch size, not planned (their results mean nothing).

    Returns:
        :class:`JointPath` with batch shape (..., K).
    """
    T = np.asarray(T_a_e_path)  # host-side shape work: no small compiles
    if not np.issubdtype(T.dtype, np.floating):
        T = T.astype(np.float32)
    T = T.astype(jax.dtypes.canonicalize_dtype(T.dtype))  # float64 only under jax_enable_x64
    if T.ndim < 3 or T.shape[-2:] != (4, 4) or T.shape[-3] < 1:
        raise InputDataError(f"plan_joint_path: T_a_e_path must have shape (..., K, 4, 4) with K >= 1, "
                             f"got {T.shape}")
    n = robot.n_joints
    batch, K = T.shape[:-3], T.shape[-3]
    P = math.prod(batch)
    dtype = T.dtype
    has_start = q_start is not None
    if has_start:
        q0 = np.asarray(q_start, dtype)
        if q0.shape[-1:] != (n,):
            raise InputDataError(f"plan_joint_path: q_start must have shape (..., {n}) for {robot.name}, "
                                 f"got {q0.shape}")
        q0 = np.broadcast_to(q0, batch + (n,)).reshape(P, n)
    else:
        q0 = np.zeros((P, n), dtype)  # the middle of the joint range, inside _plan
    if position_only is None:
        position_only = n < 6
    f = partial(jnp.asarray, dtype=dtype)
    S = 1 if has_start else max(1, int(n_starts if start_slots is None else start_slots))
    counts = np.array([P if paths is None else paths, n_restarts, max_iters, round_iters,
                       K if max_unreached is None else max_unreached, min(S, max(1, int(n_starts)))], np.int32)
    return _plan(robot, T.reshape((P, K, 4, 4)), q0, has_start, key, f(pos_weight),
                       f(-1.0 if rot_weight is None else rot_weight), f(tol_pos_m), f(tol_rot_rad), f(max_jump_rad),
                       f(restart_spread_rad), counts, batch=tuple(batch),
                       n_starts=S, n_lanes=N_LANES,
                       position_only=bool(position_only))

def _best_start(path: JointPath, P: int, S: int) -> JointPath:
    """Of S plans per path (arrays (K, P * S, ...)), keep the one with the fewest failing
    poses (unreached or entered by a jump), then the least joint travel: (K, P, ...)."""
    K = path.q.shape[0]
    split = jax.tree_util.tree_map(lambda x: x.reshape((K, P, S) + x.shape[2:]), path)
    failing = jnp.sum(~split.reached | ~split.smooth, axis=0)  # (P, S)
    travel = jnp.sum(split.jump, axis=0)
    best = jnp.lexsort((travel, failing), axis=-1)[:, 0]  # (P,)

    def pick(x):
        idx = best.reshape((1, P, 1) + (1,) * (x.ndim - 3))
        return jnp.take_along_axis(x, jnp.broadcast_to(idx, (K, P, 1) + x.shape[3:]), axis=2)[:, :, 0]

    return jax.tree_util.tree_map(pick, split)
