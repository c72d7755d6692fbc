"""Measurement planning: which poses to measure, how many, in what order (``docs/planning.md``).

Generic: written against :class:`pkmcal.robots.base.RobotModel`, for every kind and error model.
:mod:`~pkmcal.planning.criteria` (information matrix of the identifiable base, the TCP-variance and D
criteria, observability indices), :mod:`~pkmcal.planning.search` (greedy selection with block updates,
exchange passes, the relaxed optimum as a bound), :mod:`~pkmcal.planning.order` (the measuring path),
:mod:`~pkmcal.planning.constraints` (the tracker's line of sight) and :mod:`~pkmcal.planning.planner` (the
pool, the plan, how many poses).
"""

from pkmcal.planning.constraints import DEFAULT_MAX_INCIDENCE_DEG, LineOfSight, incidence_angles
from pkmcal.planning.criteria import MEASURES, Measured, PlanQuality, evaluate
from pkmcal.planning.order import measuring_order, path_length
from pkmcal.planning.planner import (
    Plan,
    PlanProblem,
    accuracy_curve,
    how_many,
    plan_poses,
    prepare,
    random_quality,
)
from pkmcal.planning.search import CRITERIA, RelaxedBound, Selection, relaxed_bound, select

__all__ = [
    "CRITERIA",
    "DEFAULT_MAX_INCIDENCE_DEG",
    "MEASURES",
    "LineOfSight",
    "Measured",
    "Plan",
    "PlanProblem",
    "PlanQuality",
    "RelaxedBound",
    "Selection",
    "accuracy_curve",
    "evaluate",
    "how_many",
    "incidence_angles",
    "measuring_order",
    "path_length",
    "plan_poses",
    "prepare",
    "random_quality",
    "relaxed_bound",
    "select",
]
