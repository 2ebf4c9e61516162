"""Per-bin channels: data beyond the folded score that design terms read at the poses' bins.

A *channel* holds, for the bins of one arm's table, a value per bin (or a small vector),
stored sparse: the sorted flat indices of the bins that hold one, their values, and one
fill value for every other bin. The objective gathers a channel at every design's pose
bins (:func:`jaxsoft.placement.objective.channels_at_poses`, a binary search over the
sorted indices), so a term can take e.g. the *worst* value along the path, which a sum
of folded per-bin scores cannot express.

The channels (name: values; fill):

- ``payload_margin_n``: F_max of the bin's stored configuration (the table's
  ``payload_at_w``, Eqs. 4.4-4.5) minus the load per arm [N]; fill: minus the load (a
  pose in no reached bin has no known configuration, so no known payload).
- ``manipulability``: the bin's maximum Yoshikawa manipulability (Eq. 4.1), scaled by
  1 / the table's largest (as Algorithm 5 scales it); fill 0.
- ``velocity_ellipsoid``: the six entries (xx, xy, xz, yy, yz, zz) of
  ``M = (J_v J_v^T)^-1`` of the bin's configuration of largest manipulability, J_v the
  position rows of the Jacobian in the base frame: a tip velocity v needs joint speeds
  of 2-norm ``sqrt(v^T M v)``, so at unit joint speed the tip moves along a unit
  direction u at ``1 / sqrt(u^T M u)`` [m/s per rad/s] (the velocity transmission
  ratio along u; its minimum over u is J_v's smallest singular value). The tables do not
  keep configurations, so this channel comes from its own pass: ``n_samples`` joint
  configurations drawn uniformly within the limits, binned like the table, the one of
  largest manipulability kept per bin. Bins no sample reached get a fill of 1e12 I
  (a transmission of 1e-6: as bad as unreachable). Cached beside the table.
"""

from __future__ import annotations

import functools
import logging

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.progress import ProgressFn, report

log = logging.getLogger(__name__)

CHANNELS = ("payload_margin_n", "manipulability", "velocity_ellipsoid")
VELOCITY_SAMPLES = 1 << 20  # configurations of the velocity pass (1 M; measured in benchmarks/placement_beyond.py)
VELOCITY_FILL = np.array([1e12, 0.0, 0.0, 1e12, 0.0, 1e12], np.float32)
_KIND = "velocity"
_VERSION = 1
_BLOCK = 1 << 16


def fill_value(name: str, weight_per_arm_n: float):
    """A channel's value where a bin holds none."""
    if name == "payload_margin_n":
        return -float(weight_per_arm_n)
    if name == "manipulability":
        return 0.0
    if name == "velocity_ellipsoid":
        return VELOCITY_FILL
    raise ValueError(f"unknown channel {name!r}: expected one of {', '.join(CHANNELS)}")


def table_channel(name: str, table, weight_per_arm_n: float, *, robot=None, cache_path=None,
                  n_samples: int = VELOCITY_SAMPLES, seed: int = 0, progress: ProgressFn | None = None):
    """(flat (R,) int32 sorted, values (R,) or (R, 6) float32) of one channel of one table
    (module docstring). The velocity channel needs the arm's ``robot``; ``cache_path``
    (the table's file) caches it beside the table."""
    if name in ("payload_margin_n", "manipulability"):
        flat = np.flatnonzero(np.asarray(table.reached)).astype(np.int32)
        if name == "payload_margin_n":
            return flat, (np.asarray(table.payload_at_w)[flat] - np.float32(weight_per_arm_n)).astype(np.float32)
        w = np.asarray(table.w_max)[flat].astype(np.float32)
        top = float(w.max()) if w.size else 0.0
        return flat, (w / np.float32(top if top > 0 else 1.0)).astype(np.float32)
    if name == "velocity_ellipsoid":
        if robot is None:
            raise ValueError("the velocity_ellipsoid channel needs the arm's robot")
        return velocity_channel(robot, table.spec, n_samples=n_samples, seed=seed, cache_path=cache_path,
                                progress=progress)
    fill_value(name, 0.0)  # raises for an unknown name
    raise AssertionError


def velocity_channel(robot, spec, *, n_samples: int = VELOCITY_SAMPLES, seed: int = 0, cache_path=None,
                     progress: ProgressFn | None = None, block: int = _BLOCK):
    """The ``velocity_ellipsoid`` channel of a robot and table spec: (flat (R,), M (R, 6)).
    The samples: ``n_samples`` (rounded up to whole blocks of ``block``), block b drawn
    with ``fold_in(key(seed), b)``."""
    key = {"version": _VERSION, "robot": robot.fingerprint(), "spec": spec.spec_hash(), "n_samples": int(n_samples),
           "seed": int(seed)}
    if cache_path is not None:
        from jaxsoft.tables.store import load_derived

        hit = load_derived(cache_path, _KIND, key)
        if hit is not None:
            arrays, _ = hit
            return arrays["flat"].astype(np.int32), arrays["M"].reshape(-1, 6).astype(np.float32)
    lo, hi = (np.asarray(v, np.float32) for v in robot.sampling_limits())
    base = jax.random.key(seed)
    flats, ws, Ms = [], [], []
    n_blocks = -(-int(n_samples) // block)
    for b in range(n_blocks):
        report(progress, "channels", b, n_blocks, f"velocity ellipsoids of {robot.name} ({n_samples:,} samples)")
        q = sample_block(base, b, block, lo, hi)
        flat, inside, w, M = (np.asarray(a) for a in _velocity_block(robot, spec, q))
        flats.append(flat[inside])
        ws.append(w[inside])
        Ms.append(M[inside])
    report(progress, "channels", n_blocks, n_blocks)
    flat, w, M = np.concatenate(flats), np.concatenate(ws), np.concatenate(Ms)
    order = np.lexsort((-w, flat))  # by bin, the largest manipulability first
    flat, M = flat[order], M[order]
    first = np.flatnonzero(np.r_[True, flat[1:] != flat[:-1]])
    flat, M = flat[first].astype(np.int32), M[first].astype(np.float32)
    if cache_path is not None:
        from jaxsoft.tables.store import save_derived

        try:
            save_derived(cache_path, _KIND, key, {"flat": flat, "M": M.reshape(-1)})
        except OSError as exc:
            log.warning("could not cache the velocity channel beside %s: %s", cache_path, exc)
    return flat, M


def sample_block(key, b: int, block: int, lo, hi):
    """Block b of the velocity pass's joint samples, (block, n) uniform in [lo, hi]."""
    return jax.random.uniform(jax.random.fold_in(key, b), (block, len(lo)), jnp.float32, lo, hi)


@functools.partial(jax.jit, static_argnums=(1,))
def _velocity_block(robot, spec, q):
    """Bins (flat, inside), manipulability w and M = (J_v J_v^T)^-1 (6 entries) of q (B, n)."""
    from jaxsoft.kinematics import fk_jacobian_gravity
    from jaxsoft.metrics import manipulability
    from jaxsoft.tables.query import bin_index, pose_rotvec

    T, J, _ = fk_jacobian_gravity(robot, q)
    _, flat, inside = bin_index(spec, T[..., :3, 3], pose_rotvec(T[..., :3, :3]))
    Jv = J[..., :3, :]
    E = Jv @ jnp.swapaxes(Jv, -1, -2)
    a, b, c, d, e, f = E[..., 0, 0], E[..., 0, 1], E[..., 0, 2], E[..., 1, 1], E[..., 1, 2], E[..., 2, 2]
    # The inverse of the symmetric 3x3 E by its adjugate (batched LU is slow on CPU).
    adj = jnp.stack([d * f - e * e, c * e - b * f, b * e - c * d, a * f - c * c, b * c - a * e, a * d - b * b], -1)
    det = a * adj[..., 0] + b * adj[..., 1] + c * adj[..., 2]
    six = adj / jnp.maximum(det, 1e-18)[..., None]
    return flat, inside, manipulability(J), six
