"""Atomic writes: the file appears whole or not at all, and no temporary is left."""

from __future__ import annotations

import json

import pytest

import numpy as np

from jaxsoft.files import atomic_open, atomic_path, plain_data, write_json_atomic


def test_write_json_atomic_replaces_whole_file(tmp_path):
    path = tmp_path / "sub" / "r.json"
    write_json_atomic({"a": 1}, path)
    write_json_atomic({"b": [1.5, 2]}, path)
    assert json.loads(path.read_text()) == {"b": [1.5, 2]}
    assert [p.name for p in path.parent.iterdir()] == ["r.json"]


def test_failure_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "r.json"
    write_json_atomic({"old": True}, path)
    with pytest.raises(TypeError):
        write_json_atomic({"bad": object()}, path)  # not JSON: fails half-way through
    assert json.loads(path.read_text()) == {"old": True}
    with pytest.raises(RuntimeError):
        with atomic_open(tmp_path / "new.txt") as f:
            f.write("partial")
            raise RuntimeError("crash")
    with pytest.raises(RuntimeError):
        with atomic_path(tmp_path / "new.bin"):
            raise RuntimeError("crash")
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]


def test_plain_data_is_json_safe():
    data = {"a": (np.float32(1.5), np.arange(2)), 3: [np.int64(4), {"b": np.array([[True]])}], "c": "s"}
    plain = plain_data(data)
    assert plain == {"a": [1.5, [0, 1]], "3": [4, {"b": [[True]]}], "c": "s"}
    assert type(plain["a"][0]) is float and type(plain["3"][0]) is int
    assert json.loads(json.dumps(plain)) == plain
