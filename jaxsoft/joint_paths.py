"""Joint paths along a sequence of tip poses (the thesis's placement check, Sec. 4.3).

IK at each pose is seeded with the solution at the previous pose, so consecutive
configurations stay on one branch of the inverse kinematics; the solver keeps, among
converged attempts, the one closest to its seed, and falls back to restarts (half near the
previous solution, half anywhere within the limits) only when the previous solution does
not lead to the next pose. Without a start configuration, the path is planned from several
solutions of the first pose and the one that follows best is kept. Poses are visited by a
``lax.scan`` (one compiled step, any path length), and any number of paths (e.g. the same
object path from many perturbed bases) are planned together as the batch of each step.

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
from jaxsoft.ik import default_rot_weight, ik_weights, solve_ik_flat
from jaxsoft.robot.model import Robot

DEFAULT_MAX_JUMP_RAD = math.radians(20.0)  # a larger change between neighbouring poses is a jump
DEFAULT_RESTART_SPREAD_RAD = math.radians(10.0)  # half the restarts start this close to the previous pose's q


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


def _scan_poses(robot, T_path, q_start, has_start, key, w, tol_pos_m, tol_rot_rad, max_jump_rad, spread_rad, *,
                n_restarts, max_iters, round_iters, position_only):
    """T_path (K, P, 4, 4), q_start (P, n) -> JointPath with (K, P, ...) arrays."""

    def step(q_prev, x):
        k, T_k = x
        # The first pose has no previous solution to stay near: restarts anywhere.
        res = solve_ik_flat(robot, T_k, q_prev, w, tol_pos_m, tol_rot_rad,
                            jnp.where((k == 0) & ~has_start, 0.0, spread_rad), key=jax.random.fold_in(key, k),
                            n_restarts=n_restarts, max_iters=max_iters, round_iters=round_iters,
                            position_only=position_only)
        jump = jnp.max(jnp.abs(res.q - q_prev), axis=-1)
        jump = jnp.where((k == 0) & ~has_start, 0.0, jump)  # traced flag: one compile either way
        out = JointPath(res.q, res.success, res.pos_err, res.rot_err, jump, jump <= max_jump_rad, res.iterations)
        return res.q, out

    K = T_path.shape[0]
    _, path = jax.lax.scan(step, q_start, (jnp.arange(K), T_path))
    return path


# traced once per machine, not per process (the planner took 1.5-3 s to trace and lower)
@cached_jit(static_argnames=("batch", "n_starts", "n_restarts", "max_iters", "round_iters", "position_only"))
def _plan(robot, T, q_start, has_start, key, pos_weight, rot_weight, tol_pos_m, tol_rot_rad, max_jump_rad, spread_rad,
          *, batch, n_starts, n_restarts, max_iters, round_iters, position_only):
    """The whole planner in one program (eager steps around it compiled one small program
    each, seconds in all). T (P, K, 4, 4), q_start (P, n) -> JointPath of batch + (K, ...)."""
    P, K = T.shape[:2]
    n = robot.n_joints
    dtype = T.dtype
    lo, hi = jnp.asarray(robot.q_min, dtype), jnp.asarray(robot.q_max, dtype)
    mid = jnp.where(jnp.isfinite(lo + hi), 0.5 * (lo + hi), 0.0)
    q0 = jnp.where(has_start, q_start, mid)
    rw = jnp.where(rot_weight < 0, default_rot_weight(robot).astype(dtype), rot_weight)
    w = ik_weights(robot, dtype, pos_weight, rw, position_only)
    S = n_starts
    if S > 1:
        key, k_starts = jax.random.split(key)
        lo_s, hi_s = jnp.maximum(lo, -jnp.pi), jnp.minimum(hi, jnp.pi)
        starts = lo_s + jax.random.uniform(k_starts, (P, S, n), dtype) * (hi_s - lo_s)
        q0 = starts.at[:, 0].set(q0).reshape(P * S, n)
    T_kp = jnp.repeat(jnp.moveaxis(T, 1, 0), S, axis=1)  # (K, P * S, 4, 4)
    path = _scan_poses(robot, T_kp, q0, has_start, key, w, tol_pos_m, tol_rot_rad, max_jump_rad, spread_rad,
                       n_restarts=n_restarts, max_iters=max_iters, round_iters=round_iters,
                       position_only=position_only)
    if S > 1:
        path = _best_start(path, P, S)
    return jax.tree_util.tree_map(lambda x: jnp.moveaxis(x, 0, 1).reshape(batch + (K,) + x.shape[2:]), path)


def plan_joint_path(robot: Robot, T_a_e_path, q_start=None, *, key, max_jump_rad: float = DEFAULT_MAX_JUMP_RAD,
                    n_restarts: int = 16, max_iters: int = 100, position_only: bool | None = None,
                    pos_weight: float = 1.0, rot_weight: float | None = None, tol_pos_m: float = 1e-4,
                    tol_rot_rad: float = 1e-3, round_iters: int = 10,
                    restart_spread_rad: float = DEFAULT_RESTART_SPREAD_RAD, n_starts: int = 32) -> JointPath:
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
    return _plan(robot, T.reshape((P, K, 4, 4)), q0, has_start, key, f(pos_weight),
                 f(-1.0 if rot_weight is None else rot_weight), f(tol_pos_m), f(tol_rot_rad),
                 f(max_jump_rad), f(restart_spread_rad), batch=tuple(batch), n_starts=1 if has_start else max(1, int(n_starts)),
                 n_restarts=int(n_restarts), max_iters=int(max_iters), round_iters=int(round_iters),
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
