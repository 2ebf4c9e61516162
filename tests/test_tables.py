"""Workspace tables against a brute-force reference: Pinocchio + pure NumPy, one Python
loop over the configurations with Algorithm 4's bins and our keep-the-maximum rule.

The small grids use joint limits and bounds offset from round numbers, so that few
configurations lie within EDGE_TOL of a bin edge, where float32 and float64 may
legitimately disagree about the bin; the bins such a configuration could land in are
left out of the comparison.
"""

from __future__ import annotations

import functools
import math

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import jaxsoft
from jaxsoft.robot.registry import robot_urdf
from jaxsoft.robot.urdf import pin_model_from_urdf
from jaxsoft.tables import TableSpec, build_table, lookup
from jaxsoft.tables.build import _sample_chunks, build_table_direct, build_table_factorized, product_sets
from jaxsoft.tables import factorized as fz

from pin_reference import PinChain

EDGE_TOL = 2e-5


def reference_values(name, robot, qs):
    """Per configuration, with Pinocchio and NumPy only: p (m,3), rotation vector (m,3),
    w (m,), F_max (m,)."""
    chain = PinChain(pin_model_from_urdf(name, xml=robot_urdf(name)), robot.base_link, robot.tip_link)
    tau_max = np.asarray(robot.tau_max, float)
    P, Rv, W, F = [], [], [], []
    for q in np.asarray(qs, float):
        T = chain.fk(q)
        J = chain.jacobian(q)
        tau_g = chain.gravity(q)
        rows = J if J.shape[1] >= 6 else J[:3]
        W.append(math.sqrt(max(np.linalg.det(rows @ rows.T), 0.0)))
        tau_1 = np.abs(J[2])  # J^T F_1 for 1 N along +z of the base
        margin = tau_max - np.abs(tau_g)
        if np.any(margin < 0):
            F.append(0.0)
        else:
            ratios = [m / t for m, t in zip(margin, tau_1) if t > 1e-9]
            F.append(max(min(ratios), 0.0) if ratios else math.inf)
        P.append(T[:3, 3])
        Rv.append(Rotation.from_matrix(T[:3, :3]).as_rotvec())
    return np.array(P), np.array(Rv), np.array(W), np.array(F)


def reference_bins(spec, p, r):
    """Bins in NumPy (float64): flat (m,), inside (m,), and for configurations within
    EDGE_TOL of a bin edge (where float32 may round the other way) the set of bins they
    could land in."""
    theta = np.linalg.norm(r, axis=1)
    lead = r[np.arange(len(r)), np.argmax(np.abs(r), 1)]
    r = np.where(((theta > np.pi - 1e-6) & (lead < 0))[:, None], -r, r)
    u = np.concatenate([(p - np.array(spec.lower)) / np.array(spec.d_xyz), (r + np.pi) / spec.d_rot], 1) + 0.5
    shape = np.array(spec.shape)

    def to_flat(idx):
        idx = idx.copy()
        idx[..., 3:] %= shape[3:]
        inside = np.all((idx[..., :3] >= 0) & (idx[..., :3] < shape[:3]), -1)
        return np.ravel_multi_index(tuple(np.moveaxis(np.clip(idx, 0, shape - 1), -1, 0)), spec.shape), inside

    idx = np.floor(u).astype(np.int64)
    flat, inside = to_flat(idx)
    frac = u - np.floor(u)
    near = np.minimum(frac, 1 - frac) < EDGE_TOL
    near_pi = np.abs(theta - np.pi) < EDGE_TOL
    uncertain = set()
    for i in np.flatnonzero(near.any(1) | near_pi):
        if near_pi[i]:  # the canonical sign may flip: give up on every orientation bin here
            uncertain.update(int(f) for f in to_flat(np.array([[*idx[i, :3], a, b, c] for a in range(shape[3])
                                                                for b in range(shape[4]) for c in range(shape[5])]))[0])
            continue
        choices = [(v,) if not near[i, d] else (v, v - 1 if frac[i, d] < 0.5 else v + 1) for d, v in enumerate(idx[i])]
        for combo in np.array(np.meshgrid(*choices, indexing="ij")).reshape(6, -1).T:
            uncertain.add(int(to_flat(combo)[0]))
    ambiguous = near.any(1) | near_pi
    return flat, inside, ambiguous, uncertain


def brute_force(spec, p, r, w, f):
    """Algorithm 4 as a plain loop: every configuration appended to its bin's list."""
    flat, inside, ambiguous, uncertain = reference_bins(spec, p, r)
    assert ambiguous.mean() < 0.01, "the test grid has too many configurations near bin edges"
    bins = {}
    for b, ok, wi, fi in zip(flat, inside, w, f):
        if ok:
            bins.setdefault(int(b), []).append((wi, fi))
    return bins, int((~inside).sum()), uncertain, int(ambiguous.sum())


def assert_matches(table, ref):
    """The table equals the keep-the-maximum reduction of the reference's bins (bins that a
    near-edge configuration could reach either way are left out of the comparison)."""
    bins, n_outside, uncertain, n_ambiguous = ref
    reached = set(np.flatnonzero(np.asarray(table.reached)).tolist())
    assert reached - uncertain == set(bins) - uncertain, "reached bins differ from the brute-force reference"
    assert abs(table.n_outside - n_outside) <= n_ambiguous
    keys = np.array(sorted(set(bins) - uncertain))
    assert len(keys) > 0.9 * len(bins)
    hits = np.array([len(bins[b]) for b in keys])
    w_ref = np.array([max(v[0] for v in bins[b]) for b in keys])
    best_ref = np.array([max(v[1] for v in bins[b]) for b in keys])
    np.testing.assert_array_equal(np.asarray(table.hits)[keys], hits)
    # float32 tables against a float64 reference: near singular configurations w is a small
    # difference of products, and XLA's CPU code rounds it differently at each optimisation
    # level (the tests run unoptimised, conftest.py): up to 1.1e-5 measured.
    np.testing.assert_allclose(np.asarray(table.w_max)[keys], w_ref, rtol=1e-4, atol=2e-5)
    np.testing.assert_allclose(np.asarray(table.payload_best)[keys], best_ref, rtol=1e-4, atol=1e-3)
    # payload_at_w is F_max of the configuration with the largest w; configurations whose w
    # ties within float32 precision are equally valid answers.
    f_at = np.asarray(table.payload_at_w)[keys]
    for b, wr, fa in zip(keys, w_ref, f_at):
        # F_max solves with the Jacobian: float32 near a singularity is good to ~1e-3 relative
        near = [fi for wi, fi in bins[b] if wi >= wr * (1 - 1e-4) - 2e-6]
        assert min(near) * (1 - 1e-3) - 1e-3 <= fa <= max(near) * (1 + 1e-3) + 1e-3, (b, fa, near)


def small_spec(lower, upper, d, nr, dq_deg, **kw):
    return TableSpec(lower=lower, upper=upper, d_xyz=(d, d, d), d_rot=2 * math.pi / nr,
                     dq=math.radians(dq_deg), **kw)


CASES = {
    # robot, joint limits [deg] (offset from round numbers), spec
    "kaa": ((-83.0, 77.0), small_spec((-0.4037, -1.5029, -1.4013), (2.0, 1.5, 1.4), 0.15, 9, 40)),
    "king_louie": ((-81.0, 79.0), small_spec((-1.1031, -1.1017, -1.1043), (1.1, 1.1, 1.1), 0.1, 1, 40)),
    "baxter_left": ("shrunk", small_spec((-0.8041, -1.1027, -0.7033), (1.1, 1.1, 1.3), 0.15, 9, 70)),
}


@functools.cache
def _case(name):
    limits, spec = CASES[name]
    robot = jaxsoft.load_robot(name)
    if limits == "shrunk":  # the URDF limits, moved off round numbers
        robot = robot.with_limits(np.asarray(robot.q_min) + 0.0613, np.asarray(robot.q_max) - 0.0421, "test")
    elif limits is not None:
        n = robot.n_joints
        robot = robot.with_limits(np.full(n, math.radians(limits[0])), np.full(n, math.radians(limits[1])), "test")
    axes = spec.joint_grid(robot.q_min, robot.q_max)
    qs = np.stack([m.reshape(-1) for m in np.meshgrid(*axes, indexing="ij")], -1)
    p, r, w, f = reference_values(name, robot, qs)
    table = build_table_factorized(robot, spec, progress=False, chunk_size=1 << 14, suffix_chunk=512)
    return name, robot, spec, qs, w, brute_force(spec, p, r, w, f), table


@pytest.fixture(scope="module", params=sorted(CASES))
def case(request):
    return _case(request.param)


def test_factorized_grid_matches_brute_force(case):
    name, robot, spec, qs, _, ref, table = case
    assert table.n_configurations == len(qs)
    assert_matches(table, ref)


def test_direct_grid_matches_brute_force():
    # the direct pipeline (the slow reference: 5-10 s of compile per robot) on one robot
    name, robot, spec, qs, _, ref, _ = _case("king_louie")
    table = build_table_direct(robot, spec, progress=False, chunk_size=1 << 16)
    assert_matches(table, ref)


def test_bin_of_fk_is_reached_with_at_least_its_manipulability(case):
    """Random grid configurations: the bin of FK(q) (jaxsoft.fk, queried through lookup)
    is reached and stores w_max >= w(q)."""
    name, robot, spec, qs, w, _, table = case
    pick = np.random.default_rng(3).choice(len(qs), 200, replace=False)
    T = jaxsoft.fk(robot, jnp.asarray(qs[pick], jnp.float32))
    w_q = np.asarray(jaxsoft.manipulability(jaxsoft.jacobian(robot, jnp.asarray(qs[pick], jnp.float32))))
    np.testing.assert_allclose(w_q, w[pick], rtol=1e-3, atol=2e-5)  # jaxsoft (float32) vs Pinocchio, as above
    out = lookup(table, T)
    inside = np.asarray(out.bins.inside)
    assert inside.any()
    assert np.all(np.asarray(out.reached)[inside])
    assert np.all(np.asarray(out.w_max)[inside] >= w_q[inside] * (1 - 1e-3) - 2e-5)  # float32, two programs
    assert np.all(np.asarray(out.hits)[inside] >= 1)


def test_product_sampling_matches_brute_force():
    """The product design (Baxter's default mode) is exactly every pairing of its two sets."""
    robot = jaxsoft.load_robot("baxter_left")
    spec = small_spec((-0.8041, -1.1027, -0.7033), (1.1, 1.1, 1.3), 0.15, 9, 10, sampling="product",
                      n_samples=3000, seed=5)
    k = fz.split_point(robot.n_joints)
    q_pre, q_suf = product_sets(spec, robot, k)
    assert abs(len(q_pre) * len(q_suf) - 3000) <= len(q_pre)
    qs = np.concatenate([np.repeat(q_pre, len(q_suf), 0), np.tile(q_suf, (len(q_pre), 1))], 1)
    assert np.all(qs >= robot.q_min) and np.all(qs <= robot.q_max)
    p, r, w, f = reference_values("baxter_left", robot, qs)
    table = build_table(robot, spec, progress=False)
    assert table.n_configurations == len(qs)
    assert_matches(table, brute_force(spec, p, r, w, f))


def test_random_sampling_bins_its_own_samples():
    robot = jaxsoft.load_robot("king_louie")
    spec = small_spec((-1.1, -1.1, -1.1), (1.1, 1.1, 1.1), 0.1, 1, 10, sampling="random", n_samples=5000, seed=2)
    table = build_table(robot, spec, progress=False, chunk_size=1 << 16)
    (q, m), = list(_sample_chunks(spec, robot, 1 << 16))
    q = np.asarray(q)[:m]
    assert np.all(q >= robot.q_min - 1e-6) and np.all(q <= robot.q_max + 1e-6)
    out = lookup(table, jaxsoft.fk(robot, q))
    w_q = np.asarray(jaxsoft.manipulability(jaxsoft.jacobian(robot, q)))
    inside = np.asarray(out.bins.inside)
    assert int(np.asarray(table.hits).sum()) == inside.sum() == m - table.n_outside
    assert np.all(np.asarray(out.reached)[inside])
    assert np.all(np.asarray(out.w_max)[inside] >= w_q[inside] * (1 - 1e-3) - 2e-5)  # float32, two programs


def test_keep_the_maximum_rule_across_chunks():
    """Algorithm 4 line 16 reversed: the bin keeps its largest w with that configuration's
    payload (the largest among exact ties), whatever the order and chunking."""
    from jaxsoft.tables.build import _finalize, empty_buffers, scatter_bins

    flat = np.array([3, 3, 3, 5, 3, 5, 3, 3], np.int32)
    w = np.array([0.2, 0.5, 0.1, 0.3, 0.5, 0.3, 0.4, 0.0], np.float32)
    f = np.array([9.0, 2.0, 50.0, 1.0, 4.0, np.inf, 8.0, 99.0], np.float32)
    keep = np.array([1, 1, 1, 1, 1, 1, 1, 0], bool)
    for order in (np.arange(8), np.arange(8)[::-1], np.random.default_rng(0).permutation(8)):
        for cut in (0, 2, 5):
            bufs = empty_buffers(8)
            for part in (order[:cut], order[cut:]):
                bufs = scatter_bins(bufs, jnp.asarray(flat[part]), jnp.asarray(keep[part]), jnp.asarray(w[part]),
                                    jnp.asarray(f[part]))
            out = {k: np.asarray(v) for k, v in _finalize(bufs).items()}
            assert out["reached"].tolist() == [False, False, False, True, False, True, False, False]
            assert out["w_max"][3] == np.float32(0.5) and out["payload_at_w"][3] == 4.0  # tie at 0.5: larger F
            assert out["payload_best"][3] == 50.0 and out["hits"][3] == 5
            assert out["w_max"][5] == np.float32(0.3) and out["payload_at_w"][5] == np.inf and out["hits"][5] == 2


def test_payload_from_torques_is_eq_4_5():
    from jaxsoft.tables.build import payload_from_torques

    tau_max = jnp.array([70.0, 70, 50, 50, 30, 30])
    tau_g = [jnp.float32(x) for x in (-40, 60, -5, 10, -5, 1)]
    tau_1 = [jnp.float32(x) for x in (4, 1, -0.5, 1, -2, 1)]
    assert abs(float(payload_from_torques(tau_g, tau_1, tau_max)) - 7.5) < 1e-6  # the thesis's example
    tau_1[0] = jnp.float32(0.0)  # a joint that does not feel the load does not limit
    assert abs(float(payload_from_torques(tau_g, tau_1, tau_max)) - 10.0) < 1e-6
    tau_g[2] = jnp.float32(-51.0)  # gravity alone beyond a limit: 0, not negative
    assert float(payload_from_torques(tau_g, tau_1, tau_max)) == 0.0
