"""The calibration record of one identification, built part by part (its types are in
:mod:`pkmcal.identification.result`): one status per parameter, the estimates, the frame, the residuals.

Pure computation.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from pkmcal.data import Measurements
from pkmcal.identification.linear import (
    DEFAULT_MAX_STD,
    LINEAR_RANK_TOL,
    LinearIdentification,
    pivot_order,
    triangular_factor,
)
from pkmcal.identification.nonlinear import NonlinearIdentification
from pkmcal.identification.outliers import pose_statistics
from pkmcal.identification.problem import (
    DISTANCE_UNIT,
    FRAME_LAYOUT,
    HEIGHT_UNIT,
    Problem,
    RigidTransform,
)
from pkmcal.identification.result import (
    BED_SURFACE,
    STATUSES,
    BedEstimate,
    CalibrationRecord,
    CovarianceEstimate,
    FitOptions,
    FrameEstimate,
    IdentifiabilitySummary,
    MeasurementSummary,
    NonlinearFit,
    OutlierCheck,
    ParameterEstimate,
    ParameterPrior,
    PoseResiduals,
    Provenance,
    Residuals,
    ResidualStatistics,
    StatedNoise,
    Status,
    ValidationResult,
)
from pkmcal.identification.stages import Fit, Spec, nominal_problem
from pkmcal.params import FloatArray, ParameterLayout
from pkmcal.robots.base import Robot
from pkmcal.rotations import rotation_vector


def _residual_block(stats_rms: Mapping[str, float], stats_max: Mapping[str, float]) -> ResidualStatistics:
    """Residual statistics of one side of the fit (position in mm, orientation in deg when measured,
    heights and distances in mm when measured)."""
    out = ResidualStatistics(position_rms_mm=stats_rms.get("mm"), position_max_mm=stats_max.get("mm"))
    if "rad" in stats_rms:
        out = replace(
            out,
            orientation_rms_deg=float(np.degrees(stats_rms["rad"])),
            orientation_max_deg=float(np.degrees(stats_max["rad"])),
        )
    if HEIGHT_UNIT in stats_rms:
        out = replace(out, height_rms_mm=stats_rms[HEIGHT_UNIT], height_max_mm=stats_max[HEIGHT_UNIT])
    if DISTANCE_UNIT in stats_rms:
        out = replace(out, distance_rms_mm=stats_rms[DISTANCE_UNIT], distance_max_mm=stats_max[DISTANCE_UNIT])
    return out


@dataclass(frozen=True)
class _Statuses:
    """One status per parameter of a fit (full-layout indices), and what each absorbed one is carried by.

    ``absorbed`` is ``{absorbed name: {identified name: coefficient}}`` (internal units, as
    :attr:`pkmcal.identification.linear.Identifiability.absorbed`), relative to the identified set."""

    status: dict[int, Status]
    reason: dict[int, str]
    absorbed: dict[str, dict[str, float]]


def _statuses(spec: Spec, fit: Fit) -> _Statuses:
    """The status of every parameter of the fit's problem (:data:`STATUSES`), from the final fit alone.

    ``identified``: free in the final fit (a value and a std; a base member whose combination is named
    when others are absorbed into it). Every other free-able parameter is at its nominal value (error 0,
    or its prior's value), judged at the linearisation point of the first-order fit with its rank
    tolerance (:data:`LINEAR_RANK_TOL`): of the directions the identified ones leave (the columns'
    residuals after projection on them), a largest independent set (pivoted) is ``held`` (the data see
    them, but worse than :data:`DEFAULT_MAX_STD`); the others lie in the span of the identified and held
    ones and are ``absorbed`` into them (a zero column too): so the identified and the held parameters
    together are the first-order numerical rank. ``fixed``: by ``--fix``; ``excluded``: outside
    ``--only``.
    """
    problem = fit.problem
    lay = problem.layout
    allowed = fit.allowed
    free = [allowed[k] for k in fit.final.identifiability.base]
    fixed = {lay.index(n) for n in spec.fix}
    status: dict[int, Status] = {}
    reason: dict[int, str] = {}
    for i in range(lay.size):
        if i in fixed and lay.names[i] in spec.config:
            status[i], reason[i] = "held", spec.config[lay.names[i]]
        elif i in fixed:
            status[i], reason[i] = "fixed", "held at the value given by --fix"
        elif i not in allowed:
            status[i], reason[i] = "excluded", "not in --only (held at 0)"
        elif i in free:
            status[i] = "identified"
    rest = [j for j in allowed if j not in free]
    absorbed: dict[str, dict[str, float]] = {}
    if rest:
        sig, _, _ = problem.rows()
        R = triangular_factor(problem.jacobian(fit.start)[:, free + rest], 1.0 / sig, name="the Jacobian")
        norms = np.linalg.norm(R, axis=0)
        scaled = norms.copy()
        scaled[scaled == 0] = 1.0
        Rn = R / scaled
        nf = len(free)
        F, others = Rn[:, :nf], Rn[:, nf:]
        C: FloatArray = np.linalg.lstsq(F, others, rcond=None)[0] if nf else np.zeros((0, len(rest)))
        left = others - F @ C
        # The directions the identified ones leave: a largest independent set of them (pivoted, ties to
        # the first in layout order) is held; every other parameter lies in the span of the identified
        # and the held ones, and is absorbed into them.
        held: list[int] = []
        basis: list[FloatArray] = []
        for c in pivot_order(left, np.linalg.norm(left, axis=0) > LINEAR_RANK_TOL):
            v = left[:, c].copy()
            for _ in range(2):
                for u in basis:
                    v -= (u @ v) * u
            if np.linalg.norm(v) > LINEAR_RANK_TOL:
                basis.append(v / np.linalg.norm(v))
                held.append(c)
        carriers = free + [rest[c] for c in held]
        K = np.concatenate([F, others[:, held]], axis=1)
        for c, j in enumerate(rest):
            if c in held:
                status[j] = "held"
                at = "its nominal value (error 0)" if fit.theta[j] == 0.0 else "its prior's value"
                reason[j] = (
                    f"weakly determined: the data determine it worse than {_max_std_text(lay)}; held at {at}"
                )
                continue
            status[j] = "absorbed"
            coef = np.linalg.lstsq(K, others[:, c], rcond=None)[0] if K.shape[1] else np.zeros(0)
            # Internal units: column_j = sum_b coef_b column_b (the columns were scaled to unit norm).
            absorbed[lay.names[j]] = {
                lay.names[b]: float(
                    f"{coef[k] * norms[nf + c] / scaled[k if k < nf else nf + held[k - nf]]:.6g}"
                )
                for k, b in enumerate(carriers)
                if abs(coef[k]) > COMBINATION_TOL
            }
    return _Statuses(status=status, reason=reason, absorbed=absorbed)


def _parameter_estimates(spec: Spec, fit: Fit, st: _Statuses) -> list[ParameterEstimate]:
    """Every parameter of the problem (the model's, then the tracker frame's or the bed's when estimated),
    display units, with its status (:func:`_statuses`): only identified ones have a std."""
    problem = fit.problem
    lay = problem.layout
    scale = lay.display_scale()
    allowed = fit.allowed
    final = fit.final
    est_sub = final.identifiability.base
    params = []
    for i, name in enumerate(lay.names):
        status = st.status[i]
        std = None
        if status == "identified":
            k = est_sub.index(allowed.index(i))
            std = float(final.base_std[k] * scale[i])
        params.append(
            ParameterEstimate(
                name=name,
                value=float(fit.theta[i] * scale[i]),
                unit=lay.display_units[i],
                std=std,
                identifiable=status in ("identified", "held"),
                estimated=status == "identified",
                status=status,
                reason=st.reason.get(i),
                absorbed_into=tuple(st.absorbed.get(name, {})) if status == "absorbed" else None,
                fixed=status == "fixed",
            )
        )
    return params


def _frame_estimate(spec: Spec, fit: Fit, params: Sequence[ParameterEstimate]) -> FrameEstimate | None:
    """The tracker frame of the fit (``None`` in the base frame); ``params`` are the frame's entries of
    :func:`_parameter_estimates`."""
    problem = fit.problem
    if problem.frame is None:
        return None
    n_model = problem.model_layout.size
    T = problem.frame.perturbed(fit.theta[n_model:] if problem.estimate_frame else np.zeros(6))
    frame_names = problem.layout.names[n_model:]
    inseparable = _inseparable_frame(fit) if problem.estimate_frame else []
    crb_rot = _frame_rotation_crb_deg(fit) if problem.estimate_frame else []
    return FrameEstimate(
        source="registration" if spec.registration is not None else "joint",
        separable=tuple(n for n in frame_names if n not in inseparable),
        not_separable=tuple(inseparable),
        warning=(
            f"{', '.join(inseparable)} cannot be separated from the geometry with these data: "
            "the identified geometry absorbs them, so the base frame it defines is shifted from "
            "the robot's by that part; give a registration file (--registration) to compensate "
            "targets given in the base frame"
        )
        if inseparable
        else None,
        base_frame_determined=not problem.estimate_frame,
        base_frame_reason=None
        if not problem.estimate_frame
        else (
            "the base frame was estimated with the geometry (no registration): at the nominal robot "
            "a shift or rotation of the tracker is an exact combination of the robot's errors, so the "
            "identified robot carries part of it (the rotation is separated only through the robot's "
            "own errors"
            + (
                f"; with every identifiable parameter free its std is "
                f"{', '.join(f'{v:.2g}' for v in crb_rot)} deg"
                if crb_rot
                else ""
            )
            + ") and its base frame is shifted from the robot's"
        ),
        rotation_std_all_free_deg=np.array(crb_rot, dtype=float),
        base_from_tracker_rotation_deg=np.degrees(rotation_vector(T.R)),
        base_from_tracker_translation_mm=T.t,
        parameters=_frame_parameters(params, crb_rot),
    )


def build_record(
    spec: Spec,
    m: Measurements,
    fit: Fit,
    robot: Robot,
    sigma_mm: float,
    sigma_deg: float,
    outliers: OutlierCheck,
    validation: ValidationResult,
) -> CalibrationRecord:
    """The calibration record of one identification (without warnings and verdict: see
    :func:`sanity_warnings`, :func:`verdict`; the file's keys: ``docs/formats.md``)."""
    from pkmcal.robots.table import robot_to_dict

    problem = fit.problem
    lay = problem.layout
    scale = lay.display_scale()
    allowed = fit.allowed
    final = fit.final
    est_sub = final.identifiability.base
    n_model = problem.model_layout.size
    st = _statuses(spec, fit)
    params = _parameter_estimates(spec, fit, st)
    model_params = params[:n_model]
    identified = tuple(p.name for p in model_params if p.status == "identified")
    nonlinear = None
    if isinstance(final, NonlinearIdentification):
        nonlinear = NonlinearFit(
            n_free=len(est_sub),
            free=tuple(lay.names[allowed[k]] for k in est_sub),
            held=tuple(lay.names[j] for j in allowed if st.status[j] != "identified"),
            numerical_rank_at_solution=len(final.crb_base),
            convergence=final.convergence,
        )
    before, after = final.stats_before(), final.stats_after()
    est_list = [allowed[k] for k in est_sub]
    est_scale = scale[est_list]
    return CalibrationRecord(
        model=spec.model,
        method=spec.method,
        measurement=MeasurementSummary(
            measured="targets" if m.has_targets else ("tcp" if m.n_poses else "none"),
            position_only=not problem.use_orientation,
            frame=spec.frame,
            n_poses=m.n_poses,
            n_equations=int(final.residuals_before.size),
            n_heights=m.n_heights,
            n_distances=m.n_distances,
        ),
        parameters=tuple(model_params),
        identifiability=IdentifiabilitySummary(
            # The identified geometry parameters (the frame parameters' separability is in the frame
            # estimate): rank, base and combinations describe the final fit, as the statuses do.
            rank=len(identified),
            n_parameters=n_model,
            base=identified,
            # Not identifiable from these data (absorbed); excluded, fixed and held ones are listed apart.
            unidentifiable=tuple(p.name for p in model_params if p.status == "absorbed"),
            no_effect=tuple(final.identifiability.no_effect),
            poorly_determined=tuple(p.name for p in model_params if p.status == "held"),
            combinations=_combinations(
                tuple(p.name for p in params if p.status == "identified"), st.absorbed
            ),
            condition_number=float(final.identifiability.condition_number),
            observability_index=_observability(final),
            # Chosen by the user: --fix (status fixed) or outside --only (status excluded).
            excluded=tuple(p.name for p in model_params if p.status in ("excluded", "fixed")),
            held=tuple(p.name for p in model_params if p.status == "held"),
            status_counts={st: sum(1 for p in model_params if p.status == st) for st in STATUSES},
            first_order_rank=_first_order_rank(fit),
        ),
        sigma=StatedNoise(
            mm=sigma_mm,
            deg=sigma_deg,
            height_mm=problem.height_sigma if m.heights is not None else None,
            distance_mm=problem.distance_sigma if m.distances is not None else None,
        ),
        sigma0=float(final.sigma0),
        residuals=Residuals(
            before=_residual_block(before.rms, before.max_abs),
            after=_residual_block(after.rms, after.max_abs),
        ),
        pose_residuals=PoseResiduals(
            labels=problem.measurements.observation_labels,
            before_sigma=pose_statistics(problem, final.residuals_before),
            after_sigma=pose_statistics(problem, final.residuals_after),
            before_mm=_pose_rms_mm(problem, final.residuals_before),
            after_mm=_pose_rms_mm(problem, final.residuals_after),
        ),
        covariance=CovarianceEstimate(
            parameters=tuple(lay.names[j] for j in est_list),
            units=tuple(lay.display_units[j] for j in est_list),
            matrix=final.covariance * np.outer(est_scale, est_scale),
        ),
        options=FitOptions(
            fixed={n: v for n, v in spec.fix.items() if n not in spec.config},
            priors={
                n: ParameterPrior(value=v, std=s) for n, (v, s) in spec.priors.items() if n not in spec.config
            },
            only=spec.only,
            config=dict(spec.config),
        ),
        outliers=outliers,
        validation=validation,
        provenance=Provenance(
            measurements=m.source,
            heights=None if m.heights is None else m.heights.source,
            distances=None if m.distances is None else m.distances.source,
        ),
        nonlinear=nonlinear,
        frame_estimate=_frame_estimate(spec, fit, params[n_model:]),
        bed=None
        if spec.bed != "plane"
        else BedEstimate(model="plane", surface=BED_SURFACE, parameters=tuple(params[n_model:])),
        robot=robot_to_dict(robot),
    )


def _first_order_rank(fit: Fit) -> int:
    """Numerical rank of the model's free columns in the first-order fit (its base and its poorly
    determined parameters; the frame's and the bed's columns left out)."""
    ident = fit.linear.identifiability
    n_model = fit.problem.model_layout.size
    names = {*ident.base_names, *ident.poorly_determined}
    return sum(1 for n in names if fit.problem.layout.index(n) < n_model)


def _max_std_text(lay: ParameterLayout) -> str:
    """The largest std an identified parameter may have, per unit of ``lay`` (display units)."""
    text = f"{DEFAULT_MAX_STD['mm']:g} mm / {np.degrees(DEFAULT_MAX_STD['rad']):.2g} deg"
    return text + (f" / {DEFAULT_MAX_STD['1']:g}" if "1" in lay.units else "")


#: Coefficients of an absorbed combination whose contribution (relative to the absorbed column's norm) is
#: below this are dropped: they are the rounding of an exact dependency, not a physical coupling.
COMBINATION_TOL = 1e-6


def _combinations(base_names: tuple[str, ...], coeffs: dict[str, dict[str, float]]) -> dict[str, str]:
    """Readable combination identified in place of each base parameter that absorbs others."""
    terms: dict[str, list[tuple[str, float]]] = {}
    for other, cs in coeffs.items():
        for b, c in cs.items():
            terms.setdefault(b, []).append((other, c))
    out = {}
    for b in base_names:
        if b in terms:
            text = b
            for other, c in terms[b]:
                sign = "-" if c < 0 else "+"
                text += f" {sign} {other}" if abs(abs(c) - 1.0) < 1e-6 else f" {sign} {abs(c):.6g}*{other}"
            out[b] = text
    return out


def _frame_parameters(
    params: Sequence[ParameterEstimate], crb_rot: Sequence[float]
) -> tuple[ParameterEstimate, ...]:
    """The frame's entries; an estimated rotation's ``std`` is the one with every identifiable parameter
    free (``crb_rot``, deg), the std given the held parameters is kept as ``std_given_held``."""
    out = []
    for p in params:
        k = FRAME_LAYOUT.names.index(p.name)
        if crb_rot and k < 3 and p.std is not None:
            p = replace(p, std=crb_rot[k], std_given_held=p.std)
        out.append(p)
    return tuple(out)


def _frame_rotation_crb_deg(fit: Fit) -> list[float]:
    """Standard deviations (deg) of the three frame rotations with every numerically identifiable
    parameter free (the parameters the nonlinear fit holds included); empty after a first-order fit."""
    final = fit.final
    if not isinstance(final, NonlinearIdentification):
        return []
    sub = final.layout
    out = []
    for name in FRAME_LAYOUT.names[:3]:
        k = sub.names.index(name) if name in sub.names else -1
        if k not in final.crb_base:
            return []
        c = final.crb_base.index(k)
        out.append(float(np.degrees(np.sqrt(final.crb_covariance[c, c]))))
    return out


def _pose_rms_mm(problem: Problem, residuals: FloatArray) -> FloatArray:
    """Per observation: for a pose, RMS over its measured points of the norm of the position residual
    (mm); for a height or a distance, its residual's magnitude (mm); shape (n_observations,)."""
    pose, _, _, _ = problem.point_rows()
    npts = pose.size
    d2 = np.sum(residuals[: 3 * npts].reshape(npts, 3) ** 2, axis=1)
    m = problem.measurements
    n = m.n_poses
    sums = np.bincount(pose, weights=d2, minlength=n)
    counts = np.bincount(pose, minlength=n)
    per_pose = np.sqrt(sums / np.maximum(counts, 1))
    _, units, _ = problem.rows()
    touch = np.isin(np.asarray(units), (HEIGHT_UNIT, DISTANCE_UNIT))
    return np.concatenate([per_pose, np.abs(residuals[touch])])


def _inseparable_frame(fit: Fit) -> list[str]:
    """Frame parameters whose column lies (within the rank tolerance) in the span of the geometry columns.

    Judged on the nominal robot's own points at the measured joints (expressed in the tracker frame by the
    initial frame), where the geometry columns are evaluated: on the measured points themselves, the
    robot's errors make the frame rotations independent of the geometry by about 1e-3 (0.3 mm errors),
    above the rank tolerance, though at the nominal robot they are exact combinations of the geometry
    errors; fitted, they then come out biased by many times their standard deviation.
    """
    problem = fit.problem
    n_model = problem.model_layout.size
    nominal = nominal_measurements(problem)
    probe = replace(problem, measurements=nominal)
    sig, _, _ = probe.rows()
    J = probe.jacobian(fit.start) / sig[:, None]
    geo = [j for j in fit.allowed if j < n_model]
    G = J[:, geo]
    out = []
    for j in range(n_model, problem.layout.size):
        col = J[:, j]
        c, *_ = np.linalg.lstsq(G, col, rcond=None)
        if np.linalg.norm(col - G @ c) <= LINEAR_RANK_TOL * np.linalg.norm(col):
            out.append(problem.layout.names[j])
    return out


def nominal_measurements(problem: Problem) -> Measurements:
    """What the nominal robot gives at the measured joints, in the measurements' frame (initial frame)."""
    m = problem.measurements
    T = problem.frame if problem.frame is not None else RigidTransform()
    probe = nominal_problem(problem.robot, m)
    pose, points, _, _ = probe.point_rows()
    sol = probe.forward(np.zeros(probe.model_layout.size))
    pts = probe.predicted_points(sol, pose, points)
    tracker = (pts - T.t) @ T.R  # p_tracker = R^T (p_base - t)
    rot = None if m.rotvec is None else rotation_vector(T.R.T @ sol.R)
    if m.has_targets:
        return replace(m, target_position=tracker)
    return replace(m, position=tracker, rotvec=rot)


def _observability(res: LinearIdentification) -> float:
    """Observability index O1 (Borm and Menq): geometric mean of the singular values of the scaled base
    matrix over the square root of the number of equations."""
    sv = res.identifiability.singular_values
    if sv.size == 0:
        return 0.0
    return float(np.exp(np.mean(np.log(sv))) / np.sqrt(res.residuals_before.size))
