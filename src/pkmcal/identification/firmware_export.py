"""From a calibration to a printer firmware's settings: what the export fits, decided by what was measured.

One path for ``pkmcal export``, the printer studies and the benchmarks (docs/firmware.md):

* :func:`export_terms`: the export's weights, bed plane and free motion from the calibration's record.
  Heights alone say where the nozzle is in z, not in x and y: the fit then matches the identified
  printer's heights (:data:`~pkmcal.robots.firmware.HEIGHTS_ONLY_WEIGHTS`); with x and y seen too
  (positions or distances) the heights weigh 3 times x and y
  (:data:`~pkmcal.robots.firmware.XY_SEEN_WEIGHTS`). A shift and a turn of the whole print in the bed plane
  change no printed dimension, and heights and distances cannot see them at all: the fit always leaves them
  free (``planar_motion``, the firmware's turn key kept), since a firmware that cannot shift its towers
  would otherwise trade flatness for a motion that does not matter. An identified bed plane makes the
  targets heights above the bed.
* :func:`export_calibration`: :func:`pkmcal.robots.firmware.export_fit` with those terms, over the print
  volume the printer reaches with the settings it writes.

Pure computation: no files, no printing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pkmcal.identification.calibration import Calibration
from pkmcal.identification.result import CalibrationRecord
from pkmcal.robots import get_kind
from pkmcal.robots.firmware import (
    HEIGHTS_ONLY_WEIGHTS,
    XY_SEEN_WEIGHTS,
    ExportResult,
    Firmware,
    export_fit,
)

__all__ = ["ExportTerms", "export_calibration", "export_terms"]


@dataclass(frozen=True)
class ExportTerms:
    """What the export fit matches, from what the calibration measured.

    Attributes
    ----------
    weights : tuple of 3 floats or None
        Weights of the x, y, z nozzle error (``None``: equal).
    bed : tuple of 3 floats or None
        Identified bed plane ``(height mm, dz/dx, dz/dy)`` the targets are heights above.
    planar_motion : bool
        A rigid motion of the whole print in the bed plane left free (no printed dimension depends on it;
        with no position measured, nothing can place it).
    notes : tuple of str
        Each choice, said in words.
    """

    weights: tuple[float, float, float] | None = None
    bed: tuple[float, float, float] | None = None
    planar_motion: bool = True
    notes: tuple[str, ...] = ()


def export_terms(record: CalibrationRecord | None) -> ExportTerms:
    """The :class:`ExportTerms` of a calibration's record (``None``, a file with the parameters only:
    equal weights, no bed; the print's motion in the bed plane free, as always)."""
    if record is None:
        return ExportTerms()
    notes: list[str] = []
    m = record.measurement
    weights = None
    no_position = m.measured == "none"
    if no_position and m.n_distances == 0 and m.n_heights > 0:
        weights = HEIGHTS_ONLY_WEIGHTS
        notes.append(
            f"the calibration saw {m.n_heights} heights and nothing in x, y: the fit matches its heights "
            "over the print volume (x, y weighted by 1/100); measure distances or positions for the XY part"
        )
    elif m.n_poses > 0 or m.n_distances > 0:
        weights = XY_SEEN_WEIGHTS
        notes.append(
            "the calibration saw x and y: the fit weighs the heights over the print volume 3 times x and y "
            "(what the firmware's values cannot follow is put in the printed shapes' XY before the layers)"
        )
    bed = None
    if record.bed is not None:
        v = {p.name: p.value for p in record.bed.parameters}
        u = {p.name: p.unit for p in record.bed.parameters}
        tx = math.radians(v["bed_tilt_x"]) if u["bed_tilt_x"] == "deg" else v["bed_tilt_x"]
        ty = math.radians(v["bed_tilt_y"]) if u["bed_tilt_y"] == "deg" else v["bed_tilt_y"]
        bed = (v["bed_z"], -math.tan(ty), math.tan(tx))
        notes.append(
            f"targets are heights above the identified bed plane (bed_z {v['bed_z']:.4f} mm, tilts "
            f"{math.degrees(tx):.4f} / {math.degrees(ty):.4f} deg)"
        )
    if not no_position:
        notes.append(
            "a shift of the whole print in the bed plane is left free (it changes no printed dimension and "
            "no firmware can shift its towers): the print lands shifted by it on the bed"
        )
    return ExportTerms(weights=weights, bed=bed, notes=tuple(notes))


def export_calibration(
    calibration: Calibration,
    record: CalibrationRecord | None,
    firmware: Firmware | str,
    *,
    height: float | None = None,
) -> tuple[ExportResult, ExportTerms]:
    """The firmware settings fitted to a calibration over the print volume, with :func:`export_terms`.

    Parameters
    ----------
    calibration : Calibration
        The identified robot (a kind with firmware, e.g. ``linear_delta``).
    record : CalibrationRecord or None
        What it measured (its file's record; ``None`` for a parameters-only file).
    firmware : Firmware or str
        The firmware, or its name among the kind's.
    height : float, optional
        Top of the print volume above the bed (mm).

    Returns
    -------
    (ExportResult, ExportTerms)

    Raises
    ------
    PkmcalError
        For a kind without firmware, an unknown firmware, or a fit that fails over half the print radius.
    """
    robot = calibration.robot
    kind = get_kind(robot.kind)
    fw = kind.firmware_named(firmware) if isinstance(firmware, str) else firmware
    terms = export_terms(record)
    model = kind.model(robot, calibration.model)
    result = export_fit(
        fw,
        model,
        calibration.dk,
        robot,
        height=height,
        weights=terms.weights,
        bed=terms.bed,
        planar_motion=terms.planar_motion,
    )
    return result, terms
