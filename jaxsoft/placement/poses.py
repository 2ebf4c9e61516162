"""Object poses of a placement task ``T_w_o`` (K, 4, 4): a path from a start to an end pose,
a workspace grid around a centre pose, or an explicit list (thesis Sec. 4.3: experiments 1-5
follow paths, experiment 6 fills a workspace).

A task keeps the pose set it was given (:data:`PoseSet`) beside the poses, so that its
config can be written back as it was given (:func:`jaxsoft.placement.config.task_to_dict`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def path_poses(T_start: np.ndarray, T_end: np.ndarray, n: int) -> np.ndarray:
    """n poses from start to end: translation interpolated linearly, rotation by slerp.

    (4, 4) x2 -> (n, 4, 4), float64. For n = 1 the start pose.
    """
    from scipy.spatial.transform import Rotation, Slerp

    s = np.linspace(0.0, 1.0, n) if n > 1 else np.zeros(1)
    rots = Rotation.from_matrix(np.stack([T_start[:3, :3], T_end[:3, :3]]))
    out = np.tile(np.eye(4), (n, 1, 1))
    out[:, :3, :3] = Slerp([0.0, 1.0], rots)(s).as_matrix()
    out[:, :3, 3] = (1.0 - s)[:, None] * T_start[:3, 3] + s[:, None] * T_end[:3, 3]
    return out


def grid_poses(T_center: np.ndarray, size: np.ndarray, n: tuple[int, int, int]) -> np.ndarray:
    """A workspace grid: n[0] x n[1] x n[2] positions spanning a box of ``size`` [m]
    centred at T_center's position (world axes), all with T_center's orientation.
    Returns (prod(n), 4, 4) with x slowest, z fastest."""
    axes = [np.linspace(-s / 2, s / 2, k) if k > 1 else np.zeros(1) for s, k in zip(size, n)]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    out = np.tile(T_center, (g.shape[0], 1, 1))
    out[:, :3, 3] = T_center[:3, 3] + g
    return out


@dataclass(frozen=True, eq=False)
class PosePath:
    """``n`` poses from ``T_start`` to ``T_end`` (4, 4) (:func:`path_poses`)."""

    T_start: np.ndarray
    T_end: np.ndarray
    n: int
    kind = "path"

    def poses(self) -> np.ndarray:
        return path_poses(self.T_start, self.T_end, self.n)


@dataclass(frozen=True, eq=False)
class PoseGrid:
    """A grid of n (3,) positions in a box of ``size_m`` (3,) around ``T_center`` (:func:`grid_poses`)."""

    T_center: np.ndarray
    size_m: tuple[float, float, float]
    n: tuple[int, int, int]
    kind = "grid"

    def poses(self) -> np.ndarray:
        return grid_poses(self.T_center, np.asarray(self.size_m, float), self.n)


@dataclass(frozen=True, eq=False)
class PoseList:
    """Explicit poses ``T_w_o`` (K, 4, 4)."""

    T_w_o: np.ndarray
    kind = "list"

    def poses(self) -> np.ndarray:
        return np.asarray(self.T_w_o, float)


PoseSet = PosePath | PoseGrid | PoseList
