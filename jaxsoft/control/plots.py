"""Plots of a servo response like the thesis's Figs. 3.7 and 3.9-3.12 (matplotlib, Agg).

Written to a temporary file and moved into place, so a crash leaves no half-written PNG.
"""

from __future__ import annotations

import numpy as np

from jaxsoft.plotting import label_axes, pyplot, save_figure


def plot_position_response(path, t, p, p_des, *, p_ik=None, t_servo=None, title=""):
    """x, y, z of the tip over time: desired (dashed), IK + joint control only (thin, if
    given), hybrid servo (thick); below, the distance to the target on a log scale (the
    millimetres the top panel cannot show). t (K,), p (K, 3), p_des (3,), p_ik (K, 3) [m]."""
    plt = pyplot()

    fig, (ax, ax_err) = plt.subplots(2, 1, figsize=(7, 6), sharex=True, gridspec_kw={"height_ratios": [2, 1]})
    ax_err.semilogy(t, 1e3 * np.linalg.norm(p - p_des, axis=-1), color="k", lw=2, label="servo")
    if p_ik is not None:
        ax_err.semilogy(t, 1e3 * np.linalg.norm(p_ik - p_des, axis=-1), color="k", lw=1, alpha=0.5, label="IK only")
    label_axes(ax_err, xlabel="time [s]", ylabel="|p - p_d| [mm]", legend=dict(fontsize=7), grid="both")
    colors = ("tab:blue", "tab:orange", "tab:green")
    for i, (axis, c) in enumerate(zip("xyz", colors)):
        ax.axhline(p_des[i], color=c, ls="--", lw=1, label=f"{axis}_d")
        if p_ik is not None:
            ax.plot(t, p_ik[:, i], color=c, lw=1, alpha=0.6, label=f"{axis} (IK only)")
        ax.plot(t, p[:, i], color=c, lw=2, label=f"{axis}_s (servo)")
    if t_servo is not None:
        ax.axvline(t_servo, color="grey", lw=0.8, ls=":", label="servo starts")
        ax_err.axvline(t_servo, color="grey", lw=0.8, ls=":")
    label_axes(ax, ylabel="tip position [m]", title=title, legend=dict(ncol=3, fontsize=7))
    save_figure(fig, path, bbox_inches="tight")


def plot_orientation_response(path, t, r, r_des, *, t_servo=None, title=""):
    """Axis-angle components of the tip orientation over time (Figs. 3.10, 3.12).
    t (K,), r (K, 3), r_des (3,) [rad]; plotted in degrees."""
    plt = pyplot()

    fig, ax = plt.subplots(figsize=(7, 4))
    for i, (axis, c) in enumerate(zip("xyz", ("tab:blue", "tab:orange", "tab:green"))):
        ax.axhline(np.degrees(r_des[i]), color=c, ls="--", lw=1, label=f"a_{axis}d")
        ax.plot(t, np.degrees(r[:, i]), color=c, lw=2, label=f"a_{axis}")
    if t_servo is not None:
        ax.axvline(t_servo, color="grey", lw=0.8, ls=":", label="servo starts")
    label_axes(ax, xlabel="time [s]", ylabel="tip axis-angle [deg]", title=title, legend=dict(ncol=4, fontsize=7))
    save_figure(fig, path, bbox_inches="tight")


def plot_error_distributions(path, errors: dict, *, unit="mm", title=""):
    """Empirical CDFs of final errors, one curve per label: {label: (B,) values in ``unit``}."""
    plt = pyplot()

    fig, ax = plt.subplots(figsize=(6, 4))
    for label, v in errors.items():
        v = np.sort(np.asarray(v))
        ax.step(v, np.arange(1, len(v) + 1) / len(v), where="post", label=label)
    ax.set_xscale("log")
    label_axes(ax, xlabel=f"final error [{unit}]", ylabel="fraction of arms", title=title, legend=dict(fontsize=8),
               grid="both")
    save_figure(fig, path, bbox_inches="tight")
