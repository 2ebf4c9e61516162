"""What the panel says, as Markdown: progress, the result, the errors along the path, the
perturbation study. Pure functions of library objects, so they are tested without a GUI."""

from __future__ import annotations

import math


def progress_text(ev) -> str:
    """A :class:`jaxsoft.progress.Progress` event: generation, best and mean while the GA
    runs, the stage and its message otherwise."""
    if ev.stage == "optimize" and ev.total:
        text = f"generation **{ev.done}** / {ev.total}"
        if ev.best is not None:
            text += f", best **{ev.best:.3f}**, mean {ev.mean:.3f}"
        return text
    done = f" ({ev.done}/{ev.total})" if ev.total else ""
    return f"{ev.stage}{done}: {ev.message}" if ev.message else f"{ev.stage}{done}"


def result_text(r) -> str:
    """A :class:`jaxsoft.PlacementResult`: score, bases, how each arm reaches the poses,
    what the IK check did, warnings and timings."""
    lines = [f"### Score {r.score:.3f}",
             f"max possible {r.task.n_poses * r.task.n_arms}; {r.n_evaluated} designs evaluated"]
    for a, v, deg, f in r.arm_rows():
        lines.append(f"- **{a.name}**: x {v[0]:.3f}, y {v[1]:.3f}, z {v[2]:.3f} m, a/b/c {deg[0]:.1f} / "
                     f"{deg[1]:.1f} / {deg[2]:.1f} deg; direct {100 * f['direct']:.0f} %, neighbours "
                     f"{100 * f['neighbour']:.0f} %, penalised {100 * f['penalty']:.0f} %")
    if r.ik_check is not None:
        lines += [f"- {a.summary()}" for a in r.ik_check.arms]
    lines += [f"- warning: {w}" for w in r.warnings]
    lines.append("\ntime: " + ", ".join(f"{k.removesuffix('_s')} {v:.1f} s" for k, v in r.timings.items()))
    return "\n".join(lines)


def ik_moves(r) -> list:
    """(arm index, T_w_a from the GA, T_w_a after, label) of every arm the IK check moved."""
    if r.ik_check is None:
        return []
    return [(i, a.T_w_a_before, a.T_w_a_after, f"IK check moved {a.arm}: {100 * a.moved_m:.1f} cm / "
                                               f"{a.moved_deg:.1f} deg")
            for i, a in enumerate(r.ik_check.arms) if a.moved]


def errors_text(tracks: dict, k: int, n_poses: int) -> str:
    """Position and orientation errors of FK of each arm's planned path at pose k, and the
    worst along the path ({arm name: ArmTracking})."""
    lines = [f"**Pose {k}** of {n_poses}"]
    for name, tr in tracks.items():
        ok = "reached" if tr.reached[k] else "NOT reached"
        lines.append(f"- **{name}**: {1e3 * tr.pos_err[k]:.2f} mm, {math.degrees(tr.rot_err[k]):.2f} deg ({ok}); "
                     f"path max {1e3 * tr.pos_err.max():.2f} mm, {math.degrees(tr.rot_err.max()):.2f} deg")
    return "\n".join(lines)


def perturbation_text(study: dict) -> str:
    """The ``perturb`` entry of a :class:`jaxsoft.verify.VerifyReport`'s dict."""
    d = study
    lines = [f"**Perturbation study**: {d['n']} designs, offsets up to {d['max_m']:g} m / {d['max_deg']:g} deg"]
    for name, a in d["arms"].items():
        o, p = a["optimum"], a["perturbed"]
        lines.append(f"- **{name}**: max position error {1e3 * o['max_pos_err_m']:.1f} mm at the design, "
                     f"median {1e3 * p['max_pos_err_m']['median']:.1f} mm perturbed "
                     f"({100 * a['fraction_perturbed_worse_pos']:.0f} % worse); max orientation error "
                     f"{o['max_rot_err_deg']:.2f} deg, median {p['max_rot_err_deg']['median']:.2f} deg perturbed")
    return "\n".join(lines)
