"""Numbers a user gives: the one set of checks for config fields, function arguments and
command-line flags.

A number is finite unless a field says otherwise (NaN never is a value: it slips past
every ``<`` and ``>``), lies in the field's range, and an integer is an integer (not a
bool, not 3.5); seeds are integers in ``[0, SEED_MAX]``, used as given (JAX keys take 32
bits: a larger or negative seed would silently alias another, so it is refused).

Config fields and arguments raise :class:`jaxsoft.errors.ConfigError` naming the source
and field; command-line flags use the ``*_arg`` factories as argparse ``type=``, so a bad
flag is refused before any work with ``argument --flag: expected ..., got ...``.
"""

from __future__ import annotations

import argparse
import math
import operator

from jaxsoft.errors import ConfigError

SEED_MAX = 2**32 - 1  # seeds are used as given: JAX's PRNG keys take 32 bits


def range_text(lo=None, hi=None, lo_open: bool = False, hi_open: bool = False) -> str:
    """``>= 0``, ``> 0``, ``<= 1``, ``in [0, 1]``, ``in (0, 600]`` or ``""``."""
    if lo is not None and hi is not None:
        return f"in {'(' if lo_open else '['}{_fmt(lo)}, {_fmt(hi)}{')' if hi_open else ']'}"
    if lo is not None:
        return f"{'>' if lo_open else '>='} {_fmt(lo)}"
    if hi is not None:
        return f"{'<' if hi_open else '<='} {_fmt(hi)}"
    return ""


def _fmt(x) -> str:
    return str(x) if isinstance(x, int) else f"{x:g}"


def _in_range(v, lo, hi, lo_open, hi_open) -> bool:
    if lo is not None and not (v > lo if lo_open else v >= lo):
        return False
    return hi is None or (v < hi if hi_open else v <= hi)


def number_problem(value, lo=None, hi=None, lo_open=False, hi_open=False, allow_inf=False) -> str | None:
    """Why ``value`` is not a number in the range (None when it is one)."""
    expected = "a number" if allow_inf else "a finite number"
    rng = range_text(lo, hi, lo_open, hi_open)
    expected += f" {rng}" if rng else ""
    if isinstance(value, bool) or not isinstance(value, (int, float)) and not hasattr(value, "__float__"):
        return f"expected {expected}, got {value!r}"
    try:
        v = float(value)
    except (TypeError, ValueError, OverflowError):
        return f"expected {expected}, got {value!r}"
    if math.isnan(v) or (math.isinf(v) and not allow_inf) or not _in_range(v, lo, hi, lo_open, hi_open):
        return f"expected {expected}, got {value!r}"
    return None


def number(value, field: str, source: str = "", *, lo=None, hi=None, lo_open: bool = False,
           hi_open: bool = False, allow_inf: bool = False) -> float:
    """``value`` as a float, or :class:`ConfigError` (``source``, ``field``) unless it is a
    finite number (infinity too with ``allow_inf``) in the range."""
    problem = number_problem(value, lo, hi, lo_open, hi_open, allow_inf)
    if problem:
        raise ConfigError(source, field, problem)
    return float(value)


def number_fields(obj, source: str, names, **limits) -> None:
    """:func:`number` on each named field of ``obj`` (a settings dataclass in its
    ``__post_init__``), the field's name naming it; ``limits``: ``lo``, ``hi``, ..."""
    for name in names:
        number(getattr(obj, name), name, source, **limits)


def integer_problem(value, lo=None, hi=None) -> str | None:
    """Why ``value`` is not an integer in [lo, hi] (None when it is one)."""
    rng = range_text(lo, hi)
    expected = "an integer" + (f" {rng}" if rng else "")
    if isinstance(value, bool):
        return f"expected {expected}, got {value!r}"
    try:
        v = operator.index(value)  # int and NumPy integers, not 3.0
    except TypeError:
        return f"expected {expected}, got {value!r}"
    if not _in_range(v, lo, hi, False, False):
        return f"expected {expected}, got {v}"
    return None


def integer(value, field: str, source: str = "", *, lo=None, hi=None) -> int:
    """``value`` as an int, or :class:`ConfigError` unless it is an integer in [lo, hi]."""
    problem = integer_problem(value, lo, hi)
    if problem:
        raise ConfigError(source, field, problem)
    return operator.index(value)


def seed(value, field: str = "seed", source: str = "") -> int:
    """A seed: an integer in [0, SEED_MAX], used as given (see the module docstring)."""
    return integer(value, field, source, lo=0, hi=SEED_MAX)


def table_fields(d, allowed, source: str, prefix: str = "") -> None:
    """A config table whose every key is ``allowed``: else :class:`ConfigError` naming the
    table (``prefix`` without its dot, ``<top>`` for the file) or the unknown field and the
    valid ones."""
    if not isinstance(d, dict):
        raise ConfigError(source, prefix.rstrip(".") or "<top>", f"expected a table, got {type(d).__name__}")
    for k in d:
        if k not in allowed:
            raise ConfigError(source, f"{prefix}{k}", f"unknown field: expected one of {', '.join(sorted(allowed))}")


def required_fields(d, required, source: str, prefix: str, why: str) -> None:
    """:class:`ConfigError` at the first key of ``required`` (in order) that the table ``d``
    lacks, "missing (``why``)" (``why``: what needs them, e.g. "a path needs start, end and n")."""
    for k in required:
        if k not in d:
            raise ConfigError(source, f"{prefix}{k}", f"missing ({why})")


def unique_names(names, source: str, field, what: str) -> None:
    """:class:`ConfigError` at the first name that repeats an earlier one (``field(i)``
    names the i-th one's field, ``what`` says what is named)."""
    for i, n in enumerate(names):
        if n in names[:i]:
            raise ConfigError(source, field(i), f"duplicate {what} name {n!r}")


# ------------------------------------------------------------------ command-line flags


def _named(fn, name):
    fn.__name__ = name  # argparse names the type in its messages
    return fn


def float_arg(lo=None, hi=None, lo_open: bool = False, hi_open: bool = False, allow_inf: bool = False):
    """An argparse ``type=``: a finite number in the range, else a usage error."""
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            v = text
        problem = number_problem(v, lo, hi, lo_open, hi_open, allow_inf)
        if problem:  # the text as given, not as parsed
            raise argparse.ArgumentTypeError(problem.rsplit(", got ", 1)[0] + f", got {text}")
        return v

    return _named(parse, "number")


def int_arg(lo=None, hi=None):
    """An argparse ``type=``: an integer (decimal digits) in [lo, hi], else a usage error."""
    def parse(text: str) -> int:
        try:
            v = int(text.strip().replace("_", ""), 10)
        except ValueError:
            rng = range_text(lo, hi)
            raise argparse.ArgumentTypeError(f"expected an integer{' ' + rng if rng else ''}, got {text}") from None
        problem = integer_problem(v, lo, hi)
        if problem:
            raise argparse.ArgumentTypeError(problem)
        return v

    return _named(parse, "integer")


FINITE = float_arg()
POSITIVE = float_arg(0, lo_open=True)
NON_NEGATIVE = float_arg(0)
FRACTION = float_arg(0, 1)
COUNT = int_arg(1)  # how many of something (at least one)
NON_NEGATIVE_INT = int_arg(0)
SEED = _named(int_arg(0, SEED_MAX), "seed")  # seeds: see the module docstring
