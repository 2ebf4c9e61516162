"""Build a workspace table: FK, manipulability and payload over a joint grid or samples,
binned with scatter-max (thesis Sec. 4.2.1, Algorithm 4).

Two pipelines fill the same buffers:

- the factorized one (``factorized.py``) for product designs (the joint grid, and the
  "product" sampling mode): prefix features once per prefix, suffix features once per
  suffix, and per configuration only a fused elementwise kernel (bilinear sums, rotation
  vector, bins, payload);
- the direct one, every configuration through ``kinematics.fk_jacobian_gravity`` and
  ``metrics`` (the i.i.d. "random" and "sobol" modes, and the reference the tests and the
  benchmark compare with).

Configurations are processed in fixed-size blocks (static shapes: one compile per robot
and spec, bounded memory however large the grid), and the per-bin buffers are donated to
each jitted scatter so they are updated in place.
"""

from __future__ import annotations

import functools
import math
import sys
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft import kinematics as kin
from jaxsoft.metrics import manipulability, payload
from jaxsoft.robot.model import Robot
from jaxsoft.tables import factorized as fz
from jaxsoft.tables.query import bin_components, bin_index, flat_of_components, pose_rotvec, rotvec_components
from jaxsoft.tables.spec import TableSpec, default_spec
from jaxsoft.tables.table import GRAVITY_BASE, Table, host_zeros

# Samples of the "random" mode are drawn in blocks of this many per jax.random key
# (fold_in(key, block)), so the samples do not depend on the chunk size.
RANDOM_BLOCK = 1 << 16


# ---------------------------------------------------------------------------- scatter
#
# Algorithm 4, line 16 stores a configuration when ``w_current < w_previous``, which
# contradicts its own else-branch ("has a lower manipulability, so don't store"): the
# intent, and our rule, is to keep the MAXIMUM manipulability per bin, together with the
# payload of that same configuration (the largest payload among exact ties, so the result
# does not depend on the order of the configurations).
#
# Both come from ONE scatter-max on a 64-bit key: the float32 bit pattern of w in the high
# word and that of F_max in the low word. For non-negative floats (+inf included) the bit
# patterns order like the values, so the key's maximum is the lexicographic maximum of
# (w, F_max). This needs 64-bit integers, enabled for the scatter only (jax.enable_x64 is
# a thread-local context); it replaced a gather / scatter-max / gather / reset / scatter
# sequence that cost 1.7x as much.


def empty_buffers(size: int):
    """(key uint64, payload_best float32, hits int32), each (size,), all zero.

    Zero is below every stored value (w and F_max are clamped to >= 0) and is what an
    unreached bin must hold in the finished table, so payload_best and hits need no pass
    at the end.
    """
    with jax.enable_x64(True):
        key = jnp.zeros(size, jnp.uint64)
    return key, jnp.zeros(size, jnp.float32), jnp.zeros(size, jnp.int32)


def _pack(w, f):
    hi = jax.lax.bitcast_convert_type(w.astype(jnp.float32), jnp.uint32).astype(jnp.uint64)
    lo = jax.lax.bitcast_convert_type(f.astype(jnp.float32), jnp.uint32).astype(jnp.uint64)
    return (hi << 32) | lo


@functools.partial(jax.jit, donate_argnums=(0,))
def _scatter(bufs, flat, keep, w, f):
    key, pay_best, hits = bufs
    size = key.shape[0]
    tgt = jnp.where(keep, flat, size).reshape(-1)  # out of range -> dropped
    w = jnp.where(jnp.isfinite(w), jnp.maximum(w, 0.0), 0.0).reshape(-1)
    f = jnp.where(jnp.isnan(f), 0.0, jnp.maximum(f, 0.0)).reshape(-1)
    key = key.at[tgt].max(_pack(w, f), mode="drop")
    pay_best = pay_best.at[tgt].max(f, mode="drop")
    hits = hits.at[tgt].add(1, mode="drop")
    return key, pay_best, hits


def scatter_bins(bufs, flat, keep, w, f):
    """Fold configurations into the per-bin buffers (keep-the-maximum rule, see above).

    bufs from :func:`empty_buffers`; flat (...) int32 bins, keep (...) bool (inside the
    bounds and a real sample), w (...) manipulability, f (...) payload [N].
    """
    with jax.enable_x64(True):
        return _scatter(bufs, flat, keep, w, f)


def _finalize(bufs) -> dict:
    """Buffers -> Table leaves. Unreached bins hold key 0 (w = F = 0), payload_best 0, hits 0.

    Done on the host into pre-faulted buffers that JAX adopts without a copy (see
    table.host_zeros): as a jitted function, XLA's fresh output pages cost ~1 s here.
    """
    key, pay_best, hits = bufs
    words = np.asarray(key).view(np.uint32)  # (2 size,): low, high word of each key
    lo, hi = (0, 1) if sys.byteorder == "little" else (1, 0)
    size = words.shape[0] // 2
    out = {}
    for name, word in (("w_max", hi), ("payload_at_w", lo)):
        a = host_zeros(size, np.float32)
        np.copyto(a.view(np.uint32), words[word::2])
        out[name] = a
    out["reached"] = host_zeros(size, bool)
    np.greater(np.asarray(hits), 0, out=out["reached"])
    res = {k: jax.device_put(v, may_alias=True) for k, v in out.items()}
    res["payload_best"], res["hits"] = pay_best, hits
    return res


def _make_table(robot: Robot, spec: TableSpec, bufs, total: int, outside: int) -> Table:
    return Table(**_finalize(bufs), spec=spec, robot_name=robot.name,
                 robot_fingerprint=robot.fingerprint(), gravity_base=GRAVITY_BASE,
                 n_configurations=int(total), n_outside=int(outside))


def _progress(total: int, desc: str, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="cfg", unit_scale=True, file=sys.stderr,
                disable=not enabled, mininterval=0.5)


# ------------------------------------------------------------------ per-configuration math


def payload_from_torques(tau_g, tau_1, tau_max):
    """Eq. 4.5 from the torques, joints as a list: ``min_i (tau_max_i - |tau_g_i|) / |tau_1_i|``.

    The rule of :func:`jaxsoft.metrics.payload` (which takes J): a joint with ``tau_1_i = 0``
    does not limit; gravity beyond any limit gives 0. Joint by joint on separate arrays
    (structure of arrays) so XLA fuses it into one loop. lists of n (...) arrays -> (...).
    """
    f, over = None, None
    for i, (tg, t1) in enumerate(zip(tau_g, tau_1)):
        t1 = jnp.abs(t1)
        margin = tau_max[i] - jnp.abs(tg)
        lim = t1 > 1e-9
        r = jnp.where(lim, margin / jnp.where(lim, t1, 1.0), jnp.inf)
        f = r if f is None else jnp.minimum(f, r)
        over = margin < 0 if over is None else over | (margin < 0)
    return jnp.where(over, 0.0, jnp.maximum(f, 0.0))


def config_values(robot: Robot, q):
    """Tip position, canonical rotation vector, manipulability (Eq. 4.1) and payload
    (Eq. 4.5) of configurations q (m, n) the straightforward way. -> (m,3), (m,3), (m,), (m,)."""
    T, J, tau_g = kin.fk_jacobian_gravity(robot, q)
    w = manipulability(J)
    f = payload(J, tau_g, jnp.asarray(robot.tau_max, J.dtype))
    return T[..., :3, 3], pose_rotvec(T[..., :3, :3]), w, f


# ------------------------------------------------------------------------ direct pipeline


@functools.partial(jax.jit, static_argnums=(0,))
def _direct_values(spec: TableSpec, robot: Robot, q, valid):
    p, r, w, f = config_values(robot, q)
    _, flat, inside = bin_index(spec, p, r)
    return flat, inside & valid, w, f, jnp.sum(valid & ~inside)


def _grid_chunks(spec: TableSpec, robot: Robot, chunk: int):
    """Joint-grid configurations in chunks: yields (q (chunk, n) float32, n_valid)."""
    axes = spec.joint_grid(robot.q_min, robot.q_max)
    dims = tuple(len(a) for a in axes)
    total = int(np.prod(dims, dtype=np.int64))
    for start in range(0, total, chunk):
        stop = min(start + chunk, total)
        digits = np.unravel_index(np.arange(start, start + chunk, dtype=np.int64) % total, dims)
        q = np.stack([a[d] for a, d in zip(axes, digits)], -1).astype(np.float32)
        yield q, stop - start


def _sobol_unit(d: int, n: int, seed: int) -> np.ndarray:
    """n points of a scrambled Sobol sequence in [0, 1)^d (scipy), float64 (n, d)."""
    from scipy.stats import qmc

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "balance properties" warning for non-powers of 2
        return qmc.Sobol(d=d, scramble=True, seed=seed).random(n)


def _sample_chunks(spec: TableSpec, robot: Robot, chunk: int):
    """i.i.d. random or Sobol configurations in chunks: yields (q (chunk, n) float32, n_valid)."""
    lo, hi = robot.sampling_limits()  # a continuous joint: one turn
    n = robot.n_joints
    total = spec.n_samples
    if spec.sampling == "sobol":
        from scipy.stats import qmc

        sob = qmc.Sobol(d=n, scramble=True, seed=spec.seed)
        for start in range(0, total, chunk):
            m = min(chunk, total - start)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                u = sob.random(m)
            u = np.concatenate([u, np.zeros((chunk - m, n))]) if m < chunk else u
            yield (lo + u * (hi - lo)).astype(np.float32), m
        return
    key = jax.random.PRNGKey(spec.seed)
    lo32, hi32 = jnp.asarray(lo, jnp.float32), jnp.asarray(hi, jnp.float32)
    per = chunk // RANDOM_BLOCK
    for start in range(0, total, chunk):
        b0 = start // RANDOM_BLOCK
        keys = jax.vmap(lambda b: jax.random.fold_in(key, b))(jnp.arange(b0, b0 + per))
        u = jax.vmap(lambda k: jax.random.uniform(k, (RANDOM_BLOCK, n)))(keys).reshape(chunk, n)
        yield lo32 + u * (hi32 - lo32), min(chunk, total - start)


def build_table_direct(robot: Robot, spec: TableSpec, *, chunk_size: int = 1 << 18,
                       progress: bool = True) -> Table:
    """The straightforward build: every configuration through the full kinematic chain
    (grid, "random" and "sobol" modes). The reference for the factorized build."""
    if spec.sampling == "product":
        raise ValueError("the product sampling mode is built by the factorized pipeline only")
    chunk = max(RANDOM_BLOCK, (int(chunk_size) // RANDOM_BLOCK) * RANDOM_BLOCK)
    robot32 = robot.astype(jnp.float32)
    bufs = empty_buffers(spec.size)
    outside = jnp.zeros((), jnp.int32)
    gen = _grid_chunks(spec, robot, chunk) if spec.sampling == "grid" else _sample_chunks(spec, robot, chunk)
    total = spec.n_configurations(robot)
    with _progress(total, f"table {robot.name}", progress) as bar:
        for q, m in gen:
            valid = jnp.arange(chunk) < m
            flat, keep, w, f, out = _direct_values(spec, robot32, jnp.asarray(q), valid)
            bufs = scatter_bins(bufs, flat, keep, w, f)
            outside = outside + out
            bar.update(m)
    return _make_table(robot, spec, bufs, total, int(outside))


# -------------------------------------------------------------------- factorized pipeline


@functools.partial(jax.jit, static_argnums=(0, 1, 2))
def _product_values(spec: TableSpec, layout: fz.Layout, block: int, pre_all, pre_valid, sufT,
                    suf_valid, tau_max, b0):
    """Bins and values of prefixes b0..b0+block x one chunk of suffixes, (block, S) each.

    The bilinear sums are written as broadcast multiply-adds rather than matrix products:
    XLA fuses them with the rotation vector, the bins and the payload into one loop, so
    no (block, S) intermediate is written to memory (2.2x faster than small GEMMs here).
    """
    pre = jax.lax.dynamic_slice_in_dim(pre_all, b0, block)
    ok = jax.lax.dynamic_slice_in_dim(pre_valid, b0, block)[:, None] & suf_valid[None, :]
    offs = layout.offsets
    out = {}
    for name, lo, hi in zip(layout.names, offs[:-1], offs[1:]):
        acc = pre[:, lo, None] * sufT[None, lo, :]
        for t in range(lo + 1, hi):
            acc = acc + pre[:, t, None] * sufT[None, t, :]
        out[name] = acc
    n = tau_max.shape[0]
    w2 = sum(out[nm] * out[nm] for nm in layout.names if nm.startswith("det"))
    w = jnp.sqrt(jnp.maximum(w2, 0.0))
    f = payload_from_torques([out[f"tau_g{i}"] for i in range(n)], [out[f"tau_1{i}"] for i in range(n)], tau_max)
    r = rotvec_components(out["qw"], out["qx"], out["qy"], out["qz"])
    idx, inside = bin_components(spec, [out["px"], out["py"], out["pz"]], r)
    flat = flat_of_components(spec, idx)
    return flat, inside & ok, w, f, jnp.sum(ok & ~inside)


def _product_grid(axes) -> np.ndarray:
    """All combinations (C order) of per-joint values. list of (m_j,) -> (prod m_j, len)."""
    if not axes:
        return np.zeros((1, 0))
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([m.reshape(-1) for m in mesh], -1)


def product_sets(spec: TableSpec, robot: Robot, k: int):
    """The two sets whose product the build evaluates: (q_pre (P, k), q_suf (S, n-k)) float64.

    grid: the joint grids of the first k and of the other joints. product: scrambled-Sobol
    points of each side, sized so both sides get the same per-joint spacing h and
    P * S ~ n_samples (h = (V_pre V_suf / n_samples)^(1/n), V the joint-range volumes).
    A continuous joint covers one turn (its grid: see ``TableSpec.joint_grid``).
    """
    if spec.sampling == "grid":
        axes = spec.joint_grid(robot.q_min, robot.q_max)
        return _product_grid(axes[:k]), _product_grid(axes[k:])
    n = robot.n_joints
    lo, hi = robot.sampling_limits()
    span = np.maximum(hi - lo, 1e-6)
    P, S = _product_sizes(spec, robot, k)
    u_pre = _sobol_unit(k, P, spec.seed) if k else np.zeros((1, 0))
    u_suf = _sobol_unit(n - k, S, spec.seed + 1)
    return lo[:k] + u_pre * span[:k], lo[k:] + u_suf * span[k:]


def _pad_rows(x, rows: int):
    return np.concatenate([x, np.repeat(x[-1:], rows - len(x), 0)]) if len(x) < rows else x


def build_table_factorized(robot: Robot, spec: TableSpec, *, chunk_size: int = 1 << 18,
                           progress: bool = True, split: int | None = None,
                           suffix_chunk: int = 8192) -> Table:
    """The fast build of product designs (grid, product sampling), see factorized.py.

    Memory stays bounded: all prefix features, one chunk of suffix features and one block
    of (block x suffix chunk) configurations at a time, plus the table buffers.
    """
    if spec.sampling not in ("grid", "product"):
        raise ValueError(f"the factorized build needs a product design (grid or product), not {spec.sampling!r}")
    n = robot.n_joints
    k = fz.split_point(n) if split is None else split
    q_pre, q_suf = product_sets(spec, robot, k)
    P, S = len(q_pre), len(q_suf)
    layout = fz.feature_layout(n, k)
    s_chunk = min(S, suffix_chunk)
    block = max(1, min(P, chunk_size // s_chunk))
    P_pad = -(-P // block) * block
    pre_all = jnp.asarray(fz.prefix_terms(robot, k, _pad_rows(q_pre, P_pad)))
    pre_valid = jnp.arange(P_pad) < P
    tau_max = jnp.asarray(robot.tau_max, jnp.float32)
    bufs = empty_buffers(spec.size)
    outside = jnp.zeros((), jnp.int32)
    total = P * S
    with _progress(total, f"table {robot.name}", progress) as bar:
        for s0 in range(0, S, s_chunk):
            m = min(s_chunk, S - s0)
            sufT = jnp.asarray(fz.suffix_terms(robot, k, _pad_rows(q_suf[s0:s0 + m], s_chunk)).T)
            suf_valid = jnp.arange(s_chunk) < m
            for b0 in range(0, P_pad, block):
                flat, keep, w, f, out = _product_values(spec, layout, block, pre_all, pre_valid, sufT,
                                                        suf_valid, tau_max, b0)
                bufs = scatter_bins(bufs, flat, keep, w, f)
                outside = outside + out
                bar.update(m * (min(b0 + block, P) - b0))
    return _make_table(robot, spec, bufs, total, int(outside))


# ------------------------------------------------------------------------------ sizes
#
# What a build takes, estimated before anything is allocated (jaxsoft.sizes): a joint step
# of 0.01 deg or 1 mm bins would otherwise try to allocate terabytes. Memory: the per-bin
# buffers and the finished table (BYTES_PER_BIN: a uint64 key, a float32 payload and an
# int32 count while building, then w_max, payload_at_w and reached), the factorized
# pipeline's prefix features (float64 while computed, float32 kept) and the suffix
# configurations. Time: the throughput of benchmarks/tables.py on a 2-core CPU (factorized
# 1.4-2.1e7 configurations/s for Kaa's 47 M, direct 1.8e5/s), rounded down.

BYTES_PER_BIN = 25
RATE_FACTORIZED = 1e7  # configurations per second
RATE_DIRECT = 1.5e5
KNOB = ("raise the joint step (--dq-deg, [table] dq_deg) or the bin sizes (--d-xyz, --d-rot-deg), "
        "shrink the bounds (--lower/--upper), or sample fewer configurations (--sampling product/random "
        "--n-samples N)")


def _pipeline(spec: TableSpec, method: str) -> str:
    if method not in ("auto", "factorized", "direct"):
        raise ValueError(f"method must be 'auto', 'factorized' or 'direct', got {method!r}")
    if method == "direct" or (method == "auto" and spec.sampling in ("random", "sobol")):
        return "direct"
    return "factorized"


def _product_sizes(spec: TableSpec, robot: Robot, k: int) -> tuple[int, int]:
    """(P, S): the sizes of :func:`product_sets`' two sets, without building them."""
    counts = spec.joint_counts(robot.q_min, robot.q_max)
    if spec.sampling == "grid":
        return math.prod(counts[:k]), math.prod(counts[k:])
    n = robot.n_joints
    lo, hi = robot.sampling_limits()
    span = np.maximum(hi - lo, 1e-6)
    h = math.exp((np.log(span).sum() - math.log(spec.n_samples)) / n)
    P = int(min(spec.n_samples, max(1, round(math.exp(np.log(span[:k]).sum() - k * math.log(h))))))
    return P, max(1, spec.n_samples // P)


def estimate_build(robot: Robot, spec: TableSpec, method: str = "auto", chunk_size: int = 1 << 18):
    """Memory [bytes] and time [s] of :func:`build_table` (a :class:`jaxsoft.sizes.Estimate`)."""
    from jaxsoft.sizes import Estimate

    n = robot.n_joints
    total = spec.n_configurations(robot)
    nbytes = BYTES_PER_BIN * spec.size + 64 * chunk_size * 4  # bins, one chunk's values
    if _pipeline(spec, method) == "direct":
        return Estimate(f"the {robot.name} table", float(nbytes + chunk_size * n * 8), total / RATE_DIRECT)
    k = fz.split_point(n)
    P, S = _product_sizes(spec, robot, k)
    F = fz.feature_layout(n, k).offsets[-1]
    nbytes += P * (k * 8 + F * 12) + S * (n - k) * 8 + min(S, 8192) * F * 12
    return Estimate(f"the {robot.name} table", float(nbytes), total / RATE_FACTORIZED)


def build_table(robot: Robot, spec: TableSpec | None = None, *, chunk_size: int = 1 << 18,
                progress: bool = True, method: str = "auto", max_seconds: float | None = None) -> Table:
    """Build the workspace table of ``robot`` (thesis Algorithm 4, keep-the-maximum rule).

    spec: defaults to :func:`default_spec` of the robot's name. method: "auto" (the
    factorized pipeline for grid and product designs, the direct one for i.i.d. samples),
    "factorized" or "direct". Payloads assume gravity along -z of the base (recorded as
    ``Table.gravity_base``). A progress bar goes to stderr unless ``progress=False``.
    A build that would not fit in memory or take longer than ``max_seconds`` (default a
    week) is refused before anything is allocated (:class:`jaxsoft.errors.TooLargeError`,
    see :func:`estimate_build`).
    """
    from jaxsoft.sizes import DEFAULT_MAX_SECONDS, check_fits

    spec = spec or default_spec(robot.name, robot)
    pipeline = _pipeline(spec, method)
    check_fits(estimate_build(robot, spec, method, chunk_size), KNOB,
               max_seconds=DEFAULT_MAX_SECONDS if max_seconds is None else max_seconds)
    if pipeline == "direct":
        return build_table_direct(robot, spec, chunk_size=chunk_size, progress=progress)
    return build_table_factorized(robot, spec, chunk_size=chunk_size, progress=progress)
