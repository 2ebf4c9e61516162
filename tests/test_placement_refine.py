"""IK check and refinement of a placement: an arm whose base leaves the path out of reach
is moved to one from which its planned joint path follows every pose; an arm that already
follows is left where it is; the outcome is what ``jaxsoft verify`` measures."""

from __future__ import annotations

import json
import math

import jax
import numpy as np

from jaxsoft.kinematics import fk
from jaxsoft.placement.objective import FoldedTable, make_objective
from jaxsoft.placement.refine import refine_design, refinement_text
from jaxsoft.placement.config import task_from_dict
from jaxsoft.tables import TableSpec
from jaxsoft.verify import PlacedArm, track_arm

# One big bin per 0.5 m and one orientation bin: every candidate scores alike, so only
# the IK check tells them apart.
SPEC = TableSpec(lower=(-3.0, -3.0, -3.0), upper=(3.0, 3.0, 3.0), d_xyz=(0.5, 0.5, 0.5), d_rot=2 * math.pi)
K = 6


def _task(kaa, T_w_o):
    arm = {"name": "kaa", "robot": "kaa", "limits": "sim", "grasp": {"xyz": [0.0, 0.0, 0.0]},
           "base": {"x": [-1.5, 1.5], "y": [-1.5, 1.5], "z": 0.0}}
    poses = [{"matrix": T.tolist()} for T in T_w_o]
    return task_from_dict({"name": "refine", "object_mass_kg": 0.0, "poses": {"kind": "list", "poses": poses},
                           "optimizer": {"perturb_m": 0.2}, "arms": [arm]})


def test_refinement_moves_only_an_arm_that_cannot_follow(kaa):
    # The object path: the tip of Kaa (base at the origin) along a smooth joint path.
    q = np.linspace([0.1, 0.5, -0.2, -0.6, 0.2, 0.3], [0.4, 0.7, 0.1, -0.3, -0.1, 0.5], K).astype(np.float32)
    T_w_o = np.asarray(fk(kaa, q), np.float64)
    task = _task(kaa, T_w_o)
    n = int(np.prod(SPEC.shape))
    folded = FoldedTable(score=np.ones(n, np.float32), status=np.zeros(n, np.int8), spec=SPEC, w_scale=1.0,
                         weight_per_arm_n=0.0)
    a = task.arms[0]
    obj = make_objective([folded], [0], task.object_poses, a.T_o_e[None], [[v.value for v in a.base]],
                         [a.free_mask])
    lower, upper = np.array([-1.5, -1.5]), np.array([1.5, 1.5])
    perturb = np.array([0.2, 0.2])
    key = jax.random.key(0)

    # From the origin the arm follows: nothing moves.
    ok = refine_design(task, obj, np.zeros(2), lower, upper, perturb, key=key, n_sampled=256, n_checked=16)
    assert ok.follows and ok.arms[0].before.follows and ok.arms[0].candidates_checked == 0
    np.testing.assert_array_equal(ok.x, np.zeros(2))

    # 0.8 m back along -x the path is out of reach.
    far = np.array([-0.8, 0.0])
    ref = refine_design(task, obj, far, lower, upper, perturb, key=key, n_sampled=256, n_checked=16)
    r = ref.arms[0]
    assert r.before.unreached and not r.before.follows
    assert ref.follows and r.after.follows, refinement_text(ref)
    assert r.candidates_checked > 0 and r.moved_m > 0.1
    assert np.all(ref.x >= lower) and np.all(ref.x <= upper)
    assert "moved" in refinement_text(ref)[0]
    d = json.loads(json.dumps(ref.to_dict()))  # result.json's ik_check entry
    assert d["follows"] and d["arms"][0]["before"]["unreached_poses"] == list(r.before.unreached)

    # Measured independently (the planner ``jaxsoft verify`` runs, another key): followed.
    T_w_a = np.eye(4)
    T_w_a[:2, 3] = ref.x
    placed = PlacedArm(name="kaa", robot="kaa", limits="sim", T_o_e=np.eye(4), T_w_a=T_w_a, base_vars=np.zeros(6),
                       free=("x", "y"))
    t = track_arm(placed, T_w_o, key=jax.random.key(7))
    assert t.reached.all() and t.smooth.all() and t.pos_err.max() < 1e-3
