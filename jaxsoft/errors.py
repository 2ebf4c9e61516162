"""The exception hierarchy. Every user error is a :class:`JaxsoftError`; the CLI prints
its message on one line and exits with code 2, so messages must say what was wrong,
where (file, field, row), and what would be valid."""

from __future__ import annotations


class JaxsoftError(Exception):
    """Base class of all errors a user can cause and fix."""


class RobotNotFoundError(JaxsoftError):
    def __init__(self, name: str, choices):
        super().__init__(
            f"unknown robot {name!r}: choose one of {', '.join(sorted(choices))}, or give a path to a URDF file"
        )


class ModelFileError(JaxsoftError):
    """A robot model file is missing, unreadable or malformed."""


class LinkNotFoundError(JaxsoftError):
    def __init__(self, what: str, link: str, source: str, choices):
        shown = ", ".join(choices[:40]) + (" ..." if len(choices) > 40 else "")
        super().__init__(f"{what} {link!r} is not a link of {source}: valid links are {shown}")


class ConfigError(JaxsoftError):
    """A config file or value is invalid; the message names the file and the field."""

    def __init__(self, source: str, field: str, problem: str):
        self.source, self.field, self.problem = source, field, problem
        where = f"{source}: " if source else ""
        # a problem of the whole file (field "" or "<file>") names no field
        super().__init__(f"{where}{problem}" if field in ("", "<file>") else f"{where}field '{field}': {problem}")


class TableFileError(JaxsoftError):
    """A saved workspace table is corrupted, truncated or does not match its robot/spec."""


class InputDataError(JaxsoftError):
    """Numerical input (poses, CSV rows, targets) is invalid; the message names the rows."""


class DegenerateDataError(InputDataError):
    """Calibration data cannot determine the transform (too few, too small or single-axis
    motions); the message says which and what motion would fix it."""


class Cancelled(JaxsoftError):
    """A long call (tables, GA, IK check) was stopped through its ``cancel`` flag."""


class BridgeError(JaxsoftError):
    """The hardware bridge (jaxsoft.bridge): an agent, its key, its backend or a client."""


class AgentKeyError(BridgeError):
    """No shared key for the agent protocol, or a key file that is unreadable, too short or
    readable by others."""


class AgentUnreachableError(BridgeError):
    """An agent did not answer (not running, wrong address, or a different key)."""


class ArmBackendError(BridgeError):
    """An arm backend cannot start: a missing package (rospy), no joint state, a bad mode."""


class StudyDatabaseError(JaxsoftError):
    """A study database (SQLite) that is not one, was written by an incompatible version,
    or stayed locked by another writer for too long."""


class ExecutorError(JaxsoftError):
    """A study executor cannot run: an unknown name, Ray not installed or not reachable."""


class OutputFileError(JaxsoftError, OSError):
    """An output file or folder cannot be written: an existing file where a folder is meant
    (or the reverse), no permission, a full disk. The message names the path. (Also an
    ``OSError``, so code that tolerates a failed write, e.g. of a cache, keeps doing so.)"""



class TooLargeError(JaxsoftError):
    """A computation would need more memory or time than it can have (a joint step of
    0.01 deg, a population of 10^9); the message gives the estimate and the setting to
    change (jaxsoft.sizes)."""


class UsageError(JaxsoftError):
    """A command line that its parser refuses (an unknown option, a flag's value out of
    range, ``--seed nan``); printed on one line like every user error."""
