"""The :class:`Table` pytree: dense per-bin arrays of one arm's binned workspace.

Arrays are flat (length ``spec.size``), C-order over ``spec.shape`` = (nx, ny, nz, nr, nr,
nr), so a pose's bin is found by integer arithmetic and one gather (no bisection, no dict,
unlike the thesis's Python dict that took 4.5 min to load). ``Table.grid(name)`` gives the
6-D view.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.robot.model import register_dataclass
from jaxsoft.tables.spec import TableSpec

# The payload (Eq. 4.5) is computed for gravity along -z of the arm's base frame; a table
# is valid only for bases that keep that axis vertical (see jaxsoft.tables.query.base_is_upright).
GRAVITY_BASE = (0.0, 0.0, -1.0)

VALUE_FIELDS = ("reached", "w_max", "payload_at_w", "payload_best", "hits")


@dataclass(frozen=True)
class Table:
    """One arm's workspace table (thesis Sec. 4.2.1, Algorithm 4).

    Leaves, each (spec.size,) flat over spec.shape:
        reached: bool, some configuration's tip pose fell in the bin.
        w_max: float32, the maximum Yoshikawa manipulability (Eq. 4.1) of those
            configurations (0 where not reached).
        payload_at_w: float32, F_max (Eq. 4.5) [N] of the configuration that gave w_max
            (the largest among ties).
        payload_best: float32, the largest F_max of any configuration in the bin [N].
        hits: int32, how many configurations fell in the bin.
    Static: spec, robot_name, robot_fingerprint, gravity_base (unit vector of gravity in
    the base frame the payload assumes), n_configurations (how many were evaluated),
    n_outside (how many fell outside the Cartesian bounds).
    """

    reached: jax.Array
    w_max: jax.Array
    payload_at_w: jax.Array
    payload_best: jax.Array
    hits: jax.Array
    spec: TableSpec = field(metadata=dict(static=True), default=TableSpec())
    robot_name: str = field(metadata=dict(static=True), default="")
    robot_fingerprint: str = field(metadata=dict(static=True), default="")
    gravity_base: tuple = field(metadata=dict(static=True), default=GRAVITY_BASE)
    n_configurations: int = field(metadata=dict(static=True), default=0)
    n_outside: int = field(metadata=dict(static=True), default=0)

    @property
    def shape(self) -> tuple:
        return self.spec.shape

    def grid(self, name: str):
        """One value array viewed as spec.shape (nx, ny, nz, nr, nr, nr)."""
        return getattr(self, name).reshape(self.spec.shape)

    @property
    def n_reached(self) -> int:
        return int(np.count_nonzero(np.asarray(self.reached)))

    def replace(self, **changes) -> "Table":
        return dataclasses.replace(self, **changes)

    def summary(self) -> dict:
        """Plain-Python facts about the table (for `jaxsoft tables info` and reports)."""
        reached = np.asarray(self.reached)
        w = np.asarray(self.w_max)[reached]
        f = np.asarray(self.payload_at_w)[reached]
        return {
            "robot": self.robot_name,
            "robot_fingerprint": self.robot_fingerprint,
            "spec_hash": self.spec.spec_hash(),
            "spec": self.spec.to_dict(),
            "shape": list(self.spec.shape),
            "bins": self.spec.size,
            "bins_reached": int(reached.sum()),
            "configurations": self.n_configurations,
            "configurations_outside_bounds": self.n_outside,
            "w_max_max": float(w.max()) if w.size else 0.0,
            "w_max_mean": float(w.mean()) if w.size else 0.0,
            "payload_at_w_median_n": float(np.median(f)) if f.size else 0.0,
            "gravity_base": list(self.gravity_base),
        }


register_dataclass(Table)  # its leaves: VALUE_FIELDS


def host_zeros(n: int, dtype) -> np.ndarray:
    """Zeros (n,), page-aligned (so JAX can adopt the buffer uncopied) and pre-faulted.

    Anonymous mmap with MAP_POPULATE where available (Linux): on this VM touching fresh
    pages one by one cost 0.1-0.6 s per 155 MB array, populating them in bulk 0.07 s.
    """
    import mmap

    dtype = np.dtype(dtype)
    nbytes = max(1, n * dtype.itemsize)
    populate = getattr(mmap, "MAP_POPULATE", 0)
    if hasattr(mmap, "MAP_ANONYMOUS"):
        m = mmap.mmap(-1, nbytes, flags=mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS | populate)
        return np.frombuffer(m, dtype, count=n)
    buf = np.zeros(nbytes + 64, np.uint8)
    off = (-buf.ctypes.data) % 64
    return buf[off:off + n * dtype.itemsize].view(dtype)
