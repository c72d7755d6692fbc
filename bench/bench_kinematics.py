"""Throughput of the Delta position relationships: poses per second for IPR_S, FPR_C and IPR_C.

Run from the repository root::

    .venv/bin/python bench/bench_kinematics.py --out bench/results_kinematics.json

Poses are random TCP targets in the cylinder of radius 350 mm, z in [-1150, -850] mm (seeded); the joints
for ``FPR_C`` are their ``IPR_S`` solutions. The complete models use a random error vector ``dk`` of about
0.5 mm and 1e-3 rad per entry (a realistic, not a nominal, robot, so Newton has work to do). Each case is
run once to warm up, then repeated until a time budget is spent (at least ``--min-repeats`` times, so small
batches get many repeats); the median wall-clock time (``time.perf_counter``) is reported.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import scipy

from pkmcal.robots.rotary_delta import complete as delta
from pkmcal.robots.rotary_delta.classical import DeltaGeometry, inverse_simplified

SIZES = (1, 1000, 100_000)
ERROR_MM = 0.5
ERROR_RAD = 1e-3


def workspace_targets(rng: np.random.Generator, n: int) -> np.ndarray:
    """TCP targets in the cylinder of radius 350 mm, z in [-1150, -850] mm, shape (n, 3)."""
    r = 350.0 * np.sqrt(rng.uniform(0.0, 1.0, n))
    a = rng.uniform(0.0, 2.0 * np.pi, n)
    return np.stack([r * np.cos(a), r * np.sin(a), rng.uniform(-1150.0, -850.0, n)], axis=1)


def random_errors(rng: np.random.Generator) -> np.ndarray:
    """Complete errors of about ``ERROR_MM`` mm and ``ERROR_RAD`` rad, shape (51,)."""
    is_rad = np.array(delta.COMPLETE_LAYOUT.units) == "rad"
    return np.where(is_rad, ERROR_RAD, ERROR_MM) * rng.normal(size=delta.COMPLETE_LAYOUT.size)


def measure(
    fn: Callable[[], Any], budget_s: float, min_repeats: int, max_repeats: int
) -> tuple[list[float], Any]:
    """Warm up once, then time ``fn`` until ``budget_s`` is spent; returns the times and the last result."""
    t0 = time.perf_counter()
    result = fn()
    warm = time.perf_counter() - t0
    repeats = int(min(max_repeats, max(min_repeats, budget_s / max(warm, 1e-9))))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return times, result


def machine() -> dict[str, Any]:
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "python": sys.version.split()[0],
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "cpu_count": os.cpu_count(),
    }


def run(
    sizes: tuple[int, ...], seed: int, budget_s: float, min_repeats: int, max_repeats: int
) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    geometry = DeltaGeometry()
    dk = random_errors(rng)
    results: dict[str, dict[str, Any]] = {"IPR_S": {}, "FPR_C": {}, "IPR_C": {}}
    for n in sizes:
        x = workspace_targets(rng, n)
        q = inverse_simplified(x, geometry)
        cases: dict[str, Callable[[], Any]] = {
            "IPR_S": partial(inverse_simplified, x, geometry),
            "FPR_C": partial(delta.forward_complete, q, geometry, dk),
            "IPR_C": partial(delta.inverse_complete, x, geometry, dk),
        }
        for name, fn in cases.items():
            times, out = measure(fn, budget_s, min_repeats, max_repeats)
            median = statistics.median(times)
            entry: dict[str, Any] = {
                "median_s": median,
                "poses_per_second": n / median,
                "repeats": len(times),
            }
            if isinstance(out, delta.DeltaPose):
                entry["mean_newton_iterations"] = float(np.mean(out.iterations))
            results[name][str(n)] = entry
    return {
        "machine": machine(),
        "settings": {
            "seed": seed,
            "budget_s_per_case": budget_s,
            "min_repeats": min_repeats,
            "max_repeats": max_repeats,
            "error_scale": {"mm": ERROR_MM, "rad": ERROR_RAD},
            "workspace": "cylinder r <= 350 mm, z in [-1150, -850] mm, default tool (0, 0, -100) mm",
        },
        "results": results,
    }


def table(report: dict[str, Any]) -> str:
    lines = [f"{'function':<8} {'N':>7} {'median [s]':>12} {'poses/s':>12} {'repeats':>8} {'Newton it.':>10}"]
    for name, per_n in report["results"].items():
        for n, e in per_n.items():
            it = e.get("mean_newton_iterations")
            it_s = f"{it:10.2f}" if it is not None else f"{'-':>10}"
            rate = e["poses_per_second"]
            lines.append(f"{name:<8} {n:>7} {e['median_s']:12.3e} {rate:12.4g} {e['repeats']:8d} {it_s}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, help="write the results as JSON to this file")
    parser.add_argument("--sizes", type=int, nargs="+", default=list(SIZES), help="batch sizes N")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--budget", type=float, default=1.0, help="seconds of timed runs per case")
    parser.add_argument("--min-repeats", type=int, default=3)
    parser.add_argument("--max-repeats", type=int, default=1000)
    args = parser.parse_args(argv)
    report = run(tuple(args.sizes), args.seed, args.budget, args.min_repeats, args.max_repeats)
    print(table(report))
    if args.out is not None:
        args.out.write_text(json.dumps(report, indent=2) + "\n")
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
