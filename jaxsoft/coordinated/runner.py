"""The multi-arm runner: stream a :class:`~jaxsoft.coordinated.plan.CarryPlan` to every arm
of a :class:`~jaxsoft.coordinated.rig.Rig` at once, through the Arm interface only.

One clock for all arms. Every control period (``1 / rate_hz``, 20 Hz by default) the
runner reads every arm (joint estimates, tip tracker), the object tracker and the force
sensing, lets each arm's controller see its Eq. 5.1 target, checks for faults and records
everything; then it streams the period's joint commands at the arms' rate (300 Hz), each
command the controller's output at the feed-forward interpolated to that tick, sent to
all arms in one pass with one time stamp. Lockstep arms (a simulation) run as fast as the
host allows; otherwise a :class:`~jaxsoft.bridge.pacing.Pacer` keeps real time.

A fault (:mod:`jaxsoft.coordinated.faults`) stops every arm at once, before any further
command, and ends the run; the record says which arm and why.
"""

from __future__ import annotations

import functools
import math
import time
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.coordinated import faults as fault_checks
from jaxsoft.coordinated.control import path_window, target_window
from jaxsoft.coordinated.plan import CarryPlan
from jaxsoft.errors import InputDataError
from jaxsoft.progress import check_cancelled, report


class ArmLog(NamedTuple):
    """What the runner recorded of one arm, per control period (K periods run).

    q, q_cmd: (K, n) joint estimates and the command executing (as the arm reports);
    T_tip: (K, 4, 4) tip tracker in the world (the base frame's reading through the
    placed base); T_true: (K, 4, 4) true tip pose in the world (simulation) or None;
    stamp: (K,) time stamp of the period's first command [s, time.monotonic()];
    arm_t: (K,) the arm's clock at the reading [s]; force, torque: (K, 3) on the object at
    this gripper (where sensed) or None; peak_force, peak_torque: (K,) their peaks
    within each period (simulation) or None.
    """

    q: np.ndarray
    q_cmd: np.ndarray
    T_tip: np.ndarray
    T_true: np.ndarray | None
    stamp: np.ndarray
    arm_t: np.ndarray
    force: np.ndarray | None
    torque: np.ndarray | None
    peak_force: np.ndarray | None
    peak_torque: np.ndarray | None


class RunLog(NamedTuple):
    """The whole run: ``arms`` (name -> ArmLog); T_w_o_meas (K, 4, 4) object tracker or
    None; T_w_o_true (K, 4, 4) true object pose (simulation) or None; internal_force (K,)
    [N] or None; send_spread: (K,) within each period, the largest time between issuing
    the first and the last arm's command of one tick [s]; fault: the detected Fault or None; run_s: wall time [s];
    overruns: periods the stream was late by more than one tick (real time only)."""

    arms: dict
    T_w_o_meas: np.ndarray | None
    T_w_o_true: np.ndarray | None
    internal_force: np.ndarray | None
    send_spread: np.ndarray
    fault: object
    run_s: float
    overruns: int


def _check_arms(plan: CarryPlan, rig) -> dict:
    arms = rig.arms
    for name in plan.names:
        if name not in arms:
            raise InputDataError(f"carry: the rig has no arm {name!r} (it has {', '.join(arms)})")
    rates = {}
    for a in plan.arms:
        info = arms[a.name].info
        n = plan.q_ff[plan.names.index(a.name)].shape[1]
        if info.n_joints != n:
            raise InputDataError(f"carry: arm {a.name!r} has {info.n_joints} joints, its plan {n}")
        ratio = info.rate_hz / plan.settings.rate_hz
        if ratio < 1 or abs(ratio - round(ratio)) > 1e-6:
            raise InputDataError(f"carry: arm {a.name!r} runs at {info.rate_hz:g} Hz; the control rate "
                                 f"{plan.settings.rate_hz:g} Hz must divide it")
        q = plan.q_ff[plan.names.index(a.name)]
        speed = np.abs(np.diff(q, axis=0)) * plan.settings.rate_hz  # (K - 1, n) [rad/s]
        over = speed > np.asarray(info.dq_max)[None] * (1 + 1e-6)
        if over.any():
            k, j = np.argwhere(over)[0]
            phase = ("move", "settle", "attach", "stream", "hold")[int(plan.phase[k])]
            knob = {"move": "move_s", "stream": "duration_s"}.get(phase, "the plan")
            worst = float(np.max(speed[:, j] / info.dq_max[j]))
            raise InputDataError(
                f"carry: arm {a.name!r} joint {info.joint_names[j]} would move at "
                f"{np.degrees(speed[:, j].max()):.0f} deg/s in the {phase} phase, over its limit "
                f"{np.degrees(info.dq_max[j]):.0f} deg/s (the arm would slow it and break the synchrony): make "
                f"{knob} at least {worst:.2f} times longer")
        if not info.has_tip:
            raise InputDataError(f"carry: arm {a.name!r} reports no tip pose (a tracker): the runner records and "
                                 "checks every tip")
        rates[a.name] = int(round(ratio))
    return rates


def _progress_line(plan, k, names, controllers, obj_err, tip_err) -> str:
    phase = ("move", "settle", "attach", "stream", "hold")[int(plan.phase[k])]
    parts = [f"t {plan.t[k]:6.2f} s {phase:<6}"]
    if obj_err is not None:
        parts.append(f"object {obj_err[0] * 1e3:6.1f} mm {obj_err[1]:5.2f} deg")
    for name, e in zip(names, tip_err):
        parts.append(f"{name} ({controllers[name].name}) tip {e * 1e3:6.1f} mm")
    return "  ".join(parts)


def run_carry(plan: CarryPlan, rig, controllers: dict, *, progress=None, cancel=None,
              progress_every_s: float = 0.5) -> RunLog:
    """Run ``plan`` on ``rig`` with ``controllers`` (arm name -> ArmController).

    progress: a :data:`jaxsoft.progress.ProgressFn`: stage "carry", one step per control
    period, every ``progress_every_s`` of the plan's time, the message a line with the
    time, the phase, the object's error and each arm's tip error. cancel: a flag
    (``threading.Event``) that stops every arm and raises :class:`jaxsoft.errors.Cancelled`.
    """
    from jaxsoft.bridge.pacing import Pacer
    from jaxsoft.geometry_np import orientation_error

    names = plan.names
    A = len(names)
    ratios = _check_arms(plan, rig)
    arms = [rig.arms[n] for n in names]
    ctrl = [controllers[n] for n in names]
    limits = plan.settings.limits
    params = [jax.tree_util.tree_map(jnp.asarray, c.params) for c in ctrl]  # on the device once
    update = [partial(_jit(c.update), p) for c, p in zip(ctrl, params)]
    command = [partial(_jit(c.command), p) for c, p in zip(ctrl, params)]
    T_w_a = [a.T_w_a for a in plan.arms]
    T_o_e = [a.T_o_e for a in plan.arms]
    K = plan.n_periods
    ticks = max(ratios.values())
    every = {n: ticks // ratios[n] for n in names}
    lockstep = all(arm.info.lockstep for arm in arms)
    if not lockstep and any(arm.info.lockstep for arm in arms):
        raise InputDataError("carry: all arms must run in lockstep (simulation) or all in real time")
    pacer = None if lockstep else Pacer(plan.settings.rate_hz * ticks)

    logs = {n: {k: [] for k in ArmLog._fields} for n in names}
    obj_meas, obj_true, internal, spread = [], [], [], []
    state = [c.init(c.params, jnp.asarray(q[0], jnp.float32)) for c, q in zip(ctrl, plan.q_ff)]
    windows = [target_window(K, c.horizon) for c in ctrl]
    paths = [path_window(K, c.horizon) for c in ctrl]
    fault = None
    attached = False
    t_run = time.perf_counter()
    next_report = 0.0
    for k in range(K):
        check_cancelled(cancel, "carry")
        readings = [arm.read() for arm in arms]
        obj = rig.read_object()
        forces = rig.read_forces()
        truth = rig.truth()
        T_w_o_m = None if obj is None else np.asarray(obj.T_w_o, float)
        T_w_e_m = [T_w_a[i] @ np.asarray(r.T_tip, float) for i, r in enumerate(readings)]
        T_w_e_des = [plan.T_w_o[k] @ T_o_e[i] for i in range(A)]
        q_est = [np.asarray(r.q, float) for r in readings]
        q_exec = [np.asarray(r.q_cmd, float) for r in readings]

        # The controllers see this period's targets (Eq. 5.1) and feedback.
        if k >= plan.k_servo:
            for i in range(A):
                state[i] = update[i](state[i], jnp.asarray(plan.T_a_e[i][k], jnp.float32),
                                     jnp.asarray(plan.T_a_e[i][windows[i][k]], jnp.float32),
                                     jnp.asarray(readings[i].T_tip, jnp.float32), jnp.asarray(q_est[i], jnp.float32),
                                     jnp.asarray(plan.q_ff[i][paths[i][k]], jnp.float32))
        f_int = None if truth is None else truth.internal_force
        if attached:
            signals = fault_checks.check(limits, names, T_w_o_des=plan.T_w_o[k], T_w_o_meas=T_w_o_m,
                                         T_w_e_meas=T_w_e_m, T_w_e_des=T_w_e_des, T_o_e=T_o_e, q=q_est, q_cmd=q_exec,
                                         internal_force=_squeeze(forces, names))
        else:
            signals = ()

        # Record the period.
        for i, n in enumerate(names):
            L = logs[n]
            L["q"].append(q_est[i])
            L["q_cmd"].append(q_exec[i])
            L["T_tip"].append(T_w_e_m[i])
            L["T_true"].append(None if truth is None else truth.T_w_e[i])
            L["arm_t"].append(float(readings[i].t))
            L["force"].append(None if forces is None else forces[n][0])
            L["torque"].append(None if forces is None else forces[n][1])
            L["peak_force"].append(None if truth is None else truth.peak_force[i])
            L["peak_torque"].append(None if truth is None else truth.peak_torque[i])
        obj_meas.append(T_w_o_m)
        obj_true.append(None if truth is None else truth.T_w_o)
        internal.append(f_int)

        if signals:
            t_detect = time.perf_counter()
            stop_s = {}
            for n, arm in zip(names, arms):  # every arm, before any further command
                arm.stop()
                stop_s[n] = time.perf_counter() - t_detect
            blamed = fault_checks.blame(signals, names, T_w_e_m, T_w_e_des, limits)
            fault = fault_checks.Fault(k, float(plan.t[k]), blamed, signals, stop_s)
            for n in names:
                logs[n]["stamp"].append(math.nan)
            spread.append(0.0)
            report(progress, "carry", k + 1, K, f"FAULT at t {plan.t[k]:.2f} s: {blamed}: {fault.reason}; "
                                                f"all arms stopped")
            break

        if progress is not None and (plan.t[k] >= next_report or k == K - 1):
            next_report = plan.t[k] + progress_every_s
            obj_err = None
            T_o = T_w_o_m if truth is None else truth.T_w_o
            if T_o is not None:
                obj_err = (float(np.linalg.norm(T_o[:3, 3] - plan.T_w_o[k][:3, 3])),
                           float(np.degrees(orientation_error(plan.T_w_o[k][:3, :3], T_o[:3, :3]))))
            tip_err = [float(np.linalg.norm(T_w_e_m[i][:3, 3] - T_w_e_des[i][:3, 3])) for i in range(A)]
            report(progress, "carry", k + 1, K, _progress_line(plan, k, names, controllers, obj_err, tip_err))

        if k == plan.k_attach and not attached:
            rig.attach()
            attached = True
        if k == K - 1:
            for n in names:
                logs[n]["stamp"].append(math.nan)
            spread.append(0.0)
            break

        # Stream the period: every tick, every arm's command, one time stamp.
        first = {}
        worst = 0.0
        for j in range(ticks):
            frac = (j + 1) / ticks
            if pacer is not None:
                pacer.wait()
            # Every arm's command first, then all sends back to back with one stamp.
            due = [i for i, n in enumerate(names) if j % every[n] == every[n] - 1]
            cmds = [np.asarray(command[i](state[i], jnp.asarray((1.0 - frac) * plan.q_ff[i][k]
                                                                + frac * plan.q_ff[i][k + 1], jnp.float32)), float)
                    for i in due]
            stamp = time.monotonic()
            sent = []
            for i, q_cmd in zip(due, cmds):
                sent.append(time.monotonic())  # when this arm's command was issued
                arms[i].send(q_cmd, stamp)
                first.setdefault(names[i], stamp)
            if sent:
                worst = max(worst, sent[-1] - sent[0])
        for n in names:
            logs[n]["stamp"].append(first.get(n, math.nan))
        spread.append(worst)
    if fault is None:
        for arm in arms:
            arm.stop()
    run_s = time.perf_counter() - t_run

    def stack(v):
        return None if any(x is None for x in v) else np.asarray(np.stack(v), float)

    arm_logs = {n: ArmLog(**{f: stack(L[f]) if f not in ("stamp", "arm_t") else np.asarray(L[f], float)
                             for f in ArmLog._fields}) for n, L in logs.items()}
    return RunLog(arm_logs, stack(obj_meas), stack(obj_true), None if any(v is None for v in internal) else
                  np.asarray(internal, float), np.asarray(spread, float), fault, run_s,
                  0 if pacer is None else pacer.overruns)


@functools.cache
def _jit(fn):
    """One jitted wrapper per controller function (its compiles are keyed on the params' structure)."""
    return jax.jit(fn)


def _squeeze(forces, names):
    """The squeeze between the first two grippers [N] from sensed forces, or None."""
    if forces is None or len(names) < 2:
        return None
    return float(0.5 * np.linalg.norm(np.asarray(forces[names[0]][0]) - np.asarray(forces[names[1]][0])))


__all__ = ["ArmLog", "RunLog", "run_carry"]
