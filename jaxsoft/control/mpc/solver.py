"""A fixed-cost solver for the MPC's horizon problem: damped Gauss-Newton.

Each of a fixed number of iterations linearises the residuals
(:func:`~.prediction.linearize`: tracking, smoothness, and stiff penalties past the
rate and joint limits), reweights the tracking rows for their robust loss
(:func:`~.prediction.robust_weights`), solves the damped Gauss-Newton system, and keeps
the best of three step lengths, each as is and projected onto the limits
(:func:`project`), or no step at all, so the cost never rises; the plan is then
projected onto the limits, so the commands sent obey them exactly. No data-dependent
loop: the time per tick is bounded and the same every tick, which a 20 Hz loop needs.

(A projected-Newton active set on the rate limits, the first version, stalled: with a
Hessian that couples every tick, clipping the step to the box stopped being a descent
direction two iterations in, and the plan froze far from the optimum. The N n x N n
system is solved by Cholesky, one LAPACK call; :func:`jaxsoft.linalg.spd_solve`'s
elimination, right for the servo's 3 x 3 and 6 x 6 systems, ran 3x slower here.)
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxsoft.control.mpc.prediction import HorizonProblem, costs, linearize, robust_weights

STEP_LENGTHS = (1.0, 0.5, 0.25)


def project(U, u_prev, q_min, q_max, du_max):
    """A plan inside the limits: each tick's command within ``du_max`` of the one before
    (``u_prev`` before the first) and inside ``[q_min, q_max]``. (N, n) -> (N, n).

    Clipping tick by tick, rate window first, then the joint box, always lands inside
    both when ``u_prev`` is inside the box (the window contains ``u_prev``, so its clip to
    the box stays in the window)."""
    u_prev = jnp.clip(u_prev, q_min, q_max)

    def tick(prev, u):
        u = jnp.clip(jnp.clip(u, prev - du_max, prev + du_max), q_min, q_max)
        return u, u

    return jax.lax.scan(tick, u_prev, U)[1]


def gauss_newton(problem: HorizonProblem, U):
    """``problem.config.gains.iterations`` damped Gauss-Newton iterations from the plan ``U``
    (N, n); returns the improved plan, projected inside the joint and rate limits."""
    c, g = problem.config, problem.config.gains
    N, n = U.shape
    m = c.task_dim
    eye = jnp.eye(N * n, dtype=U.dtype)

    def iteration(_, U):
        r, J = linearize(problem, U)
        # The tracking rows' robust loss as reweighted least squares.
        w = jnp.sqrt(jnp.repeat(robust_weights(r[:N * m].reshape(N, m), g.robust_scale), m))
        w = jnp.concatenate([w, jnp.ones(r.shape[0] - N * m, r.dtype)])
        r, J = r * w, J * w[:, None]
        H = J.T @ J
        H = H + g.damping * jnp.diag(jnp.diag(H)) + 1e-9 * eye
        step = jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(H), -(J.T @ r)).reshape(N, n)
        # The limits' penalties are invisible to a step from inside them, so each step
        # length is also tried projected onto the limits (feasible, no penalty).
        tried = [U + a * step for a in STEP_LENGTHS]
        candidates = jnp.stack(tried + [project(V, problem.u_prev, problem.q_min, problem.q_max, c.dq_max_rad)
                                        for V in tried] + [U])
        value = costs(problem, candidates)
        value = jnp.where(jnp.isfinite(value), value, jnp.inf)
        return candidates[jnp.argmin(value)]

    U = jax.lax.fori_loop(0, g.iterations, iteration, U)
    return project(U, problem.u_prev, problem.q_min, problem.q_max, c.dq_max_rad)
