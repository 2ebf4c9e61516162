"""The work cell a carry runs on: its arms (each an :class:`~jaxsoft.bridge.arm.Arm`), the
object's tracker, force sensing where there is any, and the step where a person (or the
simulation) connects the object.

:class:`SimRig` is the simulated work cell: one :class:`~jaxsoft.sim.multi_arm.CarrySim`
(every arm and the board in one MuJoCo model) and one Arm per arm over it. The arms run
in lockstep: the scene advances one 300 Hz tick once every arm has sent its command for
that tick, so a run depends only on its seed, in-process or through agents. An arm's tip
pose is reported in its base frame as a calibrated tracker would: the world sample
mapped through the *placed* base (the true base is a few mm off). :meth:`SimRig.with_arms`
swaps the arms for other Arms (network clients of agents serving these ones) and keeps
the scene's tracker, force sensing and attach step.
"""

from __future__ import annotations

import collections
import threading
from typing import NamedTuple, Protocol

import numpy as np

from jaxsoft.errors import InputDataError

DEFAULT_DQ_MAX_DEG_S = 90.0  # ASSUMED velocity limit of the simulated arms' commands


class ObjectReading(NamedTuple):
    """t: the rig's clock [s]; T_w_o: (4, 4) the object tracker's latest sample (world)."""

    t: float
    T_w_o: np.ndarray


class SimTruth(NamedTuple):
    """Ground truth of a simulated rig (for evaluation only): the board (4, 4) and the
    tips (A, 4, 4) in the world; the coupling's force and torque on the board at each
    handle (A, 3) now and their peaks (A,) since the last reading; the squeeze [N]."""

    T_w_o: np.ndarray
    T_w_e: np.ndarray
    force: np.ndarray
    torque: np.ndarray
    peak_force: np.ndarray
    peak_torque: np.ndarray
    internal_force: float


class Rig(Protocol):
    """What the runner needs of a work cell (simulated or real).

    arms: name -> Arm, in the plan's order; read_object(): the object tracker or None;
    read_forces(): name -> (force (3,), torque (3,)) on the object at each gripper, or
    None where nothing senses them; attach(): connect the object (step 4 of Sec. 5.3);
    truth(): a :class:`SimTruth` in simulation, else None; close().
    """

    arms: dict

    def read_object(self) -> ObjectReading | None: ...

    def read_forces(self) -> dict | None: ...

    def attach(self) -> None: ...

    def truth(self) -> SimTruth | None: ...

    def close(self) -> None: ...


class _Lockstep:
    """The scene and its pending commands: it ticks when every arm has one.

    Commands wait in order, per arm: behind network agents an arm's next command can arrive
    before another arm's current one (the other agent's thread was descheduled past its
    client's ACK wait on a loaded machine), and it must wait its turn, not be lost. An arm
    more than :attr:`MAX_AHEAD` commands ahead of another is an error (that arm is not
    sending).
    """

    MAX_AHEAD = 300  # one second of ticks

    def __init__(self, sim):
        self.sim = sim
        self.lock = threading.RLock()
        self.names = tuple(a.name for a in sim.scene.arms)
        self.pending: dict = {n: collections.deque() for n in self.names}
        self.last = {n: np.asarray(sim.q_est[n], float) for n in self.names}
        self.applied: dict = {n: [] for n in self.names}  # per arm: (stamp, tick) of every command applied

    def submit(self, name, q, stamp) -> None:
        with self.lock:
            queue = self.pending[name]
            if len(queue) >= self.MAX_AHEAD:
                raise InputDataError(f"lockstep scene: arm {name!r} is {len(queue)} commands ahead of "
                                     f"{', '.join(n for n in self.names if not self.pending[n])}, which sent none")
            queue.append((np.asarray(q, float), stamp))
            while all(self.pending[n] for n in self.names):
                tick = self.sim.n_ticks
                now = {n: self.pending[n].popleft() for n in self.names}
                for n in self.names:
                    self.applied[n].append((now[n][1], tick))
                cmds = {n: now[n][0] for n in self.names}
                self.sim.tick(cmds)
                self.last = cmds


class SceneArm:
    """Arm ``i`` of a :class:`SimRig`'s scene, as a :class:`~jaxsoft.bridge.arm.Arm` (lockstep)."""

    def __init__(self, shared: _Lockstep, i: int, dq_max=None):
        from jaxsoft.bridge.arm import ArmInfo
        from jaxsoft.sim.plant import CONTROL_RATE_HZ

        self._shared, self._i = shared, i
        a = shared.sim.scene.arms[i]
        self.name = a.name
        n = a.robot.n_joints
        dq = np.broadcast_to(np.deg2rad(DEFAULT_DQ_MAX_DEG_S) if dq_max is None else np.asarray(dq_max, float), (n,))
        self._info = ArmInfo(a.name, tuple(a.robot.joint_names), tuple(map(float, a.robot.q_min)),
                             tuple(map(float, a.robot.q_max)), tuple(map(float, dq)), CONTROL_RATE_HZ,
                             has_tip=True, lockstep=True)
        from jaxsoft.geometry_np import se3_inverse

        self._T_a_w = se3_inverse(np.asarray(a.T_w_a, float))  # the placed base: the trackers' calibration
        self.stopped = False

    @property
    def info(self):
        return self._info

    def send(self, q, t: float | None = None) -> None:
        from jaxsoft.bridge.arm import checked_command

        q = checked_command(self._info, q)
        self.stopped = False
        self._shared.submit(self.name, q, t)

    def read(self):
        from jaxsoft.bridge.arm import JointState, pose_rows

        s = self._shared
        with s.lock:
            sim = s.sim
            return JointState(sim.time, tuple(map(float, sim.q_est[self.name])), tuple(map(float, s.last[self.name])),
                              None, pose_rows(self._T_a_w @ sim.tip_sample(self._i)),
                              pose_rows(self._T_a_w @ sim.tips_true()[self._i]))

    def time(self) -> float:
        return self._shared.sim.time

    def stop(self) -> None:
        """Hold the last command: in lockstep the scene stands still until commands come."""
        self.stopped = True

    def close(self) -> None:
        self.stop()


class SimRig:
    """The simulated work cell (module docstring). ``sim``: a CarrySim at rest."""

    def __init__(self, sim, *, dq_max=None):
        self.sim = sim
        self._shared = _Lockstep(sim)
        self.scene_arms = {a.name: SceneArm(self._shared, i, dq_max) for i, a in enumerate(sim.scene.arms)}
        self.arms = dict(self.scene_arms)

    def with_arms(self, arms: dict) -> "SimRig":
        """The same scene driven through other Arms (e.g. agent clients serving ``scene_arms``)."""
        missing = set(self.arms) - set(arms)
        if missing:
            raise InputDataError(f"with_arms: no Arm given for {', '.join(sorted(missing))}")
        other = object.__new__(SimRig)
        other.sim, other._shared, other.scene_arms = self.sim, self._shared, self.scene_arms
        other.arms = {n: arms[n] for n in self.arms}
        return other

    @property
    def applied(self) -> dict:
        """Per arm, (stamp, scene tick) of every command the scene applied."""
        return self._shared.applied

    def read_object(self) -> ObjectReading:
        with self._shared.lock:
            return ObjectReading(self.sim.time, self.sim.board_sample.copy())

    def read_forces(self) -> dict:
        with self._shared.lock:
            f, t = self.sim.wrench
            return {a.name: (f[i].copy(), t[i].copy()) for i, a in enumerate(self.sim.scene.arms)}

    def attach(self) -> None:
        with self._shared.lock:
            self.sim.attach()

    def truth(self) -> SimTruth:
        with self._shared.lock:
            sim = self.sim
            f, t = sim.wrench
            out = SimTruth(sim.board_true(), sim.tips_true(), f.copy(), t.copy(), sim.peak_force.copy(),
                           sim.peak_torque.copy(), sim.internal_force)
            sim.peak_force[:] = 0.0
            sim.peak_torque[:] = 0.0
            return out

    def close(self) -> None:
        for arm in self.arms.values():
            arm.close()


def is_soft_arm(robot_name: str) -> bool:
    """Whether a shipped robot is a soft arm (it has named joint-limit sets, as Kaa)."""
    from jaxsoft.robot.registry import limit_sets, shipped_robots

    return robot_name in shipped_robots() and bool(limit_sets(robot_name))


def sim_scene(placement, *, robots: dict | None = None, mass_kg: float = 1.0, errors=None, tracker=None,
              coupling=None, board=None, physics_substeps: int = 3):
    """The :class:`~jaxsoft.sim.scene.CarryScene` of a placement: each arm's nominal model
    (``robots``: name -> Robot, default the placement's) at its placed base, soft arms in
    the default soft plant, rigid arms stiff; a board of ``mass_kg`` (the task's object
    mass; ``board`` for another size)."""
    from jaxsoft.sim.plant import default_plant
    from jaxsoft.sim.scene import Board, CarryScene, Coupling, SceneArm as Arm_, SceneErrors, TrackerModel, \
        default_rigid_plant

    arms = []
    for a in placement.arms:
        robot = robots[a.name] if robots else a.load_robot()
        plant = default_plant(robot) if is_soft_arm(a.robot) else default_rigid_plant(robot)
        arms.append(Arm_(a.name, robot, np.asarray(a.T_w_a, float), np.asarray(a.T_o_e, float), plant))
    board = board or Board(float(mass_kg))
    return CarryScene(tuple(arms), board=board, coupling=coupling or Coupling(), tracker=tracker or TrackerModel(),
                      errors=errors or SceneErrors(), physics_substeps=physics_substeps)


def sim_dq_max(scene) -> dict:
    """Each simulated arm's joint velocity limits [rad/s] (what its SceneArm reports)."""
    return {a.name: np.full(a.robot.n_joints, np.deg2rad(DEFAULT_DQ_MAX_DEG_S)) for a in scene.arms}


def home_configuration(robot) -> np.ndarray:
    """Where a simulated arm stands before a carry: joint zeros, inside the limits."""
    lo, hi = np.asarray(robot.q_min, float), np.asarray(robot.q_max, float)
    return np.clip(np.zeros(robot.n_joints), lo, hi)


def make_sim_rig(scene, *, seed: int = 0, faults: tuple = (), q0: dict | None = None, exact: bool = False) -> SimRig:
    """A simulated rig of ``scene`` for trial ``seed``: the truth (model, base and tracker
    errors) and the sensor noise drawn from it; ``exact``: no model, base or tracker error
    (noise stays). Arms start at rest at ``q0`` (default :func:`home_configuration`)."""
    import jax

    from jaxsoft.sim.multi_arm import CarrySim
    from jaxsoft.sim.scene import draw_truth, nominal_truth

    k_truth, k_sim = trial_keys(seed)
    truth = nominal_truth(scene) if exact else draw_truth(scene, k_truth)
    q0 = q0 or {a.name: home_configuration(a.robot) for a in scene.arms}
    return SimRig(CarrySim(scene, jax.tree_util.tree_map(np.asarray, truth), q0, key=k_sim, faults=faults))


def trial_keys(seed: int):
    """(k_truth, k_sim): one trial's keys from its seed (the loop and the batch share them)."""
    import jax

    return tuple(jax.random.split(jax.random.key(seed), 2))


__all__ = ["ObjectReading", "Rig", "SceneArm", "SimRig", "SimTruth", "home_configuration", "is_soft_arm",
           "make_sim_rig", "sim_dq_max", "sim_scene", "trial_keys"]
