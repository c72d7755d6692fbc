"""``pkmcal import klipper|reprap|marlin`` and ``pkmcal export klipper|reprap|marlin`` (docs/firmware.md).

Thin: the firmware (reached through the registry, :meth:`pkmcal.robots.base.Kind.firmware_named`) reads
its files and fits its settings; this module reads and writes the files and prints.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import IO, TYPE_CHECKING, Annotated, Any

import numpy as np
import typer
from rich.markup import escape
from rich.table import Table

from pkmcal.cli import _model, app, console, err_console, write_stdout
from pkmcal.errors import PkmcalError
from pkmcal.robots import firmware_kind, get_kind

if TYPE_CHECKING:
    from pkmcal.robots.firmware import Firmware

import_app = typer.Typer(
    help="Read a printer firmware's configuration (and saved probe data) into a robot file and "
    "measurement files.",
    no_args_is_help=True,
)
app.add_typer(import_app, name="import")

EFFECTOR_OPT = typer.Option(
    "--effector-radius", help="Effector centre to a rod pair's midpoint r (mm); default 40 (in the notes)."
)
SPACING_OPT = typer.Option("--rod-spacing", help="Distance between the two rods of a pair (mm); default 50.")
NOZZLE_OPT = typer.Option(
    "--nozzle-offset", help="Nozzle below the effector's rod joints h (mm); default 30 (in the notes)."
)
PRINT_RADIUS_OPT = typer.Option(
    "--print-radius", help="Radius of the printable disc (mm), where the config does not give it."
)
ROBOT_OUT = typer.Option("--robot-out", help="Robot file (TOML) to write, with its \\[firmware] table.")
HEIGHTS_OUT = typer.Option("--heights-out", help="Height CSV (pose,q1,q2,q3,z; mm) to write.")
DISTANCES_OUT = typer.Option(
    "--distances-out", help="Distance CSV (pose,q1a..q3a,q1b..q3b,distance; mm) to write."
)


def _options(
    effector_radius: float | None,
    rod_spacing: float | None,
    nozzle_offset: float | None,
    print_radius: float | None,
    trigger_height: float = 0.0,
) -> Any:
    from pkmcal.robots.firmware import ImportOptions

    for option, value in (
        ("--effector-radius", effector_radius),
        ("--rod-spacing", rod_spacing),
        ("--nozzle-offset", nozzle_offset),
        ("--print-radius", print_radius),
    ):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise PkmcalError(f"{option} must be a finite number > 0 (mm), got {value:g}")
    if not math.isfinite(trigger_height):
        raise PkmcalError(f"--trigger-height must be a finite number (mm), got {trigger_height:g}")
    return ImportOptions(
        effector_radius=effector_radius,
        rod_spacing=rod_spacing,
        nozzle_offset=nozzle_offset,
        print_radius=print_radius,
        trigger_height=trigger_height,
    )


def _writer(text: str) -> Callable[[IO[Any]], None]:
    def write(fh: IO[Any]) -> None:
        fh.write(text)

    return write


def _read_text(path: Path, what: str) -> str:
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise PkmcalError(f"cannot read {what} {path}: {exc.strerror or exc}") from exc
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise PkmcalError(f"{path}: not UTF-8 text (byte {exc.start}); save it as UTF-8") from exc


def _run_import(
    firmware_name: str,
    config: Path,
    options: Any,
    robot_out: Path,
    heights_out: Path | None,
    distances_out: Path | None,
    probe_points: Path | None = None,
) -> None:
    from pkmcal.data import Distances, Heights
    from pkmcal.io.files import check_paths, output_batch, write_with
    from pkmcal.io.measurements import write_distances, write_heights
    from pkmcal.io.robot_file import robot_to_toml

    check_paths(
        {"config": config, "--probe-points": probe_points},
        {"--robot-out": robot_out, "--heights-out": heights_out, "--distances-out": distances_out},
    )
    fw = firmware_kind(firmware_name).firmware_named(firmware_name)
    points = None
    if probe_points is not None:
        from pkmcal.io.probe_points import read_probe_points

        points = read_probe_points(probe_points)
    result = fw.import_config(_read_text(config, "config"), str(config), options, points)
    robot = result.robot
    joints = _model(robot, "complete").joints
    n_h, n_d = result.heights_z.shape[0], result.distances.shape[0]
    said: list[str] = []
    with output_batch() as batch:
        text = robot_to_toml(robot)
        write_with(batch.stage(robot_out), _writer(text))
        if heights_out is not None and n_h:
            heights = Heights(
                q=result.heights_q, z=result.heights_z, labels=result.height_labels, source=str(config)
            )
            write_heights(batch.stage(heights_out), heights, joints)
        elif heights_out is not None:
            said.append(f"no heights in {config}: {heights_out} not written")
        if distances_out is not None and n_d:
            dist = Distances(
                q_a=result.distances_qa,
                q_b=result.distances_qb,
                distance=result.distances,
                labels=result.distance_labels,
                source=str(config),
            )
            write_distances(batch.stage(distances_out), dist, joints)
        elif distances_out is not None:
            said.append(f"no distances in {config}: {distances_out} not written")
        elif n_d:
            said.append(f"{n_d} distances in {config} not written (give --distances-out)")
    for note in result.notes:
        err_console.print(f"[bold]note:[/bold] {escape(note)}", highlight=False)
    for note in said:
        err_console.print(f"[bold yellow]note:[/bold yellow] {escape(note)}", highlight=False)
    wrote = [str(robot_out)]
    if heights_out is not None and n_h:
        wrote.append(f"{n_h} heights to {heights_out}")
    if distances_out is not None and n_d:
        wrote.append(f"{n_d} distances to {distances_out}")
    console.print(f"wrote {', '.join(wrote)} ({fw.title} import)", highlight=False)


@import_app.command("klipper")
def import_klipper(
    config: Annotated[Path, typer.Argument(help="Klipper's printer.cfg (with its SAVE_CONFIG block).")],
    robot_out: Annotated[Path, ROBOT_OUT],
    heights_out: Annotated[Path | None, HEIGHTS_OUT] = None,
    distances_out: Annotated[Path | None, DISTANCES_OUT] = None,
    effector_radius: Annotated[float | None, EFFECTOR_OPT] = None,
    rod_spacing: Annotated[float | None, SPACING_OPT] = None,
    nozzle_offset: Annotated[float | None, NOZZLE_OPT] = None,
    print_radius: Annotated[float | None, PRINT_RADIUS_OPT] = None,
) -> None:
    """A Klipper delta printer: printer.cfg's \\[printer] and \\[stepper_a|b|c], and the heights and distances
    of its saved \\[delta_calibrate] block (stable positions, steps below the endstops)."""
    options = _options(effector_radius, rod_spacing, nozzle_offset, print_radius)
    _run_import("klipper", config, options, robot_out, heights_out, distances_out)


PROBE_POINTS_OPT = typer.Option(
    "--probe-points", help="CSV x,y,z (mm): the probed points and measured heights, with these settings."
)
TRIGGER_OPT = typer.Option(
    "--trigger-height",
    help="The nozzle's height above the bed when the probe triggered, where the probe points' z are not "
    "already bed heights (mm; 0 for RepRapFirmware's stored heights and Marlin's G29/G33 reports).",
)


def _mcode_import(name: str, config_help: str, doc: str) -> None:
    """Register ``pkmcal import <name>`` for a firmware configured by M-codes (its M665/M666 lines and
    probe points taken with them: joints from the firmware's own inverse kinematics)."""

    def command(
        config: Path,
        probe_points: Annotated[Path, PROBE_POINTS_OPT],
        robot_out: Annotated[Path, ROBOT_OUT],
        heights_out: Annotated[Path | None, HEIGHTS_OUT] = None,
        effector_radius: Annotated[float | None, EFFECTOR_OPT] = None,
        rod_spacing: Annotated[float | None, SPACING_OPT] = None,
        nozzle_offset: Annotated[float | None, NOZZLE_OPT] = None,
        print_radius: Annotated[float | None, PRINT_RADIUS_OPT] = None,
        trigger_height: Annotated[float, TRIGGER_OPT] = 0.0,
    ) -> None:
        options = _options(effector_radius, rod_spacing, nozzle_offset, print_radius, trigger_height)
        _run_import(name, config, options, robot_out, heights_out, None, probe_points)

    # The annotations are strings (postponed evaluation) read in this module's globals: the argument's help,
    # which differs per firmware, goes in as an object.
    command.__annotations__["config"] = Annotated[Path, typer.Argument(help=config_help)]
    import_app.command(name, help=doc)(command)


_mcode_import(
    "reprap",
    "RepRapFirmware's config.g or config-override.g (M665/M666).",
    "A RepRapFirmware delta printer: its M665/M666 lines, and probe points taken with them (joints from "
    "the firmware's own inverse kinematics).",
)
_mcode_import(
    "marlin",
    "Marlin's M665/M666 lines (an M503 report or a start script).",
    "A Marlin delta printer: its M665/M666 settings (as M503 reports them), and probe points taken with "
    "them (joints from Marlin's own inverse kinematics).",
)


def _reaches(fw: Firmware, model: Any, height: float) -> bool:
    """Whether the nominal printer puts its nozzle on the whole print volume of ``fw`` up to ``height``
    (mm), its carriages within the robot file's ``[limits]``."""
    grid = fw.print_volume(model.robot, height=height)
    try:
        model.check_joints(model.inverse_joints(grid), grid, "--height")
    except PkmcalError:
        return False
    return True


def _check_height(fw: Firmware, model: Any, height: float) -> None:
    """``--height`` within what the printer reaches over its print radius, else an error naming it and the
    highest height it reaches there (found by bisection to 0.1 mm)."""
    if _reaches(fw, model, height):
        return
    lo, hi = 0.0, height
    if not _reaches(fw, model, lo):
        raise PkmcalError(
            f"--height {height:g} mm: the printer cannot reach its print radius "
            f"({model.robot.geometry.print_radius:g} mm) even on the bed, its carriages within the robot "
            "file's [limits]"
        )
    while hi - lo > 0.05:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _reaches(fw, model, mid) else (lo, mid)
    raise PkmcalError(
        f"--height {height:g} mm is out of the printer's reach: over its print radius "
        f"({model.robot.geometry.print_radius:g} mm) the nozzle reaches {lo:.1f} mm above the bed at most, "
        "its carriages within the robot file's [limits]; give a --height up to that"
    )


@app.command("export")
def export_cmd(
    firmware: Annotated[str, typer.Argument(help="The firmware: klipper, reprap or marlin.")],
    calibration: Annotated[Path, typer.Argument(help="Calibration file from identify (a linear Delta).")],
    out: Annotated[
        Path | None,
        typer.Option("--out", help="File to write the settings to (default, or -: stdout)."),
    ] = None,
    height: Annotated[
        float | None,
        typer.Option(
            "--height", help="Top of the print volume the fit covers, above the bed (mm); default 100."
        ),
    ] = None,
) -> None:
    """The firmware settings that bring the identified printer's nozzle closest to its targets over the
    print volume (fitted, not copied), and what this firmware cannot remove (on stderr)."""
    from pkmcal.identification.calibration import calibration_from_model
    from pkmcal.identification.firmware_export import export_calibration
    from pkmcal.io.calibration_file import read_calibration, read_calibration_json, read_identified_model
    from pkmcal.io.files import check_paths, write_with
    from pkmcal.robots.firmware import UNIT_FACTORS, error_summary

    if out is not None and str(out) == "-":
        out = None  # stdout, as without --out
    check_paths({"calibration": calibration}, {"--out": out})
    if height is not None and not (math.isfinite(height) and height >= 0):
        raise PkmcalError(f"--height must be a finite number >= 0 (mm), got {height:g}")
    data = read_calibration_json(calibration)
    identified = read_identified_model(data, source=str(calibration))
    cal = calibration_from_model(identified, source=str(calibration))
    robot = cal.robot
    # A full calibration file says what was measured (a minimal one holds the parameters only).
    record = read_calibration(data, source=str(calibration)) if "measured" in data else None
    kind = get_kind(robot.kind)
    if not kind.firmware:
        raise PkmcalError(
            f"{calibration}: a {kind.name} calibration cannot be exported to a printer firmware (only "
            "printer kinds such as linear_delta have firmware); use pkmcal compensate for its joints"
        )
    fw = kind.firmware_named(firmware)
    if height is not None:
        _check_height(fw, kind.model(robot, "complete"), height)
    with err_console.status(f"fitting {fw.title}'s settings over the print volume..."):
        result, terms = export_calibration(cal, record, fw, height=height)
    fit = result.fit
    text = fw.export_text(fit.settings, robot)
    if out is None:
        write_stdout(text)  # a failed write (a full disk, stdout closed) is an error
    else:
        write_with(out, _writer(text))
    summary = error_summary(fit.grid, fit.error)
    top = float(np.max(fit.grid[:, 2]))
    table = Table(
        title=f"What {fw.title} cannot remove ({cal.model} model, print volume radius "
        + (
            f"{result.radius_mm:g} mm"
            if result.covered_fraction == 1.0
            else f"{result.radius_mm:.1f} mm of {result.print_radius_mm:g}"
        )
        + f", z 0-{top:g} mm, {summary.points} points), mm",
        title_justify="left",
    )
    for col in ("nozzle error", "max", "RMS"):
        table.add_column(col, justify="left" if col == "nozzle error" else "right")
    table.add_row("total", f"{summary.max_mm:.4f}", f"{summary.rms_mm:.4f}")
    table.add_row("XY", f"{summary.xy_max_mm:.4f}", f"{summary.xy_rms_mm:.4f}")
    table.add_row("Z", f"{summary.z_max_mm:.4f}", f"{summary.z_rms_mm:.4f}")
    table.add_row(
        f"flatness (bed z = 0, range {summary.flatness_range_mm:.4f})",
        f"{summary.flatness_max_mm:.4f}",
        f"{summary.flatness_rms_mm:.4f}",
    )
    err_console.print(table)
    units = [fw.SETTING_UNITS[name] for name in fit.layout.names]
    std = fit.std / np.array([UNIT_FACTORS[u][1] for u in units])
    values = Table(title="Fitted values (std: the fit's sensitivity, not a measurement uncertainty)")
    for col in ("setting", "value", "std", "unit"):
        values.add_column(col, justify="left" if col in ("setting", "unit") else "right")
    for k, name in enumerate(fit.layout.names):
        s = f"{std[k]:.2g}" if np.isfinite(std[k]) else "-"
        values.add_row(name, f"{float(fit.settings[name]):.6f}", s, units[k])
    err_console.print(values)
    for note in (*terms.notes, *result.notes):
        err_console.print(f"[bold]note:[/bold] {escape(note)}", highlight=False)
    if out is not None:
        console.print(f"wrote the {fw.title} settings to {out}", highlight=False)
