"""``pkmcal simulate``: measurements of a robot with random errors (and the errors, to check against)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from pkmcal.cli import _command_record, _finite, _model, _names, _progress_bar, app, console
from pkmcal.errors import PkmcalError
from pkmcal.robots import default_kind


@app.command()
def simulate(
    out: Annotated[Path, typer.Option("--out", help="Measurement CSV to write.")],
    robot: Annotated[
        Path | None,
        typer.Option(
            "--robot",
            help="Robot file (TOML), see docs/formats.md; its kind picks the robot. Default: the rotary "
            "Delta of examples/irb360.toml.",
        ),
    ] = None,
    poses: Annotated[
        int | None,
        typer.Option(help="Number of poses spread over the workspace (default 60; not with --joints)."),
    ] = None,
    joints: Annotated[
        Path | None,
        typer.Option(
            "--joints",
            help="Simulate at the joints of this poses CSV (q1,q2,... in the measurement files' joint "
            "units, as pkmcal plan writes it; extra columns ignored) instead of random poses.",
        ),
    ] = None,
    errors_mm: Annotated[float, typer.Option(help="Std of the length and position errors (mm).")] = 0.3,
    errors_deg: Annotated[float, typer.Option(help="Std of the angular errors (deg).")] = 0.03,
    errors_ratio: Annotated[
        float,
        typer.Option(help="Std of the dimensionless errors (unit 1: the linear Delta's joint scales)."),
    ] = 1e-4,
    noise_mm: Annotated[float, typer.Option(help="Position measurement noise, std per axis (mm).")] = 0.01,
    noise_deg: Annotated[
        float, typer.Option(help="Orientation measurement noise, std per axis (deg).")
    ] = 0.002,
    seed: Annotated[int, typer.Option(help="Seed of errors, poses and noise.")] = 0,
    truth: Annotated[Path | None, typer.Option(help="JSON file for the simulated errors.")] = None,
    position_only: Annotated[bool, typer.Option(help="Leave the orientation columns out.")] = False,
    plate_targets: Annotated[
        list[str] | None,
        typer.Option(
            "--plate-targets",
            help="Names of plate targets of the robot file's \\[targets] to measure instead of the TCP "
            "(repeat the option or give a comma-separated list).",
        ),
    ] = None,
    old_targets: Annotated[str | None, typer.Option("--targets", hidden=True)] = None,
) -> None:
    """Make a reproducible imperfect robot (the complete errors of its kind) and its measurements."""
    from pkmcal import simulation
    from pkmcal.io.files import check_paths, output_batch, write_json
    from pkmcal.io.measurements import write_measurements
    from pkmcal.io.robot_file import load_robot, robot_to_dict

    if old_targets is not None:
        raise PkmcalError(
            "simulate --targets is now --plate-targets (names of plate targets); "
            "--targets is the target file of pkmcal compensate"
        )
    check_paths({"--robot": robot, "--joints": joints}, {"--out": out, "--truth": truth})
    if poses is not None and joints is not None:
        raise PkmcalError(
            "--poses and --joints are exclusive: --joints simulates the poses of its file, --poses draws "
            "that many random ones"
        )
    if poses is not None and poses < 1:
        raise PkmcalError(f"--poses must be >= 1, got {poses}")
    for option, value in (
        ("--errors-mm", errors_mm),
        ("--errors-deg", errors_deg),
        ("--errors-ratio", errors_ratio),
        ("--noise-mm", noise_mm),
        ("--noise-deg", noise_deg),
    ):
        _finite(option, value)
    nominal = default_kind().default_robot() if robot is None else load_robot(robot)
    truth_model = _model(nominal, "complete")
    lay = truth_model.layout
    rng = np.random.default_rng(seed)
    dk = simulation.random_errors(lay, errors_mm, errors_deg, rng, sigma_ratio=errors_ratio)
    names = tuple(_names(plate_targets)) or None
    if names is not None:
        for t in names:
            try:
                nominal.target(t)
            except PkmcalError as exc:
                raise PkmcalError(f"--plate-targets: {exc}") from exc
    given = None
    if joints is not None:
        from pkmcal.io.measurements import read_joints

        given = read_joints(joints, truth_model.joints)
    n_poses = (60 if poses is None else poses) if given is None else given.shape[0]
    with _progress_bar(f"simulating {n_poses} poses", n_poses >= 10_000) as progress:
        half = (lambda f: progress(0.5 * f)) if progress else None
        rest = (lambda f: progress(0.5 + 0.5 * f)) if progress else None
        q = simulation.workspace_joints(truth_model, n_poses, rng, progress=half) if given is None else given
        meas = simulation.simulate_measurements(
            nominal,
            dk,
            q,
            noise_mm,
            noise_deg,
            rng,
            position_only=position_only,
            targets=names,
            progress=rest,
        )
    shown = lay.to_display(dk)
    errors_std: dict[str, float] = {"mm": errors_mm, "deg": errors_deg}
    if "1" in lay.units:
        errors_std["ratio"] = errors_ratio
    record = {
        "model": truth_model.model,
        "seed": seed,
        "robot": robot_to_dict(nominal),
        "poses": n_poses,
        "joints": None if joints is None else str(joints),
        "errors_std": errors_std,
        "noise": {"mm": noise_mm, "deg": noise_deg},
        "position_only": position_only,
        "parameters": [
            {"name": n, "value": float(v), "unit": u}
            for n, v, u in zip(lay.names, shown, lay.display_units, strict=True)
        ],
        **_command_record(),
    }
    with output_batch() as batch:
        write_measurements(batch.stage(out), meas, truth_model.joints)
        if truth is not None:
            write_json(batch.stage(truth), record)
    console.print(
        f"wrote {n_poses} poses to {out}"
        + ("" if joints is None else f" (the joints of {joints})")
        + ("" if truth is None else f" and the errors to {truth}"),
        highlight=False,
    )
