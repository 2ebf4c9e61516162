"""The noise model of the two sensors: residual covariances propagated by ``jax.jacfwd``,
variance components estimated from the residuals, and the weighted (generalised least
squares) polish that uses them. Beyond the thesis, which weighs every residual alike.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.calibration.refine import axyb_row, axyb_row_jacobian, levenberg_marquardt
from jaxsoft.geometry import make_transform, se3_inverse, so3_exp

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
    """Residuals and their covariance components, by ``jax.jacfwd`` of the residual with
    respect to each sensor's measurement noise at the current estimate.

    The per-sample covariance is ``sum_c v_c G[:, c]`` over the variance components
    :data:`NOISE_COMPONENTS` (rad^2 or m^2 per axis): rotation noise of a or b pivoting at
    the sensor ("reference" frame noise) or at the reference origin ("sensor" frame noise),
    and translation noise (a's and b's enter the residual identically, so only their sum is
    identifiable). -> r (n, 6), G (n, 5, 6, 6).
    """
    z = jnp.zeros(6, T_A_a.dtype)

    def row(Ta, Tb):
        def f(na_r, na_s, nb_r, nb_s):
            Ta_ = _perturb(_perturb(Ta, na_r, "reference"), na_s, "sensor")
            Tb_ = _perturb(_perturb(Tb, nb_r, "reference"), nb_s, "sensor")
            return axyb_row(X, Y, Ta_, Tb_)
        Js = jax.jacfwd(f, argnums=(0, 1, 2, 3))(z, z, z, z)
        rot = [J[:, :3] @ J[:, :3].T for J in Js]
        trans = Js[0][:, 3:] @ Js[0][:, 3:].T
        return f(z, z, z, z), jnp.stack(rot + [trans])

    return jax.vmap(row)(T_A_a, T_B_b)


def noise_variances(noise_a: SensorNoise, noise_b: SensorNoise):
    """Variance components (5,) of two :class:`SensorNoise` models."""
    v = [0.0] * 5
    v[0 if noise_a.frame == "reference" else 1] = noise_a.sigma_rot_rad**2
    v[2 if noise_b.frame == "reference" else 3] = noise_b.sigma_rot_rad**2
    v[4] = noise_a.sigma_trans_m**2 + noise_b.sigma_trans_m**2
    return v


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
    iu = np.triu_indices(6)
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
    # whitening by inv(L), formed once: one small product per LM iteration instead of a
    # triangular solve of the residuals and their Jacobian
    W = jax.scipy.linalg.solve_triangular(L, jnp.broadcast_to(jnp.eye(6, dtype=S.dtype), S.shape), lower=True)
    W = W * jnp.sqrt(w)[:, None, None]

    def rows(state):
        r, J = axyb_row_jacobian(state[0], state[1], T_A_a, T_B_b)
        return (W @ r[..., None])[..., 0], W @ J

    (X, Y), cost = levenberg_marquardt(rows, (X, Y), 12, iters, loss, c)
    return (X, Y, cost) + noise_components(X, Y, T_A_a, T_B_b)
