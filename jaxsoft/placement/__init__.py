"""Multi-arm base placement (thesis Ch. 4): task configs, the Algorithm 5 objective folded
into per-bin scores, a jitted genetic algorithm (Sec. 4.2.3), results and plots."""

from jaxsoft.placement.config import load_task, save_task, task_from_dict, task_to_dict
from jaxsoft.placement.ga import GAResult, population_mesh, run_ga
from jaxsoft.placement.objective import (PlacementObjective, fold_bin_scores, make_objective, score_designs,
                                         score_population, weight_per_arm)
from jaxsoft.placement.optimize import arm_table_key, load_arm_tables, place
from jaxsoft.placement.result import PlacementResult, read_result, write_result
from jaxsoft.placement.status import PoseStatus
from jaxsoft.placement.task import ArmSpec, BaseVariable, GASettings, PlacementTask

__all__ = ["ArmSpec", "BaseVariable", "GAResult", "GASettings", "PlacementObjective", "PlacementResult",
           "PlacementTask", "PoseStatus", "arm_table_key", "fold_bin_scores", "load_arm_tables", "load_task",
           "make_objective", "place", "population_mesh", "read_result", "run_ga", "save_task", "score_designs",
           "score_population", "task_from_dict", "task_to_dict", "weight_per_arm", "write_result"]
