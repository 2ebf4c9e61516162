"""Placement objective terms: the interface (:mod:`~jaxsoft.placement.terms.base`), the
built-in Algorithm 5 bin term, and the registry by which a task config names more terms.

Adding a term: write it in its own module (a frozen dataclass subclassing
:class:`BinTerm` or :class:`DesignTerm`, with a ``kind``) and register it, either below
with the built-in ones or at run time with :func:`register_term`; a task config then lists
it::

    [[terms]]
    kind = "base_clearance"
    min_distance_m = 0.8
"""

from __future__ import annotations

from jaxsoft.placement.terms.algorithm5 import Algorithm5
from jaxsoft.placement.terms.base import BinInputs, BinTerm, BinValues, Design, DesignTerm, ObjectiveTerm

_TERMS: dict[str, type[ObjectiveTerm]] = {}  # kind -> class (Algorithm 5 is built into every task)


def register_term(cls: type[ObjectiveTerm]) -> type[ObjectiveTerm]:
    """Make a term class available to task configs by its ``kind`` (usable as a decorator)."""
    if not (isinstance(cls, type) and issubclass(cls, (BinTerm, DesignTerm))):
        raise TypeError(f"{cls!r} is not a BinTerm or DesignTerm subclass")
    kind = getattr(cls, "kind", None)
    if not isinstance(kind, str) or not kind or kind == Algorithm5.kind:
        raise ValueError(f"term class {cls.__name__} needs a kind (a name other than {Algorithm5.kind!r})")
    if _TERMS.get(kind, cls) is not cls:
        raise ValueError(f"a term of kind {kind!r} is registered already ({_TERMS[kind].__name__})")
    _TERMS[kind] = cls
    return cls


def term_kinds() -> tuple[str, ...]:
    """The registered term kinds."""
    return tuple(sorted(_TERMS))


def term_class(kind: str) -> type[ObjectiveTerm] | None:
    """The term class registered as ``kind``, or None."""
    return _TERMS.get(kind)


# The built-in terms beyond Algorithm 5 (issue 19): worst cases along the path, clearance.
from jaxsoft.placement.terms.path_manipulability import PathManipulability  # noqa: E402
from jaxsoft.placement.terms.path_payload import PathPayload  # noqa: E402
from jaxsoft.placement.terms.velocity import VelocityTransmission  # noqa: E402
from jaxsoft.placement.terms.clearance import Clearance  # noqa: E402

for _cls in (PathPayload, PathManipulability, VelocityTransmission, Clearance):
    register_term(_cls)

__all__ = ["Algorithm5", "Clearance", "PathManipulability", "PathPayload", "VelocityTransmission", "BinInputs", "BinTerm", "BinValues", "Design", "DesignTerm", "ObjectiveTerm",
           "register_term", "term_class", "term_kinds"]
