"""The thesis's servo law: J^T of a virtual spring and damper (Eqs. 3.13 and 3.15).

    dq = K_q J^T (K_p dx + K_d dx_dot)

J is the nominal geometric Jacobian at the estimated joints (its top three rows for a
position-only servo). Sign of the damper: Eq. 3.13 writes ``F = K_p dx - K_d dx_dot`` and
calls F a virtual spring *and damper* pulling the tip to the target. With ``dx = x_des -
x_act`` and a fixed target, ``dx_dot = -x_act_dot``, so ``-K_d dx_dot`` would push the tip
along its own velocity (anti-damping; summed by Eq. 3.16 it is a negative proportional
term on the command). A damper opposes the tip's velocity: ``F = K_p dx - K_d x_act_dot =
K_p dx + K_d dx_dot``, which is what we implement (``kd >= 0``).
"""

from __future__ import annotations

from jaxsoft.control.laws.base import LawInput, ServoLaw, gain, gains_class, stateless_init
from jaxsoft.kinematics import jacobian


@gains_class
class TransposeGains:
    """Diagonals of K_p, K_d (position rows, then rotation rows) and K_q."""

    kp: object = gain("task", "N/m, N m/rad", "virtual spring of each task axis (K_p)")
    kd: object = gain("task", "N s/m, N m s/rad", "virtual damper of each task axis (K_d)")
    kq: object = gain("joints", "rad / (N m)", "weight of each joint (K_q)")


def task_force(gains, dx, dx_dot):
    """F = K_p dx + K_d dx_dot (Eq. 3.13 as a damper; see the module docstring). (m,)."""
    return gains.kp * dx + gains.kd * dx_dot


def step(robot, config, state, x: LawInput):
    J = jacobian(robot, x.q)[:config.task_dim]
    return config.gains.kq * (J.T @ task_force(config.gains, x.dx, x.dx_dot)), state


TRANSPOSE = ServoLaw(name="transpose", summary="J^T of a virtual spring and damper (the thesis, Eq. 3.15)",
                     gains=TransposeGains, init=stateless_init, step=step)
