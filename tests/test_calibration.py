"""Sensor calibration AX = XB (Sec. 3.1): exact recovery, degenerate data, sample order,
noise, outliers (the comparisons with OpenCV are in test_calibration_opencv.py)."""

from __future__ import annotations

import jax
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from calibration_data import clean, noisy, rot_err, trans_err  # noqa: F401 (fixtures)
from jaxsoft.calibration import DegenerateDataError, SensorNoise, calibrate_sensors
from jaxsoft.calibration.simulate import opencv_protocol, tracked_body
from jaxsoft.errors import InputDataError
from jaxsoft.geometry_np import make_transform, se3_inverse, so3_exp


@pytest.mark.parametrize("model,pairs", [("poses", "all"), ("deltas", "consecutive")])
def test_exact_recovery_float64(clean, model, pairs):
    with jax.enable_x64(True):
        for d in clean:
            r = calibrate_sensors(d.T_A_a, d.T_B_b, model=model, pairs=pairs)
            assert rot_err(r.X, d.X) <= 1e-6 and trans_err(r.X, d.X) <= 1e-6
            assert rot_err(r.T_A_B, d.T_A_B) <= 1e-6 and trans_err(r.T_A_B, d.T_A_B) <= 1e-6
            assert r.status == "ok", r.warnings
            assert r.rms_rot_deg < 1e-4 and r.rms_trans_mm < 1e-3
            assert np.max(r.sample_trans_err_mm) < 1e-3


def test_float32_path(clean):
    d = clean[0]
    r = calibrate_sensors(d.T_A_a, d.T_B_b)
    assert rot_err(r.X, d.X) < 1e-4 and trans_err(r.X, d.X) < 1e-4


def test_independent_of_sample_order(noisy):
    d = noisy[0]
    with jax.enable_x64(True):
        r1 = calibrate_sensors(d.T_A_a, d.T_B_b)
        for seed in range(3):
            perm = np.random.default_rng(seed).permutation(d.T_A_a.shape[0])
            r2 = calibrate_sensors(d.T_A_a[perm], d.T_B_b[perm])
            assert rot_err(r1.X, r2.X) < 1e-8 and trans_err(r1.X, r2.X) < 1e-8
            assert np.allclose(r1.sample_trans_err_mm[perm], r2.sample_trans_err_mm, atol=1e-6)


def test_error_grows_smoothly_with_noise():
    """Scaling one fixed noise draw by k: the error scales about linearly (no jump to
    another minimum), and the winning restart agrees with the closed-form start's."""
    rng = np.random.default_rng(3)
    d = opencv_protocol(rng, noise=False)
    n = d.T_A_a.shape[0]
    dr_a, dt_a, dr_b, dt_b = (rng.normal(size=(n, 3)) for _ in range(4))
    errs = []
    with jax.enable_x64(True):
        for k in [0.25, 0.5, 1.0, 2.0, 4.0, 8.0]:
            T_A_a = make_transform(d.T_A_a[:, :3, :3] @ so3_exp(1e-3 * k * dr_a), d.T_A_a[:, :3, 3] + 1e-3 * k * dt_a)
            T_B_b = make_transform(d.T_B_b[:, :3, :3] @ so3_exp(2e-3 * k * dr_b), d.T_B_b[:, :3, 3] + 5e-3 * k * dt_b)
            r = calibrate_sensors(T_A_a, T_B_b)
            # the closed-form start reaches the winning cost: no restart found a better,
            # different minimum, and none was needed
            assert r.restart_costs[0] <= r.restart_costs.min() * (1 + 1e-6) + 1e-12
            errs.append((rot_err(r.X, d.X), trans_err(r.X, d.X)))
    errs = np.array(errs)
    ratios = errs[1:] / errs[:-1]  # noise doubles at each step
    assert np.all(ratios > 1.5) and np.all(ratios < 2.6), ratios


def test_known_noise_model_and_estimate():
    """The estimated noise finds where the dominant rotation noise pivots (OpenCV's
    protocol: camera noise on target2cam, i.e. about the target), and weighting by the true
    noise model gives a smaller RMS error than weighting by the scales."""
    rng = np.random.default_rng(5)
    known = (SensorNoise(0.001, 0.001, "reference"), SensorNoise(0.002, 0.005, "sensor"))
    sig, err_k, err_s = [], [], []
    with jax.enable_x64(True):
        for _ in range(12):
            d = opencv_protocol(rng)
            r = calibrate_sensors(d.T_A_a, d.T_B_b)
            k = calibrate_sensors(d.T_A_a, d.T_B_b, noise=known)
            sc = calibrate_sensors(d.T_A_a, d.T_B_b, noise=None)
            assert r.weighting == "estimated noise" and k.weighting == "noise model" and sc.weighting == "scales"
            sig.append([r.noise_sigma[c] for c in ("a_rot_reference", "b_rot_sensor", "b_rot_reference", "trans")])
            err_k.append(trans_err(k.X, d.X))
            err_s.append(trans_err(sc.X, d.X))
    # from 10 samples the dominant components are found (camera rotation noise 2 mrad about
    # the target, translation noise sqrt(5^2 + 1^2) = 5.1 mm); the 1 mrad one is not resolved
    a_ref, b_sen, b_ref, trans = np.median(sig, axis=0)
    assert 0.0013 < b_sen < 0.0027 and b_ref < 0.5 * b_sen and a_ref < 0.5 * b_sen
    assert 0.003 < trans < 0.007
    # the known model's weighting lowers the spread of the error (generalised least squares)
    assert np.sqrt(np.mean(np.square(err_k))) < np.sqrt(np.mean(np.square(err_s)))


def test_thesis_style_trackers():
    """Algorithm 2: a Vive-like tracker (1 mm, 0.5 deg) and a MOCAP-like marker set (0.3 mm,
    0.1 deg) on one end effector; after calibration they agree to about the noise."""
    rng = np.random.default_rng(2)
    n = 10  # as the other tests: one compiled shape
    T_w = make_transform(so3_exp(rng.normal(size=(n, 3)) * 0.8), rng.uniform(-0.5, 0.5, (n, 3)) + [1.0, 0.0, 0.5])
    X = make_transform(so3_exp([0.2, -0.4, 0.3]), [0.03, -0.05, 0.08])
    Y = make_transform(so3_exp([0.1, 0.0, 1.5]), [2.0, -1.0, 0.3])
    d = tracked_body(rng, T_w, X, Y, sigma_a=(np.radians(0.1), 3e-4), sigma_b=(np.radians(0.5), 1e-3))
    with jax.enable_x64(True):
        r = calibrate_sensors(d.T_A_a, d.T_B_b)
    assert rot_err(r.X, X) < np.radians(0.5) and trans_err(r.X, X) < 0.005
    assert np.mean(r.sample_trans_err_mm) < 3.0 and np.mean(r.sample_rot_err_deg) < 1.0


def test_outlier_motions_rejected_by_screw_angle():
    rng = np.random.default_rng(9)
    d = opencv_protocol(rng, n_poses=10)
    T_B_b = d.T_B_b.copy()
    T_B_b[4, :3, :3] = T_B_b[4, :3, :3] @ so3_exp([0.0, 0.0, 0.5])  # a 29 deg glitch
    with jax.enable_x64(True):
        plain = calibrate_sensors(d.T_A_a, T_B_b)
        rej = calibrate_sensors(d.T_A_a, T_B_b, screw_tol_deg=3.0)
        hub = calibrate_sensors(d.T_A_a, T_B_b, robust="huber")
    assert rej.diagnostic.n_outliers > 0 and rej.status == "warning"
    assert any("screw-angle" in w and "row 4" in w for w in rej.warnings), rej.warnings
    assert rot_err(rej.X, d.X) < 0.5 * rot_err(plain.X, d.X)
    assert rot_err(rej.X, d.X) < np.radians(0.5)
    assert rot_err(hub.X, d.X) < rot_err(plain.X, d.X)


def _single_axis_poses(n=10):
    rng = np.random.default_rng(0)
    ang = rng.uniform(-1.5, 1.5, n)
    R = so3_exp(ang[:, None] * np.array([0.0, 0.0, 1.0]))
    T_A_a = make_transform(R, rng.uniform(-1, 1, (n, 3)))
    X = make_transform(so3_exp([0.3, 0.2, 0.1]), [0.1, 0.2, 0.3])
    return T_A_a, se3_inverse(np.eye(4)) @ T_A_a @ X


def test_parallel_axes_are_degenerate():
    T_A_a, T_B_b = _single_axis_poses()
    with pytest.raises(DegenerateDataError, match="parallel"):
        calibrate_sensors(T_A_a, T_B_b)
    r = calibrate_sensors(T_A_a, T_B_b, strict=False)
    assert r.status == "degenerate" and "parallel" in r.warnings[0]
    assert r.diagnostic.axis_singular_values[1] < 1e-6 and r.diagnostic.rotation_condition > 1e5


def test_small_motions_and_too_few_poses():
    d = opencv_protocol(np.random.default_rng(1), noise=False)
    with pytest.raises(DegenerateDataError, match="at least 3 poses"):
        calibrate_sensors(d.T_A_a[:2], d.T_B_b[:2])
    still = np.repeat(d.T_A_a[:1], 5, 0)
    still[:, :3, 3] += np.arange(5)[:, None] * 0.01  # translation only, no rotation
    with pytest.raises(DegenerateDataError, match="motions too small"):
        calibrate_sensors(still, still)


def test_bad_matrices_name_the_rows():
    d = opencv_protocol(np.random.default_rng(1), noise=False)
    T = d.T_A_a.copy()
    T[3, 0, 0] = np.nan
    T[6, 2, 1] = np.inf
    with pytest.raises(InputDataError, match=r"T_A_a: NaN or infinite values in rows 3, 6"):
        calibrate_sensors(T, d.T_B_b)
    T = d.T_B_b.copy()
    T[2, :3, :3] *= 1.1
    with pytest.raises(InputDataError, match=r"T_B_b: not a rigid transform in row 2 "):
        calibrate_sensors(d.T_A_a, T)
    T = d.T_B_b.copy()
    T[5, :3, 0] *= -1  # a reflection
    with pytest.raises(InputDataError, match="row 5"):
        calibrate_sensors(d.T_A_a, T)
    with pytest.raises(InputDataError, match="same instants"):
        calibrate_sensors(d.T_A_a, d.T_B_b[:-1])
    with pytest.raises(InputDataError, match=r"\(n, 4, 4\)"):
        calibrate_sensors(d.T_A_a[:, :3], d.T_B_b[:, :3])


def test_observability_of_two_orthogonal_axes():
    """Motions alternate between rotations about y (5) and about x (4): singular values of
    the stacked axes sqrt(5/9), sqrt(4/9), 0; still solvable (two independent axes suffice)."""
    rng = np.random.default_rng(4)
    R = [np.eye(3)]
    for k in range(9):
        R.append(R[-1] @ so3_exp(np.array([0.6, 0.0, 0.0] if k % 2 else [0.0, 0.6, 0.0])))
    T_A_a = make_transform(np.stack(R), rng.uniform(-1, 1, (10, 3)))
    X = make_transform(so3_exp([0.1, 0.2, 0.3]), [0.1, 0.0, 0.0])
    with jax.enable_x64(True):
        r = calibrate_sensors(T_A_a, T_A_a @ X, model="deltas", pairs="consecutive")
    np.testing.assert_allclose(r.diagnostic.axis_singular_values, [np.sqrt(5 / 9), np.sqrt(4 / 9), 0], atol=1e-12)
    assert abs(r.diagnostic.axis_spread_deg - np.degrees(2 * np.arctan(np.sqrt(4 / 5)))) < 1e-9
    assert r.status == "ok"
    assert rot_err(r.X, X) < 1e-6 and trans_err(r.X, X) < 1e-6


@settings(max_examples=15, deadline=None)
@given(st.lists(st.floats(-np.pi / 1.1, np.pi / 1.1), min_size=3, max_size=3),
       st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3), st.integers(0, 2**31 - 1))
def test_property_exact_recovery(rx, tx, seed):
    d = opencv_protocol(np.random.default_rng(seed), noise=False)
    X = make_transform(so3_exp(np.asarray(rx)), np.asarray(tx))
    T_B_b = se3_inverse(d.T_A_B) @ d.T_A_a @ X
    with jax.enable_x64(True):
        r = calibrate_sensors(d.T_A_a, T_B_b)
    assert rot_err(r.X, X) <= 1e-6 and trans_err(r.X, X) <= 1e-6


def test_nearly_parallel_axes_warn():
    """Motions alternate about z and an axis 8 deg from z: solvable, but the status says the
    axes are nearly parallel (s2 / s1 = tan(4 deg) with equal groups, under 10 %)."""
    tilt = np.array([np.sin(np.radians(8.0)), 0.0, np.cos(np.radians(8.0))])
    R = [np.eye(3)]
    for k in range(9):
        R.append(R[-1] @ so3_exp(0.7 * (tilt if k % 2 else np.array([0.0, 0.0, 1.0]))))
    T_A_a = make_transform(np.stack(R), np.random.default_rng(1).uniform(-1, 1, (10, 3)))
    X = make_transform(so3_exp([0.1, 0.2, 0.3]), [0.1, 0.0, 0.0])
    with jax.enable_x64(True):
        r = calibrate_sensors(T_A_a, T_A_a @ X, model="deltas", pairs="consecutive")
    assert r.status == "warning" and any("nearly parallel" in w for w in r.warnings), r.warnings
    assert 5.0 < r.diagnostic.axis_spread_deg < 11.0
    assert rot_err(r.X, X) < 1e-6  # exact data: still recovered


def test_bad_options():
    d = opencv_protocol(np.random.default_rng(1), noise=False)
    for kw, match in [({"model": "abc"}, "model must be"), ({"robust": "l1"}, "robust must be"),
                      ({"pairs": "some"}, "pairs must be"), ({"n_restarts": 0}, "n_restarts"),
                      ({"model": "deltas", "noise": (SensorNoise(0.1, 0.1), SensorNoise(0.1, 0.1))}, "noise must"),
                      ({"noise": (SensorNoise(0.1, -1.0), SensorNoise(0.1, 0.1))}, "noise must")]:
        with pytest.raises(InputDataError, match=match):
            calibrate_sensors(d.T_A_a, d.T_B_b, **kw)


def test_sample_counts_within_a_bucket_do_not_recompile():
    """9 to 16 samples share one compiled program (padded with weight-0 samples and motions),
    and the padding changes nothing: the answer is as accurate at every count."""
    from jaxsoft.calibration.calibrate import _jitted, motion_bucket, sample_bucket

    assert [sample_bucket(n) for n in (3, 16, 17, 3000)] == [16, 16, 32, 4096]
    assert motion_bucket(16, 15) == 15 and motion_bucket(16, 45) == 120 and motion_bucket(512, 79800) == 130816
    assert motion_bucket(4096, 79800) == 131072  # 400 subsampled of a long stream
    d = opencv_protocol(np.random.default_rng(9), n_poses=14)
    calibrate_sensors(d.T_A_a[:10], d.T_B_b[:10])
    core, weighted = _jitted()
    compiled = core._cache_size(), weighted._cache_size()
    for n in (9, 12, 14):
        r = calibrate_sensors(d.T_A_a[:n], d.T_B_b[:n])
        assert rot_err(r.X, d.X) < np.radians(1.0) and trans_err(r.X, d.X) < 0.03  # the protocol's noise
        assert r.sample_trans_err_mm.shape == (n,)
    assert (core._cache_size(), weighted._cache_size()) == compiled


@pytest.mark.parametrize("name", ["axxb", "axyb", "axyb_row"])
def test_hand_written_jacobians_against_finite_differences(name):
    """Each closed-form Jacobian of the refinement (refine.py's docstrings give the
    derivations) against central differences of its own residuals at the perturbed state
    ``retract(X, xi)``, in float64, away from the optimum (large residuals)."""
    import jax.numpy as jnp

    from jaxsoft.calibration import refine as rf
    from jaxsoft.calibration.deltas import delta_transforms, motion_pairs

    with jax.enable_x64(True):
        d = opencv_protocol(np.random.default_rng(3), n_poses=7)
        Ta, Tb = jnp.asarray(d.T_A_a), jnp.asarray(d.T_B_b)
        X = rf.retract(jnp.asarray(d.X), jnp.array([0.1, -0.2, 0.05, 0.3, -0.1, 0.2]))
        Y = rf.retract(jnp.asarray(d.T_A_B), jnp.array([0.1, 0.2, -0.3, -0.2, 0.1, 0.4]))
        i, j = motion_pairs(7, "all")
        A, B = delta_transforms(Ta, i, j), delta_transforms(Tb, i, j)
        if name == "axxb":
            def rows(xi):
                r_rot, r_t, J_rot, J_t = rf.axxb_jacobian(rf.retract(X, xi), A, B)
                return jnp.concatenate([r_rot, r_t], -1), jnp.concatenate([J_rot, J_t], 1)
            p = 6
        else:
            def rows(xi):
                Xp, Yp = rf.retract(X, xi[:6]), rf.retract(Y, xi[6:])
                if name == "axyb_row":
                    return rf.axyb_row_jacobian(Xp, Yp, Ta, Tb)
                r_rot, r_t, J_rot, J_t = rf.axyb_jacobian(Xp, Yp, Ta, Tb)
                return jnp.concatenate([r_rot, r_t], -1), jnp.concatenate([J_rot, J_t], 1)
            p = 12
        r0, J = rows(jnp.zeros(p))
        h = 1e-6
        fd = np.stack([(np.asarray(rows(h * e)[0]) - np.asarray(rows(-h * e)[0])) / (2 * h) for e in np.eye(p)], -1)
        assert np.abs(r0).max() > 0.05  # away from the optimum: every term of J matters
        np.testing.assert_allclose(np.asarray(J), fd, rtol=0, atol=1e-8 * max(1.0, np.abs(fd).max()))
        if name == "axyb_row":  # the residual itself is the one the noise model propagates
            r_ref = jax.vmap(lambda a, b: rf.axyb_row(X, Y, a, b))(Ta, Tb)
            np.testing.assert_allclose(np.asarray(r0), np.asarray(r_ref), rtol=0, atol=1e-14)
        # and the same numbers as jax.jacfwd through the SE(3) exponential
        np.testing.assert_allclose(np.asarray(J), np.asarray(jax.jacfwd(lambda xi: rows(xi)[0])(jnp.zeros(p))),
                                   rtol=0, atol=1e-12)


def test_noise_jacobians_against_finite_differences():
    """The closed-form noise Jacobians of noise_components (its docstring) against central
    differences of the residual with each sensor's measurement perturbed (noise._perturb),
    in float64: the covariance components G = J J^T agree."""
    import jax.numpy as jnp

    from jaxsoft.calibration import noise as nz
    from jaxsoft.calibration import refine as rf

    with jax.enable_x64(True):
        d = opencv_protocol(np.random.default_rng(4), n_poses=6)
        Ta, Tb = jnp.asarray(d.T_A_a), jnp.asarray(d.T_B_b)
        X = rf.retract(jnp.asarray(d.X), jnp.array([0.1, -0.2, 0.05, 0.3, -0.1, 0.2]))
        Y = rf.retract(jnp.asarray(d.T_A_B), jnp.array([0.1, 0.2, -0.3, -0.2, 0.1, 0.4]))
        r, G = nz.noise_components(X, Y, Ta, Tb)

        def rows(n, which):  # the residuals with noise n (6,) on one sensor in one frame
            sensor, frame = which
            Ta_ = jax.vmap(lambda T: nz._perturb(T, n, frame))(Ta) if sensor == "a" else Ta
            Tb_ = jax.vmap(lambda T: nz._perturb(T, n, frame))(Tb) if sensor == "b" else Tb
            return np.asarray(jax.vmap(lambda a, b: rf.axyb_row(X, Y, a, b))(Ta_, Tb_))

        h = 1e-6
        J = {w: np.stack([(rows(h * e, w) - rows(-h * e, w)) / (2 * h) for e in np.eye(6)], -1)
             for w in [("a", "reference"), ("a", "sensor"), ("b", "reference"), ("b", "sensor")]}
        rot = [J[w][..., :3] @ np.swapaxes(J[w][..., :3], -1, -2) for w in J]
        trans = J[("a", "reference")][..., 3:] @ np.swapaxes(J[("a", "reference")][..., 3:], -1, -2)
        G_fd = np.stack(rot + [trans], 1)
        np.testing.assert_allclose(np.asarray(r), rows(jnp.zeros(6), ("a", "reference")), rtol=0, atol=1e-14)
        assert np.abs(G_fd).max() > 1.0
        np.testing.assert_allclose(np.asarray(G), G_fd, rtol=0, atol=1e-7 * np.abs(G_fd).max())


def test_starts_are_float64_and_the_poses_program_ignores_the_pairing(noisy):
    """The closed-form start is solved on the host in float64 whatever JAX's precision
    (here float32): the Park-Martin start of all pairs equals its float64 solution to
    rounding; and the "poses" refinement, which fits the samples, compiles one program
    for every pairing of the motions (they only feed the start and the diagnostics)."""
    from jaxsoft.calibration.calibrate import _jitted
    from jaxsoft.calibration.closed_form import park_martin
    from jaxsoft.calibration.deltas import delta_transforms, motion_pairs

    d = noisy[0]
    r = calibrate_sensors(d.T_A_a, d.T_B_b, pairs="all")
    i, j = motion_pairs(d.T_A_a.shape[0], "all")
    A, B = delta_transforms(d.T_A_a, i, j), delta_transforms(d.T_B_b, i, j)
    X64 = park_martin(np.concatenate([A, se3_inverse(A)]), np.concatenate([B, se3_inverse(B)]))
    assert rot_err(r.X_closed_form, X64) < 1e-12 and trans_err(r.X_closed_form, X64) < 1e-12
    core, _ = _jitted()
    compiled = core._cache_size()
    r2 = calibrate_sensors(d.T_A_a, d.T_B_b, pairs="consecutive")
    assert core._cache_size() == compiled
    assert rot_err(r2.X, r.X) < np.radians(0.05)  # the same fit from another start


def test_batched_start_translations_match_one_solve_each():
    """closed_form's translations of many starting rotations at once (sums over the data
    formed once) against a least-squares solve of the stacked rows per rotation."""
    from jaxsoft.calibration.closed_form import axxb_translation, axyb_translations, frame_rotation
    from jaxsoft.calibration.deltas import delta_transforms, motion_pairs
    from jaxsoft.geometry_np import random_rotation

    rng = np.random.default_rng(3)
    d = opencv_protocol(rng, n_poses=12)
    w = rng.uniform(0.5, 2.0, 12)
    R = random_rotation(rng, 5)
    R_Y = frame_rotation(d.T_A_a, d.T_B_b, R, w)
    t_X, t_Y = axyb_translations(d.T_A_a, d.T_B_b, R_Y, w)
    i, j = motion_pairs(12, "all")
    A, B = delta_transforms(d.T_A_a, i, j), delta_transforms(d.T_B_b, i, j)
    w_m = rng.uniform(0.5, 2.0, i.size)
    t_m = axxb_translation(A, B, R, w_m)
    for k in range(5):
        M = np.einsum("n,nij,nlj->il", w, d.T_A_a[:, :3, :3] @ R[k], d.T_B_b[:, :3, :3])
        U, _, Vt = np.linalg.svd(M)
        np.testing.assert_allclose(R_Y[k], U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt, atol=1e-12)
        sw = np.sqrt(w)[:, None, None]
        C = np.concatenate([d.T_A_a[:, :3, :3], -np.broadcast_to(np.eye(3), (12, 3, 3))], -1) * sw
        rhs = (d.T_B_b[:, :3, 3] @ R_Y[k].T - d.T_A_a[:, :3, 3]) * sw[..., 0]
        u = np.linalg.lstsq(C.reshape(-1, 6), rhs.reshape(-1), rcond=None)[0]
        np.testing.assert_allclose(np.r_[t_X[k], t_Y[k]], u, atol=1e-10)
        sm = np.sqrt(w_m)[:, None, None]
        C = (A[:, :3, :3] - np.eye(3)) * sm
        rhs = (B[:, :3, 3] @ R[k].T - A[:, :3, 3]) * sm[..., 0]
        np.testing.assert_allclose(t_m[k], np.linalg.lstsq(C.reshape(-1, 3), rhs.reshape(-1), rcond=None)[0],
                                   atol=1e-10)


def test_an_int_seed_draws_the_restarts_of_its_key(noisy):
    """key may be an int seed: the restarts are those of jax.random.key(seed), the same
    result (the CLI passes --seed so; the default 0's draw is a stored program)."""
    d = noisy[1]
    for seed in (0, 5):
        a = calibrate_sensors(d.T_A_a, d.T_B_b, key=seed, n_restarts=8)
        b = calibrate_sensors(d.T_A_a, d.T_B_b, key=jax.random.key(seed), n_restarts=8)
        np.testing.assert_array_equal(a.restart_costs, b.restart_costs)
        np.testing.assert_array_equal(a.X, b.X)
    c = calibrate_sensors(d.T_A_a, d.T_B_b, n_restarts=8)
    np.testing.assert_array_equal(c.restart_costs, calibrate_sensors(d.T_A_a, d.T_B_b, key=0, n_restarts=8).restart_costs)
