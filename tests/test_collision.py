"""Collision geometry: capsule distances against a brute-force point-sampling reference and
MuJoCo's collision detection on the same geometry; arm capsules against Pinocchio's
collision model; clearances along a path against closed forms; the [collision] config."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxsoft.collision import (Boxes, Capsules, HalfSpaces, arm_capsules, capsule_box, capsule_capsule,
                               capsule_halfspace, clearance_summary, collision_from_dict, collision_to_dict,
                               path_clearance, posed_capsules)
from jaxsoft.collision.check import ArmBody, ClearanceSummary
from jaxsoft.collision.scene import CollisionSettings
from jaxsoft.collision.arm_model import BASE_FRAME, FITTED_RADIUS_M, fitted_radii
from jaxsoft.errors import ConfigError
from jaxsoft.geometry_np import pose_xyz_euler, random_rotation

_cc = jax.jit(capsule_capsule)
_cb = jax.jit(capsule_box)

coord = st.floats(-1.0, 1.0, allow_nan=False, width=32)
vec3 = st.tuples(coord, coord, coord).map(np.array)
radius = st.floats(0.0, 0.2, allow_nan=False)


def brute_segment_distance(p1, q1, p2, q2, n=401):
    """Min distance over an n x n grid of points on the two segments, and its error bound."""
    s = np.linspace(0.0, 1.0, n)
    P = p1 + s[:, None] * (q1 - p1)
    Q = p2 + s[:, None] * (q2 - p2)
    d = np.linalg.norm(P[:, None] - Q[None], axis=-1).min()
    bound = (np.linalg.norm(q1 - p1) + np.linalg.norm(q2 - p2)) / (2 * (n - 1))
    return d, bound


def np_box_sdf(x, half):
    q = np.abs(x) - half
    return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(-1), 0.0)


@settings(max_examples=60, deadline=None)
@given(vec3, vec3, vec3, vec3, radius, radius)
def test_capsule_capsule_against_point_sampling(p1, q1, p2, q2, r1, r2):
    d = float(_cc(Capsules(p1, q1, r1), Capsules(p2, q2, r2)))
    ref, bound = brute_segment_distance(p1, q1, p2, q2)
    ref -= r1 + r2
    assert d <= ref + 2e-5  # the sampled pairs include the true minimum's neighbours ...
    assert d >= ref - bound - 2e-5  # ... within the grid's resolution


def test_capsule_capsule_parallel_and_degenerate():
    c = Capsules(np.array([[0.0, 0, 0], [0, 0, 0], [0, 0, 0]]), np.array([[1.0, 0, 0], [1, 0, 0], [0, 0, 0]]),
                 np.zeros(3))
    o = Capsules(np.array([[0.5, 0.3, 0], [2.0, 0, 0], [0, 0, 0.7]]), np.array([[3.0, 0.3, 0], [3.0, 0, 0], [0, 0, 0.7]]),
                 np.array([0.1, 0.0, 0.2]))
    np.testing.assert_allclose(np.asarray(_cc(c, o)), [0.2, 1.0, 0.5], atol=1e-6)


@settings(max_examples=30, deadline=None)
@given(vec3, vec3, radius, vec3, st.tuples(*[st.floats(0.02, 0.6)] * 3).map(np.array), st.integers(0, 2**31 - 1))
def test_capsule_box_against_point_sampling(p, q, r, c, size, seed):
    R = random_rotation(np.random.default_rng(seed))
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, c
    half = 0.5 * size
    d = float(_cb(Capsules(p, q, r), Boxes(T, half)))
    t = np.linspace(0.0, 1.0, 4001)
    x = (p + t[:, None] * (q - p) - c) @ R  # points of the segment in the box frame
    ref = np_box_sdf(x, half).min() - r
    step = np.linalg.norm(q - p) / 4000
    assert ref - step - 2e-5 <= d <= ref + 2e-5
    # Separated: also sampled on the box's surface (no closed-form point-box distance used).
    if ref > 0.05:
        g = [np.linspace(-h, h, 41) for h in half]
        G = np.stack(np.meshgrid(*g, indexing="ij"), -1).reshape(-1, 3)
        G = G[np.any(np.isclose(np.abs(G), half), axis=1)] @ R.T + c
        seg = p + np.linspace(0, 1, 201)[:, None] * (q - p)
        brute = np.linalg.norm(seg[:, None] - G[None], axis=-1).min() - r
        cell = np.linalg.norm(size) / 40 + np.linalg.norm(q - p) / 200
        assert brute - cell - 1e-5 <= d <= brute + 1e-5


def test_capsule_halfspace_closed_form():
    c = Capsules(np.array([[0.0, 0, 1.0], [0, 0, -0.2]]), np.array([[1.0, 0, 0.5], [0, 0, 1.0]]), np.array([0.1, 0.1]))
    h = HalfSpaces(np.array([0.0, 0.0, 1.0]), np.array(0.0))
    np.testing.assert_allclose(np.asarray(capsule_halfspace(c, h)), [0.4, -0.3], atol=1e-6)


def _mujoco_distance(xml_geoms, distmax=5.0):
    mujoco = pytest.importorskip("mujoco")
    m = mujoco.MjModel.from_xml_string(f"<mujoco><worldbody>{xml_geoms}</worldbody></mujoco>")
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    return mujoco.mj_geomDistance(m, d, 0, 1, distmax, None)


def _quat_wxyz(R):
    from jaxsoft.geometry_np import matrix_to_quat

    return matrix_to_quat(R)


def _agrees_with_mujoco(d, ref) -> bool:
    """Our distance ``d`` is MuJoCo's ``ref`` where the shapes are apart, else it says contact;
    True when they are apart."""
    if ref > 0:
        assert d == pytest.approx(ref, abs=2e-5)
        return True
    assert d < 1e-5
    return False


def test_capsule_distances_match_mujoco():
    rng = np.random.default_rng(3)
    fmt = lambda v: " ".join(f"{x:.9g}" for x in v)  # noqa: E731
    n_sep = 0
    for k in range(40):
        p1, q1, p2, q2 = rng.uniform(-1, 1, (4, 3))
        r1, r2 = rng.uniform(0.02, 0.2, 2)
        ref = _mujoco_distance(f"<geom type='capsule' fromto='{fmt(p1)} {fmt(q1)}' size='{r1:.9g}'/>"
                               f"<geom type='capsule' fromto='{fmt(p2)} {fmt(q2)}' size='{r2:.9g}'/>")
        n_sep += _agrees_with_mujoco(float(_cc(Capsules(p1, q1, r1), Capsules(p2, q2, r2))), ref)
        c = rng.uniform(-1, 1, 3)
        half = rng.uniform(0.05, 0.4, 3)
        R = random_rotation(rng)
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, c
        ref = _mujoco_distance(f"<geom type='capsule' fromto='{fmt(p1)} {fmt(q1)}' size='{r1:.9g}'/>"
                               f"<geom type='box' pos='{fmt(c)}' quat='{fmt(_quat_wxyz(R))}' size='{fmt(half)}'/>")
        n_sep += _agrees_with_mujoco(float(_cb(Capsules(p1, q1, r1), Boxes(T, half))), ref)
    assert n_sep > 40  # most random pairs are apart: the comparison is not vacuous


def test_capsule_distance_gradients_are_finite():
    def f(p):
        c = Capsules(p, p + jnp.array([1.0, 0.0, 0.0]), 0.1)
        return capsule_capsule(c, Capsules(jnp.zeros(3), jnp.array([0.0, 1.0, 0.0]), 0.1)) + capsule_box(
            c, Boxes(jnp.eye(4), jnp.full(3, 0.2)))

    x0 = jnp.array([0.3, 0.5, 0.7])
    g = jax.jit(jax.grad(f))(x0)
    assert np.all(np.isfinite(np.asarray(g)))
    eps = 1e-3
    fd = jax.jit(jax.vmap(lambda e: (f(x0 + eps * e) - f(x0 - eps * e)) / (2 * eps)))(jnp.eye(3))
    np.testing.assert_allclose(np.asarray(g), np.asarray(fd), atol=2e-2)


# ------------------------------------------------------------------------ arm models


def test_baxter_capsules_follow_pinocchio_geometry(baxter):
    """Every cylinder of Baxter's left-arm chain, posed by our kinematics, has its ends
    where Pinocchio's collision model puts that cylinder's axis ends."""
    import pinocchio as pin
    from pathlib import Path

    from jaxsoft.robot.registry import robot_path

    caps = arm_capsules(baxter, "baxter_left")
    assert any(f == BASE_FRAME for f in caps.frame) and any(caps.holds)
    assert not any("right_" in n or n.startswith("r_gripper") or n.startswith("head") for n in caps.names)
    urdf = str(robot_path("baxter_left"))
    model = pin.buildModelFromUrdf(urdf)
    geom = pin.buildGeomFromUrdf(model, urdf, pin.GeometryType.COLLISION,
                                 package_dirs=[str(p) for p in Path(urdf).parents])
    q = np.random.default_rng(0).uniform(*baxter.sampling_limits())
    full = pin.neutral(model)
    for k, name in enumerate(baxter.joint_names):
        jm = model.joints[model.getJointId(name)]
        full[jm.idx_q] = q[k]
    data, gdata = model.createData(), geom.createData()
    pin.forwardKinematics(model, data, full)
    pin.updateGeometryPlacements(model, data, geom, gdata)
    T_w_base = data.oMf[model.getFrameId("base", pin.FrameType.BODY)].homogeneous
    posed = posed_capsules(caps, baxter, np.eye(4), q.astype(np.float32))
    checked = 0
    for i, n in enumerate(caps.names):
        if not geom.existGeometryName(n):  # a mesh covered by several capsules, name[k]
            continue
        g = geom.getGeometryId(n)
        obj = geom.geometryObjects[g]
        if type(obj.geometry).__name__ != "Cylinder":
            continue
        M = np.linalg.inv(T_w_base) @ gdata.oMg[g].homogeneous
        h = obj.geometry.halfLength
        ends = [M[:3, :3] @ [0, 0, s * h] + M[:3, 3] for s in (-1, 1)]
        np.testing.assert_allclose(np.asarray(posed.a[i]), ends[0], atol=2e-5)
        np.testing.assert_allclose(np.asarray(posed.b[i]), ends[1], atol=2e-5)
        assert float(caps.radius[i]) == pytest.approx(obj.geometry.radius)
        checked += 1
    assert checked >= 9


def test_soft_arm_capsules_are_its_inflated_links(kaa):
    from jaxsoft.robot.registry import robot_settings

    geometry, _ = robot_settings("kaa", "geometry")
    caps = arm_capsules(kaa, "kaa")
    np.testing.assert_allclose(np.asarray(caps.radius), geometry["link_radius_m"], rtol=1e-6)
    posed = posed_capsules(caps, kaa, np.eye(4), np.zeros(kaa.n_joints, np.float32))
    ends = np.cumsum([0.0] + list(geometry["link_length_m"]))
    np.testing.assert_allclose(np.asarray(posed.a)[:, 0], ends[:-1], atol=1e-6)
    np.testing.assert_allclose(np.asarray(posed.b)[:, 0], ends[1:], atol=1e-6)
    assert caps.holds == (False,) * 5 + (True,)


def test_urdf_without_collision_geometry_gets_fitted_capsules(tmp_path):
    from jaxsoft import load_robot
    from jaxsoft.robot.registry import robot_urdf

    path = tmp_path / "arm.urdf"
    path.write_text(robot_urdf("kaa"))  # generated: inertias, no <collision>
    robot = load_robot(str(path))
    caps = arm_capsules(robot, str(path))
    assert "fitted" in caps.source
    np.testing.assert_allclose(np.asarray(caps.radius), fitted_radii(robot), rtol=1e-6)
    assert np.all((np.asarray(caps.radius) >= FITTED_RADIUS_M[0]) & (np.asarray(caps.radius) <= FITTED_RADIUS_M[1]))


# --------------------------------------------------------------- clearances on a path


def _facing_kaas(kaa, D):
    """Two straight Kaas (q = 0) on the x axis, the second at x = D turned to face the first."""
    caps = arm_capsules(kaa, "kaa")
    bodies = [ArmBody(kaa, caps), ArmBody(kaa, caps)]
    T = np.stack([np.eye(4), pose_xyz_euler(np.array([D, 0.0, 0.0]), np.array([0.0, math.pi, 0.0]))])
    q = np.zeros((3, kaa.n_joints))
    return bodies, T, [q, q]


def test_path_clearance_closed_form(kaa):
    from jaxsoft.collision.scene import CollisionSettings, Obstacle

    bodies, T, qs = _facing_kaas(kaa, 4.5)
    Ts = np.stack([T, _facing_kaas(kaa, 3.9)[1]])  # two designs: the second's arms overlap
    T_w_o = np.tile(np.eye(4), (3, 1, 1))
    T_w_o[:, :3, 3] = [[1.0, 0.0, 1.0], [1.0, 0.0, 0.8], [1.0, 0.0, 0.5]]  # a box coming down over the first arm
    box = Obstacle("box", "shelf", tuple(map(tuple, pose_xyz_euler(np.array([1.0, 0.0, -0.6]), np.zeros(3)).tolist())),
                   (0.5, 0.5, 0.2))
    col = CollisionSettings((box, Obstacle("floor", "floor", z_m=-0.3)), tuple(map(tuple, np.eye(4).tolist())),
                            (0.2, 0.2, 0.2), margin_m=0.05)
    cb = path_clearance(bodies, Ts, [np.stack([q, q]) for q in qs], T_w_o, col)
    assert float(cb.min_clearance()[1]) < 0
    c = jax.tree_util.tree_map(lambda x: x[0], cb)
    # Tips at x = 2.0 and 2.5, last links r = 0.06: 0.5 - 0.12 apart.
    np.testing.assert_allclose(np.asarray(c.arm_arm[:, 0, 1]), 0.38, atol=1e-5)
    assert np.all(np.isinf(np.asarray(c.arm_arm[:, 0, 0])))
    # Object (0.2 m cube, x 0.9..1.1) at heights 1.0, 0.8, 0.5 over link3 (r 0.09, x 0.7..1.1).
    np.testing.assert_allclose(np.asarray(c.arm_object[:, 0]), [0.81, 0.61, 0.31], atol=1e-5)
    # Scene: the shelf's top at z = -0.5 under link2..3 (r 0.1 and 0.09) of the first arm: 0.4; the floor at -0.3: 0.2.
    np.testing.assert_allclose(np.asarray(c.arm_scene[:, 0]), 0.2, atol=1e-5)
    s = clearance_summary(bodies, ("a", "b"), T, qs, T_w_o, col)
    assert s.arm_pairs[0].clearance_m == pytest.approx(0.38, abs=1e-5)
    assert s.arm_pairs[0].where == ("link6", "link6")
    assert s.arm_scene[0].b == "floor" and not s.collides
    assert ClearanceSummary.from_dict(s.to_dict()) == s


def test_collision_config_round_trip_and_errors():
    from jaxsoft.placement.config import _parse_pose, _pose_dict

    d = {"margin_m": 0.02, "object": {"size_m": [0.05, 1.0, 0.02]},
         "obstacles": [{"kind": "floor", "z_m": -0.9},
                       {"kind": "table", "name": "bench", "center_xy_m": [0.8, 0.0], "size_m": [1.2, 0.8],
                        "top_z_m": -0.3},
                       {"kind": "box", "center": {"xyz": [0, 1, 0], "euler_xzx_deg": [0, 30, 0]}, "size_m": [1, 1, 1]}]}
    c = collision_from_dict(d, "t.toml", _parse_pose)
    assert [o.kind for o in c.obstacles] == ["floor", "box", "box"]
    bench = c.obstacles[1]
    assert np.asarray(bench.T_w_b)[2, 3] == pytest.approx(-0.325) and bench.size_m == (1.2, 0.8, 0.05)
    assert collision_from_dict(collision_to_dict(c, _pose_dict), "t.toml", _parse_pose) == c
    for bad, field in [({"obstacles": [{"kind": "wall"}]}, "collision.obstacles[0].kind"),
                       ({"obstacles": [{"kind": "box", "size_m": [1, 1, 1]}]}, "collision.obstacles[0].center"),
                       ({"obstacles": [{"kind": "floor", "z": 0}]}, "collision.obstacles[0].z"),
                       ({"object": {"size_m": [1, -1, 1]}}, "collision.object.size_m"),
                       ({"margin_m": -1}, "collision.margin_m")]:
        with pytest.raises(ConfigError) as e:
            collision_from_dict(bad, "t.toml", _parse_pose)
        assert e.value.field == field and "t.toml" in str(e.value)


def test_task_config_reads_and_writes_its_collision_table():
    from jaxsoft.placement.config import read_toml, task_from_dict, task_to_dict

    d = read_toml("configs/exp1_kaa_baxter.toml")
    assert task_from_dict(d, "exp1.toml").collision == CollisionSettings()
    d["collision"] = {"margin_m": 0.01, "obstacles": [{"kind": "floor", "z_m": -0.9}]}
    t = task_from_dict(d, "exp1.toml")
    assert t.collision.margin_m == 0.01 and t.collision.obstacles[0].z_m == -0.9
    assert task_from_dict(task_to_dict(t), "again.toml").collision == t.collision
    d["collision"] = {"obstacle": []}
    with pytest.raises(ConfigError) as e:
        task_from_dict(d, "exp1.toml")
    assert e.value.field == "collision.obstacle"
