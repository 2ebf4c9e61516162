"""Closed-form AX = XB and the frame relation of Eq. 3.3: the starting points of refinement.

Rotation first, then translation, as the thesis does (Eqs. 3.6, 3.7), but each in closed
form: the Park-Martin rotation (rotation vectors satisfy ``alpha_i = R_X beta_i``), solved
as an orthogonal Procrustes problem by SVD so it stays well defined for two motions and
always returns a proper rotation, and the translation as the linear least-squares
solution of ``(R_A - I) t_X = R_X t_B - t_A``.
F. C. Park, B. J. Martin, "Robot sensor calibration: solving AX = XB on the Euclidean
group", IEEE Trans. Robotics and Automation 10(5), 1994.

NumPy float64 on the host: a 3x3 Procrustes problem and 3- or 6-parameter linear least
squares, exact, with no compile (as JAX functions inside the refinement's program they
were a quarter of its XLA fusions, about 2 s of its compile on a 2-core machine, for
0.1-0.4 ms of work). The translations of many starting rotations at once (the restarts)
go through sums over the samples or motions formed once: each is linear in the rotation.
"""

from __future__ import annotations

import numpy as np

from jaxsoft.geometry_np import make_transform, orthonormalise, so3_log


def _weights(w, m: int) -> np.ndarray:
    return np.ones(m) if w is None else np.asarray(w, np.float64)


def _ridge_solve(N, g):
    """``(N + ridge I) x = g`` for each g (..., k): a tiny ridge keeps the solve finite when
    the data are degenerate (the diagnostics report that case; this only avoids NaN)."""
    ridge = np.finfo(np.float64).eps * (np.trace(N) + np.finfo(np.float64).tiny)
    return np.linalg.solve(N + ridge * np.eye(N.shape[0]), g[..., None])[..., 0]


def park_martin_rotation(A, B, w=None, logs=None):
    """R_X maximising agreement of ``alpha_i`` and ``R_X beta_i`` (weights w): the nearest
    rotation to ``sum_i w_i alpha_i beta_i^T``. (m,4,4), (m,4,4), (m,) -> (3,3).
    ``logs``: the rotation vectors (m, 3) x2 of A and B, when the caller has them."""
    alpha, beta = (so3_log(A[:, :3, :3]), so3_log(B[:, :3, :3])) if logs is None else logs
    if w is not None:
        alpha = alpha * np.asarray(w, np.float64)[:, None]
    return orthonormalise(np.einsum("mi,mj->ij", alpha, beta))


def axxb_translation(A, B, R_X, w=None):
    """t_X of Eq. 3.7 given R_X (..., 3, 3), one per starting rotation: weighted least
    squares of ``(R_A - I) t = R_X t_B - t_A`` by its normal equations.
    (m,4,4), (m,4,4), (..., 3,3), (m,) -> (..., 3)."""
    A, B = np.asarray(A, np.float64), np.asarray(B, np.float64)
    C = A[:, :3, :3] - np.eye(3)
    Cw = C * _weights(w, A.shape[0])[:, None, None]
    N = np.einsum("mki,mkj->ij", Cw, C)
    # C^T R_X t_B summed over the motions: sum_kl R_X[k, l] M[i, k, l]
    M = np.einsum("mki,ml->ikl", Cw, B[:, :3, 3])
    g = np.einsum("ikl,...kl->...i", M, R_X) - np.einsum("mki,mk->i", Cw, A[:, :3, 3])
    return _ridge_solve(N, g)


def park_martin(A, B, w=None, logs=None):
    """Closed-form X = T_a_b from motions with ``A = X B inv(X)``. (m,4,4) x2 -> (4,4)."""
    R_X = park_martin_rotation(A, B, w, logs)
    return make_transform(R_X, axxb_translation(A, B, R_X, w))


def frame_rotation(T_A_a, T_B_b, R_X, w=None):
    """The rotation of T_A_B (Eq. 3.3) given R_X (..., 3, 3): the chordal mean (SVD
    projection of the weighted mean) of ``R_A_a R_X R_B_b^T``. -> (..., 3, 3)."""
    T_A_a, T_B_b = np.asarray(T_A_a, np.float64), np.asarray(T_B_b, np.float64)
    w = _weights(w, T_A_a.shape[0])
    # sum_n w R_A_a[n] R_X R_B_b[n]^T = sum_jk R_X[j, k] K[:, j, :, k]
    K = np.einsum("n,nij,nlk->ijlk", w, T_A_a[:, :3, :3], T_B_b[:, :3, :3])
    return orthonormalise(np.einsum("ijlk,...jk->...il", K, R_X))


def frame_relation(T_A_a, T_B_b, X, w=None):
    """T_A_B from Eq. 3.3, ``T_A_B = T_A_a X inv(T_B_b)``, averaged over the samples.

    The rotation is :func:`frame_rotation`, the translation the weighted mean of
    ``t_A_a + R_A_a t_X - R_A_B t_B_b`` with that rotation. (n,4,4), (n,4,4), (4,4), (n,) -> (4,4).
    """
    T_A_a, T_B_b, X = (np.asarray(x, np.float64) for x in (T_A_a, T_B_b, X))
    w = _weights(w, T_A_a.shape[0])
    R_Y = frame_rotation(T_A_a, T_B_b, X[:3, :3], w)
    t = T_A_a[:, :3, 3] + T_A_a[:, :3, :3] @ X[:3, 3] - T_B_b[:, :3, 3] @ R_Y.T
    return make_transform(R_Y, w @ t / np.sum(w))


def axyb_translations(T_A_a, T_B_b, R_Y, w=None):
    """t_X and t_Y of ``T_A_a[k] X = Y T_B_b[k]`` given the rotation of Y (..., 3, 3), one
    per start (linear least squares of the rows ``R_A_a t_X - t_Y = R_Y t_B_b - t_A_a``,
    which do not involve R_X, by their normal equations). -> (..., 3), (..., 3)."""
    T_A_a, T_B_b = np.asarray(T_A_a, np.float64), np.asarray(T_B_b, np.float64)
    n = T_A_a.shape[0]
    C = np.concatenate([T_A_a[:, :3, :3], -np.broadcast_to(np.eye(3), (n, 3, 3))], -1)  # (n, 3, 6)
    Cw = C * _weights(w, n)[:, None, None]
    N = np.einsum("nki,nkj->ij", Cw, C)
    M = np.einsum("nki,nl->ikl", Cw, T_B_b[:, :3, 3])  # C^T R_Y t_B_b summed, as in axxb_translation
    g = np.einsum("ikl,...kl->...i", M, R_Y) - np.einsum("nki,nk->i", Cw, T_A_a[:, :3, 3])
    u = _ridge_solve(N, g)
    return u[..., :3], u[..., 3:]
