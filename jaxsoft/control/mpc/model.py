"""The MPC's joint prediction model, compiled from the response parameters in its gains.

The low-order response of :mod:`jaxsoft.control.response_model` (lag ``tau_s``, natural
frequency ``omega_rad_s``, damping ratio ``zeta``, per joint) is discretised over one
control tick (zero-order hold, exact) and given a bias state per joint: the joint behaves
as if commanded ``u + b``. The bias is what the low-order model misses in steady state: a
joint held off its command by gravity, which the joint controller's integral then removes
over ``bias_time_constant_s`` (so the bias decays at that rate). Estimated by the
observer and predicted over the horizon, it makes the prediction offset-free in joint
space (offset-free MPC with an input disturbance): the plan commands past the target by
the sag while it lasts, and no longer once the integral has removed it.

Everything is JAX, so the model is built from traced gains inside the jitted servo (once,
in the law's ``init``): new response parameters or weights do not recompile.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

_C = jnp.array([0.0, 1.0, 0.0, 0.0])  # the joint angle is the second state


class PredictionModel(NamedTuple):
    """The compiled joint model over a horizon of N ticks (n joints, state size 4).

    A (n, 4, 4), B (n, 4): one tick of the augmented joint model; F (n, N, 4), G (n, N, N):
    the joint angles after each of the next N ticks, ``q[k] = F[:, k] . x + sum_i G[:, k, i]
    U[i]`` (G lower triangular); L (n, 4): the observer's steady-state Kalman gain;
    approach (N,): how much of the tip's error now the goal keeps at each tick, for a small
    error; approach_large (N,): the same for an error well beyond approach_error (), [m]
    (:func:`approach_weights` blends them by the error's size); offset_gain
    (): the tip-offset filter's gain per tick, offset_fast_error () [m]: the scale of the
    offset change beyond the noise gate by which it is followed at once (0: never;
    :func:`offset_step`); spread_gain (): how fast the gate's noise spread moves per tick;
    integral_gain (): the tip-error integral's gain per tick (``dt /
    integral_time_constant_s``; 0: off). L_fast (n, 4), fast_error () [rad]: the
    observer's gain for a miss well beyond the noise gate and that miss's scale
    (:func:`observer_gain_for`); innovation_var (n,) [rad^2]: the variance of the
    measured angles' miss of the prediction under noise alone (the gate's unit).
    """

    A: jax.Array
    B: jax.Array
    F: jax.Array
    G: jax.Array
    L: jax.Array
    L_fast: jax.Array
    fast_error: jax.Array
    innovation_var: jax.Array
    approach: jax.Array
    approach_large: jax.Array
    approach_error: jax.Array
    offset_gain: jax.Array
    offset_fast_error: jax.Array
    spread_gain: jax.Array
    integral_gain: jax.Array


def expm(M, order: int = 10):
    """exp(M) of a small matrix (..., s, s): Taylor series after scaling below 1/2, then
    squaring (as many squarings as the norm needs, so any control period is exact)."""
    norm = jnp.max(jnp.sum(jnp.abs(M), -2), -1)
    squarings = jnp.clip(jnp.ceil(jnp.log2(jnp.maximum(norm, 1e-30))) + 2, 0, 40).astype(jnp.int32)
    X = M / (2.0 ** squarings.astype(M.dtype))[..., None, None]
    eye = jnp.broadcast_to(jnp.eye(M.shape[-1], dtype=M.dtype), M.shape)
    E, term = eye, eye
    for k in range(1, order + 1):
        term = term @ X / k
        E = E + term
    return jax.lax.fori_loop(0, jnp.max(squarings), lambda i, E: jnp.where((i < squarings)[..., None, None],
                                                                           E @ E, E), E)


def joint_matrices(tau, omega, zeta, bias_tau, dt):
    """One tick ``dt`` [s] of the augmented joint model: A (n, 4, 4), B (n, 4), from the
    response parameters (n,) each (zero-order hold: the ``(p, q, q', u)`` block
    exponential) and the bias's decay time ``bias_tau`` [s] (the bias enters like the
    command, held over the tick)."""
    n = tau.shape[0]
    z, o = jnp.zeros_like(tau), jnp.ones_like(tau)
    # Continuous (p, q, q') with input u: p' = (u - p) / tau, q'' = omega^2 (p - q) - 2 zeta omega q'.
    A_c = jnp.stack([jnp.stack([-1.0 / tau, z, z], -1), jnp.stack([z, z, o], -1),
                     jnp.stack([omega**2, -omega**2, -2.0 * zeta * omega], -1)], -2)
    B_c = jnp.stack([1.0 / tau, z, z], -1)
    M = jnp.zeros((n, 4, 4), tau.dtype).at[:, :3, :3].set(A_c).at[:, :3, 3].set(B_c)
    E = expm(M * dt)
    A = jnp.zeros((n, 4, 4), tau.dtype).at[:, :3, :].set(E[:, :3, :]).at[:, 3, 3].set(jnp.exp(-dt / bias_tau))
    B = jnp.zeros((n, 4), tau.dtype).at[:, :3].set(E[:, :3, 3])
    return A, B


def horizon_matrices(A, B, horizon: int):
    """F (n, N, 4), G (n, N, N) of the joint prediction from the per-tick A (n, 4, 4), B (n, 4)."""

    def power(P, _):
        P = jnp.einsum("jab,jbc->jac", A, P)
        return P, P

    eye = jnp.broadcast_to(jnp.eye(4, dtype=A.dtype), A.shape)
    _, P = jax.lax.scan(power, eye, None, length=horizon)                   # A^(k+1), (N, n, 4, 4)
    F = jnp.einsum("a,kjab->jkb", _C, P)
    P0 = jnp.concatenate([eye[None], P[:-1]])                               # A^k
    h = jnp.einsum("a,kjab,jb->jk", _C, P0, B)                              # impulse response (n, N)
    k = jnp.arange(horizon)
    lag = k[:, None] - k[None, :]
    G = jnp.where(lag >= 0, h[:, jnp.clip(lag, 0, horizon - 1)], 0.0)
    return F, G


def observer_gain(A, B, disturbance, bias_drift, noise, iterations: int = 400):
    """Steady-state Kalman gain (n, 4) of each joint's state from its measured angle: a
    command disturbance of sigma ``disturbance`` [rad] per tick, a bias random walk of
    sigma ``bias_drift`` [rad] per tick, measurement noise of sigma ``noise`` [rad] (the
    Riccati recursion run to convergence). Used as ``x += L (q_meas - q_pred)``. With it
    (a tuple) the innovation's variance (n,) [rad^2]: how far the measured angle misses
    the prediction when the joint does what the model says and the sensor's noise is
    ``noise`` (``C P C^T + noise^2``, P the predicted covariance)."""
    n = B.shape[0]
    Q = (jnp.einsum("ja,jb->jab", B, B) * disturbance**2
         + jnp.zeros((n, 4, 4), A.dtype).at[:, 3, 3].set(bias_drift**2) + 1e-12 * jnp.eye(4, dtype=A.dtype))

    def riccati(_, P):
        P = jnp.einsum("jab,jbc,jdc->jad", A, P, A) + Q
        K = jnp.einsum("jab,b->ja", P, _C) / (jnp.einsum("a,jab,b->j", _C, P, _C) + noise**2)[:, None]
        return P - jnp.einsum("ja,jb->jab", K, jnp.einsum("a,jab->jb", _C, P))

    P = jax.lax.fori_loop(0, iterations, riccati, jnp.broadcast_to(jnp.eye(4, dtype=A.dtype) * noise**2, (n, 4, 4)))
    P = jnp.einsum("jab,jbc,jdc->jad", A, P, A) + Q
    S = jnp.einsum("a,jab,b->j", _C, P, _C) + noise**2
    return jnp.einsum("jab,b->ja", P, _C) / S[:, None], S


def decay(dt, tau, horizon: int):
    """exp(-t_k / tau) at the horizon's ticks t_k = (k + 1) dt; zeros for tau = 0. (N,)"""
    t = dt * jnp.arange(1, horizon + 1)
    return jnp.where(tau > 0, jnp.exp(-t / jnp.where(tau > 0, tau, 1.0)), 0.0)


@partial(jax.jit, static_argnames="dt")  # eager, its Riccati loop and scans compiled op by op: seconds
def prediction_model(gains, dt: float) -> PredictionModel:
    """Compile an :class:`~jaxsoft.control.laws.mpc.MPCGains` for control ticks of ``dt`` [s]."""
    f = jnp.float32
    tau, omega, zeta = (jnp.asarray(getattr(gains, k), f) for k in ("tau_s", "omega_rad_s", "zeta"))
    A, B = joint_matrices(tau, omega, zeta, jnp.asarray(gains.bias_time_constant_s, f), dt)
    F, G = horizon_matrices(A, B, gains.horizon)
    deg = jnp.pi / 180.0
    L, S = observer_gain(A, B, jnp.asarray(gains.disturbance_deg, f) * deg, jnp.asarray(gains.bias_drift_deg, f) * deg,
                         jnp.asarray(gains.joint_noise_deg, f) * deg)
    fast = jnp.asarray(gains.observer_fast_error_deg, f) * deg
    L_fast, _ = observer_gain(A, B, jnp.where(fast > 0, fast, 1.0), jnp.asarray(gains.bias_drift_deg, f) * deg,
                              jnp.asarray(gains.joint_noise_deg, f) * deg)
    return PredictionModel(A=A, B=B, F=F, G=G, L=L, L_fast=L_fast, fast_error=fast, innovation_var=S,
                           approach=decay(dt, jnp.asarray(gains.approach_time_constant_s, f),
                                                                   gains.horizon),
                           approach_large=decay(dt, jnp.asarray(gains.approach_large_time_constant_s, f), gains.horizon),
                           approach_error=jnp.asarray(gains.approach_error_m, f),
                           offset_gain=1.0 - jnp.exp(-dt / jnp.asarray(gains.offset_time_constant_s, f)),
                           offset_fast_error=jnp.asarray(gains.offset_fast_error_m, f),
                           spread_gain=jnp.asarray(dt / SPREAD_TIME_S, f),
                           integral_gain=integral_gain(jnp.asarray(gains.integral_time_constant_s, f), dt))


def integral_gain(time_constant, dt):
    """The tip-error integral's gain per tick, ``dt / time_constant``; 0 for a time constant of 0 (off)."""
    return jnp.where(time_constant > 0, dt / jnp.where(time_constant > 0, time_constant, 1.0), 0.0)


def approach_weights(model: PredictionModel, e_p):
    """The approach (N,) for a tip position error ``e_p`` (3,) [m]: ``model.approach`` for an
    error well below ``model.approach_error``, ``model.approach_large`` well beyond it,
    blended by ``w = |e|^2 / (|e|^2 + approach_error^2)`` (a step's large error is closed at
    its own rate; one near the noise level is not chased)."""
    e2 = jnp.sum(e_p * e_p)
    w = e2 / (e2 + model.approach_error**2)
    return (1.0 - w) * model.approach + w * model.approach_large


# The noise gate of the fast estimators, a chi-square test of the innovation against the
# variance it has under noise alone: a miss opens the gate only beyond GATE_CHI2 times that
# variance (1 degree of freedom: 1e-4 of noise-only misses exceed 15.1; 3, for the tip
# offset's position: 16.3 exceed it at 1e-3), and only the part beyond the gate counts.
GATE_CHI2_1 = 15.1
GATE_CHI2_3 = 16.3
CHI2_3_MEDIAN = 2.366  # the median of chi-square with 3 degrees of freedom
SPREAD_TIME_S = 2.0  # the offset gate's spread moves by dt / this per tick (a 40-tick memory at 20 Hz)


def gated_weight(miss2, gate2, e0):
    """``w = rho^2 / (rho^2 + e0^2)`` of the squared miss beyond the gate, ``rho^2 =
    max(miss2 - gate2, 0)`` (0 inside the gate, so noise of the declared size never opens
    it; 0 for ``e0`` 0: off)."""
    rho2 = jnp.maximum(miss2 - gate2, 0.0)
    return jnp.where(e0 > 0, rho2 / (rho2 + jnp.where(e0 > 0, e0, 1.0) ** 2), 0.0)


def offset_step(model: PredictionModel, offset, d, spread):
    """The tip offset (6,) and the noise's spread () after one tick with the measured
    offset ``d`` (6,): low-passed at ``model.offset_gain``, blended to ``d`` itself by
    :func:`gated_weight` of the position change ``c = d[:3] - offset[:3]`` beyond the
    noise gate (e0 = ``model.offset_fast_error``; 0: plain low-pass). The gate is a
    chi-square test of |c|^2 against its spread under noise: ``spread`` [m^2] tracks the
    median of |c|^2 (a quantile estimate, moving by ``model.spread_gain`` per tick, so a
    step's large changes shift it little and doubled noise widens the gate as much), and
    the gate is ``GATE_CHI2_3 / CHI2_3_MEDIAN`` times it; the spread starts at the gate
    ``e0`` (:func:`offset_spread0`). The offset is the model error at the arm's configuration: along a step the
    configuration sweeps, and so does the error (Kaa's perturbed arms: 100-200 mm over a
    step), faster than a filter made for the tracker's noise follows; a filtered offset
    then lags, the MPC's tip estimate is off by as much, and the plan overshoots while it
    believes the tip short of the target and stops short when it believes it there. Noise
    (of any size the spread has seen) does not open the gate."""
    c = d[:3] - offset[:3]
    c2 = jnp.sum(c * c)
    w = gated_weight(c2, GATE_CHI2_3 / CHI2_3_MEDIAN * spread, model.offset_fast_error)
    gain = model.offset_gain + (1.0 - model.offset_gain) * w
    spread = spread * (1.0 + model.spread_gain * jnp.where(c2 > spread, 1.0, -1.0))
    return offset + gain * (d - offset), spread


def offset_spread0(model: PredictionModel):
    """The offset gate's spread before any measurement: the gate at ``offset_fast_error``."""
    return model.offset_fast_error**2 * CHI2_3_MEDIAN / GATE_CHI2_3


def observer_gain_for(model: PredictionModel, miss):
    """The observer's gain (n, 4) for the measured angles' miss ``miss`` (n,) [rad] of the
    prediction: ``model.L`` for a miss near the noise, ``model.L_fast`` for one well beyond
    ``model.fast_error``, blended per joint by :func:`gated_weight` of the miss beyond the
    noise gate (``GATE_CHI2_1`` times the innovation's variance under noise, from the
    declared ``joint_noise_deg``: the sensor's noise never opens it). The joint model is
    independent per joint; in a step the arm's coupled dynamics swing the distal joints
    tens of percent past what it predicts (Kaa: 5-17 deg), and a gain made for the
    sensor's noise would let the estimate, and the plan's prediction from it, lag that by
    as much. (``fast_error`` 0: ``model.L`` always.)"""
    w = gated_weight(miss**2, GATE_CHI2_1 * model.innovation_var, model.fast_error)
    return model.L + w[:, None] * (model.L_fast - model.L)
