"""Joint refinement of rotation and translation by automatic differentiation.

The thesis solves the rotation (Eq. 3.6, XYZ Euler angles, BFGS, 50 random restarts) and
then the translation (Eq. 3.7) with the rotation fixed. Here both are refined together by
Levenberg-Marquardt on residuals whose Jacobian is ``jax.jacfwd``'s, on a singularity-free
parameterisation: each step perturbs the current rotation on the manifold,
``R <- R exp(w)`` (``geometry.so3_exp``), so there is no gimbal lock and no wrap-around.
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

from jaxsoft.calibration.closed_form import frame_relation
from jaxsoft.geometry import make_transform, quat_to_matrix, so3_exp
from jaxsoft.linalg import spd_solve

MODELS = ("poses", "deltas")
ROBUST_LOSSES = ("none", "huber", "cauchy")
_CHI2_3_MEDIAN_OVER_MEAN = 2.366 / 3.0  # a 3-DoF residual's squared norm: median / mean
SCREEN_ITERS = 2  # iterations every start gets before the screening
KEEP_STARTS = 6  # starts refined to the full count: the closed form and the best others


class RefineOutput(NamedTuple):
    """Refined transforms and the cost of every restart."""

    X: jax.Array  # (4, 4) T_a_b, best restart
    Y: jax.Array  # (4, 4) T_A_B: refined jointly ("poses") or by Eq. 3.3 from X ("deltas")
    cost: jax.Array  # () final robust cost of the best restart (in scaled units)
    restart_costs: jax.Array  # (r,) final cost of every restart (after the screening, if screened out)
    restart_X: jax.Array  # (r, 4, 4) final X of every restart (likewise)
    best: jax.Array  # () index of the winning restart (0 is the closed-form start)
    sigma_rot: jax.Array  # () rotation residual scale (chordal, ~rad)
    sigma_trans: jax.Array  # () translation residual scale (m)


def retract(T, xi):
    """``T`` perturbed by ``xi = (v, w)``: rotation ``R exp(w)``, translation ``t + v``."""
    return make_transform(T[:3, :3] @ so3_exp(xi[3:]), T[:3, 3] + xi[:3])


def axxb_residuals(X, A, B):
    """Per-motion residuals of ``A = X B inv(X)``: rotation (m, 9), translation (m, 3)."""
    R_X, t_X = X[:3, :3], X[:3, 3]
    R_A, t_A = A[:, :3, :3], A[:, :3, 3]
    R_B, t_B = B[:, :3, :3], B[:, :3, 3]
    r_rot = (R_A - R_X @ R_B @ R_X.T).reshape(-1, 9) / jnp.sqrt(2.0)
    r_t = R_A @ t_X + t_A - t_B @ R_X.T - t_X
    return r_rot, r_t


def axyb_residuals(X, Y, T_A_a, T_B_b):
    """Per-sample residuals between ``T_A_a`` and ``Y T_B_b inv(X)``: (n, 9), (n, 3)."""
    R_X, t_X = X[:3, :3], X[:3, 3]
    R_Y, t_Y = Y[:3, :3], Y[:3, 3]
    R_b = R_Y @ T_B_b[:, :3, :3]  # R_A_b predicted from sensor b
    R_pred = R_b @ R_X.T
    t_pred = T_B_b[:, :3, 3] @ R_Y.T + t_Y - R_pred @ t_X
    r_rot = (T_A_a[:, :3, :3] - R_pred).reshape(-1, 9) / jnp.sqrt(2.0)
    return r_rot, T_A_a[:, :3, 3] - t_pred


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


def levenberg_marquardt(residual_fn, state, n_params: int, iters: int, loss: str, c):
    """Levenberg-Marquardt (Marquardt diagonal scaling) with IRLS robust weights.

    ``residual_fn(state, xi) -> (m, k)`` rows of scaled residuals at the perturbed state;
    ``state`` is a tuple of transforms perturbed block-wise by ``xi`` (6 per transform).
    Fixed iteration count (static shapes, no recompiles); rejected steps keep the state.
    """
    zero = jnp.zeros(n_params, state[0].dtype)

    def cost_of(st):
        r = residual_fn(st, zero)
        return _robust_cost(jnp.sum(r * r, -1), loss, c)

    def retract_all(st, xi):
        return tuple(retract(T, xi[6 * k:6 * k + 6]) for k, T in enumerate(st))

    def step(_, carry):
        st, cost, lam = carry
        r = residual_fn(st, zero)  # (m, k)
        J = jax.jacfwd(lambda xi: residual_fn(st, xi))(zero)  # (m, k, p)
        w = _robust_weight(jnp.sqrt(jnp.sum(r * r, -1)), loss, c)  # (m,)
        H = jnp.einsum("m,mkp,mkq->pq", w, J, J)
        g = jnp.einsum("m,mkp,mk->p", w, J, r)
        D = jnp.diag(jnp.diag(H)) + 1e-12 * jnp.eye(n_params, dtype=H.dtype)
        xi = -spd_solve((H + lam * D)[..., None], g[:, None])[:, 0]
        cand = retract_all(st, xi)
        c_new = cost_of(cand)
        ok = jnp.isfinite(c_new) & (c_new <= cost)
        st = jax.tree.map(lambda a, b: jnp.where(ok, a, b), cand, st)
        cost = jnp.where(ok, c_new, cost)
        lam = jnp.clip(jnp.where(ok, lam / 3.0, lam * 4.0), 1e-9, 1e9)
        return st, cost, lam

    lam0 = jnp.asarray(1e-3, state[0].dtype)
    st, cost, _ = jax.lax.fori_loop(0, iters, step, (state, cost_of(state), lam0))
    return st, cost


def random_rotations(key, n: int, dtype):
    """n rotations uniform on SO(3) (normalised Gaussian quaternions). -> (n, 3, 3)."""
    return quat_to_matrix(jax.random.normal(key, (n, 4), dtype))


def _scaled(r_rot, r_t, s_rot, s_t, w):
    """Rows (m, 12) of residuals in units of their scales, times sqrt of the row weights."""
    return jnp.concatenate([r_rot / s_rot, r_t / s_t], -1) * jnp.sqrt(w)[:, None]


def refine(model: str, T_A_a, T_B_b, A, B, w, X_starts, Y_starts, *, iters: int, polish_iters: int,
           loss: str, c, w_samples=None):
    """Refine every start in one vmapped LM, keep the best, re-estimate the scales, polish.

    ``w`` (m,) weights the rows (motions for "deltas", samples for "poses"; 0 drops a row);
    ``w_samples`` (n,) the samples for "deltas"' T_A_B by Eq. 3.3 (default all).
    X_starts, Y_starts (r, 4, 4); restart 0 is the closed-form start, whose residuals set
    the scales. Returns a :class:`RefineOutput`.
    """
    floor = jnp.asarray(10.0 * jnp.finfo(T_A_a.dtype).eps, T_A_a.dtype)

    if model == "deltas":
        def raw(st):
            return axxb_residuals(st[0], A, B)

        def start_state(X, Y):
            return (X,)
        n_params = 6
    else:
        def raw(st):
            return axyb_residuals(st[0], st[1], T_A_a, T_B_b)

        def start_state(X, Y):
            return (X, Y)
        n_params = 12

    def scales(st):
        r_rot, r_t = raw(st)
        keep = w > 0
        # median over kept rows only (NaN marks the dropped ones; shapes stay static)
        return residual_scales(jnp.where(keep[:, None], r_rot, jnp.nan),
                               jnp.where(keep[:, None], r_t, jnp.nan), floor)

    def solve(st, s_rot, s_t, n_it):
        def fn(state, xi):
            pert = tuple(retract(T, xi[6 * k:6 * k + 6]) for k, T in enumerate(state))
            return _scaled(*raw(pert), s_rot, s_t, w)
        return levenberg_marquardt(fn, st, n_params, n_it, loss, c)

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
    Y = st[1] if model == "poses" else frame_relation(T_A_a, T_B_b, st[0], w_samples)
    return RefineOutput(st[0], Y, cost, costs, finals[0], best, s_rot, s_t)
