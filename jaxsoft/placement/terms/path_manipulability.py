"""Worst-case manipulability along the path (beyond the thesis's objective).

Algorithm 5 sums the scaled manipulability over the poses, so a design that is excellent
at most poses and nearly singular at one can win. This term is the smallest scaled
manipulability (Eq. 4.1, divided by the table's largest, as Algorithm 5 scales it) of the
bins of every pose and arm, 0 where a pose is in no reached bin, times ``weight``.
Coupled: the worst case over the arms.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp

from jaxsoft.placement.terms.base import DesignTerm


@dataclass(frozen=True)
class PathManipulability(DesignTerm):
    """``weight`` times the worst scaled manipulability along the path (module docstring)."""

    weight: float = 1.0
    kind = "path_manipulability"
    separable = False
    channels = ("manipulability",)

    def values(self, design):
        return self.weight * jnp.min(design.at_poses["manipulability"], axis=(-2, -1))
