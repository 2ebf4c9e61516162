"""PNG plots of a placement verification: per arm, the Cartesian path desired vs achieved
and the errors along it (thesis Figs. 4.10-4.18), and the perturbation study's error
distributions against the optimum (Figs. 4.19-4.21). matplotlib (Agg) loads only here."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxsoft.plotting import equal_axes_3d, pyplot, save_figure
from jaxsoft.tracking import ArmTracking
from jaxsoft.verify.report import VerifyReport


def plot_arm_path(name: str, track: ArmTracking, path, as_set: bool = False) -> Path:
    """3D tip path desired (line; a set: dots) vs achieved (dots; red where IK missed its
    tolerance), and the position [mm] and orientation [deg] error at every pose."""
    plt = pyplot()
    fig = plt.figure(figsize=(11, 4.6))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    d, a = track.p_des, track.p_act
    ax.plot(d[:, 0], d[:, 1], d[:, 2], "." if as_set else "-", color="tab:blue", label="desired",
            markersize=2 if as_set else None)
    ok = track.reached
    ax.scatter(a[ok, 0], a[ok, 1], a[ok, 2], color="tab:green", s=14, label="achieved")
    if (~ok).any():
        ax.scatter(a[~ok, 0], a[~ok, 1], a[~ok, 2], color="tab:red", s=20, label="achieved (not reached)")
    # Equal scale on all axes (a straight path must look straight).
    pts = np.concatenate([d, a])
    mid, half = pts.mean(0), max(float(np.ptp(pts, 0).max()) / 2, 0.05)
    equal_axes_3d(ax, mid, half)
    ax.set_title(f"{name} ({track.robot}): tip {'poses' if as_set else 'path'} in the world")
    ax.legend(loc="upper left", fontsize=8)
    ax2 = fig.add_subplot(1, 2, 2)
    k = np.arange(len(track.pos_err))
    ax2.plot(k, 1e3 * track.pos_err, "." if as_set else "o-", color="tab:blue", label="position error [mm]")
    ax2.set_xlabel("pose index")
    ax2.set_ylabel("position error [mm]", color="tab:blue")
    ax3 = ax2.twinx()
    ax3.plot(k, np.degrees(track.rot_err), "." if as_set else "s--", color="tab:orange",
             label="orientation error [deg]")
    ax3.set_ylabel("orientation error [deg]", color="tab:orange")
    jumps = [int(j) for j in np.nonzero(~track.smooth)[0]]
    for j in jumps:
        ax2.axvline(j, color="tab:red", alpha=0.4)
    if as_set:
        ax2.set_title(f"error per pose ({int(ok.sum())}/{ok.size} reached)")
    else:
        ax2.set_title("error along the path" + (f" (red: joint jump at {jumps})" if jumps else ""))
    fig.tight_layout()
    return save_figure(fig, path)


def plot_perturbation(report: VerifyReport, path) -> Path:
    """Per arm: distribution over the perturbed designs of the worst position and
    orientation error along the path (box plots), with the optimum marked."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
    study = report.perturbation
    names = [a.arm for a in study.arms]
    checks = [a.check for a in report.arms]
    pos = [1e3 * a.max_pos_err_m for a in study.arms]
    rot = [a.max_rot_err_deg for a in study.arms]
    for ax, data, opt, label in (
            (axes[0], pos, [1e3 * c.max_pos_err_m for c in checks], "worst position error [mm]"),
            (axes[1], rot, [c.max_rot_err_deg for c in checks], "worst orientation error [deg]")):
        ax.boxplot(data, showfliers=True)
        ax.set_xticks(range(1, len(names) + 1), names)
        ax.scatter(range(1, len(names) + 1), opt, marker="*", s=140, color="tab:red", zorder=3, label="optimum")
        ax.set_ylabel(label)
        if max(float(np.max(d)) for d in data) > 100 * max(min(float(np.min(d)) for d in data), 1e-9):
            ax.set_yscale("log")
        ax.legend(fontsize=8)
    fig.suptitle(f"tracking from the optimum vs {study.n} perturbed placements")
    fig.tight_layout()
    return save_figure(fig, path)


def plot_set_paths(report: VerifyReport, path) -> Path:
    """The paths planned through a set (thesis Fig. 4.28): orientation and position error
    along each, one panel per path, one line per arm."""
    plt = pyplot()
    n = len(report.paths)
    cols = min(n, 2)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(6 * cols, 3.4 * rows), squeeze=False)
    for ax, p in zip(axes.ravel(), report.paths):
        ax2 = ax.twinx()
        for a, color in zip(p.arms, ("tab:orange", "tab:purple", "tab:green", "tab:brown")):
            k = np.arange(len(a.tracking.rot_err))
            ax.plot(k, np.degrees(a.tracking.rot_err), "-", color=color, label=f"{a.arm} orientation")
            ax2.plot(k, 1e3 * a.tracking.pos_err, ":", color=color, label=f"{a.arm} position")
        ax.set_title(f"{p.name}: worst {p.max_rot_err_deg:.2f} deg, {1e3 * p.max_pos_err_m:.1f} mm", fontsize=9)
        ax.set_xlabel("pose along the path")
        ax.set_ylabel("orientation error [deg]")
        ax2.set_ylabel("position error [mm] (dotted)")
        ax.legend(fontsize=7, loc="upper left")
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    fig.tight_layout()
    return save_figure(fig, path)


def write_plots(out_dir, report: VerifyReport) -> list[Path]:
    """``verify_path_<arm>.png`` for each arm, ``verify_paths.png`` with a set's paths and
    ``verify_perturb.png`` with a study."""
    out_dir = Path(out_dir)
    paths = [plot_arm_path(a.arm, a.tracking, out_dir / f"verify_path_{a.arm}.png", as_set=report.kind == "set")
             for a in report.arms]
    if report.paths:
        paths.append(plot_set_paths(report, out_dir / "verify_paths.png"))
    if report.perturbation is not None:
        paths.append(plot_perturbation(report, out_dir / "verify_perturb.png"))
    return paths
