"""Property tests of the SO(3)/SE(3) helpers, with the edge cases theta = 0 and theta = pi."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from geometry_strategies import angle, euler, rotvec, unit
from hypothesis import example, given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from jaxsoft import geometry as geo
from jaxsoft.geometry_np import is_rigid


@given(unit, angle)
def test_exp_log_round_trip(axis, theta):
    with jax.enable_x64(True):
        r = rotvec(axis, theta)
        R = geo.so3_exp(jnp.asarray(r))
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        R2 = geo.so3_exp(geo.so3_log(R))
        np.testing.assert_allclose(R2, R, atol=1e-9)
        if theta < np.pi - 1e-6:
            np.testing.assert_allclose(geo.so3_log(R), r, atol=1e-9)


@given(unit, angle)
def test_quaternion_round_trip(axis, theta):
    with jax.enable_x64(True):
        R = geo.so3_exp(jnp.asarray(rotvec(axis, theta)))
        q = geo.matrix_to_quat(R)
        assert q[0] >= 0
        np.testing.assert_allclose(geo.quat_to_matrix(q), R, atol=1e-12)


@pytest.mark.parametrize("axes", ["xzx", "xyz"])
@given(e=euler)
@example(e=np.array([8.2298838e-10, 8.2298838e-10, 2.0]))  # b just inside the old 1e-9 gimbal band: 1.2e-9 off
def test_euler_round_trip(axes, e):
    to_matrix, from_matrix = getattr(geo, f"euler_{axes}_to_matrix"), getattr(geo, f"matrix_to_euler_{axes}")
    with jax.enable_x64(True):
        R = to_matrix(jnp.asarray(e))
        np.testing.assert_allclose(to_matrix(from_matrix(R)), R, atol=1e-9)


@pytest.mark.parametrize("e", [(0.3, 0.0, 0.2), (0.3, np.pi, 0.2), (1.0, 0.5, -2.0)])
def test_euler_xzx_gimbal_and_composition(e):
    with jax.enable_x64(True):
        e = jnp.asarray(e)
        R = geo.euler_xzx_to_matrix(e)
        Rm = geo.rot_x(e[0]) @ geo.rot_z(e[1]) @ geo.rot_x(e[2])
        np.testing.assert_allclose(R, Rm, atol=1e-12)
        np.testing.assert_allclose(geo.euler_xzx_to_matrix(geo.matrix_to_euler_xzx(R)), R, atol=1e-9)


@pytest.mark.parametrize("axes, gimbal", [("xzx", 0.0), ("xzx", np.pi), ("xyz", np.pi / 2), ("xyz", -np.pi / 2)])
@pytest.mark.parametrize("offset", [0.0, 1e-13, 1e-11, 8e-10, 1e-9, 1e-7, 1e-4])
def test_euler_round_trip_is_exact_near_the_gimbal(axes, gimbal, offset):
    """Where b nears its gimbal value a alone is ill-defined, but a + c (or a - c) is not:
    the round trip keeps 1e-11 (c from the first row's atan2 lost 1e-16 / sin b, and a
    gimbal band of 1e-9 lost 1e-9)."""
    rng = np.random.default_rng(3)
    to_matrix, from_matrix = getattr(geo, f"euler_{axes}_to_matrix"), getattr(geo, f"matrix_to_euler_{axes}")
    e = rng.uniform(-np.pi, np.pi, (50, 3))
    e[:, 1] = gimbal + offset * rng.choice([1.0, -1.0], 50)  # either side: any b is a rotation
    with jax.enable_x64(True):
        R = to_matrix(jnp.asarray(e))
        np.testing.assert_allclose(to_matrix(from_matrix(R)), R, atol=1e-11)


@given(arrays(np.float64, 3, elements=st.floats(-3, 3)), arrays(np.float64, 3, elements=st.floats(-2, 2)))
def test_se3_inverse(r, p):
    with jax.enable_x64(True):
        T = geo.make_transform(geo.so3_exp(jnp.asarray(r)), jnp.asarray(p))
        np.testing.assert_allclose(geo.se3_inverse(T) @ T, np.eye(4), atol=1e-12)
        assert is_rigid(np.asarray(T))


@given(unit, angle, unit, angle)
def test_orientation_error_is_geodesic_angle(a1, t1, a2, t2):
    with jax.enable_x64(True):
        Ra = geo.so3_exp(jnp.asarray(rotvec(a1, t1)))
        Rb = geo.so3_exp(jnp.asarray(rotvec(a2, t2)))
        err = geo.orientation_error(Ra, Rb)
        ref = np.arccos(np.clip((np.trace(np.asarray(Ra).T @ np.asarray(Rb)) - 1) / 2, -1, 1))
        assert abs(float(err) - ref) < 1e-6
        e = geo.rotation_error_vector(Ra, Rb)
        np.testing.assert_allclose(geo.so3_exp(e) @ Rb, Ra, atol=1e-9)


@given(unit)
def test_canonical_rotvec_one_bin_per_orientation_at_pi(axis):
    with jax.enable_x64(True):
        r = jnp.asarray(rotvec(axis, np.pi))
        c1, c2 = geo.canonical_rotvec(r), geo.canonical_rotvec(-r)
        np.testing.assert_allclose(c1, c2, atol=1e-12)
        assert np.all(np.asarray(c1) >= -np.pi) and np.all(np.asarray(c1) < np.pi)
        # Still the same rotation (up to the wrap of a component that sits at +-pi while
        # the others are ~1e-9, which moves the axis by that much).
        np.testing.assert_allclose(geo.so3_exp(c1), geo.so3_exp(r), atol=1e-7)


def test_wrap_half_open():
    x = jnp.array([-np.pi, np.pi, 3 * np.pi, 0.0, -3.0])
    w = np.asarray(geo.wrap_angle(x))
    assert np.all(w >= -np.pi) and np.all(w < np.pi)
    np.testing.assert_allclose(w[:3], -np.pi, atol=1e-6)


@pytest.mark.parametrize("theta", [0.0, 1e-9, np.pi / 2, np.pi - 1e-9, np.pi])
def test_no_nans_in_values_and_gradients_at_edges(theta):
    axis = jnp.array([0.3, -0.5, 0.81])
    axis = axis / jnp.linalg.norm(axis)
    r = axis * theta

    def through_log(r):
        return jnp.sum(geo.so3_log(geo.so3_exp(r)) ** 2) + geo.rotation_angle(geo.so3_exp(r))

    for f in (through_log,
              lambda r: jnp.sum(geo.canonical_rotvec(geo.so3_log(geo.so3_exp(r)))),
              lambda r: jnp.sum(geo.matrix_to_quat(geo.so3_exp(r))),
              lambda r: geo.orientation_error(jnp.eye(3), geo.so3_exp(r)),
              lambda r: jnp.sum(geo.matrix_to_euler_xzx(geo.so3_exp(r)))):
        assert np.isfinite(float(f(r)))
        assert np.all(np.isfinite(np.asarray(jax.grad(f)(r))))


def test_slerp_endpoints():
    R0 = geo.so3_exp(jnp.array([0.1, 0.2, 0.3]))
    R1 = geo.so3_exp(jnp.array([-0.5, 0.4, 1.0]))
    Rs = geo.slerp(R0, R1, jnp.array([0.0, 0.5, 1.0]))
    np.testing.assert_allclose(Rs[0], R0, atol=1e-5)
    np.testing.assert_allclose(Rs[2], R1, atol=1e-5)
    np.testing.assert_allclose(geo.orientation_error(R0, Rs[1]), geo.orientation_error(Rs[1], R1), atol=1e-5)
