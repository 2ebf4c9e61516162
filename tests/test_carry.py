"""The coordinated carry end to end (thesis Sec. 5.3), in simulation: a short trajectory
ends within tolerance, all arms' commands go out on one clock, a fault in one arm stops
every arm, and the command line runs it. One plan (joint paths of Kaa and Baxter along
trajectory 1 from the committed placement) serves every test; each test draws its own
simulated trial."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from jaxsoft.geometry_np import orientation_error

ROOT = Path(__file__).resolve().parents[1]
PLACEMENT = ROOT / "benchmarks" / "results" / "carry_placement_traj1.json"
CONFIG = ROOT / "configs" / "board_traj1.toml"
SHORT = dict(duration_s=2.0, move_s=1.0, settle_s=1.0, attached_s=0.5, hold_s=0.3, plan_poses=9)


@pytest.fixture(scope="module")
def setup():
    from jaxsoft.coordinated.api import arm_robots, controllers_for, load_placement, warm_up
    from jaxsoft.coordinated.plan import plan_carry
    from jaxsoft.coordinated.rig import home_configuration, sim_dq_max, sim_scene
    from jaxsoft.coordinated.settings import CarrySettings, load_carry_config

    task, _ = load_carry_config(CONFIG)
    placement = load_placement(PLACEMENT)
    settings = CarrySettings(**SHORT)
    real, planned = arm_robots(task, settings)  # Kaa planned 5 deg inside its limits
    scene = sim_scene(placement, robots=real)
    q_home = {a.name: home_configuration(a.robot) for a in scene.arms}
    plan = plan_carry(placement, settings, q_home, robots=planned, dq_max=sim_dq_max(scene))
    controllers = controllers_for(placement, settings, robots=real)
    warm_up(controllers, plan)
    return placement, settings, scene, plan, controllers


def _run(setup, seed, faults=()):
    from jaxsoft.coordinated.api import make_result
    from jaxsoft.coordinated.rig import make_sim_rig
    from jaxsoft.coordinated.runner import run_carry

    placement, settings, scene, plan, controllers = setup
    rig = make_sim_rig(scene, seed=seed, faults=faults)
    log = run_carry(plan, rig, controllers)
    result = make_result("board_traj1", "sim", seed, settings, {}, str(PLACEMENT), plan, log, controllers,
                         {"run_s": log.run_s})
    return rig, result


@pytest.fixture(scope="module")
def servo_run(setup):
    """Trial 11 with the default controllers (Kaa servoing, Baxter on its joint path)."""
    return _run(setup, seed=11)


def test_short_carry_ends_within_tolerance_on_one_clock(setup, servo_run):
    placement, settings, scene, plan, _ = setup
    rig, result = servo_run
    assert result.fault is None
    m = result.metrics()
    assert m["completed"]
    # The board ends where the task's last object pose is (the placement file, not the plan).
    T_end, T_goal = result.object_true[-1], placement.object_poses[-1]
    assert np.linalg.norm(T_end[:3, 3] - T_goal[:3, 3]) < 0.02
    assert np.degrees(orientation_error(T_goal[:3, :3], T_end[:3, :3])) < 2.0
    assert m["stream_max_pos_m"] < 0.03 and m["stream_max_rot_deg"] < 3.0
    # It was carried: the grippers pushed on it, both of them.
    assert all(v is not None and v > 0.5 for v in m["peak_force_n"].values())
    # One clock: every arm's command of every tick applied at the same simulation tick.
    ticks = {n: [tick for _, tick in rig.applied[n]] for n in plan.names}
    n_ticks = (plan.n_periods - 1) * 15
    assert all(len(v) == n_ticks for v in ticks.values())
    first, *others = ticks.values()
    assert all(v == first for v in others) and first == list(range(n_ticks))
    stamps = {n: [s for s, _ in rig.applied[n]] for n in plan.names}
    spread = np.ptp(np.array(list(stamps.values())), axis=0)
    assert spread.max() < 1.0 / 300.0  # within one control tick of the arms
    # Issued back to back: the commands of a tick leave within microseconds. (A loaded
    # machine deschedules the process now and then: its 95th percentile reached 4 ms with the
    # other test worker busy, so the median.)
    assert np.median(result.send_spread_s) < 1e-3 and m["send_spread_max_s"] < 1.0


def test_the_grippers_carry_the_board_weight(setup):
    """At rest after the attach, the grippers' forces on the board sum to its weight and
    their moments about its centre to zero (Newton, independent of the coupling's model)."""
    from jaxsoft.coordinated.rig import home_configuration, make_sim_rig
    from jaxsoft.kinematics import GRAVITY

    placement, settings, scene, plan, _ = setup
    sim = make_sim_rig(scene, seed=0, exact=True).sim
    q = {a.name: home_configuration(a.robot) for a in scene.arms}
    for _ in range(150):
        sim.tick(q)
    sim.attach()
    for _ in range(900):
        sim.tick(q)
    force, torque = sim.wrench
    assert np.allclose(force.sum(0), [0.0, 0.0, scene.board.mass_kg * GRAVITY], atol=0.05 * GRAVITY)
    handles = [sim.data.site_xpos[s] for s in sim.layout.handle_site]
    com = sim.data.xipos[sim.layout.board_body]
    moment = sum(torque[i] + np.cross(handles[i] - com, force[i]) for i in range(len(handles)))
    assert np.linalg.norm(moment) < 0.05
    assert all(np.linalg.norm(force[i]) > 1.0 for i in range(len(handles)))  # both arms hold it


def test_fault_in_one_arm_stops_every_arm(setup):
    from jaxsoft.sim.multi_arm import Fault

    placement, settings, scene, plan, _ = setup
    t_fault = float(plan.t[plan.k_stream]) + 0.3
    rig, result = _run(setup, seed=12, faults=(Fault("kaa", t_fault, "limp"),))
    f = result.fault
    assert f is not None and f.arm == "kaa", result.summary()
    assert t_fault <= f.t <= t_fault + 1.0
    assert f.signals and all(s.value > s.limit for s in f.signals)
    # Every arm was stopped at the detection, before any further command.
    assert all(arm.stopped for arm in rig.scene_arms.values())
    last = {n: rig.applied[n][-1][1] for n in plan.names}
    assert len(set(last.values())) == 1
    assert list(last.values())[0] == f.k * 15 - 1
    assert max(f.stop_s.values()) < settings.dt
    # The record ends there and says so.
    assert len(result.t) == f.k + 1 and not result.metrics()["completed"]


def test_open_loop_is_worse_than_the_servo_on_the_same_trial(setup, servo_run):
    """The baseline (Kaa on its joint path alone) on the trial of the first test."""
    from jaxsoft.coordinated.api import make_result
    from jaxsoft.coordinated.control import make_controller
    from jaxsoft.coordinated.rig import make_sim_rig
    from jaxsoft.coordinated.runner import run_carry

    placement, settings, scene, plan, controllers = setup
    open_loop = {n: make_controller("joint", c.robot) for n, c in controllers.items()}
    log = run_carry(plan, make_sim_rig(scene, seed=11), open_loop)
    r_open = make_result("board_traj1", "sim", 11, settings, {}, "", plan, log, open_loop, {})
    _, r_servo = servo_run
    e_open, e_servo = r_open.object_errors()[0], r_servo.object_errors()[0]
    hold = r_servo.mask("hold")
    assert e_servo[hold].mean() < 0.5 * e_open[hold].mean()


def test_through_two_agents_as_in_process(setup, servo_run):
    """The same trial with each arm behind a network agent (the bridge's UDP protocol, HMAC,
    safety limits) gives the in-process carry within noise."""
    from jaxsoft.coordinated.api import local_agents, make_result
    from jaxsoft.coordinated.rig import make_sim_rig
    from jaxsoft.coordinated.runner import run_carry

    placement, settings, scene, plan, controllers = setup
    rig = make_sim_rig(scene, seed=11)
    with local_agents(rig) as remote:
        assert all(type(a).__name__ == "AgentClient" for a in remote.arms.values())
        log = run_carry(plan, remote, controllers)
    r_net = make_result("board_traj1", "agents", 11, settings, {}, "", plan, log, controllers, {})
    _, r_local = servo_run
    assert r_net.fault is None and len(r_net.t) == len(r_local.t)
    (p_net, a_net), (p_loc, a_loc) = r_net.object_errors(), r_local.object_errors()
    assert np.abs(p_net - p_loc).max() < 1e-3 and np.abs(a_net - a_loc).max() < 0.1
    # Every command of every tick reached the scene, each arm's at the same tick.
    ticks = [[tick for _, tick in rig.applied[n]] for n in plan.names]
    assert ticks[0] == ticks[1] == list(range((plan.n_periods - 1) * 15))


def test_cli_carry_writes_result_and_plot(setup, tmp_path, capsys):
    from jaxsoft.cli.main import main
    from jaxsoft.coordinated.result import read_carry

    cfg = tmp_path / "short.toml"
    carry = "\n".join(f"{k} = {v!r}" if not isinstance(v, float) else f"{k} = {v}" for k, v in SHORT.items())
    cfg.write_text(CONFIG.read_text() + "\n[carry]\n" + carry + "\n")
    out = tmp_path / "out"
    rc = main(["carry", str(cfg), "--placement", str(PLACEMENT), "--out", str(out), "--seed", "3", "--quiet"])
    assert rc == 0
    text = capsys.readouterr().out
    assert "object error (true) during the trajectory" in text
    result = read_carry(out)
    assert result.fault is None and (out / "carry.png").stat().st_size > 1000
    d = json.loads((out / "carry.json").read_text())
    assert d["settings"]["controllers"] == {"kaa": "hybrid", "baxter": "joint"}


@pytest.mark.parametrize("argv, words", [
    (["--fault", "kaa"], "--fault 'kaa': expected ARM:T_S"),
    (["--fault", "baxter:1"], "rigid arm"),
    (["--controller", "nobody=joint"], "--controller 'nobody=joint'"),
    (["--controller", "kaa=warp"], "unknown controller 'warp'"),
    (["--duration", "-3"], "--duration"),
    (["--out", str(CONFIG)], "exists and is not a folder"),  # checked before the carry runs
])
def test_cli_bad_input_is_one_line(argv, words, capsys):
    from jaxsoft.cli.main import main

    rc = main(["carry", str(CONFIG), "--placement", str(PLACEMENT), "--quiet", "--no-plots"] + argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and words in err[0], err


def test_the_mpc_in_the_carry_gets_the_joint_path_window():
    """The carry's `servo` controller hands a law that plans along a joint path (the MPC)
    the planned path at this period and the next horizon periods (path_window): a moving
    path moves the MPC's plan, and the tick ends with the path held at its last row; the
    hybrid controller uses the path's present point only."""
    import jax.numpy as jnp

    import jaxsoft
    from jaxsoft.control.gains import load_servo_config
    from jaxsoft.coordinated.control import hybrid_controller, path_window, servo_controller

    assert path_window(5, 3).tolist() == [[0, 1, 2, 3], [1, 2, 3, 4], [2, 3, 4, 4], [3, 4, 4, 4], [4, 4, 4, 4]]
    kaa = jaxsoft.load_robot("kaa")
    mpc = servo_controller(kaa, load_servo_config(kaa, "mpc"))
    H = mpc.horizon
    q0 = jnp.zeros(kaa.n_joints, jnp.float32)
    path = q0 + 0.01 * jnp.arange(1 + H, dtype=jnp.float32)[:, None]  # a ramp on every joint
    T = jaxsoft.fk(kaa, q0)
    state = mpc.init(mpc.params, q0)
    new = mpc.update(mpc.params, state, T, jnp.stack([T] * H), T, q0, path)
    held = mpc.update(mpc.params, state, T, jnp.stack([T] * H), T, q0, jnp.broadcast_to(q0, path.shape))
    N1 = new.servo.law.path.shape[0]  # the MPC's N + 1 rows: the window cut or padded to them
    last = np.asarray(path[min(N1, H + 1) - 1])
    np.testing.assert_allclose(np.asarray(new.servo.law.path), np.broadcast_to(last, (N1, kaa.n_joints)))
    assert np.abs(np.asarray(new.servo.law.plan) - np.asarray(held.servo.law.plan)).max() > 1e-3  # the path moved the plan
    dls = hybrid_controller(kaa, load_servo_config(kaa, "dls"))
    s = dls.init(dls.params, q0)
    one = dls.update(dls.params, s, T, jnp.stack([T] * dls.horizon), T, q0, path[:1 + dls.horizon])
    np.testing.assert_allclose(np.asarray(dls.command(dls.params, one, path[0])),
                               np.asarray(one.servo.q_cmd), atol=1e-6)  # offset taken about the present point
