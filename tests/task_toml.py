"""TOML text shared by the task-config tests (test_placement_task, test_planner,
test_planner_browser): the Kaa arm their tasks carry. The tasks around it differ (poses,
optimizer, the other arm) and stay written out in each test module."""

from __future__ import annotations

# Kaa holding the object from -y (the gripper turned 90 deg about the object's z), its
# base upright on the floor anywhere in x, y in [-2, 0] m, at any heading.
KAA_ARM = """
[[arms]]
name = "kaa"
robot = "kaa"
grasp = { xyz = [0.0, -0.25, 0.0], euler_xzx_deg = [0.0, 90.0, 0.0] }
[arms.base]
x = [-2.0, 0.0]
y = [-2.0, 0.0]
z = 0.0
b_deg = [-180.0, 180.0]
"""


def kaa_arm(limits: str | None = None) -> str:
    """KAA_ARM, with the joint-limit set ``limits`` (the robot file's default without)."""
    return KAA_ARM if limits is None else KAA_ARM.replace('robot = "kaa"\n', f'robot = "kaa"\nlimits = "{limits}"\n')
