"""pkmcal: geometric calibration of parallelogram-based parallel robots with their complete geometry."""

from pkmcal.compensation import CompensableModel, compensate_approximate, predicted_pose_error
from pkmcal.errors import PkmcalError
from pkmcal.identification import (
    Identifiability,
    LinearIdentification,
    analyse_identifiability,
    global_sensitivity,
    identify_linear,
)
from pkmcal.params import ParameterLayout

__version__ = "0.1.0"

__all__ = [
    "CompensableModel",
    "Identifiability",
    "LinearIdentification",
    "ParameterLayout",
    "PkmcalError",
    "__version__",
    "analyse_identifiability",
    "compensate_approximate",
    "global_sensitivity",
    "identify_linear",
    "predicted_pose_error",
]
