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
    idx, inside = bin_components(spec, [p[..., k] for k in range(3)], [r[..., k] for k in range(3)])
    idx = jnp.stack(idx, -1)
    return idx, flat_index(spec, idx), inside


def bin_components(spec: TableSpec, p, r):
    """:func:`bin_index` on separate component arrays (structure of arrays, for the build).

    p, r: lists of 3 arrays (...). Returns (list of 6 int32 index arrays, inside (...)).
    """
    nx, ny, nz, nr, _, _ = spec.shape
    ns = (nx, ny, nz)
    idx, inside = [], None
    for k in range(3):
        i = jnp.floor((p[k] - spec.lower[k]) * (1.0 / spec.d_xyz[k]) + 0.5).astype(jnp.int32)
        ok = (i >= 0) & (i < ns[k])
        inside = ok if inside is None else inside & ok
        idx.append(jnp.clip(i, 0, ns[k] - 1))
    for k in range(3):
        i = jnp.floor((r[k] + math.pi) * (1.0 / spec.d_rot) + 0.5).astype(jnp.int32)
        i = jnp.where(i >= nr, i - nr, i)
        idx.append(jnp.clip(i, 0, nr - 1))
    return idx, inside


def flat_of_components(spec: TableSpec, idx):
    """C-order flat index of a list of 6 index arrays. -> (...) int32."""
    flat = idx[0]
    for k in range(1, 6):
        flat = flat * spec.shape[k] + idx[k]
    return flat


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


def _atan_unit(t):
    """atan(t) for t in [0, 1], float32-accurate (Cephes atanf: one reduction at tan(pi/8),
    then a degree-9 odd polynomial). XLA's atan2 took about 40 % of the build kernel."""
    big = t > 0.41421356237309503
    x = jnp.where(big, (t - 1.0) / (t + 1.0), t)
    z = x * x
    y = (((8.05374449538e-2 * z - 1.38776856032e-1) * z + 1.99777106478e-1) * z - 3.33329491539e-1) * z * x + x
    return jnp.where(big, y + 0.7853981633974483, y)


def rotvec_components(qw, qx, qy, qz, tol: float = 1e-6):
    """Canonical rotation vector of quaternions given as four arrays (either sign).

    The value of ``geometry.canonical_rotvec(quat_log(q))`` before the wrap (components
    stay in [-pi, pi]; :func:`bin_index` wraps +pi onto -pi): theta = 2 atan2(|v|, |w|),
    r = theta v / |v|, and at theta = pi, where r and -r are one rotation, the sign that
    makes the largest component positive. Returns [rx, ry, rz].
    """
    s = jnp.where(qw < 0, -1.0, 1.0).astype(qw.dtype)
    w = qw * s
    v = [qx * s, qy * s, qz * s]
    n2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
    small = n2 < 1e-12
    n = jnp.sqrt(jnp.where(small, 1.0, n2))
    swap = n > w  # atan2(n, w) for n, w >= 0 through atan of a ratio in [0, 1]
    half = _atan_unit(jnp.where(swap, w, n) / jnp.where(swap, n, jnp.maximum(w, 1e-30)))
    half = jnp.where(swap, 0.5 * math.pi - half, half)
    w_safe = jnp.where(small, w, 1.0)
    scale = jnp.where(small, 2.0 / w_safe, 2.0 * half / n)
    a = [jnp.abs(c) for c in v]
    lead = jnp.where((a[0] >= a[1]) & (a[0] >= a[2]), v[0], jnp.where(a[1] >= a[2], v[1], v[2]))
    flip = (~small) & (2.0 * half > math.pi - tol) & (lead < 0)
    scale = jnp.where(flip, -scale, scale)
    return [c * scale for c in v]


def quat_rotvec(q, tol: float = 1e-6):
    """Canonical rotation vector of quaternions (w, x, y, z), either sign. (..., 4) -> (..., 3).

    See :func:`rotvec_components`; the build runs the same function on a quaternion
    product, so a pose is binned by one rule whether it comes from a query or a build.
    """
    return jnp.stack(rotvec_components(q[..., 0], q[..., 1], q[..., 2], q[..., 3], tol), -1)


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
