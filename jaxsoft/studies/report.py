"""The report of a study database: statistics per setting across seeds, and a CSV of all rows.

A *setting* is one task under one set of overrides in one sweep (``setting_key``); its
seeds are the samples. Per setting: how many runs finished and failed; the score's best
(max), median, worst (min) and spread (sample standard deviation); the verified
tracking error (worst position and orientation error over arms and poses, from the
result's bases), median and worst across seeds; the median of the perturbed bases'
errors (the perturbation study); run time, median and total. Failed runs count, but
only ``ok`` rows enter the statistics. Plots: :mod:`jaxsoft.studies.report_plots`.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import asdict, dataclass

import numpy as np

from jaxsoft.studies.record import FIELDS, JSON_FIELDS, RunRecord
from jaxsoft.studies.spec import overrides_text


@dataclass(frozen=True)
class SettingStats:
    """Statistics of one setting across its seeds (None where no ok run has the number)."""

    study: str
    sweep: str
    setting_key: str
    task_name: str
    task_path: str
    overrides: dict
    population: int | None
    generations: int | None
    perturb_m: float | None
    perturb_deg: float | None
    mutation_prob: float | None
    object_mass_kg: float | None
    ik_check: bool | None
    verify_perturb: int | None
    n_ok: int
    n_failed: int
    seeds: list
    score_best: float | None
    score_median: float | None
    score_worst: float | None
    score_std: float | None
    pos_err_median_m: float | None
    pos_err_worst_m: float | None
    rot_err_median_deg: float | None
    rot_err_worst_deg: float | None
    perturbed_pos_err_median_m: float | None
    perturbed_rot_err_median_deg: float | None
    run_s_median: float | None
    run_s_total: float

    @property
    def label(self) -> str:
        """``sweep/task`` and the overrides (``key=value``)."""
        return self.label_without(())

    def label_without(self, keys) -> str:
        """The label without the override keys in ``keys`` (those every setting shares)."""
        text = overrides_text({k: v for k, v in self.overrides.items() if k not in keys})
        return f"{self.sweep}/{self.task_name}" + (f" {text}" if text else "")


@dataclass(frozen=True)
class StudyReport:
    """All settings of the rows given, in the order their first row was written; the
    failed rows as (label, seed, error)."""

    settings: tuple[SettingStats, ...]
    n_rows: int
    n_ok: int
    n_failed: int
    failures: tuple

    def to_dict(self) -> dict:
        return {"n_rows": self.n_rows, "n_ok": self.n_ok, "n_failed": self.n_failed,
                "settings": [asdict(s) | {"label": s.label} for s in self.settings],
                "failures": [{"setting": lab, "seed": seed, "error": err} for lab, seed, err in self.failures]}

    def text(self) -> str:
        """The table a person reads (scores, errors in mm and deg, seconds)."""
        common = common_overrides(self.settings)
        labels = [s.label_without(common) for s in self.settings]
        w = min(max([len(x) for x in labels] + [20]) + 1, 72)
        head = (f"{'setting':<{w}}{'ok':>4}{'fail':>5}{'best':>9}{'median':>9}{'worst':>9}{'spread':>8}"
                f"{'pos mm':>9}{'worst':>9}{'rot deg':>9}{'worst':>8}{'run s':>8}")
        lines = [head]
        for s, label in zip(self.settings, labels):
            lines.append(f"{_clip(label, w - 1):<{w}}{s.n_ok:>4}{s.n_failed:>5}{_f(s.score_best, 9, 3)}"
                         f"{_f(s.score_median, 9, 3)}{_f(s.score_worst, 9, 3)}{_f(s.score_std, 8, 3)}"
                         f"{_f(s.pos_err_median_m, 9, 2, 1e3)}{_f(s.pos_err_worst_m, 9, 2, 1e3)}"
                         f"{_f(s.rot_err_median_deg, 9, 2)}{_f(s.rot_err_worst_deg, 8, 2)}{_f(s.run_s_median, 8, 1)}")
        lines.append(f"{self.n_rows} runs: {self.n_ok} ok, {self.n_failed} failed. Score: Algorithm 5 (max = poses x "
                     "arms); spread: standard deviation across seeds; pos/rot: verified worst tracking error, median "
                     "and worst across seeds")
        if common:
            lines.append("every setting: " + overrides_text(common))
        for lab, seed, err in self.failures[:20]:
            lines.append(f"failed: {lab} seed {seed}: {err}")
        if len(self.failures) > 20:
            lines.append(f"... and {len(self.failures) - 20} more failed runs (see the CSV)")
        return "\n".join(lines)


def study_report(records: list[RunRecord]) -> StudyReport:
    """Group ``records`` by setting and compute the statistics."""
    groups: dict[tuple, list[RunRecord]] = {}
    for r in records:
        groups.setdefault((r.study, r.setting_key), []).append(r)
    settings = [_stats(rows) for rows in groups.values()]
    failures = tuple((s.label, r.seed, r.error) for s, rows in zip(settings, groups.values()) for r in rows
                     if not r.ok)
    n_ok = sum(r.ok for r in records)
    return StudyReport(settings=tuple(settings), n_rows=len(records), n_ok=n_ok, n_failed=len(records) - n_ok,
                       failures=failures)


def _stats(rows: list[RunRecord]) -> SettingStats:
    ok = [r for r in rows if r.ok]
    first = ok[0] if ok else rows[0]

    def col(name):
        return np.array([getattr(r, name) for r in ok if getattr(r, name) is not None], float)

    score, pos, rot = col("score"), col("verify_pos_err_m"), col("verify_rot_err_deg")
    run_s = np.array([r.run_s for r in rows], float)
    return SettingStats(
        study=first.study, sweep=first.sweep, setting_key=first.setting_key, task_name=first.task_name,
        task_path=first.task_path, overrides=first.overrides, population=first.population,
        generations=first.generations, perturb_m=first.perturb_m, perturb_deg=first.perturb_deg,
        mutation_prob=first.mutation_prob, object_mass_kg=first.object_mass_kg, ik_check=first.ik_check,
        verify_perturb=first.verify_perturb, n_ok=len(ok), n_failed=len(rows) - len(ok),
        seeds=sorted(r.seed for r in rows),
        score_best=_num(np.max, score), score_median=_num(np.median, score), score_worst=_num(np.min, score),
        score_std=float(np.std(score, ddof=1)) if score.size >= 2 else None,
        pos_err_median_m=_num(np.median, pos), pos_err_worst_m=_num(np.max, pos),
        rot_err_median_deg=_num(np.median, rot), rot_err_worst_deg=_num(np.max, rot),
        perturbed_pos_err_median_m=_num(np.median, col("perturbed_pos_err_m")),
        perturbed_rot_err_median_deg=_num(np.median, col("perturbed_rot_err_deg")),
        run_s_median=_num(np.median, np.array([r.run_s for r in ok], float)), run_s_total=float(run_s.sum()))


def _num(f, x) -> float | None:
    return float(f(x)) if x.size else None


def write_csv(records: list[RunRecord], path):
    """All rows as CSV (one line per run, every field; JSON-valued fields as JSON text), atomically."""
    from jaxsoft.files import atomic_open

    with atomic_open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(FIELDS)
        for r in records:
            w.writerow([_csv_value(getattr(r, k), k in JSON_FIELDS) for k in FIELDS])
    return path


def _csv_value(v, is_json):
    if v is None:
        return ""
    if is_json:
        return json.dumps(v, separators=(",", ":"))
    if isinstance(v, float):
        return repr(v)  # round-trips exactly
    return v


def common_overrides(settings) -> dict:
    """The override keys and values that every setting has (said once, not per row)."""
    if len(settings) < 2:
        return {}
    first = settings[0].overrides
    return {k: v for k, v in first.items() if all(s.overrides.get(k, object()) == v for s in settings[1:])}


def _clip(s: str, n: int) -> str:
    return s if len(s) <= n else s[: n - 3] + "..."


def _f(v, width, digits, scale=1.0) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return f"{'-':>{width}}"
    return f"{v * scale:>{width}.{digits}f}"
