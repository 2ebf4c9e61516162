"""A MuJoCo model (MJCF) of a serial arm built directly from a :class:`Robot`'s arrays.

Body i is joint i's frame, placed by ``T_prev_joint[i]`` in its parent; its hinge sits at
the body origin about ``axis[i]``; its inertial is the Robot's mass, centre of mass and
inertia; a site ``tip`` sits at ``T_last_tip``. Every joint carries a position actuator
of gain ``stiffness`` (the bladders' spring about the equilibrium angle ``theta_p``, the
actuator's control) and a joint damping (integrated implicitly). No contacts: the arm
moves in free space. Base frame = MuJoCo world frame, gravity along -z.

No hinge has a range: the joint limits are the controller's (the commands are limit-checked
before they reach the arm), not stops in the plant. A continuous joint is marked
``limited="false"`` as well, so it stays unlimited whatever the compiler's defaults; its
angle is MuJoCo's unbounded hinge angle, the same number our kinematics takes.
"""

from __future__ import annotations

import numpy as np

from jaxsoft.kinematics import GRAVITY


def _quat(R) -> np.ndarray:
    """(w, x, y, z) of a rotation matrix (MuJoCo's order)."""
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(np.asarray(R, float)).reshape(9))
    return q


def _f(v) -> str:
    return " ".join(f"{float(x):.12g}" for x in np.ravel(v))


def robot_mjcf(robot, plant) -> str:
    """MJCF text of ``robot`` (one arm, not batched) with ``plant``'s joints."""
    n = robot.n_joints
    if any(robot.prismatic):
        from jaxsoft.errors import ModelFileError

        raise ModelFileError(f"{robot.name}: the soft-arm simulator models revolute joints only")
    T_prev = np.asarray(robot.T_prev_joint, float)
    axis = np.asarray(robot.axis, float)
    mass = np.maximum(np.asarray(robot.mass, float), 1e-6)
    com = np.asarray(robot.com, float)
    inertia = np.asarray(robot.inertia, float)
    T_tip = np.asarray(robot.T_last_tip, float)
    lines = [
        f'<mujoco model="{robot.name}_soft">',
        '  <compiler angle="radian" autolimits="true"/>',
        f'  <option timestep="{plant.physics_dt:.12g}" gravity="0 0 {-GRAVITY}" integrator="implicitfast">',
        '    <flag contact="disable"/>',
        "  </option>",
        "  <worldbody>",
    ]
    indent = "    "
    unlimited = ' limited="false"'
    for i in range(n):
        I = inertia[i]
        # Keep the inertia positive definite for bodies the URDF left (nearly) massless.
        I = I + np.eye(3) * 1e-8
        lines += [
            f'{indent}<body name="link{i}" pos="{_f(T_prev[i, :3, 3])}" quat="{_f(_quat(T_prev[i, :3, :3]))}">',
            f'{indent}  <inertial pos="{_f(com[i])}" mass="{mass[i]:.12g}" '
            f'fullinertia="{_f([I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]])}"/>',
            f'{indent}  <joint name="{robot.joint_names[i]}" type="hinge" axis="{_f(axis[i])}" '
            f'damping="{float(plant.damping[i]):.12g}"{unlimited if robot.continuous[i] else ""}/>',
        ]
        indent += "  "
    lines.append(f'{indent}<site name="tip" pos="{_f(T_tip[:3, 3])}" quat="{_f(_quat(T_tip[:3, :3]))}"/>')
    for i in reversed(range(n)):
        indent = indent[:-2]
        lines.append(f"{indent}</body>")
    lines += ["  </worldbody>", "  <actuator>"]
    for i in range(n):
        lines.append(f'    <position name="bladder{i}" joint="{robot.joint_names[i]}" kp="{float(plant.stiffness[i]):.12g}"/>')
    lines += ["  </actuator>", "</mujoco>"]
    return "\n".join(lines) + "\n"


def mj_model(robot, plant):
    """Compiled ``mujoco.MjModel`` of ``robot``."""
    import mujoco

    return mujoco.MjModel.from_xml_string(robot_mjcf(robot, plant))


def geometry_fields(robot) -> dict:
    """The MjModel fields that differ between a nominal and a perturbed arm, as arrays.

    Works on a single Robot or a batch (leading axis): ``body_pos`` (n+1, 3), ``body_quat``
    (n+1, 4) (row 0 is the world body), ``jnt_axis`` (n, 3), ``site_pos`` (1, 3),
    ``site_quat`` (1, 4). Written with jax.numpy so a batch of arms maps to MJX directly.
    """
    import jax.numpy as jnp

    from jaxsoft.geometry import matrix_to_quat

    T_prev = jnp.asarray(robot.T_prev_joint)
    T_tip = jnp.asarray(robot.T_last_tip)
    lead = T_prev.shape[:-3]
    world_pos = jnp.zeros(lead + (1, 3), T_prev.dtype)
    world_quat = jnp.broadcast_to(jnp.array([1.0, 0, 0, 0], T_prev.dtype), lead + (1, 4))
    return {
        "body_pos": jnp.concatenate([world_pos, T_prev[..., :3, 3]], -2),
        "body_quat": jnp.concatenate([world_quat, matrix_to_quat(T_prev[..., :3, :3])], -2),
        "jnt_axis": jnp.asarray(robot.axis),
        "site_pos": T_tip[..., None, :3, 3],
        "site_quat": matrix_to_quat(T_tip[..., None, :3, :3]),
    }
