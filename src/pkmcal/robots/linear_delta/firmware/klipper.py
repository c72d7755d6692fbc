"""Klipper's delta kinematics, its ``printer.cfg`` and its saved ``[delta_calibrate]`` block.

Klipper (``klippy/kinematics/delta.py``): tower ``i`` (A, B, C) stands at
``(cos angle_i, sin angle_i) delta_radius``, angles 210, 330, 90 deg by default; carriage ``i``'s
coordinate ``s_i`` is the height of the virtual rod's upper end, the nozzle ``(x, y, z)`` is at
``arm_length_i`` from every carriage: ``s_i = z + sqrt(arm_i^2 - (x - X_i)^2 - (y - Y_i)^2)``. Homing
leaves carriage ``i`` at its *absolute endstop* ``e_i = position_endstop_i + sqrt(arm_i^2 -
delta_radius^2)`` (so ``position_endstop`` is the nozzle height at the centre with the carriages homed).
A *stable position* (``klippy/extras/delta_calibrate.py``) counts the steps of each carriage below its
endstop: ``s_i = e_i - steps_i * step_distance_i``, with ``step_distance = rotation_distance /
(full_steps_per_rotation * microsteps * gear_ratio)``.

pkmcal's joint: with the nozzle ``h`` below the effector's rod joints (``tcp = (0, 0, -h)``), a perfect
printer's carriage joint is ``q_i = s_i + h``; the import writes ``q_home_i = e_i + h`` (the imported
settings' endstops) in the robot's ``[firmware]`` table, so a stable position is the joint
``q_i = q_home_i - steps_i * step_distance_i`` whatever settings are exported later (docs/firmware.md).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from pkmcal.errors import PkmcalError, shown
from pkmcal.params import FloatArray
from pkmcal.robots.base import Robot, RobotModel
from pkmcal.robots.firmware import ExportFit, FirmwareImport, ImportOptions
from pkmcal.robots.linear_delta.complete import LinearDeltaGeometry
from pkmcal.robots.linear_delta.firmware.core import DeltaFirmware, FirmwareDelta, nozzle
from pkmcal.robots.linear_delta.firmware.fit import fit_settings
from pkmcal.robots.linear_delta.firmware.klipper_config import KlipperConfig, parse_config

TOWERS = "abc"
#: Klipper's default tower angles (deg), towers A, B, C.
DEFAULT_ANGLES = (210.0, 330.0, 90.0)
#: Klipper's ``SLOW_RATIO`` (delta.py): the build radius is cut where a tower moves 4 x this faster than XY.
SLOW_RATIO = 3.0
#: Defaults of what Klipper's files do not hold (mm), named in the import's notes.
DEFAULT_EFFECTOR_RADIUS = 40.0
DEFAULT_ROD_SPACING = 50.0
DEFAULT_NOZZLE_OFFSET = 30.0
#: Klipper's default ``full_steps_per_rotation``.
DEFAULT_FULL_STEPS = 200


def _keys(prefix: str) -> tuple[str, ...]:
    return tuple(f"{prefix}_{t}" for t in TOWERS)


ANGLE_KEYS = _keys("angle")
ARM_KEYS = _keys("arm_length")
ENDSTOP_KEYS = _keys("position_endstop")


@dataclass(frozen=True)
class StepperConfig:
    """What pkmcal reads of one ``[stepper_x]`` section."""

    step_distance: float  #: mm per (micro)step


class Klipper(DeltaFirmware):
    """Klipper's linear-delta kinematics (module docstring)."""

    name: ClassVar[str] = "klipper"
    title: ClassVar[str] = "Klipper"
    SETTING_UNITS: ClassVar[dict[str, str]] = {
        "delta_radius": "mm",
        **dict.fromkeys(ANGLE_KEYS, "deg"),
        **dict.fromkeys(ARM_KEYS, "mm"),
        **dict.fromkeys(ENDSTOP_KEYS, "mm"),
        "print_radius": "mm",
    }
    #: The export fits every value of Klipper's model (10).
    FIT_KEYS: ClassVar[tuple[str, ...]] = ("delta_radius", *ANGLE_KEYS, *ARM_KEYS, *ENDSTOP_KEYS)
    TURN_KEY: ClassVar[str | None] = "angle_c"
    #: What ``DELTA_CALIBRATE`` fits to probe heights (6), and ``DELTA_ANALYZE`` with distances (9).
    PROBE_KEYS: ClassVar[tuple[str, ...]] = ("delta_radius", "angle_a", "angle_b", *ENDSTOP_KEYS)
    EXTENDED_PROBE_KEYS: ClassVar[tuple[str, ...]] = (*PROBE_KEYS, *ARM_KEYS)

    # ------------------------------------------------------------------ kinematics and settings

    def delta(self, settings: Mapping[str, Any]) -> FirmwareDelta:
        """Tower columns, arms and absolute endstops of Klipper ``settings`` (module docstring).

        Raises
        ------
        PkmcalError
            For a missing or non-numeric key, a delta radius that is not positive, or an arm not longer
            than the delta radius (Klipper refuses both).
        """
        v = {k: _number(settings, k) for k in self.FIT_KEYS}
        radius = v["delta_radius"]
        if radius <= 0:
            raise PkmcalError(f"Klipper delta_radius must be > 0 mm, got {radius:g}")
        arms = np.array([v[k] for k in ARM_KEYS])
        for k, a in zip(ARM_KEYS, arms, strict=True):
            if a <= radius:
                raise PkmcalError(f"Klipper {k} ({a:g} mm) must be longer than delta_radius ({radius:g} mm)")
        angles = np.radians([v[k] for k in ANGLE_KEYS])
        towers = radius * np.stack([np.cos(angles), np.sin(angles)], axis=-1)
        homed = np.array([v[k] for k in ENDSTOP_KEYS]) + np.sqrt(arms**2 - radius**2)
        return FirmwareDelta(towers=towers, arms=arms, homed=homed)

    def nominal_settings(self, robot: Robot) -> dict[str, Any]:
        """A perfect printer of ``robot``: delta radius ``R - r``, arms ``L``, angles 210/330/90 deg,
        ``print_radius`` the robot's, and each ``position_endstop`` so that the carriages home where the
        robot's ``[firmware]`` table says (``q_home_i - h = position_endstop_i + sqrt(L^2 - (R - r)^2)``,
        ``h = -tcp_z``; the nozzle's x, y offset, if any, is not in Klipper's model)."""
        g: LinearDeltaGeometry = robot.geometry
        q_home = self.reference(robot).q_home
        h = -float(robot.tool[2])
        radius, arm = g.delta_radius, g.rod_length
        out: dict[str, Any] = {"delta_radius": radius, "print_radius": g.print_radius}
        for i, t in enumerate(TOWERS):
            out[f"angle_{t}"] = DEFAULT_ANGLES[i]
            out[f"arm_length_{t}"] = arm
            out[f"position_endstop_{t}"] = float(q_home[i] - h - math.sqrt(arm**2 - radius**2))
        return out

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
        """All 10 values of Klipper's model fitted over the print volume (:func:`fit_settings`)."""
        return fit_settings(
            self,
            model,
            dk,
            robot,
            self.FIT_KEYS,
            grid=grid,
            weights=weights,
            bed=bed,
            planar_motion=planar_motion,
            bed_weight=bed_weight,
        )

    # ------------------------------------------------------------------ printer.cfg

    def format(self, settings: Mapping[str, Any]) -> str:
        """``[printer]`` and ``[stepper_a|b|c]`` sections with ``key = value`` lines (6 decimals, as
        Klipper's ``SAVE_CONFIG`` writes them)."""
        return self._sections(settings, {})

    def export_text(self, settings: Mapping[str, Any], robot: Robot) -> str:
        """:meth:`format`, with the values the robot's ``[firmware]`` table holds (the printer's
        current settings) in a comment after each line that changes."""
        table = dict(robot.firmware)
        previous = {} if table.get("name") != self.name else dict(self.reference(robot).settings)
        return self._sections(settings, previous)

    def _sections(self, settings: Mapping[str, Any], previous: Mapping[str, Any]) -> str:
        self.delta(settings)  # refuse settings Klipper would refuse

        def line(config_key: str, key: str) -> str:
            value = _number(settings, key)
            text = f"{config_key} = {value:.6f}"
            if key in previous:
                try:
                    before = float(previous[key])
                except (TypeError, ValueError):
                    before = math.nan
                if f"{before:.6f}" != f"{value:.6f}":
                    text += f"  # was {before:.6f}"
            return text

        out = [
            "# Klipper delta settings fitted by pkmcal export: replace these keys in printer.cfg, and",
            "# delete them from its SAVE_CONFIG block (#*# lines) if they are there: it overrides them.",
            "[printer]",
            line("delta_radius", "delta_radius"),
        ]
        if "print_radius" in settings:
            out.append(line("print_radius", "print_radius"))
        for t in TOWERS:
            out += [
                "",
                f"[stepper_{t}]",
                line("angle", f"angle_{t}"),
                line("arm_length", f"arm_length_{t}"),
                line("position_endstop", f"position_endstop_{t}"),
            ]
        return "\n".join(out) + "\n"

    def read_settings(self, text: str, source: str) -> dict[str, Any]:
        """Klipper settings of a ``printer.cfg`` (saved block applied), with Klipper's defaults: angles
        210/330/90, ``arm_length`` and ``position_endstop`` of B and C those of A; ``print_radius`` only
        when the file has it.

        Raises
        ------
        PkmcalError
            Naming ``source``, the line and the key: no ``[printer]`` section, ``kinematics`` not
            ``delta``, a missing or non-numeric key.
        """
        return _settings(self._config(text, source))

    def _config(self, text: str, source: str) -> KlipperConfig:
        cfg = parse_config(text, source)
        if not cfg.has("printer"):
            raise PkmcalError(
                f"{source}: no [printer] section: not a Klipper printer.cfg{cfg.include_hint()}"
            )
        kin = cfg.text("printer", "kinematics")
        if kin is None:
            raise cfg.missing("printer", "kinematics")
        if kin.strip() != "delta":
            raise PkmcalError(
                f"{cfg.where('printer', 'kinematics')}: kinematics is {kin.strip()!r}; pkmcal imports delta "
                "printers only (kinematics: delta)"
            )
        return cfg

    # ------------------------------------------------------------------ import

    def import_config(
        self, text: str, source: str, options: ImportOptions, probe_points: FloatArray | None = None
    ) -> FirmwareImport:
        """The printer of a ``printer.cfg`` and the measurements of its saved ``[delta_calibrate]``.

        The robot: ``tower_radius = delta_radius + effector_radius``, ``rod_length`` the mean arm length,
        ``print_radius`` Klipper's build radius (``print_radius``, default ``delta_radius``, cut where
        Klipper cuts it), ``tcp = (0, 0, -h)``; ``effector_radius``, ``rod_spacing`` and ``h`` from
        ``options`` or the defaults (named in the notes). Its ``[firmware]`` table: ``q_home_mm = e_i +
        h``, ``step_distance_mm`` and the settings. Its ``[limits]``: from the bed (0) to the endstops.

        The measurements (module docstring for the joints): ``heightN`` / ``heightN_pos`` (the probe's
        z offset, i.e. the nozzle's height when the probe triggered, at a stable position), ``manual_heightN``
        / ``manual_heightN_pos`` (a paper test: the nozzle's height), ``distanceN`` / ``distanceN_pos1`` /
        ``distanceN_pos2`` (a distance between two nozzle positions measured on a printed object). Numbers
        are read from 0 up to the first one missing, as Klipper does.

        Raises
        ------
        PkmcalError
            Naming ``source``, the line and the key: what :meth:`read_settings` refuses, a stepper without
            ``rotation_distance`` or ``microsteps``, a stable position that is not three numbers, puts a
            carriage above its endstop or out of the arms' reach, a height or distance without its
            position(s), or a printer the linear Delta's geometry refuses.
        """
        if probe_points is not None:
            raise PkmcalError(
                f"{source}: Klipper saves its probe positions in printer.cfg; probe points are not needed"
            )
        cfg = self._config(text, source)
        settings = _settings(cfg)
        notes: list[str] = []
        if cfg.includes:
            notes.append(f"{source} includes {', '.join(cfg.includes)}; pkmcal read only this file")
        steps = np.array([_stepper(cfg, t).step_distance for t in TOWERS])
        core = self.delta(settings)
        radius = float(settings["delta_radius"])
        arms = core.arms
        effector, notes_r = _option(options.effector_radius, DEFAULT_EFFECTOR_RADIUS, "effector radius r")
        spacing, notes_s = _option(options.rod_spacing, DEFAULT_ROD_SPACING, "rod spacing")
        h, notes_h = _option(
            options.nozzle_offset, DEFAULT_NOZZLE_OFFSET, "nozzle offset h (nozzle below the rod joints)"
        )
        notes += notes_r + notes_s + notes_h
        if arms.max() - arms.min() > 0:
            notes.append(
                f"arm lengths differ ({', '.join(f'{a:.3f}' for a in arms)} mm): the robot's rod_length is "
                f"their mean {arms.mean():.3f} mm (the per-rod errors of the complete model hold the rest)"
            )
        print_radius = _print_radius(cfg, settings, options, steps, notes)
        try:
            geometry = LinearDeltaGeometry(
                tower_radius=radius + effector,
                effector_radius=effector,
                rod_length=float(arms.mean()),
                rod_spacing=spacing,
                tcp=(0.0, 0.0, -h),
                print_radius=print_radius,
            )
        except PkmcalError as exc:
            raise PkmcalError(
                f"{source}: the printer of these settings is not a linear Delta pkmcal accepts: {exc}"
            ) from exc
        q_home = core.homed + h
        table: dict[str, Any] = {
            "name": self.name,
            "q_home_mm": [float(v) for v in q_home],
            "step_distance_mm": [float(v) for v in steps],
            **settings,
        }
        robot = Robot(
            kind="linear_delta",
            geometry=geometry,
            tool=geometry.tcp,
            name=f"Klipper delta ({source})",
            joint_limits=tuple((0.0, float(v)) for v in q_home),
            firmware=table,
        )
        if options.trigger_height != 0.0:
            notes.append(
                "the trigger height option is not used: Klipper saves the probe's z offset with each height"
            )
        top = max(float(settings[f"position_endstop_{t}"]) for t in TOWERS)
        heights, hlabels = _heights(cfg, q_home, steps, notes, top)
        dist = _distances(cfg, q_home, steps, 2.0 * (radius + float(arms.max())))
        qa = np.array([d[1] for d in dist]).reshape(-1, 3)
        qb = np.array([d[2] for d in dist]).reshape(-1, 3)
        hq = np.array([q for q, _ in heights]).reshape(-1, 3)
        hz = np.array([z for _, z in heights])
        labels = [*hlabels, *(f"{d[3]}_pos1" for d in dist), *(f"{d[3]}_pos2" for d in dist)]
        q_check = np.concatenate([hq, qa, qb])
        if q_check.size:
            pos = self._reach(q_check, settings, robot, labels)
            if hz.size:
                dz = pos[: hz.size, 2] - hz
                notes.append(
                    f"{source}'s settings put the nozzle at the saved heights within "
                    f"{np.sqrt(np.mean(dz**2)):.4f} mm RMS ({np.max(np.abs(dz)):.4f} mm at most)"
                )
        if not hz.size and not dist:
            notes.append(f"{source} has no saved [delta_calibrate] measurements: the robot only is imported")
        return FirmwareImport(
            robot=robot,
            heights_q=hq,
            heights_z=hz,
            height_labels=tuple(hlabels),
            distances_qa=qa,
            distances_qb=qb,
            distances=np.array([d[0] for d in dist]),
            distance_labels=tuple(d[3] for d in dist),
            notes=tuple(notes),
        )

    def _reach(
        self, q: FloatArray, settings: Mapping[str, Any], robot: Robot, labels: list[str]
    ) -> FloatArray:
        """The firmware's nozzle at joints ``q``, or an error naming the measurement out of reach."""
        try:
            return self.nozzle_of(q, settings, robot)
        except PkmcalError:
            core = self.delta(settings)
            ref = self.reference(robot)
            for k in range(q.shape[0]):
                try:
                    nozzle(core, q[k : k + 1] - ref.q_home + core.homed)
                except PkmcalError as exc:
                    raise PkmcalError(
                        f"[delta_calibrate] {labels[k]}: its stable position puts the carriages where the "
                        f"arms cannot meet ({exc}): the steps disagree with this config's endstops and arms"
                    ) from exc
            raise


def _number(settings: Mapping[str, Any], key: str) -> float:
    if key not in settings:
        raise PkmcalError(f"Klipper settings have no {key}")
    v = settings[key]
    if isinstance(v, bool) or not isinstance(v, int | float | np.floating) or not math.isfinite(v):
        raise PkmcalError(f"Klipper setting {key} must be a finite number, got {v!r}")
    return float(v)


def _settings(cfg: KlipperConfig) -> dict[str, Any]:
    radius = cfg.number("printer", "delta_radius")
    if radius <= 0:
        raise PkmcalError(f"{cfg.where('printer', 'delta_radius')}: must be > 0 mm, got {radius:g}")
    out: dict[str, Any] = {"delta_radius": radius}
    for t in TOWERS:
        if not cfg.has(f"stepper_{t}"):
            raise PkmcalError(
                f"{cfg.source}: no [stepper_{t}] section (a delta needs stepper_a, _b and _c)"
                + cfg.include_hint()
            )
    arm_a = cfg.number("stepper_a", "arm_length")
    end_a = cfg.number("stepper_a", "position_endstop")
    for i, t in enumerate(TOWERS):
        sec = f"stepper_{t}"
        out[f"angle_{t}"] = cfg.number(sec, "angle", DEFAULT_ANGLES[i])
        arm = cfg.number(sec, "arm_length", arm_a)
        if arm <= radius:
            raise PkmcalError(
                f"{cfg.where(sec, 'arm_length')}: {arm:g} mm must be longer than delta_radius ({radius:g} mm)"
            )
        out[f"arm_length_{t}"] = arm
        out[f"position_endstop_{t}"] = cfg.number(sec, "position_endstop", end_a)
    if cfg.option("printer", "print_radius") is not None:
        pr = cfg.number("printer", "print_radius")
        if pr <= 0:
            raise PkmcalError(f"{cfg.where('printer', 'print_radius')}: must be > 0 mm, got {pr:g}")
        out["print_radius"] = pr
    return out


def _stepper(cfg: KlipperConfig, tower: str) -> StepperConfig:
    sec = f"stepper_{tower}"
    rotation = cfg.number(sec, "rotation_distance")
    if rotation <= 0:
        raise PkmcalError(f"{cfg.where(sec, 'rotation_distance')}: must be > 0 mm, got {rotation:g}")
    micro = cfg.number(sec, "microsteps")
    full = cfg.number(sec, "full_steps_per_rotation", DEFAULT_FULL_STEPS)
    for key, v in (("microsteps", micro), ("full_steps_per_rotation", full)):
        if v < 1 or v != int(v):
            raise PkmcalError(f"{cfg.where(sec, key)}: must be a whole number >= 1, got {v:g}")
    if full % 4:
        raise PkmcalError(
            f"{cfg.where(sec, 'full_steps_per_rotation')}: must be a multiple of 4, got {full:g}"
        )
    gear = 1.0
    text = cfg.text(sec, "gear_ratio")
    if text is not None and text.strip():
        for part in text.split(","):
            pieces = part.split(":")
            try:
                g1, g2 = (float(pc) for pc in pieces)
            except ValueError:
                raise PkmcalError(
                    f"{cfg.where(sec, 'gear_ratio')}: expected ratios like '5:1' or '57:11, 2:1', "
                    f"got {shown(text)}"
                ) from None
            if not (g1 > 0 and g2 > 0 and math.isfinite(g1 / g2)):
                raise PkmcalError(
                    f"{cfg.where(sec, 'gear_ratio')}: ratios must be positive, got {shown(text)}"
                )
            gear *= g1 / g2
    return StepperConfig(step_distance=rotation / (full * micro * gear))


def _option(value: float | None, default: float, what: str) -> tuple[float, list[str]]:
    if value is None:
        return default, [
            f"{what}: {default:g} mm assumed (not in Klipper's config; only the complete model uses it)"
        ]
    if not (math.isfinite(value) and value > 0):
        raise PkmcalError(f"the {what} must be a finite number > 0 mm, got {value!r}")
    return float(value), []


def _print_radius(
    cfg: KlipperConfig,
    settings: Mapping[str, Any],
    options: ImportOptions,
    steps: FloatArray,
    notes: list[str],
) -> float:
    """Klipper's build radius (delta.py): ``min(print_radius, min arm - radius, the slow-ratio limit)``."""
    radius = float(settings["delta_radius"])
    if "print_radius" in settings:
        wanted = float(settings["print_radius"])
    elif options.print_radius is not None:
        wanted = float(options.print_radius)
        if not (math.isfinite(wanted) and wanted > 0):
            raise PkmcalError(
                f"the print radius must be a finite number > 0 mm, got {options.print_radius!r}"
            )
    else:
        wanted = radius
        notes.append(f"print radius: Klipper's default, the delta radius ({radius:g} mm)")
    arm = min(float(settings[k]) for k in ARM_KEYS)
    half = 0.5 * float(steps.min())
    ratio = 4.0 * SLOW_RATIO
    slow = ratio * math.sqrt(arm**2 / (ratio**2 + 1.0) - half**2) + half - radius
    limit = min(arm - radius, slow)
    if wanted > limit:
        notes.append(
            f"print radius {wanted:g} mm cut to {limit:.3f} mm, Klipper's build radius for these arms"
        )
        wanted = limit * (1.0 - 1e-9)
    return wanted


def _stable(cfg: KlipperConfig, key: str, q_home: FloatArray, steps: FloatArray) -> FloatArray:
    """Joints (3,) of the stable position ``key`` of ``[delta_calibrate]``."""
    text = cfg.text("delta_calibrate", key)
    if text is None:
        raise cfg.missing("delta_calibrate", key)
    parts = text.split(",")
    try:
        s = np.array([float(v) for v in parts])
    except ValueError:
        s = np.empty(0)
    if s.shape != (3,) or not np.all(np.isfinite(s)):
        raise PkmcalError(
            f"{cfg.where('delta_calibrate', key)}: a stable position is 3 step counts 'a,b,c', "
            f"got {shown(text)}"
        )
    if np.any(s < 0):
        i = int(np.argmax(s < 0))
        raise PkmcalError(
            f"{cfg.where('delta_calibrate', key)}: tower {'ABC'[i]} is {s[i]:g} steps below its endstop, "
            "which puts the carriage above the endstop: the steps disagree with the endstop"
        )
    out: FloatArray = q_home - s * steps
    return out


def _heights(
    cfg: KlipperConfig, q_home: FloatArray, steps: FloatArray, notes: list[str], top: float
) -> tuple[list[tuple[FloatArray, float]], list[str]]:
    """The saved heights and their joints; a height beyond the printer's travel (``|z| > top``, the
    highest ``position_endstop``: the nozzle's height at home) is refused, naming the file, line and key."""
    out: list[tuple[FloatArray, float]] = []
    labels: list[str] = []
    for prefix in ("manual_height", "height"):
        k = 0
        while cfg.option("delta_calibrate", f"{prefix}{k}") is not None:
            z = cfg.number("delta_calibrate", f"{prefix}{k}")
            if abs(z) > top:
                raise PkmcalError(
                    f"{cfg.where('delta_calibrate', f'{prefix}{k}')}: {prefix}{k} = {z:g} mm is not a "
                    f"plausible height: the nozzle's height above the bed when the probe triggered (the "
                    f"probe's z_offset) or a manual height, within the printer's {top:g} mm of travel "
                    "(position_endstop)"
                )
            out.append((_stable(cfg, f"{prefix}{k}_pos", q_home, steps), z))
            labels.append(f"{prefix}{k}")
            k += 1
        later = [
            key
            for key in cfg.sections.get("delta_calibrate", {})
            if key.startswith(prefix)
            and not key.endswith("_pos")
            and key[len(prefix) :].isdigit()
            and int(key[len(prefix) :]) > k
        ]
        if later:
            notes.append(
                f"[delta_calibrate] {', '.join(sorted(later))} after the missing {prefix}{k} ignored, "
                "as Klipper does"
            )
    return out, labels


def _distances(
    cfg: KlipperConfig, q_home: FloatArray, steps: FloatArray, span: float
) -> list[tuple[float, FloatArray, FloatArray, str]]:
    """The saved distances and the joints of their ends; one that is not > 0 or longer than ``span`` (the
    machine's width: twice the delta radius and the longest arm) is refused, naming the key."""
    out: list[tuple[float, FloatArray, FloatArray, str]] = []
    k = 0
    while cfg.option("delta_calibrate", f"distance{k}") is not None:
        d = cfg.number("delta_calibrate", f"distance{k}")
        if d <= 0:
            raise PkmcalError(
                f"{cfg.where('delta_calibrate', f'distance{k}')}: a distance must be > 0 mm, got {d:g}"
            )
        if d > span:
            raise PkmcalError(
                f"{cfg.where('delta_calibrate', f'distance{k}')}: distance{k} = {d:g} mm is not a plausible "
                f"distance: longer than the printer is wide ({span:g} mm, twice the delta radius and the arm)"
            )
        for end in ("pos1", "pos2"):
            if cfg.option("delta_calibrate", f"distance{k}_{end}") is None:
                raise PkmcalError(
                    f"{cfg.where('delta_calibrate', f'distance{k}')}: distance{k}_{end} is missing (a "
                    "distance needs the stable positions of both its ends)"
                )
        qa = _stable(cfg, f"distance{k}_pos1", q_home, steps)
        qb = _stable(cfg, f"distance{k}_pos2", q_home, steps)
        out.append((d, qa, qb, f"distance{k}"))
        k += 1
    return out
