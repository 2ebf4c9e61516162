"""The multi-arm placement objective (thesis Algorithm 5, Eq. 4.6), for whole populations.

For every design (the base poses ``T_w_a`` of all arms), object pose k and arm i the
desired tip pose in the arm's base frame is ``T_a_e = inv(T_w_a) T_w_o[k] T_o_e[i]``
(Eq. 4.6); its bin in the arm's workspace table decides the score:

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

Speed: the neighbour rule and the load check depend only on the bin, the weight and the
number of arms, so :func:`fold_bin_scores` folds them, once per task, into one dense score
per bin; the inner loop is then one gather per pose and arm. Rotations are binned once per
distinct object orientation (one for a workspace grid or a translation-only path).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.geometry import euler_xzx_to_matrix
from jaxsoft.kinematics import GRAVITY
from jaxsoft.placement.status import NEIGHBOURS, PoseStatus
from jaxsoft.tables.query import bin_index, flat_index, pose_rotvec
from jaxsoft.tables.spec import TableSpec

RING_FACTORS = (0.75, 0.5, 0.25)  # Algorithm 5: face, edge, corner neighbours (NEIGHBOURS order)


@dataclass(frozen=True)
class FoldedTable:
    """One arm's table folded for a task: ``score`` (spec.size,) float32 per-bin score
    (scaled manipulability, neighbour-ring value or the penalty) and ``status`` (spec.size,)
    int8 (a :class:`PoseStatus` value, never OUTSIDE). ``w_scale`` is the factor applied
    to the table's manipulabilities (1 / its maximum)."""

    score: np.ndarray
    status: np.ndarray
    spec: TableSpec
    w_scale: float
    weight_per_arm_n: float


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


def fold_bin_scores(reached, w_max, payload_at_w, spec: TableSpec, *, weight_per_arm_n: float,
                    penalty: float = -100.0, center_rule: str = "algorithm5", w_scale: float | None = None,
                    block: int = 1024) -> FoldedTable:
    """Fold Algorithm 5's per-bin decisions into one score per bin (done once per task).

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
    return FoldedTable(score.reshape(-1), status.reshape(-1), spec, float(w_scale), float(weight_per_arm_n))


# ------------------------------------------------------------------------ the objective

@dataclass(frozen=True)
class PlacementObjective:
    """Everything the jitted objective needs, as a pytree (arrays are leaves, passed to
    jit as arguments so a new task never embeds its tables as constants).

    Leaves:
        scores: tuple of (size_t,) float32 folded tables (arms with the same robot,
            limits and spec share one).
        R_w_e: (A, U, 3, 3) desired tip rotations in the world for the U distinct object
            orientations; p_w_e: (A, K, 3) desired tip positions.
        rot_of_pose: (K,) int32, which of the U orientations pose k has.
        fixed: (A*6,) values of the base variables (x, y, z, a, b, c per arm, SI);
        src: (A*6,) int32, for a free variable its index in the design vector (else 0).
        penalty: () float32.
    Static: specs (A TableSpecs), table_of_arm (A,), free (A*6,) bools, chunk (designs
    scored per step of the chunked loop).
    """

    scores: tuple
    R_w_e: jax.Array
    p_w_e: jax.Array
    rot_of_pose: jax.Array
    fixed: jax.Array
    src: jax.Array
    penalty: jax.Array
    specs: tuple = field(metadata=dict(static=True), default=())
    table_of_arm: tuple = field(metadata=dict(static=True), default=())
    free: tuple = field(metadata=dict(static=True), default=())
    chunk: int = field(metadata=dict(static=True), default=256)

    @property
    def n_arms(self) -> int:
        return len(self.specs)

    @property
    def n_poses(self) -> int:
        return int(self.p_w_e.shape[1])

    @property
    def n_free(self) -> int:
        return int(sum(self.free))

    def replace(self, **changes) -> "PlacementObjective":
        return dataclasses.replace(self, **changes)


jax.tree_util.register_dataclass(
    PlacementObjective,
    data_fields=["scores", "R_w_e", "p_w_e", "rot_of_pose", "fixed", "src", "penalty"],
    meta_fields=["specs", "table_of_arm", "free", "chunk"],
)


def unique_rotations(R, tol: float = 1e-9):
    """Group equal rotations: (K, 3, 3) -> (R_unique (U, 3, 3), index (K,) int32)."""
    R = np.asarray(R, np.float64)
    uniq, index = [], np.empty(len(R), np.int32)
    for k, Rk in enumerate(R):
        for u, Ru in enumerate(uniq):
            if np.abs(Ru - Rk).max() <= tol:
                index[k] = u
                break
        else:
            index[k] = len(uniq)
            uniq.append(Rk)
    return np.stack(uniq), index


def make_objective(folded: list[FoldedTable], table_of_arm, T_w_o, T_o_e, fixed, free, *,
                   penalty: float = -100.0, chunk: int | None = None, dtype=jnp.float32) -> PlacementObjective:
    """Assemble a :class:`PlacementObjective`.

    folded: the distinct folded tables; table_of_arm (A,) which one each arm uses;
    T_w_o (K, 4, 4) object poses; T_o_e (A, 4, 4) grasps; fixed (A, 6) base variable
    values (used where not free); free (A, 6) bool.
    """
    T_w_o = np.asarray(T_w_o, np.float64)
    T_o_e = np.asarray(T_o_e, np.float64)
    A, K = T_o_e.shape[0], T_w_o.shape[0]
    R_u, rot_of_pose = unique_rotations(T_w_o[:, :3, :3])
    R_w_e = np.einsum("uij,ajk->auik", R_u, T_o_e[:, :3, :3])
    p_w_e = T_w_o[None, :, :3, 3] + np.einsum("kij,aj->aki", T_w_o[:, :3, :3], T_o_e[:, :3, 3])
    free = np.asarray(free, bool).reshape(-1)
    src = np.zeros(free.size, np.int32)
    src[free] = np.arange(int(free.sum()))
    if chunk is None:
        # ~256k pose evaluations per step of the chunked loop: big enough to amortise the
        # loop, small enough to stay in cache-sized working sets.
        chunk = int(max(8, min(4096, (1 << 18) // max(1, K * A))))
    return PlacementObjective(
        scores=tuple(jnp.asarray(f.score) for f in folded),
        R_w_e=jnp.asarray(R_w_e, dtype), p_w_e=jnp.asarray(p_w_e, dtype),
        rot_of_pose=jnp.asarray(rot_of_pose), fixed=jnp.asarray(np.asarray(fixed, np.float64).reshape(-1), dtype),
        src=jnp.asarray(src), penalty=jnp.asarray(penalty, jnp.float32),
        specs=tuple(f.spec for f in (folded[t] for t in table_of_arm)),
        table_of_arm=tuple(int(t) for t in table_of_arm), free=tuple(bool(b) for b in free), chunk=chunk)


def design_variables(obj: PlacementObjective, x):
    """Full base variables (..., A, 6) (x, y, z, a, b, c) of designs x (..., D)."""
    full = jnp.where(jnp.asarray(obj.free), x[..., obj.src], obj.fixed)
    return full.reshape(x.shape[:-1] + (obj.n_arms, 6))


def design_bases(obj: PlacementObjective, x):
    """Base poses T_w_a (..., A, 4, 4) of designs x (..., D)."""
    from jaxsoft.geometry import make_transform

    v = design_variables(obj, x)
    return make_transform(euler_xzx_to_matrix(v[..., 3:]), v[..., :3])


def pose_bins_of_designs(obj: PlacementObjective, x):
    """Per design, pose and arm: (flat (P, K, A) int32, inside (P, K, A) bool). x (P, D).

    Uses the tables' own ``bin_index`` rule for positions and orientations, but bins each
    distinct orientation once per design (U of them, often 1) rather than once per pose;
    the flat index is linear, so flat = flat(position bins, 0) + flat(0, orientation bins).
    """
    v = design_variables(obj, x)
    R_w_a = euler_xzx_to_matrix(v[..., 3:])  # (P, A, 3, 3)
    U = obj.R_w_e.shape[1]
    flats, insides = [], []
    for i, spec in enumerate(obj.specs):
        R_a = R_w_a[:, i]
        # Eq. 4.6 with T_w_o T_o_e precomputed: p_a_e = R_w_a^T (p_w_e - p_w_a) and
        # R_a_e = R_w_a^T R_w_e. Positions as per-component multiply-adds over (P, K)
        # arrays: 6x faster on CPU than a broadcast-and-reduce or a batched tiny matmul.
        d = [obj.p_w_e[i][None, :, c] - v[:, None, i, c] for c in range(3)]
        p_a_e = jnp.stack([R_a[:, 0, j, None] * d[0] + R_a[:, 1, j, None] * d[1] + R_a[:, 2, j, None] * d[2]
                           for j in range(3)], -1)  # (P, K, 3)
        pos_idx, _, inside = bin_index(spec, p_a_e, jnp.zeros_like(p_a_e))
        zeros = jnp.zeros_like(pos_idx[..., :3])
        pos_flat = flat_index(spec, jnp.concatenate([pos_idx[..., :3], zeros], -1))
        R_a_e = jnp.swapaxes(R_a, -1, -2)[:, None] @ obj.R_w_e[i][None]  # (P, U, 3, 3)
        r = pose_rotvec(R_a_e)
        rot_idx, _, _ = bin_index(spec, jnp.zeros_like(r), r)
        rot_flat = flat_index(spec, jnp.concatenate([jnp.zeros_like(rot_idx[..., :3]), rot_idx[..., 3:]], -1))
        rot_flat = rot_flat if U == 1 else rot_flat[:, obj.rot_of_pose]  # (P, 1) broadcasts, or (P, K)
        flats.append(pos_flat + rot_flat)
        insides.append(inside)
    return jnp.stack(flats, -1), jnp.stack(insides, -1)


def pose_values(obj: PlacementObjective, x):
    """Per design, pose and arm the Algorithm 5 score term (P, K, A) float32. x (P, D)."""
    flat, inside = pose_bins_of_designs(obj, x)
    vals = [jnp.where(inside[..., i], obj.scores[t][flat[..., i]], obj.penalty)
            for i, t in enumerate(obj.table_of_arm)]
    return jnp.stack(vals, -1)


def score_designs(obj: PlacementObjective, x):
    """Algorithm 5 total score (P,) of designs x (P, D) (no chunking)."""
    return pose_values(obj, x).sum(axis=(-2, -1))


def score_population(obj: PlacementObjective, x):
    """Scores (P,) of a population x (P, D), in chunks of ``obj.chunk`` designs (bounded
    memory), and ``ok`` (K, A) int32: 1 where some design reached pose k with arm i
    (not penalised). This is the GA's scoring function; vmapped via batching, jittable."""
    P, D = x.shape
    b = min(obj.chunk, P)
    n = -(-P // b)
    pad = n * b - P
    xs = jnp.concatenate([x, jnp.broadcast_to(x[:1], (pad, D))]) if pad else x
    xs = xs.reshape(n, b, D)
    valid = (jnp.arange(n * b) < P).reshape(n, b)

    def step(ok, args):
        xc, vc = args
        vals = pose_values(obj, xc)  # (b, K, A)
        good = (vals >= 0) & vc[:, None, None]
        return ok | jnp.any(good, axis=0), vals.sum(axis=(-2, -1))

    ok0 = jnp.zeros((obj.n_poses, obj.n_arms), bool)
    ok, scores = jax.lax.scan(step, ok0, (xs, valid))
    return scores.reshape(-1)[:P], ok.astype(jnp.int32)


def weight_per_arm(object_mass_kg: float, n_arms: int) -> float:
    """The load each arm must hold [N]: m g / n_arms (the thesis writes m / n_arms)."""
    return float(object_mass_kg) * GRAVITY / n_arms
