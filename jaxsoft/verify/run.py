"""Verifying a placement: every arm's tracking of the object poses from its placed base
(a path: its joint path; a set: each pose on its own, then the paths planned through it),
measured by FK (:mod:`jaxsoft.tracking`), and optionally the same from randomly perturbed
bases; in memory (:func:`verify_placement`) or for a result directory, writing
``verify.json`` and the plots (:func:`verify_dir`)."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from jaxsoft.progress import ProgressFn, report
from jaxsoft.verify.perturb import PerturbationStudy, PerturbedArm, perturb_bases
from jaxsoft.verify.placed import Placement, read_placement, track_arm
from jaxsoft.verify.report import ArmReport, PathReport, VerifyReport

DEFAULT_PERTURB_M = 0.1  # offsets of the study when the placement has none [m]
DEFAULT_PERTURB_DEG = 10.0  # [deg]


def verify_placement(placement: Placement, *, key, perturb: int = 0, perturb_m: float | None = None,
                     perturb_deg: float | None = None, collisions: bool = True, progress: ProgressFn | None = None,
                     **plan_kwargs) -> VerifyReport:
    """Track every arm's poses from its placed base, measured by FK; nothing is written.

    A path is planned as one joint path per arm; a set is solved pose by pose (each on its
    own), and then its paths (a grid's four corner-to-corner diagonals, the task's own)
    are planned as joint paths, the thesis's check of experiment 6.

    Args:
        placement: from :func:`~jaxsoft.verify.read_placement` or
            :func:`~jaxsoft.verify.placement_from_result`.
        key: ``jax.random`` key (IK restarts and perturbations).
        perturb: > 0 adds the perturbation study with that many random designs, offsets
            up to ``perturb_m`` [m] and ``perturb_deg`` [deg] (default: the placement's own
            perturbation sizes, else 0.1 m and 10 deg): the same tracking of the poses from
            every perturbed design.
        collisions: check every arm's configurations against the other arms', the object's
            box and the scene at every pose (:mod:`jaxsoft.placement.clearance`; a pose in
            contact fails like an unreached one) and report the clearances.
        progress: called with stages "verify", "verify_paths" and "verify_perturb", one step per arm.
        plan_kwargs: passed to :func:`jaxsoft.joint_paths.plan_joint_path` (and, for a set's
            poses, to :func:`jaxsoft.ik.solve_ik`).

    Returns:
        :class:`VerifyReport` (without plots).
    """
    import jax

    from jaxsoft.placement.clearance import ClearanceCheck
    from jaxsoft.placement.criteria import failures

    A = len(placement.arms)
    kind = "set" if placement.is_set else "path"
    robots = [arm.load_robot() for arm in placement.arms]
    t0 = time.perf_counter()
    arms = []
    what = "solving each pose" if placement.is_set else "planning the joint path"
    for i, arm in enumerate(placement.arms):
        report(progress, "verify", i, A, f"{what} of arm {arm.name!r} ({i + 1}/{A}, "
                                         f"{placement.object_poses.shape[0]:,} poses)")
        t = track_arm(arm, placement.object_poses, key=jax.random.fold_in(key, i), as_set=placement.is_set,
                      robot=robots[i], **plan_kwargs)
        failed = failures(placement.criteria, robots[i], t, arm.T_w_a)[0] if placement.criteria else ()
        arms.append(ArmReport(arm.name, t, kind, tuple(failed)))
    report(progress, "verify", A, A)
    timings = {"plan_s": time.perf_counter() - t0}
    clearance = None
    coupled = ClearanceCheck.of_arms(placement.arms, placement.object_poses, placement.collision,
                                     robots) if collisions else None
    if coupled is not None:  # every arm against all the others' paths (all known here)
        t0 = time.perf_counter()
        qs = [a.tracking.q for a in arms]
        for i, (arm, rep) in enumerate(zip(placement.arms, arms)):
            mine = coupled.criteria(i, {j: (b.T_w_a, qs[j]) for j, b in enumerate(placement.arms) if j != i})
            arms[i] = ArmReport(rep.arm, rep.tracking, kind, rep.failed + tuple(failures(mine, robots[i], rep.tracking,
                                                                                         arm.T_w_a)[0]))
        clearance = coupled.summary([a.T_w_a for a in placement.arms], qs)
        timings["clearance_s"] = time.perf_counter() - t0
    paths = ()
    if placement.paths:
        t0 = time.perf_counter()
        n = len(placement.paths)
        by_len: dict[int, list[int]] = {}  # paths of one length are planned together, per arm
        for j, (_, T_w_o) in enumerate(placement.paths):
            by_len.setdefault(T_w_o.shape[0], []).append(j)
        tracked: dict[tuple[int, int], object] = {}
        for g, (K, js) in enumerate(by_len.items()):
            for i, arm in enumerate(placement.arms):
                report(progress, "verify_paths", i + g * A, A * len(by_len),
                       f"planning {len(js)} of {n} paths ({K} poses each) for arm {arm.name!r}")
                T_w_o = np.stack([placement.paths[j][1] for j in js])
                t = track_arm(arm, T_w_o, key=jax.random.fold_in(key, 3000 + 16 * g + i),
                              T_w_a=np.repeat(arm.T_w_a[None], len(js), 0), robot=robots[i], **plan_kwargs)
                for c, j in enumerate(js):
                    tracked[j, i] = t.base(c)
        report(progress, "verify_paths", A * len(by_len), A * len(by_len))
        paths = tuple(PathReport(name, tuple(ArmReport(arm.name, tracked[j, i]) for i, arm in enumerate(placement.arms)))
                      for j, (name, _) in enumerate(placement.paths))
        timings["paths_s"] = time.perf_counter() - t0
    study = None
    if perturb > 0:
        max_m = perturb_m if perturb_m is not None else (placement.perturb_m or DEFAULT_PERTURB_M)
        max_deg = perturb_deg if perturb_deg is not None else (placement.perturb_deg or DEFAULT_PERTURB_DEG)
        t0 = time.perf_counter()
        bases = perturb_bases(placement, perturb, key=jax.random.fold_in(key, 1000), max_m=max_m, max_deg=max_deg)
        perturbed = []
        for i, arm in enumerate(placement.arms):
            report(progress, "verify_perturb", i, A,
                   f"tracking arm {arm.name!r} from {perturb} perturbed bases ({i + 1}/{A})")
            t = track_arm(arm, placement.object_poses, key=jax.random.fold_in(key, 2000 + i), T_w_a=bases[:, i],
                          as_set=placement.is_set, robot=robots[i], **plan_kwargs)
            perturbed.append(PerturbedArm.from_tracking(arm.name, t))
        report(progress, "verify_perturb", A, A)
        timings["perturb_s"] = time.perf_counter() - t0
        study = PerturbationStudy(max_m=float(max_m), max_deg=float(max_deg), bases=bases, arms=tuple(perturbed))
    settings = {k: (float(v) if isinstance(v, float) else v) for k, v in plan_kwargs.items()}
    return VerifyReport(source=placement.source, n_poses=int(placement.object_poses.shape[0]), settings=settings,
                        arms=tuple(arms), timings=timings, perturbation=study, kind=kind, paths=paths,
                        clearance=clearance)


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
