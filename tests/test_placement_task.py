"""Task configs: the shipped configs parse, object poses are generated right, and bad input
gets an error naming the file and the field."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from task_toml import KAA_ARM, check_toml_file_errors, path_task

from jaxsoft.errors import ConfigError
from jaxsoft.geometry_np import is_rigid, pose_xyz_euler
from jaxsoft.placement.config import load_task
from jaxsoft.placement.poses import grid_poses, path_poses

_CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs"
# The placement configs: thesis experiments 1-6 (Table 4.2) and the Ch. 5 board trajectories.
CONFIGS = sorted(list(_CONFIG_DIR.glob("exp[0-9]_*.toml")) + list(_CONFIG_DIR.glob("board_*.toml")))

GOOD = path_task("t", 1.0, 5, "{ xyz = [0.0, 0.0, 0.0] }",
                 "{ xyz = [0.4, 0.0, 0.5], euler_xzx_deg = [0.0, -90.0, 0.0] }") + KAA_ARM


def write(tmp_path, text, name="task.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_shipped_configs_parse():
    assert len(CONFIGS) >= 8, CONFIGS
    for path in CONFIGS:
        task = load_task(path)
        assert task.n_free > 0 and task.n_poses >= 1
        assert path.read_text().lstrip().startswith("#"), f"{path.name} must say what it reproduces"
        for a in task.arms:
            assert is_rigid(a.T_o_e)
            assert not a.tilts  # the thesis's bases are upright (payload tables valid)


def test_good_config_and_path_generation(tmp_path):
    task = load_task(write(tmp_path, GOOD))
    assert task.n_arms == 1 and task.n_poses == 5 and task.n_free == 3
    a = task.arms[0]
    assert a.base[4].free and a.base[4].lower == pytest.approx(-math.pi)
    assert a.base[2].value == 0.0 and not a.base[2].free
    T = task.object_poses
    np.testing.assert_allclose(T[:, :3, 3], np.linspace([0, 0, 0], [0.4, 0, 0.5], 5), atol=1e-12)
    # slerp: equal angle steps about z, -90 deg in total (XZX b is about z)
    ang = [Rotation.from_matrix(t[:3, :3]).as_rotvec()[2] for t in T]
    np.testing.assert_allclose(np.degrees(ang), np.linspace(0, -90, 5), atol=1e-4)


def test_overrides_validated(tmp_path):
    task = load_task(write(tmp_path, GOOD))
    t2 = task.with_settings(population=50, seed=7, generations=None)
    assert t2.settings.population == 50 and t2.settings.seed == 7 and t2.settings.generations == 200
    with pytest.raises(ConfigError, match="population"):
        task.with_settings(population=2)


def test_grid_poses_span_the_cube():
    T = grid_poses(pose_xyz_euler([1.0, 0.0, 0.5], [0, 0, 0]), np.array([0.5, 0.5, 0.5]), (11, 11, 11))
    assert T.shape == (1331, 4, 4)
    np.testing.assert_allclose(T[:, :3, 3].min(0), [0.75, -0.25, 0.25])
    np.testing.assert_allclose(T[:, :3, 3].max(0), [1.25, 0.25, 0.75])
    assert len(np.unique(np.round(T[:, :3, 3], 9), axis=0)) == 1331


def test_path_single_pose():
    T0 = pose_xyz_euler([1, 2, 3], [0.1, 0.2, 0.3])
    np.testing.assert_allclose(path_poses(T0, T0, 1)[0], T0)


@pytest.mark.parametrize("edit, field", [
    (("z = 0.0", "z = 0.0\nq = 1"), "arms[0].base.q"),                          # unknown field
    (("object_mass_kg = 1.0", "object_mass_kg = 1.0\ncolour = 'red'"), "colour"),
    (('robot = "kaa"', "robot = 3"), "arms[0].robot"),                             # wrong type
    (("n = 5", 'n = "five"'), "poses.n"),
    (("x = [-2.0, 0.0]", "x = [1.0, 0.0]"), "arms[0].base.x"),                     # min > max
    (("x = [-2.0, 0.0]", "x = [-2.0]"), "arms[0].base.x"),
    (("x = [-2.0, 0.0]", "x = [-2.0, 1e300]"), "arms[0].base.x"),                  # absurd: a typo
    (('robot = "kaa"', 'robot = "kraken"'), "arms[0].robot"),
    (("object_mass_kg = 1.0", "object_mass_kg = -1.0"), "object_mass_kg"),
    (('kind = "path"', 'kind = "spiral"'), "poses.kind"),
    (("x = [-2.0, 0.0]\ny = [-2.0, 0.0]", "x = 0.0\ny = 0.0"), None),               # see below
])
def test_bad_configs_name_file_and_field(tmp_path, edit, field):
    text = GOOD.replace(*edit)
    if field is None:  # no free variable at all
        text = text.replace("b_deg = [-180.0, 180.0]", "b_deg = 0.0")
        field = "arms[*].base"
    p = write(tmp_path, text)
    with pytest.raises(ConfigError) as exc:
        load_task(p)
    msg = str(exc.value)
    assert str(p) in msg and f"'{field}'" in msg, msg


def test_arms_of_the_wrong_type_are_not_called_missing(tmp_path):
    import tomllib

    from jaxsoft.placement.config import task_from_dict

    data = tomllib.loads(GOOD)
    with pytest.raises(ConfigError, match="field 'arms': expected \\[\\[arms\\]\\] tables .*got int"):
        task_from_dict(data | {"arms": 5}, "t.toml")
    with pytest.raises(ConfigError, match="field 'arms': missing"):
        task_from_dict({k: v for k, v in data.items() if k != "arms"}, "t.toml")


def test_grasp_not_rigid(tmp_path):
    bad = 'grasp = { matrix = [[1, 0, 0, 0], [0, 2, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]] }'
    p = write(tmp_path, GOOD.replace('grasp = { xyz = [0.0, -0.25, 0.0], euler_xzx_deg = [0.0, 90.0, 0.0] }', bad))
    with pytest.raises(ConfigError, match=r"arms\[0\]\.grasp\.matrix.*not a rigid"):
        load_task(p)


def test_tilting_base_with_payload_refused_or_flagged(tmp_path):
    tilt = GOOD.replace("z = 0.0", "z = 0.0\na_deg = [-30.0, 30.0]")
    with pytest.raises(ConfigError, match="upright"):
        load_task(write(tmp_path, tilt))
    # a fixed tilt is a tilt too
    with pytest.raises(ConfigError, match="upright"):
        load_task(write(tmp_path, GOOD.replace("z = 0.0", "z = 0.0\nc_deg = 20.0")))
    # accepted and flagged with allow_tilt, accepted without payload when massless
    t = load_task(write(tmp_path, tilt.replace("z = 0.0", "z = 0.0\nallow_tilt = true")))
    assert t.arms[0].tilts and t.arms[0].allow_tilt
    t = load_task(write(tmp_path, tilt.replace("object_mass_kg = 1.0", "object_mass_kg = 0.0")))
    assert t.arms[0].tilts


def test_missing_file_and_bad_toml(tmp_path):
    check_toml_file_errors(load_task, tmp_path / "nope.toml", write(tmp_path, "x = ["))


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_angle = st.floats(-math.pi, math.pi, allow_nan=False)
_coord = st.floats(-2.0, 2.0, allow_nan=False)


@settings(max_examples=40, deadline=None)
@given(st.tuples(_coord, _coord, _coord), st.tuples(_angle, _angle, _angle),
       st.tuples(_coord, _coord, _coord), st.tuples(_angle, _angle, _angle), st.integers(2, 25))
def test_path_poses_properties(p0, e0, p1, e1, n):
    """Rigid poses, exact end points, constant translation steps and equal rotation steps
    along one geodesic (slerp), for any start and end."""
    T0, T1 = pose_xyz_euler(p0, e0), pose_xyz_euler(p1, e1)
    T = path_poses(T0, T1, n)
    assert T.shape == (n, 4, 4) and all(is_rigid(t) for t in T)
    np.testing.assert_allclose(T[0], T0, atol=1e-9)
    np.testing.assert_allclose(T[-1], T1, atol=1e-9)
    np.testing.assert_allclose(np.diff(T[:, :3, 3], axis=0), np.broadcast_to((T1[:3, 3] - T0[:3, 3]) / (n - 1), (n - 1, 3)),
                               atol=1e-9)
    steps = [Rotation.from_matrix(a[:3, :3].T @ b[:3, :3]).magnitude() for a, b in zip(T[:-1], T[1:])]
    total = Rotation.from_matrix(T0[:3, :3].T @ T1[:3, :3]).magnitude()
    np.testing.assert_allclose(steps, total / (n - 1), atol=1e-6)


def assert_same_task(a, b):
    """Field by field, exactly (arrays bit for bit), but for the source file."""
    import dataclasses

    assert (a.name, a.description, a.object_mass_kg, a.settings, a.poses_kind) == \
           (b.name, b.description, b.object_mass_kg, b.settings, b.poses_kind)
    np.testing.assert_array_equal(a.object_poses, b.object_poses)
    assert len(a.arms) == len(b.arms)
    for x, y in zip(a.arms, b.arms):
        np.testing.assert_array_equal(x.T_o_e, y.T_o_e)
        assert dataclasses.replace(x, T_o_e=None) == dataclasses.replace(y, T_o_e=None)


POSES_PATH = GOOD[GOOD.index("[poses]"):GOOD.index("[[arms]]")]


@pytest.mark.parametrize("config", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_save_task_round_trips_every_shipped_config(config, tmp_path):
    from jaxsoft.placement.config import save_task, task_from_dict, task_to_dict

    task = load_task(config)
    saved = load_task(save_task(task, tmp_path / "saved.toml"))
    assert_same_task(task, saved)
    assert saved.pose_set.kind == task.pose_set.kind  # a path stays a path (start, end, n), not K matrices
    assert task_to_dict(saved) == task_to_dict(task)
    assert_same_task(task_from_dict(task_to_dict(task)), task)


def test_save_task_round_trips_odd_values(tmp_path):
    from jaxsoft.placement.config import save_task, task_to_dict

    text = (GOOD.replace("b_deg = [-180.0, 180.0]", "b_deg = [-33.3, 71.7]\nc_deg = 0.1")
            .replace("object_mass_kg = 1.0", "object_mass_kg = 0.0")
            .replace('name = "kaa"', 'name = "kaa \\"left\\" ünï"')
            + "[arms.table]\nd_xyz_m = 0.2\nd_rot_deg = 45.0\nlower_m = [-1.0, -1.0, -1.0]\n")
    task = load_task(write(tmp_path, text))
    assert dict(task.arms[0].table)["d_xyz"] == (0.2, 0.2, 0.2)  # one size serves x, y and z
    saved = load_task(save_task(task, tmp_path / "out" / "saved.toml"))
    assert_same_task(task, saved)
    # explicit lists and grids too
    grid = text.replace(POSES_PATH, '[poses]\nkind = "grid"\ncenter = { xyz = [1.0, 0.0, 0.5] }\n'
                                    'size_m = [0.5, 0.3, 0.0]\nn = [3, 2, 1]\n')
    listed = text.replace(POSES_PATH, '[poses]\nkind = "list"\nposes = [{ xyz = [0.1, 0.2, 0.3] }, '
                                      '{ matrix = [[0, -1, 0, 0], [1, 0, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]] }]\n')
    for t in (grid, listed):
        task = load_task(write(tmp_path, t))
        assert_same_task(task, load_task(save_task(task, tmp_path / "saved.toml")))
    assert task_to_dict(task)["poses"]["kind"] == "list"


def test_table_d_xyz_m_one_or_three(tmp_path):
    one = load_task(write(tmp_path, GOOD + "[arms.table]\nd_xyz_m = 0.2\n"))
    three = load_task(write(tmp_path, GOOD + "[arms.table]\nd_xyz_m = [0.2, 0.1, 0.3]\n"))
    assert dict(one.arms[0].table)["d_xyz"] == (0.2, 0.2, 0.2)
    assert dict(three.arms[0].table)["d_xyz"] == (0.2, 0.1, 0.3)
    with pytest.raises(ConfigError, match=r"arms\[0\]\.table\.d_xyz_m"):
        load_task(write(tmp_path, GOOD + "[arms.table]\nd_xyz_m = [0.2, 0.0, 0.1]\n"))
