"""Options that several subcommands share, defined once so their names and help agree."""

from __future__ import annotations

import argparse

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
