"""Build a :class:`Robot` from a URDF through Pinocchio.

Pinocchio parses the file and folds fixed joints into their parent bodies; we then lock
every joint that is not on the chain from ``base_link`` to ``tip_link`` (so the masses of
side branches such as gripper fingers are folded in too) and read the chain's joint
placements, axes, limits and inertias off the reduced model.
"""

from __future__ import annotations

import contextlib
import os
import sys
from pathlib import Path

import numpy as np

from jaxsoft.errors import LinkNotFoundError, ModelFileError
from jaxsoft.robot.model import Robot

_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}


def _pin():
    import pinocchio as pin  # heavy: imported only when a model is parsed

    return pin


@contextlib.contextmanager
def _quiet_native_stderr():
    """Silence urdfdom's C++ messages on fd 2; our exception says what was wrong."""
    try:
        fd = sys.stderr.fileno()
    except (AttributeError, OSError, ValueError):  # no real stderr (e.g. captured)
        yield
        return
    saved = os.dup(fd)
    with open(os.devnull, "w") as null:
        os.dup2(null.fileno(), fd)
        try:
            yield
        finally:
            os.dup2(saved, fd)
            os.close(saved)


def pin_model_from_urdf(urdf: str | Path, *, xml: str | None = None):
    """Parse a URDF file (or an XML string) with Pinocchio; clear error if malformed."""
    pin = _pin()
    path = Path(urdf)
    if xml is None and not path.is_file():
        raise ModelFileError(f"URDF file {str(path)!r} does not exist")
    try:
        with _quiet_native_stderr():
            return pin.buildModelFromXML(xml) if xml is not None else pin.buildModelFromUrdf(str(path))
    except Exception as exc:  # pinocchio raises ValueError/RuntimeError variously
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ModelFileError(f"{path}: not a valid URDF ({msg})") from None


def _body_frames(model):
    pin = _pin()
    return [f.name for f in model.frames if f.type == pin.FrameType.BODY]


def chain_joint_ids(model, base_link: str, tip_link: str, source: str) -> list[int]:
    """Ids of the joints on the path base -> tip, in order from the base."""
    links = _body_frames(model)
    for what, link in (("base link", base_link), ("tip link", tip_link)):
        if not model.existFrame(link):
            raise LinkNotFoundError(what, link, source, links)
    jb = model.frames[model.getFrameId(base_link)].parentJoint
    jt = model.frames[model.getFrameId(tip_link)].parentJoint
    chain = []
    j = jt
    while j != jb:
        if j == 0:
            raise LinkNotFoundError("tip link", tip_link, f"{source} below base link {base_link!r}",
                                    [n for n in links if n != base_link])
        chain.append(j)
        j = model.parents[j]
    if not chain:
        raise ModelFileError(f"{source}: no joint moves {tip_link!r} relative to {base_link!r}")
    return chain[::-1]


def reduced_chain_model(model, base_link: str, tip_link: str, source: str):
    """Pinocchio model with only the chain's joints free (others locked at neutral)."""
    pin = _pin()
    chain = chain_joint_ids(model, base_link, tip_link, source)
    lock = [j for j in range(1, model.njoints) if j not in chain]
    if lock:
        model = pin.buildReducedModel(model, lock, pin.neutral(model))
    return model


def robot_from_pin_model(model, base_link: str, tip_link: str, *, name: str, source: str,
                         tau_max=None) -> Robot:
    """Serial chain between two links of a Pinocchio model, as a :class:`Robot`."""
    pin = _pin()
    red = reduced_chain_model(model, base_link, tip_link, source)
    base_f = red.frames[red.getFrameId(base_link)]
    tip_f = red.frames[red.getFrameId(tip_link)]
    assert base_f.parentJoint == 0, "all ancestors of the base are locked"
    n = red.njoints - 1
    T_prev, axes, prismatic, q_min, q_max, eff = [], [], [], [], [], []
    mass, com, inertia, names = [], [], [], []
    T_base_inv = base_f.placement.inverse()
    for k in range(1, red.njoints):
        jm = red.joints[k]
        kind = jm.shortname()
        placement = red.jointPlacements[k]
        if k == 1:
            placement = T_base_inv * placement
        T_prev.append(placement.homogeneous)
        if kind in ("JointModelRX", "JointModelRY", "JointModelRZ", "JointModelPX", "JointModelPY", "JointModelPZ"):
            axes.append(_AXES[kind[-1]])
            prismatic.append(kind[-2] == "P")
        elif kind in ("JointModelRevoluteUnaligned", "JointModelPrismaticUnaligned"):
            axes.append(tuple(np.asarray(jm.extract().axis).ravel()))
            prismatic.append(kind.startswith("JointModelPrismatic"))
        else:
            raise ModelFileError(
                f"{source}: joint {red.names[k]!r} is of type {kind}; only revolute and prismatic "
                "joints with limits are supported (continuous joints: give them limits in the URDF)"
            )
        iq, iv = jm.idx_q, jm.idx_v
        q_min.append(red.lowerPositionLimit[iq])
        q_max.append(red.upperPositionLimit[iq])
        eff.append(red.effortLimit[iv])
        inert = red.inertias[k]
        mass.append(inert.mass)
        com.append(np.asarray(inert.lever).ravel())
        inertia.append(np.asarray(inert.inertia))
        names.append(red.names[k])
    q_min, q_max = np.asarray(q_min), np.asarray(q_max)
    if not (np.all(np.isfinite(q_min)) and np.all(np.isfinite(q_max)) and np.all(q_min < q_max)):
        raise ModelFileError(f"{source}: every chain joint needs finite limits with lower < upper "
                             f"(got lower={q_min.tolist()}, upper={q_max.tolist()})")
    tau = np.asarray(eff if tau_max is None else tau_max, dtype=float)
    if tau.shape != (n,):
        raise ModelFileError(f"{source}: expected {n} torque limits, got {tau.shape}")
    return Robot(
        T_prev_joint=np.asarray(T_prev), axis=np.asarray(axes, dtype=float),
        T_last_tip=np.asarray(tip_f.placement.homogeneous), q_min=q_min, q_max=q_max,
        tau_max=tau, mass=np.asarray(mass), com=np.asarray(com), inertia=np.asarray(inertia),
        name=name, joint_names=tuple(names), prismatic=tuple(bool(p) for p in prismatic),
        base_link=base_link, tip_link=tip_link, source=source,
    )


def load_urdf(path: str | Path, base_link: str | None = None, tip_link: str | None = None,
              *, name: str | None = None) -> Robot:
    """Serial chain of any URDF. Without links given: from the root to the last body frame."""
    model = pin_model_from_urdf(path)
    links = _body_frames(model)
    base_link = base_link or links[0]
    tip_link = tip_link or links[-1]
    return robot_from_pin_model(model, base_link, tip_link, name=name or Path(path).stem, source=str(path))
