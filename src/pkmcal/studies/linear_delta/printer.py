"""From probe data to firmware, on a simulated printer (issue 11: ``pkmcal reproduce printer``).

A linear Delta printer with per-rod errors (the 54 complete errors of
:mod:`pkmcal.robots.linear_delta.complete`) is measured the ways printer owners and integrators can:

* **probe heights** at the firmware's usual pattern (Klipper's ``DELTA_CALIBRATE``: the centre and six
  points at 95 .. 70 % of the probe radius) and at a denser one (hexagonal rings over the bed): the nozzle
  touches the bed, ``z = 0``, with the probe's repeatability as noise;
* **distances** on a printed calibration object (Klipper's ``DELTA_ANALYZE`` object: six radial and six
  outer 65 mm spans), measured with calipers: the firmware printed its corners with its current settings,
  so their joints are the firmware's, and the distances are those of the real printer's nozzle;
* **nozzle positions and effector orientations** with a tracker, at poses spread over the print volume.

Each data set is identified (:func:`pkmcal.identification.workflow.identify`) with the classical
(virtual-rod) model or the complete one, and every calibration is exported to each firmware
(:meth:`pkmcal.robots.firmware.Firmware.fit`, the least-squares fit of the firmware's own values over the
print volume). The firmware's own 6-value fit of the probe heights (Klipper's ``DELTA_CALIBRATE``,
:func:`pkmcal.robots.linear_delta.firmware.fit.fit_probe`) is the baseline. What each export leaves is
measured on the simulated printer: the firmware, with the exported values, commands joints for targets over
the print volume, and the real printer's nozzle lands where its complete model puts it. Last, the G-code
filter's pre-distortion (:mod:`pkmcal.predistortion`): the firmware fed ``x'`` commands the calibration's
compensated joints, and what is left is the calibration's own accuracy.

Pure computation; :mod:`pkmcal.cli` prints the table and writes ``summary.json``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from pkmcal.data import Distances, Heights, Measurements
from pkmcal.errors import PkmcalError
from pkmcal.identification.calibration import Calibration
from pkmcal.identification.firmware_export import export_calibration
from pkmcal.identification.workflow import Validation, identify
from pkmcal.params import FloatArray
from pkmcal.robots import as_model, get_kind
from pkmcal.robots.base import Robot
from pkmcal.robots.firmware import Firmware, error_summary
from pkmcal.robots.linear_delta.complete import LinearDeltaGeometry
from pkmcal.robots.linear_delta.firmware.core import print_volume_grid
from pkmcal.robots.linear_delta.firmware.fit import fit_probe
from pkmcal.simulation import random_errors, simulate_measurements, workspace_joints

#: The firmware, in table order.
FIRMWARE = ("klipper", "reprap", "marlin")

#: Klipper's calibration object (``docs/prints/calibrate_size.stl``): the pillars' angles (deg), the outer
#: pillars' radius and the ridge's offset (mm), as ``klippy/extras/delta_calibrate.py`` describes it.
OBJECT_ANGLES_DEG = (210.0, 270.0, 330.0, 30.0, 90.0, 150.0)
OBJECT_OUTER_RADIUS = 65.0
OBJECT_RIDGE = 4.5
#: Klipper's default probe pattern: the centre and six points at 90 + 60 k deg, at these fractions of the
#: probe radius.
KLIPPER_SCATTER = (0.95, 0.90, 0.85, 0.70, 0.75, 0.80)


@dataclass(frozen=True)
class PrinterStudyConfig:
    """The simulated printer and its measurements.

    Attributes
    ----------
    seed : int
        Seed of the errors, poses and noise.
    errors_mm, errors_deg, errors_ratio : float
        Std of the complete errors: lengths and offsets (mm), the towers' tilts (deg), the joint scales.
    probe_radius : float
        Klipper's ``[delta_calibrate] radius`` (mm).
    dense_rings : int
        Rings of the dense hexagonal probe pattern (``1 + 3 n (n + 1)`` points) out to ``probe_radius``.
    probe_noise_mm, distance_noise_mm, tracker_noise_mm, tracker_noise_deg : float
        Measurement noise: probe repeatability, calipers, tracker (position, orientation).
    poses : int
        Tracker poses.
    print_height : float
        Top of the evaluated print volume (mm above the bed).
    """

    seed: int = 0
    errors_mm: float = 0.1
    errors_deg: float = 0.05
    errors_ratio: float = 1e-4
    probe_radius: float = 100.0
    dense_rings: int = 4
    probe_noise_mm: float = 0.005
    distance_noise_mm: float = 0.02
    tracker_noise_mm: float = 0.01
    tracker_noise_deg: float = 0.002
    poses: int = 60
    print_height: float = 100.0


def printer_robot() -> Robot:
    """The study's printer: the kit printer's nominal geometry, carriages homing at 600 mm."""
    g = LinearDeltaGeometry()
    return Robot(kind="linear_delta", geometry=g, tool=g.tcp, joint_limits=((0.0, 600.0),) * 3)


def klipper_pattern(radius: float) -> FloatArray:
    """Klipper's ``DELTA_CALIBRATE`` points (7, 2) (mm) for probe radius ``radius``."""
    pts = [(0.0, 0.0)]
    for k, s in enumerate(KLIPPER_SCATTER):
        a = math.radians(90.0 + 60.0 * k)
        pts.append((radius * s * math.cos(a), radius * s * math.sin(a)))
    return np.array(pts)


def hex_pattern(radius: float, rings: int) -> FloatArray:
    """Points (1 + 3 n (n + 1), 2) (mm) of ``rings`` hexagonal rings out to ``radius``."""
    pts = [(0.0, 0.0)]
    step = radius / rings
    for n in range(1, rings + 1):
        for side in range(6):
            a0, a1 = math.radians(60.0 * side), math.radians(60.0 * (side + 1))
            c0 = np.array([math.cos(a0), math.sin(a0)]) * n * step
            c1 = np.array([math.cos(a1), math.sin(a1)]) * n * step
            for j in range(n):
                pts.append(tuple(c0 + (c1 - c0) * j / n))
    return np.array(pts)


def object_spans() -> tuple[FloatArray, FloatArray]:
    """The 12 measured spans of Klipper's calibration object: ends ``a``, ``b`` (12, 3) (mm, z = 0).

    Six from the centre pillar's ridge to each outer pillar's, six from each outer pillar along the
    direction 120 deg further (``measurements_to_distances`` of Klipper's ``delta_calibrate.py``).
    """
    u = np.array([[math.cos(math.radians(a)), math.sin(math.radians(a))] for a in OBJECT_ANGLES_DEG])
    inner, outer = OBJECT_RIDGE, OBJECT_OUTER_RADIUS + OBJECT_RIDGE
    shifted = np.roll(u, -2, axis=0)
    centres = OBJECT_OUTER_RADIUS * u
    a = np.concatenate([inner * u, centres + inner * shifted])
    b = np.concatenate([outer * u, centres + outer * shifted])
    z = np.zeros((12, 1))
    return np.hstack([a, z]), np.hstack([b, z])


@dataclass(frozen=True)
class PrinterData:
    """The simulated printer and what was measured on it."""

    robot: Robot
    dk: FloatArray
    probe_usual: Heights
    probe_dense: Heights
    distances: Distances
    tracker: Measurements


def simulate_printer(cfg: PrinterStudyConfig) -> PrinterData:
    """The printer with its complete errors and its four data sets (module docstring)."""
    rng = np.random.default_rng(cfg.seed)
    robot = printer_robot()
    true = as_model(robot, "complete")
    dk = random_errors(true.layout, cfg.errors_mm, cfg.errors_deg, rng, sigma_ratio=cfg.errors_ratio)

    def probe(xy: FloatArray, what: str) -> Heights:
        x = np.hstack([xy, np.zeros((xy.shape[0], 1))])
        q = true.inverse_joints(x, dk)
        dz: FloatArray = rng.normal(0.0, cfg.probe_noise_mm, size=(xy.shape[0], 1))
        # The probe triggered with the real nozzle at z = 0, give or take its repeatability: the three
        # carriages a little higher or lower, which moves the nozzle up or down by as much.
        return Heights(q=q + dz, z=np.zeros(xy.shape[0]), source=what)

    usual = probe(klipper_pattern(cfg.probe_radius), "Klipper's probe pattern")
    dense = probe(hex_pattern(cfg.probe_radius, cfg.dense_rings), "dense probe pattern")
    klipper: Firmware = get_kind("linear_delta").firmware_named("klipper")
    settings = klipper.nominal_settings(robot)
    a, b = object_spans()
    qa, qb = klipper.joints_of(a, settings, robot), klipper.joints_of(b, settings, robot)
    real = np.linalg.norm(true.forward_operational(qa, dk) - true.forward_operational(qb, dk), axis=1)
    spans = Distances(
        q_a=qa,
        q_b=qb,
        distance=real + rng.normal(0.0, cfg.distance_noise_mm, size=real.size),
        source="calibration object",
    )
    q = workspace_joints(true, cfg.poses, rng)
    tracker = simulate_measurements(robot, dk, q, cfg.tracker_noise_mm, cfg.tracker_noise_deg, rng)
    return PrinterData(
        robot=robot, dk=dk, probe_usual=usual, probe_dense=dense, distances=spans, tracker=tracker
    )


def _only(heights: Heights | None = None, distances: Distances | None = None) -> Measurements:
    return Measurements(
        q=np.zeros((0, 3)), position=None, rotvec=None, heights=heights, distances=distances, source="probe"
    )


#: The calibrations compared: name -> (model, data), data one of the :class:`PrinterData` sets.
CALIBRATIONS: dict[str, tuple[str, str]] = {
    "classical, dense probe": ("classical", "dense"),
    "classical, dense probe + object": ("classical", "dense+object"),
    "complete, dense probe + object": ("complete", "dense+object"),
    "complete, tracker": ("complete", "tracker"),
}


def _calibrate(data: PrinterData, cfg: PrinterStudyConfig, model: str, which: str) -> Calibration:
    if which == "tracker":
        return identify(
            data.robot,
            data.tracker,
            model=model,
            sigma_mm=cfg.tracker_noise_mm,
            sigma_deg=cfg.tracker_noise_deg,
            validation=Validation.parse("none"),
        )
    m = {
        "usual": _only(data.probe_usual),
        "dense": _only(data.probe_dense),
        "dense+object": _only(data.probe_dense, data.distances),
    }[which]
    return identify(
        data.robot,
        m,
        model=model,
        sigma_mm=cfg.probe_noise_mm,
        sigma_height_mm=cfg.probe_noise_mm,
        sigma_distance_mm=cfg.distance_noise_mm,
        validation=Validation.parse("none"),
    )


def _nozzle_error(
    data: PrinterData, firmware: Firmware, settings: dict[str, Any], grid: FloatArray
) -> FloatArray:
    """Where the real printer's nozzle lands minus the target, with the firmware running ``settings``."""
    true = as_model(data.robot, "complete")
    q = firmware.joints_of(grid, settings, data.robot)
    out: FloatArray = true.forward_operational(q, data.dk) - grid
    return out


def horizontal_shape(grid: FloatArray, error: FloatArray) -> FloatArray:
    """The horizontal nozzle errors (K, 2) (mm) less their best rigid motion in the bed plane.

    A shift in x, y and a turn about z of the whole print volume change no printed dimension, and
    heights and distances cannot see them (the bed and a printed object are the same after them): the
    least-squares ``t + w (-y, x)`` of the errors is removed, what is left is the error of the printed
    shapes.
    """
    xy = grid[:, :2]
    A = np.zeros((2 * len(xy), 3))
    A[0::2, 0] = 1.0
    A[1::2, 1] = 1.0
    A[0::2, 2] = -xy[:, 1]
    A[1::2, 2] = xy[:, 0]
    b = error[:, :2].reshape(-1)
    coef, *_ = np.linalg.lstsq(A, b, rcond=None)
    out: FloatArray = (b - A @ coef).reshape(-1, 2)
    return out


def _summary(grid: FloatArray, error: FloatArray) -> dict[str, float]:
    """:func:`~pkmcal.robots.firmware.error_summary` and the printed shapes' XY error (mm)."""
    out = {k: float(v) for k, v in asdict(error_summary(grid, error)).items()}
    shape = np.linalg.norm(horizontal_shape(grid, error), axis=1)
    out["xy_shape_max_mm"] = float(shape.max())
    out["xy_shape_rms_mm"] = float(np.sqrt(np.mean(shape**2)))
    return out


def run_printer_study(
    cfg: PrinterStudyConfig | None = None,
    progress: Callable[[float], None] | None = None,
    *,
    data: PrinterData | None = None,
) -> dict[str, Any]:
    """The whole study (module docstring); a JSON-ready summary.

    Returns
    -------
    dict
        ``config``; ``firmware_fit``: Klipper's own 6-value fit of the usual probe heights on the
        printer; ``exports``: per calibration and firmware, what the export leaves on the printer (max and
        RMS nozzle error, XY and flatness, mm) and the fit's own residual on the identified model;
        ``filtered``: per calibration, the nozzle error when the best export runs the pre-distorted
        program; ``identification``: rank and parameter count per calibration.
    """
    cfg = cfg or PrinterStudyConfig()
    data = data or simulate_printer(cfg)
    grid = print_volume_grid(data.robot, height=cfg.print_height)
    kind = get_kind("linear_delta")
    firmware = {name: kind.firmware_named(name) for name in FIRMWARE}
    klipper = firmware["klipper"]
    out: dict[str, Any] = {"config": cfg.__dict__.copy(), "grid_points": int(grid.shape[0])}
    none = klipper.nominal_settings(data.robot)
    out["uncalibrated"] = _summary(grid, _nozzle_error(data, klipper, none, grid))
    h = data.probe_usual
    own = fit_probe(klipper, data.robot, h.q, h.z, klipper.PROBE_KEYS)
    out["firmware_fit"] = {
        "firmware": "klipper",
        "keys": list(klipper.PROBE_KEYS),
        "height_rms_mm": own.height_rms_mm,
        "evaluations": own.evaluations,
        "on_printer": _summary(grid, _nozzle_error(data, klipper, own.settings, grid)),
    }
    exports: dict[str, Any] = {}
    filtered: dict[str, Any] = {}
    ident: dict[str, Any] = {}
    steps = len(CALIBRATIONS) * (len(FIRMWARE) + 1)
    done = 0
    for name, (model, which) in CALIBRATIONS.items():
        cal = _calibrate(data, cfg, model, which)
        rec = cal.record
        ident[name] = {
            "model": cal.model,
            "parameters": int(cal.layout.size),
            "rank": None if rec is None else int(rec.identifiability.rank),
        }
        done += 1
        if progress is not None:
            progress(done / steps)
        # The export of `pkmcal export` (its terms from what the calibration measured).
        per: dict[str, Any] = {}
        best: tuple[float, str, dict[str, Any]] | None = None
        for fname, fw in firmware.items():
            fit = export_calibration(cal, rec, fw, height=cfg.print_height)[0].fit
            err = _nozzle_error(data, fw, dict(fit.settings), grid)
            summary = _summary(grid, err)
            per[fname] = {"fit_on_model": _summary(fit.grid, fit.error), "on_printer": summary}
            if best is None or summary["rms_mm"] < best[0]:
                best = (summary["rms_mm"], fname, dict(fit.settings))
            done += 1
            if progress is not None:
                progress(done / steps)
        exports[name] = per
        if best is None:
            raise PkmcalError("no firmware to export to")
        _, fname, settings = best
        filtered[name] = {
            "firmware": fname,
            "on_printer": _filtered(data, cal, firmware[fname], settings, grid),
        }
    out["exports"] = exports
    out["filtered"] = filtered
    out["identification"] = ident
    return out


def _filtered(
    data: PrinterData, cal: Calibration, fw: Firmware, settings: dict[str, Any], grid: FloatArray
) -> dict[str, float]:
    """The nozzle error on the printer when the firmware runs the pre-distorted targets ``x'``."""
    from pkmcal.predistortion import firmware_targets

    x_pre = firmware_targets(cal, grid, fw, settings, method="exact")
    return _summary(grid, _nozzle_error(data, fw, settings, x_pre) + x_pre - grid)
