"""Study files: which tasks, which settings, which seeds (TOML, parsed once into frozen data).

A study is a list of sweeps. Each sweep runs every one of its task configs under every
one of its override sets for every seed. The override sets are the product of the
sweep's ``grid`` (every combination of the listed values) and its ``settings`` (an
explicit list of override tables), on top of its fixed ``overrides``; top-level
``seeds`` and ``overrides`` are defaults for every sweep. The file format::

    name = "thesis_parameters"        # optional (default: the file's stem)
    description = "..."               # optional
    seeds = 10                        # 10 means seeds 0..9; or a list, e.g. [0, 4, 7]
    [overrides]                       # optional: for every run of every sweep
    ik_check = false

    [[sweeps]]
    name = "population"               # optional (default sweep0, sweep1, ...)
    tasks = ["../configs/exp1_kaa_baxter.toml"]   # paths relative to this file
    seeds = [0, 1, 2]                 # optional: replaces the top-level seeds
    overrides = { verify = true }     # optional: over the top-level overrides
    [sweeps.grid]                     # optional: every combination
    population = [30, 300, 3000]
    [[sweeps.settings]]               # optional: an explicit list (combined with the grid)
    perturb_m = 0.1
    perturb_deg = 10.0

Overrides (every key optional): ``population``, ``generations`` (integers),
``perturb_m``, ``perturb_deg``, ``mutation_prob`` and ``object_mass_kg`` (numbers, as in
the task config), ``ik_check`` (the IK check and refinement after the GA; default true,
as ``jaxsoft place``), ``verify`` (plan and measure each arm's joint path from the result,
as ``jaxsoft verify``; default false), ``verify_perturb`` (also that many randomly
perturbed bases, the perturbation study; default 0) and ``arms``, the arm mix: for an
arm of the task by name, another ``robot`` and/or joint-limit set ``limits``, e.g.
``arms = { kaa = { limits = "measured" } }``. A key may not be both in a sweep's grid
and in its settings. Every error names the study file and the field
(:class:`jaxsoft.errors.ConfigError`); unknown fields are refused.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
from dataclasses import dataclass
from pathlib import Path

from jaxsoft.errors import ConfigError
from jaxsoft.validate import table_fields, unique_names

_TOP = {"name", "description", "seeds", "overrides", "sweeps"}
_SWEEP = {"name", "tasks", "seeds", "overrides", "grid", "settings"}
_ARM = {"robot", "limits"}
MAX_SEEDS = 100_000


@dataclass(frozen=True)
class ArmSwap:
    """Another robot and/or joint-limit set for the arm named ``arm`` (None: keep it)."""

    arm: str
    robot: str | None = None
    limits: str | None = None

    def to_dict(self) -> dict:
        return {k: v for k, v in (("robot", self.robot), ("limits", self.limits)) if v is not None}


@dataclass(frozen=True)
class Overrides:
    """What a run changes in its task (None: the task's own value or the default)."""

    population: int | None = None
    generations: int | None = None
    perturb_m: float | None = None
    perturb_deg: float | None = None
    mutation_prob: float | None = None
    object_mass_kg: float | None = None
    ik_check: bool | None = None
    verify: bool | None = None
    verify_perturb: int | None = None
    arms: tuple[ArmSwap, ...] = ()

    @property
    def settings(self) -> dict:
        """The GA settings among the overrides (``PlacementTask.with_settings`` keywords)."""
        return {k: getattr(self, k) for k in ("population", "generations", "perturb_m", "perturb_deg",
                                              "mutation_prob") if getattr(self, k) is not None}

    @property
    def run_ik_check(self) -> bool:
        return True if self.ik_check is None else self.ik_check

    @property
    def run_verify(self) -> bool:
        return bool(self.verify) or bool(self.verify_perturb)

    def to_dict(self) -> dict:
        """Only the keys that are set, in a fixed order (the canonical form hashed into run keys)."""
        out = {k: getattr(self, k) for k in _SCALARS if getattr(self, k) is not None}
        if self.arms:
            out["arms"] = {a.arm: a.to_dict() for a in self.arms}
        return out

    def text(self) -> str:
        """``key=value`` pairs (arms as ``arms.NAME.robot=...``), or "(task settings)"."""
        return overrides_text(self.to_dict()) or "(task settings)"

    def merged(self, other: "Overrides") -> "Overrides":
        """These overrides with ``other``'s set keys on top (arm swaps merged per arm)."""
        kw = {k: getattr(other, k) if getattr(other, k) is not None else getattr(self, k) for k in _SCALARS}
        arms = {a.arm: a for a in self.arms}
        for a in other.arms:
            old = arms.get(a.arm, ArmSwap(a.arm))
            arms[a.arm] = ArmSwap(a.arm, a.robot or old.robot, a.limits or old.limits)
        return Overrides(**kw, arms=tuple(arms[k] for k in sorted(arms)))


def overrides_text(d: dict) -> str:
    """``key=value`` pairs of a canonical overrides dict (:meth:`Overrides.to_dict`)."""
    out = []
    for k, v in d.items():
        if k == "arms":
            out += [f"arms.{a}.{f}={x}" for a, swap in v.items() for f, x in swap.items()]
        else:
            out.append(f"{k}={str(v).lower() if isinstance(v, bool) else f'{v:g}' if isinstance(v, float) else v}")
    return " ".join(out)


_SCALARS = ("population", "generations", "perturb_m", "perturb_deg", "mutation_prob", "object_mass_kg",
            "ik_check", "verify", "verify_perturb")
OVERRIDE_KEYS = _SCALARS + ("arms",)


@dataclass(frozen=True)
class TaskRef:
    """A task config named by a study: the path as written (``label``) and resolved."""

    label: str
    path: Path


@dataclass(frozen=True)
class Sweep:
    """Tasks x override sets x seeds."""

    name: str
    tasks: tuple[TaskRef, ...]
    settings: tuple[Overrides, ...]
    seeds: tuple[int, ...]

    @property
    def n_runs(self) -> int:
        return len(self.tasks) * len(self.settings) * len(self.seeds)


@dataclass(frozen=True)
class Study:
    """A parsed study file."""

    name: str
    sweeps: tuple[Sweep, ...]
    description: str = ""
    source: str = ""

    @property
    def n_runs(self) -> int:
        return sum(s.n_runs for s in self.sweeps)


@dataclass(frozen=True)
class RunSpec:
    """One run of a study: a task under some overrides with one seed.

    ``task_hash``: SHA-256 of the task file's bytes; ``setting_key`` identifies (sweep,
    task path and content, overrides), the group whose seeds the report compares;
    ``run_key`` adds the seed: a study's rows are unique by it (resume skips it).
    """

    study: str
    sweep: str
    task: TaskRef
    task_hash: str
    overrides: Overrides
    seed: int

    @property
    def setting_key(self) -> str:
        return _digest([self.sweep, self.task.label, self.task_hash, self.overrides.to_dict()])

    @property
    def run_key(self) -> str:
        return _digest([self.sweep, self.task.label, self.task_hash, self.overrides.to_dict(), self.seed])


def _digest(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, separators=(",", ":")).encode()).hexdigest()[:32]


def file_hash(path) -> str:
    """SHA-256 (hex) of a file's bytes."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def study_runs(study: Study) -> list[RunSpec]:
    """Every run of the study, sweep by sweep, task by task, setting by setting, seed by seed."""
    hashes = {}
    runs = []
    for sw in study.sweeps:
        for t in sw.tasks:
            if t.path not in hashes:
                hashes[t.path] = file_hash(t.path)
            for o in sw.settings:
                for seed in sw.seeds:
                    runs.append(RunSpec(study.name, sw.name, t, hashes[t.path], o, seed))
    return runs


# ---------------------------------------------------------------------------- parsing


def load_study(path) -> Study:
    """Parse and validate a study file (TOML)."""
    from jaxsoft.placement.config import read_toml  # the task configs' reader: one set of file errors

    path = Path(path)
    if path.is_dir():
        raise ConfigError(str(path), "<file>", "is a directory, expected a study file (TOML)")
    return study_from_dict(read_toml(path), source=str(path), base_dir=path.resolve().parent,
                           default_name=path.stem)


def study_from_dict(data: dict, *, source: str = "<dict>", base_dir=".", default_name: str = "study") -> Study:
    """Build a validated :class:`Study`; task paths are relative to ``base_dir``."""
    table_fields(data, _TOP, source, "")
    name = _string(data, "name", source, "name", default_name)
    if not name.strip():
        raise ConfigError(source, "name", "must not be empty")
    description = _string(data, "description", source, "description", "")
    seeds = _seeds(data.get("seeds", 1), source, "seeds")
    overrides = _overrides(data.get("overrides", {}), source, "overrides")
    sweeps_data = data.get("sweeps")
    if not isinstance(sweeps_data, list) or not sweeps_data:
        raise ConfigError(source, "sweeps", "missing: give at least one [[sweeps]] table with its tasks")
    sweeps = tuple(_sweep(s, i, source, Path(base_dir), seeds, overrides) for i, s in enumerate(sweeps_data))
    unique_names([s.name for s in sweeps], source, lambda i: f"sweeps[{i}].name", "sweep")
    return Study(name=name, sweeps=sweeps, description=description, source=source)


def _sweep(d, i, source, base_dir: Path, seeds, overrides) -> Sweep:
    p = f"sweeps[{i}]."
    table_fields(d, _SWEEP, source, p)
    name = _string(d, "name", source, p + "name", f"sweep{i}")
    tasks = d.get("tasks")
    if not isinstance(tasks, list) or not tasks:
        raise ConfigError(source, p + "tasks", "missing: give a list of task config paths (relative to the study file)")
    refs = []
    for j, t in enumerate(tasks):
        f = f"{p}tasks[{j}]"
        if not isinstance(t, str) or not t:
            raise ConfigError(source, f, f"expected a path to a task config, got {t!r}")
        path = (base_dir / t).resolve()
        if not path.is_file():
            raise ConfigError(source, f, f"no such task config {str(path)!r}")
        if any(r.path == path for r in refs):
            raise ConfigError(source, f, f"task {t!r} listed twice")
        refs.append(TaskRef(t, path))
    if "seeds" in d:
        seeds = _seeds(d["seeds"], source, p + "seeds")
    fixed = overrides.merged(_overrides(d.get("overrides", {}), source, p + "overrides"))
    grid = _grid(d.get("grid", {}), source, p + "grid")
    items = d.get("settings", [{}])
    if not isinstance(items, list) or not items:
        raise ConfigError(source, p + "settings", "expected a non-empty list of override tables ([[sweeps.settings]])")
    listed = [_overrides(s, source, f"{p}settings[{k}]") for k, s in enumerate(items)]
    for k, s in enumerate(items):
        both = sorted(set(s) & set(grid))
        if both:
            raise ConfigError(source, f"{p}settings[{k}].{both[0]}",
                              f"also in {p}grid: give each key in the grid or in the settings, not both")
    settings, seen = [], set()
    for combo in itertools.product(*grid.values()) if grid else [()]:
        g = Overrides().merged(_overrides(dict(zip(grid, combo)), source, p + "grid")) if grid else Overrides()
        for s in listed:
            o = fixed.merged(g).merged(s)
            key = json.dumps(o.to_dict(), sort_keys=True)
            if key in seen:
                raise ConfigError(source, p + "settings", f"the same overrides twice: {key}")
            seen.add(key)
            settings.append(o)
    return Sweep(name=name, tasks=tuple(refs), settings=tuple(settings), seeds=seeds)


def _grid(d, source, prefix) -> dict:
    table_fields(d, set(OVERRIDE_KEYS), source, prefix + ".")
    out = {}
    for k, values in d.items():
        if not isinstance(values, list) or not values:
            raise ConfigError(source, f"{prefix}.{k}", f"expected a non-empty list of values, got {values!r}")
        for j, v in enumerate(values):
            _overrides({k: v}, source, f"{prefix}.{k}[{j}]", bare=True)
        if len({json.dumps(v, sort_keys=True) for v in values}) != len(values):
            raise ConfigError(source, f"{prefix}.{k}", f"a value is listed twice in {values!r}")
        out[k] = values
    return out


def _overrides(d, source, prefix, bare: bool = False) -> Overrides:
    """Parse one override table; ``bare``: ``prefix`` already names the single field."""
    table_fields(d, set(OVERRIDE_KEYS), source, prefix + ".")

    def where(k):
        return prefix if bare else f"{prefix}.{k}"

    kw = {}
    for k in ("population", "generations", "verify_perturb"):
        if k in d:
            v = d[k]
            if isinstance(v, bool) or not isinstance(v, int):
                raise ConfigError(source, where(k), f"expected an integer, got {v!r}")
            low = {"population": 4, "generations": 1, "verify_perturb": 0}[k]
            if v < low:
                raise ConfigError(source, where(k), f"must be >= {low}, got {v}")
            kw[k] = v
    for k in ("perturb_m", "perturb_deg", "mutation_prob", "object_mass_kg"):
        if k in d:
            v = d[k]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(source, where(k), f"expected a finite number, got {v!r}")
            if v < 0 or (k == "mutation_prob" and v > 1):
                raise ConfigError(source, where(k), f"must be {'in [0, 1]' if k == 'mutation_prob' else '>= 0'}, "
                                                    f"got {v}")
            kw[k] = float(v)
    for k in ("ik_check", "verify"):
        if k in d:
            if not isinstance(d[k], bool):
                raise ConfigError(source, where(k), f"expected true or false, got {d[k]!r}")
            kw[k] = d[k]
    arms = []
    if "arms" in d:
        a = d["arms"]
        f = where("arms")
        if not isinstance(a, dict):
            raise ConfigError(source, f, "expected a table { ARM_NAME = { robot = ..., limits = ... } }")
        for name in sorted(a):
            swap = a[name]
            table_fields(swap, _ARM, source, f"{f}.{name}.")
            if not swap:
                raise ConfigError(source, f"{f}.{name}", "give robot and/or limits")
            for k in ("robot", "limits"):
                if k in swap and (not isinstance(swap[k], str) or not swap[k]):
                    raise ConfigError(source, f"{f}.{name}.{k}", f"expected a name, got {swap[k]!r}")
            if "robot" in swap:
                from jaxsoft.placement.config import check_robot_name  # the robots a task config accepts

                check_robot_name(swap["robot"], source, f"{f}.{name}.robot")
            arms.append(ArmSwap(name, swap.get("robot"), swap.get("limits")))
    return Overrides(**kw, arms=tuple(arms))


def _seeds(v, source, fieldname) -> tuple[int, ...]:
    if isinstance(v, int) and not isinstance(v, bool):
        if not 1 <= v <= MAX_SEEDS:
            raise ConfigError(source, fieldname, f"a number of seeds must be in 1..{MAX_SEEDS}, got {v}")
        return tuple(range(v))
    if isinstance(v, list) and v and all(isinstance(s, int) and not isinstance(s, bool) for s in v):
        if any(s < 0 for s in v):
            raise ConfigError(source, fieldname, f"seeds must be >= 0, got {v}")
        if len(set(v)) != len(v):
            raise ConfigError(source, fieldname, f"a seed is listed twice in {v}")
        return tuple(v)
    raise ConfigError(source, fieldname, f"expected a number of seeds or a non-empty list of integers, got {v!r}")


def _string(d, key, source, fieldname, default) -> str:
    v = d.get(key, default)
    if not isinstance(v, str):
        raise ConfigError(source, fieldname, f"expected a string, got {v!r}")
    return v
