"""The result of a calibration and the residuals it reports (NumPy float64)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from jaxsoft.calibration.diagnostics import Observability
from jaxsoft.geometry_np import matrix_to_euler_xyz, orthonormalise, rotation_angle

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
    status: str  # "ok" | "warning" | "degenerate"
    warnings: tuple[str, ...]
    model: str
    pairing: str
    robust: str
    best_restart: int  # 0: the closed-form start won
    weighting: str  # "scales" | "noise model" | "estimated noise"
    noise_sigma: dict | None  # sqrt of the variance components used (rad, m per axis)
    restart_costs: np.ndarray = field(repr=False)  # (n_restarts,) final cost of each start
    X_closed_form: np.ndarray = field(repr=False)  # (4, 4) the Park-Martin start

    def to_json(self) -> dict:
        """Stable-key JSON form (the CLI's ``--json``)."""
        def euler_deg(T):
            return np.degrees(matrix_to_euler_xyz(T[:3, :3])).tolist()

        used = self.motion_used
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
            "diagnostic": self.diagnostic.to_json(),
            "model": self.model,
            "pairing": self.pairing,
            "robust": self.robust,
            "best_restart": self.best_restart,
            "weighting": self.weighting,
            "noise_sigma": self.noise_sigma,
            # per motion (the arrays stay in the result; JSON lists them up to MAX_JSON_MOTIONS)
            "motions": [
                {"i": int(i), "j": int(j), "used": bool(u), "rot_err_deg": float(r), "trans_err_mm": float(t)}
                for (i, j), u, r, t in zip(self.pairs, used, self.motion_rot_err_deg, self.motion_trans_err_mm)
            ] if used.shape[0] <= MAX_JSON_MOTIONS else None,
        }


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
