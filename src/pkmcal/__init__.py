"""pkmcal: geometric calibration of parallelogram-based parallel robots with their complete geometry."""

from pkmcal.compensation import (
    CompensableModel,
    compensate_approximate,
    compensate_exact,
    predicted_pose_error,
    tcp_standard_deviation,
)
from pkmcal.delta_calibration import Calibration
from pkmcal.delta_identify import Validation, identify
from pkmcal.delta_simplified import DeltaGeometry
from pkmcal.errors import PkmcalError
from pkmcal.identification import (
    Identifiability,
    LinearIdentification,
    analyse_identifiability,
    global_sensitivity,
    identify_linear,
)
from pkmcal.measurements import Measurements, read_measurements, read_targets
from pkmcal.params import ParameterLayout
from pkmcal.robotfile import load_robot

__version__ = "0.1.0"

__all__ = [
    "Calibration",
    "CompensableModel",
    "DeltaGeometry",
    "Identifiability",
    "LinearIdentification",
    "Measurements",
    "ParameterLayout",
    "PkmcalError",
    "Validation",
    "__version__",
    "analyse_identifiability",
    "compensate_approximate",
    "compensate_exact",
    "global_sensitivity",
    "identify",
    "identify_linear",
    "load_robot",
    "predicted_pose_error",
    "read_measurements",
    "read_targets",
    "tcp_standard_deviation",
]
