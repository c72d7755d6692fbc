"""Monte-Carlo check that the reported uncertainties hold, per measurement mode (issue 9, section 2).

Run from the repository root::

    .venv/bin/python bench/bench_coverage.py --draws 200 --out bench/coverage.json   # ~1-6 s a draw
    .venv/bin/python bench/bench_coverage.py --draws 20 --modes full,positions      # a quick look

Each draw is one simulated calibration: a robot with random errors (0.3 mm, 0.03 deg), 50 poses spread
over the workspace, measured with the stated noise (0.01 mm, 0.002 deg), identified with the default
nonlinear method. Per mode it records:

* **Coverage of the 95 % intervals** ``value +- 1.96 std`` of the parameters the calibration file reports
  as estimated (the nonlinear fit's free set). The truth of a base parameter that absorbs others is what
  the same estimator gives without noise: the same robot and poses measured without noise (and the exact
  registration), identified with the same free parameters and the other parameters held. Two references
  differ in the held values: ``same_held`` holds them where this calibration holds them (its first-order
  values: the covariance is conditional on them, so this checks the covariance as stated);
  ``noiseless_held`` holds them at their noiseless first-order values (so the noise of the held values
  counts: this checks the parameters against the robot's own combination of errors). The tracker-frame
  parameters are compared as transforms (their increments refer to different initial frames).
  ``z = (value - truth) / std``; coverage = fraction of ``|z| < 1.96`` over draws and parameters, with its
  binomial standard error and one from the spread over draws (which allows for the correlation of the
  parameters within a draw); ``mean_z2`` (1 when the std is right), the per-parameter variance of z, and
  the worst parameters.
* **Predicted against achieved TCP accuracy**: the targets are the nominal TCP at 100 evaluation poses;
  the calibration compensates them (exact method) and the true robot is driven with the result. Achieved:
  RMS of the TCP error norm; predicted: ``sqrt(trace(S_b C S_b^T))`` at the compensated joints from the
  file's covariance (geometry parameters only), plus, in ``tracker-registration``, the registration's own
  variance at the targets (``pkmcal.identification.registration``: its covariance goes into the record's
  ``registration`` as the CLI writes it, the point noise estimated from the 8 points' residuals), as
  ``pkmcal.identification.calibration.calibration_workspace_error`` does.
  ``ratio`` = pooled achieved RMS / pooled predicted RMS, and the spread of the per-draw ratios. A
  calibration that refuses to compensate in the base frame (``tracker-joint``) is counted and compensated
  with ``accept_frame_shift=True``.
* **Warnings** of the calibration on these clean data (codes and how many draws had any), and sigma0.
* **The cross-validation** (every ``--validate-every``-th draw, ``kfold:5``): pooled achieved RMS over
  predicted RMS of the held-out points.

Modes: ``full`` (TCP position and plate orientation), ``positions`` (TCP positions only), ``targets``
(three plate targets), ``tracker-registration`` (full pose in a tracker frame, registration from 8 base
points measured with 0.005 mm noise), ``tracker-joint`` (the tracker frame identified with the geometry).

BLAS threads are limited to one (set before NumPy is imported): on the shared 2-core machine the default
threading made an identification 30 times slower.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import inspect  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from collections import Counter  # noqa: E402
from dataclasses import dataclass, field, replace  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

from pkmcal import PkmcalError, Validation, identify, tcp_standard_deviation  # noqa: E402
from pkmcal.identification.calibration import (  # noqa: E402
    Calibration,
    random_errors,
    simulate_measurements,
    workspace_joints,
)
from pkmcal.identification.problem import RigidTransform, fit_rigid  # noqa: E402
from pkmcal.identification.registration import (  # noqa: E402
    registration_tcp_variance,
    rigid_fit_covariance,
)
from pkmcal.identification.result import RegistrationRecord  # noqa: E402
from pkmcal.io.calibration_file import calibration_info  # noqa: E402
from pkmcal.robots.rotary_delta import RotaryDeltaComplete  # noqa: E402
from pkmcal.robots.rotary_delta import complete as delta  # noqa: E402
from pkmcal.robots.rotary_delta.classical import DeltaGeometry  # noqa: E402
from pkmcal.rotations import rotation_matrix, rotation_vector  # noqa: E402

MODES = ("full", "positions", "targets", "tracker-registration", "tracker-joint")
TARGETS = (("T1", (60.0, 0.0, -20.0)), ("T2", (-30.0, 52.0, -20.0)), ("T3", (-30.0, -52.0, -60.0)))
GEOMETRY = DeltaGeometry(targets=TARGETS)
ERROR_MM, ERROR_DEG = 0.3, 0.03
NOISE_MM, NOISE_DEG = 0.01, 0.002
N_POSES, N_EVAL = 50, 100
REGISTRATION_POINTS, REGISTRATION_NOISE_MM = 8, 0.005
Z95 = 1.959963984540054
FRAME_ROT = ("frame_rx", "frame_ry", "frame_rz")
FRAME_TRA = ("frame_x", "frame_y", "frame_z")
NO_VAL = Validation("none")
#: The two references the estimates are compared with (see :func:`one_draw`).
REFERENCES = ("same_held", "noiseless_held")


@dataclass
class Draw:
    """What one simulated calibration gives."""

    z: dict[str, dict[str, float]] = field(default_factory=dict)
    achieved_ms: float = 0.0
    predicted_ms: float = 0.0
    sigma0: float = 0.0
    free_set: tuple[str, ...] = ()
    reference_differs: int = 0
    validation: tuple[float, float] | None = None
    frame_rotation_error_deg: list[float] | None = None
    frame_rotation_z_true: list[float] | None = None
    warnings: tuple[str, ...] = ()
    frame_rotation_z_true_all_free: list[float] | None = None
    refused_by_default: bool = False


def _tracker(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A random tracker pose: ``p_tracker = R p_base + t``."""
    R = rotation_matrix(rng.normal(size=3) * 0.6)
    t = rng.uniform(-1500.0, 1500.0, 3)
    return R, t


def _measure(
    mode: str, dk: np.ndarray, q: np.ndarray, noise: bool, rng: np.random.Generator, tracker: Any
) -> Any:
    nm, nd = (NOISE_MM, NOISE_DEG) if noise else (0.0, 0.0)
    kwargs: dict[str, Any] = {}
    if mode == "positions":
        kwargs["position_only"] = True
    if mode == "targets":
        kwargs["targets"] = ("T1", "T2", "T3")
    if mode.startswith("tracker"):
        kwargs["tracker_from_base"] = tracker
    return simulate_measurements(GEOMETRY, dk, q, nm, nd, rng, **kwargs)


def _frame_kwargs(mode: str, registration: RigidTransform | None) -> dict[str, Any]:
    if mode == "tracker-registration":
        return {"frame": "tracker", "registration": registration}
    if mode == "tracker-joint":
        return {"frame": "tracker"}
    return {}


def _values(cal: Calibration) -> dict[str, dict[str, Any]]:
    """Parameters of the calibration file by name (geometry and tracker frame)."""
    out = {p["name"]: p for p in calibration_info(cal)["parameters"]}
    fe = calibration_info(cal).get("frame_estimate")
    if fe:
        out |= {p["name"]: p for p in fe["parameters"]}
    return out


def _frame_transform(cal: Calibration) -> RigidTransform:
    fe = calibration_info(cal)["frame_estimate"]
    R = rotation_matrix(np.radians(np.asarray(fe["base_from_tracker_rotation_deg"])))
    return RigidTransform(R=R, t=np.asarray(fe["base_from_tracker_translation_mm"], dtype=float))


def _predicted_ms(cal: Calibration, q_c: np.ndarray, x: np.ndarray) -> float:
    """Mean over targets ``x`` of the predicted TCP error variance: the file's covariance (robot only) at
    the compensated joints ``q_c``, plus the registration's when the file has it."""
    lay = cal.layout
    cov = calibration_info(cal)["covariance"]
    names = list(cov["parameters"])
    matrix = np.asarray(cov["matrix"], dtype=float).reshape(len(names), len(names))
    keep = [k for k, s in enumerate(names) if s in lay.names]
    idx = tuple(lay.index(names[k]) for k in keep)
    scale = lay.display_scale()[list(idx)]
    C = matrix[np.ix_(keep, keep)] / np.outer(scale, scale)
    sd = tcp_standard_deviation(RotaryDeltaComplete.from_geometry(cal.geometry), q_c, cal.dk, idx, C)
    # The registration's own error, when the file records it (as calibration_workspace_error adds it).
    reg = registration_tcp_variance(calibration_info(cal).get("registration"), x)
    return float(np.mean(sd**2 + (0.0 if reg is None else reg)))


def _compensate(cal: Calibration, x: np.ndarray) -> tuple[np.ndarray, bool]:
    """Compensated joints, and whether the calibration refuses to compensate without being told it may."""
    if "accept_frame_shift" not in inspect.signature(cal.compensate).parameters:
        return cal.compensate(x), False
    try:
        return cal.compensate(x), False
    except PkmcalError as exc:
        if "--accept-frame-shift" not in str(exc):
            raise
        return cal.compensate(x, accept_frame_shift=True), True


def _z_scores(cal: Calibration, ref: Calibration, free: tuple[str, ...]) -> dict[str, float]:
    """``(value - reference) / std`` of every parameter free in both (frame parameters as transforms)."""
    est, truth = _values(cal), _values(ref)
    ref_free = set(calibration_info(ref)["nonlinear"]["free"])
    out = {}
    for name in free:
        if name in ref_free and not name.startswith("frame_"):
            out[name] = (est[name]["value"] - truth[name]["value"]) / est[name]["std"]
    if any(n.startswith("frame_") for n in free):
        T_est, T_ref = _frame_transform(cal), _frame_transform(ref)
        d_rot = np.degrees(rotation_vector(T_est.R @ T_ref.R.T))
        d_tra = T_est.t - T_ref.t
        for k, name in enumerate(FRAME_ROT):
            if name in free and name in ref_free:
                out[name] = float(d_rot[k]) / est[name]["std"]
        for k, name in enumerate(FRAME_TRA):
            if name in free and name in ref_free:
                out[name] = float(d_tra[k]) / est[name]["std"]
    return out


def one_draw(
    mode: str, rng: np.random.Generator, validate: bool, registration_noise_mm: float = REGISTRATION_NOISE_MM
) -> Draw:
    """Simulate, identify and check one calibration in ``mode``."""
    dk = random_errors(delta.COMPLETE_LAYOUT, ERROR_MM, ERROR_DEG, rng)
    q = workspace_joints(GEOMETRY, N_POSES, rng)
    q_eval = workspace_joints(GEOMETRY, N_EVAL, rng)
    tracker = _tracker(rng) if mode.startswith("tracker") else None
    registration = true_frame = None
    reg_info: RegistrationRecord | None = None
    if tracker is not None:
        R, t = tracker
        true_frame = RigidTransform(R=R.T, t=-R.T @ t)
        pts = rng.uniform(-300.0, 300.0, (REGISTRATION_POINTS, 3))
        measured = pts @ R.T + t + rng.normal(size=pts.shape) * registration_noise_mm
        registration, res = fit_rigid(pts, measured)
        # What the CLI records: the registration's covariance, its point noise estimated from the residuals.
        reg_info = RegistrationRecord(
            file="simulated",
            points=int(res.size),
            residual_rms_mm=float(np.sqrt(np.mean(res**2))),
            residual_max_mm=float(np.max(res)),
            residuals_mm=res,
            covariance=rigid_fit_covariance(pts, measured, registration, res),
        )
    noisy = _measure(mode, dk, q, True, rng, tracker)
    clean = _measure(mode, dk, q, False, rng, tracker)
    sig: dict[str, Any] = {"sigma_mm": NOISE_MM, "sigma_deg": NOISE_DEG}
    cal = identify(
        GEOMETRY,
        noisy,
        validation=Validation() if validate else NO_VAL,
        **sig,
        **_frame_kwargs(mode, registration),
    )
    if reg_info is not None and mode == "tracker-registration" and cal.record is not None:
        cal = replace(cal, record=replace(cal.record, registration=reg_info))
    # Two references, both without noise and with the exact registration, the same free set, and the
    # held parameters (a) at the values this calibration holds them at, (b) at their noiseless first-order
    # values (the same first-order base as this calibration).
    ref_frame = _frame_kwargs(mode, true_frame)
    free = tuple(calibration_info(cal)["nonlinear"]["free"])
    est = _values(cal)
    first = identify(
        GEOMETRY,
        clean,
        method="first-order",
        only=tuple(calibration_info(cal)["base"]),
        validation=NO_VAL,
        **sig,
        **ref_frame,
    )
    first_values = _values(first)
    noiseless_held = {n: first_values[n]["value"] for n in first_values if n not in free}
    same_held = noiseless_held | {
        n: est[n]["value"] for n in est if n not in free and not n.startswith("frame_")
    }
    out = Draw(
        sigma0=float(calibration_info(cal)["sigma0"]),
        free_set=free,
        warnings=tuple(w["code"] for w in calibration_info(cal).get("warnings", [])),
    )
    # Frame parameters are neither listed nor fixed: a joint frame estimate always frees them, and those the
    # selection holds stay at the reference's own first-order values.
    geometry_free = tuple(n for n in free if not n.startswith("frame_"))
    for key, held in (("same_held", same_held), ("noiseless_held", noiseless_held)):
        fix = {n: v for n, v in held.items() if not n.startswith("frame_")}
        ref = identify(GEOMETRY, clean, only=geometry_free, fix=fix, validation=NO_VAL, **sig, **ref_frame)
        out.reference_differs += len(set(free) ^ set(calibration_info(ref)["nonlinear"]["free"]))
        out.z[key] = _z_scores(cal, ref, free)
    if true_frame is not None and "frame_estimate" in calibration_info(cal) and "frame_rx" in free:
        d_true = np.degrees(rotation_vector(_frame_transform(cal).R @ true_frame.R.T))
        out.frame_rotation_error_deg = d_true.tolist()
        out.frame_rotation_z_true = [
            float(d_true[k] / est[n]["std"]) if n in free else float("nan") for k, n in enumerate(FRAME_ROT)
        ]
        crb = calibration_info(cal)["frame_estimate"].get("rotation_std_all_free_deg") or []
        if len(crb) == 3:
            out.frame_rotation_z_true_all_free = [float(d_true[k] / crb[k]) for k in range(3)]
    x = delta.forward_complete(q_eval, GEOMETRY).tcp
    q_c, out.refused_by_default = _compensate(cal, x)
    err = np.linalg.norm(delta.forward_complete(q_c, GEOMETRY, dk).tcp - x, axis=1)
    out.achieved_ms = float(np.mean(err**2))
    out.predicted_ms = _predicted_ms(cal, q_c, x)
    v = calibration_info(cal)["validation"]
    if validate and "achieved_rms_mm" in v:
        out.validation = (float(v["achieved_rms_mm"]), float(v["predicted_rms_mm"]))
    return out


def _coverage(zd: list[dict[str, float]]) -> dict[str, Any]:
    """Coverage of the 95 % intervals and z-score statistics from per-draw ``{name: z}``."""
    zs = [np.array(list(z.values())) for z in zd]
    allz = np.concatenate(zs)
    p = float(np.mean(np.abs(allz) < Z95))
    per_draw = np.array([np.mean(np.abs(z) < Z95) for z in zs if z.size])
    by_name: dict[str, list[float]] = {}
    for z in zd:
        for n, v in z.items():
            by_name.setdefault(n, []).append(v)
    enough = {n: np.array(v) for n, v in by_name.items() if len(v) >= 5}
    worst = sorted(enough.items(), key=lambda kv: -float(np.mean(kv[1] ** 2)))[:6]
    out: dict[str, Any] = {
        "value": p,
        "binomial_se": float(np.sqrt(p * (1 - p) / allz.size)),
        "se_over_draws": float(np.std(per_draw, ddof=1) / np.sqrt(per_draw.size))
        if per_draw.size > 1
        else None,
        "intervals": int(allz.size),
        "parameters_per_draw": float(np.mean([z.size for z in zs])),
        "mean_z2": float(np.mean(allz**2)),
        "mean_z_variance": float(np.mean([np.var(v, ddof=1) for v in enough.values()])) if enough else None,
        "worst_parameters": {
            n: {"mean_z2": float(np.mean(v**2)), "mean_z": float(np.mean(v)), "n": int(v.size)}
            for n, v in worst
        },
        "meets_93_97": bool(0.93 <= p <= 0.97),
    }
    fz = np.array([z[n] for z in zd for n in FRAME_ROT if n in z])
    if fz.size:
        out["frame_rotations"] = {"value": float(np.mean(np.abs(fz) < Z95)), "mean_z2": float(np.mean(fz**2))}
    return out


def summarise(draws: list[Draw], failures: Counter[str], seconds: float) -> dict[str, Any]:
    """Per-mode figures (see the module docstring)."""
    res: dict[str, Any] = {"draws": len(draws), "failed_draws": sum(failures.values())}
    if failures:
        res["failures"] = dict(failures.most_common(5))
    res["seconds_per_draw"] = seconds / max(1, len(draws) + sum(failures.values()))
    if not draws:
        return res
    res["coverage"] = {key: _coverage([d.z[key] for d in draws]) for key in REFERENCES}
    A = np.array([d.achieved_ms for d in draws])
    P = np.array([d.predicted_ms for d in draws])
    ratio = float(np.sqrt(A.mean() / P.mean()))
    per = np.sqrt(A / P)
    res["tcp"] = {
        "draws_refused_without_accept_frame_shift": int(sum(d.refused_by_default for d in draws)),
        "achieved_rms_mm": float(np.sqrt(A.mean())),
        "predicted_rms_mm": float(np.sqrt(P.mean())),
        "ratio": ratio,
        "ratio_se": float(0.5 * ratio * np.std(A, ddof=1) / A.mean() / np.sqrt(A.size))
        if A.size > 1
        else None,
        "per_draw_ratio": {
            "median": float(np.median(per)),
            "p05": float(np.percentile(per, 5)),
            "p95": float(np.percentile(per, 95)),
        },
    }
    vals = [d.validation for d in draws if d.validation is not None]
    if vals:
        va = np.array([v[0] for v in vals])
        vp = np.array([v[1] for v in vals])
        vr = va / vp
        res["validation"] = {
            "draws": len(vals),
            "achieved_rms_mm": float(np.sqrt(np.mean(va**2))),
            "predicted_rms_mm": float(np.sqrt(np.mean(vp**2))),
            "ratio": float(np.sqrt(np.mean(va**2) / np.mean(vp**2))),
            "per_draw_ratio": {
                "median": float(np.median(vr)),
                "min": float(vr.min()),
                "max": float(vr.max()),
            },
        }
    s0 = np.array([d.sigma0 for d in draws])
    res["sigma0"] = {"mean_square": float(np.mean(s0**2)), "min": float(s0.min()), "max": float(s0.max())}
    sets = Counter(d.free_set for d in draws)
    res["free_sets"] = {
        "distinct": len(sets),
        "most_common_size": len(sets.most_common(1)[0][0]),
        "draws_with_reference_free_set_differing": int(sum(1 for d in draws if d.reference_differs)),
    }
    codes = Counter(c for d in draws for c in d.warnings)
    res["warnings"] = {
        "draws_with_any": sum(1 for d in draws if d.warnings),
        "codes": dict(codes.most_common()),
    }
    frame_err = [d.frame_rotation_error_deg for d in draws if d.frame_rotation_error_deg is not None]
    if frame_err:
        fe = np.abs(np.array(frame_err))
        zt = np.abs(np.array([d.frame_rotation_z_true for d in draws if d.frame_rotation_z_true is not None]))
        res["frame_rotation_vs_true"] = {
            "error_deg_rms": float(np.sqrt(np.mean(fe**2))),
            "error_deg_max": float(fe.max()),
            "abs_z_median": float(np.nanmedian(zt)),
        }
        za = [d.frame_rotation_z_true_all_free for d in draws if d.frame_rotation_z_true_all_free is not None]
        if za:
            # Against the std the file gives with every identifiable parameter free.
            zaa = np.array(za)
            res["frame_rotation_vs_true"]["all_free_std"] = {
                "coverage": float(np.mean(np.abs(zaa) < Z95)),
                "mean_z2": float(np.mean(zaa**2)),
            }
    res["meets"] = {
        "tcp_within_10pct": bool(abs(ratio - 1) <= 0.10),
        "validation_within_10pct": bool(abs(res["validation"]["ratio"] - 1) <= 0.10) if vals else None,
    }
    return res


def run_mode(
    mode: str,
    draws: int,
    seed: int,
    validate_every: int,
    progress: bool = True,
    registration_noise_mm: float = REGISTRATION_NOISE_MM,
) -> dict[str, Any]:
    """Run ``draws`` calibrations of ``mode`` (seeded) and summarise them."""
    rng = np.random.default_rng([seed, MODES.index(mode)])
    out: list[Draw] = []
    failures: Counter[str] = Counter()
    t0 = time.perf_counter()
    for k in range(draws):
        validate = validate_every > 0 and k % validate_every == 0
        try:
            out.append(one_draw(mode, rng, validate, registration_noise_mm))
        except PkmcalError as exc:
            failures[str(exc)[:160]] += 1
        if progress and (k + 1) % 20 == 0:
            print(f"  {mode}: {k + 1}/{draws} ({time.perf_counter() - t0:.0f} s)", flush=True)
    return summarise(out, failures, time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> dict[str, Any]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--draws", type=int, default=300, help="calibrations per mode (default 300)")
    parser.add_argument("--modes", default=",".join(MODES), help=f"comma list of {', '.join(MODES)}")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--validate-every", type=int, default=5, help="cross-validate every N-th draw (0: never; default 5)"
    )
    parser.add_argument(
        "--registration-noise-mm",
        type=float,
        default=REGISTRATION_NOISE_MM,
        help=f"noise of the registration points (default {REGISTRATION_NOISE_MM})",
    )
    parser.add_argument("--out", type=Path, default=Path("bench/coverage.json"))
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    unknown = [m for m in modes if m not in MODES]
    if unknown or args.draws < 1:
        parser.error(
            f"--modes must be a comma list of {', '.join(MODES)} and --draws >= 1 (got {args.modes})"
        )
    results = {}
    for mode in modes:
        r = run_mode(
            mode,
            args.draws,
            args.seed,
            args.validate_every,
            progress=not args.quiet,
            registration_noise_mm=args.registration_noise_mm,
        )
        results[mode] = r
        if not args.quiet and "coverage" in r:
            c, d, t = r["coverage"]["same_held"], r["coverage"]["noiseless_held"], r["tcp"]
            v = r.get("validation", {}).get("ratio")
            print(
                f"{mode}: coverage {c['value']:.3f} +- {c['binomial_se']:.3f} (mean z^2 {c['mean_z2']:.2f}), "
                f"with noiseless held values {d['value']:.3f} (mean z^2 {d['mean_z2']:.2f}), "
                f"TCP achieved/predicted {t['ratio']:.3f}, validation {v if v is None else round(v, 3)}, "
                f"{r['failed_draws']} failed",
                flush=True,
            )
    result = {
        "machine": {"platform": platform.platform(), "python": platform.python_version()},
        "setup": {
            "draws": args.draws,
            "seed": args.seed,
            "validate_every": args.validate_every,
            "poses": N_POSES,
            "evaluation_poses": N_EVAL,
            "errors": {"mm": ERROR_MM, "deg": ERROR_DEG},
            "noise": {"mm": NOISE_MM, "deg": NOISE_DEG},
            "registration": {"points": REGISTRATION_POINTS, "noise_mm": args.registration_noise_mm},
        },
        "modes": results,
    }
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    if not args.quiet:
        print(f"wrote {args.out}")
    return result


if __name__ == "__main__":
    main()
