"""pkmcal's default path against each firmware's own calibration, on the data a printer owner has (issue 19).

A simulated printer with per-rod errors (:func:`pkmcal.studies.linear_delta.printer.simulate_printer`:
the kit printer, 0.1 mm / 0.05 deg / 1e-4 on all 54 complete errors) is probed the ways printer owners do:

* ``7``: Klipper's ``DELTA_CALIBRATE`` default points (the centre and six points at 70-95 % of the probe
  radius), what most printer owners have;
* ``13``: RepRapFirmware's configuration tool's pattern (the centre, six points on the probe radius and six
  halfway);
* ``44``: a dense pattern (three hexagonal rings, 37 points, and Klipper's 7);
* ``7+object`` and ``44+object``: the same heights and Klipper's calibration object (12 spans measured with
  calipers, :func:`~pkmcal.studies.linear_delta.printer.object_spans`);
* ``tracker``: nozzle positions and effector orientations at 60 poses (an integrator's laser tracker);
  no firmware can use them, so its own calibration there is the one from Klipper's 7 probe points.

On each data set, each firmware's own calibration (written from its published method, fitted by
:func:`pkmcal.robots.linear_delta.firmware.fit.fit_probe`, which reaches the firmware's own optimum: the
tests check it against Klipper's coordinate descent and against values Klipper saved):

* Klipper: ``DELTA_CALIBRATE`` (``delta_radius``, ``angle_a``, ``angle_b``, the three endstops) from heights;
  with the object ``DELTA_ANALYZE CALIBRATE=extended`` (the arms too, heights weighted by ``D / (0.5 H)``);
* RepRapFirmware: ``G32`` with 6 factors (the endstops, the delta radius, the X and Y tower angle
  corrections) from heights; it has no use for a printed object;
* Marlin: ``G33`` (the endstops, the delta radius, the tower angle trims) from heights; no object either.

And pkmcal's default path, as the README runs it: ``identify`` with the data and their noise only (no
``--model``, no ``--fix``), then ``export`` to that firmware (:func:`pkmcal.identification.firmware_export.
export_calibration`). Each result is run on the simulated printer (the firmware commands joints for
targets over the print cylinder, the real printer's nozzle lands where its complete model puts it) and
scored: the first layer's flatness (largest ``|z error|`` on the bed), the XY error of printed shapes
(largest, after the best shift and turn of the whole print) and the height error over the volume
(largest ``|z error|``), mm.

Pure computation; ``bench/bench_side_by_side.py`` runs it and writes the table.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from pkmcal.data import Distances, Heights, Measurements
from pkmcal.errors import PkmcalError
from pkmcal.identification.firmware_export import export_calibration
from pkmcal.identification.workflow import Validation, identify
from pkmcal.params import FloatArray
from pkmcal.robots import as_model, get_kind
from pkmcal.robots.firmware import Firmware
from pkmcal.robots.linear_delta.firmware.core import print_volume_grid
from pkmcal.robots.linear_delta.firmware.fit import fit_probe
from pkmcal.studies.linear_delta.printer import (
    PrinterData,
    PrinterStudyConfig,
    _nozzle_error,
    _summary,
    hex_pattern,
    klipper_pattern,
    simulate_printer,
)

#: The data sets, in table order.
DATA_SETS = ("7", "13", "44", "7+object", "44+object", "tracker")
#: The firmware, in table order.
FIRMWARE = ("klipper", "reprap", "marlin")
#: What each firmware's own calibration fits to heights.
OWN_KEYS: dict[str, tuple[str, ...]] = {
    "klipper": ("delta_radius", "angle_a", "angle_b", "position_endstop_a", "position_endstop_b",
                "position_endstop_c"),
    "reprap": ("delta_radius", "angle_a", "angle_b", "endstop_a", "endstop_b", "endstop_c"),
    "marlin": ("delta_radius", "angle_trim_a", "angle_trim_b", "endstop_a", "endstop_b", "endstop_c"),
}  # fmt: skip
#: Klipper's ``DELTA_ANALYZE`` adds the arm lengths when it has the calibration object.
KLIPPER_EXTENDED = ("arm_length_a", "arm_length_b", "arm_length_c")
#: The three scores, in table order.
SCORES = ("flatness_max_mm", "xy_shape_max_mm", "z_max_mm")
#: A score counts as worse than the firmware's beyond this fraction of it plus :data:`WORSE_ATOL_MM`.
WORSE_RTOL = 0.02
WORSE_ATOL_MM = 0.001


def reprap_pattern(radius: float) -> FloatArray:
    """RepRapFirmware's configuration-tool pattern (13, 2) (mm): the centre, six points on ``radius`` and
    six at half of it (90 + 60 k deg)."""
    pts = [(0.0, 0.0)]
    for k in range(6):
        a = math.radians(90.0 + 60.0 * k)
        for f in (1.0, 0.5):
            pts.append((f * radius * math.cos(a), f * radius * math.sin(a)))
    return np.array(pts)


@dataclass(frozen=True)
class Printer:
    """One simulated printer and its data sets."""

    data: PrinterData
    sets: dict[str, tuple[Heights, Distances | None]]
    grid: FloatArray
    tracker: Measurements


def simulate(cfg: PrinterStudyConfig) -> Printer:
    """The printer of ``cfg`` and its :data:`DATA_SETS` (the probe repeatability of ``cfg`` on every
    height; the 13 and 44 points drawn after the study's own data, from the same seed)."""
    data = simulate_printer(cfg)
    true = as_model(data.robot, "complete")
    rng = np.random.default_rng([cfg.seed, 19])

    def probe(xy: FloatArray, what: str) -> Heights:
        x = np.hstack([xy, np.zeros((xy.shape[0], 1))])
        q = true.inverse_joints(x, data.dk)
        dz: FloatArray = rng.normal(0.0, cfg.probe_noise_mm, size=(xy.shape[0], 1))
        return Heights(q=q + dz, z=np.zeros(xy.shape[0]), source=what)

    h7 = data.probe_usual
    h13 = probe(reprap_pattern(cfg.probe_radius), "RepRapFirmware's pattern")
    h44 = probe(np.vstack([hex_pattern(cfg.probe_radius, 3), klipper_pattern(cfg.probe_radius)]), "44 points")
    sets: dict[str, tuple[Heights, Distances | None]] = {
        "7": (h7, None),
        "13": (h13, None),
        "44": (h44, None),
        "7+object": (h7, data.distances),
        "44+object": (h44, data.distances),
    }
    sets["tracker"] = (h7, None)  # the firmware's own calibration: its usual probe points
    grid = print_volume_grid(data.robot, height=cfg.print_height)
    return Printer(data=data, sets=sets, grid=grid, tracker=data.tracker)


def _measurements(h: Heights, d: Distances | None) -> Measurements:
    return Measurements(
        q=np.zeros((0, 3)), position=None, rotvec=None, heights=h, distances=d, source="probe data"
    )


def _scores(printer: Printer, fw: Firmware, settings: dict[str, Any]) -> dict[str, float]:
    s = _summary(printer.grid, _nozzle_error(printer.data, fw, settings, printer.grid))
    return {k: s[k] for k in SCORES}


def firmware_own(printer: Printer, name: str, which: str) -> dict[str, Any]:
    """The firmware's own calibration on data set ``which``: its settings and their scores."""
    fw = get_kind("linear_delta").firmware_named(name)
    h, d = printer.sets[which]
    keys = OWN_KEYS[name]
    kw: dict[str, Any] = {}
    if name == "klipper" and d is not None:
        keys = (*keys, *KLIPPER_EXTENDED)
        kw = {"distances": (d.q_a, d.q_b, d.distance), "height_weight": d.distance.size / (0.5 * h.z.size)}
    fit = fit_probe(fw, printer.data.robot, h.q, h.z, keys, **kw)
    return {"keys": list(keys), "settings": dict(fit.settings), **_scores(printer, fw, dict(fit.settings))}


def pkmcal_default(
    printer: Printer, cfg: PrinterStudyConfig, which: str, names: Sequence[str]
) -> dict[str, Any]:
    """pkmcal's default path on data set ``which``, exported to each firmware of ``names``."""
    h, d = printer.sets[which]
    if which == "tracker":
        cal = identify(
            printer.data.robot,
            printer.tracker,
            sigma_mm=cfg.tracker_noise_mm,
            sigma_deg=cfg.tracker_noise_deg,
            validation=Validation.parse("none"),
        )
    else:
        cal = identify(
            printer.data.robot,
            _measurements(h, d),
            sigma_height_mm=cfg.probe_noise_mm,
            sigma_distance_mm=cfg.distance_noise_mm,
            validation=Validation.parse("none"),
        )
    rec = cal.record
    if rec is None:  # identify always records
        raise PkmcalError("identify returned no record")
    out: dict[str, Any] = {
        "model": cal.model,
        "rank": int(rec.identifiability.rank),
        "config": dict(rec.options.config),
        "warnings": [w.code for w in rec.warnings or ()],
    }
    for name in names:
        result, _ = export_calibration(cal, rec, name)
        fw = get_kind("linear_delta").firmware_named(name)
        out[name] = {
            "covered_fraction": result.covered_fraction,
            **_scores(printer, fw, dict(result.fit.settings)),
        }
    return out


def worse(ours: dict[str, float], theirs: dict[str, float]) -> list[str]:
    """The scores of ``ours`` worse than ``theirs`` (beyond :data:`WORSE_RTOL` and :data:`WORSE_ATOL_MM`)."""
    return [k for k in SCORES if ours[k] > theirs[k] * (1.0 + WORSE_RTOL) + WORSE_ATOL_MM]


def run_side_by_side(
    seeds: Sequence[int],
    *,
    data_sets: Sequence[str] = DATA_SETS,
    firmware: Sequence[str] = FIRMWARE,
    progress: Callable[[float], None] | None = None,
) -> dict[str, Any]:
    """The study (module docstring) on the printers of ``seeds``; JSON-ready rows and a summary.

    Returns
    -------
    dict
        ``rows``: per printer, data set and firmware, the firmware's own scores, pkmcal's, and which of
        pkmcal's are worse; ``summary``: per data set and firmware, the median of each score over the
        printers for both, and the number of printers where pkmcal's is worse.
    """
    for which in data_sets:
        if which not in DATA_SETS:
            raise PkmcalError(f"unknown data set {which!r}; expected one of {', '.join(DATA_SETS)}")
    rows: list[dict[str, Any]] = []
    steps = len(seeds) * len(data_sets)
    done = 0
    for seed in seeds:
        cfg = PrinterStudyConfig(seed=int(seed))
        printer = simulate(cfg)
        for which in data_sets:
            ours = pkmcal_default(printer, cfg, which, firmware)
            for name in firmware:
                own = firmware_own(printer, name, which)
                mine = {k: ours[name][k] for k in SCORES}
                rows.append(
                    {
                        "seed": int(seed),
                        "data": which,
                        "firmware": name,
                        "own": {k: own[k] for k in SCORES},
                        "pkmcal": mine,
                        "pkmcal_model": ours["model"],
                        "pkmcal_config": ours["config"],
                        "covered_fraction": ours[name]["covered_fraction"],
                        "worse": worse(mine, own),
                    }
                )
            done += 1
            if progress is not None:
                progress(done / steps)
    summary = []
    for which in data_sets:
        for name in firmware:
            sel = [r for r in rows if r["data"] == which and r["firmware"] == name]
            summary.append(
                {
                    "data": which,
                    "firmware": name,
                    "printers": len(sel),
                    "own_median": {k: float(np.median([r["own"][k] for r in sel])) for k in SCORES},
                    "pkmcal_median": {k: float(np.median([r["pkmcal"][k] for r in sel])) for k in SCORES},
                    "pkmcal_worse": {k: sum(k in r["worse"] for r in sel) for k in SCORES},
                }
            )
    return {"seeds": [int(s) for s in seeds], "rows": rows, "summary": summary}
