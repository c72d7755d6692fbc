"""RepRapFirmware's linear delta: its ``M665`` / ``M666`` settings, kinematics, import and export.

What the firmware computes (``src/Movement/Kinematics/LinearDeltaKinematics.cpp``, ``Recalc``,
``Transform``, ``Configure``), with the settings keys of :data:`SETTING_UNITS`:

* ``M665 L`` diagonal rods (mm), one value for all towers or ``L a:b:c`` per tower (two values: the third
  is the first, as the firmware fills it); ``R`` delta radius (mm); ``H`` homed height (mm); ``B``
  printable radius (mm, not kinematic); ``X Y Z`` tower angle corrections (deg): towers A, B, C at
  ``210 + X``, ``330 + Y``, ``90 + Z`` deg, counter-clockwise, all at the delta radius.
* ``M666 X Y Z`` endstop adjustments (mm): the carriage coordinate of tower ``i`` at its endstop is
  ``homed_i = H + sqrt(L_i^2 - R^2) + e_i`` (a positive adjustment puts the endstop higher in the
  firmware's coordinates, so every target moves that carriage lower); ``A B`` bed tilt (percent): the
  carriage coordinate of a target is ``s_i = z + (A / 100) x + (B / 100) y + sqrt(L_i^2 - (x - X_i)^2 -
  (y - Y_i)^2)``.

The firmware normalises its endstop adjustments to a zero mean, moving ``H`` by their mean
(``NormaliseEndstopAdjustments``): only ``H + e_i`` matters to the motion. The export does the same.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from pkmcal.errors import PkmcalError
from pkmcal.params import FloatArray
from pkmcal.robots.base import Robot, RobotModel
from pkmcal.robots.firmware import ExportFit, FirmwareImport, ImportOptions
from pkmcal.robots.linear_delta.firmware import common
from pkmcal.robots.linear_delta.firmware.core import DeltaFirmware, FirmwareDelta
from pkmcal.robots.linear_delta.firmware.fit import fit_settings
from pkmcal.robots.linear_delta.firmware.mcodes import mcode_lines

#: Every settings key and its unit, in the order :meth:`RepRap.format` writes them.
SETTING_UNITS: dict[str, str] = {
    "diagonal_a": "mm",
    "diagonal_b": "mm",
    "diagonal_c": "mm",
    "delta_radius": "mm",
    "homed_height": "mm",
    "print_radius": "mm",
    "angle_a": "deg",
    "angle_b": "deg",
    "angle_c": "deg",
    "endstop_a": "mm",
    "endstop_b": "mm",
    "endstop_c": "mm",
    "tilt_x": "%",
    "tilt_y": "%",
}
#: Settings that may be absent: the printable radius (``M665 B``) is not kinematic.
OPTIONAL = frozenset({"print_radius"})
#: What the export fits: every kinematic setting but the homed height (only ``H + e_i`` matters).
FIT_KEYS = (
    "diagonal_a",
    "diagonal_b",
    "diagonal_c",
    "delta_radius",
    "angle_a",
    "angle_b",
    "angle_c",
    "endstop_a",
    "endstop_b",
    "endstop_c",
    "tilt_x",
    "tilt_y",
)
#: M665 / M666 letters of each setting.
M665_LETTERS = {
    "R": "delta_radius",
    "H": "homed_height",
    "B": "print_radius",
    "X": "angle_a",
    "Y": "angle_b",
    "Z": "angle_c",
}
M666_LETTERS = {"X": "endstop_a", "Y": "endstop_b", "Z": "endstop_c", "A": "tilt_x", "B": "tilt_y"}
_DIAGONALS = ("diagonal_a", "diagonal_b", "diagonal_c")
_ENDSTOPS = ("endstop_a", "endstop_b", "endstop_c")
_ANGLES = ("angle_a", "angle_b", "angle_c")
#: What the M665 of a configuration must give (the firmware's defaults are not the printer's).
_REQUIRED = {"L": "the diagonal rod length", "R": "the delta radius", "H": "the homed height"}


class RepRap(DeltaFirmware):
    """RepRapFirmware (Duet) linear delta kinematics (module docstring)."""

    name = "reprap"
    title = "RepRapFirmware"
    SETTING_UNITS: ClassVar[dict[str, str]] = SETTING_UNITS
    FIT_KEYS: ClassVar[tuple[str, ...]] = FIT_KEYS
    TURN_KEY: ClassVar[str | None] = "angle_c"

    def settings_of(self, settings: Mapping[str, Any]) -> dict[str, float]:
        """``settings`` checked: every key of :data:`SETTING_UNITS` (``print_radius`` optional), numbers."""
        return common.check_settings(settings, SETTING_UNITS, self.title, OPTIONAL)

    def delta(self, settings: Mapping[str, Any]) -> FirmwareDelta:
        """The firmware's kinematic core: towers, rods, homed carriage heights and bed tilt."""
        s = self.settings_of(settings)
        radius = s["delta_radius"]
        if radius <= 0.0:
            raise PkmcalError(
                f"{self.title} setting delta_radius (M665 R) must be positive, got {radius:g} mm"
            )
        arms = np.array([s[k] for k in _DIAGONALS])
        rho = np.full(3, radius)
        homed = (
            s["homed_height"]
            + common.column_heights(arms, rho, self.title)
            + np.array([s[k] for k in _ENDSTOPS])
        )
        return FirmwareDelta(
            towers=common.towers(rho, np.array([s[k] for k in _ANGLES])),
            arms=arms,
            homed=homed,
            tilt=np.array([s["tilt_x"], s["tilt_y"]]) / 100.0,
        )

    def nominal_settings(self, robot: Robot) -> dict[str, Any]:
        """A perfect printer: rods and delta radius of the geometry, no corrections; ``H`` and the endstop
        adjustments (zero mean) put the endstops where the robot's ``[firmware]`` table (or its
        ``[limits]``) homes the carriages: ``homed_i = q_home_i - h``."""
        g = robot.geometry
        h = -float(robot.tool[2])
        q_home = self.reference(robot).q_home
        base = np.full(3, g.rod_length)
        top = q_home - h - common.column_heights(base, np.full(3, g.delta_radius), self.title)
        settings: dict[str, Any] = {k: float(g.rod_length) for k in _DIAGONALS}
        settings.update(delta_radius=float(g.delta_radius), homed_height=float(np.mean(top)))
        settings["print_radius"] = float(g.print_radius)
        settings.update({k: 0.0 for k in _ANGLES})
        settings.update({k: float(v) for k, v in zip(_ENDSTOPS, top - np.mean(top), strict=True)})
        settings.update(tilt_x=0.0, tilt_y=0.0)
        return settings

    def normalised(self, settings: Mapping[str, Any]) -> dict[str, float]:
        """The same motion with endstop adjustments of zero mean (``H`` takes their mean), as the firmware
        keeps them."""
        s = self.settings_of(settings)
        mean = float(np.mean([s[k] for k in _ENDSTOPS]))
        s["homed_height"] += mean
        for k in _ENDSTOPS:
            s[k] -= mean
        return s

    def fit(
        self,
        model: RobotModel,
        dk: ArrayLike,
        robot: Robot,
        *,
        grid: FloatArray | None = None,
        weights: ArrayLike | None = None,
        bed: ArrayLike | None = None,
        planar_motion: bool = False,
        bed_weight: float = 1.0,
    ) -> ExportFit:
        """The :data:`FIT_KEYS` that move the identified robot's nozzle closest to the targets ``grid``
        (K, 3) (mm, default the print cylinder), endstop adjustments then normalised (zero mean, ``H``
        shifted: the same motion)."""
        result = fit_settings(
            self,
            model,
            dk,
            robot,
            FIT_KEYS,
            grid=grid,
            weights=weights,
            bed=bed,
            planar_motion=planar_motion,
            bed_weight=bed_weight,
        )
        settings = self.normalised(result.settings)
        note = (
            "endstop adjustments normalised to a zero mean, the homed height H shifted by as much (the "
            "same motion)"
        )
        return common.renormalised(self, result, settings, note)

    def export_text(self, settings: Mapping[str, Any], robot: Robot) -> str:
        """:meth:`format` of ``settings``, then the printer's current settings as ``; before:`` comments."""
        return common.export_text(self, settings, robot)

    def format(self, settings: Mapping[str, Any]) -> str:
        """``M665 L.. R.. H.. B.. X.. Y.. Z..`` and ``M666 X.. Y.. Z.. A.. B..``, one line each."""
        s = self.settings_of(settings)
        n = common.number_text
        rods = ":".join(n(s[k]) for k in _DIAGONALS)
        m665 = f"M665 L{rods} R{n(s['delta_radius'])} H{n(s['homed_height'])}"
        if "print_radius" in s:
            m665 += f" B{n(s['print_radius'])}"
        m665 += "".join(f" {c}{n(s[k])}" for c, k in zip("XYZ", _ANGLES, strict=True))
        m666 = "M666" + "".join(f" {c}{n(s[k])}" for c, k in M666_LETTERS.items())
        return f"{m665}\n{m666}\n"

    def read_settings(self, text: str, source: str) -> dict[str, Any]:
        """The settings of the ``M665`` / ``M666`` lines of a ``config.g`` or ``config-override.g``.

        Lines are applied in order, each letter replacing the value before it, as the firmware runs them
        (the last occurrence wins); comments (``;``) and other lines are ignored. ``M665`` must give
        ``L``, ``R`` and ``H`` somewhere; ``B`` is optional; angle corrections, endstop adjustments and
        tilt default to 0, as in the firmware.

        Raises
        ------
        PkmcalError
            For a text without ``M665``, an ``M665`` without ``L``, ``R`` or ``H``, or a parameter that is
            not a number, naming ``source`` and the line.
        """
        lines = mcode_lines(text, {665, 666}, source)
        m665 = [ln for ln in lines if ln.code == 665]
        if not m665:
            raise PkmcalError(
                f"{source}: no M665 line: RepRapFirmware's delta settings are M665 L.. R.. H.. (and M666); "
                "give the printer's config.g or config-override.g"
            )
        s: dict[str, float] = {k: 0.0 for k in (*_ANGLES, *_ENDSTOPS, "tilt_x", "tilt_y")}
        seen: set[str] = set()
        for ln in lines:
            if ln.code == 665:
                if "L" in ln.params:
                    rods = ln.numbers("L", source, most=3)
                    while len(rods) < 3:
                        rods.append(rods[0])
                    s.update(dict(zip(_DIAGONALS, rods, strict=True)))
                    seen.add("L")
                for letter, key in M665_LETTERS.items():
                    if letter in ln.params:
                        s[key] = ln.number(letter, source)
                        seen.add(letter)
            else:
                for letter, key in M666_LETTERS.items():
                    if letter in ln.params:
                        s[key] = ln.number(letter, source)
        missing = [f"{c} ({what})" for c, what in _REQUIRED.items() if c not in seen]
        if missing:
            raise PkmcalError(
                f"{m665[-1].where(source)}: M665 without {', '.join(missing)}; pkmcal needs the printer's "
                "own values, not the firmware's defaults"
            )
        return {k: s[k] for k in SETTING_UNITS if k in s}

    def import_config(
        self, text: str, source: str, options: ImportOptions, probe_points: FloatArray | None = None
    ) -> FirmwareImport:
        """The printer of a ``config.g`` / ``config-override.g`` and the heights of its probe points.

        The robot's geometry: ``tower_radius = R + effector_radius``, ``rod_length`` the mean of the
        diagonals, ``print_radius = B``, nozzle ``(0, 0, -h)``; its ``[firmware]`` table: the settings and
        ``q_home_mm = homed + h``. Each probe point ``(x, y, z)`` is where the firmware put the nozzle
        when the probe triggered: its joints are the firmware's own inverse of that point, and the
        surface was ``options.trigger_height`` below the nozzle there (the heights' ``z``). RepRapFirmware
        reports a probe's height as the stopped height minus the trigger height (``G31 Z``): with those
        values keep ``trigger_height = 0``; with stopped heights (``G30 S-1``) give ``G31 Z``.

        Raises
        ------
        PkmcalError
            For settings :meth:`read_settings` refuses, a printer the geometry refuses, or a probe point
            out of reach.
        """
        settings = self.read_settings(text, source)
        core = self.delta(settings)
        rods = np.array([settings[k] for k in _DIAGONALS])
        imported = common.imported_geometry(
            settings["delta_radius"], rods, settings.get("print_radius"), options, source
        )
        robot = common.imported_robot(self, settings, core, imported)
        notes = list(imported.notes)
        if any(settings[k] != 0.0 for k in _ANGLES):
            notes.append(
                "the tower angle corrections (M665 X Y Z) stay in [firmware]: the nominal geometry has its "
                "towers at 210, 330, 90 deg"
            )
        if settings["tilt_x"] != 0.0 or settings["tilt_y"] != 0.0:
            notes.append(
                "the firmware corrects a bed tilt (M666 A B): the probe points' joints include it, and a "
                "tilted bed should be identified with a bed model"
            )
        if probe_points is None:
            notes.append(f"no probe points given: {self.title} saves none in {source}; no heights imported")
            return FirmwareImport(
                robot=robot, heights_q=np.zeros((0, 3)), heights_z=np.zeros(0), notes=tuple(notes)
            )
        q, more = common.probe_joints(self, settings, robot, probe_points, source)
        return FirmwareImport(
            robot=robot,
            heights_q=q,
            heights_z=np.full(q.shape[0], float(options.trigger_height)),
            height_labels=tuple(str(k + 1) for k in range(q.shape[0])),
            notes=(*notes, *more),
        )
