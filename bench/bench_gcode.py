"""``pkmcal filter-gcode`` throughput on a large program, and the approx / exact pre-distortion accuracy.

Run from the repository root::

    .venv/bin/python bench/bench_gcode.py --out bench/results_gcode.json [--mb 100]

The printer: the kit printer (``examples/kit_printer.toml``) with 0.1 mm / 0.05 deg / 1e-4 errors on all 54
complete parameters, identified from 60 simulated poses; its firmware Klipper with the export's settings
(written to a printer.cfg, passed with ``--firmware-config`` so that the time is the filter's, not the
export fit's). The program: layers 0.2 mm apart of short ``G1 X Y E`` moves (a random walk of 1-8 mm steps
inside the print disc, relative extrusion, a travel with ``F`` every 50 moves), about ``--mb`` MB. The
command runs in a subprocess (wall clock, and the child's peak resident memory from ``getrusage``); the
same command on a 50-line program gives the start-up time (imports, reading the calibration), and the
filter alone (in this process, on the first ``--compare-mb`` MB of the program) is timed through the array
path (``GcodeFilter.run_bytes``, what the command runs) and through the per-line path (``GcodeFilter.run``,
the reference), whose outputs must be the same bytes.

Accuracy (``accuracy``): for three simulated printers (seeds 11-13), over the print-volume grid of the
export fit, the distance between the approx and the exact pre-distortion and the nozzle error the filtered
targets leave on the simulated printer with each (and with none: the export alone).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

import pkmcal
from pkmcal.identification.workflow import Validation, identify
from pkmcal.io.calibration_file import save_calibration
from pkmcal.predistortion import firmware_targets
from pkmcal.robots import get_kind, model_of
from pkmcal.robots.linear_delta.firmware.core import print_volume_grid
from pkmcal.simulation import random_errors, simulate_measurements

ROOT = Path(__file__).resolve().parents[1]


def _printer(seed: int) -> tuple[Any, Any, Any, Any]:
    robot = pkmcal.load_robot(ROOT / "examples" / "kit_printer.toml")
    real = model_of(robot, "complete")
    rng = np.random.default_rng(seed)
    dk = random_errors(real.layout, 0.1, 0.05, rng)
    meas = simulate_measurements(robot, dk, real.workspace_joints(60, rng), 0.01, 0.002, rng)
    cal = identify(robot, meas, validation=Validation("none", 0))
    return robot, real, dk, cal


def _program(path: Path, mb: float, seed: int) -> int:
    """Write the layered test program (about ``mb`` MB); returns its size in bytes."""
    rng = np.random.default_rng(seed)
    target = int(mb * 1e6)
    size = 0
    with path.open("w", newline="\n") as fh:
        head = "; bench program\nG28\nG90\nM83\nG92 E0\nG1 X0 Y0 Z0.2 F6000\n"
        fh.write(head)
        size += len(head)
        z, p = 0.2, np.zeros(2)
        while size < target:
            steps = rng.uniform(1.0, 8.0, 20_000)
            angles = np.cumsum(rng.normal(0.0, 0.6, 20_000))
            lines = []
            for k in range(steps.size):
                q = p + steps[k] * np.array([np.cos(angles[k]), np.sin(angles[k])])
                if np.hypot(*q) > 110.0:
                    q = rng.uniform(-70, 70, 2)
                    lines.append(f"G1 X{q[0]:.3f} Y{q[1]:.3f} F9000\n")
                elif k % 50 == 0:
                    lines.append(f"G1 X{q[0]:.3f} Y{q[1]:.3f} F9000\n")
                else:
                    lines.append(f"G1 X{q[0]:.3f} Y{q[1]:.3f} E{0.033 * steps[k]:.5f}\n")
                p = q
            z += 0.2
            lines.append(f"G1 Z{z:.2f} F600\n")
            text = "".join(lines)
            fh.write(text)
            size += len(text)
    return size


def _run(cmd: list[str]) -> tuple[float, subprocess.CompletedProcess[str]]:
    t0 = time.perf_counter()
    res = subprocess.run(cmd, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    if res.returncode != 0:
        raise SystemExit(f"filter-gcode failed: {res.stderr}")
    return wall, res


def _in_process(calib: Path, cfg: Path, program: Path, mb: float) -> dict[str, Any]:
    """The filter alone on the first ``mb`` MB of the program: array path against per-line path."""
    import io

    from pkmcal.gcode import GcodeFilter, dialect_of
    from pkmcal.identification.calibration import calibration_from_model
    from pkmcal.io.calibration_file import read_calibration_json, read_identified_model
    from pkmcal.predistortion import firmware_predistortion

    identified = read_identified_model(read_calibration_json(calib), source=str(calib))
    cal = calibration_from_model(identified, source=str(calib))
    fw = get_kind(cal.robot.kind).firmware_named("klipper")
    settings = dict(fw.read_settings(cfg.read_text(), str(cfg)))
    predistort = firmware_predistortion(cal, fw, settings, method="approx")
    raw = program.read_bytes()[: int(mb * 1e6)]
    raw = raw[: raw.rfind(b"\n") + 1]
    seconds = {}
    outputs = {}
    for path in ("array", "per_line"):
        g = GcodeFilter(predistort, dialect_of("klipper"), source=str(program))
        t0 = time.perf_counter()
        if path == "array":
            out = b"".join(g.run_bytes([raw[i : i + (1 << 22)] for i in range(0, len(raw), 1 << 22)]))
        else:
            lines = io.TextIOWrapper(io.BytesIO(raw), encoding="latin-1", newline="")
            out = "".join(g.run(lines)).encode("latin-1")
        seconds[path] = time.perf_counter() - t0
        outputs[path] = out
    if outputs["array"] != outputs["per_line"]:
        raise SystemExit("the array path and the per-line path wrote different programs")
    return {
        "mb": len(raw) / 1e6,
        "array_mb_per_s": len(raw) / 1e6 / seconds["array"],
        "per_line_mb_per_s": len(raw) / 1e6 / seconds["per_line"],
        "speedup": seconds["per_line"] / seconds["array"],
        "identical_output": True,
    }


def throughput(mb: float, seed: int, compare_mb: float) -> dict[str, Any]:
    robot, _, _, cal = _printer(seed)
    fw = get_kind("linear_delta").firmware_named("klipper")
    settings = fw.fit(model_of(robot, "complete"), cal.dk, robot).settings
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        calib, cfg = folder / "calib.json", folder / "printer.cfg"
        save_calibration(cal.record, calib)
        cfg.write_text(fw.format(settings).replace("[printer]", "[printer]\nkinematics: delta"))
        program, out = folder / "print.gcode", folder / "out.gcode"
        size = _program(program, mb, seed)
        small = folder / "small.gcode"
        with program.open() as fh:
            small.write_text("".join(fh.readline() for _ in range(50)))

        def cmd(src: Path, dst: Path) -> list[str]:
            return [sys.executable, "-c", "from pkmcal.cli import main; main()", "filter-gcode", str(src),
                    "--calibration", str(calib), "--firmware", "klipper", "--firmware-config", str(cfg),
                    "--out", str(dst)]  # fmt: skip

        startup, _ = _run(cmd(small, folder / "small-out.gcode"))
        wall, res = _run(cmd(program, out))
        peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
        out_size = out.stat().st_size
        lines = sum(1 for _ in program.open())
        compared = _in_process(calib, cfg, program, compare_mb)
    return {
        "input_mb": size / 1e6,
        "input_lines": lines,
        "output_mb": out_size / 1e6,
        "seconds": wall,
        "mb_per_s": size / 1e6 / wall,
        "lines_per_s": lines / wall,
        "startup_seconds": startup,
        "filter_mb_per_s": size / 1e6 / max(wall - startup, 1e-9),
        "peak_rss_mb": peak_mb,
        "in_process": compared,
        "stdout": res.stdout.strip(),
        "note": "wall clock of the command in a subprocess, start-up (imports, reading the calibration; "
        "startup_seconds, the same command on a 50-line program) included in mb_per_s, not in "
        "filter_mb_per_s; the settings come from --firmware-config (the export fit is not timed); "
        "in_process: the filter alone on the first MB of the program, array path (what the command "
        "runs) against the per-line path (the reference), same output bytes",
    }


def accuracy(seeds: tuple[int, ...] = (11, 12, 13)) -> list[dict[str, float]]:
    rows = []
    fw = get_kind("linear_delta").firmware_named("klipper")
    for seed in seeds:
        robot, real, dk, cal = _printer(seed)
        settings = fw.fit(model_of(robot, "complete"), cal.dk, robot).settings
        grid = print_volume_grid(robot)

        def error(
            sent: np.ndarray,
            robot: Any = robot,
            settings: Any = settings,
            real: Any = real,
            dk: Any = dk,
            grid: np.ndarray = grid,
        ) -> np.ndarray:
            q = fw.joints_of(sent, settings, robot)
            return np.linalg.norm(real.forward_operational(q, dk) - grid, axis=1)  # type: ignore[no-any-return]

        approx = firmware_targets(cal, grid, fw, settings, method="approx")
        exact = firmware_targets(cal, grid, fw, settings, method="exact")
        d = np.linalg.norm(approx - exact, axis=1)
        row = {"seed": seed, "points": int(grid.shape[0]), "approx_vs_exact_max_mm": float(d.max()),
               "approx_vs_exact_rms_mm": float(np.sqrt(np.mean(d**2)))}  # fmt: skip
        for name, sent in (("unfiltered", grid), ("approx", approx), ("exact", exact)):
            e = error(sent)
            row[f"{name}_max_mm"] = float(e.max())
            row[f"{name}_rms_mm"] = float(np.sqrt(np.mean(e**2)))
        rows.append(row)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("bench/results_gcode.json"))
    parser.add_argument("--mb", type=float, default=100.0, help="size of the generated program (MB)")
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument("--compare-mb", type=float, default=3.0, help="MB timed in process on both paths")
    parser.add_argument("--no-accuracy", action="store_true", help="time only (skip the accuracy part)")
    args = parser.parse_args()
    result = {
        "machine": {"platform": platform.platform(), "python": platform.python_version(),
                    "cpus": os.cpu_count(), "numpy": np.__version__, "pkmcal": pkmcal.__version__,
                    "load_average": os.getloadavg()},
        "throughput": throughput(args.mb, args.seed, args.compare_mb),
    }  # fmt: skip
    if not args.no_accuracy:
        result["accuracy"] = accuracy()
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    t = result["throughput"]
    c = t["in_process"]
    speed = f"{t['mb_per_s']:.2f} MB/s, peak {t['peak_rss_mb']:.0f} MB"
    print(f"{t['input_mb']:.1f} MB in {t['seconds']:.1f} s: {speed} (start-up {t['startup_seconds']:.1f} s)")
    print(
        f"filter alone on {c['mb']:.1f} MB: array path {c['array_mb_per_s']:.2f} MB/s, per-line path "
        f"{c['per_line_mb_per_s']:.2f} MB/s ({c['speedup']:.1f}x), same output"
    )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
