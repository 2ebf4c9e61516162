"""Robot models: the :class:`Robot` pytree, URDF loading, the shipped robots."""

from jaxsoft.robot.model import Robot
from jaxsoft.robot.registry import load_robot, robot_urdf, shipped_robots

__all__ = ["Robot", "load_robot", "robot_urdf", "shipped_robots"]
