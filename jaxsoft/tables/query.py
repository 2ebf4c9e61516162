"""Pose -> bin arithmetic, orientation neighbours (Fig. 4.5) and table look-ups; all jit-friendly.

The same :func:`bin_index` serves the build and the queries, so a pose is binned by
exactly one rule: bins are centred on ``lower + i d`` (position) and ``-pi + j d_rot``
(each component of the canonical rotation vector, wrapping at +-pi), see :func:`bin_index`.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.geometry import matrix_to_quat
from jaxsoft.tables.spec import TableSpec


class BinQuery(NamedTuple):
    """idx (..., 6) int32 bin indices (position ones clipped into the grid), flat (...)
    int32 C-order index into the table arrays, inside (...) bool: position within bounds."""

    idx: jax.Array
    flat: jax.Array
    inside: jax.Array


class Lookup(NamedTuple):
    """Values of the bins of a batch of poses (all (...)); zero / False outside the bounds."""

    bins: BinQuery
    reached: jax.Array
    w_max: jax.Array
    payload_at_w: jax.Array
    payload_best: jax.Array
    hits: jax.Array


def bin_index(spec: TableSpec, p, r):
    """Bins of positions p (..., 3) [m] and canonical rotation vectors r (..., 3) [rad].

    Bins are centred on the grid lines: position bin i of an axis holds
    ``[lower + (i - 1/2) d, lower + (i + 1/2) d)`` (i = 0 .. n-1, so the centres run from
    lower to upper), orientation bin j holds components within d_rot/2 of ``-pi + j d_rot``,
    and the bin at -pi also takes +pi (the wrap). This is Algorithm 4's "closest bin"
    (its keys are bin centres), and it puts the identity orientation and grid-aligned
    positions, which joint grids produce exactly, at bin centres rather than on edges.
    Returns (idx (..., 6) int32, position indices clipped into the grid; flat (...) int32;
    inside (...) bool: the position's closest centre is in the grid).
    """
    nx, ny, nz, nr, _, _ = spec.shape
    ns = (nx, ny, nz)
    idx, inside = [], jnp.ones(p.shape[:-1], bool)
    for k in range(3):
        i = jnp.floor((p[..., k] - spec.lower[k]) / spec.d_xyz[k] + 0.5).astype(jnp.int32)
        inside = inside & (i >= 0) & (i < ns[k])
        idx.append(jnp.clip(i, 0, ns[k] - 1))
    for k in range(3):
        i = jnp.floor((r[..., k] + math.pi) / spec.d_rot + 0.5).astype(jnp.int32)
        i = jnp.where(i >= nr, i - nr, i)
        idx.append(jnp.clip(i, 0, nr - 1))
    idx = jnp.stack(idx, -1)
    return idx, flat_index(spec, idx), inside


def flat_index(spec: TableSpec, idx):
    """C-order flat index of 6-D bin indices. (..., 6) int -> (...) int32."""
    idx = jnp.asarray(idx, jnp.int32)
    shape = spec.shape
    flat = idx[..., 0]
    for k in range(1, 6):
        flat = flat * shape[k] + idx[..., k]
    return flat


def unflatten_index(spec: TableSpec, flat):
    """Inverse of :func:`flat_index`. (...) int -> (..., 6) int32."""
    flat = jnp.asarray(flat, jnp.int32)
    out = []
    for n in reversed(spec.shape):
        out.append(flat % n)
        flat = flat // n
    return jnp.stack(out[::-1], -1)


def quat_rotvec(q, tol: float = 1e-6):
    """Canonical rotation vector of a quaternion (w, x, y, z), either sign. (..., 4) -> (..., 3).

    The same value as ``geometry.canonical_rotvec(quat_log(q))`` before the wrap (components
    stay in [-pi, pi]; :func:`bin_index` wraps +pi onto -pi), written so the build can run
    it on a quaternion product without going through a rotation matrix.
    """
    s = jnp.where(q[..., 0] < 0, -1.0, 1.0).astype(q.dtype)
    w = q[..., 0] * s
    v = q[..., 1:] * s[..., None]
    n2 = jnp.sum(v * v, -1)
    small = n2 < 1e-12
    n = jnp.sqrt(jnp.where(small, 1.0, n2))
    theta = 2.0 * jnp.arctan2(n, w)
    w_safe = jnp.where(small, w, 1.0)
    scale = jnp.where(small, 2.0 / w_safe, theta / n)
    r = v * scale[..., None]
    # at theta = pi, r and -r are one rotation: make the largest component positive
    a = jnp.abs(r)
    lead = jnp.where((a[..., 0] >= a[..., 1]) & (a[..., 0] >= a[..., 2]), r[..., 0],
                     jnp.where(a[..., 1] >= a[..., 2], r[..., 1], r[..., 2]))
    flip = (jnp.where(small, 0.0, theta) > jnp.pi - tol) & (lead < 0)
    return jnp.where(flip[..., None], -r, r)


def pose_rotvec(R):
    """The canonical rotation vector the tables bin on. (..., 3, 3) -> (..., 3)."""
    return quat_rotvec(matrix_to_quat(R))


@functools.partial(jax.jit, static_argnums=(0,))
def pose_bins(spec: TableSpec, T_a_e) -> BinQuery:
    """Bins of tip poses in the arm's base frame. T_a_e (..., 4, 4) -> BinQuery."""
    T_a_e = jnp.asarray(T_a_e)
    idx, flat, inside = bin_index(spec, T_a_e[..., :3, 3], pose_rotvec(T_a_e[..., :3, :3]))
    return BinQuery(idx, flat, inside)


def _neighbour_offsets() -> np.ndarray:
    """The 26 orientation offsets of Fig. 4.5: 6 face ("1"), 12 edge ("2"), 8 corner ("3")."""
    offs = [o for o in np.ndindex(3, 3, 3) if o != (1, 1, 1)]
    offs = np.array(offs) - 1
    order = np.argsort(np.abs(offs).sum(1), kind="stable")
    return offs[order].astype(np.int32)


NEIGHBOUR_OFFSETS = _neighbour_offsets()  # (26, 3)
FACE, EDGE, CORNER = slice(0, 6), slice(6, 18), slice(18, 26)


@functools.partial(jax.jit, static_argnums=(0,))
def neighbour_bins(spec: TableSpec, flat=None, *, idx=None):
    """Flat indices (..., 26) of the orientation neighbours of bins, in the same position bin.

    Give the bins as flat indices (...) (or a :class:`BinQuery`), or as ``idx=`` (..., 6).
    Ordered as Fig. 4.5: 6 face, 12 edge, 8 corner neighbours (slices FACE, EDGE, CORNER);
    each orientation component wraps around at +-pi (index modulo nr).
    """
    if isinstance(flat, BinQuery):
        idx = flat.idx
    elif idx is None:
        idx = unflatten_index(spec, flat)
    idx = jnp.asarray(idx, jnp.int32)
    nr = spec.n_rot
    rot = (idx[..., None, 3:] + jnp.asarray(NEIGHBOUR_OFFSETS)) % nr  # (..., 26, 3)
    pos = jnp.broadcast_to(idx[..., None, :3], rot.shape)
    return flat_index(spec, jnp.concatenate([pos, rot], -1))


@jax.jit
def lookup(table, T_a_e) -> Lookup:
    """Bins and stored values of tip poses T_a_e (..., 4, 4) in the arm's base frame."""
    q = pose_bins(table.spec, T_a_e)
    ins = q.inside

    def get(a, zero):
        return jnp.where(ins, a[q.flat], zero)

    return Lookup(q, get(table.reached, False), get(table.w_max, 0.0), get(table.payload_at_w, 0.0),
                  get(table.payload_best, 0.0), get(table.hits, 0))


def base_tilt(T_w_a):
    """Angle [rad] between a base's z axis and the world's vertical. (..., 4, 4) -> (...).

    Tables assume gravity along -z of the base (``Table.gravity_base``); their payloads are
    valid only where this tilt is ~0 (yaw-only bases).
    """
    z = jnp.asarray(T_w_a)[..., 2, 2]
    return jnp.arccos(jnp.clip(z, -1.0, 1.0))


def base_is_upright(T_w_a, tol: float = 1e-3):
    """Whether a base keeps its z axis vertical within ``tol`` rad, so table payloads apply."""
    return base_tilt(T_w_a) <= tol
