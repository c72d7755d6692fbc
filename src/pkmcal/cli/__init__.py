"""The ``pkmcal`` command line (thin: parses options, calls the library, writes files).

Every command works for any registered robot kind (:mod:`pkmcal.robots`), picked by the robot file's
``kind``: the command line imports the registry only, never a kind's module.
"""

from __future__ import annotations

import csv
import errno
import functools
import io
import os
import signal
import sys
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, TYPE_CHECKING, Annotated, Any, Literal, cast

import numpy as np
import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from pkmcal.errors import PkmcalError, shown
from pkmcal.robots import Kind, Robot, RobotModel, default_kind, get_kind, kinds

if TYPE_CHECKING:
    from pkmcal.identification.result import CalibrationRecord, Provenance


def _flags_show_no_type() -> None:
    """Show no value type after a flag in ``--help`` (``--version``, not ``--version <bool>``).

    Typer (0.29) prints every option's type in its Rich help, a flag's ``<bool>`` too, as if the flag took a
    value. A flag takes none: its type is left out (for every command, ``--help`` included). Versions of
    Typer without :meth:`typer.core.TyperOption.display_type_rich` print no type after flags already.
    """
    from typer.core import TyperOption

    shown = getattr(TyperOption, "display_type_rich", None)
    if shown is None or getattr(shown, "flags_show_no_type", False):
        return

    def display_type_rich(self: TyperOption, ctx: Any) -> str | None:
        if self.is_flag or self.count:
            return None
        value: str | None = shown(self, ctx=ctx)
        return value

    display_type_rich.flags_show_no_type = True  # type: ignore[attr-defined]
    TyperOption.display_type_rich = display_type_rich  # type: ignore[method-assign]


_flags_show_no_type()

app = typer.Typer(
    name="pkmcal",
    help="Geometric calibration of parallelogram-based parallel robots with their complete geometry.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
reproduce_app = typer.Typer(help="Reproduce the paper's studies.", no_args_is_help=True)
app.add_typer(reproduce_app, name="reproduce")

console = Console()
err_console = Console(stderr=True)

#: Exit code of ``identify --strict`` when the calibration has warnings (errors exit with 2).
STRICT_EXIT = 3


def _version(value: bool) -> None:
    if value:
        from pkmcal import __version__

        console.print(f"pkmcal {__version__}", highlight=False)
        raise typer.Exit()


@app.callback()
def _main_options(
    version: Annotated[
        bool,
        typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit."),
    ] = False,
) -> None:
    """Geometric calibration of parallelogram-based parallel robots with their complete geometry."""


def _finite(option: str, value: float, *, positive: bool = False) -> float:
    """``value`` if it is finite and >= 0 (> 0 with ``positive``), else an error naming ``option``."""
    if not np.isfinite(value) or value < 0 or (positive and value == 0):
        want = "a finite number > 0" if positive else "a finite number >= 0"
        raise PkmcalError(f"{option} must be {want}, got {value:g}")
    return value


#: A ``--tool`` longer than this many times the robot's characteristic length (its rods) is refused.
MAX_TOOL_LENGTHS = 3.0


def _tools(items: list[str] | None, model: RobotModel) -> list[list[float]]:
    """``--tool x,y,z`` (mm, plate frame), repeated, each within :data:`MAX_TOOL_LENGTHS` times
    ``model``'s characteristic length (:attr:`~pkmcal.robots.base.RobotModel.characteristic_length`) of the
    plate's centre: a longer tool is a typing or unit error (metres, inches), not a tool."""
    out = []
    limit = MAX_TOOL_LENGTHS * model.characteristic_length
    for item in items or []:
        parts = [p.strip() for p in item.split(",")]
        try:
            values = [float(p) for p in parts]
        except ValueError:
            values = []
        if len(values) != 3 or not all(np.isfinite(v) for v in values):
            raise PkmcalError(f"--tool must be three numbers x,y,z (mm, plate frame), got {shown(item)}")
        length = float(np.linalg.norm(values))
        if length > limit:
            raise PkmcalError(
                f"--tool {shown(item)}: {length:.6g} mm from the plate's centre, more than "
                f"{MAX_TOOL_LENGTHS:g} times the robot's characteristic length "
                f"({model.characteristic_length:g} mm, its rods): give the tool in mm, plate frame"
            )
        out.append(values)
    return out


def _names(items: list[str] | None) -> list[str]:
    """Values of an option that may be repeated and may hold comma-separated lists."""
    return [part.strip() for item in items or [] for part in item.split(",") if part.strip()]


#: The paper's Fig. 7 case ("more configurations and lower noise"): our documented choice.
FIG7_STEP_DEG = 1.0
FIG7_NOISE = 0.001


@reproduce_app.command("planar")
def reproduce_planar(
    out: Annotated[Path, typer.Option(help="Output folder.")] = Path("out/planar"),
    seed: Annotated[int, typer.Option(help="Seed of the measurement noise.")] = 0,
    noise_mm: Annotated[float, typer.Option(help="Position noise, standard deviation (mm).")] = 0.003,
    noise_deg: Annotated[float, typer.Option(help="Plate-angle noise, standard deviation (deg).")] = 0.003,
    step_deg: Annotated[
        float, typer.Option(help="Step between identification configurations over q = -45..45 deg (deg).")
    ] = 5.0,
) -> None:
    """The planar parallelogram mechanism of the paper (section III, Table 2, Figs 5-7)."""
    from pkmcal.io.files import ensure_dir, write_json, write_with
    from pkmcal.plots import save_figure, strategy_error_figure
    from pkmcal.studies.planar import PlanarStudyConfig, run_planar_study, study_summary

    cfg = PlanarStudyConfig(seed=seed, noise_mm=noise_mm, noise_deg=noise_deg, step_deg=step_deg)
    more = PlanarStudyConfig(seed=seed, noise_mm=FIG7_NOISE, noise_deg=FIG7_NOISE, step_deg=FIG7_STEP_DEG)
    with console.status("identifying and evaluating the planar mechanism..."):
        result = run_planar_study(cfg)
        result_more = run_planar_study(more)
    summary = study_summary(result)
    summary["more_data"] = {
        k: v
        for k, v in study_summary(result_more).items()
        if k in ("noise", "configurations", "evaluation", "floor_mm")
    }
    ensure_dir(out)
    q_deg = np.degrees(result.q_eval)
    figures = []
    for fig_no, h in zip((5, 6), result.config.h_evaluation, strict=False):
        name = f"fig{fig_no}_h{h:g}.png"
        title = (
            f"Planar mechanism, tool h = {h:g} mm (identified at h = {cfg.h_identification:g} mm)\n"
            f"{summary['configurations']['identification']} configurations, "  # type: ignore[index]
            f"noise {noise_mm:g} mm / {noise_deg:g} deg, seed {seed}"
        )
        save_figure(strategy_error_figure(q_deg, result.errors[h], title, floor=result.floor[h]), out / name)
        figures.append(name)
    h7 = max(more.h_evaluation)
    name = f"fig7_h{h7:g}_more_data.png"
    title = (
        f"Planar mechanism, tool h = {h7:g} mm: more configurations, lower noise\n"
        f"{summary['more_data']['configurations']['identification']} configurations, "  # type: ignore[index]
        f"noise {FIG7_NOISE:g} mm / {FIG7_NOISE:g} deg, seed {seed}"
    )
    save_figure(
        strategy_error_figure(q_deg, result_more.errors[h7], title, floor=result_more.floor[h7]), out / name
    )
    figures.append(name)
    summary["figures"] = figures

    def write_errors(fh: IO[Any]) -> None:
        w = csv.writer(fh)
        cols = [(h, s) for h, per in result.errors.items() for s in per]
        w.writerow(["q_deg"] + [f"err_{s}_h{h:g}_mm" for h, s in cols])
        for k, qd in enumerate(q_deg):
            w.writerow([f"{qd:.6g}"] + [f"{result.errors[h][s][k]:.9g}" for h, s in cols])

    write_with(out / "errors.csv", write_errors)
    write_json(out / "summary.json", summary)
    _print_planar(summary, out)


def _print_planar(summary: dict[str, Any], out: Path) -> None:
    console.print(
        f"[bold]planar mechanism[/bold]: rank {summary['rank']} of "
        f"{summary['improved_identification']['n_parameters']}, base {', '.join(summary['base'])}"
    )
    for b, c in summary["combinations"].items():
        console.print(f"  {b} is identified as {c}")
    table = Table(title="identified base errors (complete model)")
    for col in ("parameter", "identified", "std", "truth (first order)", "unit"):
        table.add_column(col, justify="right")
    for name, rec in summary["identified"].items():
        table.add_row(
            name, f"{rec['value']:.6g}", f"{rec['std']:.2g}", f"{summary['truth'][name]:.6g}", rec["unit"]
        )
    console.print(table)
    ev = Table(title="TCP error after compensation, max |e| / RMS (mm)")
    ev.add_column("tool h (mm)")
    strategies = list(next(iter(summary["evaluation"].values())))
    for s in strategies:
        ev.add_column(s, justify="right")
    for block, evals in (("", summary["evaluation"]), (" more data", summary["more_data"]["evaluation"])):
        for h, per in evals.items():
            ev.add_row(
                h + block, *(f"{per[s]['max_abs_mm']:.4f} / {per[s]['rms_mm']:.4f}" for s in strategies)
            )
    console.print(ev)
    floors = ", ".join(f"h = {h} mm: {v:.4f}" for h, v in summary["floor_mm"].items())
    console.print(f"predicted noise floor (1 sigma, max over poses, mm): {floors}", highlight=False)
    nl = summary["nonlinear_identification"]
    conv = nl["convergence"]
    console.print(
        f"nonlinear identification: {nl['n_free']} free parameters ({', '.join(nl['free'])}), "
        f"{conv['evaluations']} evaluations, {conv['outer_iterations']} free-set rounds: {conv['message']}",
        highlight=False,
    )
    console.print(f"wrote {out}/summary.json, errors.csv and {', '.join(summary['figures'])}")


ROBOT_OPT = typer.Option("--robot", help="Robot file (TOML), see docs/formats.md.")


def _model_choices(kind: Kind) -> str:
    """``<complete|simplified>``: the model names of ``kind``, then its aliases."""
    names = "|".join(kind.models)
    aliases = ", ".join(f"{a} = {t}" for a, t in kind.aliases.items())
    return f"<{names}>" + (f" ({aliases})" if aliases else "")


def _model_help() -> str:
    """The ``--model`` help: each kind's models, their sizes and aliases."""
    per = []
    for name in kinds():
        kind = get_kind(name)
        sizes = ", ".join(f"{m} {cls.layout.size}" for m, cls in kind.models.items())
        per.append(f"kind {name}: {_model_choices(kind)}, errors: {sizes}")
    return (
        "Error model of the robot file's kind, or auto (default): the kind's first model, or for heights and "
        "distances alone its firmware's model (linear_delta: classical); " + "; ".join(per) + "."
    )


def _model(robot: Robot, model: str) -> RobotModel:
    """The error model ``model`` (a name or an alias) of ``robot``'s kind, or an error naming ``--model``."""
    kind = get_kind(robot.kind)
    try:
        kind.model_name(model)
    except PkmcalError:
        names = ", ".join([*kind.models, *kind.aliases])
        raise PkmcalError(
            f"--model must be one of {names} for a {kind.name} robot (its error models), got {model!r}"
        ) from None
    return kind.model(robot, model)


def _command_record() -> dict[str, Any]:
    """Provenance written into every output file: version, command line and creation time (UTC)."""
    from datetime import UTC, datetime

    from pkmcal import __version__

    return {
        "pkmcal_version": __version__,
        "command": ["pkmcal", *sys.argv[1:]],
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
    }


def _with_command(provenance: Provenance) -> Provenance:
    """``provenance`` with this command's version, command line and creation time
    (:func:`_command_record`)."""
    from dataclasses import replace

    cmd = _command_record()
    return replace(
        provenance,
        pkmcal_version=cmd["pkmcal_version"],
        command=tuple(cmd["command"]),
        created=cmd["created"],
    )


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


@contextmanager
def _progress_bar(what: str, show: bool) -> Iterator[Callable[[float], None] | None]:
    """A Rich progress bar on stderr for a long step that reports fractions in [0, 1] (none when
    ``show`` is false or stderr is not a terminal)."""
    if not show or not err_console.is_terminal:
        yield None
        return
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.percentage:>3.0f} %"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=err_console,
        transient=True,
    ) as bar:
        task = bar.add_task(what, total=1.0)
        yield lambda f: bar.update(task, completed=f)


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
        import json

        try:
            plan_data = json.loads(plan.read_text(encoding="utf-8-sig"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise PkmcalError(f"--plan {plan}: not a readable JSON plan summary ({exc})") from None
        if not isinstance(plan_data, dict) or "predicted" not in plan_data:
            raise PkmcalError(f"--plan {plan}: not a plan summary (pkmcal plan's .json: no key 'predicted')")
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


@app.command()
def compensate(
    robot: Annotated[Path, ROBOT_OPT],
    calibration: Annotated[Path, typer.Option("--calibration", help="Calibration file from identify.")],
    targets: Annotated[Path, typer.Option("--targets", help="Target CSV x,y,z (mm, base frame).")],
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
        for first_row, x in iter_targets(targets, layout=operational):
            try:
                rows = compute(x)
            except PkmcalError as exc:
                detail = _failing_rows(compute, x, first_row) or exc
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


def _failing_rows(compute: Callable[[Any], Any], x: Any, first_row: int = 2) -> str:
    """On the failure path only: which target rows ``compute`` (the command's one computation) fails on,
    and why (first five)."""
    bad = []
    for k in range(x.shape[0]):
        try:
            compute(x[k : k + 1])
        except PkmcalError as exc:
            bad.append(f"row {k + first_row} (x, y, z = {', '.join(f'{v:g}' for v in x[k])} mm): {exc}")
        if len(bad) == 5:
            break
    return "; ".join(bad)


def _write_study(
    out: Path,
    summary: dict[str, Any],
    result: Any,
    measured_h: float,
    robot: str,
    point: str,
    area: str,
    tool: str,
) -> list[str]:
    """The figures of a Delta-like study (``result.errors[h][strategy]``, ``result.targets[h]``,
    ``result.floor[h]``) and its ``summary.json`` (with the figure names) in ``out``."""
    from pkmcal.io.files import ensure_dir, write_json
    from pkmcal.plots import error_histogram_figure, save_figure, workspace_error_figure

    ensure_dir(out)
    figures = []
    for h, per in result.errors.items():
        name = f"workspace_h{h:g}.png"
        measured = f" (the measured {tool})" if h == measured_h else ""
        title = f"{robot}, {point} error over the {area}, {tool} h = {h:g} mm{measured}"
        save_figure(workspace_error_figure(result.targets[h], per, title), out / name)
        figures.append(name)
    hist = {f"h = {h:g} mm": per for h, per in result.errors.items()}
    floors = {f"h = {h:g} mm": float(np.max(f["full"])) for h, f in result.floor.items()}
    title = f"{robot}, {point} error after compensation (floor: full-pose nonlinear identification)"
    save_figure(error_histogram_figure(hist, title, floors), out / "histograms.png")
    figures.append("histograms.png")
    summary["figures"] = figures
    write_json(out / "summary.json", summary)
    return figures


@reproduce_app.command("delta")
def reproduce_delta(
    out: Annotated[Path, typer.Option(help="Output folder.")] = Path("out/delta"),
    seed: Annotated[int, typer.Option(help="Seed of errors, poses and noise.")] = 0,
    poses: Annotated[int, typer.Option(help="Identification poses.")] = 60,
    noise_mm: Annotated[float, typer.Option(help="Position noise, std per axis (mm).")] = 0.01,
    noise_deg: Annotated[float, typer.Option(help="Orientation noise, std per axis (deg).")] = 0.002,
    errors_mm: Annotated[float, typer.Option(help="Std of the length and position errors (mm).")] = 0.3,
    errors_deg: Annotated[float, typer.Option(help="Std of the actuator rotation errors (deg).")] = 0.03,
) -> None:
    """The paper's comparison on the Delta: no, classical and improved calibration at several tools."""
    from pkmcal.studies.rotary_delta import DeltaStudyConfig, run_delta_study, study_summary

    cfg = DeltaStudyConfig(
        seed=seed,
        poses=poses,
        noise_mm=noise_mm,
        noise_deg=noise_deg,
        errors_mm=errors_mm,
        errors_deg=errors_deg,
    )
    with console.status("simulating, identifying and evaluating the Delta..."):
        result = run_delta_study(cfg)
    summary = study_summary(result)
    figures = _write_study(out, summary, result, -cfg.geometry.tcp[2], "Delta", "TCP", "workspace", "tool")
    _print_evaluation(summary)
    console.print(f"wrote {out}/summary.json and {', '.join(figures)}", highlight=False)


@reproduce_app.command("linear-delta")
def reproduce_linear_delta(
    out: Annotated[Path, typer.Option(help="Output folder.")] = Path("out/linear-delta"),
    seed: Annotated[int, typer.Option(help="Seed of errors, poses and noise.")] = 0,
    poses: Annotated[int, typer.Option(help="Identification poses.")] = 60,
    noise_mm: Annotated[float, typer.Option(help="Nozzle position noise, std per axis (mm).")] = 0.01,
    noise_deg: Annotated[float, typer.Option(help="Effector orientation noise, std per axis (deg).")] = 0.002,
    errors_mm: Annotated[
        float, typer.Option(help="Std of the length, offset and endstop errors (mm).")
    ] = 0.1,
    errors_deg: Annotated[float, typer.Option(help="Std of the towers' tilt errors (deg).")] = 0.05,
    errors_ratio: Annotated[
        float, typer.Option(help="Std of the joint-scale (step-distance) errors (dimensionless).")
    ] = 1e-4,
) -> None:
    """The same comparison on a linear Delta (a 3D printer): no, classical and complete calibration at
    several nozzle offsets."""
    from pkmcal.studies.linear_delta import LinearDeltaStudyConfig, run_linear_delta_study, study_summary

    cfg = LinearDeltaStudyConfig(
        seed=seed,
        poses=poses,
        noise_mm=noise_mm,
        noise_deg=noise_deg,
        errors_mm=errors_mm,
        errors_deg=errors_deg,
        errors_ratio=errors_ratio,
    )
    with console.status("simulating, identifying and evaluating the linear Delta..."):
        result = run_linear_delta_study(cfg)
    summary = study_summary(result)
    figures = _write_study(
        out, summary, result, cfg.measured_h, "Linear Delta", "nozzle", "print area", "nozzle"
    )
    _print_evaluation(summary, "nozzle")
    console.print(f"wrote {out}/summary.json and {', '.join(figures)}", highlight=False)


def _print_evaluation(summary: dict[str, Any], point: str = "TCP") -> None:
    ranks = ", ".join(f"{k} {v['rank']}/{v['n_parameters']}" for k, v in summary["identification"].items())
    console.print(f"[bold]{escape(str(summary['mechanism']))}[/bold]: ranks {ranks}", highlight=False)
    ev = Table(title=f"{point} error after compensation, max / RMS (mm)")
    ev.add_column("tool h (mm)")
    strategies = list(next(iter(summary["evaluation"].values())))
    for s in strategies:
        ev.add_column(s, justify="right")
    for h, per in summary["evaluation"].items():
        ev.add_row(h, *(f"{per[s]['max_abs_mm']:.4f} / {per[s]['rms_mm']:.4f}" for s in strategies))
    console.print(ev)


def summary_console(out: Path | None) -> Console:
    """Where a command's summary goes: stdout, or stderr when its output ``out`` is stdout (``-``)."""
    return err_console if out is not None and str(out) == "-" else console


def stdout_folder(out: Path) -> Path:
    """The folder whose free space an output ``out`` uses: its own, or for ``-`` (stdout, staged in an
    anonymous temporary file) the temporary folder."""
    if str(out) == "-":
        return Path(tempfile.gettempdir())
    return out.parent if str(out.parent) else Path(".")


@contextmanager
def result_file(out: Path, mode: str = "w") -> Iterator[IO[Any]]:
    """The file a command writes its one output to: :func:`pkmcal.io.files.atomic_open` of ``out``, or
    for ``-`` an anonymous temporary file (gone whatever happens) copied to stdout once the block
    succeeded, so that stdout gets the whole output or nothing."""
    from pkmcal.io.files import atomic_open

    if str(out) != "-":
        with atomic_open(out, mode) as fh:
            yield fh
        return
    where = tempfile.gettempdir()
    try:
        raw = tempfile.TemporaryFile()  # noqa: SIM115 (closed by the with below)
    except OSError as exc:
        raise PkmcalError(f"cannot make a temporary file in {where} for stdout: {exc.strerror}") from exc
    with raw:
        text = None if "b" in mode else io.TextIOWrapper(raw, encoding="utf-8", newline="")
        try:
            yield raw if text is None else text
            if text is not None:
                text.flush()
                text.detach()
        except OSError as exc:
            raise PkmcalError(
                f"cannot write the output for stdout (staged in {where}): {exc.strerror or exc}"
            ) from exc
        raw.seek(0)
        for block in iter(functools.partial(raw.read, 1 << 20), b""):
            write_stdout(block)


class _StdoutFailed(PkmcalError):
    """A write to the standard output failed (a full disk, a closed stream, a broken pipe)."""


class _CheckedStdout:
    """``sys.stdout`` while :func:`main` runs: a write or flush that fails (``> /dev/full``), or any write
    when there is no standard output (``>&-``), raises :class:`_StdoutFailed`, so that a result that did
    not reach its reader is an error, never a traceback or a silent exit 0."""

    def __init__(self, stream: IO[str] | None) -> None:
        self._stream = stream

    def _failed(self, exc: OSError | ValueError | None) -> _StdoutFailed:
        if exc is None or isinstance(exc, ValueError):
            return _StdoutFailed("cannot write to stdout: it is closed; the output is lost")
        reason = exc.strerror or str(exc)
        if exc.errno in (errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC)):
            reason += " (the disk is full)"
        return _StdoutFailed(f"cannot write to stdout: {reason}; the output is lost")

    def write(self, text: str) -> int:
        if self._stream is None:
            if not text:
                return 0
            raise self._failed(None)
        try:
            return self._stream.write(text)
        except (OSError, ValueError) as exc:  # ValueError: a closed file
            raise self._failed(exc) from exc

    def flush(self) -> None:
        if self._stream is None:
            return
        try:
            self._stream.flush()
        except (OSError, ValueError) as exc:
            raise self._failed(exc) from exc

    def isatty(self) -> bool:
        return self._stream is not None and self._stream.isatty()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


def _quiet_stdout(stream: IO[str] | None) -> None:
    """After a failed write: point the process's stdout at /dev/null, so that the interpreter's own final
    flush of what is still buffered does not fail again (and exit 120 with a second message)."""
    real = sys.__stdout__
    if real is None or stream is not real:
        return  # not the process's own stdout (the in-process test runner's): nothing buffered outlives it
    try:
        fd = real.fileno()
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, fd)
        os.close(null)
    except (OSError, ValueError):  # pragma: no cover (nothing more can be done)
        pass


def write_stdout(data: bytes | str) -> None:
    """Write ``data`` (a command's result) to the standard output, flushed; a failure is a
    :class:`PkmcalError` (exit 2), never a silent loss."""
    out: Any = sys.stdout
    try:
        if isinstance(data, bytes):
            out.flush()
            buffer = getattr(out, "buffer", None)
            if buffer is None:  # a text stream without bytes (the in-process test runner's)
                out.write(data.decode("latin-1"))
            else:
                buffer.write(data)
                buffer.flush()
        else:
            out.write(data)
        out.flush()
    except _StdoutFailed:
        raise
    except (OSError, ValueError, AttributeError) as exc:
        raise _CheckedStdout(None)._failed(exc if isinstance(exc, OSError) else None) from exc


# Commands defined in the package's submodules register themselves on ``app`` when imported here; they
# import ``app``, ``console`` and the helpers above from this module, so these imports stay at the end.
# One line per submodule:
from pkmcal.cli import firmware as _firmware  # noqa: E402, F401  (import, export)
from pkmcal.cli import gcode as _gcode  # noqa: E402, F401  (filter-gcode)
from pkmcal.cli import plan as _plan  # noqa: E402, F401  (plan)
from pkmcal.cli import printer as _printer  # noqa: E402, F401  (reproduce printer)
from pkmcal.cli import study as _study  # noqa: E402, F401  (study montecarlo)

# (end of the submodule imports)


def _interruption(exc: BaseException) -> KeyboardInterrupt | None:
    """The interruption (Ctrl-C, a signal) that ``exc`` was raised for, if any (its causes searched)."""
    seen: BaseException | None = exc
    for _ in range(10):
        if seen is None or isinstance(seen, KeyboardInterrupt):
            return seen
        seen = seen.__cause__ or seen.__context__
    return None  # pragma: no cover


def _interrupted(exc: KeyboardInterrupt) -> None:
    """Say that the command was stopped, and exit with ``128 + signal`` as a shell expects."""
    signum = int(getattr(exc, "signum", signal.SIGINT))
    err_console.print(
        f"[bold red]interrupted[/bold red] by {signal.Signals(signum).name}: the outputs not finished were "
        "not written",
        highlight=False,
    )
    sys.exit(128 + signum)


#: A run of this many characters without a space in an error message is cut (:func:`pkmcal.errors.shown`):
#: the last guard against echoing a huge value that a reader did not cut itself.
LONGEST_WORD = 1000


def _cut_long_words(message: str) -> str:
    """``message`` with every run of :data:`LONGEST_WORD` or more non-space characters cut."""
    import re

    return re.sub(rf"\S{{{LONGEST_WORD},}}", lambda m: shown(m.group(), quote=False), message)


def main() -> None:
    """Console entry point: turns :class:`PkmcalError` into a message on stderr and exit code 2.

    Usage errors (unknown options, values of the wrong type) are reported by Typer, also with exit code 2.
    SIGINT (Ctrl-C), SIGTERM and SIGHUP stop the command as Ctrl-C does, removing the temporary files of
    unfinished outputs (:func:`pkmcal.io.files.interruptions_raise`), and exit with ``128 + signal`` (130,
    143, 129), the previous handlers restored. A result that cannot be written to stdout is an error.
    """
    from pkmcal.io.files import interruptions_raise

    stdout = sys.stdout
    sys.stdout = cast(IO[str], _CheckedStdout(stdout))
    try:
        with interruptions_raise():
            try:
                app()
            finally:
                sys.stdout.flush()  # what is still buffered: a failure is an error here too
    except KeyboardInterrupt as exc:
        _interrupted(exc)
    except SystemExit as exc:  # Typer turns an interruption into exit 130 (SIGTERM's too)
        stop = _interruption(exc)
        if stop is None:
            raise
        _interrupted(stop)
    except PkmcalError as exc:
        if isinstance(exc, _StdoutFailed):
            _quiet_stdout(stdout)
        text = escape(_cut_long_words(str(exc)))
        err_console.print(f"[bold red]error:[/bold red] {text}", highlight=False, soft_wrap=True)
        sys.exit(2)
    finally:
        sys.stdout = stdout
