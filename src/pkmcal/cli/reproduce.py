"""``pkmcal reproduce planar`` and each registered kind's study (``delta``, ``linear-delta``, ``hexa``: the
registry's :attr:`~pkmcal.robots.base.Kind.study`): the paper's studies (``reproduce printer`` is in
:mod:`pkmcal.cli.printer`)."""

from __future__ import annotations

import csv
import importlib
import inspect
from collections.abc import Callable
from pathlib import Path
from typing import IO, Annotated, Any

import numpy as np
import typer
from rich.markup import escape
from rich.table import Table

from pkmcal.cli import FIG7_NOISE, FIG7_STEP_DEG, console, reproduce_app
from pkmcal.robots import get_kind, kinds
from pkmcal.robots.base import StudySpec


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


def _study_command(spec: StudySpec) -> Callable[..., None]:
    """The command ``pkmcal reproduce <spec.command>`` of a kind's study (:attr:`Kind.study`): ``--out`` and
    the study's options; the study module is imported when the command runs."""

    def command(out: Path, **options: Any) -> None:
        study = importlib.import_module(spec.module)
        with console.status(f"simulating, identifying and evaluating {spec.title}..."):
            run = study.reproduce(**options)
        figures = _write_study(
            out, run.summary, run.result, run.measured_h, run.robot, run.point, run.area, run.tool
        )
        _print_evaluation(run.summary, run.point)
        console.print(f"wrote {out}/summary.json and {', '.join(figures)}", highlight=False)

    keyword = inspect.Parameter.KEYWORD_ONLY
    annotations: dict[str, Any] = {"out": Annotated[Path, typer.Option(help="Output folder.")]}
    params = [inspect.Parameter("out", keyword, default=Path(f"out/{spec.command}"))]
    for option in spec.options:
        annotations[option.name] = Annotated[type(option.default), typer.Option(help=option.help)]
        params.append(inspect.Parameter(option.name, keyword, default=option.default))
    params = [p.replace(annotation=annotations[p.name]) for p in params]
    command.__signature__ = inspect.Signature(params, return_annotation=None)  # type: ignore[attr-defined]
    command.__annotations__ = {**annotations, "return": None}
    command.__doc__ = spec.help
    command.__name__ = f"reproduce_{spec.command.replace('-', '_')}"
    return command


# A kind's study is found through the registry: a new kind with a study gets its command with no change here.
for _name in kinds():
    _spec = get_kind(_name).study
    if _spec is not None:
        reproduce_app.command(_spec.command)(_study_command(_spec))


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
