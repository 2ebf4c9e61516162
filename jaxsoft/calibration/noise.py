"""The noise model of the two sensors: residual covariances propagated by closed-form Jacobians,
variance components estimated from the residuals, and the weighted (generalised least
squares) polish that uses them. Beyond the thesis, which weighs every residual alike.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.calibration.refine import _axyb_prediction, axyb_row_jacobian, levenberg_marquardt, row_rotation
from jaxsoft.geometry import make_transform, se3_inverse, skew, so3_exp

NOISE_FRAMES = ("reference", "sensor")


class SensorNoise(NamedTuple):
    """Measurement noise of one sensor, for the weighted ("poses") model.

    ``sigma_rot_rad`` (rad per axis) perturbs the measured rotation, ``sigma_trans_m`` (m per
    axis) the measured translation, of ``T_ref_sensor`` when ``frame == "reference"`` (a
    tracker reporting its position in the room: Vive, motion capture) or of its inverse
    ``T_sensor_ref`` when ``frame == "sensor"`` (a camera measuring a target's pose in the
    camera frame). The two differ when the sensor is far from its reference: rotation
    noise of the inverse moves the position by ``sigma_rot_rad * distance``.
    """

    sigma_rot_rad: float
    sigma_trans_m: float
    frame: str = "reference"


def _perturb(T, n, frame: str):
    """Measurement T (4, 4) perturbed by noise n = (rotation 3, translation 3)."""
    if frame == "sensor":
        M = se3_inverse(T)
        return se3_inverse(make_transform(so3_exp(n[:3]) @ M[:3, :3], M[:3, 3] + n[3:]))
    return make_transform(so3_exp(n[:3]) @ T[:3, :3], T[:3, 3] + n[3:])


NOISE_COMPONENTS = ("a_rot_reference", "a_rot_sensor", "b_rot_reference", "b_rot_sensor", "trans")


def noise_components(X, Y, T_A_a, T_B_b):
    """Residuals and their covariance components: the residual :func:`refine.axyb_row` and
    its Jacobian with respect to each sensor's measurement noise (:func:`_perturb`) at the
    current estimate, in closed form.

    The per-sample covariance is ``sum_c v_c G[:, c]`` over the variance components
    :data:`NOISE_COMPONENTS` (rad^2 or m^2 per axis): rotation noise of a or b pivoting at
    the sensor ("reference" frame noise) or at the reference origin ("sensor" frame noise),
    and translation noise (a's and b's enter the residual identically, so only their sum is
    identifiable). -> r (n, 6), G (n, 5, 6, 6).

    With ``P = R_Y R_b R_X^T``, ``Q = R_Y R_b``, ``p = P t_X``, ``E = R_a^T P`` and
    ``F0 = (tr(E) I - E) / 2`` (:func:`refine.row_rotation`: ``dw = F0 z`` for
    ``dE = [z]x E``), the residual ``(w, r_t)``, ``r_t = t_a - R_Y t_b - t_Y + P t_X``, moves
    with a rotation noise n (each from ``R [n]x R^T = [R n]x``):

    - a, reference (``R_a <- exp(n) R_a``): ``dE = -[R_a^T n]x E``: dw = -F0 R_a^T, dr_t = 0;
    - a, sensor (``R_a <- R_a exp(-n)``, ``t_a <- R_a exp(-n) R_a^T t_a``): ``dE = [n]x E``:
      dw = F0, dr_t = [t_a]x R_a;
    - b, reference (``R_b <- exp(n) R_b``): ``dP = [R_Y n]x P``: dw = F0 R_a^T R_Y,
      dr_t = -[p]x R_Y;
    - b, sensor (``R_b <- R_b exp(-n)``, ``t_b <- R_b exp(-n) R_b^T t_b``): ``dP = -[Q n]x P``:
      dw = -F0 R_a^T Q, dr_t = -R_Y [t_b]x R_b + [p]x Q;

    and with a translation noise of a (reference), dw = 0, dr_t = I.
    """
    P, Q, r_t, _ = _axyb_prediction(X, Y, T_A_a, T_B_b)
    R_a, R_b, R_Y = T_A_a[:, :3, :3], T_B_b[:, :3, :3], Y[:3, :3]
    Rt = jnp.swapaxes(R_a, -1, -2)
    w, F0 = row_rotation(Rt, P)
    S_p = skew(P @ X[:3, 3])
    F0Rt = F0 @ Rt
    zero = jnp.zeros_like(F0)
    eye = jnp.broadcast_to(jnp.eye(3, dtype=F0.dtype), F0.shape)
    J = jnp.stack([jnp.concatenate([-F0Rt, zero], 1),
                   jnp.concatenate([F0, skew(T_A_a[:, :3, 3]) @ R_a], 1),
                   jnp.concatenate([F0Rt @ R_Y, -S_p @ R_Y], 1),
                   jnp.concatenate([-F0Rt @ Q, S_p @ Q - R_Y @ skew(T_B_b[:, :3, 3]) @ R_b], 1),
                   jnp.concatenate([zero, eye], 1)], 1)  # (n, 5, 6, 3)
    return jnp.concatenate([w, r_t], -1), J @ jnp.swapaxes(J, -1, -2)


def noise_variances(noise_a: SensorNoise, noise_b: SensorNoise):
    """Variance components (5,) of two :class:`SensorNoise` models."""
    v = [0.0] * 5
    v[0 if noise_a.frame == "reference" else 1] = noise_a.sigma_rot_rad**2
    v[2 if noise_b.frame == "reference" else 3] = noise_b.sigma_rot_rad**2
    v[4] = noise_a.sigma_trans_m**2 + noise_b.sigma_trans_m**2
    return v


_TRIU_6 = np.triu_indices(6)  # the 21 distinct entries of a symmetric 6x6


def estimate_noise(r, G, w) -> np.ndarray:
    """Variance components (5,) fitted to the residuals' second moments (NumPy).

    Non-negative least squares of ``r_k r_k^T ~ sum_c v_c G_kc`` over the kept samples, on
    residuals normalised per unit (rotation, translation) so neither dominates; corrected
    for the 12 fitted parameters. r (n, 6), G (n, 5, 6, 6), w (n,).
    """
    from scipy.optimize import nnls

    keep = w > 0
    r, G = r[keep].astype(np.float64), G[keep].astype(np.float64)
    n = r.shape[0]
    d = np.r_[np.repeat(np.sqrt(np.mean(r[:, :3] ** 2)), 3), np.repeat(np.sqrt(np.mean(r[:, 3:] ** 2)), 3)]
    d = np.where(d > 1e-30, 1.0 / np.maximum(d, 1e-30), 1.0)  # exact data: nothing to normalise
    r = r * d
    G = G * d[:, None] * d[None, :]
    iu = _TRIU_6
    A = np.moveaxis(G[:, :, iu[0], iu[1]], 1, -1).reshape(-1, G.shape[1])
    b = (r[:, :, None] * r[:, None, :])[:, iu[0], iu[1]].reshape(-1)
    cn = np.linalg.norm(A, axis=0)
    cn = np.where(cn > 1e-30, cn, 1.0)
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(b))):
        return np.zeros(G.shape[1])
    v, _ = nnls(A / cn, b)
    v = v / cn * (6 * n) / max(6 * n - 12, 1)
    return v


def polish_weighted(T_A_a, T_B_b, w, X, Y, v, G, *, iters: int, loss: str, c):
    """LM on the AX = YB residuals whitened by their propagated covariance (generalised
    least squares). The covariance is the one at the start estimate, ``G`` (n, 5, 6, 6)
    from :func:`noise_components` at (X, Y), as the solve has it already (it changes
    little over a polish; the caller re-evaluates it between polishes).
    v (5,) variance components. -> X, Y, final cost, and the residuals and covariance
    components at the result (for the next estimate of v)."""
    S = jnp.einsum("c,nckl->nkl", v, G)
    S = S + 1e-12 * jnp.trace(S, axis1=-2, axis2=-1)[:, None, None] * jnp.eye(6, dtype=S.dtype)
    L = jnp.linalg.cholesky(S)
    sw = jnp.sqrt(w)[:, None, None]

    def rows(state):  # whitened: L^-1 [r, J] in one triangular solve per iteration
        r, J = axyb_row_jacobian(state[0], state[1], T_A_a, T_B_b)
        M = jax.scipy.linalg.solve_triangular(L, jnp.concatenate([r[..., None], J], -1), lower=True) * sw
        return M[..., 0], M[..., 1:]

    (X, Y), cost = levenberg_marquardt(rows, (X, Y), 12, iters, loss, c)
    return (X, Y, cost) + noise_components(X, Y, T_A_a, T_B_b)
