"""``pkmcal reproduce printer``: from probe data to firmware on a simulated printer (issue 11).

Thin: :mod:`pkmcal.studies.linear_delta.printer` computes; this module writes the data files (so that the
command-line path can be replayed on them), ``summary.json`` and prints the table.
"""

from __future__ import annotations

from pathlib import Path
from typing import IO, Annotated, Any

import typer
from rich.table import Table

from pkmcal.cli import _progress_bar, console, reproduce_app


@reproduce_app.command("printer")
def reproduce_printer(
    out: Annotated[Path, typer.Option(help="Output folder.")] = Path("out/printer"),
    seed: Annotated[int, typer.Option(help="Seed of errors, poses and noise.")] = 0,
    errors_mm: Annotated[
        float, typer.Option(help="Std of the per-rod length, joint-position and endstop errors (mm).")
    ] = 0.1,
    errors_deg: Annotated[float, typer.Option(help="Std of the towers' tilt errors (deg).")] = 0.05,
    probe_noise_mm: Annotated[float, typer.Option(help="Probe repeatability, std (mm).")] = 0.005,
) -> None:
    """A simulated printer with per-rod errors: probe, identify, export to each firmware, filter G-code."""
    from dataclasses import replace

    from pkmcal.io.files import ensure_dir, output_batch, write_json, write_with
    from pkmcal.io.measurements import write_distances, write_heights, write_measurements
    from pkmcal.io.robot_file import robot_to_toml
    from pkmcal.robots import get_kind
    from pkmcal.studies.linear_delta import printer as study

    cfg = replace(
        study.PrinterStudyConfig(),
        seed=seed,
        errors_mm=errors_mm,
        errors_deg=errors_deg,
        probe_noise_mm=probe_noise_mm,
    )
    with _progress_bar("printer study", True) as progress:
        data = study.simulate_printer(cfg)
        summary = study.run_printer_study(cfg, progress=progress, data=data)
    joints = get_kind(data.robot.kind).model(data.robot).joints
    ensure_dir(out)
    with output_batch() as batch:
        text = robot_to_toml(data.robot)

        def robot_file(fh: IO[Any]) -> None:
            fh.write(text)

        write_with(batch.stage(out / "robot.toml"), robot_file)
        write_heights(batch.stage(out / "heights_klipper.csv"), data.probe_usual, joints)
        write_heights(batch.stage(out / "heights_dense.csv"), data.probe_dense, joints)
        write_distances(batch.stage(out / "distances.csv"), data.distances, joints)
        write_measurements(batch.stage(out / "measurements.csv"), data.tracker, joints)
        write_json(batch.stage(out / "summary.json"), summary)
    _print_printer(summary)
    console.print(f"wrote {out}/summary.json and the simulated data", highlight=False)


def _cell(s: dict[str, Any]) -> str:
    return f"{s['flatness_range_mm']:.3f} / {s['xy_shape_max_mm']:.3f} / {s['z_max_mm']:.3f}"


def _print_printer(summary: dict[str, Any]) -> None:
    """The table: what each calibration, exported to each firmware, leaves on the printer."""
    names = list(next(iter(summary["exports"].values())))
    t = Table(
        title="Nozzle error on the simulated printer, mm: first layer's flatness (peak to valley) / XY of "
        "printed shapes (max, a rigid shift and turn of the print removed) / height over the volume (max)",
        title_justify="left",
    )
    t.add_column("calibration")
    for n in names:
        t.add_column(n)
    t.add_column("filtered G-code")
    t.add_row("none (nominal values)", _cell(summary["uncalibrated"]), "", "", "")
    own = summary["firmware_fit"]
    t.add_row("Klipper's own 6-value fit, usual probe", _cell(own["on_printer"]), "", "", "")
    for cal, per in summary["exports"].items():
        filt = summary["filtered"][cal]
        cells = [_cell(per[n]["on_printer"]) for n in names]
        t.add_row(cal, *cells, f"{_cell(filt['on_printer'])} ({filt['firmware']})")
    console.print(t)
