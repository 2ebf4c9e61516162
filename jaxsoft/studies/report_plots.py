"""Plots of a study database (PNG, Agg, written atomically by :mod:`jaxsoft.plotting`).

- ``score_vs_population.png``: the score against the population (log axis), one line per
  problem and perturbation size: median across seeds, the 10-90 % band, every seed a dot.
- ``score_vs_perturbation.png``: the same against the perturbation sizes, per problem and
  population.
- ``convergence.png``: the best score per generation, median across seeds and the
  10-90 % band, per setting (thesis Fig. 4.6, over seeds).
- ``verified_error.png``: each seed's verified worst position and orientation error per
  setting (only when the study verified its results).

"Problem" is the task without its GA settings (``RunRecord.problem_key``), so thesis
experiments 1 and 2, which differ only in population, fall on one line. A plot is
written only when some line has two or more points.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from jaxsoft.plotting import label_axes, pyplot, save_figure
from jaxsoft.studies.record import RunRecord
from jaxsoft.studies.report import common_overrides, study_report

MAX_CURVES = 12


def write_report_plots(records: list[RunRecord], out_dir) -> list[Path]:
    """Write every plot that the rows support into ``out_dir``; returns their paths."""
    out_dir = Path(out_dir)
    ok = [r for r in records if r.ok and r.score is not None]
    paths = []
    for name, fn in (("score_vs_population.png", _population), ("score_vs_perturbation.png", _perturbation),
                     ("convergence.png", _convergence), ("verified_error.png", _verified)):
        fig = fn(ok)
        if fig is not None:
            paths.append(save_figure(fig, out_dir / name))
    return paths


def _arms(r):
    return json.dumps(r.arms, sort_keys=True)


def _task_names(rows):
    return "+".join(dict.fromkeys(r.task_name for r in rows))


def _series(rows, key, x):
    """{series key: {x value: [scores]}} with only series of two or more x values."""
    out: dict = {}
    for r in rows:
        out.setdefault(key(r), {}).setdefault(x(r), []).append(r)
    return {k: v for k, v in out.items() if len(v) >= 2}


def _band(ax, xs, groups, label, color):
    """Median line, 10-90 % band and the seeds as dots."""
    med = [np.median([r.score for r in g]) for g in groups]
    lo = [np.percentile([r.score for r in g], 10) for g in groups]
    hi = [np.percentile([r.score for r in g], 90) for g in groups]
    ax.fill_between(xs, lo, hi, color=color, alpha=0.2, lw=0)
    ax.plot(xs, med, "-o", color=color, label=label, ms=4)
    for x, g in zip(xs, groups):
        ax.plot([x] * len(g), [r.score for r in g], ".", color=color, alpha=0.5, ms=3)


def _score_bands(series, x_pos, label):
    """A figure with one :func:`_band` per series (the first MAX_CURVES): ``series`` maps
    a setting's key to its runs by x, ``x_pos(x)`` places x on the axis, ``label(key,
    groups)`` names the band."""
    fig, ax = pyplot().subplots(figsize=(7, 4.5))
    for i, (k, by_x) in enumerate(list(series.items())[:MAX_CURVES]):
        xs = sorted(by_x)
        groups = [by_x[x] for x in xs]
        _band(ax, [x_pos(x) for x in xs], groups, label(k, groups), f"C{i}")
    return fig, ax


def _population(rows):
    series = _series(rows, lambda r: (r.study, r.problem_key, r.generations, r.perturb_m, r.perturb_deg,
                                      r.mutation_prob, r.ik_check, _arms(r)), lambda r: r.population)
    if not series:
        return None
    fig, ax = _score_bands(series, lambda x: x, lambda k, groups: f"{_task_names(sum(groups, []))}, perturbation "
                                                                  f"{k[3]:g} m / {k[4]:g} deg")
    ax.set_xscale("log")
    label_axes(ax, xlabel="population", ylabel="best score (Algorithm 5)",
               title="score against population: median, 10-90 % of seeds, each seed", legend=dict(fontsize=7))
    return fig


def _perturbation(rows):
    series = _series(rows, lambda r: (r.study, r.problem_key, r.population, r.generations, r.mutation_prob,
                                      r.ik_check, _arms(r)), lambda r: (r.perturb_m, r.perturb_deg))
    if not series:
        return None
    ticks = sorted({x for by_x in series.values() for x in by_x})
    fig, ax = _score_bands(series, ticks.index, lambda k, groups: f"{_task_names(sum(groups, []))}, population {k[2]}")
    ax.set_xticks(range(len(ticks)), [f"{m:g} m / {d:g} deg" for m, d in ticks])
    label_axes(ax, xlabel="perturbation sizes of the best design's copy (position / angle)",
               ylabel="best score (Algorithm 5)",
               title="score against perturbation size: median, 10-90 % of seeds, each seed", legend=dict(fontsize=7))
    return fig


def _settings(rows):
    """The rows' settings (as the report lists them) and the overrides they all share."""
    settings = study_report(rows).settings
    return settings, common_overrides(settings)


def _convergence(rows):
    by_setting: dict = {}
    for r in rows:
        if r.history_max:
            by_setting.setdefault((r.study, r.setting_key), []).append(r)
    if not by_setting:
        return None
    settings, common = _settings(rows)
    labels = {(s.study, s.setting_key): s.label_without(common) for s in settings}
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(10, 4.5))
    floor = []
    for i, (k, g) in enumerate(list(by_setting.items())[:MAX_CURVES]):
        n = min(len(r.history_max) for r in g)
        h = np.array([r.history_max[:n] for r in g], float)
        gen = np.arange(1, n + 1)
        lo, med, hi = np.percentile(h, [10, 50, 90], axis=0)
        ax.fill_between(gen, lo, hi, color=f"C{i}", alpha=0.2, lw=0)
        ax.plot(gen, med, color=f"C{i}", label=f"{labels[k]} ({len(g)} seeds)")
        floor.append(lo[min(n - 1, max(n // 10, 1))])  # past the first generations' penalties
    top = max(max(r.history_max) for g in by_setting.values() for r in g)
    ax.set_ylim(min(floor) - 0.05 * abs(top - min(floor)) - 1e-9, top + 0.05 * abs(top - min(floor)) + 1e-9)
    label_axes(ax, xlabel="generation", ylabel="best score so far",
               title="convergence: median and 10-90 % band across seeds",
               legend=dict(fontsize=6, loc="upper left", bbox_to_anchor=(1.01, 1.0)))
    fig.tight_layout()
    return fig


def _verified(rows):
    rows = [r for r in rows if r.verify_pos_err_m is not None]
    if not rows:
        return None
    settings, common = _settings(rows)
    plt = pyplot()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    for i, s in enumerate(settings):
        g = [r for r in rows if (r.study, r.setting_key) == (s.study, s.setting_key)]
        a1.plot([i] * len(g), [1e3 * r.verify_pos_err_m for r in g], "o", color=f"C{i % 10}", alpha=0.6)
        a2.plot([i] * len(g), [r.verify_rot_err_deg for r in g], "o", color=f"C{i % 10}", alpha=0.6)
    a1.set_yscale("log")
    a1.set_ylabel("worst position error [mm]")
    a2.set_ylabel("worst orientation error [deg]")
    a2.set_xticks(range(len(settings)), [s.label_without(common) for s in settings], rotation=30, ha="right",
                  fontsize=6)
    a1.set_title("verified tracking error of each seed's result")
    for a in (a1, a2):
        a.grid(alpha=0.3)
    fig.tight_layout()
    return fig
