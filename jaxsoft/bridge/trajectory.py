"""Joint trajectories: rows of ``t, q1, ..., qn`` (seconds, radians) from a CSV file,
sampled at any time by linear interpolation (held at the ends)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import NamedTuple

import numpy as np

from jaxsoft.errors import InputDataError


class JointTrajectory(NamedTuple):
    """t: (K,) strictly increasing times [s] from 0; q: (K, n) joint positions [rad]."""

    t: np.ndarray
    q: np.ndarray

    @property
    def n_joints(self) -> int:
        return self.q.shape[1]

    @property
    def duration_s(self) -> float:
        return float(self.t[-1])

    def sample(self, t: float) -> np.ndarray:
        """(n,) joint positions at time ``t`` [s]."""
        return np.array([np.interp(t, self.t, self.q[:, j]) for j in range(self.n_joints)])


def read_trajectory_csv(path) -> JointTrajectory:
    """A trajectory from a CSV file: an optional header row, then ``t, q1..qn`` per row.

    Times are shifted to start at 0. Raises InputDataError naming the file and row for an
    unreadable file, a non-number, a row of another length, a non-finite value, or times
    that do not increase.
    """
    from jaxsoft.reading import read_csv_rows

    path = Path(path)
    rows = read_csv_rows(path, "a joint trajectory (CSV: t, q1, ..., qn)")
    if rows and not _is_number(rows[0][1][0]):
        rows = rows[1:]  # a header
    if len(rows) < 2:
        raise InputDataError(f"{path}: expected at least 2 rows of 't, q1, ..., qn', got {len(rows)}")
    width = len(rows[0][1])
    if width < 2:
        raise InputDataError(f"{path}, row {rows[0][0]}: expected 't, q1, ..., qn' (at least 2 columns), got {width}")
    values = np.empty((len(rows), width))
    for k, (line, row) in enumerate(rows):
        if len(row) != width:
            raise InputDataError(f"{path}, row {line}: expected {width} columns like the first row, got {len(row)}")
        for j, cell in enumerate(row):
            try:
                values[k, j] = float(cell)
            except ValueError:
                raise InputDataError(f"{path}, row {line}, column {j + 1}: expected a number, got {cell!r}") from None
            if not math.isfinite(values[k, j]):
                raise InputDataError(f"{path}, row {line}, column {j + 1}: non-finite value {cell!r}")
    t = values[:, 0]
    bad = np.nonzero(np.diff(t) <= 0)[0]
    if bad.size:
        line = rows[bad[0] + 1][0]
        raise InputDataError(f"{path}, row {line}: time {t[bad[0] + 1]:g} s does not increase "
                             f"(previous row {t[bad[0]]:g} s)")
    return JointTrajectory(t - t[0], values[:, 1:])


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
