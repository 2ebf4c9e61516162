"""The optax refinement of the IK check (jaxsoft.placement.smooth_refine) on the touching
pair of tests/test_placement_clearance.py: the surrogate falls, the refined path is clear
of the other arm and tracks its poses within 2 cm and 5 deg (FK here, not the
surrogate), and the IK check with refine="optax" ends with a following, clear design."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from jaxsoft.geometry_np import orientation_error
from jaxsoft.kinematics import fk
from jaxsoft.placement import ik_check as ik
from jaxsoft.placement.clearance import ClearanceCheck

from test_placement_clearance import D, _pair_task

optax = pytest.importorskip("optax")  # a declared foundation of the project, optional here


@pytest.mark.slow  # the planner and the refinement compile
def test_refinement_moves_the_arm_clear_and_the_check_follows(kaa):
    from jaxsoft.placement.smooth_refine import refine_arm

    task, obj = _pair_task(kaa)
    x = np.array([0.0, D])
    box = (np.array([-1.5, -1.5]), np.array([1.5, 1.5]), np.array([0.2, 0.2]))
    kw = ik._with_jump_margin(dict(n_starts=8), 0.75)
    first = ik.arm_problem(task, obj, 0, *box, kw)
    _, qa = ik.full_check(first, x[None], jax.random.key(0))
    Ta = ik.design_arm_bases(first, x[None])[0]
    prob = ik.arm_problem(task, obj, 1, *box, kw, ClearanceCheck.of_task(task).criteria(1, {0: (Ta, qa[0])}))
    checks, qb = ik.full_check(prob, x[None], jax.random.key(1))
    assert checks[0].failed  # in contact at the GA's base
    x1, q1, start, end = refine_arm(prob, x, qb[0])
    assert end < 0.2 * start
    T1 = ik.design_arm_bases(prob, x1[None])[0]
    assert x1[1] > D + 0.03  # away from the first arm
    assert all(c.clearance(kaa, q1, T1).min() > 0.0 for c in prob.criteria)
    T_des = task.object_poses @ task.arms[1].T_o_e
    T_act = T1 @ np.asarray(fk(kaa, q1.astype(np.float32)), float)
    assert np.linalg.norm(T_act[:, :3, 3] - T_des[:, :3, 3], axis=-1).max() < 0.02
    assert orientation_error(T_act[:, :3, :3], T_des[:, :3, :3]).max() < np.radians(5.0)
    assert np.all(q1 >= np.asarray(kaa.q_min) - 1e-6) and np.all(q1 <= np.asarray(kaa.q_max) + 1e-6)

    r = ik.check_ik(task, obj, x, *box, key=jax.random.key(0), n_starts=8,
                    search=ik.SearchSettings(n_sampled=256, path_checked=8, refine="optax"))
    assert r.follows and not r.clearance.collides
    assert r.arms[1].search[0].stage == "optax" and "optax round" in r.summary()
