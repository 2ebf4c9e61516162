"""The result of a calibration and the residuals it reports (NumPy float64)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from jaxsoft.calibration.diagnostics import Observability
from jaxsoft.geometry_np import matrix_to_euler_xyz, rotation_angle

MAX_JSON_MOTIONS = 2000


@dataclass(frozen=True)
class CalibrationResult:
    """Result of :func:`calibrate_sensors` (NumPy float64 arrays, SI units unless named).

    ``X = T_a_b`` is the pose of sensor b in sensor a's frame; ``T_A_B`` the pose of b's
    reference frame in a's (Eq. 3.3), so ``T_A_a[k] @ X ~= T_A_B @ T_B_b[k]`` at every sample.
    """

    X: np.ndarray  # (4, 4) T_a_b
    T_A_B: np.ndarray  # (4, 4)
    pairs: np.ndarray  # (m, 2) sample indices (i, j) of each motion
    motion_used: np.ndarray  # (m,) bool: used in the fit (not small, not an outlier)
    motion_rot_err_deg: np.ndarray  # (m,) angle of inv(A) X B inv(X), degrees
    motion_trans_err_mm: np.ndarray  # (m,) translation mismatch of A vs X B inv(X), mm
    rms_rot_deg: float  # over the used motions
    rms_trans_mm: float
    sample_rot_err_deg: np.ndarray  # (n,) disagreement of T_A_a and T_A_B T_B_b inv(X), degrees
    sample_trans_err_mm: np.ndarray  # (n,) and in mm (the thesis's Eq. 3.8 vs 3.9 check)
    diagnostic: Observability
    status: str  # "ok" | "warning" | "inconsistent" (the fit does not explain the data) | "degenerate"
    warnings: tuple[str, ...]
    model: str
    pairing: str
    robust: str
    best_restart: int  # 0: the closed-form start won
    weighting: str  # "scales" | "noise model" | "estimated noise"
    noise_sigma: dict | None  # sqrt of the variance components used (rad, m per axis)
    restart_costs: np.ndarray = field(repr=False)  # (n_restarts,) final cost of each start
    X_closed_form: np.ndarray = field(repr=False)  # (4, 4) the Park-Martin start
    consistency: dict | None = None  # consistency.Consistency.to_dict() (None: not judged, degenerate)

    def to_dict(self, *, motions: bool | None = None) -> dict:
        """Stable-key JSON form (the CLI's ``--json``); :meth:`from_dict` reads it back.

        ``motions``: list each motion (``True``), none (``False``), or (``None``, default)
        up to ``MAX_JSON_MOTIONS`` of them (all pairs of 400 samples are 79 800 motions);
        without them ``from_dict`` restores a result with no per-motion arrays.
        """
        def euler_deg(T):
            return np.degrees(matrix_to_euler_xyz(T[:3, :3])).tolist()

        used = self.motion_used
        listed = used.shape[0] <= MAX_JSON_MOTIONS if motions is None else motions
        return {
            "status": self.status,
            "warnings": list(self.warnings),
            "X": self.X.tolist(),
            "X_xyz_m": self.X[:3, 3].tolist(),
            "X_euler_xyz_deg": euler_deg(self.X),
            "T_A_B": self.T_A_B.tolist(),
            "T_A_B_xyz_m": self.T_A_B[:3, 3].tolist(),
            "T_A_B_euler_xyz_deg": euler_deg(self.T_A_B),
            "rms_rot_deg": self.rms_rot_deg,
            "rms_trans_mm": self.rms_trans_mm,
            "sample_mean_rot_err_deg": float(np.mean(self.sample_rot_err_deg)),
            "sample_mean_trans_err_mm": float(np.mean(self.sample_trans_err_mm)),
            "n_samples": int(self.sample_rot_err_deg.shape[0]),
            "n_motions": int(used.shape[0]),
            "n_motions_used": int(np.sum(used)),
            "diagnostic": self.diagnostic.to_dict(),
            "model": self.model,
            "pairing": self.pairing,
            "robust": self.robust,
            "best_restart": self.best_restart,
            "weighting": self.weighting,
            "noise_sigma": self.noise_sigma,
            "sample_rot_err_deg": self.sample_rot_err_deg.tolist(),
            "sample_trans_err_mm": self.sample_trans_err_mm.tolist(),
            "restart_costs": [float(c) if np.isfinite(c) else None for c in self.restart_costs],  # a diverged start: null
            "X_closed_form": self.X_closed_form.tolist(),
            "consistency": self.consistency,
            "motions": [
                {"i": int(i), "j": int(j), "used": bool(u), "rot_err_deg": float(r), "trans_err_mm": float(t)}
                for (i, j), u, r, t in zip(self.pairs, used, self.motion_rot_err_deg, self.motion_trans_err_mm)
            ] if listed else None,
        }

    @classmethod
    def from_dict(cls, d: dict) -> "CalibrationResult":
        """The result of :meth:`to_dict` (per-motion arrays empty where it left them out)."""
        m = d.get("motions") or []
        col = lambda k, dtype=float: np.asarray([x[k] for x in m], dtype)  # noqa: E731
        return cls(
            X=np.asarray(d["X"], float), T_A_B=np.asarray(d["T_A_B"], float),
            pairs=np.stack([col("i", int), col("j", int)], -1).reshape(-1, 2), motion_used=col("used", bool),
            motion_rot_err_deg=col("rot_err_deg"), motion_trans_err_mm=col("trans_err_mm"),
            rms_rot_deg=float(d["rms_rot_deg"]), rms_trans_mm=float(d["rms_trans_mm"]),
            sample_rot_err_deg=np.asarray(d["sample_rot_err_deg"], float),
            sample_trans_err_mm=np.asarray(d["sample_trans_err_mm"], float),
            diagnostic=Observability.from_dict(d["diagnostic"]), status=d["status"], warnings=tuple(d["warnings"]),
            model=d["model"], pairing=d["pairing"], robust=d["robust"], best_restart=int(d["best_restart"]),
            weighting=d["weighting"], noise_sigma=d["noise_sigma"],
            restart_costs=np.asarray([np.inf if c is None else c for c in d["restart_costs"]], float), X_closed_form=np.asarray(d["X_closed_form"], float),
            consistency=d.get("consistency"))

    def summary(self, extra_warnings=()) -> str:
        """The result as a few lines of text (the CLI's report); ``extra_warnings`` (e.g.
        from reading the files) are listed too and turn an "ok" status into "warning"."""
        def pose_line(T):
            e = np.degrees(matrix_to_euler_xyz(T[:3, :3]))
            return (f"xyz [{T[0, 3]:+.4f} {T[1, 3]:+.4f} {T[2, 3]:+.4f}] m   "
                    f"euler xyz [{e[0]:+.3f} {e[1]:+.3f} {e[2]:+.3f}] deg")

        d = self.diagnostic
        warnings = list(extra_warnings) + list(self.warnings)
        status = "warning" if self.status == "ok" and warnings else self.status
        lines = [
            f"X = T_a_b          {pose_line(self.X)}",
            f"T_A_B (Eq. 3.3)    {pose_line(self.T_A_B)}",
            f"motion residuals   RMS {self.rms_rot_deg:.4f} deg, {self.rms_trans_mm:.3f} mm "
            f"({d.n_used} of {d.n_motions} motions, {self.pairing} pairs)",
            f"sample agreement   mean {np.mean(self.sample_rot_err_deg):.4f} deg, "
            f"{np.mean(self.sample_trans_err_mm):.3f} mm (T_A_a vs T_A_B T_B_b inv(X))",
            f"observability      rotation axes s = {' '.join(f'{v:.3g}' for v in d.axis_singular_values)} "
            f"(condition {d.rotation_condition:.3g}, spread {d.axis_spread_deg:.3g} deg); "
            f"translation condition {d.translation_condition:.3g}",
            f"status             {status}",
        ]
        return "\n".join(lines + [f"  warning: {w}" for w in warnings])


def motion_residuals(A, B, X):
    """Angle (rad) and translation (m) of the mismatch of ``A`` and ``X B inv(X)``. -> (m,), (m,)."""
    R_X, t_X = X[:3, :3], X[:3, 3]
    R_pred = R_X @ B[:, :3, :3] @ R_X.T
    t_pred = B[:, :3, 3] @ R_X.T + t_X - R_pred @ t_X
    rot = rotation_angle(np.swapaxes(A[:, :3, :3], 1, 2) @ R_pred)
    return rot, np.linalg.norm(A[:, :3, 3] - t_pred, axis=-1)


def sample_residuals(T_A_a, T_B_b, X, Y):
    """Disagreement of sensor a's pose and the one from sensor b, ``Y T_B_b inv(X)``:
    angle (rad) and distance (m) per sample. -> (n,), (n,)."""
    R_X, t_X = X[:3, :3], X[:3, 3]
    R_pred = Y[:3, :3] @ T_B_b[:, :3, :3] @ R_X.T
    t_pred = T_B_b[:, :3, 3] @ Y[:3, :3].T + Y[:3, 3] - R_pred @ t_X
    rot = rotation_angle(np.swapaxes(T_A_a[:, :3, :3], 1, 2) @ R_pred)
    return rot, np.linalg.norm(T_A_a[:, :3, 3] - t_pred, axis=-1)
