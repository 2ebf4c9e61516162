"""What a URDF must get right before we build a chain from it, read from its XML.

Pinocchio accepts physically impossible files (a negative mass, a joint axis of length
zero, an effort limit of zero) and folds fixed links together, which can hide the bad
number; downstream they turn into a table with no bin reached or a payload of 0 everywhere.
So we read the file's own elements:

- impossible (:class:`~jaxsoft.errors.ModelFileError`, naming the file and the link or
  joint): a negative or non-finite mass, inertia or origin anywhere; on the chain, a
  movable joint whose axis has length zero or whose effort limit is zero or negative;
- doubtful (a logged warning): a chain joint without an effort limit (its payload is
  unbounded), a chain whose moving bodies weigh nothing (every payload is the torque limit
  over the lever), an inertia that breaks the triangle inequality.

The file's tree also tells :func:`default_tip` which link a chain without a named tip
should end at.
"""

from __future__ import annotations

import logging
import math
import xml.etree.ElementTree as ET
from typing import NamedTuple

from jaxsoft.errors import ModelFileError

log = logging.getLogger(__name__)

MOVABLE = ("revolute", "continuous", "prismatic")


class UrdfJoint(NamedTuple):
    name: str
    type: str
    parent: str
    child: str
    axis: tuple | None      # (3,) as written, None when the element is absent (URDF: x)
    effort: float | None    # None when there is no <limit effort=...>


class UrdfTree(NamedTuple):
    """The links and joints of a URDF, as written."""

    source: str
    links: tuple            # link names, in file order
    joints: tuple           # UrdfJoint, in file order
    masses: dict            # link -> mass [kg] (links with an <inertial>)


def _floats(text: str | None, source: str, what: str, n: int) -> tuple | None:
    if text is None:
        return None
    try:
        v = tuple(float(x) for x in text.split())
    except ValueError:
        raise ModelFileError(f"{source}: {what}: expected {n} numbers, got {text!r}") from None
    if len(v) != n or not all(math.isfinite(x) for x in v):
        raise ModelFileError(f"{source}: {what}: expected {n} finite numbers, got {text!r}")
    return v


def read_tree(xml: str, source: str) -> UrdfTree:
    """Links, joints and masses of URDF text; impossible numbers raise ModelFileError."""
    try:
        root = ET.fromstring(xml)
    except ET.ParseError as exc:
        raise ModelFileError(f"{source}: not a valid URDF ({exc})") from None
    links, masses = [], {}
    for link in root.iter("link"):
        name = link.get("name", "")
        links.append(name)
        inertial = link.find("inertial")
        if inertial is None:
            continue
        origin = inertial.find("origin")
        if origin is not None:
            _floats(origin.get("xyz", "0 0 0"), source, f"link {name!r}: inertial origin xyz", 3)
        m = inertial.find("mass")
        if m is not None:
            (mass,) = _floats(m.get("value", "0"), source, f"link {name!r}: mass", 1)
            if mass < 0:
                raise ModelFileError(f"{source}: link {name!r}: mass {mass:g} kg is negative (expected >= 0)")
            masses[name] = mass
        I = inertial.find("inertia")
        if I is not None:
            vals = {k: _floats(I.get(k, "0"), source, f"link {name!r}: inertia {k}", 1)[0]
                    for k in ("ixx", "iyy", "izz", "ixy", "ixz", "iyz")}
            d = (vals["ixx"], vals["iyy"], vals["izz"])
            if min(d) < 0:
                raise ModelFileError(f"{source}: link {name!r}: inertia ixx, iyy, izz = {d} has a negative "
                                     "moment (expected >= 0)")
            if any(2 * x > sum(d) * (1 + 1e-6) + 1e-12 for x in d):
                log.warning("%s: link %r: inertia ixx, iyy, izz = %s breaks the triangle inequality "
                            "(no rigid body has it)", source, name, d)
    joints = []
    for j in root.iter("joint"):
        name = j.get("name", "")
        parent, child = j.find("parent"), j.find("child")
        origin = j.find("origin")
        if origin is not None:
            _floats(origin.get("xyz", "0 0 0"), source, f"joint {name!r}: origin xyz", 3)
            _floats(origin.get("rpy", "0 0 0"), source, f"joint {name!r}: origin rpy", 3)
        axis = j.find("axis")
        limit = j.find("limit")
        effort = None
        if limit is not None and limit.get("effort") is not None:
            (effort,) = _floats(limit.get("effort"), source, f"joint {name!r}: effort limit", 1)
        joints.append(UrdfJoint(
            name=name, type=j.get("type", ""),
            parent=parent.get("link", "") if parent is not None else "",
            child=child.get("link", "") if child is not None else "",
            axis=_floats(axis.get("xyz", "1 0 0"), source, f"joint {name!r}: axis xyz", 3) if axis is not None else None,
            effort=effort))
    return UrdfTree(source, tuple(links), tuple(joints), masses)


def check_chain(tree: UrdfTree, chain_joints) -> None:
    """Refuse impossible chain joints, warn about doubtful ones. chain_joints: names."""
    by_name = {j.name: j for j in tree.joints}
    src = tree.source
    moving = []
    for name in chain_joints:
        j = by_name.get(name)
        if j is None or j.type not in MOVABLE:
            continue
        if j.axis is not None and math.hypot(*j.axis) < 1e-9:
            raise ModelFileError(f"{src}: joint {name!r}: axis xyz = {' '.join(f'{a:g}' for a in j.axis)} has "
                                 "length zero (expected a direction, e.g. 0 0 1)")
        if j.effort is None:
            log.warning("%s: joint %r has no effort limit: its payload (Eq. 4.5) is unbounded", src, name)
        elif j.effort <= 0:
            raise ModelFileError(f"{src}: joint {name!r}: effort limit {j.effort:g} is not positive (expected "
                                 "the joint's torque or force limit in N m or N, > 0)")
        moving.append(j)
    if moving and sum(tree.masses.get(lk, 0.0) for lk in _below(tree, moving[0].child)) == 0.0:
        log.warning("%s: the links the chain's joints move have no mass: gravity torques are zero and "
                    "each payload is a torque limit over its lever", src)


def _below(tree: UrdfTree, link: str) -> list[str]:
    """``link`` and every link below it."""
    children: dict[str, list] = {}
    for j in tree.joints:
        children.setdefault(j.parent, []).append(j.child)
    out, stack = [], [link]
    while stack:
        lk = stack.pop()
        if lk not in out:
            out.append(lk)
            stack += children.get(lk, [])
    return out


def default_tip(tree: UrdfTree, base_link: str) -> str:
    """The tip of a chain from ``base_link`` when none is given: the one leaf link below it
    with the most movable joints in between. Several such leaves (a gripper's fingers
    beside its tool frame, two arms of one robot) are ambiguous: ModelFileError lists them."""
    children: dict[str, list] = {}
    for j in tree.joints:
        children.setdefault(j.parent, []).append(j)
    depth, stack = {base_link: 0}, [base_link]
    while stack:
        link = stack.pop()
        for j in children.get(link, []):
            if j.child not in depth:
                depth[j.child] = depth[link] + (j.type in MOVABLE)
                stack.append(j.child)
    leaves = [lk for lk in depth if lk != base_link and not children.get(lk)]
    if not leaves:
        raise ModelFileError(f"{tree.source}: no link below {base_link!r}: give base_link and tip_link")
    most = max(depth[lk] for lk in leaves)
    best = sorted(lk for lk in leaves if depth[lk] == most)
    if most == 0:
        raise ModelFileError(f"{tree.source}: no movable joint below {base_link!r}: give base_link and tip_link")
    if len(best) > 1:
        shown = ", ".join(best[:12]) + (f" and {len(best) - 12} more" if len(best) > 12 else "")
        raise ModelFileError(
            f"{tree.source}: {len(best)} links end a chain of {most} joints from {base_link!r}: {shown}; "
            f"choose one with tip_link (e.g. load_robot(path, {base_link!r}, {best[0]!r}))")
    return best[0]


def root_link(tree: UrdfTree) -> str:
    """The link that is no joint's child (the URDF's root)."""
    children = {j.child for j in tree.joints}
    roots = [lk for lk in tree.links if lk not in children]
    if not roots:
        raise ModelFileError(f"{tree.source}: every link is some joint's child (a loop): give base_link")
    return roots[0]
