"""Identifying a robot of any kind from real measurements: targets, tracker frame, priors, outliers,
validation.

:func:`identify` runs the stages, each in its module: the specification, the
:class:`pkmcal.identification.problem.Problem` on the kind's error model (the contract
:class:`pkmcal.robots.base.RobotModel`: no kind is imported here) and the first-order and nonlinear solve
(:mod:`~pkmcal.identification.stages`); bad observations from the standardised residuals
(:mod:`~pkmcal.identification.outliers`); validation on observations not used for the fit
(:mod:`~pkmcal.identification.validation`); the record, a
:class:`pkmcal.identification.result.CalibrationRecord` built part by part
(:mod:`~pkmcal.identification.record`), which is what the calibration file holds
(:mod:`pkmcal.io.calibration_file` writes it); and the sanity checks and verdict
(:mod:`~pkmcal.identification.checks`). It returns a
:class:`pkmcal.identification.calibration.Calibration`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace

import numpy as np

from pkmcal.data import Measurements
from pkmcal.errors import PkmcalError
from pkmcal.identification.calibration import (
    DEFAULT_SIGMA_DEG,
    DEFAULT_SIGMA_MM,
    METHODS,
    Calibration,
    Method,
    Model,
)
from pkmcal.identification.checks import metres_hint, sanity_warnings, verdict
from pkmcal.identification.config_priors import ConfigDecision, config_decisions
from pkmcal.identification.outliers import (
    DEFAULT_OUTLIER_THRESHOLD,
    Outliers,
    fit_with_outliers,
    flag_poses,
    pose_statistics,
    residual_rows_per_pose,
    typical_statistic,
)
from pkmcal.identification.problem import (
    BED_LAYOUT,
    BED_MODELS,
    FRAME_LAYOUT,
    RigidTransform,
)
from pkmcal.identification.record import build_record
from pkmcal.identification.result import (
    OUTLIER_MODES,
    FlaggedPose,
    OutlierCheck,
)
from pkmcal.identification.stages import (
    FIT_SHARE,
    Bed,
    Frame,
    Spec,
    Stages,
    default_model,
    joint_unit_words,
    touch_joint_sets,
)
from pkmcal.identification.validation import POSES_USED, Validation, run_validation
from pkmcal.params import relabel_pose
from pkmcal.robots import as_robot, get_kind
from pkmcal.robots.base import Robot

__all__ = ["DEFAULT_OUTLIER_THRESHOLD", "Bed", "Frame", "Outliers", "Validation", "identify", "verdict"]


def identify(
    robot: object,
    measurements: Measurements,
    *,
    model: Model = "auto",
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
    progress: Callable[[float], None] | None = None,
    sigma_height_mm: float | None = None,
    sigma_distance_mm: float | None = None,
    bed: Bed = "none",
    config_priors: bool = True,
) -> Calibration:
    """Identify the errors of a robot of any registered kind from measurements.

    Parameters
    ----------
    robot : Robot, RobotModel or a kind's geometry
        Nominal geometry, the tool that was measured, the plate targets and the joint limits
        (:func:`pkmcal.robots.as_robot`: a :class:`~pkmcal.robots.base.Robot`, a model's robot, or a
        ``DeltaGeometry``).
    measurements : Measurements
        TCP positions (with plate orientations or without), or named target positions, and heights and
        distances (:attr:`~pkmcal.data.Measurements.heights`, ``distances``), in any mix;
        joints in the kind's internal units (rad or mm). Heights and distances are base-frame data.
    model : str
        ``"auto"`` (default): the kind's default model, or its model for data without a measured position
        (:meth:`pkmcal.robots.base.Kind.model_for`: the linear Delta's ``"classical"`` for heights and
        distances alone). Else one of the kind's error models, or an alias
        (:attr:`pkmcal.robots.base.Kind.models`). The rotary
        Delta: ``"complete"``, its 51 errors (eq. 20), or ``"simplified"`` (alias ``"classical"``), the
        classical 33-error virtual-rod model. The linear Delta: ``"complete"`` (54), ``"classical"`` (12),
        ``"classical-tilt"`` (18). A model that does not predict the plate's orientation (the classical
        ones) is identified from positions only.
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
        Base-from-tracker transform from registration points
        (:func:`pkmcal.identification.problem.fit_rigid`).
    fix : mapping, optional
        ``{name: value}`` (display units: mm, deg, 1): parameters held at a known value.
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
    progress : callable, optional
        Called with the fraction done, in [0, 1] and never decreasing, as the fits and validation folds
        advance (for a progress bar; library code never prints).
    sigma_height_mm, sigma_distance_mm : float, optional
        Noise of a height and of a distance (mm); ``sigma_mm`` when not given.
    bed : {"none", "plane"}
        The surface the heights touched: exactly their ``z`` (a flat, level bed; default), or ``z`` plus
        a bed plane whose height ``bed_z`` (mm) and tilts ``bed_tilt_x``, ``bed_tilt_y`` (deg in ``fix``
        and ``priors``) are identified with the geometry (``docs/measurement-types.md``).
    config_priors : bool
        Use what the robot file's values are known to (:attr:`pkmcal.robots.base.Kind.config_tolerances`,
        :mod:`pkmcal.identification.config_priors`): a listed parameter the data determine worse than
        twice its tolerance is held at the file's value, the others get the tolerance as a prior. The
        decisions are in ``record.options.config``.

    Notes
    -----
    Outliers and validation folds count *observations*: a pose (its points and orientation), a height,
    a distance (:attr:`pkmcal.data.Measurements.observation_labels`).

    Returns
    -------
    Calibration
        ``model`` is the canonical name, ``record.model`` too (``"complete"``/``"simplified"`` for the
        rotary Delta); ``record`` is everything the calibration file holds (without the command line's
        provenance and registration, which :mod:`pkmcal.cli` adds).
    """
    r = as_robot(robot)
    kind = get_kind(r.kind)
    names = ["auto", *kind.models, *kind.aliases]
    if not isinstance(model, str) or model not in names:
        raise PkmcalError(f"model must be one of {', '.join(names)} for a {kind.name} robot, got {model!r}")
    if model == "auto":
        model = kind.model_for(has_positions=measurements.n_poses > 0)
    model = kind.model_name(model)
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
    for what, sig in (("height", sigma_height_mm), ("distance", sigma_distance_mm)):
        if sig is not None and not sig > 0:
            raise PkmcalError(f"the {what} noise must be > 0 mm, got {sig}")
    if bed not in BED_MODELS:
        raise PkmcalError(f"bed must be one of {', '.join(BED_MODELS)}, got {bed!r}")
    val = validation or Validation()
    m = measurements
    # A distance is the same in every frame; a height is measured against the robot's bed (base frame).
    if m.heights is not None and frame == "tracker":
        raise PkmcalError(
            f"{m.sources}: heights are measured in the robot's base frame (the surface the TCP touched); "
            "they cannot be used with --frame tracker (distances can: a distance is the same in every frame)"
        )
    if bed == "plane" and m.heights is None:
        raise PkmcalError("--bed plane needs heights (--heights): the bed plane is the surface they touched")
    if m.n_observations == 0:
        raise PkmcalError(f"{m.sources}: no poses, heights or distances to identify from")
    if m.has_targets and m.target_pose is not None:
        known = {n for n, _ in r.targets}
        for k, name in enumerate(m.target_names):
            if name not in known:
                listed = ", ".join(sorted(known)) or "none"
                raise PkmcalError(
                    f"{m.source}: target {name!r} (pose {m.labels[m.target_pose[k]]}) is not defined in the "
                    f"robot file's [targets] ({listed})"
                )
    fix_all = dict(fix or {})
    priors_all = dict(priors or {})
    decisions: list[ConfigDecision] = []
    if config_priors:
        decisions = config_decisions(
            r,
            m,
            model,
            sigma_mm=sigma_mm,
            sigma_rad=float(np.radians(sigma_deg)),
            sigma_height_mm=sigma_height_mm,
            sigma_distance_mm=sigma_distance_mm,
            user_fixed=fix_all,
            user_priors=priors_all,
            only=only,
            bed=bed,
        )
        for d in decisions:
            if d.action == "held":
                fix_all[d.name] = 0.0
            else:
                priors_all[d.name] = (0.0, d.tolerance)
    spec = Spec(
        robot=r,
        model=model,
        method=method,
        sigma_mm=sigma_mm,
        sigma_rad=float(np.radians(sigma_deg)),
        frame=frame,
        registration=registration,
        fix=fix_all,
        priors=priors_all,
        config={d.name: d.reason for d in decisions},
        only=None if only is None else tuple(only),
        max_evaluations=max_evaluations,
        sigma_height_mm=sigma_height_mm,
        sigma_distance_mm=sigma_distance_mm,
        bed=bed,
    )
    _check_names(spec)
    _check_nominal_assembles(r, m)
    stages = Stages(progress)
    spec = replace(spec, stages=stages)
    try:
        fit_spec = spec.in_span(0.0, FIT_SHARE)
        fit, flagged, stats = fit_with_outliers(fit_spec, m, outliers, outlier_threshold)
    except PkmcalError as exc:
        raise PkmcalError(f"{m.sources}: {exc}{metres_hint(r)}") from exc
    if outliers == "robust":
        # Report what the robust fit leaves far out.
        z = pose_statistics(fit.problem, fit.final.residuals_after)
        flagged = flag_poses(z, outlier_threshold, residual_rows_per_pose(fit.problem))
        stats = z
    keep = np.array([k for k in range(m.n_observations) if k not in flagged], dtype=int)
    rpp = residual_rows_per_pose(fit.problem)
    obs_labels = m.observation_labels
    outlier_check = OutlierCheck(
        mode=outliers,
        threshold=outlier_threshold,
        limit_sigma=outlier_threshold * typical_statistic(np.delete(stats, sorted(flagged)), rpp),
        poses=tuple(
            FlaggedPose(
                pose=obs_labels[k],
                residual_sigma=float(stats[k]),
                reason=f"RMS standardised residual {stats[k]:.3g} > {outlier_threshold:g} x typical",
            )
            for k in sorted(flagged, key=lambda k: -stats[k])
        ),
        used_in_fit=outliers != "drop" or not flagged,
    )
    # The validation scores the procedure that made the written model: its training folds hold the poses
    # the fit used (flagged ones too, unless dropped); the held-out poses it scores are the unflagged ones
    # (a flagged pose is a suspect measurement, not a test of the model).
    train_pool = keep if outliers == "drop" else np.arange(m.n_observations)
    validated = run_validation(
        spec, m, val, "huber" if outliers == "robust" else "linear", fit, train_pool, keep
    )
    record = build_record(
        spec, m, fit, r, sigma_mm, sigma_deg, outlier_check, replace(validated, poses_used=POSES_USED)
    )
    warnings = sanity_warnings(spec, m, fit, record)
    stages.report(1.0)
    record = replace(record, warnings=tuple(warnings), verdict=verdict(warnings, validated=record.validated))
    dk = fit.theta[: fit.problem.model_layout.size]
    return Calibration(model=model, robot=r, dk=dk, identification=fit.final, record=record)


def _check_names(spec: Spec) -> None:
    """Every name given to ``fix``, ``priors`` and ``only`` is a parameter of the model (or the frame)."""
    known = list(spec.robot_model.layout.names)
    if spec.frame == "tracker" and spec.registration is None:
        known += list(FRAME_LAYOUT.names)
    if spec.bed == "plane":
        known += list(BED_LAYOUT.names)
    for option, names in (
        ("--fix", list(spec.fix)),
        ("--prior", list(spec.priors)),
        ("--only", list(spec.only or ())),
    ):
        for name in names:
            if name not in known:
                raise PkmcalError(
                    f"{option} {name}: unknown parameter {name!r}; the {spec.model} model's parameters are "
                    f"{', '.join(known)}"
                )


def _check_nominal_assembles(robot: Robot, m: Measurements) -> None:
    """The nominal robot of the robot file can be assembled at the measured joints (else the robot file or
    the joints are at fault, not the measured positions)."""
    try:
        nominal = default_model(robot).with_tool(np.zeros(3))
        if m.n_poses:
            nominal.forward_pose(m.q)
    except PkmcalError as exc:
        raise PkmcalError(
            f"the robot file's nominal geometry cannot be assembled at the joints of {m.source} ({exc}); "
            f"check the robot file's dimensions (mm) and that the joints are in {joint_unit_words(robot)}"
            f"{metres_hint(robot)}"
        ) from exc
    for source, q, labels in touch_joint_sets(m):
        try:
            nominal.forward_pose(q)
        except PkmcalError as exc:
            raise PkmcalError(
                f"the robot file's nominal geometry cannot be assembled at the joints of {source} "
                f"({relabel_pose(exc, labels)}); check the robot file's dimensions (mm) and that the "
                f"joints are in {joint_unit_words(robot)}{metres_hint(robot)}"
            ) from exc
