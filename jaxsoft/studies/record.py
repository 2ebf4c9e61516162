"""What one run of a study produced: a :class:`RunRecord`, one row of the study database.

A record is complete or absent: executors build it only once the run has finished (or
failed), and the store writes it in one transaction. JSON-valued fields are plain
lists/dicts (already JSON-safe), so a record round-trips through the database unchanged.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

OK, FAILED = "ok", "failed"
STATUSES = (OK, FAILED)


@dataclass(frozen=True)
class RunRecord:
    """One finished run.

    Identity: ``study``, ``sweep``, ``run_key`` (unique per study), ``setting_key`` (the
    run without its seed), ``task_name``, ``task_path`` (as the study file writes it),
    ``task_hash`` (SHA-256 of the task file), ``overrides`` (canonical dict), ``seed``.
    Outcome: ``status`` ("ok" or "failed") and ``error`` (one line, failed runs only).
    ``problem_key``: hash of what the task asks (arms with their robots, limits, grasps,
    base bounds and tables; object poses and mass), without its GA settings, so settings
    of one problem are compared across task files (exp. 1 and 2 are one problem).
    Effective settings after the overrides: ``population``, ``generations``,
    ``perturb_m``, ``perturb_deg``, ``mutation_prob``, ``object_mass_kg``, ``arms``
    ([{name, robot, limits}]), ``ik_check`` and ``verify_perturb`` (None: no verification).
    Result: ``score`` (Algorithm 5, after the IK check's refinement if it moved a base),
    ``feasible``, ``bases`` ([{arm, xyz, euler_xzx_deg}]), ``history_max`` and
    ``history_mean`` (per generation), ``result`` (the other stable keys of result.json:
    fractions, never_reached, ik_check, warnings, n_evaluated; and ``tables_read``, how
    many tables this run read or built itself: 0 when the executor's shared ones served),
    ``ik_follows`` (None
    without the IK check). Verification: ``verify`` (per arm and perturbation summaries),
    ``verify_pos_err_m`` and ``verify_rot_err_deg`` (worst over arms and poses, from the
    result's bases), ``perturbed_pos_err_m`` and ``perturbed_rot_err_deg`` (median over the
    perturbed bases of their worst error). ``timings`` [s] per stage and ``run_s`` wall
    time of the whole run; ``jaxsoft_version``, ``jax_version``, ``host``, ``pid``,
    ``started_at`` and ``finished_at`` (ISO 8601, UTC).
    """

    study: str
    sweep: str
    run_key: str
    setting_key: str
    task_name: str
    task_path: str
    task_hash: str
    overrides: dict
    seed: int
    status: str
    error: str | None = None
    problem_key: str | None = None
    population: int | None = None
    generations: int | None = None
    perturb_m: float | None = None
    perturb_deg: float | None = None
    mutation_prob: float | None = None
    object_mass_kg: float | None = None
    arms: list = field(default_factory=list)
    ik_check: bool | None = None
    verify_perturb: int | None = None
    score: float | None = None
    feasible: bool | None = None
    bases: list = field(default_factory=list)
    history_max: list = field(default_factory=list)
    history_mean: list = field(default_factory=list)
    result: dict = field(default_factory=dict)
    ik_follows: bool | None = None
    verify: dict | None = None
    verify_pos_err_m: float | None = None
    verify_rot_err_deg: float | None = None
    perturbed_pos_err_m: float | None = None
    perturbed_rot_err_deg: float | None = None
    timings: dict = field(default_factory=dict)
    run_s: float = 0.0
    jaxsoft_version: str = ""
    jax_version: str = ""
    host: str = ""
    pid: int = 0
    started_at: str = ""
    finished_at: str = ""

    @property
    def ok(self) -> bool:
        return self.status == OK

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "RunRecord":
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


FIELDS = tuple(f.name for f in dataclasses.fields(RunRecord))
JSON_FIELDS = ("overrides", "arms", "bases", "history_max", "history_mean", "result", "verify", "timings")
