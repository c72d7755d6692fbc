"""The contract of a controller firmware (issue 11): its kinematics, its settings, import and export.

A printer's firmware (Klipper, RepRapFirmware, Marlin) runs a kinematic model smaller than pkmcal's (the
linear Delta's: :class:`~pkmcal.robots.linear_delta.firmware.core.FirmwareDelta`). A :class:`Firmware`
maps its own settings (the values in its config: delta radius, tower angles, rod lengths, endstops, ...)
onto that core, writes them in its own syntax, reads them from a config file's text, says where it sends
the joints for a target and where it believes the tool is (:meth:`Firmware.joints_of`,
:meth:`Firmware.nozzle_of`), and what its print volume is (:meth:`Firmware.print_volume`). A kind's
firmware module implements it (its core, its print volume); this module holds what is shared: the export
fit over the print volume (:func:`export_fit`), its scores (:func:`error_summary`), and the tie between
the firmware's joint coordinate and pkmcal's (:class:`FirmwareReference`).

The joints: the firmware homes each carriage to its endstop, where its carriage coordinate is
``homed_i`` (Klipper's "absolute endstop"), and counts steps below it; the physical carriage is then at
pkmcal's joint ``q_i = q_home_i - steps_i * step_distance_i``. So for a firmware carriage coordinate
``s_i``, ``q_i = s_i - homed_i + q_home_i`` (:meth:`Firmware.joints_of`), whatever the settings: changing
an endstop setting changes ``homed_i`` and so where a target sends the carriage, not where a step count
puts it. ``q_home`` comes from the robot file's ``[firmware]`` table (:meth:`FirmwareReference.of_robot`),
written by ``pkmcal import``.

This module is shared by the kinds (like :mod:`pkmcal.robots.base`); a kind lists its firmware in its
:class:`~pkmcal.robots.base.Kind` (``firmware``), and generic code (the CLI, the file readers) reaches them
only through the registry.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from pkmcal.errors import PkmcalError
from pkmcal.params import FloatArray, ParameterLayout, as_points
from pkmcal.robots.base import Robot, RobotModel

#: Height of the print volume of the export fit when none is given (mm above the bed): the part of the
#: volume where most prints are, and where every printer of the kind reaches the whole print disc.
DEFAULT_HEIGHT_MM = 100.0
#: Internal unit and factor (internal = factor x shown) of each settings unit.
UNIT_FACTORS: dict[str, tuple[str, float]] = {
    "mm": ("mm", 1.0),
    "deg": ("rad", math.pi / 180.0),
    "%": ("1", 0.01),
    "1": ("1", 1.0),
}


@dataclass(frozen=True)
class FirmwareReference:
    """What ties a firmware's carriage coordinate to pkmcal's joints (the robot file's ``[firmware]``).

    Attributes
    ----------
    name : str
        The firmware (``"klipper"``, ``"reprap"``, ``"marlin"``).
    q_home : ndarray, shape (3,)
        pkmcal's joints with the carriages at their endstops (mm).
    step_distance : ndarray, shape (3,)
        Carriage travel per step (mm), where known (import), else ``nan``.
    settings : mapping
        The firmware's settings the joints were computed with (its own keys), for reports and diffs.
    """

    name: str
    q_home: FloatArray
    step_distance: FloatArray = field(default_factory=lambda: np.full(3, np.nan))
    settings: Mapping[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class FirmwareImport:
    """What ``pkmcal import`` reads from a firmware's files (plain arrays; the CLI writes the files).

    Attributes
    ----------
    robot : Robot
        The nominal robot, with its ``[firmware]`` table (``firmware``) set.
    heights_q : ndarray, shape (H, 3)
        Joints (mm) of each probed point.
    heights_z : ndarray, shape (H,)
        Height of the surface the nozzle (or the probe) touched there (mm): the probe's trigger offset
        for a probe, 0 for a paper test on the bed.
    height_labels : tuple of str, length H
    distances_qa, distances_qb : ndarray, shape (D, 3)
        Joints (mm) of the two ends of each measured distance.
    distances : ndarray, shape (D,)
        The measured distances (mm).
    distance_labels : tuple of str, length D
    notes : tuple of str
        What the import assumed (values not in the firmware's files) or noticed, to be shown to the user.
    """

    robot: Robot
    heights_q: FloatArray
    heights_z: FloatArray
    height_labels: tuple[str, ...] = ()
    distances_qa: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    distances_qb: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    distances: FloatArray = field(default_factory=lambda: np.zeros(0))
    distance_labels: tuple[str, ...] = ()
    notes: tuple[str, ...] = ()


@dataclass(frozen=True)
class ImportOptions:
    """What a firmware's files do not hold about the printer, for ``pkmcal import`` (mm).

    ``None`` is the import's documented default, named in :attr:`FirmwareImport.notes`: only the
    complete model depends on these (the classical one sees the delta radius ``R - r`` and the nozzle).

    Attributes
    ----------
    effector_radius : float or None
        ``r``: effector centre to the midpoint of a rod pair's joints.
    rod_spacing : float or None
        Full distance between the two rods of a pair.
    nozzle_offset : float or None
        ``h``: the nozzle below the effector's rod joints (``tcp = (0, 0, -h)``).
    print_radius : float or None
        Radius of the printable disc, where the firmware's files do not give it.
    trigger_height : float
        Height of the surface at the probed points (the probe's trigger offset when the firmware's
        heights are nozzle heights at the trigger), mm.
    """

    effector_radius: float | None = None
    rod_spacing: float | None = None
    nozzle_offset: float | None = None
    print_radius: float | None = None
    trigger_height: float = 0.0


@dataclass(frozen=True)
class ExportFit:
    """The firmware settings that best reproduce an identified robot, and what they leave.

    Attributes
    ----------
    settings : mapping
        The firmware's settings (its own keys and units, as :meth:`Firmware.format` writes them).
    layout : ParameterLayout
        The parameters fitted (internal units).
    values, std : ndarray, shape (p,)
        Their fitted values and, where the fit determines them, standard deviations (``nan`` otherwise).
    grid : ndarray, shape (K, 3)
        The nozzle targets of the fit over the print volume (mm).
    error : ndarray, shape (K, 3)
        Where the identified robot puts the nozzle minus the target, with the fitted settings (mm).
    notes : tuple of str
    """

    settings: Mapping[str, Any]
    layout: ParameterLayout
    values: FloatArray
    std: FloatArray
    grid: FloatArray
    error: FloatArray
    notes: tuple[str, ...] = ()

    @property
    def rms_mm(self) -> float:
        """RMS nozzle error over the grid (mm)."""
        return float(np.sqrt(np.mean(np.sum(self.error**2, axis=1))))

    @property
    def max_mm(self) -> float:
        """Largest nozzle error over the grid (mm)."""
        return float(np.max(np.linalg.norm(self.error, axis=1)))


#: The export's weights of the x, y and z nozzle error for a calibration that saw heights only: it knows
#: where the nozzle is in z, not in x and y, so the export matches its heights and keeps x, y close to it
#: as a tie-break (``Firmware.fit``, ``weights``).
HEIGHTS_ONLY_WEIGHTS = (1e-2, 1e-2, 1.0)
#: The export's weights of the x, y and z nozzle error for a calibration that saw x and y too (positions or
#: distances). The firmware's values cannot follow a printer with per-rod errors; what they leave is split
#: between the heights (every layer, and the first) and the printed shapes' XY by these weights. Measured on
#: simulated printers identified from a tracker (``bench/bench_side_by_side.py``, medians of 8): equal
#: weights left heights over the volume worse than the firmware's own 7-point probe fit (0.071 against 0.066
#: mm, seeds 0-7; 0.063 against 0.060 on seeds 8-15), z weighted 3 leaves 0.056 and 0.050, with XY 0.145 and
#: 0.161 mm against the firmware's 0.291 and 0.284.
XY_SEEN_WEIGHTS = (1.0, 1.0, 3.0)


class Firmware(abc.ABC):
    """One controller firmware of a kind: its settings, its kinematics, its files.

    Subclasses set :attr:`name` and :attr:`title` and implement the abstract methods; the settings are a
    mapping of the firmware's own keys (``delta_radius``, ``angle_a``, ... for Klipper) to values in the
    units its config uses (mm and degrees), exactly what :meth:`format` writes.
    """

    #: The firmware's name on the command line.
    name: ClassVar[str]
    #: Its name in messages (``"Klipper"``, ``"RepRapFirmware"``, ``"Marlin"``).
    title: ClassVar[str]
    #: Unit of every settings key, as the firmware's config writes it: ``"mm"``, ``"deg"``, ``"%"`` or
    #: ``"1"`` (settings are flat scalar keys, per tower ``angle_a``, ``arm_length_a``, ...). The export
    #: fit works in the internal units (mm, rad, and ratios for ``"%"`` and ``"1"``).
    SETTING_UNITS: ClassVar[Mapping[str, str]]
    #: The settings keys the export fit (:meth:`fit`) adjusts; the others keep their nominal values.
    FIT_KEYS: ClassVar[tuple[str, ...]]
    #: The tower angle that, moved with the others, turns the whole print: kept at its value when the
    #: export leaves the print's motion in the bed plane free (``planar_motion``), as the firmware's own
    #: calibration keeps it (Klipper's ``angle_c``).
    TURN_KEY: ClassVar[str | None] = None
    #: Optional bounds ``(low, high)`` of settings keys, in the settings' own units, that the fits respect
    #: (a value that ends on a bound is named in the fit's notes). Keys not listed are free.
    SETTING_BOUNDS: ClassVar[Mapping[str, tuple[float, float]]] = {}

    @abc.abstractmethod
    def nominal_settings(self, robot: Robot) -> dict[str, Any]:
        """The settings of a perfect printer of ``robot``'s nominal geometry and ``[firmware]`` table."""

    @abc.abstractmethod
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
        """The settings that make this firmware move the identified robot's nozzle closest to its targets
        over the print volume (least squares on a grid); ``model`` is bound to ``robot``; ``grid`` (K, 3)
        the targets (mm), default :meth:`print_volume` of ``robot``; ``weights`` (3,) those of the
        x, y and z nozzle error (default equal; see the kind's ``fit_settings``); ``bed`` (3,) an
        identified bed plane ``(height mm, dz/dx, dz/dy)`` the targets are heights above; ``planar_motion``
        leaves a rigid motion of the whole print in the bed plane free (a calibration that saw no position
        cannot place it: see the kind's ``fit_settings``); ``bed_weight`` weights the first layer's
        heights (the grid's ``z = 0`` targets) against the rest."""

    @abc.abstractmethod
    def format(self, settings: Mapping[str, Any]) -> str:
        """The settings as the text to paste into the firmware's configuration."""

    @abc.abstractmethod
    def read_settings(self, text: str, source: str) -> dict[str, Any]:
        """The settings in the text of one of the firmware's configuration files (Klipper's
        ``printer.cfg`` with its saved block; the ``M665`` / ``M666`` lines of a ``config.g``,
        ``config-override.g`` or Marlin's ``M503`` output); errors name ``source`` and the key or line."""

    @abc.abstractmethod
    def import_config(
        self, text: str, source: str, options: ImportOptions, probe_points: FloatArray | None = None
    ) -> FirmwareImport:
        """A robot (with its ``[firmware]`` table) and the measurements the firmware saved or took.

        ``text`` is a configuration file's content (``source`` names it in errors); ``probe_points``
        (K, 3), for a firmware that saves no probe positions of its own, are nozzle positions
        ``(x, y, measured height)`` (mm) reported by the firmware with these settings.
        """

    def export_text(self, settings: Mapping[str, Any], robot: Robot) -> str:
        """The text ``pkmcal export`` prints: :meth:`format` of ``settings``, then the settings the
        printer runs now (the robot's ``[firmware]`` table, when it is this firmware's) as comments.

        A firmware may override this to put the previous values beside the new ones.
        """
        text = self.format(settings)
        previous = _previous_settings(self, robot)
        if not previous:
            return text
        lines = [f"# before: {key} = {_fmt_setting(value)}" for key, value in previous.items()]
        return text.rstrip("\n") + "\n" + "\n".join(lines) + "\n"

    def reference(self, robot: Robot) -> FirmwareReference:
        """The robot's :class:`FirmwareReference`: its ``[firmware]`` table, or the default for a robot
        without one (:func:`reference_of`)."""
        return reference_of(robot, self)

    @abc.abstractmethod
    def joints_of(self, x: ArrayLike, settings: Mapping[str, Any], robot: Robot) -> FloatArray:
        """pkmcal joints (N, n_joints) this firmware commands for tool targets ``x`` (N, 3) (mm)."""

    @abc.abstractmethod
    def nozzle_of(self, q: ArrayLike, settings: Mapping[str, Any], robot: Robot) -> FloatArray:
        """Where this firmware believes the tool is (N, 3) (mm) with the joints at ``q``."""

    @abc.abstractmethod
    def print_radius(self, robot: Robot) -> float:
        """Radius of ``robot``'s print volume (mm): the cylinder the export fits over."""

    @abc.abstractmethod
    def print_volume(
        self, robot: Robot, *, height: float | None = None, radius: float | None = None
    ) -> FloatArray:
        """Tool targets (K, 3) (mm) filling ``robot``'s print volume from the bed ``z = 0`` to ``height``
        (default :data:`DEFAULT_HEIGHT_MM`) within ``radius`` (default :meth:`print_radius`), the bed
        level among them (the flatness of :func:`error_summary` is read on it)."""


def reference_of(robot: Robot, firmware: Firmware) -> FirmwareReference:
    """The :class:`FirmwareReference` of ``robot`` for ``firmware``.

    From the robot file's ``[firmware]`` table (``q_home_mm``, optional ``step_distance_mm``, and the
    firmware's settings under their own keys); for a robot without one, the carriages home at the top of
    their ``[limits]`` (``q_home = q_max``).

    Raises
    ------
    PkmcalError
        For a table of another firmware, a ``q_home_mm`` that is not 3 finite numbers, or a robot with
        neither a ``[firmware]`` table nor ``[limits]``.
    """
    table = dict(robot.firmware)
    if table:
        name = table.get("name")
        if name != firmware.name:
            raise PkmcalError(
                f"the robot's [firmware] table is for {name!r}, not {firmware.name!r}: its joints are tied "
                f"to that firmware's carriage coordinates (import the {firmware.title} configuration instead)"
            )
        q_home = _three(table.get("q_home_mm"), "firmware.q_home_mm")
        sd = table.get("step_distance_mm")
        step = np.full(3, np.nan) if sd is None else _three(sd, "firmware.step_distance_mm")
        settings = {k: v for k, v in table.items() if k not in ("name", "q_home_mm", "step_distance_mm")}
        return FirmwareReference(name=firmware.name, q_home=q_home, step_distance=step, settings=settings)
    if robot.joint_limits is None:
        raise PkmcalError(
            "the robot file has neither a [firmware] table nor [limits]: pkmcal cannot tie the firmware's "
            "carriage positions to its joints (give q_home_mm in [firmware], or q_max_mm in [limits] where "
            "the carriages home)"
        )
    return FirmwareReference(name=firmware.name, q_home=np.array([hi for _, hi in robot.joint_limits]))


def _previous_settings(firmware: Firmware, robot: Robot) -> dict[str, Any]:
    """The settings of the robot's ``[firmware]`` table when it is ``firmware``'s, else none."""
    table = dict(robot.firmware)
    if table.get("name") != firmware.name:
        return {}
    return {k: v for k, v in table.items() if k not in ("name", "q_home_mm", "step_distance_mm")}


def _fmt_setting(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.6f}"
    return str(value)


def _three(value: object, key: str) -> FloatArray:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        a = np.empty(0)
    if a.shape != (3,) or not np.all(np.isfinite(a)) or isinstance(value, str):
        raise PkmcalError(f"robot file: {key} must be a list of 3 finite numbers (mm), got {value!r}")
    return a


@dataclass(frozen=True)
class ErrorSummary:
    """What a firmware's settings leave of the nozzle error over the print volume (mm).

    Attributes
    ----------
    max_mm, rms_mm : float
        Largest and RMS length of the nozzle error over every grid point.
    xy_max_mm, xy_rms_mm : float
        The same for its horizontal part (dimensional accuracy).
    z_max_mm, z_rms_mm : float
        The same for its vertical part, over the whole volume.
    flatness_max_mm, flatness_rms_mm : float
        Largest ``|z error|`` and its RMS over the bed plane ``z = 0`` (the first layer).
    flatness_range_mm : float
        Highest minus lowest z error over the bed plane (the first layer's peak to valley).
    points, bed_points : int
        Grid points, and those on the bed plane.
    """

    max_mm: float
    rms_mm: float
    xy_max_mm: float
    xy_rms_mm: float
    z_max_mm: float
    z_rms_mm: float
    flatness_max_mm: float
    flatness_rms_mm: float
    flatness_range_mm: float
    points: int
    bed_points: int


def error_summary(grid: ArrayLike, error: ArrayLike) -> ErrorSummary:
    """:class:`ErrorSummary` of nozzle errors ``error`` (K, 3) at targets ``grid`` (K, 3) (mm).

    Raises
    ------
    PkmcalError
        For shapes that differ, or a grid without points on the bed plane ``z = 0``.
    """
    g = as_points(grid, "grid")
    e = as_points(error, "nozzle errors")
    if g.shape != e.shape:
        raise PkmcalError(f"grid {g.shape} and errors {e.shape} must have the same shape")
    bed = np.abs(g[:, 2]) <= 1e-9
    if not np.any(bed):
        raise PkmcalError("the grid has no point on the bed plane z = 0: the flatness is not defined")
    n = np.linalg.norm(e, axis=1)
    xy = np.linalg.norm(e[:, :2], axis=1)
    z = e[:, 2]
    zb = z[bed]
    return ErrorSummary(
        max_mm=float(n.max()),
        rms_mm=float(np.sqrt(np.mean(n**2))),
        xy_max_mm=float(xy.max()),
        xy_rms_mm=float(np.sqrt(np.mean(xy**2))),
        z_max_mm=float(np.abs(z).max()),
        z_rms_mm=float(np.sqrt(np.mean(z**2))),
        flatness_max_mm=float(np.abs(zb).max()),
        flatness_rms_mm=float(np.sqrt(np.mean(zb**2))),
        flatness_range_mm=float(zb.max() - zb.min()),
        points=int(g.shape[0]),
        bed_points=int(bed.sum()),
    )


#: Weight of the first layer's heights (the grid's bed-plane targets) against each other target's error in
#: the export (:func:`export_fit`): the first layer is what a firmware's own calibration makes flat, and
#: what a print shows first. Measured on simulated printers identified from a tracker
#: (bench/bench_side_by_side.py): 10 brings the exported first layer from 0.062 to 0.050 mm (median of 6)
#: for 0.005 mm more XY error.
DEFAULT_BED_WEIGHT = 10.0
#: The export's grid shrinks by this factor of the print radius at a time where the fitted settings cannot
#: reach its edge (:func:`export_fit`), down to :data:`MIN_COVERED_FRACTION` of it.
SHRINK_STEP = 0.05
MIN_COVERED_FRACTION = 0.5
#: Words of the kinematics' errors that say a target is beyond the arms' or the rods' reach (the firmware's
#: closed forms, the identified robot's models): only such a failure shrinks the export's grid.
REACH_WORDS = ("out of reach", "cannot meet", "no effector position", "out of its workspace")


@dataclass(frozen=True)
class ExportResult:
    """An export fit (:func:`export_fit`) and how much of the print volume it covered.

    Attributes
    ----------
    fit : ExportFit
    radius_mm, print_radius_mm : float
        Radius of the grid the fit covered, and the robot's print radius (mm).
    height_mm : float
        Top of the grid above the bed (mm).
    notes : tuple of str
        The fit's notes, and one saying how much of the print radius was covered when it was shrunk.
    """

    fit: ExportFit
    radius_mm: float
    print_radius_mm: float
    height_mm: float
    notes: tuple[str, ...]

    @property
    def covered_fraction(self) -> float:
        """``radius_mm / print_radius_mm``."""
        return self.radius_mm / self.print_radius_mm


def export_fit(
    firmware: Firmware,
    model: RobotModel,
    dk: ArrayLike,
    robot: Robot,
    *,
    height: float | None = None,
    weights: ArrayLike | None = None,
    bed: ArrayLike | None = None,
    planar_motion: bool = False,
    bed_weight: float = DEFAULT_BED_WEIGHT,
) -> ExportResult:
    """:meth:`Firmware.fit` over the print volume the printer can reach with the settings it writes.

    The fit runs over the firmware's :meth:`~Firmware.print_volume` of the robot's print radius; where a
    target at the edge is out of reach (of the firmware's arms with the settings on the way, or of the
    identified robot), the grid's radius shrinks by :data:`SHRINK_STEP` of the print radius and the fit
    runs again, down to :data:`MIN_COVERED_FRACTION`. The result says how much of the radius it covered.

    Parameters
    ----------
    firmware, model, dk, robot
        As :meth:`Firmware.fit`.
    height : float, optional
        Top of the print volume above the bed (mm), default :data:`DEFAULT_HEIGHT_MM`.
    weights, bed, planar_motion
        As :meth:`Firmware.fit`.
    bed_weight : float
        As :meth:`Firmware.fit`, default :data:`DEFAULT_BED_WEIGHT`.

    Raises
    ------
    PkmcalError
        For a bad height, or when the fit fails even over half the print radius (the first failure's
        message, and the radius tried last).
    """
    h = DEFAULT_HEIGHT_MM if height is None else float(height)
    full = firmware.print_radius(robot)
    first: PkmcalError | None = None
    steps = round((1.0 - MIN_COVERED_FRACTION) / SHRINK_STEP)
    for k in range(steps + 1):
        radius = full * (1.0 - k * SHRINK_STEP)
        grid = firmware.print_volume(robot, height=h, radius=radius)
        try:
            fit = firmware.fit(
                model,
                dk,
                robot,
                grid=grid,
                weights=weights,
                bed=bed,
                planar_motion=planar_motion,
                bed_weight=bed_weight,
            )
        except PkmcalError as exc:
            if not any(word in str(exc) for word in REACH_WORDS):
                raise  # not the edge's reach: a smaller grid would fail the same way
            first = first or exc
            continue
        notes = list(fit.notes)
        if k:
            notes.append(
                f"the fit covers the print radius to {radius:.1f} mm of {full:g} mm "
                f"({100 * radius / full:.0f} %): over the full radius it failed ({first})"
            )
        return ExportResult(fit=fit, radius_mm=radius, print_radius_mm=full, height_mm=h, notes=tuple(notes))
    raise PkmcalError(
        f"the {firmware.title} export fit failed over the print volume (radius {full:g} mm, "
        f"z 0-{h:g} mm) and over {100 * MIN_COVERED_FRACTION:.0f} % of its radius: {first}"
    )
