"""How far the firmware's own values could go on heights and a calibration object (issue 19, research).

Run from the repository root::

    .venv/bin/python bench/bench_side_by_side_bounds.py --printers 8 --out /tmp/bounds.json

The side-by-side study (``bench/bench_side_by_side.py``) finds pkmcal's default path worse in XY than
Klipper's ``DELTA_ANALYZE`` on printers with per-rod errors when a calibration object was measured. This
script measures two things on the same simulated printers (Klipper's 9 extended values only):

* ``bound``: the printer known exactly, the Klipper values that minimise the largest of the three scores
  (first-layer flatness, XY of printed shapes, heights over the volume; max, mm) each divided by the better
  of Klipper's two own calibrations (``DELTA_ANALYZE`` on heights and object, ``DELTA_CALIBRATE`` on the
  heights): ``t < 1`` means values exist that beat both on every score. A minimax (epigraph, SLSQP) over the
  study's print-volume grid.
* ``region``: what a printer owner could get from the data. The complete model is identified from the
  heights and the distances with priors of the kind's tolerances (rod ends and lengths 0.1 mm, rail tilts
  0.05 deg, scales 1e-4; scaled by ``--prior-scale``); then, among the Klipper values inside
  ``DELTA_ANALYZE``'s own confidence region (its cost at most ``1 + p / (n - p) F(p, n - p; alpha)`` times
  its optimum, Beale's region, ``--alpha``), the minimax of the three scores that this identified printer
  predicts, each over its prediction for ``DELTA_ANALYZE``'s values. Scored on the true printer.

Prints a table per data set (medians over the printers and on how many printers each is worse than
``DELTA_ANALYZE``, beyond 2 % + 1 um) and writes every row to the JSON. Not a pkmcal feature (yet): the
numbers behind docs/firmware.md's "What the object rows would need".
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import minimize
from scipy.stats import f as f_dist

ROOT = Path(__file__).resolve().parents[1]

from pkmcal.data import Distances, Heights  # noqa: E402
from pkmcal.identification.workflow import Validation, identify  # noqa: E402
from pkmcal.robots import as_model, get_kind  # noqa: E402
from pkmcal.studies.linear_delta.printer import PrinterStudyConfig, horizontal_shape  # noqa: E402
from pkmcal.studies.linear_delta.side_by_side import (  # noqa: E402
    SCORES,
    Printer,
    _measurements,
    _scores,
    firmware_own,
    simulate,
    worse,
)

KEYS = (
    "delta_radius",
    "angle_a",
    "angle_b",
    "position_endstop_a",
    "position_endstop_b",
    "position_endstop_c",
    "arm_length_a",
    "arm_length_b",
    "arm_length_c",
)
#: Prior std of the complete model's parameters by name prefix (mm, deg, 1).
PRIORS = {"a": 0.1, "b": 0.1, "l": 0.1, "tilt": 0.05, "s": 1e-4}


def _commit() -> str:
    try:
        return subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _score_parts(grid: np.ndarray, err: np.ndarray) -> dict[str, np.ndarray]:
    bed = np.abs(grid[:, 2]) < 1e-9
    return {
        "flatness_max_mm": np.abs(err[bed, 2]),
        "xy_shape_max_mm": np.linalg.norm(horizontal_shape(grid, err), axis=1),
        "z_max_mm": np.abs(err[:, 2]),
    }


def _minimax(
    error_of: Callable[[np.ndarray], np.ndarray],
    grid: np.ndarray,
    x0: np.ndarray,
    ref: dict[str, float],
    extra: list[dict[str, Any]] | None = None,
) -> tuple[np.ndarray, float]:
    """The values minimising the largest score / ``ref`` (epigraph form), and that largest ratio."""

    def ratios(x: np.ndarray) -> np.ndarray:
        parts = _score_parts(grid, error_of(x))
        return np.concatenate([parts[k] / ref[k] for k in SCORES])

    v0 = np.append(x0, ratios(x0).max())
    cons = [{"type": "ineq", "fun": lambda v: v[-1] - ratios(v[:-1])}, *(extra or [])]
    res = minimize(
        lambda v: v[-1], v0, constraints=cons, method="SLSQP", options={"maxiter": 200, "ftol": 1e-7}
    )
    return res.x[:-1], float(ratios(res.x[:-1]).max())


def bound(printer: Printer, which: str) -> dict[str, Any]:
    """``bound`` of the module docstring on data set ``which``."""
    fw = get_kind("linear_delta").firmware_named("klipper")
    da = firmware_own(printer, "klipper", which)
    heights_only = firmware_own(printer, "klipper", which.split("+")[0])
    ref = {k: min(da[k], heights_only[k]) for k in SCORES}
    base = dict(da["settings"])
    true = as_model(printer.data.robot, "complete")

    def error_of(x: np.ndarray) -> np.ndarray:
        s = {**base, **dict(zip(KEYS, x, strict=True))}
        q = fw.joints_of(printer.grid, s, printer.data.robot)
        out: np.ndarray = true.forward_operational(q, printer.data.dk) - printer.grid
        return out

    x, t = _minimax(error_of, printer.grid, np.array([base[k] for k in KEYS]), ref)
    s = {**base, **dict(zip(KEYS, x, strict=True))}
    return {"t": t, "scores": _scores(printer, fw, s), "delta_analyze": {k: da[k] for k in SCORES},
            "delta_calibrate": {k: heights_only[k] for k in SCORES}}  # fmt: skip


def region(
    printer: Printer, cfg: PrinterStudyConfig, which: str, alpha: float, prior_scale: float
) -> dict[str, Any]:
    """``region`` of the module docstring on data set ``which``."""
    kind = get_kind("linear_delta")
    fw = kind.firmware_named("klipper")
    h, d = printer.sets[which]
    assert isinstance(h, Heights) and isinstance(d, Distances)
    da = firmware_own(printer, "klipper", which)
    robot = printer.data.robot
    names = as_model(robot, "complete").layout.names
    priors = {}
    for n in names:
        prefix = "tilt" if n.startswith("tilt") else n[0]
        if prefix in PRIORS:
            priors[n] = (0.0, PRIORS[prefix] * prior_scale)
    cal = identify(
        robot,
        _measurements(h, d),
        model="complete",
        sigma_height_mm=cfg.probe_noise_mm,
        sigma_distance_mm=cfg.distance_noise_mm,
        validation=Validation.parse("none"),
        priors=priors,
    )
    judge = kind.model(cal.robot, cal.model)
    base = dict(da["settings"])

    def settings(x: np.ndarray) -> dict[str, Any]:
        return {**base, **dict(zip(KEYS, x, strict=True))}

    def error_of(x: np.ndarray) -> np.ndarray:
        q = fw.joints_of(printer.grid, settings(x), cal.robot)
        out: np.ndarray = judge.forward_operational(q, cal.dk) - printer.grid
        return out

    height_weight = d.distance.size / (0.5 * h.z.size)  # DELTA_ANALYZE's

    def cost(x: np.ndarray) -> float:
        s = settings(x)
        rz = fw.nozzle_of(h.q, s, robot)[:, 2] - h.z
        ends = fw.nozzle_of(d.q_a, s, robot) - fw.nozzle_of(d.q_b, s, robot)
        rd = np.linalg.norm(ends, axis=1) - d.distance
        return float(height_weight * rz @ rz + rd @ rd)

    x0 = np.array([base[k] for k in KEYS])
    c0 = cost(x0)
    n, p = h.z.size + d.distance.size, len(KEYS)
    eps = p / (n - p) * float(f_dist.ppf(alpha, p, n - p))
    ref = {k: float(v.max()) for k, v in _score_parts(printer.grid, error_of(x0)).items()}
    extra = [{"type": "ineq", "fun": lambda v: (1.0 + eps) * c0 - cost(v[:-1])}]
    x, t = _minimax(error_of, printer.grid, x0, ref, extra)
    return {
        "t_predicted": t,
        "cost_ratio": cost(x) / c0,
        "region_eps": eps,
        "scores": _scores(printer, fw, settings(x)),
        "delta_analyze": {k: da[k] for k in SCORES},
    }


def _median(rows: list[dict[str, Any]], key: str) -> str:
    return " / ".join(f"{np.median([r[key][k] for r in rows]):.3f}" for k in SCORES)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--printers", type=int, default=8, help="simulated printers (seeds 0 .. N-1)")
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--data", default="7+object,44+object", help="data sets with the object, comma-separated")
    ap.add_argument("--alpha", type=float, default=0.5, help="confidence level of DELTA_ANALYZE's region")
    ap.add_argument("--prior-scale", type=float, default=1.0, help="factor on the complete model's priors")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results_side_by_side_bounds.json")
    args = ap.parse_args()
    t0 = time.perf_counter()
    out: dict[str, Any] = {"args": {k: str(v) for k, v in vars(args).items()}, "rows": []}
    seeds = range(args.first_seed, args.first_seed + args.printers)
    for which in args.data.split(","):
        for seed in seeds:
            cfg = PrinterStudyConfig(seed=seed)
            printer = simulate(cfg)
            row = {"data": which, "seed": seed, "bound": bound(printer, which),
                   "region": region(printer, cfg, which, args.alpha, args.prior_scale)}  # fmt: skip
            out["rows"].append(row)
            print(f"  {which} printer {seed} done", file=sys.stderr, flush=True)
    out["elapsed_s"] = time.perf_counter() - t0
    out["machine"] = {"platform": platform.platform(), "python": platform.python_version()}
    out["commit"] = _commit()
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    print("| data | DELTA_ANALYZE | bound (printer known) | bound's t | region minimax | region worse on |")
    print("|---|---|---|---|---|---|")
    for which in args.data.split(","):
        rows = [r for r in out["rows"] if r["data"] == which]
        b = [r["bound"] for r in rows]
        g = [r["region"] for r in rows]
        ts = [x["t"] for x in b]
        counts = {k: sum(k in worse(x["scores"], x["delta_analyze"]) for x in g) for k in SCORES}
        print(
            f"| {which} | {_median(b, 'delta_analyze')} | {_median(b, 'scores')} | "
            f"{min(ts):.2f}-{max(ts):.2f} | {_median(g, 'scores')} | "
            f"{' / '.join(str(counts[k]) for k in SCORES)} |"
        )
    print(f"wrote {args.out} ({out['elapsed_s']:.0f} s)")


if __name__ == "__main__":
    main()
