"""Objective terms beyond the thesis: the worst payload margin, manipulability and velocity
transmission along the path (against NumPy on synthetic tables), the velocity channel
against Pinocchio, and grasp variables (against the fixed-grasp objective with grasps
offset in NumPy)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from jaxsoft.placement.channels import fill_value, table_channel, velocity_channel
from jaxsoft.placement.objective import (design_grasps, design_term_columns, fold_bin_scores, make_objective,
                                         pose_values)
from jaxsoft.placement.terms import PathManipulability, PathPayload, VelocityTransmission
from jaxsoft.placement.terms.velocity import transmission
from jaxsoft.tables import TableSpec, pose_bins

from placement_stubs import TableArrays

SPEC = TableSpec(lower=(-1.0, -1.0, -0.5), upper=(1.0, 1.0, 0.5), d_xyz=(0.1, 0.1, 0.25), d_rot=math.radians(90))
WEIGHT = 4.905  # 1 kg on two arms


@pytest.fixture(scope="module")
def tables():
    rng = np.random.default_rng(0)
    out = []
    for _ in range(2):
        reached = rng.random(SPEC.size) < 0.8
        w = np.where(reached, rng.random(SPEC.size), 0).astype(np.float32)
        f = np.where(reached, rng.uniform(0, 30, SPEC.size), 0).astype(np.float32)
        out.append(TableArrays(reached, w, f, SPEC))
    return out


def _T_w_a(v):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("XZX", v[3:]).as_matrix()
    T[:3, 3] = v[:3]
    return T


def _objective(tables, terms=(), grasp_free=None, grasp_fixed=None, T_o_e=None, free=None, fixed=None):
    folded = [fold_bin_scores(t.reached, t.w_max, t.payload_at_w, SPEC, weight_per_arm_n=WEIGHT) for t in tables]
    T_w_o = np.tile(np.eye(4), (4, 1, 1))
    T_w_o[:, :3, 3] = [[0.0, 0.0, 0.0], [0.1, 0.05, 0.02], [0.25, 0.1, 0.05], [0.35, 0.12, 0.05]]
    T_w_o[2:, :3, :3] = Rotation.from_euler("z", 0.4).as_matrix()
    if T_o_e is None:
        T_o_e = np.stack([np.eye(4), np.eye(4)])
        T_o_e[0, :3, 3], T_o_e[1, :3, 3] = [0.0, -0.2, 0.0], [0.0, 0.2, 0.0]
        T_o_e[1, :3, :3] = Rotation.from_euler("x", math.pi).as_matrix()
    if free is None:
        free = np.zeros((2, 6), bool)
        free[:, [0, 1, 4]] = True  # x, y, yaw
    fixed = np.zeros((2, 6)) if fixed is None else fixed
    obj = make_objective(folded, [0, 1], T_w_o, T_o_e, fixed, free, design_terms=terms, grasp_free=grasp_free,
                         grasp_fixed=grasp_fixed)
    names = tuple(dict.fromkeys(c for t in terms for c in t.channels))
    ch = {n: tuple((jnp.asarray(a), jnp.asarray(b)) for a, b in (table_channel(n, t, WEIGHT) for t in tables))
          for n in names if n != "velocity_ellipsoid"}
    fill = tuple((n, fill_value(n, WEIGHT)) for n in ch)
    return obj.replace(channels=ch, channel_fill=fill), T_w_o, T_o_e


def _ref_bins(T_w_o, T_o_e, designs):
    """Flat bins (P, K, A) and inside (P, K, A) of Eq. 4.6 in NumPy (the binning rule is the tables')."""
    P, K, A = len(designs), len(T_w_o), len(T_o_e)
    T_a_e = np.zeros((P, K, A, 4, 4))
    for p in range(P):
        for i in range(A):
            T_a_e[p, :, i] = np.linalg.inv(_T_w_a(designs[p, i])) @ T_w_o @ T_o_e[i]
    q = jax.jit(pose_bins, static_argnums=0)(SPEC, jnp.asarray(T_a_e, jnp.float32))
    return np.asarray(q.flat), np.asarray(q.inside)


def test_worst_payload_and_manipulability_against_numpy(tables):
    terms = (PathPayload(weight_per_n=0.5), PathManipulability(weight=2.0))
    obj, T_w_o, T_o_e = _objective(tables, terms)
    rng = np.random.default_rng(1)
    x = rng.uniform([-0.6, -0.6, -3, -0.6, -0.6, -3], [0.6, 0.6, 3, 0.6, 0.6, 3], (64, 6)).astype(np.float32)
    got = [np.asarray(v) for v in jax.jit(design_term_columns)(obj, jnp.asarray(x))]
    designs = np.zeros((64, 2, 6))
    designs[:, 0, [0, 1, 4]], designs[:, 1, [0, 1, 4]] = x[:, :3], x[:, 3:]
    flat, inside = _ref_bins(T_w_o, T_o_e, designs)
    margin = np.full(flat.shape, -WEIGHT)
    wsc = np.zeros(flat.shape)
    for i, t in enumerate(tables):
        f = flat[..., i]
        ok = inside[..., i] & t.reached[np.where(inside[..., i], f, 0)]
        margin[..., i] = np.where(ok, t.payload_at_w[f] - WEIGHT, -WEIGHT)
        wsc[..., i] = np.where(ok, t.w_max[f] / t.w_max[t.reached].max(), 0.0)
    np.testing.assert_allclose(got[0], 0.5 * margin.min((1, 2)), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(got[1], 2.0 * wsc.min((1, 2)), rtol=1e-5, atol=1e-6)
    assert np.ptp(got[0]) > 1 and np.any(got[0] > 0)  # not all unreached


def test_velocity_transmission_is_the_singular_value_along_a_direction():
    rng = np.random.default_rng(2)
    J = rng.normal(size=(50, 3, 7))
    U, s, _ = np.linalg.svd(J)
    M = np.linalg.inv(J @ np.swapaxes(J, 1, 2))
    M6 = M[:, [0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]]
    for k in range(3):
        np.testing.assert_allclose(np.asarray(transmission(jnp.asarray(M6), jnp.asarray(U[:, :, k]))), s[:, k], rtol=1e-4)
    u = rng.normal(size=(50, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    t = np.asarray(transmission(jnp.asarray(M6), jnp.asarray(u)))
    assert np.all(t >= s[:, -1] * (1 - 1e-4)) and np.all(t <= s[:, 0] * (1 + 1e-4))


def test_velocity_channel_against_pinocchio(kaa):
    """Each bin's ellipsoid is (J_v J_v^T)^-1 of the sample of largest manipulability that
    fell in it (Jacobians and poses from Pinocchio, selection in NumPy)."""
    import pinocchio as pin

    from jaxsoft.robot.registry import robot_urdf

    spec = TableSpec(lower=(-0.4, -1.5, -1.4), upper=(2.0, 1.5, 1.4), d_xyz=(0.4, 0.4, 0.4), d_rot=math.radians(120))
    n, block = 4096, 2048
    flat, M = velocity_channel(kaa, spec, n_samples=n, block=block, seed=3)
    from jaxsoft.placement.channels import sample_block

    lo, hi = (np.asarray(v, np.float32) for v in kaa.sampling_limits())
    q = np.concatenate([np.asarray(sample_block(jax.random.key(3), b, block, lo, hi)) for b in range(n // block)])
    model = pin.buildModelFromXML(robot_urdf("kaa"))
    data = model.createData()
    tip = model.getFrameId("tip")
    T = np.zeros((n, 4, 4))
    Ms, ws = np.zeros((n, 3, 3)), np.zeros(n)
    for k in range(n):
        qk = q[k].astype(float)
        pin.framesForwardKinematics(model, data, qk)
        J = pin.computeFrameJacobian(model, data, qk, tip, pin.LOCAL_WORLD_ALIGNED)
        T[k] = data.oMf[tip].homogeneous
        Ms[k] = np.linalg.inv(J[:3] @ J[:3].T)
        ws[k] = abs(np.linalg.det(J))
    b = jax.jit(pose_bins, static_argnums=0)(spec, jnp.asarray(T, jnp.float32))
    bf, bi = np.asarray(b.flat), np.asarray(b.inside)
    ref = {}
    for k in np.flatnonzero(bi):
        if bf[k] not in ref or ws[k] > ws[ref[bf[k]]]:
            ref[bf[k]] = k
    assert sorted(ref) == flat.tolist()
    for j, f in enumerate(flat):
        Mr = Ms[ref[f]]
        np.testing.assert_allclose(M[j], Mr[[0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]], rtol=2e-3,
                                   atol=2e-3 * np.abs(Mr).max())


def test_velocity_term_against_numpy(tables):
    """The term's worst transmission along each arm's tip path (directions from central
    differences of the tip targets, turned into the base frame), from a hand-made channel."""
    rng = np.random.default_rng(4)
    term = VelocityTransmission(weight=3.0)
    obj, T_w_o, T_o_e = _objective(tables, (term,))
    chans = []
    for t in tables:
        flat = np.flatnonzero(t.reached).astype(np.int32)
        A = rng.normal(size=(flat.size, 3, 3))
        M = A @ np.swapaxes(A, 1, 2) + 0.1 * np.eye(3)
        chans.append((flat, M[:, [0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]].astype(np.float32)))
    obj = obj.replace(channels={"velocity_ellipsoid": tuple((jnp.asarray(a), jnp.asarray(b)) for a, b in chans)},
                      channel_fill=(("velocity_ellipsoid", tuple(fill_value("velocity_ellipsoid", WEIGHT).tolist())),))
    x = rng.uniform([-0.6, -0.6, -3, -0.6, -0.6, -3], [0.6, 0.6, 3, 0.6, 0.6, 3], (32, 6)).astype(np.float32)
    got, = jax.jit(design_term_columns)(obj, jnp.asarray(x))
    designs = np.zeros((32, 2, 6))
    designs[:, 0, [0, 1, 4]], designs[:, 1, [0, 1, 4]] = x[:, :3], x[:, 3:]
    flat, inside = _ref_bins(T_w_o, T_o_e, designs)
    p_w_e = (T_w_o[None] @ T_o_e[:, None])[..., :3, 3]  # (A, K, 3)
    d = np.gradient(p_w_e, axis=1)  # central differences, one-sided at the ends
    u = d / np.linalg.norm(d, axis=-1, keepdims=True)
    ref = np.zeros(32)
    for p in range(32):
        vals = []
        for i in range(2):
            R = _T_w_a(designs[p, i])[:3, :3]
            lookup = dict(zip(chans[i][0].tolist(), range(chans[i][0].size)))
            for k in range(4):
                j = lookup.get(int(flat[p, k, i])) if inside[p, k, i] else None
                m6 = chans[i][1][j] if j is not None else fill_value("velocity_ellipsoid", WEIGHT)
                M = m6[[0, 1, 2, 1, 3, 4, 2, 4, 5]].reshape(3, 3)
                ua = R.T @ u[i, k]
                vals.append(1.0 / math.sqrt(ua @ M @ ua))
        ref[p] = 3.0 * min(vals)
    np.testing.assert_allclose(np.asarray(got), ref, rtol=1e-4)


def test_grasp_variables_match_offset_fixed_grasps(tables):
    """With free grasp variables the objective of a design equals the fixed-grasp
    objective whose grasps are the design's, offset in NumPy (translations along and
    rotations about the object's axes at the grasp point)."""
    gfree = np.zeros((2, 6), bool)
    gfree[0, [1, 4]] = True  # arm 0: along y, roll about y
    gfree[1, [0, 5]] = True  # arm 1: along x, about z
    gfixed = np.zeros((2, 6))
    gfixed[1, 3] = 0.3  # a fixed 0.3 rad rotation about x for arm 1
    obj, T_w_o, T_o_e = _objective(tables, grasp_free=gfree, grasp_fixed=gfixed)
    assert obj.n_free == 10 and obj.grasps_free
    rng = np.random.default_rng(5)
    x = rng.uniform(-0.5, 0.5, (16, 10)).astype(np.float32)
    got = np.asarray(jax.jit(pose_values)(obj, jnp.asarray(x)))
    Tg = np.asarray(design_grasps(obj, jnp.asarray(x)))
    for p in range(16):
        g = np.zeros((2, 6))
        g[0, [1, 4]], g[1, [0, 5]] = x[p, 6:8], x[p, 8:10]
        g[1, 3] = 0.3
        T_ref = np.stack([np.eye(4)] * 2)
        for i in range(2):
            T_ref[i, :3, :3] = Rotation.from_euler("xyz", g[i, 3:]).as_matrix() @ T_o_e[i, :3, :3]
            T_ref[i, :3, 3] = T_o_e[i, :3, 3] + g[i, :3]
        np.testing.assert_allclose(Tg[p], T_ref, atol=1e-6)
        fixed = np.zeros((2, 6))
        fixed[0, [0, 1, 4]], fixed[1, [0, 1, 4]] = x[p, :3], x[p, 3:6]
        ref_obj, _, _ = _objective(tables, T_o_e=T_ref, free=np.zeros((2, 6), bool) | (np.arange(6) == 2),
                                   fixed=fixed)
        ref = np.asarray(jax.jit(pose_values)(ref_obj, jnp.zeros((1, 2), jnp.float32)))[0]
        np.testing.assert_allclose(got[p], ref, atol=1e-5)
