"""Sensor correspondence (Sec. 3.1): the fixed transform between two pose sensors on one
rigid body from their pose streams in unrelated frames, AX = XB (and AX = YB).

``calibrate_sensors`` is the entry point; ``read_pose_csv`` and ``pair_by_time`` turn
recorded streams into its input.
"""

from jaxsoft.calibration.calibrate import calibrate_sensors
from jaxsoft.calibration.csv_io import PairedStreams, PoseStream, pair_by_time, read_pose_csv, write_pose_csv
from jaxsoft.calibration.diagnostics import Observability
from jaxsoft.calibration.noise import SensorNoise
from jaxsoft.calibration.result import CalibrationResult
from jaxsoft.errors import DegenerateDataError  # re-exported: it is raised here

__all__ = ["CalibrationResult", "DegenerateDataError", "Observability", "PairedStreams", "PoseStream",
           "SensorNoise", "calibrate_sensors", "pair_by_time", "read_pose_csv", "write_pose_csv"]
