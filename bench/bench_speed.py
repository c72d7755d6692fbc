"""Speed targets of the project (issue "Speed"): compensation, one target, identification, the CLI.

Run from the repository root::

    .venv/bin/python bench/bench_speed.py --out bench/results_speed.json

Wall-clock medians over repeats (``time.perf_counter``), one process, this machine. Results of one run are
best compared as ratios (exact vs approximate, NumPy vs compiled), since absolute times on a shared machine
drift.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from pkmcal import Validation, identify
from pkmcal.identification.calibration import random_errors, simulate_measurements, workspace_joints
from pkmcal.io.calibration_file import calibration_info
from pkmcal.io.files import write_json
from pkmcal.io.measurements import write_measurements, write_targets
from pkmcal.io.robot_file import robot_to_toml
from pkmcal.robots.rotary_delta import complete as delta
from pkmcal.robots.rotary_delta import fast as delta_fast
from pkmcal.robots.rotary_delta.classical import DeltaGeometry

ROOT = Path(__file__).resolve().parents[1]


def median_time(fn: Any, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def targets(g: DeltaGeometry, n: int, rng: np.random.Generator) -> np.ndarray:
    base = delta.forward_complete(workspace_joints(g, min(n, 20000), rng), g).tcp
    return np.resize(base, (n, 3)) if n > base.shape[0] else base


def bench_compensation(g: DeltaGeometry, dk: np.ndarray, rng: np.random.Generator) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for n in (1000, 100_000, 1_000_000):
        x = targets(g, n, rng)
        row: dict[str, Any] = {}
        for backend in ("numba", "numpy"):
            if backend == "numpy" and n > 100_000:
                continue
            for method, fn in (
                ("approx", delta_fast.compensate_approximate),
                ("exact", delta_fast.compensate_exact),
            ):
                t = median_time(
                    lambda fn=fn, b=backend, x=x: fn(x, g, dk, backend=b), 3 if n >= 100_000 else 20
                )
                row[f"{method}_{backend}"] = {"median_s": t, "targets_per_s": n / t}
        q = delta_fast.compensate_exact(x[:20000], g, dk)
        row["exact_reach_max_mm"] = float(np.max(np.abs(delta.forward_complete(q, g, dk).tcp - x[:20000])))
        row["ratio_exact_over_approx"] = row["exact_numba"]["median_s"] / row["approx_numba"]["median_s"]
        out[str(n)] = row
        rates = (row["approx_numba"]["targets_per_s"], row["exact_numba"]["targets_per_s"])
        print(f"N = {n}: approx {rates[0]:.3g}/s, exact {rates[1]:.3g}/s")
    return out


def bench_single(g: DeltaGeometry, dk: np.ndarray) -> dict[str, Any]:
    from pkmcal.identification.calibration import Calibration

    cal = Calibration(model="complete", robot=g, dk=dk)
    x = np.array([[10.0, 20.0, -1000.0]])
    out = {}
    for method in ("approx", "exact"):
        t = median_time(lambda m=method: cal.compensate(x, g, method=m), 3000)
        out[method] = {"median_us": 1e6 * t}
        print(f"one target, {method}: {1e6 * t:.1f} us")
    return out


def bench_identification(g: DeltaGeometry, dk: np.ndarray, rng: np.random.Generator) -> dict[str, Any]:
    out = {}
    for n in (50, 100, 200, 1000, 5000):
        m = simulate_measurements(g, dk, workspace_joints(g, n, rng), 0.01, 0.002, rng)
        res: dict[str, Any] = {}

        def run(m: Any = m, res: dict[str, Any] = res) -> None:
            res["cal"] = identify(g, m, sigma_mm=0.01, sigma_deg=0.002, validation=Validation("none"))

        t = median_time(run, 3 if n <= 1000 else 1)
        conv = calibration_info(res["cal"])["nonlinear"]["convergence"]
        out[str(n)] = {"median_s": t, "seconds_per_pose": t / n, "evaluations": conv["evaluations"]}
        print(f"identify {n} poses: {t:.3f} s ({conv['evaluations']} evaluations)")
    return out


def bench_cli(g: DeltaGeometry, dk: np.ndarray, rng: np.random.Generator) -> dict[str, Any]:
    d = Path(tempfile.mkdtemp(prefix="pkmcal-bench-"))
    robot = d / "robot.toml"
    robot.write_text(robot_to_toml(g))
    meas = d / "meas.csv"
    write_measurements(meas, simulate_measurements(g, dk, workspace_joints(g, 60, rng), 0.01, 0.002, rng))
    pk = [sys.executable, "-c", "from pkmcal.cli import main; main()"]
    subprocess.run([*pk, "identify", "--robot", robot, "--measurements", meas, "--out", d / "c.json",
                    "--validate", "none"], check=True, capture_output=True)  # fmt: skip
    n = 1_000_000
    x = targets(g, n, rng) + rng.normal(size=(n, 3))
    write_targets(d / "t.csv", x)
    t0 = time.perf_counter()
    proc = subprocess.run([*pk, "compensate", "--robot", robot, "--calibration", d / "c.json", "--targets",
                           d / "t.csv", "--out", d / "j.csv"], capture_output=True, text=True)  # fmt: skip
    wall = time.perf_counter() - t0
    peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr)
    from pkmcal.io.calibration_file import calibration_from_dict

    cal = calibration_from_dict(json.loads((d / "c.json").read_text()))
    q_mem = np.degrees(cal.compensate(x, g))
    q_cli = np.loadtxt(d / "j.csv", delimiter=",", skiprows=1)
    same = bool(np.array_equal(q_cli, q_mem))
    out = {"targets": n, "wall_s": wall, "peak_rss_mb": peak_mb, "same_as_in_memory": same}
    print(f"pkmcal compensate, {n} targets: {wall:.2f} s, peak {peak_mb:.0f} MB, same output: {same}")
    # The pre-distorted targets for a controller that runs the nominal kinematics (issue 11).
    t0 = time.perf_counter()
    proc = subprocess.run([*pk, "compensate", "--robot", robot, "--calibration", d / "c.json", "--targets",
                           d / "t.csv", "--out", d / "x.csv", "--output", "cartesian"],
                          capture_output=True, text=True)  # fmt: skip
    cart = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr)
    out["cartesian_wall_s"] = cart
    print(f"pkmcal compensate --output cartesian, {n} targets: {cart:.2f} s")
    for name in ("planar", "delta"):
        t0 = time.perf_counter()
        subprocess.run([*pk, "reproduce", name, "--out", d / name], check=True, capture_output=True)
        out[f"reproduce_{name}_s"] = time.perf_counter() - t0
        print(f"pkmcal reproduce {name}: {out[f'reproduce_{name}_s']:.1f} s")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results_speed.json")
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    g = replace(DeltaGeometry(), tcp=(0.0, 0.0, -150.0))
    dk = random_errors(delta.COMPLETE_LAYOUT, 0.3, 0.03, rng)
    import numba

    result = {
        "machine": {
            "platform": platform.platform(),
            "python": platform.python_version(),
            "numpy": np.__version__,
            "numba": numba.__version__,
            "cpus": os.cpu_count(),
        },
        "compensation": bench_compensation(g, dk, rng),
        "one_target_api": bench_single(g, dk),
        "identification": bench_identification(g, dk, rng),
        "cli": bench_cli(g, dk, rng),
    }
    write_json(args.out, result)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
