"""Binning and queries: bin centres and edges round trip, the +-pi wrap and the canonical
axis sign at pi, Fig. 4.5 neighbours, lookups outside the bounds, upright bases."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from jaxsoft.geometry import canonical_rotvec, quat_log
from jaxsoft.tables import CORNER, EDGE, FACE, Table, TableSpec, base_is_upright, default_spec, lookup, neighbour_bins, pose_bins
from jaxsoft.tables.query import NEIGHBOUR_OFFSETS, flat_index, pose_rotvec, quat_rotvec, unflatten_index

SPEC = default_spec("kaa")


def pose(p, r):
    """T (m, 4, 4) float32 from positions and rotation vectors (m, 3), with SciPy."""
    T = np.tile(np.eye(4), (len(p), 1, 1))
    T[:, :3, :3] = Rotation.from_rotvec(np.asarray(r, float)).as_matrix()
    T[:, :3, 3] = p
    return T.astype(np.float32)


_quat_rotvec = jax.jit(quat_rotvec)
_pose_rotvec = jax.jit(pose_rotvec)
_geo_rotvec = jax.jit(lambda q: canonical_rotvec(quat_log(q)))


def centre(spec, idx):
    idx = np.asarray(idx, float)
    p = np.array(spec.lower) + idx[..., :3] * np.array(spec.d_xyz)
    r = -math.pi + idx[..., 3:] * spec.d_rot
    return p, r


def test_kaa_default_spec_is_table_4_1():
    s = default_spec("kaa")
    assert s.lower == (-0.4, -1.5, -1.4) and s.upper == (2.0, 1.5, 1.4) and s.d_xyz == (0.1, 0.1, 0.1)
    assert math.isclose(math.degrees(s.d_rot), 30) and math.isclose(math.degrees(s.dq), 10)
    # centres -0.4, -0.3, ..., 2.0 (25), 31 and 29 in y and z, 12 orientation bins
    assert s.shape == (25, 31, 29, 12, 12, 12)
    b = default_spec("baxter_left")
    assert b.lower == (-0.8, -1.1, -0.7) and b.upper == (1.1, 1.1, 1.3) and b.shape[:3] == (20, 23, 21)


def test_bin_centres_and_offsets_round_trip():
    rng = np.random.default_rng(0)
    idx = np.stack([rng.integers(0, n, 2000) for n in SPEC.shape], -1)
    p, r = centre(SPEC, idx)
    ok = np.linalg.norm(r, axis=1) < math.pi - 0.3  # a canonical rotation vector lies in the pi-ball
    idx, p, r = idx[ok], p[ok], r[ok]
    for shift in (0.0, 0.45, -0.45):
        step = np.concatenate([np.array(SPEC.d_xyz), [SPEC.d_rot] * 3]) * shift
        q = pose_bins(SPEC, pose(p + step[:3], r + step[3:] * 0.3))  # keep rotations well inside
        np.testing.assert_array_equal(np.asarray(q.idx)[:, :3], idx[:, :3])
        assert np.asarray(q.inside).all()
        np.testing.assert_array_equal(np.asarray(q.flat), np.ravel_multi_index(tuple(idx.T), SPEC.shape))
    q = pose_bins(SPEC, pose(p, r))
    np.testing.assert_array_equal(np.asarray(q.idx), idx)


def test_position_edges_and_bounds():
    d = 0.1
    for k, (lo, hi) in enumerate(zip(SPEC.lower, SPEC.upper)):
        n = SPEC.shape[k]
        xs = np.array([lo - 0.49 * d, lo - 0.51 * d, lo + 0.49 * d, lo + 0.51 * d, hi + 0.49 * d, hi + 0.51 * d])
        p = np.zeros((len(xs), 3))
        p[:, k] = xs
        p[:, [j for j in range(3) if j != k]] = 0.0123
        q = pose_bins(SPEC, pose(p, np.zeros_like(p)))
        np.testing.assert_array_equal(np.asarray(q.inside), [True, False, True, True, True, False])
        np.testing.assert_array_equal(np.asarray(q.idx)[[0, 2, 3, 4], k], [0, 0, 1, n - 1])


def test_identity_orientation_is_a_bin_centre():
    q = pose_bins(SPEC, np.eye(4)[None])
    assert tuple(np.asarray(q.idx)[0, 3:]) == (6, 6, 6)
    r = np.array([[1e-5, -1e-5, 0.0], [-1e-5, 1e-5, 2e-5]])
    q = pose_bins(SPEC, pose(np.zeros((2, 3)), r))
    assert np.all(np.asarray(q.idx)[:, 3:] == 6)


def test_pi_wrap_and_canonical_sign():
    nr = SPEC.n_rot
    eps = 1e-3
    axes = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [0.6, 0.8, 0], [-0.6, -0.8, 0], [0.48, -0.6, 0.64]])
    axes = axes / np.linalg.norm(axes, axis=1, keepdims=True)
    # theta = pi about a and about -a is one rotation: one bin
    q1 = pose_bins(SPEC, pose(np.zeros((6, 3)), math.pi * axes))
    q2 = pose_bins(SPEC, pose(np.zeros((6, 3)), -math.pi * axes))
    np.testing.assert_array_equal(np.asarray(q1.idx), np.asarray(q2.idx))
    # just below pi on either side of the wrap: components near +pi and -pi share bin 0
    q3 = pose_bins(SPEC, pose(np.zeros((2, 3)), np.array([[math.pi - eps, 0, 0], [-(math.pi - eps), 0, 0]])))
    assert np.asarray(q3.idx)[0, 3] == np.asarray(q3.idx)[1, 3] == 0
    assert np.asarray(q3.idx)[0, 4] == nr // 2
    # and they are each other's neighbours through the wrap
    q4 = pose_bins(SPEC, pose(np.zeros((1, 3)), np.array([[math.pi - 0.3, 0, 0]])))
    assert np.asarray(q4.idx)[0, 3] == nr - 1
    nb = np.asarray(neighbour_bins(SPEC, q4.flat))
    assert int(np.asarray(q3.flat)[0]) in nb[0, FACE].tolist()


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1, 1, allow_nan=False), min_size=4, max_size=4).filter(lambda v: np.linalg.norm(v) > 1e-3))
@example([1e-6, -1.0, 1.0, 1.0])  # a half turn within float32: either sign of the axis
def test_rotation_vector_matches_scipy_and_geometry(v):
    quat = np.asarray(v, np.float64) / np.linalg.norm(v)
    R = Rotation.from_quat([quat[1], quat[2], quat[3], quat[0]])
    r_ref = R.as_rotvec()
    theta = np.linalg.norm(r_ref)
    r = np.asarray(_quat_rotvec(jnp.asarray(quat, jnp.float32)))
    r_mat = np.asarray(_pose_rotvec(jnp.asarray(R.as_matrix(), jnp.float32)))
    r_geo = np.asarray(_geo_rotvec(jnp.asarray(quat, jnp.float32)))
    if theta < math.pi - 1e-3:
        np.testing.assert_allclose(r, r_ref, atol=1e-6)
        np.testing.assert_allclose(r_mat, r_ref, atol=2e-5)
    # one representative per orientation: equal to geometry.canonical_rotvec up to the wrap
    d = np.mod(r - r_geo + math.pi, 2 * math.pi) - math.pi
    if theta > math.pi - 1e-3 and np.abs(d).max() > 1e-6:
        # within float32 of a half turn (|w| ~ 1e-6), r and -r name one rotation and the
        # two float32 programs may pick either: the same rotation is what must hold
        np.testing.assert_allclose(Rotation.from_rotvec(r).as_matrix(), Rotation.from_rotvec(r_geo).as_matrix(),
                                   atol=1e-5)
    else:
        np.testing.assert_allclose(d, 0, atol=1e-6)


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 10**9))
def test_bins_match_numpy_floor_of_centred_coordinates(seed):
    rng = np.random.default_rng(seed)
    p = rng.uniform(-2, 2.5, (64, 3))
    r = Rotation.random(64, random_state=seed).as_rotvec() * 0.999
    q = pose_bins(SPEC, pose(p, r))
    u = np.concatenate([(p - np.array(SPEC.lower)) / 0.1, (r + math.pi) / SPEC.d_rot], 1) + 0.5
    ok = np.all(np.abs(u - np.round(u)) > 1e-3, 1)  # away from edges (float32 poses)
    idx = np.floor(u).astype(int)
    idx[:, 3:] %= SPEC.n_rot
    inside = np.all((idx[:, :3] >= 0) & (idx[:, :3] < np.array(SPEC.shape[:3])), 1)
    np.testing.assert_array_equal(np.asarray(q.inside)[ok], inside[ok])
    sel = ok & inside
    np.testing.assert_array_equal(np.asarray(q.idx)[sel], idx[sel])


def test_flat_index_round_trip():
    rng = np.random.default_rng(1)
    idx = np.stack([rng.integers(0, n, 500) for n in SPEC.shape], -1)
    flat = flat_index(SPEC, idx)
    np.testing.assert_array_equal(np.asarray(flat), np.ravel_multi_index(tuple(idx.T), SPEC.shape))
    np.testing.assert_array_equal(np.asarray(unflatten_index(SPEC, flat)), idx)


def test_neighbours_are_fig_4_5():
    assert NEIGHBOUR_OFFSETS.shape == (26, 3)
    order = np.abs(NEIGHBOUR_OFFSETS).sum(1)
    assert order[FACE].tolist() == [1] * 6 and order[EDGE].tolist() == [2] * 12 and order[CORNER].tolist() == [3] * 8
    assert len({tuple(o) for o in NEIGHBOUR_OFFSETS}) == 26
    rng = np.random.default_rng(2)
    nr = SPEC.n_rot
    idx = np.stack([rng.integers(0, n, 300) for n in SPEC.shape], -1)
    idx[:5, 3:] = 0  # at the -pi edge
    idx[5:10, 3:] = nr - 1
    nb = np.asarray(neighbour_bins(SPEC, flat_index(SPEC, idx)))
    same = np.asarray(neighbour_bins(SPEC, idx=idx))
    np.testing.assert_array_equal(nb, same)
    nidx = np.asarray(unflatten_index(SPEC, nb))  # (300, 26, 6)
    np.testing.assert_array_equal(nidx[..., :3], np.broadcast_to(idx[:, None, :3], nidx[..., :3].shape))
    diff = (nidx[..., 3:] - idx[:, None, 3:] + 1) % nr - 1  # wrapped offsets in {-1, 0, 1}
    np.testing.assert_array_equal(diff, np.broadcast_to(NEIGHBOUR_OFFSETS, diff.shape))
    assert all(len(set(row)) == 26 for row in nb.tolist())
    assert (nidx[:5, :, 3:] == nr - 1).any()  # wrapped around


def test_lookup_values_and_outside():
    spec = TableSpec(lower=(0, 0, 0), upper=(1, 1, 1), d_xyz=(0.5, 0.5, 0.5), d_rot=2 * math.pi)
    size = spec.size
    flat = pose_bins(spec, pose(np.array([[0.5, 0.5, 0.5]]), np.zeros((1, 3)))).flat
    b = int(np.asarray(flat)[0])
    arr = lambda v, dt: jnp.zeros(size, dt).at[b].set(v)
    table = Table(reached=arr(True, bool), w_max=arr(0.3, jnp.float32), payload_at_w=arr(7.5, jnp.float32),
                  payload_best=arr(9.0, jnp.float32), hits=arr(4, jnp.int32), spec=spec, robot_name="test")
    out = lookup(table, pose(np.array([[0.55, 0.45, 0.5], [3.0, 0.5, 0.5]]), np.zeros((2, 3))))
    np.testing.assert_array_equal(np.asarray(out.bins.inside), [True, False])
    np.testing.assert_array_equal(np.asarray(out.reached), [True, False])
    np.testing.assert_allclose(np.asarray(out.w_max), [0.3, 0.0])
    np.testing.assert_allclose(np.asarray(out.payload_at_w), [7.5, 0.0])
    np.testing.assert_allclose(np.asarray(out.payload_best), [9.0, 0.0])
    np.testing.assert_array_equal(np.asarray(out.hits), [4, 0])


def test_upright_bases():
    T = pose(np.zeros((3, 3)), np.array([[0, 0, 1.3], [0.2, 0, 0], [0, 0, 0]]))
    np.testing.assert_array_equal(np.asarray(base_is_upright(T)), [True, False, True])
