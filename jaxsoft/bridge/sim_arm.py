"""``SimArm``: the simulated soft arm (:class:`~jaxsoft.sim.mujoco_sim.SoftArmSim`) as an
:class:`~jaxsoft.bridge.arm.Arm`, in one of two clocks:

- ``realtime``: a thread ticks the simulation at its control rate (300 Hz) with the
  latest command, as a real arm's controller would, whether commands come or not;
- lockstep (``realtime=False``): each ``send`` advances exactly one control tick, so a
  loop runs as fast as the host allows and the result depends only on the seed: the same
  run in-process and through an agent gives the same numbers.

The agent's ``--backend sim`` serves one of these.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from jaxsoft.bridge.arm import ArmInfo, JointState, checked_command, pose_rows
from jaxsoft.compile_cache import cached_jit

DEFAULT_DQ_MAX_DEG_S = 90.0  # ASSUMED velocity limit of a soft arm's joint commands


def _split3(seed):
    import jax

    return tuple(jax.random.split(jax.random.key(seed), 3))


_split3_stored = cached_jit(_split3)  # one stored program, not three eager ones lowered in every process


def sim_keys(seed: int):
    """``(k_arm, k_sim, k_ik)``: the keys of the true arm, of the simulator's noise and of
    the IK start, from one seed (the same split wherever a seeded servo run is built)."""
    if -2**31 <= seed < 2**31:  # a traced seed is int32; larger ones take eager JAX's 64-bit path
        return _split3_stored(seed)
    return _split3(seed)


class SimArm:
    """``sim`` (a SoftArmSim, at rest) as an Arm. ``dq_max``: (n,) or one velocity limit
    [rad/s] reported in ``info`` (the agent enforces it); ``name``: defaults to the robot's."""

    def __init__(self, sim, *, realtime: bool = False, dq_max=None, name: str | None = None):
        from jaxsoft.sim.plant import CONTROL_RATE_HZ

        robot = sim.robot
        n = robot.n_joints
        dq = np.broadcast_to(np.deg2rad(DEFAULT_DQ_MAX_DEG_S) if dq_max is None else np.asarray(dq_max, float), (n,))
        self.sim = sim
        self._info = ArmInfo(name or robot.name, tuple(robot.joint_names), tuple(map(float, robot.q_min)),
                             tuple(map(float, robot.q_max)), tuple(map(float, dq)), CONTROL_RATE_HZ,
                             has_tip=True, lockstep=not realtime)
        self._q_cmd = tuple(map(float, sim.q_true))
        self._lock = threading.Lock()
        self._t_tick = time.monotonic()
        self.overruns = 0
        self._stop = threading.Event()
        self._thread = None
        if realtime:
            # The first tick compiles the simulator's jitted steps (seconds): do it here,
            # not in the thread, where it would hold the lock while an agent serves.
            sim.tick(self._q_cmd)
            self._t_tick = time.monotonic()
            self._thread = threading.Thread(target=self._run, name=f"sim-{self._info.name}", daemon=True)
            self._thread.start()

    @classmethod
    def from_seed(cls, robot, *, seed: int = 0, model_error=None, q0=None, realtime: bool = False, dq_max=None,
                  **plant_overrides) -> "SimArm":
        """The true arm drawn from ``robot`` (the nominal model) with ``model_error`` (the
        sigmas of :mod:`jaxsoft.sim.error_model`; None: the exact model) and ``seed``, at
        rest at ``q0`` (zeros), in the default plant with ``plant_overrides`` (noise
        levels): the arm ``jaxsoft servo`` builds from the same arguments."""
        from jaxsoft.sim.error_model import perturb_robot
        from jaxsoft.sim.mujoco_sim import SoftArmSim
        from jaxsoft.sim.plant import default_plant

        k_arm, k_sim, _ = sim_keys(seed)
        plant = default_plant(robot, **plant_overrides)
        exact = model_error is None or model_error.is_zero
        true = robot if exact else perturb_robot(robot, model_error, k_arm)
        q0 = np.zeros(robot.n_joints) if q0 is None else np.asarray(q0, float)
        return cls(SoftArmSim(true, plant, q0, key=k_sim), realtime=realtime, dq_max=dq_max, name=robot.name)

    @property
    def info(self) -> ArmInfo:
        return self._info

    @property
    def realtime(self) -> bool:
        return self._thread is not None

    def send(self, q, t: float | None = None) -> None:
        q = checked_command(self._info, q)
        if self.realtime:
            self._q_cmd = q  # the thread's next tick takes it
            return
        with self._lock:
            self.sim.tick(q)
            self._q_cmd = q

    def read(self) -> JointState:
        with self._lock:
            sim = self.sim
            t = self._t_tick if self.realtime else sim.time
            return JointState(t, tuple(map(float, sim.q_est)), self._q_cmd, None, pose_rows(sim.T_sensor),
                              pose_rows(sim.T_true))

    def time(self) -> float:
        return time.monotonic() if self.realtime else self.sim.time

    def stop(self) -> None:
        """Hold: the joint controller keeps the current command (real time: the thread
        keeps ticking with it; lockstep: time stands still until the next command)."""

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    def _run(self) -> None:
        period = 1.0 / self._info.rate_hz
        next_t = time.monotonic()
        while not self._stop.is_set():
            next_t += period
            wait = next_t - time.monotonic()
            if wait > 0:
                self._stop.wait(wait)
            elif wait < -period:  # fell behind by more than a tick: count it, do not catch up
                self.overruns += 1
                next_t = time.monotonic()
            with self._lock:
                self.sim.tick(self._q_cmd)
                self._t_tick = time.monotonic()

