"""``pkmcal identify`` and ``pkmcal report``: a calibration from measurements, its summary and its report."""

from __future__ import annotations

from pathlib import Path
from typing import IO, TYPE_CHECKING, Annotated, Any, Literal

import numpy as np
import typer
from rich.markup import escape
from rich.table import Table

from pkmcal.cli import (
    ROBOT_OPT,
    STRICT_EXIT,
    _finite,
    _model,
    _model_help,
    _names,
    _progress_bar,
    _with_command,
    app,
    console,
    err_console,
)
from pkmcal.errors import PkmcalError, shown
from pkmcal.robots import get_kind

if TYPE_CHECKING:
    from pkmcal.identification.result import CalibrationRecord


def _parse_assignments(items: list[str], option: str, with_std: bool) -> dict[str, Any]:
    """``NAME=VALUE`` (or ``NAME=VALUE+-STD``) options into a dict; a malformed one is an error."""
    out: dict[str, Any] = {}
    for item in items:
        name, sep, rest = item.partition("=")
        name = name.strip()
        if name in out:
            raise PkmcalError(f"{option}: {name} given twice")
        try:
            if not sep or not name:
                raise ValueError
            if with_std:
                value, pm, std = rest.replace("±", "+-").partition("+-")
                if not pm:
                    raise ValueError
                out[name] = (float(value), float(std))
            else:
                out[name] = float(rest)
            if not np.all(np.isfinite(out[name])):
                raise ValueError
        except ValueError:
            form = "NAME=VALUE+-STD" if with_std else "NAME=VALUE"
            raise PkmcalError(
                f"{option} {shown(item)}: expected {form} with finite numbers (mm or deg, as in the "
                "calibration file)"
            ) from None
    return out


@app.command("identify")
def identify_cmd(
    robot: Annotated[Path, ROBOT_OPT],
    out: Annotated[Path, typer.Option("--out", help="Calibration file (JSON) to write.")],
    measurements: Annotated[
        Path | None, typer.Option("--measurements", help="Measured poses CSV (positions, orientations).")
    ] = None,
    heights: Annotated[
        Path | None,
        typer.Option("--heights", help="Heights CSV q1..qn,z (the TCP touched a surface of height z, mm)."),
    ] = None,
    distances: Annotated[
        Path | None,
        typer.Option(
            "--distances", help="Distances CSV q1a..qna,q1b..qnb,distance (mm between two TCP positions)."
        ),
    ] = None,
    bed: Annotated[
        Literal["none", "plane"],
        typer.Option(help="Surface of the heights: none (exactly z: a flat level bed) or plane (identified)"),
    ] = "none",
    sigma_height_mm: Annotated[
        float | None, typer.Option(help="Height noise, std (mm); default --sigma-mm.")
    ] = None,
    sigma_distance_mm: Annotated[
        float | None, typer.Option(help="Distance noise, std (mm); default --sigma-mm.")
    ] = None,
    model: Annotated[str, typer.Option(metavar="MODEL", help=_model_help())] = "auto",
    config_priors: Annotated[
        bool,
        typer.Option(
            "--config-priors/--no-config-priors",
            help="Use what the robot file's values are known to (a printer's rods to 0.1 mm): a value the "
            "data determine worse than twice that stays at the file's, the others get it as a prior.",
        ),
    ] = True,
    method: Annotated[
        Literal["nonlinear", "first-order"],
        typer.Option(
            help="nonlinear (exact model, iterated) or first-order (the paper's one step).",
        ),
    ] = "nonlinear",
    sigma_mm: Annotated[float, typer.Option(help="Position measurement noise, std (mm).")] = 0.01,
    sigma_deg: Annotated[float, typer.Option(help="Orientation measurement noise, std (deg).")] = 0.002,
    frame: Annotated[
        Literal["base", "tracker"],
        typer.Option(help="Frame of the measurements."),
    ] = "base",
    registration: Annotated[
        Path | None,
        typer.Option(help="Registration CSV x_base,y_base,z_base,x,y,z (with --frame tracker)."),
    ] = None,
    fix: Annotated[
        list[str] | None,
        typer.Option(help="NAME=VALUE: hold a parameter (mm, deg); repeat or give a comma-separated list."),
    ] = None,
    prior: Annotated[
        list[str] | None,
        typer.Option(
            help="NAME=VALUE+-STD: a prior on a parameter (mm, deg); repeat or give a comma-separated list."
        ),
    ] = None,
    only: Annotated[
        list[str] | None,
        typer.Option(help="Identify only these parameters; repeat or give a comma-separated list."),
    ] = None,
    outliers: Annotated[
        Literal["flag", "drop", "robust"],
        typer.Option(
            help="flag (report, keep in the fit), drop (refit without) or robust (down-weight).",
        ),
    ] = "flag",
    outlier_threshold: Annotated[
        float, typer.Option(help="Flag poses beyond this many times the typical standardised residual.")
    ] = 5.0,
    validate: Annotated[str, typer.Option(help="kfold:K, holdout:F or none.")] = "kfold:5",
    report: Annotated[Path | None, typer.Option(help="Also write an HTML report here.")] = None,
    plan: Annotated[
        Path | None,
        typer.Option(
            "--plan",
            help="The plan summary (plan.json of pkmcal plan) the measurements followed: its prediction is "
            "recorded and shown beside the calibration's, with a warning when the poses are not the plan's "
            "or the accuracy is more than 1.5 times worse.",
        ),
    ] = None,
    max_evaluations: Annotated[
        int | None, typer.Option(help="Residual evaluations allowed to each nonlinear run.")
    ] = None,
    strict: Annotated[
        bool,
        typer.Option(
            help=f"Treat every warning as a failure: exit {STRICT_EXIT} and write nothing.",
        ),
    ] = False,
) -> None:
    """Identify the robot's errors from measurements (poses, heights, distances, in any mix) and write a
    calibration file."""
    from dataclasses import replace

    from pkmcal.data import combine_measurements
    from pkmcal.identification import workflow
    from pkmcal.identification.problem import fit_rigid
    from pkmcal.identification.registration import rigid_fit_covariance
    from pkmcal.identification.result import RegistrationRecord
    from pkmcal.io.calibration_file import save_calibration
    from pkmcal.io.files import check_paths, output_batch
    from pkmcal.io.measurements import read_distances, read_heights, read_measurements, read_registration
    from pkmcal.io.robot_file import load_robot

    if measurements is None and heights is None and distances is None:
        raise PkmcalError(
            "identify needs data: give --measurements (poses), --heights or --distances (any mix, at least "
            "one)"
        )
    check_paths(
        {
            "--robot": robot,
            "--measurements": measurements,
            "--heights": heights,
            "--distances": distances,
            "--registration": registration,
            "--plan": plan,
        },
        {"--out": out, "--report": report},
    )
    if registration is not None and frame != "tracker":
        raise PkmcalError("--registration needs --frame tracker")
    if bed == "plane" and heights is None:
        raise PkmcalError("--bed plane needs --heights: the bed plane is the surface the heights touched")
    if frame == "tracker" and heights is not None:
        raise PkmcalError(
            "--heights are base-frame measurements (the surface the TCP touched); they cannot be used with "
            "--frame tracker (--distances can: a distance is the same in every frame)"
        )
    _finite("--sigma-mm", sigma_mm, positive=True)
    _finite("--sigma-deg", sigma_deg, positive=True)
    if sigma_height_mm is not None:
        _finite("--sigma-height-mm", sigma_height_mm, positive=True)
    if sigma_distance_mm is not None:
        _finite("--sigma-distance-mm", sigma_distance_mm, positive=True)
    _finite("--outlier-threshold", outlier_threshold, positive=True)
    validation = workflow.Validation.parse(validate)
    plan_data = None
    if plan is not None:  # read before the identification: a bad file fails at once
        from pkmcal.io.plan_file import read_plan

        plan_data = read_plan(plan)
    fixed = _parse_assignments(_names(fix), "--fix", with_std=False)
    priors = _parse_assignments(_names(prior), "--prior", with_std=True)
    subset = _names(only) or None
    nominal = load_robot(robot)
    # Every model of a kind has the kind's joints: auto (chosen from the data) reads them as the default's.
    joints = _model(nominal, next(iter(get_kind(nominal.kind).models)) if model == "auto" else model).joints
    meas = combine_measurements(
        None if measurements is None else read_measurements(measurements, joints),
        None if heights is None else read_heights(heights, joints),
        None if distances is None else read_distances(distances, joints),
        joints,
    )
    reg = None
    reg_record: RegistrationRecord | None = None
    if registration is not None:
        base_pts, tracker_pts = read_registration(registration)
        try:
            reg, res = fit_rigid(base_pts, tracker_pts)
            # Its own uncertainty (point noise from the fit's residuals) enters the predicted TCP accuracy.
            reg_cov = rigid_fit_covariance(base_pts, tracker_pts, reg, res)
        except PkmcalError as exc:
            raise PkmcalError(f"{registration}: {exc}") from exc
        reg_record = RegistrationRecord(
            file=str(registration),
            points=int(res.size),
            residual_rms_mm=float(np.sqrt(np.mean(res**2))),
            residual_max_mm=float(np.max(res)),
            residuals_mm=res,
            covariance=reg_cov,
        )
    what = ", ".join(
        f"{n} {noun}"
        for n, noun in ((meas.n_poses, "poses"), (meas.n_heights, "heights"), (meas.n_distances, "distances"))
        if n or (noun == "poses" and meas.n_observations == 0)
    )
    with _progress_bar(f"identifying from {what}", meas.n_observations >= 2000) as progress:
        cal = workflow.identify(
            nominal,
            meas,
            model=model,
            method=method,
            sigma_mm=sigma_mm,
            sigma_deg=sigma_deg,
            frame=frame,
            registration=reg,
            fix=fixed,
            priors=priors,
            only=subset,
            outliers=outliers,
            outlier_threshold=outlier_threshold,
            validation=validation,
            max_evaluations=max_evaluations,
            progress=progress,
            sigma_height_mm=sigma_height_mm,
            sigma_distance_mm=sigma_distance_mm,
            bed=bed,
            config_priors=config_priors,
        )
    if cal.record is None:
        raise PkmcalError("identify returned a calibration without its record")  # identify always records
    record = replace(cal.record, provenance=_with_command(cal.record.provenance), registration=reg_record)
    if plan is not None and plan_data is not None:
        from pkmcal.planning.compare import compare_with_plan

        comparison, plan_warnings = compare_with_plan(cal, meas, plan_data, str(plan))
        every = (*(record.warnings or ()), *plan_warnings)
        record = replace(
            record,
            plan=comparison,
            warnings=every,
            verdict=workflow.verdict(every, validated=record.validated),
        )
    warnings = record.warnings or ()
    if strict and warnings:
        _print_calibration(record, None)
        err_console.print(
            f"[bold red]strict:[/bold red] {len(warnings)} warning(s); nothing written", highlight=False
        )
        raise typer.Exit(STRICT_EXIT)
    html = None
    if report is not None:
        from pkmcal.report import render_report

        html = render_report(record)
    with output_batch() as batch:
        save_calibration(record, batch.stage(out))
        if report is not None and html is not None:
            from pkmcal.io.files import write_with

            text = html
            write_with(batch.stage(report), lambda fh: _write_text(fh, text))
    _print_calibration(record, out, report)


def _write_text(fh: IO[Any], text: str) -> None:
    fh.write(text)


@app.command("report")
def report_cmd(
    calibration: Annotated[Path, typer.Argument(help="Calibration file from identify.")],
    out: Annotated[Path, typer.Option("--out", help="HTML file to write.")],
) -> None:
    """Write a self-contained HTML report of a calibration file."""

    from pkmcal.io.calibration_file import read_calibration, read_calibration_json
    from pkmcal.io.files import check_paths
    from pkmcal.report import write_report

    check_paths({"calibration": calibration}, {"--out": out})
    data = read_calibration_json(calibration)
    try:
        write_report(read_calibration(data), out)
    except PkmcalError as exc:
        raise PkmcalError(f"{calibration}: {exc}") from exc
    console.print(f"wrote {out}", highlight=False)


def _print_calibration(rec: CalibrationRecord, out: Path | None, report: Path | None = None) -> None:
    from pkmcal.identification.result import STATUSES

    meas, ident = rec.measurement, rec.identifiability
    mode = "positions only" if meas.position_only else "full pose"
    if meas.measured == "targets":
        mode = "plate targets"
    sizes = ((meas.n_poses, "poses"), (meas.n_heights, "heights"), (meas.n_distances, "distances"))
    used = ", ".join(f"{n} {noun}" for n, noun in sizes if n or (noun == "poses" and meas.measured != "none"))
    used = f"no poses, {used}" if meas.measured == "none" else f"{mode}, {used}"
    params = rec.parameters
    # One status per parameter (docs/conventions.md); files written before 0.2 have none: derived.
    status = {p.name: p.resolved_status for p in params}
    combos = ident.combinations
    counts = {st: sum(1 for v in status.values() if v == st) for st in STATUSES}
    as_combination = sum(1 for n, v in status.items() if v == "identified" and n in combos)
    shown_counts = [
        f"{n} {st}"
        + (f", {as_combination} of them as combinations" if st == "identified" and as_combination else "")
        for st, n in counts.items()
        if n
    ]
    console.print(
        f"[bold]{rec.model} model[/bold], {rec.method}, {used}: "
        f"rank {ident.rank} of {ident.n_parameters} ({'; '.join(shown_counts)}), "
        + (
            f"first-order rank {ident.first_order_rank} (the exact model separates "
            f"{ident.rank - ident.first_order_rank} more at the fitted geometry), "
            if ident.first_order_rank is not None and ident.first_order_rank < ident.rank
            else ""
        )
        + f"condition number {ident.condition_number:.3g}, sigma0 {rec.sigma0:.3g}",
        highlight=False,
    )
    table = Table(title="identified parameters (each stands for the combination shown, if any)")
    for col in ("parameter", "value", "std", "unit", "identified as"):
        table.add_column(col, justify="right" if col in ("value", "std") else "left")
    for p in params:
        if status[p.name] == "identified" and p.std is not None:
            table.add_row(p.name, f"{p.value:.5g}", f"{p.std:.2g}", p.unit, combos.get(p.name, ""))
    console.print(table)
    for st, text in (
        (
            "absorbed",
            "absorbed (no value of their own, at 0: carried by the identified ones, as combined above)",
        ),
        (
            "held",
            "held at their nominal value (weakly determined: the data determine them worse than 1 mm / "
            "0.1 deg)",
        ),
        ("fixed", "fixed by you (--fix)"),
        ("excluded", "excluded by you (outside --only, at 0)"),
    ):
        names = [
            f"{p.name} = {p.value:g} {p.unit}" if st in ("fixed", "held") and p.value != 0 else p.name
            for p in params
            if status[p.name] == st and p.name not in rec.options.config
        ]
        if names:
            console.print(f"{text}: {', '.join(names)}", highlight=False)
    # What the robot file's values are known to (--config-priors): each parameter's decision, grouped.
    decided: dict[str, list[str]] = {}
    for name, why in rec.options.config.items():
        decided.setdefault(why.split(": ", 1)[0], []).append(f"{name} ({why.split(': ', 1)[-1]})")
    for head, items in decided.items():
        console.print(f"{escape(head)}: {escape('; '.join(items))}", highlight=False)
    if rec.bed is not None:
        shown = []
        for p in rec.bed.parameters:
            std = f" +- {p.std:.2g}" if p.std is not None else ""
            shown.append(f"{p.name} {p.value:.4g}{std} {p.unit} ({p.resolved_status})")
        console.print(f"bed plane ({rec.bed.surface}): {', '.join(shown)}", highlight=False)
    for when, r in (("before", rec.residuals.before), ("after", rec.residuals.after)):
        parts = []
        if r.position_rms_mm is not None and r.position_max_mm is not None:
            parts.append(f"position RMS {r.position_rms_mm:.4g} mm, max {r.position_max_mm:.4g} mm")
        if r.orientation_rms_deg is not None and r.orientation_max_deg is not None:
            parts.append(
                f"orientation RMS {r.orientation_rms_deg:.4g} deg, max {r.orientation_max_deg:.4g} deg"
            )
        if r.height_rms_mm is not None and r.height_max_mm is not None:
            parts.append(f"height RMS {r.height_rms_mm:.4g} mm, max {r.height_max_mm:.4g} mm")
        if r.distance_rms_mm is not None and r.distance_max_mm is not None:
            parts.append(f"distance RMS {r.distance_rms_mm:.4g} mm, max {r.distance_max_mm:.4g} mm")
        console.print(f"residuals {when}: {'; '.join(parts)}", highlight=False)
    nl = rec.nonlinear
    if nl is not None:
        text = f"nonlinear fit on the exact model: {nl.n_free} parameters free"
        extra = nl.numerical_rank_at_solution - nl.n_free
        if extra > 0:
            text += (
                f" (numerical rank at the solution {nl.numerical_rank_at_solution}: {extra} more "
                "direction(s) the data see at the fitted geometry, determined worse than 1 mm / 0.1 deg: "
                "not fitted)"
            )
        c = nl.convergence
        if c is not None:
            text += f", {c.evaluations} evaluations in {c.outer_iterations} round(s), cost {c.cost:.6g}"
            text += f": {c.message}"
        console.print(text, highlight=False)
    flagged = rec.outliers.poses
    if flagged:
        listed = ", ".join(f"{o.pose} ({o.residual_sigma:.3g} sigma)" for o in flagged)
        action = {"flag": "kept in the fit", "drop": "left out of the fit", "robust": "down-weighted"}
        console.print(
            f"[bold yellow]{'outlier poses' if meas.n_heights + meas.n_distances == 0 else 'outliers'}"
            f"[/bold yellow] ({action[rec.outliers.mode]}): {listed}",
            highlight=False,
        )
    v = rec.validation
    if v.scores is not None:
        sc = v.scores
        console.print(
            f"validation ({v.kind}, {sc.folds} fold(s), {sc.points} held-out points): achieved RMS "
            f"{sc.achieved_rms_mm:.4g} mm, predicted {sc.predicted_rms_mm:.4g} mm "
            f"(ratio {sc.ratio:.3g})",
            highlight=False,
        )
    elif v.skipped_reason is not None:
        console.print(f"validation skipped: {v.skipped_reason}", highlight=False)
    if rec.plan is not None:
        from pkmcal.cli.plan import print_plan_comparison

        print_plan_comparison(rec)
    fe = rec.frame_estimate
    if fe is not None:
        console.print(
            f"base-from-tracker: rotation {np.round(fe.base_from_tracker_rotation_deg, 5).tolist()} deg, "
            f"translation {np.round(fe.base_from_tracker_translation_mm, 4).tolist()} mm ({fe.source})",
            highlight=False,
        )
        if fe.warning:
            console.print(f"[bold yellow]warning:[/bold yellow] {escape(fe.warning)}", highlight=False)
    for w in rec.warnings or ():
        console.print(f"[bold yellow]warning:[/bold yellow] {escape(w.message)}", highlight=False)
    if out is not None:
        console.print(f"wrote {out}" + ("" if report is None else f" and {report}"), highlight=False)
    if rec.verdict:
        style = "green" if rec.verdict.startswith("ok") else "yellow"
        console.print(f"[bold {style}]verdict:[/bold {style}] {escape(rec.verdict)}", highlight=False)
