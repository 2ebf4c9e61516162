"""The files jaxsoft ships inside the package: robot files and task configs.

They live in ``jaxsoft/data/`` and are found through :mod:`importlib.resources`, so an
installed wheel has them as much as a checkout does (the checkout's top-level ``robots/``
and ``configs/`` are links to the same folders).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from jaxsoft.errors import ConfigError


def data_dir(kind: str) -> Path:
    """The shipped folder ``kind`` ("robots" or "configs") as a file-system path."""
    # Installed packages (wheels, editable checkouts) are plain folders: the Traversable is
    # a Path. A zipped install would need resources.as_file, which jaxsoft does not support.
    return Path(str(resources.files("jaxsoft") / "data" / kind))


def robots_dir() -> Path:
    """The folder of the shipped robot files (``NAME.toml``)."""
    return data_dir("robots")


def configs_dir() -> Path:
    """The folder of the shipped task configs."""
    return data_dir("configs")


def shipped_configs() -> dict[str, Path]:
    """{name: path} of the shipped task configs (e.g. ``exp1_kaa_baxter``), sorted by name."""
    return {p.stem: p for p in sorted(configs_dir().glob("*.toml"))}


def config_path(name_or_path) -> Path:
    """A task config given as a path, or by the name of a shipped config: ``exp1_kaa_baxter``,
    ``exp1_kaa_baxter.toml`` or the checkout's ``configs/exp1_kaa_baxter.toml`` (so the
    README's commands work from an installed wheel too). A path that exists wins."""
    p = Path(name_or_path)
    if p.exists():
        return p
    shipped = shipped_configs()
    stem = p.name[:-5] if p.name.endswith(".toml") else p.name
    if p.parent in (Path("."), Path("configs")) and stem in shipped:
        return shipped[stem]
    raise ConfigError(str(p), "<file>", "no such file, and not the name of a shipped config (choose one of "
                      f"{', '.join(shipped)}, or give a path)")
