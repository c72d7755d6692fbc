"""pkmcal: geometric calibration of parallelogram-based parallel robots with their complete geometry.

The names below are imported on first use (PEP 562), so that ``import pkmcal.<module>`` (the command line,
a script that needs one module) does not import the whole library, SciPy's statistics and every kind
with it.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from pkmcal.compensation import (
        CompensableModel,
        compensate_approximate,
        compensate_exact,
        predicted_pose_error,
        tcp_standard_deviation,
    )
    from pkmcal.data import Distances, Heights, Measurements, combine_measurements
    from pkmcal.errors import PkmcalError
    from pkmcal.identification.calibration import Calibration
    from pkmcal.identification.linear import (
        Identifiability,
        LinearIdentification,
        analyse_identifiability,
        global_sensitivity,
        identify_linear,
    )
    from pkmcal.identification.workflow import Validation, identify
    from pkmcal.io.measurements import read_distances, read_heights, read_measurements, read_targets
    from pkmcal.io.robot_file import load_robot
    from pkmcal.params import ParameterLayout
    from pkmcal.robots import Robot, RobotModel, get_kind, kinds
    from pkmcal.robots.rotary_delta.classical import DeltaGeometry
    from pkmcal.simulation import random_errors, simulate_measurements, workspace_joints

__version__ = "0.1.0"

#: Where each public name lives.
_EXPORTS: dict[str, str] = {
    "Calibration": "pkmcal.identification.calibration",
    "CompensableModel": "pkmcal.compensation",
    "DeltaGeometry": "pkmcal.robots.rotary_delta.classical",
    "Distances": "pkmcal.io.measurements",
    "Heights": "pkmcal.io.measurements",
    "Identifiability": "pkmcal.identification.linear",
    "LinearIdentification": "pkmcal.identification.linear",
    "Measurements": "pkmcal.io.measurements",
    "ParameterLayout": "pkmcal.params",
    "PkmcalError": "pkmcal.errors",
    "Robot": "pkmcal.robots",
    "RobotModel": "pkmcal.robots",
    "Validation": "pkmcal.identification.workflow",
    "analyse_identifiability": "pkmcal.identification.linear",
    "combine_measurements": "pkmcal.io.measurements",
    "compensate_approximate": "pkmcal.compensation",
    "compensate_exact": "pkmcal.compensation",
    "get_kind": "pkmcal.robots",
    "global_sensitivity": "pkmcal.identification.linear",
    "identify": "pkmcal.identification.workflow",
    "identify_linear": "pkmcal.identification.linear",
    "kinds": "pkmcal.robots",
    "load_robot": "pkmcal.io.robot_file",
    "predicted_pose_error": "pkmcal.compensation",
    "random_errors": "pkmcal.simulation",
    "read_distances": "pkmcal.io.measurements",
    "read_heights": "pkmcal.io.measurements",
    "read_measurements": "pkmcal.io.measurements",
    "read_targets": "pkmcal.io.measurements",
    "simulate_measurements": "pkmcal.simulation",
    "tcp_standard_deviation": "pkmcal.compensation",
    "workspace_joints": "pkmcal.simulation",
}


__all__ = [
    "Calibration",
    "CompensableModel",
    "DeltaGeometry",
    "Distances",
    "Heights",
    "Identifiability",
    "LinearIdentification",
    "Measurements",
    "ParameterLayout",
    "PkmcalError",
    "Robot",
    "RobotModel",
    "Validation",
    "__version__",
    "analyse_identifiability",
    "combine_measurements",
    "compensate_approximate",
    "compensate_exact",
    "get_kind",
    "global_sensitivity",
    "identify",
    "identify_linear",
    "kinds",
    "load_robot",
    "predicted_pose_error",
    "random_errors",
    "read_distances",
    "read_heights",
    "read_measurements",
    "read_targets",
    "simulate_measurements",
    "tcp_standard_deviation",
    "workspace_joints",
]


def __getattr__(name: str) -> Any:
    """The public name ``name``, imported from its module on first use."""
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'pkmcal' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
