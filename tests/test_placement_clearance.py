"""Collisions in the IK check and in verification (jaxsoft.placement.clearance): two Kaas
side by side on parallel copies of one path, 0.16 m apart, touch (their 0.1 m links);
without the collision check the IK check keeps them there, with it the second arm is
moved until its path is clear of the first's. Both checked independently: the capsules'
distances by brute-force point sampling of their segments along the planned paths."""

from __future__ import annotations

import json
import math

import jax
import numpy as np
import pytest

from jaxsoft.collision import Boxes, CollisionSettings, Obstacle, arm_capsules, posed_capsules
from jaxsoft.kinematics import fk
from jaxsoft.placement.clearance import ClearanceCheck
from jaxsoft.placement.config import task_from_dict
from jaxsoft.placement.ik_check import SearchSettings, check_ik
from jaxsoft.placement.objective import make_objective
from jaxsoft.errors import ConfigError
from jaxsoft.placement.result import IKCheck
from jaxsoft.tracking import ArmTracking

from placement_stubs import XY_SPEC as GA_SPEC, bin_centres_xy, free_xy, per_bin, uniform_objective

K = 12  # as tests/test_placement_ik_check.py: one compiled planner (8 paths of 12 poses)
D = 0.16  # the arms' distance [m]: below their first links' radii (0.1 + 0.1)


def _pair_task(kaa):
    """Arm a fixed at the origin; arm b free, its grasp D along world y from a's: from
    (0, D) it tracks the same joint path as a (the object path keeps its orientation)."""
    F0 = np.asarray(fk(kaa, np.array([0.1, 0.5, -0.2, -0.6, 0.2, 0.3], np.float32)), float)
    T_w_o = np.repeat(F0[None], K, 0)
    T_w_o[:, 2, 3] += np.linspace(0.0, 0.1, K)
    G = np.eye(4)
    G[:3, 3] = F0[:3, :3].T @ np.array([0.0, D, 0.0])
    arms = [{"name": "a", "robot": "kaa", "limits": "sim", "grasp": {"xyz": [0.0, 0.0, 0.0]},
             "base": {"x": 0.0, "y": 0.0, "z": 0.0}},
            {"name": "b", "robot": "kaa", "limits": "sim", "grasp": {"matrix": G.tolist()},
             "base": {"x": [-1.5, 1.5], "y": [-1.5, 1.5], "z": 0.0}}]
    task = task_from_dict({"name": "pair", "object_mass_kg": 0.0, "optimizer": {"perturb_m": 0.2},
                           "poses": {"kind": "list", "poses": [{"matrix": T.tolist()} for T in T_w_o]}, "arms": arms})
    return task, uniform_objective(task)


def sampled_capsule_distance(a1, b1, r1, a2, b2, r2, n=161):
    """Brute force: the smallest distance between n points along each segment, minus the radii."""
    t = np.linspace(0.0, 1.0, n)[:, None]
    p = a1 + t * (b1 - a1)
    q = a2 + t * (b2 - a2)
    return float(np.sqrt(((p[:, None] - q[None]) ** 2).sum(-1)).min()) - r1 - r2


def sampled_arm_clearance(kaa, checks) -> float:
    """The smallest clearance between the two arms over the path, by point sampling."""
    caps = arm_capsules(kaa, "kaa")
    posed = [posed_capsules(caps, kaa, np.asarray(c.T_w_a_after, np.float32), np.asarray(c.q, np.float32))
             for c in checks]
    r = np.asarray(caps.radius)
    out = math.inf
    for k in range(K):
        for i in range(caps.n):
            for j in range(caps.n):
                out = min(out, sampled_capsule_distance(np.asarray(posed[0].a[k, i]), np.asarray(posed[0].b[k, i]),
                                                        r[i], np.asarray(posed[1].a[k, j]),
                                                        np.asarray(posed[1].b[k, j]), r[j]))
    return out


@pytest.mark.slow  # the planner compile
def test_ik_check_moves_an_arm_off_the_other_arms_path(kaa):
    task, obj = _pair_task(kaa)
    x = np.array([0.0, D])  # the GA's design: both follow, side by side
    kw = dict(key=jax.random.key(0), search=SearchSettings(n_sampled=256, path_checked=8), n_starts=8)
    box = (np.array([-1.5, -1.5]), np.array([1.5, 1.5]), np.array([0.2, 0.2]))

    free = check_ik(task, obj, x, *box, collisions=False, **kw)
    assert free.follows and not free.moved and free.clearance is None
    touching = sampled_arm_clearance(kaa, free.arms)
    assert touching < -0.03  # the first links overlap by ~4-5 cm

    ok = check_ik(task, obj, x, *box, **kw)
    a, b = ok.arms
    assert a.before.follows and not a.moved  # the first arm keeps its path
    assert dict(b.before.failed) == {"clearance to 'a'": tuple(range(K))}  # reached everywhere, but in contact
    assert ok.follows and b.moved and b.after.follows, ok.summary()
    pair = ok.clearance.arm_pairs[0]
    assert (pair.a, pair.b) == ("a", "b") and pair.clearance_m >= 0.0 and not ok.clearance.collides
    sampled = sampled_arm_clearance(kaa, ok.arms)
    assert sampled >= 0.0
    assert pair.clearance_m == pytest.approx(sampled, abs=2e-3)  # sampling 161 points: within a few mm
    assert "smallest clearance along the paths" in ok.summary() and "a - b:" in ok.summary()
    back = IKCheck.from_dict(json.loads(json.dumps(ok.to_dict())))
    assert back.clearance == ok.clearance and back.summary() == ok.summary()


def _shelf_check(kaa):
    """_pair_task's task and the clearance check of its two arms beside a 0.3 m shelf box
    and a floor."""
    task, _ = _pair_task(kaa)
    shelf = Obstacle("box", "shelf", tuple(map(tuple, np.eye(4).tolist())), (0.3, 0.3, 0.3))
    col = CollisionSettings((shelf, Obstacle("floor", "floor", z_m=-0.5)), tuple(map(tuple, np.eye(4).tolist())),
                            (0.1, 0.1, 0.1), margin_m=0.01)
    return task, ClearanceCheck.of_arms(task.arms, task.object_poses, col)


def test_clearance_of_candidates_batched_matches_one_at_a_time(kaa):
    """The IK check asks for the clearance of C candidate bases in one call (padded to a
    bucket of 16, 32, ...): each row equals the same base's clearance asked alone (an
    unbatched path (K, n) from one base)."""
    _, chk = _shelf_check(kaa)
    rng = np.random.default_rng(1)
    crits = chk.criteria(1, {0: (np.eye(4), rng.uniform(-1, 1, (K, 6)))})
    for C in (3, 20):  # within one bucket, and across two
        T = np.repeat(np.eye(4)[None], C, 0)
        T[:, :2, 3] = rng.uniform(-0.6, 0.6, (C, 2))
        q = rng.uniform(-1, 1, (C, K, 6))
        for c in crits:
            both = c.clearance(kaa, q, T)
            assert both.shape == (C, K)
            alone = np.stack([c.clearance(kaa, q[i], T[i]) for i in range(C)])
            # float32 of another program where the bucket differs (C = 20 against 1): an ulp
            np.testing.assert_allclose(both, alone, rtol=0, atol=1e-6)
            assert np.isfinite(both).all()


def test_clearance_criteria_match_the_summary_and_restrict_to_poses(kaa):
    """Each criterion's clearance per pose equals the summary's minimum; on_poses picks poses."""
    task, chk = _shelf_check(kaa)
    rng = np.random.default_rng(0)
    q = [rng.uniform(-1, 1, (K, 6)), rng.uniform(-1, 1, (K, 6))]
    T = np.stack([np.eye(4), np.eye(4)])
    T[1, 1, 3] = 0.5
    s = chk.summary(T, q)
    crit = {c.name: c for c in chk.criteria(1, {0: (T[0], q[0])})}
    assert set(crit) == {"clearance to 'a'", "clearance to the object", "clearance to the scene"}
    # Batched over candidate bases (C, 4, 4) as the IK check calls it (one compile per kind).
    Tc = np.repeat(T[1][None], 3, 0)
    t = ArmTracking("kaa", *(np.repeat(v[None], 3, 0) for v in
                             (q[1], np.ones(K, bool), np.ones(K, bool), np.zeros(K), np.zeros(K), np.zeros(K),
                              np.ones(K), np.zeros((K, 3)), np.zeros((K, 3)))))
    d = {n: c.clearance(kaa, t.q, Tc) for n, c in crit.items()}
    assert d["clearance to 'a'"][1].min() == pytest.approx(s.arm_pairs[0].clearance_m, abs=1e-6)
    assert d["clearance to the object"][1].min() == pytest.approx(s.arm_object[1].clearance_m, abs=1e-6)
    assert d["clearance to the scene"][1].min() == pytest.approx(s.arm_scene[1].clearance_m, abs=1e-6)
    for n, c in crit.items():
        np.testing.assert_array_equal(c.passes(kaa, t, Tc), d[n] >= 0.01)
        if n != "clearance to the scene":  # the scene is the same at every pose: on_poses is itself
            sub = c.on_poses(np.array([2, 5, 7]))
            np.testing.assert_allclose(sub.clearance(kaa, t.q[:, [2, 5, 7]], Tc), d[n][:, [2, 5, 7]], atol=1e-6)
    assert crit["clearance to the scene"].on_poses(np.array([2])) is crit["clearance to the scene"]
    assert isinstance(crit["clearance to the object"].target, Boxes)
    # One arm and no obstacles: nothing to check.
    assert ClearanceCheck.of_arms(task.arms[:1], task.object_poses, CollisionSettings()) is None


@pytest.mark.slow  # the planner compile
def test_verify_reports_contact_and_clearances(tmp_path, kaa):
    """verify on the touching pair: both arms fail at every pose by contact with the other,
    the report's clearance is the point-sampled one; from (0.3, -0.2) the second is clear."""
    from jaxsoft.placement.result import PlacementResult, write_result
    from jaxsoft.verify import VerifyReport, verify_dir

    task, _ = _pair_task(kaa)
    A = task.n_arms
    for xy, touching in (((0.0, D), True), ((0.3, -0.2), False)):
        base_vars = np.array([[0.0] * 6, [*xy, 0.0, 0.0, 0.0, 0.0]])
        res = PlacementResult(task=task, best_x=np.array(xy), score=1.0, base_vars=base_vars,
                              status=np.zeros((K, A), np.int8), values=np.full((K, A), 0.5), max_history=np.zeros(1),
                              mean_history=np.zeros(1), ever_reached=np.ones((K, A), bool), n_evaluated=1,
                              population=1, timings={"tables_s": 0.0, "fold_s": 0.0, "compile_s": 0.0,
                                                     "optimize_s": 0.0}, w_scale=[1.0] * A, weight_per_arm_n=0.0)
        out = tmp_path / f"b{int(touching)}"
        write_result(res, out)
        rep = verify_dir(out, plots=False, n_starts=8)
        pair = rep.clearance.arm_pairs[0]
        T = np.stack([np.eye(4), np.eye(4)])
        T[1, :2, 3] = xy
        checks = [type("C", (), {"T_w_a_after": T[i], "q": a.tracking.q}) for i, a in enumerate(rep.arms)]
        assert pair.clearance_m == pytest.approx(sampled_arm_clearance(kaa, checks), abs=2e-3)
        back = VerifyReport.from_dict(json.loads((out / "verify.json").read_text()))
        assert back.clearance == rep.clearance and back.summary() == rep.summary()
        if touching:
            assert pair.clearance_m < -0.03 and not rep.follows and rep.all_reached
            assert dict(rep.arms[1].check.failed) == {"clearance to 'a'": tuple(range(K))}
            assert dict(rep.arms[0].check.failed) == {"clearance to 'b'": tuple(range(K))}
            assert "CONTACT" in rep.summary()
        else:
            assert pair.clearance_m > 0.0 and rep.follows and "CONTACT" not in rep.summary()


# ------------------------------------------------------------ the GA's clearance term


def _bump_config() -> dict:
    """Two Kaas with free x, y bases and the same grasp, three object poses, and the
    clearance term (weight 1000), in config form: the task of :func:`_bump_objective`
    (also benchmarks/placement_beyond.py's)."""
    arms = [{"name": n, "robot": "kaa", "limits": "sim", "grasp": {"xyz": [0.0, 0.0, 0.0]},
             "base": {"x": [-1.0, 1.0], "y": [-1.0, 1.0], "z": 0.0}} for n in ("a", "b")]
    poses = [{"xyz": [0.1 * k, 0.05 * k, 0.0]} for k in range(3)]
    return {"name": "bump", "object_mass_kg": 0.0, "poses": {"kind": "list", "poses": poses},
            "arms": arms, "terms": [{"kind": "clearance", "weight": 1000.0}]}


def _bump_objective(task, *terms):
    """Both arms' tables one bump, best with the tip at (0.3, -0.2) of the base, the same
    grasp: alone, both bases want the same spot (tests/test_placement_terms.py's task)."""
    from jaxsoft.placement.objective import fold_bin_scores

    cx, cy = bin_centres_xy(GA_SPEC)
    w = per_bin(np.exp(-((cx[:, None] - 0.3) ** 2 + (cy[None, :] + 0.2) ** 2) / 0.3), GA_SPEC)
    folded = fold_bin_scores(np.ones(GA_SPEC.size, bool), w, np.full(GA_SPEC.size, 100.0, np.float32), GA_SPEC,
                             weight_per_arm_n=1.0)
    return make_objective([folded], [0, 0], task.object_poses, np.stack([a.T_o_e for a in task.arms]),
                          np.zeros((2, 6)), free_xy(2), design_terms=tuple(t.for_task(task) for t in terms))


def _first_links_clearance(kaa, bases, n_angles=24, n=41) -> float:
    """Brute force: the smallest distance between the two Kaas' first links (capsules
    posed by FK) over a grid of both first joints' angles (whole turns), by point sampling."""
    caps = arm_capsules(kaa, "kaa")
    q = np.zeros((n_angles, kaa.n_joints), np.float32)
    q[:, 0] = np.linspace(-math.pi, math.pi, n_angles, endpoint=False)
    seg = []
    for T in bases:
        c = posed_capsules(caps, kaa, np.asarray(T, np.float32), q)  # (n_angles, C, 3)
        t = np.linspace(0.0, 1.0, n)[None, :, None]
        a, b = np.asarray(c.a[:, 0])[:, None], np.asarray(c.b[:, 0])[:, None]
        seg.append((a + t * (b - a)).reshape(-1, 3))
    d = np.sqrt(((seg[0][:, None] - seg[1][None]) ** 2).sum(-1)).min()
    return float(d) - 2 * float(caps.radius[0])


def test_clearance_term_keeps_overlapping_bases_apart(kaa):
    from jaxsoft.geometry_np import pose_xyz_euler
    from jaxsoft.placement.ga import run_ga
    from jaxsoft.placement.objective import design_term_columns, pose_values, score_population
    from jaxsoft.placement.terms import Clearance, term_class

    task = task_from_dict(_bump_config())
    assert task.terms == (Clearance(weight=1000.0),) and term_class("clearance") is Clearance
    lo, hi = np.full(4, -1.0), np.full(4, 1.0)
    best = {}
    for name, terms in (("free", ()), ("term", task.terms)):
        obj = _bump_objective(task, *terms)
        res = run_ga(score_population, obj, lo, hi, np.full(4, 0.1), key=jax.random.key(0), population=128,
                     generations=30)
        best[name] = (np.asarray(res.best_x, np.float64), float(res.best_score))
    term_obj = _bump_objective(task, *task.terms)
    X = jax.numpy.asarray(np.stack([best["free"][0], best["term"][0]]), jax.numpy.float32)
    (term,) = design_term_columns(term_obj, X)
    tables = np.asarray(pose_values(term_obj, X).sum((1, 2)))
    bases = {k: [pose_xyz_euler(np.r_[x[2 * i:2 * i + 2], 0.0], np.zeros(3)) for i in range(2)]
             for k, (x, _) in best.items()}
    # Alone, both bases go to the same spot: their first links (0.3 m long, r 0.1) overlap.
    assert np.linalg.norm(best["free"][0][:2] - best["free"][0][2:]) < 0.2
    assert float(term[0]) < -100.0 and _first_links_clearance(kaa, bases["free"]) < -0.15
    # With the term they keep clear: the swept first links are 0.4 m in radius.
    assert float(term[1]) > -1.0 and _first_links_clearance(kaa, bases["term"]) > -1e-3
    assert np.linalg.norm(best["term"][0][:2] - best["term"][0][2:]) >= 0.8 - 1e-3
    assert tables[1] < tables[0] and best["term"][1] == pytest.approx(tables[1] + float(term[1]), abs=1e-3)
    # The config form: weight and margin only (the geometry comes from the task).
    assert Clearance(weight=1000.0).for_task(task).to_config() == {"kind": "clearance", "weight": 1000.0, "max_poses": 6,
                                                                    "margin_m": 0.0}
    with pytest.raises(ConfigError) as e:
        task_from_dict(_bump_config() | {"terms": [{"kind": "clearance", "bodies": []}]}, "t.toml")
    assert e.value.field == "terms[0].bodies"
