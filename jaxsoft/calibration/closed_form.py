"""Closed-form AX = XB and the frame relation of Eq. 3.3: the starting point of refinement.

Rotation first, then translation, as the thesis does (Eqs. 3.6, 3.7), but each in closed
form: the Park-Martin rotation (rotation vectors satisfy ``alpha_i = R_X beta_i``), solved
as an orthogonal Procrustes problem by SVD so it stays well defined for two motions and
always returns a proper rotation, and the translation as the linear least-squares
solution of ``(R_A - I) t_X = R_X t_B - t_A``.
F. C. Park, B. J. Martin, "Robot sensor calibration: solving AX = XB on the Euclidean
group", IEEE Trans. Robotics and Automation 10(5), 1994.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxsoft.geometry import make_transform, so3_log


def project_to_so3(M):
    """Nearest rotation (Frobenius) to a 3x3 matrix, det +1. (..., 3, 3) -> (..., 3, 3)."""
    U, _, Vt = jnp.linalg.svd(M)
    d = jnp.sign(jnp.linalg.det(U @ Vt))
    d = jnp.where(d == 0, 1.0, d)
    D = jnp.ones(M.shape[:-1], M.dtype).at[..., 2].set(d)
    return (U * D[..., None, :]) @ Vt


def park_martin_rotation(A, B, w):
    """R_X minimising ``sum_i w_i |alpha_i - R_X beta_i|^2``. (m,4,4), (m,4,4), (m,) -> (3,3)."""
    alpha = so3_log(A[:, :3, :3])
    beta = so3_log(B[:, :3, :3])
    H = jnp.einsum("m,mi,mj->ij", w, alpha, beta)
    return project_to_so3(H)


def axxb_translation(A, B, R_X, w):
    """t_X of Eq. 3.7 given R_X: weighted least squares of ``(R_A - I) t = R_X t_B - t_A``.

    (m,4,4), (m,4,4), (3,3), (m,) -> (3,). A tiny ridge keeps the solve finite when the
    data are degenerate (the diagnostics report that case; this only avoids NaN).
    """
    C = A[:, :3, :3] - jnp.eye(3, dtype=A.dtype)
    d = (R_X @ B[:, :3, 3:])[..., 0] - A[:, :3, 3]
    N = jnp.einsum("m,mki,mkj->ij", w, C, C)
    g = jnp.einsum("m,mki,mk->i", w, C, d)
    ridge = jnp.finfo(N.dtype).eps * (jnp.trace(N) + jnp.finfo(N.dtype).tiny)
    return jnp.linalg.solve(N + ridge * jnp.eye(3, dtype=A.dtype), g)


def park_martin(A, B, w=None):
    """Closed-form X = T_a_b from motions with ``A = X B inv(X)``. (m,4,4) x2 -> (4,4)."""
    if w is None:
        w = jnp.ones(A.shape[0], A.dtype)
    R_X = park_martin_rotation(A, B, w)
    return make_transform(R_X, axxb_translation(A, B, R_X, w))


def frame_relation(T_A_a, T_B_b, X, w=None):
    """T_A_B from Eq. 3.3, ``T_A_B = T_A_a X inv(T_B_b)``, averaged over the samples.

    The rotation is the chordal mean (SVD projection of the mean matrix), the translation
    the mean of ``t_A_a + R_A_a t_X - R_A_B t_B_b`` with that rotation.
    (n,4,4), (n,4,4), (4,4), (n,) -> (4,4).
    """
    if w is None:
        w = jnp.ones(T_A_a.shape[0], T_A_a.dtype)
    R_ab = T_A_a[:, :3, :3] @ X[:3, :3]
    R_Y = project_to_so3(jnp.einsum("n,nij,nkj->ik", w, R_ab, T_B_b[:, :3, :3]))
    p_b = T_A_a[:, :3, 3] + (T_A_a[:, :3, :3] @ X[:3, 3:])[..., 0]
    t = p_b - (R_Y @ T_B_b[:, :3, 3:])[..., 0]
    return make_transform(R_Y, jnp.einsum("n,ni->i", w, t) / jnp.sum(w))


def axyb_translations(T_A_a, T_B_b, R_X, R_Y, w=None):
    """t_X and t_Y of ``T_A_a[k] X = Y T_B_b[k]`` given both rotations (linear least squares).

    Rows ``R_A_a t_X - t_Y = R_Y t_B_b - t_A_a``. (n,4,4) x2, (3,3) x2, (n,) -> (3,), (3,).
    """
    n = T_A_a.shape[0]
    if w is None:
        w = jnp.ones(n, T_A_a.dtype)
    eye = jnp.broadcast_to(jnp.eye(3, dtype=T_A_a.dtype), (n, 3, 3))
    C = jnp.concatenate([T_A_a[:, :3, :3], -eye], -1)  # (n, 3, 6)
    d = T_B_b[:, :3, 3] @ R_Y.T - T_A_a[:, :3, 3]
    N = jnp.einsum("n,nki,nkj->ij", w, C, C)
    g = jnp.einsum("n,nki,nk->i", w, C, d)
    ridge = jnp.finfo(N.dtype).eps * (jnp.trace(N) + jnp.finfo(N.dtype).tiny)
    u = jnp.linalg.solve(N + ridge * jnp.eye(6, dtype=N.dtype), g)
    return u[:3], u[3:]
