"""Thesis Algorithm 5 as a bin term: the built-in placement objective term.

Each object pose k and arm i has a desired tip pose in the arm's base frame (Eq. 4.6);
its bin in the arm's workspace table scores:

- outside the table's Cartesian bounds: the penalty (default -100);
- the bin is reached and holds the load: its (scaled) manipulability;
- else the first ring of orientation neighbours (Fig. 4.5: 6 face, 12 edge, 8 corner)
  with a bin that is reached and holds the load: 3/4, 1/2 or 1/4 times the mean
  manipulability of those bins;
- else the penalty.

"Holds the load" is ``F_max > m g / n_arms``: Algorithm 5 compares F_max [N] with the
object *mass* over the number of arms, which mixes units; we use the weight (each arm
shares it equally). F_max is the payload of the bin's stored configuration (the one of
maximum manipulability, Algorithm 4). A bin that is reached but cannot hold the load
scores the penalty directly (Algorithm 5, lines 11-12 and Procedure 21:
``center_rule="algorithm5"``); ``center_rule="fallthrough"`` treats it like an unreached
bin and tries its neighbours. Each arm's manipulabilities are divided by the largest in
its table, so every arm's maximum is 1 and all arms weigh equally; the penalty must then
be <= -10 (an order of magnitude above the largest manipulability).

The neighbour rule and the load check depend only on the bin, the weight and the number
of arms, so they are folded once per task into one score (and one
:class:`~jaxsoft.placement.status.PoseStatus`) per bin.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.placement.status import NEIGHBOURS, PoseStatus
from jaxsoft.placement.terms.base import BinInputs, BinTerm, BinValues
from jaxsoft.tables.spec import TableSpec

RING_FACTORS = (0.75, 0.5, 0.25)  # Algorithm 5: face, edge, corner neighbours (NEIGHBOURS order)


@dataclass(frozen=True)
class Algorithm5(BinTerm):
    """Algorithm 5's score per bin (module docstring). ``w_scale`` defaults to 1 / the
    table's largest manipulability; ``block`` position bins are folded at a time."""

    penalty: float = -100.0
    center_rule: str = "algorithm5"
    w_scale: float | None = None
    block: int = 1024
    kind = "algorithm5"

    def fold(self, table: BinInputs) -> BinValues:
        return algorithm5_bins(table.reached, table.w_max, table.payload_at_w, table.spec,
                               weight_per_arm_n=table.weight_per_arm_n, penalty=self.penalty,
                               center_rule=self.center_rule, w_scale=self.w_scale, block=self.block)


def algorithm5_bins(reached, w_max, payload_at_w, spec: TableSpec, *, weight_per_arm_n: float,
                    penalty: float = -100.0, center_rule: str = "algorithm5", w_scale: float | None = None,
                    block: int = 1024) -> BinValues:
    """Algorithm 5's per-bin decisions as one score and status per bin.

    reached (spec.size,) bool, w_max and payload_at_w (spec.size,) float: a table's
    arrays. ``w_scale`` defaults to 1 / max(w_max over reached bins). Only position bins
    with some reached orientation are folded (the others score the penalty throughout),
    ``block`` of them at a time to bound memory.
    """
    nr = spec.n_rot
    n_pos = int(np.prod(spec.n_pos))
    reached = np.asarray(reached, bool).reshape(n_pos, nr, nr, nr)
    w = np.asarray(w_max, np.float32).reshape(n_pos, nr, nr, nr)
    f = np.asarray(payload_at_w, np.float32).reshape(n_pos, nr, nr, nr)
    if w_scale is None:
        w_top = float(w[reached].max()) if reached.any() else 0.0
        w_scale = 1.0 / w_top if w_top > 0 else 1.0
    score = np.full((n_pos, nr, nr, nr), np.float32(penalty), np.float32)
    status = np.full((n_pos, nr, nr, nr), PoseStatus.PENALTY, np.int8)
    rows = np.flatnonzero(reached.reshape(n_pos, -1).any(axis=1))
    block = max(1, min(block, len(rows)))
    for s in range(0, len(rows), block):
        r = rows[s:s + block]
        pad = block - len(r)  # pad the last block so one compiled shape serves all
        rp = np.concatenate([r, np.full(pad, r[0])]) if pad else r
        v, st = _fold_block(jnp.asarray(reached[rp]), jnp.asarray(w[rp] * np.float32(w_scale)),
                            jnp.asarray(f[rp]), jnp.float32(weight_per_arm_n), jnp.float32(penalty),
                            center_rule)
        score[r], status[r] = np.asarray(v)[:len(r)], np.asarray(st)[:len(r)]
    return BinValues(score.reshape(-1), status.reshape(-1), float(w_scale))


def _ring_sums(a):
    """Sums of ``a`` (..., nr, nr, nr) over the face, edge and corner orientation
    neighbours of every bin (Fig. 4.5), each component wrapping at +-pi (index mod nr).

    Separable: with S_j a = a[j + 1] + a[j - 1] along axis j, the 26 offsets of the 3x3x3
    cube split by how many axes they move along: face = (S_x + S_y + S_z) a, edge =
    (S_x S_y + S_x S_z + S_y S_z) a, corner = S_x S_y S_z a. On an array padded once by
    wrapping (so every shift is a static slice, which XLA fuses; rolls were 5x slower) this
    is exactly the sum over the offsets modulo nr, duplicates included when nr < 3.
    """
    lead = a.ndim - 3
    p = jnp.pad(a, [(0, 0)] * lead + [(1, 1)] * 3, mode="wrap")

    def sl(x, ax, lo, hi):
        idx = [slice(None)] * x.ndim
        idx[lead + ax] = slice(lo, x.shape[lead + ax] + hi)
        return x[tuple(idx)]

    def s(x, ax):  # shift-sum along one axis; that axis loses its padding
        return sl(x, ax, 2, 0) + sl(x, ax, 0, -2)

    def core(x, axes):  # drop the padding of the given axes
        for ax in axes:
            x = sl(x, ax, 1, -1)
        return x

    sx, sy, sz = s(p, 0), s(p, 1), s(p, 2)
    face = core(sx, (1, 2)) + core(sy, (0, 2)) + core(sz, (0, 1))
    sxy = s(sx, 1)
    edge = core(sxy, (2,)) + core(s(sx, 2), (1,)) + core(s(sy, 2), (0,))
    return face, edge, s(sxy, 2)


@partial(jax.jit, static_argnames=("center_rule",))
def _fold_block(reached, w, payload, weight, penalty, center_rule):
    """Fold a block of position bins (b, nr, nr, nr) into per-bin scores and statuses."""
    ok = reached & (payload > weight)
    both = jnp.stack([jnp.where(ok, w, 0.0), ok.astype(jnp.float32)])  # manipulability sums, counts
    rings = _ring_sums(both)
    value = jnp.full(w.shape, penalty, jnp.float32)
    status = jnp.full(w.shape, PoseStatus.PENALTY, jnp.int8)
    # Rings from the outermost in, so an inner ring with a qualifying bin overrides.
    for (sw, cnt), factor, st in reversed(list(zip(rings, RING_FACTORS, NEIGHBOURS))):
        has = cnt > 0
        value = jnp.where(has, factor * sw / jnp.where(has, cnt, 1.0), value)
        status = jnp.where(has, jnp.int8(st), status)
    value = jnp.where(ok, w, value)
    status = jnp.where(ok, jnp.int8(PoseStatus.DIRECT), status)
    if center_rule == "algorithm5":
        weak = reached & ~ok
        value = jnp.where(weak, penalty, value)
        status = jnp.where(weak, jnp.int8(PoseStatus.PENALTY), status)
    return value, status
