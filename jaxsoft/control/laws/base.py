"""What a servo law is: the tiny interface every task-space control law implements.

The hybrid servo (:func:`jaxsoft.control.servo.servo_step`) owns everything that is the
same for every law: the phases of Algorithm 3, the task-space error ``dx`` and its
difference ``dx_dot``, the tolerance test, the safety limit on a tick's step and the
joint limits. A law only maps what the servo measured to a joint step ``dq``:

    law_state = law.init(config, q_cmd)
    dq, law_state = law.step(robot, config, law_state, LawInput(...))

Both are pure and traced inside the jitted (and vmapped) servo step, like an optax
``GradientTransformation``'s ``init`` / ``update``. ``law_state`` is any pytree of
fixed shape (``()`` for the stateless J^T and DLS laws; a warm start for an MPC). A law's
gains are a small frozen dataclass declared with :func:`gain` fields and
:func:`gains_class`: the declaration is the gains file's schema (names, sizes, units,
bounds), the validation and the pytree (traced gains do not recompile; ``static`` ones,
such as a horizon or an iteration count, are compile-time constants).

A new law is one file defining a :class:`ServoLaw`, plus one line registering it in
:mod:`jaxsoft.control.laws`; the command line's ``--method`` choices, the gains file's
keys and the benchmarks follow from the registry.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

SIZES = ("task", "joints", "scalar")


class GainSpec(NamedTuple):
    """Schema of one gain: ``size`` "task" (m,), "joints" (n,) or "scalar"; its ``unit``
    (as written in docs and errors) and ``doc``; ``static``: a compile-time constant
    (scalars only); ``integer``: must be a whole number; ``positive``: > 0 instead of >= 0."""

    size: str
    unit: str
    doc: str
    static: bool = False
    integer: bool = False
    positive: bool = False


def gain(size: str, unit: str, doc: str, *, static: bool = False, integer: bool = False, positive: bool = False,
         default=dataclasses.MISSING):
    """A field of a law's gains dataclass, with its :class:`GainSpec`."""
    if size not in SIZES:
        raise ValueError(f"gain size: expected one of {', '.join(SIZES)}, got {size!r}")
    if (static or integer) and size != "scalar":
        raise ValueError("static and integer gains must be scalars")
    return dataclasses.field(default=default, metadata={"gain": GainSpec(size, unit, doc, static, integer, positive)})


def gains_class(cls):
    """Make ``cls`` (annotated with :func:`gain` fields) a frozen dataclass and a pytree
    whose non-static gains are leaves."""
    cls = dataclasses.dataclass(frozen=True)(cls)
    specs = gain_specs(cls)
    jax.tree_util.register_dataclass(cls, data_fields=[k for k, s in specs.items() if not s.static],
                                     meta_fields=[k for k, s in specs.items() if s.static])
    return cls


def gain_specs(gains_cls) -> dict[str, GainSpec]:
    """``{field name: GainSpec}`` of a gains class, in declaration order."""
    return {f.name: f.metadata["gain"] for f in dataclasses.fields(gains_cls)}


def gain_shape(spec: GainSpec, task_dim: int, n_joints: int) -> tuple[int, ...]:
    return {"task": (task_dim,), "joints": (n_joints,), "scalar": ()}[spec.size]


def gain_problem(spec: GainSpec, value, task_dim: int, n_joints: int) -> str | None:
    """What is wrong with ``value`` for ``spec`` (None when nothing), for error messages."""
    shape = gain_shape(spec, task_dim, n_joints)
    v = np.asarray(value, dtype=float)
    what = (f"{shape[0]} " if shape else "a ") + ("integer" if spec.integer else "finite number")
    what += ("s" if shape else "") + (" > 0" if spec.positive else " >= 0") + (f" [{spec.unit}]" if spec.unit else "")
    if v.shape != shape or not np.all(np.isfinite(v)) or np.any(v <= 0 if spec.positive else v < 0) \
            or (spec.integer and not np.all(v == np.round(v))):
        return f"expected {what}, got {np.asarray(value).tolist()!r}"
    return None


class LawInput(NamedTuple):
    """What the servo gives a law each tick (one arm; m = task dimension, n = joints).

    q: (n,) estimated joint angles (evaluate the nominal Jacobian here); q_cmd: (n,) the
    joint command now; dx: (m,) task-space error ``x_des - x_meas`` (position [m], then
    the rotation vector [rad]); dx_dot: (m,) its difference per second (0 on the first
    servo tick); T_des: (4, 4) the target now; T_meas: (4, 4) the measured tip pose;
    T_ref: (H, 4, 4) the reference at the next H servo ticks (H >= 1 and static; a fixed
    target gives ``T_des[None]``), for laws that predict.
    """

    q: jax.Array
    q_cmd: jax.Array
    dx: jax.Array
    dx_dot: jax.Array
    T_des: jax.Array
    T_meas: jax.Array
    T_ref: jax.Array


class ServoLaw(NamedTuple):
    """A task-space servo law: a name, a one-line summary, its gains class and two pure
    functions (see the module docstring). ``init(config, q_cmd (n,))`` returns the law's
    state at the start; ``step(robot, config, law_state, LawInput)`` returns (dq (n,),
    new law state): the servo limits the step, adds it to the command and clamps it to
    the joint limits, and keeps the new state only on ticks that servo with finite
    feedback. ``holds_in_tolerance``: the servo holds the command while the measured error
    is within tolerance (Algorithm 3, line 10; the J^T and DLS laws, whose step is a
    correction on top of a feed-forward path); False for a law that sends an absolute
    command planned along a moving reference and filters the noise itself (the MPC):
    holding it there stops the arm while the reference moves on."""

    name: str
    summary: str
    gains: type
    init: Callable[[Any, jax.Array], Any]
    step: Callable[[Any, Any, Any, LawInput], tuple[jax.Array, Any]]
    holds_in_tolerance: bool = True


def stateless_init(config, q_cmd):
    """``init`` of a law without state."""
    return ()


def task_weights(robot, config):
    """(m,) weights of the task-space error: 1 for the position rows [m], the IK's rotation
    weight (:func:`jaxsoft.ik.default_rot_weight`, a third of the reach [m/rad]) for the
    rotation rows, so that the servo and the IK agree on which pose is nearest when the
    target cannot be reached (``|W dx|`` is the error both minimise)."""
    from jaxsoft.ik import default_rot_weight

    if config.position_only:
        return jnp.ones(3)
    rw = default_rot_weight(robot)
    return jnp.concatenate([jnp.ones(3), jnp.full(3, rw)])


def limit_blocked(robot, q_cmd, dq):
    """(n,) bool: joints at a limit (within a hair) that the step ``dq`` pushes further out.
    A law that mixes joints (DLS) must solve again without them: clamping them alone
    leaves the other joints moving as if they had moved, which at a limit drives the
    tip away from the target."""
    lo, hi = jnp.asarray(robot.q_min, q_cmd.dtype), jnp.asarray(robot.q_max, q_cmd.dtype)
    eps = 1e-4
    return ((q_cmd >= hi - eps) & (dq > 0)) | ((q_cmd <= lo + eps) & (dq < 0))
