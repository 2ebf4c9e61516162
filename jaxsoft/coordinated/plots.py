"""Plots of carries: one run's object error over time, and the median / 10th / 90th
percentile of many trials (as the thesis's Figs. 5.8-5.11 and 5.16-5.19)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxsoft.plotting import pyplot, save_figure

_PHASE_COLORS = {"move": "#f2f2f2", "settle": "#e8eef7", "attach": "#e6f2e6", "hold": "#f7efe6"}


def _shade_phases(ax, t, phase, phases):
    for i, name in enumerate(phases):
        if name not in _PHASE_COLORS:
            continue
        m = phase == i
        if m.any():
            ax.axvspan(t[m][0], t[m][-1], color=_PHASE_COLORS[name], zorder=0, lw=0)


def plot_run(result, path) -> Path:
    """The object's position and orientation error over one carry, the phases shaded, a
    fault marked; each arm's tip error beside it."""
    from jaxsoft.coordinated.plan import PHASES

    plt = pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    t, phase = result.t, result.phase
    err = result.object_errors()
    for ax in axes:
        _shade_phases(ax, t, phase, PHASES)
    attached = phase >= PHASES.index("attach")
    if err is not None:
        pe, re = err
        axes[0].plot(t[attached], pe[attached] * 1e3, "k")
        axes[1].plot(t[attached], re[attached], "k")
    axes[0].set_ylabel("object position error [mm]")
    axes[1].set_ylabel("object orientation error [deg]")
    for a in result.arms:
        T = a.tip_true if a.tip_true is not None else a.tip
        D = result.object_desired[: len(T)] @ a.T_o_e
        axes[2].plot(t[: len(T)], np.linalg.norm(T[:, :3, 3] - D[:, :3, 3], axis=-1) * 1e3,
                     label=f"{a.name} ({a.controller})")
    axes[2].set_ylabel("tip error [mm]")
    axes[2].set_xlabel("time [s]")
    axes[2].legend(loc="upper right")
    if result.fault is not None:
        for ax in axes:
            ax.axvline(result.fault.t, color="r", ls="--")
        axes[0].set_title(f"FAULT at {result.fault.t:.2f} s: {result.fault.arm}", color="r")
    else:
        axes[0].set_title(f"{result.task}: object error ({'true' if result.object_true is not None else 'tracker'})")
    fig.tight_layout()
    return save_figure(fig, path)


def percentiles(x, axis=0):
    """(median, p10, p90) of ``x`` along ``axis`` (trials)."""
    return np.median(x, axis), np.percentile(x, 10, axis), np.percentile(x, 90, axis)


def plot_trials(path, t, desired, actual, title: str, label: str = "servo", baseline=None,
                baseline_label: str = "open loop") -> Path:
    """Median / 10th / 90th percentile over trials of the object's pose against the desired
    one: position components and error, axis-angle components and orientation error.

    t: (K,) [s]; desired: (K, 4, 4); actual: (N, K, 4, 4) trials; baseline: (M, K, 4, 4)
    another set (the open loop), drawn as its error percentiles only.
    """
    from jaxsoft.geometry_np import orientation_error, so3_log

    plt = pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)

    def errors(T):
        return (np.linalg.norm(T[..., :3, 3] - desired[:, :3, 3], axis=-1) * 1e3,
                np.degrees(orientation_error(desired[:, :3, :3], T[..., :3, :3])))

    comps = [("x", "C0"), ("y", "C1"), ("z", "C2")]
    for j, (name, c) in enumerate(comps):
        med, lo, hi = percentiles(actual[..., j, 3])
        axes[0, 0].fill_between(t, lo, hi, color=c, alpha=0.25, lw=0)
        axes[0, 0].plot(t, med, color=c, label=f"{name} median")
        axes[0, 0].plot(t, desired[:, j, 3], color=c, ls="--", lw=1, label=f"{name} desired")
    axes[0, 0].set_ylabel("object position [m]")
    axes[0, 0].legend(fontsize=7, ncol=2)
    r_act, r_des = so3_log(actual[..., :3, :3]), so3_log(desired[:, :3, :3])
    for j, (name, c) in enumerate(comps):
        med, lo, hi = percentiles(np.degrees(r_act[..., j]))
        axes[1, 0].fill_between(t, lo, hi, color=c, alpha=0.25, lw=0)
        axes[1, 0].plot(t, med, color=c, label=f"a{name} median")
        axes[1, 0].plot(t, np.degrees(r_des[:, j]), color=c, ls="--", lw=1, label=f"a{name} desired")
    axes[1, 0].set_ylabel("object axis-angle [deg]")
    axes[1, 0].legend(fontsize=7, ncol=2)
    sets = [(actual, label, "k")] + ([(baseline, baseline_label, "C3")] if baseline is not None else [])
    for T, label, c in sets:
        pe, re = errors(T)
        for ax, e in ((axes[0, 1], pe), (axes[1, 1], re)):
            med, lo, hi = percentiles(e)
            ax.fill_between(t, lo, hi, color=c, alpha=0.2, lw=0)
            ax.plot(t, med, color=c, label=f"{label}: median, p10-p90")
    axes[0, 1].set_ylabel("position error [mm]")
    axes[1, 1].set_ylabel("orientation error [deg]")
    axes[0, 1].legend(fontsize=8)
    for ax in axes[1]:
        ax.set_xlabel("time along the trajectory [s]")
    fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, path)


__all__ = ["percentiles", "plot_run", "plot_trials"]
