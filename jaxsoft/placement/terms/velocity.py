"""Velocity transmission along the path (beyond the thesis's objective).

How fast can the object move? At a joint-speed limit (unit 2-norm of the joint speeds)
an arm's tip moves along a unit direction u at most at ``1 / sqrt(u^T (J_v J_v^T)^-1 u)``
[m/s per rad/s], J_v the position rows of its Jacobian (the velocity transmission ratio
along u; its smallest value over all u is J_v's smallest singular value). Here u is each
arm's tip direction along the path at each pose (central differences of its tip targets;
where the tip does not move, e.g. a single pose or a pure rotation, 1 / sqrt(trace M), a
lower bound of the worst direction's value),
turned into the arm's base frame, and J_v that of each bin's configuration of largest
manipulability (the ``velocity_ellipsoid`` channel, :mod:`jaxsoft.placement.channels`).
The term is the smallest value over the poses and arms, times ``weight``: the speed
limit of the whole carry. Coupled: the worst case over the arms.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from jaxsoft.placement.terms.base import DesignTerm


def path_directions(p):
    """Unit tangents (..., K, 3) of point sequences p (..., K, 3) (central differences,
    one-sided at the ends) and whether each is defined (..., K) (the points move)."""
    if p.shape[-2] < 2:
        return jnp.zeros_like(p), jnp.zeros(p.shape[:-1], bool)
    d = jnp.concatenate([p[..., 1:2, :] - p[..., :1, :], 0.5 * (p[..., 2:, :] - p[..., :-2, :]),
                         p[..., -1:, :] - p[..., -2:-1, :]], -2)
    n = jnp.linalg.norm(d, axis=-1)
    ok = n > 1e-9
    return d / jnp.where(ok, n, 1.0)[..., None], ok


def transmission(M6, u):
    """Velocity transmission 1 / sqrt(u^T M u) along unit directions u (..., 3) of the
    ellipsoid entries M6 (..., 6) [m/s per rad/s]."""
    x, y, z = u[..., 0], u[..., 1], u[..., 2]
    q = (M6[..., 0] * x * x + M6[..., 3] * y * y + M6[..., 5] * z * z
         + 2.0 * (M6[..., 1] * x * y + M6[..., 2] * x * z + M6[..., 4] * y * z))
    return jax.lax.rsqrt(jnp.maximum(q, 1e-30))


@dataclass(frozen=True)
class VelocityTransmission(DesignTerm):
    """``weight`` times the worst velocity transmission along the path [m/s per rad/s]."""

    weight: float = 1.0
    kind = "velocity_transmission"
    separable = False
    channels = ("velocity_ellipsoid",)

    def values(self, design):
        M6 = design.at_poses["velocity_ellipsoid"]  # (P, K, A, 6)
        p = design.p_w_e if design.p_w_e.ndim == 4 else design.p_w_e[None]  # (P or 1, A, K, 3)
        u_w, ok = path_directions(p)
        P = design.R_w_a.shape[0]
        u_w = jnp.broadcast_to(u_w, (P,) + u_w.shape[1:])
        u_a = jnp.einsum("paji,pakj->pkai", design.R_w_a, u_w)  # into each arm's base frame: (P, K, A, 3)
        along = transmission(M6, u_a)
        # No direction: the largest eigenvalue of M is at most its trace.
        worst = jnp.sqrt(1.0 / jnp.maximum(M6[..., 0] + M6[..., 3] + M6[..., 5], 1e-30))
        v = jnp.where(jnp.swapaxes(ok, -1, -2), along, worst)
        return self.weight * jnp.min(v, axis=(-2, -1))
