"""``pkmcal plan``: which poses to measure, how many, in what order (docs/planning.md).

Thin: :mod:`pkmcal.planning` chooses and predicts; this module reads the robot file (and the poses already
measured, or a calibration to plan at), writes the poses CSV and its JSON summary, and prints.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import numpy as np
import typer
from rich.markup import escape
from rich.table import Table

from pkmcal.cli import (
    _command_record,
    _finite,
    _model,
    _model_help,
    _names,
    _tools,
    app,
    console,
    err_console,
)
from pkmcal.errors import PkmcalError, shown

if TYPE_CHECKING:
    from pkmcal.identification.result import CalibrationRecord
    from pkmcal.planning.constraints import LineOfSight


def _triple(option: str, text: str, what: str) -> list[float]:
    """``x,y,z`` of ``option``: three finite numbers."""
    try:
        values = [float(p.strip()) for p in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 3 or not all(math.isfinite(v) and abs(v) <= 1e6 for v in values):
        raise PkmcalError(f"{option} must be three numbers {what}, got {shown(text)}")
    return values


def _line_of_sight(
    tracker: str | None, max_incidence_deg: float | None, normal: str | None
) -> LineOfSight | None:
    """``--tracker``, ``--max-incidence-deg`` and ``--reflector-normal`` as a line-of-sight constraint."""
    from pkmcal.planning.constraints import DEFAULT_MAX_INCIDENCE_DEG, LineOfSight

    if tracker is None:
        for option, value in (("--max-incidence-deg", max_incidence_deg), ("--reflector-normal", normal)):
            if value is not None:
                raise PkmcalError(f"{option} goes with --tracker (where the tracker stands)")
        return None
    t = _triple("--tracker", tracker, "X,Y,Z (mm, base frame)")
    a = DEFAULT_MAX_INCIDENCE_DEG if max_incidence_deg is None else max_incidence_deg
    if not (math.isfinite(a) and 0 < a <= 90):
        raise PkmcalError(f"--max-incidence-deg must be in (0, 90] deg, got {a}")
    n = None
    if normal is not None:
        n = _triple("--reflector-normal", normal, "nx,ny,nz (plate frame)")
        if not any(n):
            raise PkmcalError(f"--reflector-normal must not be 0,0,0, got {normal!r}")
    return LineOfSight(np.array(t), math.radians(a), None if n is None else np.array(n))


#: Most candidate poses ``plan`` draws: their sensitivities and the search's work on them are held in memory.
MAX_CANDIDATES = 100_000
#: What was measured (examples/irb360.toml, complete model, full poses, 40 poses planned, on a 2-core
#: machine): candidates, their peak memory and time.
CANDIDATES_MEASURED = (50_000, "1.1 GB and 215 s")


def _finite_or_none(v: float) -> float | None:
    return v if math.isfinite(v) else None


@app.command("plan")
def plan_cmd(
    robot: Annotated[Path, typer.Option("--robot", help="Robot file (TOML), see docs/formats.md.")],
    out: Annotated[
        Path,
        typer.Option(
            "--out",
            help="Poses CSV to write (q1,q2,... in the measurement files' joint units, in measuring order); "
            "the summary is written beside it with the suffix .json.",
        ),
    ],
    poses: Annotated[int | None, typer.Option("--poses", help="Number of poses to plan.")] = None,
    target_mm: Annotated[
        float | None,
        typer.Option(
            "--target-mm",
            help="Plan the fewest poses whose predicted TCP RMS over the region and tools is at most this "
            "(mm), instead of --poses.",
        ),
    ] = None,
    max_poses: Annotated[int, typer.Option(help="Most poses --target-mm may plan.")] = 300,
    measure: Annotated[
        Literal["full", "positions", "targets", "heights"] | None,
        typer.Option(
            help="What will be measured at each pose: full (TCP and plate orientation), positions (TCP), "
            "targets (plate targets of the robot file, see --plate-targets) or heights (the TCP touches "
            "the surface z = --surface-mm). Default: full, or positions for a model that does not "
            "predict the plate's orientation."
        ),
    ] = None,
    plate_targets: Annotated[
        list[str] | None,
        typer.Option(
            "--plate-targets",
            help="Plate targets measured with --measure targets (names of the robot file's \\[targets]; "
            "repeat or comma-separate). Default: all of them.",
        ),
    ] = None,
    tool: Annotated[
        list[str] | None,
        typer.Option(
            "--tool",
            help="Another tool x,y,z (mm, plate frame) the accuracy must hold for (repeatable); the robot "
            "file's tool always counts.",
        ),
    ] = None,
    sigma_mm: Annotated[float, typer.Option(help="Position (or height) noise, std (mm).")] = 0.01,
    sigma_deg: Annotated[float, typer.Option(help="Orientation noise, std (deg).")] = 0.002,
    candidates: Annotated[
        int,
        typer.Option(
            help=f"Candidate poses drawn from the workspace (10 to {MAX_CANDIDATES}, held in memory)."
        ),
    ] = 5000,
    region_poses: Annotated[
        int, typer.Option(help="Poses of the working region where the accuracy is predicted.")
    ] = 400,
    seed: Annotated[int, typer.Option(help="Seed of the candidates, the region and the search.")] = 0,
    include: Annotated[
        Path | None,
        typer.Option(
            "--include",
            help="Poses already measured (a measurement CSV; a heights CSV with --measure heights): in "
            "every plan, not planned again.",
        ),
    ] = None,
    min_spacing: Annotated[
        float, typer.Option(help="Minimum distance between the TCPs of two planned poses (mm).")
    ] = 0.0,
    model: Annotated[str, typer.Option(metavar="MODEL", help=_model_help())] = "complete",
    criterion: Annotated[
        Literal["tcp", "d"],
        typer.Option(
            help="tcp: the predicted TCP variance over the region and tools; d: D-optimality (log det)."
        ),
    ] = "tcp",
    surface_mm: Annotated[
        float, typer.Option(help="Height z of the surface touched with --measure heights (mm).")
    ] = 0.0,
    tracker: Annotated[
        str | None,
        typer.Option(
            "--tracker",
            help="Tracker position X,Y,Z (mm, base frame): candidates whose reflector (the TCP, or each "
            "plate target with --measure targets) it sees at more than --max-incidence-deg from the "
            "reflector's normal are removed.",
        ),
    ] = None,
    max_incidence_deg: Annotated[
        float | None,
        typer.Option(
            help="Largest incidence angle of the beam on a reflector (deg, from its normal; with --tracker, "
            "default 30: the usual acceptance half-angle of a retro-reflector)."
        ),
    ] = None,
    reflector_normal: Annotated[
        str | None,
        typer.Option(
            "--reflector-normal",
            help="The reflectors' normal nx,ny,nz (plate frame; with --tracker). Default: aimed at the "
            "tracker from the middle of the workspace.",
        ),
    ] = None,
    from_calibration: Annotated[
        Path | None,
        typer.Option(
            "--from",
            help="Plan at the identified geometry of this calibration file (sequential: with --include, the "
            "poses already measured).",
        ),
    ] = None,
) -> None:
    """Plan the poses of a calibration: which to measure, how many, in what order, and the accuracy they
    will give (predicted TCP RMS and max over the working region and tools)."""
    from pkmcal.io.files import check_paths, output_batch, write_json
    from pkmcal.io.measurements import read_heights, read_measurements, write_joints
    from pkmcal.io.plan_file import plan_to_dict
    from pkmcal.io.robot_file import load_robot
    from pkmcal.planning import Measured, accuracy_curve, how_many, plan_poses, prepare
    from pkmcal.planning.criteria import DEFAULT_ERROR_SIZES
    from pkmcal.planning.summary import HowManyRow, PlanPrediction, PlanSummary, ToolPrediction

    summary = out.with_suffix(".json")
    if summary == out:
        raise PkmcalError(
            f"--out {out}: give the poses CSV a name not ending in .json (the summary is {summary})"
        )
    figure = out.with_name(out.stem + "_how_many.png")
    check_paths(
        {"--robot": robot, "--include": include, "--from": from_calibration},
        {"--out": out, "summary": summary, "how-many figure": figure},
    )
    if (poses is None) == (target_mm is None):
        raise PkmcalError("give either --poses N or --target-mm X (the accuracy to reach)")
    if poses is not None and poses < 1:
        raise PkmcalError(f"--poses must be >= 1, got {poses}")
    if target_mm is not None:
        _finite("--target-mm", target_mm, positive=True)
    if max_poses < 1:
        raise PkmcalError(f"--max-poses must be >= 1, got {max_poses}")
    _finite("--sigma-mm", sigma_mm, positive=True)
    _finite("--sigma-deg", sigma_deg, positive=True)
    _finite("--min-spacing", min_spacing)
    if not math.isfinite(surface_mm):
        raise PkmcalError(f"--surface-mm must be a finite number, got {surface_mm}")
    if not 10 <= candidates <= MAX_CANDIDATES:
        raise PkmcalError(
            f"--candidates must be between 10 and {MAX_CANDIDATES} (each candidate's sensitivities are held "
            f"in memory: {CANDIDATES_MEASURED[0]} candidates took {CANDIDATES_MEASURED[1]} for the complete "
            f"rotary Delta), got {candidates}"
        )
    if region_poses < 1:
        raise PkmcalError(f"--region-poses must be >= 1, got {region_poses}")
    sight = _line_of_sight(tracker, max_incidence_deg, reflector_normal)
    if sight is not None and measure == "heights":
        raise PkmcalError("--tracker goes with what a tracker measures: not with --measure heights")
    nominal = load_robot(robot)
    bound = _model(nominal, model)
    if measure is None:
        measure = "full" if bound.predicts_orientation else "positions"
    names = tuple(_names(plate_targets))
    if measure == "targets":
        names = names or tuple(n for n, _ in nominal.targets)
        if not names:
            raise PkmcalError(
                f"--measure targets: {robot} defines no \\[targets] (and no --plate-targets given)"
            )
        for t in names:
            try:
                nominal.target(t)
            except PkmcalError as exc:
                raise PkmcalError(f"--plate-targets: {exc}") from exc
    elif names:
        raise PkmcalError("--plate-targets goes with --measure targets")
    dk = None
    if from_calibration is not None:
        from pkmcal.identification.calibration import calibration_from_model
        from pkmcal.io.calibration_file import read_calibration_json, read_identified_model

        identified = read_identified_model(
            read_calibration_json(from_calibration), source=str(from_calibration)
        )
        cal = calibration_from_model(identified, source=str(from_calibration))
        cal.check_robot(nominal)
        if cal.model != bound.model:
            raise PkmcalError(
                f"--from {from_calibration}: the calibration is of the {cal.model} model, the plan of "
                f"{bound.model} (--model)"
            )
        dk = cal.dk
    included = None
    if include is not None:
        if measure == "heights":
            included = read_heights(include, bound.joints).q
        else:
            included = read_measurements(include, bound.joints).q
    measured = Measured(
        what=measure,
        sigma_mm=sigma_mm,
        sigma_rad=math.radians(sigma_deg),
        targets=names,
        surface_mm=surface_mm,
    )
    tools = _tools(tool, bound)
    rng = np.random.default_rng(seed)
    with err_console.status(f"drawing {candidates} candidate poses and their sensitivities..."):
        problem = prepare(
            bound,
            measured,
            tools=np.array(tools) if tools else None,
            candidates=candidates,
            region_poses=region_poses,
            rng=rng,
            included_q=included,
            dk=dk,
            line_of_sight=sight,
        )
    if target_mm is not None:
        with err_console.status(f"finding the fewest poses for {target_mm:g} mm..."):
            poses = how_many(
                problem, target_mm, max_poses=max_poses, criterion=criterion, min_spacing=min_spacing, rng=rng
            )
    assert poses is not None
    with err_console.status(f"planning {poses} poses..."):
        plan = plan_poses(problem, poses, criterion=criterion, min_spacing=min_spacing, rng=rng)
    curve = accuracy_curve(problem, plan.selection)
    q = plan.quality
    unit = bound.joints.display_units[0]
    all_tools = [list(map(float, t)) for t in problem.region.tools]
    scale = bound.joints.display_scale()
    summary_record = PlanSummary(
        robot=str(robot),
        kind=nominal.kind,
        model=bound.model,
        measure=measure,
        plate_targets=tuple(names),
        surface_mm=surface_mm if measure == "heights" else None,
        tools_mm=tuple(tuple(t) for t in all_tools),
        sigma_mm=sigma_mm,
        sigma_deg=sigma_deg,
        criterion=criterion,
        candidates=int(problem.q.shape[0]),
        region_poses=region_poses,
        seed=seed,
        from_calibration=None if from_calibration is None else str(from_calibration),
        target_mm=target_mm,
        line_of_sight=None
        if sight is None
        else {
            "tracker_mm": [float(v) for v in sight.tracker_mm],
            "max_incidence_deg": math.degrees(sight.max_incidence_rad),
            "reflector_normal": [float(v) for v in np.asarray(problem.reflector_normal)],
            "normal_given": sight.normal is not None,
            "removed": problem.removed_by_line_of_sight,
            "kept": int(problem.q.shape[0]),
        },
        poses=int(plan.q.shape[0]),
        included=int(problem.included_q.shape[0]),
        joint_units=tuple(bound.joints.display_units),
        joints=plan.q * scale,
        included_joints=problem.included_q * scale,
        rank=q.rank,
        n_base=q.n_base,
        base=tuple(problem.basis.base_names),
        rows_per_pose=problem.rows_per_pose,
        min_poses_full_rank=problem.min_poses,
        greedy_full_rank_poses=plan.n_full_rank_greedy,
        predicted=PlanPrediction(
            tcp_rms_mm=q.tcp_rms_mm,
            tcp_max_mm=q.tcp_max_mm,
            per_tool=tuple(
                ToolPrediction(tool_mm=tuple(t), rms_mm=r, max_mm=m, unseen_rms_mm=u)
                for t, r, m, u in zip(
                    all_tools, q.per_tool_rms_mm, q.per_tool_max_mm, q.unseen_rms_mm, strict=True
                )
            ),
            unseen_error_sizes=dict(DEFAULT_ERROR_SIZES),
        ),
        observability={"o1": q.o1, "o2": q.o2, "o3": q.o3, "o4": q.o4, "log_det": q.log_det},
        efficiency={
            "d_at_least": plan.d_efficiency,
            "tcp_at_least": plan.tcp_efficiency,
            "d_bound_iterations": None if plan.d_bound is None else plan.d_bound.iterations,
            "tcp_bound_iterations": None if plan.tcp_bound is None else plan.tcp_bound.iterations,
            "tcp_bound_rms_mm": None if plan.tcp_bound is None else math.sqrt(max(plan.tcp_bound.bound, 0.0)),
        },
        path={
            "unit": unit,
            "selection_order": plan.path_selection,
            "measuring_order": plan.path_measuring,
            "shorter_by": 1.0 - plan.path_measuring / plan.path_selection if plan.path_selection > 0 else 0.0,
        },
        how_many=tuple(
            HowManyRow(
                poses=k + problem.included_q.shape[0],
                tcp_rms_mm=_finite_or_none(c.tcp_rms_mm),
                tcp_max_mm=_finite_or_none(c.tcp_max_mm),
            )
            for k, c in curve
        ),
        provenance=_command_record(),
    )
    record = plan_to_dict(summary_record)
    with output_batch() as batch:
        write_joints(batch.stage(out), plan.q, bound.joints)
        write_json(batch.stage(summary), record)
        _save_how_many(record, batch.stage(figure))
    _print_plan(record, out, summary, figure)


def _save_how_many(rec: dict[str, Any], path: Path) -> None:
    """Draw the how-many figure of a plan summary (:func:`pkmcal.plots.how_many_figure`) into ``path``."""
    from pkmcal.plots import how_many_figure, save_figure

    rows = rec["how_many"]
    nan = float("nan")
    p = rec["predicted"]
    n = rec["poses"] + rec["included"]
    fig = how_many_figure(
        np.array([r["poses"] for r in rows], dtype=float),
        np.array([nan if r["tcp_rms_mm"] is None else r["tcp_rms_mm"] for r in rows]),
        np.array([nan if r["tcp_max_mm"] is None else r["tcp_max_mm"] for r in rows]),
        chosen_poses=n,
        chosen_rms_mm=p["tcp_rms_mm"],
        chosen_max_mm=p["tcp_max_mm"],
        bound_rms_mm=rec["efficiency"]["tcp_bound_rms_mm"],
        target_mm=rec["target_mm"],
        title=f"{Path(rec['robot']).name}: {rec['kind']} {rec['model']}, {rec['measure']}, "
        f"{len(rec['tools_mm'])} tool(s), noise {rec['sigma']['mm']:g} mm / {rec['sigma']['deg']:g} deg",
    )
    save_figure(fig, path)


def _print_plan(rec: dict[str, Any], out: Path, summary: Path, figure: Path) -> None:
    p = rec["predicted"]
    console.print(
        f"planned {rec['poses']} poses ({rec['measure']}, {rec['kind']} {rec['model']})"
        + (f" besides {rec['included']} already measured" if rec["included"] else "")
        + f": rank {rec['rank']} of {rec['n_base']} identifiable "
        f"(full rank from {rec['greedy_full_rank_poses']} poses; {rec['rows_per_pose']} rows per pose)",
        highlight=False,
    )
    los = rec.get("line_of_sight")
    if los is not None:
        console.print(
            f"line of sight: tracker at {los['tracker_mm']} mm, reflector normal "
            f"{[round(v, 4) for v in los['reflector_normal']]} (plate frame"
            + ("" if los["normal_given"] else ", aimed at the tracker from the middle of the workspace")
            + f"), at most {los['max_incidence_deg']:g} deg: {los['removed']} of "
            f"{los['removed'] + los['kept']} candidates removed, {los['kept']} kept",
            highlight=False,
        )
    sizes = p["unseen_error_sizes"]
    table = Table(title="predicted TCP error after compensation (1 sigma)")
    for col in ("tool (mm)", "RMS (mm)", "max (mm)", "unseen RMS (mm)"):
        table.add_column(col)
    for t in p["per_tool"]:
        table.add_row(
            ", ".join(f"{v:g}" for v in t["tool_mm"]),
            f"{t['rms_mm']:.4g}",
            f"{t['max_mm']:.4g}",
            f"{t['unseen_rms_mm']:.3g}",
        )
    console.print(table)
    console.print(
        "unseen RMS: the part of a tool's error these measurements cannot see (for errors of "
        f"{sizes['mm']:g} mm, {sizes['deg']:g} deg), which no number of poses removes; RMS and max leave it "
        "out (docs/planning.md)",
        highlight=False,
    )
    console.print(f"all tools: RMS {p['tcp_rms_mm']:.4g} mm, max {p['tcp_max_mm']:.4g} mm", highlight=False)
    o = rec["observability"]
    e = rec["efficiency"]
    console.print(
        f"observability O1 {o['o1']:.3g}, O2 {o['o2']:.3g}, O3 {o['o3']:.3g}, O4 {o['o4']:.3g}; "
        f"efficiency against the relaxed optimum: D at least {e['d_at_least']:.3f}, "
        f"TCP at least {e['tcp_at_least']:.3f}",
        highlight=False,
    )
    path = rec["path"]
    console.print(
        f"measuring path {path['measuring_order']:.4g} {path['unit']} in joint space "
        f"({100 * path['shorter_by']:.0f} % shorter than the selection order's "
        f"{path['selection_order']:.4g})",
        highlight=False,
    )
    _print_how_many(rec, figure)
    for t in p["per_tool"]:
        if t["unseen_rms_mm"] > max(1e-6, 0.1 * t["rms_mm"]):
            err_console.print(
                f"[bold yellow]note:[/bold yellow] tool {escape(str(t['tool_mm']))}: the measurements "
                f"cannot see {t['unseen_rms_mm']:.3g} mm RMS of its error (errors of {sizes['mm']:g} mm, "
                f"{sizes['deg']:g} deg): no "
                "plan removes it; measure full poses or several plate targets",
                highlight=False,
            )
    console.print(f"wrote {out}, {summary} and {figure}", highlight=False)


#: Rows of the printed how-many table at most (the full table is in the summary's ``how_many``).
HOW_MANY_ROWS = 12


def _print_how_many(rec: dict[str, Any], figure: Path) -> None:
    """The predicted accuracy against the number of poses, from full rank on (thinned to
    :data:`HOW_MANY_ROWS` rows, the planned count kept), then the plan itself: always printed, also when the
    greedy selection's nested plans are below full rank up to the planned count."""
    n = rec["poses"] + rec["included"]
    rows = [r for r in rec["how_many"] if r["tcp_rms_mm"] is not None]
    if len(rows) > HOW_MANY_ROWS:
        keep = set(np.round(np.linspace(0, len(rows) - 1, HOW_MANY_ROWS)).astype(int).tolist())
        keep |= {k for k, r in enumerate(rows) if r["poses"] == n}
        rows = [rows[k] for k in sorted(keep)]
    table = Table(title=f"how many: the greedy selection's first k poses (figure: {escape(str(figure))})")
    for col in ("poses", "RMS (mm)", "max (mm)"):
        table.add_column(col, justify="right")
    for r in rows:
        table.add_row(str(r["poses"]), f"{r['tcp_rms_mm']:.4g}", f"{r['tcp_max_mm']:.4g}")
    bound = rec["efficiency"]["tcp_bound_rms_mm"]
    table.add_row(
        f"{n} (the plan)",
        f"{rec['predicted']['tcp_rms_mm']:.4g}",
        f"{rec['predicted']['tcp_max_mm']:.4g}",
        style="bold",
    )
    console.print(table)
    console.print(
        f"the greedy rows are its nested plans, not exchanged; the last row is the plan of {n} poses"
        + ("" if rows else " (the greedy selection is below full rank up to it)"),
        highlight=False,
    )
    if bound is not None:
        console.print(
            f"no plan of {n} poses from the candidates can predict less than {bound:.4g} mm RMS "
            "(the relaxed bound)",
            highlight=False,
        )


def print_plan_comparison(rec: CalibrationRecord) -> None:
    """``identify``'s lines on the plan its measurements followed (``--plan``): the plan's prediction, the
    calibration's own, and the validation, each said for what it is."""
    p = rec.plan
    if p is None:
        return
    table = Table(title=f"against the plan {escape(p.file)} ({p.poses} poses, {p.measure})")
    for col in ("TCP error after compensation", "RMS (mm)", "max (mm)", "what it is"):
        table.add_column(col)
    table.add_row(
        "plan, measured tool",
        f"{p.predicted_tool_rms_mm:.4g}",
        f"{p.predicted_tool_max_mm:.4g}",
        f"predicted by the plan at its poses (noise {p.sigma_mm:g} mm, {p.sigma_deg:g} deg)",
    )
    table.add_row(
        "plan, all its tools",
        f"{p.predicted_tcp_rms_mm:.4g}",
        f"{p.predicted_tcp_max_mm:.4g}",
        "the same over the plan's tools",
    )
    if p.achieved_tcp_rms_mm is not None and p.achieved_tcp_max_mm is not None:
        ratio = p.ratio
        table.add_row(
            "this calibration, measured tool",
            f"{p.achieved_tcp_rms_mm:.4g}",
            f"{p.achieved_tcp_max_mm:.4g}",
            "predicted from its covariance at the poses measured"
            + ("" if ratio is None else f" ({ratio:.3g} x the plan's)"),
        )
    sc = rec.validation.scores
    if sc is not None:
        table.add_row(
            "validation, held-out poses",
            f"{sc.achieved_rms_mm:.4g}",
            f"{sc.achieved_max_mm:.4g}",
            "measured residuals (noise included): not the same quantity",
        )
    console.print(table)
    if p.poses_match is not None:
        detail = (
            ""
            if p.joint_mismatch is None
            else f", largest joint difference {p.joint_mismatch:.3g} {p.joint_unit}"
        )
        console.print(
            f"measured poses {'are' if p.poses_match else 'are NOT'} the plan's{detail}",
            highlight=False,
        )
