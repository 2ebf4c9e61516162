"""Pose CSV files, timestamp pairing and the ``jaxsoft calibrate`` command."""

from __future__ import annotations

import json

import numpy as np
import pytest

from jaxsoft.calibration import pair_by_time, read_pose_csv, write_pose_csv
from jaxsoft.calibration.csv_io import PoseStream
from jaxsoft.calibration.simulate import opencv_protocol
from jaxsoft.cli.main import main
from jaxsoft.errors import InputDataError
from jaxsoft.geometry_np import matrix_to_quat, quat_to_matrix, random_rotation, rotation_angle


def write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_read_with_header_comments_and_reordered_columns(tmp_path):
    p = write(tmp_path, "a.csv", "# tracker 1\nqw,qx,qy,qz,t,x,y,z,extra\n"
              "1,0,0,0,0.0,1,2,3,x\n\n0,0,0,2,0.1,4,5,6,y\n")
    s = read_pose_csv(p)
    np.testing.assert_allclose(s.t, [0.0, 0.1])
    np.testing.assert_allclose(s.T[0], [[1, 0, 0, 1], [0, 1, 0, 2], [0, 0, 1, 3], [0, 0, 0, 1]])
    np.testing.assert_allclose(s.T[1, :3, :3], np.diag([-1.0, -1.0, 1.0]), atol=1e-15)  # 180 deg about z
    assert any("non-unit quaternions normalised" in w and "line 5" in w for w in s.warnings)
    np.testing.assert_array_equal(s.lines, [3, 5])


def test_read_without_header_and_unsorted(tmp_path):
    p = write(tmp_path, "a.csv", "0.2,0,0,0,1,0,0,0\n0.1,1,0,0,1,0,0,0\n")
    s = read_pose_csv(p)
    np.testing.assert_allclose(s.t, [0.1, 0.2])
    assert s.T[0, 0, 3] == 1.0 and any("sorted" in w for w in s.warnings)


@pytest.mark.parametrize("text,match", [
    ("t,x,y,z,qw,qx,qy\n", "header lacks column"),
    ("0,1,2,3,1,0,0\n", "line 1: expected 8 values"),
    ("0,1,2,abc,1,0,0,0\n", "line 1: 'abc' is not a number"),
    ("0,1,2,3,1,0,0,0\n1,1,nan,3,1,0,0,0\n", "NaN or infinite values on line 2"),
    ("0,1,2,3,0,0,0,0\n", "zero quaternion .* on line 1"),
    ("0,1,2,3,1,0,0,0\n0,1,2,3,1,0,0,0\n", "repeated timestamp t = 0 on lines 1 and 2"),
    ("# nothing\n", "no pose rows"),
])
def test_bad_files_name_file_and_line(tmp_path, text, match):
    p = write(tmp_path, "bad.csv", text)
    with pytest.raises(InputDataError, match=match) as e:
        read_pose_csv(p)
    assert str(p) in str(e.value)


def test_missing_file(tmp_path):
    with pytest.raises(InputDataError, match=r"nope.csv: no such file \(expected a pose CSV file"):
        read_pose_csv(tmp_path / "nope.csv")


def _stream(t):
    n = len(t)
    return PoseStream(np.asarray(t, float), np.broadcast_to(np.eye(4), (n, 4, 4)).copy(), np.arange(1, n + 1), "s", ())


def test_pairing_within_tolerance_counts_dropped():
    a = _stream([0.0, 0.1, 0.2, 0.3, 0.4])
    b = _stream([0.004, 0.098, 0.15, 0.3125, 0.52, 0.6])
    p = pair_by_time(a, b, tolerance=0.005)
    np.testing.assert_allclose(p.t_a, [0.0, 0.1])
    np.testing.assert_allclose(p.t_b, [0.004, 0.098])
    assert (p.dropped_a, p.dropped_b) == (3, 4)
    p = pair_by_time(a, b, tolerance=0.02)
    np.testing.assert_allclose(p.t_b, [0.004, 0.098, 0.3125])
    # symmetric: swapping the streams pairs the same samples
    q = pair_by_time(b, a, tolerance=0.02)
    np.testing.assert_allclose(q.t_a, p.t_b) and np.testing.assert_allclose(q.t_b, p.t_a)
    assert (q.dropped_a, q.dropped_b) == (p.dropped_b, p.dropped_a)


def test_pairing_is_one_to_one():
    a = _stream([0.0, 0.001, 0.002])
    b = _stream([0.0015])
    p = pair_by_time(a, b, tolerance=0.01)
    assert len(p.t_a) == 1 and p.t_a[0] == 0.001 and p.dropped_a == 2


def test_quaternion_round_trip_against_scipy():
    from scipy.spatial.transform import Rotation

    R = random_rotation(np.random.default_rng(0), 200)
    q = matrix_to_quat(R)
    np.testing.assert_allclose(quat_to_matrix(q), R, atol=1e-12)
    ref = Rotation.from_matrix(R).as_quat()  # (x, y, z, w)
    ref = np.where(ref[:, 3:] < 0, -ref, ref)
    np.testing.assert_allclose(q, ref[:, [3, 0, 1, 2]], atol=1e-12)


def test_write_read_round_trip(tmp_path):
    d = opencv_protocol(np.random.default_rng(0))
    t = np.arange(10) * 0.25
    write_pose_csv(tmp_path / "a.csv", t, d.T_A_a)
    s = read_pose_csv(tmp_path / "a.csv")
    np.testing.assert_allclose(s.T, d.T_A_a, atol=1e-12)
    assert s.warnings == () and not list(tmp_path.glob("*.tmp"))


def _write_pair(tmp_path, noise=True, drop_b=0):
    d = opencv_protocol(np.random.default_rng(3), noise=noise)
    t = np.arange(10) * 0.5
    write_pose_csv(tmp_path / "a.csv", t, d.T_A_a)
    write_pose_csv(tmp_path / "b.csv", t[drop_b:] + 0.002, d.T_B_b[drop_b:])
    return d


def test_cli_calibrate_json(tmp_path, capsys):
    d = _write_pair(tmp_path, noise=False)
    rc = main(["calibrate", str(tmp_path / "a.csv"), str(tmp_path / "b.csv"), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["status"] == "ok" and out["paired"] == 10
    X = np.asarray(out["X"])
    assert rotation_angle(X[:3, :3].T @ d.X[:3, :3]) < 1e-4 and np.linalg.norm(X[:3, 3] - d.X[:3, 3]) < 1e-4
    assert set(out) >= {"T_A_B", "rms_rot_deg", "rms_trans_mm", "diagnostic", "motions", "dropped"}


def test_cli_reports_dropped_rows(tmp_path, capsys):
    # 12 samples in a, 10 of them in b: two unpaired rows are dropped and counted
    d = opencv_protocol(np.random.default_rng(3), n_poses=12)
    t = np.arange(12) * 0.5
    write_pose_csv(tmp_path / "a.csv", t, d.T_A_a)
    write_pose_csv(tmp_path / "b.csv", t[2:] + 0.002, d.T_B_b[2:])
    rc = main(["calibrate", str(tmp_path / "a.csv"), str(tmp_path / "b.csv")])
    out = capsys.readouterr().out
    assert rc == 0 and "paired samples     10" in out
    assert "status             warning" in out and "2 of 12 in" in out


def test_cli_errors_are_one_line(tmp_path, capsys):
    _write_pair(tmp_path)
    write(tmp_path, "bad.csv", "0,1,2,3,1,0,0,0\n1,1,2,x,1,0,0,0\n")
    assert main(["calibrate", str(tmp_path / "a.csv"), str(tmp_path / "bad.csv")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "bad.csv: line 2: 'x' is not a number" in err
    # no common time base: nothing pairs
    write_pose_csv(tmp_path / "late.csv", np.arange(10) + 100.0, np.broadcast_to(np.eye(4), (10, 4, 4)))
    assert main(["calibrate", str(tmp_path / "a.csv"), str(tmp_path / "late.csv")]) == 2
    assert "pair up within" in capsys.readouterr().err


def test_cli_degenerate(tmp_path, capsys):
    rng = np.random.default_rng(0)
    ang = rng.uniform(-1.5, 1.5, 10)
    T = np.zeros((10, 4, 4))
    T[:, 0, 0] = T[:, 1, 1] = np.cos(ang)
    T[:, 1, 0], T[:, 0, 1] = np.sin(ang), -np.sin(ang)
    T[:, 2, 2] = T[:, 3, 3] = 1.0
    T[:, :3, 3] = rng.uniform(-1, 1, (10, 3))
    write_pose_csv(tmp_path / "a.csv", np.arange(10.0), T)
    write_pose_csv(tmp_path / "b.csv", np.arange(10.0), T)
    assert main(["calibrate", str(tmp_path / "a.csv"), str(tmp_path / "b.csv")]) == 2
    assert "parallel" in capsys.readouterr().err
    assert main(["calibrate", str(tmp_path / "a.csv"), str(tmp_path / "b.csv"), "--allow-degenerate"]) == 1
    assert "status             degenerate" in capsys.readouterr().out


def test_result_serialises_one_way():
    """to_dict is JSON; from_dict reads it back to the same result; summary() is text."""
    import dataclasses

    from jaxsoft.calibration import CalibrationResult, calibrate_sensors

    d = opencv_protocol(np.random.default_rng(4))
    r = calibrate_sensors(d.T_A_a, d.T_B_b, n_restarts=4)
    back = CalibrationResult.from_dict(json.loads(json.dumps(r.to_dict())))
    for f in dataclasses.fields(CalibrationResult):
        a, b = getattr(r, f.name), getattr(back, f.name)
        if isinstance(a, np.ndarray):
            np.testing.assert_array_equal(a, b, err_msg=f.name)
            assert a.dtype.kind == b.dtype.kind, f.name
        else:
            assert a == b, f.name
    text = r.summary()
    assert isinstance(text, str) and "X = T_a_b" in text and f"status             {r.status}" in text
    assert "warning: clock skew" in r.summary(["clock skew"]) and "status             warning" in r.summary(["x"])
    # without the per-motion list (the default beyond MAX_JSON_MOTIONS motions)
    assert r.to_dict(motions=False)["motions"] is None
    brief = CalibrationResult.from_dict(r.to_dict(motions=False))
    assert brief.pairs.shape == (0, 2) and brief.motion_used.shape == (0,)
    np.testing.assert_array_equal(brief.X, r.X)
