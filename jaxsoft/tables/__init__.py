"""Workspace tables (thesis Sec. 4.2.1, Algorithm 4): FK, manipulability and payload binned
over a joint grid into dense 6-D pose tables; build, save/load/cache, query."""

from jaxsoft.tables.build import build_table
from jaxsoft.tables.query import (CORNER, EDGE, FACE, BinQuery, Lookup, base_is_upright, base_tilt,
                                  lookup, neighbour_bins, pose_bins)
from jaxsoft.tables.spec import TableSpec, default_spec
from jaxsoft.tables.store import cache_dir, get_table, load_table, save_table
from jaxsoft.tables.table import Table

__all__ = ["BinQuery", "CORNER", "EDGE", "FACE", "Lookup", "Table", "TableSpec", "base_is_upright",
           "base_tilt", "build_table", "cache_dir", "default_spec", "get_table", "load_table",
           "lookup", "neighbour_bins", "pose_bins", "save_table"]
