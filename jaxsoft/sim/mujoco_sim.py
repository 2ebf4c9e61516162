"""One simulated soft arm in plain MuJoCo, stepped tick by tick from Python.

Faster than MJX for a single arm (a few microseconds per physics step) and shaped like
a real arm: read the sensors, send a joint command. The arm-side logic (joint PI, lag,
sensor noise) is the same :mod:`jaxsoft.sim.plant` code the MJX batch scans.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.robot.model import Robot
from jaxsoft.sim.plant import SoftArmPlant, joint_tick, plant_init, sample_tip


class SoftArmSim:
    """A true arm (``robot``, e.g. from :func:`~jaxsoft.sim.error_model.perturb_robot`) with
    compliant joints, a 300 Hz joint controller and noisy sensors.

    ``tick(q_cmd)`` advances one 300 Hz tick with the given joint command; ``T_sensor`` and
    ``q_est`` are what the controller may read; ``T_true`` and ``q_true`` are ground truth.
    """

    def __init__(self, robot: Robot, plant: SoftArmPlant, q0, *, key):
        import mujoco

        from jaxsoft.sim.mjcf import mj_model

        self.robot, self.plant = robot, plant
        self.model = mj_model(robot, plant)
        self.data = mujoco.MjData(self.model)
        self._site = self.model.site("tip").id
        q0 = np.asarray(q0, float)
        self.data.qpos[:] = q0
        self.data.ctrl[:] = q0
        mujoco.mj_forward(self.model, self.data)
        self.state = plant_init(jnp.asarray(q0, jnp.float32), jnp.asarray(self.T_true, jnp.float32))
        self.key = key
        self.n_ticks = 0
        self._sample = jax.jit(lambda s, T, k: sample_tip(plant, s, T, k))
        self._joint = jax.jit(lambda s, q_cmd, q, k: joint_tick(plant, s, q_cmd, q, jax.random.normal(k, q.shape, q.dtype)))

    @property
    def time(self) -> float:
        return self.n_ticks * self.plant.control_dt

    @property
    def q_true(self) -> np.ndarray:
        return self.data.qpos.copy()

    @property
    def T_true(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self.data.site_xmat[self._site].reshape(3, 3)
        T[:3, 3] = self.data.site_xpos[self._site]
        return T

    @property
    def T_sensor(self) -> np.ndarray:
        return np.asarray(self.state.T_sensor, float)

    @property
    def q_est(self) -> np.ndarray:
        return np.asarray(self.state.q_est, float)

    def tick(self, q_cmd) -> None:
        """One 300 Hz tick: sensors sampled, joint PI run, physics advanced."""
        import mujoco

        k_T, k_q = jax.random.split(jax.random.fold_in(self.key, self.n_ticks))
        if self.n_ticks % self.plant.sensor_every == 0:
            self.state = self._sample(self.state, jnp.asarray(self.T_true, jnp.float32), k_T)
        self.state = self._joint(self.state, jnp.asarray(q_cmd, jnp.float32), jnp.asarray(self.data.qpos, jnp.float32), k_q)
        self.data.ctrl[:] = np.asarray(self.state.theta_p, float)
        # mj_step computes kinematics before integrating, so the sensors read the pose at
        # the start of the last physics step: a one-step latency, as in the MJX batch.
        for _ in range(int(self.plant.physics_substeps)):
            mujoco.mj_step(self.model, self.data)
        self.n_ticks += 1
