"""Manipulability (Eq. 4.1) and payload (Eqs. 4.4-4.5), including the thesis's worked example."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jaxsoft import kinematics as kin
from jaxsoft.metrics import manipulability, payload

from conftest import random_q


def test_thesis_worked_example_is_7_5_newton():
    tau_max = jnp.array([70.0, 70, 50, 50, 30, 30])
    tau_g = jnp.array([-40.0, 60, -5, 10, -5, 1])
    J = jnp.zeros((6, 6)).at[2].set(jnp.array([4.0, 1, -0.5, 1, -2, 1]))  # tau_1 = J^T e_z
    assert abs(float(payload(J, tau_g, tau_max)) - 7.5) < 1e-6


def test_payload_edge_cases():
    tau_max = jnp.array([10.0, 10.0])
    J = jnp.zeros((6, 2)).at[2].set(jnp.array([0.0, 2.0]))
    # A joint with tau_1 = 0 does not limit.
    assert abs(float(payload(J, jnp.array([9.0, 4.0]), tau_max)) - 3.0) < 1e-6
    # Gravity beyond a limit: payload 0, never negative.
    assert float(payload(J, jnp.array([11.0, 4.0]), tau_max)) == 0.0
    # No joint limits the vertical force at all.
    assert float(payload(jnp.zeros((6, 2)), jnp.zeros(2), tau_max)) == np.inf


def test_manipulability_against_numpy(kaa, baxter, king_louie):
    for robot in (kaa, baxter):
        q = random_q(robot, 50, seed=3)
        J = np.asarray(kin.jacobian(robot, q), dtype=np.float64)
        ref = np.sqrt(np.maximum(np.linalg.det(J @ np.swapaxes(J, -1, -2)), 0))
        np.testing.assert_allclose(manipulability(jnp.asarray(J)), ref, rtol=1e-4, atol=2e-5)
    # Fewer than 6 joints: position rows only.
    q = random_q(king_louie, 50, seed=3)
    J = np.asarray(kin.jacobian(king_louie, q), dtype=np.float64)[:, :3]
    ref = np.sqrt(np.maximum(np.linalg.det(J @ np.swapaxes(J, -1, -2)), 0))
    np.testing.assert_allclose(manipulability(jnp.asarray(kin.jacobian(king_louie, q))), ref, rtol=1e-4, atol=2e-5)
