"""The carry scene in plain MuJoCo, stepped tick by tick (300 Hz) from Python.

Shaped like the hardware: each arm takes a joint command and reports its joint estimates
and its tip tracker; the board has its own tracker. Every tick runs the soft arms' joint
PI and pressure lag (:func:`jaxsoft.sim.plant.joint_tick`, the code the MJX batch scans),
sets the rigid arms' position servos, and advances ``physics_substeps`` physics steps,
each split (``mj_step1`` / ``mj_step2``) so the grippers' coupling acts on the current
kinematics (:func:`jaxsoft.sim.scene.coupling_wrench`).

A valve fault (:class:`Fault`) cuts a soft arm's controller at a given time: ``limp``
vents the bladders (the joints keep ``limp_fraction`` of their stiffness, about the
angles they stood at), ``stuck`` holds the pressures at a wrong equilibrium
(``offset_deg`` from where they were). Nothing tells the controllers; the carry runner
must notice from what it measures.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.errors import ConfigError
from jaxsoft.sim.plant import joint_tick, plant_init
from jaxsoft.sim.scene import (TRUTH_FIELDS, CarryScene, SceneTruth, applied_forces, best_fit_object,
                               coupling_wrench, internal_force, scene_model, tracker_sample, truth_fields)

FAULT_KINDS = ("limp", "stuck")


@dataclass(frozen=True)
class Fault:
    """A valve fault on a soft arm from ``t_s`` [s of simulated time] on.

    kind: "limp" (bladders vented: stiffness down to ``limp_fraction``) or "stuck"
    (pressures held at an equilibrium ``offset_deg`` from the one at the fault, every joint).
    """

    arm: str
    t_s: float
    kind: str = "limp"
    limp_fraction: float = 0.03
    offset_deg: float = 10.0

    def __post_init__(self):
        if self.kind not in FAULT_KINDS:
            raise ConfigError("fault", "kind", f"expected one of {', '.join(FAULT_KINDS)}, got {self.kind!r}")
        if not np.isfinite(self.t_s) or self.t_s < 0:
            raise ConfigError("fault", "t_s", f"expected a time >= 0 [s], got {self.t_s!r}")
        if not 0 <= self.limp_fraction <= 1:
            raise ConfigError("fault", "limp_fraction", f"expected a number in [0, 1], got {self.limp_fraction!r}")


def check_faults(scene: CarryScene, faults) -> None:
    """Each fault names a soft arm of the scene (ConfigError otherwise)."""
    for f in faults:
        arm = scene.arm(f.arm)
        if not arm.soft:
            raise ConfigError("fault", "arm", f"{f.arm!r} is a rigid arm; valve faults are on soft arms "
                              f"({', '.join(a.name for a in scene.arms if a.soft) or 'none here'})")


def sample_trackers(scene: CarryScene, bias, T_true, key):
    """Samples (A + 1, 4, 4) of the board and tip trackers from the true poses (A + 1, 4, 4)."""
    keys = jax.random.split(key, T_true.shape[0])
    return jax.vmap(lambda T, b, k: tracker_sample(scene.tracker, T, b, k))(T_true, bias, keys)


def arm_side(scene: CarryScene, plants, q_cmd, q_true, T_true, samples, bias, key, tick, sample, *, running):
    """One 300 Hz tick of everything on the arms' side of the commands (pure; the plain
    simulator jits it, the MJX rollout scans it).

    plants: per arm the soft arm's PlantState (None for rigid or faulted arms); q_cmd,
    q_true: per arm (n,); T_true: (A + 1, 4, 4) true board and tip poses; samples: (A + 1,
    4, 4) the trackers' held samples, replaced by new ones where ``sample`` () is true;
    running: per arm (static), whether a soft arm's joint controller runs.
    Returns (plants, ctrl per arm (n,) or None to hold the actuators, q_est per arm,
    tracker samples (A + 1, 4, 4)).
    """
    k = jax.random.fold_in(key, tick)
    k_track, k_joint = jax.random.split(k)
    samples = jnp.where(sample, sample_trackers(scene, bias, T_true, k_track), samples)
    out_plants, ctrl, q_est = [], [], []
    for i, a in enumerate(scene.arms):
        z = jax.random.normal(jax.random.fold_in(k_joint, i), q_true[i].shape, q_true[i].dtype)
        if a.soft and running[i]:
            ps = joint_tick(a.plant, plants[i], q_cmd[i], q_true[i], z)
            out_plants.append(ps)
            ctrl.append(ps.theta_p)
            q_est.append(ps.q_est)
            continue
        out_plants.append(plants[i])
        q_est.append(q_true[i] + np.deg2rad(a.plant.joint_noise_deg) * z)
        # A faulted soft arm's actuators hold what the fault left; a rigid arm's servo
        # follows the command within its limits.
        ctrl.append(None if a.soft else jnp.clip(q_cmd[i], a.robot.q_min, a.robot.q_max))
    return tuple(out_plants), tuple(ctrl), tuple(q_est), samples


_arm_side_jit = jax.jit(arm_side, static_argnums=0, static_argnames=("running",))
_sample_jit = jax.jit(sample_trackers, static_argnums=0)


def _pose(xpos, xmat) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.asarray(xmat).reshape(3, 3)
    T[:3, 3] = xpos
    return T


class CarrySim:
    """One trial of the carry scene (``truth`` from :func:`jaxsoft.sim.scene.draw_truth`).

    q0: joint angles per arm (name -> (n,)) at rest at the start; the board waits, parked
    at ``T_w_o_park`` (4, 4; default: where the tips would hold it), until :meth:`attach`.
    ``tick(q_cmd)`` advances one 300 Hz tick with each arm's joint command.
    """

    def __init__(self, scene: CarryScene, truth: SceneTruth, q0: dict, *, key, T_w_o_park=None,
                 faults: tuple = ()):
        import mujoco

        self.scene = scene
        self.model, self.layout = scene_model(scene)
        m, lay = self.model, self.layout
        nominal = {k: np.asarray(getattr(m, k)) for k in TRUTH_FIELDS}
        for k, v in truth_fields(scene, lay, truth, nominal).items():
            getattr(m, k)[:] = np.asarray(v, np.float64)
        self.data = mujoco.MjData(m)
        k_init, self.key = jax.random.split(key)
        self.truth = truth
        self.n_ticks = 0
        self.attached = False
        self.faults = {}
        for f in faults:
            self.add_fault(f)
        self._faulted = set()
        self._kp = {a.name: np.asarray(a.plant.stiffness, float) for a in scene.arms}
        q0 = {a.name: np.asarray(q0[a.name], float) for a in scene.arms}
        for i, a in enumerate(scene.arms):
            self.data.qpos[list(lay.qpos[i])] = q0[a.name]
            self.data.ctrl[list(lay.actuators[i])] = q0[a.name]
        mujoco.mj_forward(m, self.data)
        self._park = (np.asarray(best_fit_object(jnp.asarray(self.tips_true()), self._T_o_e())) if T_w_o_park is None
                      else np.asarray(T_w_o_park, float))
        self._set_board(self._park)
        mujoco.mj_forward(m, self.data)
        self.plants = {a.name: plant_init(jnp.asarray(q0[a.name], jnp.float32),
                                          jnp.asarray(self.tips_true()[i], jnp.float32))
                       for i, a in enumerate(scene.arms) if a.soft}
        self.q_est = {a.name: q0[a.name].copy() for a in scene.arms}
        self.samples = np.asarray(_sample_jit(scene, truth.bias, self._true_poses().astype(np.float32), k_init), float)
        self.peak_force = np.zeros(len(scene.arms))
        self.peak_torque = np.zeros(len(scene.arms))
        self.wrench = (np.zeros((len(scene.arms), 3)), np.zeros((len(scene.arms), 3)))
        self._compile()

    # ---------------------------------------------------------------- jitted pieces
    def _compile(self):
        scene, lay, m = self.scene, self.layout, self.model
        rootid = np.asarray(m.body_rootid)
        nbody = int(m.nbody)

        def coupling(site_xpos, site_xmat, cvel, subtree_com, xipos, attached):
            w = coupling_wrench(scene.coupling, lay, rootid, site_xpos, site_xmat, cvel, subtree_com, float(attached))
            return applied_forces(lay, w, site_xpos, xipos, nbody), w.force, w.torque

        self._coupling = coupling
        self._arm_side = partial(_arm_side_jit, scene)
        # Compile now: a compile inside the first ticks would stall a stream.
        running = tuple(a.soft for a in scene.arms)
        plants = tuple(self.plants.get(a.name) for a in scene.arms)
        q = tuple(self.q_true(i).astype(np.float32) for i in range(len(scene.arms)))
        T = self._true_poses().astype(np.float32)
        jax.block_until_ready(self._arm_side(plants, q, q, T, T, self.truth.bias, self.key, 0, True, running=running))

    # ---------------------------------------------------------------- state access
    @property
    def time(self) -> float:
        return self.n_ticks / 300.0

    def _T_o_e(self):
        return jnp.asarray(np.stack([a.T_o_e for a in self.scene.arms]), jnp.float32)

    def q_true(self, i: int) -> np.ndarray:
        return self.data.qpos[list(self.layout.qpos[i])].copy()

    def tips_true(self) -> np.ndarray:
        """(A, 4, 4) true tip poses in the world."""
        d = self.data
        return np.stack([_pose(d.site_xpos[s], d.site_xmat[s]) for s in self.layout.tip_site])

    def board_true(self) -> np.ndarray:
        """(4, 4) true board pose in the world."""
        s = self.layout.board_site
        return _pose(self.data.site_xpos[s], self.data.site_xmat[s])

    def _true_poses(self) -> np.ndarray:
        return np.concatenate([self.board_true()[None], self.tips_true()])

    @property
    def board_sample(self) -> np.ndarray:
        """(4, 4) latest board tracker sample (world frame)."""
        return self.samples[0]

    def tip_sample(self, i: int) -> np.ndarray:
        """(4, 4) latest tip tracker sample of arm i (world frame)."""
        return self.samples[1 + i]

    # ---------------------------------------------------------------- events
    def add_fault(self, fault: Fault) -> None:
        check_faults(self.scene, (fault,))
        self.faults[fault.arm] = fault

    def _set_board(self, T) -> None:
        from jaxsoft.sim.scene import _quat

        a = self.layout.board_qpos
        self.data.qpos[a:a + 3] = T[:3, 3]
        self.data.qpos[a + 3:a + 7] = _quat(T[:3, :3])
        d = self.layout.board_dof
        self.data.qvel[d:d + 6] = 0.0

    def attach(self, T_w_o=None) -> np.ndarray:
        """Connect the board to every gripper (thesis Sec. 5.3, step 4): placed at ``T_w_o``,
        default where the tips best hold it (the remaining mismatch preloads the springs).
        Returns the board pose."""
        import mujoco

        T = np.asarray(best_fit_object(jnp.asarray(self.tips_true(), jnp.float32), self._T_o_e()), float) \
            if T_w_o is None else np.asarray(T_w_o, float)
        self._set_board(T)
        mujoco.mj_forward(self.model, self.data)
        self.attached = True
        return T

    def _apply_faults(self) -> None:
        for i, a in enumerate(self.scene.arms):
            f = self.faults.get(a.name)
            if f is None or a.name in self._faulted or self.time < f.t_s:
                continue
            acts = list(self.layout.actuators[i])
            if f.kind == "limp":
                kp = self._kp[a.name] * f.limp_fraction
                self.model.actuator_gainprm[acts, 0] = kp
                self.model.actuator_biasprm[acts, 1] = -kp
                self.data.ctrl[acts] = self.q_true(i)
            else:
                self.data.ctrl[acts] = self.data.ctrl[acts] + np.deg2rad(f.offset_deg)
            self._faulted.add(a.name)

    def faulted(self, name: str) -> bool:
        return name in self._faulted

    # ---------------------------------------------------------------- stepping
    def tick(self, q_cmd: dict) -> None:
        """One 300 Hz tick: trackers sampled (at their rate), joint controllers run, physics
        advanced ``physics_substeps`` steps."""
        import mujoco

        scene, lay, m, d = self.scene, self.layout, self.model, self.data
        self._apply_faults()
        running = tuple(a.soft and a.name not in self._faulted for a in scene.arms)
        sample = self.n_ticks % scene.tracker.every == 0
        # NumPy in, one transfer out: each eager conversion costs more than the arms' math.
        q_true = tuple(self.q_true(i).astype(np.float32) for i in range(len(scene.arms)))
        plants = tuple(self.plants.get(a.name) if r else None for a, r in zip(scene.arms, running))
        cmds = tuple(np.asarray(q_cmd[a.name], np.float32) for a in scene.arms)
        T_true = self._true_poses().astype(np.float32)
        plants, ctrl, q_est, samples = self._arm_side(plants, cmds, q_true, T_true, self.samples.astype(np.float32),
                                                      self.truth.bias, self.key, self.n_ticks, sample,
                                                      running=running)
        ctrl, q_est, samples = jax.device_get((ctrl, q_est, samples))
        self.samples = np.asarray(samples, float)
        for i, a in enumerate(scene.arms):
            if running[i]:
                self.plants[a.name] = plants[i]
            if ctrl[i] is not None:
                d.ctrl[list(lay.actuators[i])] = ctrl[i]
            self.q_est[a.name] = np.asarray(q_est[i], float)
        for _ in range(int(scene.physics_substeps)):
            if not self.attached:  # the board waits where it is parked
                self._set_board(self._park)
            mujoco.mj_step1(m, d)
            xfrc, f, t = self._coupling(d.site_xpos, d.site_xmat, d.cvel, d.subtree_com, d.xipos, self.attached)
            d.xfrc_applied[:] = xfrc
            mujoco.mj_step2(m, d)
            self.wrench = (f, t)
            self.peak_force = np.maximum(self.peak_force, np.linalg.norm(f, axis=-1))
            self.peak_torque = np.maximum(self.peak_torque, np.linalg.norm(t, axis=-1))
        self.n_ticks += 1

    @property
    def internal_force(self) -> float:
        from jaxsoft.sim.scene import Wrench

        return float(internal_force(Wrench(*self.wrench)))


__all__ = ["CarrySim", "FAULT_KINDS", "Fault", "arm_side", "check_faults", "sample_trackers"]
