"""The MPC's horizon problem: predicted joints, predicted tip, residuals and their Jacobian.

Joints: the compiled joint model (:mod:`~jaxsoft.control.mpc.model`) is linear, so the
angles after each of the next N ticks are an affine map of the joint state ``x`` (n, 4)
(from the observer) and the planned commands ``U`` (N, n):

    q[k, j] = F[j, k] . x[j] + sum_{i <= k} G[j, k, i] U[i, j]        k = 0..N-1

Tip: the nominal kinematics at the predicted angles, corrected by the offset between the
measured tip pose and the nominal model at the estimated angles (the correction that
makes the hybrid servo work, Sec. 3.2.2, held constant over the horizon):

    p = p_nom(q) + d_p,    R = exp(d_r) R_nom(q)        (offset d = (d_p, d_r), base frame)

The cost of a plan: a robust (pseudo-Huber) loss of the tip's distance to the goal at
each tick, plus half the squared norm of the other residuals (command changes, commands
off the plan's steady one, stiff penalties past the rate and joint limits). With a joint
path (the planner's feed-forward along the reference, ``HorizonProblem.path``), the
command changes and the commands off the steady one are measured against the path's own
(times ``path_weight``): the plan moves with the path at no cost, and the tip feedback
only pays for what it corrects on top of it (the prior the hybrid servo's feed-forward
is). A held path (or none) leaves them as they were. The Jacobian
of the residuals is exact (the geometric Jacobian at each predicted tick and the SO(3)
log's derivative, chained through the linear joint map); the tests check it against
finite differences.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from jaxsoft.geometry import rotation_error_vector, skew, so3_exp, so3_log
from jaxsoft.ik import fk_jacobian_batch_last
from jaxsoft.kinematics import fk

_DEG = jnp.pi / 180.0


class HorizonProblem(NamedTuple):
    """One tick's horizon problem: everything the residuals need besides the plan ``U``.

    robot: the nominal model; config: the ServoConfig (its gains are the MPC's
    :class:`~jaxsoft.control.laws.mpc.MPCGains`; ``dq_max_rad`` is the rate limit); model:
    the :class:`~jaxsoft.control.mpc.model.PredictionModel`; x (n, 4): the joint state now;
    u_prev (n,): the command in force; offset (6,): the tip offset; T_goal (N, 4, 4): the
    pose wanted after each of the next N ticks; q_min, q_max (n,): the joint limits;
    path (N + 1, n) or None: the joint path (feed-forward) at the command in force and at
    each of the next N ticks, whose motion the plan follows as its prior (None, or a
    constant path: no prior).
    """

    robot: Any
    config: Any
    model: Any
    x: jax.Array
    u_prev: jax.Array
    offset: jax.Array
    T_goal: jax.Array
    q_min: jax.Array
    q_max: jax.Array
    path: Any = None


def predict_joints(model, x, U):
    """Joint angles (N, n) after each planned tick from the state ``x`` (n, 4) and the
    commands ``U`` (N, n)."""
    return jnp.einsum("jka,ja->kj", model.F, x) + jnp.einsum("jki,ij->kj", model.G, U)


def predicted_tip(robot, q, offset, position_only: bool):
    """The tip pose (4, 4) the MPC believes in at joint angles ``q`` (n,): nominal plus offset."""
    T = fk(robot, q)
    T = T.at[:3, 3].add(offset[:3])
    if not position_only:
        T = T.at[:3, :3].set(so3_exp(offset[3:]) @ T[:3, :3])
    return T


def tip_offset(robot, q, T_meas, position_only: bool):
    """The measured tip pose relative to the nominal model at ``q`` (n,) (the angles when
    the tip was measured): d (6,) = (p_meas - p_nom, rotation vector of R_meas R_nom^T);
    rotation zero when position only."""
    T = fk(robot, q)
    d_p = T_meas[:3, 3] - T[:3, 3]
    if position_only:
        return jnp.concatenate([d_p, jnp.zeros(3, d_p.dtype)])
    return jnp.concatenate([d_p, so3_log(T_meas[:3, :3] @ T[:3, :3].T)])


def approach_goal(T_ref, T_now, approach):
    """The poses the plan aims at: the reference (N, 4, 4) plus the tip's error now to the
    first of them, fading by ``approach`` (N,) (``exp(-t_k / tau)``; Richalet's reference
    trajectory), so a large error is closed smoothly, not lunged at with commands that
    bet on the joint model, while a small one is still tracked. T_now: (4, 4)."""
    e_p = T_now[:3, 3] - T_ref[0, :3, 3]
    e_r = so3_log(T_now[:3, :3] @ T_ref[0, :3, :3].T)
    R = so3_exp(approach[:, None] * e_r) @ T_ref[:, :3, :3]
    p = T_ref[:, :3, 3] + approach[:, None] * e_p
    return T_ref.at[:, :3, :3].set(R).at[:, :3, 3].set(p)


def _inv_right_jacobian(e):
    """J_r^-1 of SO(3) at the rotation vector e (..., 3): log(exp(e) exp(x)) = e + J_r^-1 x
    to first order. (..., 3, 3); a series near theta = 0."""
    theta2 = jnp.sum(e * e, -1)
    small = theta2 < 1e-6
    t2 = jnp.where(small, 1.0, theta2)
    t = jnp.sqrt(t2)
    c = jnp.where(small, 1.0 / 12.0 + theta2 / 720.0, 1.0 / t2 - (1.0 + jnp.cos(t)) / (2.0 * t * jnp.sin(t)))
    K = skew(e)
    return jnp.eye(3, dtype=e.dtype) + 0.5 * K + c[..., None, None] * (K @ K)


def tip_errors(robot, q, offset, T_goal, position_only: bool, with_jacobian: bool = False):
    """Goal minus predicted tip pose at the joint angles ``q`` (L, n), against ``T_goal``
    (L, 4, 4): e (L, m), position then the rotation vector taking the prediction to the
    goal (m = 3 or 6). With ``with_jacobian`` also de/dq (L, m, n), exact: ``-J_v`` for
    position, ``-J_r^-1(e_r) R_d J_w`` for rotation (R_d: the offset's rotation)."""
    R, p, J = fk_jacobian_batch_last(robot, q.T)
    R, p, J = jnp.moveaxis(R, -1, 0), p.T + offset[:3], jnp.moveaxis(J, -1, 0)
    e = T_goal[:, :3, 3] - p
    de = -J[:, :3]
    if not position_only:
        R_d = so3_exp(offset[3:])
        e_r = rotation_error_vector(T_goal[:, :3, :3], R_d @ R)
        e = jnp.concatenate([e, e_r], -1)
        de = jnp.concatenate([de, -_inv_right_jacobian(e_r) @ (R_d @ J[:, 3:])], -2)
    return (e, de) if with_jacobian else e


def _track_scale(config):
    """(N, m) factors of the tracking residuals: 1 / scale times the square root of each
    tick's weight, which ramps from ``first_weight`` to 1 over the horizon (errors the
    joints cannot remove yet cost little), plus ``terminal_weight`` on the last tick."""
    g = config.gains
    N, m = g.horizon, config.task_dim
    scale = jnp.concatenate([jnp.full(3, g.pos_scale_m), jnp.full(m - 3, g.rot_scale_deg * _DEG)])
    ramp = g.first_weight + (1.0 - g.first_weight) * jnp.arange(1, N + 1) / N
    return jnp.sqrt(ramp.at[-1].add(g.terminal_weight))[:, None] / scale[None, :]


def _other_residuals(problem: HorizonProblem, U, q):
    """Command changes over du_scale and commands off the plan's last (steady) one over
    drive_scale (N, 2n), both against the joint path's (``problem.path``) when there is
    one; beyond-limit amounts over limit_scale of the changes (past the
    rate limit), the commands and the predicted joints (N, 3n)."""
    g, rate = problem.config.gains, problem.config.dq_max_rad
    du = jnp.diff(jnp.concatenate([problem.u_prev[None], U]), axis=0)
    shape = U - U[-1]
    if problem.path is not None:  # measured against the joint path's motion (a constant path: unchanged)
        P = g.path_weight * problem.path
        du_path, shape = du - jnp.diff(P, axis=0), shape - (P[1:] - P[-1])
    else:
        du_path = du
    smooth = jnp.concatenate([du_path / (g.du_scale_deg * _DEG), shape / (g.drive_scale_deg * _DEG)], -1)
    past = lambda v, lo, hi: jnp.maximum(v - hi, 0.0) + jnp.minimum(v - lo, 0.0)  # noqa: E731
    over = jnp.concatenate([past(du, -rate, rate), past(U, problem.q_min, problem.q_max),
                            past(q, problem.q_min, problem.q_max)], -1) / (g.limit_scale_deg * _DEG)
    return smooth, over


def residuals(problem: HorizonProblem, U):
    """Stacked residuals (N*m + 5*N*n,) of the plan ``U`` (N, n): first the tip tracking
    (N*m: scaled by pos_scale_m and rot_scale_deg, ticks weighted by :func:`_track_scale`),
    then command changes (by du_scale_deg), commands off the plan's last one (by
    drive_scale_deg: overdriving a joint, or swinging redundant ones, to gain a little
    speed bets on the joint model most), and how far changes exceed the rate limit and
    commands and predicted joints the joint limits (by limit_scale_deg: stiff penalties;
    :func:`~jaxsoft.control.mpc.solver.project` makes the sent commands obey them exactly)."""
    c = problem.config
    q = predict_joints(problem.model, problem.x, U)
    track = tip_errors(problem.robot, q, problem.offset, problem.T_goal, c.position_only) * _track_scale(c)
    smooth, over = _other_residuals(problem, U, q)
    return jnp.concatenate([track.ravel(), smooth.ravel(), over.ravel()])


def robust_weights(track, robust_scale):
    """Per-tick weights (N,) of the tracking residuals (N, m) that turn their half squared
    norm into the pseudo-Huber loss ``delta^2 (sqrt(1 + |e|^2 / delta^2) - 1)`` (iteratively
    reweighted least squares): quadratic for errors below ``delta = robust_scale`` (in units
    of the scales), linear beyond, so a large error does not buy any command to shrink it."""
    return 1.0 / jnp.sqrt(1.0 + jnp.sum(track * track, -1) / robust_scale**2)


def _robust_loss(track, delta):
    return jnp.sum(delta**2 * (jnp.sqrt(1.0 + jnp.sum(track * track, -1) / delta**2) - 1.0), -1)


def costs(problem: HorizonProblem, plans):
    """The cost of several plans (P, N, n) at once (one pass over the chain): (P,)."""
    P, N, n = plans.shape
    c = problem.config
    q = jax.vmap(lambda U: predict_joints(problem.model, problem.x, U))(plans)          # (P, N, n)
    T_goal = jnp.broadcast_to(problem.T_goal, (P,) + problem.T_goal.shape).reshape(P * N, 4, 4)
    track = tip_errors(problem.robot, q.reshape(P * N, n), problem.offset, T_goal, c.position_only)
    track = track.reshape(P, N, -1) * _track_scale(c)
    smooth, over = jax.vmap(lambda U, qq: _other_residuals(problem, U, qq))(plans, q)
    return _robust_loss(track, c.gains.robust_scale) + 0.5 * (jnp.sum(smooth**2, (1, 2)) + jnp.sum(over**2, (1, 2)))


def linearize(problem: HorizonProblem, U):
    """(r, J): :func:`residuals` and their exact Jacobian (N*m + 5*N*n, N*n) at ``U``."""
    c, g = problem.config, problem.config.gains
    N, n = U.shape
    q = predict_joints(problem.model, problem.x, U)
    w = _track_scale(c)
    e, de_dq = tip_errors(problem.robot, q, problem.offset, problem.T_goal, c.position_only, with_jacobian=True)
    e, de_dq = e * w, de_dq * w[:, :, None]                               # (N, m), (N, m, n)
    # q[k, j] depends on U[i, j] through G[j, k, i] only: chain per joint.
    J_track = jnp.einsum("kaj,jki->kaij", de_dq, problem.model.G)
    eye_n, eye_N = jnp.eye(n, dtype=U.dtype), jnp.eye(N, dtype=U.dtype)
    D = eye_N - jnp.eye(N, k=-1, dtype=U.dtype)                           # du = D U - u_prev
    per_joint = lambda M: jnp.einsum("ki,bj->kbij", M, eye_n)  # noqa: E731  (N, N) -> (N, n, N, n)
    J_smooth = jnp.concatenate([per_joint(D) / (g.du_scale_deg * _DEG),
                                per_joint(eye_N - eye_N[-1]) / (g.drive_scale_deg * _DEG)], 1)
    du = jnp.diff(jnp.concatenate([problem.u_prev[None], U]), axis=0)
    rate = c.dq_max_rad
    past = lambda v, lo, hi: ((v > hi) | (v < lo)).astype(U.dtype) / (g.limit_scale_deg * _DEG)  # noqa: E731
    J_over = jnp.concatenate([per_joint(D) * past(du, -rate, rate)[:, :, None, None],
                              per_joint(eye_N) * past(U, problem.q_min, problem.q_max)[:, :, None, None],
                              jnp.einsum("kb,bki,bj->kbij", past(q, problem.q_min, problem.q_max), problem.model.G,
                                         eye_n)], 1)
    smooth, over = _other_residuals(problem, U, q)
    r = jnp.concatenate([e.ravel(), smooth.ravel(), over.ravel()])
    J = jnp.concatenate([J_track.reshape(-1, N * n), J_smooth.reshape(-1, N * n), J_over.reshape(-1, N * n)])
    return r, J
