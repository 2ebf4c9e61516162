"""The pieces of the coordinated carry, each against an independent reference: the scene's
MuJoCo kinematics against jaxsoft's FK, the grippers' coupling against its closed form,
the trial draws against their sigmas, the timeline helpers, the fault checks, the
settings parser and the result's file round trip."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsoft.errors import ConfigError
from jaxsoft.geometry_np import orientation_error, so3_exp, so3_log

ROOT = Path(__file__).resolve().parents[1]
PLACEMENT = ROOT / "benchmarks" / "results" / "carry_placement_traj1.json"


def _robots():
    from jaxsoft.coordinated.api import arm_robots
    from jaxsoft.coordinated.settings import CarrySettings, load_carry_config

    task, _ = load_carry_config(ROOT / "configs" / "board_traj1.toml")
    return arm_robots(task, CarrySettings())[0]


@pytest.fixture(scope="module")
def scene():
    from jaxsoft.coordinated.api import load_placement
    from jaxsoft.coordinated.rig import sim_scene

    return sim_scene(load_placement(PLACEMENT), robots=_robots())


# ---------------------------------------------------------------- scene and truth

def test_scene_kinematics_match_fk_of_the_true_arms(scene):
    """MuJoCo's tip sites of the trial's true scene == jaxsoft.fk of the true arms at the true bases."""
    import mujoco

    from jaxsoft.kinematics import fk
    from jaxsoft.sim.scene import TRUTH_FIELDS, draw_truth, scene_model, truth_fields

    m, lay = scene_model(scene)
    truth = jax.tree_util.tree_map(np.asarray, draw_truth(scene, jax.random.key(3)))
    fields = truth_fields(scene, lay, truth, {k: np.asarray(getattr(m, k)) for k in TRUTH_FIELDS})
    for k, v in fields.items():
        getattr(m, k)[:] = np.asarray(v, float)
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    for i, a in enumerate(scene.arms):
        lo, hi = np.asarray(a.robot.q_min), np.asarray(a.robot.q_max)
        q = rng.uniform(0.8 * lo, 0.8 * hi)
        d.qpos[list(lay.qpos[i])] = q
        mujoco.mj_kinematics(m, d)
        T_ref = np.asarray(truth.T_w_a[i], float) @ np.asarray(fk(truth.robots[i], jnp.asarray(q, jnp.float32)), float)
        s = lay.tip_site[i]
        assert np.allclose(d.site_xpos[s], T_ref[:3, 3], atol=2e-5), a.name
        assert np.degrees(orientation_error(T_ref[:3, :3], d.site_xmat[s].reshape(3, 3))) < 5e-3
    # The soft arm's geometry differs from the nominal model; the rigid arm's does not.
    soft = [i for i, a in enumerate(scene.arms) if a.soft]
    rigid = [i for i, a in enumerate(scene.arms) if not a.soft]
    assert soft and rigid
    assert not np.allclose(truth.robots[soft[0]].T_prev_joint, scene.arms[soft[0]].robot.T_prev_joint)
    assert np.allclose(truth.robots[rigid[0]].T_prev_joint, scene.arms[rigid[0]].robot.T_prev_joint)


def test_base_and_tracker_offsets_have_their_rms(scene):
    from jaxsoft.sim.scene import draw_truth

    truths = [draw_truth(scene, k) for k in jax.random.split(jax.random.key(0), 300)]
    T_w_a = np.stack([np.asarray(t.T_w_a, float) for t in truths])  # (300, A, 4, 4)
    nominal = np.stack([a.T_w_a for a in scene.arms])
    dp = np.linalg.norm(T_w_a[..., :3, 3] - nominal[None, :, :3, 3], axis=-1)
    e = scene.errors
    assert np.sqrt(np.mean(dp**2)) == pytest.approx(e.base_pos_m, rel=0.1)
    dr = orientation_error(nominal[None, :, :3, :3], T_w_a[..., :3, :3])
    assert np.degrees(np.sqrt(np.mean(dr**2))) == pytest.approx(e.base_rot_deg, rel=0.1)
    bias = np.stack([np.asarray(t.bias, float) for t in truths])
    rms = np.sqrt(np.mean(np.sum(bias[..., :3, 3] ** 2, -1)))
    assert rms == pytest.approx(scene.tracker.bias_pos_m, rel=0.1)


def test_scene_equality_is_by_content(scene):
    from jaxsoft.coordinated.api import load_placement
    from jaxsoft.coordinated.rig import sim_scene
    from jaxsoft.sim.scene import Coupling

    again = sim_scene(load_placement(PLACEMENT), robots=_robots())
    assert again == scene and hash(again) == hash(scene)
    assert sim_scene(load_placement(PLACEMENT), robots=_robots(), coupling=Coupling(k_pos=1000.0)) != scene


# ---------------------------------------------------------------- the coupling

def _two_body_layout():
    from jaxsoft.sim.scene import SceneLayout

    # body 0 world, body 1 the arm's last body (tip site 0), body 2 the board (handle site 1)
    return SceneLayout(base_body=(0,), link_bodies=((1,),), joints=((0,),), qpos=((0,),), dof=((0,),),
                       actuators=((0,),), tip_site=(0,), tip_body=(1,), handle_site=(1,), board_body=2,
                       board_qpos=1, board_dof=1, board_site=2)


@pytest.mark.parametrize("backend", [np.asarray, jnp.asarray])
def test_coupling_wrench_closed_form(backend):
    from jaxsoft.sim.scene import Coupling, coupling_wrench

    c = Coupling(k_pos=3000.0, d_pos=40.0, k_rot=150.0, d_rot=2.0)
    lay = _two_body_layout()
    R_h = so3_exp(np.array([0.3, -0.2, 0.5]))
    r = np.array([0.02, -0.05, 0.03])
    R_e = so3_exp(r) @ R_h
    p_h = np.array([0.4, 0.1, 0.2])
    dp = np.array([0.004, -0.002, 0.003])
    p_e = p_h + dp
    site_xpos = np.stack([p_e, p_h, np.zeros(3)])
    site_xmat = np.stack([R_e.reshape(9), R_h.reshape(9), np.eye(3).reshape(9)])
    # The arm's body turns about its subtree centre c1 with w and moves with v there.
    w, v, c1 = np.array([0.1, 0.2, -0.3]), np.array([0.05, 0.0, -0.02]), np.array([0.3, 0.0, 0.1])
    cvel = np.zeros((3, 6))
    cvel[1] = np.concatenate([w, v])
    subtree_com = np.stack([np.zeros(3), c1, np.zeros(3)])
    rootid = np.array([0, 1, 2])
    wr = coupling_wrench(c, lay, rootid, *(backend(x) for x in (site_xpos, site_xmat, cvel, subtree_com)), 1.0)
    v_e = v + np.cross(w, p_e - c1)
    assert np.allclose(np.asarray(wr.force)[0], c.k_pos * dp + c.d_pos * v_e, atol=1e-4)
    assert np.allclose(np.asarray(wr.torque)[0], c.k_rot * r + c.d_rot * w, atol=1e-4)
    off = coupling_wrench(c, lay, rootid, *(backend(x) for x in (site_xpos, site_xmat, cvel, subtree_com)), 0.0)
    assert np.allclose(np.asarray(off.force), 0.0) and np.allclose(np.asarray(off.torque), 0.0)


def test_applied_forces_are_equal_and_opposite():
    """Net force zero; net moment about the origin (p_h - p_e) x F (the two points differ)."""
    from jaxsoft.sim.scene import Wrench, applied_forces

    lay = _two_body_layout()
    rng = np.random.default_rng(1)
    F, tau = rng.normal(size=(1, 3)), rng.normal(size=(1, 3))
    site_xpos = rng.normal(size=(3, 3))
    xipos = rng.normal(size=(3, 3))
    x = applied_forces(lay, Wrench(F, tau), site_xpos, xipos, 3)
    assert np.allclose(x[0], 0.0)
    assert np.allclose(x[:, :3].sum(0), 0.0)
    moment = sum(x[b, 3:] + np.cross(xipos[b], x[b, :3]) for b in (1, 2))
    assert np.allclose(moment, np.cross(site_xpos[1] - site_xpos[0], F[0]))
    # The board (body 2) gets F, at its handle.
    assert np.allclose(x[2, :3], F[0]) and np.allclose(x[2, 3:], tau[0] + np.cross(site_xpos[1] - xipos[2], F[0]))


# ---------------------------------------------------------------- timeline

def test_time_laws():
    from jaxsoft.coordinated.plan import time_law

    u = np.linspace(0, 1, 2001)
    for law in ("linear", "minjerk"):
        s = time_law(u, law)
        assert s[0] == 0 and s[-1] == 1 and np.all(np.diff(s) >= 0)
    s = time_law(u, "minjerk")
    v = np.gradient(s, u)
    assert abs(v[0]) < 1e-5 and abs(v[-1]) < 1e-5 and v.max() == pytest.approx(1.875, abs=1e-3)  # 15/8
    assert time_law(np.array([-1.0, 2.0]), "minjerk").tolist() == [0.0, 1.0]


def test_interpolate_poses_hits_the_poses_and_halves_rotations():
    from jaxsoft.coordinated.plan import interpolate_poses

    T = np.tile(np.eye(4), (3, 1, 1))
    T[1, :3, :3] = so3_exp(np.array([0.0, 0.0, 0.8]))
    T[2, :3, :3] = so3_exp(np.array([0.0, 0.0, 1.2]))
    T[:, :3, 3] = [[0, 0, 0], [1, 0, 0], [1, 2, 0]]
    out = interpolate_poses(T, np.array([0.0, 0.25, 0.5, 0.75, 1.0]))
    assert np.allclose(out[[0, 2, 4]], T)
    assert np.allclose(out[1, :3, 3], [0.5, 0, 0]) and np.allclose(so3_log(out[1, :3, :3]), [0, 0, 0.4])
    assert np.allclose(out[3, :3, 3], [1, 1, 0]) and np.allclose(so3_log(out[3, :3, :3]), [0, 0, 1.0])


def test_timeline_phases():
    from jaxsoft.coordinated.plan import PHASES, timeline
    from jaxsoft.coordinated.settings import CarrySettings

    st = CarrySettings(duration_s=2.0, move_s=1.0, settle_s=0.5, attached_s=0.5, hold_s=0.5, rate_hz=10.0)
    t, phase, s = timeline(st)
    assert len(t) == 46 and t[-1] == pytest.approx(4.5)
    names = [PHASES[p] for p in phase]
    assert names[:10] == ["move"] * 10 and names[10:15] == ["settle"] * 5 and names[15:20] == ["attach"] * 5
    assert names[20:40] == ["stream"] * 20 and names[40:] == ["hold"] * 6
    assert np.all(s[:21] == 0) and np.all(s[40:] == 1) and np.all(np.diff(s) >= 0)


# ---------------------------------------------------------------- faults

def test_fault_checks_and_blame():
    from jaxsoft.coordinated import faults
    from jaxsoft.coordinated.settings import FaultLimits

    lim = FaultLimits()
    names = ("soft", "rigid")
    T_o_e = [np.eye(4), np.eye(4)]
    T_o_e[0][1, 3], T_o_e[1][1, 3] = -0.5, 0.5
    D = np.eye(4)
    good = dict(T_w_o_des=D, T_w_o_meas=D, T_w_e_meas=[D @ T_o_e[0], D @ T_o_e[1]],
                T_w_e_des=[D @ T_o_e[0], D @ T_o_e[1]], T_o_e=T_o_e, q=[np.zeros(6), np.zeros(7)],
                q_cmd=[np.zeros(6), np.zeros(7)], internal_force=5.0)
    assert faults.check(lim, names, **good) == ()
    # The soft arm drops 30 cm: its tip is off its target and off the board's tracker.
    bad = dict(good)
    tip = good["T_w_e_meas"][0].copy()
    tip[2, 3] -= 0.3
    bad["T_w_e_meas"] = [tip, good["T_w_e_meas"][1]]
    sig = faults.check(lim, names, **bad)
    assert {s.signal for s in sig} == {"tip_pos_m", "disagreement_pos_m"} and all(s.arm == "soft" for s in sig)
    assert faults.blame(sig, names, bad["T_w_e_meas"], bad["T_w_e_des"], lim) == "soft"
    # The soft arm sags (its joints off their command): the board turns in the rigid arm's
    # grip, whose disagreement is the larger signal, but the arm not following is blamed.
    sag = dict(good, q=[np.full(6, np.radians(lim.joint_deg * 1.1)), np.zeros(7)])
    turned = np.eye(4)
    turned[:3, :3] = so3_exp(np.array([np.radians(lim.disagreement_rot_deg * 2), 0.0, 0.0]))
    sag["T_w_e_meas"] = [good["T_w_e_meas"][0], good["T_w_e_meas"][1] @ turned]
    sig = faults.check(lim, names, **sag)
    assert {(s.arm, s.signal) for s in sig} == {("soft", "joint_deg"), ("rigid", "disagreement_rot_deg")}
    assert faults.blame(sig, names, sag["T_w_e_meas"], sag["T_w_e_des"], lim) == "soft"
    # A disagreement alone (the soft arm stuck: its tip left its target, not yet over the
    # limit): blamed on the arm furthest off its target, not on the gripper it shows in.
    only = tuple(s for s in sig if s.arm == "rigid")
    stuck = good["T_w_e_meas"][0].copy()
    stuck[0, 3] -= 0.5 * lim.tip_pos_m
    assert faults.blame(only, names, [stuck, sag["T_w_e_meas"][1]], sag["T_w_e_des"], lim) == "soft"
    rigid_off = sag["T_w_e_meas"][1].copy()
    rigid_off[0, 3] += 0.5 * lim.tip_pos_m
    assert faults.blame(only, names, [good["T_w_e_meas"][0], rigid_off], sag["T_w_e_des"], lim) == "rigid"
    # The object alone is off (its tracker): blamed on the arm furthest off its target.
    obj = dict(good, T_w_o_meas=np.eye(4), internal_force=100.0)
    obj["T_w_o_meas"][0, 3] = 0.2
    sig = faults.check(FaultLimits(disagreement_pos_m=None), names, **obj)
    assert {s.signal for s in sig} == {"object_pos_m", "internal_force_n"}
    tip = good["T_w_e_meas"][1].copy()
    tip[0, 3] += 0.05
    assert faults.blame(sig, names, [good["T_w_e_meas"][0], tip], good["T_w_e_des"], lim) == "rigid"
    assert "object_pos_m 0.2 m > 0.15 m" in sig[0].text()


# ---------------------------------------------------------------- settings

def test_carry_config_table(tmp_path):
    from jaxsoft.coordinated.settings import load_carry_config

    base = (ROOT / "configs" / "board_traj1.toml").read_text()
    p = tmp_path / "c.toml"
    p.write_text(base + '\n[carry]\nduration_s = 10\nrate_hz = 25.0\n[carry.controllers]\nkaa = "joint"\n'
                        '[carry.limits]\nobject_pos_m = 0.1\n')
    task, st = load_carry_config(p)
    assert task.name == "board_traj1" and st.duration_s == 10.0 and st.rate_hz == 25.0
    assert st.controller_for("kaa", True) == "joint" and st.controller_for("baxter", False) == "joint"
    assert st.limits.object_pos_m == 0.1 and st.limits.tip_pos_m == 0.2


@pytest.mark.parametrize("table, field", [
    ("duraton_s = 3", "carry.duraton_s"),
    ("duration_s = -3", "carry.duration_s"),
    ("time_law = 'cubic'", "carry.time_law"),
    ("plan_poses = 1.5", "carry.plan_poses"),
    ("[carry.limits]\nobject_pos = 0.1", "carry.limits.object_pos"),
    ("[carry.limits]\nobject_pos_m = -1", "carry.limits.object_pos_m"),
    ("[carry.controllers]\nnobody = 'joint'", "carry.controllers.nobody"),
])
def test_carry_config_errors_name_the_field(tmp_path, table, field):
    from jaxsoft.coordinated.settings import load_carry_config

    p = tmp_path / "c.toml"
    p.write_text((ROOT / "configs" / "board_traj1.toml").read_text() + "\n[carry]\n" + table + "\n")
    with pytest.raises(ConfigError) as err:
        load_carry_config(p)
    assert f"field '{field}'" in str(err.value) and str(p) in str(err.value)


def test_limit_margin_shrinks_only_soft_arms():
    from jaxsoft.coordinated.api import with_limit_margin
    from jaxsoft.coordinated.settings import load_carry_config

    task, _ = load_carry_config(ROOT / "configs" / "board_traj1.toml")
    m = with_limit_margin(task, 5.0)
    kaa, kaa_m = task.arms[0].load_robot(), m.arms[0].load_robot()
    assert np.allclose(np.degrees(np.asarray(kaa_m.q_max) - np.asarray(kaa.q_max)), -5.0)
    assert np.allclose(np.degrees(np.asarray(kaa_m.q_min) - np.asarray(kaa.q_min)), 5.0)
    assert np.allclose(np.asarray(m.arms[1].load_robot().q_max), np.asarray(task.arms[1].load_robot().q_max))
    assert with_limit_margin(task, 0.0) is task
    with pytest.raises(ConfigError, match="leaves no joint range for 'kaa'"):
        with_limit_margin(task, 40.0)


# ---------------------------------------------------------------- result file

def test_result_round_trip(tmp_path):
    from jaxsoft.coordinated.faults import Fault, FaultSignal
    from jaxsoft.coordinated.result import ArmRecord, CarryResult, read_carry, write_carry

    rng = np.random.default_rng(0)
    K = 7

    def poses():
        T = np.tile(np.eye(4), (K, 1, 1))
        T[:, :3, :3] = so3_exp(rng.normal(size=(K, 3)) * 0.3)
        T[:, :3, 3] = rng.normal(size=(K, 3))
        return T

    arm = ArmRecord("a", "kaa", "hybrid", np.eye(4), np.eye(4), {"follows": True}, rng.normal(size=(K, 6)),
                    rng.normal(size=(K, 6)), poses(), None, np.arange(K, dtype=float), rng.normal(size=(K, 3)),
                    rng.normal(size=(K, 3)), 12.5, 0.7, 30.0)
    fault = Fault(5, 2.5, "a", (FaultSignal("tip_pos_m", "a", 0.3, 0.2),), {"a": 1e-5})
    r = CarryResult("t", "sim", 3, {"duration_s": 1.0, "rate_hz": 2.0}, {}, "p.json", ("w",), (arm,),
                    np.arange(K) * 0.5, np.array([0, 1, 2, 3, 3, 4, 4]), np.linspace(0, 1, K), poses(), poses(), None,
                    rng.uniform(size=K), np.full(K, 1e-4), fault, {"run_s": 1.0})
    back = read_carry(write_carry(r, tmp_path))
    assert back.summary() == r.summary()
    assert np.allclose(back.object_desired, r.object_desired, atol=1e-6)
    assert np.allclose(back.arms[0].q, r.arms[0].q, atol=1e-6) and back.arms[0].tip_true is None
    assert back.fault == r.fault and back.metrics()["fault"]["arm"] == "a"
    (tmp_path / "carry.json").write_text('{"task": "x"}')
    with pytest.raises(Exception, match="not a carry result, missing keys"):
        read_carry(tmp_path)
