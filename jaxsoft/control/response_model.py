"""A low-order model of a soft arm's joint response to its commands, and fitting it.

The MPC (``jaxsoft.control.mpc``) predicts how each joint follows its command with the
smallest model that shows the three things a soft joint under its joint controller does
(Sec. 2.2, and the simulated arm of ``jaxsoft.sim.plant``): the bladders fill with a lag,
the joint swings on its compliance about the pressure's equilibrium angle, and the
controller brings it to the command in the end (unit static gain). Per joint, in
continuous time:

    p' = (u - p) / tau                         pressure equilibrium angle p [rad], lag tau [s]
    q'' = omega^2 (p - q) - 2 zeta omega q'     spring-damper of natural frequency omega
                                                [rad/s] and damping ratio zeta [-]

That is the general stable third-order response without zeros and with unit gain (a
proportional term of the joint controller only moves its poles). What it leaves out is
the integral's slow tail, which removes the gravity sag over seconds: the MPC's tip
feedback absorbs it.

with the command ``u`` held between control ticks (zero-order hold, as the joint
controller receives it). State ``x = (p, q, q')`` per joint; at rest on a command u it is
``(u, u, 0)``. Joints are modelled independently: the coupling between them (inertia,
gravity) is what the fit averages out and what the MPC's tip feedback corrects.

:func:`fit_response` identifies ``tau, omega, zeta`` per joint from a log of commands and
measured joint angles (Levenberg-Marquardt on the simulated response, a few starts), so a
lab can fit its own arm; :func:`read_response_csv` reads such a log. Errors name the file
and the line.
"""

from __future__ import annotations

import csv
import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.errors import ConfigError, InputDataError
from jaxsoft.reading import is_number

MIN_TAU_S = 1e-3  # below this the lag is no lag: the model stays well conditioned
FIELDS = ("tau_s", "omega_rad_s", "zeta")


@dataclass(frozen=True)
class ResponseModel:
    """Per-joint response parameters, each (n,): ``tau_s`` [s], ``omega_rad_s`` [rad/s],
    ``zeta`` [-] (see the module docstring)."""

    tau_s: np.ndarray
    omega_rad_s: np.ndarray
    zeta: np.ndarray

    def __post_init__(self):
        for name in FIELDS:
            object.__setattr__(self, name, np.asarray(getattr(self, name), float).reshape(-1))

    @property
    def n_joints(self) -> int:
        return int(self.tau_s.shape[0])

    def validate(self, n_joints: int, source: str = "response model") -> "ResponseModel":
        """Shapes and ranges; returns self. Raises ConfigError naming the field."""
        for name, lo in (("tau_s", MIN_TAU_S), ("omega_rad_s", 1e-6), ("zeta", 1e-6)):
            v = getattr(self, name)
            if v.shape != (n_joints,) or not np.all(np.isfinite(v)) or np.any(v < lo):
                raise ConfigError(source, name, f"expected {n_joints} finite numbers >= {lo:g}, got {v.tolist()}")
        return self

    def to_dict(self) -> dict:
        return {k: getattr(self, k).tolist() for k in FIELDS}

    def replace(self, **changes) -> "ResponseModel":
        return dataclasses.replace(self, **changes)


def continuous_matrices(tau, omega, zeta) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of one joint's state ``(p, q, q')``: (3, 3), (3,)."""
    A = np.array([[-1.0 / tau, 0.0, 0.0],
                  [0.0, 0.0, 1.0],
                  [omega**2, -(omega**2), -2.0 * zeta * omega]])
    B = np.array([1.0 / tau, 0.0, 0.0])
    return A, B


def _expm(M, order: int = 12) -> np.ndarray:
    """exp(M) of a small matrix by scaling and squaring a Taylor series (float64): scaled
    to a norm below 1/8, where 12 terms are exact to rounding. scipy's Pade expm took
    milliseconds per 4 x 4 call here, and the fit makes thousands."""
    M = np.asarray(M, float)
    norm = np.abs(M).sum(axis=0).max()
    squarings = max(0, int(np.ceil(np.log2(norm))) + 3) if norm > 0 else 0
    X = M / 2.0**squarings
    E = np.eye(X.shape[0])
    term = E
    for k in range(1, order + 1):
        term = term @ X / k
        E = E + term
    for _ in range(squarings):
        E = E @ E
    return E


def discretize(model: ResponseModel, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-joint ZOH matrices over one control period ``dt`` [s]: A (n, 3, 3), B (n, 3)."""
    A_d, B_d = [], []
    for tau, omega, zeta in zip(model.tau_s, model.omega_rad_s, model.zeta):
        A, B = continuous_matrices(tau, omega, zeta)
        M = np.zeros((4, 4))
        M[:3, :3], M[:3, 3] = A, B
        E = _expm(M * dt)
        A_d.append(E[:3, :3])
        B_d.append(E[:3, 3])
    return np.asarray(A_d), np.asarray(B_d)


def rest_state(q):
    """The model state at rest on ``q`` (..., n): (..., n, 3) = (q, q, 0) per joint."""
    q = jnp.asarray(q)
    return jnp.stack([q, q, jnp.zeros_like(q)], -1)


def simulate_response(A_d, B_d, x0, u):
    """Joint angles under the commands ``u`` (T, n) from state ``x0`` (n, 3), with per-joint
    matrices ``A_d`` (n, 3, 3), ``B_d`` (n, 3): q (T, n), the angle *after* each command's
    period (row k follows command rows 0..k)."""

    def tick(x, uk):
        x = jnp.einsum("jab,jb->ja", A_d, x) + B_d * uk[:, None]
        return x, x[:, 1]

    return jax.lax.scan(tick, jnp.asarray(x0), jnp.asarray(u))[1]


class ResponseLog(NamedTuple):
    """Commands and measured joint angles sampled together at a fixed period.

    t_s (T,) [s], uniform; q_cmd (T, n) [rad], the command in force from each sample to
    the next; q (T, n) [rad], measured at each sample; source: where it came from (for
    messages).
    """

    t_s: np.ndarray
    q_cmd: np.ndarray
    q: np.ndarray
    source: str = "response log"

    @property
    def dt(self) -> float:
        return float(np.median(np.diff(self.t_s)))


class ResponseFit(NamedTuple):
    """The fitted model, the start angle of each joint the fit found (n,) [rad], and the
    RMS of the residual per joint (n,) [rad]."""

    model: ResponseModel
    q0: np.ndarray
    rms_rad: np.ndarray


# Starting points of the fit (omega [rad/s], zeta): slow to fast, under- to over-damped.
_STARTS = tuple((w, z) for w in (3.0, 8.0, 20.0) for z in (0.3, 0.9))
# Search box of the fit (tau [s], omega [rad/s], zeta [-]): wider than any soft joint.
FIT_BOUNDS = ((MIN_TAU_S, 5.0), (0.1, 300.0), (0.02, 20.0))


def _joint_response(theta, u, dt):
    """Measured angles the model predicts for one joint: theta = (log tau, log omega,
    log zeta, q0), at rest on q0 when the log starts; u (T,) -> (T,), sample k the angle
    before command k acts. Unit static gain: the response to ``u - q0`` from rest, plus q0."""
    import scipy.signal

    tau, omega, zeta = np.exp(theta[0]), np.exp(theta[1]), np.exp(theta[2])
    A_d, B_d = discretize(ResponseModel([tau], [omega], [zeta]), dt)
    b, a = scipy.signal.ss2tf(A_d[0], B_d[0][:, None], np.array([[0.0, 1.0, 0.0]]), np.zeros((1, 1)))
    return theta[3] + scipy.signal.lfilter(b[0], a, u - theta[3])


def _fit_joint(u, y, dt):
    """Least squares (scipy, trust region, within ``FIT_BOUNDS``) of one joint from each of
    ``_STARTS``; the best."""
    import scipy.optimize

    best = None
    lo = [np.log(b[0]) for b in FIT_BOUNDS] + [-np.inf]
    hi = [np.log(b[1]) for b in FIT_BOUNDS] + [np.inf]
    for omega, zeta in _STARTS:
        x0 = np.array([np.log(0.05), np.log(omega), np.log(zeta), y[0]])
        sol = scipy.optimize.least_squares(lambda th: _joint_response(th, u, dt) - y, x0, method="trf",
                                           bounds=(lo, hi), x_scale=np.array([1.0, 1.0, 1.0, 0.01]))
        if np.isfinite(sol.cost) and (best is None or sol.cost < best.cost):
            best = sol
    return best.x, 2.0 * best.cost


def fit_response(log: ResponseLog) -> ResponseFit:
    """Fit ``tau, omega, zeta`` of every joint to a log of commands and measured angles.

    The log should start at rest and hold its commands long enough to show each joint
    settle (steps of a few to tens of degrees, a second or more each; see
    ``benchmarks/mpc.py`` for a staircase on the simulated arm). Each joint is fitted on
    its own (nonlinear least squares on the simulated response, in float64, from
    ``len(_STARTS)`` starting points; host-side, no compile).
    """
    t, u, y = (np.asarray(a, float) for a in (log.t_s, log.q_cmd, log.q))
    if u.ndim != 2 or u.shape != y.shape or t.shape != (u.shape[0],):
        raise InputDataError(f"{log.source}: expected t (T,), q_cmd and q (T, n); got {t.shape}, {u.shape}, {y.shape}")
    if u.shape[0] < 20:
        raise InputDataError(f"{log.source}: {u.shape[0]} samples are too few to fit a response (need >= 20)")
    dt = log.dt
    fits = [_fit_joint(u[:, j], y[:, j], dt) for j in range(u.shape[1])]
    theta = np.asarray([f[0] for f in fits])
    cost = np.asarray([f[1] for f in fits])
    model = ResponseModel(tau_s=np.exp(theta[:, 0]), omega_rad_s=np.exp(theta[:, 1]),
                          zeta=np.exp(theta[:, 2]))
    return ResponseFit(model, theta[:, 3], np.sqrt(cost / u.shape[0]))


# --- the log as CSV -------------------------------------------------------------------

def _columns(n: int, unit: str) -> list[str]:
    suffix = "_deg" if unit == "deg" else ""
    return ["t_s"] + [f"q_cmd_{j}{suffix}" for j in range(n)] + [f"q_{j}{suffix}" for j in range(n)]


def write_response_csv(path, log: ResponseLog) -> Path:
    """Write ``log`` as ``t_s, q_cmd_0..q_cmd_{n-1}, q_0..q_{n-1}`` (radians), atomically."""
    from jaxsoft.files import atomic_open

    n = log.q.shape[1]
    with atomic_open(path, newline="") as f:
        w = csv.writer(f)
        w.writerow(_columns(n, "rad"))
        for row in np.column_stack([log.t_s, log.q_cmd, log.q]):
            w.writerow([f"{v:.9g}" for v in row])
    return Path(path)


def read_response_csv(path, n_joints: int | None = None) -> ResponseLog:
    """Read a log of commands and measured joint angles.

    Format: a header row ``t_s, q_cmd_0, .., q_cmd_{n-1}, q_0, .., q_{n-1}`` (radians; or
    every joint column with a ``_deg`` suffix for degrees), in any column order, then one
    row per sample at a fixed period; ``#`` lines are comments. Raises
    :class:`InputDataError` naming the file and line for a missing file or header, unknown
    or missing columns, a short row, a non-number, a NaN, time not increasing or not
    uniformly sampled, or (with ``n_joints``) the wrong number of joints.
    """
    path = Path(path)
    src = str(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise InputDataError(f"{src}: cannot read the response log ({exc.strerror or exc})") from None
    records = [(i, [c.strip() for c in rec]) for i, rec in enumerate(csv.reader(text.splitlines()), start=1)
               if rec and "".join(rec).strip() and not rec[0].lstrip().startswith("#")]
    if not records:
        raise InputDataError(f"{src}: empty; expected a header t_s, q_cmd_0.., q_0.. and one row per sample")
    line, header = records[0]
    names = [c.lower() for c in header]
    unit = "deg" if any(c.endswith("_deg") for c in names if c != "t_s") else "rad"
    n = sum(1 for c in names if c.startswith("q_cmd_"))
    if "t_s" not in names or n == 0:
        raise InputDataError(f"{src}: line {line}: expected a header with t_s, q_cmd_0.. and q_0.. columns, "
                             f"got {', '.join(header)}")
    expected = _columns(n, unit)
    unknown = [c for c in names if c not in expected]
    missing = [c for c in expected if c not in names]
    if unknown or missing:
        what = "; ".join(p for p in (f"unknown column(s) {', '.join(unknown)}" if unknown else "",
                                      f"missing {', '.join(missing)}" if missing else "") if p)
        raise InputDataError(f"{src}: line {line}: {what} (expected {', '.join(expected)}: one command and one "
                             f"measured angle per joint, all in {'degrees' if unit == 'deg' else 'radians'})")
    if len(set(names)) != len(names):
        raise InputDataError(f"{src}: line {line}: repeated column names in {', '.join(header)}")
    if n_joints is not None and n != n_joints:
        raise InputDataError(f"{src}: line {line}: the log has {n} joints, the robot {n_joints}")
    order = [names.index(c) for c in expected]
    rows, lines = [], []
    for line, cells in records[1:]:
        if len(cells) != len(names):
            raise InputDataError(f"{src}: line {line}: expected {len(names)} values, got {len(cells)}")
        try:
            vals = [float(cells[k]) for k in order]
        except ValueError:
            bad = next(cells[k] for k in order if not is_number(cells[k]))
            raise InputDataError(f"{src}: line {line}: {bad!r} is not a number") from None
        if not all(np.isfinite(vals)):
            raise InputDataError(f"{src}: line {line}: NaN or infinite value")
        rows.append(vals)
        lines.append(line)
    if len(rows) < 20:
        raise InputDataError(f"{src}: {len(rows)} data rows; a fit needs at least 20 samples")
    data = np.asarray(rows)
    dt = np.diff(data[:, 0])
    if np.any(dt <= 0):
        k = int(np.argmax(dt <= 0))
        raise InputDataError(f"{src}: line {lines[k + 1]}: t_s = {data[k + 1, 0]:g} does not increase "
                             f"(previous {data[k, 0]:g} on line {lines[k]})")
    step = float(np.median(dt))
    off = np.abs(dt - step) > 0.01 * step
    if off.any():
        k = int(np.argmax(off))
        raise InputDataError(f"{src}: line {lines[k + 1]}: sample period {dt[k]:g} s differs from the log's "
                             f"{step:g} s; the fit needs a fixed period (resample the log)")
    scale = np.pi / 180.0 if unit == "deg" else 1.0
    return ResponseLog(data[:, 0], data[:, 1:1 + n] * scale, data[:, 1 + n:] * scale, src)

