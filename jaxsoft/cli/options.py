"""Options that several subcommands share, defined once so their names and help agree, and
the way every entry point runs a command (:func:`run_command`). Standard library only:
``jaxsoft.cli.agent`` imports this under a Python without NumPy."""

from __future__ import annotations

import argparse
import sys

CACHE_DIR_HELP = "table cache directory (default: $JAXSOFT_CACHE or ~/.cache/jaxsoft/tables)"
VERBOSE_HELP = "list every missed pose range (default: counts and the first ranges)"


def add_actions(p: argparse.ArgumentParser, dest: str, metavar: str):
    """The subparsers of a command whose first word (stored in ``dest``) picks what it does: one is required."""
    actions = p.add_subparsers(dest=dest, metavar=metavar)
    actions.required = True
    return actions


def add_cache_dir(p: argparse.ArgumentParser, help: str = CACHE_DIR_HELP) -> None:
    """``--cache-dir``: where the workspace tables are read and written."""
    p.add_argument("--cache-dir", help=help)


def add_robot(p: argparse.ArgumentParser, **robot_kwargs) -> None:
    """``--robot`` (``robot_kwargs``: its default or ``required``, and help) and the links
    that pick the chain of a URDF robot, ``--base-link`` and ``--tip-link``."""
    p.add_argument("--robot", **robot_kwargs)
    p.add_argument("--base-link", help="base link (URDF only)")
    p.add_argument("--tip-link", help="tip link (URDF only)")


def add_output_flags(p: argparse.ArgumentParser, *, json_help: str, plots_help: str | None = "skip the PNG plots",
                     quiet: bool = True, verbose: bool = False) -> None:
    """What a command prints and writes: ``--json`` (with ``json_help``), ``--no-plots``
    (unless ``plots_help`` is None), ``--quiet`` (progress on stderr) and ``--verbose``."""
    p.add_argument("--json", action="store_true", help=json_help)
    if plots_help is not None:
        p.add_argument("--no-plots", action="store_true", help=plots_help)
    if quiet:
        p.add_argument("--quiet", action="store_true", help="no progress output on stderr")
    if verbose:
        p.add_argument("--verbose", action="store_true", help=VERBOSE_HELP)


def run_command(body, args: argparse.Namespace, prog: str, *, say_interrupted: bool = True) -> int:
    """``body(args)``'s exit code (None: 0), as the command ``prog`` runs it: a user error
    (:class:`jaxsoft.errors.JaxsoftError`) becomes one line "PROG: error: ..." on stderr and
    exit code 2, like argparse's own errors; Ctrl+C exit code 130, with a line on stderr
    unless ``say_interrupted`` is false."""
    from jaxsoft.errors import JaxsoftError

    try:
        return int(body(args) or 0)
    except JaxsoftError as exc:
        # User errors: one line, no traceback.
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        if say_interrupted:
            print(f"{prog}: interrupted", file=sys.stderr)
        return 130
