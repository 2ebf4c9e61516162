"""``calibrate_sensors``: the fixed transform between two pose sensors on one rigid body.

Sec. 3.1 of the thesis (Algorithms 1-2, Eqs. 3.3-3.7), in named steps:

1. :func:`check_options` and the input check (rigid, finite, paired);
2. :func:`select_motions`: the delta transforms (Eq. 3.5), minus motions too small to
   carry information and, optionally, outliers by the screw-angle check;
3. :func:`assess`: observability, warnings, and refusal of degenerate data;
4. :func:`solve`: closed-form start (Park-Martin rotation, then translation: the thesis's
   order; :mod:`jaxsoft.calibration.closed_form`, on the host) and the starts of
   ``n_restarts - 1`` random rotations, then joint refinement of rotation and translation
   by Levenberg-Marquardt on closed-form Jacobians (:mod:`jaxsoft.calibration.refine`)
   from all of them in one vmapped, jitted call (the thesis ran BFGS from 50 random
   starts), then for ``"poses"`` the noise-weighted polish;
5. :func:`make_result`: float64 residuals, the judgement of the fit
   (:mod:`jaxsoft.calibration.consistency`: residuals far beyond sensor noise or a result
   that does not predict held-out motions give status ``"inconsistent"`` with the likely
   causes) and the :class:`CalibrationResult`.

Steps 1-3 and 5 and the starts of step 4 are NumPy float64 on small arrays (exact, and
nothing to compile); the refinement of step 4 is jitted functions of static shape: the
samples and motions are padded (weight 0) to a few bucket sizes
(:func:`sample_bucket`), so a new sample count reuses a compiled program, which the
persistent compilation cache keeps across runs.
"""

from __future__ import annotations

import logging
from typing import NamedTuple

import numpy as np

from jaxsoft.calibration import closed_form as cf
from jaxsoft.calibration import consistency
from jaxsoft.calibration.deltas import delta_transforms, motion_pairs, resolve_pairing, screw_angle_gap
from jaxsoft.calibration.diagnostics import Observability, check_pair, format_rows, observability
from jaxsoft.calibration.noise import NOISE_COMPONENTS, NOISE_FRAMES, SensorNoise, estimate_noise, noise_variances
from jaxsoft.calibration.refine import MODELS, ROBUST_LOSSES
from jaxsoft.calibration.result import CalibrationResult, motion_residuals, sample_residuals
from jaxsoft.errors import DegenerateDataError, InputDataError
from jaxsoft.geometry_np import make_transform, orthonormalise, quat_to_matrix, rotation_angle, se3_inverse

DEGENERATE_AXIS_RATIO = 0.05  # s2/s1 of the rotation axes: axes within ~5.7 deg are "parallel"
WARN_AXIS_RATIO = 0.1  # within ~11.4 deg: still solvable but poorly conditioned
WARN_TRANSLATION_CONDITION = 1e3
WARN_SMALL_FRACTION = 0.1  # warn when this fraction of the motions is too small to use
MIN_SAMPLES_NOISE_ESTIMATE = 6  # 5 variances from 6 n residuals after 12 parameters
NOISE_ROUNDS = 2  # estimate the noise, weigh, re-estimate at the new estimate, weigh again
MIN_SAMPLE_BUCKET = 16
logger = logging.getLogger(__name__)


def sample_bucket(n: int) -> int:
    """Samples are padded to this many: the next power of two, at least 16."""
    return max(MIN_SAMPLE_BUCKET, 1 << max(0, int(n) - 1).bit_length())


MAX_MOTION_BUCKET = 512 * 511 // 2  # all pairs of 512 samples (pairs="all" allows 400)


def motion_bucket(n_bucket: int, m: int) -> int:
    """Motions are padded to this many for ``n_bucket`` samples: consecutive or all pairs
    of that many samples (one program per pairing and sample bucket), else (the 400
    subsampled samples of a long stream) a power of two."""
    for size in (n_bucket - 1, n_bucket * (n_bucket - 1) // 2):
        if m <= size <= MAX_MOTION_BUCKET:
            return size
    return 1 << max(0, int(m) - 1).bit_length()


def _padded(x, size: int, fill):
    """x (k, ...) NumPy padded along the first axis to ``size`` with ``fill``."""
    out = np.empty((size,) + x.shape[1:], x.dtype)
    out[:x.shape[0]] = x
    out[x.shape[0]:] = fill
    return out


def _jit_core():
    """The jitted restarts + refinement (built on first use: import stays light)."""
    import jax.numpy as jnp

    from jaxsoft.calibration import noise as nz
    from jaxsoft.calibration import refine as rf
    from jaxsoft.compile_cache import cached_jit
    from jaxsoft.geometry import se3_inverse

    # traced once per machine, not per process (jaxsoft.compile_cache.cached_jit)
    @cached_jit(static_argnames=("model", "iters", "polish_iters", "loss"))
    def core(T_A_a, T_B_b, i, j, w_motion, w_sample, X_s, Y_s, c, *, model, iters, polish_iters, loss):
        if model == "deltas":
            A = delta_transforms(T_A_a, i, j)
            B = delta_transforms(T_B_b, i, j)
            # Both directions of every motion, as in the start (_starts)
            A = jnp.concatenate([A, se3_inverse(A)])
            B = jnp.concatenate([B, se3_inverse(B)])
            w_rows = jnp.concatenate([w_motion, w_motion])
        else:  # "poses" fits the samples; its program does not depend on the motions
            A = B = None
            w_rows = w_sample
        out = rf.refine(model, T_A_a, T_B_b, A, B, w_rows, X_s, Y_s, iters=iters, polish_iters=polish_iters,
                        loss=loss, c=c)
        if model == "poses" and polish_iters == 0:  # a weighted polish follows: its noise estimate
            return out, nz.noise_components(out.X, out.Y, T_A_a, T_B_b)
        return out, None

    weighted = cached_jit(nz.polish_weighted, static_argnames=("iters", "loss"))
    return core, weighted


_JITTED = None


def _jitted():
    global _JITTED  # a cache of compiled functions, not state: results never depend on it
    if _JITTED is None:
        _JITTED = _jit_core()
    return _JITTED


_DEFAULT_NORMALS: dict = {}
_DRAWS = None


def _draws():
    """The jitted draws of the restarts' Gaussian quaternions: from a key, and from the
    default key's seed 0 (a stored program, :func:`jaxsoft.compile_cache.cached_jit`:
    no eager key and no tracing in a later process). Built on first use."""
    global _DRAWS  # a cache of compiled functions, like _JITTED
    if _DRAWS is None:
        import jax

        from jaxsoft.compile_cache import cached_jit

        def from_key(key, *, n, dtype):
            return jax.random.normal(key, (n, 4), dtype)

        def from_seed(seed, *, n, dtype):
            return jax.random.normal(jax.random.key(seed), (n, 4), dtype)

        _DRAWS = (jax.jit(from_key, static_argnames=("n", "dtype")),
                  cached_jit(from_seed, static_argnames=("n", "dtype")))
    return _DRAWS


def random_rotations(key, n: int, dtype) -> np.ndarray:
    """n rotations uniform on SO(3), normalised Gaussian quaternions drawn by
    ``jax.random.normal(key, (n, 4), dtype)``; ``key`` a JAX key or an int seed (that of
    ``jax.random.key(seed)``; None: 0, whose draw is made once per process and count).
    -> (n, 3, 3) float64."""
    if n == 0:
        return np.zeros((0, 3, 3))
    key = 0 if key is None else key
    if isinstance(key, (int, np.integer)) and not -2**31 <= key < 2**31:
        import jax

        key = jax.random.key(int(key))  # beyond int32: eager JAX's 64-bit path
    if not isinstance(key, (int, np.integer)):
        return quat_to_matrix(np.asarray(_draws()[0](key, n=n, dtype=dtype), np.float64))
    q = _DEFAULT_NORMALS.get((n, dtype)) if key == 0 else None
    if q is None:
        q = np.asarray(_draws()[1](np.int32(key), n=n, dtype=dtype), np.float64)
        if key == 0:
            _DEFAULT_NORMALS[(n, dtype)] = q  # a cached constant, like _JITTED
    return quat_to_matrix(q)


def _starts(T_A_a, T_B_b, mo: "Motions", model: str, R_r):
    """The closed-form start (Park-Martin on both directions of the used motions, then
    T_A_B by Eq. 3.3) and one start per rotation of R_r (r, 3, 3): its translation for
    ``"deltas"``, T_A_B's rotation and both translations for ``"poses"`` (NumPy float64).
    -> X0 (4, 4), X_s, Y_s (r + 1, 4, 4), X0 first."""
    A = np.concatenate([mo.A, se3_inverse(mo.A)])
    B = np.concatenate([mo.B, se3_inverse(mo.B)])
    w_m = np.tile(mo.used.astype(np.float64), 2)
    w_s = mo.sample_used.astype(np.float64)
    X0 = cf.park_martin(A, B, w_m)
    Y0 = cf.frame_relation(T_A_a, T_B_b, X0, w_s)
    if model == "deltas":
        X_r = make_transform(R_r, cf.axxb_translation(A, B, R_r, w_m))
        Y_r = np.broadcast_to(Y0, X_r.shape)
    else:
        R_Y = cf.frame_rotation(T_A_a, T_B_b, R_r, w_s)
        t_X, t_Y = cf.axyb_translations(T_A_a, T_B_b, R_Y, w_s)
        X_r, Y_r = make_transform(R_r, t_X), make_transform(R_Y, t_Y)
    return X0, np.concatenate([X0[None], X_r]), np.concatenate([Y0[None], Y_r])


class Motions(NamedTuple):
    """The motions of a calibration (m of them) and which samples and motions it uses.

    i, j: (m,) sample indices of each motion; A, B: (m, 4, 4) delta transforms of sensors
    a and b (Eq. 3.5); small: (m,) rotating less than the minimum; outlier: (m,) rejected
    by the screw-angle check; used: (m,) neither; sample_used: (n,) samples kept.
    """

    i: np.ndarray
    j: np.ndarray
    A: np.ndarray
    B: np.ndarray
    small: np.ndarray
    outlier: np.ndarray
    used: np.ndarray
    sample_used: np.ndarray


class Assessment(NamedTuple):
    """What the data can determine: the diagnostic, warnings, and why it is degenerate (if)."""

    diagnostic: Observability
    warnings: list
    degenerate: list


class Solution(NamedTuple):
    """The jitted solve's answer (float64): X, Y = T_A_B, the Park-Martin start, the best
    restart and each restart's cost, the weighting used and its variance components."""

    X: np.ndarray
    Y: np.ndarray
    X_closed_form: np.ndarray
    best_restart: int
    restart_costs: np.ndarray
    weighting: str
    variances: np.ndarray | None
    noise_ratio: float | None = None  # RMS whitened residual under a given noise model


def check_options(model, robust, noise, n_restarts, *, min_motion_deg=1.0, screw_tol_deg=None, robust_scale=3.0,
                  iters=10, polish_iters=10):
    """Validate the options of :func:`calibrate_sensors`; returns ``noise`` normalised."""
    from jaxsoft.validate import integer_problem, number_problem

    for name, value, problem in [
            ("n_restarts", n_restarts, integer_problem(n_restarts, 1)),
            ("iters", iters, integer_problem(iters, 1)), ("polish_iters", polish_iters, integer_problem(polish_iters, 0)),
            ("min_motion_deg", min_motion_deg, number_problem(min_motion_deg, 0, 180)),
            ("robust_scale", robust_scale, number_problem(robust_scale, 0, lo_open=True)),
            ("screw_tol_deg", screw_tol_deg,
             None if screw_tol_deg is None else number_problem(screw_tol_deg, 0, 180, lo_open=True))]:
        if problem:
            raise InputDataError(f"{name}: {problem}")
    if model not in MODELS:
        raise InputDataError(f"model must be one of {', '.join(MODELS)}, not {model!r}")
    if robust not in ROBUST_LOSSES:
        raise InputDataError(f"robust must be one of {', '.join(ROBUST_LOSSES)}, not {robust!r}")
    if noise is not None and noise != "auto":
        if model != "poses" or isinstance(noise, str):
            raise InputDataError("noise must be 'auto', None or two SensorNoise (model='poses' only), "
                                 f"not {noise!r} with model={model!r}")
        noise = tuple(SensorNoise(*m) for m in noise)
        if len(noise) != 2 or any(m.frame not in NOISE_FRAMES or number_problem(m.sigma_rot_rad, 0, lo_open=True)
                                  or number_problem(m.sigma_trans_m, 0, lo_open=True) for m in noise):
            raise InputDataError("noise must be two SensorNoise(sigma_rot_rad > 0, sigma_trans_m > 0, frame) "
                                 f"with frame one of {', '.join(NOISE_FRAMES)}, not {noise!r}")
    return noise


def select_motions(T_A_a, T_B_b, pairs: str, min_motion_deg: float, screw_tol_deg: float | None) -> Motions:
    """Step 2: the motions between the ``pairs`` of samples, and those worth using."""
    n = T_A_a.shape[0]
    i, j = motion_pairs(n, pairs)
    A = delta_transforms(T_A_a, i, j)
    B = delta_transforms(T_B_b, i, j)
    angle = np.maximum(rotation_angle(A[:, :3, :3]), rotation_angle(B[:, :3, :3]))
    small = angle < np.radians(min_motion_deg)
    outlier = np.zeros_like(small)
    if screw_tol_deg is not None:
        outlier = screw_angle_gap(A, B) > np.radians(screw_tol_deg)
    sample_used = np.ones(n, bool)
    if outlier.any():
        # a sample is an outlier when at least half of the motions it takes part in are
        n_in = np.bincount(i, minlength=n) + np.bincount(j, minlength=n)
        n_bad = np.bincount(i[outlier], minlength=n) + np.bincount(j[outlier], minlength=n)
        sample_used = ~((n_bad > 0) & (2 * n_bad >= n_in))
    return Motions(i, j, A, B, small, outlier, ~small & ~outlier, sample_used)


def assess(mo: Motions, model: str, min_motion_deg: float, screw_tol_deg: float | None) -> Assessment:
    """Step 3: observability of the used motions, warnings, and reasons the data is degenerate."""
    warnings: list[str] = []
    degenerate: list[str] = []
    small, outlier = mo.small, mo.outlier
    if small.mean() >= WARN_SMALL_FRACTION:  # fewer are only counted (diagnostic.n_small)
        rows = format_rows(np.unique(np.r_[mo.i[small], mo.j[small]]))
        warnings.append(f"{int(small.sum())} of {small.size} motions rotate less than {min_motion_deg:g} deg "
                        f"and are not used (motions between {rows})")
    if outlier.any():
        warnings.append(f"{int(outlier.sum())} motions rejected by the screw-angle check "
                        f"(|angle(A) - angle(B)| > {screw_tol_deg:g} deg)"
                        + (f"; samples dropped: {format_rows(np.nonzero(~mo.sample_used)[0])}"
                           if model == "poses" and not mo.sample_used.all() else ""))
    diag = observability(mo.A, mo.used, int(small.sum()), int(outlier.sum()))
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
    if model == "poses" and mo.sample_used.sum() < 3:
        degenerate.append(f"only {int(mo.sample_used.sum())} samples left after outlier rejection")
    return Assessment(diag, warnings, degenerate)


def solve(T_A_a, T_B_b, mo: Motions, *, model, n_restarts, key, robust, robust_scale, noise, iters,
          polish_iters) -> Solution:
    """Step 4: closed form, restarts and refinement in one jitted call, then (``"poses"``
    with a noise model) the weighted polish; in JAX's default float precision."""
    import jax
    import jax.numpy as jnp

    dtype = np.dtype(jnp.result_type(float))  # float32, or float64 under jax_enable_x64
    core, weighted = _jitted()
    X0, X_s, Y_s = _starts(T_A_a, T_B_b, mo, model, random_rotations(key, int(n_restarts) - 1, dtype))
    # Padded to the buckets with identity poses and motions of weight 0 (NumPy here: no
    # eager JAX operations, each a dispatch of its own).
    nb = sample_bucket(T_A_a.shape[0])
    mb = motion_bucket(nb, mo.i.size)
    args = (_padded(T_A_a.astype(dtype), nb, np.eye(4)), _padded(T_B_b.astype(dtype), nb, np.eye(4)))
    sample_used = _padded(mo.sample_used, nb, False)
    weigh = model == "poses" and noise is not None and not (
        noise == "auto" and mo.sample_used.sum() < MIN_SAMPLES_NOISE_ESTIMATE)
    motions = ((_padded(mo.i, mb, 0), _padded(mo.j, mb, 0), _padded(mo.used.astype(dtype), mb, 0.0))
               if model == "deltas" else (None, None, None))
    out, comps = core(
        *args, *motions, sample_used.astype(dtype), X_s.astype(dtype), Y_s.astype(dtype),
        np.asarray(robust_scale, dtype), model=model, iters=int(iters), polish_iters=0 if weigh else int(polish_iters),
        loss=robust)
    Xj, Yj = out.X, out.Y
    r_k, G_k = comps if comps is not None else (None, None)
    weighting, v = "scales", None
    if weigh:
        w_s = sample_used.astype(dtype)
        tiny = float(10.0 * np.finfo(np.dtype(dtype)).eps) ** 2
        for _ in range(NOISE_ROUNDS if noise == "auto" else 1):
            if noise == "auto":
                v = estimate_noise(*jax.device_get((r_k, G_k)), sample_used)  # one transfer
                weighting = "estimated noise"
            else:
                v = np.asarray(noise_variances(*noise))
                weighting = "noise model"
            v = np.maximum(v, 0.0)
            v[0] = max(v[0], tiny) if v[:4].sum() <= tiny else v[0]
            v[4] = max(v[4], tiny)
            Xj, Yj, _, r_k, G_k = weighted(*args, w_s, Xj, Yj, np.asarray(v, dtype), G_k, iters=int(polish_iters),
                                           loss=robust, c=np.asarray(robust_scale, dtype))
    # everything the host needs in one transfer (each np.asarray of a device array waits and copies)
    given = weighting == "noise model"
    Xj, Yj, best, costs, r_k, G_k = jax.device_get(
        (Xj, Yj, out.best, out.restart_costs) + ((r_k, G_k) if given else (None, None)))
    ratio = consistency.noise_ratio(r_k, G_k, v, sample_used) if given else None  # does it explain the residuals?
    X = orthonormalise(np.asarray(Xj, np.float64))
    # "deltas" fits X alone: T_A_B by Eq. 3.3 from it, in float64
    Y = orthonormalise(np.asarray(Yj, np.float64)) if model == "poses" else cf.frame_relation(
        T_A_a, T_B_b, X, mo.sample_used)
    return Solution(X, Y, X0, int(best), np.asarray(costs, np.float64), weighting, v, ratio)


def make_result(T_A_a, T_B_b, mo: Motions, ev: Assessment, sol: Solution, *, model, pairing, robust,
                names=("T_A_a", "T_B_b")) -> CalibrationResult:
    """Step 5: the float64 residuals of the solution, the judgement of the fit (not of
    degenerate data: its status says so already) and the result."""
    rot_m, trans_m = motion_residuals(mo.A, mo.B, sol.X)
    rot_s, trans_s = sample_residuals(T_A_a, T_B_b, sol.X, sol.Y)
    with np.errstate(over="ignore", invalid="ignore"):
        rms = (np.sqrt(np.mean(rot_m[mo.used] ** 2)), np.sqrt(np.mean(trans_m[mo.used] ** 2)))
    if not all(np.all(np.isfinite(x)) for x in (sol.X, sol.Y, rot_m, trans_m, rot_s, trans_s, *rms)):
        # finite poses, a non-finite answer: only positions are unbounded, they overflowed
        far = [float(np.max(np.abs(T[:, :3, 3]))) for T in (T_A_a, T_B_b)]
        k = int(far[1] > far[0])
        raise InputDataError(f"{names[k]}: positions up to {far[k]:.3g} m are too large to compute with (the "
                             "solve overflows): check the position columns and their units (metres)")
    judged = None if ev.degenerate or not mo.used.any() else consistency.judge(
        T_A_a, T_B_b, mo.i, mo.j, mo.A, mo.B, mo.used, mo.sample_used, sol.X, noise_ratio_=sol.noise_ratio,
        names=names, residuals=(rot_m, trans_m))
    bad = list(judged.reasons + judged.causes) if judged is not None and judged.reasons else []
    if bad:
        logger.warning("calibration inconsistent: %s", "; ".join(bad))
    status = ("degenerate" if ev.degenerate else "inconsistent" if bad else "warning" if ev.warnings else "ok")
    v = sol.variances
    return CalibrationResult(
        X=sol.X, T_A_B=sol.Y, pairs=np.stack([mo.i, mo.j], -1), motion_used=mo.used,
        motion_rot_err_deg=np.degrees(rot_m), motion_trans_err_mm=1e3 * trans_m,
        rms_rot_deg=float(np.degrees(rms[0])), rms_trans_mm=float(1e3 * rms[1]),
        sample_rot_err_deg=np.degrees(rot_s), sample_trans_err_mm=1e3 * trans_s,
        diagnostic=ev.diagnostic, status=status, warnings=tuple(ev.degenerate + bad + ev.warnings), model=model,
        pairing=pairing, robust=robust, best_restart=sol.best_restart, weighting=sol.weighting,
        noise_sigma=None if v is None else {k: float(np.sqrt(x)) for k, x in zip(NOISE_COMPONENTS, v)},
        restart_costs=sol.restart_costs, X_closed_form=sol.X_closed_form,
        consistency=None if judged is None else judged.to_dict())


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
    names: tuple[str, str] = ("T_A_a", "T_B_b"),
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
        rotations), solved in one vmapped call; key: ``jax.random`` key or an int seed
        (``jax.random.key(seed)``'s draw; default 0).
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
    names: what to call the two streams in messages (the CLI passes the file names).

    A fit that does not explain its data (residuals far beyond sensor noise, or an X that
    does not predict held-out motions: :mod:`jaxsoft.calibration.consistency`) is returned
    with ``status == "inconsistent"``, the reasons and likely causes first in ``warnings``
    (logged too) and the numbers in ``consistency``; it is never ``"ok"``.
    """
    noise = check_options(model, robust, noise, n_restarts, min_motion_deg=min_motion_deg,
                          screw_tol_deg=screw_tol_deg, robust_scale=robust_scale, iters=iters,
                          polish_iters=polish_iters)
    T_A_a, T_B_b = check_pair(T_A_a, T_B_b)
    with np.errstate(over="ignore", invalid="ignore"):  # huge positions: the result is checked for overflow
        return _calibrate(T_A_a, T_B_b, noise, model=model, pairs=pairs, n_restarts=n_restarts, key=key,
                          robust=robust, robust_scale=robust_scale, screw_tol_deg=screw_tol_deg,
                          min_motion_deg=min_motion_deg, iters=iters, polish_iters=polish_iters, strict=strict,
                          names=names)


def _calibrate(T_A_a, T_B_b, noise, *, model, pairs, n_restarts, key, robust, robust_scale, screw_tol_deg,
               min_motion_deg, iters, polish_iters, strict, names) -> CalibrationResult:
    """Steps 2-5 of :func:`calibrate_sensors` on checked input."""
    mo = select_motions(T_A_a, T_B_b, pairs, min_motion_deg, screw_tol_deg)
    ev = assess(mo, model, min_motion_deg, screw_tol_deg)
    if ev.degenerate and strict:
        raise DegenerateDataError("; ".join(ev.degenerate))
    if not mo.used.any():  # non-strict and nothing usable: fit every motion, to stay finite
        mo = mo._replace(used=np.ones_like(mo.used))
    sol = solve(T_A_a, T_B_b, mo, model=model, n_restarts=n_restarts, key=key, robust=robust,
                robust_scale=robust_scale, noise=noise, iters=iters, polish_iters=polish_iters)
    return make_result(T_A_a, T_B_b, mo, ev, sol, model=model, pairing=resolve_pairing(T_A_a.shape[0], pairs),
                       robust=robust, names=names)
