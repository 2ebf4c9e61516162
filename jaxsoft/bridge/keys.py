"""The shared key of the agent protocol: from a file or an environment variable, never
from the command line (where every user of the machine can read it in the process list).

A key is text (``jaxsoft agent keygen FILE`` writes 64 random hex digits); its bytes,
without surrounding white space, key the HMAC. Without a key nothing starts: there is no
unauthenticated mode. Standard library only.
"""

from __future__ import annotations

import os
import secrets
import stat
from pathlib import Path

from jaxsoft.errors import AgentKeyError

ENV_KEY = "JAXSOFT_AGENT_KEY"
MIN_KEY_BYTES = 16
_HOWTO = f"make one with 'jaxsoft agent keygen FILE' and pass --key-file FILE, or set {ENV_KEY}"


def load_key(key_file=None, environ=None) -> bytes:
    """The key from ``key_file`` (a path) or else ``$JAXSOFT_AGENT_KEY``. Raises
    :class:`AgentKeyError` when there is none, or it is unreadable, too short, or (a file)
    readable by other users."""
    environ = os.environ if environ is None else environ
    if key_file is not None:
        path = Path(key_file)
        try:
            mode = path.stat().st_mode
            text = path.read_bytes()
        except OSError as exc:
            raise AgentKeyError(f"key file {path}: cannot read it ({exc.strerror}); {_HOWTO}") from None
        if os.name == "posix" and mode & (stat.S_IRWXG | stat.S_IRWXO):
            raise AgentKeyError(f"key file {path}: readable by other users (mode {stat.filemode(mode)}); "
                                f"run 'chmod 600 {path}'")
        key, where = text.strip(), f"key file {path}"
    elif environ.get(ENV_KEY):
        key, where = environ[ENV_KEY].strip().encode(), f"${ENV_KEY}"
    else:
        raise AgentKeyError(f"no key: {_HOWTO} (the agent never runs without authentication)")
    if len(key) < MIN_KEY_BYTES:
        raise AgentKeyError(f"{where}: key of {len(key)} bytes is too short, expected at least {MIN_KEY_BYTES}; "
                            f"{_HOWTO}")
    return key


def write_new_key(path) -> Path:
    """Write a fresh random key to ``path`` (mode 600); refuses to overwrite a file."""
    path = Path(path)
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        raise AgentKeyError(f"key file {path}: exists already; remove it first to replace the key") from None
    except OSError as exc:
        raise AgentKeyError(f"key file {path}: cannot create it ({exc.strerror})") from None
    with os.fdopen(fd, "w") as f:
        f.write(secrets.token_hex(32) + "\n")
    return path
