"""Per-configuration quality measures: Yoshikawa manipulability and static vertical payload."""

from __future__ import annotations

import jax.numpy as jnp

from jaxsoft.errors import InputDataError


def _check_jacobian(J, what: str):
    J = jnp.asarray(J)
    if J.ndim < 2 or J.shape[-2] != 6:
        raise InputDataError(f"{what}: J must be a geometric Jacobian of shape (..., 6, n) (rows v, w; "
                             f"jaxsoft.jacobian), got shape {tuple(J.shape)}")
    return J


def manipulability(J):
    """Yoshikawa manipulability ``w = sqrt(det(J J^T))`` (thesis Eq. 4.1). (..., 6, n) -> (...).

    For an arm with fewer than 6 joints J J^T is singular everywhere, so we use the
    position rows only (the arm is controlled in position only, like King Louie).
    For a square J, ``sqrt(det(J J^T)) = |det J|``, which is much cheaper batched.
    """
    J = _check_jacobian(J, "manipulability")
    n = J.shape[-1]
    if n < 6:
        J = J[..., :3, :]
    rows = J.shape[-2]
    if n == rows:
        return jnp.abs(jnp.linalg.det(J))
    JJt = J @ jnp.swapaxes(J, -1, -2)
    return jnp.sqrt(jnp.maximum(jnp.linalg.det(JJt), 0.0))


def payload(J, tau_g, tau_max):
    """Largest vertical tip force the arm holds statically (thesis Eqs. 4.4-4.5).

    ``F_max = min_i (tau_max_i - |tau_g_i|) / |tau_1_i|`` with ``tau_1 = J^T F_1`` for
    1 N upward at the tip (so ``tau_1`` is the linear-z row of J). A joint with
    ``tau_1_i = 0`` does not limit; if gravity alone already exceeds a joint's limit the
    payload is 0 (never negative); if no joint limits, the payload is +inf.
    J: (..., 6, n), tau_g: (..., n), tau_max: (n,) -> (...).
    """
    J = _check_jacobian(J, "payload")
    n = J.shape[-1]
    tau_g, tau_max = jnp.asarray(tau_g), jnp.asarray(tau_max)
    if tau_g.shape[-1:] != (n,) or tau_max.shape != (n,):
        raise InputDataError(f"payload: for J of shape {tuple(J.shape)} ({n} joints) tau_g must have shape "
                             f"(..., {n}) and tau_max shape ({n},), got {tuple(tau_g.shape)} and "
                             f"{tuple(tau_max.shape)}")
    tau_1 = jnp.abs(J[..., 2, :])
    margin = tau_max - jnp.abs(tau_g)
    limits = tau_1 > 1e-9
    ratio = jnp.where(limits, margin / jnp.where(limits, tau_1, 1.0), jnp.inf)
    f = jnp.min(ratio, axis=-1)
    overloaded = jnp.any(margin < 0, axis=-1)
    return jnp.where(overloaded, 0.0, jnp.maximum(f, 0.0))
