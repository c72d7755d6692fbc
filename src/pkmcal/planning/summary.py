"""The plan summary: what ``pkmcal plan`` planned and predicts, as one typed record.

``pkmcal plan`` writes a :class:`PlanSummary` beside its poses CSV (``plan.json``, keys in docs/formats.md);
``pkmcal identify --plan`` reads it back to put the calibration beside the plan's prediction
(:func:`pkmcal.planning.compare.compare_with_plan`). The file's keys are known only to
:mod:`pkmcal.io.plan_file` (:func:`~pkmcal.io.plan_file.plan_to_dict`,
:func:`~pkmcal.io.plan_file.plan_from_dict`), like the calibration file's. Pure data: no files here.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from pkmcal.params import FloatArray

__all__ = ["HowManyRow", "PlanPrediction", "PlanSummary", "ToolPrediction"]


@dataclass(frozen=True)
class ToolPrediction:
    """The predicted TCP error after compensation with one tool (1 sigma, over the plan's region).

    Attributes
    ----------
    tool_mm : tuple of float
        The tool (plate frame, mm).
    rms_mm, max_mm : float
        RMS and largest predicted error (mm).
    unseen_rms_mm : float or None
        The part of the tool's error the measurements cannot see (mm RMS; docs/planning.md), ``None`` in a
        summary written before it was recorded.
    """

    tool_mm: tuple[float, ...]
    rms_mm: float
    max_mm: float
    unseen_rms_mm: float | None = None


@dataclass(frozen=True)
class PlanPrediction:
    """The plan's prediction: over every tool, per tool, and the error sizes of the unseen part.

    Attributes
    ----------
    tcp_rms_mm, tcp_max_mm : float
        RMS and largest predicted TCP error over the region and all the tools (mm).
    per_tool : tuple of ToolPrediction
        The same per tool, the measured tool first.
    unseen_error_sizes : mapping
        The error sizes (``mm``, ``deg``) the unseen parts are computed for.
    """

    tcp_rms_mm: float
    tcp_max_mm: float
    per_tool: tuple[ToolPrediction, ...]
    unseen_error_sizes: Mapping[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class HowManyRow:
    """One row of the how-many curve: the predicted TCP error with the first ``poses`` poses.

    ``tcp_rms_mm`` and ``tcp_max_mm`` are ``None`` below full rank (the error is not bounded there).
    """

    poses: int
    tcp_rms_mm: float | None
    tcp_max_mm: float | None


@dataclass(frozen=True)
class PlanSummary:
    """What ``pkmcal plan`` planned and predicts (its ``plan.json``).

    The first five fields are what every plan summary holds; the others are ``None`` (or empty) in a
    summary written before they were recorded. Joints are in the robot's display units (deg or mm).

    Attributes
    ----------
    measure : str
        What is measured: ``full``, ``positions``, ``targets`` or ``heights``.
    poses : int
        Poses planned (the included, already measured ones not counted).
    sigma_mm, sigma_deg : float
        The measurement noise the plan assumes (mm, deg).
    predicted : PlanPrediction
        The predicted TCP error after compensation.
    included : int
        Poses already measured that the plan builds on (``--include``).
    robot, kind, model : str or None
        The robot file, its kind and the error model planned for.
    plate_targets : tuple of str
        The plate targets measured (``measure = "targets"``).
    surface_mm : float or None
        The probed surface's height (``measure = "heights"``).
    tools_mm : tuple of tuple of float
        The tools the prediction covers (plate frame, mm), the measured tool first.
    criterion : str or None
        The planning criterion.
    candidates, region_poses, seed : int or None
        Candidate poses searched, workspace poses of the prediction's region, and the random seed.
    from_calibration : str or None
        The calibration planned at (``--from-calibration``).
    target_mm : float or None
        The accuracy asked for (``--target-mm``).
    line_of_sight : mapping or None
        The tracker's line-of-sight constraint and what it removed, as written.
    joint_units : tuple of str
        Display unit of each joint.
    joints, included_joints : ndarray, shape (P, n_q), or None
        The planned and the included poses (display units).
    rank, n_base, rows_per_pose, min_poses_full_rank, greedy_full_rank_poses : int or None
        Rank reached and identifiable base size, rows each pose gives, and the fewest poses for full rank
        (by counting; by the greedy selection).
    base : tuple of str
        The identifiable base's parameters.
    observability, efficiency, path : mapping or None
        Observability indices, efficiency bounds, and the measuring path, as written.
    how_many : tuple of HowManyRow
        The how-many curve.
    provenance : mapping
        ``pkmcal_version``, ``command`` and ``created``, as written.
    """

    measure: str
    poses: int
    sigma_mm: float
    sigma_deg: float
    predicted: PlanPrediction
    included: int = 0
    robot: str | None = None
    kind: str | None = None
    model: str | None = None
    plate_targets: tuple[str, ...] = ()
    surface_mm: float | None = None
    tools_mm: tuple[tuple[float, ...], ...] = ()
    criterion: str | None = None
    candidates: int | None = None
    region_poses: int | None = None
    seed: int | None = None
    from_calibration: str | None = None
    target_mm: float | None = None
    line_of_sight: Mapping[str, Any] | None = None
    joint_units: tuple[str, ...] = ()
    joints: FloatArray | None = None
    included_joints: FloatArray | None = None
    rank: int | None = None
    n_base: int | None = None
    base: tuple[str, ...] = ()
    rows_per_pose: int | None = None
    min_poses_full_rank: int | None = None
    greedy_full_rank_poses: int | None = None
    observability: Mapping[str, float] | None = None
    efficiency: Mapping[str, Any] | None = None
    path: Mapping[str, Any] | None = None
    how_many: tuple[HowManyRow, ...] = ()
    provenance: Mapping[str, Any] = field(default_factory=dict)

    @property
    def all_poses(self) -> int:
        """Poses of the plan, the included ones counted."""
        return self.poses + self.included
