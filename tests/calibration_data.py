"""Shared data and error measures of the calibration tests (with and without OpenCV)."""

from __future__ import annotations

import numpy as np
import pytest

from jaxsoft.calibration.simulate import opencv_protocol
from jaxsoft.geometry_np import rotation_angle


def rot_err(X, X_true):
    return float(rotation_angle(X[:3, :3].T @ X_true[:3, :3]))


def trans_err(X, X_true):
    return float(np.linalg.norm(X[:3, 3] - X_true[:3, 3]))


@pytest.fixture(scope="module")
def clean():
    """Three noise-free sessions of OpenCV's hand-eye protocol."""
    return [opencv_protocol(np.random.default_rng(s), noise=False) for s in range(3)]


@pytest.fixture(scope="module")
def noisy():
    """Three sessions of OpenCV's hand-eye protocol with its noise."""
    return [opencv_protocol(np.random.default_rng(100 + s)) for s in range(3)]
