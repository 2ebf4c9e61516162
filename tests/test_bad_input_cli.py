"""Bad input on the command lines of ``tables``, ``check``, ``robots`` and ``calibrate``
(issue 12, classes 2, 3, 5, 7, 8, 9): every one ends in one line naming the flag, field
or file and what was expected, exit code 2, before any work; nothing is silently ignored.
Class 6 (calibration that cannot fit) is in test_calibration_consistency.py."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from jaxsoft.cli.main import main


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad")
    (d / "bin.csv").write_bytes(b"\x00\xff\xfe" * 50)
    (d / "latin1.csv").write_bytes("t,x,y,z,qw,qx,qy,qz\n0,1,2,3,1,0,0,0 # \xe9\n".encode("latin-1"))
    (d / "dir.csv").mkdir()
    (d / "ok.csv").write_text("t,x,y,z,qw,qx,qy,qz\n" + "".join(f"{i},0,0,0,1,0,0,0\n" for i in range(5)))
    (d / "file").write_text("x")
    return d


def _run(argv, capsys):
    rc = main([str(a) for a in argv])
    cap = capsys.readouterr()
    return rc, cap.err.strip(), cap.out


TB = ["tables", "build", "--robot", "kaa", "--no-progress"]
CAL = ["calibrate", "{ok}", "{ok}"]

CASES = [
    # class 5: sizes, refused with the estimate and the knob before anything is allocated
    (TB + ["--dq-deg", "0.01"], r"would need ~[\d.]+ PB of memory, .* available: raise the joint step \(--dq-deg"),
    (TB + ["--d-xyz", "0.001"], r"would need ~[\d.]+ TB of memory"),
    (TB + ["--sampling", "random", "--n-samples", "10000000000000"], r"would take ~[\d.]+ years \(limit 7 days\)"),
    (TB + ["--d-xyz", "0.05", "--max-hours", "1e-6"], r"would take .* \(limit 0.0036 s\)"),
    # class 2: non-finite numbers
    (TB + ["--dq-deg", "nan"], r"argument --dq-deg: expected a finite number in \(0, 360\], got nan"),
    (TB + ["--dq-deg", "inf"], r"argument --dq-deg: expected a finite number in \(0, 360\], got inf"),
    (TB + ["--d-xyz", "nan"], r"argument --d-xyz: expected a finite number > 0, got nan"),
    (TB + ["--lower", "nan", "0", "0"], r"argument --lower: expected a finite number, got nan"),
    (TB + ["--upper", "0", "1e999", "0"], r"argument --upper: expected a finite number, got 1e999"),
    (TB + ["--max-hours", "nan"], r"argument --max-hours: expected a finite number > 0, got nan"),
    (CAL + ["--tolerance", "nan"], r"argument --tolerance: expected a finite number >= 0, got nan"),
    (CAL + ["--tolerance", "inf"], r"argument --tolerance: expected a finite number >= 0, got inf"),
    (CAL + ["--min-motion-deg", "nan"], r"argument --min-motion-deg: expected a finite number in \[0, 180\]"),
    (CAL + ["--screw-tol-deg", "inf"], r"argument --screw-tol-deg: expected a finite number in \(0, 180\]"),
    # ranges and meaning
    (TB + ["--dq-deg", "-1"], r"--dq-deg: expected a finite number in \(0, 360\], got -1"),
    (TB + ["--d-xyz", "0.1", "0.1"], r"command line: field '--d-xyz': give one or three sizes, got 2"),
    (TB + ["--d-rot-deg", "7"], r"field '--d-rot-deg': must divide 2 pi"),
    (TB + ["--lower", "1", "1", "1", "--upper", "0", "0", "0"], r"field '--upper': must exceed lower"),
    (TB + ["--n-samples", "5", "--sampling", "grid"], r"field '--n-samples': applies to --sampling random"),
    (CAL + ["--tolerance", "-1"], r"--tolerance: expected a finite number >= 0, got -1"),
    (CAL + ["--restarts", "100000000"], r"--restarts: expected an integer in \[1, 10000\]"),
    # class 7: seeds and integers
    (TB + ["--seed", "-1"], r"argument --seed: expected an integer in \[0, 4294967295\], got -1"),
    (TB + ["--seed", str(2**63 - 1)], r"argument --seed: expected an integer in \[0, 4294967295\]"),
    (TB + ["--sampling", "random", "--n-samples", "0"], r"argument --n-samples: expected an integer >= 1, got 0"),
    (TB + ["--sampling", "random", "--n-samples", "2.5"], r"argument --n-samples: expected an integer >= 1"),
    (["check", "-n", "0"], r"argument -n: expected an integer in \[1, 1000000\], got 0"),
    (["check", "-n", "-5"], r"argument -n: expected an integer in \[1, 1000000\], got -5"),
    (["check", "-n", "1e3"], r"argument -n: expected an integer"),
    (["check", "--seed", str(2**63 - 1)], r"argument --seed: expected an integer in \[0, 4294967295\]"),
    (CAL + ["--seed", "-1"], r"argument --seed: expected an integer in \[0, 4294967295\], got -1"),
    (CAL + ["--restarts", "0"], r"argument --restarts: expected an integer in \[1, 10000\], got 0"),
    # class 8: the error points at what the user gave
    (["check", "--robot", "kaa", "--tip-link", "x"], r"tip link 'x' is not a link of .*kaa.*: valid links are base"),
    (["check", "--robot", "kaa", "--base-link", "x"], r"base link 'x' is not a link of .*valid links are"),
    (TB + ["--tip-link", "x"], r"tip link 'x' is not a link of"),
    (TB + ["--limits", "bogus"], r"command line: field '--limits': unknown joint-limit set 'bogus': choose one of sim, "
                                 r"measured \(robot kaa\)"),
    (["check", "--robot", "nope"], r"unknown robot 'nope': choose one of baxter_left.*or give a path"),
    (["robots", "--urdf", "nope"], r"unknown robot 'nope': choose one of baxter_left"),
    (["robots", "--urdf", ""], r"unknown robot '': choose one of"),
    # class 3: files that are not what they should be
    (["check", "--robot", "{d}/bin.csv"], r"bin.csv: cannot read it as text"),
    (["check", "--robot", "{d}/dir.csv"], r"dir.csv: not a file \(expected a URDF file\)"),
    (["calibrate", "{d}/bin.csv", "{ok}"], r"bin.csv: a binary file \(NUL byte at offset 0\), expected a pose CSV"),
    (["calibrate", "{d}/latin1.csv", "{ok}"], r"latin1.csv: not UTF-8 text \(byte 0xe9 on line 2\)"),
    (["calibrate", "{d}/dir.csv", "{ok}"], r"dir.csv: is a folder, expected a pose CSV file"),
    (["calibrate", "{d}/missing.csv", "{ok}"], r"missing.csv: no such file \(expected a pose CSV file"),
    (["tables", "info", "{d}/bin.csv"], r"bin.csv: not a jaxsoft table file"),
    (["tables", "info", "{d}/dir.csv"], r"dir.csv: cannot read table file"),
    (["tables", "info", "{d}/missing"], r"missing: no such table file"),
    # class 4: output paths checked before the work
    (TB + ["--out", "{d}/dir.csv"], r"--out .*dir.csv: is a folder, expected a file name"),
    (TB + ["--cache-dir", "{d}/file"], r"--cache-dir .*file: exists and is not a folder"),
]


@pytest.mark.parametrize("argv,match", CASES, ids=[" ".join(a[1:] if a[0] != "tables" else a[2:])[:60] for a, _ in CASES])
def test_bad_flag_is_one_line_exit_2(files, capsys, argv, match):
    import re

    argv = [a.format(d=files, ok=files / "ok.csv") for a in argv]
    rc, err, out = _run(argv, capsys)
    assert rc == 2, (err, out[-500:])
    assert err.count("\n") == 0 and err.startswith("jaxsoft"), err
    assert re.search(match, err), err
    assert "Traceback" not in err and "building" not in out  # refused before any work


def test_damaged_cache_file_same_rule_for_get_table_and_cli(tmp_path, capsys, caplog):
    """Class 9: a damaged table in the cache is rebuilt with a warning, by ``jaxsoft tables
    build`` and by ``get_table`` alike (the cache holds derived data only: see
    jaxsoft.tables.store.read_cached); a table file the user names is refused."""
    from jaxsoft.robot.registry import load_robot
    from jaxsoft.tables.store import cache_path, get_table, load_table

    argv = ["tables", "build", "--robot", "king_louie", "--d-xyz", "0.2", "--dq-deg", "20", "--no-progress",
            "--cache-dir", tmp_path]
    assert _run(argv, capsys)[0] == 0
    (path,) = tmp_path.glob("*.jxtable")
    good = path.read_bytes()
    rc, err, out = _run(argv, capsys)
    assert rc == 0 and "already built" in out
    path.write_bytes(good[:300])
    with caplog.at_level(logging.WARNING, logger="jaxsoft.tables.store"):
        rc, err, out = _run(argv, capsys)
    assert rc == 0 and "built in" in out and "rebuilding the cached table" in caplog.text
    rebuilt = path.read_bytes()
    caplog.clear()
    path.write_bytes(good[:300])
    robot = load_robot("king_louie")
    from jaxsoft.tables.spec import default_spec, replace_spec

    spec = replace_spec(default_spec("king_louie", robot), {"d_xyz": (0.2,) * 3, "dq": np.radians(20.0)}, "test")
    assert cache_path(robot, spec, tmp_path) == path
    with caplog.at_level(logging.WARNING, logger="jaxsoft.tables.store"):
        table = get_table(robot, spec, cache_dir=tmp_path)
    assert "rebuilding the cached table" in caplog.text
    assert table.summary()["bins_reached"] == load_table(path).summary()["bins_reached"]
    assert path.read_bytes()[:64] == rebuilt[:64]
    # a file named by the user is refused, not rebuilt
    path.write_bytes(good[:300])
    rc, err, _ = _run(["tables", "info", path], capsys)
    assert rc == 2 and "truncated" in err and str(path) in err


def test_calibrate_library_options_refused():
    """The library checks what the flags check (class 2 and 7 from Python)."""
    from jaxsoft.calibration import SensorNoise, calibrate_sensors
    from jaxsoft.calibration.simulate import opencv_protocol
    from jaxsoft.errors import InputDataError

    d = opencv_protocol(np.random.default_rng(1), noise=False)
    for kw, match in [({"min_motion_deg": float("nan")}, "min_motion_deg: expected a finite number"),
                      ({"screw_tol_deg": float("inf")}, "screw_tol_deg: expected a finite number"),
                      ({"robust_scale": 0.0}, "robust_scale"), ({"n_restarts": 2.5}, "n_restarts: expected an integer"),
                      ({"iters": 0}, "iters"),
                      ({"noise": (SensorNoise(float("inf"), 0.1), SensorNoise(0.1, 0.1))}, "noise must")]:
        with pytest.raises(InputDataError, match=match):
            calibrate_sensors(d.T_A_a, d.T_B_b, **kw)
