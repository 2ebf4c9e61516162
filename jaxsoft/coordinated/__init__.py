"""Coordinated multi-arm manipulation (thesis Ch. 5): place, plan and carry an object with
several arms at once, simulated or real, through the bridge's Arm interface.

The pipeline, one module each: ``settings`` (timing, controllers, fault limits; the
``[carry]`` table of a task config), ``plan`` (joint paths and the timeline of targets),
``control`` (what each arm runs: joint path, hybrid servo, ...), ``rig`` (the work cell:
arms, object tracker, force sensing; the simulated one), ``faults`` (what stops a carry),
``runner`` (streaming to all arms on one clock), ``result`` (the typed record and its
files), ``api`` (:func:`carry`, the whole procedure), ``batch`` (many simulated trials as
one MJX rollout) and ``plots``. The package is named for the chapter, not ``carry``, so
that ``jaxsoft.carry`` stays the function.
"""
