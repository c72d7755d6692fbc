"""Marlin's delta: its ``M665`` / ``M666`` settings, kinematics, import and export.

What Marlin 2.x computes (``Marlin/src/module/delta.cpp`` ``recalc_delta_settings``, ``delta.h``
``DELTA_Z``, ``gcode/calibrate/M665.cpp``, ``M666.cpp``, ``module/motion.cpp`` ``homeaxis`` and
``set_axis_is_at_home``), with the settings keys of :data:`SETTING_UNITS`:

* ``M665 H`` delta height (mm), ``L`` diagonal rod (mm), ``R`` delta radius (mm), ``X Y Z`` tower angle
  trims (deg): towers A, B, C at ``210 + X``, ``330 + Y``, ``90 + Z`` deg, counter-clockwise, all at the
  delta radius (the compile-time ``DELTA_RADIUS_TRIM_TOWER`` is taken as zero); ``A B C`` diagonal rod
  trims (mm): tower ``i``'s rod is ``L + trim_i``; ``S`` (segments per second) is not kinematic and is
  ignored. The carriage coordinate of a target is ``s_i = z + sqrt(L_i^2 - (x - X_i)^2 - (y - Y_i)^2)``;
  Marlin has no bed-tilt term.
* ``M666 X Y Z`` endstop adjustments (mm), each ``<= 0``: Marlin refuses a positive one (it prints
  ``?M666 offsets must be <= 0`` and keeps the previous value), and so does :meth:`Marlin.read_settings`.
  Homing moves every carriage to its endstop, then ``adj_i`` along its tower (down), and declares the
  nozzle at ``(0, 0, H - M851 Z)``: the carriage coordinate at the endstop is ``homed_i = H - p_z +
  sqrt(L_i^2 - R^2) - adj_i``.
* ``M851 Z`` (the bed probe's offset, optional, ``probe_offset_z``): Marlin built with a bed probe homes
  to ``H - p_z``; without an ``M851`` line ``p_z = 0``.

Only ``H - adj_i`` matters to the motion: Marlin keeps its adjustments ``<= 0`` by moving the largest to 0
and ``H`` down by as much (G33), and the export does the same; it also writes the rods as their mean ``L``
and trims of zero mean (only ``L + trim_i`` matters).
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
from pkmcal.robots.linear_delta.firmware.mcodes import first_line_of, mcode_lines

#: Every settings key and its unit, in the order :meth:`Marlin.format` writes them.
SETTING_UNITS: dict[str, str] = {
    "delta_height": "mm",
    "diagonal_rod": "mm",
    "delta_radius": "mm",
    "angle_trim_a": "deg",
    "angle_trim_b": "deg",
    "angle_trim_c": "deg",
    "rod_trim_a": "mm",
    "rod_trim_b": "mm",
    "rod_trim_c": "mm",
    "endstop_a": "mm",
    "endstop_b": "mm",
    "endstop_c": "mm",
    "probe_offset_z": "mm",
}
#: Settings that may be absent: the probe offset (``M851 Z``), of a printer built with a bed probe.
OPTIONAL = frozenset({"probe_offset_z"})
#: What the export fits (the diagonal rod ``L`` and the delta height ``H`` are then re-centred).
FIT_KEYS = (
    "delta_radius",
    "angle_trim_a",
    "angle_trim_b",
    "angle_trim_c",
    "rod_trim_a",
    "rod_trim_b",
    "rod_trim_c",
    "endstop_a",
    "endstop_b",
    "endstop_c",
)
#: M665 letters of each setting, in the order :meth:`Marlin.format` writes them.
M665_LETTERS = {
    "H": "delta_height",
    "L": "diagonal_rod",
    "R": "delta_radius",
    "X": "angle_trim_a",
    "Y": "angle_trim_b",
    "Z": "angle_trim_c",
    "A": "rod_trim_a",
    "B": "rod_trim_b",
    "C": "rod_trim_c",
}
M666_LETTERS = {"X": "endstop_a", "Y": "endstop_b", "Z": "endstop_c"}
_ANGLES = ("angle_trim_a", "angle_trim_b", "angle_trim_c")
_RODS = ("rod_trim_a", "rod_trim_b", "rod_trim_c")
_ENDSTOPS = ("endstop_a", "endstop_b", "endstop_c")
#: What the M665 of a configuration must give (the firmware's compile-time defaults are unknown here).
_REQUIRED = {"H": "the delta height", "L": "the diagonal rod", "R": "the delta radius"}


class Marlin(DeltaFirmware):
    """Marlin 2.x delta kinematics (module docstring)."""

    name = "marlin"
    title = "Marlin"
    SETTING_UNITS: ClassVar[dict[str, str]] = SETTING_UNITS
    FIT_KEYS: ClassVar[tuple[str, ...]] = FIT_KEYS
    TURN_KEY: ClassVar[str | None] = "angle_trim_c"

    def settings_of(self, settings: Mapping[str, Any]) -> dict[str, float]:
        """``settings`` checked: every key of :data:`SETTING_UNITS` (``probe_offset_z`` optional), numbers."""
        return common.check_settings(settings, SETTING_UNITS, self.title, OPTIONAL)

    def delta(self, settings: Mapping[str, Any]) -> FirmwareDelta:
        """Marlin's kinematic core: towers, rods and homed carriage heights (no bed tilt)."""
        s = self.settings_of(settings)
        radius = s["delta_radius"]
        if radius <= 0.0:
            raise PkmcalError(
                f"{self.title} setting delta_radius (M665 R) must be positive, got {radius:g} mm"
            )
        rho = np.full(3, radius)
        arms = s["diagonal_rod"] + np.array([s[k] for k in _RODS])
        adj = np.array([s[k] for k in _ENDSTOPS])
        home_z = s["delta_height"] - s.get("probe_offset_z", 0.0)
        return FirmwareDelta(
            towers=common.towers(rho, np.array([s[k] for k in _ANGLES])),
            arms=arms,
            homed=home_z + common.column_heights(arms, rho, self.title) - adj,
        )

    def nominal_settings(self, robot: Robot) -> dict[str, Any]:
        """A perfect printer: rod and delta radius of the geometry, no trims; ``H`` and the endstop
        adjustments (largest 0) put the endstops where the robot's ``[firmware]`` table (or its
        ``[limits]``) homes the carriages: ``homed_i = q_home_i - h``. A ``probe_offset_z`` of the
        ``[firmware]`` table is kept."""
        g = robot.geometry
        h = -float(robot.tool[2])
        ref = self.reference(robot)
        p_z = float(ref.settings["probe_offset_z"]) if "probe_offset_z" in ref.settings else None
        column = common.column_heights(np.full(3, g.rod_length), np.full(3, g.delta_radius), self.title)
        top = ref.q_home - h - column  # H - p_z - adj_i
        settings: dict[str, Any] = {
            "delta_height": 0.0 if p_z is None else p_z,
            "diagonal_rod": float(g.rod_length),
            "delta_radius": float(g.delta_radius),
        }
        settings.update({k: 0.0 for k in (*_ANGLES, *_RODS)})
        settings.update({k: float(-v) for k, v in zip(_ENDSTOPS, top, strict=True)})
        if p_z is not None:
            settings["probe_offset_z"] = p_z
        return self.normalised(settings)

    def normalised(self, settings: Mapping[str, Any]) -> dict[str, float]:
        """The same motion with the largest endstop adjustment 0 (``H`` lowered by as much) and rod trims
        of zero mean (``L`` their mean), as Marlin keeps them."""
        s = self.settings_of(settings)
        top = max(s[k] for k in _ENDSTOPS)
        s["delta_height"] -= top
        for k in _ENDSTOPS:
            s[k] -= top
        mean = float(np.mean([s[k] for k in _RODS]))
        s["diagonal_rod"] += mean
        for k in _RODS:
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
        (K, 3) (mm, default the print cylinder), then normalised (:meth:`normalised`: the same motion,
        Marlin's sign rule)."""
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
            "endstop adjustments made <= 0 (Marlin's rule: the largest is 0, the delta height H lowered by "
            "as much) and rod trims centred on the diagonal rod L: the same motion"
        )
        return common.renormalised(self, result, settings, note)

    def export_text(self, settings: Mapping[str, Any], robot: Robot) -> str:
        """:meth:`format` of ``settings``, then the printer's current settings as ``; before:`` comments."""
        return common.export_text(self, settings, robot)

    def format(self, settings: Mapping[str, Any]) -> str:
        """``M665 H.. L.. R.. X.. Y.. Z.. A.. B.. C..`` and ``M666 X.. Y.. Z..`` (and ``M851 Z..`` when
        the settings hold a probe offset).

        Raises
        ------
        PkmcalError
            For a positive endstop adjustment, which Marlin would refuse (:meth:`normalised` gives the
            same motion without).
        """
        s = self.settings_of(settings)
        positive = [k for k in _ENDSTOPS if s[k] > 0.0]
        if positive:
            raise PkmcalError(
                "Marlin refuses endstop adjustments > 0 "
                f"({', '.join(f'{k} = {s[k]:g} mm' for k in positive)}): "
                "normalise them first (the largest to 0, the delta height lowered by as much)"
            )
        n = common.number_text
        m665 = "M665" + "".join(f" {c}{n(s[k])}" for c, k in M665_LETTERS.items())
        m666 = "M666" + "".join(f" {c}{n(s[k])}" for c, k in M666_LETTERS.items())
        out = f"{m665}\n{m666}\n"
        if "probe_offset_z" in s:
            out += f"M851 Z{n(s['probe_offset_z'])}\n"
        return out

    def read_settings(self, text: str, source: str) -> dict[str, Any]:
        """The settings of the ``M665`` / ``M666`` (and ``M851``) lines of a G-code text or of Marlin's
        ``M503`` report (``echo:  M665 ...`` lines, as a terminal shows them).

        Lines are applied in order, each letter replacing the value before it, as Marlin runs them (the
        last occurrence wins); comments (``;``) and other lines are ignored. ``M665`` must give ``H``,
        ``L`` and ``R`` somewhere; trims and endstop adjustments default to 0.

        Raises
        ------
        PkmcalError
            For a text without ``M665``, an ``M665`` without ``H``, ``L`` or ``R``, a parameter that is
            not a number, an ``M666`` offset above 0 (which Marlin refuses), or lengths in inches (a
            ``G20`` line), naming ``source`` and the line.
        """
        lines = mcode_lines(text, {665, 666, 851}, source, terminal_prefixes=True)
        inches = first_line_of(text, "G", 20, terminal_prefixes=True)
        if inches is not None:
            raise PkmcalError(
                f"{source}, line {inches}: G20 (inches): Marlin then reports lengths in inches; pkmcal reads "
                "mm (send G21, then M503 again)"
            )
        m665 = [ln for ln in lines if ln.code == 665]
        if not m665:
            raise PkmcalError(
                f"{source}: no M665 line: Marlin's delta settings are M665 H.. L.. R.. (and M666); give "
                "the printer's M503 report or the G-code that sets them"
            )
        s: dict[str, float] = {k: 0.0 for k in (*_ANGLES, *_RODS, *_ENDSTOPS)}
        seen: set[str] = set()
        for ln in lines:
            if ln.code == 665:
                for letter, key in M665_LETTERS.items():
                    if letter in ln.params:
                        s[key] = ln.number(letter, source)
                        seen.add(letter)
            elif ln.code == 666:
                for letter, key in M666_LETTERS.items():
                    if letter in ln.params:
                        v = ln.number(letter, source)
                        if v > 0.0:
                            raise PkmcalError(
                                f"{ln.where(source)}: M666 {letter}{ln.params[letter]}: Marlin refuses "
                                "endstop adjustments > 0 (it prints '?M666 offsets must be <= 0' and keeps "
                                "the previous value); lower the delta height H by the largest adjustment "
                                "and subtract it from all three"
                            )
                        s[key] = v
            elif "Z" in ln.params:
                s["probe_offset_z"] = ln.number("Z", source)
        missing = [f"{c} ({what})" for c, what in _REQUIRED.items() if c not in seen]
        if missing:
            raise PkmcalError(
                f"{m665[-1].where(source)}: M665 without {', '.join(missing)}; pkmcal needs the printer's "
                "own values (M503 reports them all)"
            )
        return {k: s[k] for k in SETTING_UNITS if k in s}

    def import_config(
        self, text: str, source: str, options: ImportOptions, probe_points: FloatArray | None = None
    ) -> FirmwareImport:
        """The printer of an ``M503`` report (or ``M665`` / ``M666`` lines) and its probe points' heights.

        As :meth:`RepRap.import_config <pkmcal.robots.linear_delta.firmware.reprap.RepRap.import_config>`:
        geometry ``tower_radius = R + effector_radius``, ``rod_length`` the mean rod ``L + trim_i``;
        ``[firmware]`` with the settings and ``q_home_mm = homed + h``; probe points are the nozzle
        positions Marlin commanded when the probe triggered (``G30`` prints the bed height, the nozzle
        height plus ``M851 Z``: with those values keep ``trigger_height = 0``).

        Raises
        ------
        PkmcalError
            For settings :meth:`read_settings` refuses, a printer the geometry refuses, or a probe point
            out of reach.
        """
        settings = self.read_settings(text, source)
        core = self.delta(settings)
        imported = common.imported_geometry(settings["delta_radius"], core.arms, None, options, source)
        robot = common.imported_robot(self, settings, core, imported)
        notes = list(imported.notes)
        if "probe_offset_z" not in settings:
            notes.append(
                f"no M851 line in {source}: no bed probe offset assumed (Marlin built with a probe homes "
                "to H - M851 Z; include the M851 line of M503 if it has one)"
            )
        if any(settings[k] != 0.0 for k in _ANGLES):
            notes.append(
                "the tower angle trims (M665 X Y Z) stay in [firmware]: the nominal geometry has its towers "
                "at 210, 330, 90 deg"
            )
        if probe_points is None:
            notes.append(f"no probe points given: {source} holds none; no heights imported")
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
