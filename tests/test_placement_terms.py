"""The objective-term extension point: a new term is one class plus its registration.

The example terms here (a clearance between bases, coupling the arms, and a keep-out
circle per base, separable) are written as a user would write them; they change the GA's
optimum as expected, the IK check's per-arm score takes a separable term's arm column and
a coupled term whole, a task config names them by kind, and with no terms (the thesis's
objective) the scores are exactly Algorithm 5's.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsoft.errors import ConfigError
from jaxsoft.placement.config import task_from_dict, task_to_dict
from jaxsoft.placement.ga import run_ga
from jaxsoft.placement.objective import (arm_scores, design_term_values, fold_bin_scores, make_objective,
                                         pose_values, score_designs, score_population)
from jaxsoft.placement.terms import BinTerm, BinValues, DesignTerm, register_term, term_kinds

from placement_stubs import XY_SPEC as SPEC, bin_centres_xy, free_xy, per_bin, three_pose_path


# ---------------------------------------------------------------- the example terms


@register_term
@dataclasses.dataclass(frozen=True)
class BaseClearance(DesignTerm):
    """Every pair of bases at least ``min_distance_m`` apart in x, y: ``weight_per_m``
    times the shortfall is subtracted. Couples the arms (not separable)."""

    min_distance_m: float = 0.5
    weight_per_m: float = 100.0
    kind = "test_base_clearance"
    separable = False

    def values(self, design):
        p = design.base_vars[..., :2]  # (P, A, 2)
        d = jnp.linalg.norm(p[:, :, None] - p[:, None, :], axis=-1)  # (P, A, A)
        short = jnp.maximum(self.min_distance_m - d, 0.0)
        upper = jnp.triu(jnp.ones(d.shape[-2:], bool), 1)  # each pair once
        return -self.weight_per_m * jnp.where(upper, short, 0.0).sum((-2, -1))


@register_term
@dataclasses.dataclass(frozen=True)
class KeepOut(DesignTerm):
    """No base within ``radius_m`` of (x_m, y_m): a per-arm penalty (separable)."""

    x_m: float = 0.0
    y_m: float = 0.0
    radius_m: float = 0.2
    weight_per_m: float = 100.0
    kind = "test_keep_out"
    separable = True

    def values(self, design):
        c = jnp.array([self.x_m, self.y_m], jnp.float32)
        d = jnp.linalg.norm(design.base_vars[..., :2] - c, axis=-1)  # (P, A)
        return -self.weight_per_m * jnp.maximum(self.radius_m - d, 0.0)


@register_term
@dataclasses.dataclass(frozen=True)
class Bonus(BinTerm):
    """A constant added to every bin (a bin term: folded into the tables)."""

    value: float = 0.5
    kind = "test_bonus"

    def fold(self, table):
        return BinValues(np.full(table.spec.size, self.value, np.float32))


# ---------------------------------------------------------------- a two-arm task


@pytest.fixture(scope="module")
def two_arms():
    """Two arms with the same table (manipulability a bump, best with the tip at (0.3,
    -0.2) in the base frame) and the same grasp: without terms both bases want the same spot."""
    cx, cy = bin_centres_xy(SPEC)
    w = per_bin(np.exp(-((cx[:, None] - 0.3) ** 2 + (cy[None, :] + 0.2) ** 2) / 0.3), SPEC)
    reached = np.ones(SPEC.size, bool)
    payload = np.full(SPEC.size, 100.0, np.float32)
    folded = fold_bin_scores(reached, w, payload, SPEC, weight_per_arm_n=1.0)
    T_w_o = three_pose_path()
    free = free_xy(2)

    def objective(*terms, folded=folded):
        return make_objective([folded], [0, 0], T_w_o, np.stack([np.eye(4)] * 2), np.zeros((2, 6)), free,
                              design_terms=terms)

    lo, hi = np.full(4, -1.0), np.full(4, 1.0)
    return objective, (reached, w, payload), lo, hi


def best_design(obj, lo, hi):
    res = run_ga(score_population, obj, lo, hi, np.full(4, 0.1), key=jax.random.key(0), population=128,
                 generations=30)
    return np.asarray(res.best_x, np.float64), float(res.best_score)


def algorithm5_population_scores(obj, x):
    """The GA's scoring before objective terms existed: Algorithm 5 summed over poses and
    arms, in the same chunked loop (the reference for 'no terms changes nothing')."""
    P, D = x.shape
    b = min(obj.chunk, P)
    n = -(-P // b)
    xs = jnp.concatenate([x, jnp.broadcast_to(x[:1], (n * b - P, D))]).reshape(n, b, D)
    valid = (jnp.arange(n * b) < P).reshape(n, b)

    def step(ok, args):
        xc, vc = args
        vals = pose_values(obj, xc)
        return ok | jnp.any((vals >= 0) & vc[:, None, None], axis=0), vals.sum(axis=(-2, -1))

    ok, scores = jax.lax.scan(step, jnp.zeros((obj.n_poses, obj.n_arms), bool), (xs, valid))
    return scores.reshape(-1)[:P], ok.astype(jnp.int32)


def test_no_terms_is_algorithm5_exactly(two_arms):
    objective, _, lo, hi = two_arms
    x = jax.random.uniform(jax.random.key(1), (100, 4), jnp.float32, -1.0, 1.0)
    plain = objective()
    s, ok = jax.jit(score_population)(plain, x)
    ref_s, ref_ok = jax.jit(algorithm5_population_scores)(plain, x)
    np.testing.assert_array_equal(np.asarray(s), np.asarray(ref_s))  # bit for bit
    np.testing.assert_array_equal(np.asarray(ok), np.asarray(ref_ok))
    # a term that adds nothing changes nothing, to the bit
    zero = objective(KeepOut(radius_m=0.0))
    np.testing.assert_array_equal(np.asarray(jax.jit(score_population)(zero, x)[0]), np.asarray(s))


def test_clearance_term_moves_the_bases_apart(two_arms):
    objective, _, lo, hi = two_arms
    x0, s0 = best_design(objective(), lo, hi)
    term = BaseClearance(min_distance_m=0.5)
    x1, s1 = best_design(objective(term), lo, hi)
    d0, d1 = np.linalg.norm(x0[:2] - x0[2:]), np.linalg.norm(x1[:2] - x1[2:])
    assert d0 < 0.2, d0  # alone, both arms go to the same best spot
    assert 0.45 <= d1 <= 0.7, d1  # with the term they keep (nearly) 0.5 m apart, no more than needed
    # the table part of the score pays for it; the term itself is (nearly) satisfied
    tables = np.asarray(jax.jit(pose_values)(objective(), jnp.asarray(np.stack([x0, x1]), jnp.float32)).sum((1, 2)))
    t0, t1 = float(tables[0]), float(tables[1])
    assert t1 < t0
    clearance = jax.jit(design_term_values)(objective(term), jnp.asarray(x1[None], jnp.float32))[1]  # the coupled term
    assert s1 == pytest.approx(t1 + float(clearance[0]), abs=1e-4)
    assert s1 > t1 - 5.0


def test_separable_and_coupled_parts_per_arm(two_arms):
    objective, _, lo, hi = two_arms
    obj = objective(KeepOut(x_m=-0.3, y_m=0.2, radius_m=0.3), BaseClearance(min_distance_m=0.5))
    x = jax.random.uniform(jax.random.key(2), (64, 4), jnp.float32, -1.0, 1.0)

    @jax.jit  # one program for all of them (eager, each operation compiled on its own: slower)
    def parts(obj, x):
        return (design_term_values(obj, x), pose_values(obj, x), score_designs(obj, x),
                [arm_scores(obj, x, arm) for arm in (0, 1)], design_term_values(obj, x.at[:, 2:].add(0.3))[0])

    (per_arm, coupled), pv, total, per_arm_scores, moved = jax.tree_util.tree_map(np.asarray, parts(obj, x))
    assert per_arm.shape == (64, 2) and coupled.shape == (64,)
    assert (per_arm < 0).any() and (coupled < 0).any()  # both terms are active somewhere
    np.testing.assert_allclose(total, pv.sum((1, 2)) + per_arm.sum(1) + coupled, rtol=1e-6)
    for arm, (s, pen) in enumerate(per_arm_scores):  # the IK check's: own column, the coupled term whole
        np.testing.assert_allclose(s, pv[..., arm].sum(-1) + per_arm[:, arm] + coupled, rtol=1e-6)
        np.testing.assert_array_equal(pen, (pv[..., arm] < 0).sum(-1))
    # moving only arm 1 changes arm 0's separable part not at all
    np.testing.assert_array_equal(moved[:, 0], per_arm[:, 0])


def test_bin_term_is_folded_into_the_tables(two_arms):
    _, (reached, w, payload), _, _ = two_arms
    plain = fold_bin_scores(reached, w, payload, SPEC, weight_per_arm_n=1.0)
    bonus = fold_bin_scores(reached, w, payload, SPEC, weight_per_arm_n=1.0, terms=(Bonus(0.5),))
    np.testing.assert_array_equal(bonus.score, plain.score + np.float32(0.5))
    np.testing.assert_array_equal(bonus.status, plain.status)  # reachability stays Algorithm 5's


def test_task_config_names_terms_by_kind():
    assert {"test_base_clearance", "test_keep_out", "test_bonus"} <= set(term_kinds())
    cfg = {"name": "t", "object_mass_kg": 0.0, "poses": {"kind": "list", "poses": [{"xyz": [0.0, 0.0, 0.0]}]},
           "arms": [{"robot": "kaa", "grasp": {"xyz": [0.0, 0.0, 0.0]}, "base": {"x": [-1.0, 1.0]}}],
           "terms": [{"kind": "test_base_clearance", "min_distance_m": 1}, {"kind": "test_bonus"}]}
    task = task_from_dict(cfg)
    assert task.terms == (BaseClearance(min_distance_m=1.0), Bonus())
    assert task_from_dict(task_to_dict(task)).terms == task.terms  # round trip
    with pytest.raises(ConfigError, match=r"terms\[0\]\.kind.*test_base_clearance"):
        task_from_dict(cfg | {"terms": [{"kind": "collision"}]})  # the message lists the registered kinds
    with pytest.raises(ConfigError, match=r"terms\[0\]\.min_distance.*expected one of min_distance_m"):
        task_from_dict(cfg | {"terms": [{"kind": "test_base_clearance", "min_distance": 1.0}]})
    with pytest.raises(ConfigError, match=r"terms\[0\]\.weight_per_m.*finite number"):
        task_from_dict(cfg | {"terms": [{"kind": "test_base_clearance", "weight_per_m": "a lot"}]})


def test_register_term_refuses_bad_classes():
    with pytest.raises(TypeError):
        register_term(dict)
    with pytest.raises(ValueError, match="registered already"):
        register_term(dataclasses.make_dataclass("Other", [], bases=(KeepOut,), frozen=True))
