"""Identifying a robot of any kind from real measurements: targets, tracker frame, priors, outliers,
validation.

Builds a :class:`pkmcal.identification.problem.Problem` on the kind's error model (the contract
:class:`pkmcal.robots.base.RobotModel`: no kind is imported here), solves it first order and (by default)
nonlinearly, detects bad poses from the standardised residuals, cross-validates on poses not used for the
fit, and returns a :class:`pkmcal.identification.calibration.Calibration` whose ``record`` (a
:class:`pkmcal.identification.result.CalibrationRecord`, built here part by part) is what the calibration
file holds (:mod:`pkmcal.io.calibration_file` writes it).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from pkmcal.chi2 import chi2_cdf, chi2_median, chi2_sf
from pkmcal.data import Distances, Heights, Measurements, observation_name
from pkmcal.errors import PkmcalError, shown
from pkmcal.identification.calibration import (
    DEFAULT_SIGMA_DEG,
    DEFAULT_SIGMA_MM,
    METHODS,
    Calibration,
    Method,
    Model,
)
from pkmcal.identification.config_priors import ConfigDecision, config_decisions
from pkmcal.identification.linear import (
    DEFAULT_MAX_STD,
    LINEAR_RANK_TOL,
    LinearIdentification,
    analyse_identifiability,
    identify_linear,
    pivot_order,
    triangular_factor,
)
from pkmcal.identification.nonlinear import NonlinearIdentification, identify_nonlinear
from pkmcal.identification.problem import (
    BED_LAYOUT,
    BED_MODELS,
    DISTANCE_UNIT,
    FRAME_LAYOUT,
    HEIGHT_UNIT,
    ROTATION_ROWS,
    Prior,
    Problem,
    RigidTransform,
    fit_rigid,
)
from pkmcal.identification.result import (
    BED_SURFACE,
    OUTLIER_MODES,
    STATUSES,
    BedEstimate,
    CalibrationRecord,
    CalibrationWarning,
    CovarianceEstimate,
    FitOptions,
    FlaggedPose,
    FrameEstimate,
    IdentifiabilitySummary,
    MeasurementSummary,
    NonlinearFit,
    OutlierCheck,
    OutlierMode,
    ParameterEstimate,
    ParameterPrior,
    PoseResiduals,
    Provenance,
    Residuals,
    ResidualStatistics,
    StatedNoise,
    Status,
    ValidationPoints,
    ValidationResult,
    ValidationScores,
)
from pkmcal.params import FloatArray, ParameterLayout, relabel_pose
from pkmcal.robots import as_model, as_robot, get_kind
from pkmcal.robots.base import Robot, RobotModel
from pkmcal.rotations import rotation_vector

Frame = Literal["base", "tracker"]
#: The bed model of heights (:data:`pkmcal.identification.problem.BED_MODELS`).
Bed = Literal["none", "plane"]
#: What to do with outlier poses (:data:`pkmcal.identification.result.OUTLIER_MODES`).
Outliers = OutlierMode

#: A pose is flagged when the RMS of its standardised residuals exceeds this many times the typical one.
DEFAULT_OUTLIER_THRESHOLD = 5.0
#: At most this fraction of the poses is flagged as outliers.
MAX_OUTLIER_FRACTION = 0.25
#: What the validation's ``poses_used`` says (the training and the scored poses).
POSES_USED = "trained on the poses of the fit, scored on the poses not flagged as outliers"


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
        if kind == "kfold" and math.isfinite(v) and v == int(v) and v >= 2:
            return cls("kfold", int(v))
        if kind == "holdout" and 0 < v < 1:
            return cls("holdout", v)
        raise PkmcalError(
            f"validation must be kfold:K (K >= 2), holdout:F (0 < F < 1) or none, got {shown(text)}"
        )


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
    spec = _Spec(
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
    stages = _Stages(progress)
    spec = replace(spec, stages=stages)
    try:
        fit_spec = spec.in_span(0.0, _FIT_SHARE)
        fit, flagged, stats = _fit_with_outliers(fit_spec, m, outliers, outlier_threshold)
    except PkmcalError as exc:
        raise PkmcalError(f"{m.sources}: {exc}{_metres_hint(r)}") from exc
    if outliers == "robust":
        # Report what the robust fit leaves far out.
        z = _pose_statistics(fit.problem, fit.final.residuals_after)
        flagged = _flag(z, outlier_threshold, _rows_per_pose(fit.problem))
        stats = z
    keep = np.array([k for k in range(m.n_observations) if k not in flagged], dtype=int)
    rpp = _rows_per_pose(fit.problem)
    obs_labels = m.observation_labels
    outlier_check = OutlierCheck(
        mode=outliers,
        threshold=outlier_threshold,
        limit_sigma=outlier_threshold * _typical(np.delete(stats, sorted(flagged)), rpp),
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
    validated = _validate(spec, m, val, "huber" if outliers == "robust" else "linear", fit, train_pool, keep)
    record = _record(
        spec, m, fit, r, sigma_mm, sigma_deg, outlier_check, replace(validated, poses_used=POSES_USED)
    )
    warnings = sanity_warnings(spec, m, fit, record)
    stages.report(1.0)
    record = replace(record, warnings=tuple(warnings), verdict=verdict(warnings, validated=record.validated))
    dk = fit.theta[: fit.problem.model_layout.size]
    return Calibration(model=model, robot=r, dk=dk, identification=fit.final, record=record)


def _fit_with_outliers(
    spec: _Spec, m: Measurements, outliers: Outliers, threshold: float
) -> tuple[_Fit, set[int], FloatArray]:
    """The outlier search and the final fit.

    A first search linearised about the nominal robot gives a provisional set; the fit without it is the
    linearisation point of a second search, which starts without the provisional set. The first-order
    fit about the nominal robot leaves the linearisation error in the residuals (it grows with the
    robot's errors: with 1 mm errors the typical pose was 5-6 sigma, so the limit was 27-31 sigma and a
    0.3 mm blunder went unseen); about the fitted robot the typical pose is at the noise and the limit is
    ``threshold`` sigma.
    """
    flagged0, _ = _detect_outliers(spec, m, threshold)
    keep0 = np.array([k for k in range(m.n_observations) if k not in flagged0], dtype=int)
    fit0 = _solve(spec, m.select(keep0) if flagged0 else m)
    flagged, stats = _detect_outliers(spec, m, threshold, about=fit0, start=frozenset(flagged0))
    keep = np.array([k for k in range(m.n_observations) if k not in flagged], dtype=int)
    # The final fit starts from its own first-order solution (from fit0, a fit that kept out a gross
    # blunder the final fit keeps, the nonlinear iterations diverged in our tests).
    if outliers == "robust":
        return _solve(spec, m, loss="huber"), flagged, stats
    if outliers == "drop" and flagged:
        return (fit0 if flagged == flagged0 else _solve(spec, m.select(keep))), flagged, stats
    return (fit0 if not flagged0 else _solve(spec, m)), flagged, stats


def _check_names(spec: _Spec) -> None:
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


def _default_model(robot: Robot) -> RobotModel:
    """The kind's default (first, complete) error model bound to ``robot``: the nominal robot that the
    sanity checks, the initial tracker frame and the expected rank compare with, whatever model is
    identified (its exact forward model at zero errors)."""
    kind = get_kind(robot.kind)
    return kind.model(robot, next(iter(kind.models)))


def _joint_unit_words(robot: Robot) -> str:
    """How the measurement files give the kind's joints: ``"degrees"`` or ``"mm"``."""
    return "degrees" if get_kind(robot.kind).joint_display == "deg" else "mm"


def _check_nominal_assembles(robot: Robot, m: Measurements) -> None:
    """The nominal robot of the robot file can be assembled at the measured joints (else the robot file or
    the joints are at fault, not the measured positions)."""
    try:
        nominal = _default_model(robot).with_tool(np.zeros(3))
        if m.n_poses:
            nominal.forward_pose(m.q)
    except PkmcalError as exc:
        raise PkmcalError(
            f"the robot file's nominal geometry cannot be assembled at the joints of {m.source} ({exc}); "
            f"check the robot file's dimensions (mm) and that the joints are in {_joint_unit_words(robot)}"
            f"{_metres_hint(robot)}"
        ) from exc
    for source, q, labels in _touch_joint_sets(m):
        try:
            nominal.forward_pose(q)
        except PkmcalError as exc:
            raise PkmcalError(
                f"the robot file's nominal geometry cannot be assembled at the joints of {source} "
                f"({relabel_pose(exc, labels)}); check the robot file's dimensions (mm) and that the "
                f"joints are in {_joint_unit_words(robot)}{_metres_hint(robot)}"
            ) from exc


def _touch_kinds(m: Measurements) -> list[str]:
    """What each set of :func:`_touch_joint_sets` is: ``"height"``, ``"distance"`` (its ends a, b)."""
    return (["height"] if m.heights is not None else []) + (
        ["distance"] * 2 if m.distances is not None else []
    )


def _touch_joint_sets(m: Measurements) -> list[tuple[str, FloatArray, tuple[str, ...]]]:
    """The joints of the heights, and of the distances' ends a and b: ``(file, joints (K, n), labels)``,
    a label per row naming the observation (``"height 3"``, ``"distance 2 (a)"``)."""
    out: list[tuple[str, FloatArray, tuple[str, ...]]] = []
    if m.heights is not None:
        out.append((m.heights.source, m.heights.q, tuple(f"{k}" for k in m.heights.labels)))
    if m.distances is not None:
        d = m.distances
        out.append((d.source, d.q_a, tuple(f"{k} (a)" for k in d.labels)))
        out.append((d.source, d.q_b, tuple(f"{k} (b)" for k in d.labels)))
    return out


@dataclass(frozen=True)
class _Spec:
    robot: Robot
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
    sigma_height_mm: float | None = None
    sigma_distance_mm: float | None = None
    bed: Bed = "none"
    #: Parameters held at the robot file's value or given a prior from it (config_priors): the reason.
    config: dict[str, str] = field(default_factory=dict)
    #: Progress of the whole identification, and the span of it the current nonlinear fits report into.
    stages: _Stages | None = field(default=None, compare=False)
    progress: Callable[[float], None] | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "robot", as_robot(self.robot))

    @property
    def robot_model(self) -> RobotModel:
        """The error model identified, bound to the robot."""
        return as_model(self.robot, self.model)

    def in_span(self, start: float, stop: float) -> _Spec:
        """This spec with its nonlinear fits reporting into ``[start, stop]`` of the whole progress."""
        if self.stages is None:
            return self
        return replace(self, progress=self.stages.span(start, stop))


class _Stages:
    """Monotone progress of an identification from the fractions its steps report (see ``progress``)."""

    def __init__(self, callback: Callable[[float], None] | None) -> None:
        self._callback = callback
        self._done = 0.0

    def span(self, start: float, stop: float) -> Callable[[float], None]:
        """A callback taking a step's own fraction in [0, 1] to ``[start, stop]`` of the whole."""
        return lambda f: self.report(start + (stop - start) * min(max(f, 0.0), 1.0))

    def report(self, fraction: float) -> None:
        if self._callback is not None and fraction > self._done:
            self._done = fraction
            self._callback(fraction)


#: Shares of the whole progress: outlier search and main fit, then the validation folds.
_FIT_SHARE = 0.4


@dataclass(frozen=True)
class _Fit:
    problem: Problem
    allowed: tuple[int, ...]
    start: FloatArray
    linear: LinearIdentification
    final: LinearIdentification
    theta: FloatArray
    frame0: RigidTransform | None

    def theta_for(self, other: Problem) -> FloatArray:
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


def _problem(spec: _Spec, m: Measurements) -> tuple[Problem, tuple[int, ...], FloatArray]:
    """The problem, the free columns and the starting vector (fixed values in place)."""
    predicts = set(ROTATION_ROWS) <= set(spec.robot_model.pose_rows)
    use_orientation = predicts and m.rotvec is not None and not m.has_targets
    frame0: RigidTransform | None = None
    estimate = False
    if spec.frame == "tracker":
        if spec.registration is not None:
            frame0 = spec.registration
        else:
            frame0 = _initial_frame(spec.robot, m)
            estimate = True
    base = Problem(
        robot=spec.robot,
        measurements=m,
        model=spec.model,
        use_orientation=use_orientation,
        frame=frame0,
        estimate_frame=estimate,
        sigma_mm=spec.sigma_mm,
        sigma_rad=spec.sigma_rad,
        sigma_height_mm=spec.sigma_height_mm,
        sigma_distance_mm=spec.sigma_distance_mm,
        bed=spec.bed,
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


def _nominal_problem(robot: Robot, m: Measurements) -> Problem:
    """A problem on the kind's default model (:func:`_default_model`), for the nominal robot's points."""
    return Problem(robot, m, _default_model(robot).model, False, None, False, 1.0, 1.0)


def _initial_frame(robot: Robot, m: Measurements) -> RigidTransform:
    """Rigid fit of the measured points (tracker frame) to the nominal model's points (base frame)."""
    probe = _nominal_problem(robot, m)
    pose, points, measured, _ = probe.point_rows()
    nominal = probe.predicted_points(probe.forward(np.zeros(probe.model_layout.size)), pose, points)
    T, _ = fit_rigid(nominal, measured)
    return T


def _deferred(sub: ParameterLayout) -> tuple[str, ...]:
    """The bed plane's parameters among ``sub``: taken into the base after the robot's."""
    return tuple(n for n in BED_LAYOUT.names if n in sub.names)


def _sub_layout(lay: ParameterLayout, allowed: tuple[int, ...]) -> ParameterLayout:
    return ParameterLayout(
        names=tuple(lay.names[j] for j in allowed), units=tuple(lay.units[j] for j in allowed)
    )


def _solve(
    spec: _Spec,
    m: Measurements,
    loss: str = "linear",
    warm: _Fit | None = None,
    about: _Fit | None = None,
) -> _Fit:
    """First-order identification, then (nonlinear method) the exact fit.

    With ``warm`` (a fit of the same robot on more poses), the nonlinear fit starts from its solution and
    there is no first-order step (the fit's ``linear`` is then its nonlinear result: the validation folds,
    the only users, need the final fit alone). With ``about`` (a fit of the same robot),
    the first-order step is linearised about its solution instead of the nominal robot (one Gauss-Newton
    step from there: the outlier search uses it, free of the linearisation error of the nominal start).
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

    every_column = len(idx) == problem.layout.size

    def jacobian(p: FloatArray) -> FloatArray:
        # A fresh array at every call (the nonlinear fit may weight it in place: jacobian_owned).
        J = problem.jacobian(embed(p))
        return J if every_column else J[:, idx]

    linear: LinearIdentification | None = None
    p: FloatArray
    if warm is not None and spec.method == "nonlinear":
        # The nonlinear fit starts from the warm solution: a first-order step would be discarded.
        p = warm.theta_for(problem)[idx]
    else:
        p0: FloatArray = np.zeros(len(idx)) if about is None else about.theta_for(problem)[idx]
        linear = identify_linear(jacobian(p0), residual(p0), sub, sig, units, deferred=_deferred(sub))
        p = p0 + linear.full_vector()
        try:
            residual(p)
        except PkmcalError as exc:
            raise PkmcalError(
                f"the first-order solution is not a robot that can reach the measured poses ({exc}); the "
                "data do not fit this robot: check the units (degrees, mm), the frame and the robot file"
            ) from exc
    final: LinearIdentification | None = linear
    if spec.method == "nonlinear":
        # A parameter outside the free set is held at its nominal value (error 0), or at its prior's. The
        # free set is chosen with the first-order base (or the warm fit's free set) first: a base member
        # carries its combination's value, which held at 0 the others could follow only through the
        # exact model's faint directions (on noiseless data they wandered by tens of mm).
        hold = np.array([problem.priors[j].value if j in problem.priors else 0.0 for j in idx])
        first = linear if linear is not None else (warm.final if warm is not None else None)
        priority = None if first is None else first.identifiability.base_names
        final = identify_nonlinear(
            residual,
            jacobian,
            sub,
            sig,
            units,
            p,
            max_evaluations=spec.max_evaluations,
            priority=priority,
            loss=loss,
            progress=spec.progress,
            jacobian_owned=True,
            hold=hold,
        )
        p = final.full_vector()
    assert final is not None
    return _Fit(problem, allowed, start, final if linear is None else linear, final, embed(p), problem.frame)


def _pose_statistics(problem: Problem, residuals: FloatArray) -> FloatArray:
    """RMS standardised residual of each observation (a pose over its point and orientation rows, a height,
    a distance), shape (n_observations,)."""
    sig, _, owner = problem.rows()
    z = residuals / sig
    n = problem.measurements.n_observations
    sums = np.bincount(owner[owner >= 0], weights=z[owner >= 0] ** 2, minlength=n)
    counts = np.bincount(owner[owner >= 0], minlength=n)
    return np.sqrt(sums / np.maximum(counts, 1))


def _rows_per_pose(problem: Problem) -> int:
    """Typical number of measurement rows per observation (3 per point, 3 for an orientation, 1 per height
    or distance)."""
    _, _, owner = problem.rows()
    counts = np.bincount(owner[owner >= 0])
    return int(np.median(counts[counts > 0]))


def _typical(stat: FloatArray, rows_per_pose: int) -> float:
    """The median pose statistic relative to what pure noise gives for an RMS over ``rows_per_pose``
    standardised residuals (``sqrt(median(chi2_k) / k)``), at least 1."""
    k = max(1, rows_per_pose)
    return max(1.0, float(np.median(stat)) / float(np.sqrt(chi2_median(k) / k)))


def _flag(stat: FloatArray, threshold: float, rows_per_pose: int = 3) -> set[int]:
    """Poses whose statistic exceeds ``threshold`` times the typical one (:func:`_typical`)."""
    limit = threshold * _typical(stat, rows_per_pose)
    return {int(k) for k in np.nonzero(stat > limit)[0]}


def _detect_outliers(
    spec: _Spec,
    m: Measurements,
    threshold: float,
    about: _Fit | None = None,
    start: frozenset[int] = frozenset(),
) -> tuple[set[int], FloatArray]:
    """Forward search with the first-order fit: drop the worst pose while it is far out, then recheck.

    The first-order fits are linearised about the nominal robot, or about the solution of ``about``. The
    search starts with the poses of ``start`` left out (a provisional set, so that a gross blunder does not
    spoil the first fit); at the end those of them that are no longer far out are taken back once.
    Returns the flagged poses and every pose's statistic from the fit without the flagged ones.
    """
    first = replace(spec, method="first-order")
    flagged: set[int] = set(start)
    cap = int(MAX_OUTLIER_FRACTION * m.n_observations)
    rechecked = False
    full_problem, _, _ = _problem(spec, m)
    rpp = _rows_per_pose(full_problem)
    while True:
        keep = np.array([k for k in range(m.n_observations) if k not in flagged], dtype=int)
        fit = _solve(first, m.select(keep), about=about)
        stat = _pose_statistics(full_problem, full_problem.residual(fit.theta_for(full_problem)))
        candidates = _flag(stat[keep], threshold, rpp)
        if candidates and len(flagged) < cap:
            flagged.add(int(keep[max(candidates, key=lambda c: stat[keep][c])]))
            continue
        limit = threshold * _typical(stat[keep], rpp)
        back = {k for k in flagged & start if stat[k] <= limit}
        if not back or rechecked:
            return flagged, stat
        flagged -= back
        rechecked = True


def _validate(
    spec: _Spec,
    m: Measurements,
    val: Validation,
    loss: str,
    whole: _Fit,
    train_pool: np.ndarray,
    test_pool: np.ndarray,
) -> ValidationResult:
    """Cross-validation: identify without some poses, predict their measured points, compare.

    The poses are split into folds (seeded); each fold is identified on the poses of ``train_pool`` outside
    it, and scored on its poses that are in ``test_pool``. Each training fold is fitted from scratch to
    first order and, for the nonlinear method, from the solution on all poses (``whole``) to the exact
    optimum of the fold's own data.
    """
    if val.kind == "none":
        return ValidationResult.not_run()
    n = m.n_observations
    order = np.random.default_rng(0).permutation(n)
    if val.kind == "kfold" and int(val.value) > n:  # some folds would be empty (and 1e20 of them endless)
        return ValidationResult.skipped(
            val.kind, val.value, f"too few {_observation_noun(m)} ({n}) for this validation"
        )
    if val.kind == "kfold":
        folds = [order[f :: int(val.value)] for f in range(int(val.value))]
    else:
        folds = [order[: max(1, round(val.value * n))]]
    in_test = np.isin(np.arange(n), test_pool)
    in_train = np.isin(np.arange(n), train_pool)
    pairs = []
    for f in folds:
        held = np.isin(np.arange(n), f)
        pairs.append((np.nonzero(in_train & ~held)[0], np.nonzero(in_test & held)[0]))
    if any(tr.size == 0 or te.size == 0 for tr, te in pairs):
        return ValidationResult.skipped(
            val.kind, val.value, f"too few {_observation_noun(m)} ({n}) for this validation"
        )
    achieved: list[FloatArray] = []
    model_var: list[FloatArray] = []
    noise_var: list[FloatArray] = []
    labels: list[str] = []
    share = (1.0 - _FIT_SHARE) / len(pairs)
    for k, (train, test) in enumerate(pairs):
        fold_spec = spec.in_span(_FIT_SHARE + k * share, _FIT_SHARE + (k + 1) * share)
        try:
            fit = _solve(fold_spec, m.select(train), loss=loss, warm=whole)
        except PkmcalError as exc:
            return ValidationResult.skipped(
                val.kind, val.value, f"a training fold could not be identified: {exc}"
            )
        tm = m.select(test)
        tp, _, _ = _problem(spec, tm)
        theta = fit.theta_for(tp)
        pose, _, _, _ = tp.point_rows()
        npts = pose.size
        sig, units, owner = tp.rows()
        touch = np.nonzero(np.isin(np.asarray(units), (HEIGHT_UNIT, DISTANCE_UNIT)))[0]
        residual = tp.residual(theta)
        tm_labels = tm.observation_labels
        achieved.append(np.linalg.norm(residual[: 3 * npts].reshape(npts, 3), axis=1))
        achieved.append(np.abs(residual[touch]))
        labels += [tm_labels[int(k)] for k in pose] + [tm_labels[int(k)] for k in owner[touch]]
        base, cov = fit.final.floor_parameters()
        Jall = tp.jacobian(theta)[:, list(fit.allowed)][:, list(base)]
        J = Jall[: 3 * npts].reshape(npts, 3, Jall.shape[1])
        floor2 = np.maximum(np.einsum("pij,jk,pik->p", J, cov, J), 0.0)
        Jt = Jall[touch]
        floor2_t = np.maximum(np.einsum("pj,jk,pk->p", Jt, cov, Jt), 0.0)
        model_var.append(floor2)
        model_var.append(floor2_t)
        noise_var.append(np.full(npts, 3 * spec.sigma_mm**2))
        noise_var.append(sig[touch] ** 2)
    res_all = np.concatenate(achieved)
    floor = np.sqrt(np.concatenate(model_var))
    pred = np.sqrt(np.concatenate(noise_var) + floor**2)
    scores = ValidationScores(
        folds=len(folds),
        points=int(res_all.size),
        achieved_rms_mm=float(np.sqrt(np.mean(res_all**2))),
        achieved_max_mm=float(np.max(res_all)),
        predicted_rms_mm=float(np.sqrt(np.mean(pred**2))),
        floor_rms_mm=float(np.sqrt(np.mean(floor**2))),
        ratio=float(np.sqrt(np.mean(res_all**2)) / np.sqrt(np.mean(pred**2))),
        note="achieved: distance between each held-out measured point and the identified model's "
        "prediction; predicted: sqrt(3 sigma^2 + floor^2) (measurement noise plus model uncertainty)"
        + (
            "; a held-out height or distance: |measured - predicted|, predicted sqrt(sigma^2 + floor^2) "
            "with its own sigma"
            if m.heights is not None or m.distances is not None
            else ""
        ),
        per_point=ValidationPoints(poses=tuple(labels), achieved_mm=res_all, predicted_mm=pred),
    )
    return ValidationResult.scored(val.kind, val.value, scores)


def _observation_noun(m: Measurements) -> str:
    """``"poses"`` for poses alone, else ``"observations"`` (poses, heights, distances)."""
    return "poses" if m.heights is None and m.distances is None else "observations"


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


def _statuses(spec: _Spec, fit: _Fit) -> _Statuses:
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


def _parameter_estimates(spec: _Spec, fit: _Fit, st: _Statuses) -> list[ParameterEstimate]:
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


def _frame_estimate(spec: _Spec, fit: _Fit, params: Sequence[ParameterEstimate]) -> FrameEstimate | None:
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


def _record(
    spec: _Spec,
    m: Measurements,
    fit: _Fit,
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
            before_sigma=_pose_statistics(problem, final.residuals_before),
            after_sigma=_pose_statistics(problem, final.residuals_after),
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


def _first_order_rank(fit: _Fit) -> int:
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


def _frame_rotation_crb_deg(fit: _Fit) -> list[float]:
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


def _inseparable_frame(fit: _Fit) -> list[str]:
    """Frame parameters whose column lies (within the rank tolerance) in the span of the geometry columns.

    Judged on the nominal robot's own points at the measured joints (expressed in the tracker frame by the
    initial frame), where the geometry columns are evaluated: on the measured points themselves, the
    robot's errors make the frame rotations independent of the geometry by about 1e-3 (0.3 mm errors),
    above the rank tolerance, though at the nominal robot they are exact combinations of the geometry
    errors; fitted, they then come out biased by many times their standard deviation.
    """
    problem = fit.problem
    n_model = problem.model_layout.size
    nominal = _nominal_measurements(problem)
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


def _nominal_measurements(problem: Problem) -> Measurements:
    """What the nominal robot gives at the measured joints, in the measurements' frame (initial frame)."""
    m = problem.measurements
    T = problem.frame if problem.frame is not None else RigidTransform()
    probe = _nominal_problem(problem.robot, m)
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


def _numerical_rank(fit: _Fit) -> int:
    """Independent directions of the first-order fit, the poorly determined ones included."""
    ident = fit.linear.identifiability
    return ident.rank + len(ident.poorly_determined)


def expected_rank(spec: _Spec, m: Measurements) -> int:
    """Numerical rank of the free columns (the robot's parameters, and the frame's when it is estimated)
    that :data:`EXPECTED_RANK_POSES` well-spread noiseless poses of the nominal robot give, with the same
    measured quantities, model, fixed and chosen parameters (the first-order rank tolerance)."""
    from pkmcal.simulation import simulate_measurements

    nominal = _default_model(spec.robot)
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
    problem, allowed, start = _problem(spread, sim)
    sig, _, _ = problem.rows()
    J = problem.jacobian(start)[:, list(allowed)]
    sub = _sub_layout(problem.layout, allowed)
    ident = analyse_identifiability(
        J, sub, sig, tol=LINEAR_RANK_TOL, combinations=False, deferred=_deferred(sub)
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


def check_orientation_units(spec: _Spec, m: Measurements, fit: _Fit) -> CalibrationWarning | None:
    """Orientations that look like radians in the degree columns: when the fit is poor (sigma0 above
    :data:`SIGMA0_RANGE`), a first-order fit with the orientations multiplied by 180/pi is much better."""
    now = fit.linear.sigma0
    if not fit.problem.use_orientation or m.rotvec is None or now <= SIGMA0_RANGE[1]:
        return None
    try:
        alt = _solve(replace(spec, method="first-order"), replace(m, rotvec=m.rotvec * (180.0 / np.pi)))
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
    """A robot file whose dimensions look like metres: a length of its ``[geometry]`` (the kind's table,
    :attr:`pkmcal.robots.base.Kind.write_geometry`; ``tcp`` aside) below :data:`METRES_BELOW_MM`.

    ``robot``: a Robot, a model or a kind's geometry."""
    r = as_robot(robot)
    table = get_kind(r.kind).write_geometry(r.geometry)
    dims = {k: v for k, v in table.items() if isinstance(v, int | float) and not isinstance(v, bool)}
    small = [f"{k} = {v:g}" for k, v in dims.items() if v < METRES_BELOW_MM]
    if not small:
        return None
    return _warning(
        "robot-in-metres",
        f"the robot file's geometry looks like metres ({', '.join(small)}); its dimensions must be in mm",
    )


def _metres_hint(robot: Robot) -> str:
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
        f"joint columns ({_joint_unit_words(r)}, sign, order) or the limits",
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
    spec: _Spec, m: Measurements, fit: _Fit, record: CalibrationRecord
) -> list[CalibrationWarning]:
    """All the checks on one identification (``record``: its result so far), in the order they are
    reported."""
    final = fit.final
    dof = int(final.residuals_after.size - len(final.identifiability.base))
    q_all, labels_all = m.q, list(m.labels)
    for what, (_, q, labels) in zip(_touch_kinds(m), _touch_joint_sets(m), strict=True):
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


def bed_tilt_refit(spec: _Spec, m: Measurements, fit: _Fit) -> LinearIdentification:
    """One first-order step from the fit ``fit`` (made without a bed model) with the bed plane freed too:
    what the data say about the bed's height and tilts (internal units; the plane's columns last).

    The plane's parameters are freed whatever ``--only`` chose (the user never named them: the fit was
    made without a bed model); fixed ones stay fixed."""
    only = None if spec.only is None else (*spec.only, *BED_LAYOUT.names)
    plane = replace(spec, bed="plane", only=only)
    problem, allowed, start = _problem(plane, m)
    nk = fit.problem.layout.size
    theta = start.copy()
    theta[:nk] = fit.theta
    idx = sorted(set(fit.allowed) | (set(range(nk, problem.layout.size)) & set(allowed)))
    sig, units, _ = problem.rows()
    J = problem.jacobian(theta)[:, idx]
    sub = _sub_layout(problem.layout, tuple(idx))
    return identify_linear(J, problem.residual(theta), sub, sig, units, deferred=_deferred(sub))


def check_bed_tilt(spec: _Spec, m: Measurements, fit: _Fit) -> CalibrationWarning | None:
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
