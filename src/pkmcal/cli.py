"""The ``pkmcal`` command line (thin: parses options, calls the library, writes files)."""

from __future__ import annotations

import csv
import sys
from pathlib import Path
from typing import IO, Annotated, Any

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from pkmcal.errors import PkmcalError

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
    from pkmcal.files import ensure_dir, write_json, write_with
    from pkmcal.planar_study import PlanarStudyConfig, run_planar_study, study_summary
    from pkmcal.plots import save_figure, strategy_error_figure

    cfg = PlanarStudyConfig(seed=seed, noise_mm=noise_mm, noise_deg=noise_deg, step_deg=step_deg)
    more = PlanarStudyConfig(seed=seed, noise_mm=FIG7_NOISE, noise_deg=FIG7_NOISE, step_deg=FIG7_STEP_DEG)
    with console.status("identifying and evaluating the planar mechanism..."):
        result = run_planar_study(cfg)
        result_more = run_planar_study(more)
    summary = study_summary(result)
    summary["more_data"] = {
        k: v for k, v in study_summary(result_more).items() if k in ("noise", "configurations", "evaluation")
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
        save_figure(strategy_error_figure(q_deg, result.errors[h], title), out / name)
        figures.append(name)
    h7 = max(more.h_evaluation)
    name = f"fig7_h{h7:g}_more_data.png"
    title = (
        f"Planar mechanism, tool h = {h7:g} mm: more configurations, lower noise\n"
        f"{summary['more_data']['configurations']['identification']} configurations, "  # type: ignore[index]
        f"noise {FIG7_NOISE:g} mm / {FIG7_NOISE:g} deg, seed {seed}"
    )
    save_figure(strategy_error_figure(q_deg, result_more.errors[h7], title), out / name)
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
    console.print(f"wrote {out}/summary.json, errors.csv and {', '.join(summary['figures'])}")


def main() -> None:
    """Console entry point: turns :class:`PkmcalError` into a message on stderr and exit code 2.

    Usage errors (unknown options, values of the wrong type) are reported by Typer, also with exit code 2.
    """
    try:
        app()
    except PkmcalError as exc:
        err_console.print(f"[bold red]error:[/bold red] {exc}", highlight=False, soft_wrap=True)
        sys.exit(2)
