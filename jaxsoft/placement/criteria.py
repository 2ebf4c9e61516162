"""Per-pose criteria of the IK check, beyond IK within its tolerances and the joint limits.

A criterion is a pure function of explicit data: the arm's robot, its tracking of the
poses from one or more bases (:class:`jaxsoft.tracking.ArmTracking`: configurations q,
FK errors, manipulability) and those bases ``T_w_a``; it says, per base and pose, whether
the configuration found there is acceptable. The IK check (:mod:`jaxsoft.placement.ik_check`)
and ``jaxsoft verify`` record the poses each criterion fails (``PathCheck.failed``), and a
pose that fails one is missed like an unreached one.

Built in, from a task's ``[check]`` table: :class:`MinManipulability` (Eq. 4.1) and
:class:`MinPayload` (Eq. 4.5). A new requirement is one more subclass: ``passes(robot,
tracking, T_w_a) -> (..., K) bool``, passed to ``check_ik(..., criteria=...)`` or returned
by :func:`task_criteria`; one that depends on which pose it is also overrides ``on_poses``.
The collision criteria (:mod:`jaxsoft.placement.clearance`) are per arm and couple the
arms: the IK check builds them arm by arm from the paths already accepted.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import ClassVar

import jax
import numpy as np

from jaxsoft.tracking import ArmTracking, PathCheck


class PoseCriterion(abc.ABC):
    """One per-pose requirement (module docstring). ``name`` labels its failures."""

    name: ClassVar[str]

    @abc.abstractmethod
    def passes(self, robot, tracking: ArmTracking, T_w_a: np.ndarray) -> np.ndarray:
        """(..., K) bool for a tracking of batch shape (..., K) from bases T_w_a (..., 4, 4)."""

    def on_poses(self, poses) -> "PoseCriterion":
        """The criterion for the task's poses ``poses`` (indices) only, for a tracking of
        those poses (the IK check's quick check of a set). A criterion that does not
        depend on which pose it is (a floor on the configuration) is itself."""
        return self


@dataclass(frozen=True)
class MinManipulability(PoseCriterion):
    """The configuration's Yoshikawa manipulability (Eq. 4.1, unscaled) at least ``minimum``."""

    minimum: float
    name: ClassVar[str] = "manipulability"

    def passes(self, robot, tracking, T_w_a):
        return np.asarray(tracking.manipulability) >= self.minimum


@dataclass(frozen=True)
class MinPayload(PoseCriterion):
    """The vertical tip force the configuration holds (Eq. 4.5, gravity along -z of an
    upright base) at least ``minimum_n`` [N]."""

    minimum_n: float
    name: ClassVar[str] = "payload"

    def passes(self, robot, tracking, T_w_a):
        return payloads(robot, np.asarray(tracking.q)) >= self.minimum_n


def task_criteria(task) -> tuple[PoseCriterion, ...]:
    """The criteria a task's ``[check]`` table asks for (none by default)."""
    c = task.check
    out = []
    if c.min_manipulability > 0:
        out.append(MinManipulability(c.min_manipulability))
    if c.min_payload_n > 0:
        out.append(MinPayload(c.min_payload_n))
    return tuple(out)


def failures(criteria, robot, tracking: ArmTracking, T_w_a) -> list[tuple]:
    """Per base of a tracking of batch shape (..., K), flattened: ((name, poses failing),
    ...) for each criterion, poses that IK reached only (an unreached pose is already missed)."""
    K = tracking.reached.shape[-1]
    reached = np.asarray(tracking.reached).reshape(-1, K)
    out = [[] for _ in range(reached.shape[0])]
    for crit in criteria:
        bad = ~np.asarray(crit.passes(robot, tracking, T_w_a), bool).reshape(-1, K) & reached
        for c, row in enumerate(bad):
            out[c].append((crit.name, tuple(int(k) for k in np.nonzero(row)[0])))
    return out


def with_criteria(checks: list[PathCheck], criteria, robot, tracking: ArmTracking, T_w_a) -> list[PathCheck]:
    """The checks of a (C, K) tracking with each criterion's failures recorded."""
    if not criteria:
        return list(checks)
    return [c.with_failures(f) for c, f in zip(checks, failures(criteria, robot, tracking, T_w_a))]


def payloads(robot, q: np.ndarray) -> np.ndarray:
    """Eq. 4.5 at configurations q (..., n) [N], in calls of :data:`jaxsoft.tracking.SET_CHUNK`
    configurations (one compiled program per robot)."""
    from jaxsoft.tracking import SET_CHUNK

    batch, n = q.shape[:-1], q.shape[-1]
    flat = np.asarray(q, np.float32).reshape(-1, n)
    out = np.empty(flat.shape[0])
    for start in range(0, flat.shape[0], SET_CHUNK):
        m = min(SET_CHUNK, flat.shape[0] - start)
        qp = np.zeros((SET_CHUNK, n), np.float32)
        qp[:m] = flat[start:start + m]
        out[start:start + m] = np.asarray(_payloads(robot, qp))[:m]
    return out.reshape(batch)


@jax.jit
def _payloads(robot, q):
    import jax.numpy as jnp

    from jaxsoft.kinematics import fk_jacobian_gravity
    from jaxsoft.metrics import payload

    _, J, tau_g = fk_jacobian_gravity(robot, q)
    return payload(J, tau_g, jnp.asarray(robot.tau_max, J.dtype))


__all__ = ["MinManipulability", "MinPayload", "PoseCriterion", "failures", "payloads", "task_criteria",
           "with_criteria"]
