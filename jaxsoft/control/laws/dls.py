"""Damped least squares: the J^T law with J^T replaced by J^T (J J^T + lambda^2 I)^-1.

    dq = K_q J^T (J J^T + lambda^2 I)^-1 (K_p dx + K_d dx_dot)

With the damped inverse, ``kp`` is the fraction of the error corrected per tick (unitless)
and ``kd`` a time [s]; the damping lambda [m] bounds the step near singularities, where
J^T's gain along a direction grows with the square of J's singular value and the DLS
step with its inverse.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxsoft.control.laws.base import LawInput, ServoLaw, gain, gains_class, stateless_init
from jaxsoft.control.laws.transpose import task_force
from jaxsoft.kinematics import jacobian
from jaxsoft.linalg import spd_solve


@gains_class
class DLSGains:
    """Diagonals of K_p, K_d and K_q, and the damping lambda."""

    kp: object = gain("task", "1", "fraction of each task axis's error corrected per tick (K_p)")
    kd: object = gain("task", "s", "damping of each task axis's error rate (K_d)")
    kq: object = gain("joints", "1", "weight of each joint (K_q)")
    damping_m: object = gain("scalar", "m", "damping lambda of the least-squares inverse", positive=True,
                             default=0.02)


def step(robot, config, state, x: LawInput):
    m = config.task_dim
    J = jacobian(robot, x.q)[:m]
    A = J @ J.T + config.gains.damping_m**2 * jnp.eye(m, dtype=J.dtype)
    F = spd_solve(A[..., None], task_force(config.gains, x.dx, x.dx_dot)[:, None])[:, 0]  # see spd_solve
    return config.gains.kq * (J.T @ F), state


DLS = ServoLaw(name="dls", summary="damped least squares J^T (J J^T + lambda^2 I)^-1",
               gains=DLSGains, init=stateless_init, step=step)
