"""The two kinds of placement objective term, and what each sees.

The objective of a design is a sum of terms (thesis Eq. 4.6 generalised):

- a :class:`BinTerm` gives a value per table bin (and arm), once per task; the values of
  all bin terms are added into one folded score per bin, so inside the GA a bin term
  costs nothing (one gather per pose and arm whatever their number). Algorithm 5's
  manipulability / payload / neighbour rule is the built-in one
  (:class:`jaxsoft.placement.terms.algorithm5.Algorithm5`);
- a :class:`DesignTerm` is evaluated per design inside the jitted objective, from the
  :class:`Design` (base poses, tip targets, the design vector): e.g. a clearance between
  bases. It returns one value per arm (P, A) when it is *separable* (a sum of per-arm
  parts, each depending on that arm's base only) or one per design (P,) when not.

Separability matters to whoever changes one arm at a time: the IK check moves the base of
one arm and ranks candidate bases by that arm's part of the score; a separable term adds
its arm column there, a coupled term its whole value (which moving one arm changes).

A new term is a frozen (hashable) dataclass subclassing one of the two, in its own module,
registered with :func:`jaxsoft.placement.terms.register_term`; a task config then names it
in ``[[terms]]`` by its ``kind``, its fields as keys.
"""

from __future__ import annotations

import abc
import dataclasses
from typing import ClassVar, NamedTuple

import numpy as np

from jaxsoft.errors import ConfigError


class BinInputs(NamedTuple):
    """What a bin term sees of one arm's table: reached, w_max, payload_at_w (spec.size,)
    NumPy arrays (the table's), its spec and the load each arm holds [N]."""

    reached: np.ndarray
    w_max: np.ndarray
    payload_at_w: np.ndarray
    spec: object
    weight_per_arm_n: float


class BinValues(NamedTuple):
    """A bin term's contribution: value (spec.size,) float32 added to the folded score;
    status (spec.size,) int8 :class:`~jaxsoft.placement.status.PoseStatus` values, or None
    (only the term that decides reachability, Algorithm 5, gives one); w_scale: the factor
    it applied to the table's manipulabilities, or None."""

    value: np.ndarray
    status: np.ndarray | None = None
    w_scale: float | None = None


class Design(NamedTuple):
    """What a design term sees of P designs (JAX arrays, inside jit).

    x (P, D): the design vectors (free variables); base_vars (P, A, 6): every arm's x, y,
    z [m] and XZX a, b, c [rad]; R_w_a (P, A, 3, 3) the base rotations (positions are
    ``base_vars[..., :3]``); p_w_e (A, K, 3): the tip targets of every arm and object pose
    in the world; R_w_e (A, U, 3, 3) and rot_of_pose (K,): their orientations (with free
    grasp variables p_w_e and R_w_e are per design: (P, A, K, 3) and (P, A, U, 3, 3));
    grasp_vars (P, A, 6): the grasp variables (dx, dy, dz [m], rx, ry, rz [rad]);
    at_poses: {channel: (P, K, A, ...)} the per-bin channels a term asked for
    (:attr:`DesignTerm.channels`), read in the bins of every pose and arm.
    """

    x: object
    base_vars: object
    R_w_a: object
    p_w_e: object
    R_w_e: object
    rot_of_pose: object
    grasp_vars: object = None
    at_poses: dict = {}


class ObjectiveTerm(abc.ABC):
    """Common to both kinds: a registry ``kind`` and a config form (``[[terms]]`` entry)."""

    kind: ClassVar[str]

    @classmethod
    def from_config(cls, d: dict, source: str = "<dict>", prefix: str = "terms[0].") -> "ObjectiveTerm":
        """The term from its config table (``kind`` plus its dataclass fields; numbers as floats)."""
        fields = {f.name: f for f in dataclasses.fields(cls)}
        for k in d:
            if k != "kind" and k not in fields:
                raise ConfigError(source, prefix + k, f"unknown field of term {cls.kind!r}: expected one of "
                                                      f"{', '.join(sorted(fields)) or '(none)'}")
        kw = {}
        for name, f in fields.items():
            if name not in d:
                if f.default is dataclasses.MISSING:
                    raise ConfigError(source, prefix + name, f"missing (term {cls.kind!r} needs it)")
                continue
            v = d[name]
            if isinstance(f.default, float) or f.type in ("float", float):
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
                    raise ConfigError(source, prefix + name, f"expected a finite number, got {v!r}")
                v = float(v)
            kw[name] = v
        try:
            return cls(**kw)
        except (TypeError, ValueError) as exc:
            raise ConfigError(source, prefix.rstrip("."), f"invalid term {cls.kind!r}: {exc}") from None

    def to_config(self) -> dict:
        """The inverse of :meth:`from_config`."""
        return {"kind": self.kind} | dataclasses.asdict(self)


class BinTerm(ObjectiveTerm):
    """A per-bin term, folded into the tables once per task (always separable per arm)."""

    separable: ClassVar[bool] = True

    @abc.abstractmethod
    def fold(self, table: BinInputs) -> BinValues:
        """The term's values for every bin of one arm's table."""


class DesignTerm(ObjectiveTerm):
    """A per-design term, evaluated inside the jitted objective. ``channels``: names of
    per-bin data (:mod:`jaxsoft.placement.channels`) it reads in the poses' bins
    (``design.at_poses``)."""

    separable: ClassVar[bool]
    channels: ClassVar[tuple[str, ...]] = ()

    @abc.abstractmethod
    def values(self, design: Design):
        """(P, A) per-arm values if ``separable``, else (P,) per design (jittable)."""

    def for_task(self, task) -> "DesignTerm":
        """The term as the objective of ``task`` uses it: a term that needs more of the task
        than the :class:`Design` (the arms' collision models, the obstacles) returns a copy
        with it filled in (hashable fields). The pipeline calls it; default: the term itself."""
        return self
