"""The :class:`Robot` pytree: a serial chain's parameters as arrays, its topology as static data.

Because every number (joint placements, axes, limits, masses) is an array leaf, one jitted
function serves every parameter value: a soft arm whose link geometry is perturbed, or a
batch of such arms under ``vmap``, never recompiles. Only the topology (number of joints,
which are prismatic or continuous, names) is static.

Continuous joints (URDF ``type="continuous"``: a revolute joint without stops, such as
Kinova's wrist) are revolute joints whose limits are infinite: ``q`` is an angle on the
real line, never clamped. Whatever needs a finite range (a table's joint grid, random
samples and IK restarts) uses one turn, :meth:`Robot.sampling_limits`; IK and joint
paths wrap them (a path goes the short way round).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.compile_cache import enable_on_first_use

enable_on_first_use()  # most jitted programs take a Robot: this import comes before their compiles


@dataclass(frozen=True)
class Robot:
    """A serial chain from a base link to a tip link (n joints).

    Array fields (leaves):
        T_prev_joint: (n, 4, 4) placement of joint i's frame in joint i-1's frame (after
            joint i-1's motion); for i = 0, in the base frame.
        axis: (n, 3) unit joint axis in the joint's own frame.
        T_last_tip: (4, 4) placement of the tip (tool) frame in the last joint's frame.
        q_min, q_max: (n,) joint limits [rad or m]; -inf, +inf for a continuous joint.
        tau_max: (n,) torque (force) limits [N m or N].
        mass: (n,) mass of the body each joint moves (fixed children folded in) [kg].
        com: (n, 3) centre of mass of that body in the joint frame [m].
        inertia: (n, 3, 3) rotational inertia about the centre of mass, joint-frame axes.
    Static fields: ``name``, ``joint_names``, ``prismatic`` and ``continuous`` (per joint
    bools; an empty ``continuous`` means none), ``base_link``, ``tip_link`` (the chain's
    ends in the URDF), ``limit_set`` (which joint-limit set was chosen), ``source`` (the
    file the model came from).
    """

    T_prev_joint: jax.Array
    axis: jax.Array
    T_last_tip: jax.Array
    q_min: jax.Array
    q_max: jax.Array
    tau_max: jax.Array
    mass: jax.Array
    com: jax.Array
    inertia: jax.Array
    name: str = field(metadata=dict(static=True), default="robot")
    joint_names: tuple = field(metadata=dict(static=True), default=())
    prismatic: tuple = field(metadata=dict(static=True), default=())
    base_link: str = field(metadata=dict(static=True), default="base")
    tip_link: str = field(metadata=dict(static=True), default="tip")
    limit_set: str = field(metadata=dict(static=True), default="default")
    source: str = field(metadata=dict(static=True), default="")
    continuous: tuple = field(metadata=dict(static=True), default=())

    def __post_init__(self):
        # Only static fields here: jax rebuilds the class around tracers and placeholders.
        if not self.continuous:
            object.__setattr__(self, "continuous", (False,) * len(self.joint_names))

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def reach(self) -> float:
        """Upper bound on the tip's distance from the first joint's origin [m]: the sum of
        the link offsets after it (triangle inequality), plus the travel of prismatic joints."""
        offsets = np.linalg.norm(np.asarray(self.T_prev_joint)[1:, :3, 3], axis=-1).sum()
        tip = np.linalg.norm(np.asarray(self.T_last_tip)[:3, 3])
        travel = sum(max(abs(float(lo)), abs(float(hi)))
                     for lo, hi, p in zip(np.asarray(self.q_min), np.asarray(self.q_max), self.prismatic) if p)
        return float(offsets + tip + travel)

    @property
    def first_joint_position(self) -> np.ndarray:
        """(3,) origin of the first joint in the base frame [m]: the centre of the ball of
        radius :attr:`reach` that holds every tip position."""
        return np.asarray(self.T_prev_joint, float)[0, :3, 3].copy()

    def sampling_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """(q_lo, q_hi), each (n,) float64: the joint limits, with one turn [-pi, pi] for
        a continuous joint. The range that joint grids, random samples and restarts cover."""
        lo = np.asarray(self.q_min, np.float64).copy()
        hi = np.asarray(self.q_max, np.float64).copy()
        turn = np.asarray(self.continuous, bool) | ~np.isfinite(lo) | ~np.isfinite(hi)
        lo[turn], hi[turn] = -np.pi, np.pi
        return lo, hi

    def replace(self, **changes) -> "Robot":
        return dataclasses.replace(self, **changes)

    def astype(self, dtype) -> "Robot":
        """The same robot with every array leaf cast to ``dtype`` (e.g. float64)."""
        return jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype=dtype), self)

    def with_limits(self, q_min, q_max, limit_set: str) -> "Robot":
        """The same chain with other joint limits (n,) each; infinite limits make a joint
        continuous, finite ones give a continuous joint stops."""
        q_min, q_max = np.asarray(q_min, float), np.asarray(q_max, float)
        continuous = tuple(bool(c) for c in ~(np.isfinite(q_min) & np.isfinite(q_max)))
        return self.replace(q_min=q_min, q_max=q_max, limit_set=limit_set, continuous=continuous)

    def fingerprint(self) -> str:
        """A hash of every parameter and the topology (tables are keyed on it)."""
        import hashlib

        h = hashlib.sha256()
        for name in _ARRAY_FIELDS:
            h.update(name.encode())
            h.update(np.ascontiguousarray(np.asarray(getattr(self, name), dtype=np.float64)).tobytes())
        h.update(repr((self.joint_names, self.prismatic, self.base_link, self.tip_link)).encode())
        if any(self.continuous):  # only then: the fingerprints (table keys) of other robots stay
            h.update(repr(self.continuous).encode())
        return h.hexdigest()[:16]


def register_dataclass(cls):
    """Register the frozen dataclass ``cls`` as a JAX pytree, the package's one convention
    (here, beside its first user): a field declared ``field(metadata=dict(static=True))``
    is static (part of the tree's structure: hashed and compared, never traced), every
    other field a leaf, in field order. Returns ``cls``."""
    fields = dataclasses.fields(cls)
    jax.tree_util.register_dataclass(cls, data_fields=[f.name for f in fields if not f.metadata.get("static")],
                                     meta_fields=[f.name for f in fields if f.metadata.get("static")])
    return cls


_ARRAY_FIELDS = tuple(f.name for f in dataclasses.fields(Robot) if not f.metadata.get("static"))
register_dataclass(Robot)  # its leaves: _ARRAY_FIELDS
