"""jaxsoft: JAX-accelerated coordinated multi-arm manipulation with soft robot arms.

The public API is importable from here. Submodules load lazily, so ``import jaxsoft`` is
fast and pulls in neither JAX nor Pinocchio, MuJoCo, viser or OpenCV until they are used.
"""

from __future__ import annotations

import importlib
import sys

__version__ = "0.1.0"

# public name -> module that defines it (one block per part of the pipeline)
_API = {
    # errors
    "JaxsoftError": "jaxsoft.errors",
    "DegenerateDataError": "jaxsoft.errors",
    "Cancelled": "jaxsoft.errors",
    # progress events of long calls
    "Progress": "jaxsoft.progress",
    "ProgressFn": "jaxsoft.progress",
    # robots and kinematics
    "Robot": "jaxsoft.robot.model",
    "load_robot": "jaxsoft.robot.registry",
    "shipped_robots": "jaxsoft.robot.registry",
    "robot_path": "jaxsoft.robot.registry",
    "robot_urdf": "jaxsoft.robot.registry",
    # shipped files and the compilation cache
    "shipped_configs": "jaxsoft.shipped",
    "enable_compilation_cache": "jaxsoft.compile_cache",
    "fk": "jaxsoft.kinematics",
    "joint_frames": "jaxsoft.kinematics",
    "jacobian": "jaxsoft.kinematics",
    "gravity_torques": "jaxsoft.kinematics",
    "manipulability": "jaxsoft.metrics",
    "payload": "jaxsoft.metrics",
    # workspace tables
    "TableSpec": "jaxsoft.tables.spec",
    "default_spec": "jaxsoft.tables.spec",
    "Table": "jaxsoft.tables.table",
    "build_table": "jaxsoft.tables.build",
    "save_table": "jaxsoft.tables.store",
    "load_table": "jaxsoft.tables.store",
    "get_table": "jaxsoft.tables.store",
    "pose_bins": "jaxsoft.tables.query",
    "neighbour_bins": "jaxsoft.tables.query",
    "lookup": "jaxsoft.tables.query",
    # placement
    "PlacementTask": "jaxsoft.placement.task",
    "load_task": "jaxsoft.placement.config",
    "save_task": "jaxsoft.placement.config",
    "task_from_dict": "jaxsoft.placement.config",
    "task_to_dict": "jaxsoft.placement.config",
    "place": "jaxsoft.placement.pipeline",
    "place_pareto": "jaxsoft.placement.front",
    "pick_design": "jaxsoft.placement.front",
    "ParetoFront": "jaxsoft.placement.pareto",
    "PlacementResult": "jaxsoft.placement.result",
    "read_result": "jaxsoft.placement.result",
    "write_result": "jaxsoft.placement.result",
    "fold_bin_scores": "jaxsoft.placement.objective",
    "make_objective": "jaxsoft.placement.objective",
    "score_population": "jaxsoft.placement.objective",
    "run_ga": "jaxsoft.placement.ga",
    "GASettings": "jaxsoft.placement.task",
    "ArmSpec": "jaxsoft.placement.task",
    "PoseStatus": "jaxsoft.placement.status",
    "GAResult": "jaxsoft.placement.ga",
    "PlacementObjective": "jaxsoft.placement.objective",
    "BinTerm": "jaxsoft.placement.terms.base",
    "DesignTerm": "jaxsoft.placement.terms.base",
    "register_term": "jaxsoft.placement.terms",
    "load_arm_tables": "jaxsoft.placement.pipeline",
    # ik, paths, verification
    "solve_ik": "jaxsoft.ik",
    "IKResult": "jaxsoft.ik",
    "plan_joint_path": "jaxsoft.joint_paths",
    "JointPath": "jaxsoft.joint_paths",
    "tip_targets": "jaxsoft.tracking",
    "track_path": "jaxsoft.tracking",
    "ArmTracking": "jaxsoft.tracking",
    "PathCheck": "jaxsoft.tracking",
    "check_path": "jaxsoft.tracking",
    "read_placement": "jaxsoft.verify",
    "track_arm": "jaxsoft.verify",
    "perturb_bases": "jaxsoft.verify",
    "verify_dir": "jaxsoft.verify",
    "verify_placement": "jaxsoft.verify",
    "placement_from_result": "jaxsoft.verify",
    "VerifyReport": "jaxsoft.verify",
    "check_ik": "jaxsoft.placement.ik_check",
    "IKCheck": "jaxsoft.placement.result",
    "ArmIKCheck": "jaxsoft.placement.result",
    # calibration
    "calibrate_sensors": "jaxsoft.calibration",
    "CalibrationResult": "jaxsoft.calibration",
    "SensorNoise": "jaxsoft.calibration",
    "read_pose_csv": "jaxsoft.calibration",
    "pair_by_time": "jaxsoft.calibration",
    # control and simulation
    "HybridServo": "jaxsoft.control.servo",
    "ServoConfig": "jaxsoft.control.servo",
    "ServoState": "jaxsoft.control.servo",
    "servo_init": "jaxsoft.control.servo",
    "servo_step": "jaxsoft.control.servo",
    "load_servo_config": "jaxsoft.control.gains",
    "ModelPerturbation": "jaxsoft.sim.error_model",
    "perturb_robot": "jaxsoft.sim.error_model",
    "perturb_robots": "jaxsoft.sim.error_model",
    "SoftArmPlant": "jaxsoft.sim.plant",
    "default_plant": "jaxsoft.sim.plant",
    "SoftArmSim": "jaxsoft.sim.mujoco_sim",
    "make_rollout": "jaxsoft.sim.batch",
    "run_in_chunks": "jaxsoft.sim.batch",
    "robot_mjcf": "jaxsoft.sim.mjcf",
    # hardware bridge
    "Arm": "jaxsoft.bridge.arm",
    "ArmInfo": "jaxsoft.bridge.arm",
    "JointState": "jaxsoft.bridge.arm",
    "SimArm": "jaxsoft.bridge.sim_arm",
    "AgentClient": "jaxsoft.bridge.client",
    "connect_agent": "jaxsoft.bridge.client",
    "RosArm": "jaxsoft.bridge.ros_arm",
    "load_arm_file": "jaxsoft.bridge.arm_file",
    "Agent": "jaxsoft.bridge.agent",
    "run_servo": "jaxsoft.bridge.servo_loop",
    "JointTrajectory": "jaxsoft.bridge.trajectory",
    "read_trajectory_csv": "jaxsoft.bridge.trajectory",
    "play_trajectory": "jaxsoft.bridge.stream",
    # coordinated carry (thesis Ch. 5)
    "carry": "jaxsoft.coordinated.api",
    "CarrySettings": "jaxsoft.coordinated.settings",
    "load_carry_config": "jaxsoft.coordinated.settings",
    "CarryResult": "jaxsoft.coordinated.result",
    "read_carry": "jaxsoft.coordinated.result",
    "write_carry": "jaxsoft.coordinated.result",
    "CarryScene": "jaxsoft.sim.scene",
    "CarrySim": "jaxsoft.sim.multi_arm",
    # batch studies
    "run_study": "jaxsoft.studies.api",
    "load_study": "jaxsoft.studies.spec",
    "StudyStore": "jaxsoft.studies.store",
    "study_report": "jaxsoft.studies.report",
    "StudyOutcome": "jaxsoft.studies.api",
    "StudyProgress": "jaxsoft.studies.progress",
}

__all__ = sorted(_API)


def __getattr__(name: str):
    module = _API.get(name)
    if module is None:
        raise AttributeError(f"module 'jaxsoft' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    if "jax" in sys.modules:  # the first use of a part that compiles: turn the cache on once
        from jaxsoft.compile_cache import enable_on_first_use

        enable_on_first_use()
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_API))
