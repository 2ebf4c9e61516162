"""The multi-arm placement objective (thesis Algorithm 5, Eq. 4.6), for whole populations.

For every design (the base poses ``T_w_a`` of all arms), object pose k and arm i the
desired tip pose in the arm's base frame is ``T_a_e = inv(T_w_a) T_w_o[k] T_o_e[i]``
(Eq. 4.6); its bin in the arm's workspace table gives the pose's score term. The score
of a design is the sum of its objective terms (:mod:`jaxsoft.placement.terms`): the
per-bin terms (Algorithm 5, :mod:`~jaxsoft.placement.terms.algorithm5`, and any others)
summed over poses and arms, plus the per-design terms.

Speed: the per-bin terms depend only on the bin, the weight and the number of arms, so
:func:`fold_bin_scores` folds them, once per task, into one dense score per bin; the inner
loop is then one gather per pose and arm. Rotations are binned once per distinct object
orientation (one for a workspace grid or a translation-only path). With no design terms
(the thesis's objective) nothing else is evaluated.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.compile_cache import device_arrays
from jaxsoft.geometry import euler_xzx_to_matrix
from jaxsoft.kinematics import GRAVITY
from jaxsoft.placement.terms.algorithm5 import Algorithm5
from jaxsoft.placement.terms.base import BinInputs, BinTerm, Design, DesignTerm
from jaxsoft.robot.model import register_dataclass
from jaxsoft.tables.query import bin_index, flat_index, pose_rotvec
from jaxsoft.tables.spec import TableSpec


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


def fold_bin_scores(reached, w_max, payload_at_w, spec: TableSpec, *, weight_per_arm_n: float,
                    penalty: float = -100.0, center_rule: str = "algorithm5", w_scale: float | None = None,
                    block: int = 1024, terms: tuple[BinTerm, ...] = ()) -> FoldedTable:
    """Fold the per-bin terms into one score per bin (done once per task): Algorithm 5
    (:class:`~jaxsoft.placement.terms.algorithm5.Algorithm5` with ``penalty``,
    ``center_rule``, ``w_scale`` and ``block``) plus the values of ``terms``.

    reached (spec.size,) bool, w_max and payload_at_w (spec.size,) float: a table's arrays.
    """
    table = BinInputs(reached, w_max, payload_at_w, spec, float(weight_per_arm_n))
    base = Algorithm5(penalty, center_rule, w_scale, block).fold(table)
    score = base.value
    for term in terms:
        score = score + np.asarray(term.fold(table).value, np.float32)
    return FoldedTable(score, base.status, spec, float(base.w_scale), float(weight_per_arm_n))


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
        grasp_fixed (A*6,), grasp_src (A*6,) int32: the same for the grasp variables
            (dx, dy, dz [m] along and rx, ry, rz [rad] about the object's axes at the
            grasp point, :data:`GRASP_VARS`); p_w_o (K, 3), R_w_o (U, 3, 3) the object
            poses; T_o_e (A, 4, 4) the grasps the variables offset. Used only when some
            grasp variable is free.
        channels: {name: tuple per table of (flat (R,) int32 sorted, values (R, ...))}:
            per-bin data some design terms read at the poses' bins
            (:mod:`jaxsoft.placement.channels`); empty unless a term asks.
    Static: specs (A TableSpecs), table_of_arm (A,), free (A*6,) bools, chunk (designs
    scored per step of the chunked loop), design_terms (the task's
    :class:`~jaxsoft.placement.terms.base.DesignTerm` s, hashable: a change recompiles),
    grasp_free (A*6,) bools (empty: every grasp fixed), channel_fill ((name, value) per
    channel: its value where a bin holds none).

    The design vector x (D,) holds the free base variables (arm by arm, in
    :data:`~jaxsoft.placement.task.BASE_VARS` order), then the free grasp variables
    (arm by arm, in :data:`GRASP_VARS` order).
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
    design_terms: tuple = field(metadata=dict(static=True), default=())
    grasp_fixed: jax.Array | None = None
    grasp_src: jax.Array | None = None
    p_w_o: jax.Array | None = None
    R_w_o: jax.Array | None = None
    T_o_e: jax.Array | None = None
    channels: dict = field(default_factory=dict)
    grasp_free: tuple = field(metadata=dict(static=True), default=())
    channel_fill: tuple = field(metadata=dict(static=True), default=())

    @property
    def grasps_free(self) -> bool:
        return any(self.grasp_free)

    @property
    def n_arms(self) -> int:
        return len(self.specs)

    @property
    def n_poses(self) -> int:
        return int(self.p_w_e.shape[1])

    @property
    def n_free(self) -> int:
        """Free variables in the design vector: bases, then grasps."""
        return int(sum(self.free)) + int(sum(self.grasp_free))

    @property
    def n_free_base(self) -> int:
        return int(sum(self.free))

    def replace(self, **changes) -> "PlacementObjective":
        return dataclasses.replace(self, **changes)


register_dataclass(PlacementObjective)

# Grasp variables in design-vector order: offsets along the object's x, y, z axes [m],
# then rotations about them [rad] (at the grasp point; R = Rz(rz) Ry(ry) Rx(rx) R_o_e).
from jaxsoft.placement.task import GRASP_VARS  # noqa: E402  (defined beside BASE_VARS)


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
                   penalty: float = -100.0, chunk: int | None = None, dtype=jnp.float32,
                   design_terms: tuple[DesignTerm, ...] = (), grasp_fixed=None, grasp_free=None) -> PlacementObjective:
    """Assemble a :class:`PlacementObjective`.

    folded: the distinct folded tables; table_of_arm (A,) which one each arm uses;
    T_w_o (K, 4, 4) object poses; T_o_e (A, 4, 4) grasps; fixed (A, 6) base variable
    values (used where not free); free (A, 6) bool; design_terms: evaluated per design
    and added to the folded tables' score; grasp_fixed (A, 6) grasp variable values
    (:data:`GRASP_VARS`; default 0: the grasps T_o_e as given) and grasp_free (A, 6) bool
    (default none free).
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
    g_fixed = np.zeros((A, 6)) if grasp_fixed is None else np.asarray(grasp_fixed, np.float64)
    g_free = np.zeros((A, 6), bool) if grasp_free is None else np.asarray(grasp_free, bool)
    g_free = g_free.reshape(-1)
    g_src = np.zeros(g_free.size, np.int32)
    g_src[g_free] = int(free.sum()) + np.arange(int(g_free.sum()))  # after the base variables
    if chunk is None:
        # ~256k pose evaluations per step of the chunked loop: big enough to amortise the
        # loop, small enough to stay in cache-sized working sets.
        chunk = int(max(8, min(4096, (1 << 18) // max(1, K * A))))
    dt = np.dtype(dtype)
    # NumPy placed on the device in one go: each jnp.asarray was a small program of its
    # own, lowered and looked up in every process (~30 ms each warm on a 2-core CPU)
    arrays = device_arrays(dict(
        scores=tuple(f.score for f in folded),
        R_w_e=R_w_e.astype(dt), p_w_e=p_w_e.astype(dt), rot_of_pose=np.asarray(rot_of_pose),
        fixed=np.asarray(fixed, np.float64).reshape(-1).astype(dt), src=src, penalty=np.asarray(penalty, np.float32),
        grasp_fixed=g_fixed.reshape(-1).astype(dt), grasp_src=g_src, p_w_o=T_w_o[:, :3, 3].astype(dt),
        R_w_o=np.asarray(R_u).astype(dt), T_o_e=T_o_e.astype(dt)))
    return PlacementObjective(
        **arrays,
        specs=tuple(f.spec for f in (folded[t] for t in table_of_arm)),
        table_of_arm=tuple(int(t) for t in table_of_arm), free=tuple(bool(b) for b in free), chunk=chunk,
        design_terms=tuple(design_terms),
        grasp_free=tuple(bool(b) for b in g_free) if g_free.any() else ())


def design_variables(obj: PlacementObjective, x):
    """Full base variables (..., A, 6) (x, y, z, a, b, c) of designs x (..., D)."""
    full = jnp.where(jnp.asarray(obj.free), x[..., obj.src], obj.fixed)
    return full.reshape(x.shape[:-1] + (obj.n_arms, 6))


def design_bases(obj: PlacementObjective, x):
    """Base poses T_w_a (..., A, 4, 4) of designs x (..., D)."""
    from jaxsoft.geometry import make_transform

    v = design_variables(obj, x)
    return make_transform(euler_xzx_to_matrix(v[..., 3:]), v[..., :3])


def design_grasp_variables(obj: PlacementObjective, x):
    """Full grasp variables (..., A, 6) (dx, dy, dz, rx, ry, rz) of designs x (..., D)."""
    if not obj.grasps_free:
        return jnp.broadcast_to(obj.grasp_fixed.reshape(obj.n_arms, 6), x.shape[:-1] + (obj.n_arms, 6))
    full = jnp.where(jnp.asarray(obj.grasp_free), x[..., obj.grasp_src], obj.grasp_fixed)
    return full.reshape(x.shape[:-1] + (obj.n_arms, 6))


def grasp_offset_rotation(r):
    """Rz(rz) Ry(ry) Rx(rx) of rotations r (..., 3) about the object's x, y, z axes."""
    from jaxsoft.geometry import _rx, _ry, _rz

    return _rz(r[..., 2]) @ _ry(r[..., 1]) @ _rx(r[..., 0])


def design_grasps(obj: PlacementObjective, x):
    """The grasps T_o_e (..., A, 4, 4) of designs x (..., D): the task's grasps offset by
    the grasp variables (positions moved along the object's axes, rotations about the
    object's axes through the grasp point)."""
    from jaxsoft.geometry import make_transform

    g = design_grasp_variables(obj, x)
    R = grasp_offset_rotation(g[..., 3:]) @ obj.T_o_e[:, :3, :3]
    return make_transform(R, obj.T_o_e[:, :3, 3] + g[..., :3])


def tip_targets(obj: PlacementObjective, x):
    """Desired tip positions p_w_e (P', A, K, 3) and orientations R_w_e (P', A, U, 3, 3)
    of designs x (P, D): P' = 1 (the objective's own, for every design) when every grasp
    is fixed, else P."""
    if not obj.grasps_free:
        return obj.p_w_e[None], obj.R_w_e[None]
    T = design_grasps(obj, x)  # (P, A, 4, 4)
    p_w_e = obj.p_w_o[None, None] + jnp.einsum("kij,paj->paki", obj.R_w_o[obj.rot_of_pose], T[..., :3, 3])
    R_w_e = jnp.einsum("uij,pajk->pauik", obj.R_w_o, T[..., :3, :3])
    return p_w_e, R_w_e


def pose_bins_of_designs(obj: PlacementObjective, x):
    """Per design, pose and arm: (flat (P, K, A) int32, inside (P, K, A) bool). x (P, D).

    Uses the tables' own ``bin_index`` rule for positions and orientations, but bins each
    distinct orientation once per design (U of them, often 1) rather than once per pose;
    the flat index is linear, so flat = flat(position bins, 0) + flat(0, orientation bins).
    """
    v = design_variables(obj, x)
    R_w_a = euler_xzx_to_matrix(v[..., 3:])  # (P, A, 3, 3)
    U = obj.R_w_e.shape[1]
    p_w_e, R_w_e = tip_targets(obj, x)  # (1 or P, A, K, 3), (1 or P, A, U, 3, 3)
    flats, insides = [], []
    for i, spec in enumerate(obj.specs):
        R_a = R_w_a[:, i]
        # Eq. 4.6 with T_w_o T_o_e precomputed: p_a_e = R_w_a^T (p_w_e - p_w_a) and
        # R_a_e = R_w_a^T R_w_e. Positions as per-component multiply-adds over (P, K)
        # arrays: 6x faster on CPU than a broadcast-and-reduce or a batched tiny matmul.
        d = [p_w_e[:, i, :, c] - v[:, None, i, c] for c in range(3)]
        p_a_e = jnp.stack([R_a[:, 0, j, None] * d[0] + R_a[:, 1, j, None] * d[1] + R_a[:, 2, j, None] * d[2]
                           for j in range(3)], -1)  # (P, K, 3)
        pos_idx, _, inside = bin_index(spec, p_a_e, jnp.zeros_like(p_a_e))
        zeros = jnp.zeros_like(pos_idx[..., :3])
        pos_flat = flat_index(spec, jnp.concatenate([pos_idx[..., :3], zeros], -1))
        R_a_e = jnp.swapaxes(R_a, -1, -2)[:, None] @ R_w_e[:, i]  # (P, U, 3, 3)
        r = pose_rotvec(R_a_e)
        rot_idx, _, _ = bin_index(spec, jnp.zeros_like(r), r)
        rot_flat = flat_index(spec, jnp.concatenate([jnp.zeros_like(rot_idx[..., :3]), rot_idx[..., 3:]], -1))
        rot_flat = rot_flat if U == 1 else rot_flat[:, obj.rot_of_pose]  # (P, 1) broadcasts, or (P, K)
        flats.append(pos_flat + rot_flat)
        insides.append(inside)
    return jnp.stack(flats, -1), jnp.stack(insides, -1)


def _pose_eval(obj: PlacementObjective, x):
    """(values (P, K, A), flat (P, K, A), inside (P, K, A)) of designs x (P, D)."""
    flat, inside = pose_bins_of_designs(obj, x)
    vals = [jnp.where(inside[..., i], obj.scores[t][flat[..., i]], obj.penalty)
            for i, t in enumerate(obj.table_of_arm)]
    return jnp.stack(vals, -1), flat, inside


def pose_values(obj: PlacementObjective, x):
    """Per design, pose and arm the Algorithm 5 score term (P, K, A) float32. x (P, D)."""
    return _pose_eval(obj, x)[0]


def channels_needed(obj: PlacementObjective) -> tuple[str, ...]:
    """The per-bin channels the objective's design terms read, in first-use order."""
    return tuple(dict.fromkeys(c for t in obj.design_terms for c in getattr(t, "channels", ())))


def channels_at_poses(obj: PlacementObjective, flat, inside, names) -> dict:
    """{name: (P, K, A, ...)} the channels' values in the bins flat (P, K, A) (their fill
    value where a bin holds none or lies outside the table)."""
    fill = dict(obj.channel_fill)
    out = {}
    for name in names:
        cols = []
        for i, t in enumerate(obj.table_of_arm):
            keys, vals = obj.channels[name][t]
            f = flat[..., i]
            j = jnp.clip(jnp.searchsorted(keys, f), 0, keys.shape[0] - 1)
            hit = inside[..., i] & (keys[j] == f)
            hit = hit.reshape(hit.shape + (1,) * (vals.ndim - 1))
            cols.append(jnp.where(hit, vals[j], jnp.asarray(fill[name], vals.dtype)))
        out[name] = jnp.stack(cols, 2)  # (P, K, A, ...)
    return out


def design_inputs(obj: PlacementObjective, x, bins=None) -> Design:
    """What the design terms see of designs x (P, D). ``bins``: (flat, inside) of x's
    poses if already computed (the channels are read there)."""
    v = design_variables(obj, x)
    if obj.grasps_free:
        p_w_e, R_w_e = tip_targets(obj, x)
    else:
        p_w_e, R_w_e = obj.p_w_e, obj.R_w_e
    names = channels_needed(obj)
    at_poses = {}
    if names:
        flat, inside = pose_bins_of_designs(obj, x) if bins is None else bins
        at_poses = channels_at_poses(obj, flat, inside, names)
    return Design(x, v, euler_xzx_to_matrix(v[..., 3:]), p_w_e, R_w_e, obj.rot_of_pose,
                  design_grasp_variables(obj, x), at_poses)


def design_term_columns(obj: PlacementObjective, x, bins=None) -> tuple:
    """The values of each design term (in ``obj.design_terms`` order) of designs x (P, D):
    (P, A) for a separable term, (P,) for the others."""
    d = design_inputs(obj, x, bins)
    return tuple(jnp.asarray(term.values(d), jnp.float32) for term in obj.design_terms)


def design_term_values(obj: PlacementObjective, x, bins=None):
    """The design terms of designs x (P, D), summed by kind: (per arm (P, A) of the
    separable terms, per design (P,) of the others)."""
    per_arm = jnp.zeros(x.shape[:-1] + (obj.n_arms,), jnp.float32)
    coupled = jnp.zeros(x.shape[:-1], jnp.float32)
    for term, v in zip(obj.design_terms, design_term_columns(obj, x, bins)):
        if term.separable:
            per_arm = per_arm + v
        else:
            coupled = coupled + v
    return per_arm, coupled


def _add_design_terms(obj: PlacementObjective, x, scores, bins=None):
    if not obj.design_terms:  # the thesis's objective: nothing to add (same program as before)
        return scores
    per_arm, coupled = design_term_values(obj, x, bins)
    return scores + per_arm.sum(-1) + coupled


def score_designs(obj: PlacementObjective, x):
    """Total score (P,) of designs x (P, D) (no chunking): the folded per-bin terms over
    poses and arms plus the design terms."""
    vals, flat, inside = _pose_eval(obj, x)
    return _add_design_terms(obj, x, vals.sum(axis=(-2, -1)), (flat, inside))


def arm_scores(obj: PlacementObjective, x, arm: int):
    """The part of the score that arm ``arm``'s base changes, (P,), and the number of its
    penalised poses (P,), for designs x (P, D): its pose values and separable design
    terms, plus the whole of every coupled design term (moving one arm changes those)."""
    vals, flat, inside = _pose_eval(obj, x)
    v = vals[..., arm]
    score = v.sum(-1)
    if obj.design_terms:
        per_arm, coupled = design_term_values(obj, x, (flat, inside))
        score = score + per_arm[..., arm] + coupled
    return score, (v < 0).sum(-1)


def population_chunks(x, chunk: int):
    """x (P, D) as (n, b, D) chunks of b = min(chunk, P) designs, the last padded with
    copies of the first design, and ``valid`` (n, b) bool marking the real ones."""
    P, D = x.shape
    b = min(chunk, P)
    n = -(-P // b)
    pad = n * b - P
    xs = jnp.concatenate([x, jnp.broadcast_to(x[:1], (pad, D))]) if pad else x
    return xs.reshape(n, b, D), (jnp.arange(n * b) < P).reshape(n, b)


def scan_population(obj: PlacementObjective, x, values):
    """``values(xc, vals, pose) -> (b, ...)`` of each chunk xc (b, D) of ``obj.chunk``
    designs of the population x (P, D) (bounded memory), given the chunk's per-pose values
    vals (b, K, A) and ``pose`` (its tables' flat bins and inside flags, for the design
    terms): the values (P, ...) and ``ok`` (K, A) int32, 1 where some design reached pose
    k with arm i (not penalised). Jittable."""
    P = x.shape[0]
    xs, valid = population_chunks(x, obj.chunk)

    def step(ok, args):
        xc, vc = args
        vals, flat, inside = _pose_eval(obj, xc)  # (b, K, A) each
        good = (vals >= 0) & vc[:, None, None]
        return ok | jnp.any(good, axis=0), values(xc, vals, (flat, inside))

    ok0 = jnp.zeros((obj.n_poses, obj.n_arms), bool)
    ok, out = jax.lax.scan(step, ok0, (xs, valid))
    return out.reshape((-1,) + out.shape[2:])[:P], ok.astype(jnp.int32)


def score_population(obj: PlacementObjective, x):
    """Scores (P,) of a population x (P, D), in chunks of ``obj.chunk`` designs (bounded
    memory), and ``ok`` (K, A) int32: 1 where some design reached pose k with arm i
    (not penalised). This is the GA's scoring function; vmapped via batching, jittable."""
    return scan_population(obj, x, lambda xc, vals, pose: _add_design_terms(obj, xc, vals.sum(axis=(-2, -1)), pose))


def weight_per_arm(object_mass_kg: float, n_arms: int) -> float:
    """The load each arm must hold [N]: m g / n_arms (the thesis writes m / n_arms)."""
    return float(object_mass_kg) * GRAVITY / n_arms
