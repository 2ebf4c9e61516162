"""Calibration that cannot fit (issue 12, class 6): data that do not belong together get
status ``inconsistent`` with the likely cause and a non-zero exit, never ``ok``; good data
stay ``ok``. All cases are 10 poses (one compiled program)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from jaxsoft.calibration import SensorNoise, calibrate_sensors, write_pose_csv
from jaxsoft.calibration.consistency import MAX_UNEXPLAINED
from jaxsoft.calibration.simulate import opencv_protocol, tracked_body
from jaxsoft.cli.main import main
from jaxsoft.errors import InputDataError
from jaxsoft.geometry_np import make_transform, matrix_to_quat, so3_exp

T = np.arange(10) * 0.5


def _csv(path, t, T_, order=(0, 1, 2, 3), scale=1.0, header="t,x,y,z,qw,qx,qy,qz"):
    """A pose CSV with the quaternion components written in ``order`` under ``header``."""
    q = matrix_to_quat(T_[:, :3, :3])[:, list(order)]
    rows = [header] + [",".join(repr(float(v)) for v in [ti, *(scale * Ti[:3, 3]), *qi])
                       for ti, Ti, qi in zip(t, T_, q)]
    path.write_text("\n".join(rows) + "\n")
    return str(path)


@pytest.fixture(scope="module")
def pair():
    return opencv_protocol(np.random.default_rng(3))


def _bad_case(tmp_path, pair, case):
    a = _csv(tmp_path / "a.csv", T, pair.T_A_a)
    b = tmp_path / "b.csv"
    if case == "unrelated":
        _csv(b, T, opencv_protocol(np.random.default_rng(77)).T_B_b)
    elif case == "xyzw":  # x, y, z, w under a w-first header
        _csv(b, T, pair.T_B_b, order=(1, 2, 3, 0))
    elif case == "shuffled":  # the timestamps of b permuted: rows pair the wrong instants
        _csv(b, T[np.random.default_rng(0).permutation(10)], pair.T_B_b)
    elif case == "1e30":
        _csv(b, T, pair.T_B_b, scale=1e30)
    elif case == "mm":
        _csv(b, T, pair.T_B_b, scale=1e3)
    return a, str(b)


@pytest.mark.parametrize("case,cause", [
    ("unrelated", "rotate by different angles"),
    ("xyzw", r"quaternion order: .*b\.csv's rotations fit .* scalar last \(x, y, z, w\)"),
    ("shuffled", "time-shuffled stream"),
    ("1e30", r"positions in .*b\.csv reach 4.*e\+30 m"),
    ("mm", r"positions of .*b\.csv are about 1000 x those of .*a\.csv"),
])
def test_cli_inconsistent_data_exit_1_with_cause(tmp_path, capsys, pair, case, cause):
    import re

    a, b = _bad_case(tmp_path, pair, case)
    assert main(["calibrate", a, b, "--json"]) == 1
    out = json.loads(capsys.readouterr().out)
    assert out["status"] == "inconsistent"
    assert any("far beyond sensor noise" in w for w in out["warnings"]), out["warnings"]
    assert any(re.search(cause, w) for w in out["warnings"]), out["warnings"]
    assert max(out["consistency"]["unexplained_rot"], out["consistency"]["unexplained_trans"]) > MAX_UNEXPLAINED
    # the text report says so too
    assert main(["calibrate", a, b]) == 1
    text = capsys.readouterr().out
    assert "status             inconsistent" in text and "status             ok" not in text


def test_good_data_stays_ok():
    """No false alarms: OpenCV's protocol (its noise), noise-free data, 8x its noise, and
    thesis-style trackers on a body that only rotates in place (motions as small as the
    noise: translation not judged) or moves little (3 deg motions, 0.5 deg noise)."""
    rng = np.random.default_rng(11)
    cases = [opencv_protocol(rng) for _ in range(8)] + [opencv_protocol(rng, noise=False)]
    cases.append(opencv_protocol(rng, sigma_cam=(0.016, 0.04), sigma_gripper=(0.008, 0.008)))
    X = make_transform(so3_exp([0.2, -0.4, 0.3]), [0.0, 0.0, 0.002])
    Y = make_transform(so3_exp([0.1, 0.0, 1.5]), [2.0, -1.0, 0.3])
    for scale, shift in [(0.8, 0.0), (0.05, 0.05)]:
        T_w = make_transform(so3_exp(rng.normal(size=(10, 3)) * scale), rng.uniform(-0.5, 0.5, (10, 3)) * shift)
        cases.append(tracked_body(rng, T_w, X, Y, sigma_a=(np.radians(0.1), 3e-4), sigma_b=(np.radians(0.5), 1e-3)))
    for d in cases:
        r = calibrate_sensors(d.T_A_a, d.T_B_b)
        assert r.status == "ok", (r.warnings, r.consistency)
        assert r.consistency["reasons"] == [] and r.consistency["held_out_rot"] is not None


def test_given_noise_model_judges_the_residuals(pair):
    """The RMS whitened residual under the true noise model is about 1; a model claiming
    1/20 of the noise is refused as inconsistent (the residuals are 20x what it explains)."""
    true = (SensorNoise(0.001, 0.001, "reference"), SensorNoise(0.002, 0.005, "sensor"))
    tiny = tuple(SensorNoise(m.sigma_rot_rad / 20, m.sigma_trans_m / 20, m.frame) for m in true)
    ok = calibrate_sensors(pair.T_A_a, pair.T_B_b, noise=true)  # float32: the programs the CLI compiled
    bad = calibrate_sensors(pair.T_A_a, pair.T_B_b, noise=tiny)
    assert ok.status == "ok" and 0.4 < ok.consistency["noise_ratio"] < 2.0, ok.consistency
    assert bad.status == "inconsistent" and bad.consistency["noise_ratio"] > 10
    assert any("x the given sensor noise" in w for w in bad.warnings)


def test_held_out_prediction_fails_for_a_late_glitch(pair):
    """Half of b's samples belong to another body: the held-out check says X from one half
    does not predict the other, with the numbers in the result."""
    T_B_b = pair.T_B_b.copy()
    T_B_b[1::2] = opencv_protocol(np.random.default_rng(5)).T_B_b[1::2]
    r = calibrate_sensors(pair.T_A_a, T_B_b, names=("a", "b"))
    assert r.status == "inconsistent" and r.consistency["held_out_rot"] > MAX_UNEXPLAINED
    assert any("does not predict the motions of the other half" in w for w in r.warnings)


def test_degenerate_is_not_judged():
    """Degenerate data keep their status (the fit is not meaningful to judge)."""
    rng = np.random.default_rng(0)
    R = so3_exp(rng.uniform(-1.5, 1.5, 10)[:, None] * np.array([0.0, 0.0, 1.0]))
    T_A_a = make_transform(R, rng.uniform(-1, 1, (10, 3)))
    r = calibrate_sensors(T_A_a, T_A_a, strict=False)
    assert r.status == "degenerate" and r.consistency is None


@pytest.mark.parametrize("text,match", [
    ("t,x,y,z,qw,qx,qy,qz\n0,1,2,3,1,0,0,0\n0.1,1,2,3,1,0,0,0,7\n", r"line 3: 9 values, more than the header \(8"),
    ("t,x,y,z,qw,qx,qy,qz,note\n0,1,2,3,1,0,0,0,a\n0.1,1,2,3,1,0,0,0,b,c\n", r"line 3: 10 values, more than the header \(9"),
    ("0,1,2,3,1,0,0,0\n0.1,1,2,3,1,0,0,0,\n", r"line 2: 9 values, more than the columns \(8"),
])
def test_row_with_more_columns_than_header_refused(tmp_path, capsys, pair, text, match):
    bad = tmp_path / "bad.csv"
    bad.write_text(text)
    from jaxsoft.calibration import read_pose_csv

    with pytest.raises(InputDataError, match=match):
        read_pose_csv(bad)
    write_pose_csv(tmp_path / "a.csv", T, pair.T_A_a)
    assert main(["calibrate", str(tmp_path / "a.csv"), str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "bad.csv: line" in err


def test_positions_too_large_to_compute_refused(tmp_path, capsys, pair):
    """Positions of 1e30 m are judged (inconsistent, above); 1e300 m overflow the solve:
    refused in one line naming the file, never NaN in the output."""
    a = _csv(tmp_path / "a.csv", T, pair.T_A_a)
    b = _csv(tmp_path / "b.csv", T, pair.T_B_b, scale=1e300)
    assert main(["calibrate", a, b, "--json"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "b.csv: positions up to 4" in err and "too large to compute with" in err


def test_clock_offset_found(tmp_path, capsys):
    """A smooth motion whose b stream is stamped 1.5 s late (3 sample periods: the rows
    still pair, with the wrong instants): inconsistent, and the offset is named."""
    t = np.arange(16) * 0.5
    w = np.stack([1.2 * np.sin(0.7 * t), 0.9 * np.cos(0.5 * t), 1.1 * np.sin(0.3 * t + 1)], 1)
    T_w = make_transform(so3_exp(w), np.stack([0.3 * np.sin(t), 0.2 * np.cos(0.8 * t), 0.1 * t], 1))
    X = make_transform(so3_exp([0.2, -0.4, 0.3]), [0.03, -0.05, 0.08])
    Y = make_transform(so3_exp([0.1, 0.0, 1.5]), [2.0, -1.0, 0.3])
    d = tracked_body(np.random.default_rng(0), T_w, X, Y, sigma_a=(0.002, 0.001), sigma_b=(0.004, 0.002))
    write_pose_csv(tmp_path / "a.csv", t, d.T_A_a)
    write_pose_csv(tmp_path / "b.csv", t, d.T_B_b)
    assert main(["calibrate", str(tmp_path / "a.csv"), str(tmp_path / "b.csv"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["status"] == "ok"
    write_pose_csv(tmp_path / "b.csv", t + 1.5, d.T_B_b)
    assert main(["calibrate", str(tmp_path / "a.csv"), str(tmp_path / "b.csv"), "--json"]) == 1
    out = json.loads(capsys.readouterr().out)
    assert out["status"] == "inconsistent" and out["paired"] == 13
    assert any("unsynchronised clocks: " in w and "shifted by -1.5 s" in w for w in out["warnings"]), out["warnings"]
