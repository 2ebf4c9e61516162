"""The jitted Algorithm 5 (folded per-bin scores + one gather) against a plain NumPy
reference written from the thesis text, on synthetic tables and random designs."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from jaxsoft.kinematics import GRAVITY
from jaxsoft.placement.objective import (fold_bin_scores, make_objective, pose_values, score_designs,
                                         score_population, unique_rotations, weight_per_arm)
from jaxsoft.tables import TableSpec, neighbour_bins, pose_bins
from jaxsoft.tables.query import flat_index

PENALTY = -100.0


# ----------------------------------------------------------------- the NumPy reference

def ref_pose_bins(spec, T_a_e):
    """6-D bins (..., 6) of poses and whether they are inside the Cartesian bounds. The
    binning rule belongs to the tables (tested in their own tests), so we ask
    ``tables.pose_bins`` for it; the rest of Algorithm 5 (Eq. 4.6, bounds, load check,
    neighbour rings, scaling) is re-derived here."""
    q = _pose_bins(spec, jnp.asarray(T_a_e))
    return np.asarray(q.idx), np.asarray(q.inside)


# jitted (one compile per spec and shape instead of one per primitive in eager mode)
_pose_bins = jax.jit(pose_bins, static_argnums=0)
_pose_values = jax.jit(pose_values)


def ref_term(spec, reached, w, payload, cell, weight, scale, center_rule="algorithm5"):
    """Algorithm 5's score term for one pose and arm, given its bin (arrays spec.shape)."""
    if cell is None:
        return PENALTY
    nr = spec.n_rot

    def holds(c):
        return reached[c] and payload[c] > weight

    if reached[cell]:
        if holds(cell):
            return w[cell] * scale
        if center_rule == "algorithm5":
            return PENALTY  # Procedure 21: reached but cannot support the load
    for ring, factor in ((1, 0.75), (2, 0.5), (3, 0.25)):
        vals = []
        for d in np.ndindex(3, 3, 3):
            off = np.array(d) - 1
            if np.abs(off).sum() != ring:
                continue
            c = cell[:3] + tuple(int((cell[3 + j] + off[j]) % nr) for j in range(3))
            if holds(c):
                vals.append(w[c] * scale)
        if vals:
            return factor * float(np.mean(vals))
    return PENALTY


def ref_values(tables, arms_spec, T_w_o, T_o_e, designs, mass, center_rule="algorithm5"):
    """(P, K, A) score terms. designs (P, A, 6): x, y, z, XZX a, b, c per arm."""
    A = len(arms_spec)
    weight = mass * GRAVITY / A
    P, K = len(designs), len(T_w_o)
    out = np.zeros((P, K, A))
    for i in range(A):
        spec, reached, w, payload = tables[arms_spec[i]]
        scale = 1.0 / w[reached].max()
        T_a_e = np.zeros((P, K, 4, 4))
        for p, design in enumerate(designs):
            T_w_a = np.eye(4)
            T_w_a[:3, :3] = Rotation.from_euler("XZX", design[i, 3:]).as_matrix()
            T_w_a[:3, 3] = design[i, :3]
            for k, T in enumerate(T_w_o):
                T_a_e[p, k] = np.linalg.inv(T_w_a) @ T @ T_o_e[i]  # Eq. 4.6
        idx, inside = ref_pose_bins(spec, T_a_e)
        for p in range(P):
            for k in range(K):
                cell = tuple(int(c) for c in idx[p, k]) if inside[p, k] else None
                out[p, k, i] = ref_term(spec, reached, w, payload, cell, weight, scale, center_rule)
    return out


# ------------------------------------------------------------------- synthetic tables

def synthetic_table(spec, seed, p_reached=0.25):
    rng = np.random.default_rng(seed)
    shape = spec.shape
    reached = rng.random(shape) < p_reached
    w = np.where(reached, rng.uniform(0.01, 2.0, shape), 0.0).astype(np.float32)
    payload = np.where(reached, rng.uniform(0.0, 20.0, shape), 0.0).astype(np.float32)
    return spec, reached, w, payload


SPEC_A = TableSpec(lower=(-1.0, -1.0, -1.0), upper=(1.0, 1.0, 1.0), d_xyz=(0.25, 0.25, 0.25),
                   d_rot=math.radians(60))
SPEC_B = TableSpec(lower=(-0.6, -1.2, -0.8), upper=(1.4, 1.2, 1.2), d_xyz=(0.2, 0.3, 0.2),
                   d_rot=math.radians(45))


def synthetic_task(K=6, seed=0):
    rng = np.random.default_rng(seed)
    T_w_o = np.tile(np.eye(4), (K, 1, 1))
    T_w_o[:, :3, :3] = Rotation.random(K, random_state=seed).as_matrix()
    T_w_o[K // 2:, :3, :3] = T_w_o[0, :3, :3]  # repeated orientations exercise the grouping
    T_w_o[:, :3, 3] = rng.uniform(-0.3, 0.3, (K, 3))
    T_o_e = np.tile(np.eye(4), (2, 1, 1))
    T_o_e[:, :3, :3] = Rotation.random(2, random_state=seed + 1).as_matrix()
    T_o_e[:, :3, 3] = [[0.0, -0.25, 0.0], [0.0, 0.25, 0.0]]
    return T_w_o, T_o_e


def build(tables, arm_keys, T_w_o, T_o_e, free, fixed, mass, center_rule="algorithm5", dtype=jnp.float32):
    keys = list(dict.fromkeys(arm_keys))
    weight = weight_per_arm(mass, len(arm_keys))
    folded = [fold_bin_scores(tables[k][1].reshape(-1), tables[k][2].reshape(-1), tables[k][3].reshape(-1),
                              tables[k][0], weight_per_arm_n=weight, penalty=PENALTY, center_rule=center_rule)
              for k in keys]
    return make_objective(folded, [keys.index(k) for k in arm_keys], T_w_o, T_o_e, fixed, free,
                          penalty=PENALTY, dtype=dtype), folded


def random_designs(P, free, fixed, seed):
    rng = np.random.default_rng(seed)
    full = np.broadcast_to(fixed, (P,) + fixed.shape).copy()
    lo = np.array([-0.6, -0.6, -0.6, -math.pi, -math.pi, -math.pi])
    full[:, free] = rng.uniform(np.broadcast_to(lo, fixed.shape)[free], -np.broadcast_to(lo, fixed.shape)[free],
                                (P, int(free.sum())))
    return full, full[:, free]


@pytest.fixture(scope="module")
def tables():
    return {"a": synthetic_table(SPEC_A, 1), "b": synthetic_table(SPEC_B, 2)}


@pytest.mark.parametrize("center_rule", ["algorithm5", "fallthrough"])
def test_objective_matches_numpy_reference_x64(tables, center_rule):
    T_w_o, T_o_e = synthetic_task()
    free = np.ones((2, 6), bool)  # all six variables free, tilts included (mass only scales the check)
    fixed = np.zeros((2, 6))
    full, x = random_designs(24, free, fixed, seed=3)
    ref = ref_values(tables, ["a", "b"], T_w_o, T_o_e, full, mass=1.5, center_rule=center_rule)
    with jax.enable_x64(True):
        obj, _ = build(tables, ["a", "b"], T_w_o, T_o_e, free, fixed, 1.5, center_rule, dtype=jnp.float64)
        got = np.asarray(_pose_values(obj, jnp.asarray(x)))
    # Every kind of term occurs, so the comparison exercises every branch.
    assert (ref == PENALTY).any() and (ref > 0).any()
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-6)


def test_objective_float32_agrees_and_population_scoring(tables):
    T_w_o, T_o_e = synthetic_task()
    free = np.zeros((2, 6), bool)
    free[:, [0, 1, 2, 4]] = True  # the thesis's x, y, z, yaw
    fixed = np.zeros((2, 6))
    full, x = random_designs(30, free, fixed, seed=4)
    ref = ref_values(tables, ["a", "b"], T_w_o, T_o_e, full, mass=0.5)
    obj, _ = build(tables, ["a", "b"], T_w_o, T_o_e, free, fixed, 0.5)
    got = np.asarray(_pose_values(obj, jnp.asarray(x, jnp.float32)))
    # float32 may put a pose on the other side of a bin edge; nearly all terms agree exactly.
    agree = np.isclose(got, ref, rtol=1e-5, atol=1e-5)
    assert agree.mean() > 0.99, agree.mean()
    # The chunked population scorer equals the plain sum, and its flags say which
    # (pose, arm) some design reached.
    obj = obj.replace(chunk=7)  # not a divisor of 30: exercises the padding
    s, ok = jax.jit(score_population)(obj, jnp.asarray(x, jnp.float32))
    np.testing.assert_allclose(np.asarray(s), np.asarray(jax.jit(score_designs)(obj, jnp.asarray(x, jnp.float32))), rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(ok) > 0, (got >= 0).any(axis=0))


def test_fold_equals_neighbour_rule_from_tables_query(tables):
    """The dense fold (rolls over orientation axes) against the tables' own neighbour_bins."""
    spec, reached, w, payload = tables["b"]
    weight = 4.0
    f = fold_bin_scores(reached.reshape(-1), w.reshape(-1), payload.reshape(-1), spec, weight_per_arm_n=weight,
                        penalty=PENALTY, block=100)  # several blocks, last one partial
    scale = 1.0 / w[reached].max()
    rng = np.random.default_rng(0)
    flat = rng.integers(0, spec.size, 300)
    nb = np.asarray(neighbour_bins(spec, jnp.asarray(flat)))
    r, wf, pf = reached.reshape(-1), w.reshape(-1) * scale, payload.reshape(-1)
    for j, b in enumerate(flat):
        ok = r & (pf > weight)
        if r[b]:
            want = wf[b] if ok[b] else PENALTY
        else:
            want = PENALTY
            for ring, factor in ((slice(0, 6), 0.75), (slice(6, 18), 0.5), (slice(18, 26), 0.25)):
                q = nb[j, ring][ok[nb[j, ring]]]
                if q.size:
                    want = factor * wf[q].mean()
                    break
        assert f.score[b] == pytest.approx(want, rel=1e-5, abs=1e-6)


def test_binning_matches_tables_pose_bins(tables):
    """Our per-orientation binning path gives the same flat bins as tables.pose_bins."""
    T_w_o, T_o_e = synthetic_task(K=8, seed=5)
    free = np.ones((2, 6), bool)
    fixed = np.zeros((2, 6))
    full, x = random_designs(12, free, fixed, seed=6)
    with jax.enable_x64(True):
        obj, _ = build(tables, ["a", "b"], T_w_o, T_o_e, free, fixed, 0.0, dtype=jnp.float64)
        from jaxsoft.placement.objective import design_bases, pose_bins_of_designs

        flat, inside = jax.jit(pose_bins_of_designs)(obj, jnp.asarray(x))
        T_w_a = np.asarray(jax.jit(design_bases)(obj, jnp.asarray(x)))
        for i, spec in enumerate((SPEC_A, SPEC_B)):
            T_a_e = np.linalg.inv(T_w_a[:, None, i]) @ T_w_o[None] @ T_o_e[i]
            q = _pose_bins(spec, jnp.asarray(T_a_e))
            np.testing.assert_array_equal(np.asarray(q.inside), np.asarray(inside[..., i]))
            ins = np.asarray(q.inside)
            np.testing.assert_array_equal(np.asarray(q.flat)[ins], np.asarray(flat[..., i])[ins])


def test_load_check_uses_weight_not_mass():
    """A bin that holds 5 N passes for m = 1 kg on two arms (4.9 N) but not m = 1.1 kg
    (5.4 N); with the thesis's literal mass/n_arms (0.55) both would pass."""
    spec = TableSpec(lower=(0, 0, 0), upper=(1, 1, 1), d_xyz=(1, 1, 1), d_rot=math.radians(120))
    reached = np.zeros(spec.shape, bool)
    reached[0, 0, 0, 1, 1, 1] = True
    w = np.where(reached, 2.0, 0.0)
    payload = np.where(reached, 5.0, 0.0)
    for mass, want in ((1.0, 1.0), (1.1, PENALTY)):
        f = fold_bin_scores(reached.reshape(-1), w.reshape(-1), payload.reshape(-1), spec,
                            weight_per_arm_n=weight_per_arm(mass, 2), penalty=PENALTY)
        b = int(flat_index(spec, jnp.array([0, 0, 0, 1, 1, 1])))
        assert f.score[b] == pytest.approx(want)
        # a face neighbour of the bin sees 3/4 of it, or the penalty
        nb = int(neighbour_bins(spec, jnp.array(b))[0])
        assert f.score[nb] == pytest.approx(0.75 * want if want > 0 else PENALTY)


def test_unique_rotations_groups_equal_orientations():
    R = Rotation.random(3, random_state=0).as_matrix()
    Rs = R[[0, 1, 0, 2, 1]]
    u, idx = unique_rotations(Rs)
    assert len(u) == 3
    np.testing.assert_allclose(u[idx], Rs)
