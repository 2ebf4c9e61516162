"""The :class:`Robot` pytree: a serial chain's parameters as arrays, its topology as static data.

Because every number (joint placements, axes, limits, masses) is an array leaf, one jitted
function serves every parameter value: a soft arm whose link geometry is perturbed, or a
batch of such arms under ``vmap``, never recompiles. Only the topology (number of joints,
which are prismatic, names) is static.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np


@dataclass(frozen=True)
class Robot:
    """A serial chain from a base link to a tip link (n joints).

    Array fields (leaves):
        T_prev_joint: (n, 4, 4) placement of joint i's frame in joint i-1's frame (after
            joint i-1's motion); for i = 0, in the base frame.
        axis: (n, 3) unit joint axis in the joint's own frame.
        T_last_tip: (4, 4) placement of the tip (tool) frame in the last joint's frame.
        q_min, q_max: (n,) joint limits [rad or m].
        tau_max: (n,) torque (force) limits [N m or N].
        mass: (n,) mass of the body each joint moves (fixed children folded in) [kg].
        com: (n, 3) centre of mass of that body in the joint frame [m].
        inertia: (n, 3, 3) rotational inertia about the centre of mass, joint-frame axes.
    Static fields: ``name``, ``joint_names``, ``prismatic`` (per joint), ``base_link``,
    ``tip_link``, ``limit_set`` (which joint-limit set was chosen), ``source``.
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

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def reach(self) -> float:
        """Upper bound on the tip's distance from the first joint: the sum of link offsets."""
        offsets = np.linalg.norm(np.asarray(self.T_prev_joint)[1:, :3, 3], axis=-1).sum()
        tip = np.linalg.norm(np.asarray(self.T_last_tip)[:3, 3])
        return float(offsets + tip)

    def replace(self, **changes) -> "Robot":
        return dataclasses.replace(self, **changes)

    def astype(self, dtype) -> "Robot":
        """The same robot with every array leaf cast to ``dtype`` (e.g. float64)."""
        return jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype=dtype), self)

    def with_limits(self, q_min, q_max, limit_set: str) -> "Robot":
        return self.replace(q_min=np.asarray(q_min, float),
                            q_max=np.asarray(q_max, float), limit_set=limit_set)

    def fingerprint(self) -> str:
        """A hash of every parameter and the topology (tables are keyed on it)."""
        import hashlib

        h = hashlib.sha256()
        for name in _ARRAY_FIELDS:
            h.update(name.encode())
            h.update(np.ascontiguousarray(np.asarray(getattr(self, name), dtype=np.float64)).tobytes())
        h.update(repr((self.joint_names, self.prismatic, self.base_link, self.tip_link)).encode())
        return h.hexdigest()[:16]


_ARRAY_FIELDS = tuple(f.name for f in dataclasses.fields(Robot) if not f.metadata.get("static"))

jax.tree_util.register_dataclass(
    Robot,
    data_fields=list(_ARRAY_FIELDS),
    meta_fields=[f.name for f in dataclasses.fields(Robot) if f.metadata.get("static")],
)
