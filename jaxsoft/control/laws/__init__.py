"""The servo laws, by name: the one list the command line, the gains files and the
benchmarks read. A law is a :class:`~jaxsoft.control.laws.base.ServoLaw` in its own
module; adding one is that module plus one ``register_law`` line below."""

from __future__ import annotations

from jaxsoft.control.laws.base import GainSpec, LawInput, ServoLaw, gain, gain_specs, gains_class
from jaxsoft.errors import ConfigError

_LAWS: dict[str, ServoLaw] = {}


def register_law(law: ServoLaw) -> ServoLaw:
    """Add ``law`` to the registry under ``law.name`` (a name may be registered once)."""
    if not isinstance(law, ServoLaw):
        raise TypeError(f"register_law: expected a ServoLaw, got {type(law).__name__}")
    if law.name in _LAWS and _LAWS[law.name] is not law:
        raise ValueError(f"servo law {law.name!r} is already registered")
    _LAWS[law.name] = law
    return law


def unregister_law(name: str) -> None:
    """Remove a law registered by :func:`register_law` (tests and plug-ins)."""
    _LAWS.pop(name, None)


def law_names() -> tuple[str, ...]:
    """Names of the registered laws, in registration order."""
    return tuple(_LAWS)


def get_law(name: str, source: str = "servo config", field: str = "law") -> ServoLaw:
    """The law called ``name``; a :class:`ConfigError` naming ``source`` and ``field`` and
    listing the registered laws otherwise."""
    try:
        return _LAWS[name]
    except (KeyError, TypeError):
        raise ConfigError(source, field, f"unknown servo law {name!r}; expected one of {', '.join(_LAWS)}") from None


from jaxsoft.control.laws.dls import DLS  # noqa: E402
from jaxsoft.control.laws.mpc import MPC  # noqa: E402
from jaxsoft.control.laws.transpose import TRANSPOSE  # noqa: E402

register_law(TRANSPOSE)
register_law(DLS)
register_law(MPC)

__all__ = ["GainSpec", "LawInput", "ServoLaw", "gain", "gain_specs", "gains_class", "get_law", "law_names",
           "register_law", "unregister_law"]
