"""The task-space MPC: its prediction model against scipy, its Jacobian against finite
differences, its limits, and on a kinematic test arm (joints that follow the response
model exactly, perturbed kinematics) a step target and a moving target against DLS."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import jaxsoft
from jaxsoft.control.gains import config_from_table, load_servo_config
from jaxsoft.control.mpc import mpc_init, with_joint_path
from jaxsoft.control.mpc.model import prediction_model
from jaxsoft.control.mpc.prediction import HorizonProblem, linearize, residuals
from jaxsoft.control.mpc.solver import gauss_newton
from jaxsoft.control.response_model import ResponseModel, continuous_matrices, discretize
from jaxsoft.control.servo import servo_init, servo_step
from jaxsoft.errors import ConfigError, InputDataError
from jaxsoft.geometry import make_transform, orientation_error, so3_exp
from jaxsoft.sim.error_model import ModelPerturbation, perturb_robot


def mpc_config(robot, **gains):
    return load_servo_config(robot, "mpc").replace_gains(**gains)


def test_prediction_model_against_scipy(kaa):
    config = mpc_config(kaa)
    g = config.gains
    model = prediction_model(g, config.dt)
    rho = np.exp(-config.dt / g.bias_time_constant_s)
    for j in range(kaa.n_joints):
        A, B = continuous_matrices(g.tau_s[j], g.omega_rad_s[j], g.zeta[j])
        E = scipy.linalg.expm(np.block([[A, B[:, None]], [np.zeros((1, 4))]]) * config.dt)
        A_aug = np.zeros((4, 4))
        A_aug[:3, :] = E[:3, :]
        A_aug[3, 3] = rho
        B_aug = np.concatenate([E[:3, 3], [0.0]])
        np.testing.assert_allclose(model.A[j], A_aug, rtol=1e-5, atol=2e-6)
        np.testing.assert_allclose(model.B[j], B_aug, rtol=1e-5, atol=2e-6)
        # The steady-state Kalman gain from scipy's Riccati solver.
        c = np.array([0.0, 1.0, 0.0, 0.0])
        Q = np.outer(B_aug, B_aug) * np.deg2rad(g.disturbance_deg) ** 2 + np.diag([0, 0, 0, 1.0]) * np.deg2rad(
            g.bias_drift_deg) ** 2
        P = scipy.linalg.solve_discrete_are(A_aug.T, c[:, None], Q + 1e-12 * np.eye(4), np.deg2rad(g.joint_noise_deg) ** 2)
        np.testing.assert_allclose(model.L[j], P @ c / (c @ P @ c + np.deg2rad(g.joint_noise_deg) ** 2), atol=2e-3)
    # F and G predict what stepping the model tick by tick gives, from any state.
    rng = np.random.default_rng(0)
    x0 = rng.normal(size=(kaa.n_joints, 4)) * 0.1
    U = rng.normal(size=(g.horizon, kaa.n_joints)) * 0.3
    x, q = np.asarray(x0, float), []
    for k in range(g.horizon):
        x = np.einsum("jab,jb->ja", np.asarray(model.A), x) + np.asarray(model.B) * U[k][:, None]
        q.append(x[:, 1])
    pred = np.einsum("jka,ja->kj", model.F, x0) + np.einsum("jki,ij->kj", model.G, U)
    np.testing.assert_allclose(pred, np.asarray(q), atol=1e-5)


def _problem(robot, config, rng, u_scale=0.3):
    n, N = robot.n_joints, config.gains.horizon
    x = rng.normal(size=(n, 4)) * 0.05
    q = rng.uniform(-0.5, 0.5, n)
    turns, shifts = np.stack([(rng.normal(size=3) * 0.05, rng.normal(size=3) * 0.05) for _ in range(N)], 1)
    offset = np.concatenate([rng.normal(size=3) * 0.02, rng.normal(size=3) * 0.03])
    u_prev = rng.normal(size=n) * 0.1
    problem = _build_problem(robot, config, *(jnp.asarray(a) for a in (x, q, turns, shifts, offset, u_prev)))
    return problem, jnp.asarray(rng.uniform(-u_scale, u_scale, (N, n)))


@jax.jit  # one program (op by op, the model's Riccati loop and the goals took seconds)
def _build_problem(robot, config, x, q, turns, shifts, offset, u_prev):
    """A horizon problem near FK(q): goals turned and shifted from it, (N, 3) each."""
    state = mpc_init(config, jnp.zeros_like(q))
    T = jaxsoft.fk(robot, q)
    goal = jax.vmap(lambda r, d: make_transform(so3_exp(r) @ T[:3, :3], T[:3, 3] + d))(turns, shifts)
    return HorizonProblem(robot, config, state.model, x, u_prev, offset, goal, jnp.asarray(robot.q_min),
                          jnp.asarray(robot.q_max))


@pytest.mark.parametrize("name", ["kaa", "king_louie"])
def test_residual_jacobian_matches_finite_differences(name):
    robot = jaxsoft.load_robot(name)
    with jax.enable_x64(True):
        robot64 = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float64), robot)
        config = mpc_config(robot64, horizon=6)  # every kind of row, fewer columns than the default 12 ticks
        problem, U = _problem(robot64, config, np.random.default_rng(1))
        # Some commands past their limits and some changes past the rate limit: the
        # penalty rows are active (and away from their kinks, for the differences).
        U = U.at[2, 0].set(robot64.q_max[0] + 0.05).at[5].add(0.2)
        eps = 1e-6

        @jax.jit  # one program: the Jacobian and every central difference
        def both(U):
            r, J = linearize(problem, U)
            steps = eps * jnp.eye(U.size, dtype=U.dtype).reshape((U.size,) + U.shape)
            f = jax.vmap(lambda d: residuals(problem, U + d))
            return r, J, residuals(problem, U), ((f(steps) - f(-steps)) / (2 * eps)).T

        r, J, r_direct, J_fd = (np.asarray(a) for a in both(U))
        assert r.dtype == np.float64 and J.shape == J_fd.shape == (r.size, U.size)
        np.testing.assert_allclose(r, r_direct, atol=1e-10)
        scale = np.maximum(np.abs(J_fd).max(0), 1.0)
        np.testing.assert_allclose(J / scale, J_fd / scale, atol=1e-5)


def test_solver_respects_joint_and_rate_limits(kaa):
    config = mpc_config(kaa).replace(dq_max_rad=float(np.deg2rad(1.0)))
    problem, _ = _problem(kaa, config, np.random.default_rng(2))
    # A goal far outside the workspace: every command wants to run to a limit at once.
    far = problem.T_goal.at[:, :3, 3].set(jnp.array([3.0, 2.0, 1.5]))
    u_prev = jnp.asarray(kaa.q_max) - np.deg2rad(0.5)
    problem = problem._replace(T_goal=far, u_prev=u_prev)
    U = np.asarray(jax.jit(gauss_newton)(problem, jnp.broadcast_to(u_prev, (config.gains.horizon, 6))))
    steps = np.diff(np.concatenate([np.asarray(u_prev)[None], U]), axis=0)
    assert np.abs(steps).max() <= config.dq_max_rad * (1 + 1e-5)
    assert np.all(U <= np.asarray(kaa.q_max) + 1e-6) and np.all(U >= np.asarray(kaa.q_min) - 1e-6)
    assert np.abs(steps).max() > 0.5 * config.dq_max_rad  # it did move, up to the limits


# --- a kinematic test arm: joints follow the MPC's response model exactly -----------------

@functools.partial(jax.jit, static_argnames=("ticks",))
def _rollout(nominal, true, config, A, B, q0, T_refs, ticks, sag, q_path=None):
    """Servo ticks at 20 Hz; between them the joints follow the command plus ``sag`` (n,)
    through the response model (A, B over one 300 Hz tick, 15 per servo tick); the tip is
    measured exactly on the true arm. T_refs: (ticks + H, 4, 4), the reference at each tick;
    q_path: (ticks + H + 1, n) a joint path the MPC gets as feed-forward (None: none)."""
    H = 12
    x0 = jnp.stack([q0, q0, jnp.zeros_like(q0)], -1)

    def tick(c, k):
        state, x = c
        for _ in range(15):
            x = jnp.einsum("jab,jb->ja", A, x) + B * (state.q_cmd + sag)[:, None]
        q = x[:, 1]
        T_now = jax.lax.dynamic_index_in_dim(T_refs, k, keepdims=False)
        window = jax.lax.dynamic_slice_in_dim(T_refs, k + 1, H)
        if q_path is not None:
            state = state._replace(law=with_joint_path(state.law, jax.lax.dynamic_slice_in_dim(q_path, k, H + 1)))
        state = servo_step(nominal, config, state, T_now, jaxsoft.fk(true, q), q, window)
        T = jaxsoft.fk(true, q)
        return (state, x), (jnp.linalg.norm(T[:3, 3] - T_now[:3, 3]), orientation_error(T_now[:3, :3], T[:3, :3]))

    (state, x), errs = jax.lax.scan(tick, (servo_init(config, q0), x0), jnp.arange(ticks))
    return errs


def kinematic_run(nominal, true, config, q0, T_refs, ticks, joints, sag=None, q_path=None):
    """``joints``: the arm's joint response (the MPC's own model: the kinematics are
    what it gets wrong here); ``sag`` (n,): a constant the joints hold off their command
    (default none); ``q_path``: the MPC's joint feed-forward at each tick (default none)."""
    resp = ResponseModel(*(np.asarray(getattr(joints, k)) for k in ("tau_s", "omega_rad_s", "zeta")))
    A, B = discretize(resp, 1 / 300)
    sag = np.zeros(nominal.n_joints) if sag is None else sag
    pos, rot = _rollout(nominal, true, config, jnp.asarray(A, jnp.float32), jnp.asarray(B, jnp.float32),
                        jnp.asarray(q0, jnp.float32), jnp.asarray(T_refs, jnp.float32), ticks,
                        jnp.asarray(sag, jnp.float32), None if q_path is None else jnp.asarray(q_path, jnp.float32))
    return np.asarray(pos), np.asarray(rot)


def endless(config):
    """Servo for the whole run (a trajectory never 'converges')."""
    return config.replace(settle_samples=10**6, timeout_s=1e6, tol_pos_m=1e-9, tol_rot_rad=1e-9)


def test_mpc_converges_to_a_step_target_on_a_perturbed_kinematic_arm(kaa):
    true = perturb_robot(kaa, ModelPerturbation(), jax.random.key(4))
    q_t = np.random.default_rng(4).uniform(-0.4, 0.4, 6)
    T_des = np.asarray(jaxsoft.fk(true, q_t))
    ticks = 80
    config = endless(mpc_config(kaa))
    pos, rot = kinematic_run(kaa, true, config, np.zeros(6), np.broadcast_to(T_des, (ticks + 12, 4, 4)), ticks,
                             config.gains)
    assert pos[0] > 0.3  # a real step (metres), corrected for the model error below
    assert pos[-20:].max() < 1e-3 and np.degrees(rot[-20:].max()) < 0.1


def test_mpc_is_offset_free_against_a_constant_joint_sag(king_louie):
    """A constant model error the joint model cannot see: every joint holds a sag its
    model expects to decay (a joint controller without integral), on perturbed
    kinematics. The steady state the prediction believes in is then off the truth, and
    without the tip-error integral the MPC settles that far from the target; with it the
    error goes to zero (what an integral enforces at any steady state: the measured error
    it integrates is zero)."""
    true = perturb_robot(king_louie, ModelPerturbation(), jax.random.key(6))
    q_t = np.array([0.3, 0.5, -0.3, 0.7])
    T_des = np.asarray(jaxsoft.fk(true, q_t))
    sag = np.deg2rad([-1.5, 2.0, 1.0, -2.0])
    ticks = 200  # 10 s
    T_refs = np.broadcast_to(T_des, (ticks + 12, 4, 4))
    base = endless(mpc_config(king_louie))
    final = {}
    for tc in (0.0, 1.0):
        config = base.replace_gains(integral_time_constant_s=tc)
        pos, _ = kinematic_run(king_louie, true, config, q_t + 0.1, T_refs, ticks, config.gains, sag=sag)
        final[tc] = pos[-20:]
    assert final[0.0].min() > 2e-3, final        # the model error's residual, without the integral
    assert final[1.0].max() < 2e-4, final        # offset-free with it


def test_mpc_tracks_a_moving_target_better_than_dls(king_louie):
    true = perturb_robot(king_louie, ModelPerturbation(), jax.random.key(5))
    q_start = np.array([0.3, 0.4, -0.2, 0.8])
    T0 = np.asarray(jaxsoft.fk(true, q_start))
    ticks = 120  # 6 s: a 0.3 m line at 0.1 m/s, then hold
    t = np.arange(ticks + 12) / 20.0
    s = np.clip(t / 3.0, 0.0, 1.0)[:, None]
    T_refs = np.broadcast_to(T0, (len(t), 4, 4)).copy()
    T_refs[:, :3, 3] = T0[:3, 3] + s * np.array([-0.2, 0.2, 0.1])
    errs = {}
    joints = mpc_config(king_louie).gains
    for law in ("dls", "mpc"):
        config = endless(load_servo_config(king_louie, law)).replace(joint_wait_s=0.0)
        errs[law], _ = kinematic_run(king_louie, true, config, q_start, T_refs, ticks, joints)
    moving = slice(10, 60)
    assert np.mean(errs["mpc"][moving]) < 0.5 * np.mean(errs["dls"][moving]), {k: v[moving].mean() for k, v in errs.items()}
    assert errs["mpc"][-20:].max() < 2e-3


def test_joint_feed_forward_lets_a_smooth_mpc_follow_a_slow_trajectory(king_louie):
    """A joint path given to the MPC each tick (the feed-forward the hybrid servo adds its
    correction to: the path that follows the reference on the nominal model) measures its
    smoothness against the path's motion. With strong command smoothing (du_scale_deg
    0.05, as against noise) and no path, the plan resists the motion a slow trajectory
    needs and lags; with the path it follows (same perturbed arm, gains and reference; the
    path is the only difference). A held path is no path."""
    from jaxsoft.joint_paths import plan_joint_path

    true = perturb_robot(king_louie, ModelPerturbation(), jax.random.key(5))
    q_start = np.array([0.3, 0.4, -0.2, 0.8])
    T0 = np.asarray(jaxsoft.fk(true, q_start))
    ticks, hold, duration = 140, 1.0, 6.0  # hold, then a 0.11 m line over 6 s (19 mm/s)
    delta = np.array([-0.075, 0.075, 0.0375])
    t = (np.arange(ticks + 13) + 1) / 20.0
    s = np.clip((t - hold) / duration, 0.0, 1.0)
    T_refs = np.broadcast_to(T0, (len(t), 4, 4)).copy()
    T_refs[:, :3, 3] += s[:, None] * delta
    knots = np.linspace(0.0, 1.0, 19)  # the planner's 19 poses (Sec. 4.3), on the nominal model
    poses = np.broadcast_to(T0, (19, 4, 4)).copy()
    poses[:, :3, 3] += knots[:, None] * delta
    plan = plan_joint_path(king_louie, poses, q_start=q_start, key=jax.random.key(0))
    assert bool(np.all(plan.reached))
    q_path = np.stack([np.interp(s, knots, np.asarray(plan.q)[:, j]) for j in range(4)], -1)
    config = endless(mpc_config(king_louie, du_scale_deg=0.05))
    errs = {}
    for name, path in (("held", np.broadcast_to(q_path[0], q_path.shape)), ("path", q_path)):
        errs[name], _ = kinematic_run(king_louie, true, config, q_start, T_refs, ticks, config.gains, q_path=path)
    moving = slice(int(hold * 20) + 10, ticks)
    mean = {k: float(v[moving].mean()) for k, v in errs.items()}
    assert mean["path"] < 0.5 * mean["held"], mean
    assert errs["path"][moving].max() < 1.5e-3, mean


def test_joint_path_of_the_wrong_shape_is_refused(kaa):
    state = mpc_init(mpc_config(kaa), np.zeros(6, np.float32))
    N1 = state.path.shape[0]
    np.testing.assert_array_equal(with_joint_path(state, np.ones((2, 6))).path[-1], np.ones(6))  # padded with its last
    assert with_joint_path(state, np.ones((N1 + 5, 6))).path.shape == (N1, 6)  # cut to the horizon
    for bad in (np.zeros((N1, 5)), np.zeros(6), np.zeros((0, 6))):
        with pytest.raises(InputDataError, match=r"q_path must have shape \(L, 6\)"):
            with_joint_path(state, bad)


def test_mpc_gains_in_the_robot_files_and_their_errors(kaa, king_louie):
    for robot in (kaa, king_louie):
        config = load_servo_config(robot, "mpc")
        assert config.law == "mpc" and config.joint_wait_s == 0.0  # the law's table overrides it
        assert np.shape(config.gains.tau_s) == (robot.n_joints,)
    table = {"position_only": True, "mpc": {"tau_s": [0.05] * 4, "omega_rad_s": [10.0] * 4, "zeta": [0.7] * 4,
                                             "horizon_s": 0.5}}
    with pytest.raises(ConfigError, match=r"gains.toml: field 'king_louie.mpc.horizon_s': unknown field; "
                                          r"expected one of tau_s \[s\], omega_rad_s \[rad/s\]"):
        config_from_table(king_louie, "mpc", table, "gains.toml", "king_louie")
    table["mpc"].pop("horizon_s")
    table["mpc"]["zeta"] = [0.7] * 3
    with pytest.raises(ConfigError, match=r"field 'zeta': expected 4 finite numbers > 0"):
        config_from_table(king_louie, "mpc", table, "gains.toml", "king_louie")


def test_mpc_keeps_moving_within_tolerance_on_a_moving_reference(king_louie):
    """The servo holds a J^T or DLS correction while the error is within tolerance; the
    MPC's command is absolute, so holding it would stop the arm on a moving reference
    until the error grew past ``tol_pos_m`` again. It moves every tick instead: on the
    nominal arm (its own model) a slow line stays well inside the tolerance."""
    q_start = np.array([0.3, 0.4, -0.2, 0.8])
    T0 = np.asarray(jaxsoft.fk(king_louie, q_start))
    ticks = 100  # 1 s hold, then 5 mm/s (a quarter of tol_pos_m per tick)
    t = (np.arange(ticks + 13) + 1) / 20.0
    T_refs = np.broadcast_to(T0, (len(t), 4, 4)).copy()
    T_refs[:, :3, 3] += np.clip(t - 1.0, 0.0, None)[:, None] * np.array([0.005, 0.0, 0.0])
    base = mpc_config(king_louie)
    config = base.replace(settle_samples=10**6, timeout_s=1e6, joint_wait_s=0.0)
    assert config.tol_pos_m == pytest.approx(1e-3)
    pos, _ = kinematic_run(king_louie, king_louie, config, q_start, T_refs, ticks, config.gains)
    assert pos[30:].max() < 0.5 * config.tol_pos_m, pos.max()


def test_approach_of_small_and_large_errors(king_louie):
    """The goal keeps exp(-t_k / tau) of the tip's error at tick k: tau is the tracking's
    approach_time_constant_s for an error well below approach_error_m, the step's
    approach_large_time_constant_s well beyond it, and the blend |e|^2 / (|e|^2 + e0^2)
    between."""
    from jaxsoft.control.mpc.model import approach_weights

    config = mpc_config(king_louie, approach_time_constant_s=0.15, approach_large_time_constant_s=0.05,
                        approach_error_m=0.01)
    model = prediction_model(config.gains, config.dt)
    t = config.dt * np.arange(1, config.gains.horizon + 1)
    small, large = np.exp(-t / 0.15), np.exp(-t / 0.05)
    for e, w in ((1e-6, 0.0), (0.01, 0.5), (0.03, 0.9), (10.0, 1.0)):
        got = np.asarray(approach_weights(model, jnp.array([e, 0.0, 0.0], jnp.float32)))
        np.testing.assert_allclose(got, (1 - w) * small + w * large, atol=1e-5)


def test_offset_follows_a_jump_and_filters_noise(kaa):
    """The tip offset is low-passed against the tracker's noise; with offset_fast_error_m
    a change far beyond the noise gate (the model error sweeping with the configuration in
    a step) is followed at once, while the noise, of the size the gate's spread learned or
    twice that, never opens the gate: the offset moves by the low-pass's gain exactly."""
    from jaxsoft.control.mpc.model import offset_spread0, offset_step

    off = jnp.zeros(6, jnp.float32)
    plain = prediction_model(mpc_config(kaa, offset_fast_error_m=0.0).gains, 0.05)
    fast = prediction_model(mpc_config(kaa, offset_fast_error_m=0.005).gains, 0.05)
    g = float(plain.offset_gain)
    assert 0.05 < g < 0.5
    s0 = offset_spread0(fast)
    jump = jnp.array([0.1, -0.05, 0.02, 0.01, 0.0, 0.0], jnp.float32)
    np.testing.assert_allclose(offset_step(plain, off, jump, s0)[0], g * jump, rtol=1e-5)
    assert np.abs(np.asarray(offset_step(fast, off, jump, s0)[0] - jump)).max() < 0.01 * 0.1
    # The tracker's noise (1 mm RMS, then doubled) on a constant offset, for 20 s each.
    rng = np.random.default_rng(0)
    step = jax.jit(offset_step)
    spread, offset, opened = s0, off, []
    for rms in (0.001, 0.002):
        for _ in range(400):
            d = jnp.asarray(np.concatenate([rms / np.sqrt(3) * rng.normal(size=3), np.zeros(3)]), jnp.float32)
            new, spread = step(fast, offset, d, spread)
            opened.append(not np.allclose(np.asarray(new), np.asarray(offset + g * (d - offset)), rtol=0, atol=1e-9))
            offset = new
        assert 1.2 * (rms / np.sqrt(3)) ** 2 < float(spread) < 5 * (rms / np.sqrt(3)) ** 2, (rms, float(spread))
    assert np.mean(opened[40:]) < 0.01, np.mean(opened[40:])  # after the first 2 s learning the noise
    # A step's jump shifts the spread by a few percent per tick only.
    assert float(step(fast, off, jump, spread)[1]) < 1.05 * float(spread)


def test_observer_follows_a_joint_its_model_misses(kaa):
    """A joint that swings faster and further than its response model (what the arm's
    coupled dynamics do to Kaa's joints in a step): the observer with a gain made for the
    sensor's noise lags it by degrees; with observer_fast_error_deg it follows within the
    noise's order, and a miss of a few sigma of the noise is inside the noise gate: the
    slow gain exactly."""
    from jaxsoft.control.mpc.controller import estimate_joints, rest_state
    from jaxsoft.control.mpc.model import observer_gain_for

    config = mpc_config(kaa)
    g = config.gains
    dt, n = config.dt, kaa.n_joints
    # The truth: the same response with 1.6x the natural frequency, half the damping.
    truth = ResponseModel(np.asarray(g.tau_s), 1.6 * np.asarray(g.omega_rad_s), 0.5 * np.asarray(g.zeta))
    A_t, B_t = discretize(truth, dt)
    u = np.full(n, np.deg2rad(40.0))
    rng = np.random.default_rng(0)
    worst = {}
    for fast in (0.0, 2.0):
        model = prediction_model(mpc_config(kaa, observer_fast_error_deg=fast).gains, dt)
        x_t, x = np.zeros((n, 3)), rest_state(jnp.zeros(n, jnp.float32))
        errs = []
        for k in range(30):
            x_t = np.einsum("jab,jb->ja", A_t, x_t) + B_t * u[:, None]
            q_meas = x_t[:, 1] + np.deg2rad(0.2) * rng.normal(size=n)
            x = estimate_joints(model, x, jnp.array(k > 0), jnp.asarray(u, jnp.float32), jnp.asarray(q_meas, jnp.float32))
            errs.append(np.abs(np.asarray(x[:, 1]) - x_t[:, 1]).max())
        worst[fast] = np.degrees(max(errs))
        if fast:
            # A miss of 3 sigma of the noise (the declared joint_noise_deg) is inside the gate: the slow gain exactly.
            sigma = jnp.sqrt(model.innovation_var)
            np.testing.assert_array_equal(observer_gain_for(model, 3.0 * sigma), model.L)
            assert 0.9 * np.deg2rad(g.joint_noise_deg) < float(sigma.min()) < 2.0 * np.deg2rad(g.joint_noise_deg)
            assert float(jnp.min(model.L_fast[:, 1] / model.L[:, 1])) > 5.0
    assert worst[0.0] > 10.0, worst
    assert worst[2.0] < 0.35 * worst[0.0], worst
