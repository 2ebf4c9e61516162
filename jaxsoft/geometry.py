"""SO(3) and SE(3) helpers: exp, log, wrapping, Euler angles at the edges, errors.

Conventions: ``T_x_y`` is the pose of frame y in frame x,
rotation vectors are ``r = theta * axis`` with ``theta`` in [0, pi], quaternions are
``(w, x, y, z)``. Every function broadcasts over leading batch dimensions and is
NaN-free in value *and* gradient at theta = 0 and theta = pi: wherever a formula has a
removable singularity we evaluate a series on a guarded input (the "double where"
trick), so the unused branch never produces a NaN that a gradient could pick up.

We write these ourselves rather than using jaxlie because the thesis needs intrinsic
XZX Euler angles, a canonical rotation vector for binning (axis sign fixed at pi), and a
log whose gradient is finite at pi; jaxlie covers none of the three. Host-side code
(parsing, checks, reports, NumPy tables) uses the float64 twin :mod:`jaxsoft.geometry_np`,
which has the same names and conventions and the one rigidity check.
"""

from __future__ import annotations

import jax.numpy as jnp

_SMALL = 1e-6  # below this angle (rad) the Taylor series are exact to float64 precision


def skew(v):
    """Cross-product matrix: ``skew(v) @ u == cross(v, u)``. (..., 3) -> (..., 3, 3)."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    o = jnp.zeros_like(x)
    return jnp.stack(
        [jnp.stack([o, -z, y], -1), jnp.stack([z, o, -x], -1), jnp.stack([-y, x, o], -1)],
        -2,
    )


def _safe_norm(v, axis=-1):
    """Norm with a finite gradient at zero (returns 0 there)."""
    sq = jnp.sum(v * v, axis=axis)
    nonzero = sq > 0
    return jnp.where(nonzero, jnp.sqrt(jnp.where(nonzero, sq, 1.0)), 0.0)


def so3_exp(r):
    """Rotation matrix of a rotation vector (Rodrigues). (..., 3) -> (..., 3, 3)."""
    theta2 = jnp.sum(r * r, axis=-1)
    small = theta2 < _SMALL**2
    t2 = jnp.where(small, 1.0, theta2)
    t = jnp.sqrt(t2)
    a = jnp.where(small, 1.0 - theta2 / 6.0, jnp.sin(t) / t)
    b = jnp.where(small, 0.5 - theta2 / 24.0, (1.0 - jnp.cos(t)) / t2)
    K = skew(r)
    eye = jnp.eye(3, dtype=r.dtype)
    return eye + a[..., None, None] * K + b[..., None, None] * (K @ K)


def matrix_to_quat(R):
    """Unit quaternion (w, x, y, z) with w >= 0 of a rotation matrix. (..., 3, 3) -> (..., 4).

    Shepperd's method: of the four algebraically equivalent formulas we use the one
    whose square root argument is largest, so no branch is ill-conditioned.
    """
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    tr = m00 + m11 + m22
    cands = jnp.stack([tr, m00, m11, m22], -1)
    k = jnp.argmax(cands, axis=-1)
    # Each candidate's scale 4*|component|; guarded so unused branches stay finite.
    s0 = jnp.sqrt(jnp.maximum(1.0 + tr, 1e-12)) * 2.0
    s1 = jnp.sqrt(jnp.maximum(1.0 + m00 - m11 - m22, 1e-12)) * 2.0
    s2 = jnp.sqrt(jnp.maximum(1.0 - m00 + m11 - m22, 1e-12)) * 2.0
    s3 = jnp.sqrt(jnp.maximum(1.0 - m00 - m11 + m22, 1e-12)) * 2.0
    d21 = R[..., 2, 1] - R[..., 1, 2]
    d02 = R[..., 0, 2] - R[..., 2, 0]
    d10 = R[..., 1, 0] - R[..., 0, 1]
    a01 = R[..., 0, 1] + R[..., 1, 0]
    a02 = R[..., 0, 2] + R[..., 2, 0]
    a12 = R[..., 1, 2] + R[..., 2, 1]
    q0 = jnp.stack([0.25 * s0, d21 / s0, d02 / s0, d10 / s0], -1)
    q1 = jnp.stack([d21 / s1, 0.25 * s1, a01 / s1, a02 / s1], -1)
    q2 = jnp.stack([d02 / s2, a01 / s2, 0.25 * s2, a12 / s2], -1)
    q3 = jnp.stack([d10 / s3, a02 / s3, a12 / s3, 0.25 * s3], -1)
    q = jnp.select(
        [k[..., None] == 0, k[..., None] == 1, k[..., None] == 2],
        [q0, q1, q2],
        q3,
    )
    q = q * jnp.where(q[..., :1] < 0, -1.0, 1.0)
    return q / _safe_norm(q)[..., None]


def quat_to_matrix(q):
    """Rotation matrix of a quaternion (w, x, y, z); normalises first. (..., 4) -> (..., 3, 3)."""
    q = q / _safe_norm(q)[..., None]
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def quat_log(q):
    """Rotation vector of a unit quaternion, theta in [0, pi]. (..., 4) -> (..., 3)."""
    q = q * jnp.where(q[..., :1] < 0, -1.0, 1.0)
    w, v = q[..., 0], q[..., 1:]
    n = _safe_norm(v)
    theta = 2.0 * jnp.arctan2(n, w)
    small = n < _SMALL
    n_safe = jnp.where(small, 1.0, n)
    # theta / sin(theta/2) -> 2/w (1 + n^2/(6 w^2)) for small n (w ~ 1 there).
    w_safe = jnp.where(small, w, 1.0)
    scale = jnp.where(small, 2.0 / w_safe * (1.0 - n * n / (3.0 * w_safe * w_safe)), theta / n_safe)
    return v * scale[..., None]


def so3_log(R):
    """Rotation vector of a rotation matrix, theta in [0, pi]. (..., 3, 3) -> (..., 3)."""
    return quat_log(matrix_to_quat(R))


def rotation_angle(R):
    """Rotation angle in [0, pi] of a rotation matrix. (..., 3, 3) -> (...)."""
    q = matrix_to_quat(R)
    return 2.0 * jnp.arctan2(_safe_norm(q[..., 1:]), jnp.abs(q[..., 0]))


def orientation_error(R_a, R_b):
    """Angle of ``R_a^T R_b``, the orientation error everywhere in jaxsoft. (..., 3, 3) x2 -> (...)."""
    return rotation_angle(jnp.swapaxes(R_a, -1, -2) @ R_b)


def rotation_error_vector(R_des, R_act):
    """Rotation vector, in the base frame, that takes ``R_act`` to ``R_des``.

    ``so3_exp(e) @ R_act == R_des``; the task-space rotation error of the servo (Eq. 3.14)
    and of IK. (..., 3, 3) x2 -> (..., 3).
    """
    return so3_log(R_des @ jnp.swapaxes(R_act, -1, -2))


def wrap_angle(x):
    """Wrap angles to [-pi, pi)."""
    return jnp.mod(x + jnp.pi, 2.0 * jnp.pi) - jnp.pi


def canonical_rotvec(r, tol=1e-6):
    """Rotation vector with one representative per orientation, for binning.

    Components are wrapped to [-pi, pi); at theta = pi, where r and -r are the same
    rotation, the sign is chosen so the component of largest magnitude is positive
    before wrapping (so (pi, 0, 0) and (-pi, 0, 0) both map to (-pi, 0, 0)).
    """
    theta = _safe_norm(r)
    k = jnp.argmax(jnp.abs(r), axis=-1)
    lead = jnp.take_along_axis(r, k[..., None], axis=-1)[..., 0]
    flip = (theta > jnp.pi - tol) & (lead < 0)
    r = jnp.where(flip[..., None], -r, r)
    return wrap_angle(r)


def _rx(a):
    c, s, o, i = jnp.cos(a), jnp.sin(a), jnp.zeros_like(a), jnp.ones_like(a)
    return jnp.stack([jnp.stack([i, o, o], -1), jnp.stack([o, c, -s], -1), jnp.stack([o, s, c], -1)], -2)


def _ry(a):
    c, s, o, i = jnp.cos(a), jnp.sin(a), jnp.zeros_like(a), jnp.ones_like(a)
    return jnp.stack([jnp.stack([c, o, s], -1), jnp.stack([o, i, o], -1), jnp.stack([-s, o, c], -1)], -2)


def _rz(a):
    c, s, o, i = jnp.cos(a), jnp.sin(a), jnp.zeros_like(a), jnp.ones_like(a)
    return jnp.stack([jnp.stack([c, -s, o], -1), jnp.stack([s, c, o], -1), jnp.stack([o, o, i], -1)], -2)


rot_x, rot_y, rot_z = _rx, _ry, _rz


def euler_xzx_to_matrix(e):
    """Intrinsic XZX Euler angles (the thesis's base parameterisation): Rx(a) Rz(b) Rx(c).

    (..., 3) -> (..., 3, 3).
    """
    return _rx(e[..., 0]) @ _rz(e[..., 1]) @ _rx(e[..., 2])


def matrix_to_euler_xzx(R, eps=1e-12):
    """Inverse of :func:`euler_xzx_to_matrix`, b in [0, pi]; at b = 0 or pi we set c = 0.

    a comes from the first column; c from a and the sum a + c (b < pi/2) or the difference
    a - c (b >= pi/2) of the lower-right 2x2 block, which is Rot(a) diag(cos b, 1) Rot(c):
    its trace-like sums give atan2((1 + cos b) sin(a + c), (1 + cos b) cos(a + c)) and the
    like for a - c with (1 - cos b). Near the gimbal (b -> 0 or pi) a alone is ill-defined,
    but the block fixes a + c or a - c to full precision, so the round trip stays exact
    (c from atan2 of the first row, as before, lost ~1e-16 / sin b there).
    """
    r00 = jnp.clip(R[..., 0, 0], -1.0, 1.0)
    sb = _safe_norm(jnp.stack([R[..., 1, 0], R[..., 2, 0]], -1))
    b = jnp.arctan2(sb, r00)
    # on the inputs themselves, so NumPy and JAX (hypot vs sum of squares) decide alike at the edge
    gimbal = (jnp.abs(R[..., 1, 0]) < eps) & (jnp.abs(R[..., 2, 0]) < eps)
    near_zero = r00 > 0
    a_plus_c = _atan2_guarded(R[..., 2, 1] - R[..., 1, 2], R[..., 1, 1] + R[..., 2, 2])
    a_minus_c = _atan2_guarded(-(R[..., 2, 1] + R[..., 1, 2]), R[..., 2, 2] - R[..., 1, 1])
    # Guard the unused branch so atan2(0, 0) never feeds a NaN into a gradient.
    a = jnp.where(gimbal, jnp.where(near_zero, a_plus_c, a_minus_c),
                  jnp.arctan2(R[..., 2, 0], jnp.where(gimbal, 1.0, R[..., 1, 0])))
    c = jnp.where(gimbal, 0.0, wrap_angle(jnp.where(near_zero, a_plus_c - a, a - a_minus_c)))
    return jnp.stack([a, b, c], -1)


def _atan2_guarded(y, x):
    """atan2 with a finite gradient where both arguments vanish (a branch not taken)."""
    zero = (y == 0) & (x == 0)
    return jnp.where(zero, 0.0, jnp.arctan2(y, jnp.where(zero, 1.0, x)))


def euler_xyz_to_matrix(e):
    """Intrinsic XYZ Euler angles: Rx(a) Ry(b) Rz(c). (..., 3) -> (..., 3, 3)."""
    return _rx(e[..., 0]) @ _ry(e[..., 1]) @ _rz(e[..., 2])


def matrix_to_euler_xyz(R, eps=1e-12):
    """Inverse of :func:`euler_xyz_to_matrix`, b in [-pi/2, pi/2]; at |b| = pi/2, c = 0.

    As :func:`matrix_to_euler_xzx`: a from the last column, c from a and the sum a + c
    (b >= 0) or the difference a - c (b < 0) of rows 1-2, columns 0-1, which carry
    (1 + sin b) and (1 - sin b) times the sine and cosine of a + c and a - c.
    """
    r02 = jnp.clip(R[..., 0, 2], -1.0, 1.0)
    cb = _safe_norm(jnp.stack([R[..., 0, 0], R[..., 0, 1]], -1))
    b = jnp.arctan2(r02, cb)
    gimbal = (jnp.abs(R[..., 0, 0]) < eps) & (jnp.abs(R[..., 0, 1]) < eps)  # as in matrix_to_euler_xzx
    upper = r02 >= 0
    a_plus_c = _atan2_guarded(R[..., 2, 1] + R[..., 1, 0], R[..., 1, 1] - R[..., 2, 0])
    a_minus_c = _atan2_guarded(R[..., 2, 1] - R[..., 1, 0], R[..., 1, 1] + R[..., 2, 0])
    a = jnp.where(gimbal, jnp.where(upper, a_plus_c, a_minus_c),
                  jnp.arctan2(-R[..., 1, 2], jnp.where(gimbal, 1.0, R[..., 2, 2])))
    c = jnp.where(gimbal, 0.0, wrap_angle(jnp.where(upper, a_plus_c - a, a - a_minus_c)))
    return jnp.stack([a, b, c], -1)


def make_transform(R, p):
    """4x4 homogeneous transform from rotation (..., 3, 3) and translation (..., 3)."""
    batch = jnp.broadcast_shapes(R.shape[:-2], p.shape[:-1])
    R = jnp.broadcast_to(R, batch + (3, 3))
    p = jnp.broadcast_to(p, batch + (3,))
    top = jnp.concatenate([R, p[..., None]], -1)
    bottom = jnp.broadcast_to(jnp.array([0.0, 0.0, 0.0, 1.0], dtype=top.dtype), batch + (1, 4))
    return jnp.concatenate([top, bottom], -2)


def se3_inverse(T):
    """Inverse of a rigid transform (uses R^T, not a general matrix inverse)."""
    Rt = jnp.swapaxes(T[..., :3, :3], -1, -2)
    return make_transform(Rt, -(Rt @ T[..., :3, 3:])[..., 0])


def slerp(R0, R1, s):
    """Rotation at fraction s in [0, 1] of the geodesic from R0 to R1. (...,3,3) -> (...,3,3)."""
    r = so3_log(jnp.swapaxes(R0, -1, -2) @ R1)
    return R0 @ so3_exp(s[..., None] * r)
