"""Simulated soft arms: MuJoCo models from a Robot, true-vs-nominal geometry, compliant
joints with a 300 Hz joint controller, noisy sensors, and MJX batches of perturbed arms.
MuJoCo is imported only inside the functions that need it."""
