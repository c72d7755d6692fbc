"""The calibration result as typed data: what ``identify`` found, what the calibration file holds.

One frozen dataclass per part of the result (scipy's ``OptimizeResult`` is the model: one object, documented
fields), gathered in :class:`CalibrationRecord`. ``identify`` builds them directly; the command line, the
report and the studies read their attributes. The file's keys are known only to
:mod:`pkmcal.io.calibration_file` (:func:`~pkmcal.io.calibration_file.read_calibration`,
:func:`~pkmcal.io.calibration_file.write_calibration`); each field's docstring names the key it is written
to, so that ``docs/formats.md`` and these types can be read side by side.

Units are the file's display units: lengths in mm, angles in degrees, dimensionless parameters ``"1"``
(each parameter carries its ``unit``). Numeric series are read-only float arrays; names are tuples.

Fields that a version-1 file written by an older pkmcal may lack are ``None`` when absent (each says which);
the record never invents them. Where the report or the command line needs a value such a file lacks, the
record derives it in one documented place (:attr:`ParameterEstimate.resolved_status`,
:meth:`CalibrationRecord.outlier_limit_sigma`, :attr:`FrameEstimate.determines_base_frame`).
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from pkmcal.chi2 import chi2_median
from pkmcal.errors import PkmcalError
from pkmcal.identification.nonlinear import Convergence
from pkmcal.identification.registration import RegistrationCovariance
from pkmcal.params import FloatArray

__all__ = [
    "BED_SURFACE",
    "METHODS",
    "OUTLIER_MODES",
    "STATUSES",
    "VALIDATION_KINDS",
    "BedEstimate",
    "CalibrationRecord",
    "CalibrationWarning",
    "CovarianceEstimate",
    "FitOptions",
    "FlaggedPose",
    "FrameEstimate",
    "IdentifiabilitySummary",
    "IdentifiedModel",
    "MeasurementSummary",
    "NonlinearFit",
    "ParameterEstimate",
    "ParameterPrior",
    "PlanComparison",
    "PoseResiduals",
    "Provenance",
    "RegistrationRecord",
    "ResidualStatistics",
    "Residuals",
    "StatedNoise",
    "ValidationPoints",
    "ValidationResult",
    "ValidationScores",
    "status_text",
]

Status = Literal["identified", "absorbed", "held", "fixed", "excluded"]
#: The status of a parameter, one each (``docs/conventions.md``, "What a calibration says about itself"):
#: ``identified`` (free in the final fit: a value and a std; when others are absorbed into it, it stands
#: for the combination :attr:`IdentifiabilitySummary.combinations` names), ``absorbed`` (its effect is
#: carried by the identified parameters of ``absorbed_into``, through their combinations: no value of its
#: own, 0), ``held`` (a direction the data see, but worse than 1 mm / 0.1 deg: at its nominal value, error
#: 0, or its prior's value), ``fixed`` (``--fix``: at the value given), ``excluded`` (outside ``--only``:
#: at 0). Files written before 0.3 have ``excluded`` with ``fixed`` for a ``--fix`` (see
#: :attr:`ParameterEstimate.resolved_status`).
STATUSES: tuple[Status, ...] = ("identified", "absorbed", "held", "fixed", "excluded")
MethodName = Literal["nonlinear", "first-order"]
METHODS: tuple[MethodName, ...] = ("nonlinear", "first-order")
OutlierMode = Literal["flag", "drop", "robust"]
OUTLIER_MODES: tuple[OutlierMode, ...] = ("flag", "drop", "robust")
ValidationKind = Literal["kfold", "holdout", "none"]
VALIDATION_KINDS: tuple[ValidationKind, ...] = ("kfold", "holdout", "none")
ValidationOutcome = Literal["scored", "skipped", "not-run"]
Measured = Literal["tcp", "targets", "none"]
FrameName = Literal["base", "tracker"]
FrameSource = Literal["registration", "joint"]

#: Rows of a pose the outlier limit of files written before ``limit_sigma`` was recorded assumed (their
#: typical pose residual was taken over 3 rows).
LEGACY_OUTLIER_ROWS = 3


def _one_of(value: object, choices: tuple[str, ...], key: str) -> None:
    if value not in choices:
        raise PkmcalError(f"{key}: must be one of {', '.join(choices)}, got {value!r}")


def _series(values: ArrayLike, key: str) -> FloatArray:
    """``values`` as a read-only float array of shape (N,), or an error naming ``key``."""
    try:
        a = np.array(values, dtype=float)
    except (TypeError, ValueError) as exc:
        raise PkmcalError(f"{key}: expected a list of numbers ({exc})") from None
    if a.ndim != 1:
        raise PkmcalError(f"{key}: expected a list of numbers, got an array of shape {a.shape}")
    a.setflags(write=False)
    return a


def _vector3(values: ArrayLike, key: str) -> FloatArray:
    a = _series(values, key)
    if a.shape != (3,):
        raise PkmcalError(f"{key}: expected 3 numbers, got {a.size}")
    return a


# ------------------------------------------------------------------------------------------- parameters
@dataclass(frozen=True)
class ParameterEstimate:
    """One parameter of the model (or of the tracker frame) as identified: a ``parameters[]`` entry.

    Attributes
    ----------
    name : str
        Parameter name in the model's layout (``docs/conventions.md``), e.g. ``"bp11_x"``, ``"frame_rx"``.
    value : float
        Value in ``unit``: what compensation uses. After the first-order method a base parameter's value
        is the identified combination (:attr:`IdentifiabilitySummary.combinations`), absorbed ones are 0.
    unit : str
        ``"mm"``, ``"deg"`` or ``"1"`` (dimensionless: the linear Delta's joint scales).
    std : float or None
        Standard deviation at the stated noise (``unit``); ``None`` unless the parameter was estimated.
    identifiable : bool or None
        In the first-order base (``None``: not in the file).
    estimated : bool or None
        Free in the final fit (``None``: not in the file).
    status : {"identified", "absorbed", "held", "fixed", "excluded"} or None
        See :data:`STATUSES`; ``None`` in files written before statuses (use :attr:`resolved_status`).
    reason : str or None
        Why an excluded or held parameter is not identified.
    absorbed_into : tuple of str or None
        For an absorbed parameter: the base parameters that carry its effect (may be empty).
    fixed : bool
        Held at the value given by ``--fix`` (written only when true).
    std_given_held : float or None
        Tracker-frame rotations only: the std given the held parameters, when ``std`` is the one with every
        identifiable parameter free.
    """

    name: str
    value: float
    unit: str
    std: float | None = None
    identifiable: bool | None = None
    estimated: bool | None = None
    status: Status | None = None
    reason: str | None = None
    absorbed_into: tuple[str, ...] | None = None
    fixed: bool = False
    std_given_held: float | None = None

    def __post_init__(self) -> None:
        if self.status is not None:
            _one_of(self.status, STATUSES, f"parameter {self.name!r} status")
        if self.absorbed_into is not None:
            object.__setattr__(self, "absorbed_into", tuple(self.absorbed_into))

    @property
    def resolved_status(self) -> Status:
        """:attr:`status`; ``fixed`` for an ``excluded`` one with :attr:`fixed` (files written before the
        ``fixed`` status); for files written before statuses: ``identified`` when it has a std, else
        ``absorbed``."""
        if self.status == "excluded" and self.fixed:
            return "fixed"
        if self.status is not None:
            return self.status
        return "identified" if self.std is not None else "absorbed"


def status_text(p: ParameterEstimate, combinations: Mapping[str, str], held: Collection[str] = ()) -> str:
    """The one status of ``p`` in words, as the summary of ``identify`` and the report print it.

    ``combinations``: :attr:`IdentifiabilitySummary.combinations` (an identified parameter that others
    are absorbed into is "identified as" its combination); ``held``: the held parameters (an absorbed
    parameter's direction may be partly a held one's)."""
    st = p.resolved_status
    if st == "identified":
        combo = combinations.get(p.name)
        return f"identified as {combo}" if combo else "identified"
    if st == "absorbed":
        into = [n for n in p.absorbed_into or () if n not in held]
        also = [n for n in p.absorbed_into or () if n in held]
        text = f"absorbed into {', '.join(into)}" if into else "absorbed"
        if also:
            text += f"{' and' if into else ' into'} the held {', '.join(also)}"
        return text if into or also else "absorbed (no effect on these data)"
    if st == "held":
        return f"held at {p.value:g} {p.unit} (weakly determined)"
    if st == "fixed":
        return f"fixed at {p.value:g} {p.unit} (--fix)"
    return f"excluded (not in --only), at {p.value:g} {p.unit}"


@dataclass(frozen=True)
class IdentifiabilitySummary:
    """What the data identify: rank, base, absorbed combinations (first-order analysis of the model's own
    parameters; the tracker frame's separability is in :class:`FrameEstimate`).

    Attributes
    ----------
    rank : int
        Number of identified parameters of the model (key ``rank``): the final fit's free set, each
        standing for its combination.
    n_parameters : int
        Number of parameters of the model (``n_parameters``): 51 for the complete rotary Delta, ...
    base : tuple of str
        The base parameters, each standing for its combination (``base``).
    unidentifiable : tuple of str
        The absorbed parameters (``unidentifiable``).
    no_effect : tuple of str
        Parameters with no effect on the measured quantities (``no_effect``).
    poorly_determined : tuple of str
        Identifiable in principle but determined worse than 1 mm / 0.1 deg (``poorly_determined``).
    combinations : mapping of str to str
        What each base parameter that absorbs others identifies, in words (``combinations``).
    condition_number : float
        Of the scaled base matrix (``condition_number``).
    observability_index : float
        Borm and Menq's O1 (``observability_index``).
    excluded, held : tuple of str or None
        Parameters with status excluded / held (``excluded``, ``held``; ``None`` in files written before
        statuses).
    status_counts : mapping of str to int or None
        Number of parameters of each status (``status_counts``; ``None`` in files written before statuses).
    first_order_rank : int or None
        Numerical rank of the model's free parameters in the first-order analysis at the nominal robot
        (identified and held directions, key ``first_order_rank``); the nonlinear fit may identify more (the
        exact model separates first-order equivalent parameters at the fitted geometry). ``None`` in files
        written before it was recorded.
    """

    rank: int
    n_parameters: int
    base: tuple[str, ...]
    unidentifiable: tuple[str, ...]
    no_effect: tuple[str, ...]
    poorly_determined: tuple[str, ...]
    combinations: Mapping[str, str]
    condition_number: float
    observability_index: float
    excluded: tuple[str, ...] | None = None
    held: tuple[str, ...] | None = None
    status_counts: Mapping[str, int] | None = None
    first_order_rank: int | None = None


@dataclass(frozen=True)
class NonlinearFit:
    """The exact-model fit of the nonlinear method (key ``nonlinear``).

    Attributes
    ----------
    n_free : int
        Parameters estimated by the fit.
    free, held : tuple of str
        The parameters estimated, and those outside the free set (absorbed and held, at their nominal or
        prior value).
    numerical_rank_at_solution : int
        Independent directions of the exact model's Jacobian at the solution (tolerance 1e-8), the ones
        determined worse than 1 mm / 0.1 deg included: it may exceed :attr:`n_free` (those are not fitted).
    convergence : Convergence or None
        How the least-squares runs ended (``None`` when not recorded).
    """

    n_free: int
    free: tuple[str, ...]
    held: tuple[str, ...]
    numerical_rank_at_solution: int
    convergence: Convergence | None = None


# ---------------------------------------------------------------------------------------------- frames
@dataclass(frozen=True, eq=False)
class FrameEstimate:
    """The tracker frame (``--frame tracker``; key ``frame_estimate``).

    Attributes
    ----------
    source : {"registration", "joint"}
        Given by a registration (held), or estimated jointly with the geometry.
    separable, not_separable : tuple of str
        Frame parameters that can / cannot be separated from the geometry with these data.
    warning : str or None
        Why some cannot, when some cannot.
    base_from_tracker_rotation_deg : ndarray, shape (3,)
        Rotation vector of the base-from-tracker transform (deg).
    base_from_tracker_translation_mm : ndarray, shape (3,)
        Its translation (mm).
    parameters : tuple of ParameterEstimate
        The six frame parameters (``frame_rx`` ... ``frame_z``; rotations in deg, translations in mm).
    base_frame_determined : bool or None
        Whether the base frame the calibration defines is the robot's (``None`` in files written before
        it was recorded: see :attr:`determines_base_frame`).
    base_frame_reason : str or None
        Why it is not, when it is not.
    rotation_std_all_free_deg : ndarray, shape (3,) or (0,), or None
        Std of the frame rotations with every identifiable parameter free (empty after a first-order
        fit; ``None`` in files written before it was recorded).
    """

    source: FrameSource
    separable: tuple[str, ...]
    not_separable: tuple[str, ...]
    warning: str | None
    base_from_tracker_rotation_deg: FloatArray
    base_from_tracker_translation_mm: FloatArray
    parameters: tuple[ParameterEstimate, ...]
    base_frame_determined: bool | None = None
    base_frame_reason: str | None = None
    rotation_std_all_free_deg: FloatArray | None = None

    def __post_init__(self) -> None:
        _one_of(self.source, ("registration", "joint"), "frame_estimate.source")
        object.__setattr__(
            self,
            "base_from_tracker_rotation_deg",
            _vector3(self.base_from_tracker_rotation_deg, "frame_estimate.base_from_tracker_rotation_deg"),
        )
        object.__setattr__(
            self,
            "base_from_tracker_translation_mm",
            _vector3(
                self.base_from_tracker_translation_mm, "frame_estimate.base_from_tracker_translation_mm"
            ),
        )
        if self.rotation_std_all_free_deg is not None:
            std = _series(self.rotation_std_all_free_deg, "frame_estimate.rotation_std_all_free_deg")
            if std.size not in (0, 3):
                raise PkmcalError(
                    f"frame_estimate.rotation_std_all_free_deg: expected 3 numbers or none, got {std.size}"
                )
            object.__setattr__(self, "rotation_std_all_free_deg", std)

    @property
    def determines_base_frame(self) -> bool:
        """Whether the calibration's base frame is the robot's: :attr:`base_frame_determined`, or for
        files written before it was recorded, true unless the frame was estimated jointly."""
        if self.base_frame_determined is not None:
            return self.base_frame_determined
        return self.source != "joint"


@dataclass(frozen=True, eq=False)
class RegistrationRecord:
    """The registration of the tracker frame (``--registration``; key ``registration``).

    Attributes
    ----------
    file : str
        The registration file as given.
    points : int
        Number of registration points ``K``.
    residual_rms_mm, residual_max_mm : float
        RMS and largest distance between the fitted and the known base points (mm).
    residuals_mm : ndarray, shape (K,)
        Each point's distance (mm).
    covariance : RegistrationCovariance or None
        Covariance of the six frame parameters (rad, mm); ``None`` in files written before it was recorded.
    """

    file: str
    points: int
    residual_rms_mm: float
    residual_max_mm: float
    residuals_mm: FloatArray
    covariance: RegistrationCovariance | None = None

    def __post_init__(self) -> None:
        res = _series(self.residuals_mm, "registration.residuals_mm")
        if res.size != self.points:
            raise PkmcalError(f"registration: {res.size} residuals_mm values for {self.points} points")
        object.__setattr__(self, "residuals_mm", res)
        cov = self.covariance
        if cov is not None:
            matrix = np.array(cov.matrix, dtype=float)
            about = np.array(cov.rotation_about_mm, dtype=float)
            if matrix.shape != (6, 6):
                raise PkmcalError(f"registration.covariance: expected a 6x6 matrix, got shape {matrix.shape}")
            if about.shape != (3,):
                raise PkmcalError(f"registration.rotation_about_mm: expected 3 numbers, got {about.size}")
            _one_of(cov.sigma_source, ("stated", "residuals"), "registration.sigma_source")


# ------------------------------------------------------------------------------------------ bed plane
#: The surface the heights touched with a bed plane, in words (key ``bed.surface``).
BED_SURFACE = "z_surface(x, y) = z + bed_z + tan(bed_tilt_x) * y - tan(bed_tilt_y) * x"


@dataclass(frozen=True)
class BedEstimate:
    """The bed plane identified with the geometry (``--bed plane``; key ``bed``).

    Attributes
    ----------
    model : str
        ``"plane"``.
    surface : str
        The surface the heights touched, in words (:data:`BED_SURFACE`).
    parameters : tuple of ParameterEstimate
        ``bed_z`` (mm), ``bed_tilt_x`` and ``bed_tilt_y`` (deg), with their status and std.
    """

    model: str
    surface: str
    parameters: tuple[ParameterEstimate, ...]

    def __post_init__(self) -> None:
        _one_of(self.model, ("plane",), "bed.model")
        object.__setattr__(self, "parameters", tuple(self.parameters))


# ------------------------------------------------------------------------------------- data and residuals
@dataclass(frozen=True)
class MeasurementSummary:
    """What was measured and how much.

    Attributes
    ----------
    measured : {"tcp", "targets", "none"}
        TCP positions (and orientations), named plate targets, or no poses at all (heights or distances
        only) (key ``measured``).
    position_only : bool
        No orientation used (``position_only``).
    frame : {"base", "tracker"}
        Frame of the measurements (``frame``).
    n_poses : int
        Poses in the measurement file (``n_poses``; 0 without one).
    n_equations : int
        Equations of the final fit: 3 per point, 3 per orientation, 1 per height, 1 per distance, 1 per
        prior (``n_equations``).
    n_heights, n_distances : int
        Heights and distances used (``n_heights``, ``n_distances``; written when not 0, 0 in files
        without them).
    """

    measured: Measured
    position_only: bool
    frame: FrameName
    n_poses: int
    n_equations: int
    n_heights: int = 0
    n_distances: int = 0

    def __post_init__(self) -> None:
        _one_of(self.measured, ("tcp", "targets", "none"), "measured")
        _one_of(self.frame, ("base", "tracker"), "frame")
        if self.measured == "none" and self.n_poses:
            raise PkmcalError(f"measured: 'none' with {self.n_poses} poses")


@dataclass(frozen=True)
class StatedNoise:
    """The measurement noise the user stated (key ``sigma``): the weights and the scale of every std.

    Attributes
    ----------
    mm : float
        Position noise, std per axis (mm).
    deg : float
        Orientation noise, std per axis (deg).
    height_mm, distance_mm : float or None
        Noise of a height and of a distance (mm; keys ``height_mm``, ``distance_mm``), when heights /
        distances were used.
    """

    mm: float
    deg: float
    height_mm: float | None = None
    distance_mm: float | None = None


@dataclass(frozen=True)
class ResidualStatistics:
    """Residual statistics over all poses (key ``residuals.before`` / ``residuals.after``).

    Attributes
    ----------
    position_rms_mm, position_max_mm : float or None
        RMS and largest position residual component (mm); ``None`` without measured points (heights or
        distances only).
    orientation_rms_deg, orientation_max_deg : float or None
        The same for orientations (deg); ``None`` without orientations.
    height_rms_mm, height_max_mm : float or None
        The same for the heights (mm); ``None`` without heights.
    distance_rms_mm, distance_max_mm : float or None
        The same for the distances (mm); ``None`` without distances.
    """

    position_rms_mm: float | None
    position_max_mm: float | None
    orientation_rms_deg: float | None = None
    orientation_max_deg: float | None = None
    height_rms_mm: float | None = None
    height_max_mm: float | None = None
    distance_rms_mm: float | None = None
    distance_max_mm: float | None = None


@dataclass(frozen=True)
class Residuals:
    """Residuals before (nominal robot) and after identification (key ``residuals``)."""

    before: ResidualStatistics
    after: ResidualStatistics


@dataclass(frozen=True, eq=False)
class PoseResiduals:
    """Per-pose residuals of the final fit, before and after identification (key ``pose_residuals``).

    Attributes
    ----------
    labels : tuple of str
        Pose labels (the ``pose`` column, else the 1-based data row), then, with heights and distances,
        ``"height <label>"`` and ``"distance <label>"``: one entry per observation. Files may also list
        poses dropped from the fit, which have no statistics: see :meth:`statistic_labels`.
    before_sigma, after_sigma : ndarray, shape (N,)
        RMS of each pose's standardised residuals (residual over the stated noise; sigma units).
    before_mm, after_mm : ndarray, shape (N,) or None
        RMS over each pose's measured points of the position residual's length (mm), a height's or a
        distance's residual (mm, absolute); ``None`` in files written before they were recorded.
    """

    labels: tuple[str, ...]
    before_sigma: FloatArray
    after_sigma: FloatArray
    before_mm: FloatArray | None = None
    after_mm: FloatArray | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "labels", tuple(self.labels))
        before = _series(self.before_sigma, "pose_residuals.before_sigma")
        after = _series(self.after_sigma, "pose_residuals.after_sigma")
        if before.shape != after.shape:
            raise PkmcalError(
                f"pose_residuals: {len(self.labels)} labels, {before.size} before_sigma and "
                f"{after.size} after_sigma values do not match"
            )
        object.__setattr__(self, "before_sigma", before)
        object.__setattr__(self, "after_sigma", after)
        if (self.before_mm is None) != (self.after_mm is None):
            raise PkmcalError("pose_residuals: before_mm and after_mm go together (one of them is missing)")
        if self.before_mm is not None and self.after_mm is not None:
            b = _series(self.before_mm, "pose_residuals.before_mm")
            a = _series(self.after_mm, "pose_residuals.after_mm")
            if b.shape != after.shape or a.shape != after.shape:
                raise PkmcalError(
                    f"pose_residuals: {b.size} before_mm and {a.size} after_mm values for {after.size} poses"
                )
            object.__setattr__(self, "before_mm", b)
            object.__setattr__(self, "after_mm", a)

    def statistic_labels(self, dropped: Collection[str] = ()) -> tuple[str, ...]:
        """The labels of the poses that have statistics, in their order, shape (N,).

        Parameters
        ----------
        dropped : collection of str
            Labels of poses left out of the fit (flagged outliers): when :attr:`labels` lists more poses
            than there are statistics, these are taken out.

        Raises
        ------
        PkmcalError
            If the labels and the statistics still do not match.
        """
        labels = self.labels
        n = self.after_sigma.size
        if len(labels) != n:
            out = set(dropped)
            labels = tuple(s for s in labels if s not in out)
        if len(labels) != n:
            raise PkmcalError(
                f"pose_residuals: {len(self.labels)} labels, {self.before_sigma.size} before_sigma and "
                f"{n} after_sigma values do not match"
            )
        return labels


@dataclass(frozen=True, eq=False)
class CovarianceEstimate:
    """Covariance of the estimated parameters at the stated noise, display units (key ``covariance``).

    Attributes
    ----------
    parameters : tuple of str
        The estimated parameters, in matrix order (tracker-frame parameters included when estimated).
    units : tuple of str
        Their units (``"mm"``, ``"deg"``, ``"1"``).
    matrix : ndarray, shape (n, n)
        Covariance (unit_i * unit_j).
    """

    parameters: tuple[str, ...]
    units: tuple[str, ...]
    matrix: FloatArray

    def __post_init__(self) -> None:
        object.__setattr__(self, "parameters", tuple(self.parameters))
        object.__setattr__(self, "units", tuple(self.units))
        n = len(self.parameters)
        try:
            m = np.array(self.matrix, dtype=float)
        except (TypeError, ValueError) as exc:
            raise PkmcalError(f"covariance.matrix: expected a matrix of numbers ({exc})") from None
        if n == 0 and m.size == 0:
            m = m.reshape(0, 0)
        if m.shape != (n, n):
            raise PkmcalError(f"covariance.matrix: expected {n}x{n} for {n} parameters, got shape {m.shape}")
        if len(self.units) != n:
            raise PkmcalError(f"covariance: {len(self.units)} units for {n} parameters")
        m.setflags(write=False)
        object.__setattr__(self, "matrix", m)


# ------------------------------------------------------------------------------------------ the options
@dataclass(frozen=True)
class ParameterPrior:
    """A prior on one parameter (``--prior NAME=VALUE+-STD``), display units.

    Attributes
    ----------
    value, std : float
        Prior value and its standard deviation (the parameter's unit).
    """

    value: float
    std: float


@dataclass(frozen=True)
class FitOptions:
    """The user's prior knowledge (keys ``fixed``, ``priors``, ``only``), display units.

    Attributes
    ----------
    fixed : mapping of str to float
        ``--fix``: parameters held at a known value.
    priors : mapping of str to ParameterPrior
        ``--prior``: pseudo-measurements of parameters.
    only : tuple of str or None
        ``--only``: the parameters identified (``None``: all).
    config : mapping of str to str
        Parameters the robot file's values are known for (:mod:`pkmcal.identification.config_priors`):
        held at the file's value or fitted with a prior from it, and why (key ``config``, written when not
        empty).
    """

    fixed: Mapping[str, float] = field(default_factory=dict)
    priors: Mapping[str, ParameterPrior] = field(default_factory=dict)
    only: tuple[str, ...] | None = None
    config: Mapping[str, str] = field(default_factory=dict)


# ------------------------------------------------------------------------------- outliers and validation
@dataclass(frozen=True)
class FlaggedPose:
    """A pose flagged as an outlier (an ``outliers.poses[]`` entry).

    Attributes
    ----------
    pose : str
        Its label.
    residual_sigma : float
        RMS of its standardised residuals in the fit without the flagged poses (sigma units).
    reason : str
        Why it was flagged, in words.
    """

    pose: str
    residual_sigma: float
    reason: str


@dataclass(frozen=True)
class OutlierCheck:
    """The outlier search (key ``outliers``).

    Attributes
    ----------
    mode : {"flag", "drop", "robust"}
        Flagged poses kept in the fit, left out of it, or down-weighted by a robust loss.
    threshold : float
        A pose is flagged above this many times the typical pose residual.
    poses : tuple of FlaggedPose
        The flagged poses, worst first.
    used_in_fit : bool
        Whether the flagged poses are in the final fit.
    limit_sigma : float or None
        The limit in sigma units (``threshold`` times the typical residual); ``None`` in files written
        before it was recorded (see :meth:`CalibrationRecord.outlier_limit_sigma`).
    """

    mode: OutlierMode
    threshold: float
    poses: tuple[FlaggedPose, ...]
    used_in_fit: bool
    limit_sigma: float | None = None

    def __post_init__(self) -> None:
        _one_of(self.mode, OUTLIER_MODES, "outliers.mode")
        object.__setattr__(self, "poses", tuple(self.poses))


@dataclass(frozen=True, eq=False)
class ValidationPoints:
    """Each held-out point of a validation (key ``validation.per_point``).

    Attributes
    ----------
    poses : tuple of str
        Label of the pose of each point (key ``pose``).
    achieved_mm : ndarray, shape (M,)
        Distance between the measured point and the model's prediction (mm).
    predicted_mm : ndarray, shape (M,)
        What the noise and the model's uncertainty promise: ``sqrt(3 sigma^2 + floor^2)`` (mm).
    """

    poses: tuple[str, ...]
    achieved_mm: FloatArray
    predicted_mm: FloatArray

    def __post_init__(self) -> None:
        object.__setattr__(self, "poses", tuple(self.poses))
        try:
            a = np.array(self.achieved_mm, dtype=float)
            p = np.array(self.predicted_mm, dtype=float)
        except (TypeError, ValueError) as exc:
            raise PkmcalError(f"validation.per_point: expected lists of numbers ({exc})") from None
        if a.ndim != 1 or a.shape != p.shape or len(self.poses) != a.size:
            raise PkmcalError(
                f"validation.per_point: {len(self.poses)} poses, {a.size} achieved_mm and "
                f"{p.size} predicted_mm values do not match"
            )
        a.setflags(write=False)
        p.setflags(write=False)
        object.__setattr__(self, "achieved_mm", a)
        object.__setattr__(self, "predicted_mm", p)


@dataclass(frozen=True, eq=False)
class ValidationScores:
    """The scores of a validation that ran.

    Attributes
    ----------
    folds : int
        Training folds fitted.
    points : int
        Held-out points scored.
    achieved_rms_mm, achieved_max_mm : float
        RMS and largest distance between held-out measured points and their prediction (mm).
    predicted_rms_mm : float
        RMS of what the noise and the model's uncertainty promise (mm).
    floor_rms_mm : float
        RMS of the model's own uncertainty at the points (mm).
    ratio : float
        ``achieved_rms_mm / predicted_rms_mm``: near 1 when the calibration is as good on unseen poses as
        the data promise.
    note : str
        What achieved and predicted mean, in words.
    per_point : ValidationPoints or None
        Each point; ``None`` in files written before it was recorded.
    """

    folds: int
    points: int
    achieved_rms_mm: float
    achieved_max_mm: float
    predicted_rms_mm: float
    floor_rms_mm: float
    ratio: float
    note: str
    per_point: ValidationPoints | None = None


@dataclass(frozen=True, eq=False)
class ValidationResult:
    """Cross-validation on poses not used for the fit (key ``validation``).

    Attributes
    ----------
    kind : {"kfold", "holdout", "none"}
        The validation asked for.
    value : float or None
        Its number of folds ``K`` or held-out fraction; ``None`` for ``"none"``.
    outcome : {"scored", "skipped", "not-run"}
        Ran and scored (:attr:`scores`), skipped (:attr:`skipped_reason`), or not asked for.
    scores : ValidationScores or None
        When scored.
    skipped_reason : str or None
        When skipped: why.
    poses_used : str or None
        Which poses were trained on and scored, in words.
    """

    kind: ValidationKind
    value: float | None
    outcome: ValidationOutcome
    scores: ValidationScores | None = None
    skipped_reason: str | None = None
    poses_used: str | None = None

    def __post_init__(self) -> None:
        _one_of(self.kind, VALIDATION_KINDS, "validation.kind")
        _one_of(self.outcome, ("scored", "skipped", "not-run"), "validation outcome")
        if (self.outcome == "scored") != (self.scores is not None):
            raise PkmcalError("validation: scores are given exactly when the validation was scored")
        if (self.outcome == "skipped") != (self.skipped_reason is not None):
            raise PkmcalError("validation: a reason is given exactly when the validation was skipped")
        if (self.outcome == "not-run") != (self.kind == "none"):
            raise PkmcalError(f"validation: kind {self.kind!r} with outcome {self.outcome!r}")

    @classmethod
    def not_run(cls, poses_used: str | None = None) -> ValidationResult:
        """No validation asked for (``--validate none``)."""
        return cls("none", None, "not-run", poses_used=poses_used)

    @classmethod
    def skipped(
        cls, kind: ValidationKind, value: float, reason: str, poses_used: str | None = None
    ) -> ValidationResult:
        """A validation that could not run, and why."""
        return cls(kind, value, "skipped", skipped_reason=reason, poses_used=poses_used)

    @classmethod
    def scored(
        cls, kind: ValidationKind, value: float, scores: ValidationScores, poses_used: str | None = None
    ) -> ValidationResult:
        """A validation that ran."""
        return cls(kind, value, "scored", scores=scores, poses_used=poses_used)


# ------------------------------------------------------------------------------ verdict and provenance
@dataclass(frozen=True)
class CalibrationWarning:
    """A sanity check that failed (a ``warnings[]`` entry; codes in ``docs/conventions.md``).

    Attributes
    ----------
    code : str
        Kebab-case code, e.g. ``"sigma0-high"``.
    message : str
        What is wrong and what to do.
    """

    code: str
    message: str


@dataclass(frozen=True)
class Provenance:
    """Where a calibration comes from.

    Attributes
    ----------
    measurements : str
        The measurement file as given, or ``"simulation"``, or ``"(none)"`` without poses (key
        ``measurements``).
    pkmcal_version : str or None
        Version that wrote the file (``pkmcal_version``; written by the command line).
    command : tuple of str or None
        The command line (``command``).
    created : str or None
        Creation time, ISO 8601 with its UTC offset (``created``).
    heights, distances : str or None
        The height and distance files as given (``heights``, ``distances``), when used.
    """

    measurements: str
    pkmcal_version: str | None = None
    command: tuple[str, ...] | None = None
    created: str | None = None
    heights: str | None = None
    distances: str | None = None

    def __post_init__(self) -> None:
        if self.command is not None:
            object.__setattr__(self, "command", tuple(self.command))


@dataclass(frozen=True)
class PlanComparison:
    """The measurement plan the data came from (``pkmcal plan``'s summary), its prediction and what the
    calibration achieved against it (key ``plan``; ``identify --plan``).

    The plan predicts the TCP error left after compensation (RMS of its length over a working region, at
    the stated noise, from the information of its poses); the calibration's covariance predicts the same
    quantity at the poses actually measured (:func:`pkmcal.compensation.tcp_standard_deviation` over
    :data:`pkmcal.identification.calibration.WORKSPACE_REPORT_POSES` workspace targets, the measured
    tool). The validation's held-out RMS (:class:`ValidationScores`) is another quantity: measurement
    residuals, noise included.

    Attributes
    ----------
    file : str
        The plan summary (``plan.json``) as given (key ``file``).
    measure : str
        What the plan measures: ``full``, ``positions``, ``targets`` or ``heights``.
    poses : int
        Poses of the plan, the included (already measured) ones counted.
    sigma_mm, sigma_deg : float
        The noise the plan assumed (mm, deg).
    predicted_tcp_rms_mm, predicted_tcp_max_mm : float
        The plan's prediction over its region and all its tools (mm).
    predicted_tool_rms_mm, predicted_tool_max_mm : float
        The plan's prediction with the measured tool alone (mm): the figure comparable with
        :attr:`achieved_tcp_rms_mm`.
    achieved_tcp_rms_mm, achieved_tcp_max_mm : float or None
        The calibration's own predicted TCP error after compensation, RMS and largest 1-sigma value over the
        workspace targets with the measured tool (mm); ``None`` when it could not be computed.
    poses_match : bool or None
        Whether the measured poses are the planned ones (same count, joints within
        :attr:`joint_tolerance`); ``None`` when the plan file holds no joints (count only compared).
    joint_mismatch : float or None
        Largest distance between a planned pose and the nearest measured one, or back (joints' display
        units, Euclidean); ``None`` when not compared.
    joint_unit : str
        Unit of :attr:`joint_mismatch` and :attr:`joint_tolerance` (``deg`` or ``mm``).
    joint_tolerance : float
        Distance below which a measured pose is the planned one.
    """

    file: str
    measure: str
    poses: int
    sigma_mm: float
    sigma_deg: float
    predicted_tcp_rms_mm: float
    predicted_tcp_max_mm: float
    predicted_tool_rms_mm: float
    predicted_tool_max_mm: float
    achieved_tcp_rms_mm: float | None
    achieved_tcp_max_mm: float | None
    poses_match: bool | None
    joint_mismatch: float | None
    joint_unit: str
    joint_tolerance: float

    @property
    def ratio(self) -> float | None:
        """``achieved_tcp_rms_mm / predicted_tool_rms_mm`` (``None`` without the achieved figure)."""
        if self.achieved_tcp_rms_mm is None or not self.predicted_tool_rms_mm > 0:
            return None
        return self.achieved_tcp_rms_mm / self.predicted_tool_rms_mm


# ---------------------------------------------------------------------------------------- the record
@dataclass(frozen=True, eq=False)
class CalibrationRecord:
    """Everything a calibration file holds, typed.

    Attributes
    ----------
    model : str
        The kind's error model (``"complete"``, ``"simplified"``, ...; key ``model``).
    method : {"nonlinear", "first-order"}
        Identification method (``method``).
    measurement : MeasurementSummary
        What was measured.
    parameters : tuple of ParameterEstimate
        Every parameter of the model, in its layout order (``parameters``).
    identifiability : IdentifiabilitySummary
        Rank, base, combinations.
    sigma : StatedNoise
        The stated measurement noise.
    sigma0 : float
        A-posteriori standard deviation of unit weight (near 1 when the residuals match the stated noise).
    residuals : Residuals
        Residual statistics before and after.
    pose_residuals : PoseResiduals
        Per pose.
    covariance : CovarianceEstimate
        Of the estimated parameters.
    options : FitOptions
        ``--fix``, ``--prior``, ``--only``.
    outliers : OutlierCheck
        The outlier search.
    validation : ValidationResult
        The cross-validation.
    provenance : Provenance
        Input file, version, command, creation time.
    nonlinear : NonlinearFit or None
        The exact-model fit (nonlinear method only).
    frame_estimate : FrameEstimate or None
        The tracker frame (``--frame tracker`` only).
    registration : RegistrationRecord or None
        The registration (``--registration`` only).
    bed : BedEstimate or None
        The bed plane (``--bed plane`` only).
    robot : mapping or None
        The robot table as :func:`pkmcal.robots.table.robot_to_dict` writes it (``kind``, ``geometry``,
        ...; read it with :func:`pkmcal.robots.table.robot_from_dict`); ``None`` when the file has none.
    warnings : tuple of CalibrationWarning or None
        The sanity checks that failed (``None`` in files written before the checks).
    verdict : str or None
        One line: ``ok: ...`` or ``check: N warnings (codes)`` (``None`` in files written before it).
    plan : PlanComparison or None
        The measurement plan and its prediction (``identify --plan`` only).
    unknown_keys : mapping of tuple to object
        Keys of the file this version does not know, by their path (``("validation", "extra")``,
        ``("parameters", 3, "extra")``), written back unchanged (forward compatibility).
    """

    model: str
    method: MethodName
    measurement: MeasurementSummary
    parameters: tuple[ParameterEstimate, ...]
    identifiability: IdentifiabilitySummary
    sigma: StatedNoise
    sigma0: float
    residuals: Residuals
    pose_residuals: PoseResiduals
    covariance: CovarianceEstimate
    options: FitOptions
    outliers: OutlierCheck
    validation: ValidationResult
    provenance: Provenance
    nonlinear: NonlinearFit | None = None
    frame_estimate: FrameEstimate | None = None
    registration: RegistrationRecord | None = None
    bed: BedEstimate | None = None
    robot: Mapping[str, Any] | None = None
    warnings: tuple[CalibrationWarning, ...] | None = None
    verdict: str | None = None
    plan: PlanComparison | None = None
    unknown_keys: Mapping[tuple[str | int, ...], Any] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        _one_of(self.method, METHODS, "method")
        object.__setattr__(self, "parameters", tuple(self.parameters))
        if self.warnings is not None:
            object.__setattr__(self, "warnings", tuple(self.warnings))
        names = [p.name for p in self.parameters]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise PkmcalError(f"parameters: {', '.join(dup)} given twice")

    def parameter(self, name: str) -> ParameterEstimate:
        """The entry of parameter ``name`` (the model's, the tracker frame's or the bed plane's)."""
        frame = self.frame_estimate.parameters if self.frame_estimate is not None else ()
        bed = self.bed.parameters if self.bed is not None else ()
        for p in (*self.parameters, *frame, *bed):
            if p.name == name:
                return p
        raise PkmcalError(f"the calibration has no parameter {name!r}")

    @property
    def flagged_poses(self) -> tuple[str, ...]:
        """Labels of the poses flagged as outliers, worst first."""
        return tuple(p.pose for p in self.outliers.poses)

    @property
    def pose_labels(self) -> tuple[str, ...]:
        """Labels of the poses of :attr:`pose_residuals`' statistics, shape (N,) (see
        :meth:`PoseResiduals.statistic_labels`)."""
        return self.pose_residuals.statistic_labels(self.flagged_poses)

    @property
    def validated(self) -> bool:
        """Whether a validation on unseen poses ran and was scored."""
        return self.validation.outcome == "scored"

    def outlier_limit_sigma(self) -> float | None:
        """The outlier limit in sigma units: :attr:`OutlierCheck.limit_sigma`, or for files written before
        it was recorded, ``threshold`` times the typical pose residual after identification as those
        versions computed it (median over poses relative to pure noise over 3 rows, at least 1).

        Returns
        -------
        float or None
            ``None`` when it cannot be told (no poses).
        """
        out = self.outliers
        if out.limit_sigma is not None:
            return float(out.limit_sigma)
        after = self.pose_residuals.after_sigma
        if after.size == 0:
            return None
        k = LEGACY_OUTLIER_ROWS
        typical = max(1.0, float(np.median(after)) / math.sqrt(chi2_median(k) / k))
        return float(out.threshold) * typical


@dataclass(frozen=True)
class IdentifiedModel:
    """What compensation reads from a calibration file (``model``, ``robot``, ``parameters``' name, value
    and unit), from a full file or a minimal one.

    Attributes
    ----------
    model : str
        The kind's error model.
    robot : mapping
        The robot table (:func:`pkmcal.robots.table.robot_from_dict` reads it).
    values : mapping of str to float
        Each parameter's value, display units, in the file's order.
    units : mapping of str to str
        Each parameter's unit (``"mm"``, ``"deg"``, ``"1"``).
    base_frame_determined : bool
        Whether the calibration's base frame is the robot's (see :attr:`FrameEstimate.determines_base_frame`).
    base_frame_reason : str or None
        Why it is not, when the file says.
    verdict : str or None
        The calibration's verdict, when the file has one.
    """

    model: str
    robot: Mapping[str, Any]
    values: Mapping[str, float]
    units: Mapping[str, str]
    base_frame_determined: bool = True
    base_frame_reason: str | None = None
    verdict: str | None = None
