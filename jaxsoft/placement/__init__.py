"""Multi-arm base placement (thesis Ch. 4): task configs, the Algorithm 5 objective folded
into per-bin scores (and other objective terms), a jitted genetic algorithm in chunks of
generations (Sec. 4.2.3), the IK check, results and plots.

The pipeline reads like the layout: ``task`` / ``config`` / ``poses`` (what to solve),
``terms`` and ``objective`` (how a design scores), ``ga`` (the search), ``ik_check`` (joint
paths confirm it), ``pipeline.place`` (all of it), ``result`` (what comes out).
"""

from jaxsoft.placement.config import load_task, save_task, task_from_dict, task_to_dict
from jaxsoft.placement.front import ParetoFront, pick_design, place_pareto
from jaxsoft.placement.ga import GAResult, GAState, population_mesh, run_ga
from jaxsoft.placement.ik_check import SearchSettings, check_ik
from jaxsoft.placement.objective import (FoldedTable, PlacementObjective, arm_scores, fold_bin_scores, make_objective,
                                         score_designs, score_population, weight_per_arm)
from jaxsoft.placement.pipeline import arm_table_key, build_objective, load_arm_tables, place
from jaxsoft.placement.poses import PoseGrid, PoseList, PosePath
from jaxsoft.placement import smooth_refine  # noqa: F401  (registers the "optax" base search)
from jaxsoft.placement.result import ArmIKCheck, IKCheck, PlacementResult, read_result, write_result
from jaxsoft.placement.status import PoseStatus
from jaxsoft.placement.task import ArmSpec, BaseVariable, GASettings, PlacementTask
from jaxsoft.placement.terms import Algorithm5, BinTerm, Design, DesignTerm, register_term

__all__ = ["Algorithm5", "ArmIKCheck", "ArmSpec", "BaseVariable", "BinTerm", "Design", "DesignTerm", "FoldedTable",
           "GAResult", "GASettings", "GAState", "IKCheck", "ParetoFront", "PlacementObjective", "PlacementResult",
           "PlacementTask", "PoseGrid", "PoseList", "PosePath", "PoseStatus", "SearchSettings", "arm_scores",
           "arm_table_key", "build_objective", "check_ik", "fold_bin_scores", "load_arm_tables", "load_task",
           "make_objective", "pick_design", "place", "place_pareto", "population_mesh", "read_result",
           "register_term", "run_ga", "save_task", "score_designs", "score_population", "task_from_dict",
           "task_to_dict", "weight_per_arm", "write_result"]
