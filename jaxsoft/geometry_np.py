"""Host-side SO(3) and SE(3) in NumPy float64: the twin of :mod:`jaxsoft.geometry`.

Everything that touches poses outside a jitted function uses this module: parsing and
checking user input (task files, placement results, calibration data), building tables
on the host, reports, simulated data. It computes in float64 whatever JAX's precision,
costs no JAX dispatch or compile on small arrays, and imports nothing but NumPy (scipy
costs 1.5 s of start-up). Names and conventions match :mod:`jaxsoft.geometry`
(``T_x_y`` is frame y in frame x, rotation vectors ``theta * axis`` with theta in
[0, pi], quaternions ``(w, x, y, z)`` with ``w >= 0``); every function broadcasts over
leading batch dimensions. There are no gradients here, so removable singularities are
handled by plain branches instead of the JAX module's double-where guards.

Rigidity: :data:`RIGID_ATOL` is the one tolerance with which every input transform is
checked (:func:`is_rigid`, :func:`rigidity_defect`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

# Largest |R^T R - I| entry and |last row - (0 0 0 1)| entry of an accepted rigid
# transform. 1e-4 accepts rotations typed with five decimals (at most 3e-5), a 45 degree
# turn typed as 0.7071 (2e-5) and float32 data (1e-7), and rejects any matrix that
# visibly shears or scales (1e-4 is 0.006 deg of shear, 0.01 % of scale).
RIGID_ATOL = 1e-4

_SMALL = 1e-12  # below this angle (rad) the series of exp/log are exact in float64


def _f64(x) -> np.ndarray:
    return np.asarray(x, dtype=np.float64)


def skew(v) -> np.ndarray:
    """Cross-product matrix: ``skew(v) @ u == cross(v, u)``. (..., 3) -> (..., 3, 3)."""
    v = _f64(v)
    K = np.zeros(v.shape[:-1] + (3, 3))
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    return K - np.swapaxes(K, -1, -2)


def make_transform(R, p) -> np.ndarray:
    """4x4 homogeneous transform from rotation (..., 3, 3) and translation (..., 3)."""
    R, p = _f64(R), _f64(p)
    T = np.zeros(np.broadcast_shapes(R.shape[:-2], p.shape[:-1]) + (4, 4))
    T[..., :3, :3], T[..., :3, 3], T[..., 3, 3] = R, p, 1.0
    return T


def se3_inverse(T) -> np.ndarray:
    """Inverse of rigid transforms (uses R^T, not a general inverse). (..., 4, 4) -> (..., 4, 4)."""
    T = _f64(T)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    return make_transform(Rt, -(Rt @ T[..., :3, 3:])[..., 0])


def so3_exp(r) -> np.ndarray:
    """Rotation matrix of a rotation vector (Rodrigues). (..., 3) -> (..., 3, 3)."""
    r = _f64(r)
    th = np.linalg.norm(r, axis=-1)[..., None, None]
    small = th < _SMALL
    safe = np.where(small, 1.0, th)
    a = np.where(small, 1.0, np.sin(safe) / safe)
    b = np.where(small, 0.5, (1.0 - np.cos(safe)) / safe**2)
    K = skew(r)
    return np.eye(3) + a * K + b * (K @ K)


def so3_log(R) -> np.ndarray:
    """Rotation vector of a rotation matrix, theta in [0, pi]. (..., 3, 3) -> (..., 3)."""
    q = matrix_to_quat(R)
    n = np.linalg.norm(q[..., 1:], axis=-1, keepdims=True)
    th = 2.0 * np.arctan2(n, q[..., :1])
    small = n < _SMALL
    return q[..., 1:] * np.where(small, 2.0, th / np.where(small, 1.0, n))


def rotation_angle(R) -> np.ndarray:
    """Rotation angle in [0, pi] of rotation matrices. (..., 3, 3) -> (...).

    ``atan2(|skew part| / 2, (tr R - 1) / 2)``: accurate at every angle, where the
    ``arccos`` of the trace loses half the digits near 0 and pi.
    """
    R = _f64(R)
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    s = np.linalg.norm(np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0],
                                 R[..., 1, 0] - R[..., 0, 1]], -1), axis=-1) / 2.0
    return np.arctan2(s, c)


def orientation_error(R_a, R_b) -> np.ndarray:
    """Angle of ``R_a^T R_b``, the orientation error everywhere in jaxsoft. (..., 3, 3) x2 -> (...)."""
    return rotation_angle(np.swapaxes(_f64(R_a), -1, -2) @ _f64(R_b))


def rotation_axis(R) -> np.ndarray:
    """Unit rotation axis of rotations (sign arbitrary; fine for lines). (..., 3, 3) -> (..., 3)."""
    # The eigenvector of R + R^T - (tr R - 1) I with the largest eigenvalue: well defined
    # at every angle above 0, including pi where the skew part vanishes.
    R = _f64(R)
    tr = np.trace(R, axis1=-2, axis2=-1)
    S = R + np.swapaxes(R, -1, -2) - (tr - 1.0)[..., None, None] * np.eye(3)
    return np.linalg.eigh(S)[1][..., :, -1]


def matrix_to_quat(R) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w >= 0, of rotation matrices. (..., 3, 3) -> (..., 4).

    Shepperd's method: of the four equivalent formulas, the one whose square root
    argument is largest, so no branch is ill-conditioned.
    """
    R = _f64(R)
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


def quat_to_matrix(q) -> np.ndarray:
    """Rotation matrix of quaternions (w, x, y, z); normalises first. (..., 4) -> (..., 3, 3)."""
    q = _f64(q)
    w, x, y, z = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


def quat_mul(a, b) -> np.ndarray:
    """Hamilton product ``a (x) b`` of quaternions (w, x, y, z) (the rotation R_a R_b). (..., 4) x2 -> (..., 4)."""
    a0, a1, a2, a3 = np.moveaxis(_f64(a), -1, 0)
    b0, b1, b2, b3 = np.moveaxis(_f64(b), -1, 0)
    return np.stack([a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3, a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
                     a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1, a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0], -1)


def axis_angle_quat(axis, angle) -> np.ndarray:
    """Quaternion ``(cos(angle/2), sin(angle/2) axis)`` of a unit axis (..., 3) and angle (...) -> (..., 4).

    Not sign-canonical (w < 0 above pi), so products along a chain stay continuous in the angle.
    """
    h = _f64(angle)[..., None] / 2.0
    return np.concatenate([np.cos(h), np.sin(h) * _f64(axis)], -1)


def rot_x(a) -> np.ndarray:
    """Rotation by ``a`` (rad) about x. (...) -> (..., 3, 3)."""
    return _axis_rot(a, 0)


def rot_y(a) -> np.ndarray:
    """Rotation by ``a`` (rad) about y. (...) -> (..., 3, 3)."""
    return _axis_rot(a, 1)


def rot_z(a) -> np.ndarray:
    """Rotation by ``a`` (rad) about z. (...) -> (..., 3, 3)."""
    return _axis_rot(a, 2)


def _axis_rot(a, k: int) -> np.ndarray:
    a = _f64(a)
    i, j = (k + 1) % 3, (k + 2) % 3
    R = np.zeros(a.shape + (3, 3))
    c, s = np.cos(a), np.sin(a)
    R[..., k, k] = 1.0
    R[..., i, i], R[..., i, j], R[..., j, i], R[..., j, j] = c, -s, s, c
    return R


def euler_xzx_to_matrix(e) -> np.ndarray:
    """Intrinsic XZX Euler angles (the thesis's base parameterisation): Rx(a) Rz(b) Rx(c). (..., 3) -> (..., 3, 3)."""
    e = _f64(e)
    return rot_x(e[..., 0]) @ rot_z(e[..., 1]) @ rot_x(e[..., 2])


def matrix_to_euler_xzx(R, eps: float = 1e-12) -> np.ndarray:
    """Inverse of :func:`euler_xzx_to_matrix`, b in [0, pi]; at b = 0 or pi, c = 0. (..., 3, 3) -> (..., 3).

    The same construction as :func:`jaxsoft.geometry.matrix_to_euler_xzx`: c from a and the
    block's a + c or a - c, exact near the gimbal.
    """
    R = _f64(R)
    r00 = np.clip(R[..., 0, 0], -1.0, 1.0)
    sb = np.hypot(R[..., 1, 0], R[..., 2, 0])
    b = np.arctan2(sb, r00)
    # on the inputs themselves, so NumPy and JAX (hypot vs sum of squares) decide alike at the edge
    gimbal = (np.abs(R[..., 1, 0]) < eps) & (np.abs(R[..., 2, 0]) < eps)
    near_zero = r00 > 0
    a_plus_c = np.arctan2(R[..., 2, 1] - R[..., 1, 2], R[..., 1, 1] + R[..., 2, 2])
    a_minus_c = np.arctan2(-(R[..., 2, 1] + R[..., 1, 2]), R[..., 2, 2] - R[..., 1, 1])
    a = np.where(gimbal, np.where(near_zero, a_plus_c, a_minus_c), np.arctan2(R[..., 2, 0], R[..., 1, 0]))
    c = np.where(gimbal, 0.0, wrap_angle(np.where(near_zero, a_plus_c - a, a - a_minus_c)))
    return np.stack([a, b, c], -1)


def wrap_angle(x):
    """Wrap angles to [-pi, pi) (as :func:`jaxsoft.geometry.wrap_angle`)."""
    return np.mod(x + np.pi, 2.0 * np.pi) - np.pi


def euler_xyz_to_matrix(e) -> np.ndarray:
    """Intrinsic XYZ Euler angles: Rx(a) Ry(b) Rz(c). (..., 3) -> (..., 3, 3)."""
    e = _f64(e)
    return rot_x(e[..., 0]) @ rot_y(e[..., 1]) @ rot_z(e[..., 2])


def matrix_to_euler_xyz(R, eps: float = 1e-12) -> np.ndarray:
    """Inverse of :func:`euler_xyz_to_matrix`, b in [-pi/2, pi/2]; at |b| = pi/2, c = 0. (..., 3, 3) -> (..., 3).

    As :func:`jaxsoft.geometry.matrix_to_euler_xyz`: c from a and the block's a + c or a - c.
    """
    R = _f64(R)
    cb = np.hypot(R[..., 0, 0], R[..., 0, 1])
    r02 = np.clip(R[..., 0, 2], -1.0, 1.0)
    b = np.arctan2(r02, cb)
    gimbal = (np.abs(R[..., 0, 0]) < eps) & (np.abs(R[..., 0, 1]) < eps)  # as in matrix_to_euler_xzx
    upper = r02 >= 0
    a_plus_c = np.arctan2(R[..., 2, 1] + R[..., 1, 0], R[..., 1, 1] - R[..., 2, 0])
    a_minus_c = np.arctan2(R[..., 2, 1] - R[..., 1, 0], R[..., 1, 1] + R[..., 2, 0])
    a = np.where(gimbal, np.where(upper, a_plus_c, a_minus_c), np.arctan2(-R[..., 1, 2], R[..., 2, 2]))
    c = np.where(gimbal, 0.0, wrap_angle(np.where(upper, a_plus_c - a, a - a_minus_c)))
    return np.stack([a, b, c], -1)


def pose_xyz_euler(xyz, euler_xzx) -> np.ndarray:
    """Pose ``T`` from a translation [m] (..., 3) and XZX Euler angles [rad] (..., 3) -> (..., 4, 4)."""
    return make_transform(euler_xzx_to_matrix(euler_xzx), xyz)


def orthonormalise(M) -> np.ndarray:
    """Nearest rotation (SVD, det +1) of (..., 3, 3) matrices, or of the rotation block of
    (..., 4, 4) transforms (returned rigid, translation kept): float32 results made exact."""
    M = _f64(M)
    A = M[..., :3, :3]
    U, _, Vt = np.linalg.svd(A)
    d = np.sign(np.linalg.det(U @ Vt))
    R = (U * np.stack([np.ones_like(d), np.ones_like(d), d], -1)[..., None, :]) @ Vt
    return R if M.shape[-2:] == (3, 3) else make_transform(R, M[..., :3, 3])


def random_rotation(rng: np.random.Generator, size=None) -> np.ndarray:
    """Uniform random rotations (normalised Gaussian quaternions). ``size``: None, n or a shape -> (*size, 3, 3)."""
    shape = () if size is None else tuple(np.atleast_1d(size))
    return quat_to_matrix(rng.normal(size=shape + (4,)))


class RigidityDefect(NamedTuple):
    """How far transforms (...) are from rigid: each is 0 for an exact rigid transform."""

    orth: np.ndarray  # (...) largest |R^T R - I| entry
    det: np.ndarray  # (...) det R (a reflection has det -1)
    last_row: np.ndarray  # (...) largest |T[3] - (0, 0, 0, 1)| entry

    def ok(self, atol: float = RIGID_ATOL) -> np.ndarray:
        """(...) bool: within ``atol`` and a proper rotation."""
        return (self.orth <= atol) & (self.det > 0) & (self.last_row <= atol)


def rigidity_defect(T) -> RigidityDefect:
    """:class:`RigidityDefect` of (..., 4, 4) transforms (finite entries expected)."""
    T = _f64(T)
    R = T[..., :3, :3]
    orth = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max(axis=(-2, -1))
    last = np.abs(T[..., 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=-1)
    return RigidityDefect(orth, np.linalg.det(R), last)


def is_rigid(T, atol: float = RIGID_ATOL) -> bool:
    """Whether ``T`` is one finite (4, 4) rigid transform within ``atol`` (:data:`RIGID_ATOL`)."""
    try:
        T = _f64(T)
    except (TypeError, ValueError):
        return False
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return False
    return bool(rigidity_defect(T).ok(atol))
