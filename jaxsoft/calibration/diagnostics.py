"""Input checks and observability of AX = XB: what the data can and cannot determine.

Rotation about a single axis leaves the rotation of X about that axis and the translation
of X along it unobservable (Sec. 3.1.2 asks for "non-trivial" motion; the thesis has no
test for it). We measure it two ways, on the motions actually used:

- the singular values of the stacked unit rotation axes (m, 3) / sqrt(m): the axes all
  parallel give ``s2 = s3 = 0``; two axes at angle phi give ``s2 / s1 = tan(phi / 2)``.
  The rotation condition number is ``s1 / s2`` (two independent axes suffice);
- the singular values of the stacked ``(R_A - I)`` (3m, 3) / sqrt(m), the matrix of the
  translation solve (Eq. 3.7): its smallest is zero when translation is unobservable.
  The translation condition number is ``s1 / s3``.
All numerical checks here are NumPy on small arrays: they run before anything is jitted.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from jaxsoft.geometry_np import RIGID_ATOL, rigidity_defect, rotation_axis
from jaxsoft.errors import DegenerateDataError, InputDataError

MIN_POSES = 3


class Observability(NamedTuple):
    """Observability diagnostic of the rotation and translation problems."""

    axis_singular_values: tuple[float, float, float]
    rotation_condition: float  # s1 / s2 of the stacked unit rotation axes (inf: degenerate)
    translation_singular_values: tuple[float, float, float]
    translation_condition: float  # s1 / s3 of the stacked (R_A - I)
    axis_spread_deg: float  # angle phi of two axes giving the same s2/s1: 2 atan(s2/s1)
    n_motions: int  # motions in the data (pairs)
    n_used: int  # motions used (not small, not rejected)
    n_small: int  # motions below the minimum rotation
    n_outliers: int  # motions rejected by the screw-angle check

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self._asdict().items()}

    @classmethod
    def from_dict(cls, d: dict) -> "Observability":
        return cls(**{k: (tuple(float(x) for x in d[k]) if k.endswith("singular_values") else d[k])
                      for k in cls._fields})


def format_rows(rows, limit: int = 8) -> str:
    """'rows 3, 7, 12' or 'rows 3, 7, ... (and 40 more)' (rows are 0-based sample indices)."""
    rows = [int(r) for r in rows]
    shown = ", ".join(str(r) for r in rows[:limit])
    more = f" (and {len(rows) - limit} more)" if len(rows) > limit else ""
    return f"row{'s' if len(rows) != 1 else ''} {shown}{more}"


def check_pose_stack(T, name: str) -> np.ndarray:
    """Validate a stack of rigid transforms; return it as float64 (n, 4, 4).

    Raises :class:`InputDataError` naming the stack and the offending rows for a wrong
    shape, NaN or infinite entries, or matrices that are not rigid transforms.
    """
    T = np.asarray(T, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise InputDataError(f"{name}: expected a stack of poses shaped (n, 4, 4), got {T.shape}")
    bad = np.nonzero(~np.all(np.isfinite(T), axis=(1, 2)))[0]
    if bad.size:
        raise InputDataError(f"{name}: NaN or infinite values in {format_rows(bad)}")
    defect = rigidity_defect(T)
    bad = np.nonzero(~defect.ok())[0]
    if bad.size:
        k = bad[0]
        raise InputDataError(
            f"{name}: not a rigid transform in {format_rows(bad)} (expected an orthonormal "
            f"rotation with det +1 and last row 0 0 0 1 within {RIGID_ATOL:g}; row {k}: "
            f"|R^T R - I| = {defect.orth[k]:.2g}, det R = {defect.det[k]:.4g}, last row {np.round(T[k, 3], 4).tolist()})")
    return T


def check_pair(T_A_a, T_B_b) -> tuple[np.ndarray, np.ndarray]:
    """Validate both stacks and that they pair up sample by sample."""
    T_A_a = check_pose_stack(T_A_a, "T_A_a")
    T_B_b = check_pose_stack(T_B_b, "T_B_b")
    if T_A_a.shape[0] != T_B_b.shape[0]:
        raise InputDataError(
            f"T_A_a has {T_A_a.shape[0]} poses and T_B_b {T_B_b.shape[0]}: they must be sampled "
            "at the same instants (pair CSV streams with jaxsoft.calibration.pair_by_time)")
    if T_A_a.shape[0] < MIN_POSES:
        raise DegenerateDataError(
            f"{T_A_a.shape[0]} poses given: AX = XB needs at least {MIN_POSES} poses "
            "(two motions about different axes)")
    return T_A_a, T_B_b


def axis_singular_values(axes) -> np.ndarray:
    """Singular values (3,) of unit rotation axes (m, 3), m >= 1, stacked over sqrt(m)
    (zeros where m < 3): the rotation part of :func:`observability`."""
    s = np.linalg.svd(axes / np.sqrt(axes.shape[0]), compute_uv=False)
    return np.concatenate([s, np.zeros(3 - s.size)])


def observability(A, used, n_small: int, n_outliers: int) -> Observability:
    """Observability of the motions ``A`` (m, 4, 4) that are ``used`` (m,) bool."""
    Au = A[used]
    m = Au.shape[0]
    if m == 0:
        z = (0.0, 0.0, 0.0)
        return Observability(z, float("inf"), z, float("inf"), 0.0, A.shape[0], 0, n_small, n_outliers)
    sa = axis_singular_values(rotation_axis(Au[:, :3, :3]))
    C = (Au[:, :3, :3] - np.eye(3)).reshape(-1, 3)
    st = np.linalg.svd(C / np.sqrt(m), compute_uv=False)
    st = np.concatenate([st, np.zeros(3 - st.size)])
    rot_cond = float(sa[0] / sa[1]) if sa[1] > 0 else float("inf")
    trans_cond = float(st[0] / st[2]) if st[2] > 0 else float("inf")
    spread = float(np.degrees(2.0 * np.arctan2(sa[1], sa[0])))
    return Observability(tuple(map(float, sa)), rot_cond, tuple(map(float, st)), trans_cond, spread,
                         A.shape[0], m, n_small, n_outliers)
