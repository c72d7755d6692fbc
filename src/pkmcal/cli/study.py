"""``pkmcal study``: Monte-Carlo accuracy studies (docs/montecarlo.md).

Thin: :mod:`pkmcal.montecarlo` draws, identifies and summarises; this module reads the inputs, starts or
connects to the Dask cluster, shows progress and writes nothing but the study directory.
"""

from __future__ import annotations

import dataclasses
import hashlib
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import numpy as np
import typer
from rich.markup import escape
from rich.table import Table

from pkmcal.cli import _command_record, _names, _tools, app, console, err_console
from pkmcal.cli.plan import MAX_CANDIDATES
from pkmcal.errors import PkmcalError

if TYPE_CHECKING:
    from collections.abc import Callable

    from pkmcal.montecarlo.engine import EngineInfo, Progress, StudyRun
    from pkmcal.params import FloatArray

study_app = typer.Typer(
    help="Monte-Carlo accuracy studies on Dask (docs/montecarlo.md).", no_args_is_help=True
)
app.add_typer(study_app, name="study")

#: Poses planned when neither --plan nor --plan-poses is given.
DEFAULT_PLAN_POSES = 60


def _arrays_sha256(*arrays: Any) -> str:
    """SHA-256 of arrays' float64 bytes and shapes (a content check for --resume)."""
    h = hashlib.sha256()
    for a in arrays:
        v = np.ascontiguousarray(np.asarray(a, dtype=np.float64))
        h.update(repr(v.shape).encode())
        h.update(v.tobytes())
    return h.hexdigest()


def _refuse_non_empty(out: Path, resume: bool) -> None:
    """Before any work: a study folder is new or empty, or resumed (open_study checks again)."""
    from pkmcal.montecarlo.results import STUDY_FILE, draw_files

    if out.exists() and not out.is_dir():
        raise PkmcalError(f"--out {out} is a file; expected a study folder (new or empty)")
    if not resume and out.is_dir() and any(out.iterdir()):
        what = "a study" if (out / STUDY_FILE).exists() else "files"
        if what == "a study" and not draw_files(out):
            what = "a study with no finished draw, stopped before its first"
        raise PkmcalError(
            f"--out {out} is not empty (it holds {what}): pkmcal never overwrites a study; give --resume "
            "to continue it, or a new folder"
        )
    if resume and not (out / STUDY_FILE).is_file():
        raise PkmcalError(f"--resume: {out} holds no {STUDY_FILE}; it is not a study folder")


@contextmanager
def _progress_display(show: bool) -> Iterator[Callable[[Progress], None]]:
    """A Rich progress bar on stderr (draws done, failed, rate, time left); on a stream that is not a
    terminal, a line at every tenth of the study."""
    if show and err_console.is_terminal:
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        with Progress(
            TextColumn("draws"),
            BarColumn(),
            TextColumn("{task.completed:.0f}/{task.total:.0f}"),
            TextColumn("{task.fields[info]}"),
            TimeElapsedColumn(),
            console=err_console,
            transient=True,
        ) as bar:
            task = bar.add_task("draws", total=1, info="")

            def update(p: Any) -> None:
                bar.update(task, completed=p.done, total=p.total, info=_progress_text(p))

            yield update
        return
    last = [-1]

    def lines(p: Any) -> None:
        tenth = int(10 * p.done / p.total) if p.total else 10
        if show and tenth > last[0]:
            last[0] = tenth
            err_console.print(f"draws {p.done}/{p.total}: {_progress_text(p)}", highlight=False)

    yield lines


def _progress_text(p: Any) -> str:
    rate = f"{p.rate_per_s:.3g} draws/s" if p.rate_per_s > 0 else "starting"
    eta = "" if p.eta_s is None else f", {_duration(p.eta_s)} left"
    failed = f", {p.failed} with failures" if p.failed else ""
    return f"{rate}{eta}{failed}"


def _duration(s: float) -> str:
    if s < 90:
        return f"{s:.0f} s"
    if s < 5400:
        return f"{s / 60:.0f} min"
    return f"{s / 3600:.1f} h"


def _engine_line(info: EngineInfo) -> None:
    if info.scheduler == "sync":
        where = "in this process (sync, no Dask)"
    elif info.scheduler == "local":
        where = f"local Dask cluster, {info.workers} worker process(es), one thread each"
    else:
        where = f"Dask cluster at {info.scheduler}, {info.workers} worker(s)"
    dash = f"; dashboard {info.dashboard}" if info.dashboard else ""
    err_console.print(f"running {where}{dash}", highlight=False)


@study_app.command("montecarlo")
def montecarlo_cmd(
    robot: Annotated[Path, typer.Option("--robot", help="Robot file (TOML), any kind, see docs/formats.md.")],
    out: Annotated[
        Path, typer.Option("--out", help="Study folder (new or empty; with --resume, the study to continue).")
    ],
    draws: Annotated[int, typer.Option("--draws", help="Number of draws (simulated calibrations).")] = 1000,
    seed: Annotated[
        int, typer.Option("--seed", help="Seed: draw k uses SeedSequence(seed, spawn_key=(k,)).")
    ] = 0,
    tolerances: Annotated[
        Path | None,
        typer.Option(
            "--tolerances",
            help="Tolerance file (TOML, docs/montecarlo-inputs.md); default: normal 0.3 mm, 0.03 deg, 1e-4.",
        ),
    ] = None,
    instrument: Annotated[
        Path | None,
        typer.Option(
            "--instrument",
            help="Instrument file (TOML): tracker MPE a + b d, angle noise, probe; default 15 um + 6 um/m.",
        ),
    ] = None,
    effects: Annotated[
        Path | None,
        typer.Option(
            "--effects",
            help="Effects file (TOML: \\[play], \\[temperature], \\[sag]); the options below override it.",
        ),
    ] = None,
    play_mm: Annotated[
        float | None,
        typer.Option("--play-mm", help="Ball-joint play: radius of the plate's offset per pose (mm)."),
    ] = None,
    delta_t_k: Annotated[
        float | None, typer.Option("--delta-t-k", help="Temperature change from calibration to use (K).")
    ] = None,
    expansion_per_k: Annotated[
        float | None,
        typer.Option("--expansion-per-k", help="Linear expansion of the structure (1/K), default 11.5e-6."),
    ] = None,
    sag_compliance: Annotated[
        float | None,
        typer.Option("--sag-compliance-mm-per-n", help="Payload sag: axial compliance of each rod (mm/N)."),
    ] = None,
    payload_kg: Annotated[float | None, typer.Option("--payload-kg", help="Payload at use (kg).")] = None,
    calibration_payload_kg: Annotated[
        float | None,
        typer.Option("--calibration-payload-kg", help="Payload on the plate while it is measured (kg)."),
    ] = None,
    plan: Annotated[
        Path | None,
        typer.Option("--plan", help="Poses CSV to measure at (q1,q2,... as pkmcal plan writes), or:"),
    ] = None,
    plan_poses: Annotated[
        int | None,
        typer.Option(
            "--plan-poses",
            help=f"Plan this many poses (pkmcal plan's planner; default {DEFAULT_PLAN_POSES}).",
        ),
    ] = None,
    plan_candidates: Annotated[
        int, typer.Option("--plan-candidates", help="Candidate poses the planner chooses from.")
    ] = 2000,
    measure: Annotated[
        Literal["full", "positions"] | None,
        typer.Option(
            help="What is measured at each pose: full (TCP and plate orientation) or positions. Default: "
            "full, or positions for a kind whose complete model does not predict the plate's orientation."
        ),
    ] = None,
    strategy: Annotated[
        list[str] | None,
        typer.Option(
            "--strategy",
            help="Strategy to compare (repeat or comma-separate): none, classical, first-order, nonlinear. "
            "Default: all (classical only for a kind that has a classical model).",
        ),
    ] = None,
    tool: Annotated[
        list[str] | None,
        typer.Option(
            "--tool",
            help="Another tool x,y,z (mm, plate frame) the accuracy is judged at (repeatable); the robot "
            "file's tool always counts.",
        ),
    ] = None,
    region_poses: Annotated[
        int, typer.Option("--region-poses", help="Poses of the evaluation region (drawn with --seed).")
    ] = 100,
    free_set: Annotated[
        Literal["structural", "identify"],
        typer.Option(
            "--free-set",
            help="Free parameters of the nonlinear strategy: structural (the nominal base, once: fast) or "
            "identify (pkmcal identify's selection at every draw: slower).",
        ),
    ] = "structural",
    scheduler: Annotated[
        str,
        typer.Option(
            "--scheduler",
            help="local (a Dask LocalCluster on this machine), sync (in this process, no Dask) or the "
            "address of a running Dask scheduler (tcp://host:8786).",
        ),
    ] = "local",
    workers: Annotated[
        int | None,
        typer.Option("--workers", help="Worker processes of the local cluster (default: the usable CPUs)."),
    ] = None,
    batch_size: Annotated[
        int | None, typer.Option("--batch-size", help="Draws per Dask task (default: chosen from the count).")
    ] = None,
    resume: Annotated[
        bool,
        typer.Option("--resume", help="Continue the study in --out: run only the draws not written yet."),
    ] = False,
    progress: Annotated[bool, typer.Option(help="Show the progress on stderr.")] = True,
) -> None:
    """Monte-Carlo accuracy study: draw robots from the tolerances, measure them at a plan with the
    instrument (and the effects beyond the model), calibrate with each strategy and judge the TCP errors;
    the percentiles with their uncertainty, the failures and what the error is sensitive to."""
    from pkmcal.io.files import check_paths
    from pkmcal.io.measurements import read_joints
    from pkmcal.io.robot_file import load_robot
    from pkmcal.montecarlo import draw as mc
    from pkmcal.montecarlo.effects import load_effects
    from pkmcal.montecarlo.engine import check_scheduler, run_study
    from pkmcal.montecarlo.instrument import load_instrument
    from pkmcal.montecarlo.tolerances import load_tolerances
    from pkmcal.robots import as_model, get_kind

    check_paths(
        {
            "--robot": robot,
            "--tolerances": tolerances,
            "--instrument": instrument,
            "--effects": effects,
            "--plan": plan,
        },
        {},
    )
    if draws < 1:
        raise PkmcalError(f"--draws must be >= 1, got {draws}")
    if seed < 0:
        raise PkmcalError(f"--seed must be >= 0, got {seed}")
    if plan is not None and plan_poses is not None:
        raise PkmcalError(
            "give either --plan FILE (poses to measure) or --plan-poses N (to plan them), not both"
        )
    n_plan = plan_poses if plan_poses is not None else DEFAULT_PLAN_POSES
    if plan is None and n_plan < 1:
        raise PkmcalError(f"--plan-poses must be >= 1, got {n_plan}")
    if not 10 <= plan_candidates <= MAX_CANDIDATES:
        raise PkmcalError(
            f"--plan-candidates must be between 10 and {MAX_CANDIDATES} (held in memory, as plan's "
            f"--candidates), got {plan_candidates}"
        )
    if region_poses < 1:
        raise PkmcalError(f"--region-poses must be >= 1, got {region_poses}")
    if workers is not None and workers < 1:
        raise PkmcalError(f"--workers must be >= 1, got {workers}")
    if batch_size is not None and batch_size < 1:
        raise PkmcalError(f"--batch-size must be >= 1, got {batch_size}")
    check_scheduler(scheduler)
    strategies = tuple(_names(strategy)) or tuple(mc.STRATEGIES)
    unknown = [s for s in strategies if s not in mc.STRATEGIES]
    if unknown or len(set(strategies)) != len(strategies):
        raise PkmcalError(
            f"--strategy must name each of {', '.join(mc.STRATEGIES)} at most once, got "
            f"{', '.join(strategies)}"
        )
    _refuse_non_empty(out, resume)

    nominal = load_robot(robot)
    if not strategy and get_kind(nominal.kind).classical_model is None:
        strategies = tuple(s for s in strategies if s != "classical")
        err_console.print(
            f"note: the {nominal.kind} kind has no classical model: the classical strategy is left out",
            highlight=False,
        )
    tol = load_tolerances(tolerances)
    ins = load_instrument(instrument)
    eff = load_effects(effects)
    overrides = {
        k: v
        for k, v in (
            ("play_mm", play_mm),
            ("delta_t_k", delta_t_k),
            ("expansion_per_k", expansion_per_k),
            ("compliance_mm_per_n", sag_compliance),
            ("payload_kg", payload_kg),
            ("calibration_payload_kg", calibration_payload_kg),
        )
        if v is not None
    }
    if overrides:
        source = "options" if effects is None else f"{effects} and options"
        eff = dataclasses.replace(eff, **overrides, source=source)
    model = as_model(nominal, "complete")
    if measure is None:
        measure = "full" if model.predicts_orientation else "positions"
    tools = _tools(tool, model)
    if plan is not None:
        plan_q = read_joints(plan, model.joints)
        plan_record: dict[str, Any] = {
            "file": str(plan),
            "poses": int(plan_q.shape[0]),
        }
    else:
        with err_console.status(f"planning {n_plan} poses from {plan_candidates} candidates..."):
            plan_q = plan_for_study(model, ins, measure, n_plan, plan_candidates, tools, region_poses, seed)
        plan_record = {"planned": n_plan, "candidates": plan_candidates, "seed": seed}
    with err_console.status("preparing the study (nominal sensitivities, region, base)..."):
        setup = mc.build_setup(
            nominal,
            plan_q,
            tolerances=tol,
            instrument=ins,
            effects=eff,
            measure=measure,
            strategies=strategies,
            tools=tools,
            region_poses=region_poses,
            region_seed=seed,
            free_set=free_set,
        )
    inputs = {
        "robot": {"file": str(robot), "kind": nominal.kind},
        "plan": plan_record,
        # The arrays every draw uses, by content: the plan's joints, the region, its targets, the tools.
        "arrays_sha256": _arrays_sha256(setup.plan_q, setup.region_q, setup.targets, setup.tools),
    }
    t0 = time.perf_counter()
    with _progress_display(progress) as show:
        run = run_study(
            setup,
            mc.run_draws,
            draws=draws,
            seed=seed,
            out_dir=out,
            scheduler=scheduler,
            workers=workers,
            resume=resume,
            batch_size=batch_size,
            inputs=inputs,
            provenance=_command_record(),
            progress=show,
            on_start=_engine_line,
        )
    elapsed = time.perf_counter() - t0
    summary = write_study_summary(out, setup, draws, run, elapsed)
    _print_summary(summary, out)


def plan_for_study(
    model: Any,
    ins: Any,
    measure: str,
    n: int,
    candidates: int,
    tools: list[list[float]],
    region_poses: int,
    seed: int,
) -> FloatArray:
    """``n`` poses from the planner (criterion: predicted TCP variance over the region and tools), with
    the instrument's noise at its default distance."""
    from pkmcal.montecarlo.instrument import DEFAULT_TRACKER_DISTANCE_MM
    from pkmcal.planning import Measured, plan_poses, prepare

    sigma_mm = float(ins.mpe_mm(DEFAULT_TRACKER_DISTANCE_MM)) / ins.coverage
    measured = Measured(what=measure, sigma_mm=sigma_mm, sigma_rad=max(ins.angle_sigma_rad, 1e-12))
    rng = np.random.default_rng(seed)
    problem = prepare(
        model,
        measured,
        tools=np.array(tools) if tools else None,
        candidates=candidates,
        region_poses=region_poses,
        rng=rng,
    )
    q: FloatArray = plan_poses(problem, n, rng=rng, bounds=()).q
    return q


def write_study_summary(out: Path, setup: Any, draws: int, run: StudyRun, elapsed_s: float) -> dict[str, Any]:
    """Summarise every draw in ``out`` (``summary.json``) and draw the figures; returns the summary."""
    from pkmcal.montecarlo import draw as mc
    from pkmcal.montecarlo import results
    from pkmcal.montecarlo.figures import write_figures

    layout = results.Layout(tuple(setup.strategies), tuple(setup.sample_names))
    table = results.read_draws(out, layout)
    try:
        floor: dict[str, float] | None = mc.predicted_floor(setup)
        floor_note = None
    except PkmcalError as exc:  # the plan cannot identify the complete model: no floor to compare with
        floor, floor_note = None, str(exc)
    summary = results.summarise(table, requested=draws, floor=floor)
    if floor_note is not None:
        summary["floor_not_computed"] = floor_note
    summary["inputs"] = results.read_study(out)["inputs"]
    summary["run"] = {
        "scheduler": run.engine.scheduler,
        "workers": run.engine.workers,
        "batch_size": run.batch_size,
        "resumed_draws": run.resumed,
        "ran_draws": run.ran,
        "elapsed_s": elapsed_s,
        "startup_s": run.startup_s,
        "wall_s": run.wall_s,
        "seconds_in_draws": run.draw_seconds,
        "overhead": run.overhead,
        "seconds_per_draw": run.draw_seconds / run.ran if run.ran else None,
    }
    summary["figures"] = write_figures(out, table, summary, str(setup.robot.kind)) if table.size else []
    summary.update(_command_record())
    results.write_summary(out, summary)
    return summary


def _fmt(entry: dict[str, Any]) -> str:
    """``value`` over ``[low, high]`` (3 significant digits; ``-`` for a bound the draws cannot give)."""
    v = entry["value"]
    if v is None:
        return "-"
    lo, hi = entry["low"], entry["high"]
    return f"{v:.3g}\n[{'-' if lo is None else f'{lo:.3g}'}, {'-' if hi is None else f'{hi:.3g}'}]"


def _explain_missing_bounds(summary: dict[str, Any]) -> None:
    """Say what a ``-`` bound of the table is: an interval bound that this many draws cannot give (the
    distribution-free interval from order statistics), and how many draws give both bounds."""
    from pkmcal.montecarlo.results import min_draws_for

    needs: dict[int, int] = {}
    for per in summary["strategies"].values():
        for key in ("rms_mm", "max_mm"):
            for p in (50, 95, 99):
                entry = per[key][f"p{p}"]
                if entry["value"] is not None and (entry["low"] is None or entry["high"] is None):
                    needs[p] = int(entry.get("needs_draws") or min_draws_for(p / 100.0, summary["level"]))
    if needs:
        which = ", ".join(f"p{p} {n}" for p, n in sorted(needs.items()))
        console.print(
            f"-: an interval bound that {summary['draws']['done']} draws cannot give (the distribution-free "
            f"{100 * summary['level']:g} % interval from order statistics); both bounds need at least: "
            f"{which} draws",
            highlight=False,
        )


def _print_summary(summary: dict[str, Any], out: Path) -> None:
    d = summary["draws"]
    table = Table(
        title=f"TCP error after calibration, {d['done']} draws (mm; below: {100 * summary['level']:g} % "
        "interval)"
    )
    for col in ("strategy", "error", "p50", "p95", "p99", "failed"):
        table.add_column(col, justify="right")
    for s, per in summary["strategies"].items():
        for k, (what, key) in enumerate((("RMS", "rms_mm"), ("max", "max_mm"))):
            table.add_row(
                s if k == 0 else "",
                what,
                *(_fmt(per[key][f"p{p}"]) for p in (50, 95, 99)),
                str(per["failed"]) if k == 0 else "",
                end_section=k == 1,
            )
    console.print(table)
    _explain_missing_bounds(summary)
    for s, per in summary["strategies"].items():
        top = per["most_sensitive_to"]
        if top is None:
            continue
        e = per["sensitivity"][top]
        note = "" if per["most_sensitive_significant"] else ", not significant"
        console.print(
            f"{s}: RMS most sensitive to {escape(top)} (Spearman {e['spearman']:+.2f}, p {e['p_value']:.2g}"
            f"{note})",
            highlight=False,
        )
    fc = summary.get("floor_comparison")
    if fc is not None and fc["ratio"] is not None:
        console.print(
            f"{fc['strategy']}: median RMS {fc['median_rms_mm']:.4g} mm against the predicted floor "
            f"{fc['floor_rms_mm']:.4g} mm (ratio {fc['ratio']:.3g})",
            highlight=False,
        )
    for s, per in summary["strategies"].items():
        if per["failed"]:
            reasons = "; ".join(f"{n} x {escape(r)}" for r, n in per["failure_reasons"].items())
            err_console.print(
                f"[bold yellow]note:[/bold yellow] {s} failed in {per['failed']} draw(s): {reasons}",
                highlight=False,
            )
    run = summary["run"]
    rate = run["ran_draws"] / run["wall_s"] if run["wall_s"] else 0.0
    console.print(
        f"{d['done']} of {d['requested']} draws done ({run['ran_draws']} now, "
        f"{run['resumed_draws']} resumed); "
        f"{rate:.3g} draws/s on {run['workers']} worker(s)",
        highlight=False,
    )
    console.print(f"wrote {out}/summary.json, {', '.join(summary['figures'])} and draws/", highlight=False)
