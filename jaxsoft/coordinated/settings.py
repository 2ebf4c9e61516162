"""Settings of a coordinated carry (thesis Sec. 5.3): timing, controllers, fault limits.

A carry config is a placement task config (``configs/board_traj1.toml``) with an optional
``[carry]`` table; every key is optional and may be overridden on the command line::

    [carry]
    duration_s = 30.0          # the object trajectory's duration (Table 5.1: 30 or 10 s)
    rate_hz = 20.0             # the runner's control period: targets, servo, fault checks
    time_law = "minjerk"       # "minjerk" (rest to rest, smooth) or "linear" (constant speed)
    move_s = 3.0               # move every arm from where it stands to the start (step 3)
    settle_s = 2.0             # servo at the start before the board is attached (step 4)
    attached_s = 2.0           # servo at the start with the board attached
    hold_s = 1.0               # hold the end pose before stopping
    plan_poses = 61            # object poses along the path the joint planner visits
    limit_margin_deg = 5.0     # soft arms: placed and planned this far inside their joint limits
    servo_law = "dls"          # the soft arms' servo law (jaxsoft.control.laws)
    seed = 0                   # planner restarts (and the simulation, where simulated)
    [carry.controllers]        # per arm name: "hybrid" (servo) or "joint" (open loop)
    kaa = "hybrid"
    baxter = "joint"
    [carry.limits]             # fault detection: any of these over its limit stops all arms
    object_pos_m = 0.15
    object_rot_deg = 15.0
    tip_pos_m = 0.2
    joint_deg = 20.0
    disagreement_pos_m = 0.05
    disagreement_rot_deg = 10.0
    internal_force_n = 80.0

Defaults: a soft arm runs the hybrid servo, a rigid arm its joint controller (as the
thesis ran Kaa and Baxter).

The limit margin: a soft arm's true geometry is not its model's, so a joint path planned
on the model right at a joint limit (the placement's optimum often is: it maximises
manipulability, not distance from the limits) leaves the servo no room to correct it.
Placing and planning a soft arm with its limits shrunk by ``limit_margin_deg`` keeps that
room; the servo and the arm still use the real limits.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

from jaxsoft.errors import ConfigError

TIME_LAWS = ("minjerk", "linear")


@dataclass(frozen=True)
class FaultLimits:
    """Limits of the runner's fault checks (each checked every control period once the
    board is attached; ``None`` turns a check off).

    object_pos_m, object_rot_deg: board tracker against the desired object pose;
    tip_pos_m: an arm's tip tracker against its Eq. 5.1 target (world frame);
    joint_deg: an arm's joint estimates against the command it executes;
    disagreement_pos_m, disagreement_rot_deg: an arm's tip tracker against the board
    tracker carried through the grasp (``T_w_o T_o_e``): the grasp slipped or a tracker
    is wrong; internal_force_n: the squeeze between the grippers, where force is sensed.
    """

    object_pos_m: float | None = 0.15
    object_rot_deg: float | None = 15.0
    tip_pos_m: float | None = 0.2
    joint_deg: float | None = 20.0
    disagreement_pos_m: float | None = 0.05
    disagreement_rot_deg: float | None = 10.0
    internal_force_n: float | None = 80.0

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)
                                  or v <= 0):
                raise ConfigError("carry.limits", f.name, f"expected a positive number (or none), got {v!r}")


@dataclass(frozen=True)
class CarrySettings:
    """Everything about a carry that is not the placement task (see the module docstring).

    controllers: ((arm name, controller name), ...) overrides of the defaults.
    """

    duration_s: float = 30.0
    rate_hz: float = 20.0
    time_law: str = "minjerk"
    move_s: float = 3.0
    settle_s: float = 2.0
    attached_s: float = 2.0
    hold_s: float = 1.0
    plan_poses: int = 61
    limit_margin_deg: float = 5.0
    servo_law: str = "dls"
    seed: int = 0
    controllers: tuple = ()
    limits: FaultLimits = field(default_factory=FaultLimits)

    def __post_init__(self):
        src = "carry"
        for name in ("duration_s", "rate_hz"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ConfigError(src, name, f"expected a positive number, got {v!r}")
        for name in ("move_s", "settle_s", "attached_s", "hold_s", "limit_margin_deg"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ConfigError(src, name, f"expected a number >= 0, got {v!r}")
        if self.time_law not in TIME_LAWS:
            raise ConfigError(src, "time_law", f"expected one of {', '.join(TIME_LAWS)}, got {self.time_law!r}")
        if isinstance(self.plan_poses, bool) or not isinstance(self.plan_poses, int) or self.plan_poses < 2:
            raise ConfigError(src, "plan_poses", f"expected an integer >= 2, got {self.plan_poses!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise ConfigError(src, "seed", f"expected an integer, got {self.seed!r}")
        if self.duration_s > 3600:
            raise ConfigError(src, "duration_s", f"expected at most 3600 s, got {self.duration_s!r}")

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz

    def controller_for(self, arm: str, soft: bool) -> str:
        """The controller an arm runs: its override, else hybrid for a soft arm, joint for a rigid one."""
        return dict(self.controllers).get(arm, "hybrid" if soft else "joint")

    def replace(self, **changes) -> "CarrySettings":
        """A copy with some settings changed (None values are ignored: unset CLI flags)."""
        return dataclasses.replace(self, **{k: v for k, v in changes.items() if v is not None})


_KEYS = {"duration_s": float, "rate_hz": float, "time_law": str, "move_s": float, "settle_s": float,
         "attached_s": float, "hold_s": float, "plan_poses": int, "limit_margin_deg": float, "servo_law": str,
         "seed": int}


def settings_from_dict(d: dict, source: str = "<dict>") -> CarrySettings:
    """A validated :class:`CarrySettings` from a parsed ``[carry]`` table."""
    if not isinstance(d, dict):
        raise ConfigError(source, "carry", f"expected a table, got {type(d).__name__}")
    kw = {}
    for key, value in d.items():
        if key == "controllers":
            if not isinstance(value, dict) or not all(isinstance(v, str) for v in value.values()):
                raise ConfigError(source, "carry.controllers", "expected a table of arm name = controller name")
            kw["controllers"] = tuple(sorted(value.items()))
        elif key == "limits":
            if not isinstance(value, dict):
                raise ConfigError(source, "carry.limits", f"expected a table, got {value!r}")
            names = {f.name for f in dataclasses.fields(FaultLimits)}
            for k in value:
                if k not in names:
                    raise ConfigError(source, f"carry.limits.{k}", f"unknown field; expected one of {', '.join(sorted(names))}")
            try:
                kw["limits"] = FaultLimits(**value)
            except ConfigError as exc:
                raise ConfigError(source, f"carry.limits.{exc.field}", exc.problem) from None
        elif key in _KEYS:
            kind = _KEYS[key]
            ok = (isinstance(value, str) if kind is str else
                  isinstance(value, int) and not isinstance(value, bool) if kind is int else
                  isinstance(value, (int, float)) and not isinstance(value, bool))
            if not ok:
                raise ConfigError(source, f"carry.{key}", f"expected {kind.__name__}, got {value!r}")
            kw[key] = float(value) if kind is float else value
        else:
            raise ConfigError(source, f"carry.{key}",
                              f"unknown field; expected one of {', '.join(sorted(_KEYS) + ['controllers', 'limits'])}")
    try:
        return CarrySettings(**kw)
    except ConfigError as exc:
        raise ConfigError(source, f"carry.{exc.field}", exc.problem) from None


def load_carry_config(path):
    """A carry config: (PlacementTask, CarrySettings). The ``[carry]`` table is optional."""
    from jaxsoft.placement.config import read_toml, task_from_dict

    path = Path(path)
    src = str(path)
    data = read_toml(path)
    carry = data.pop("carry", {})
    task = task_from_dict(data, source=src, default_name=path.stem)
    settings = settings_from_dict(carry, src)
    names = [a.name for a in task.arms]
    for arm, _ in settings.controllers:
        if arm not in names:
            raise ConfigError(src, f"carry.controllers.{arm}", f"no such arm; the task's arms are {', '.join(names)}")
    return task, settings


__all__ = ["CarrySettings", "FaultLimits", "TIME_LAWS", "load_carry_config", "settings_from_dict"]
