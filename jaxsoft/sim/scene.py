"""The coordinated-carry scene (thesis Ch. 5) as one MuJoCo model: every arm at its base,
one rigid board held by all of them through compliant grippers, trackers on the board and
the tips, and what the controllers do not know (the scene's truth).

- A soft arm (Kaa) is the :mod:`jaxsoft.sim` arm: compliant joints about the bladders'
  equilibrium angles, the 300 Hz joint PI of :mod:`jaxsoft.sim.plant`, and a true geometry
  drawn around the nominal model (:mod:`jaxsoft.sim.error_model`).
- A rigid arm (Baxter) has stiff joint position control, as the SDK's position mode:
  a position servo of stiffness :attr:`RigidArmPlant.stiffness` with joint damping, motor
  armature, and gravity compensation of its own links (MuJoCo's ``gravcomp``).
- The board is a free body. Each gripper holds it through a six-axis spring-damper
  (:class:`Coupling`, a bushing between the tip frame and the board's handle frame
  ``T_o_e``): the board is not welded in the solver, so the internal force is exactly
  the spring's, and bounded by how far the arms disagree. :func:`coupling_wrench` is
  the one definition both simulators (plain MuJoCo, MJX) apply every physics step.
- Trackers (Vive-like, :class:`TrackerModel`): each sample is the true pose times a fixed
  per-trial calibration offset and fresh noise.
- The truth (:class:`SceneTruth`): each soft arm's geometry and every base's true pose
  (bases are placed by hand: a few mm and a fraction of a degree off the placement),
  and the trackers' offsets, all drawn from one ``jax.random`` key so a trial is a seed.

The MJCF is built from the nominal models (:func:`jaxsoft.sim.mjcf.robot_mjcf` per arm,
names prefixed ``ARM/``); :func:`truth_fields` gives the model fields that make it a
trial's true scene, for a plain ``MjModel`` or, batched, for MJX.
"""

from __future__ import annotations

import functools
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxsoft.errors import ConfigError
from jaxsoft.geometry import make_transform, matrix_to_quat, so3_exp, so3_log
from jaxsoft.robot.model import Robot
from jaxsoft.sim.error_model import ModelPerturbation, perturb_robot
from jaxsoft.sim.plant import CONTROL_RATE_HZ, SoftArmPlant
from jaxsoft.validate import number_fields


# ------------------------------------------------------------------------------ parts

@dataclass(frozen=True)
class RigidArmPlant:
    """Stiff joint position control of a rigid arm (Baxter's SDK position mode).

    stiffness (n,) [N m/rad]: the position servo's gain; damping (n,) [N m s/rad];
    armature (n,) [kg m^2]: reflected motor inertia. Gravity on the arm's own links is
    compensated (as Baxter's controller does); the board's weight is not.
    joint_noise_deg: sigma of the encoder readings.
    """

    stiffness: np.ndarray = field(repr=False)
    damping: np.ndarray = field(repr=False)
    armature: np.ndarray = field(repr=False)
    joint_noise_deg: float = 0.01

    # robot_mjcf reads the timestep from the plant; the scene sets its own.
    physics_dt: float = 1.0 / CONTROL_RATE_HZ


def default_rigid_plant(robot: Robot, sag_deg: float = 0.25, min_stiffness: float = 1500.0,
                        damping_ratio: float = 1.0, armature: float = 0.05) -> RigidArmPlant:
    """Stiffness so the stretched arm's own gravity moment would deflect each joint by
    ``sag_deg`` (it is compensated; what is left is the payload's), at least
    ``min_stiffness`` [N m/rad] (the wrist joints, whose own gravity moment is small, must
    still hold the board's); critical damping about the stretched arm's inertia plus the
    armature. ASSUMED values, chosen to make the arm stiff next to a soft arm."""
    from jaxsoft.sim.plant import default_plant

    soft = default_plant(robot, sag_deg=sag_deg, damping_ratio=damping_ratio)
    n = robot.n_joints
    # default_plant's damping is 2 zeta sqrt(k I): recover I and add the armature.
    inertia = (soft.damping / (2.0 * damping_ratio)) ** 2 / soft.stiffness
    arm = np.full(n, float(armature))
    stiffness = np.maximum(soft.stiffness, float(min_stiffness))
    damping = 2.0 * damping_ratio * np.sqrt(stiffness * (inertia + arm))
    return RigidArmPlant(stiffness=stiffness, damping=damping, armature=arm)


@dataclass(frozen=True)
class Coupling:
    """The grippers' compliance: a spring-damper between each tip frame and its board handle.

    k_pos [N/m], d_pos [N s/m] along each axis; k_rot [N m/rad], d_rot [N m s/rad] about
    each axis. Stiff next to a soft arm's tip (Kaa's is ~200 N/m), soft enough for an
    explicit step of the scene's physics rate.
    """

    k_pos: float = 5000.0
    d_pos: float = 60.0
    k_rot: float = 200.0
    d_rot: float = 1.5

    def __post_init__(self):
        number_fields(self, "coupling", ("k_pos", "d_pos", "k_rot", "d_rot"), lo=0)


@dataclass(frozen=True)
class TrackerModel:
    """Vive-like pose trackers on the board and on every tip.

    pos_noise_m, rot_noise_deg: RMS magnitude of each sample's 3-D noise; bias_pos_m,
    bias_rot_deg: RMS magnitude of each tracker's fixed calibration offset in a trial
    (the thesis calibrated Vive to MOCAP to 0.82 cm / 0.56 deg); rate_hz: samples per
    second (held in between; must divide 300 Hz).
    """

    pos_noise_m: float = 1e-3
    rot_noise_deg: float = 0.5
    bias_pos_m: float = 2e-3
    bias_rot_deg: float = 0.3
    rate_hz: float = 100.0

    def __post_init__(self):
        number_fields(self, "tracker", ("pos_noise_m", "rot_noise_deg", "bias_pos_m", "bias_rot_deg"), lo=0)
        ratio = CONTROL_RATE_HZ / self.rate_hz if self.rate_hz > 0 else 0.0
        if self.rate_hz <= 0 or abs(ratio - round(ratio)) > 1e-9:
            raise ConfigError("tracker", "rate_hz", f"must divide {CONTROL_RATE_HZ:g} Hz, got {self.rate_hz!r}")

    @property
    def every(self) -> int:
        """Control ticks (300 Hz) between samples."""
        return int(round(CONTROL_RATE_HZ / self.rate_hz))


@dataclass(frozen=True)
class Board:
    """The carried object: a uniform box (thesis: a 1 m rigid board), its long side along
    the object frame's y axis; the object frame is at its centre."""

    mass_kg: float = 1.0
    size_m: tuple = (0.3, 1.0, 0.02)

    def __post_init__(self):
        if not np.isfinite(self.mass_kg) or self.mass_kg <= 0:
            raise ConfigError("board", "mass_kg", f"expected a positive number, got {self.mass_kg!r}")
        if len(self.size_m) != 3 or not all(np.isfinite(s) and s > 0 for s in self.size_m):
            raise ConfigError("board", "size_m", f"expected 3 positive numbers, got {self.size_m!r}")

    @property
    def inertia(self) -> np.ndarray:
        """Principal moments (3,) of the box about its centre [kg m^2]."""
        a, b, c = self.size_m
        m = self.mass_kg / 12.0
        return np.array([m * (b * b + c * c), m * (a * a + c * c), m * (a * a + b * b)])


@dataclass(frozen=True)
class SceneErrors:
    """What the controllers do not know: each soft arm's geometry (``model_error``) and
    every base's placement by hand (RMS magnitude of the 3-D offset of its position and of
    its rotation vector)."""

    model_error: ModelPerturbation = ModelPerturbation()
    base_pos_m: float = 0.005
    base_rot_deg: float = 0.5

    def __post_init__(self):
        number_fields(self, "scene errors", ("base_pos_m", "base_rot_deg"), lo=0)


@dataclass(frozen=True)
class SceneArm:
    """One arm of the scene as the controllers know it: the nominal model, the placed base
    ``T_w_a`` (4, 4) and the grasp ``T_o_e`` (4, 4); ``plant`` says whether it is soft
    (:class:`~jaxsoft.sim.plant.SoftArmPlant`) or rigid (:class:`RigidArmPlant`)."""

    name: str
    robot: Robot
    T_w_a: np.ndarray
    T_o_e: np.ndarray
    plant: SoftArmPlant | RigidArmPlant

    @property
    def soft(self) -> bool:
        return isinstance(self.plant, SoftArmPlant)


@dataclass(frozen=True, eq=False)
class CarryScene:
    """Every arm, the board, the grippers' coupling, the trackers and the error model.

    physics_substeps: physics steps per 300 Hz control tick (the coupling and the rigid
    arm's servo are explicit springs: 3 substeps keep them well inside stability).
    Compared and hashed by content (:meth:`fingerprint`): it is the static argument of the
    jitted simulation steps, so every trial of one scene, and every equal scene, shares
    their compiles.
    """

    arms: tuple
    board: Board = Board()
    coupling: Coupling = Coupling()
    tracker: TrackerModel = TrackerModel()
    errors: SceneErrors = SceneErrors()
    physics_substeps: int = 3

    def __post_init__(self):
        names = [a.name for a in self.arms]
        if not names:
            raise ConfigError("scene", "arms", "a carry needs at least one arm")
        if len(set(names)) != len(names):
            raise ConfigError("scene", "arms", f"arm names must differ, got {names}")
        for a in self.arms:
            if "/" in a.name:
                raise ConfigError("scene", "arms", f"arm name {a.name!r} may not contain '/'")
        if int(self.physics_substeps) < 1:
            raise ConfigError("scene", "physics_substeps", f"expected an integer >= 1, got {self.physics_substeps!r}")
        object.__setattr__(self, "_fingerprint", _scene_fingerprint(self))

    def fingerprint(self) -> str:
        """A hash of everything in the scene (arms' models, bases, grasps, plants, board,
        coupling, trackers, errors, physics rate)."""
        return self._fingerprint

    def __hash__(self) -> int:
        return hash(self._fingerprint)

    def __eq__(self, other) -> bool:
        return isinstance(other, CarryScene) and other._fingerprint == self._fingerprint

    @property
    def physics_dt(self) -> float:
        return 1.0 / (CONTROL_RATE_HZ * int(self.physics_substeps))

    def arm(self, name: str) -> SceneArm:
        for a in self.arms:
            if a.name == name:
                return a
        raise ConfigError("scene", "arm", f"no arm {name!r}: the scene has {', '.join(a.name for a in self.arms)}")


def _scene_fingerprint(scene: CarryScene) -> str:
    import dataclasses
    import hashlib

    h = hashlib.sha256()

    def add(v):
        if isinstance(v, np.ndarray) or isinstance(v, jax.Array):
            h.update(np.ascontiguousarray(np.asarray(v, np.float64)).tobytes())
        elif dataclasses.is_dataclass(v) and not isinstance(v, type):
            h.update(type(v).__name__.encode())
            for f in dataclasses.fields(v):
                add(getattr(v, f.name))
        else:
            h.update(repr(v).encode())

    for a in scene.arms:
        h.update(a.name.encode() + a.robot.fingerprint().encode())
        add(a.T_w_a)
        add(a.T_o_e)
        add(a.plant)
    for part in (scene.board, scene.coupling, scene.tracker, scene.errors, scene.physics_substeps):
        add(part)
    return h.hexdigest()[:16]


# ------------------------------------------------------------------------------ truth

class SceneTruth(NamedTuple):
    """One trial's true scene (a pytree; a batch of trials adds a leading axis to every leaf).

    robots: tuple of each arm's true Robot (rigid arms: the nominal one);
    T_w_a: (A, 4, 4) true bases; bias: (A + 1, 4, 4) tracker offsets, board first, then
    each tip (a sample is ``bias @ T_true`` plus noise).
    """

    robots: tuple
    T_w_a: jax.Array
    bias: jax.Array


def _offset(key, pos_rms, rot_rms_rad, dtype):
    """A random rigid offset with the given RMS magnitudes of translation and rotation."""
    k_p, k_r = jax.random.split(key)
    s = 1.0 / np.sqrt(3.0)
    dp = pos_rms * s * jax.random.normal(k_p, (3,), dtype)
    dr = rot_rms_rad * s * jax.random.normal(k_r, (3,), dtype)
    return make_transform(so3_exp(dr), dp)


@functools.partial(jax.jit, static_argnums=0)
def draw_truth(scene: CarryScene, key) -> SceneTruth:
    """A trial's truth from one key (jitted; ``jax.vmap`` over keys for a batch)."""
    dtype = jnp.float32
    A = len(scene.arms)
    k_arm, k_base, k_bias = jax.random.split(key, 3)
    robots = []
    for i, a in enumerate(scene.arms):
        nominal = a.robot.astype(dtype)
        robots.append(perturb_robot(nominal, scene.errors.model_error, jax.random.fold_in(k_arm, i))
                      if a.soft else nominal)
    e = scene.errors
    T_w_a = jnp.stack([
        jnp.asarray(a.T_w_a, dtype) @ _offset(jax.random.fold_in(k_base, i), e.base_pos_m,
                                              np.deg2rad(e.base_rot_deg), dtype)
        for i, a in enumerate(scene.arms)])
    tr = scene.tracker
    bias = jnp.stack([_offset(jax.random.fold_in(k_bias, j), tr.bias_pos_m, np.deg2rad(tr.bias_rot_deg), dtype)
                      for j in range(A + 1)])
    return SceneTruth(tuple(robots), T_w_a, bias)


def nominal_truth(scene: CarryScene) -> SceneTruth:
    """The scene exactly as the controllers know it (no model, base or tracker error)."""
    dtype = jnp.float32
    eye = jnp.eye(4, dtype=dtype)
    return SceneTruth(tuple(a.robot.astype(dtype) for a in scene.arms),
                      jnp.stack([jnp.asarray(a.T_w_a, dtype) for a in scene.arms]),
                      jnp.stack([eye] * (len(scene.arms) + 1)))


# ------------------------------------------------------------------------------ MJCF

class SceneLayout(NamedTuple):
    """Indices of the scene's parts in the compiled model (static ints / tuples).

    Per arm (tuples over arms): base body, link bodies, joints, qpos/dof addresses,
    actuators, the tip site, the body the tip is on, the board handle site. The board:
    body, its free joint's qpos (7) and dof (6) addresses, its centre site.
    """

    base_body: tuple
    link_bodies: tuple
    joints: tuple
    qpos: tuple
    dof: tuple
    actuators: tuple
    tip_site: tuple
    tip_body: tuple
    handle_site: tuple
    board_body: int
    board_qpos: int
    board_dof: int
    board_site: int


def _f(v) -> str:
    return " ".join(f"{float(x):.12g}" for x in np.ravel(v))


def _quat(R) -> np.ndarray:
    """(w, x, y, z) of a rotation matrix, float64 (MuJoCo's order)."""
    from jaxsoft.geometry_np import matrix_to_quat as quat_np

    return quat_np(R)


def _arm_elements(arm: SceneArm):
    """The arm's body tree and actuators from :func:`robot_mjcf`, names prefixed ``ARM/``."""
    from jaxsoft.sim.mjcf import robot_mjcf

    root = ET.fromstring(robot_mjcf(arm.robot, arm.plant))
    body = root.find("worldbody/body")
    prefix = arm.name + "/"
    for el in body.iter():
        if "name" in el.attrib:
            el.set("name", prefix + el.get("name"))
        if not arm.soft:
            if el.tag == "body":
                el.set("gravcomp", "1")
            elif el.tag == "joint":
                i = list(arm.robot.joint_names).index(el.get("name")[len(prefix):])
                el.set("armature", f"{float(arm.plant.armature[i]):.12g}")
    actuators = root.findall("actuator/position")
    for act in actuators:
        act.set("name", prefix + act.get("name"))
        act.set("joint", prefix + act.get("joint"))
    return body, actuators


def scene_mjcf(scene: CarryScene) -> str:
    """MJCF text of the scene with nominal geometry; the board starts at the origin."""
    from jaxsoft.kinematics import GRAVITY

    lines = [
        '<mujoco model="carry">',
        '  <compiler angle="radian" autolimits="true"/>',
        f'  <option timestep="{scene.physics_dt:.12g}" gravity="0 0 {-GRAVITY}" integrator="implicitfast">',
        '    <flag contact="disable"/>',
        "  </option>",
        "  <worldbody/>",
        "  <actuator/>",
        "</mujoco>",
    ]
    root = ET.fromstring("\n".join(lines))
    world, actuator = root.find("worldbody"), root.find("actuator")
    for a in scene.arms:
        T = np.asarray(a.T_w_a, float)
        base = ET.SubElement(world, "body", name=f"{a.name}/base", pos=_f(T[:3, 3]), quat=_f(_quat(T[:3, :3])))
        body, acts = _arm_elements(a)
        base.append(body)
        actuator.extend(acts)
    b = scene.board
    board = ET.SubElement(world, "body", name="board", pos="0 0 0")
    ET.SubElement(board, "freejoint", name="board")
    ET.SubElement(board, "inertial", pos="0 0 0", mass=f"{b.mass_kg:.12g}", diaginertia=_f(b.inertia))
    ET.SubElement(board, "site", name="board", pos="0 0 0")
    for a in scene.arms:
        T = np.asarray(a.T_o_e, float)
        ET.SubElement(board, "site", name=f"board/{a.name}", pos=_f(T[:3, 3]), quat=_f(_quat(T[:3, :3])))
    return ET.tostring(root, encoding="unicode") + "\n"


def scene_model(scene: CarryScene):
    """(compiled ``mujoco.MjModel``, :class:`SceneLayout`) of the scene."""
    import mujoco

    m = mujoco.MjModel.from_xml_string(scene_mjcf(scene))

    def body(name):
        return int(m.body(name).id)

    def site(name):
        return int(m.site(name).id)

    fields = {k: [] for k in SceneLayout._fields if not k.startswith("board")}
    for a in scene.arms:
        p = a.name + "/"
        n = a.robot.n_joints
        joints = tuple(int(m.joint(p + j).id) for j in a.robot.joint_names)
        fields["base_body"].append(body(p + "base"))
        fields["link_bodies"].append(tuple(body(f"{p}link{i}") for i in range(n)))
        fields["joints"].append(joints)
        fields["qpos"].append(tuple(int(m.jnt_qposadr[j]) for j in joints))
        fields["dof"].append(tuple(int(m.jnt_dofadr[j]) for j in joints))
        fields["actuators"].append(tuple(int(m.actuator(f"{p}bladder{i}").id) for i in range(n)))
        fields["tip_site"].append(site(p + "tip"))
        fields["tip_body"].append(int(m.site_bodyid[site(p + "tip")]))
        fields["handle_site"].append(site(f"board/{a.name}"))
    fj = int(m.joint("board").id)
    layout = SceneLayout(**{k: tuple(v) for k, v in fields.items()}, board_body=body("board"),
                         board_qpos=int(m.jnt_qposadr[fj]), board_dof=int(m.jnt_dofadr[fj]),
                         board_site=site("board"))
    return m, layout


@functools.partial(jax.jit, static_argnums=(0, 1))
def truth_fields(scene: CarryScene, layout: SceneLayout, truth: SceneTruth, model_fields: dict) -> dict:
    """The model fields of a trial's true scene: ``body_pos`` (nbody, 3), ``body_quat``
    (nbody, 4), ``jnt_axis`` (njnt, 3), ``site_pos`` (nsite, 3), ``site_quat`` (nsite, 4).

    ``model_fields`` holds the nominal model's arrays of those names (jax or numpy); the
    result is jax arrays (jitted; vmap over a batch of truths for MJX).
    """
    from jaxsoft.sim.mjcf import geometry_fields

    out = {k: jnp.asarray(v, jnp.float32) for k, v in model_fields.items()}
    for i, a in enumerate(scene.arms):
        g = geometry_fields(truth.robots[i])
        links = np.asarray(layout.link_bodies[i])
        out["body_pos"] = out["body_pos"].at[links].set(g["body_pos"][1:])
        out["body_quat"] = out["body_quat"].at[links].set(g["body_quat"][1:])
        out["jnt_axis"] = out["jnt_axis"].at[np.asarray(layout.joints[i])].set(g["jnt_axis"])
        tip = layout.tip_site[i]
        out["site_pos"] = out["site_pos"].at[tip].set(g["site_pos"][0])
        out["site_quat"] = out["site_quat"].at[tip].set(g["site_quat"][0])
        base = layout.base_body[i]
        out["body_pos"] = out["body_pos"].at[base].set(truth.T_w_a[i, :3, 3])
        out["body_quat"] = out["body_quat"].at[base].set(matrix_to_quat(truth.T_w_a[i, :3, :3]))
    return out


TRUTH_FIELDS = ("body_pos", "body_quat", "jnt_axis", "site_pos", "site_quat")


# ------------------------------------------------------------------------------ physics pieces

class Wrench(NamedTuple):
    """The coupling's wrench on the board at each handle, world frame: force (A, 3) [N],
    torque (A, 3) [N m]. The arm's tip feels the opposite."""

    force: jax.Array
    torque: jax.Array


def _xp(x):
    """The array module of ``x``: JAX (jit, MJX) or NumPy (the plain simulator, where a JAX
    dispatch, or NumPy's general cross product and log, per physics step would cost more
    than the physics). The coupling below is written once for both."""
    return jnp if isinstance(x, jax.Array) else np


def _vec(xp, items):
    return np.array(items) if xp is np else jnp.stack(items)


def _cross(xp, a, b):
    return _vec(xp, [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _rotvec(xp, R):
    """Rotation vector of ``R`` (3, 3), for the coupling's deflections (far below pi, where
    this atan2 form is well conditioned; exact at 0)."""
    w = 0.5 * _vec(xp, [R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    s = xp.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    angle = xp.arctan2(s, 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0))
    scale = xp.where(s > 1e-9, angle / xp.where(s > 1e-9, s, 1.0), 1.0)
    return scale * w


def point_velocity(cvel, subtree_com, rootid, body, p):
    """Linear and angular velocity (world frame) of point ``p`` (3,) fixed to ``body``.

    MuJoCo's ``cvel[b]`` is (angular, linear) with the linear part at the subtree centre
    of mass of b's root body.
    """
    xp = _xp(cvel)
    w = cvel[body, :3]
    v = cvel[body, 3:] + _cross(xp, w, p - subtree_com[rootid[body]])
    return v, w


def coupling_wrench(coupling: Coupling, layout: SceneLayout, rootid, site_xpos, site_xmat, cvel, subtree_com,
                    attached) -> Wrench:
    """The grippers' spring-dampers (one per arm) from the current kinematics (NumPy or JAX).

    The force on the board at handle h from tip e: ``k_pos (p_e - p_h) + d_pos (v_e - v_h)``;
    the torque: ``k_rot log(R_e R_h^T) + d_rot (w_e - w_h)`` (world frame). ``attached``
    () is 0 before the board is attached (no force) and 1 after.
    """
    xp = _xp(site_xpos)
    forces, torques = [], []
    R = site_xmat.reshape(-1, 3, 3)
    for i in range(len(layout.tip_site)):
        e, h = layout.tip_site[i], layout.handle_site[i]
        p_e, p_h = site_xpos[e], site_xpos[h]
        v_e, w_e = point_velocity(cvel, subtree_com, rootid, layout.tip_body[i], p_e)
        v_h, w_h = point_velocity(cvel, subtree_com, rootid, layout.board_body, p_h)
        r = _rotvec(xp, R[e] @ R[h].T)
        forces.append(coupling.k_pos * (p_e - p_h) + coupling.d_pos * (v_e - v_h))
        torques.append(coupling.k_rot * r + coupling.d_rot * (w_e - w_h))
    a = xp.asarray(attached, site_xpos.dtype)
    return Wrench(a * xp.stack(forces), a * xp.stack(torques))


def applied_forces(layout: SceneLayout, wrench: Wrench, site_xpos, xipos, nbody: int):
    """``xfrc_applied`` (nbody, 6) of the coupling: each force at its handle on the board and,
    opposite, at its tip on the arm's last body (MuJoCo applies xfrc at a body's centre of
    mass, so each force's moment about it is added). NumPy or JAX."""
    xp = _xp(site_xpos)
    rows, bodies = [], []
    for i in range(len(layout.tip_site)):
        f, t = wrench.force[i], wrench.torque[i]
        p_h, p_e = site_xpos[layout.handle_site[i]], site_xpos[layout.tip_site[i]]
        b, e = layout.board_body, layout.tip_body[i]
        rows += [xp.concatenate([f, t + _cross(xp, p_h - xipos[b], f)]),
                 xp.concatenate([-f, -t - _cross(xp, p_e - xipos[e], f)])]
        bodies += [b, e]
    # One-hot sum instead of scatter: the same code on NumPy and JAX, bodies may repeat.
    onehot = (np.arange(nbody)[:, None] == np.asarray(bodies)[None]).astype(np.float32)
    return xp.asarray(onehot, site_xpos.dtype) @ xp.stack(rows)


def internal_force(wrench: Wrench):
    """Magnitude of the squeeze between two grippers [N]: half the difference of their
    forces on the board (the part that does not carry or accelerate it). One arm: 0."""
    xp = _xp(wrench.force)
    if wrench.force.shape[0] < 2:
        return xp.zeros((), wrench.force.dtype)
    return 0.5 * xp.linalg.norm(wrench.force[0] - wrench.force[1])


def tracker_sample(tracker: TrackerModel, T_true, bias, key):
    """A tracker's sample of ``T_true`` (4, 4): its calibration offset ``bias`` (4, 4), then noise."""
    from jaxsoft.sim.plant import noisy_pose

    return noisy_pose(bias @ T_true, key, tracker.pos_noise_m, tracker.rot_noise_deg)


@jax.jit  # called eagerly by the simulator: op by op it compiled ~40 small programs (8 s on 2 cores)
def best_fit_object(T_w_e, T_o_e):
    """The object pose that best fits the tips: (A, 4, 4) x2 -> (4, 4), the mean of the
    positions and the rotation of the mean rotation vector (relative to the first) of
    ``T_w_e[i] inv(T_o_e[i])``. Where an operator would attach the board. Jitted."""
    from jaxsoft.geometry import se3_inverse

    T = T_w_e @ se3_inverse(T_o_e)
    R0 = T[0, :3, :3]
    r = jnp.mean(so3_log(jnp.swapaxes(R0, -1, -2)[None] @ T[:, :3, :3]), axis=0)
    return make_transform(R0 @ so3_exp(r), jnp.mean(T[:, :3, 3], axis=0))


__all__ = ["Board", "CarryScene", "Coupling", "RigidArmPlant", "SceneArm", "SceneErrors", "SceneLayout",
           "SceneTruth", "TRUTH_FIELDS", "TrackerModel", "Wrench", "applied_forces", "best_fit_object",
           "coupling_wrench", "default_rigid_plant", "draw_truth", "internal_force", "nominal_truth",
           "point_velocity", "scene_mjcf", "scene_model", "tracker_sample", "truth_fields"]
