"""Collision geometry (beyond the thesis): capsules along the arms' links, scene obstacles
and the object's box, their signed distances (jitted, batched), and the clearances of
the arms along a joint path (arm-arm, arm-object, arm-scene).

- :mod:`~jaxsoft.collision.shapes`: Capsules, Boxes, HalfSpaces (pytrees of arrays);
- :mod:`~jaxsoft.collision.distance`: capsule-capsule, capsule-box, capsule-half-space;
- :mod:`~jaxsoft.collision.arm_model`: an arm's capsules (soft links, URDF collision
  geometry through Pinocchio, or fitted) and their poses along a joint path;
- :mod:`~jaxsoft.collision.scene`: the ``[collision]`` table of a task config;
- :mod:`~jaxsoft.collision.check`: clearances along a path and their summary.
"""

from jaxsoft.collision.arm_model import ArmCapsules, arm_capsules, posed_capsules
from jaxsoft.collision.check import (ArmBody, ClearanceSummary, PairClearance, PathClearance, arm_bodies,
                                     clearance_summary, path_clearance)
from jaxsoft.collision.distance import capsule_box, capsule_capsule, capsule_halfspace, segment_distance
from jaxsoft.collision.scene import CollisionSettings, Obstacle, collision_from_dict, collision_to_dict
from jaxsoft.collision.shapes import Boxes, Capsules, HalfSpaces

__all__ = ["ArmBody", "ArmCapsules", "Boxes", "Capsules", "ClearanceSummary", "CollisionSettings", "HalfSpaces",
           "Obstacle", "PairClearance", "PathClearance", "arm_bodies", "arm_capsules", "capsule_box",
           "capsule_capsule", "capsule_halfspace", "clearance_summary", "collision_from_dict", "collision_to_dict",
           "path_clearance", "posed_capsules", "segment_distance"]
