"""Pose streams from CSV files and pairing of two streams by timestamp.

One pose per row: ``t, x, y, z, qw, qx, qy, qz`` (seconds, metres, unit quaternion; the
quaternion is normalised on read). An optional header row naming these eight columns (in
any order; other columns are ignored) and ``#`` comment lines are allowed. Every row has
the header's number of values (eight without a header): a row with more is refused, not
read by position. Errors name the file and the line.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import NamedTuple

import numpy as np

from jaxsoft.calibration.diagnostics import format_rows
from jaxsoft.geometry_np import matrix_to_quat, quat_to_matrix
from jaxsoft.errors import InputDataError
from jaxsoft.reading import is_number, read_csv_rows

COLUMNS = ("t", "x", "y", "z", "qw", "qx", "qy", "qz")
QUAT_ZERO = 1e-9  # a quaternion shorter than this has no direction
QUAT_WARN = 1e-3  # |norm - 1| above this is reported (the rows are still normalised)


class PoseStream(NamedTuple):
    """A pose stream read from a CSV file, sorted by time."""

    t: np.ndarray  # (n,) seconds
    T: np.ndarray  # (n, 4, 4) pose of the sensor in its reference frame
    lines: np.ndarray  # (n,) 1-based line numbers in the file (for messages)
    source: str
    warnings: tuple[str, ...]


class PairedStreams(NamedTuple):
    """Two streams paired sample by sample."""

    T_A_a: np.ndarray  # (m, 4, 4)
    T_B_b: np.ndarray  # (m, 4, 4)
    t_a: np.ndarray  # (m,) timestamps of the pairs, stream a
    t_b: np.ndarray  # (m,)
    dropped_a: int  # samples of a without a partner within the tolerance
    dropped_b: int


def read_pose_csv(path) -> PoseStream:
    """Read a ``t, x, y, z, qw, qx, qy, qz`` CSV file. Raises :class:`InputDataError`
    naming the file and line for a missing file, wrong column count, a non-number, a
    NaN/infinite value, a zero quaternion or a repeated timestamp."""
    path = Path(path)
    src = str(path)
    cols = list(range(8))
    width = len(COLUMNS)  # values a row may have: the header's count
    rows, lines = [], []
    header_seen = False
    for lineno, cells in read_csv_rows(path, "a pose CSV file (t, x, y, z, qw, qx, qy, qz)"):  # the one reading path
        if not rows and not header_seen and not is_number(cells[0]):
            names = [c.lower() for c in cells]
            missing = [c for c in COLUMNS if c not in names]
            if missing:
                raise InputDataError(f"{src}: line {lineno}: header lacks column(s) {', '.join(missing)} "
                                     f"(expected {', '.join(COLUMNS)})")
            cols = [names.index(c) for c in COLUMNS]
            width = len(names)
            header_seen = True
            continue
        if len(cells) <= max(cols):
            raise InputDataError(f"{src}: line {lineno}: expected {len(COLUMNS)} values "
                                 f"({', '.join(COLUMNS)}), got {len(cells)}")
        if len(cells) > width:
            raise InputDataError(f"{src}: line {lineno}: {len(cells)} values, more than the "
                                 f"{'header' if header_seen else 'columns'} ({width}: "
                                 f"{', '.join(names if header_seen else COLUMNS)}): a shifted or merged row?")
        try:
            vals = [float(cells[k]) for k in cols]
        except ValueError:
            bad = next(cells[k] for k in cols if not is_number(cells[k]))
            raise InputDataError(f"{src}: line {lineno}: {bad!r} is not a number") from None
        rows.append(vals)
        lines.append(lineno)
    if not rows:
        raise InputDataError(f"{src}: no pose rows (expected lines of {', '.join(COLUMNS)})")
    data = np.asarray(rows, float)
    lines = np.asarray(lines)
    bad = ~np.all(np.isfinite(data), axis=1)
    if bad.any():
        raise InputDataError(f"{src}: NaN or infinite values on {_lines(lines[bad])}")
    # the norm of (1e308, 1e308, 0, 0) overflows: scale by the largest component first
    q_max = np.max(np.abs(data[:, 4:8]), axis=1)
    q_unit = data[:, 4:8] / np.where(q_max > 0, q_max, 1.0)[:, None]
    with np.errstate(over="ignore"):
        qn = q_max * np.linalg.norm(q_unit, axis=1)
    if (qn < QUAT_ZERO).any():
        raise InputDataError(f"{src}: zero quaternion (qw, qx, qy, qz) on {_lines(lines[qn < QUAT_ZERO])}")
    warnings = []
    off = np.abs(qn - 1.0) > QUAT_WARN
    if off.any():
        warnings.append(f"{src}: {int(off.sum())} non-unit quaternions normalised "
                        f"(norms {qn[off].min():.4g}..{qn[off].max():.4g}) on {_lines(lines[off])}")
    order = np.argsort(data[:, 0], kind="stable")
    if (order != np.arange(len(order))).any():
        warnings.append(f"{src}: rows not in time order; sorted by t")
    data, lines = data[order], lines[order]
    dup = np.nonzero(np.diff(data[:, 0]) == 0)[0]
    if dup.size:
        raise InputDataError(f"{src}: repeated timestamp t = {data[dup[0], 0]:g} on lines "
                             f"{lines[dup[0]]} and {lines[dup[0] + 1]}")
    T = np.zeros((len(data), 4, 4))
    T[:, :3, :3] = quat_to_matrix(q_unit[order])
    T[:, :3, 3] = data[:, 1:4]
    T[:, 3, 3] = 1.0
    return PoseStream(data[:, 0], T, lines, src, tuple(warnings))


def pair_by_time(a: PoseStream, b: PoseStream, tolerance: float = 0.01) -> PairedStreams:
    """Pair samples of two streams whose timestamps are mutual nearest neighbours within
    ``tolerance`` seconds; every other sample is dropped and counted.

    Mutual nearest neighbours make the pairing one-to-one and independent of which stream
    is listed first. Both streams must be sorted by time (``read_pose_csv`` sorts them).
    """
    if not tolerance >= 0:
        raise InputDataError(f"pairing tolerance must be >= 0 s, not {tolerance}")
    ia = _nearest(b.t, a.t)  # for each a, index of nearest b
    ib = _nearest(a.t, b.t)
    k = np.arange(len(a.t))
    mutual = ib[ia] == k
    close = np.abs(a.t - b.t[ia]) <= tolerance
    keep = mutual & close
    sel_a, sel_b = k[keep], ia[keep]
    return PairedStreams(a.T[sel_a], b.T[sel_b], a.t[sel_a], b.t[sel_b],
                         len(a.t) - len(sel_a), len(b.t) - len(sel_b))


def _nearest(ref, t) -> np.ndarray:
    """Index into sorted ``ref`` of the nearest value to each of ``t`` (ties: earlier)."""
    j = np.clip(np.searchsorted(ref, t), 1, len(ref) - 1) if len(ref) > 1 else np.zeros(len(t), int)
    if len(ref) == 1:
        return j
    left = ref[j - 1]
    return np.where(np.abs(t - left) <= np.abs(ref[j] - t), j - 1, j)


def write_pose_csv(path, t, T) -> None:
    """Write a pose stream (t (n,), T (n, 4, 4)) as CSV with a header, atomically."""
    from jaxsoft.files import atomic_open

    q = matrix_to_quat(np.asarray(T)[:, :3, :3])
    with atomic_open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        for ti, Ti, qi in zip(t, T, q):
            w.writerow([repr(float(ti))] + [repr(float(v)) for v in Ti[:3, 3]] + [repr(float(v)) for v in qi])



def _lines(lines) -> str:
    return format_rows(lines).replace("row", "line", 1)
