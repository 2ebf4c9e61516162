"""Damped least squares: the J^T law with J^T replaced by a damped inverse.

    dq = K_q J^T W (W J J^T W + lambda^2 I)^-1 W (K_p dx + K_d dx_dot)

With the damped inverse, ``kp`` is the fraction of the error corrected per tick (unitless)
and ``kd`` a time [s]; the damping lambda [m] bounds the step near singularities, where
J^T's gain along a direction grows with the square of J's singular value and the DLS
step with its inverse. ``W`` weighs the rotation rows like the IK does
(:func:`jaxsoft.control.laws.base.task_weights`), so that for a target out of reach the
servo settles where the IK would, the nearest reachable pose, rather than elsewhere.

Joint limits: joints at a limit that the step pushes further out are taken out of the
solve (their columns of J zeroed) and the step is solved again (one active-set pass).
Clamping them alone would leave the other joints moving as if they had moved: on an
unreachable Kaa target with a wrist joint at its limit that drove the error from 137 mm
to 374 mm.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxsoft.control.laws.base import LawInput, ServoLaw, gain, gains_class, limit_blocked, stateless_init, task_weights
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


def _damped_step(J, w, F, damping):
    """dq = (W J)^T ((W J)(W J)^T + lambda^2 I)^-1 W F. J (m, n), w (m,), F (m,) -> (n,)."""
    Jw = w[:, None] * J
    A = Jw @ Jw.T + damping**2 * jnp.eye(J.shape[0], dtype=J.dtype)
    return Jw.T @ spd_solve(A[..., None], (w * F)[:, None])[:, 0]  # see spd_solve


def step(robot, config, state, x: LawInput):
    m = config.task_dim
    J = jacobian(robot, x.q)[:m]
    w = task_weights(robot, config).astype(J.dtype)
    F = task_force(config.gains, x.dx, x.dx_dot)
    dq = _damped_step(J, w, F, config.gains.damping_m)
    free = ~limit_blocked(robot, x.q_cmd, config.gains.kq * dq)
    dq = _damped_step(J * free[None, :], w, F, config.gains.damping_m)  # without the blocked joints
    return config.gains.kq * dq * free, state


DLS = ServoLaw(name="dls", summary="damped least squares J^T (J J^T + lambda^2 I)^-1, joint-limit aware",
               gains=DLSGains, init=stateless_init, step=step)
