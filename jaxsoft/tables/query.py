"""Pose -> bin arithmetic, orientation neighbours (Fig. 4.5) and table look-ups; all jit-friendly.

The same :func:`bin_index` serves the build and the queries, so a pose is binned by
exactly one rule. Position bins are half-open ``[lower + i d, lower + (i+1) d)`` (the last one closed);
orientation bins cover the canonical rotation vector (``geometry.canonical_rotvec``:
components wrapped to [-pi, pi), axis sign fixed at theta = pi) in steps of ``d_rot``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.geometry import canonical_rotvec, so3_log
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


def _axis_bin(v, lo: float, hi: float, d: float, n: int):
    """Bin of coordinate v on n bins of size d from lo to hi; (clipped index, inside).

    Bins are half-open except the last, which includes ``hi``: Kaa's straight arm reaches
    exactly x = 2.0 m, the upper bound of Table 4.1, and belongs in the table.
    """
    i = jnp.floor((v - lo) / d).astype(jnp.int32)
    return jnp.clip(i, 0, n - 1), (v >= lo) & (v <= hi)


def bin_index(spec: TableSpec, p, r):
    """Bins of positions p (..., 3) [m] and canonical rotation vectors r (..., 3) [rad].

    Returns (idx (..., 6) int32 with position indices clipped into the grid, flat (...)
    int32, inside (...) bool). Orientation indices are clipped to [0, nr) so a component
    that rounds to +pi lands in the last bin.
    """
    nx, ny, nz, nr, _, _ = spec.shape
    ns = (nx, ny, nz)
    idx, inside = [], jnp.ones(p.shape[:-1], bool)
    for k in range(3):
        i, ok = _axis_bin(p[..., k], spec.lower[k], spec.upper[k], spec.d_xyz[k], ns[k])
        idx.append(i)
        inside = inside & ok
    for k in range(3):
        i = jnp.floor((r[..., k] + math.pi) / spec.d_rot).astype(jnp.int32)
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


def pose_rotvec(R):
    """The canonical rotation vector the tables bin on. (..., 3, 3) -> (..., 3)."""
    return canonical_rotvec(so3_log(R))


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
