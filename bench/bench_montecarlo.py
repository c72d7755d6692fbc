"""Monte-Carlo studies on Dask (issue 13): draws per second on 1 and 2 workers, task overhead, memory.

Run from the repository root::

    .venv/bin/python bench/bench_montecarlo.py --out bench/results_montecarlo.json            # 10,000 draws
    .venv/bin/python bench/bench_montecarlo.py --draws 400 --out bench/results_montecarlo.json  # shorter

The study: the rotary Delta (``examples/irb360.toml``), 60 planned poses (full poses, the planner of
``pkmcal plan`` from 2,000 candidates), the default tolerances and instrument, no effect beyond the model,
the nonlinear strategy, a region of 100 poses. Measured:

* **per draw**: ``run_draws`` in this process, one draw at a time (after one warm-up draw: the compiled
  kernels load on first use), median and quartiles;
* **1 and 2 workers**: ``run_study`` on a local cluster (``--scheduler local --workers W``), with the
  default batch size: cluster start-up, wall time, draws per second over the run and in steady state
  (from the first batch written to the last, so worker start-up and the first draw's compilation are
  left out), the scaling ratio (2-worker rate over 1-worker rate);
* **task overhead**: ``1 - time in draws / (workers x wall time)``, from the workers' own timing of each
  batch (scheduling, transfers, writing the Parquet files, idle workers at the end);
* **memory**: each worker's resident memory after every batch: after its first batch, its largest, its
  last (flat when the last is within a few percent of the first);
* **the floor**: the 2-worker study's median RMS against ``predicted_floor`` (only modelled errors).

The machine is shared (the load average is recorded at start and end).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _worker_memory(run: Any) -> dict[str, Any]:
    per: dict[str, list[int]] = {}
    for b in sorted(run.batches, key=lambda b: b.finished_s):
        if b.rss_bytes is not None:
            per.setdefault(b.worker, []).append(b.rss_bytes)
    out = {}
    for w, rss in per.items():
        out[w] = {
            "batches": len(rss),
            "rss_mb_after_first_batch": rss[0] / 2**20,
            "rss_mb_at_half": rss[len(rss) // 2] / 2**20,
            "rss_mb_max": max(rss) / 2**20,
            "rss_mb_last": rss[-1] / 2**20,
            "growth_first_to_last": (rss[-1] - rss[0]) / rss[0],
            "growth_half_to_last": (rss[-1] - rss[len(rss) // 2]) / rss[len(rss) // 2],
        }
    return out


def _steady_rate(run: Any) -> float | None:
    """Draws per second from the first batch written to the last (start-up and compilation left out)."""
    bs = sorted(run.batches, key=lambda b: b.finished_s)
    if len(bs) < 3:
        return None
    span = bs[-1].finished_s - bs[0].finished_s
    return sum(b.count for b in bs[1:]) / span if span > 0 else None


def _study(setup: Any, draws: int, workers: int, folder: Path) -> dict[str, Any]:
    from pkmcal.montecarlo.engine import run_study
    from pkmcal.montecarlo.results import Layout, read_draws, summarise

    out = folder / f"w{workers}"
    t0 = time.perf_counter()
    run = run_study(setup, draws=draws, seed=0, out_dir=out, scheduler="local", workers=workers)
    total = time.perf_counter() - t0
    from pkmcal.montecarlo.draw import predicted_floor

    layout = Layout(tuple(setup.strategies), tuple(setup.sample_names))
    summary = summarise(read_draws(out, layout), requested=draws, floor=predicted_floor(setup))
    per_draw = [b.seconds / b.count for b in run.batches]
    return {
        "workers": workers,
        "draws": draws,
        "batch_size": run.batch_size,
        "batches": len(run.batches),
        "startup_s": run.startup_s,
        "wall_s": run.wall_s,
        "total_s": total,
        "draws_per_s": run.ran / run.wall_s,
        "draws_per_s_steady": _steady_rate(run),
        "seconds_in_draws": run.draw_seconds,
        "task_overhead": run.overhead,
        "seconds_per_draw_on_workers": {
            "median_of_batches": statistics.median(per_draw),
            "max_of_batches": max(per_draw),
        },
        "memory": _worker_memory(run),
        "draws_with_failures": summary["draws"]["with_failures"],
        "nonlinear": {
            "rms_mm": summary["strategies"]["nonlinear"]["rms_mm"],
            "max_mm": summary["strategies"]["nonlinear"]["max_mm"],
            "failed": summary["strategies"]["nonlinear"]["failed"],
        },
        "floor_comparison": summary["floor_comparison"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--draws", type=int, default=10_000, help="Draws of the 2-worker study.")
    ap.add_argument(
        "--draws-one", type=int, default=None, help="Draws of the 1-worker study (default min(draws, 2000))."
    )
    ap.add_argument("--poses", type=int, default=60, help="Planned poses.")
    ap.add_argument("--single", type=int, default=20, help="Draws timed one by one in this process.")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results_montecarlo.json")
    args = ap.parse_args()

    # This process's own draws run with one BLAS thread, as the workers do.
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        os.environ.setdefault(var, "1")

    import pkmcal
    from pkmcal.cli.study import plan_for_study
    from pkmcal.montecarlo.draw import build_setup, predicted_floor, run_draws
    from pkmcal.montecarlo.instrument import Instrument
    from pkmcal.robots import as_model

    load_start = os.getloadavg()
    robot = pkmcal.load_robot(ROOT / "examples" / "irb360.toml")
    t0 = time.perf_counter()
    q = plan_for_study(as_model(robot, "complete"), Instrument(), "full", args.poses, 2000, [], 100, 0)
    plan_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    setup = build_setup(robot, q, measure="full", strategies=("nonlinear",), region_poses=100, region_seed=0)
    setup_s = time.perf_counter() - t0

    run_draws(setup, 0, [10**6])  # warm-up: compiled kernels
    single = []
    for k in range(args.single):
        t0 = time.perf_counter()
        run_draws(setup, 0, [k])
        single.append(time.perf_counter() - t0)
    quart = np.percentile(single, [25, 50, 75]).tolist()
    print(
        f"per draw in process: median {quart[1]:.3f} s (quartiles {quart[0]:.3f}, {quart[2]:.3f})", flush=True
    )

    draws_one = args.draws_one or min(args.draws, 2000)
    with tempfile.TemporaryDirectory(prefix="bench_mc_") as tmp:
        one = _study(setup, draws_one, 1, Path(tmp))
        print(f"1 worker: {one['draws_per_s']:.3g} draws/s, overhead {one['task_overhead']:.3%}", flush=True)
        two = _study(setup, args.draws, 2, Path(tmp))
        print(f"2 workers: {two['draws_per_s']:.3g} draws/s, overhead {two['task_overhead']:.3%}", flush=True)

    def ratio(a: float | None, b: float | None) -> float | None:
        return None if a is None or b is None or b == 0 else a / b

    result = {
        "machine": {
            "platform": platform.platform(),
            "python": sys.version.split()[0],
            "cpus": os.cpu_count(),
            "load_average_at_start": load_start[0],
            "load_average_at_end": os.getloadavg()[0],
        },
        "study": {
            "robot": "examples/irb360.toml",
            "poses": args.poses,
            "measure": "full",
            "strategy": "nonlinear",
            "region_poses": 100,
            "tolerances": "defaults (normal 0.3 mm, 0.03 deg, 1e-4)",
            "instrument": "defaults (15 um + 6 um/m, k = 2; 0.002 deg)",
            "effects": "none",
            "plan_s": plan_s,
            "setup_s": setup_s,
            "predicted_floor": predicted_floor(setup),
        },
        "per_draw_in_process_s": {"q25": quart[0], "median": quart[1], "q75": quart[2], "draws": args.single},
        "one_worker": one,
        "two_workers": two,
        "scaling_ratio": ratio(two["draws_per_s"], one["draws_per_s"]),
        "scaling_ratio_steady": ratio(two["draws_per_s_steady"], one["draws_per_s_steady"]),
    }
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(
        f"scaling 1 -> 2 workers: {result['scaling_ratio']:.3g} (steady {result['scaling_ratio_steady']}); "
        f"wrote {args.out}"
    )


if __name__ == "__main__":
    main()
