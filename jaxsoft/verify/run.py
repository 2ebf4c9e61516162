"""Verifying a placement: every arm's joint path along the object path from its placed
base, measured by FK (:mod:`jaxsoft.tracking`), and optionally the same from randomly
perturbed bases; in memory (:func:`verify_placement`) or for a result directory, writing
``verify.json`` and the plots (:func:`verify_dir`)."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

from jaxsoft.progress import ProgressFn, report
from jaxsoft.verify.perturb import PerturbationStudy, PerturbedArm, perturb_bases
from jaxsoft.verify.placed import Placement, read_placement, track_arm
from jaxsoft.verify.report import ArmReport, VerifyReport

DEFAULT_PERTURB_M = 0.1  # offsets of the study when the placement has none [m]
DEFAULT_PERTURB_DEG = 10.0  # [deg]


def verify_placement(placement: Placement, *, key, perturb: int = 0, perturb_m: float | None = None,
                     perturb_deg: float | None = None, progress: ProgressFn | None = None,
                     **plan_kwargs) -> VerifyReport:
    """Plan and measure every arm's path from its placed base; nothing is written.

    Args:
        placement: from :func:`~jaxsoft.verify.read_placement` or
            :func:`~jaxsoft.verify.placement_from_result`.
        key: ``jax.random`` key (IK restarts and perturbations).
        perturb: > 0 adds the perturbation study with that many random designs, offsets
            up to ``perturb_m`` [m] and ``perturb_deg`` [deg] (default: the placement's own
            perturbation sizes, else 0.1 m and 10 deg).
        progress: called with stages "verify" and "verify_perturb", one step per arm.
        plan_kwargs: passed to :func:`jaxsoft.joint_paths.plan_joint_path`.

    Returns:
        :class:`VerifyReport` (without plots).
    """
    import jax

    A = len(placement.arms)
    t0 = time.perf_counter()
    arms = []
    for i, arm in enumerate(placement.arms):
        report(progress, "verify", i, A, f"planning the joint path of arm {arm.name!r} ({i + 1}/{A})")
        arms.append(ArmReport(arm.name, track_arm(arm, placement.object_poses, key=jax.random.fold_in(key, i),
                                                  **plan_kwargs)))
    report(progress, "verify", A, A)
    timings = {"plan_s": time.perf_counter() - t0}
    study = None
    if perturb > 0:
        max_m = perturb_m if perturb_m is not None else (placement.perturb_m or DEFAULT_PERTURB_M)
        max_deg = perturb_deg if perturb_deg is not None else (placement.perturb_deg or DEFAULT_PERTURB_DEG)
        t0 = time.perf_counter()
        bases = perturb_bases(placement, perturb, key=jax.random.fold_in(key, 1000), max_m=max_m, max_deg=max_deg)
        perturbed = []
        for i, arm in enumerate(placement.arms):
            report(progress, "verify_perturb", i, A,
                   f"planning arm {arm.name!r} from {perturb} perturbed bases ({i + 1}/{A})")
            t = track_arm(arm, placement.object_poses, key=jax.random.fold_in(key, 2000 + i), T_w_a=bases[:, i],
                          **plan_kwargs)
            perturbed.append(PerturbedArm.from_tracking(arm.name, t))
        report(progress, "verify_perturb", A, A)
        timings["perturb_s"] = time.perf_counter() - t0
        study = PerturbationStudy(max_m=float(max_m), max_deg=float(max_deg), bases=bases, arms=tuple(perturbed))
    settings = {k: (float(v) if isinstance(v, float) else v) for k, v in plan_kwargs.items()}
    return VerifyReport(source=placement.source, n_poses=int(placement.object_poses.shape[0]), settings=settings,
                        arms=tuple(arms), timings=timings, perturbation=study)


def verify_dir(out_dir, *, seed: int = 0, perturb: int = 0, perturb_m: float | None = None,
               perturb_deg: float | None = None, plots: bool = True, progress: ProgressFn | None = None,
               **plan_kwargs) -> VerifyReport:
    """Verify the placement in ``out_dir`` (its ``result.json``) and write
    ``out_dir/verify.json`` (:meth:`VerifyReport.to_dict`) and, with ``plots``, the PNGs.
    ``seed`` makes the key; the other arguments as :func:`verify_placement`."""
    import jax

    from jaxsoft.files import write_json_atomic

    out_dir = Path(out_dir)
    placement = read_placement(out_dir)
    rep = verify_placement(placement, key=jax.random.key(seed), perturb=perturb, perturb_m=perturb_m,
                           perturb_deg=perturb_deg, progress=progress, **plan_kwargs)
    rep = dataclasses.replace(rep, settings={"seed": seed} | rep.settings)
    if plots:
        from jaxsoft.verify.plots import write_plots

        rep = dataclasses.replace(rep, plots=tuple(str(p) for p in write_plots(out_dir, rep)))
    write_json_atomic(rep.to_dict(), out_dir / "verify.json")
    return rep
