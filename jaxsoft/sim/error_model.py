"""The soft arm's true geometry: the nominal model perturbed, seeded (Sec. 3.2.2).

A soft arm's geometry changes with every deflation and reinflation, so the kinematic
model the controller uses is never the arm's. We draw a *true* arm from the nominal one:
- link lengths: each joint-to-joint offset and the tip offset (not the base placement)
  is stretched along itself by ``N(0, link_length_sigma_m)``;
- joint offsets: the true zero of each joint is rotated about its axis by
  ``N(0, joint_offset_sigma_deg)`` (an angle the link-mounted trackers report wrongly);
- axis tilts: each joint axis is tilted by ``N(0, axis_tilt_sigma_deg)`` about a random
  direction perpendicular to it.
Everything is a pure function of a ``jax.random`` key, batched with ``vmap``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.compile_cache import cached_jit, outside_traces
from jaxsoft.errors import ConfigError
from jaxsoft.geometry import make_transform, so3_exp
from jaxsoft.robot.model import Robot
from jaxsoft.validate import number_fields


@dataclass(frozen=True)
class ModelPerturbation:
    """Standard deviations of the true-vs-nominal differences (defaults: a few cm and degrees)."""

    link_length_sigma_m: float = 0.02
    joint_offset_sigma_deg: float = 2.0
    axis_tilt_sigma_deg: float = 2.0

    def __post_init__(self):
        number_fields(self, "model error", ("link_length_sigma_m", "joint_offset_sigma_deg", "axis_tilt_sigma_deg"),
                      lo=0)

    @property
    def is_zero(self) -> bool:
        return self.link_length_sigma_m == 0 and self.joint_offset_sigma_deg == 0 and self.axis_tilt_sigma_deg == 0

    @classmethod
    def parse(cls, text: str) -> "ModelPerturbation":
        """From ``"length_m,offset_deg,tilt_deg"`` or ``"key=value,..."`` (CLI), or ``"0"``/``"none"``."""
        text = text.strip()
        if text.lower() in ("0", "none", "zero"):
            return cls(0.0, 0.0, 0.0)
        keys = {"length": "link_length_sigma_m", "offset": "joint_offset_sigma_deg", "tilt": "axis_tilt_sigma_deg"}
        parts = [p.strip() for p in text.split(",") if p.strip()]
        try:
            if all("=" in p for p in parts):
                kw = {}
                for p in parts:
                    k, v = (s.strip() for s in p.split("=", 1))
                    if k not in keys:
                        raise ConfigError("--model-error", k, f"unknown; expected one of {', '.join(keys)}")
                    kw[keys[k]] = float(v)
                return cls(**kw)
            if len(parts) == 3:
                return cls(*(float(p) for p in parts))
        except ValueError as exc:
            raise ConfigError("--model-error", text, f"not a number ({exc})") from None
        raise ConfigError("--model-error", text,
                          "expected 'LENGTH_M,OFFSET_DEG,TILT_DEG', 'length=..,offset=..,tilt=..' or 'none'")


def _tilt(axis, angle, u):
    """``axis`` (3,) rotated by ``angle`` about a direction perpendicular to it, picked by ``u`` (3,)."""
    d = jnp.cross(axis, u)
    d = d / jnp.maximum(jnp.linalg.norm(d), 1e-9)
    return so3_exp(d * angle) @ axis


def _stretch(p, d):
    """Offset ``p`` (3,) lengthened by ``d`` along itself; a zero offset (coincident joints) stays zero."""
    length = jnp.linalg.norm(p)
    return jnp.where(length > 1e-9, p * (1.0 + d / jnp.maximum(length, 1e-9)), p)


def perturb_robot(robot: Robot, error: ModelPerturbation, key) -> Robot:
    """A true arm drawn around ``robot`` (same topology, limits and mass model).

    One robot per key; ``jax.vmap(perturb_robot, (None, None, 0))`` over a (B, 2) stack of
    keys gives a batch (a Robot whose leaves carry a leading axis of B).

    Called outside a trace, one compiled program (stored across processes,
    :func:`jaxsoft.compile_cache.cached_jit`) and NumPy leaves: the simulator reads them
    on the host, where JAX arrays cost a dispatch per element read.
    """
    true = _perturb_jit(robot, error, key)
    if outside_traces():
        return jax.tree_util.tree_map(np.asarray, true)
    return true


def _perturb(robot: Robot, error: ModelPerturbation, key) -> Robot:
    """:func:`perturb_robot`'s program."""
    n = robot.n_joints
    dtype = jnp.asarray(robot.T_prev_joint).dtype
    T_prev = jnp.asarray(robot.T_prev_joint, dtype)
    axis = jnp.asarray(robot.axis, dtype)
    T_tip = jnp.asarray(robot.T_last_tip, dtype)
    k_len, k_off, k_tilt, k_dir = jax.random.split(key, 4)
    d_len = error.link_length_sigma_m * jax.random.normal(k_len, (n + 1,), dtype)
    d_off = np.deg2rad(error.joint_offset_sigma_deg) * jax.random.normal(k_off, (n,), dtype)
    d_tilt = np.deg2rad(error.axis_tilt_sigma_deg) * jax.random.normal(k_tilt, (n,), dtype)
    dirs = jax.random.normal(k_dir, (n, 3), dtype)

    # A zero offset rotates joint i's frame (and so all that follows) about its own axis:
    # the same as the arm reporting q while standing at q + d_off.
    R_prev = T_prev[:, :3, :3] @ so3_exp(axis * d_off[:, None])
    p_prev = jnp.concatenate([T_prev[:1, :3, 3], jax.vmap(_stretch)(T_prev[1:, :3, 3], d_len[1:n])], 0)
    true_axis = jax.vmap(_tilt)(axis, d_tilt, dirs)
    T_tip_true = make_transform(T_tip[:3, :3], _stretch(T_tip[:3, 3], d_len[n]))
    return robot.replace(T_prev_joint=make_transform(R_prev, p_prev), axis=true_axis, T_last_tip=T_tip_true)


_perturb_jit = cached_jit(_perturb, static_argnames=("error",))


@functools.partial(jax.jit, static_argnums=(1, 3))
def perturb_robots(robot: Robot, error: ModelPerturbation, key, n_arms: int) -> Robot:
    """``n_arms`` true arms from one key: a Robot with leaves of leading shape (n_arms,)."""
    return jax.vmap(perturb_robot, (None, None, 0))(robot, error, jax.random.split(key, n_arms))
