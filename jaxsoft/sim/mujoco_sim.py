"""One simulated soft arm in plain MuJoCo, stepped tick by tick from Python.

Faster than MJX for a single arm (a few microseconds per physics step) and shaped like
a real arm: read the sensors, send a joint command. The arm-side logic (joint PI, lag,
sensor noise) is the same :mod:`jaxsoft.sim.plant` code the MJX batch scans. Each tick
runs it in NumPy on host arrays (a few microseconds; the JAX dispatches it took per tick
cost more than the physics); the random draws, the same keys and values as per-tick JAX
calls would draw, come from one jitted call per :data:`DRAW_BLOCK` ticks.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.compile_cache import cached_jit
from jaxsoft.robot.model import Robot
from jaxsoft.sim.plant import SoftArmPlant, joint_tick, plant_init, pose_noise

DRAW_BLOCK = 300  # ticks of random draws made at once (1 s at 300 Hz)


@cached_jit(static_argnames=("pos_noise_m", "rot_noise_deg", "n_joints", "block"))  # stored across processes
def tick_draws(key, n0, *, pos_noise_m: float, rot_noise_deg: float, n_joints: int, block: int = DRAW_BLOCK):
    """The random draws of ticks ``n0 .. n0 + block - 1``: tick ``n`` splits
    ``fold_in(key, n)`` into a tip-sensor key (:func:`~jaxsoft.sim.plant.pose_noise` with
    the plant's noise levels) and a joint-noise key (standard normal, (n_joints,)). Returns
    ``(R_noise (block, 3, 3), p_noise (block, 3), q_noise (block, n_joints))``, float32."""

    def one(n):
        k_T, k_q = jax.random.split(jax.random.fold_in(key, n))
        R_n, p_n = pose_noise(k_T, pos_noise_m, rot_noise_deg, jnp.float32)
        return R_n, p_n, jax.random.normal(k_q, (n_joints,), jnp.float32)

    return jax.vmap(one)(n0 + jnp.arange(block, dtype=jnp.uint32))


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
        state = plant_init(np.asarray(q0, np.float32), np.asarray(self.T_true, np.float32), xp=np)
        self.state = type(state)(*(np.asarray(v, float) for v in state))  # host arrays (see tick)
        self.key = key
        self.n_ticks = 0
        self._draws, self._draws_from = None, 0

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

        n = self.n_ticks
        i = n - self._draws_from
        if self._draws is None or not 0 <= i < DRAW_BLOCK:
            draws = tick_draws(self.key, np.uint32(n), pos_noise_m=float(self.plant.pos_noise_m),
                               rot_noise_deg=float(self.plant.rot_noise_deg), n_joints=self.robot.n_joints)
            self._draws = tuple(np.asarray(a, float) for a in draws)
            self._draws_from, i = n, 0
        R_n, p_n, q_noise = (a[i] for a in self._draws)
        state = self.state
        if n % self.plant.sensor_every == 0:  # plant.sample_tip, on the host
            T = np.eye(4)
            T[:3, :3] = R_n @ self.data.site_xmat[self._site].reshape(3, 3)
            T[:3, 3] = self.data.site_xpos[self._site] + p_n
            state = state._replace(T_sensor=T)
        self.state = joint_tick(self.plant, state, np.asarray(q_cmd, float), self.data.qpos.copy(), q_noise, xp=np)
        self.data.ctrl[:] = self.state.theta_p
        # mj_step computes kinematics before integrating, so the sensors read the pose at
        # the start of the last physics step: a one-step latency, as in the MJX batch.
        for _ in range(int(self.plant.physics_substeps)):
            mujoco.mj_step(self.model, self.data)
        self.n_ticks += 1
