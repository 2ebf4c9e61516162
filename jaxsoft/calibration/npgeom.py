"""NumPy float64 rotations and rigid transforms for the host side of calibration: input
checks, diagnostics, CSV files and simulated data. (The jitted solve uses
``jaxsoft.geometry``; these run on small arrays before and after it, in float64 whatever
JAX's precision, and have no removable singularities to guard for gradients.)
"""

from __future__ import annotations

import numpy as np


def transform(R, t):
    """(..., 3, 3), (..., 3) -> (..., 4, 4)."""
    R, t = np.asarray(R, float), np.asarray(t, float)
    T = np.zeros(np.broadcast_shapes(R.shape[:-2], t.shape[:-1]) + (4, 4))
    T[..., :3, :3], T[..., :3, 3], T[..., 3, 3] = R, t, 1.0
    return T


def inverse(T):
    """Rigid inverse (NumPy). (..., 4, 4) -> (..., 4, 4)."""
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    return transform(Rt, -(Rt @ T[..., :3, 3:])[..., 0])


def rodrigues(r):
    """Rotation matrix of rotation vectors, NumPy float64. (..., 3) -> (..., 3, 3)."""
    r = np.asarray(r, float)
    th = np.linalg.norm(r, axis=-1)[..., None, None]
    K = np.zeros(r.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -r[..., 2], r[..., 1], -r[..., 0]
    K = K - np.swapaxes(K, -1, -2)
    safe = np.where(th > 1e-12, th, 1.0)
    a = np.where(th > 1e-12, np.sin(safe) / safe, 1.0)
    b = np.where(th > 1e-12, (1 - np.cos(safe)) / safe**2, 0.5)
    return np.eye(3) + a * K + b * (K @ K)


def rotvec(R):
    """Rotation vectors (theta in [0, pi]) of rotation matrices (NumPy, float64)."""
    q = matrix_to_quat_wxyz(R)
    n = np.linalg.norm(q[..., 1:], axis=-1, keepdims=True)
    th = 2.0 * np.arctan2(n, q[..., :1])
    return q[..., 1:] * np.where(n > 1e-12, th / np.where(n > 1e-12, n, 1.0), 2.0)


def matrix_to_quat_wxyz(R) -> np.ndarray:
    """Unit quaternions (w, x, y, z), w >= 0, of rotation matrices (NumPy, Shepperd's
    method: the largest of the four square roots, so no branch is ill-conditioned)."""
    R = np.asarray(R, float)
    tr = np.trace(R, axis1=-2, axis2=-1)
    d = np.stack([tr, R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]], -1)
    k = np.argmax(d, -1)
    s = np.sqrt(np.maximum(1.0 + 2.0 * np.take_along_axis(d, k[..., None], -1)[..., 0] - tr, 1e-300)) * 2.0
    w21, w02, w10 = R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]
    a01, a02, a12 = R[..., 0, 1] + R[..., 1, 0], R[..., 0, 2] + R[..., 2, 0], R[..., 1, 2] + R[..., 2, 1]
    cand = [np.stack([s / 4, w21 / s, w02 / s, w10 / s], -1), np.stack([w21 / s, s / 4, a01 / s, a02 / s], -1),
            np.stack([w02 / s, a01 / s, s / 4, a12 / s], -1), np.stack([w10 / s, a02 / s, a12 / s, s / 4], -1)]
    q = cand[3]
    for i in range(3):
        q = np.where((k == i)[..., None], cand[i], q)
    q = q * np.where(q[..., :1] < 0, -1.0, 1.0)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def quat_wxyz_to_matrix(q) -> np.ndarray:
    """Rotation matrices of unit quaternions (w, x, y, z), NumPy. (n, 4) -> (n, 3, 3)."""
    w, x, y, z = np.moveaxis(np.asarray(q, float), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


def rotation_angles(R) -> np.ndarray:
    """Rotation angle (rad) of each (..., 3, 3) rotation, stable near 0 and pi."""
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    s = np.linalg.norm(np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0],
                                 R[..., 1, 0] - R[..., 0, 1]], -1), axis=-1) / 2.0
    return np.arctan2(s, c)


def rotation_axes(R) -> np.ndarray:
    """Unit rotation axis of each rotation (sign arbitrary; fine for lines). -> (..., 3)."""
    # The axis is the eigenvector of R + R^T - (tr R - 1) I with the largest eigenvalue:
    # well defined at every angle above 0, including pi where the skew part vanishes.
    tr = np.trace(R, axis1=-2, axis2=-1)
    S = R + np.swapaxes(R, -1, -2) - (tr - 1.0)[..., None, None] * np.eye(3)
    _, vecs = np.linalg.eigh(S)
    return vecs[..., :, -1]


def random_rotation(rng, size=None):
    """Uniform random rotations (normalised Gaussian quaternions). -> (..., 3, 3)."""
    shape = () if size is None else (size,)
    q = rng.normal(size=shape + (4,))
    return quat_wxyz_to_matrix(q / np.linalg.norm(q, axis=-1, keepdims=True))
