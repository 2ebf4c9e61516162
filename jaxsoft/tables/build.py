"""Build a workspace table: FK, manipulability and payload over a joint grid or samples,
binned with scatter-max (thesis Sec. 4.2.1, Algorithm 4).

Configurations are processed in fixed-size chunks (static shapes: one compile, bounded
memory however large the grid); the per-bin buffers are donated to each jitted step so
the scatters update them in place.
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
from jaxsoft.tables.query import bin_index, pose_rotvec
from jaxsoft.tables.spec import TableSpec, default_spec
from jaxsoft.tables.table import GRAVITY_BASE, Table, empty_values

# Samples of the "random" mode are drawn in blocks of this many per jax.random key
# (fold_in(key, block)), so the samples do not depend on the chunk size.
RANDOM_BLOCK = 1 << 16


def scatter_bins(bufs, flat, keep, w, f):
    """Fold one chunk of configurations into the per-bin buffers.

    bufs: (w_max, payload_at_w, payload_best, hits), each (size,); flat (m,) int32 bin of
    each configuration, keep (m,) bool (inside the bounds and a real sample), w (m,)
    manipulability, f (m,) payload.

    Algorithm 4, line 16 stores when ``w_current < w_previous``, which contradicts its own
    else-branch ("has a lower manipulability, so don't store"); the intent, and our rule,
    is to keep the MAXIMUM manipulability, with the payload of that same configuration
    (the largest payload among exact ties).
    """
    w_max, pay_w, pay_best, hits = bufs
    size = w_max.shape[0]
    tgt = jnp.where(keep, flat, size)  # out of range -> dropped by the scatters
    safe = jnp.where(keep, flat, 0)
    old = w_max[safe]
    w_max = w_max.at[tgt].max(w, mode="drop")
    new = w_max[safe]
    win = keep & (w == new)  # attains the bin's maximum (this chunk and all before)
    improved = win & (new > old)  # ... and beats what earlier chunks stored: reset payload
    pay_w = pay_w.at[jnp.where(improved, flat, size)].set(-1.0, mode="drop")
    pay_w = pay_w.at[jnp.where(win, flat, size)].max(f, mode="drop")
    pay_best = pay_best.at[tgt].max(f, mode="drop")
    hits = hits.at[tgt].add(1, mode="drop")
    return w_max, pay_w, pay_best, hits


def config_values(robot: Robot, q):
    """Tip pose, manipulability (Eq. 4.1) and payload (Eq. 4.5) of configurations q (m, n).

    The straightforward per-configuration pipeline (kinematics.fk_jacobian_gravity);
    returns (p (m, 3), canonical rotation vector r (m, 3), w (m,), F_max (m,)).
    """
    T, J, tau_g = kin.fk_jacobian_gravity(robot, q)
    w = manipulability(J)
    f = payload(J, tau_g, jnp.asarray(robot.tau_max, J.dtype))
    return T[..., :3, 3], pose_rotvec(T[..., :3, :3]), w, f


@functools.partial(jax.jit, static_argnums=(0,), donate_argnums=(2,))
def _direct_step(spec: TableSpec, robot: Robot, bufs, q, valid):
    p, r, w, f = config_values(robot, q)
    _, flat, inside = bin_index(spec, p, r)
    keep = inside & valid
    w = jnp.where(jnp.isfinite(w), w, 0.0).astype(jnp.float32)
    f = jnp.where(jnp.isnan(f), 0.0, f).astype(jnp.float32)
    bufs = scatter_bins(bufs, flat, keep, w, f)
    return bufs, jnp.sum(valid & ~inside)


def _finalize(bufs):
    """Buffers -> Table leaves: unreached bins get 0 (they started at -1)."""
    w_max, pay_w, pay_best, hits = bufs
    reached = hits > 0
    return dict(reached=reached, w_max=jnp.where(reached, w_max, 0.0),
                payload_at_w=jnp.where(reached, jnp.maximum(pay_w, 0.0), 0.0),
                payload_best=jnp.where(reached, jnp.maximum(pay_best, 0.0), 0.0), hits=hits)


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


def _sample_chunks(spec: TableSpec, robot: Robot, chunk: int):
    """Random or Sobol configurations in chunks: yields (q (chunk, n) float32, n_valid)."""
    lo = np.asarray(robot.q_min, np.float64)
    hi = np.asarray(robot.q_max, np.float64)
    n = robot.n_joints
    total = spec.n_samples
    if spec.sampling == "sobol":
        from scipy.stats import qmc

        sob = qmc.Sobol(d=n, scramble=True, seed=spec.seed)
        for start in range(0, total, chunk):
            m = min(chunk, total - start)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # "balance properties" warning for non-powers of 2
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


def _progress(total: int, desc: str, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="cfg", unit_scale=True, file=sys.stderr,
                disable=not enabled, mininterval=0.5)


def build_table_direct(robot: Robot, spec: TableSpec, *, chunk_size: int = 1 << 18,
                       progress: bool = True) -> Table:
    """The straightforward build: every configuration through the full kinematic chain.

    Kept as the reference the fast build is tested against, and as the baseline the
    benchmark compares with.
    """
    chunk = max(RANDOM_BLOCK, (int(chunk_size) // RANDOM_BLOCK) * RANDOM_BLOCK)
    robot32 = robot.astype(jnp.float32)
    bufs = empty_values(spec.size)[1:]
    outside = 0
    gen = _grid_chunks(spec, robot, chunk) if spec.sampling == "grid" else _sample_chunks(spec, robot, chunk)
    total = spec.n_configurations(robot)
    with _progress(total, f"table {robot.name}", progress) as bar:
        for q, m in gen:
            valid = jnp.arange(chunk) < m
            bufs, out = _direct_step(spec, robot32, bufs, jnp.asarray(q), valid)
            outside += int(out)
            bar.update(m)
    return _make_table(robot, spec, bufs, total, outside)


def _make_table(robot: Robot, spec: TableSpec, bufs, total: int, outside: int) -> Table:
    return Table(**_finalize(bufs), spec=spec, robot_name=robot.name,
                 robot_fingerprint=robot.fingerprint(), gravity_base=GRAVITY_BASE,
                 n_configurations=int(total), n_outside=int(outside))


def build_table(robot: Robot, spec: TableSpec | None = None, *, chunk_size: int = 1 << 18,
                progress: bool = True, method: str = "auto") -> Table:
    """Build the workspace table of ``robot`` (thesis Algorithm 4, keep-the-maximum rule).

    spec: defaults to :func:`default_spec` of the robot's name. method: "direct" (every
    configuration through the full chain) or "auto" (the fastest available). Payloads
    assume gravity along -z of the base (recorded as ``Table.gravity_base``).
    """
    spec = spec or default_spec(robot.name, robot)
    return build_table_direct(robot, spec, chunk_size=chunk_size, progress=progress)
