"""The multi-objective GA (NSGA-II as array programs): sorting and crowding against plain
NumPy, the hypervolume against closed forms, and the front of a small placement task
against an exhaustive search over a fine grid of designs."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsoft.placement.channels import fill_value, table_channel
from jaxsoft.placement.objective import fold_bin_scores, make_objective
from jaxsoft.placement.pareto import (PlacementObjectives, crowding, hypervolume, nondominated, nondominated_ranks,
                                      pick, run_pareto)
from jaxsoft.placement.terms import PathPayload

from placement_stubs import XY_SPEC as SPEC, TableArrays, bin_centres_xy, free_xy, per_bin, three_pose_path


def ref_ranks(F):
    """Fronts by repeated NumPy non-dominated filtering."""
    F = np.asarray(F, float)
    rank = np.full(len(F), -1)
    r = 0
    while (rank < 0).any():
        left = np.flatnonzero(rank < 0)
        rank[left[nondominated(F[left])]] = r
        r += 1
    return rank


def ref_crowding(F, rank):
    F = np.asarray(F, float)
    out = np.zeros(len(F))
    for r in np.unique(rank):
        idx = np.flatnonzero(rank == r)
        for m in range(F.shape[1]):
            order = idx[np.argsort(F[idx, m], kind="stable")]
            v = F[order, m]
            span = v[-1] - v[0]
            out[order[0]] = out[order[-1]] = np.inf
            for j in range(1, len(order) - 1):
                out[order[j]] += (v[j + 1] - v[j - 1]) / span if span > 0 else 0.0
    return out


def test_sorting_and_crowding_match_numpy():
    rng = np.random.default_rng(0)
    F = np.round(rng.normal(size=(120, 3)), 1).astype(np.float32)  # ties and duplicates included
    rank = np.asarray(jax.jit(nondominated_ranks)(jnp.asarray(F)))
    np.testing.assert_array_equal(rank, ref_ranks(F))
    c = np.asarray(jax.jit(crowding)(jnp.asarray(F), jnp.asarray(rank)))
    ref = ref_crowding(F, rank)
    finite = np.isfinite(ref)
    # Among equal values the order (and so the ends) is arbitrary: compare where no tie decides.
    untied = np.array([all((F[rank == rank[i], m] == F[i, m]).sum() == 1 for m in range(3)) for i in range(len(F))])
    np.testing.assert_allclose(c[finite & untied], ref[finite & untied], rtol=1e-5)
    assert np.all(np.isinf(c[~finite & untied]))


def test_hypervolume_closed_forms():
    assert hypervolume([[1.0, 1.0]], [0.0, 0.0]) == pytest.approx(1.0)
    assert hypervolume([[2.0, 1.0], [1.0, 2.0]], [0.0, 0.0]) == pytest.approx(3.0)
    assert hypervolume([[2.0, 1.0], [1.0, 2.0], [0.5, 0.5]], [0.0, 0.0]) == pytest.approx(3.0)  # dominated: no gain
    # Three objectives: a unit cube and a box overlapping it (Monte Carlo, 2^20 samples).
    hv = hypervolume([[1.0, 1.0, 1.0], [2.0, 0.5, 0.5]], [0.0, 0.0, 0.0])
    assert hv == pytest.approx(1.0 + 0.25, rel=0.01)


def test_pick_by_index_and_weights():
    front = np.array([[10.0, 0.0], [6.0, 6.0], [0.0, 10.0]])
    assert pick(front, [1.0, 0.0]) == 0 and pick(front, [0.0, 1.0]) == 2 and pick(front) == 1
    assert pick(front, index=-1) == 2
    with pytest.raises(IndexError, match="0..2"):
        pick(front, index=3)
    with pytest.raises(ValueError, match="2 finite numbers"):
        pick(front, [1.0])


# --------------------------------------------------------------- a small placement task

@pytest.fixture(scope="module")
def conflicting_task():
    """One arm (free x, y), three object poses; the table's manipulability peaks with the
    tip at (0.3, -0.2) in the base frame, its payload at (-0.4, 0.3): score and worst
    payload margin pull the base to different places."""
    X, Y = np.meshgrid(*bin_centres_xy(SPEC), indexing="ij")
    w = np.exp(-((X - 0.3) ** 2 + (Y + 0.2) ** 2) / 0.2)
    f = 20.0 + 80.0 * np.exp(-((X + 0.4) ** 2 + (Y - 0.3) ** 2) / 0.2)
    reached = np.ones(SPEC.size, bool)
    table = TableArrays(reached, per_bin(w, SPEC), per_bin(f, SPEC), SPEC)
    weight = 9.81
    folded = fold_bin_scores(reached, table.w_max, table.payload_at_w, SPEC, weight_per_arm_n=weight)
    obj = make_objective([folded], [0], three_pose_path(), np.eye(4)[None], np.zeros((1, 6)), free_xy(1),
                         design_terms=(PathPayload(),))
    flat, vals = table_channel("payload_margin_n", table, weight)
    obj = obj.replace(channels={"payload_margin_n": ((jnp.asarray(flat), jnp.asarray(vals)),)},
                      channel_fill=(("payload_margin_n", fill_value("payload_margin_n", weight)),))
    return obj, np.array([-1.0, -1.0]), np.array([1.0, 1.0])


def test_front_matches_exhaustive_search(conflicting_task):
    obj, lo, hi = conflicting_task
    score_fn = PlacementObjectives(separate=(0,))
    # Exhaustive: every design on a 0.02 m grid (finer than the 0.05 m bins); the
    # objectives are constant per bin, so few distinct objective vectors.
    g = np.arange(-1.0, 1.0 + 1e-9, 0.02)
    Xg = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2).astype(np.float32)
    Fg = np.unique(np.asarray(jax.jit(score_fn)(obj, jnp.asarray(Xg))[0], float), axis=0)
    exact = Fg[nondominated(Fg)]
    assert len(np.unique(exact, axis=0)) >= 5  # the objectives conflict: a real front
    res = run_pareto(score_fn, obj, lo, hi, np.full(2, 0.1), key=jax.random.key(0), population=256, generations=60,
                     chunk_generations=20)
    F = res.front.astype(float)
    assert np.all(nondominated(F))  # reported designs do not dominate each other ...
    beaten = [bool(np.any(np.all(Fg >= f, 1) & np.any(Fg > f + 1e-4 * np.abs(f), 1))) for f in F]
    assert not any(beaten)  # ... and no design of the exhaustive grid beats one of them
    ref = np.minimum(Fg.min(0), F.min(0)) - 1.0
    hv_ga, hv_exact = hypervolume(F, ref), hypervolume(exact, ref)
    assert hv_ga >= 0.97 * hv_exact
    # The reported objectives are those of the reported designs.
    np.testing.assert_allclose(np.asarray(score_fn(obj, jnp.asarray(res.front_x))[0]), res.front, rtol=1e-6)


def two_bowls(params, x):
    """Two objectives with a known front: -|x - c|^2 for c = +-params (the segment between)."""
    F = jnp.stack([-((x - params) ** 2).sum(-1), -((x + params) ** 2).sum(-1)], -1)
    return F, jnp.zeros((1,), jnp.int32)


def test_chunking_does_not_change_the_front():
    c = jnp.array([0.5, 0.2], jnp.float32)
    kw = dict(key=jax.random.key(1), population=64, generations=30)
    lo, hi = -np.ones(2), np.ones(2)
    a = run_pareto(two_bowls, c, lo, hi, np.full(2, 0.1), chunk_generations=30, **kw)
    b = run_pareto(two_bowls, c, lo, hi, np.full(2, 0.1), chunk_generations=7, **kw)
    np.testing.assert_array_equal(a.front, b.front)
    np.testing.assert_array_equal(a.population, b.population)
    # The front is the segment between the two centres: every design on it, within the GA's reach.
    x = a.front_x
    t = np.clip(((x + np.asarray(c)) @ (2 * np.asarray(c))) / (4 * np.asarray(c) @ np.asarray(c)), 0, 1)
    off = np.linalg.norm(x - (-np.asarray(c) + t[:, None] * 2 * np.asarray(c)), axis=1)
    assert len(x) >= 20 and np.median(off) < 0.05  # random designs: ~0.3
