"""What the Algorithm 5 objective made of one object pose and arm: :class:`PoseStatus`.

The folded tables store one status per bin (int8, the enum's value); results store one
per pose and arm, and ``result.json`` writes its lower-case name ("direct", "face", ...).
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np


class PoseStatus(IntEnum):
    """How pose k was scored for arm i (Algorithm 5, Fig. 4.5)."""

    DIRECT = 0  # its bin is reached and holds the load: the bin's manipulability
    FACE = 1  # else a face neighbour (6) is: 3/4 of their mean manipulability
    EDGE = 2  # else an edge neighbour (12): 1/2
    CORNER = 3  # else a corner neighbour (8): 1/4
    PENALTY = 4  # inside the table, nothing qualifying: the penalty
    OUTSIDE = 5  # outside the table's Cartesian bounds: the penalty

    @property
    def label(self) -> str:
        """The name written to result.json ("direct", "face", ...)."""
        return self.name.lower()

    @classmethod
    def from_label(cls, label: str) -> "PoseStatus":
        try:
            return cls[label.upper()]
        except KeyError:
            raise ValueError(f"unknown pose status {label!r}: expected one of "
                             f"{', '.join(s.label for s in cls)}") from None


NEIGHBOURS = (PoseStatus.FACE, PoseStatus.EDGE, PoseStatus.CORNER)  # Algorithm 5's rings, inner first
PENALISED = (PoseStatus.PENALTY, PoseStatus.OUTSIDE)


def is_neighbour(status) -> np.ndarray:
    """Status array (...) -> bool (...): scored through a neighbour ring."""
    return np.isin(np.asarray(status), [int(s) for s in NEIGHBOURS])


def is_penalised(status) -> np.ndarray:
    """Status array (...) -> bool (...): scored the penalty (inside or outside the table)."""
    return np.isin(np.asarray(status), [int(s) for s in PENALISED])
