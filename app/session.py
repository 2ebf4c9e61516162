"""The planner's state, without any GUI: the task being edited, the design shown, the
result and the planned joint paths, and every operation the GUI offers on them.

The task is edited in its config form (the dict that a task TOML parses to), and every
edit is validated by the library itself: the edited dict goes through
:func:`jaxsoft.task_from_dict`, exactly as a config file would, so a bad
edit raises the same :class:`jaxsoft.errors.ConfigError` that ``jaxsoft place`` would
print, and the session keeps its previous task. Nothing here talks to viser, so the
whole model is tested without a browser.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import threading
from pathlib import Path

import numpy as np

from jaxsoft.errors import Cancelled, ConfigError, JaxsoftError

EDIT_SOURCE = "planner"  # the "file" named in the messages of edits made in the GUI
BASE_KEYS = ("x", "y", "z", "a_deg", "b_deg", "c_deg")  # config keys, in design-vector order
SNAP = 1e-6  # a dragged variable within this of its old value (m or deg) keeps the old value


def shipped_configs() -> dict[str, Path]:
    """{name: path} of the task configs shipped with jaxsoft."""
    from jaxsoft.shipped import shipped_configs as shipped

    return shipped()


def resolve_config(name_or_path: str) -> Path:
    """A config file from a path or the name of a shipped config."""
    from jaxsoft.shipped import config_path

    return config_path(name_or_path)


def initial_design(task) -> np.ndarray:
    """(A, 6) base variables of the design shown before any optimisation: fixed values and
    the middle of each free variable's bounds (SI: m, rad)."""
    return np.array([[0.5 * (v.lower + v.upper) for v in arm.base] for arm in task.arms], float)


def base_pose(base_vars) -> np.ndarray:
    """T_w_a (..., 4, 4) from base variables (..., 6): x, y, z [m], XZX a, b, c [rad]."""
    from jaxsoft.geometry_np import pose_xyz_euler

    v = np.asarray(base_vars, float)
    return pose_xyz_euler(v[..., :3], v[..., 3:])


def pose_entry(T) -> dict:
    """A pose in config form: {xyz [m], euler_xzx_deg}."""
    from jaxsoft.geometry_np import matrix_to_euler_xzx

    T = np.asarray(T, float)
    return {"xyz": [float(x) for x in T[:3, 3]],
            "euler_xzx_deg": [float(math.degrees(a)) for a in matrix_to_euler_xzx(T[:3, :3])]}


def first_joint_offset(robot) -> float:
    """Distance from the base origin to the first joint [m]."""
    return float(np.linalg.norm(np.asarray(robot.T_prev_joint)[0, :3, 3]))


def unreachable_grasps(task) -> list[str]:
    """Arms whose tip target is out of reach from every base the bounds allow.

    For each arm, the tip must reach ``p_w_e[k] = T_w_o[k] T_o_e`` at every object pose;
    from a base at position b it reaches at most ``|first joint offset| + reach`` from b
    (``Robot.reach`` bounds the tip's distance from the first joint). If the box of allowed
    base positions is farther than that from some target, no design reaches it. A necessary
    condition only: it never refuses a task that some base can reach.
    Returns one line per arm that fails.
    """
    bad = []
    for arm in task.arms:
        robot = arm.load_robot()
        limit = first_joint_offset(robot) + robot.reach
        lo = np.array([arm.base[i].lower for i in range(3)])
        hi = np.array([arm.base[i].upper for i in range(3)])
        p = np.einsum("kij,j->ki", task.object_poses, arm.T_o_e[:, 3])[:, :3]
        gap = np.linalg.norm(p - np.clip(p, lo, hi), axis=-1)  # distance to the box of base positions
        k = int(np.argmax(gap))
        if gap[k] > limit:
            bad.append(f"arm {arm.name!r}: its grasp puts the tip {gap[k]:.2f} m from the nearest allowed base "
                       f"position at object pose {k}, beyond its reach of {limit:.2f} m: move the grasp or widen "
                       "the base bounds")
    return bad


class PlannerSession:
    """One planner's state. Thread-safe: the GUI's callbacks and the worker thread call it.

    Attributes (read them under ``lock`` or through the accessors):
        config: the task in config form (dict), what edits change and ``save_config`` writes.
        task: the validated :class:`~jaxsoft.placement.task.PlacementTask` of ``config``.
        design: (A, 6) base variables shown (SI units).
        result: the last :class:`~jaxsoft.placement.result.PlacementResult` of this task, or None.
        tracks: {arm name: ArmTracking} joint paths planned at ``design``, or None.
    """

    def __init__(self, path=None):
        self.lock = threading.RLock()
        self.config = None
        self.task = None
        self.design = None
        self.result = None
        self.tracks = None
        self.perturbation = None
        self.path = None
        if path is not None:
            self.load(path)

    # ------------------------------------------------------------------ loading

    def load(self, name_or_path) -> None:
        """Load a task config (a path or a shipped config's name)."""
        from jaxsoft import load_task

        path = resolve_config(str(name_or_path))
        task = load_task(path)
        self._check_reach(task)
        with self.lock:
            self.path = path
            self.config = config_of(task)
            self.task = task
            self.design = initial_design(task)
            self.result = self.tracks = self.perturbation = None

    def _check_reach(self, task):
        bad = unreachable_grasps(task)
        if bad:
            raise ConfigError(task.source or EDIT_SOURCE, "arms[*].grasp", "; ".join(bad))

    # ------------------------------------------------------------------ editing

    def edit(self, change) -> None:
        """Apply ``change(config)`` (a function that mutates a copy of the config dict) and
        validate the result as a task config; on any error the session is unchanged and the
        library's :class:`ConfigError` propagates."""
        from jaxsoft import task_from_dict

        with self.lock:
            cfg = copy.deepcopy(self.config)
            change(cfg)
            task = task_from_dict(cfg, source=EDIT_SOURCE, default_name=self.task.name)
            self._check_reach(task)
            old = self.task
            self.config, self.task = cfg, task
            self.design = _keep_design(self.design, old, task)
            self.result = self.tracks = self.perturbation = None

    def set_mass(self, kg: float) -> None:
        self.edit(lambda c: c.__setitem__("object_mass_kg", float(kg)))

    def set_setting(self, name: str, value) -> None:
        """An optimizer setting (population, generations, perturb_m, perturb_deg,
        mutation_prob) or the seed."""
        def change(c):
            if name == "seed":
                c["seed"] = value
            else:
                c.setdefault("optimizer", {})[name] = value

        self.edit(change)

    def set_base_variable(self, arm: int, var: int, free: bool, lower: float, upper: float | None = None) -> None:
        """Base variable ``var`` (0..5: x, y, z [m], a, b, c [deg]) of arm ``arm``: free in
        [lower, upper] or fixed at ``lower``."""
        key = BASE_KEYS[var]

        def change(c):
            c["arms"][arm]["base"][key] = [float(lower), float(upper)] if free else float(lower)

        self.edit(change)

    def move_base(self, arm: int, T_w_a) -> None:
        """A base dragged to ``T_w_a``: fixed variables take the new value, free ones keep
        their width and are centred on it; the design shows the new pose."""
        T = np.asarray(T_w_a, float)
        new = np.concatenate([T[:3, 3], xzx_near(T[:3, :3], self.design[arm, 3:])])

        def change(c):
            base = c["arms"][arm]["base"]
            for i, key in enumerate(BASE_KEYS):
                v = math.degrees(new[i]) if i >= 3 else float(new[i])
                old = base.get(key, 0.0)
                if isinstance(old, list):
                    half = 0.5 * (float(old[1]) - float(old[0]))
                    if i >= 3 and half >= 180.0 - 1e-9:
                        continue  # a full turn stays a full turn
                    if abs(v - 0.5 * (old[0] + old[1])) > SNAP:
                        base[key] = [v - half, v + half]
                elif abs(v - float(old)) > SNAP:
                    base[key] = v

        self.edit(change)
        with self.lock:
            lo = np.array([[b.lower for b in a.base] for a in self.task.arms])
            hi = np.array([[b.upper for b in a.base] for a in self.task.arms])
            self.design[arm] = np.clip(new, lo[arm], hi[arm])

    def set_grasp(self, arm: int, T_o_e) -> None:
        """Arm ``arm``'s grasp (end effector in the object frame)."""
        self.edit(lambda c: c["arms"][arm].__setitem__("grasp", pose_entry(T_o_e)))

    def set_path_end(self, which: str, T_w_o) -> None:
        """The start or end pose of a path task, or the centre of a grid task."""
        def change(c):
            kind = c["poses"].get("kind")
            if kind == "path" and which in ("start", "end"):
                c["poses"][which] = pose_entry(T_w_o)
            elif kind == "grid" and which == "center":
                c["poses"]["center"] = pose_entry(T_w_o)
            else:
                raise ConfigError(EDIT_SOURCE, f"poses.{which}", f"a {kind!r} task has no {which} pose to move")

        self.edit(change)

    def set_design(self, base_vars) -> None:
        """Show another design (A, 6), e.g. a loaded result; clears planned paths."""
        with self.lock:
            self.design = np.asarray(base_vars, float).copy()
            self.tracks = self.perturbation = None

    # --------------------------------------------------------------- optimising

    def optimize(self, *, progress=None, cancel=None, ik_check: bool = True, cache_dir=None):
        """Run :func:`jaxsoft.place` on the current task (call from a worker thread).

        On success the design becomes the result's; if the task was edited meanwhile the
        result is dropped (it belongs to the old task) and None is returned.
        """
        import jaxsoft

        with self.lock:
            task = self.task
        kwargs = {"cache_dir": cache_dir, "progress": progress, "ik_check": ik_check}
        if cancel is not None and _accepts(jaxsoft.place, "cancel"):
            kwargs["cancel"] = cancel
        result = jaxsoft.place(task, **kwargs)
        if cancel is not None and cancel.is_set():  # asked to stop: the result is not taken
            raise Cancelled("optimize: cancelled")
        with self.lock:
            if self.task is not task:
                return None
            self.result = result
            self.design = np.asarray(result.base_vars, float).copy()
            self.tracks = self.perturbation = None
        return result

    def placement(self):
        """The design shown as a :class:`jaxsoft.verify.Placement` (what ``jaxsoft verify``
        checks): the result's own when the design is the result's."""
        from jaxsoft.verify import PlacedArm, Placement, placement_from_result

        with self.lock:
            task, design, result = self.task, self.design.copy(), self.result
        if result is not None and np.array_equal(design, result.base_vars):
            return placement_from_result(result)
        arms = tuple(PlacedArm(name=a.name, robot=a.robot, limits=a.limits, T_o_e=np.asarray(a.T_o_e, float),
                               T_w_a=base_pose(v), base_vars=v, free=tuple(b.name for b in a.base if b.free))
                     for a, v in zip(task.arms, design))
        return Placement(arms=arms, object_poses=np.asarray(task.object_poses, float), source=task.name,
                         perturb_m=task.settings.perturb_m, perturb_deg=task.settings.perturb_deg)

    def plan_paths(self, *, seed: int = 0, progress=None):
        """Plan every arm's joint path along the object poses from the design shown, as
        ``jaxsoft verify`` does (same planner, same key for the same seed). Returns
        {arm name: ArmTracking} (also kept as ``tracks``)."""
        import jax

        from jaxsoft.verify import verify_placement

        with self.lock:
            task, design = self.task, self.design.copy()
        report = verify_placement(self.placement(), key=jax.random.key(seed), progress=progress)
        tracks = {a.arm: a.tracking for a in report.arms}
        with self.lock:
            if self.task is task and np.array_equal(self.design, design):
                self.tracks = tracks
            return tracks

    def perturbation_study(self, n: int, *, seed: int = 0, progress=None):
        """The perturbation study of ``jaxsoft verify --perturb n`` for the design shown:
        a :class:`jaxsoft.verify.VerifyReport` with its ``perturbation``."""
        import jax

        from jaxsoft.verify import verify_placement

        with self.lock:
            task, design = self.task, self.design.copy()
        report = verify_placement(self.placement(), key=jax.random.key(seed), perturb=int(n), progress=progress)
        with self.lock:
            if self.task is task and np.array_equal(self.design, design):
                self.tracks = {a.arm: a.tracking for a in report.arms}
                self.perturbation = report
            return report

    # ------------------------------------------------------------ workspace tables

    def table_key(self, arm: int):
        """Arms with the same key share one workspace table."""
        from jaxsoft.placement import arm_table_key

        return arm_table_key(self.task.arms[arm])

    def workspace_cloud(self, arm: int, *, cache_dir=None, progress=None, cancel=None):
        """The point-cloud projection (:func:`app.workspace.workspace_cloud`) of arm
        ``arm``'s workspace table, from the cache or built (the table itself is dropped)."""
        from app.workspace import workspace_cloud
        from jaxsoft.placement import load_arm_tables

        with self.lock:
            task = self.task
        sub = dataclasses.replace(task, arms=(task.arms[arm],))
        tables, _ = load_arm_tables(sub, cache_dir=cache_dir, progress=progress)
        (table,) = tables.values()
        return workspace_cloud(table)

    # ------------------------------------------------------------------- saving

    def save_config(self, path) -> Path:
        """Write the edited task as a TOML config (loadable by ``jaxsoft place``)."""
        from jaxsoft import save_task

        with self.lock:
            task = self.task
        return Path(save_task(task, path))

    def save_result(self, out_dir) -> Path:
        """Write ``out_dir/result.json`` of the last optimisation (for ``jaxsoft verify``)."""
        from jaxsoft import write_result

        with self.lock:
            result = self.result
        if result is None:
            raise JaxsoftError("no result to save: optimize the task first")
        return Path(write_result(result, out_dir))

    # ---------------------------------------------------------------- read-outs

    def bases(self) -> np.ndarray:
        """T_w_a (A, 4, 4) of the design shown."""
        with self.lock:
            return base_pose(self.design)

    def joint_state(self, t: float) -> dict:
        """{arm name: q (n,)} at path parameter t in [0, K-1] (joint paths interpolated
        linearly between poses), or {} before any paths are planned."""
        with self.lock:
            tracks = self.tracks
        if not tracks:
            return {}
        out = {}
        for name, tr in tracks.items():
            q = np.asarray(tr.q, float)
            k0 = int(np.clip(math.floor(t), 0, len(q) - 1))
            k1 = min(k0 + 1, len(q) - 1)
            s = float(np.clip(t - k0, 0.0, 1.0))
            out[name] = (1 - s) * q[k0] + s * q[k1]
        return out


def config_of(task) -> dict:
    """The config dict of a task (what ``task_from_dict`` parses)."""
    from jaxsoft import task_to_dict

    return task_to_dict(task)


def _keep_design(design, old, new) -> np.ndarray:
    """The design after an edit: the same values clipped into the new bounds (fixed
    variables at their values); the initial design if the arms changed."""
    if design is None or old is None or len(old.arms) != len(new.arms):
        return initial_design(new)
    lo = np.array([[b.lower for b in a.base] for a in new.arms])
    hi = np.array([[b.upper for b in a.base] for a in new.arms])
    return np.clip(design, lo, hi)


def xzx_near(R, ref) -> np.ndarray:
    """The XZX Euler angles (3,) [rad] of rotation R closest to ``ref`` (3,).

    Every rotation has two XZX triples, (a, b, c) and (a + pi, -b, c + pi), each up to whole
    turns; a gizmo turning an upright base about z must come back as (0, b, 0), not as
    (pi, -b, pi), which would rewrite fixed variables.
    """
    from jaxsoft.geometry_np import matrix_to_euler_xzx

    ref = np.asarray(ref, float)
    e = matrix_to_euler_xzx(np.asarray(R, float))
    cands = [e, np.array([e[0] + np.pi, -e[1], e[2] + np.pi])]
    cands = [ref + (c - ref + np.pi) % (2 * np.pi) - np.pi for c in cands]
    return min(cands, key=lambda c: float(np.abs(c - ref).sum()))


def _accepts(fn, name: str) -> bool:
    import inspect

    try:
        return name in inspect.signature(fn).parameters
    except (TypeError, ValueError):
        return False


__all__ = ["PlannerSession", "base_pose", "initial_design", "resolve_config", "shipped_configs",
           "unreachable_grasps"]
