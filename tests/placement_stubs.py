"""Stand-ins the placement tests share: table specs, a table's arrays without a build,
per-bin values from a function of the tip's (x, y), the three-pose object path, and
objectives whose every bin scores alike (so that only the IK check tells designs apart)."""

from __future__ import annotations

import math

import numpy as np

from jaxsoft.placement.objective import FoldedTable, make_objective
from jaxsoft.tables import TableSpec

# 5 cm position bins in x and y, one in z and one orientation bin: the GA tests' tables.
XY_SPEC = TableSpec(lower=(-1.0, -1.0, -0.5), upper=(1.0, 1.0, 0.5), d_xyz=(0.05, 0.05, 0.5), d_rot=2 * math.pi)
# One big bin per 0.5 m and one orientation bin: every candidate scores alike.
COARSE_SPEC = TableSpec(lower=(-3.0, -3.0, -3.0), upper=(3.0, 3.0, 3.0), d_xyz=(0.5, 0.5, 0.5), d_rot=2 * math.pi)


class TableArrays:
    """Just the arrays of a workspace table that a channel reads."""

    def __init__(self, reached, w_max, payload_at_w, spec):
        self.reached, self.w_max, self.payload_at_w, self.spec = reached, w_max, payload_at_w, spec


def bin_centres_xy(spec: TableSpec):
    """The x and y centres of the spec's position bins."""
    nx, ny = spec.shape[:2]
    return (spec.lower[0] + (np.arange(nx) + 0.5) * spec.d_xyz[0],
            spec.lower[1] + (np.arange(ny) + 0.5) * spec.d_xyz[1])


def per_bin(values_xy, spec: TableSpec) -> np.ndarray:
    """An (nx, ny) array as a flat float32 value per bin of the spec (the same for every z and orientation)."""
    return np.broadcast_to(values_xy[:, :, None, None, None, None], spec.shape).astype(np.float32).reshape(-1)


def three_pose_path() -> np.ndarray:
    """The object's three poses (orientation fixed) along x and y."""
    T_w_o = np.tile(np.eye(4), (3, 1, 1))
    T_w_o[:, :3, 3] = [[0.0, 0.0, 0.0], [0.1, 0.05, 0.0], [0.2, 0.1, 0.0]]
    return T_w_o


def free_xy(n_arms: int) -> np.ndarray:
    """Every arm's base free in x and y only."""
    free = np.zeros((n_arms, 6), bool)
    free[:, :2] = True
    return free


def uniform_folded(spec: TableSpec = COARSE_SPEC) -> FoldedTable:
    """A folded table whose every bin is reached and scores 1."""
    n = int(np.prod(spec.shape))
    return FoldedTable(score=np.ones(n, np.float32), status=np.zeros(n, np.int8), spec=spec, w_scale=1.0,
                       weight_per_arm_n=0.0)


def uniform_objective(task, spec: TableSpec = COARSE_SPEC):
    """The task's objective with every arm on :func:`uniform_folded` (its grasp, fixed
    base values and free variables from the task)."""
    return make_objective([uniform_folded(spec)], [0] * len(task.arms), task.object_poses,
                          np.stack([a.T_o_e for a in task.arms]), [[v.value for v in a.base] for a in task.arms],
                          [a.free_mask for a in task.arms])
