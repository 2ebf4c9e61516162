"""spd_solve against numpy.linalg.solve on random SPD systems, batch last."""

from __future__ import annotations

import numpy as np

from jaxsoft.linalg import spd_solve


def test_spd_solve_matches_numpy():
    rng = np.random.default_rng(0)
    for m in (1, 3, 6, 12):
        J = rng.normal(size=(5, m, m + 2))
        A = J @ np.swapaxes(J, -1, -2) + 0.1 * np.eye(m)  # (L, m, m) SPD
        b = rng.normal(size=(5, m))
        x = np.asarray(spd_solve(np.moveaxis(A, 0, -1), b.T)).T
        np.testing.assert_allclose(x, np.linalg.solve(A, b[..., None])[..., 0], rtol=2e-4, atol=1e-5)
