"""What RepRapFirmware's and Marlin's modules share: settings checks, numbers in M-codes, the import.

Private to :mod:`~pkmcal.robots.linear_delta.firmware` (docs/firmware.md holds the conventions).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from pkmcal.errors import PkmcalError
from pkmcal.params import FloatArray
from pkmcal.robots.base import Robot
from pkmcal.robots.firmware import ExportFit, Firmware, ImportOptions
from pkmcal.robots.linear_delta.complete import LinearDeltaGeometry
from pkmcal.robots.linear_delta.firmware.core import DeltaFirmware, FirmwareDelta
from pkmcal.robots.linear_delta.firmware.fit import UNIT_FACTORS

#: Decimals of the values :meth:`Firmware.format` writes (mm, deg, %): 1e-5 mm is below what the
#: firmware's single-precision floats hold at printer scale (about 3e-5 mm at 300 mm).
DECIMALS = 5

#: The linear-Delta kind's name (robots made by an import).
KIND_NAME = "linear_delta"

#: Tower angles of A, B, C (deg): RepRapFirmware's and Marlin's towers before their angle corrections.
TOWER_ANGLES_DEG = np.array([210.0, 330.0, 90.0])


def number_text(value: float, decimals: int = DECIMALS) -> str:
    """``value`` with ``decimals`` decimals, never ``-0.00000``."""
    text = f"{value:.{decimals}f}"
    return text[1:] if text.startswith("-") and float(text) == 0.0 else text


def check_settings(
    settings: Mapping[str, Any],
    units: Mapping[str, str],
    title: str,
    optional: frozenset[str] = frozenset(),
) -> dict[str, float]:
    """The settings as floats, every key of ``units`` present except ``optional`` ones.

    Raises
    ------
    PkmcalError
        For a missing or unknown key, or a value that is not a finite number, naming the key.
    """
    if not isinstance(settings, Mapping):
        raise PkmcalError(
            f"{title} settings must be a mapping of keys to numbers, got {type(settings).__name__}"
        )
    unknown = sorted(set(settings) - set(units))
    if unknown:
        raise PkmcalError(f"unknown {title} setting(s) {', '.join(unknown)} (expected {', '.join(units)})")
    missing = [k for k in units if k not in settings and k not in optional]
    if missing:
        raise PkmcalError(f"{title} settings lack {', '.join(missing)}")
    out: dict[str, float] = {}
    for key in units:
        if key not in settings:
            continue
        v = settings[key]
        ok = isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool)
        if not ok or not math.isfinite(float(v)):
            raise PkmcalError(f"{title} setting {key} must be a finite number ({units[key]}), got {v!r}")
        out[key] = float(v)
    return out


def towers(radius: FloatArray, corrections_deg: FloatArray) -> FloatArray:
    """Column positions (3, 2) (mm) of towers at ``radius`` (3,) and angles 210, 330, 90 deg plus
    ``corrections_deg`` (3,) (counter-clockwise seen from above)."""
    angle = np.radians(TOWER_ANGLES_DEG + corrections_deg)
    out: FloatArray = np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=-1)
    return out


def column_heights(arms: FloatArray, radius: FloatArray, title: str) -> FloatArray:
    """``sqrt(arms^2 - radius^2)`` (3,) (mm): the virtual rods' height with the nozzle at the centre.

    Raises
    ------
    PkmcalError
        For a rod not longer than its tower's radius, naming the tower.
    """
    disc = arms**2 - radius**2
    if np.any(disc <= 0.0):
        i = int(np.argmax(disc <= 0.0))
        raise PkmcalError(
            f"{title} settings: the diagonal rod of tower {'ABC'[i]} ({arms[i]:.6g} mm) must be longer than "
            f"the delta radius ({radius[i]:.6g} mm)"
        )
    out: FloatArray = np.sqrt(disc)
    return out


@dataclass(frozen=True)
class ImportedGeometry:
    """The nominal printer an import builds from the firmware's settings and the options."""

    geometry: LinearDeltaGeometry
    nozzle_offset: float
    notes: tuple[str, ...]


def imported_geometry(
    delta_radius: float,
    rod_lengths: FloatArray,
    print_radius: float | None,
    options: ImportOptions,
    source: str,
) -> ImportedGeometry:
    """The linear Delta of a firmware's delta radius and rods, and the options (defaults noted).

    ``tower_radius = R + effector_radius``, ``rod_length`` the mean of the rods, the nozzle ``h`` below
    the effector's rod joints; values the firmware's files do not hold take the :class:`ImportOptions`
    or, where those are ``None``, :class:`LinearDeltaGeometry`'s defaults, each named in the notes.

    Raises
    ------
    PkmcalError
        For a geometry :class:`LinearDeltaGeometry` refuses, naming ``source``.
    """
    default = LinearDeltaGeometry()
    notes: list[str] = []

    def pick(value: float | None, fallback: float, what: str) -> float:
        if value is None:
            notes.append(
                f"{what} not in {source}: {fallback:g} mm assumed (pkmcal's default; give the printer's "
                "value, only the complete model depends on it)"
            )
            return fallback
        return float(value)

    r = pick(options.effector_radius, default.effector_radius, "effector radius")
    spacing = pick(options.rod_spacing, default.rod_spacing, "rod spacing")
    h = pick(options.nozzle_offset, -default.tcp[2], "nozzle offset (nozzle below the effector's rod joints)")
    if print_radius is None:
        if options.print_radius is None:
            notes.append(
                f"print radius not in {source}: {default.print_radius:g} mm assumed (pkmcal's default)"
            )
            print_radius = default.print_radius
        else:
            print_radius = float(options.print_radius)
    elif options.print_radius is not None and abs(options.print_radius - print_radius) > 1e-9:
        notes.append(
            f"print radius {print_radius:g} mm from {source} used, not the {options.print_radius:g} mm given"
        )
    rods = np.asarray(rod_lengths, dtype=float)
    rod = float(np.mean(rods))
    if np.ptp(rods) > 0.0:
        notes.append(
            f"the towers' diagonal rods differ ({', '.join(f'{v:.6g}' for v in rods)} mm): the nominal rod "
            f"length is their mean, {rod:.6g} mm; the firmware's per-tower values stay in [firmware]"
        )
    try:
        g = LinearDeltaGeometry(
            tower_radius=delta_radius + r,
            effector_radius=r,
            rod_length=rod,
            rod_spacing=spacing,
            tcp=(0.0, 0.0, -h),
            print_radius=print_radius,
        )
    except PkmcalError as exc:
        raise PkmcalError(
            f"{source}: the printer of these settings is not a valid linear Delta: {exc}"
        ) from exc
    return ImportedGeometry(geometry=g, nozzle_offset=h, notes=tuple(notes))


def imported_robot(
    firmware: Firmware, settings: Mapping[str, float], core: FirmwareDelta, imported: ImportedGeometry
) -> Robot:
    """The robot of an import: its geometry and its ``[firmware]`` table.

    ``q_home_mm = homed + h``: a firmware that believes the nozzle at ``x`` has its virtual rods meeting
    there, ``h`` below the effector's rod joints, so pkmcal's joints are ``q_i = s_i + h`` at the imported
    settings (:meth:`Firmware.joints_of`).
    """
    table: dict[str, Any] = {
        "name": firmware.name,
        "q_home_mm": [float(v) for v in core.homed + imported.nozzle_offset],
    }
    table.update({k: float(v) for k, v in settings.items()})
    g = imported.geometry
    return Robot(kind=KIND_NAME, geometry=g, tool=g.tcp, firmware=table)


def probe_joints(
    firmware: DeltaFirmware,
    settings: Mapping[str, float],
    robot: Robot,
    probe_points: FloatArray,
    source: str,
) -> tuple[FloatArray, list[str]]:
    """pkmcal's joints (K, 3) (mm) of the probe points (K, 3): the firmware's own inverse, and notes.

    Raises
    ------
    PkmcalError
        For points that are not (K, 3) finite numbers, or a point out of reach of a tower's rod with the
        settings of ``source``, naming the point (1-based, the file's data row order).
    """
    p = np.asarray(probe_points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] == 0:
        raise PkmcalError(f"probe points must be an array of shape (K, 3) with K >= 1 (mm), got {p.shape}")
    if not np.all(np.isfinite(p)):
        k = int(np.argmax(~np.all(np.isfinite(p), axis=1)))
        raise PkmcalError(f"probe point {k + 1} ({p[k].tolist()}) is not finite")
    core = firmware.delta(settings)
    dx = p[:, None, 0] - core.towers[:, 0]
    dy = p[:, None, 1] - core.towers[:, 1]
    disc = core.arms**2 - dx**2 - dy**2
    if np.any(disc <= 0.0):
        k, i = (int(m) for m in np.argwhere(disc <= 0.0)[0])
        raise PkmcalError(
            f"probe point {k + 1} (x = {p[k, 0]:g}, y = {p[k, 1]:g} mm) is out of reach of tower "
            f"{'ABC'[i]}'s diagonal rod ({core.arms[i]:.6g} mm) with the settings of {source}: are the "
            "points in mm, in the firmware's coordinates, and taken with this configuration?"
        )
    notes: list[str] = []
    radius = robot.geometry.print_radius
    outside = np.hypot(p[:, 0], p[:, 1]) > radius * (1.0 + 1e-9)
    if np.any(outside):
        ks = ", ".join(str(int(k) + 1) for k in np.nonzero(outside)[0][:10])
        notes.append(
            f"probe point(s) {ks} lie outside the print radius ({radius:g} mm), where the firmware may "
            "have limited the move: check that the reported positions are where the nozzle was"
        )
    return firmware.joints_of(p, settings, robot), notes


def renormalised(
    firmware: Firmware, result: ExportFit, settings: Mapping[str, float], note: str
) -> ExportFit:
    """``result`` with its settings replaced by ``settings``, the same motion written as the firmware
    keeps it (:meth:`normalised` of RepRap / Marlin), and its values (internal units) following them.

    The standard deviations are the fit's: for a setting that only enters with another one held fixed
    (an endstop adjustment with the homed height, a rod trim with the diagonal rod), that of their sum
    (the endstop's position, the rod's length), which the normalisation does not change.
    """
    values = np.array([settings[k] * UNIT_FACTORS[firmware.SETTING_UNITS[k]][1] for k in result.layout.names])
    return replace(result, settings=dict(settings), values=values, notes=(*result.notes, note))


def export_text(firmware: Firmware, settings: Mapping[str, Any], robot: Robot) -> str:
    """:meth:`Firmware.format` of ``settings``, then the robot's current settings (its ``[firmware]``
    table, when it is this firmware's and complete) as ``;`` comments in the firmware's own syntax."""
    text = firmware.format(settings)
    table = dict(robot.firmware)
    if table.get("name") != firmware.name:
        return text
    previous = {k: v for k, v in table.items() if k not in ("name", "q_home_mm", "step_distance_mm")}
    try:
        before = firmware.format(previous)
    except PkmcalError:
        return text
    return text + "".join(f"; before: {line}\n" for line in before.splitlines())
