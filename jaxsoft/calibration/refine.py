"""Joint refinement of rotation and translation by Levenberg-Marquardt.

The thesis solves the rotation (Eq. 3.6, XYZ Euler angles, BFGS, 50 random restarts) and
then the translation (Eq. 3.7) with the rotation fixed. Here both are refined together by
Levenberg-Marquardt on a singularity-free parameterisation: each step perturbs the current
rotation on the manifold, ``R <- R exp(w)`` (``geometry.so3_exp``), and the translation
additively, ``t <- t + v``, so there is no gimbal lock and no wrap-around. The Jacobians
with respect to ``(v, w)`` at 0 are written out in closed form (:func:`axxb_jacobian`,
:func:`axyb_jacobian`, :func:`axyb_row_jacobian`; the derivations are in their
docstrings, checked against finite differences in the tests): the same numbers as
``jax.jacfwd`` through the SE(3) exponential, in a few small fused operations that share
the residuals' products, so an LM iteration is one evaluation of residuals and Jacobian.
All restarts run in one ``vmap``-ed call, screened: every start gets a few iterations, then
only the closed-form start and the best few others go on to the full count (most random
starts are far from any optimum, and a refinement from each cost ten times what the rest
of a calibration does); the best final cost wins.

Two residual models:

- ``"deltas"``: AX = XB on motions (Eq. 3.5). Per motion, the chordal rotation residual
  ``(R_A - R_X R_B R_X^T) / sqrt(2)`` (Eq. 3.6 is its squared norm; its norm is
  ``2 sin(theta/2)``, about the angle) and the translation residual
  ``R_A t_X + t_A - R_X t_B - t_X`` (the last column of Eq. 3.7).
- ``"poses"``: AX = YB on the samples themselves, ``T_A_a[k] X = Y T_B_b[k]`` with
  ``Y = T_A_B`` (Eq. 3.3) estimated jointly. Per sample, the residual between sensor a's
  measured pose and the one predicted from sensor b, ``Y T_B_b[k] inv(X)``. Each sample
  appears once, so the noise of the residuals is independent, which the motions of
  ``"deltas"`` (sharing samples) are not.

Rotation and translation residuals are divided by scales estimated from the data (median
residual size at the start, then again at the first optimum), so neither unit dominates.
A robust loss (Huber or Cauchy, on each motion's or sample's scaled residual norm) is
applied by iteratively reweighted least squares inside the LM loop.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxsoft.geometry import make_transform, skew, so3_exp
from jaxsoft.linalg import spd_solve

MODELS = ("poses", "deltas")
ROBUST_LOSSES = ("none", "huber", "cauchy")
_CHI2_3_MEDIAN_OVER_MEAN = 2.366 / 3.0  # a 3-DoF residual's squared norm: median / mean
SCREEN_ITERS = 2  # iterations every start gets before the screening
KEEP_STARTS = 6  # starts refined to the full count: the closed form and the best others


class RefineOutput(NamedTuple):
    """Refined transforms and the cost of every restart."""

    X: jax.Array  # (4, 4) T_a_b, best restart
    Y: jax.Array | None  # (4, 4) T_A_B refined jointly ("poses"); None for "deltas" (Eq. 3.3 from X, on the host)
    cost: jax.Array  # () final robust cost of the best restart (in scaled units)
    restart_costs: jax.Array  # (r,) final cost of every restart (after the screening, if screened out)
    restart_X: jax.Array  # (r, 4, 4) final X of every restart (likewise)
    best: jax.Array  # () index of the winning restart (0 is the closed-form start)
    sigma_rot: jax.Array  # () rotation residual scale (chordal, ~rad)
    sigma_trans: jax.Array  # () translation residual scale (m)


def retract(T, xi):
    """``T`` perturbed by ``xi = (v, w)``: rotation ``R exp(w)``, translation ``t + v``."""
    return make_transform(T[:3, :3] @ so3_exp(xi[3:]), T[:3, 3] + xi[:3])


def axxb_jacobian(X, A, B):
    """Per-motion residuals of ``A = X B inv(X)`` and their Jacobian with respect to
    ``xi = (v, w)`` of ``X <- (R_X exp(w), t_X + v)`` at 0: the chordal rotation residual
    ``(R_A - R_X R_B R_X^T) / sqrt(2)`` r_rot (m, 9) (row-major), the translation residual
    ``R_A t_X + t_A - R_X t_B - t_X`` r_t (m, 3), J_rot (m, 9, 6), J_t (m, 3, 6).

    With ``M = R_X R_B R_X^T``, ``d/dw_k [R_X exp(w) R_B exp(-w) R_X^T] = [x_k]x M - M [x_k]x``
    (``x_k`` the k-th column of R_X, from ``R [e]x R^T = [R e]x``). Column j of ``[x]x M`` is
    ``x x M_:j = -[M_:j]x x`` and row i of ``M [x]x`` is ``(M_i: x x)^T = ([M_i:]x x)^T``, so
    ``d r_rot[i, j] / dw = ([M_:j]x R_X)_i: + ([M_i:]x R_X)_j:`` over ``sqrt(2)``, and r_rot
    does not depend on v. The translation residual ``R_A t_X + t_A - R_X t_B - t_X`` (the
    last column of Eq. 3.7) is linear in v, ``R_A - I``, and
    ``d(-R_X exp(w) t_B)/dw = R_X [t_B]x``.
    """
    R_X, t_X = X[:3, :3], X[:3, 3]
    R_A, t_A = A[:, :3, :3], A[:, :3, 3]
    R_B, t_B = B[:, :3, :3], B[:, :3, 3]
    m = A.shape[0]
    M = R_X @ R_B @ R_X.T
    s2 = jnp.sqrt(jnp.asarray(2.0, A.dtype))
    # (m, 2, 3, 3, 3): [M_:j]x R_X over j, [M_i:]x R_X over i, in one product
    C = skew(jnp.stack([jnp.swapaxes(M, -1, -2), M], 1)) @ R_X
    dw = (jnp.swapaxes(C[:, 0], 1, 2) + C[:, 1]).reshape(m, 9, 3) / s2  # [i, j, k] -> (3i + j, k)
    r_rot = (R_A - M).reshape(m, 9) / s2
    r_t = R_A @ t_X + t_A - t_B @ R_X.T - t_X
    eye = jnp.eye(3, dtype=A.dtype)
    J_rot = jnp.concatenate([jnp.zeros_like(dw), dw], -1)
    J_t = jnp.concatenate([R_A - eye, R_X @ skew(t_B)], -1)
    return r_rot, r_t, J_rot, J_t


def _axyb_prediction(X, Y, T_A_a, T_B_b):
    """The shared part of :func:`axyb_jacobian`, :func:`axyb_row_jacobian` and the noise
    model's Jacobians (``noise.noise_components``): the predicted
    rotation ``P = R_Y R_B R_X^T``, ``Q = R_Y R_B``, and the translation residual
    ``r_t = t_A_a - t_pred`` (n, 3) with its Jacobian (n, 3, 12) (derivation there)."""
    R_X, t_X = X[:3, :3], X[:3, 3]
    R_Y, t_Y = Y[:3, :3], Y[:3, 3]
    Q = R_Y @ T_B_b[:, :3, :3]
    P = Q @ R_X.T
    u = T_B_b[:, :3, 3] @ R_Y.T - P @ t_X
    eye = jnp.broadcast_to(jnp.eye(3, dtype=P.dtype), P.shape)
    # [p]x Q = Q [Q^T p]x with Q^T p = R_X^T t_X for every sample: products with one
    # matrix, no batch of 3x3 products (a loop of tiny GEMMs on CPU)
    J_t = jnp.concatenate([P, Q @ skew(R_X.T @ t_X), -eye, skew(u) @ R_Y], -1)
    return P, Q, T_A_a[:, :3, 3] - u - t_Y, J_t


def axyb_jacobian(X, Y, T_A_a, T_B_b):
    """Per-sample residuals between ``T_A_a`` and ``Y T_B_b inv(X)``, rotation
    ``(R_A_a - R_pred) / sqrt(2)`` r_rot (n, 9) (row-major) and translation
    ``t_A_a - t_pred`` r_t (n, 3), and their Jacobian with respect to
    ``xi = (v_X, w_X, v_Y, w_Y)`` of ``X <- (R_X exp(w_X), t_X + v_X)``,
    ``Y <- (R_Y exp(w_Y), t_Y + v_Y)`` at 0: J_rot (n, 9, 12), J_t (n, 3, 12).

    The prediction is ``P = R_Y exp(w_Y) R_B exp(-w_X) R_X^T`` (R_B = R_B_b[k]) and
    ``t_pred = R_Y exp(w_Y) t_B + t_Y + v_Y - P (t_X + v_X)``. With ``Q = R_Y R_B``, columns
    ``y_k`` of R_Y and ``q_k`` of Q, and ``R [e]x R^T = [R e]x``:
    ``dP/dw_Y,k = [y_k]x P`` and ``dP/dw_X,k = -[q_k]x P``; column j of ``[a]x P`` is
    ``a x P_:j = -[P_:j]x a``, so ``d r_rot[:, j] / dw_Y = [P_:j]x R_Y / sqrt(2)`` and
    ``d r_rot[:, j] / dw_X = -[P_:j]x Q / sqrt(2)`` (r_rot is ``(R_A_a - P) / sqrt(2)``).
    For ``r_t = t_A_a - t_pred`` with ``p = P t_X`` and ``u = R_Y t_B - p``:
    ``dr_t/dv_X = P``, ``dr_t/dv_Y = -I``, ``dr_t/dw_X = [p]x Q`` (from
    ``d(P t_X)/dw_X,k = -q_k x p``) and ``dr_t/dw_Y = [u]x R_Y`` (from
    ``d t_pred/dw_Y,k = y_k x R_Y t_B - y_k x p``).
    """
    n = T_A_a.shape[0]
    R_X, R_Y = X[:3, :3], Y[:3, :3]
    P, Q, r_t, J_t = _axyb_prediction(X, Y, T_A_a, T_B_b)
    s2 = jnp.sqrt(jnp.asarray(2.0, P.dtype))
    # With [a]x R = R [R^T a]x: [P_:j]x Q = Q [x^j]x (Q^T P = R_X^T, x^j row j of R_X) and
    # [P_:j]x R_Y = R_Y [N_:j]x (N = R_Y^T P = R_B R_X^T): products with one matrix each.
    dw_X = -jnp.einsum("nim,jmk->nijk", Q, skew(R_X))
    N = T_B_b[:, :3, :3] @ R_X.T
    dw_Y = jnp.einsum("im,njmk->nijk", R_Y, skew(jnp.swapaxes(N, -1, -2)))
    zero = jnp.zeros((n, 9, 3), P.dtype)
    J_rot = jnp.concatenate([zero, dw_X.reshape(n, 9, 3), zero, dw_Y.reshape(n, 9, 3)], -1) / s2
    return (T_A_a[:, :3, :3] - P).reshape(n, 9) / s2, r_t, J_rot, J_t


def axyb_row(X, Y, T_a, T_b):
    """One sample's 6-vector residual between ``T_A_a`` and ``T_pred = Y T_B_b inv(X)``:
    rotation ``vee(E - E^T) / 2`` of ``E = R_A_a^T R_pred`` (``sin(theta) * axis``, the
    rotation vector to first order; used only near the optimum, after the restarts, where
    residuals are at noise level) and translation ``t_A_a - t_pred``. (4, 4) x4 -> (6,)."""
    R_pred = Y[:3, :3] @ T_b[:3, :3] @ X[:3, :3].T
    t_pred = Y[:3, :3] @ T_b[:3, 3] + Y[:3, 3] - R_pred @ X[:3, 3]
    E = T_a[:3, :3].T @ R_pred
    w = 0.5 * jnp.stack([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]])
    return jnp.concatenate([w, T_a[:3, 3] - t_pred])


def row_rotation(Rt, P):
    """The rotation rows of :func:`axyb_row` of every sample, ``w = vee(E - E^T) / 2`` with
    ``E = R_A_a^T P`` (Rt = R_A_a^T), and ``F0 = (tr(E) I - E) / 2``, their derivative with
    respect to a left perturbation of E: ``dw = F0 z`` for ``dE = [z]x E``
    (``vee([z]x E + E^T [z]x) = (tr(E) I - E) z``). (n, 3, 3) x2 -> (n, 3), (n, 3, 3)."""
    E = Rt @ P
    w = 0.5 * jnp.stack([E[:, 2, 1] - E[:, 1, 2], E[:, 0, 2] - E[:, 2, 0], E[:, 1, 0] - E[:, 0, 1]], -1)
    return w, 0.5 * (jnp.trace(E, axis1=-2, axis2=-1)[:, None, None] * jnp.eye(3, dtype=E.dtype) - E)


def axyb_row_jacobian(X, Y, T_A_a, T_B_b):
    """:func:`axyb_row` of every sample and its Jacobian with respect to
    ``xi = (v_X, w_X, v_Y, w_Y)`` (as :func:`axyb_jacobian`): r (n, 6), J (n, 6, 12).

    With ``E = R_A_a^T P``: ``dE/dw_Y,k = R_A_a^T [y_k]x P = [z_k]x E`` for
    ``z_k = R_A_a^T y_k``, and ``vee([z]x E + E^T [z]x) = (tr(E) I - E) z``, so the rotation
    rows are ``d vee(E - E^T)/2 / dw_Y = (tr(E) I - E) R_A_a^T R_Y / 2`` and likewise
    ``dw_X = -(tr(E) I - E) R_A_a^T Q / 2``; they do not depend on v. The translation rows
    are :func:`axyb_jacobian`'s.
    """
    P, Q, r_t, J_t = _axyb_prediction(X, Y, T_A_a, T_B_b)
    Rt = jnp.swapaxes(T_A_a[:, :3, :3], -1, -2)
    w, F0 = row_rotation(Rt, P)
    F = F0 @ Rt
    zero = jnp.zeros_like(F)
    J_rot = jnp.concatenate([zero, -F @ Q, zero, F @ Y[:3, :3]], -1)
    return jnp.concatenate([w, r_t], -1), jnp.concatenate([J_rot, J_t], 1)


def _robust_weight(s, loss: str, c):
    """IRLS weight of a residual of scaled norm s (rho'(s^2) form)."""
    if loss == "huber":
        return jnp.where(s <= c, 1.0, c / jnp.maximum(s, c))
    if loss == "cauchy":
        return 1.0 / (1.0 + (s / c) ** 2)
    return jnp.ones_like(s)


def _robust_cost(s2, loss: str, c):
    if loss == "huber":
        s = jnp.sqrt(s2)
        return jnp.sum(jnp.where(s <= c, s2, 2.0 * c * s - c * c))
    if loss == "cauchy":
        return jnp.sum(c * c * jnp.log1p(s2 / (c * c)))
    return jnp.sum(s2)


def residual_scales(r_rot, r_t, floor):
    """Rotation and translation residual scales per component: from the median squared norm
    of the rows (NaN rows ignored), robust to a few outliers, floored for exact data."""
    s_rot = jnp.sqrt(jnp.nanmedian(jnp.sum(r_rot**2, -1)) / _CHI2_3_MEDIAN_OVER_MEAN / 3.0)
    s_t = jnp.sqrt(jnp.nanmedian(jnp.sum(r_t**2, -1)) / _CHI2_3_MEDIAN_OVER_MEAN / 3.0)
    return jnp.maximum(s_rot, floor), jnp.maximum(s_t, floor)


def levenberg_marquardt(rows_fn, state, n_params: int, iters: int, loss: str, c):
    """Levenberg-Marquardt (Marquardt diagonal scaling) with IRLS robust weights.

    ``rows_fn(state) -> (r, J)``: rows ``r`` (m, k) of scaled residuals at ``state`` and
    their Jacobian ``J`` (m, k, n_params) with respect to the block-wise perturbation
    ``xi`` (6 per transform, :func:`retract`) at 0. ``state`` is a tuple of transforms.
    Each iteration evaluates rows and Jacobian once, at the candidate step; an accepted
    step carries them to the next iteration (a rejected one keeps the state's).
    Fixed iteration count (static shapes, no recompiles).
    """
    def retract_all(st, xi):
        return tuple(retract(T, xi[6 * k:6 * k + 6]) for k, T in enumerate(st))

    def cost_of(r):
        return _robust_cost(jnp.sum(r * r, -1), loss, c)

    def step(_, carry):
        st, cost, lam, r, J = carry
        w = _robust_weight(jnp.sqrt(jnp.sum(r * r, -1)), loss, c)  # (m,)
        H = jnp.einsum("m,mkp,mkq->pq", w, J, J)
        g = jnp.einsum("m,mkp,mk->p", w, J, r)
        D = jnp.diag(jnp.diag(H)) + 1e-12 * jnp.eye(n_params, dtype=H.dtype)
        xi = -spd_solve((H + lam * D)[..., None], g[:, None])[:, 0]
        cand = retract_all(st, xi)
        r_c, J_c = rows_fn(cand)
        c_new = cost_of(r_c)
        ok = jnp.isfinite(c_new) & (c_new <= cost)
        st, r, J = jax.tree.map(lambda a, b: jnp.where(ok, a, b), (cand, r_c, J_c), (st, r, J))
        cost = jnp.where(ok, c_new, cost)
        lam = jnp.clip(jnp.where(ok, lam / 3.0, lam * 4.0), 1e-9, 1e9)
        return st, cost, lam, r, J

    lam0 = jnp.asarray(1e-3, state[0].dtype)
    r0, J0 = rows_fn(state)
    st, cost, _, _, _ = jax.lax.fori_loop(0, iters, step, (state, cost_of(r0), lam0, r0, J0))
    return st, cost


def _scaled(r_rot, r_t, J_rot, J_t, s_rot, s_t, w):
    """Rows (m, 12) of residuals in units of their scales, times sqrt of the row weights,
    and their Jacobian (m, 12, p) likewise."""
    sw = jnp.sqrt(w)[:, None]
    r = jnp.concatenate([r_rot / s_rot, r_t / s_t], -1) * sw
    return r, jnp.concatenate([J_rot / s_rot, J_t / s_t], 1) * sw[..., None]


def refine(model: str, T_A_a, T_B_b, A, B, w, X_starts, Y_starts, *, iters: int, polish_iters: int,
           loss: str, c):
    """Refine every start in one vmapped LM, keep the best, re-estimate the scales, polish.

    ``w`` (m,) weights the rows (motions A, B for "deltas", samples T_A_a, T_B_b for
    "poses"; 0 drops a row).
    X_starts, Y_starts (r, 4, 4); restart 0 is the closed-form start, whose residuals set
    the scales. Returns a :class:`RefineOutput`.
    """
    floor = jnp.asarray(10.0 * jnp.finfo(T_A_a.dtype).eps, T_A_a.dtype)

    if model == "deltas":
        def raw(st):
            return axxb_jacobian(st[0], A, B)

        def start_state(X, Y):
            return (X,)
        n_params = 6
    else:
        def raw(st):
            return axyb_jacobian(st[0], st[1], T_A_a, T_B_b)

        def start_state(X, Y):
            return (X, Y)
        n_params = 12

    def scales(st):
        r_rot, r_t, _, _ = raw(st)
        keep = w > 0
        # median over kept rows only (NaN marks the dropped ones; shapes stay static)
        return residual_scales(jnp.where(keep[:, None], r_rot, jnp.nan),
                               jnp.where(keep[:, None], r_t, jnp.nan), floor)

    def solve(st, s_rot, s_t, n_it):
        return levenberg_marquardt(lambda state: _scaled(*raw(state), s_rot, s_t, w), st, n_params, n_it, loss, c)

    s_rot, s_t = scales(start_state(X_starts[0], Y_starts[0]))
    starts = jax.vmap(start_state)(X_starts, Y_starts)
    r = X_starts.shape[0]
    if r > KEEP_STARTS and iters > SCREEN_ITERS:
        # Screening: a few iterations from every start, then the rest from the closed form
        # (always kept) and the best others.
        finals, costs = jax.vmap(lambda st: solve(st, s_rot, s_t, SCREEN_ITERS))(starts)
        ranked = jnp.argsort(jnp.where(jnp.isfinite(costs[1:]), costs[1:], jnp.inf))[:KEEP_STARTS - 1] + 1
        keep = jnp.concatenate([jnp.zeros(1, ranked.dtype), ranked])
        kept, kept_costs = jax.vmap(lambda st: solve(st, s_rot, s_t, iters - SCREEN_ITERS))(
            jax.tree.map(lambda a: a[keep], finals))
        finals = jax.tree.map(lambda a, b: a.at[keep].set(b), finals, kept)
        costs = costs.at[keep].set(kept_costs)
    else:
        finals, costs = jax.vmap(lambda st: solve(st, s_rot, s_t, iters))(starts)
    best = jnp.argmin(jnp.where(jnp.isfinite(costs), costs, jnp.inf))
    st = jax.tree.map(lambda a: a[best], finals)
    if polish_iters > 0:  # 0 when a weighted polish (polish_weighted) follows
        s_rot, s_t = scales(st)
        st, cost = solve(st, s_rot, s_t, polish_iters)
    else:
        cost = costs[best]
    Y = st[1] if model == "poses" else None
    return RefineOutput(st[0], Y, cost, costs, finals[0], best, s_rot, s_t)
