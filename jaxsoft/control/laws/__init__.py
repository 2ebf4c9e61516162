"""The servo laws, by name: the one list the command line, the gains files and the
benchmarks read. A law is a :class:`~jaxsoft.control.laws.base.ServoLaw` in its own
module; adding one is that module plus one line in ``_SHIPPED`` below (or, from outside
the package, a call of :func:`register_law`)."""

from __future__ import annotations

from jaxsoft.control.laws.base import GainSpec, LawInput, ServoLaw, gain, gain_specs, gains_class
from jaxsoft.errors import ConfigError

_LAWS: dict[str, ServoLaw] = {}
# The shipped laws, imported when first asked for by name (the MPC's module alone took
# 0.15-0.47 s to import in every ``jaxsoft servo``, whichever law it ran): name -> (module, attribute).
_SHIPPED = {"transpose": ("jaxsoft.control.laws.transpose", "TRANSPOSE"), "dls": ("jaxsoft.control.laws.dls", "DLS"),
            "mpc": ("jaxsoft.control.laws.mpc", "MPC")}


def _load_shipped(name: str) -> None:
    if name in _SHIPPED and name not in _LAWS:
        import importlib

        module, attribute = _SHIPPED[name]
        _LAWS[name] = getattr(importlib.import_module(module), attribute)


def register_law(law: ServoLaw) -> ServoLaw:
    """Add ``law`` to the registry under ``law.name`` (a name may be registered once)."""
    if not isinstance(law, ServoLaw):
        raise TypeError(f"register_law: expected a ServoLaw, got {type(law).__name__}")
    _load_shipped(law.name)
    if law.name in _LAWS and _LAWS[law.name] is not law:
        raise ValueError(f"servo law {law.name!r} is already registered")
    _LAWS[law.name] = law
    return law


def unregister_law(name: str) -> None:
    """Remove a law registered by :func:`register_law` (tests and plug-ins)."""
    _LAWS.pop(name, None)
    _SHIPPED.pop(name, None)


def law_names() -> tuple[str, ...]:
    """Names of the registered laws, the shipped ones first, then in registration order."""
    return tuple(dict.fromkeys([*_SHIPPED, *_LAWS]))


def get_law(name: str, source: str = "servo config", field: str = "law") -> ServoLaw:
    """The law called ``name``; a :class:`ConfigError` naming ``source`` and ``field`` and
    listing the registered laws otherwise."""
    try:
        _load_shipped(name)
        return _LAWS[name]
    except (KeyError, TypeError):
        raise ConfigError(source, field, f"unknown servo law {name!r}; expected one of "
                          f"{', '.join(law_names())}") from None


__all__ = ["GainSpec", "LawInput", "ServoLaw", "gain", "gain_specs", "gains_class", "get_law", "law_names",
           "register_law", "unregister_law"]
