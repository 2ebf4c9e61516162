"""Entry point of the ``jaxsoft`` command. Each subcommand lives in its own module in this
package with ``register(subparsers)``, which adds its parser and sets ``func``."""

from __future__ import annotations

import argparse
import importlib
import sys

from jaxsoft.cli.options import add_actions, run_command

# Subcommands are the modules of this package that define ``register``; these come first
# in ``--help``, any others follow alphabetically.
ORDER = ["place", "verify", "tables", "calibrate", "servo", "robots", "check"]
# The package's other modules: its entry point and what the subcommands share. Listed by
# name, so that ``jaxsoft --help`` need not import every subcommand to find them.
SUPPORT = ("main", "__init__", "progress_view", "options")


def _subcommand_modules() -> list[str]:
    import pkgutil

    import jaxsoft.cli as pkg

    found = {m.name for m in pkgutil.iter_modules(pkg.__path__) if m.name not in SUPPORT}
    return [n for n in ORDER if n in found] + sorted(found - set(ORDER))


class Parser(argparse.ArgumentParser):
    """argparse's parser whose errors are :class:`jaxsoft.errors.UsageError`: one line and
    exit code 2 like every user error, also for ``main([...])`` called in-process (argparse
    would print the usage and raise SystemExit). Subcommand parsers inherit the class."""

    def error(self, message):
        from jaxsoft.errors import UsageError

        raise UsageError(f"{message} (see {self.prog} --help)")


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="jaxsoft",
        description="JAX-accelerated coordinated multi-arm manipulation with soft robot arms.",
    )
    parser.add_argument("--version", action="version", version=f"jaxsoft {_version()}")
    sub = add_actions(parser, "command", "COMMAND")
    for name in _subcommand_modules():
        module = importlib.import_module(f"jaxsoft.cli.{name}")
        if hasattr(module, "register"):
            module.register(sub)
    return parser


def _version() -> str:
    from jaxsoft import __version__

    return __version__


def main(argv: list[str] | None = None) -> int:
    from jaxsoft.errors import JaxsoftError

    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except JaxsoftError as exc:  # a refused command line (Parser.error)
        print(f"jaxsoft: error: {exc}", file=sys.stderr)
        return 2
    return run_command(_run, args, f"jaxsoft {args.command}")


def _run(args) -> int | None:
    """The chosen subcommand, with the compilation cache on."""
    from jaxsoft.compile_cache import enable_compilation_cache

    enable_compilation_cache()
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
