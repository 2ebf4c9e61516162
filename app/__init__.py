"""The interactive viser planner of jaxsoft (``jaxsoft planner``): load a placement task,
edit it, optimise it live, inspect the arms' workspace tables, play the planned joint
paths and save the task and its result. A thin layer over the public ``jaxsoft`` API; the
library never imports it."""
