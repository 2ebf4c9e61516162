"""Property tests of the host-side float64 geometry (jaxsoft.geometry_np): against the JAX
geometry (same names, same conventions) and against scipy.spatial.transform."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from geometry_strategies import angle, euler, rotvec, unit
from hypothesis import example, given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from jaxsoft import geometry as geo
from jaxsoft import geometry_np as gnp

seed = st.integers(0, 2**32 - 1)


# The JAX references, jitted: one dispatch per example instead of dozens of eager ops.
J = {name: jax.jit(getattr(geo, name)) for name in (
    "so3_exp", "so3_log", "orientation_error", "matrix_to_quat", "euler_xzx_to_matrix", "matrix_to_euler_xzx",
    "euler_xyz_to_matrix", "matrix_to_euler_xyz", "make_transform", "se3_inverse")}


def _same_rotvec(r1, r2, atol):
    """Equal rotation vectors, or both at theta = pi where r and -r are one rotation."""
    if np.linalg.norm(r1) > np.pi - 1e-6:
        return np.allclose(r1, r2, atol=atol) or np.allclose(r1, -r2, atol=atol)
    return np.allclose(r1, r2, atol=atol)


@given(unit, angle)
def test_exp_log_match_jax_and_scipy(axis, theta):
    r = rotvec(axis, theta)
    R = gnp.so3_exp(r)
    np.testing.assert_allclose(R, Rotation.from_rotvec(r).as_matrix(), atol=1e-12)
    with jax.enable_x64(True):
        np.testing.assert_allclose(R, np.asarray(J['so3_exp'](jnp.asarray(r))), atol=1e-12)
        assert _same_rotvec(gnp.so3_log(R), np.asarray(J['so3_log'](jnp.asarray(R))), 1e-9)
    assert _same_rotvec(gnp.so3_log(R), r, 1e-9)
    np.testing.assert_allclose(gnp.so3_exp(gnp.so3_log(R)), R, atol=1e-9)


@given(unit, angle)
def test_rotation_angle_is_accurate_at_every_angle(axis, theta):
    R = Rotation.from_rotvec(rotvec(axis, theta)).as_matrix()
    # the atan2 form keeps full precision near 0 and pi (arccos of the trace does not)
    assert abs(float(gnp.rotation_angle(R)) - theta) < 1e-12


@given(unit, angle, unit, angle)
def test_orientation_error_matches_jax(a1, t1, a2, t2):
    Ra, Rb = gnp.so3_exp(rotvec(a1, t1)), gnp.so3_exp(rotvec(a2, t2))
    ref = Rotation.from_matrix(Ra.T @ Rb).magnitude()
    assert abs(float(gnp.orientation_error(Ra, Rb)) - ref) < 1e-9
    with jax.enable_x64(True):
        assert abs(float(J['orientation_error'](jnp.asarray(Ra), jnp.asarray(Rb))) - ref) < 1e-6


@given(seed)
def test_quaternions_match_scipy_and_jax(s):
    R = gnp.random_rotation(np.random.default_rng(s), 50)
    R = np.concatenate([R, np.diag([1.0, -1, -1])[None], np.diag([-1.0, 1, -1])[None],
                        np.diag([-1.0, -1, 1])[None], np.eye(3)[None]])  # every Shepperd branch at pi
    q = gnp.matrix_to_quat(R)
    ref = Rotation.from_matrix(R).as_quat()[:, [3, 0, 1, 2]]
    np.testing.assert_allclose(np.minimum(np.abs(q - ref).max(1), np.abs(q + ref).max(1)), 0, atol=1e-12)
    assert np.all(q[:, 0] >= 0)
    np.testing.assert_allclose(gnp.quat_to_matrix(q), R, atol=1e-12)
    np.testing.assert_allclose(gnp.quat_to_matrix(-3.0 * q), R, atol=1e-12)  # either sign, any norm
    with jax.enable_x64(True):
        np.testing.assert_allclose(q, np.asarray(J['matrix_to_quat'](jnp.asarray(R))), atol=1e-12)


@given(seed)
def test_quat_mul_composes_rotations(s):
    rng = np.random.default_rng(s)
    Ra, Rb = gnp.random_rotation(rng, 20), gnp.random_rotation(rng, 20)
    q = gnp.quat_mul(gnp.matrix_to_quat(Ra), gnp.matrix_to_quat(Rb))
    np.testing.assert_allclose(gnp.quat_to_matrix(q), Ra @ Rb, atol=1e-12)
    axis = rng.normal(size=(20, 3))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    ang = rng.uniform(-2 * np.pi, 2 * np.pi, 20)
    np.testing.assert_allclose(gnp.quat_to_matrix(gnp.axis_angle_quat(axis, ang)),
                               gnp.so3_exp(axis * ang[:, None]), atol=1e-12)


@pytest.mark.parametrize("axes, middle", [("xzx", (0.0, np.pi)), ("xyz", (-np.pi / 2, np.pi / 2))])
@given(e=euler)
@example(e=np.array([8.2298838e-10, 8.2298838e-10, 2.0]))  # b inside the old 1e-9 gimbal band
@example(e=np.array([2.75, 1e-12, 2.75]))  # b at the gimbal band's edge: NumPy and JAX must take the same branch
@example(e=np.array([-2.2250738585072014e-308, 2.0, 2.0]))  # atan2(-0.0, x < 0): -pi in NumPy, +pi in JAX
def test_euler_matches_scipy_and_jax(axes, middle, e):
    to_matrix, from_matrix = getattr(gnp, f"euler_{axes}_to_matrix"), getattr(gnp, f"matrix_to_euler_{axes}")
    R = to_matrix(e)
    np.testing.assert_allclose(R, Rotation.from_euler(axes.upper(), e).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(to_matrix(from_matrix(R)), R, atol=1e-9)
    with jax.enable_x64(True):
        np.testing.assert_allclose(R, np.asarray(J[f"euler_{axes}_to_matrix"](jnp.asarray(e))), atol=1e-12)
        _assert_same_angles(from_matrix(R), np.asarray(J[f"matrix_to_euler_{axes}"](jnp.asarray(R))))
    assert middle[0] <= from_matrix(R)[1] <= middle[1]


def _assert_same_angles(a, b, atol=1e-9):
    """Angles equal modulo a full turn: at +-pi, atan2 of a signed zero gives either sign."""
    np.testing.assert_allclose(np.angle(np.exp(1j * (np.asarray(a) - np.asarray(b)))), 0.0, atol=atol)


@pytest.mark.parametrize("e", [(0.3, 0.0, 0.2), (0.3, np.pi, 0.2), (0.4, np.pi / 2, 0.0), (0.4, -np.pi / 2, 0.1)])
def test_euler_gimbal_round_trip(e):
    for to_m, from_m in ((gnp.euler_xzx_to_matrix, gnp.matrix_to_euler_xzx),
                         (gnp.euler_xyz_to_matrix, gnp.matrix_to_euler_xyz)):
        R = to_m(np.asarray(e))
        np.testing.assert_allclose(to_m(from_m(R)), R, atol=1e-9)


@given(arrays(np.float64, 3, elements=st.floats(-2, 2)), euler)
def test_pose_xyz_euler_and_inverse(p, e):
    T = gnp.pose_xyz_euler(p, e)
    assert gnp.is_rigid(T) and gnp.rigidity_defect(T).orth < 1e-14  # float64 all the way
    np.testing.assert_allclose(T[:3, 3], p)
    np.testing.assert_allclose(gnp.se3_inverse(T) @ T, np.eye(4), atol=1e-12)
    with jax.enable_x64(True):
        T_j = J['make_transform'](J['euler_xzx_to_matrix'](jnp.asarray(e)), jnp.asarray(p))
        np.testing.assert_allclose(T, np.asarray(T_j), atol=1e-12)
        np.testing.assert_allclose(gnp.se3_inverse(T), np.asarray(J['se3_inverse'](T_j)), atol=1e-12)


@given(seed, st.floats(1e-7, 1e-2))
def test_orthonormalise_is_the_nearest_rotation(s, eps):
    rng = np.random.default_rng(s)
    R = gnp.random_rotation(rng, 10)
    M = R + eps * rng.normal(size=R.shape)
    Q = gnp.orthonormalise(M)
    assert np.all(gnp.rigidity_defect(gnp.make_transform(Q, np.zeros(3))).ok(1e-12))
    # closer (Frobenius) to M than the rotation it was made from: the nearest point of SO(3)
    assert np.all(np.linalg.norm(Q - M, axis=(1, 2)) <= np.linalg.norm(R - M, axis=(1, 2)) + 1e-12)
    T = gnp.orthonormalise(gnp.make_transform(M, rng.normal(size=(10, 3))))
    assert T.shape == (10, 4, 4) and all(gnp.is_rigid(t, atol=1e-12) for t in T)


def test_random_rotations_are_uniform_and_seeded():
    R = gnp.random_rotation(np.random.default_rng(0), 20000)
    np.testing.assert_array_equal(R, gnp.random_rotation(np.random.default_rng(0), 20000))
    assert gnp.random_rotation(np.random.default_rng(0)).shape == (3, 3)
    # Haar measure: E[R] = 0, and the angle has density (1 - cos t) / pi, mean pi/2 + 2/pi
    assert np.abs(R.mean(0)).max() < 0.02
    assert abs(gnp.rotation_angle(R).mean() - (np.pi / 2 + 2 / np.pi)) < 0.02


@given(unit, angle)
def test_rotation_axis_is_the_axis_up_to_sign(axis, theta):
    if theta < 1e-3:
        return
    a = axis / np.linalg.norm(axis)
    got = gnp.rotation_axis(gnp.so3_exp(a * theta))
    assert min(np.linalg.norm(got - a), np.linalg.norm(got + a)) < 1e-6


def test_one_rigidity_check():
    T = gnp.pose_xyz_euler([0.1, 0.2, 0.3], [0.3, 0.2, 0.1])
    assert gnp.is_rigid(T)
    assert gnp.is_rigid(np.round(T, 5))  # a matrix typed with five decimals is accepted,
    c = 0.7071  # and a 45 degree turn typed with four
    assert gnp.is_rigid(np.array([[c, -c, 0, 0], [c, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]]))
    assert gnp.is_rigid(T.astype(np.float32))  # float32 data
    for bad in (np.diag([1.0, 2.0, 1.0, 1.0]), np.diag([1.0, 1.0, -1.0, 1.0]), np.eye(3), np.full((4, 4), np.nan)):
        assert not gnp.is_rigid(bad)
    sheared = T.copy()
    sheared[0, 1] += 3 * gnp.RIGID_ATOL
    last = T.copy()
    last[3, 0] = 3 * gnp.RIGID_ATOL
    assert not gnp.is_rigid(sheared) and not gnp.is_rigid(last)
    d = gnp.rigidity_defect(np.stack([T, sheared, last, np.diag([1.0, 1.0, -1.0, 1.0])]))
    np.testing.assert_array_equal(d.ok(), [True, False, False, False])
    assert d.det[3] < 0 and d.last_row[2] > gnp.RIGID_ATOL
