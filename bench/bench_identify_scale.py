"""Scale of identification (issue "Trust", section 4): peak memory and time against the number of poses.

Run from the repository root::

    .venv/bin/python bench/bench_identify_scale.py --out bench/results_identify_scale.json

Each measurement runs in a fresh child process (``--worker``) so that its peak resident set size
(``ru_maxrss``) is its own: the child simulates ``n`` full poses (TCP position and plate orientation, the
complete model's 51 errors) with :func:`pkmcal.identification.calibration.workspace_joints` and
:func:`pkmcal.identification.calibration.simulate_measurements`, records its peak RSS, then runs
:func:`pkmcal.identification.workflow.identify` (the whole command: outlier detection, nonlinear fit and the
validation) and records the peak RSS again. The growth of the peak over the sizes, fitted by least squares
against ``n``, is the per-pose memory cost. Times are wall clock and CPU (user + system) on this machine,
one run each; on a shared machine the wall clock drifts with the load (recorded), the memory does not.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from pkmcal.io.calibration_file import calibration_info

ROOT = Path(__file__).resolve().parents[1]
#: The targets of the issue: identify 100,000 full poses under 2 GB and 2 minutes.
TARGET_POSES = 100_000
TARGET_RSS_MB = 2048.0
TARGET_S = 120.0


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _cpu_s() -> float:
    u = resource.getrusage(resource.RUSAGE_SELF)
    return u.ru_utime + u.ru_stime


def worker(n: int, validation: str) -> dict[str, Any]:
    """Simulate ``n`` full poses, then identify them; times (s) and peak RSS (MB) of each step."""
    from pkmcal import Validation, identify
    from pkmcal.identification.calibration import random_errors, simulate_measurements, workspace_joints
    from pkmcal.robots.rotary_delta import complete as delta
    from pkmcal.robots.rotary_delta.classical import DeltaGeometry

    g = DeltaGeometry()
    rng = np.random.default_rng(0)
    dk = random_errors(delta.COMPLETE_LAYOUT, 0.1, 0.05, rng)
    out: dict[str, Any] = {"n_poses": n, "validation": validation, "rss_start_mb": _rss_mb()}
    t0, c0 = time.perf_counter(), _cpu_s()
    q = workspace_joints(g, n, rng)
    m = simulate_measurements(g, dk, q, 0.01, 0.002, rng)
    out["simulate_s"], out["simulate_cpu_s"] = time.perf_counter() - t0, _cpu_s() - c0
    out["rss_after_simulate_mb"] = _rss_mb()
    t0, c0 = time.perf_counter(), _cpu_s()
    cal = identify(g, m, validation=Validation.parse(validation))
    out["identify_s"], out["identify_cpu_s"] = time.perf_counter() - t0, _cpu_s() - c0
    out["rss_peak_mb"] = _rss_mb()
    out["sigma0"] = calibration_info(cal)["sigma0"]
    out["evaluations"] = calibration_info(cal)["nonlinear"]["convergence"]["evaluations"]
    v = calibration_info(cal)["validation"]
    out["validation_ratio"] = v.get("ratio")
    return out


def run_child(n: int, validation: str, timeout: float) -> dict[str, Any]:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", str(n), "--validate", validation]
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=False)
    except subprocess.TimeoutExpired:
        return {"n_poses": n, "validation": validation, "timeout_s": timeout}
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr)
    res: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    res["wall_child_s"] = time.perf_counter() - t0
    return res


def fit_per_pose(rows: list[dict[str, Any]]) -> dict[str, float] | None:
    """``peak RSS = a + b n`` by least squares over the sizes: ``b`` is the per-pose cost (kB)."""
    ok = [r for r in rows if "rss_peak_mb" in r]
    if len(ok) < 2:
        return None
    n = np.array([r["n_poses"] for r in ok], dtype=float)
    mb = np.array([r["rss_peak_mb"] for r in ok])
    b, a = np.polyfit(n, mb, 1)
    return {"intercept_mb": float(a), "per_pose_kb": float(b * 1024), "max_residual_mb": float(np.max(
        np.abs(mb - (a + b * n))))}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results_identify_scale.json")
    parser.add_argument("--sizes", default="1000,10000,100000", help="comma list of pose counts")
    parser.add_argument("--validate", default="kfold:5,none", help="comma list of validations to run")
    parser.add_argument("--timeout", type=float, default=1800.0, help="seconds allowed to each child")
    parser.add_argument("--worker", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker is not None:
        print(json.dumps(worker(args.worker, args.validate)))
        return
    sizes = [int(s) for s in args.sizes.split(",")]
    result: dict[str, Any] = {
        "machine": {
            "platform": platform.platform(),
            "python": platform.python_version(),
            "numpy": np.__version__,
            "cpus": os.cpu_count(),
            "load_average_at_start": os.getloadavg(),
            "openblas_threads": os.environ.get("OPENBLAS_NUM_THREADS", "default"),
        },
        "target": {"poses": TARGET_POSES, "rss_mb": TARGET_RSS_MB, "seconds": TARGET_S},
    }
    for validation in args.validate.split(","):
        rows = []
        for n in sizes:
            r = run_child(n, validation, args.timeout)
            rows.append(r)
            if "timeout_s" in r:
                print(f"identify {n} poses, validation {validation}: timed out after {args.timeout:g} s")
                continue
            print(
                f"{n} poses, validation {validation}: simulate {r['simulate_s']:.2f} s, identify "
                f"{r['identify_s']:.1f} s (CPU {r['identify_cpu_s']:.1f} s), "
                f"peak RSS {r['rss_peak_mb']:.0f} MB"
            )
        fit = fit_per_pose(rows)
        result[validation] = {"runs": rows, "memory_fit": fit}
        if fit is not None:
            print(f"  peak RSS ~ {fit['intercept_mb']:.0f} MB + {fit['per_pose_kb']:.2f} kB per pose")
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
