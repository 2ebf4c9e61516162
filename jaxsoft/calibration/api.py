"""``calibrate_sensors``: the fixed transform between two pose sensors on one rigid body.

Sec. 3.1 of the thesis (Algorithms 1-2, Eqs. 3.3-3.7), in four steps:

1. check the input (rigid, finite, paired) and form the delta transforms (Eq. 3.5);
2. drop motions too small to carry information and, optionally, outliers by the
   screw-angle check; measure observability and refuse degenerate data;
3. closed-form start (Park-Martin rotation, then translation: the thesis's order);
4. joint refinement of rotation and translation by Levenberg-Marquardt on ``jax.jacfwd``
   Jacobians from the closed-form start and ``n_restarts - 1`` random rotations, all in one
   vmapped, jitted call (the thesis ran BFGS from 50 random starts).

Steps 1-2 and the reported residuals are NumPy float64 on small arrays; steps 3-4 are one
jitted function of static shape (it recompiles only when the number of samples changes).
"""

from __future__ import annotations

from functools import partial

import numpy as np

from jaxsoft.calibration.deltas import delta_transforms, motion_pairs, resolve_pairing, screw_angle_gap
from jaxsoft.calibration.diagnostics import DegenerateDataError, check_pair, format_rows, observability
from jaxsoft.calibration.noise import NOISE_COMPONENTS, NOISE_FRAMES, SensorNoise, estimate_noise, noise_variances
from jaxsoft.calibration.refine import MODELS, ROBUST_LOSSES
from jaxsoft.calibration.result import CalibrationResult, motion_residuals, sample_residuals
from jaxsoft.errors import InputDataError
from jaxsoft.geometry_np import orthonormalise, rotation_angle

DEGENERATE_AXIS_RATIO = 0.05  # s2/s1 of the rotation axes: axes within ~5.7 deg are "parallel"
WARN_AXIS_RATIO = 0.1  # within ~11.4 deg: still solvable but poorly conditioned
WARN_TRANSLATION_CONDITION = 1e3
WARN_SMALL_FRACTION = 0.1  # warn when this fraction of the motions is too small to use
MIN_SAMPLES_NOISE_ESTIMATE = 6  # 5 variances from 6 n residuals after 12 parameters
NOISE_ROUNDS = 2  # estimate the noise, weigh, re-estimate at the new estimate, weigh again


def _jit_core():
    """The jitted closed form + restarts + refinement (built on first use: import stays light)."""
    import jax
    import jax.numpy as jnp

    from jaxsoft.calibration import closed_form as cf
    from jaxsoft.calibration import noise as nz
    from jaxsoft.calibration import refine as rf
    from jaxsoft.geometry import make_transform, se3_inverse

    @partial(jax.jit, static_argnames=("model", "n_restarts", "iters", "polish_iters", "loss"))
    def core(T_A_a, T_B_b, i, j, w_motion, w_sample, key, c, *, model, n_restarts, iters, polish_iters, loss):
        A = delta_transforms(T_A_a, i, j)
        B = delta_transforms(T_B_b, i, j)
        # Both directions of every motion: the same rotation (logs change sign together), and
        # translation residuals that no longer depend on which sample of a pair comes first
        # (A X = X B and inv(A) X = X inv(B) weigh noise differently), so the start, the
        # fit and the result ignore sample order.
        A = jnp.concatenate([A, se3_inverse(A)])
        B = jnp.concatenate([B, se3_inverse(B)])
        w_motion = jnp.concatenate([w_motion, w_motion])
        X0 = cf.park_martin(A, B, w_motion)
        Y0 = cf.frame_relation(T_A_a, T_B_b, X0, w_sample)
        R_r = rf.random_rotations(key, n_restarts - 1, T_A_a.dtype)
        zero = jnp.zeros(3, T_A_a.dtype)
        if model == "deltas":
            t_r = jax.vmap(lambda R: cf.axxb_translation(A, B, R, w_motion))(R_r)
            X_r = make_transform(R_r, t_r)
            Y_r = jnp.broadcast_to(Y0, X_r.shape)
            w_rows = w_motion
        else:
            def start(R):
                R_Y = cf.frame_relation(T_A_a, T_B_b, make_transform(R, zero), w_sample)[:3, :3]
                t_X, t_Y = cf.axyb_translations(T_A_a, T_B_b, R, R_Y, w_sample)
                return make_transform(R, t_X), make_transform(R_Y, t_Y)
            X_r, Y_r = jax.vmap(start)(R_r)
            w_rows = w_sample
        X_s = jnp.concatenate([X0[None], X_r], 0)
        Y_s = jnp.concatenate([Y0[None], Y_r], 0)
        out = rf.refine(model, T_A_a, T_B_b, A, B, w_rows, X_s, Y_s, iters=iters,
                        polish_iters=polish_iters, loss=loss, c=c)
        if model == "poses" and polish_iters == 0:  # a weighted polish follows: its noise estimate
            return out, X0, nz.noise_components(out.X, out.Y, T_A_a, T_B_b)
        return out, X0, None

    weighted = jax.jit(nz.polish_weighted, static_argnames=("iters", "loss"))
    return core, weighted


_JITTED = None


def _jitted():
    global _JITTED  # a cache of compiled functions, not state: results never depend on it
    if _JITTED is None:
        _JITTED = _jit_core()
    return _JITTED


def calibrate_sensors(
    T_A_a,
    T_B_b,
    *,
    model: str = "poses",
    pairs: str = "auto",
    n_restarts: int = 50,
    key=None,
    robust: str = "none",
    robust_scale: float = 3.0,
    screw_tol_deg: float | None = None,
    min_motion_deg: float = 1.0,
    noise: tuple[SensorNoise, SensorNoise] | str | None = "auto",
    iters: int = 10,
    polish_iters: int = 10,
    strict: bool = True,
) -> CalibrationResult:
    """Find ``X = T_a_b`` from poses of sensor a in frame A and of sensor b in frame B.

    T_A_a, T_B_b: (n, 4, 4) rigid transforms sampled at the same instants, n >= 3.
    model: ``"poses"`` (AX = YB on the samples, X and T_A_B jointly; default) or
        ``"deltas"`` (AX = XB on the motions, as the thesis, then T_A_B by Eq. 3.3).
    pairs: motions between ``"all"`` pairs of samples or ``"consecutive"`` ones (thesis);
        they feed the closed-form start, the diagnostics and, for ``"deltas"``, the fit.
        ``"auto"`` (default): all pairs up to 400 samples, else all pairs of 400 evenly
        spaced samples (``"all-subsampled"``); the ``"poses"`` fit always uses every sample.
    n_restarts: starts of the refinement (the closed form plus n_restarts - 1 random
        rotations), solved in one vmapped call; key: ``jax.random`` key (default key(0)).
    robust: ``"none"``, ``"huber"`` or ``"cauchy"`` loss on each row's scaled residual,
        ``robust_scale`` its threshold in units of the estimated residual scale.
    screw_tol_deg: if set, motions with ``|angle(A_i) - angle(B_i)|`` above it are
        rejected (and, for ``"poses"``, the samples at least half of whose motions are).
    min_motion_deg: motions rotating less than this are not used (poor conditioning).
    noise: how the ``"poses"`` residuals are weighted after the restarts: ``"auto"``
        (default) by their covariance propagated from a noise model whose variance
        components are estimated from the residuals themselves; ``(SensorNoise of a,
        SensorNoise of b)`` by the covariance of that known noise model (generalised least
        squares); ``None`` only by the rotation/translation scales of the data.
    strict: raise :class:`DegenerateDataError` on unobservable data; if False, return a
        result with ``status == "degenerate"`` and the reason in ``warnings``.
    """
    import jax
    import jax.numpy as jnp

    if model not in MODELS:
        raise InputDataError(f"model must be one of {', '.join(MODELS)}, not {model!r}")
    if robust not in ROBUST_LOSSES:
        raise InputDataError(f"robust must be one of {', '.join(ROBUST_LOSSES)}, not {robust!r}")
    if noise is not None and noise != "auto":
        if model != "poses" or isinstance(noise, str):
            raise InputDataError("noise must be 'auto', None or two SensorNoise (model='poses' only), "
                                 f"not {noise!r} with model={model!r}")
        noise = tuple(SensorNoise(*m) for m in noise)
        if len(noise) != 2 or any(m.frame not in NOISE_FRAMES or not (m.sigma_rot > 0 and m.sigma_trans > 0)
                                  for m in noise):
            raise InputDataError("noise must be two SensorNoise(sigma_rot > 0, sigma_trans > 0, frame) "
                                 f"with frame one of {', '.join(NOISE_FRAMES)}, not {noise!r}")
    if n_restarts < 1:
        raise InputDataError(f"n_restarts must be at least 1, not {n_restarts}")
    T_A_a, T_B_b = check_pair(T_A_a, T_B_b)
    n = T_A_a.shape[0]
    i, j = motion_pairs(n, pairs)
    A = delta_transforms(T_A_a, i, j)
    B = delta_transforms(T_B_b, i, j)
    angle = np.maximum(rotation_angle(A[:, :3, :3]), rotation_angle(B[:, :3, :3]))
    small = angle < np.radians(min_motion_deg)
    outlier = np.zeros_like(small)
    if screw_tol_deg is not None:
        outlier = screw_angle_gap(A, B) > np.radians(screw_tol_deg)
    used = ~small & ~outlier
    sample_used = np.ones(n, bool)
    if outlier.any():
        # a sample is an outlier when at least half of the motions it takes part in are
        n_in = np.bincount(i, minlength=n) + np.bincount(j, minlength=n)
        n_bad = np.bincount(i[outlier], minlength=n) + np.bincount(j[outlier], minlength=n)
        sample_used = ~((n_bad > 0) & (2 * n_bad >= n_in))

    warnings: list[str] = []
    degenerate: list[str] = []
    if small.mean() >= WARN_SMALL_FRACTION:  # fewer are only counted (diagnostic.n_small)
        warnings.append(f"{int(small.sum())} of {small.size} motions rotate less than {min_motion_deg:g} deg "
                        f"and are not used (motions between {format_rows(np.unique(np.r_[i[small], j[small]]))})")
    if outlier.any():
        warnings.append(f"{int(outlier.sum())} motions rejected by the screw-angle check "
                        f"(|angle(A) - angle(B)| > {screw_tol_deg:g} deg)"
                        + (f"; samples dropped: {format_rows(np.nonzero(~sample_used)[0])}"
                           if model == "poses" and not sample_used.all() else ""))
    diag = observability(A, used, int(small.sum()), int(outlier.sum()))
    s = diag.axis_singular_values
    if diag.n_used < 2:
        degenerate.append(f"motions too small: only {diag.n_used} of {diag.n_motions} motions rotate "
                          f"at least {min_motion_deg:g} deg; AX = XB needs two about different axes")
    elif s[1] < DEGENERATE_AXIS_RATIO * s[0]:
        degenerate.append(
            f"all rotation axes parallel (spread {diag.axis_spread_deg:.2g} deg): the rotation about "
            "that axis and the translation along it are unobservable; rotate about another axis too")
    elif s[1] < WARN_AXIS_RATIO * s[0]:
        warnings.append(f"rotation axes nearly parallel (spread {diag.axis_spread_deg:.2g} deg, "
                        f"condition {diag.rotation_condition:.3g}): X is poorly determined")
    if not degenerate and diag.translation_condition > WARN_TRANSLATION_CONDITION:
        warnings.append(f"translation poorly conditioned (condition {diag.translation_condition:.3g})")
    if model == "poses" and sample_used.sum() < 3:
        degenerate.append(f"only {int(sample_used.sum())} samples left after outlier rejection")
    if degenerate and strict:
        raise DegenerateDataError("; ".join(degenerate))

    dtype = jnp.result_type(float)  # float32, or float64 under jax_enable_x64
    if key is None:
        key = jax.random.key(0)
    if diag.n_used == 0:  # non-strict and nothing usable: keep the solve finite
        used = np.ones_like(used)
    core, weighted = _jitted()
    args = (jnp.asarray(T_A_a, dtype), jnp.asarray(T_B_b, dtype))
    weigh = model == "poses" and noise is not None and not (
        noise == "auto" and sample_used.sum() < MIN_SAMPLES_NOISE_ESTIMATE)
    out, X0, comps = core(
        *args, jnp.asarray(i), jnp.asarray(j), jnp.asarray(used, dtype), jnp.asarray(sample_used, dtype), key,
        jnp.asarray(robust_scale, dtype), model=model, n_restarts=int(n_restarts), iters=int(iters),
        polish_iters=0 if weigh else int(polish_iters), loss=robust)
    Xj, Yj = out.X, out.Y
    r_k, G_k = comps if comps is not None else (None, None)
    weighting, v = "scales", None
    if weigh:
        w_s = jnp.asarray(sample_used, dtype)
        tiny = float(10.0 * np.finfo(np.dtype(dtype)).eps) ** 2
        for _ in range(NOISE_ROUNDS if noise == "auto" else 1):
            if noise == "auto":
                v = estimate_noise(np.asarray(r_k), np.asarray(G_k), sample_used)
                weighting = "estimated noise"
            else:
                v = np.asarray(noise_variances(*noise))
                weighting = "noise model"
            v = np.maximum(v, 0.0)
            v[0] = max(v[0], tiny) if v[:4].sum() <= tiny else v[0]
            v[4] = max(v[4], tiny)
            Xj, Yj, _, r_k, G_k = weighted(*args, w_s, Xj, Yj, jnp.asarray(v, dtype), iters=int(polish_iters),
                                           loss=robust, c=jnp.asarray(robust_scale, dtype))
    X = orthonormalise(np.asarray(Xj, np.float64))
    Y = orthonormalise(np.asarray(Yj, np.float64))

    rot_m, trans_m = motion_residuals(A, B, X)
    rot_s, trans_s = sample_residuals(T_A_a, T_B_b, X, Y)
    status = "degenerate" if degenerate else ("warning" if warnings else "ok")
    u = used if used.any() else np.ones_like(used)
    return CalibrationResult(
        X=X, T_A_B=Y, pairs=np.stack([i, j], -1), motion_used=used,
        motion_rot_err_deg=np.degrees(rot_m), motion_trans_err_mm=1e3 * trans_m,
        rms_rot_deg=float(np.degrees(np.sqrt(np.mean(rot_m[u] ** 2)))),
        rms_trans_mm=float(1e3 * np.sqrt(np.mean(trans_m[u] ** 2))),
        sample_rot_err_deg=np.degrees(rot_s), sample_trans_err_mm=1e3 * trans_s,
        diagnostic=diag, status=status, warnings=tuple(degenerate + warnings), model=model,
        pairing=resolve_pairing(n, pairs), robust=robust, best_restart=int(out.best), weighting=weighting,
        noise_sigma=None if v is None else {k: float(np.sqrt(x)) for k, x in zip(NOISE_COMPONENTS, v)},
        restart_costs=np.asarray(out.restart_costs, np.float64), X_closed_form=np.asarray(X0, np.float64))


