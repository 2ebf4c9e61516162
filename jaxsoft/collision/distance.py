"""Signed distances between collision shapes, batched (any leading shape, broadcast).

A positive value is the clearance [m]; a negative one the penetration depth (for two
capsules: how far their cores would have to separate). All are jittable and
differentiable almost everywhere (gradients by the envelope theorem: the closest points
are found without gradients, the distance is then evaluated at them).

- capsule - capsule: the closest points of two segments (Ericson, *Real-Time Collision
  Detection*, Sec. 5.1.9, with the clamping done as ``where`` s), minus both radii.
- capsule - box: the box's signed distance function is convex (for any convex solid), so
  along the capsule's segment it is a convex function of the segment parameter; a golden
  section search (fixed number of steps, no data-dependent loop) finds its minimum to
  ~1e-9 of the segment length; minus the radius.
- capsule - half-space: the lower end's signed height over the plane, minus the radius.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxsoft.collision.shapes import Boxes, Capsules, HalfSpaces

_EPS = 1e-12
_GOLDEN_STEPS = 44  # 0.618**44 ~ 6e-10 of the segment length
_INV_PHI = 0.6180339887498949


def _dot(u, v):
    return jnp.sum(u * v, axis=-1)


def _safe_norm(v):
    sq = _dot(v, v)
    pos = sq > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)


def segment_closest_params(p1, q1, p2, q2):
    """Parameters (s, t) in [0, 1] of the closest points p1 + s (q1 - p1) and
    p2 + t (q2 - p2) of two segments. (..., 3) each -> ((...), (...))."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e, f = _dot(d1, d1), _dot(d2, d2), _dot(d2, r)
    c, b = _dot(d1, r), _dot(d1, d2)
    a_ok, e_ok = a > _EPS, e > _EPS
    a_s, e_s = jnp.where(a_ok, a, 1.0), jnp.where(e_ok, e, 1.0)
    denom = a * e - b * b
    general = denom > 1e-9 * a * e  # not (nearly) parallel: the unclamped optimum first
    s = jnp.where(general, jnp.clip((b * f - c * e) / jnp.where(general, denom, 1.0), 0.0, 1.0), 0.0)
    t = (b * s + f) / e_s
    # t outside [0, 1]: clamp it and take s optimal for the clamped t.
    s = jnp.where(t < 0.0, jnp.clip(-c / a_s, 0.0, 1.0), jnp.where(t > 1.0, jnp.clip((b - c) / a_s, 0.0, 1.0), s))
    t = jnp.clip(t, 0.0, 1.0)
    # Degenerate segments (points).
    s = jnp.where(a_ok, s, 0.0)
    t = jnp.where(e_ok, jnp.where(a_ok, t, jnp.clip(f / e_s, 0.0, 1.0)), 0.0)
    s = jnp.where(a_ok & ~e_ok, jnp.clip(-c / a_s, 0.0, 1.0), s)
    return s, t


def segment_distance(p1, q1, p2, q2):
    """Distance between two segments [m]. (..., 3) each -> (...)."""
    s, t = jax.lax.stop_gradient(segment_closest_params(p1, q1, p2, q2))
    return _safe_norm(p1 + s[..., None] * (q1 - p1) - p2 - t[..., None] * (q2 - p2))


def capsule_capsule(c1: Capsules, c2: Capsules):
    """Signed distance between capsules (broadcast). -> (...)."""
    return segment_distance(c1.a, c1.b, c2.a, c2.b) - c1.radius - c2.radius


def box_sdf(x, half):
    """Signed distance of points x (..., 3) in a box's frame to the box of half sizes (..., 3)."""
    q = jnp.abs(x) - half
    return _safe_norm(jnp.maximum(q, 0.0)) + jnp.minimum(jnp.max(q, axis=-1), 0.0)


def _in_box_frame(T_w_b, x):
    R, p = T_w_b[..., :3, :3], T_w_b[..., :3, 3]
    return jnp.einsum("...ji,...j->...i", R, x - p)


def capsule_box(c: Capsules, box: Boxes):
    """Signed distance between capsules and oriented boxes (broadcast). -> (...)."""
    a, b = jnp.broadcast_arrays(_in_box_frame(box.T_w_b, c.a), _in_box_frame(box.T_w_b, c.b))
    half = jnp.broadcast_to(box.half, a.shape)
    ag, bg, hg = (jax.lax.stop_gradient(x) for x in (a, b, half))

    def f(t):  # the box's signed distance along the segment (convex in t)
        return box_sdf(ag + t[..., None] * (bg - ag), hg)

    def step(lh, _):
        lo, hi = lh
        m1, m2 = hi - _INV_PHI * (hi - lo), lo + _INV_PHI * (hi - lo)
        left = f(m1) <= f(m2)  # the minimum of a convex function lies in [lo, m2] then
        return (jnp.where(left, lo, m1), jnp.where(left, m2, hi)), None

    lo = jnp.zeros(a.shape[:-1], a.dtype)
    (lo, hi), _ = jax.lax.scan(step, (lo, jnp.ones_like(lo)), None, length=_GOLDEN_STEPS)
    t = 0.5 * (lo + hi)
    # The interval misses an end by ~1e-9: compare with the ends themselves.
    f0, f1, ft = f(jnp.zeros_like(t)), f(jnp.ones_like(t)), f(t)
    t = jnp.where((f1 < ft) & (f1 <= f0), 1.0, jnp.where(f0 < ft, 0.0, t))
    return box_sdf(a + t[..., None] * (b - a), half) - c.radius


def capsule_halfspace(c: Capsules, h: HalfSpaces):
    """Signed distance between capsules and half-spaces (broadcast). -> (...)."""
    da = _dot(c.a, h.normal) - h.offset
    db = _dot(c.b, h.normal) - h.offset
    return jnp.minimum(da, db) - c.radius


def point_box(x, box: Boxes):
    """Signed distance of points x (..., 3) (world) to boxes. -> (...)."""
    return box_sdf(_in_box_frame(box.T_w_b, x), box.half)
