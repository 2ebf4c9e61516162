"""Worst-case payload margin along the path (beyond the thesis's objective).

Algorithm 5 checks the load only as a threshold (a bin holds it or scores the penalty);
how much margin is left is not scored. This term is the smallest margin over every pose
and arm, ``min_k,i (F_max(bin_k,i) - m g / n_arms)`` [N] (the F_max of each bin's stored
configuration, Eqs. 4.4-4.5; a pose in no reached bin counts as no payload at all),
times ``weight_per_n``. Coupled: the worst case over the arms.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax.numpy as jnp

from jaxsoft.placement.terms.base import DesignTerm


@dataclass(frozen=True)
class PathPayload(DesignTerm):
    """``weight_per_n`` times the worst payload margin along the path [N] (module docstring)."""

    weight_per_n: float = 1.0
    kind = "path_payload"
    separable = False
    channels = ("payload_margin_n",)

    def values(self, design):
        return self.weight_per_n * jnp.min(design.at_poses["payload_margin_n"], axis=(-2, -1))
