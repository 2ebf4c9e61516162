"""Verification of a placement (thesis Sec. 4.3, Figs. 4.10-4.21), a layer above placement.

- :mod:`~jaxsoft.verify.placed`: the input, arms at their bases and the object poses (a
  path or a set, with the paths to plan through a set), from a ``PlacementResult`` (in
  memory or read from a ``result.json``);
- :mod:`jaxsoft.tracking` (below placement): each arm's joint path or per-pose solutions,
  measured by FK;
- :mod:`~jaxsoft.verify.perturb`: the perturbation study;
- :mod:`~jaxsoft.verify.report`: the typed result (``verify.json``, the summary);
- :mod:`~jaxsoft.verify.run`: :func:`verify_placement` (in memory) and :func:`verify_dir`;
- :mod:`~jaxsoft.verify.plots`: the PNGs (matplotlib loads only there).
"""

from jaxsoft.verify.perturb import PerturbationStudy, PerturbedArm, perturb_bases
from jaxsoft.verify.placed import PlacedArm, Placement, placement_from_result, read_placement, track_arm
from jaxsoft.verify.report import ArmReport, PathReport, VerifyReport
from jaxsoft.verify.run import verify_dir, verify_placement

__all__ = ["ArmReport", "PathReport", "PerturbationStudy", "PerturbedArm", "PlacedArm", "Placement", "VerifyReport",
           "perturb_bases", "placement_from_result", "read_placement", "track_arm", "verify_dir", "verify_placement"]
