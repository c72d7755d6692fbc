"""What identify says out loud: the sanity checks of an identification and its verdict.

Each check returns a :class:`~pkmcal.identification.result.CalibrationWarning` or ``None``;
:func:`sanity_warnings` runs them all and :func:`verdict` sums them up. Pure computation.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from pkmcal.chi2 import chi2_cdf, chi2_sf
from pkmcal.data import Distances, Heights, Measurements, observation_name
from pkmcal.errors import PkmcalError
from pkmcal.identification.linear import (
    LINEAR_RANK_TOL,
    LinearIdentification,
    analyse_identifiability,
    identify_linear,
)
from pkmcal.identification.problem import (
    BED_LAYOUT,
)
from pkmcal.identification.result import (
    CalibrationRecord,
    CalibrationWarning,
    FrameEstimate,
    OutlierCheck,
    ParameterEstimate,
    ValidationResult,
)
from pkmcal.identification.stages import (
    Fit,
    Spec,
    build_problem,
    default_model,
    deferred_names,
    joint_unit_words,
    solve,
    sub_layout,
    touch_joint_sets,
    touch_kinds,
)
from pkmcal.params import FloatArray
from pkmcal.robots import as_model, as_robot, get_kind
from pkmcal.robots.base import Robot, RobotModel

# --------------------------------------------------------------------------------------- sanity checks
#: sigma0 is "far from 1" when a chi-square test rejects it at this level and it is outside
#: :data:`SIGMA0_RANGE` (a practical margin: on thousands of equations a 5 % misstated noise is significant
#: but harmless).
SIGMA0_P = 1e-3


SIGMA0_RANGE = (0.8, 1.25)


#: Validation ratios (achieved / predicted RMS) outside this range are reported.
VALIDATION_RANGE = (0.75, 1.3)


#: Identified errors beyond these are implausible for a built robot: lengths (mm) and fraction of the rod
#: length, angles (deg).
MAX_ERROR_MM = 5.0


MAX_ERROR_FRACTION = 0.02


MAX_ERROR_DEG = 1.0


#: ... and dimensionless errors (a linear axis's step-distance error, unit "1").
MAX_ERROR_RATIO = 0.01


#: A robot dimension below this (mm) looks like metres.
METRES_BELOW_MM = 5.0


#: Poses whose joints agree to this (rad or mm, the joints' internal unit) are the same pose.
SAME_JOINTS_RAD = 1e-9


#: Poses used to compute the rank well-spread poses give.
EXPECTED_RANK_POSES = 60


def _warning(code: str, message: str) -> CalibrationWarning:
    return CalibrationWarning(code=code, message=message)


def check_sigma0(
    sigma0: float, dof: int, noise: str = "--sigma-mm, --sigma-deg", observations: str = "poses"
) -> CalibrationWarning | None:
    """sigma0 far from 1: a two-sided chi-square test of ``dof * sigma0^2`` on ``dof`` degrees of freedom.

    ``noise``: the options that state the noise of the data (:func:`noise_options`); ``observations``:
    what the data are, in words (``"poses"``, ``"heights"``, ``"measurements"``)."""
    if dof <= 0 or not np.isfinite(sigma0):
        return None
    chi2 = dof * sigma0**2
    if sigma0 > SIGMA0_RANGE[1]:
        p = float(chi2_sf(chi2, dof))
        if p < SIGMA0_P:
            return _warning(
                "sigma0-high",
                f"sigma0 = {sigma0:.3g}: the residuals are {sigma0:.3g} times the stated noise (chi-square "
                f"test on {dof} degrees of freedom, p {_p_text(p)}); the stated noise ({noise}) is too "
                f"small, or the data do not fit the model: look at the {observations} with the largest "
                "residuals, the units (mm, degrees) and the robot file",
            )
    elif sigma0 < SIGMA0_RANGE[0]:
        p = float(chi2_cdf(chi2, dof))
        if p < SIGMA0_P:
            return _warning(
                "sigma0-low",
                f"sigma0 = {sigma0:.3g}: the residuals are {sigma0:.3g} times the stated noise (chi-square "
                f"test on {dof} degrees of freedom, p {_p_text(p)}); the stated noise ({noise}) is too "
                "large, so the standard deviations are too large by about that factor",
            )
    return None


def _p_text(p: float) -> str:
    return f"= {p:.2g}" if p > 1e-300 else "< 1e-300"


def check_validation(validation: ValidationResult, observations: str = "poses") -> CalibrationWarning | None:
    """Achieved accuracy on held-out poses (``observations``: what the data are, in words) far from the
    predicted one (a validation that was scored)."""
    scores = validation.scores
    if scores is None:
        return None
    ratio = scores.ratio
    lo, hi = VALIDATION_RANGE
    if lo <= ratio <= hi:
        return None
    return _warning(
        "validation-ratio",
        f"validation: the held-out {observations} are predicted to {scores.achieved_rms_mm:.3g} mm RMS, "
        f"{ratio:.3g} times the {scores.predicted_rms_mm:.3g} mm the noise and the model promise"
        + (
            "; the model does not generalise as its uncertainty says: check for outliers, the stated "
            "noise and the units"
            if ratio > hi
            else "; the stated noise is probably too large"
        ),
    )


def check_rank(
    rank: int, expected: int, n_free: int, *, summary_rank: int | None = None, poor: int = 0
) -> CalibrationWarning | None:
    """Fewer independent directions than well-spread poses of the same kind of measurement give.

    ``rank`` counts every independent direction of the free columns, the poorly determined ones (held)
    included; ``summary_rank`` is the rank the summary prints (the well-determined geometry parameters) and
    ``poor`` the poorly determined count: the message splits ``rank`` into them, so that its number and the
    summary's agree (the rest are the bed plane's or the tracker frame's)."""
    if rank >= expected:
        return None
    split = ""
    if summary_rank is not None:
        other = rank - summary_rank - poor
        parts = [f"{summary_rank} well determined: the summary's rank"]
        if poor:
            parts.append(f"{poor} determined too poorly to fit: held")
        if other:
            parts.append(f"{other} of the bed plane or the tracker frame")
        split = " (" + "; ".join(parts) + ")" if len(parts) > 1 else ""
    return _warning(
        "rank-low",
        f"the data see {rank} independent combinations of the {n_free} parameters left free{split} (first "
        "order: the identified parameters and the held ones); "
        f"well-spread poses with these measured quantities identify {expected}: the poses do not cover the "
        "workspace (spread each joint over its range) or are too few",
    )


def _numerical_rank(fit: Fit) -> int:
    """Independent directions of the first-order fit, the poorly determined ones included."""
    ident = fit.linear.identifiability
    return ident.rank + len(ident.poorly_determined)


def expected_rank(spec: Spec, m: Measurements) -> int:
    """Numerical rank of the free columns (the robot's parameters, and the frame's when it is estimated)
    that :data:`EXPECTED_RANK_POSES` well-spread noiseless poses of the nominal robot give, with the same
    measured quantities, model, fixed and chosen parameters (the first-order rank tolerance)."""
    from pkmcal.simulation import simulate_measurements

    nominal = default_model(spec.robot)
    q = nominal.workspace_joints(EXPECTED_RANK_POSES, np.random.default_rng(0))
    zero = np.zeros(nominal.layout.size)
    rng = np.random.default_rng(0)
    if m.n_poses == 0:
        sim = Measurements(q=q[:0], position=None, rotvec=None, source="simulation")
    elif m.has_targets:
        names = tuple(dict.fromkeys(m.target_names))
        sim = simulate_measurements(nominal, zero, q, 0.0, 0.0, rng, model=nominal.model, targets=names)
    else:
        sim = simulate_measurements(
            nominal, zero, q, 0.0, 0.0, rng, model=nominal.model, position_only=m.rotvec is None
        )
    try:
        sim = replace(sim, heights=_spread_heights(nominal, m, q), distances=_spread_distances(nominal, m, q))
    except PkmcalError:
        # The spread could not be made (a surface height out of reach): judge on the data themselves.
        sim = m
    # The same free columns: the frame is estimated (jointly) or not (base frame, or a registration).
    joint = spec.frame == "tracker" and spec.registration is None
    spread = spec if joint else replace(spec, frame="base", registration=None)
    problem, allowed, start = build_problem(spread, sim)
    sig, _, _ = problem.rows()
    J = problem.jacobian(start)[:, list(allowed)]
    sub = sub_layout(problem.layout, allowed)
    ident = analyse_identifiability(
        J, sub, sig, tol=LINEAR_RANK_TOL, combinations=False, deferred=deferred_names(sub)
    )
    return ident.rank


def _spread_heights(nominal: RobotModel, m: Measurements, q: FloatArray) -> Heights | None:
    """Heights at the ``x, y`` of well-spread poses ``q``, on the surfaces the measured heights touched
    (the nominal TCP heights of the measured joints, taken in turn): a bed probed all over."""
    if m.heights is None:
        return None
    z_meas = nominal.forward_operational(m.heights.q)[:, 2]
    xy = nominal.forward_operational(q)[:, :2]
    z = np.resize(z_meas, xy.shape[0])
    qh = nominal.inverse_joints(np.column_stack([xy, z]))
    return Heights(q=qh, z=z, source="simulation")


def _spread_distances(nominal: RobotModel, m: Measurements, q: FloatArray) -> Distances | None:
    """Distances between successive well-spread poses ``q`` (nominal robot)."""
    if m.distances is None:
        return None
    a, b = q[0::2], q[1::2]
    k = min(a.shape[0], b.shape[0])
    d = np.linalg.norm(nominal.forward_operational(a[:k]) - nominal.forward_operational(b[:k]), axis=1)
    return Distances(q_a=a[:k], q_b=b[:k], distance=d, source="simulation")


def check_repeated_poses(q: FloatArray, labels: Sequence[str]) -> CalibrationWarning | None:
    """Poses measured at the same joints (the same pose entered twice)."""
    key = np.round(np.asarray(q) / SAME_JOINTS_RAD)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    groups = [np.nonzero(inverse.ravel() == g)[0] for g in np.nonzero(counts > 1)[0]]
    if not groups:
        return None
    text = "; ".join("poses " + ", ".join(labels[int(k)] for k in grp) for grp in groups[:5])
    more = f" (and {len(groups) - 5} more groups)" if len(groups) > 5 else ""
    return _warning(
        "repeated-poses",
        f"{sum(len(g) for g in groups)} poses have the same joints as another: {text}{more}; a pose "
        "entered twice counts twice in the fit and the validation (remove the copies, or keep them only "
        "if they are real repeated measurements)",
    )


def check_error_sizes(parameters: Sequence[ParameterEstimate], robot: object) -> CalibrationWarning | None:
    """Identified errors larger than a built robot plausibly has: lengths beyond :data:`MAX_ERROR_MM` or
    :data:`MAX_ERROR_FRACTION` of the robot's characteristic length
    (:attr:`~pkmcal.robots.base.RobotModel.characteristic_length`, the rods), angles beyond
    :data:`MAX_ERROR_DEG`, dimensionless errors (unit ``"1"``) beyond :data:`MAX_ERROR_RATIO`.

    ``parameters`` are the record's entries (display units; only identified ones are judged: the others
    are at their nominal, prior or given value, not estimated); ``robot`` a Robot, a model or a kind's
    geometry."""
    length = as_model(robot).characteristic_length
    limit_mm = min(MAX_ERROR_MM, MAX_ERROR_FRACTION * length)
    limits = {"deg": MAX_ERROR_DEG, "1": MAX_ERROR_RATIO}
    big = []
    for p in parameters:
        if p.resolved_status != "identified":
            continue
        limit = limits.get(p.unit, limit_mm)
        if abs(p.value) > limit:
            big.append(f"{p.name} = {p.value:.3g} {p.unit}")
    if not big:
        return None
    ratio = f" / {MAX_ERROR_RATIO:g}" if any(p.unit == "1" for p in parameters) else ""
    return _warning(
        "errors-large",
        f"identified errors beyond {limit_mm:.3g} mm / {MAX_ERROR_DEG:g} deg{ratio}: {', '.join(big[:8])}"
        + (f" and {len(big) - 8} more" if len(big) > 8 else "")
        + "; a built robot is rarely that far from its drawing: check the robot file's nominal "
        "dimensions, the units and the frame of the measurements",
    )


def check_orientation_units(spec: Spec, m: Measurements, fit: Fit) -> CalibrationWarning | None:
    """Orientations that look like radians in the degree columns: when the fit is poor (sigma0 above
    :data:`SIGMA0_RANGE`), a first-order fit with the orientations multiplied by 180/pi is much better."""
    now = fit.linear.sigma0
    if not fit.problem.use_orientation or m.rotvec is None or now <= SIGMA0_RANGE[1]:
        return None
    try:
        alt = solve(replace(spec, method="first-order"), replace(m, rotvec=m.rotvec * (180.0 / np.pi)))
    except PkmcalError:
        return None
    if alt.linear.sigma0 >= now / 3:
        return None
    return _warning(
        "orientation-radians",
        f"the orientations rx, ry, rz look like radians: the first-order fit has sigma0 {now:.3g}, and "
        f"{alt.linear.sigma0:.3g} with the values read as radians; the columns rx, ry, rz must be in "
        "degrees (multiply them by 57.2958)",
    )


def check_metres(robot: object) -> CalibrationWarning | None:
    """A robot file whose dimensions look like metres: a positive length of its ``[geometry]`` (the kind's
    table, :attr:`pkmcal.robots.base.Kind.write_geometry`; ``tcp`` and angles, ``*_deg``, aside) below
    :data:`METRES_BELOW_MM`.

    ``robot``: a Robot, a model or a kind's geometry."""
    r = as_robot(robot)
    table = get_kind(r.kind).write_geometry(r.geometry)
    dims = {
        k: v
        for k, v in table.items()
        if isinstance(v, int | float) and not isinstance(v, bool) and not k.endswith("_deg")
    }
    # A zero (or negative) entry is an offset, not a size: only positive lengths can look like metres.
    small = [f"{k} = {v:g}" for k, v in dims.items() if 0 < v < METRES_BELOW_MM]
    if not small:
        return None
    return _warning(
        "robot-in-metres",
        f"the robot file's geometry looks like metres ({', '.join(small)}); its dimensions must be in mm",
    )


def metres_hint(robot: Robot) -> str:
    w = check_metres(robot)
    return "" if w is None else f" ({w.message})"


def check_joint_limits(
    q: FloatArray, labels: Sequence[str], robot: object, observations: str = "poses"
) -> CalibrationWarning | None:
    """Measured joints (internal units, rad or mm) outside the robot file's ``[limits]``.

    ``robot``: a Robot, a model or a kind's geometry; ``labels`` name the rows of ``q`` (the poses' labels,
    or observation labels such as ``"height 3"`` with ``observations="measurements"``)."""
    r = as_robot(robot)
    limits = r.joint_limits
    if limits is None:
        return None
    lo = np.array([a for a, _ in limits])
    hi = np.array([b for _, b in limits])
    bad = np.nonzero(np.any((q < lo) | (q > hi), axis=1))[0]
    if bad.size == 0:
        return None
    shown = ", ".join(labels[int(k)] for k in bad[:10]) + (
        f" and {bad.size - 10} more" if bad.size > 10 else ""
    )
    return _warning(
        "joints-outside-limits",
        f"{bad.size} {observations[:-1]}(s) have joints outside the robot file's [limits]: "
        f"{'poses ' if observations == 'poses' else ''}{shown}; check the "
        f"joint columns ({joint_unit_words(r)}, sign, order) or the limits",
    )


def check_outliers_kept(outliers: OutlierCheck, m: Measurements | None = None) -> CalibrationWarning | None:
    """Observations flagged as outliers that stay in the fit (``--outliers flag``); with ``m``, the
    measurements they are observations of, they are counted by kind (poses, heights, distances)."""
    poses = outliers.poses
    if not poses or outliers.mode != "flag":
        return None
    names = ", ".join(f"{p.pose} ({p.residual_sigma:.3g} sigma)" for p in poses[:10])
    what = f"{len(poses)} pose(s)" if m is None else observation_count([p.pose for p in poses], m)
    one = len(poses) == 1 and m is not None
    return _warning(
        "outliers-kept",
        f"{what} {'looks like a bad measurement and is' if one else 'look like bad measurements and are'} "
        f"kept in the fit: {names}; {'it pulls' if one else 'they pull'} the identified model: check "
        f"{'it' if one else 'them'}, or run again with --outliers drop (refit without "
        f"{'it' if one else 'them'}) or --outliers robust",
    )


def noise_options(m: Measurements, use_orientation: bool) -> str:
    """The options of ``identify`` that state the noise of the data in ``m``: ``--sigma-mm`` (positions),
    ``--sigma-deg`` (orientations, when used), ``--sigma-height-mm``, ``--sigma-distance-mm``."""
    out = []
    if m.n_poses:
        out.append("--sigma-mm")
        if use_orientation:
            out.append("--sigma-deg")
    if m.heights is not None:
        out.append("--sigma-height-mm")
    if m.distances is not None:
        out.append("--sigma-distance-mm")
    return ", ".join(out)


def observation_words(m: Measurements) -> str:
    """What the observations of ``m`` are, in words: ``"poses"``, ``"heights"``, ``"distances"``, or
    ``"measurements"`` for a mix."""
    kinds = [
        k for k, n in (("poses", m.n_poses), ("heights", m.n_heights), ("distances", m.n_distances)) if n
    ]
    return kinds[0] if len(kinds) == 1 else "measurements"


def observation_count(labels: Sequence[str], m: Measurements) -> str:
    """``labels`` (observation labels of ``m``) counted by kind: ``"2 distances"``, ``"1 pose and 1
    height"``."""
    every = m.observation_labels
    index = {lab: k for k, lab in enumerate(every)}
    counts = {"pose": 0, "height": 0, "distance": 0}
    for lab in labels:
        k = index.get(lab, 0)
        kind = "pose" if k < m.n_poses else ("height" if k < m.n_poses + m.n_heights else "distance")
        counts[kind] += 1
    parts = [f"{n} {kind}{'s' if n > 1 else ''}" for kind, n in counts.items() if n]
    return " and ".join(parts)


def check_frame(frame_estimate: FrameEstimate | None) -> CalibrationWarning | None:
    """A base frame estimated with the geometry (tracker frame, no registration)."""
    if frame_estimate is None or frame_estimate.determines_base_frame:
        return None
    reason = frame_estimate.base_frame_reason or "the base frame was estimated with the geometry"
    return _warning(
        "base-frame-shifted",
        f"{reason}: targets given in the base frame would be missed by that "
        "shift; give a registration file (--registration) to compensate them (compensate refuses them "
        "otherwise, unless --accept-frame-shift)",
    )


def sanity_warnings(
    spec: Spec, m: Measurements, fit: Fit, record: CalibrationRecord
) -> list[CalibrationWarning]:
    """All the checks on one identification (``record``: its result so far), in the order they are
    reported."""
    final = fit.final
    dof = int(final.residuals_after.size - len(final.identifiability.base))
    q_all, labels_all = m.q, list(m.labels)
    for what, (_, q, labels) in zip(touch_kinds(m), touch_joint_sets(m), strict=True):
        q_all = np.concatenate([q_all, q])
        labels_all += [observation_name(what, lab) for lab in labels]
    words = observation_words(m)
    found = [
        check_metres(spec.robot),
        check_joint_limits(q_all, labels_all, spec.robot, "poses" if words == "poses" else "measurements"),
        check_repeated_poses(m.q, m.labels),
        check_outliers_kept(record.outliers, m),
        check_sigma0(final.sigma0, dof, noise_options(m, fit.problem.use_orientation), words),
        check_orientation_units(spec, m, fit),
        check_validation(record.validation, "poses" if words == "poses" else f"{words}"),
        check_rank(
            _numerical_rank(fit),
            expected_rank(spec, m),
            len(fit.allowed),
            summary_rank=record.identifiability.rank,
            poor=len(fit.linear.identifiability.poorly_determined),
        ),
        check_error_sizes(record.parameters, spec.robot),
        check_frame(record.frame_estimate),
        check_bed_tilt(spec, m, fit),
    ]
    return [w for w in found if w is not None]


#: A bed tilt is reported when it is this many standard deviations from 0 (first-order refit with the plane).
BED_TILT_SIGMAS = 5.0


def bed_tilt_refit(spec: Spec, m: Measurements, fit: Fit) -> LinearIdentification:
    """One first-order step from the fit ``fit`` (made without a bed model) with the bed plane freed too:
    what the data say about the bed's height and tilts (internal units; the plane's columns last).

    The plane's parameters are freed whatever ``--only`` chose (the user never named them: the fit was
    made without a bed model); fixed ones stay fixed."""
    only = None if spec.only is None else (*spec.only, *BED_LAYOUT.names)
    plane = replace(spec, bed="plane", only=only)
    problem, allowed, start = build_problem(plane, m)
    nk = fit.problem.layout.size
    theta = start.copy()
    theta[:nk] = fit.theta
    idx = sorted(set(fit.allowed) | (set(range(nk, problem.layout.size)) & set(allowed)))
    sig, units, _ = problem.rows()
    J = problem.jacobian(theta)[:, idx]
    sub = sub_layout(problem.layout, tuple(idx))
    return identify_linear(J, problem.residual(theta), sub, sig, units, deferred=deferred_names(sub))


def check_bed_tilt(spec: Spec, m: Measurements, fit: Fit) -> CalibrationWarning | None:
    """Heights fitted without a bed model (``bed="none"``) on a bed that looks tilted: refitted (first
    order, :func:`bed_tilt_refit`) with the bed plane, a tilt is more than :data:`BED_TILT_SIGMAS` standard
    deviations (scaled by sigma0 when above 1) from 0."""
    if m.heights is None or spec.bed != "none":
        return None
    try:
        refit = bed_tilt_refit(spec, m, fit)
    except PkmcalError:
        return None
    scale = max(1.0, refit.sigma0)
    tilts = []
    for name in ("bed_tilt_x", "bed_tilt_y"):
        value, std = refit.value(name), refit.std(name)
        if value is not None and std is not None and abs(value) > BED_TILT_SIGMAS * std * scale:
            tilts.append(f"{name} = {np.degrees(value):.3g} deg (+- {np.degrees(std * scale):.2g})")
    if not tilts:
        return None
    return _warning(
        "bed-tilted",
        f"the heights say the bed is tilted: refitted with a bed plane, {', '.join(tilts)}; without a bed "
        "model the geometry absorbs the tilt (the calibration then fits the probe's points but moves the "
        "nozzle wrongly elsewhere): run again with --bed plane (or level the bed)",
    )


def verdict(warnings: Sequence[CalibrationWarning], validated: bool = True) -> str:
    """One line: ``ok: ...`` without warnings, else ``check: N warnings (codes)``.

    ``validated``: whether a validation on unseen poses ran (the ``ok`` line says what was checked).
    """
    if not warnings:
        if validated:
            return "ok: fit consistent with the stated noise, validation agrees"
        return "ok: fit consistent with the stated noise (not validated on held-out data)"
    codes = ", ".join(w.code for w in warnings)
    return f"check: {len(warnings)} warning{'s' if len(warnings) > 1 else ''} ({codes})"
