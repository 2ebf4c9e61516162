"""PNG plots of a placement result: GA convergence (thesis Fig. 4.6) and a 3D view of the
bases, the object path and the grasp frames (Figs. 4.7-4.9). matplotlib (Agg) is
imported only here, inside the functions."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxsoft.placement.status import PoseStatus
from jaxsoft.plotting import equal_axes_3d, pyplot, save_figure

_STATUS_COLOURS = {PoseStatus.DIRECT: "tab:green", PoseStatus.FACE: "gold", PoseStatus.EDGE: "orange",
                   PoseStatus.CORNER: "darkorange", PoseStatus.PENALTY: "tab:red", PoseStatus.OUTSIDE: "black"}


def plot_convergence(result, path) -> Path:
    """Max and mean score of each generation (Fig. 4.6). The mean is dominated by the
    penalties, so the y axis is symmetric-log."""
    plt = pyplot()
    path = Path(path)
    g = np.arange(1, len(result.max_history) + 1)
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(g, result.max_history, label="max", color="tab:blue")
    ax.plot(g, result.mean_history, label="mean", color="tab:gray")
    ax.set_yscale("symlog", linthresh=max(1.0, result.task.n_poses * result.task.n_arms / 10))
    ax.set_xlabel("generation")
    ax.set_ylabel("score (Algorithm 5)")
    ax.set_title(f"{result.task.name}: population {result.population}, best {result.score:.2f}")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    return save_figure(fig, path)


def _triad(ax, T, length, lw=1.5, alpha=1.0):
    for j, c in enumerate(("r", "g", "b")):
        a = T[:3, 3]
        b = a + length * T[:3, j]
        ax.plot([a[0], b[0]], [a[1], b[1]], [a[2], b[2]], color=c, lw=lw, alpha=alpha)


def plot_scene(result, path) -> Path:
    """3D view: each base frame (large triad, labelled), the object path, and the grasp
    frames T_w_o T_o_e along it, coloured by the best design's status per pose."""
    plt = pyplot()
    path = Path(path)
    task = result.task
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    T_w_o = task.object_poses
    ax.plot(T_w_o[:, 0, 3], T_w_o[:, 1, 3], T_w_o[:, 2, 3], "k.-" if task.n_poses < 200 else "k.",
            ms=2, lw=0.8, label="object path")
    pts = [T_w_o[:, :3, 3]]
    stride = max(1, task.n_poses // 40)
    for i, (arm, T_w_a, T_o_e) in enumerate(zip(task.arms, result.bases, result.grasps)):
        _triad(ax, T_w_a, 0.3, lw=2.5)
        ax.text(*T_w_a[:3, 3], f"  {arm.name}", fontsize=9)
        T_w_e = T_w_o @ T_o_e
        pts += [T_w_e[:, :3, 3], T_w_a[None, :3, 3]]
        cols = [_STATUS_COLOURS[PoseStatus(s)] for s in result.status[:, i]]
        ax.scatter(T_w_e[:, 0, 3], T_w_e[:, 1, 3], T_w_e[:, 2, 3], c=cols, s=8)
        for k in range(0, task.n_poses, stride):
            _triad(ax, T_w_e[k], 0.08, lw=0.8, alpha=0.7)
    pts = np.concatenate(pts)
    mid, half = (pts.max(0) + pts.min(0)) / 2, (pts.max(0) - pts.min(0)).max() / 2 + 0.2
    equal_axes_3d(ax, mid, half)
    ax.set_title(f"{task.name}: bases, path, grasps\n(green direct, yellow/orange neighbours, red penalty, "
                 "black outside)", fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_front(front, path, title: str = "") -> Path:
    """The Pareto front (:class:`~jaxsoft.placement.front.ParetoFront`): every pair of
    objectives as a scatter of the front's designs (each maximised), the picked design
    ringed and the designs labelled by index."""
    plt = pyplot()
    path = Path(path)
    F, names = np.asarray(front.F, float), front.objectives
    pairs = [(i, j) for i in range(len(names)) for j in range(i + 1, len(names))]
    fig, axes = plt.subplots(1, len(pairs), figsize=(4.6 * len(pairs), 4.2), squeeze=False)
    for ax, (i, j) in zip(axes[0], pairs):
        ax.scatter(F[:, i], F[:, j], s=18, c=np.arange(len(F)), cmap="viridis", zorder=2)
        ax.scatter(F[front.picked, i], F[front.picked, j], s=140, facecolors="none", edgecolors="tab:red", lw=1.8,
                   zorder=3, label=f"picked ({front.picked})")
        if len(F) <= 40:
            for k, (a, b) in enumerate(F[:, [i, j]]):
                ax.annotate(str(k), (a, b), fontsize=7, xytext=(3, 3), textcoords="offset points")
        ax.set_xlabel(f"{names[i]} (max)")
        ax.set_ylabel(f"{names[j]} (max)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"{title or 'Pareto front'}: {len(F)} designs (NSGA-II, population {front.population}, "
                 f"{front.generations} generations)", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path)


def write_plots(result, out_dir) -> list[Path]:
    """convergence.png (a single-objective run) or front.png (a Pareto run), and scene.png, in out_dir."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    first = (plot_front(result.pareto, out_dir / "front.png", result.task.name) if result.pareto is not None
             else plot_convergence(result, out_dir / "convergence.png"))
    return [first, plot_scene(result, out_dir / "scene.png")]

