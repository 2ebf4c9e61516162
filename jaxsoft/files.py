"""Writing files: the one path every output of the package takes.

- **Atomic**: everything (tables, results, reports, CSVs, plots, benchmark results) goes
  to a temporary file in the target's folder first and is moved into place with
  ``os.replace`` only once complete, so a crash or an error never leaves a half-written
  file. The temporary is removed on failure.
- **Stale temporaries are cleaned**: a temporary's name holds its writer's host and
  process id (``NAME.jxtmp-HOST-PID-TOKEN.tmp``); writing ``NAME`` again removes the ones
  whose writer is gone (a killed run), and :func:`remove_stale_temporaries` sweeps a
  whole folder (the table cache does, on every use).
- **The user's umask**: files are created with mode ``0o666`` less the umask, like
  ``open(path, "w")`` (``tempfile.mkstemp`` would give 0600).
- **Checked before the work**: :func:`check_output_dir` and :func:`check_output_file` say
  whether an output path can be written (not an existing file where a folder is meant,
  nor a folder where a file is meant, a writable parent) before a command spends minutes
  computing what it would write there.
- **One-line errors**: an ``OSError`` while writing (a full disk, no permission, a
  read-only file system) becomes :class:`jaxsoft.errors.OutputFileError` naming the file.
- **No NaN or Infinity**: :func:`write_json_atomic` refuses non-finite numbers (they are
  not JSON) naming the field, so no output file ever holds them.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import secrets
import socket
import time
from pathlib import Path

from jaxsoft.errors import OutputFileError

TMP_MARK = ".jxtmp-"
STALE_AGE_S = 24 * 3600.0  # a temporary this old is stale whoever wrote it (another host, a reused pid)
_TMP_RE = re.compile(re.escape(TMP_MARK) + r"(?P<host>[A-Za-z0-9_-]*)-(?P<pid>\d+)-[0-9a-f]+")


def _host() -> str:
    return re.sub(r"[^A-Za-z0-9_]", "_", socket.gethostname())[:32]


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # exists, owned by someone else
        return True
    return True


def is_stale_temporary(path: Path, now: float | None = None) -> bool:
    """Whether ``path`` is a temporary of :func:`atomic_path` whose writer is gone: written
    on this host by a process that no longer runs, or older than :data:`STALE_AGE_S`."""
    m = _TMP_RE.search(path.name)
    if m is None:
        return False
    try:
        age = (time.time() if now is None else now) - path.stat().st_mtime
    except OSError:
        return False
    if age > STALE_AGE_S:
        return True
    return m["host"] == _host() and not _process_alive(int(m["pid"]))


def remove_stale_temporaries(directory, pattern: str = "*") -> list[Path]:
    """Remove the stale temporaries (see :func:`is_stale_temporary`) in ``directory`` whose
    names match ``pattern + TMP_MARK + "*"``; returns those removed. Never raises."""
    removed = []
    try:
        candidates = list(Path(directory).glob(f"{pattern}{TMP_MARK}*"))
    except OSError:
        return removed
    now = time.time()
    for p in candidates:
        if is_stale_temporary(p, now):
            with contextlib.suppress(OSError):
                p.unlink()
                removed.append(p)
    return removed


def _create_temporary(path: Path, suffix: str) -> Path:
    """A new empty file next to ``path``, mode 0o666 less the umask (O_EXCL: never reused)."""
    stem = f"{path.name}{TMP_MARK}{_host()}-{os.getpid()}-"
    while True:
        tmp = path.with_name(stem + secrets.token_hex(4) + suffix)
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:
            continue
        os.close(fd)
        return tmp


def output_error(path, exc: OSError, doing: str = "cannot write") -> OutputFileError:
    """The one-line error of an ``OSError`` while writing ``path``."""
    reason = exc.strerror or str(exc)
    return OutputFileError(f"{path}: {doing} ({reason})")


@contextlib.contextmanager
def atomic_path(path, suffix: str = ".tmp"):
    """Yield a temporary path next to ``path`` (its folder created); on success it replaces
    ``path``, on an exception it is removed. An ``OSError`` (in the body too: a full
    disk) is raised as :class:`OutputFileError` naming ``path``. ``suffix`` ends the
    temporary's name (some writers need an extension, e.g. ``.npz``)."""
    path = Path(path)
    if path.is_dir():
        raise OutputFileError(f"{path}: is a directory, cannot write a file there")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        remove_stale_temporaries(path.parent, glob_escape(path.name))
        tmp = _create_temporary(path, suffix)
    except FileExistsError as exc:  # a parent is a file
        raise output_error(path, exc, "cannot create its folder") from None
    except OSError as exc:
        raise output_error(path, exc) from None
    try:
        yield tmp
        os.replace(tmp, path)
    except OSError as exc:
        if isinstance(exc, OutputFileError):
            raise
        raise output_error(path, exc) from None
    finally:
        with contextlib.suppress(OSError):
            if os.path.lexists(tmp):
                os.unlink(tmp)


def glob_escape(name: str) -> str:
    """``name`` with glob's special characters escaped."""
    return re.sub(r"([*?\[])", r"[\1]", name)


@contextlib.contextmanager
def atomic_open(path, mode: str = "w", **open_kwargs):
    """``open`` for writing, atomically (see :func:`atomic_path`); the data is fsynced."""
    with atomic_path(path) as tmp:
        with open(tmp, mode, **open_kwargs) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())


def non_finite_field(data, where: str = "") -> str | None:
    """The path (``a.b[2]``) of the first NaN or infinite number in nested dicts/lists, or None."""
    if isinstance(data, bool) or data is None or isinstance(data, (str, int)):
        return None
    if isinstance(data, dict):
        for k, v in data.items():
            found = non_finite_field(v, f"{where}.{k}" if where else str(k))
            if found is not None:
                return found
        return None
    if isinstance(data, (list, tuple)):
        for i, v in enumerate(data):
            found = non_finite_field(v, f"{where}[{i}]")
            if found is not None:
                return found
        return None
    try:
        f = float(data)
    except (TypeError, ValueError):
        return None
    return None if math.isfinite(f) else (where or "<top>")


def plain_data(x):
    """JSON-safe copy of nested dicts/lists: keys become strings, NumPy arrays lists and
    NumPy scalars Python numbers (duck-typed on ``tolist``: this module imports no NumPy)."""
    if isinstance(x, dict):
        return {str(k): plain_data(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [plain_data(v) for v in x]
    if hasattr(x, "tolist"):  # np.ndarray and np.generic (whose tolist() is item())
        return x.tolist()
    return x


def write_json_atomic(data, path, *, indent: int | None = 1, default=None) -> Path:
    """Write ``data`` as JSON to ``path`` atomically. Returns the path.

    NaN and infinity are not JSON: a ``ValueError`` naming the field is raised instead of
    writing one (it means a value slipped through validation: a bug to report)."""
    bad = non_finite_field(data)
    if bad is not None:
        raise ValueError(f"{path}: refusing to write the non-finite number at {bad!r} (not JSON)")
    with atomic_open(path) as f:
        json.dump(data, f, indent=indent, default=default, allow_nan=False)
    return Path(path)


def cache_folder(name: str, env: str = "") -> Path:
    """A cache's folder: ``env`` (an environment variable's value) when set, else
    $XDG_CACHE_HOME/jaxsoft/NAME (default ~/.cache/jaxsoft/NAME)."""
    if env:
        return Path(env)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "jaxsoft" / name


# ------------------------------------------------------------------ checks before the work


def _nearest_existing(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _require_writable(folder: Path, path: Path, flag: str, not_folder: str, name: str) -> None:
    """Raise unless ``folder`` is a folder this process can write in; the messages name the
    output ``path`` and ``flag``, ``not_folder`` says what is wrong when it is no folder and
    ``name`` how the permission message calls it."""
    if not folder.is_dir():
        raise OutputFileError(f"{flag} {path}: {not_folder}")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise OutputFileError(f"{flag} {path}: cannot write in {name} (permission denied)")


def _check_creatable(path: Path, flag: str) -> None:
    """Raise unless the folders above ``path`` exist or can be created, and are writable."""
    base = _nearest_existing(path.parent)
    _require_writable(base, path, flag, f"{base} is a file, not a folder", str(base))


def _output_path(path, flag: str) -> Path:
    """``path`` as a Path; an empty one (None or "") is refused before any check."""
    if path is None or str(path) == "":
        raise OutputFileError(f"{flag}: empty path")
    return Path(path)


def check_output_dir(path, flag: str = "output folder") -> Path:
    """Raise :class:`OutputFileError` (``flag`` says which option) unless ``path`` is a
    folder that exists and is writable, or can be created. Returns it as a Path."""
    path = _output_path(path, flag)
    if path.exists():
        _require_writable(path, path, flag, "exists and is not a folder", "it")
    else:
        _check_creatable(path, flag)
    return path


def check_output_file(path, flag: str = "output file") -> Path:
    """Raise :class:`OutputFileError` unless ``path`` can be written as a file (it is not a
    folder, its folder exists or can be created and is writable). Returns it as a Path."""
    path = _output_path(path, flag)
    if path.is_dir():
        raise OutputFileError(f"{flag} {path}: is a folder, expected a file name")
    if path.parent.is_dir():
        _require_writable(path.parent, path, flag, f"{path.parent} is not a folder", str(path.parent))
    else:
        _check_creatable(path, flag)
    return path
