"""Sensor calibration against OpenCV's calibrateHandEye, an independent implementation:
the closed form and the frame conventions (Eq. 3.5's A/B ordering), noise-free agreement
with every OpenCV method, and accuracy on OpenCV's own protocol. Skipped without OpenCV;
the rest of the calibration tests (test_calibration.py) run either way."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from calibration_data import clean, noisy, rot_err, trans_err  # noqa: F401 (fixtures)
from jaxsoft.calibration import calibrate_sensors
from jaxsoft.calibration.closed_form import park_martin
from jaxsoft.calibration.deltas import delta_transforms, motion_pairs
from jaxsoft.calibration.simulate import opencv_protocol
from jaxsoft.geometry_np import make_transform, se3_inverse

cv2 = pytest.importorskip("cv2")


def cv2_hand_eye(d, method):
    """OpenCV's calibrateHandEye on our streams: gripper2base = T_A_a, target2cam = inv(T_B_b)."""
    t2c = se3_inverse(d.T_B_b)
    R, t = cv2.calibrateHandEye([T[:3, :3] for T in d.T_A_a], [T[:3, 3] for T in d.T_A_a],
                                [T[:3, :3] for T in t2c], [T[:3, 3] for T in t2c], method=method)
    return make_transform(R, t[:, 0])


def test_closed_form_matches_opencv_park(noisy):
    """Same noisy data, same convention: our Park-Martin start equals cv2's
    CALIB_HAND_EYE_PARK, which checks the A/B ordering of Eq. 3.5 against OpenCV's.
    OpenCV pairs every i < j but moves from j to i (``inv(Hg[j]) Hg[i]``); the rotation
    does not care, the least-squares translation does, so it is compared on those motions."""
    with jax.enable_x64(True):
        for d in noisy:
            r = calibrate_sensors(d.T_A_a, d.T_B_b)
            X_cv = cv2_hand_eye(d, cv2.CALIB_HAND_EYE_PARK)
            assert rot_err(r.X_closed_form, X_cv) < 1e-9
            i, j = motion_pairs(d.T_A_a.shape[0], "all")
            X_pm = np.asarray(park_martin(jnp.asarray(delta_transforms(d.T_A_a, j, i)),
                                          jnp.asarray(delta_transforms(d.T_B_b, j, i))))
            assert rot_err(X_pm, X_cv) < 1e-9 and trans_err(X_pm, X_cv) < 1e-9


def test_noise_free_agrees_with_every_opencv_method(clean):
    d = clean[1]
    with jax.enable_x64(True):
        X = calibrate_sensors(d.T_A_a, d.T_B_b).X
    for m in (cv2.CALIB_HAND_EYE_TSAI, cv2.CALIB_HAND_EYE_PARK, cv2.CALIB_HAND_EYE_HORAUD,
              cv2.CALIB_HAND_EYE_ANDREFF, cv2.CALIB_HAND_EYE_DANIILIDIS):
        X_cv = cv2_hand_eye(d, m)
        assert rot_err(X, X_cv) < 1e-6 and trans_err(X, X_cv) < 1e-6


def test_beats_opencv_on_its_protocol():
    """A short version of benchmarks/calibration.py: median errors over 20 trials at least
    as small as the best OpenCV method's."""
    rng = np.random.default_rng(11)
    ours, best_cv = [], []
    methods = (cv2.CALIB_HAND_EYE_TSAI, cv2.CALIB_HAND_EYE_PARK, cv2.CALIB_HAND_EYE_HORAUD,
               cv2.CALIB_HAND_EYE_ANDREFF, cv2.CALIB_HAND_EYE_DANIILIDIS)
    cv = {m: [] for m in methods}
    with jax.enable_x64(True):
        for _ in range(20):
            d = opencv_protocol(rng)
            X = calibrate_sensors(d.T_A_a, d.T_B_b).X
            ours.append((rot_err(X, d.X), trans_err(X, d.X)))
            for m in methods:
                X_cv = cv2_hand_eye(d, m)
                cv[m].append((rot_err(X_cv, d.X), trans_err(X_cv, d.X)))
    med = np.median(ours, axis=0)
    best_cv = np.min([np.median(v, axis=0) for v in cv.values()], axis=0)
    assert med[0] <= best_cv[0] and med[1] <= best_cv[1], (med, best_cv)
