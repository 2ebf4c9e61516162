"""Small dense linear algebra that stays fast inside ``vmap``/``scan`` on CPU."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def spd_solve(A, b):
    """Solve A x = b for symmetric positive definite A, batch last: (m, m, L), (m, L) -> (m, L);
    for one system pass ``A[..., None], b[:, None]`` and take ``[:, 0]``.

    Gauss-Jordan elimination without pivoting (safe for SPD: J J^T + lam I, a damped
    Gauss-Newton matrix) as a ``fori_loop`` over the m pivots, on the whole batch at once.
    Used by the IK, the DLS servo step and the calibration refinement. Batched LAPACK calls
    on tiny matrices were 10x slower on CPU (performance notes), a fully unrolled Cholesky
    took seconds to compile in every copy of the IK solver, and ``jnp.linalg.solve`` inside
    the vmapped MJX servo rollout made its compile run for over 20 minutes.
    """
    m = b.shape[0]
    M = jnp.concatenate([A, b[:, None]], 1)  # (m, m+1, L) augmented system
    rows = jnp.arange(m)[:, None, None]

    def pivot(k, M):
        row = jax.lax.dynamic_index_in_dim(M, k, 0, keepdims=False)        # (m+1, L)
        row = row / jax.lax.dynamic_index_in_dim(row, k, 0, keepdims=False)
        col = jax.lax.dynamic_index_in_dim(M, k, 1, keepdims=False)        # (m, L)
        M = M - col[:, None] * row[None]
        return jnp.where(rows == k, row[None], M)

    return jax.lax.fori_loop(0, m, pivot, M)[:, m]
