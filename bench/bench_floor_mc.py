"""Monte-Carlo check of the predicted noise floor, larger than the test suite's (planar study).

Run from the repository root::

    .venv/bin/python bench/bench_floor_mc.py --draws 1000 --out bench/results_floor_mc.json

For each tool length, the measurement noise of the paper's planar scenario is drawn ``--draws`` times; each
draw is identified (first order, then nonlinear) and compensated exactly, and the spread of the TCP error at
each evaluation target is compared with the floor predicted from one identification's covariance.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

from pkmcal.studies.planar import PlanarStudyConfig, monte_carlo_floor


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--draws", type=int, default=1000)
    parser.add_argument("--out", type=Path, default=Path("bench/results_floor_mc.json"))
    args = parser.parse_args()
    rows = {}
    for h in (0.0, 200.0):
        t0 = time.perf_counter()
        errors, floor = monte_carlo_floor(PlanarStudyConfig(), args.draws, h)
        spread = errors.std(axis=0, ddof=1)
        ratio = spread / floor
        rows[f"{h:g}"] = {
            "draws": args.draws,
            "sampling_error_of_ratio": 1.0 / np.sqrt(2 * args.draws),
            "ratio_spread_to_floor": {
                "mean": float(np.mean(ratio)),
                "min": float(np.min(ratio)),
                "max": float(np.max(ratio)),
            },
            "floor_max_mm": float(np.max(floor)),
            "spread_max_mm": float(np.max(spread)),
            "bias_max_over_spread": float(np.max(np.abs(errors.mean(axis=0)) / spread)),
            "seconds": time.perf_counter() - t0,
        }
        r = rows[f"{h:g}"]["ratio_spread_to_floor"]
        print(f"h = {h:g} mm: spread/floor mean {r['mean']:.3f} (min {r['min']:.3f}, max {r['max']:.3f})")
    machine = {"platform": platform.platform(), "python": platform.python_version()}
    result = {"machine": machine, "tools": rows}
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
