"""Throughput of the linear Delta's compensation and inverse, through the kind's RobotModel.

Run from the repository root::

    .venv/bin/python bench/bench_linear_delta.py --out bench/results_linear_delta.json

Targets are uniform in the default printer's print cylinder (radius 120 mm, z in [0, 120] mm, seeded). The
identified robot is a random complete error vector of 0.1 mm, 0.01 deg and 1e-4 (joint scales) per entry.
Cases: the nominal closed-form inverse (the firmware's formula, eq. 29), the paper's first-order compensation
in closed form (``method="approx"``, eqs. 29-33; issue 10 asks >= 1e6 targets/s) and the exact compensation
(Newton on the complete model from it). Each case runs once to warm up, then is repeated until the time budget
is spent; the median wall-clock time is reported.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from pkmcal import robots

SIZES = (1, 1000, 100_000, 1_000_000)


def _targets(rng: np.random.Generator, n: int) -> np.ndarray:
    r = 120.0 * np.sqrt(rng.uniform(0.0, 1.0, n))
    a = rng.uniform(0.0, 2.0 * np.pi, n)
    return np.stack([r * np.cos(a), r * np.sin(a), rng.uniform(0.0, 120.0, n)], axis=1)


def _time(fn: Callable[[], Any], budget_s: float, min_repeats: int = 3) -> float:
    t0 = time.perf_counter()
    fn()
    warm = time.perf_counter() - t0
    times = []
    for _ in range(int(max(min_repeats, min(200, budget_s / max(warm, 1e-9))))):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def run(seed: int, budget_s: float, exact_max: int) -> dict[str, Any]:
    kind = robots.get_kind("linear_delta")
    model = kind.model(kind.default_robot(), "complete")
    rng = np.random.default_rng(seed)
    lay = model.layout
    units = np.array(lay.units)
    scale = np.select([units == "rad", units == "1"], [np.radians(0.01), 1e-4], 0.1)
    dk = scale * rng.standard_normal(lay.size)
    cases: dict[str, dict[str, float]] = {}
    for n in SIZES:
        x = _targets(rng, n)
        row: dict[str, float] = {}
        for name, fn in (
            ("inverse_nominal", lambda x=x: model.inverse_nominal(x)),
            ("compensate_approx", lambda x=x: model.compensate(x, dk, "approx")),
            ("compensate_exact", lambda x=x: model.compensate(x, dk, "exact")),
        ):
            if name == "compensate_exact" and n > exact_max:
                continue
            t = _time(fn, budget_s)
            row[f"{name}_s"] = t
            row[f"{name}_per_s"] = n / t
        q = model.compensate(x[: min(n, 2000)], dk, "approx")
        err = np.linalg.norm(model.forward_pose(q, dk).tcp - x[: q.shape[0]], axis=1)
        row["approx_model_error_max_mm"] = float(err.max())
        cases[str(n)] = row
        print(n, {k: f"{v:.4g}" for k, v in row.items()})
    return {"seed": seed, "errors": "0.1 mm, 0.01 deg, 1e-4", "cases": cases}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("bench/results_linear_delta.json"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--budget", type=float, default=1.0, help="seconds per case")
    ap.add_argument("--exact-max", type=int, default=100_000, help="largest batch for the exact method")
    args = ap.parse_args()
    result = run(args.seed, args.budget, args.exact_max)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
