"""What the Delta-like studies' ``summary.json`` files share: error statistics and identification blocks,
and what a kind's ``reproduce`` study hands the command line (:class:`Reproduced`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from pkmcal.errors import PkmcalError
from pkmcal.identification.calibration import Calibration
from pkmcal.identification.result import CalibrationRecord
from pkmcal.io.calibration_file import write_part
from pkmcal.params import FloatArray


@dataclass(frozen=True)
class Reproduced:
    """A kind's ``reproduce`` study run: what its module's ``reproduce(**options)`` returns
    (:class:`~pkmcal.robots.base.StudySpec`).

    Attributes
    ----------
    result : object
        The study's result: ``errors[h][strategy]`` (TCP error norms, mm), ``targets[h]`` and ``floor[h]``
        per tool length ``h`` (mm).
    summary : dict
        Its ``summary.json`` (the figure names are added when they are drawn).
    measured_h : float
        The tool length measured (mm).
    robot, point, area, tool : str
        The figures' words: the robot (``"Delta"``), the point (``"TCP"``, ``"nozzle"``), the area
        (``"workspace"``, ``"print area"``) and the tool (``"tool"``, ``"nozzle"``).
    """

    result: Any
    summary: dict[str, Any]
    measured_h: float
    robot: str
    point: str = "TCP"
    area: str = "workspace"
    tool: str = "tool"


def stats_of(err: FloatArray, floor_mm: float) -> dict[str, float | None]:
    """``max_abs_mm`` and ``rms_mm`` of TCP error norms ``err`` (mm, shape (N,)), and ``ratio_to_floor``: the
    max over ``floor_mm`` (``None`` for a zero floor)."""
    peak = float(np.max(err))
    return {
        "max_abs_mm": peak,
        "rms_mm": float(np.sqrt(np.mean(err**2))),
        "ratio_to_floor": peak / floor_mm if floor_mm > 0 else None,
    }


def record_of(c: Calibration) -> CalibrationRecord:
    """The record of one of a study's calibrations (``identify`` always makes it)."""
    if c.record is None:
        raise PkmcalError("the study needs each calibration's record (made by identify)")
    return c.record


def identification_block(c: Calibration) -> dict[str, object]:
    """One entry of ``summary.json``'s ``identification``: the calibration file's keys of the same names
    (``residuals`` and ``nonlinear`` as the file writes them: :func:`pkmcal.io.calibration_file.write_part`).
    """
    rec = record_of(c)
    ident = rec.identifiability
    out: dict[str, object] = {
        "model": rec.model,
        "method": rec.method,
        "position_only": rec.measurement.position_only,
        "rank": ident.rank,
        "n_parameters": ident.n_parameters,
        "base": list(ident.base),
        "unidentifiable": list(ident.unidentifiable),
        "combinations": dict(ident.combinations),
        "condition_number": ident.condition_number,
        "sigma0": rec.sigma0,
        "residuals": write_part(rec.residuals),
    }
    if rec.nonlinear is not None:
        out["nonlinear"] = write_part(rec.nonlinear)
    return out
