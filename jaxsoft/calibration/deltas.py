"""Delta transforms between samples of one sensor (Sec. 3.1.2, Algorithm 1 lines 7-12).

Both sensors sit on one rigid body, so the motion of sensor a between samples i and j,
``A = inv(T_A_a[i]) T_A_a[j]``, and that of sensor b, ``B = inv(T_B_b[i]) T_B_b[j]``, are one
rigid motion seen from two frames: ``A = X B inv(X)`` with ``X = T_a_b`` (Eq. 3.5).
The thesis pairs consecutive samples; all pairs use every sample against every other
(what OpenCV's ``calibrateHandEye`` does), which averages the noise of each sample over
n - 1 motions instead of 2.
"""

from __future__ import annotations

import numpy as np

from jaxsoft.geometry_np import rotation_angle
from jaxsoft.errors import InputDataError

PAIRINGS = ("auto", "consecutive", "all", "all-subsampled")
MAX_ALL_PAIRS_SAMPLES = 400  # 79,800 motions; beyond this use "consecutive" (memory is n^2)


def resolve_pairing(n: int, pairs: str) -> str:
    """The pairing ``"auto"`` stands for with n samples (others unchanged): ``"all"`` up to
    :data:`MAX_ALL_PAIRS_SAMPLES` samples, else ``"all-subsampled"``, all pairs of that many
    evenly spaced samples (a long stream sampled fast has tiny consecutive motions, which
    carry little information and are dropped as too small)."""
    if pairs == "auto":
        return "all" if n <= MAX_ALL_PAIRS_SAMPLES else "all-subsampled"
    return pairs


def motion_pairs(n: int, pairs: str = "consecutive") -> tuple[np.ndarray, np.ndarray]:
    """Sample indices (i, j), i < j, of the motions to use. Returns two int arrays (m,).

    ``"auto"``: see :func:`resolve_pairing`.
    """
    pairs = resolve_pairing(n, pairs)
    if pairs == "all-subsampled":
        keep = np.unique(np.round(np.linspace(0, n - 1, MAX_ALL_PAIRS_SAMPLES)).astype(np.int64))
        i, j = np.triu_indices(keep.size, k=1)
        return keep[i], keep[j]
    if pairs == "consecutive":
        i = np.arange(n - 1)
        return i, i + 1
    if pairs == "all":
        if n > MAX_ALL_PAIRS_SAMPLES:
            raise InputDataError(
                f"pairs='all' with {n} samples would make {n * (n - 1) // 2} motions: "
                f"use at most {MAX_ALL_PAIRS_SAMPLES} samples or pairs='consecutive'")
        i, j = np.triu_indices(n, k=1)
        return i.astype(np.int64), j.astype(np.int64)
    raise InputDataError(f"pairs must be one of {', '.join(PAIRINGS)}, not {pairs!r}")


def delta_transforms(T, i, j):
    """Motions ``inv(T[i]) T[j]`` of one sensor: (n, 4, 4), (m,), (m,) -> (m, 4, 4).

    Works on NumPy arrays (float64 diagnostics, before jit) and on JAX arrays (inside the
    jitted solve) alike; the inverse uses R^T, not a general matrix inverse.
    """
    xp = np if isinstance(T, np.ndarray) else _jnp()
    Ti, Tj = T[i], T[j]
    Rt = xp.swapaxes(Ti[..., :3, :3], -1, -2)
    R = Rt @ Tj[..., :3, :3]
    t = (Rt @ (Tj[..., :3, 3] - Ti[..., :3, 3])[..., None])
    top = xp.concatenate([R, t], -1)
    bottom = xp.broadcast_to(xp.asarray([0.0, 0.0, 0.0, 1.0], dtype=T.dtype), top.shape[:-2] + (1, 4))
    return xp.concatenate([top, bottom], -2)


def _jnp():
    import jax.numpy as jnp

    return jnp


def screw_angle_gap(A, B):
    """``|angle(A) - angle(B)|`` per motion (rad): zero for exact data whatever X is.

    Rotation angle is invariant under conjugation (A = X B inv(X)), so a large gap flags a
    motion where one sensor glitched, independently of any estimate of X.
    (m, 4, 4) x2 NumPy -> (m,).
    """
    return np.abs(rotation_angle(A[:, :3, :3]) - rotation_angle(B[:, :3, :3]))
