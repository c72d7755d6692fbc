"""Identifying a Delta from real measurements: targets, tracker frame, priors, outliers, validation.

Builds a :class:`pkmcal.delta_problem.DeltaProblem`, solves it first order and (by default) nonlinearly,
detects bad poses from the standardised residuals, cross-validates on poses not used for the fit, and
returns a :class:`pkmcal.delta_calibration.Calibration` whose ``info`` is the calibration file.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any, Literal

import numpy as np
import scipy.stats

from pkmcal import delta
from pkmcal.delta_calibration import (
    DEFAULT_SIGMA_DEG,
    DEFAULT_SIGMA_MM,
    METHODS,
    MODELS,
    Calibration,
    Method,
    Model,
)
from pkmcal.delta_problem import DeltaProblem, Prior, RigidTransform, fit_rigid
from pkmcal.delta_simplified import DeltaGeometry
from pkmcal.errors import PkmcalError
from pkmcal.identification import LINEAR_RANK_TOL, LinearIdentification, identify_linear
from pkmcal.measurements import Measurements
from pkmcal.nonlinear import NonlinearIdentification, identify_nonlinear
from pkmcal.params import FloatArray, ParameterLayout
from pkmcal.rotations import rotation_vector

Frame = Literal["base", "tracker"]
Outliers = Literal["flag", "drop", "robust"]
OUTLIER_MODES: tuple[Outliers, ...] = ("flag", "drop", "robust")

#: A pose is flagged when the RMS of its standardised residuals exceeds this many times the typical one.
DEFAULT_OUTLIER_THRESHOLD = 5.0
#: At most this fraction of the poses is flagged as outliers.
MAX_OUTLIER_FRACTION = 0.25


@dataclass(frozen=True)
class Validation:
    """How to validate on poses not used for identification: ``("kfold", k)`` or ``("holdout", fraction)``."""

    kind: Literal["kfold", "holdout", "none"] = "kfold"
    value: float = 5

    @classmethod
    def parse(cls, text: str) -> Validation:
        """``"kfold:5"``, ``"holdout:0.2"`` or ``"none"``."""
        t = text.strip().lower()
        if t == "none":
            return cls("none", 0)
        kind, _, val = t.partition(":")
        try:
            v = float(val)
        except ValueError:
            v = float("nan")
        if kind == "kfold" and v == int(v) and v >= 2:
            return cls("kfold", int(v))
        if kind == "holdout" and 0 < v < 1:
            return cls("holdout", v)
        raise PkmcalError(f"validation must be kfold:K (K >= 2), holdout:F (0 < F < 1) or none, got {text!r}")


def identify(
    geometry: DeltaGeometry,
    measurements: Measurements,
    *,
    model: Model = "complete",
    method: Method = "nonlinear",
    sigma_mm: float = DEFAULT_SIGMA_MM,
    sigma_deg: float = DEFAULT_SIGMA_DEG,
    frame: Frame = "base",
    registration: RigidTransform | None = None,
    fix: Mapping[str, float] | None = None,
    priors: Mapping[str, tuple[float, float]] | None = None,
    only: Sequence[str] | None = None,
    outliers: Outliers = "flag",
    outlier_threshold: float = DEFAULT_OUTLIER_THRESHOLD,
    validation: Validation | None = None,
    max_evaluations: int | None = None,
) -> Calibration:
    """Identify the errors of a Delta from measurements.

    Parameters
    ----------
    geometry : DeltaGeometry
        Nominal geometry, the tool that was measured and the plate targets.
    measurements : Measurements
        TCP positions (with plate orientations or without), or named target positions.
    model : {"complete", "simplified"}
        The 51 complete errors (eq. 20) or the classical 33-error virtual-rod model (positions only).
    method : {"nonlinear", "first-order"}
        The paper's one linear step (eq. 26), or that step followed by the exact model fitted by iterated
        least squares (default).
    sigma_mm, sigma_deg : float
        Measurement noise (standard deviations): the weights, and the scale of the standard deviations.
    frame : {"base", "tracker"}
        Frame of the measured positions and orientations. ``"tracker"``: the base-from-tracker transform is
        ``registration`` when given (then held), else estimated jointly with the geometry from an initial
        rigid fit of the measured points to the nominal model.
    registration : RigidTransform, optional
        Base-from-tracker transform from registration points (:func:`pkmcal.delta_problem.fit_rigid`).
    fix : mapping, optional
        ``{name: value}`` (display units: mm, deg): parameters held at a known value.
    priors : mapping, optional
        ``{name: (value, std)}`` (display units): pseudo-measurements of parameters.
    only : sequence of str, optional
        Identify only these parameters (the others held at 0, or at their ``fix`` value).
    outliers : {"flag", "drop", "robust"}
        What to do with poses whose standardised residuals exceed ``outlier_threshold``: list them and keep
        them (default), refit without them, or fit with a robust (Huber) loss.
    validation : Validation, optional
        Cross-validation on poses not used for the fit (``kfold:5`` by default; ``none`` to skip).
    max_evaluations : int, optional
        Residual evaluations allowed to each nonlinear run.

    Returns
    -------
    Calibration
    """
    if model not in MODELS:
        raise PkmcalError(f"model must be one of {', '.join(MODELS)}, got {model!r}")
    if method not in METHODS:
        raise PkmcalError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    if outliers not in OUTLIER_MODES:
        raise PkmcalError(f"outliers must be one of {', '.join(OUTLIER_MODES)}, got {outliers!r}")
    if outliers == "robust" and method != "nonlinear":
        raise PkmcalError("outliers = robust needs the nonlinear method (a robust loss is iterative)")
    if sigma_mm <= 0 or sigma_deg <= 0:
        raise PkmcalError(f"sigma must be > 0, got {sigma_mm} mm and {sigma_deg} deg")
    if frame not in ("base", "tracker"):
        raise PkmcalError(f"frame must be base or tracker, got {frame!r}")
    if outlier_threshold <= 0:
        raise PkmcalError(f"outlier threshold must be > 0, got {outlier_threshold}")
    val = validation or Validation()
    m = measurements
    if m.has_targets:
        assert m.target_pose is not None
        known = {n for n, _ in geometry.targets}
        for k, name in enumerate(m.target_names):
            if name not in known:
                listed = ", ".join(sorted(known)) or "none"
                raise PkmcalError(
                    f"{m.source}: target {name!r} (pose {m.labels[m.target_pose[k]]}) is not defined in the "
                    f"robot file's [targets] ({listed})"
                )
    spec = _Spec(
        geometry=geometry,
        model=model,
        method=method,
        sigma_mm=sigma_mm,
        sigma_rad=float(np.radians(sigma_deg)),
        frame=frame,
        registration=registration,
        fix=dict(fix or {}),
        priors=dict(priors or {}),
        only=None if only is None else tuple(only),
        max_evaluations=max_evaluations,
    )
    try:
        flagged, stats = _detect_outliers(spec, m, outlier_threshold)
        keep = np.array([k for k in range(m.n_poses) if k not in flagged], dtype=int)
        used = m.subset(keep) if outliers == "drop" and flagged else m
        fit = _solve(spec, used, loss="huber" if outliers == "robust" else "linear")
    except PkmcalError as exc:
        raise PkmcalError(f"{m.source}: {exc}") from exc
    if outliers == "robust":
        # Report what the robust fit leaves far out.
        z = _pose_statistics(fit.problem, fit.final.residuals_after)
        flagged = _flag(z, outlier_threshold, _rows_per_pose(fit.problem))
        stats = z
    info = _info(spec, m, fit, geometry, sigma_mm, sigma_deg)
    rpp = _rows_per_pose(fit.problem)
    info["outliers"] = {
        "mode": outliers,
        "threshold": outlier_threshold,
        "limit_sigma": outlier_threshold * _typical(np.delete(stats, sorted(flagged)), rpp),
        "poses": [
            {
                "pose": m.labels[k],
                "residual_sigma": float(stats[k]),
                "reason": f"RMS standardised residual {stats[k]:.3g} > {outlier_threshold:g} x typical",
            }
            for k in sorted(flagged, key=lambda k: -stats[k])
        ],
        "used_in_fit": outliers != "drop" or not flagged,
    }
    clean = m.subset(np.array([k for k in range(m.n_poses) if k not in flagged], dtype=int))
    info["validation"] = _validate(spec, clean, val, "huber" if outliers == "robust" else "linear", fit)
    info["validation"]["poses_used"] = "all poses not flagged as outliers"
    dk = fit.theta[: fit.problem.model_layout.size]
    return Calibration(model=model, geometry=geometry, dk=dk, identification=fit.final, info=info)


@dataclass(frozen=True)
class _Spec:
    geometry: DeltaGeometry
    model: Model
    method: Method
    sigma_mm: float
    sigma_rad: float
    frame: Frame
    registration: RigidTransform | None
    fix: dict[str, float]
    priors: dict[str, tuple[float, float]]
    only: tuple[str, ...] | None
    max_evaluations: int | None


@dataclass(frozen=True)
class _Fit:
    problem: DeltaProblem
    allowed: tuple[int, ...]
    start: FloatArray
    linear: LinearIdentification
    final: LinearIdentification
    theta: FloatArray
    frame0: RigidTransform | None

    def theta_for(self, other: DeltaProblem) -> FloatArray:
        """This fit's parameters for another problem on the same robot (another subset of poses)."""
        if other.layout.size != self.theta.size:
            raise PkmcalError("cannot transfer the parameters between problems of different layouts")
        if other.frame is not None and self.frame0 is not None and other.estimate_frame:
            # Express the frame increments about the other problem's initial frame.
            T = self.frame0.perturbed(self.theta[-6:])
            th = self.theta.copy()
            th[-6:] = np.concatenate([rotation_vector(T.R @ other.frame.R.T), T.t - other.frame.t])
            return th
        return self.theta


def _problem(spec: _Spec, m: Measurements) -> tuple[DeltaProblem, tuple[int, ...], FloatArray]:
    """The problem, the free columns and the starting vector (fixed values in place)."""
    use_orientation = spec.model == "complete" and m.rotvec is not None and not m.has_targets
    frame0: RigidTransform | None = None
    estimate = False
    if spec.frame == "tracker":
        if spec.registration is not None:
            frame0 = spec.registration
        else:
            frame0 = _initial_frame(spec.geometry, m)
            estimate = True
    base = DeltaProblem(
        geometry=spec.geometry,
        measurements=m,
        model=spec.model,
        use_orientation=use_orientation,
        frame=frame0,
        estimate_frame=estimate,
        sigma_mm=spec.sigma_mm,
        sigma_rad=spec.sigma_rad,
    )
    lay = base.layout
    scale = lay.display_scale()
    start = np.zeros(lay.size)
    fixed: set[int] = set()
    for name, value in spec.fix.items():
        j = lay.index(name)
        start[j] = value / scale[j]
        fixed.add(j)
    priors: dict[int, Prior] = {}
    for name, (value, std) in spec.priors.items():
        j = lay.index(name)
        if j in fixed:
            raise PkmcalError(f"parameter {name!r} is both fixed and given a prior")
        if not std > 0:
            raise PkmcalError(f"prior of {name!r} needs a positive std, got {std}")
        priors[j] = Prior(value=value / scale[j], std=std / scale[j])
    if spec.only is not None:
        chosen = {lay.index(n) for n in spec.only}
        if estimate:
            chosen |= {lay.index(n) for n in lay.names[base.model_layout.size :]}
        allowed = tuple(j for j in range(lay.size) if j in chosen and j not in fixed)
    else:
        allowed = tuple(j for j in range(lay.size) if j not in fixed)
    if not allowed:
        raise PkmcalError("no parameter is left to identify (all fixed or outside --only)")
    return replace(base, priors=priors), allowed, start


def _initial_frame(geometry: DeltaGeometry, m: Measurements) -> RigidTransform:
    """Rigid fit of the measured points (tracker frame) to the nominal model's points (base frame)."""
    probe = DeltaProblem(geometry, m, "complete", False, None, False, 1.0, 1.0)
    pose, tools, measured, _ = probe.point_rows()
    sol = delta.forward_complete(m.q, replace(geometry, tcp=(0.0, 0.0, 0.0)))
    nominal = sol.tcp[pose] + np.einsum("pij,pj->pi", sol.R[pose], tools)
    T, _ = fit_rigid(nominal, measured)
    return T


def _sub_layout(lay: ParameterLayout, allowed: tuple[int, ...]) -> ParameterLayout:
    return ParameterLayout(
        names=tuple(lay.names[j] for j in allowed), units=tuple(lay.units[j] for j in allowed)
    )


def _solve(spec: _Spec, m: Measurements, loss: str = "linear", warm: _Fit | None = None) -> _Fit:
    """First-order identification, then (nonlinear method) the exact fit.

    With ``warm`` (a fit of the same robot on more poses), the nonlinear fit starts from its solution; the
    first-order step still provides the identifiability record.
    """
    problem, allowed, start = _problem(spec, m)
    idx = list(allowed)
    sub = _sub_layout(problem.layout, allowed)
    sig, units, _ = problem.rows()

    def embed(p: FloatArray) -> FloatArray:
        th = start.copy()
        th[idx] = p
        return th

    def residual(p: FloatArray) -> FloatArray:
        return problem.residual(embed(p))

    def jacobian(p: FloatArray) -> FloatArray:
        return problem.jacobian(embed(p))[:, idx]

    zero = np.zeros(len(idx))
    linear = identify_linear(jacobian(zero), residual(zero), sub, sig, units)
    final: LinearIdentification = linear
    p = linear.full_vector()
    try:
        residual(p)
    except PkmcalError as exc:
        raise PkmcalError(
            f"the first-order solution is not a robot that can reach the measured poses ({exc}); the data do "
            "not fit this robot: check the units (degrees, mm), the frame and the robot file"
        ) from exc
    if warm is not None and spec.method == "nonlinear":
        p = warm.theta_for(problem)[idx]
    if spec.method == "nonlinear":
        final = identify_nonlinear(
            residual, jacobian, sub, sig, units, p, max_evaluations=spec.max_evaluations, loss=loss
        )
        p = final.full_vector()
    return _Fit(problem, allowed, start, linear, final, embed(p), problem.frame)


def _pose_statistics(problem: DeltaProblem, residuals: FloatArray) -> FloatArray:
    """RMS standardised residual of each pose (over its point and orientation rows), shape (N,)."""
    sig, _, owner = problem.rows()
    z = residuals / sig
    n = problem.measurements.n_poses
    sums = np.bincount(owner[owner >= 0], weights=z[owner >= 0] ** 2, minlength=n)
    counts = np.bincount(owner[owner >= 0], minlength=n)
    return np.sqrt(sums / np.maximum(counts, 1))


def _rows_per_pose(problem: DeltaProblem) -> int:
    """Typical number of measurement rows per pose (3 per point, 3 for an orientation)."""
    _, _, owner = problem.rows()
    counts = np.bincount(owner[owner >= 0])
    return int(np.median(counts[counts > 0]))


def _typical(stat: FloatArray, rows_per_pose: int) -> float:
    """The median pose statistic relative to what pure noise gives for an RMS over ``rows_per_pose``
    standardised residuals (``sqrt(median(chi2_k) / k)``), at least 1."""
    k = max(1, rows_per_pose)
    return max(1.0, float(np.median(stat)) / float(np.sqrt(scipy.stats.chi2.median(k) / k)))


def _flag(stat: FloatArray, threshold: float, rows_per_pose: int = 3) -> set[int]:
    """Poses whose statistic exceeds ``threshold`` times the typical one (:func:`_typical`)."""
    limit = threshold * _typical(stat, rows_per_pose)
    return {int(k) for k in np.nonzero(stat > limit)[0]}


def _detect_outliers(spec: _Spec, m: Measurements, threshold: float) -> tuple[set[int], FloatArray]:
    """Forward search with the first-order fit: drop the worst pose while it is far out, then recheck.

    Returns the flagged poses and every pose's statistic from the fit without the flagged ones.
    """
    first = replace(spec, method="first-order")
    flagged: set[int] = set()
    limit = int(MAX_OUTLIER_FRACTION * m.n_poses)
    while True:
        keep = np.array([k for k in range(m.n_poses) if k not in flagged], dtype=int)
        fit = _solve(first, m.subset(keep))
        full_problem, _, _ = _problem(spec, m)
        stat = _pose_statistics(full_problem, full_problem.residual(fit.theta_for(full_problem)))
        candidates = _flag(stat[keep], threshold, _rows_per_pose(full_problem))
        if not candidates or len(flagged) >= limit:
            return flagged, stat
        worst = int(keep[max(candidates, key=lambda c: stat[keep][c])])
        flagged.add(worst)


def _validate(spec: _Spec, m: Measurements, val: Validation, loss: str, whole: _Fit) -> dict[str, Any]:
    """Cross-validation: identify without some poses, predict their measured points, compare.

    Each training fold is fitted from scratch to first order and, for the nonlinear method, from the
    solution on all poses (``whole``) to the exact optimum of the fold's own data.
    """
    if val.kind == "none":
        return {"kind": "none"}
    n = m.n_poses
    order = np.random.default_rng(0).permutation(n)
    if val.kind == "kfold":
        folds = [order[f :: int(val.value)] for f in range(int(val.value))]
    else:
        folds = [order[: max(1, round(val.value * n))]]
    if any(f.size == 0 for f in folds) or any(f.size == n for f in folds):
        return {"kind": val.kind, "value": val.value, "skipped": f"too few poses ({n}) for this validation"}
    achieved: list[FloatArray] = []
    model_var: list[FloatArray] = []
    for test in folds:
        train = np.setdiff1d(np.arange(n), test)
        try:
            fit = _solve(spec, m.subset(train), loss=loss, warm=whole)
        except PkmcalError as exc:
            return {
                "kind": val.kind,
                "value": val.value,
                "skipped": f"a training fold could not be identified: {exc}",
            }
        tp, _, _ = _problem(spec, m.subset(test))
        theta = fit.theta_for(tp)
        pose, _, _, _ = tp.point_rows()
        npts = pose.size
        achieved.append(np.linalg.norm(tp.residual(theta)[: 3 * npts].reshape(npts, 3), axis=1))
        base, cov = fit.final.floor_parameters()
        J = tp.jacobian(theta)[: 3 * npts][:, list(fit.allowed)][:, list(base)].reshape(npts, 3, -1)
        model_var.append(np.maximum(np.einsum("pij,jk,pik->p", J, cov, J), 0.0))
    res_all = np.concatenate(achieved)
    floor = np.sqrt(np.concatenate(model_var))
    pred = np.sqrt(3 * spec.sigma_mm**2 + floor**2)
    return {
        "kind": val.kind,
        "value": val.value,
        "folds": len(folds),
        "points": int(res_all.size),
        "achieved_rms_mm": float(np.sqrt(np.mean(res_all**2))),
        "achieved_max_mm": float(np.max(res_all)),
        "predicted_rms_mm": float(np.sqrt(np.mean(pred**2))),
        "floor_rms_mm": float(np.sqrt(np.mean(floor**2))),
        "ratio": float(np.sqrt(np.mean(res_all**2)) / np.sqrt(np.mean(pred**2))),
        "note": "achieved: distance between each held-out measured point and the identified model's "
        "prediction; predicted: sqrt(3 sigma^2 + floor^2) (measurement noise plus model uncertainty)",
    }


def _residual_block(stats_rms: dict[str, float], stats_max: dict[str, float]) -> dict[str, float]:
    out = {"position_rms_mm": stats_rms["mm"], "position_max_mm": stats_max["mm"]}
    if "rad" in stats_rms:
        out["orientation_rms_deg"] = float(np.degrees(stats_rms["rad"]))
        out["orientation_max_deg"] = float(np.degrees(stats_max["rad"]))
    return out


def _info(
    spec: _Spec, m: Measurements, fit: _Fit, geometry: DeltaGeometry, sigma_mm: float, sigma_deg: float
) -> dict[str, Any]:
    """The calibration file (see ``docs/formats.md``)."""
    from pkmcal.robotfile import robot_to_dict

    problem = fit.problem
    lay = problem.layout
    scale = lay.display_scale()
    allowed = fit.allowed
    lin_iden = fit.linear.identifiability
    final = fit.final
    est_sub = final.identifiability.base
    estimated = {allowed[k] for k in est_sub}
    base_full = {allowed[k] for k in lin_iden.base}
    absorbed = {n: list(c) for n, c in lin_iden.absorbed.items()}
    fixed = {lay.index(n) for n in spec.fix}
    params = []
    for i, name in enumerate(lay.names):
        std = None
        if i in estimated:
            k = est_sub.index(allowed.index(i))
            std = float(final.base_std[k] * scale[i])
        entry: dict[str, Any] = {
            "name": name,
            "value": float(fit.theta[i] * scale[i]),
            "std": std,
            "unit": lay.display_units[i],
            "identifiable": i in base_full,
            "estimated": i in estimated,
        }
        if i in fixed:
            entry["fixed"] = True
        elif i not in base_full:
            entry["absorbed_into"] = absorbed.get(name, [])
        params.append(entry)
    before, after = final.stats_before(), final.stats_after()
    est_list = [allowed[k] for k in est_sub]
    est_scale = scale[est_list]
    n_model = problem.model_layout.size
    out: dict[str, Any] = {
        "model": spec.model,
        "method": spec.method,
        "position_only": not problem.use_orientation,
        "measured": "targets" if m.has_targets else "tcp",
        "frame": spec.frame,
        "n_poses": m.n_poses,
        "n_equations": int(final.residuals_before.size),
        # Geometry parameters only: the frame parameters' separability is reported in frame_estimate.
        "rank": sum(1 for j in base_full if j < n_model),
        "n_parameters": n_model,
        "parameters": [p for p in params if lay.names.index(p["name"]) < n_model],
        "base": [lay.names[allowed[k]] for k in lin_iden.base if allowed[k] < n_model],
        "unidentifiable": [lay.names[j] for j in range(n_model) if j not in base_full and j not in fixed],
        "no_effect": list(lin_iden.no_effect),
        "poorly_determined": list(lin_iden.poorly_determined),
        "combinations": lin_iden.combinations,
        "condition_number": lin_iden.condition_number,
        "observability_index": _observability(fit.linear),
    }
    if isinstance(final, NonlinearIdentification):
        out["nonlinear"] = {
            "n_free": len(est_sub),
            "free": [lay.names[j] for j in est_list],
            "held": [lay.names[j] for j in allowed if j not in estimated],
            "numerical_rank_at_solution": len(final.crb_base),
            "convergence": None if final.convergence is None else final.convergence.as_dict(),
        }
    if problem.frame is not None:
        T = problem.frame.perturbed(fit.theta[n_model:] if problem.estimate_frame else np.zeros(6))
        frame_names = lay.names[n_model:]
        inseparable = _inseparable_frame(fit) if problem.estimate_frame else []
        out["frame_estimate"] = {
            "source": "registration" if spec.registration is not None else "joint",
            "separable": [n for n in frame_names if n not in inseparable],
            "not_separable": inseparable,
            "warning": (
                f"{', '.join(inseparable)} cannot be separated from the geometry with these data: "
                "the identified geometry absorbs them, so the base frame it defines is shifted from "
                "the robot's by that part; give a registration file (--registration) to compensate "
                "targets given in the base frame"
            )
            if inseparable
            else None,
            "base_from_tracker_rotation_deg": np.degrees(rotation_vector(T.R)).tolist(),
            "base_from_tracker_translation_mm": T.t.tolist(),
            "parameters": [p for p in params if lay.names.index(p["name"]) >= n_model],
        }
    out |= {
        "fixed": {n: v for n, v in spec.fix.items()},
        "priors": {n: {"value": v, "std": s} for n, (v, s) in spec.priors.items()},
        "only": None if spec.only is None else list(spec.only),
        "sigma": {"mm": sigma_mm, "deg": sigma_deg},
        "sigma0": final.sigma0,
        "residuals": {
            "before": _residual_block(before.rms, before.max_abs),
            "after": _residual_block(after.rms, after.max_abs),
        },
        "pose_residuals": {
            "labels": list(problem.measurements.labels),
            "before_sigma": _pose_statistics(problem, final.residuals_before).tolist(),
            "after_sigma": _pose_statistics(problem, final.residuals_after).tolist(),
        },
        "covariance": {
            "parameters": [lay.names[j] for j in est_list],
            "units": [lay.display_units[j] for j in est_list],
            "matrix": (final.covariance * np.outer(est_scale, est_scale)).tolist(),
        },
        "robot": robot_to_dict(geometry),
        "measurements": m.source,
    }
    return out


def _inseparable_frame(fit: _Fit) -> list[str]:
    """Frame parameters whose column lies (within the rank tolerance) in the span of the geometry columns."""
    problem = fit.problem
    n_model = problem.model_layout.size
    sig, _, _ = problem.rows()
    J = problem.jacobian(fit.start) / sig[:, None]
    geo = [j for j in fit.allowed if j < n_model]
    G = J[:, geo]
    out = []
    for j in range(n_model, problem.layout.size):
        col = J[:, j]
        c, *_ = np.linalg.lstsq(G, col, rcond=None)
        if np.linalg.norm(col - G @ c) <= LINEAR_RANK_TOL * np.linalg.norm(col):
            out.append(problem.layout.names[j])
    return out


def _observability(res: LinearIdentification) -> float:
    """Observability index O1 (Borm and Menq): geometric mean of the singular values of the scaled base
    matrix over the square root of the number of equations."""
    sv = res.identifiability.singular_values
    if sv.size == 0:
        return 0.0
    return float(np.exp(np.mean(np.log(sv))) / np.sqrt(res.residuals_before.size))
