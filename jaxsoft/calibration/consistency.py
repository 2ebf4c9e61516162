"""Whether a calibration explains its data, and if not, the likely cause (issue 12).

Least squares always returns *some* X: two unrelated pose streams, quaternions read in the
wrong order, a time-shuffled stream or positions of 1e30 each give a finite answer at
tens of degrees of residual. Three checks judge the fit (NumPy float64, after the solve):

- **explained motion**: the RMS motion residual (``A`` against ``X B inv(X)``) over the
  RMS size of the motions themselves, rotation (angle) and translation (distance). A
  fit that explains its data leaves residuals at sensor-noise level, a few percent of
  the motions (at most 18 % on the noisiest data of our tests and benchmarks, held-out
  included); data that do not belong together leave 60-130 % in rotation or translation. Above :data:`MAX_UNEXPLAINED` (30 %) the
  residuals are far beyond what sensor noise explains (the noise needed would be as large
  as the motions, and such data could not calibrate anything). Translation residuals
  under :data:`MIN_JUDGED_TRANS_M` are not judged (a body rotating in place about both
  sensors has motions as small as the noise);
- **given noise**: with a :class:`SensorNoise` model, the RMS whitened residual
  (``sqrt(chi^2 / dof)``, about 1 when the model holds) above :data:`MAX_NOISE_RATIO`;
- **held-out motions**: X from the closed form (Park-Martin) on the even-numbered
  samples predicts the motions touching the odd ones, and vice versa; a prediction that
  leaves more than :data:`MAX_UNEXPLAINED` of those motions unexplained fails (from
  :data:`MIN_HELD_OUT_SAMPLES` samples, and only for a half whose own motions determine X).

The causes use invariants of ``A = X B inv(X)`` that do not depend on X: both sensors'
motions rotate by the same angle and translate by the same amount along the screw axis.
If the closed form on one stream re-read with its quaternions scalar-last (or first)
explains the other, the quaternion order is the cause (permuting a quaternion's
components keeps the angles between samples, so only a fit can tell); otherwise rotation
angles that disagree point to rows that do not pair the same instants (clocks, order) or
the same body; angles that agree with translations along the screw axes that differ by a
constant factor point to units, positions beyond a room to the position columns.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from jaxsoft.calibration.closed_form import park_martin
from jaxsoft.calibration.deltas import delta_transforms
from jaxsoft.calibration.diagnostics import axis_singular_values
from jaxsoft.calibration.result import motion_residuals
from jaxsoft.geometry_np import make_transform, matrix_to_quat, quat_to_matrix, rotation_angle, rotation_axis, so3_log

MAX_UNEXPLAINED = 0.3  # RMS residual / RMS motion above which a fit explains nothing
MIN_JUDGED_TRANS_M = 0.005  # translation residuals below this RMS are not judged
MAX_NOISE_RATIO = 3.0  # RMS whitened residual against a given noise model
MIN_HELD_OUT_SAMPLES = 8  # 4 in each half
HELD_OUT_AXIS_RATIO = 0.1  # a half whose rotation axes are closer than this is not used
ANGLE_GAP_AGREE = 0.05  # median |angle(A) - angle(B)| / median angle of data that pair up
UNEXPLAINED_FIXED = 0.1  # a re-read stream explains the other this well: that was the cause
FAR_M = 1e6  # positions beyond this are not of a room-sized setup
MAX_JUDGED_MOTIONS = 4096  # the checks' statistics on at most this many (evenly spaced) motions

# quaternions as read (w, x, y, z) -> the ones meant, and how the file had them
QUAT_ORDERS = (([3, 0, 1, 2], "scalar last (x, y, z, w)"), ([1, 2, 3, 0], "scalar first (w, x, y, z)"))


class Consistency(NamedTuple):
    """How well a fit explains its data; ``reasons`` is empty when it does.

    unexplained_rot, unexplained_trans: RMS motion residual / RMS motion (used motions);
    held_out_rot, held_out_trans: the same for the held-out prediction (None: not judged);
    noise_ratio: RMS whitened residual under the given noise model (None: none given);
    reasons: why the fit is inconsistent; causes: what likely made it so.
    """

    unexplained_rot: float
    unexplained_trans: float
    held_out_rot: float | None
    held_out_trans: float | None
    noise_ratio: float | None
    reasons: tuple[str, ...]
    causes: tuple[str, ...]

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self._asdict().items()}

    @classmethod
    def from_dict(cls, d: dict) -> "Consistency":
        return cls(**{k: (tuple(d[k]) if k in ("reasons", "causes") else d[k]) for k in cls._fields})


def _rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if np.size(x) else 0.0


def motion_sizes(A, B):
    """Rotation angle (rad) and translation (m) of each motion, the larger of the two
    sensors' (m, 4, 4) x2 -> (m,), (m,)."""
    angle = np.maximum(rotation_angle(A[:, :3, :3]), rotation_angle(B[:, :3, :3]))
    shift = np.maximum(np.linalg.norm(A[:, :3, 3], axis=-1), np.linalg.norm(B[:, :3, 3], axis=-1))
    return angle, shift


def unexplained(A, B, X, sizes=None, residuals=None) -> tuple[float, float, float, float]:
    """RMS residual over RMS motion (rotation, translation) of the motions A, B under X,
    with the RMS residuals (rad, m). The translation ratio is 0 below MIN_JUDGED_TRANS_M.
    ``sizes`` (:func:`motion_sizes`) and ``residuals`` (:func:`result.motion_residuals`
    under X) of these motions, when the caller has them already."""
    rot, trans = motion_residuals(A, B, X) if residuals is None else residuals
    angle, shift = motion_sizes(A, B) if sizes is None else sizes
    r_rot, r_t = _rms(rot), _rms(trans)
    u_rot = r_rot / max(_rms(angle), 1e-300)
    u_t = 0.0 if not r_t > MIN_JUDGED_TRANS_M else r_t / max(_rms(shift), 1e-300)
    return u_rot, (u_t if np.isfinite(u_t) else float("inf")), r_rot, r_t


def held_out(i, j, A, B, used, sample_used, sizes=None) -> tuple[float, float] | None:
    """Unexplained fractions of the motions touching one half of the samples (even, odd
    rows), predicted by the closed form on the other half; None when no half determines X.
    ``sizes``: :func:`motion_sizes` of all the motions A, B, when the caller has them."""
    n = sample_used.size
    if int(sample_used.sum()) < MIN_HELD_OUT_SAMPLES:
        return None
    # what both halves need of each used motion, once: rotation axes, rotation vectors, sizes
    A, B, i, j = A[used], B[used], i[used], j[used]
    axes = rotation_axis(A[:, :3, :3])
    logs = so3_log(A[:, :3, :3]), so3_log(B[:, :3, :3])
    sizes = motion_sizes(A, B) if sizes is None else (sizes[0][used], sizes[1][used])
    rot, trans, angle, shift = [], [], [], []
    for parity in (0, 1):
        train = sample_used & (np.arange(n) % 2 == parity)
        fit = train[i] & train[j]
        test = ~fit
        if fit.sum() < 2 or not test.any():
            continue
        s = axis_singular_values(axes[fit])
        if s[1] < HELD_OUT_AXIS_RATIO * s[0]:
            continue
        X = park_martin(A[fit], B[fit], logs=(logs[0][fit], logs[1][fit]))
        r, t = motion_residuals(A[test], B[test], X)
        rot.append(r), trans.append(t), angle.append(sizes[0][test]), shift.append(sizes[1][test])
    if not rot:
        return None
    r_t = _rms(np.concatenate(trans))
    u_t = 0.0 if not r_t > MIN_JUDGED_TRANS_M else r_t / max(_rms(np.concatenate(shift)), 1e-300)
    return _rms(np.concatenate(rot)) / max(_rms(np.concatenate(angle)), 1e-300), float(min(u_t, np.inf))


def noise_ratio(r, G, v, w) -> float:
    """RMS whitened residual ``sqrt(sum r^T S^-1 r / dof)`` of the "poses" residuals r (n, 6)
    under the covariance ``S = sum_c v_c G_c`` (n, 5, 6, 6) of a given noise model, over the
    kept samples w (n,) > 0 (dof = 6 n - 12): about 1 when the model holds."""
    keep = w > 0
    r, G = np.asarray(r, np.float64)[keep], np.asarray(G, np.float64)[keep]
    S = np.einsum("c,nckl->nkl", np.asarray(v, np.float64), G)
    S = S + 1e-12 * np.trace(S, axis1=-2, axis2=-1)[:, None, None] * np.eye(6)
    chi2 = float(np.einsum("nk,nk->", r, np.linalg.solve(S, r[..., None])[..., 0]))
    return float(np.sqrt(max(chi2, 0.0) / max(6 * r.shape[0] - 12, 1)))


def _pct(u: float) -> str:
    return f"{u:.0%}" if u < 10 else f"{u:.3g} x"


def _angle_gap(A, B) -> float:
    """Median |angle(A) - angle(B)| over the median angle: ~0 for data that pair up, any X."""
    a, b = rotation_angle(A[:, :3, :3]), rotation_angle(B[:, :3, :3])
    return float(np.median(np.abs(a - b)) / max(np.median(np.maximum(a, b)), 1e-300))


def _requat(T, order):
    """Poses T (n, 4, 4) with their quaternions' components reordered by ``order``."""
    return make_transform(quat_to_matrix(matrix_to_quat(T[:, :3, :3])[:, order]), T[:, :3, 3])


def likely_causes(T_A_a, T_B_b, i, j, used, rot_bad: bool, names=("T_A_a", "T_B_b")) -> list[str]:
    """What most likely makes the fit inconsistent, from X-free invariants of the motions
    (i, j) (m,) that are ``used`` (m,) bool. ``names`` name the two streams (files)."""
    i, j = i[used], j[used]
    A, B = delta_transforms(T_A_a, i, j), delta_transforms(T_B_b, i, j)
    gap = _angle_gap(A, B)
    causes = []
    if rot_bad:
        # Permuting a quaternion's components keeps |<q_i, q_j>|, so the motions' angles
        # still agree: only a fit tells. The closed form on the re-read stream suffices.
        for k, name in enumerate(names):
            for order, how in QUAT_ORDERS:
                D = delta_transforms(_requat(T_A_a if k == 0 else T_B_b, order), i, j)
                AD = (D, B) if k == 0 else (A, D)
                u = unexplained(*AD, park_martin(*AD))
                # rotation and translation: reading the other stream reordered, or this one
                # in the wrong order, fits the rotations too (a fixed rotation on either
                # side, R -> U R^T V), but not the positions, which stayed where they were
                if u[0] < UNEXPLAINED_FIXED and u[1] < UNEXPLAINED_FIXED:
                    causes.append(f"quaternion order: {name}'s rotations fit the other stream's when its "
                                  f"quaternions are read {how}, not as the header says: reorder its columns")
    if causes:
        return causes
    if gap > ANGLE_GAP_AGREE:
        a, b = rotation_angle(A[:, :3, :3]), rotation_angle(B[:, :3, :3])
        return [f"the two streams' motions rotate by different angles (median |angle(A) - angle(B)| "
                f"{np.degrees(np.median(np.abs(a - b))):.3g} deg of {np.degrees(np.median(np.maximum(a, b))):.3g} "
                "deg, whatever X is): the rows do not pair the same instants or the same body: unsynchronised "
                "clocks (a time offset), a time-shuffled stream, or the wrong sensor pairing (two sensors "
                "not on one rigid body)"]
    if rot_bad:
        return ["the motions rotate by the same angles in both streams but about axes that no one rotation X "
                "maps onto each other: a quaternion or axis convention (component order, a mirrored axis) "
                "differs between the streams"]
    # rotations agree: compare the translations along the screw axes (d_A = d_B for any X)
    wa, wb = so3_log(A[:, :3, :3]), so3_log(B[:, :3, :3])
    th = np.maximum(np.linalg.norm(wa, axis=-1), 1e-300)
    d_a = np.einsum("mi,mi->m", wa, A[:, :3, 3]) / th
    d_b = np.einsum("mi,mi->m", wb, B[:, :3, 3]) / th
    far = max(float(np.max(np.abs(T_A_a[:, :3, 3]))), float(np.max(np.abs(T_B_b[:, :3, 3]))))
    if far > FAR_M:
        k = 0 if np.max(np.abs(T_A_a[:, :3, 3])) >= np.max(np.abs(T_B_b[:, :3, 3])) else 1
        causes.append(f"positions in {names[k]} reach {far:.3g} m: not a room-sized setup (and float64 keeps "
                      f"only {np.spacing(far):.2g} m of precision there): check the position columns and units")
    elif np.sum(d_b * d_b) > 0 and np.sum(d_a * d_a) > 0:
        s = float(np.sum(d_a * d_b) / np.sum(d_b * d_b))  # d_a ~ s d_b
        fits = _rms(d_a - s * d_b) < 0.2 * _rms(d_a)
        if fits and abs(np.log10(abs(s))) > 0.5:
            k = np.log10(abs(1 / s))
            factor = f"about {10.0 ** round(k):g}" if abs(k - round(k)) < 0.05 else f"{1 / s:.3g}"
            causes.append(f"positions of {names[1]} are {factor} x those of {names[0]} along the motions' "
                          "screw axes: different length units (both must be metres)?")
    if not causes:
        causes.append("the rotations agree but the translations do not: positions in different units or "
                      "of different points, or a position column misread")
    return causes


def judge(T_A_a, T_B_b, i, j, A, B, used, sample_used, X, *, noise_ratio_: float | None = None,
          names=("T_A_a", "T_B_b"), residuals=None) -> Consistency:
    """The three checks of this module on a fit X (4, 4) of the motions (i, j, A, B, used)
    of the samples T_A_a, T_B_b (n, 4, 4) (``sample_used`` (n,) bool); ``noise_ratio_``
    from :func:`noise_ratio` when a noise model was given; ``residuals``:
    :func:`result.motion_residuals` of all the motions under X, when the caller has them."""
    idx = np.nonzero(used)[0]
    if idx.size > MAX_JUDGED_MOTIONS:  # statistics: evenly spaced motions suffice (all pairs of 400: 79 800)
        idx = idx[np.round(np.linspace(0, idx.size - 1, MAX_JUDGED_MOTIONS)).astype(np.int64)]
    used = np.zeros_like(used)
    used[idx] = True
    A_u, B_u = A[used], B[used]
    angle, shift = motion_sizes(A_u, B_u)
    u_rot, u_t, r_rot, r_t = unexplained(A_u, B_u, X, sizes=(angle, shift),
                                         residuals=None if residuals is None else (residuals[0][used], residuals[1][used]))
    reasons = []
    if u_rot > MAX_UNEXPLAINED or u_t > MAX_UNEXPLAINED:
        reasons.append(
            f"residuals far beyond sensor noise: RMS {np.degrees(r_rot):.3g} deg, {1e3 * r_t:.4g} mm over motions "
            f"of RMS {np.degrees(_rms(angle)):.3g} deg, {1e3 * _rms(shift):.4g} mm ({_pct(u_rot)} and {_pct(u_t)} "
            f"unexplained; at most {MAX_UNEXPLAINED:.0%} for data from one rigid body)")
    if noise_ratio_ is not None and noise_ratio_ > MAX_NOISE_RATIO:
        reasons.append(f"residuals {noise_ratio_:.3g} x the given sensor noise (RMS whitened residual, "
                       f"at most {MAX_NOISE_RATIO:g})")
    ho = held_out(i[used], j[used], A_u, B_u, np.ones(idx.size, bool), sample_used, sizes=(angle, shift))
    if ho is not None and (ho[0] > MAX_UNEXPLAINED or ho[1] > MAX_UNEXPLAINED):
        reasons.append(f"X from half of the samples does not predict the motions of the other half "
                       f"({_pct(ho[0])} of their rotation and {_pct(ho[1])} of their translation unexplained)")
    causes = likely_causes(T_A_a, T_B_b, i, j, used, u_rot > MAX_UNEXPLAINED, names) if reasons else []
    finite = lambda x: None if x is None else (float(x) if np.isfinite(x) else 1e300)  # noqa: E731 (JSON: no inf)
    return Consistency(finite(u_rot), finite(u_t), None if ho is None else finite(ho[0]),
                       None if ho is None else finite(ho[1]), finite(noise_ratio_), tuple(reasons), tuple(causes))


MAX_LAG_STEPS = 200  # time offsets tried: up to this many sample periods either way


def time_offset(a, b, tolerance: float, names=("a", "b")) -> str | None:
    """A likely clock offset between two :class:`~jaxsoft.calibration.csv_io.PoseStream`:
    b's timestamps shifted by whole sample periods of a (up to a quarter of the stream,
    at most :data:`MAX_LAG_STEPS`) and re-paired; the X-free angle gap of the consecutive
    motions at each shift. Returns the cause when one shift makes the streams agree
    (gap under :data:`ANGLE_GAP_AGREE`, a third of the unshifted one or less), else None."""
    from jaxsoft.calibration.csv_io import pair_by_time

    if len(a.t) < 8 or len(b.t) < 8:
        return None
    dt = float(np.median(np.diff(a.t)))
    if not dt > 0:
        return None
    k_max = min(len(a.t) // 4, MAX_LAG_STEPS)
    gaps = {}
    for k in range(-k_max, k_max + 1):
        p = pair_by_time(a, b._replace(t=b.t + k * dt), tolerance)
        n = p.T_A_a.shape[0]
        if n < max(6, len(a.t) // 2):
            continue
        i = np.arange(n - 1)
        gaps[k] = _angle_gap(delta_transforms(p.T_A_a, i, i + 1), delta_transforms(p.T_B_b, i, i + 1))
    if 0 not in gaps or len(gaps) < 2:
        return None
    k = min(gaps, key=gaps.get)
    if k == 0 or not (gaps[k] < ANGLE_GAP_AGREE and gaps[k] <= gaps[0] / 3):
        return None
    return (f"unsynchronised clocks: {names[1]}'s motions match {names[0]}'s when its timestamps are shifted by "
            f"{k * dt:+.4g} s (median angle gap {gaps[k]:.1%} of the motions, {gaps[0]:.0%} as recorded): "
            f"synchronise the clocks or add {k * dt:+.4g} s to its t column")
