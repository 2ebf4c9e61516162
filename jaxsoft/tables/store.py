"""Save, load and cache workspace tables.

One ``.npz`` file per table holding only the reached bins (sorted flat indices and their
values; a Kaa table reaches a few percent of its 35 M bins) plus a JSON header with the
spec, the robot fingerprint, the spec hash and a CRC-32 of the stored arrays (on top of
the zip format's own CRC per member). Loading checks all of them and densifies; a
truncated, corrupted or mismatched file is refused with a :class:`TableFileError` that
names the file and what was wrong. Writes go to a temporary file in the same directory
and are renamed into place (``os.replace``), so a crash never leaves a half-written table
behind.

Loading a Kaa table (2.9 M reached bins of 38.8 M) takes well under a second: the dense
arrays are filled in 64-byte-aligned NumPy buffers that JAX adopts without a copy
(``device_put(..., may_alias=True)``); an unaligned copy alone took 0.4 s per array.
"""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
import zlib
from pathlib import Path

import numpy as np

from jaxsoft.errors import TableFileError
from jaxsoft.tables.spec import TableSpec, default_spec
from jaxsoft.tables.table import Table, host_zeros

FORMAT = "jaxsoft-table"
FORMAT_VERSION = 2
_STORED = ("flat", "w_max", "payload_at_w", "payload_best", "hits")
_DTYPES = {"flat": np.int32, "w_max": np.float32, "payload_at_w": np.float32,
           "payload_best": np.float32, "hits": np.int32}


def _digest(arrays: dict) -> str:
    """CRC-32 of the stored arrays, in a fixed order (an integrity check, not a signature)."""
    crc = 0
    for name in _STORED:
        crc = zlib.crc32(name.encode(), crc)
        crc = zlib.crc32(np.ascontiguousarray(arrays[name]).view(np.uint8), crc)
    return f"{crc:08x}"


def save_table(table: Table, path) -> Path:
    """Write ``table`` to ``path`` (.npz) atomically; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    reached = np.asarray(table.reached)
    flat = np.flatnonzero(reached).astype(np.int32)
    arrays = {"flat": flat}
    for name in _STORED[1:]:
        arrays[name] = np.asarray(getattr(table, name))[flat].astype(_DTYPES[name])
    header = {
        "format": FORMAT, "format_version": FORMAT_VERSION,
        "robot_name": table.robot_name, "robot_fingerprint": table.robot_fingerprint,
        "spec": table.spec.to_dict(), "spec_hash": table.spec.spec_hash(),
        "gravity_base": list(table.gravity_base), "n_configurations": table.n_configurations,
        "n_outside": table.n_outside, "n_reached": int(flat.size), "crc32": _digest(arrays),
    }
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, header=np.frombuffer(json.dumps(header).encode(), np.uint8), **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def read_header(path) -> dict:
    """The JSON header of a saved table (cheap: does not read the arrays)."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            return _parse_header(path, z)
    except TableFileError:
        raise
    except FileNotFoundError:
        raise TableFileError(f"{path}: no such table file") from None
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise TableFileError(f"{path}: not a readable table file (truncated or corrupted: {exc})") from None


def _parse_header(path: Path, z) -> dict:
    if "header" not in z.files:
        raise TableFileError(f"{path}: not a jaxsoft table (no header)")
    try:
        header = json.loads(bytes(z["header"]).decode())
    except (ValueError, UnicodeDecodeError) as exc:
        raise TableFileError(f"{path}: corrupted header ({exc})") from None
    if header.get("format") != FORMAT:
        raise TableFileError(f"{path}: not a jaxsoft table (format {header.get('format')!r})")
    if header.get("format_version") != FORMAT_VERSION:
        raise TableFileError(f"{path}: table format version {header.get('format_version')}, "
                             f"this jaxsoft reads version {FORMAT_VERSION}: rebuild it")
    return header


def load_table(path, robot=None, spec: TableSpec | None = None) -> Table:
    """Read a table saved by :func:`save_table`.

    Checks the file's integrity (CRC-32 of the arrays), its spec hash, and where given,
    that it was built for ``robot`` (same fingerprint) and ``spec``. Raises
    :class:`TableFileError` otherwise.
    """
    import jax

    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            header = _parse_header(path, z)
            missing = [n for n in _STORED if n not in z.files]
            if missing:
                raise TableFileError(f"{path}: truncated table (missing arrays {', '.join(missing)})")
            arrays = {n: z[n] for n in _STORED}
    except TableFileError:
        raise
    except FileNotFoundError:
        raise TableFileError(f"{path}: no such table file") from None
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError) as exc:
        raise TableFileError(f"{path}: not a readable table file (truncated or corrupted: {exc})") from None

    try:
        file_spec = TableSpec.from_dict(header["spec"], source=str(path))
    except Exception as exc:  # noqa: BLE001 - any malformed spec is a corrupted file
        raise TableFileError(f"{path}: corrupted spec in header ({exc})") from None
    if file_spec.spec_hash() != header.get("spec_hash"):
        raise TableFileError(f"{path}: spec hash mismatch (file says {header.get('spec_hash')}, "
                             f"its spec hashes to {file_spec.spec_hash()}): built by another "
                             "version of the binning rule or edited; rebuild it")
    if spec is not None and spec.spec_hash() != file_spec.spec_hash():
        raise TableFileError(f"{path}: built for another spec (file {file_spec.spec_hash()}, "
                             f"wanted {spec.spec_hash()}): rebuild it")
    if robot is not None and robot.fingerprint() != header.get("robot_fingerprint"):
        raise TableFileError(f"{path}: built for robot {header.get('robot_name')!r} with fingerprint "
                             f"{header.get('robot_fingerprint')}, not for {robot.name!r} "
                             f"({robot.fingerprint()}): rebuild it")
    for name in _STORED:
        a = arrays[name]
        if a.dtype != _DTYPES[name] or a.shape != (header.get("n_reached"),):
            raise TableFileError(f"{path}: array {name!r} has dtype {a.dtype} shape {a.shape}, "
                                 f"expected {np.dtype(_DTYPES[name])} ({header.get('n_reached')},)")
    if _digest(arrays) != header.get("crc32"):
        raise TableFileError(f"{path}: checksum mismatch: the file is corrupted; rebuild it")
    flat = arrays["flat"]
    size = file_spec.size
    if flat.size and (flat.min() < 0 or flat.max() >= size):
        raise TableFileError(f"{path}: bin indices out of range for shape {file_spec.shape}")

    dense = {}
    reached = host_zeros(size, bool)
    reached[flat] = True
    dense["reached"] = reached
    for name in _STORED[1:]:
        a = host_zeros(size, _DTYPES[name])
        a[flat] = arrays[name]
        dense[name] = a
    # the buffers are ours alone, so JAX may adopt them without a copy
    return Table(**{k: jax.device_put(v, may_alias=True) for k, v in dense.items()}, spec=file_spec,
                 robot_name=header["robot_name"], robot_fingerprint=header["robot_fingerprint"],
                 gravity_base=tuple(header["gravity_base"]),
                 n_configurations=int(header["n_configurations"]), n_outside=int(header["n_outside"]))


def cache_dir(cache_dir=None) -> Path:
    """Where tables are cached: the argument, else $JAXSOFT_CACHE, else
    $XDG_CACHE_HOME/jaxsoft/tables (default ~/.cache/jaxsoft/tables)."""
    if cache_dir is not None:
        return Path(cache_dir)
    env = os.environ.get("JAXSOFT_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "jaxsoft" / "tables"


def cache_path(robot, spec: TableSpec, cache_dir_=None) -> Path:
    """The cache file of (robot, spec): keyed by robot fingerprint and spec hash."""
    return cache_dir(cache_dir_) / f"{robot.name}-{robot.fingerprint()}-{spec.spec_hash()}.npz"


def get_table(robot, spec: TableSpec | None = None, cache_dir=None, progress: bool = True) -> Table:
    """The table of (robot, spec) from the cache, or built (with a progress bar) and cached.

    A cached file that fails its checks is rebuilt (and overwritten), never used.
    """
    from jaxsoft.tables.build import build_table

    spec = spec or default_spec(robot.name, robot)
    path = cache_path(robot, spec, cache_dir)
    if path.exists():
        try:
            return load_table(path, robot=robot, spec=spec)
        except TableFileError as exc:
            import sys

            print(f"jaxsoft: rebuilding table ({exc})", file=sys.stderr)
    table = build_table(robot, spec, progress=progress)
    save_table(table, path)
    return table
