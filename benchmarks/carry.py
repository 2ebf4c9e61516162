"""Coordinated-carry benchmark (issue 17): thesis Ch. 5's four experiments in simulation.

Kaa and Baxter carry a 1 m, 1 kg board (Table 5.1): trajectory 1 (0.1 m up, 0.4 m
forward) and trajectory 2 (0.4 m in x and 0.4 m in y), each over 30 s and over 10 s.
For each trajectory the placement is optimised (``place``, Ch. 4, the IK check included),
every arm's joint path is planned, and each experiment runs ``--trials`` seeded trials
(true Kaa geometry: 2 cm / 2 deg / 2 deg model error; bases placed by hand 5 mm / 0.5 deg
off; Vive-like trackers: 1 mm / 0.5 deg noise, 2 mm / 0.3 deg calibration offsets) with
Kaa on the hybrid servo (DLS law) and Baxter on its joint path, and the same trials
open loop (Kaa on its joint path alone: the baseline). Reported per experiment: the
board's position and orientation error over the trajectory, median / p10 / p90 over the
trials at each time (plots like Figs. 5.8-5.11 and 5.16-5.19) and their maxima beside the
thesis's; peak gripper forces.

Also: the valve fault (Kaa's controller cut mid-trajectory, limp and stuck): with the
runner's fault detection (which arm, why, stop latency) and without it (how far the board
leaves its path); one trial through two network agents against in-process; and the loop
(the runner over a simulated rig, trial by trial) against one batched MJX rollout of the
same trials (same seeds, same noise), timed on one experiment, the faster then running the
rest. Writes benchmarks/results/carry.json and carry_*.png.
"""

from __future__ import annotations

import os

# Measured on the shared 2-core machine: the simulation's per-tick JAX calls are tiny, and
# XLA's thread pool costs more than their arithmetic (1.4 against 5.6 ms per tick under
# load). One thread per computation; set before JAX starts.
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")
os.environ.setdefault("JAX_PLATFORMS", "cpu")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from machine import machine_info  # noqa: E402

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "results"

EXPERIMENTS = {1: ("traj1", 30.0), 2: ("traj1", 10.0), 3: ("traj2", 30.0), 4: ("traj2", 10.0)}
CONFIGS = {"traj1": ROOT / "configs" / "board_traj1.toml", "traj2": ROOT / "configs" / "board_traj2.toml"}
# Thesis Sec. 5.3 (hardware, Vive-measured board), as text and figures state them.
THESIS = {
    1: {"trials": 10, "pos_median_max_m": 0.075, "pos_p10_max_m": 0.05, "pos_p90_max_m": 0.12,
        "rot_median_max_deg": 6.0, "rot_p10_max_deg": 3.0, "rot_p90_max_deg": 10.3,
        "best_run": {"pos_max_m": 0.06, "rot_max_deg": 6.5}},
    2: {"trials": 10, "pos_median_max_m": 0.10, "pos_p10_max_m": 0.04, "pos_p90_max_m": 0.195,
        # the text repeats experiment 1's orientation bounds for experiment 2
        "rot_median_max_deg": 6.0, "rot_p10_max_deg": 3.0, "rot_p90_max_deg": 10.3,
        "best_run": {"pos_max_m": 0.07, "rot_max_deg": 10.0}},
    3: {"trials": 1, "pos_median_max_m": 0.12, "rot_median_max_deg": 14.0},
    4: {"trials": 1, "pos_median_max_m": 0.14, "rot_median_max_deg": 15.0},
}
# Issue 17: every maximum of the median below the thesis's; trajectory 1 at 30 s below 3 cm, 3 deg.
ABSOLUTE = {1: {"pos_median_max_m": 0.03, "rot_median_max_deg": 3.0}}


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def placement_for(traj: str, reuse: bool, margin_deg: float) -> tuple:
    """The trajectory's placement: optimised now with Kaa's limits shrunk by the margin
    (written to results), or the committed one."""
    from jaxsoft.coordinated.api import load_placement, with_limit_margin
    from jaxsoft.coordinated.settings import load_carry_config

    task, _ = load_carry_config(CONFIGS[traj])
    path = RESULTS / f"carry_placement_{traj}.json"
    info = {"config": str(CONFIGS[traj].relative_to(ROOT)), "file": str(path.relative_to(ROOT)),
            "limit_margin_deg": margin_deg}
    if not reuse:
        from jaxsoft.files import write_json_atomic
        from jaxsoft.placement.pipeline import place

        t0 = time.perf_counter()
        result = place(with_limit_margin(task, margin_deg))
        info["place_s"] = time.perf_counter() - t0
        write_json_atomic(result.to_dict(), path)
        log(f"{traj}: placement in {info['place_s']:.1f} s")
    placement = load_placement(path)
    info["bases"] = {a.name: {"xyz": np.round(a.T_w_a[:3, 3], 4).tolist(),
                              "yaw_deg": round(float(np.degrees(np.arctan2(a.T_w_a[1, 0], a.T_w_a[0, 0]))), 2)}
                     for a in placement.arms}
    return task, placement, info


def errors(T, desired):
    """(pos [m], rot [deg]) of poses (..., K, 4, 4) against desired (K, 4, 4)."""
    from jaxsoft.geometry_np import orientation_error

    return (np.linalg.norm(T[..., :3, 3] - desired[:, :3, 3], axis=-1),
            np.degrees(orientation_error(desired[:, :3, :3], T[..., :3, :3])))


def band_maxima(pe, re, mask) -> dict:
    """Maxima over the masked periods of the median, p10 and p90 (over trials) curves."""
    out = {}
    for name, e in (("pos", pe), ("rot", re)):
        unit = "m" if name == "pos" else "deg"
        for q, label in ((50, "median"), (10, "p10"), (90, "p90")):
            out[f"{name}_{label}_max_{unit}"] = float(np.percentile(e[:, mask], q, axis=0).max())
        out[f"{name}_worst_trial_max_{unit}"] = float(e[:, mask].max())
        out[f"{name}_best_trial_max_{unit}"] = float(e[:, mask].max(axis=1).min())
    return out


def plan_experiment(task, placement, duration: float, args):
    from jaxsoft.coordinated.api import arm_robots, controllers_for, warm_up
    from jaxsoft.coordinated.control import make_controller
    from jaxsoft.coordinated.plan import plan_carry
    from jaxsoft.coordinated.rig import home_configuration, sim_dq_max, sim_scene
    from jaxsoft.coordinated.settings import CarrySettings

    settings = CarrySettings(duration_s=duration, plan_poses=args.plan_poses, limit_margin_deg=args.margin_deg,
                             servo_law=args.servo_law)
    real, planned = arm_robots(task, settings)
    if args.soft_controller != "hybrid":  # e.g. the MPC's own command ("servo"), no joint path added
        from jaxsoft.coordinated.rig import is_soft_arm

        settings = settings.replace(controllers=tuple((a.name, args.soft_controller) for a in task.arms
                                                      if is_soft_arm(a.robot)))
    scene = sim_scene(placement, robots=real, mass_kg=task.object_mass_kg)
    q_home = {a.name: home_configuration(a.robot) for a in scene.arms}
    plan = plan_carry(placement, settings, q_home, robots=planned, dq_max=sim_dq_max(scene))
    servo = controllers_for(placement, settings, robots=real)
    open_loop = {n: make_controller("joint", c.robot) for n, c in servo.items()}
    warm_up(servo, plan)
    warm_up(open_loop, plan)
    return settings, scene, plan, servo, open_loop


class Trials(dict):
    """Series of N trials, as the runner records them (world frame): T (N, K, 4, 4) true
    board, T_meas (N, K, 4, 4) its tracker, tips (N, K, A, 4, 4) tip trackers, q and q_cmd
    (per arm (N, K, n)), peak (N, K, A) gripper force peaks, squeeze (N, K)."""


def no_limits():
    from jaxsoft.coordinated.settings import FaultLimits

    return FaultLimits(**{f.name: None for f in dataclasses.fields(FaultLimits)})


def loop_trials(scene, plan, controllers, seeds, faults=()) -> tuple:
    """The runner over a simulated rig, one trial after another, fault detection off (the
    statistics are of the carry; :func:`false_alarms` says where the checks would trip)."""
    from jaxsoft.coordinated.rig import make_sim_rig
    from jaxsoft.coordinated.runner import run_carry

    blind = dataclasses.replace(plan, settings=plan.settings.replace(limits=no_limits()))
    t0 = time.perf_counter()
    logs = [run_carry(blind, make_sim_rig(scene, seed=s, faults=faults), controllers) for s in seeds]
    wall = time.perf_counter() - t0
    return trials_of(logs, plan.names), wall


def trials_of(logs, names) -> Trials:
    """The runner's logs (one per trial, same length) as :class:`Trials`."""
    return Trials(T=np.stack([g.T_w_o_true for g in logs]), T_meas=np.stack([g.T_w_o_meas for g in logs]),
                  tips=np.stack([np.stack([g.arms[n].T_tip for n in names], 1) for g in logs]),
                  q=[np.stack([g.arms[n].q for g in logs]) for n in names],
                  q_cmd=[np.stack([g.arms[n].q_cmd for g in logs]) for n in names],
                  peak=np.stack([np.stack([g.arms[n].peak_force for n in names], -1) for g in logs]),
                  squeeze=np.stack([g.internal_force for g in logs]))


def batch_part(lg, sl) -> Trials:
    """The trials ``sl`` of a batched rollout's log."""
    return Trials(T=np.asarray(lg.T_w_o_true[sl], float), T_meas=np.asarray(lg.T_w_o_meas[sl], float),
                  tips=np.asarray(lg.T_w_e_meas[sl], float), q=[np.asarray(x[sl], float) for x in lg.q],
                  q_cmd=[np.asarray(x[sl], float) for x in lg.q_cmd], peak=np.asarray(lg.peak_force[sl], float),
                  squeeze=np.asarray(lg.internal_force[sl], float))


def signal_series(plan, tr: Trials, b: int = 0) -> dict:
    """Every fault check's value in trial ``b`` at every period after the attach ("signal"
    or "arm signal" -> (K,), NaN before): what the runner compares with its limits."""
    from jaxsoft.coordinated import faults
    from jaxsoft.coordinated.settings import FaultLimits

    every = FaultLimits(**{f.name: 1e-12 for f in dataclasses.fields(FaultLimits)})  # every value is a signal
    T_o_e = [a.T_o_e for a in plan.arms]
    out: dict = {}
    K = tr["T"].shape[1]
    for k in range(plan.k_attach + 1, K):
        des = [plan.T_w_o[k] @ T for T in T_o_e]
        for v in faults.check(every, plan.names, T_w_o_des=plan.T_w_o[k], T_w_o_meas=tr["T_meas"][b, k],
                              T_w_e_meas=list(tr["tips"][b, k]), T_w_e_des=des, T_o_e=T_o_e,
                              q=[x[b, k] for x in tr["q"]], q_cmd=[x[b, k] for x in tr["q_cmd"]],
                              internal_force=float(tr["squeeze"][b, k])):
            out.setdefault(f"{v.arm} {v.signal}" if v.arm else v.signal, np.full(K, np.nan))[k] = v.value
    return out


def false_alarms(plan, tr: Trials, peaks: dict | None = None) -> list:
    """Per trial, where the runner's default fault checks would have stopped this fault-free
    carry: None, or {t, arm, reason}. ``peaks``, if given, gets every check's largest value
    over the trials ("signal" or "arm signal" -> value): the headroom under its limit."""
    from jaxsoft.coordinated import faults

    limits = plan.settings.limits
    T_o_e = [a.T_o_e for a in plan.arms]
    out = []
    for b in range(tr["T"].shape[0]):
        series = signal_series(plan, tr, b)
        if peaks is not None:
            for name, v in series.items():
                peaks[name] = max(peaks.get(name, 0.0), float(np.nanmax(v)))
        hit = None
        for k in range(plan.k_attach + 1, tr["T"].shape[1]):
            sig = []
            for name, v in series.items():
                arm, signal = name.split() if " " in name else (None, name)  # named for its limit
                limit = getattr(limits, signal)
                if limit is not None and v[k] > limit:
                    sig.append(faults.FaultSignal(signal, arm, float(v[k]), float(limit)))
            if sig:
                des = [plan.T_w_o[k] @ T for T in T_o_e]
                hit = {"t": float(plan.t[k]), "arm": faults.blame(sig, plan.names, list(tr["tips"][b, k]), des, limits),
                       "reason": "; ".join(x.text() for x in sig)}
                break
        out.append(hit)
    return out


def run_experiment(e: int, task, placement, args, rollouts: dict, mode: str) -> dict:
    from jaxsoft.coordinated.batch import make_trials_rollout, run_trials
    from jaxsoft.coordinated.plan import PHASES
    from jaxsoft.coordinated.plots import plot_trials

    traj, duration = EXPERIMENTS[e]
    t0 = time.perf_counter()
    settings, scene, plan, servo, open_loop = plan_experiment(task, placement, duration, args)
    t_plan = time.perf_counter() - t0
    seeds = [1000 * e + i for i in range(args.trials)]
    out = {"experiment": e, "trajectory": traj, "duration_s": duration, "trials": len(seeds), "seeds": seeds,
           "plan_s": t_plan, "periods": plan.n_periods, "simulated_s_per_trial": float(plan.t[-1]),
           "path_checks": {a.name: a.check.to_dict() for a in plan.arms}, "plan_warnings": list(plan.warnings)}
    timing = {}
    n = len(seeds)
    if mode in ("loop", "both"):
        log(f"exp {e}: {n} servo trials, loop")
        tr_loop, wall = loop_trials(scene, plan, servo, seeds)
        timing["loop_servo_s"] = wall
        log(f"exp {e}: loop {wall:.1f} s")
    if mode in ("batch", "both"):
        key = (traj, plan.n_periods)
        if key not in rollouts:
            rollouts[key] = make_trials_rollout(scene, plan, servo)
        log(f"exp {e}: {2 * n} trials (servo + open loop), one batched MJX rollout")
        lg, tm = run_trials(scene, plan, servo, seeds + seeds, servo_on=[True] * n + [False] * n,
                            rollout=rollouts[key])
        rollouts[key] = tm.pop("compiled")
        timing.update({"batch_compile_s": tm["compile_s"], "batch_run_s": tm["run_s"], "batch_worlds": 2 * n})
        log(f"exp {e}: batch compile {tm['compile_s']:.1f} s, run {tm['run_s']:.1f} s")
        tr_servo, tr_open = batch_part(lg, slice(0, n)), batch_part(lg, slice(n, 2 * n))
        if mode == "both":
            d = np.abs(errors(tr_servo["T"], plan.T_w_o)[0] - errors(tr_loop["T"], plan.T_w_o)[0])
            out["loop_vs_batch_max_pos_diff_m"] = float(d[:, plan.k_attach:].max())
    else:
        tr_servo = tr_loop
        log(f"exp {e}: {n} open-loop trials, loop")
        tr_open, wall = loop_trials(scene, plan, open_loop, seeds)
        timing["loop_open_s"] = wall
    out["timings"] = timing
    stream = plan.phase == PHASES.index("stream")
    moving = plan.phase >= PHASES.index("stream")
    shifted = np.concatenate([[False], moving[:-1]])  # peaks are read one period after they happen
    for label, tr in (("servo", tr_servo), ("open_loop", tr_open)):
        pe, re = errors(tr["T"], plan.T_w_o)
        res = band_maxima(pe, re, stream)
        pm, rm = errors(tr["T_meas"], plan.T_w_o)
        res["tracker_pos_median_max_m"] = float(np.median(pm[:, stream], axis=0).max())
        res["tracker_rot_median_max_deg"] = float(np.median(rm[:, stream], axis=0).max())
        res["hold_end_pos_median_m"] = float(np.median(pe[:, -1]))
        res["hold_end_rot_median_deg"] = float(np.median(re[:, -1]))
        pk = tr["peak"]
        res["peak_force_n"] = {nm: float(pk[:, shifted, i].max()) for i, nm in enumerate(plan.names)}
        res["peak_force_median_n"] = {nm: float(np.median(pk[:, shifted, i].max(1)))
                                      for i, nm in enumerate(plan.names)}
        res["squeeze_median_max_n"] = float(np.median(tr["squeeze"][:, moving].max(1)))
        peaks: dict = {}
        alarms = false_alarms(plan, tr, peaks)
        res["fault_signal_max"] = peaks  # the fault checks' headroom on fault-free trials
        res["false_alarms"] = sum(a is not None for a in alarms)
        res["false_alarm_first"] = next((a for a in alarms if a is not None), None)
        out[label] = res
    T_servo, T_open = tr_servo["T"], tr_open["T"]
    thesis = THESIS[e]
    ours = out["servo"]
    checks = {f"{k} < thesis": ours[k] < thesis[k] for k in ("pos_median_max_m", "rot_median_max_deg")}
    for k, v in ABSOLUTE.get(e, {}).items():
        checks[f"{k} < {v:g}"] = ours[k] < v
    out["thesis"] = thesis
    out["targets"] = checks
    out["meets_targets"] = all(checks.values())
    if not args.no_plots:
        t = plan.t[stream] - plan.t[stream][0]
        title = (f"Experiment {e}: trajectory {traj[-1]} over {duration:g} s, {len(seeds)} simulated trials "
                 f"(Kaa DLS servo + Baxter joint control)")
        p = plot_trials(RESULTS / f"carry_exp{e}_{traj}_{int(duration)}s.png", t, plan.T_w_o[stream],
                        T_servo[:, stream], title, label="hybrid servo", baseline=T_open[:, stream])
        out["plot"] = str(p.relative_to(ROOT))
    log(f"exp {e}: servo max median {ours['pos_median_max_m'] * 100:.2f} cm {ours['rot_median_max_deg']:.2f} deg "
        f"(thesis {thesis['pos_median_max_m'] * 100:g} cm {thesis['rot_median_max_deg']:g} deg); open loop "
        f"{out['open_loop']['pos_median_max_m'] * 100:.2f} cm {out['open_loop']['rot_median_max_deg']:.2f} deg")
    return out


def fault_study(task, placement, args) -> dict:
    """Kaa's valves cut mid-trajectory (trajectory 1, 10 s): detected and stopped, and not."""
    from jaxsoft.coordinated.api import make_result
    from jaxsoft.coordinated.rig import make_sim_rig
    from jaxsoft.coordinated.runner import run_carry
    from jaxsoft.coordinated.settings import FaultLimits
    from jaxsoft.sim.multi_arm import Fault

    settings, scene, plan, servo, _ = plan_experiment(task, placement, 10.0, args)
    t_fault = float(plan.t[plan.k_stream]) + 5.0
    out = {"trajectory": "traj1", "duration_s": 10.0, "fault_at_s": t_fault, "limits": vars(settings.limits)}
    for kind in ("limp", "stuck"):
        fault = Fault("kaa", t_fault, kind)
        rig = make_sim_rig(scene, seed=7, faults=(fault,))
        lg = run_carry(plan, rig, servo)
        r = make_result("board_traj1", "sim", 7, settings, {}, "", plan, lg, servo, {})
        f = r.fault
        pe, re = r.object_errors()
        res = {"detected": f is not None}
        if f is not None:
            res.update({"arm": f.arm, "reason": f.reason, "detected_at_s": f.t, "latency_s": f.t - t_fault,
                        "signals": [s._asdict() for s in f.signals], "stop_s": f.stop_s,
                        "every_arm_stopped": all(a.stopped for a in rig.scene_arms.values()),
                        "commands_after_detection": int(sum(tick >= f.k * 15 for n in plan.names
                                                            for _, tick in rig.applied[n])),
                        "object_error_at_detection": {"pos_m": float(pe[-1]), "rot_deg": float(re[-1])}})
        # The same fault with no detection: how far the board leaves its path (Fig. 5.7).
        blind = plan.settings.replace(limits=FaultLimits(**{f.name: None for f in dataclasses.fields(FaultLimits)}))
        plan_blind = dataclasses.replace(plan, settings=blind)
        lg2 = run_carry(plan_blind, make_sim_rig(scene, seed=7, faults=(fault,)), servo)
        r2 = make_result("board_traj1", "sim", 7, blind, {}, "", plan_blind, lg2, servo, {})
        pe2, re2 = r2.object_errors()
        after = r2.t >= t_fault
        pk = np.stack([lg2.arms[n].peak_force for n in plan.names], -1)
        # When each check would have tripped at its default limit (seconds after the fault).
        series = signal_series(plan_blind, trials_of([lg2], plan.names))
        crossing = {}
        for name, v in series.items():
            limit = getattr(settings.limits, name.split()[-1])
            hit = np.nonzero(after[: len(v)] & (v > limit))[0] if limit is not None else []
            crossing[name] = {"limit": limit, "max_after": float(np.nanmax(v[after[: len(v)]])),
                              "crossed_after_s": float(plan.t[hit[0]] - t_fault) if len(hit) else None}
        res["undetected"] = {"max_pos_m": float(pe2[after].max()), "max_rot_deg": float(re2[after].max()),
                             "before_fault_max_pos_m": float(pe2[(r2.t >= plan.t[plan.k_stream]) & ~after].max()),
                             "peak_force_after_n": {n: float(pk[after, i].max()) for i, n in enumerate(plan.names)},
                             "signals": crossing}
        out[kind] = res
        log(f"fault {kind}: {res.get('arm')} at +{res.get('latency_s', float('nan')):.2f} s: {res.get('reason')}; "
            f"undetected the board goes {res['undetected']['max_pos_m'] * 100:.1f} cm, "
            f"{res['undetected']['max_rot_deg']:.1f} deg off")
    return out


def agents_study(task, placement, args) -> dict:
    """One trial through two local network agents against in-process (trajectory 1, 10 s)."""
    from jaxsoft.coordinated.api import local_agents
    from jaxsoft.coordinated.rig import make_sim_rig
    from jaxsoft.coordinated.runner import run_carry

    settings, scene, plan, servo, _ = plan_experiment(task, placement, 10.0, args)
    t0 = time.perf_counter()
    local = run_carry(plan, make_sim_rig(scene, seed=3), servo)
    t1 = time.perf_counter()
    with local_agents(make_sim_rig(scene, seed=3)) as rig:
        net = run_carry(plan, rig, servo)
    t2 = time.perf_counter()
    pl, rl = errors(local.T_w_o_true[None], plan.T_w_o)
    pn, rn = errors(net.T_w_o_true[None], plan.T_w_o)
    return {"in_process_s": t1 - t0, "agents_s": t2 - t1, "max_pos_diff_m": float(np.abs(pl - pn).max()),
            "max_rot_diff_deg": float(np.abs(rl - rn).max()), "max_send_spread_s": float(net.send_spread.max())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=10, help="trials per experiment (default 10)")
    ap.add_argument("--experiments", default="1,2,3,4", help="comma-separated, or 'none' (with --update)")
    ap.add_argument("--update", action="store_true",
                    help="keep what --out already holds and replace only what this run measures (e.g. "
                         "--experiments none: the fault and agents studies again)")
    ap.add_argument("--mode", choices=("auto", "loop", "batch"), default="auto",
                    help="auto: time loop and batch on the first experiment, then use the faster")
    ap.add_argument("--plan-poses", type=int, default=61)
    ap.add_argument("--margin-deg", type=float, default=5.0,
                    help="Kaa placed and planned this far inside its measured joint limits (default 5)")
    ap.add_argument("--reuse-placement", action="store_true", help="use the committed placements")
    ap.add_argument("--no-faults", action="store_true")
    ap.add_argument("--no-agents", action="store_true")
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument("--servo-law", default="dls", help="the soft arms' servo law (default dls; mpc: the MPC)")
    ap.add_argument("--soft-controller", default="hybrid", choices=("hybrid", "servo"),
                    help="the soft arms' carry controller: hybrid (joint path + servo correction, default) or "
                         "servo (the law's own command: the MPC's way)")
    ap.add_argument("--out", default=str(RESULTS / "carry.json"))
    args = ap.parse_args(argv)
    from jaxsoft.files import write_json_atomic

    t_start = time.perf_counter()
    result = {"benchmark": "carry", "machine": machine_info(), "settings": vars(args), "experiments": {}}
    if args.update and Path(args.out).exists():
        from jaxsoft.reading import read_json

        old = read_json(args.out, expect=dict)
        # Each part keeps the machine and settings of the run that measured it.
        for part in ("experiments", "loop_vs_batch", "fault", "agents", "placements"):
            if part in old:
                result[part] = old[part]
        result["earlier_runs"] = old.get("earlier_runs", []) + [{"machine": old.get("machine"),
                                                                  "settings": old.get("settings"),
                                                                  "total_s": old.get("total_s")}]
    exps = [] if args.experiments == "none" else [int(x) for x in args.experiments.split(",")]
    placements = {}
    for traj in sorted({EXPERIMENTS[e][0] for e in exps} | ({"traj1"} if not (args.no_faults and args.no_agents)
                                                              else set())):
        task, placement, info = placement_for(traj, args.reuse_placement, args.margin_deg)
        placements[traj] = (task, placement)
        result.setdefault("placements", {})[traj] = info
    rollouts: dict = {}
    mode = args.mode
    for e in exps:
        first = mode == "auto"
        res = run_experiment(e, *placements[EXPERIMENTS[e][0]], args, rollouts, "both" if first else mode)
        if first:
            tm = res["timings"]
            # The batch runs servo and open loop (2N worlds); the loop ran N: compare per trial.
            batch_per_trial = tm["batch_run_s"] / tm["batch_worlds"]
            loop_per_trial = tm["loop_servo_s"] / res["trials"]
            mode = "batch" if batch_per_trial < loop_per_trial else "loop"
            result["loop_vs_batch"] = {"experiment": e, "loop_s_per_trial": loop_per_trial,
                                       "batch_s_per_trial": batch_per_trial,
                                       "batch_compile_s": tm["batch_compile_s"],
                                       "max_pos_diff_m": res.get("loop_vs_batch_max_pos_diff_m"),
                                       "chosen": mode}
            log(f"loop {loop_per_trial:.1f} s/trial, batch {batch_per_trial:.1f} s/trial "
                f"(+ {tm['batch_compile_s']:.0f} s compile): {mode} for the rest")
        result["experiments"][str(e)] = res
        write_json_atomic(result, args.out)  # nothing lost if a later step fails
    if not args.no_faults:
        result["fault"] = fault_study(*placements["traj1"], args)
        write_json_atomic(result, args.out)
    if not args.no_agents:
        result["agents"] = agents_study(*placements["traj1"], args)
    result["experiments"] = dict(sorted(result["experiments"].items()))
    result["total_s"] = time.perf_counter() - t_start
    result["machine"]["loadavg_end"] = list(os.getloadavg())
    result["meets_targets"] = all(r["meets_targets"] for r in result["experiments"].values())
    write_json_atomic(result, args.out)
    log(table(result))
    return 0 if result["meets_targets"] else 1


def table(result) -> str:
    """The markdown table of the maxima beside the thesis's."""
    rows = ["| exp | trajectory | duration | trials | thesis max median | servo max median (p10-p90) | "
            "open loop max median | peak force Kaa / Baxter [N] |", "|---|---|---|---|---|---|---|---|"]
    for e, r in result["experiments"].items():
        s, o, t = r["servo"], r["open_loop"], r["thesis"]
        rows.append(
            f"| {e} | {r['trajectory'][-1]} | {r['duration_s']:g} s | {r['trials']} | "
            f"{t['pos_median_max_m'] * 100:g} cm, {t['rot_median_max_deg']:g} deg | "
            f"{s['pos_median_max_m'] * 100:.2f} cm ({s['pos_p10_max_m'] * 100:.2f}-{s['pos_p90_max_m'] * 100:.2f}), "
            f"{s['rot_median_max_deg']:.2f} deg ({s['rot_p10_max_deg']:.2f}-{s['rot_p90_max_deg']:.2f}) | "
            f"{o['pos_median_max_m'] * 100:.2f} cm, {o['rot_median_max_deg']:.2f} deg | "
            + " / ".join(f"{v:.1f}" for v in s["peak_force_n"].values()) + " |")
    return "\n".join(rows)


if __name__ == "__main__":
    sys.exit(main())
