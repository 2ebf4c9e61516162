"""Hypothesis strategies shared by the geometry property tests (test_geometry.py for the
JAX functions, test_geometry_np.py for the NumPy ones), and their settings: importing this
loads the "ci" profile (60 examples, no deadline), as both modules did themselves."""

from __future__ import annotations

import numpy as np
from hypothesis import settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

settings.register_profile("ci", max_examples=60, deadline=None)
settings.load_profile("ci")

unit = arrays(np.float64, 3, elements=st.floats(-1, 1)).filter(lambda v: np.linalg.norm(v) > 1e-3)
angle = st.floats(0.0, np.pi)
euler = arrays(np.float64, 3, elements=st.floats(-np.pi, np.pi))


def rotvec(axis, theta):
    """The rotation vector of ``theta`` about ``axis`` (any length)."""
    return axis / np.linalg.norm(axis) * theta
