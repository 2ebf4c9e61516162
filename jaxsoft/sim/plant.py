"""The simulated soft arm's physical side: compliant joints, the 300 Hz joint controller,
and the sensors (Sec. 2.1-2.2, Fig. 3.6).

- Each joint is a torsional spring and damper about a *pressure equilibrium angle*
  ``theta_p``: ``tau = K (theta_p - q) - D q_dot``. Gravity therefore sags the arm away
  from ``theta_p`` by ``tau_g / K``. ``theta_p`` follows the valve command ``u`` through a
  first-order lag (bladder filling), so the response is not instant.
- The joint controller runs at 300 Hz on the *estimated* joint angles (link-mounted
  trackers, noisy): feed-forward of the command plus PI on the error,
  ``u = q_cmd + k_p e + k_i int(e)``; the integral removes the gravity sag in joint space.
- The tip pose sensor (a Vive tracker) is sampled at ``sensor_rate_hz`` with noise and
  held between samples; joint estimates are noisy at every 300 Hz tick.
:func:`sample_tip` and :func:`joint_tick` are pure JAX: the plain-MuJoCo simulator calls
them jitted, the MJX rollout scans them, so both simulate the same arm.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.errors import ConfigError
from jaxsoft.geometry import make_transform, so3_exp
from jaxsoft.kinematics import GRAVITY
from jaxsoft.validate import number_fields

CONTROL_RATE_HZ = 300.0  # joint-angle controller (thesis Fig. 3.6)


@dataclass(frozen=True)
class SoftArmPlant:
    """Physical parameters of the simulated arm, the joint controller and the sensors.

    stiffness (n,) [N m/rad], damping (n,) [N m s/rad]: per joint.
    pressure_time_constant_s: lag from valve command to equilibrium angle.
    joint_kp [-], joint_ki [1/s], joint_integral_limit [rad]: the 300 Hz PI;
        joint_integral_band_deg: the integral accumulates only while the joint is within
        this of its command (conditional integration, so a large step does not wind it up).
    physics_substeps: physics steps per 300 Hz control tick (1 = physics at 300 Hz).
    sensor_rate_hz: tip tracker rate (must divide 300 Hz).
    pos_noise_m, rot_noise_deg: RMS magnitude of the tip sensor's 3-D position and
        rotation noise (per axis sigma = value / sqrt(3)).
    joint_noise_deg: sigma of each joint-angle estimate.
    """

    stiffness: np.ndarray = field(repr=False)
    damping: np.ndarray = field(repr=False)
    pressure_time_constant_s: float = 0.1
    joint_kp: float = 0.2
    joint_ki: float = 1.5
    joint_integral_limit: float = 0.5
    joint_integral_band_deg: float = 3.0
    physics_substeps: int = 1
    sensor_rate_hz: float = 100.0
    pos_noise_m: float = 1e-3
    rot_noise_deg: float = 0.5
    joint_noise_deg: float = 0.2

    def __post_init__(self):
        ratio = CONTROL_RATE_HZ / self.sensor_rate_hz
        if self.sensor_rate_hz <= 0 or abs(ratio - round(ratio)) > 1e-9:
            raise ConfigError("plant", "sensor_rate_hz", f"must divide {CONTROL_RATE_HZ:g} Hz, got {self.sensor_rate_hz!r}")
        if int(self.physics_substeps) < 1:
            raise ConfigError("plant", "physics_substeps", f"expected an integer >= 1, got {self.physics_substeps!r}")
        number_fields(self, "plant", ("pos_noise_m", "rot_noise_deg", "joint_noise_deg", "pressure_time_constant_s"),
                      lo=0)

    @property
    def control_dt(self) -> float:
        return 1.0 / CONTROL_RATE_HZ

    @property
    def physics_dt(self) -> float:
        return self.control_dt / int(self.physics_substeps)

    @property
    def sensor_every(self) -> int:
        """Control ticks between tip sensor samples."""
        return int(round(CONTROL_RATE_HZ / self.sensor_rate_hz))

    @property
    def pressure_alpha(self) -> float:
        """Exact discrete first-order lag over one control tick."""
        tau = self.pressure_time_constant_s
        return 1.0 if tau == 0 else float(1.0 - np.exp(-self.control_dt / tau))

    def noiseless(self) -> "SoftArmPlant":
        from dataclasses import replace

        return replace(self, pos_noise_m=0.0, rot_noise_deg=0.0, joint_noise_deg=0.0)


def default_plant(robot, sag_deg: float = 4.0, damping_ratio: float = 0.8, **overrides) -> SoftArmPlant:
    """Stiffness so the fully stretched, horizontal arm would sag ``sag_deg`` at every joint
    without the joint controller; damping for ``damping_ratio`` about the stretched arm's
    inertia. Both are ASSUMED values; with the defaults a 20 deg step of King Louie's
    joints overshoots 1-25 % (most on the gravity-loaded pitch joints) and settles within
    0.1 deg in about 3 s (the bladders' lag and the PI), like a soft joint.
    """
    from jaxsoft.kinematics import joint_frames

    frames = np.asarray(joint_frames(robot, np.zeros(robot.n_joints)))
    n = robot.n_joints
    mass = np.asarray(robot.mass, float)
    com = np.einsum("jab,jb->ja", frames[:n, :3, :3], np.asarray(robot.com, float)) + frames[:n, :3, 3]
    inertia_trace = np.trace(np.asarray(robot.inertia, float), axis1=1, axis2=2)
    stiffness, damping = np.zeros(n), np.zeros(n)
    for i in range(n):
        lever = np.linalg.norm(com[i:] - frames[i, :3, 3], axis=-1)
        moment = np.sum(mass[i:] * GRAVITY * lever)  # worst-case gravity moment about joint i
        inertia = np.sum(mass[i:] * lever**2 + inertia_trace[i:] / 2.0)
        stiffness[i] = max(moment, 1e-3) / np.deg2rad(sag_deg)
        damping[i] = 2.0 * damping_ratio * np.sqrt(stiffness[i] * inertia)
    return SoftArmPlant(stiffness=stiffness, damping=damping, **overrides)


class PlantState(NamedTuple):
    """The arm-side state between control ticks (one arm; batches add leading axes).

    integral: (n,) PI integral [rad s]; theta_p: (n,) equilibrium angles [rad];
    T_sensor: (4, 4) last tip sensor sample (held between samples); q_est: (n,) last
    joint estimates.
    """

    integral: jax.Array
    theta_p: jax.Array
    T_sensor: jax.Array
    q_est: jax.Array


def plant_init(q0, T0, xp=jnp) -> PlantState:
    """Arm at rest at ``q0`` (n,) with its tip at ``T0`` (4, 4), no integral. ``xp``: the
    array module (see :func:`joint_control`)."""
    q0 = xp.asarray(q0)
    return PlantState(xp.zeros_like(q0), q0, xp.asarray(T0, q0.dtype), q0)


def joint_control(plant: SoftArmPlant, integral, theta_p, q_cmd, q_est, xp=jnp):
    """One 300 Hz tick of the joint controller and the pressure lag.

    (n,) each -> (integral, theta_p): the new PI integral and equilibrium angles, which
    the simulator applies as the joints' spring set points until the next tick.
    ``xp``: the array module, ``jax.numpy`` (jit, scan) or ``numpy`` (the single-arm
    simulator's tick on host arrays: a few microseconds instead of JAX dispatches).
    """
    e = q_cmd - q_est
    lim = plant.joint_integral_limit
    near = xp.abs(e) <= np.deg2rad(plant.joint_integral_band_deg)
    integral = xp.minimum(xp.maximum(integral + xp.where(near, e, 0.0) * plant.control_dt, -lim), lim)  # clip
    u = q_cmd + plant.joint_kp * e + plant.joint_ki * integral
    theta_p = theta_p + plant.pressure_alpha * (u - theta_p)
    return integral, theta_p


def pose_noise(key, pos_noise_m, rot_noise_deg, dtype):
    """The noise of one tracker sample: ``(exp(n_r) (3, 3), n_p (3,))``, with ``n_p``,
    ``n_r`` Gaussian of RMS magnitude ``pos_noise_m`` and ``rot_noise_deg``."""
    kp, kr = jax.random.split(key)
    s = 1.0 / np.sqrt(3.0)
    n_p = pos_noise_m * s * jax.random.normal(kp, (3,), dtype)
    n_r = np.deg2rad(rot_noise_deg) * s * jax.random.normal(kr, (3,), dtype)
    return so3_exp(n_r), n_p


def noisy_pose(T, key, pos_noise_m, rot_noise_deg):
    """A tracker sample of the true pose ``T`` (4, 4): ``(exp(n_r) R, p + n_p)`` (:func:`pose_noise`)."""
    R_n, n_p = pose_noise(key, pos_noise_m, rot_noise_deg, T.dtype)
    return make_transform(R_n @ T[:3, :3], T[:3, 3] + n_p)


def sample_tip(plant: SoftArmPlant, state: PlantState, T_true, key) -> PlantState:
    """A new tip sensor sample of the true pose ``T_true`` (4, 4), held until the next."""
    return state._replace(T_sensor=noisy_pose(T_true, key, plant.pos_noise_m, plant.rot_noise_deg))


def joint_tick(plant: SoftArmPlant, state: PlantState, q_cmd, q_true, q_noise, xp=jnp) -> PlantState:
    """One 300 Hz tick on the arm: estimate the joints, run the joint PI and the lag.

    q_cmd (n,) from the servo, q_true (n,) from the physics, q_noise (n,) standard normal
    draws for the joint estimates. ``state.theta_p`` of the result is the set point.
    ``xp``: the array module (see :func:`joint_control`).
    """
    q_est = q_true + np.deg2rad(plant.joint_noise_deg) * q_noise
    integral, theta_p = joint_control(plant, state.integral, state.theta_p, q_cmd, q_est, xp)
    return state._replace(integral=integral, theta_p=theta_p, q_est=q_est)
