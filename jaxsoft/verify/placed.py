"""Verification of a placement: plan each arm's joint path along the object path from the
placed bases and measure how well FK of that path follows it (thesis Sec. 4.3, Figs.
4.10-4.21), optionally from randomly perturbed bases for comparison (Figs. 4.19-4.21).

For arm i with base ``T_w_a`` and grasp ``T_o_e``, the tip must follow
``T_a_e[k] = inv(T_w_a) T_w_o[k] T_o_e`` (Eq. 4.6 / 5.1). The joint path comes from
:func:`jaxsoft.joint_paths.plan_joint_path`; the errors are measured independently of the IK,
from :func:`jaxsoft.kinematics.fk` of the planned configurations composed with the base in
float64: position ``|p_des - p_act|`` and orientation, the angle of ``R_des^T R_act``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from jaxsoft.errors import InputDataError
from jaxsoft.placement.task import BASE_VARS  # xyz [m], XZX Euler angles (result.json: degrees)
from jaxsoft.tracking import ArmTracking, check_path, load_arm_robot, tip_targets, track_path


@dataclass(frozen=True)
class PlacedArm:
    """One arm of a placement: names, grasp ``T_o_e`` (4, 4), base ``T_w_a`` (4, 4), its six
    base variables (x, y, z [m], XZX a, b, c [rad]) and which of them were free."""

    name: str
    robot: str
    limits: str | None
    T_o_e: np.ndarray
    T_w_a: np.ndarray
    base_vars: np.ndarray
    free: tuple


@dataclass(frozen=True)
class Placement:
    """What ``jaxsoft verify`` needs from a ``result.json``: arms and object poses (K, 4, 4)."""

    arms: tuple
    object_poses: np.ndarray
    source: str
    perturb_m: float | None = None
    perturb_deg: float | None = None


def _matrix(value, where: str) -> np.ndarray:
    try:
        T = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputDataError(f"{where}: expected a 4x4 matrix of numbers") from None
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InputDataError(f"{where}: expected a finite 4x4 matrix, got shape {T.shape}")
    R = T[:3, :3]
    if not (np.allclose(R.T @ R, np.eye(3), atol=1e-5) and np.linalg.det(R) > 0 and np.allclose(T[3], [0, 0, 0, 1])):
        raise InputDataError(f"{where}: not a rigid transform (rotation not orthonormal or last row not 0 0 0 1)")
    return T


def read_placement(path) -> Placement:
    """Parse ``DIR/result.json`` (or the file itself); errors name the file and the field."""
    from jaxsoft.placement.result import read_result  # existence, JSON and the stable keys

    path = Path(path)
    if path.is_dir():
        path = path / "result.json"
    data = read_result(path)
    for key in ("arms", "bases", "object_poses"):
        if key not in data:
            raise InputDataError(f"{path}: not a placement result, missing key '{key}'")
    if not isinstance(data["arms"], list) or not data["arms"]:
        raise InputDataError(f"{path}: field 'arms': expected a non-empty list")
    bases = {}
    for j, b in enumerate(data["bases"]):
        if not isinstance(b, dict) or "arm" not in b or "matrix" not in b:
            raise InputDataError(f"{path}: field 'bases[{j}]': expected an object with 'arm' and 'matrix'")
        bases[b["arm"]] = (j, b)
    arms = []
    for i, a in enumerate(data["arms"]):
        for key in ("name", "robot", "T_o_e"):
            if not isinstance(a, dict) or key not in a:
                raise InputDataError(f"{path}: field 'arms[{i}]': missing '{key}'")
        if a["name"] not in bases:
            raise InputDataError(f"{path}: field 'bases': no entry for arm {a['name']!r}")
        j, b = bases[a["name"]]
        T_w_a = _matrix(b["matrix"], f"{path}: field 'bases[{j}].matrix'")
        xyz = b.get("xyz", T_w_a[:3, 3].tolist())
        if "euler_xzx_deg" in b:
            euler = np.radians(np.asarray(b["euler_xzx_deg"], float))
        else:
            from jaxsoft.geometry import matrix_to_euler_xzx

            euler = np.asarray(matrix_to_euler_xzx(T_w_a[:3, :3]), float)
        base_vars = np.concatenate([np.asarray(xyz, float), euler])
        if base_vars.shape != (6,):
            raise InputDataError(f"{path}: field 'bases[{j}]': xyz and euler_xzx_deg must have 3 numbers each")
        free = tuple(b.get("free", BASE_VARS))
        bad = [v for v in free if v not in BASE_VARS]
        if bad:
            raise InputDataError(f"{path}: field 'bases[{j}].free': unknown variables {bad}, expected some of {BASE_VARS}")
        arms.append(PlacedArm(name=a["name"], robot=a["robot"], limits=a.get("limits"),
                              T_o_e=_matrix(a["T_o_e"], f"{path}: field 'arms[{i}].T_o_e'"),
                              T_w_a=T_w_a, base_vars=base_vars, free=free))
    poses = data["object_poses"]
    if not isinstance(poses, list) or not poses:
        raise InputDataError(f"{path}: field 'object_poses': expected a non-empty list of 4x4 matrices")
    T_w_o = np.stack([_matrix(T, f"{path}: field 'object_poses[{k}]'") for k, T in enumerate(poses)])
    settings = data.get("settings") or {}
    return Placement(arms=tuple(arms), object_poses=T_w_o, source=str(path),
                     perturb_m=settings.get("perturb_m"), perturb_deg=settings.get("perturb_deg"))


def track_arm(arm: PlacedArm, T_w_o, *, key, T_w_a=None, **plan_kwargs) -> ArmTracking:
    """:func:`jaxsoft.tracking.track_path` of a placed arm from base(s) ``T_w_a`` (..., 4, 4)
    (default: the placed base)."""
    robot = load_arm_robot(arm.robot, arm.limits)
    T_w_a = arm.T_w_a if T_w_a is None else T_w_a
    return track_path(robot, T_w_a, T_w_o, arm.T_o_e, key=key, **plan_kwargs)


def perturb_bases(placement: Placement, n: int, *, key, max_m: float = 0.1, max_deg: float = 10.0) -> np.ndarray:
    """``n`` random perturbations of every arm's base: each free variable offset uniformly,
    up to ``max_m`` (x, y, z) and ``max_deg`` (XZX angles). Returns T_w_a (n, A, 4, 4)."""
    import jax

    from jaxsoft.placement.task import pose_xyz_euler

    A = len(placement.arms)
    u = np.asarray(jax.random.uniform(key, (n, A, 6), minval=-1.0, maxval=1.0), float)
    scale = np.array([max_m] * 3 + [math.radians(max_deg)] * 3)
    out = np.empty((n, A, 4, 4))
    for i, arm in enumerate(placement.arms):
        mask = np.array([v in arm.free for v in BASE_VARS], float)
        for j in range(n):
            v = arm.base_vars + u[j, i] * scale * mask
            out[j, i] = pose_xyz_euler(v[:3], v[3:])
    return out


def arm_summary(name: str, t: ArmTracking) -> dict:
    """Per-arm numbers for one design (batch shape (K,))."""
    return {"arm": name, "robot": t.robot} | check_path(t).to_dict()


def pose_rows(t: ArmTracking) -> list:
    return [{"index": k, "reached": bool(t.reached[k]), "pos_err_m": float(t.pos_err[k]),
             "rot_err_deg": float(np.degrees(t.rot_err[k])), "jump_deg": float(np.degrees(t.jump[k])),
             "manipulability": float(t.manipulability[k]), "q": [float(x) for x in t.q[k]],
             "p_desired": [float(x) for x in t.p_des[k]], "p_achieved": [float(x) for x in t.p_act[k]]}
            for k in range(t.q.shape[0])]


def _distribution(x) -> dict:
    x = np.asarray(x, float)
    return {"median": float(np.median(x)), "p10": float(np.percentile(x, 10)), "p90": float(np.percentile(x, 90)),
            "min": float(x.min()), "max": float(x.max()), "all": [float(v) for v in x]}


def perturbation_summary(names: list, optimum: list, perturbed: list) -> dict:
    """Compare per-design numbers of the optimum (list of ArmTracking, batch (K,)) with the
    perturbed designs (list of ArmTracking, batch (N, K)), per arm and over all arms."""
    out = {"arms": {}}
    worst_opt_pos, worst_pert_pos = 0.0, np.zeros(perturbed[0].pos_err.shape[0])
    worst_opt_rot, worst_pert_rot = 0.0, np.zeros_like(worst_pert_pos)
    for name, o, p in zip(names, optimum, perturbed):
        pos, rot = p.pos_err.max(-1), np.degrees(p.rot_err.max(-1))
        unreached = (~p.reached).sum(-1)
        manip = p.manipulability.min(-1)
        o_pos, o_rot = float(o.pos_err.max()), float(np.degrees(o.rot_err.max()))
        out["arms"][name] = {
            "optimum": {"max_pos_err_m": o_pos, "max_rot_err_deg": o_rot,
                        "unreached_poses": int((~o.reached).sum()), "min_manipulability": float(o.manipulability.min())},
            "perturbed": {"max_pos_err_m": _distribution(pos), "max_rot_err_deg": _distribution(rot),
                          "unreached_poses": _distribution(unreached), "min_manipulability": _distribution(manip)},
            "fraction_perturbed_worse_pos": float(np.mean(pos > o_pos)),
            "fraction_perturbed_worse_rot": float(np.mean(rot > o_rot)),
        }
        worst_opt_pos, worst_opt_rot = max(worst_opt_pos, o_pos), max(worst_opt_rot, o_rot)
        worst_pert_pos, worst_pert_rot = np.maximum(worst_pert_pos, pos), np.maximum(worst_pert_rot, rot)
    out["all_arms"] = {
        "optimum_max_pos_err_m": worst_opt_pos, "optimum_max_rot_err_deg": worst_opt_rot,
        "perturbed_max_pos_err_m": _distribution(worst_pert_pos),
        "perturbed_max_rot_err_deg": _distribution(worst_pert_rot),
        "optimum_better_than_median_pos": bool(worst_opt_pos < np.median(worst_pert_pos)),
        "optimum_better_than_median_rot": bool(worst_opt_rot < np.median(worst_pert_rot)),
    }
    return out


def verify_dir(out_dir, *, seed: int = 0, perturb: int = 0, perturb_m: float | None = None,
               perturb_deg: float | None = None, plots: bool = True, progress: bool = True,
               **plan_kwargs) -> dict:
    """Verify the placement in ``out_dir`` and write ``out_dir/verify.json`` (and PNGs).

    Returns the report (the JSON's content). ``perturb`` > 0 adds the perturbation study
    with that many random base perturbations (default sizes: the placement's own
    ``perturb_m``/``perturb_deg`` settings, else 0.1 m and 10 deg).
    """
    import time

    import jax
    from tqdm import tqdm

    out_dir = Path(out_dir)
    placement = read_placement(out_dir)
    key = jax.random.PRNGKey(seed)
    t0 = time.perf_counter()
    tracks = []
    bar = tqdm(placement.arms, desc="verify: planning", unit="arm", disable=not progress, leave=False)
    for i, arm in enumerate(bar):
        tracks.append(track_arm(arm, placement.object_poses, key=jax.random.fold_in(key, i), **plan_kwargs))
    plan_s = time.perf_counter() - t0
    report = {
        "source": placement.source,
        "n_poses": int(placement.object_poses.shape[0]),
        "settings": {"seed": seed} | {k: (float(v) if isinstance(v, float) else v) for k, v in plan_kwargs.items()},
        "arms": [arm_summary(a.name, t) | {"poses": pose_rows(t)} for a, t in zip(placement.arms, tracks)],
    }
    report["max_pos_err_m"] = max(a["max_pos_err_m"] for a in report["arms"])
    report["max_rot_err_deg"] = max(a["max_rot_err_deg"] for a in report["arms"])
    report["all_reached"] = all(a["all_reached"] for a in report["arms"])
    timings = {"plan_s": plan_s}
    perturbed = None
    if perturb > 0:
        max_m = perturb_m if perturb_m is not None else (placement.perturb_m or 0.1)
        max_deg = perturb_deg if perturb_deg is not None else (placement.perturb_deg or 10.0)
        t0 = time.perf_counter()
        bases = perturb_bases(placement, perturb, key=jax.random.fold_in(key, 1000), max_m=max_m, max_deg=max_deg)
        perturbed = []
        bar = tqdm(placement.arms, desc=f"verify: {perturb} perturbed bases", unit="arm", disable=not progress,
                   leave=False)
        for i, arm in enumerate(bar):
            perturbed.append(track_arm(arm, placement.object_poses, key=jax.random.fold_in(key, 2000 + i),
                                       T_w_a=bases[:, i], **plan_kwargs))
        timings["perturb_s"] = time.perf_counter() - t0
        report["perturb"] = {"n": perturb, "max_m": max_m, "max_deg": max_deg,
                             "bases": [[np.asarray(T).tolist() for T in design] for design in bases]}
        report["perturb"] |= perturbation_summary([a.name for a in placement.arms], tracks, perturbed)
    report["timings"] = timings
    if plots:
        from jaxsoft.verify_plots import write_plots

        report["plots"] = [str(p) for p in write_plots(out_dir, [a.name for a in placement.arms], tracks, perturbed)]
    from jaxsoft.files import write_json_atomic

    write_json_atomic(report, out_dir / "verify.json")
    return report


def summary_text(report: dict) -> str:
    """Human-readable summary of a verify report."""
    lines = [f"verify {report['source']}: {report['n_poses']} poses"]
    lines.append(f"{'arm':<12}{'robot':<14}{'reached':>9}{'max pos mm':>12}{'mean pos mm':>13}"
                 f"{'max rot deg':>13}{'max jump deg':>14}{'min w':>9}")
    for a in report["arms"]:
        n_ok = report["n_poses"] - len(a["unreached_poses"])
        lines.append(f"{a['arm']:<12}{a['robot']:<14}{n_ok:>5}/{report['n_poses']:<3}{1e3 * a['max_pos_err_m']:>12.3f}"
                     f"{1e3 * a['mean_pos_err_m']:>13.3f}{a['max_rot_err_deg']:>13.3f}{a['max_jump_deg']:>14.1f}"
                     f"{a['min_manipulability']:>9.4f}")
        if a["unreached_poses"]:
            lines.append(f"  NOT REACHED (IK tolerance) at poses {a['unreached_poses']}")
        if a["jumps_at_poses"]:
            lines.append(f"  joint jumps above the bound at poses {a['jumps_at_poses']}")
    p = report.get("perturb")
    if p:
        al = p["all_arms"]
        lines.append(f"perturbation study: {p['n']} designs, offsets up to {p['max_m']:g} m and {p['max_deg']:g} deg")
        lines.append(f"  worst position error: optimum {1e3 * al['optimum_max_pos_err_m']:.3f} mm, perturbed median "
                     f"{1e3 * al['perturbed_max_pos_err_m']['median']:.3f} mm (p10 {1e3 * al['perturbed_max_pos_err_m']['p10']:.3f}, "
                     f"p90 {1e3 * al['perturbed_max_pos_err_m']['p90']:.3f})")
        lines.append(f"  worst orientation error: optimum {al['optimum_max_rot_err_deg']:.3f} deg, perturbed median "
                     f"{al['perturbed_max_rot_err_deg']['median']:.3f} deg (p10 {al['perturbed_max_rot_err_deg']['p10']:.3f}, "
                     f"p90 {al['perturbed_max_rot_err_deg']['p90']:.3f})")
        for name, a in p["arms"].items():
            lines.append(f"  {name}: min manipulability optimum {a['optimum']['min_manipulability']:.4f}, perturbed "
                         f"median {a['perturbed']['min_manipulability']['median']:.4f}; unreached poses optimum "
                         f"{a['optimum']['unreached_poses']}, perturbed median {a['perturbed']['unreached_poses']['median']:g}")
    t = report["timings"]
    lines.append("time: plan {:.1f} s".format(t["plan_s"]) + (", perturbation {:.1f} s".format(t["perturb_s"])
                                                               if "perturb_s" in t else ""))
    return "\n".join(lines)
