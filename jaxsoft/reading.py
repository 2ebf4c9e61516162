"""Reading files: the one path every input file of the package takes.

Whatever a user gives where a config, a CSV, a gains file or a ``result.json`` belongs (a
missing file, a folder, a binary file, text that is not UTF-8, malformed TOML or JSON,
JSON of the wrong type such as ``5`` or ``null``), the reader raises a one-line error
naming the file and what was expected, never a traceback: :class:`ConfigError` for
configs (TOML: task, study, carry, gains, robot files), :class:`InputDataError` for data
(JSON results, CSV streams). What the content means is checked by each format's parser;
this module only turns bytes into text, tables and rows.
"""

from __future__ import annotations

import csv
import json
import tomllib
from pathlib import Path

from jaxsoft.errors import ConfigError, InputDataError

# How many bytes of a file are scanned for NUL (a text file has none; a binary one soon does).
_BINARY_SCAN = 8192


def _fail(error, path, problem: str):
    if error is ConfigError:
        return ConfigError(str(path), "<file>", problem)
    return error(f"{path}: {problem}")


def read_bytes(path, what: str = "file", error=InputDataError) -> bytes:
    """The bytes of ``path``; a missing file, a folder or an unreadable one is ``error``
    (:class:`InputDataError` or :class:`ConfigError`) naming it and ``what`` it should be."""
    path = Path(path)
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise _fail(error, path, f"no such file (expected {what})") from None
    except IsADirectoryError:
        raise _fail(error, path, f"is a folder, expected {what}") from None
    except PermissionError:
        raise _fail(error, path, f"permission denied (cannot read {what})") from None
    except OSError as exc:
        if path.is_dir():
            raise _fail(error, path, f"is a folder, expected {what}") from None
        raise _fail(error, path, f"cannot read {what} ({exc.strerror or exc})") from None


def read_text(path, what: str = "text file", error=InputDataError) -> str:
    """The text of ``path`` (UTF-8, a byte-order mark allowed); a binary file or text in
    another encoding is ``error`` naming the file and where decoding failed."""
    data = read_bytes(path, what, error)
    nul = data.find(b"\0", 0, _BINARY_SCAN)
    if nul >= 0:
        raise _fail(error, path, f"a binary file (NUL byte at offset {nul}), expected {what}")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data[:exc.start].count(b"\n") + 1
        raise _fail(error, path, f"not UTF-8 text (byte 0x{data[exc.start]:02x} on line {line}), "
                                 f"expected {what}; save it as UTF-8") from None


def read_toml(path, what: str = "a TOML config file", error=ConfigError) -> dict:
    """The table of a TOML file (every config format: task, study, carry, gains, robot)."""
    text = read_text(path, what, error)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise _fail(error, path, f"not valid TOML ({exc}), expected {what}") from None


_JSON_TYPES = {dict: "a JSON object ({...})", list: "a JSON array ([...])"}


def _json_type(v) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "a boolean"
    if isinstance(v, (int, float)):
        return "a number"
    if isinstance(v, str):
        return "a string"
    return "an array" if isinstance(v, list) else "an object"


def _refuse_constant(name):
    raise ValueError(f"{name} is not a JSON number")


def _finite_float(text: str) -> float:
    v = float(text)
    if v in (float("inf"), float("-inf")):  # 1e400: valid JSON, but no finite float holds it
        raise ValueError(f"{text} is too large for a float")
    return v


def read_json(path, what: str = "a JSON file", expect: type = dict, error=InputDataError):
    """The data of a JSON file, whose top level must be an ``expect`` (dict or list).
    ``NaN`` and ``Infinity`` (not JSON, though Python writes them) are refused, as are
    numbers too large for a float (``1e400``)."""
    text = read_text(path, what, error)
    try:
        data = json.loads(text, parse_constant=_refuse_constant, parse_float=_finite_float)
    except ValueError as exc:  # JSONDecodeError is a ValueError
        raise _fail(error, path, f"not valid JSON ({exc}), expected {what}") from None
    if expect is not None and not isinstance(data, expect):
        raise _fail(error, path, f"expected {what} holding {_JSON_TYPES.get(expect, expect.__name__)}, "
                                 f"got {_json_type(data)}")
    return data


def read_csv_rows(path, what: str = "a CSV file", error=InputDataError) -> list[tuple[int, list[str]]]:
    """The non-blank rows of a CSV file as (1-based line number, stripped cells); lines
    starting with ``#`` are comments. A quote left open is ``error`` naming the line."""
    text = read_text(path, what, error)
    rows = []
    reader = csv.reader(text.splitlines())
    try:
        for rec in reader:
            if not rec or not "".join(rec).strip() or rec[0].lstrip().startswith("#"):
                continue
            rows.append((reader.line_num, [c.strip() for c in rec]))
    except csv.Error as exc:
        raise _fail(error, path, f"line {reader.line_num}: not valid CSV ({exc})") from None
    return rows


def is_number(cell: str) -> bool:
    """Whether a CSV cell parses as a number (a header cell does not)."""
    try:
        float(cell)
        return True
    except ValueError:
        return False
