"""Task-space model predictive control of a soft arm (the thesis's Sec. 6.1 proposal).

``model`` (the joint-response model compiled for the horizon, with its observer),
``prediction`` (joints and tip over the horizon, residuals and their Jacobian),
``solver`` (fixed-iteration Gauss-Newton), ``controller`` (one tick: estimate, solve,
command). The servo law that runs it is :mod:`jaxsoft.control.laws.mpc`.
"""

from jaxsoft.control.mpc.controller import MPCState, mpc_init, mpc_tick, with_joint_path
from jaxsoft.control.mpc.model import PredictionModel, prediction_model

__all__ = ["MPCState", "PredictionModel", "mpc_init", "mpc_tick", "prediction_model", "with_joint_path"]
