"""Forward kinematics, geometric Jacobian and gravity torques of a :class:`Robot`.

Every function takes ``q`` of shape (..., n) with any leading batch shape and is
jit/vmap/grad friendly; the joint loop is over the robot's static topology (unrolled at
trace time), never over data. Frames are expressed in the arm's base frame ``a``. A ``q``
whose last axis is not the robot's n joints raises InputDataError.

Precision follows JAX: float64 ``q`` stays float64 when ``jax_enable_x64`` is on and is
computed in float32 otherwise (JAX's default; the robot's arrays are cast to q's dtype).
Continuous joints are plain angles here (any real value; Pinocchio's (cos, sin) pair
appears only at the Pinocchio boundary).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.errors import InputDataError
from jaxsoft.compile_cache import cached_jit
from jaxsoft.geometry import make_transform, so3_exp
from jaxsoft.robot.model import Robot

GRAVITY = 9.81  # m/s^2 along -z of the base (conventions)


def _joint_motion(axis, q, prismatic: bool):
    """Transform of one joint's motion by q about/along its axis. (3,), () -> (4, 4)."""
    if prismatic:
        return make_transform(jnp.eye(3, dtype=q.dtype), axis * q)
    return make_transform(so3_exp(axis * q), jnp.zeros(3, dtype=q.dtype))


def check_q(robot: Robot, q, what: str):
    """``q`` as a float array of shape (..., n) for ``robot``; InputDataError naming the
    expected shape otherwise. Works on tracers (shapes are static). NumPy in, NumPy out:
    the jitted consumer converts inside its own program (``jnp.asarray`` here was a small
    compiled program of its own, lowered in every process)."""
    if isinstance(q, jax.Array):  # tracers too
        floating = jnp.issubdtype(q.dtype, jnp.floating)
    else:
        q = np.asarray(q)
        floating = np.issubdtype(q.dtype, np.floating)
    n = robot.n_joints
    if q.ndim < 1 or q.shape[-1] != n:
        raise InputDataError(f"{what}: q must have shape (..., {n}) for {robot.name} ({n} joints: "
                             f"{', '.join(robot.joint_names)}), got shape {tuple(q.shape)}")
    if not floating:
        q = q.astype(np.float32)
    return q


def _batched(fn):
    """Lift a per-configuration function of (robot, q (n,)) to q of shape (..., n)."""

    def lifted(robot: Robot, q):
        batch = q.shape[:-1]
        flat = q.reshape((-1, q.shape[-1]))
        out = jax.vmap(lambda qi: fn(robot, qi))(flat)
        return jax.tree_util.tree_map(lambda x: x.reshape(batch + x.shape[1:]), out)

    # Jitted: called eagerly, a vmap of the unrolled chain dispatches hundreds of ops; and
    # traced once per machine, not per process (its name tells the functions apart).
    lifted.__qualname__ = f"{fn.__qualname__}.batched"
    jitted = cached_jit(lifted)

    def wrapper(robot: Robot, q):
        return jitted(robot, check_q(robot, q, fn.__name__))

    wrapper.__doc__ = fn.__doc__
    wrapper.__name__ = fn.__name__
    wrapper.__qualname__ = fn.__qualname__
    return wrapper


def _joint_frames_single(robot: Robot, q):
    """Frames of every joint (after its motion) and of the tip, in the base frame."""
    T = jnp.eye(4, dtype=q.dtype)
    frames = []
    for i in range(robot.n_joints):
        T = T @ jnp.asarray(robot.T_prev_joint[i], q.dtype) @ _joint_motion(
            jnp.asarray(robot.axis[i], q.dtype), q[i], robot.prismatic[i])
        frames.append(T)
    frames.append(T @ jnp.asarray(robot.T_last_tip, q.dtype))
    return jnp.stack(frames)


def _jacobian_from_frames(robot: Robot, frames):
    """Geometric Jacobian (linear rows, then angular) of the tip from the joint frames."""
    p_e = frames[-1, :3, 3]
    cols = []
    for i in range(robot.n_joints):
        z = frames[i, :3, :3] @ jnp.asarray(robot.axis[i], frames.dtype)
        if robot.prismatic[i]:
            cols.append(jnp.concatenate([z, jnp.zeros(3, frames.dtype)]))
        else:
            cols.append(jnp.concatenate([jnp.cross(z, p_e - frames[i, :3, 3]), z]))
    return jnp.stack(cols, -1)


def _gravity_from_frames(robot: Robot, frames):
    """Joint torques that hold the arm still against gravity (-z of the base).

    tau_g = sum_j m_j g J_{c_j}^T e_z, the same sign convention as Pinocchio's
    ``computeGeneralizedGravity`` (torque the actuators must supply).
    """
    n = robot.n_joints
    dtype = frames.dtype
    mass = jnp.asarray(robot.mass, dtype)
    com = jnp.asarray(robot.com, dtype)
    c = jnp.einsum("jab,jb->ja", frames[:n, :3, :3], com) + frames[:n, :3, 3]  # (n, 3) in base
    taus = []
    for i in range(n):
        z = frames[i, :3, :3] @ jnp.asarray(robot.axis[i], dtype)
        w = mass[i:] * GRAVITY
        if robot.prismatic[i]:
            taus.append(z[2] * jnp.sum(w))
        else:
            lever = c[i:] - frames[i, :3, 3]
            # z-component of z x lever, weighted by each body's weight.
            taus.append(jnp.sum(w * (z[0] * lever[:, 1] - z[1] * lever[:, 0])))
    return jnp.stack(taus)


@_batched
def joint_frames(robot: Robot, q):
    """Frames ``T_a_j`` of each joint after its motion, then the tip. (..., n) -> (..., n+1, 4, 4)."""
    return _joint_frames_single(robot, q)


@_batched
def fk(robot: Robot, q):
    """Tip pose ``T_a_e(q)`` in the base frame. (..., n) -> (..., 4, 4)."""
    return _joint_frames_single(robot, q)[-1]


@_batched
def jacobian(robot: Robot, q):
    """Geometric Jacobian of the tip in the base frame, rows (v, w). (..., n) -> (..., 6, n)."""
    return _jacobian_from_frames(robot, _joint_frames_single(robot, q))


@_batched
def gravity_torques(robot: Robot, q):
    """Static gravity torques tau_g(q). (..., n) -> (..., n)."""
    return _gravity_from_frames(robot, _joint_frames_single(robot, q))


@_batched
def fk_jacobian_gravity(robot: Robot, q):
    """(T_a_e, J, tau_g) from one pass over the chain; what the tables need per configuration."""
    frames = _joint_frames_single(robot, q)
    return frames[-1], _jacobian_from_frames(robot, frames), _gravity_from_frames(robot, frames)


def clamp_to_limits(robot: Robot, q):
    """q clipped to the joint limits (continuous joints, with infinite limits, are left as
    they are). (..., n) -> (..., n)."""
    q = jnp.asarray(check_q(robot, q, "clamp_to_limits"))
    return jnp.clip(q, jnp.asarray(robot.q_min, q.dtype), jnp.asarray(robot.q_max, q.dtype))
