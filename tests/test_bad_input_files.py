"""Issue 12, bad input classes 3 and 4 at their root: the one reading path
(jaxsoft.reading) and the one writing path (jaxsoft.files)."""

from __future__ import annotations

import errno
import json
import os
import stat
import subprocess
import sys

import pytest

from jaxsoft import files, reading
from jaxsoft.errors import ConfigError, InputDataError, JaxsoftError, OutputFileError


# ------------------------------------------------------------------------------ reading

def _bad_files(tmp_path):
    (tmp_path / "folder").mkdir()
    out = {
        "missing": (tmp_path / "nope", "no such file"),
        "folder": (tmp_path / "folder", "is a folder"),
        "binary": (tmp_path / "bin", "binary file"),
        "latin-1": (tmp_path / "latin", "not UTF-8 text"),
    }
    (tmp_path / "bin").write_bytes(bytes(range(256)))
    (tmp_path / "latin").write_bytes("caf\xe9 = 1\n".encode("latin-1"))
    return out


@pytest.mark.parametrize("reader,error", [(reading.read_toml, ConfigError), (reading.read_json, InputDataError),
                                          (reading.read_csv_rows, InputDataError), (reading.read_text, InputDataError)])
def test_every_reader_names_the_file_and_the_problem(tmp_path, reader, error):
    for label, (path, words) in _bad_files(tmp_path).items():
        with pytest.raises(error) as exc:
            reader(path)
        msg = str(exc.value)
        assert str(path) in msg and words in msg and "\n" not in msg, (label, msg)


def test_toml_and_json_of_the_wrong_kind(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("x = [1,\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        reading.read_toml(bad)
    bom = tmp_path / "bom.toml"
    bom.write_bytes(b"\xef\xbb\xbfx = 1\n")  # a BOM (Windows editors) is fine
    assert reading.read_toml(bom) == {"x": 1}
    for text, got in (("5", "a number"), ("null", "null"), ('"s"', "a string"), ("[1]", "an array")):
        p = tmp_path / "r.json"
        p.write_text(text)
        with pytest.raises(InputDataError, match=f"holding a JSON object.*got {got}"):
            reading.read_json(p, "a placement result")
    p.write_text('{"a": NaN}')  # Python writes it, JSON has no NaN
    with pytest.raises(InputDataError, match="NaN is not a JSON number"):
        reading.read_json(p)
    p.write_text('{"a": [1, 2]}')
    assert reading.read_json(p) == {"a": [1, 2]}


def test_csv_rows_skip_comments_and_name_lines(tmp_path):
    p = tmp_path / "a.csv"
    p.write_text("# comment\nt,x\n\n1, 2\n")
    assert reading.read_csv_rows(p) == [(2, ["t", "x"]), (4, ["1", "2"])]


# ------------------------------------------------------------------------------ writing

def test_files_get_the_users_umask(tmp_path):
    old = os.umask(0o022)
    try:
        files.write_json_atomic({"a": 1}, tmp_path / "a.json")
        with files.atomic_open(tmp_path / "b.txt") as f:
            f.write("x")
    finally:
        os.umask(old)
    for name in ("a.json", "b.txt"):
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == 0o644, name


def test_non_finite_numbers_are_never_written(tmp_path):
    path = tmp_path / "r.json"
    for data, where in (({"a": {"b": [1.0, float("nan")]}}, "a.b[1]"), ({"x": float("inf")}, "x")):
        with pytest.raises(ValueError, match=rf"non-finite number at '{where}'".replace("[", r"\[").replace("]", r"\]")):
            files.write_json_atomic(data, path)
    assert not path.exists() and list(tmp_path.iterdir()) == []


def test_os_errors_become_one_line_errors_naming_the_file(tmp_path, monkeypatch):
    f = tmp_path / "afile"
    f.write_text("x")
    with pytest.raises(OutputFileError, match="afile/sub/r.json"):
        files.write_json_atomic({}, f / "sub" / "r.json")  # a folder that is a file
    with pytest.raises(OutputFileError, match="is a directory"):
        files.write_json_atomic({}, tmp_path)

    def full(*a, **k):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(OutputFileError, match=r"r.json: cannot write \(No space left on device\)") as exc:
        files.write_json_atomic({"a": 1}, tmp_path / "r.json")
    assert isinstance(exc.value, JaxsoftError) and isinstance(exc.value, OSError)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]  # the temporary is gone


def test_stale_temporaries_of_killed_writers_are_removed(tmp_path):
    # a writer killed after creating its temporary
    code = ("import os, sys; from jaxsoft import files\n"
            "with files.atomic_open(sys.argv[1]) as f:\n f.write('half'); f.flush(); os._exit(9)\n")
    target = tmp_path / "t.jxtable"
    subprocess.run([sys.executable, "-c", code, str(target)], check=False)
    left = [p.name for p in tmp_path.iterdir()]
    assert len(left) == 1 and files.TMP_MARK in left[0] and not target.exists()
    live = files._create_temporary(tmp_path / "other.bin", ".tmp")  # ours: this process runs
    files.write_json_atomic({"a": 1}, target)  # writing the target again removes its dead temporary
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["t.jxtable", live.name])
    dead = tmp_path / (live.name.replace(f"-{os.getpid()}-", "-999999999-"))
    live.rename(dead)
    assert files.remove_stale_temporaries(tmp_path) == [dead]


def test_output_paths_are_checked_before_the_work(tmp_path):
    f = tmp_path / "afile"
    f.write_text("x")
    assert files.check_output_dir(tmp_path / "new" / "dir") == tmp_path / "new" / "dir"
    with pytest.raises(OutputFileError, match="--out .*afile: exists and is not a folder"):
        files.check_output_dir(f, "--out")
    with pytest.raises(OutputFileError, match="afile is a file, not a folder"):
        files.check_output_dir(f / "x" / "y", "--out")
    with pytest.raises(OutputFileError, match="is a folder, expected a file name"):
        files.check_output_file(tmp_path, "--out")
    with pytest.raises(OutputFileError, match="empty path"):
        files.check_output_dir("", "--out")
    assert files.check_output_file(tmp_path / "t.jxtable") == tmp_path / "t.jxtable"
    if os.geteuid() != 0:  # root may write anywhere
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        with pytest.raises(OutputFileError, match="permission denied"):
            files.check_output_dir(ro / "x", "--out")


def test_json_written_is_strict_json(tmp_path):
    p = files.write_json_atomic({"a": [1.5, 2], "b": None}, tmp_path / "r.json")
    assert json.loads(p.read_text(), parse_constant=lambda c: pytest.fail(c)) == {"a": [1.5, 2], "b": None}
