"""Build a :class:`Robot` from a URDF through Pinocchio.

Pinocchio parses the file and folds fixed joints into their parent bodies; we then lock
every joint that is not on the chain from ``base_link`` to ``tip_link`` (so the masses of
side branches such as gripper fingers are folded in too) and read the chain's joint
placements, axes, limits and inertias off the reduced model.

Continuous joints are Pinocchio's unbounded revolute joints (JointModelRUB*: two
configuration entries, cos and sin); our chain holds them as one angle with infinite
limits (``Robot.continuous``), so the (cos, sin) form never leaves this module and the
Pinocchio reference of the tests. Before a chain is built, :mod:`jaxsoft.robot.urdf_checks`
refuses impossible numbers in the file and warns about doubtful ones.
"""

from __future__ import annotations

import contextlib
import difflib
import os
import sys
from pathlib import Path

import numpy as np

from jaxsoft.errors import LinkNotFoundError, ModelFileError
from jaxsoft.robot.model import Robot
from jaxsoft.robot.urdf_checks import check_chain, default_tip, read_tree, root_link

# Pinocchio joint models of one degree of freedom: -> (prismatic, continuous).
_ONE_DOF = {f"JointModel{kind}{ax}": (kind == "P", kind == "RUB")
            for kind in ("R", "P", "RUB") for ax in ("X", "Y", "Z")}
_ONE_DOF |= {"JointModelRevoluteUnaligned": (False, False), "JointModelPrismaticUnaligned": (True, False),
             "JointModelRevoluteUnboundedUnaligned": (False, True)}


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


def link_frame_id(model, link: str) -> int:
    """Id of a link's BODY frame (a joint of the same name has a frame of its own)."""
    return model.getFrameId(link, _pin().FrameType.BODY)


def link_frame(model, link: str):
    """The BODY frame of a link."""
    return model.frames[link_frame_id(model, link)]


def _has_link(model, link: str) -> bool:
    return model.existFrame(link, _pin().FrameType.BODY)


def _closest_first(link: str, links: list[str]) -> list[str]:
    """``links`` with the names closest to a mistyped ``link`` first (left_hand -> left_hand_link)."""
    close = difflib.get_close_matches(link, links, n=3, cutoff=0.5)
    close += [lk for lk in links if link and link in lk and lk not in close][:3]
    return close + [lk for lk in links if lk not in close]


def chain_joint_ids(model, base_link: str, tip_link: str, source: str) -> list[int]:
    """Ids of the joints on the path base -> tip, in order from the base."""
    links = _body_frames(model)
    for what, link in (("base link", base_link), ("tip link", tip_link)):
        if not _has_link(model, link):
            raise LinkNotFoundError(what, link, source, _closest_first(link, links))
    jb = link_frame(model, base_link).parentJoint
    jt = link_frame(model, tip_link).parentJoint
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
                         tau_max=None, tree=None) -> Robot:
    """Serial chain between two links of a Pinocchio model, as a :class:`Robot`.

    ``tree`` (:func:`~jaxsoft.robot.urdf_checks.read_tree` of the same file): when given,
    the chain's joints are checked (zero axis, zero effort) before anything is built.
    """
    pin = _pin()
    red = reduced_chain_model(model, base_link, tip_link, source)
    if tree is not None:
        check_chain(tree, [red.names[k] for k in range(1, red.njoints)])
    base_f = link_frame(red, base_link)
    tip_f = link_frame(red, tip_link)
    assert base_f.parentJoint == 0, "all ancestors of the base are locked"
    n = red.njoints - 1
    data = red.createData()
    pin.forwardKinematics(red, data, pin.neutral(red))  # fills each joint's motion subspace S
    T_prev, axes, prismatic, continuous, q_min, q_max, eff = [], [], [], [], [], [], []
    mass, com, inertia, names = [], [], [], []
    T_base_inv = base_f.placement.inverse()
    for k in range(1, red.njoints):
        jm = red.joints[k]
        kind = jm.shortname()
        if kind not in _ONE_DOF:
            raise ModelFileError(
                f"{source}: joint {red.names[k]!r} is of type {kind}; only revolute, continuous and "
                "prismatic joints are supported on a chain")
        is_p, is_c = _ONE_DOF[kind]
        placement = red.jointPlacements[k]
        if k == 1:
            placement = T_base_inv * placement
        T_prev.append(placement.homogeneous)
        S = np.asarray(data.joints[k].S).reshape(6)  # (linear, angular) of the unit motion
        axis = S[:3] if is_p else S[3:]
        axes.append(axis / np.linalg.norm(axis))
        prismatic.append(is_p)
        continuous.append(is_c)
        iq, iv = jm.idx_q, jm.idx_v
        if is_c:  # Pinocchio's bounds are on (cos, sin): the angle has none
            q_min.append(-np.inf)
            q_max.append(np.inf)
        else:
            q_min.append(red.lowerPositionLimit[iq])
            q_max.append(red.upperPositionLimit[iq])
        eff.append(red.effortLimit[iv])
        inert = red.inertias[k]
        mass.append(inert.mass)
        com.append(np.asarray(inert.lever).ravel())
        inertia.append(np.asarray(inert.inertia))
        names.append(red.names[k])
    q_min, q_max = np.asarray(q_min), np.asarray(q_max)
    stop = ~np.asarray(continuous, bool)
    bad = stop & ~(np.isfinite(q_min) & np.isfinite(q_max) & (q_min < q_max))
    if np.any(bad):
        i = int(np.argmax(bad))
        raise ModelFileError(f"{source}: joint {names[i]!r} needs finite limits with lower < upper "
                             f"(got lower={q_min[i]:g}, upper={q_max[i]:g}); a joint without stops is "
                             "type=\"continuous\"")
    tau = np.asarray(eff if tau_max is None else tau_max, dtype=float)
    if tau.shape != (n,):
        raise ModelFileError(f"{source}: expected {n} torque limits, got {tau.shape}")
    return Robot(
        T_prev_joint=np.asarray(T_prev), axis=np.asarray(axes, dtype=float),
        T_last_tip=np.asarray(tip_f.placement.homogeneous), q_min=q_min, q_max=q_max,
        tau_max=tau, mass=np.asarray(mass), com=np.asarray(com), inertia=np.asarray(inertia),
        name=name, joint_names=tuple(names), prismatic=tuple(bool(p) for p in prismatic),
        base_link=base_link, tip_link=tip_link, source=source,
        continuous=tuple(bool(c) for c in continuous),
    )


def pin_configuration(model, q) -> np.ndarray:
    """One value per joint of a chain's reduced model, (n,), as Pinocchio's configuration
    (nq,): the pair (cos q, sin q) for a continuous joint (the only place it appears)."""
    q = np.asarray(q, float)
    out = np.zeros(model.nq)
    for k, qi in zip(range(1, model.njoints), q):
        jm = model.joints[k]
        out[jm.idx_q:jm.idx_q + jm.nq] = (np.cos(qi), np.sin(qi)) if jm.nq == 2 else qi
    return out


def urdf_text(path: str | Path) -> str:
    """The text of a URDF file; ModelFileError when it is missing or unreadable."""
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"URDF file {str(path)!r} does not exist" if not path.exists()
                             else f"{path}: not a file (expected a URDF file)")
    try:
        return path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ModelFileError(f"{path}: cannot read it as text ({exc})") from None


def load_urdf(path: str | Path, base_link: str | None = None, tip_link: str | None = None,
              *, name: str | None = None, xml: str | None = None) -> Robot:
    """The serial chain ``base_link -> tip_link`` of a URDF file (or of URDF text ``xml``,
    with ``path`` the name its messages use).

    Without ``base_link``: the URDF's root link. Without ``tip_link``: the one leaf link
    with the most movable joints below the base; if several leaves tie (a gripper's
    fingers, two arms) a ModelFileError lists them.
    """
    text = urdf_text(path) if xml is None else xml
    model = pin_model_from_urdf(path, xml=text)
    tree = read_tree(text, str(path))
    links = _body_frames(model)
    base_link = base_link or root_link(tree)
    if not _has_link(model, base_link):
        raise LinkNotFoundError("base link", base_link, str(path), _closest_first(base_link, links))
    tip_link = tip_link or default_tip(tree, base_link)
    return robot_from_pin_model(model, base_link, tip_link, name=name or Path(path).stem, source=str(path),
                                tree=tree)
