"""Save, load and cache workspace tables.

One file per table (``.jxtable``) holding only the reached bins (sorted flat indices and
their values; a Kaa table reaches 2.9 M of its 38.8 M bins) behind a JSON header with the
spec, the robot fingerprint, the spec hash, the array layout and CRC-32s of the header and
of the arrays. Layout::

    b"JAXSOFT-TABLE\0\0\0"  (16 bytes)   uint64 header length   uint32 header CRC-32
    header JSON (utf-8)       zero padding to a multiple of 64 bytes
    arrays, each at a 64-byte-aligned offset given in the header

Loading checks all of it and densifies; a truncated, corrupted or mismatched file is
refused with a :class:`TableFileError` that names the file and what was wrong. In the
cache (:func:`get_table`, ``jaxsoft tables build``) such a file is rebuilt instead, with a
warning: the cache holds derived data only (:func:`read_cached`). Writes go
to a temporary file in the same directory and are renamed into place (``os.replace``),
so a crash never leaves a half-written table behind.

Why not ``.npz``: reading a Kaa table through ``np.load`` (zipfile) took 0.3-0.5 s of the
1 s budget, a raw read 0.05-0.17 s. The dense arrays are filled in pre-faulted,
page-aligned buffers that JAX adopts without a copy (``device_put(..., may_alias=True)``);
an unaligned copy alone took 0.4 s per array.

Data derived from a table (a placement task's folded scores, say) can be cached beside it
in the same container (:func:`save_derived` / :func:`load_derived`, ``.jxderived``): keyed
by what it was derived with and tied to the table's checksum, so a rebuilt table never
reads a stale file.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import struct
import zlib
from pathlib import Path

import numpy as np

from jaxsoft.errors import TableFileError
from jaxsoft.files import atomic_open, cache_folder
from jaxsoft.progress import ProgressFn, report
from jaxsoft.tables.spec import TableSpec, default_spec
from jaxsoft.tables.table import Table, host_zeros

FORMAT = "jaxsoft-table"
FORMAT_VERSION = 3
SUFFIX = ".jxtable"
MAGIC = b"JAXSOFT-TABLE\0\0\0"
_PREFIX = struct.Struct("<16sQI")  # magic, header length, header CRC-32
_ALIGN = 64
_MAX_HEADER = 1 << 20
_STORED = ("flat", "w_max", "payload_at_w", "payload_best", "hits")
_DTYPES = {"flat": np.int32, "w_max": np.float32, "payload_at_w": np.float32,
           "payload_best": np.float32, "hits": np.int32}

log = logging.getLogger(__name__)


def _pad(n: int) -> int:
    return -(-n // _ALIGN) * _ALIGN


def _write_container(path: Path, header: dict, arrays: dict[str, np.ndarray]) -> Path:
    """Write ``header`` (JSON) and ``arrays`` (1-D, each 64-byte aligned) atomically, with
    the layout and the CRC-32 of the arrays added to the header."""
    layout, offset = [], 0
    for name, a in arrays.items():
        layout.append({"name": name, "dtype": a.dtype.str, "count": int(a.size), "offset": offset})
        offset = _pad(offset + a.nbytes)
    region = np.zeros(offset, np.uint8)
    for item in layout:
        a = np.ascontiguousarray(arrays[item["name"]]).reshape(-1).view(np.uint8)
        region[item["offset"]:item["offset"] + a.size] = a
    header = header | {"arrays": layout, "arrays_bytes": int(offset), "arrays_crc32": zlib.crc32(region)}
    text = json.dumps(header).encode()
    start = _pad(_PREFIX.size + len(text))
    with atomic_open(path, "wb") as f:
        f.write(_PREFIX.pack(MAGIC, len(text), zlib.crc32(text)))
        f.write(text)
        f.write(b"\0" * (start - _PREFIX.size - len(text)))
        f.write(memoryview(region))
    return path


def save_table(table: Table, path) -> Path:
    """Write ``table`` to ``path`` atomically; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    flat = np.flatnonzero(np.asarray(table.reached)).astype(np.int32)
    arrays = {"flat": flat}
    for name in _STORED[1:]:
        arrays[name] = np.ascontiguousarray(np.asarray(getattr(table, name))[flat], _DTYPES[name])
    header = {
        "format": FORMAT, "format_version": FORMAT_VERSION,
        "robot_name": table.robot_name, "robot_fingerprint": table.robot_fingerprint,
        "spec": table.spec.to_dict(), "spec_hash": table.spec.spec_hash(),
        "gravity_base": list(table.gravity_base), "n_configurations": table.n_configurations,
        "n_outside": table.n_outside, "n_reached": int(flat.size),
    }
    return _write_container(path, header, arrays)


def _read_header(path: Path, f, fmt: str = FORMAT, version: int = FORMAT_VERSION) -> tuple[dict, int]:
    """(header, offset of the arrays region) from an open container file."""
    raw = f.read(_PREFIX.size)
    if len(raw) < _PREFIX.size or not raw.startswith(MAGIC):
        raise TableFileError(f"{path}: not a jaxsoft table file (bad magic: truncated, or another format)")
    _, n, crc = _PREFIX.unpack(raw)
    if n > _MAX_HEADER:
        raise TableFileError(f"{path}: corrupted header (length {n})")
    text = f.read(n)
    if len(text) < n:
        raise TableFileError(f"{path}: truncated table file (header cut short)")
    if zlib.crc32(text) != crc:
        raise TableFileError(f"{path}: corrupted header (CRC-32 mismatch)")
    try:
        header = json.loads(text.decode())
    except ValueError as exc:  # undecodable or not JSON, though its CRC matches: written by something else
        raise TableFileError(f"{path}: corrupted header ({exc})") from None
    if not isinstance(header, dict):
        raise TableFileError(f"{path}: corrupted header (not a JSON object)")
    if header.get("format") != fmt:
        raise TableFileError(f"{path}: not a jaxsoft {fmt.removeprefix('jaxsoft-')} file "
                             f"(format {header.get('format')!r})")
    if header.get("format_version") != version:
        raise TableFileError(f"{path}: {fmt} format version {header.get('format_version')}, "
                             f"this jaxsoft reads version {version}: rebuild it")
    return header, _pad(_PREFIX.size + n)


def _open(path: Path):
    try:
        return open(path, "rb")
    except FileNotFoundError:
        raise TableFileError(f"{path}: no such table file") from None
    except OSError as exc:
        raise TableFileError(f"{path}: cannot read table file ({exc.strerror})") from None


def _read_arrays(path: Path, f, header: dict, start: int) -> dict[str, np.ndarray]:
    """The arrays of an open container (views of one page-aligned buffer), checked
    against the header's sizes, dtypes and CRC-32."""
    try:
        size_needed = int(header["arrays_bytes"])
        layout = [(a["name"], np.dtype(a["dtype"]), int(a["count"]), int(a["offset"])) for a in header["arrays"]]
    except Exception as exc:  # noqa: BLE001 - any malformed field is a corrupted file
        raise TableFileError(f"{path}: corrupted header ({exc})") from None
    f.seek(start)
    region = host_zeros(size_needed, np.uint8)
    got = f.readinto(memoryview(region))
    if got < size_needed:
        raise TableFileError(f"{path}: truncated table file ({start + got} of {start + size_needed} bytes)")
    if f.read(1):
        raise TableFileError(f"{path}: corrupted table file (data after the arrays)")
    if zlib.crc32(region) != header.get("arrays_crc32"):
        raise TableFileError(f"{path}: checksum mismatch: the file is corrupted; rebuild it")
    out = {}
    for name, dtype, count, offset in layout:
        if offset < 0 or offset + count * dtype.itemsize > size_needed:
            raise TableFileError(f"{path}: array {name!r} lies outside the file's data")
        out[name] = np.frombuffer(region, dtype, count, offset)
    return out


def load_table(path, robot=None, spec: TableSpec | None = None) -> Table:
    """Read a table saved by :func:`save_table`.

    Checks the file's integrity (CRC-32s, sizes), its spec hash, and where given, that it
    was built for ``robot`` (same fingerprint) and ``spec``. Raises
    :class:`TableFileError` otherwise.
    """
    import jax

    path = Path(path)
    with _open(path) as f:
        header, start = _read_header(path, f)
        try:
            file_spec = TableSpec.from_dict(header["spec"], source=str(path))
            n = int(header["n_reached"])
        except Exception as exc:  # noqa: BLE001 - any malformed field is a corrupted file
            raise TableFileError(f"{path}: corrupted header ({exc})") from None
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
        stored = _read_arrays(path, f, header, start)
    arrays = {}
    for name in _STORED:
        a = stored.get(name)
        if a is None or a.dtype != np.dtype(_DTYPES[name]) or a.size != n:
            raise TableFileError(f"{path}: array {name!r} missing or not {np.dtype(_DTYPES[name])} ({n},)")
        arrays[name] = a
    flat = arrays["flat"]
    size = file_spec.size
    if flat.size and (flat.min() < 0 or flat.max() >= size):
        raise TableFileError(f"{path}: bin indices out of range for shape {file_spec.shape}")

    dense = {"reached": host_zeros(size, bool)}
    dense["reached"][flat] = True
    for name in _STORED[1:]:
        dense[name] = host_zeros(size, _DTYPES[name])
        dense[name][flat] = arrays[name]
    # the buffers are ours alone, so JAX may adopt them without a copy
    return Table(**{k: jax.device_put(v, may_alias=True) for k, v in dense.items()}, spec=file_spec,
                 robot_name=header["robot_name"], robot_fingerprint=header["robot_fingerprint"],
                 gravity_base=tuple(header["gravity_base"]),
                 n_configurations=int(header["n_configurations"]), n_outside=int(header["n_outside"]))


# ------------------------------------------------------------- derived data beside a table

DERIVED_FORMAT = "jaxsoft-derived"
DERIVED_VERSION = 1
DERIVED_SUFFIX = ".jxderived"
DERIVED_KEEP = 8  # derived files of one kind kept per table (the most recently used)


def table_checksum(path) -> int | None:
    """The CRC-32 of a table file's arrays, from its header alone (None: no readable
    table there). It changes whenever the table is rebuilt with other contents."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            header, _ = _read_header(path, f)
        return int(header["arrays_crc32"])
    except (OSError, TableFileError, KeyError, TypeError, ValueError):
        return None


def derived_path(table_path, kind: str, key: dict) -> Path:
    """Where data of ``kind`` derived from the table at ``table_path`` with ``key`` (plain
    JSON data) is cached: beside the table, named by the table and a hash of the key."""
    table_path = Path(table_path)
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
    return table_path.with_name(f"{table_path.stem}.{kind}-{digest}{DERIVED_SUFFIX}")


def save_derived(table_path, kind: str, key: dict, arrays: dict[str, np.ndarray], meta: dict | None = None) -> Path | None:
    """Cache ``arrays`` (1-D) derived from the table at ``table_path`` with ``key``, beside
    it, atomically; tied to the table's contents (:func:`table_checksum`), so a rebuilt
    table never reads a stale file. Keeps the :data:`DERIVED_KEEP` most recent files of
    ``kind`` per table. Returns the path (None when the table is not there)."""
    crc = table_checksum(table_path)
    if crc is None:
        return None
    path = derived_path(table_path, kind, key)
    header = {"format": DERIVED_FORMAT, "format_version": DERIVED_VERSION, "kind": kind, "key": key,
              "table": Path(table_path).name, "table_crc32": crc, "meta": meta or {}}
    _write_container(path, header, arrays)
    _prune_derived(Path(table_path), kind)
    return path


def load_derived(table_path, kind: str, key: dict) -> tuple[dict[str, np.ndarray], dict] | None:
    """(arrays, meta) cached by :func:`save_derived` for this table and key, or None when
    there is none or it is stale (the table was rebuilt) or damaged (logged)."""
    path = derived_path(table_path, kind, key)
    if not path.exists():
        return None
    crc = table_checksum(table_path)
    try:
        with _open(path) as f:
            header, start = _read_header(path, f, DERIVED_FORMAT, DERIVED_VERSION)
            if header.get("table_crc32") != crc or header.get("key") != json.loads(json.dumps(key)):
                return None
            arrays = _read_arrays(path, f, header, start)
    except TableFileError as exc:
        log.warning("ignoring a damaged cache file (it will be rewritten): %s", exc)
        return None
    os.utime(path)  # most recently used: kept longest by _prune_derived
    return arrays, dict(header.get("meta") or {})


def _prune_derived(table_path: Path, kind: str) -> None:
    files = sorted(table_path.parent.glob(f"{table_path.stem}.{kind}-*{DERIVED_SUFFIX}"),
                   key=lambda p: p.stat().st_mtime, reverse=True)
    for p in files[DERIVED_KEEP:]:
        p.unlink(missing_ok=True)


def cache_dir(cache_dir=None) -> Path:
    """Where tables are cached: the argument, else $JAXSOFT_CACHE, else
    $XDG_CACHE_HOME/jaxsoft/tables (default ~/.cache/jaxsoft/tables)."""
    if cache_dir is not None:
        return Path(cache_dir)
    return cache_folder("tables", os.environ.get("JAXSOFT_CACHE", ""))


def cache_path(robot, spec: TableSpec, cache_dir_=None) -> Path:
    """The cache file of (robot, spec): keyed by robot fingerprint and spec hash."""
    return cache_dir(cache_dir_) / f"{robot.name}-{robot.fingerprint()}-{spec.spec_hash()}{SUFFIX}"


def read_cached(path, robot, spec: TableSpec) -> Table | None:
    """The cached table at ``path``, or None when there is none or it is damaged or was
    built for something else (logged as a warning: the caller rebuilds it).

    The cache holds derived data only, so a damaged file there is rebuilt, never used and
    never an error; the same rule for :func:`get_table` and ``jaxsoft tables build``. A
    table file named by the user (:func:`load_table`, ``jaxsoft tables info``) is refused."""
    path = Path(path)
    if not path.exists():
        return None
    try:
        return load_table(path, robot=robot, spec=spec)
    except TableFileError as exc:
        log.warning("rebuilding the cached table of %s: %s", robot.name, exc)
        return None


def get_table(robot, spec: TableSpec | None = None, cache_dir=None, progress: ProgressFn | None = None) -> Table:
    """The table of (robot, spec) from the cache, or built and cached.

    A cached file that fails its checks is rebuilt (and overwritten), never used (see
    :func:`read_cached`); temporaries of killed builds are removed from the cache folder.
    A build too large for this machine is refused before it starts
    (:class:`jaxsoft.errors.TooLargeError`). ``progress`` receives a "tables" event
    before the table is read or built (with the build's estimated memory and time) and
    one when it is ready (with a callback, the build also draws its own bar on stderr).
    """
    from jaxsoft.files import remove_stale_temporaries
    from jaxsoft.sizes import check_fits
    from jaxsoft.tables.build import KNOB, build_table, estimate_build

    spec = spec or default_spec(robot.name, robot)
    path = cache_path(robot, spec, cache_dir)
    remove_stale_temporaries(path.parent)
    what = f"table of {robot.name} ({robot.limit_set} limits)"
    if path.exists():
        report(progress, "tables", 0, 1, f"{what}: reading {path}")
        table = read_cached(path, robot, spec)
        if table is not None:
            report(progress, "tables", 1, 1, f"{what}: read from the cache")
            return table
    estimate = check_fits(estimate_build(robot, spec), KNOB)
    report(progress, "tables", 0, 1, f"{what}: building {spec.n_configurations(robot):,} configurations "
                                     f"({estimate.text()})")
    table = build_table(robot, spec, progress=progress is not None)
    save_table(table, path)
    report(progress, "tables", 1, 1, f"{what}: built and cached in {path}")
    return table
