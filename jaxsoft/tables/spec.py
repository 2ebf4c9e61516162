"""What a workspace table covers: Cartesian bounds, bin sizes, joint step, sampling (Table 4.1).

A table bins the tip pose ``T_a_e`` of every sampled configuration into a dense 6-D grid:
position bins of size ``d_xyz`` centred on ``lower, lower + d, ..., upper`` and
orientation bins of size ``d_rot`` centred on ``-pi, -pi + d_rot, ...`` for each component
of the canonical rotation vector, wrapped to [-pi, pi); see
``jaxsoft.tables.query.bin_index``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass

import numpy as np

from jaxsoft import validate
from jaxsoft.errors import ConfigError

SAMPLING_MODES = ("grid", "random", "sobol", "product")

# Bumped whenever the binning rule or the stored quantities change, so cached tables built
# by an older rule are never mistaken for current ones (it is part of the spec hash).
BUILD_RULE_VERSION = 1


def _count(span: float, step: float) -> int:
    """Number of bins of size ``step`` that cover ``span``; exact multiples are not rounded up."""
    k = span / step
    return int(round(k)) if abs(k - round(k)) < 1e-6 else int(math.ceil(k))


@dataclass(frozen=True)
class TableSpec:
    """Bounds and resolution of one arm's workspace table (thesis Table 4.1).

    lower, upper: (3,) Cartesian bounds of the tip position in the base frame [m].
    d_xyz: (3,) position bin sizes [m].
    d_rot: orientation bin size per rotation-vector component [rad].
    dq: joint step of the grid [rad] (grid mode).
    sampling: "grid" (every joint stepped by dq through its limits, as Algorithm 4);
        for arms whose full grid is too large, n_samples configurations drawn
        "random" (i.i.d. uniform in the joint limits), "sobol" (a scrambled Sobol
        sequence in all n joints), or "product" (scrambled-Sobol points of the first and
        of the last joints, every pairing of the two sets: a product design like the
        grid, which the factorized build evaluates several times faster: 6-7x for 2 M
        Baxter configurations in benchmarks/tables.py, for 3 % fewer bins reached).
    n_samples: number of configurations in the sampling modes (ignored for "grid").
    seed: seed of the random / scrambled Sobol samples.
    """

    lower: tuple = (-1.0, -1.0, -1.0)
    upper: tuple = (1.0, 1.0, 1.0)
    d_xyz: tuple = (0.1, 0.1, 0.1)
    d_rot: float = math.radians(30.0)
    dq: float = math.radians(10.0)
    sampling: str = "grid"
    n_samples: int = 0
    seed: int = 0

    def __post_init__(self):
        # Normalise to hashable tuples of floats (specs are static arguments and dict keys).
        for name in ("lower", "upper", "d_xyz"):
            raw = getattr(self, name)
            try:
                v = tuple(float(x) for x in np.asarray(raw, dtype=float).reshape(-1))
            except (TypeError, ValueError):
                v = ()
            if len(v) != 3 or not all(math.isfinite(x) for x in v):
                raise ConfigError("table spec", name, f"expected 3 finite numbers, got {raw!r}")
            object.__setattr__(self, name, v)
        # A joint step beyond a turn, or a rotation bin beyond 2 pi, means nothing.
        object.__setattr__(self, "d_rot", validate.number(self.d_rot, "d_rot", "table spec", lo=0, lo_open=True,
                                                          hi=2 * math.pi + 1e-9))
        object.__setattr__(self, "dq", validate.number(self.dq, "dq", "table spec", lo=0, lo_open=True,
                                                       hi=2 * math.pi + 1e-9))
        object.__setattr__(self, "n_samples", validate.integer(self.n_samples, "n_samples", "table spec", lo=0))
        object.__setattr__(self, "seed", validate.seed(self.seed, "seed", "table spec"))
        if any(u <= lo for lo, u in zip(self.lower, self.upper)):
            raise ConfigError("table spec", "upper", f"must exceed lower on every axis, got lower={self.lower} upper={self.upper}")
        if any(d <= 0 for d in self.d_xyz):
            raise ConfigError("table spec", "d_xyz", f"bin sizes must be > 0 m, got {self.d_xyz}")
        k = 2 * math.pi / self.d_rot
        if not (k >= 1 - 1e-9 and abs(k - round(k)) < 1e-6):
            raise ConfigError("table spec", "d_rot", f"must divide 2 pi (360 deg) into a whole number of "
                              f"bins (e.g. 30 deg), got {math.degrees(self.d_rot):g} deg")
        if self.sampling not in SAMPLING_MODES:
            raise ConfigError("table spec", "sampling", f"expected one of {', '.join(SAMPLING_MODES)}, got {self.sampling!r}")
        if self.sampling != "grid" and self.n_samples <= 0:
            raise ConfigError("table spec", "n_samples", f"sampling {self.sampling!r} needs n_samples > 0")

    @property
    def n_pos(self) -> tuple:
        """(nx, ny, nz) position bins: centres lower, lower + d, ... up to (at least) upper."""
        return tuple(_count(u - lo, d) + 1 for lo, u, d in zip(self.lower, self.upper, self.d_xyz))

    @property
    def n_rot(self) -> int:
        """Orientation bins per rotation-vector component over [-pi, pi) (2 pi / d_rot)."""
        return int(round(2 * math.pi / self.d_rot))

    @property
    def shape(self) -> tuple:
        """(nx, ny, nz, nr, nr, nr)."""
        nr = self.n_rot
        return self.n_pos + (nr, nr, nr)

    @property
    def size(self) -> int:
        """Bins (Python int: a spec too large to build still has a size to report)."""
        return math.prod(self.shape)

    def joint_grid(self, q_min, q_max) -> list[np.ndarray]:
        """Per joint, the grid values ``q_min + k dq`` up to ``q_max`` (both ends included
        when the range is a multiple of dq). A joint with infinite limits (continuous)
        gets one full turn, ``-pi + k h`` for k < m = ceil(2 pi / dq) with h = 2 pi / m <= dq:
        no endpoint twice (pi is -pi). Returns a list of (m_j,) float64 arrays."""
        out = []
        for lo, hi, m in zip(np.asarray(q_min, float), np.asarray(q_max, float), self.joint_counts(q_min, q_max)):
            if not (math.isfinite(lo) and math.isfinite(hi)):
                out.append(-math.pi + (2 * math.pi / m) * np.arange(m))
            else:
                out.append(lo + self.dq * np.arange(m))
        return out

    def joint_counts(self, q_min, q_max) -> list[int]:
        """Length of each joint's grid (see :meth:`joint_grid`), without building it."""
        out = []
        for lo, hi in zip(np.asarray(q_min, float), np.asarray(q_max, float)):
            if not (math.isfinite(lo) and math.isfinite(hi)):
                out.append(int(math.ceil(2 * math.pi / self.dq - 1e-6)))
            else:
                out.append(int(math.floor((hi - lo) / self.dq + 1e-6)) + 1)
        return out

    def n_configurations(self, robot) -> int:
        """Configurations the build evaluates for ``robot`` (grid product or n_samples)."""
        if self.sampling != "grid":
            return self.n_samples
        return math.prod(self.joint_counts(robot.q_min, robot.q_max))

    def to_dict(self) -> dict:
        return dataclasses.asdict(self) | {"lower": list(self.lower), "upper": list(self.upper),
                                           "d_xyz": list(self.d_xyz)}

    @classmethod
    def from_dict(cls, d: dict, source: str = "table spec") -> "TableSpec":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ConfigError(source, sorted(unknown)[0], f"unknown field; valid fields are {', '.join(sorted(known))}")
        return cls(**d)

    def spec_hash(self) -> str:
        """Hash of every field and of the build rule version (tables are keyed on it)."""
        text = json.dumps({"rule": BUILD_RULE_VERSION, **self.to_dict()}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


# Sampled configurations of the product design for an arm whose full 10 deg grid is too
# large (the size Baxter's file chooses; see robots/baxter.toml).
PRODUCT_SAMPLES = 60_000_000

# A robot file's [table] keys (units in the names) -> TableSpec fields and scale to SI.
_ROBOT_TABLE = {"lower_m": ("lower", 1.0), "upper_m": ("upper", 1.0), "d_xyz_m": ("d_xyz", 1.0),
                "d_rot_deg": ("d_rot", math.pi / 180), "dq_deg": ("dq", math.pi / 180),
                "sampling": ("sampling", None), "n_samples": ("n_samples", None), "seed": ("seed", None)}


def replace_spec(spec: TableSpec, changes: dict, source: str, names: dict | None = None) -> TableSpec:
    """``spec`` with some fields replaced (TableSpec field -> value, SI), validated; a bad
    value is a :class:`ConfigError` naming ``source`` and the field as the user wrote it
    (``names``: TableSpec field -> e.g. ``arms[0].table.dq_deg`` or ``--dq-deg``), not
    "table spec"."""
    try:
        return dataclasses.replace(spec, **changes)
    except ConfigError as exc:
        raise ConfigError(source, (names or {}).get(exc.field, exc.field), exc.problem) from None


def spec_from_robot_table(table: dict, source: str, where: str = "table") -> TableSpec:
    """A :class:`TableSpec` from a robot file's ``[table]`` (errors name the file and field)."""
    kw = {}
    for key, value in table.items():
        if key not in _ROBOT_TABLE:
            raise ConfigError(source, f"{where}.{key}", f"unknown field; expected one of {', '.join(_ROBOT_TABLE)}")
        name, scale = _ROBOT_TABLE[key]
        if scale is not None:
            try:
                value = np.asarray(value, dtype=float) * scale
            except (TypeError, ValueError):
                raise ConfigError(source, f"{where}.{key}", f"expected numbers, got {value!r}") from None
            value = tuple(value) if value.ndim else float(value)
        kw[name] = value
    return replace_spec(TableSpec(), kw, source, {name: f"{where}.{key}" for key, (name, _) in _ROBOT_TABLE.items()})


def default_spec(robot_name: str, robot=None) -> TableSpec:
    """The table spec of a robot: its file's ``[table]`` for a shipped robot (Table 4.1
    for Kaa and Baxter; see ``robots/*.toml``).

    Any other robot (given as ``robot``): a cube around its first joint that holds every
    tip position the arm can reach (the joint's offset from the base plus and minus
    ``robot.reach``, rounded out to 0.1 m), the 10 deg grid, or a product design of
    ``PRODUCT_SAMPLES`` configurations where that grid exceeds twice as many; position-only
    arms (fewer than 6 joints) get a single orientation bin.
    """
    from jaxsoft.robot.registry import robot_settings

    table, source = robot_settings(robot_name, "table")
    if table is not None:
        return spec_from_robot_table(table, source)
    if robot is not None:
        return reach_spec(robot)
    raise ConfigError(source or "table spec", "table", f"no default table spec for {robot_name!r}: give its robot "
                      "(or a full spec), or add a [table] section to its robot file")


def reach_spec(robot) -> TableSpec:
    """The default table of a robot without a ``[table]``: see :func:`default_spec`."""
    deg = math.radians
    c, r = robot.first_joint_position, robot.reach
    lower = tuple(math.floor((x - r) * 10 - 1e-9) / 10 for x in c)
    upper = tuple(math.ceil((x + r) * 10 + 1e-9) / 10 for x in c)
    rot = deg(30) if robot.n_joints >= 6 else 2 * math.pi
    spec = TableSpec(lower=lower, upper=upper, d_rot=rot, dq=deg(10), sampling="grid")
    if spec.n_configurations(robot) > 2 * PRODUCT_SAMPLES:  # too large a grid: a product design
        spec = dataclasses.replace(spec, sampling="product", n_samples=PRODUCT_SAMPLES)
    return spec
