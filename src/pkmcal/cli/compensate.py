"""``pkmcal compensate``: corrected joints (or pre-distorted targets) for the targets of a program."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import typer
from rich.markup import escape

from pkmcal.cli import ROBOT_OPT, _model, app, err_console, result_file, summary_console
from pkmcal.errors import PkmcalError
from pkmcal.params import ParameterLayout


@app.command()
def compensate(
    robot: Annotated[Path, ROBOT_OPT],
    calibration: Annotated[Path, typer.Option("--calibration", help="Calibration file from identify.")],
    targets: Annotated[
        Path,
        typer.Option(
            "--targets",
            help="Target CSV x,y,z (mm, base frame); a 6-dof kind's (the HEXA) also rx,ry,rz (the plate's "
            "rotation vector, deg; left out: the home orientation).",
        ),
    ],
    out: Annotated[
        Path,
        typer.Option(
            "--out",
            help="CSV to write (- for stdout): joints q1,q2,q3 (deg for revolute joints, mm for prismatic "
            "ones), or with --output cartesian the pre-distorted targets x,y,z (mm).",
        ),
    ],
    method: Annotated[
        Literal["exact", "approx"],
        typer.Option(
            help="exact (Newton on the identified model) or approx (the paper's first order).",
        ),
    ] = "exact",
    output: Annotated[
        Literal["joints", "cartesian"],
        typer.Option(
            help="joints (the compensated joints) or cartesian (the targets x' that the robot's nominal "
            "kinematics turn into them: for a controller that runs nominal kinematics).",
        ),
    ] = "joints",
    accept_frame_shift: Annotated[
        bool,
        typer.Option(
            help="Compensate base-frame targets even though the calibration could not determine the base "
            "frame (tracker frame estimated without a registration): the joints carry that frame error.",
        ),
    ] = False,
) -> None:
    """Corrected joints for TCP targets (the robot file's tool: a tool change needs no new calibration),
    or the targets to send a controller that runs the nominal kinematics (--output cartesian)."""

    from pkmcal.identification.calibration import calibration_from_model
    from pkmcal.io.calibration_file import read_calibration_json, read_identified_model
    from pkmcal.io.files import check_paths
    from pkmcal.io.measurements import format_joint_rows, iter_targets, joint_columns
    from pkmcal.io.robot_file import load_robot
    from pkmcal.predistortion import predistorted_targets

    check_paths(
        {"--robot": robot, "--calibration": calibration, "--targets": targets},
        {"--out": out},
        stdout=("--out",),
    )
    nominal = load_robot(robot)
    identified = read_identified_model(read_calibration_json(calibration), source=str(calibration))
    cal = calibration_from_model(identified, source=str(calibration))
    cal.check_robot(nominal)
    bound = _model(nominal, cal.model)
    joints = bound.joints
    operational = bound.operational
    shown_scale = operational.display_scale()
    if not accept_frame_shift:
        cal.check_frame()  # once, before any target: the refusal names --accept-frame-shift
    verdict = identified.verdict or ""
    if verdict and not verdict.startswith("ok"):
        err_console.print(
            f"[bold yellow]note:[/bold yellow] {escape(str(calibration))} has the verdict: {escape(verdict)}",
            highlight=False,
        )

    def compute(x: Any) -> Any:
        """The library's one computation of the output, for the robot file's robot (its tool); the frame
        was checked above."""
        if output == "cartesian":
            return predistorted_targets(cal, x, nominal, method=method, accept_frame_shift=True)
        return cal.compensate(x, nominal, method=method, accept_frame_shift=True)

    total = 0
    # Streamed in chunks: memory stays bounded for any number of targets; the output appears only once
    # every chunk has been compensated (atomic rename; stdout gets it all at the end), so an error leaves
    # no half-written file.
    with result_file(out) as fh:
        columns = operational.names if output == "cartesian" else joint_columns(joints)
        fh.write(",".join(columns) + "\n")
        defaults = bound.target_defaults
        left_out = _left_out(targets, operational.names, defaults)
        if left_out:
            kept = ", ".join(f"{n} = {defaults[n]:g}" for n in left_out)
            err_console.print(
                f"note: {targets} has no {', '.join(left_out)} column(s): every target keeps the home "
                f"orientation ({kept}, internal units)",
                highlight=False,
            )
        for first_row, x in iter_targets(targets, layout=operational, defaults=defaults):
            try:
                rows = compute(x)
            except PkmcalError as exc:
                detail = _failing_rows(compute, x, first_row, operational) or exc
                raise PkmcalError(f"{targets}: {detail}") from exc
            if output == "cartesian":
                shown_rows = rows if np.all(shown_scale == 1.0) else rows * shown_scale
                line = ",".join(["%r"] * operational.size) + "\n"
                fh.write((line * rows.shape[0]) % tuple(shown_rows.ravel().tolist()))
            else:
                fh.write(format_joint_rows(rows, joints))
            total += x.shape[0]
    used = (
        f"{method} compensation"
        if cal.model == "complete"
        else "the closed-form inverse kinematics of the classical model"
    )
    what = "joint rows" if output == "joints" else "pre-distorted target rows (nominal forward of the joints)"
    to = "stdout" if str(out) == "-" else str(out)
    summary_console(out).print(f"wrote {total} {what} to {to} ({cal.model} model, {used})", highlight=False)


def _failing_rows(
    compute: Callable[[Any], Any], x: Any, first_row: int = 2, layout: ParameterLayout | None = None
) -> str:
    """On the failure path only: which target rows ``compute`` (the command's one computation) fails on,
    and why (first five); each row's coordinates named by ``layout`` (the kind's operational one; angles
    in degrees; its names in mm), ``x, y, z`` (mm) without one."""
    bad = []
    for k in range(x.shape[0]):
        try:
            compute(x[k : k + 1])
        except PkmcalError as exc:
            if layout is None or all(u == "mm" for u in layout.units):
                names = "x, y, z" if layout is None else ", ".join(layout.names)
                where = f"{names} = {', '.join(f'{v:g}' for v in x[k])} mm"
            else:
                shown = x[k] * layout.display_scale()
                where = ", ".join(
                    f"{n} {v:g} {u}"
                    for n, v, u in zip(layout.names, shown, layout.display_units, strict=True)
                )
            bad.append(f"row {k + first_row} ({where}): {exc}")
        if len(bad) == 5:
            break
    return "; ".join(bad)


def _left_out(path: Path, names: tuple[str, ...], defaults: Any) -> list[str]:
    """The columns of ``names`` with a default that the file's header does not have."""
    if not defaults:
        return []
    import csv

    try:
        with Path(path).open(newline="", encoding="utf-8-sig", errors="replace") as fh:
            header = [h.strip() for h in next(csv.reader(fh), [])]
    except OSError:
        return []  # the reader names the file
    return [n for n in names if n in defaults and n not in header]
