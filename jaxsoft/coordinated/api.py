"""``jaxsoft.carry``: the whole procedure of thesis Sec. 5.3 in one call.

1. optimise the base placement of the task (or take a given placement result),
2. plan every arm's joint trajectory (the placement's path planner),
3. move the arms to the start, 4. attach the object, 5. stream the trajectory to every
arm at once, recording the object and the tips.

Backends: ``sim`` (the arms and the board in one MuJoCo scene, in-process), ``agents``
(each arm behind a network agent: given addresses reach real arms; without addresses
the simulated arms are served by local agents on 127.0.0.1, which shows that the network
path gives the same carry as in-process).
"""

from __future__ import annotations

import contextlib
import tempfile
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from jaxsoft.coordinated.settings import CarrySettings
from jaxsoft.errors import ConfigError, InputDataError

BACKENDS = ("sim", "agents")


@dataclass(frozen=True)
class SimOptions:
    """The simulated scene's options (see :mod:`jaxsoft.sim.scene`): ``errors`` (model, base
    placement), ``tracker`` noise, gripper ``coupling``, ``exact`` (no model, base or
    tracker error; noise stays), ``faults`` (valve faults to inject,
    :class:`jaxsoft.sim.multi_arm.Fault`)."""

    errors: object = None
    tracker: object = None
    coupling: object = None
    exact: bool = False
    faults: tuple = ()
    physics_substeps: int = 3


def load_placement(placement):
    """A placement from a ``result.json`` path (or its folder), or one already read."""
    from jaxsoft.verify.placed import read_placement

    if isinstance(placement, (str, Path)):
        return read_placement(placement)
    return placement


def _check_placement(task, placement) -> None:
    names = [a.name for a in placement.arms]
    want = [a.name for a in task.arms]
    if sorted(names) != sorted(want):
        raise InputDataError(f"{getattr(placement, 'source', 'placement')}: its arms {names} are not the task's "
                             f"{want}; give the placement result of this task")


def optimise_placement(task, out_dir, *, progress=None, cancel=None, cache_dir=None):
    """Step 1: :func:`jaxsoft.placement.pipeline.place`, written to ``out_dir/placement`` and read back."""
    from jaxsoft.placement.pipeline import place
    from jaxsoft.placement.result import write_result

    result = place(task, cache_dir=cache_dir, progress=progress, cancel=cancel)
    path = write_result(result, Path(out_dir) / "placement")
    return load_placement(path)


def with_limit_margin(task, margin_deg: float):
    """The task with every soft arm's joint limits shrunk by ``margin_deg`` (for placing
    and planning: :class:`~jaxsoft.coordinated.settings.CarrySettings` ``limit_margin_deg``)."""
    import dataclasses

    from jaxsoft.coordinated.rig import is_soft_arm

    if margin_deg <= 0:
        return task
    arms = []
    for a in task.arms:
        if is_soft_arm(a.robot):
            r = a.load_robot()
            m = np.deg2rad(margin_deg)
            lo, hi = np.asarray(r.q_min, float) + m, np.asarray(r.q_max, float) - m
            if np.any(lo >= hi):
                raise ConfigError(task.source or "task", "carry.limit_margin_deg",
                                  f"{margin_deg:g} deg leaves no joint range for {a.name!r}")
            a = dataclasses.replace(a, joint_limits=tuple(zip(lo.tolist(), hi.tolist())))
        arms.append(a)
    return dataclasses.replace(task, arms=tuple(arms))


def arm_robots(task, settings: CarrySettings) -> tuple[dict, dict]:
    """(each arm's real model, the model it is planned on): name -> Robot. Soft arms are
    planned inside their limits by the settings' margin; the servo and the arm use the real ones."""
    real = {a.name: a.load_robot() for a in task.arms}
    plan = {a.name: a.load_robot() for a in with_limit_margin(task, settings.limit_margin_deg).arms}
    return real, plan


def controllers_for(placement, settings: CarrySettings, gains_file=None, robots: dict | None = None) -> dict:
    """Every arm's controller (:mod:`jaxsoft.coordinated.control`): the settings' choice, with
    the servo gains of its robot for a servoing controller (``robots``: name -> Robot, the
    real models; default the placement's)."""
    from jaxsoft.control.gains import load_servo_config
    from jaxsoft.coordinated.control import make_controller
    from jaxsoft.coordinated.rig import is_soft_arm

    out = {}
    for a in placement.arms:
        robot = robots[a.name] if robots else a.load_robot()
        name = settings.controller_for(a.name, is_soft_arm(a.robot))
        servo = load_servo_config(robot, settings.servo_law, gains_file) if name != "joint" else None
        out[a.name] = make_controller(name, robot, servo)
    return out


def warm_up(controllers: dict, plan) -> None:
    """Compile every controller's jitted steps before the stream (a compile inside the
    loop would stall one tick by seconds)."""
    import jax
    import jax.numpy as jnp

    from jaxsoft.coordinated.runner import _jit

    for i, name in enumerate(plan.names):
        c = controllers[name]
        s = c.init(c.params, jnp.asarray(plan.q_ff[i][0], jnp.float32))
        T = jnp.asarray(plan.T_a_e[i][0], jnp.float32)
        q = jnp.asarray(plan.q_ff[i][0], jnp.float32)
        params = jax.tree_util.tree_map(jnp.asarray, c.params)  # as the runner passes them
        jax.block_until_ready(_jit(c.update)(params, s, T, jnp.stack([T] * c.horizon), T, q,
                                             jnp.stack([q] * (1 + c.horizon))))
        jax.block_until_ready(_jit(c.command)(params, s, q))


# A lockstep scene advances one tick per command, not with the wall clock: the agents'
# freshness checks (a command older than max_age_s is dropped, a stream quiet for watchdog_s
# stops the arm) would measure how this machine schedules its threads, not the arm. On a
# loaded 2-core machine a 50 ms-old command was dropped and the carry lost a tick; the
# simulated agents allow seconds (the ROS bridge's test does the same).
LOCKSTEP_AGENT = dict(watchdog_s=5.0, max_age_s=2.0)


@contextlib.contextmanager
def local_agents(rig, key: bytes | None = None, config=None):
    """Serve each of a simulated rig's arms with an agent on 127.0.0.1 (a thread each) and
    yield the rig driven through :class:`~jaxsoft.bridge.client.AgentClient` s. ``config``:
    the agents' :class:`~jaxsoft.bridge.agent.AgentConfig` (default: :data:`LOCKSTEP_AGENT`
    for the simulated, lockstep arms)."""
    import secrets

    from jaxsoft.bridge.agent import Agent, AgentConfig
    from jaxsoft.bridge.client import AgentClient

    key = key or secrets.token_hex(32).encode()
    config = config or AgentConfig(**LOCKSTEP_AGENT)
    agents, threads, clients = [], [], {}
    try:
        for name, arm in rig.scene_arms.items():
            agent = Agent(arm, key, bind=("127.0.0.1", 0), config=config)
            th = threading.Thread(target=agent.serve, name=f"agent-{name}", daemon=True)
            th.start()
            agents.append(agent)
            threads.append(th)
            clients[name] = AgentClient(agent.address, key)
        yield rig.with_arms(clients)
    finally:
        for c in clients.values():
            c.close()
        for a in agents:
            a.shutdown()
        for th in threads:
            th.join(timeout=2.0)
        for a in agents:
            a.close()


def carry(task, *, placement=None, settings: CarrySettings | None = None, backend: str = "sim", seed: int = 0,
          sim: SimOptions = SimOptions(), out_dir=None, progress=None, cancel=None, cache_dir=None,
          gains_file=None):
    """Run the coordinated carry of ``task`` (a :class:`~jaxsoft.placement.task.PlacementTask`).

    Args:
        placement: a placement result (path to ``result.json`` or its folder, or one read
            by :func:`jaxsoft.verify.placed.read_placement`); default: optimise it now.
        settings: timing, controllers, fault limits (:class:`CarrySettings`).
        backend: "sim" or "agents" (module docstring).
        seed: the simulated trial (true geometry, base placement, tracker offsets, noise).
        sim: options of the simulated scene.
        out_dir: where the placement (when optimised) goes; the caller writes the result
            (:func:`jaxsoft.coordinated.result.write_carry`).
        progress: a :data:`jaxsoft.progress.ProgressFn` ("place" stages, "plan", "carry").
        cancel: a flag that stops the arms and raises :class:`jaxsoft.errors.Cancelled`.

    Returns:
        :class:`~jaxsoft.coordinated.result.CarryResult`.
    """
    from jaxsoft.coordinated.plan import plan_carry
    from jaxsoft.coordinated.rig import make_sim_rig, sim_scene
    from jaxsoft.coordinated.runner import run_carry
    from jaxsoft.sim.multi_arm import check_faults

    settings = settings or CarrySettings()
    if backend not in BACKENDS:
        raise ConfigError("carry", "backend", f"expected one of {', '.join(BACKENDS)}, got {backend!r}")
    t0 = time.perf_counter()
    if placement is None:
        with contextlib.ExitStack() as stack:
            where = out_dir or stack.enter_context(tempfile.TemporaryDirectory(prefix="jaxsoft-carry-"))
            placement = optimise_placement(with_limit_margin(task, settings.limit_margin_deg), where,
                                           progress=progress, cancel=cancel, cache_dir=cache_dir)
            source = str(Path(where) / "placement" / "result.json") if out_dir else "optimised in memory"
    else:
        placement = load_placement(placement)
        source = getattr(placement, "source", "")
    _check_placement(task, placement)
    t1 = time.perf_counter()
    real, planned = arm_robots(task, settings)
    scene = sim_scene(placement, robots=real, mass_kg=task.object_mass_kg or 1.0, errors=sim.errors,
                      tracker=sim.tracker, coupling=sim.coupling, physics_substeps=sim.physics_substeps)
    check_faults(scene, sim.faults)
    controllers = controllers_for(placement, settings, gains_file, robots=real)  # bad names fail before any work
    rig = make_sim_rig(scene, seed=seed, faults=sim.faults, exact=sim.exact)
    q_home = {n: np.asarray(arm.read().q, float) for n, arm in rig.arms.items()}
    dq_max = {n: np.asarray(arm.info.dq_max, float) for n, arm in rig.arms.items()}
    plan = plan_carry(placement, settings, q_home, robots=planned, dq_max=dq_max, progress=progress)
    warm_up(controllers, plan)
    t2 = time.perf_counter()
    with contextlib.ExitStack() as stack:
        run_rig = stack.enter_context(local_agents(rig)) if backend == "agents" else rig
        log = run_carry(plan, run_rig, controllers, progress=progress, cancel=cancel)
    t3 = time.perf_counter()
    scene_info = {"errors": _plain(scene.errors), "tracker": _plain(scene.tracker), "coupling": _plain(scene.coupling),
                  "board": _plain(scene.board), "exact": sim.exact, "physics_substeps": scene.physics_substeps,
                  "faults": [_plain(f) for f in sim.faults]}
    simulated = float(plan.t[min(len(log.send_spread), plan.n_periods) - 1]) if len(log.send_spread) else 0.0
    timings = {"placement_s": t1 - t0, "plan_s": plan.plan_s, "setup_s": t2 - t1 - plan.plan_s, "run_s": log.run_s,
               "simulated_s": simulated}
    return make_result(task.name, backend, seed, settings, scene_info, source, plan, log, controllers, timings)


def make_result(task_name, backend, seed, settings, scene_info, source, plan, log, controllers, timings):
    """The :class:`CarryResult` of a run (plan + run log + what ran)."""
    from jaxsoft.coordinated.plan import PHASES
    from jaxsoft.coordinated.result import ArmRecord, CarryResult

    K = len(log.send_spread)
    arms = []
    for i, a in enumerate(plan.arms):
        L = log.arms[a.name]
        moving = plan.phase[:K] >= PHASES.index("stream")
        attaching = plan.phase[:K] == PHASES.index("attach")
        peak_f, peak_t, attach_f = (_peak(L.peak_force, moving), _peak(L.peak_torque, moving),
                                    _peak(L.peak_force, attaching))
        arms.append(ArmRecord(name=a.name, robot=a.robot, controller=controllers[a.name].name, T_w_a=a.T_w_a,
                              T_o_e=a.T_o_e, path_check=a.check.to_dict(), q=L.q, q_cmd=L.q_cmd, tip=L.T_tip,
                              tip_true=L.T_true, stamp=L.stamp, force=L.force, torque=L.torque, peak_force_n=peak_f,
                              peak_torque_nm=peak_t, attach_peak_force_n=attach_f))
    settings_d = asdict(settings)
    settings_d["controllers"] = {a.name: controllers[a.name].name for a in plan.arms}
    return CarryResult(task=task_name, backend=backend, seed=int(seed), settings=settings_d, scene=scene_info,
                       placement_source=source, warnings=plan.warnings, arms=tuple(arms), t=plan.t[:K],
                       phase=plan.phase[:K], s=plan.s[:K], object_desired=plan.T_w_o[:K],
                       object_measured=log.T_w_o_meas, object_true=log.T_w_o_true,
                       internal_force_n=log.internal_force, send_spread_s=log.send_spread, fault=log.fault,
                       timings=timings)


def _peak(x, mask):
    """Largest of ``x`` (K,) where ``mask`` (K,) (the runner logs each period's peak at the
    next reading, so a phase's peaks are read one period later), or None."""
    if x is None:
        return None
    m = np.concatenate([[False], mask[:-1]]) if len(mask) else mask
    return float(np.max(x[m])) if m.any() else None


def _plain(obj) -> dict:
    """A dataclass as JSON-able values (arrays as lists)."""
    from dataclasses import fields, is_dataclass

    if not is_dataclass(obj):
        return obj
    out = {}
    for f in fields(obj):
        v = getattr(obj, f.name)
        out[f.name] = _plain(v) if is_dataclass(v) else np.asarray(v).tolist() if isinstance(v, np.ndarray) else v
    return out


__all__ = ["BACKENDS", "LOCKSTEP_AGENT", "SimOptions", "arm_robots", "carry", "controllers_for", "load_placement", "local_agents", "make_result",
           "optimise_placement", "warm_up", "with_limit_margin"]
