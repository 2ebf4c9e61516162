"""The MPC's joint-response model: discretisation, fitting known parameters back, CSV logs."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
import scipy.signal

from jaxsoft.control.response_model import (ResponseLog, ResponseModel, continuous_matrices, discretize,
                                            fit_response, read_response_csv, write_response_csv)
from jaxsoft.errors import ConfigError, InputDataError

TRUE = ResponseModel(tau_s=[0.08, 0.03, 0.05], omega_rad_s=[9.0, 14.0, 6.0], zeta=[0.6, 0.9, 0.4])


def staircase(n, dt=0.01, hold=120, steps=12, seed=0):
    """Random steps of every joint, each held ``hold`` samples: (t, u)."""
    rng = np.random.default_rng(seed)
    levels = np.cumsum(rng.choice([-1, 1], (steps, n)) * rng.uniform(0.1, 0.4, (steps, n)), 0)
    u = np.repeat(np.concatenate([np.zeros((1, n)), levels]), hold, 0)
    return np.arange(len(u)) * dt, u


def simulate(model, t, u, q0, noise, seed=1):
    """Measured angles of joints at rest on q0, each sample before its command acts
    (scipy's dlsim on the exact ZOH model: independent of the fit's code path)."""
    dt = t[1] - t[0]
    rng = np.random.default_rng(seed)
    q = np.zeros_like(u)
    for j in range(u.shape[1]):
        A, B = continuous_matrices(model.tau_s[j], model.omega_rad_s[j], model.zeta[j])
        sys = scipy.signal.cont2discrete((A, B[:, None], np.array([[0.0, 1.0, 0.0]]), np.zeros((1, 1))), dt)
        _, y, _ = scipy.signal.dlsim(sys[:4] + (dt,), u[:, j] - q0[j])
        q[:, j] = y[:, 0] + q0[j]
    return q + rng.normal(0.0, noise, q.shape)


def test_discretize_matches_scipy():
    for dt in (1 / 300, 0.05):
        A_d, B_d = discretize(TRUE, dt)
        for j in range(3):
            A, B = continuous_matrices(TRUE.tau_s[j], TRUE.omega_rad_s[j], TRUE.zeta[j])
            M = scipy.linalg.expm(np.block([[A, B[:, None]], [np.zeros((1, 4))]]) * dt)
            np.testing.assert_allclose(A_d[j], M[:3, :3], atol=1e-12)
            np.testing.assert_allclose(B_d[j], M[:3, 3], atol=1e-12)


def test_fit_recovers_known_parameters():
    t, u = staircase(3)
    q0 = np.array([0.1, -0.2, 0.3])
    log = ResponseLog(t, u + q0, simulate(TRUE, t, u + q0, q0, noise=np.deg2rad(0.2)))
    fit = fit_response(log)
    # The short lag of a fast joint is the least identifiable parameter under 0.2 deg noise.
    for name, rtol in (("tau_s", 0.15), ("omega_rad_s", 0.05), ("zeta", 0.05)):
        np.testing.assert_allclose(getattr(fit.model, name), getattr(TRUE, name), rtol=rtol, err_msg=name)
    np.testing.assert_allclose(fit.q0, q0, atol=np.deg2rad(0.1))
    np.testing.assert_allclose(fit.rms_rad, np.deg2rad(0.2), rtol=0.1)  # the noise: nothing left to fit


def poles(model, j=0):
    """The joint's three poles, sorted [1/s]: the lag's -1/tau and the second-order pair."""
    pair = np.roots([1.0, 2.0 * model.zeta[j] * model.omega_rad_s[j], model.omega_rad_s[j] ** 2])
    return np.sort_complex(np.concatenate([[-1.0 / model.tau_s[j]], pair]))


def test_fit_of_a_slower_joint_is_not_the_start_guess():
    # Over-damped (zeta > 1): three real poles (-0.95, -5, -6.5 /s), and any of them can be
    # the lag, so (tau, omega, zeta) is not unique: (1.047 s, 5.72 rad/s, 1.009) has the same
    # poles and the same response, and which one the fit reaches depends on float rounding
    # (it differed between two CPUs). The transfer function is what is identifiable.
    slow = ResponseModel(tau_s=[0.2], omega_rad_s=[2.5], zeta=[1.5])
    t, u = staircase(1, hold=300, steps=8)
    fit = fit_response(ResponseLog(t, u, simulate(slow, t, u, np.zeros(1), noise=1e-4)))
    np.testing.assert_allclose(poles(fit.model), poles(slow), rtol=0.05)
    np.testing.assert_allclose(fit.rms_rad, 1e-4, rtol=0.2)  # the noise: the response is matched


def test_model_validation_names_the_field():
    with pytest.raises(ConfigError, match="field 'zeta'.*expected 3 finite numbers"):
        TRUE.replace(zeta=[0.5, -1.0, 0.5]).validate(3, "robots/x.toml")
    with pytest.raises(ConfigError, match="field 'tau_s'"):
        TRUE.validate(4)


def test_csv_round_trip(tmp_path):
    t, u = staircase(2, steps=2)
    log = ResponseLog(t, u, u * 0.9)
    path = write_response_csv(tmp_path / "log.csv", log)
    back = read_response_csv(path, n_joints=2)
    np.testing.assert_allclose(back.t_s, t, rtol=1e-7)
    np.testing.assert_allclose(back.q_cmd, u, atol=1e-8)
    np.testing.assert_allclose(back.q, u * 0.9, atol=1e-8)


def test_csv_in_degrees_and_any_column_order(tmp_path):
    rows = "\n".join(f"{k * 0.01},{10.0 * (k > 5)},{9.0 * (k > 7)}" for k in range(30))
    path = tmp_path / "deg.csv"
    path.write_text("# a lab's log, degrees\nq_0_deg,t_s,q_cmd_0_deg\n" + "\n".join(
        f"{r.split(',')[2]},{r.split(',')[0]},{r.split(',')[1]}" for r in rows.splitlines()))
    log = read_response_csv(path)
    assert log.q_cmd.shape == (30, 1)
    np.testing.assert_allclose(log.q_cmd[-1, 0], np.deg2rad(10.0))
    np.testing.assert_allclose(log.q[-1, 0], np.deg2rad(9.0))


GOOD_HEADER = "t_s,q_cmd_0,q_cmd_1,q_0,q_1"


def _rows(n=25, dt=0.01):
    return [f"{k * dt:.4f},0.1,0.2,0.1,0.2" for k in range(n)]


@pytest.mark.parametrize("text, n_joints, message", [
    ("", None, "empty; expected a header"),
    ("1,2,3\n" + "\n".join(_rows()), None, "line 1: expected a header with t_s"),
    ("t_s,q_cmd_0,q_cmd_1,q_0\n" + "\n".join(_rows()), None, "line 1: missing q_1"),
    ("t_s,q_cmd_0,q_0,speed\n" + "\n".join(_rows()), None, "line 1: unknown column"),
    (GOOD_HEADER + "\n" + "\n".join(_rows()), 4, "line 1: the log has 2 joints, the robot 4"),
    (GOOD_HEADER + "\n" + "\n".join(_rows()[:5] + ["0.05,0.1,0.2"] + _rows()[6:]), None,
     "line 7: expected 5 values, got 3"),
    (GOOD_HEADER + "\n" + "\n".join(_rows()[:3] + ["0.03,0.1,abc,0.1,0.2"] + _rows()[4:]), None,
     "line 5: 'abc' is not a number"),
    (GOOD_HEADER + "\n" + "\n".join(_rows()[:3] + ["0.03,0.1,nan,0.1,0.2"] + _rows()[4:]), None,
     "line 5: NaN or infinite"),
    (GOOD_HEADER + "\n" + "\n".join(_rows()[:3] + ["0.01,0.1,0.2,0.1,0.2"] + _rows()[4:]), None,
     "line 5: t_s = 0.01 does not increase"),
    (GOOD_HEADER + "\n" + "\n".join(_rows()[:10] + [f"{0.0105 + k * 0.01:.4f},0.1,0.2,0.1,0.2"
                                                    for k in range(10, 25)]), None,
     "line 12: sample period 0.0205 s differs"),
    (GOOD_HEADER + "\n" + "\n".join(_rows(10)), None, "10 data rows; a fit needs at least 20"),
])
def test_bad_csv_gives_one_line_error_naming_file_and_line(tmp_path, text, n_joints, message):
    path = tmp_path / "lab.csv"
    path.write_text(text)
    with pytest.raises(InputDataError) as err:
        read_response_csv(path, n_joints=n_joints)
    assert str(path) in str(err.value) and message in str(err.value)
    assert "\n" not in str(err.value)


def test_missing_csv(tmp_path):
    with pytest.raises(InputDataError, match="cannot read the response log"):
        read_response_csv(tmp_path / "nope.csv")
