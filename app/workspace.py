"""An arm's workspace table as a point cloud: one point per reached position bin, coloured
by manipulability, filtered by the payload the arm must hold there.

A table is 6-D (position x orientation bins). The cloud shows, for each position bin, the
largest manipulability over its orientation bins that hold at least the payload asked
for, the same test the placement objective applies (Algorithm 5: the payload ``F_max`` of
the bin's stored configuration, the one of maximum manipulability, against the load).
Manipulabilities are scaled by the table's maximum, as the objective scales them, so
colours compare across arms.

The projection is precomputed once per table so that any payload threshold is answered
without touching the table again (the slider stays instant): reached bins sorted by
(position bin, payload), and within each position bin the running maximum of the
manipulability from the largest payload down. A threshold then needs one binary search.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GRAVITY = 9.81  # m/s^2, to show payloads in kg


@dataclass(frozen=True)
class WorkspaceCloud:
    """The projection of one table (see module docstring).

    centers: (B, 3) positions of the reached position bins in the arm's base frame [m];
    the other arrays are the sorted reached 6-D bins (use :meth:`points`).
    """

    centers: np.ndarray
    _group: np.ndarray  # (R,) position-bin index (into centers) of each reached 6-D bin, sorted
    _payload: np.ndarray  # (R,) payload [N], ascending within a group
    _suffix_w: np.ndarray  # (R,) max scaled manipulability of this bin and those after it in its group
    _order: np.ndarray  # (B,) a fixed random order of the position bins (stable subsampling)
    max_payload_n: float

    def points(self, payload_kg: float = 0.0, max_points: int = 20000):
        """(points (N, 3) [m, base frame], w (N,) scaled manipulability in (0, 1]) of the
        position bins where some orientation bin holds ``payload_kg``, at most
        ``max_points`` of them (a fixed random subset, so sliding keeps points in place)."""
        f = float(payload_kg) * GRAVITY
        B = len(self.centers)
        ends = np.searchsorted(self._group, np.arange(B), side="right")
        # First bin of each group with payload > f (Algorithm 5 compares F_max > weight).
        firsts = _first_above(self._group, self._payload, f, B)
        ok = firsts < ends
        w = np.zeros(B)
        w[ok] = self._suffix_w[firsts[ok]]
        ok &= w > 0
        keep = self._order[ok[self._order]][:max_points]
        return self.centers[keep], w[keep]


def _first_above(group, payload, f, B) -> np.ndarray:
    """Per group g in 0..B-1, the index of its first element with payload > f (or the
    group's end), for arrays sorted by (group, payload)."""
    # Encode (group, payload) as one sortable float: group + squashed payload in [0, 1).
    span = float(payload.max()) + 1.0 if payload.size else 1.0
    enc = group + np.clip(payload, 0.0, None) / (span * (1 + 1e-9))
    probe = np.arange(B) + max(f, -0.5) / (span * (1 + 1e-9))
    return np.searchsorted(enc, probe, side="right")


def workspace_cloud(table, seed: int = 0) -> WorkspaceCloud:
    """Precompute the point-cloud projection of a :class:`jaxsoft.Table`."""
    spec = table.spec
    nx, ny, nz = spec.n_pos
    n_rot = spec.n_rot ** 3
    reached = np.asarray(table.reached).reshape(-1)
    idx = np.flatnonzero(reached)
    w = np.asarray(table.w_max).reshape(-1)[idx].astype(np.float64)
    f = np.asarray(table.payload_at_w).reshape(-1)[idx].astype(np.float64)
    finite = f[np.isfinite(f)]
    f_max = float(finite.max()) if finite.size else 0.0
    # An unbounded payload (no joint torque holds any of the load, e.g. at a singular
    # configuration) holds anything: keep it above every finite one.
    f = np.where(np.isfinite(f), f, 2.0 * f_max + 1.0)
    pos = idx // n_rot  # C-order: position bins are the leading axes
    scale = 1.0 / w.max() if w.size and w.max() > 0 else 1.0
    w *= scale
    groups, group = np.unique(pos, return_inverse=True)
    order = np.lexsort((f, group))
    group, f, w = group[order], f[order], w[order]
    # Running max from each group's end backwards: offset groups so none leaks into another.
    rev = slice(None, None, -1)
    big = 2.0  # scaled manipulabilities are in [0, 1]
    acc = np.maximum.accumulate((w + big * (group.max() - group if group.size else 0))[rev])[rev]
    suffix = acc - big * (group.max() - group if group.size else 0)
    ix, iy, iz = np.unravel_index(groups, (nx, ny, nz))
    lo, d = np.asarray(spec.lower), np.asarray(spec.d_xyz)
    centers = np.stack([lo[0] + ix * d[0], lo[1] + iy * d[1], lo[2] + iz * d[2]], -1)
    rng = np.random.default_rng(seed)
    return WorkspaceCloud(centers=centers.astype(np.float32), _group=group.astype(np.int64), _payload=f,
                          _suffix_w=suffix, _order=rng.permutation(len(groups)),
                          max_payload_n=f_max)


def viridis(w) -> np.ndarray:
    """RGB (N, 3) uint8 of values in [0, 1] (matplotlib's viridis)."""
    from matplotlib import colormaps

    return (255 * colormaps["viridis"](np.clip(np.asarray(w, float), 0.0, 1.0))[:, :3]).astype(np.uint8)


__all__ = ["WorkspaceCloud", "viridis", "workspace_cloud"]
