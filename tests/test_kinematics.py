"""FK, Jacobian and gravity torques against Pinocchio (1000 configurations per robot),
in float32 and float64, and the Jacobian against finite differences of FK."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsoft
from jaxsoft import kinematics as kin
from jaxsoft.geometry import so3_log
from jaxsoft.robot.registry import robot_urdf
from jaxsoft.robot.urdf import pin_model_from_urdf

from conftest import KINOVA_CHAIN, ROBOT_NAMES, kinova_urdf, panda_urdf, random_q, ur5_urdf
from pin_reference import PinChain

N_CONFIGS = 1000


def _cases():
    return [(name, None, None) for name in ROBOT_NAMES] + [
        (str(panda_urdf()), "panda_link0", "panda_hand"),
        (str(ur5_urdf()), "base_link", "tool0"),
        (str(kinova_urdf()), *KINOVA_CHAIN),  # continuous joints 1, 4, 6
    ]


def _reference(robot, name):
    if name.endswith(".urdf"):
        model = pin_model_from_urdf(name)
    else:
        model = pin_model_from_urdf(name, xml=robot_urdf(name))
    return PinChain(model, robot.base_link, robot.tip_link)


@pytest.fixture(scope="module", params=_cases(), ids=lambda c: c[0].rsplit("/", 1)[-1])
def case(request):
    name, base, tip = request.param
    robot = jaxsoft.load_robot(name, base, tip)
    ref = _reference(robot, name)
    q = random_q(robot, N_CONFIGS, seed=1)
    T = np.stack([ref.fk(qi) for qi in q])
    J = np.stack([ref.jacobian(qi) for qi in q])
    g = np.stack([ref.gravity(qi) for qi in q])
    return robot, q, T, J, g


@pytest.mark.parametrize("x64,tol", [(False, 1e-5), (True, 1e-10)], ids=["float32", "float64"])
def test_matches_pinocchio(case, x64, tol):
    robot, q, T_ref, J_ref, g_ref = case
    with jax.enable_x64(x64):
        dtype = jnp.float64 if x64 else jnp.float32
        T, J, g = jax.jit(kin.fk_jacobian_gravity)(robot, jnp.asarray(q, dtype))
        assert T.dtype == dtype
        # Torque tolerance relative to the arm's weight scale (tens of N m for Baxter).
        scale = max(1.0, float(np.abs(g_ref).max()))
        assert np.abs(np.asarray(T) - T_ref).max() <= tol
        assert np.abs(np.asarray(J) - J_ref).max() <= tol
        assert np.abs(np.asarray(g) - g_ref).max() <= tol * scale
        # The single-purpose functions agree with the combined one.
        np.testing.assert_allclose(kin.fk(robot, q[:5].astype(dtype)), T[:5], atol=tol)
        np.testing.assert_allclose(kin.jacobian(robot, q[:5].astype(dtype)), J[:5], atol=tol)
        np.testing.assert_allclose(kin.gravity_torques(robot, q[:5].astype(dtype)), g[:5], atol=tol * scale)


@pytest.mark.parametrize("name", ROBOT_NAMES)
def test_jacobian_matches_finite_differences(name):
    robot = jaxsoft.load_robot(name)
    q = random_q(robot, 20, seed=2)
    eps = 1e-6
    n = robot.n_joints
    with jax.enable_x64(True):
        J = np.asarray(kin.jacobian(robot, jnp.asarray(q)))
        dq = eps * np.eye(n)
        Tp = np.asarray(kin.fk(robot, jnp.asarray(q[:, None, :] + dq)))  # (20, n, 4, 4)
        Tm = np.asarray(kin.fk(robot, jnp.asarray(q[:, None, :] - dq)))
        T0 = np.asarray(kin.fk(robot, jnp.asarray(q)))[:, None]
        v = (Tp[..., :3, 3] - Tm[..., :3, 3]) / (2 * eps)
        # Angular velocity in the base frame: log(R(q +- dq) R(q)^T) / dq.
        R0t = np.swapaxes(T0[..., :3, :3], -1, -2)
        w = (np.asarray(so3_log(jnp.asarray(Tp[..., :3, :3] @ R0t)))
             - np.asarray(so3_log(jnp.asarray(Tm[..., :3, :3] @ R0t)))) / (2 * eps)
    np.testing.assert_allclose(J[:, :3, :], np.swapaxes(v, 1, 2), atol=1e-6)
    np.testing.assert_allclose(J[:, 3:, :], np.swapaxes(w, 1, 2), atol=1e-6)


def test_batch_shapes_and_grad(kaa):
    q = jnp.zeros((2, 3, kaa.n_joints))
    assert kin.fk(kaa, q).shape == (2, 3, 4, 4)
    assert kin.joint_frames(kaa, q).shape == (2, 3, kaa.n_joints + 1, 4, 4)
    assert kin.jacobian(kaa, q).shape == (2, 3, 6, kaa.n_joints)
    assert kin.gravity_torques(kaa, q).shape == (2, 3, kaa.n_joints)
    # Differentiable with respect to q and to the robot's parameters.
    gq = jax.grad(lambda q: kin.fk(kaa, q)[0, 3])(jnp.zeros(kaa.n_joints))
    assert np.all(np.isfinite(gq))
    gr = jax.grad(lambda r: kin.fk(r, jnp.zeros(kaa.n_joints))[0, 3])(kaa.astype(jnp.float32))
    # d(tip x)/d(every link's x offset) = 1 at q = 0, the arm lying along x.
    np.testing.assert_allclose(gr.T_prev_joint[:, 0, 3], 1.0, atol=1e-5)


def test_changing_parameters_does_not_recompile(kaa):
    f = jax.jit(kin.fk)
    q = jnp.zeros(kaa.n_joints)
    f(kaa, q)
    n0 = f._cache_size()
    perturbed = kaa.replace(T_prev_joint=np.asarray(kaa.T_prev_joint) * 1.01)
    f(perturbed, q)
    assert f._cache_size() == n0


@pytest.mark.parametrize("n", [5, 7, 9])
def test_wrong_number_of_joints_is_refused(kaa, n):
    """Kaa has 6 joints: q of 5 or 9 must not give plausible numbers."""
    from jaxsoft.errors import InputDataError

    for f in (kin.fk, kin.jacobian, kin.gravity_torques, kin.joint_frames, kin.fk_jacobian_gravity, kin.clamp_to_limits):
        with pytest.raises(InputDataError, match=r"shape \(\.\.\., 6\) for kaa.*got shape \((3, )?%d,?\)" % n):
            f(kaa, np.zeros((3, n)) if f is kin.jacobian else np.zeros(n))
    with pytest.raises(InputDataError, match=r"\(\.\.\., 6\)"):
        kin.fk(kaa, 0.0)  # a scalar
    # Under jit too (the shape is static): the same error at trace time.
    with pytest.raises(InputDataError):
        jax.jit(kin.fk)(kaa, jnp.zeros(n))


def test_metrics_check_shapes(kaa):
    from jaxsoft.errors import InputDataError

    J = kin.jacobian(kaa, jnp.zeros(6))
    with pytest.raises(InputDataError, match=r"\(\.\.\., 6, n\).*\(3, 6\)"):
        jaxsoft.manipulability(J[:3])
    with pytest.raises(InputDataError, match=r"tau_g must have shape \(\.\.\., 6\)"):
        jaxsoft.payload(J, jnp.zeros(5), jnp.ones(6))
    with pytest.raises(InputDataError, match=r"tau_max shape \(6,\)"):
        jaxsoft.payload(J, jnp.zeros(6), jnp.ones(7))


def test_float64_stays_float64_under_x64(kaa):
    q = np.zeros(6)  # float64
    assert kin.fk(kaa, q).dtype == jnp.float32  # JAX's default: computed in float32
    with jax.enable_x64(True):
        assert kin.fk(kaa, q).dtype == jnp.float64 and kin.jacobian(kaa, q).dtype == jnp.float64
    assert kin.fk(kaa, np.zeros(6, int)).dtype == jnp.float32  # integers are angles too
