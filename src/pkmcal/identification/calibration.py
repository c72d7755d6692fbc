"""Calibration of a robot of any kind: the identified robot, its compensation, and its file.

Pure computation (no files): :mod:`pkmcal.cli` reads and writes. A :class:`Calibration` is what
``pkmcal identify`` writes and ``pkmcal compensate`` reads: the identified robot, and its record
(:class:`~pkmcal.identification.result.CalibrationRecord`, what the calibration file holds). The file's keys
are known to :mod:`pkmcal.io.calibration_file` only; :func:`calibration_from_record`,
:func:`calibration_from_model` (and :func:`pkmcal.io.calibration_file.calibration_from_dict`) check what
it read against the kind's model. Identification itself is in :mod:`pkmcal.identification.workflow`,
simulation in :mod:`pkmcal.simulation` (re-exported here for old callers). Written once against the contract
:class:`pkmcal.robots.base.RobotModel`: no kind is imported.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from pkmcal.compensation import tcp_standard_deviation
from pkmcal.errors import PkmcalError
from pkmcal.identification.linear import LinearIdentification
from pkmcal.identification.registration import registration_info, registration_tcp_variance
from pkmcal.identification.result import CalibrationRecord, IdentifiedModel
from pkmcal.params import FloatArray, ParameterLayout
from pkmcal.robots import as_model, as_robot, get_kind, kinds
from pkmcal.robots.base import COMPENSATION_METHODS, CompensationMethod, Robot, RobotModel
from pkmcal.simulation import random_errors as random_errors
from pkmcal.simulation import simulate_measurements as simulate_measurements
from pkmcal.simulation import workspace_joints as workspace_joints

#: A model name of the robot's kind (``"complete"``, ``"simplified"``, ``"classical"``, ...).
Model = str

#: Default measurement noise assumed by identification when none is given.
DEFAULT_SIGMA_MM = 0.01
DEFAULT_SIGMA_DEG = 0.002

Method = Literal["first-order", "nonlinear"]
METHODS: tuple[Method, ...] = ("first-order", "nonlinear")

__all__ = [
    "COMPENSATION_METHODS",
    "DEFAULT_SIGMA_DEG",
    "DEFAULT_SIGMA_MM",
    "MAX_CALIBRATION_VALUE",
    "METHODS",
    "WORKSPACE_REPORT_POSES",
    "Calibration",
    "CompensationMethod",
    "Method",
    "Model",
    "WorkspaceError",
    "calibration_from_model",
    "calibration_from_record",
    "calibration_workspace_error",
    "random_errors",
    "simulate_measurements",
    "workspace_joints",
]


def _geometry_table(robot: Robot) -> dict[str, Any]:
    """The robot's nominal geometry as its kind writes it (the ``[geometry]`` table without the tool)."""
    return dict(get_kind(robot.kind).write_geometry(robot.geometry))


def _value_text(v: object) -> str:
    if isinstance(v, int | float) and not isinstance(v, bool):
        return f"{v:g} mm"
    return repr(v)


def robot_differences(calibrated: Robot, other: Robot) -> list[str]:
    """What differs between the nominal robot of a calibration and ``other`` (the tool may differ).

    Compares the kinds, then the kind's ``[geometry]`` table (lengths in mm), key by key; the tool, the
    plate targets, the name and the joint limits are not the nominal geometry.
    """
    if other.kind != calibrated.kind:
        return [f"kind {calibrated.kind!r} in the calibration, {other.kind!r} in the robot file"]
    a, b = _geometry_table(calibrated), _geometry_table(other)
    return [
        f"{key} {_value_text(a.get(key))} in the calibration, {_value_text(b.get(key))} in the robot file"
        for key in dict.fromkeys([*a, *b])
        if a.get(key) != b.get(key)
    ]


@dataclass(frozen=True)
class Calibration:
    """An identified robot: what ``identify`` writes and ``compensate`` uses.

    Attributes
    ----------
    model : str
        The kind's error model, canonical name (the rotary Delta: ``"complete"`` 51 errors or
        ``"simplified"``, the classical 33-error virtual-rod model; an alias given is stored resolved).
    robot : Robot
        Nominal robot (geometry, tool, targets, limits) the errors refer to. A
        :class:`~pkmcal.robots.base.RobotModel` or a kind's geometry that carries its tool (a
        ``DeltaGeometry``) is accepted and stored as its :class:`~pkmcal.robots.base.Robot`.
    dk : ndarray, shape (n,)
        Identified errors in the layout of ``model`` (internal units: mm, rad, 1): base values in place,
        zero elsewhere.
    identification : LinearIdentification or None
        The full result (``None`` for a calibration read back from a file).
    record : CalibrationRecord or None
        Everything the calibration file holds: parameters with their std, identifiability, residuals,
        outliers, validation, frame, provenance, warnings and verdict (``cal.record.identifiability.rank``).
        ``None`` for a calibration made from errors alone or read from a minimal file (``model``, ``robot``,
        ``parameters``). Its model must be ``model``.
    frame_shift : str or None
        Why the calibration's base frame is not the robot's (a tracker frame estimated without a
        registration), ``None`` when it is: :meth:`check_frame` refuses base-frame targets then. With a
        ``record``, taken from its frame estimate
        (:attr:`~pkmcal.identification.result.FrameEstimate.determines_base_frame`).
    """

    model: Model
    robot: Robot
    dk: FloatArray
    identification: LinearIdentification | None = field(default=None, repr=False)
    record: CalibrationRecord | None = field(default=None, repr=False)
    frame_shift: str | None = field(default=None, repr=False)
    #: The error model bound to ``robot`` (set from ``robot`` and ``model``).
    robot_model: RobotModel = field(init=False, repr=False, compare=False)
    #: The last robot given to :meth:`compensate` and the model bound to it (checked once: both are
    #: immutable), so that a loop over single targets does not rebuild them at every call.
    _last_bound: list[tuple[object, RobotModel]] = field(
        default_factory=list, init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        robot = as_robot(self.robot)
        name = get_kind(robot.kind).model_name(self.model)
        bound = as_model(robot, name)
        object.__setattr__(self, "robot", robot)
        object.__setattr__(self, "model", name)
        object.__setattr__(self, "robot_model", bound)
        object.__setattr__(self, "dk", bound.layout.error_vector(self.dk, "identified errors dk"))
        rec = self.record
        if rec is not None:
            if rec.model != name:
                raise PkmcalError(f"the calibration record is of the {rec.model} model, not {name}")
            fe = rec.frame_estimate
            shift = None
            if fe is not None and not fe.determines_base_frame:
                shift = fe.base_frame_reason or FRAME_SHIFT_REASON
            object.__setattr__(self, "frame_shift", shift)

    @property
    def layout(self) -> ParameterLayout:
        """Layout of ``dk``."""
        return self.robot_model.layout

    @property
    def geometry(self) -> Any:
        """The kind's geometry object of the robot (with its tool), for old callers."""
        return self.robot_model.geometry

    def check_robot(self, robot: object) -> None:
        """Raise unless ``robot`` (a Robot, a model or a kind's geometry) is the robot of this calibration
        (any tool), naming what differs."""
        differ = robot_differences(self.robot, as_robot(robot))
        if differ:
            raise PkmcalError(
                "the robot's nominal geometry differs from the one the calibration was identified for: "
                f"{'; '.join(differ)}; only the tool (tcp) may change"
            )

    def check_frame(self) -> None:
        """Raise unless this calibration's base frame is the robot's (see ``accept_frame_shift`` and
        :attr:`frame_shift`)."""
        if self.frame_shift is not None:
            raise PkmcalError(
                "this calibration cannot compensate targets given in the base frame: "
                f"{self.frame_shift}. "
                "Identify again with a registration (--registration), or accept the shift "
                "(--accept-frame-shift) if the targets do not depend on where the base frame is"
            )

    def compensate(
        self,
        targets: ArrayLike,
        robot: object | None = None,
        *,
        method: CompensationMethod = "exact",
        accept_frame_shift: bool = False,
    ) -> FloatArray:
        """Corrected joints for TCP targets.

        Parameters
        ----------
        targets : array_like, shape (N, n_op)
            TCP targets (mm), base frame, for the tool of ``robot`` (``n_op`` = 3 for the Deltas).
        robot : Robot, RobotModel or a kind's geometry, optional
            The robot as it is now: same nominal geometry as at identification, any tool (and its joint
            limits). A tool change needs no new calibration. Defaults to the robot at identification.
        method : {"exact", "approx"}
            ``"exact"`` (default): the exact inverse of the identified robot (Newton on its complete
            equations, from the approximation). ``"approx"``: the paper's approximated ``IPR_C`` (eqs.
            29-33). A classical virtual-rod model is compensated by its own closed-form inverse, exact for
            it, either way. The kind's model does it (:meth:`~pkmcal.robots.base.RobotModel.compensate`:
            the rotary Delta's fast path).
        accept_frame_shift : bool
            Compensate even when the calibration's base frame is not the robot's (tracker frame
            estimated without a registration: see :meth:`check_frame`).

        Returns
        -------
        q : ndarray, shape (N, n_q)
            Joint values in the kind's internal units (rad or mm).

        Raises
        ------
        PkmcalError
            Another robot, a base frame not determined (unless accepted), a target out of reach (for the
            rotary Delta: above the base), at a singular pose, or needing joints outside the robot's joint
            limits.
        """
        if method not in COMPENSATION_METHODS:
            raise PkmcalError(f"method must be one of {', '.join(COMPENSATION_METHODS)}, got {method!r}")
        model = self._bound_to(robot)
        if not accept_frame_shift:
            self.check_frame()
        x = np.asarray(targets, dtype=float)
        n_op = model.operational.size
        if x.ndim != 2 or x.shape[1] != n_op:
            raise PkmcalError(f"targets must have shape (N, {n_op}), got {x.shape}")
        return model.compensate(x, self.dk, method)

    def _bound_to(self, robot: object | None) -> RobotModel:
        """The identified model bound to ``robot`` (checked with :meth:`check_robot`), or to the robot at
        identification for ``None``."""
        if robot is None:
            return self.robot_model
        if self._last_bound and self._last_bound[0][0] is robot:
            return self._last_bound[0][1]
        now = as_robot(robot)
        self.check_robot(now)
        model = self.robot_model if now == self.robot else self.robot_model.with_robot(now)
        self._last_bound[:] = [(robot, model)]
        return model


#: Largest error value (display units) a calibration file may hold: beyond it the file is damaged.
MAX_CALIBRATION_VALUE = 1e6
#: :attr:`Calibration.frame_shift` of a frame estimate that does not say why its base frame is shifted.
FRAME_SHIFT_REASON = "its base frame was estimated with the geometry"


def _model_names() -> list[str]:
    """Every registered kind's model names (canonical), in registration order."""
    return list(dict.fromkeys(m for k in kinds() for m in get_kind(k).models))


def calibration_from_model(
    identified: IdentifiedModel, source: str = "calibration", record: CalibrationRecord | None = None
) -> Calibration:
    """The calibration of what compensation reads from a file
    (:func:`pkmcal.io.calibration_file.read_identified_model`), checked against its kind's model.

    Parameters
    ----------
    identified : IdentifiedModel
        Model name, robot table, each parameter's value and unit (display units).
    source : str
        Named in errors (the file).
    record : CalibrationRecord, optional
        The full record of the same file, kept as :attr:`Calibration.record`.

    Returns
    -------
    Calibration
        With ``frame_shift`` from the file's frame estimate.

    Raises
    ------
    PkmcalError
        Naming ``source``: a model no kind has, a robot table that does not read
        (:func:`pkmcal.robots.table.robot_from_dict`), a model of another kind, a parameter that is not
        one of the model's, in another unit or beyond :data:`MAX_CALIBRATION_VALUE`, a parameter missing.
    """
    from pkmcal.robots.table import robot_from_dict

    model = identified.model
    known = _model_names()
    if model not in known:
        raise PkmcalError(f"{source}: model must be one of {', '.join(known)}, got {model!r}")
    robot = as_robot(robot_from_dict(dict(identified.robot), source=f"{source} (robot)"))
    kind = get_kind(robot.kind)
    if model not in kind.models:
        raise PkmcalError(
            f"{source}: model must be one of {', '.join(kind.models)} for a {kind.name} robot, got {model!r}"
        )
    layout = kind.models[model].layout
    for k, (name, value) in enumerate(identified.values.items()):
        if name not in layout.names:
            raise PkmcalError(
                f"{source}: parameters[{k}] has name {name!r}, which is not a parameter of the {model} model"
            )
        if not np.isfinite(value):
            raise PkmcalError(f"{source}: parameter {name!r} has value {value!r}, expected a finite number")
        unit = identified.units[name]
        i = layout.index(name)
        if unit != layout.display_units[i]:
            raise PkmcalError(
                f"{source}: parameter {name!r} has unit {unit!r}, expected {layout.display_units[i]!r}"
            )
        if abs(value) > MAX_CALIBRATION_VALUE:
            raise PkmcalError(
                f"{source}: parameter {name!r} = {value!r} {unit} is not a plausible error "
                f"(at most {MAX_CALIBRATION_VALUE:g} {unit} in size)"
            )
    missing = [n for n in layout.names if n not in identified.values]
    if missing:
        raise PkmcalError(f"{source}: parameters missing: {', '.join(missing)}")
    dk = layout.from_display(np.array([identified.values[n] for n in layout.names]))
    shift = None
    if not identified.base_frame_determined:
        shift = identified.base_frame_reason or FRAME_SHIFT_REASON
    return Calibration(model=model, robot=robot, dk=dk, identification=None, record=record, frame_shift=shift)


def calibration_from_record(record: CalibrationRecord, source: str = "calibration") -> Calibration:
    """The calibration of a record (:func:`pkmcal.io.calibration_file.read_calibration`, or
    :attr:`Calibration.record`), checked against its kind's model as :func:`calibration_from_model`.

    Raises
    ------
    PkmcalError
        As :func:`calibration_from_model`, and for a record without a robot table.
    """
    if record.robot is None:
        raise PkmcalError(f"{source}: missing key 'robot' (is this a pkmcal calibration file?)")
    identified = IdentifiedModel(
        model=record.model,
        robot=record.robot,
        values={p.name: p.value for p in record.parameters},
        units={p.name: p.unit for p in record.parameters},
    )
    return calibration_from_model(identified, source, record=record)


#: Evaluation targets of :func:`calibration_workspace_error` (seeded: the same for every report).
WORKSPACE_REPORT_POSES = 400


@dataclass(frozen=True)
class WorkspaceError:
    """TCP error of a calibrated robot over its workspace, before and after compensation.

    Attributes
    ----------
    targets : ndarray, shape (K, 3)
        TCP targets (mm), base frame: the nominal robot's TCP at joints spread over the workspace.
    before_mm : ndarray, shape (K,)
        Distance (mm) between each target and the TCP of the identified robot when it is driven with the
        nominal joints of the target: the error the calibration removes, as the calibration estimates it.
    after_sd_mm : ndarray, shape (K,)
        Predicted 1-sigma TCP error (RMS of the position error norm, mm) after compensation, from the
        covariance of the estimated parameters at the stated noise (:func:`pkmcal.compensation.
        tcp_standard_deviation`): what the uncertainty of the identification leaves.
    compensated : bool
        Whether ``after_sd_mm`` is evaluated at the compensated joints (``False``: at the nominal joints,
        because the calibration refused to compensate these targets).
    """

    targets: FloatArray
    before_mm: FloatArray
    after_sd_mm: FloatArray
    compensated: bool


def _joints_within_limits(robot: Robot, n: int, rng: np.random.Generator) -> FloatArray:
    """``n`` workspace joints (internal units) inside ``robot.joint_limits`` (all of them when it has
    none), from the kind's sampler (:func:`pkmcal.simulation.workspace_joints`)."""
    if robot.joint_limits is None:
        return workspace_joints(robot, n, rng)
    lo, hi = np.array(robot.joint_limits, dtype=float).T
    out = np.empty((0, lo.size))
    for _ in range(20):
        q = workspace_joints(robot, n, rng)
        out = np.concatenate([out, q[np.all((q >= lo) & (q <= hi), axis=1)]])[:n]
        if out.shape[0] == n:
            return out
    raise PkmcalError(
        f"fewer than {n} of the workspace joints pkmcal samples (the kind's sampler, "
        f"{type(as_model(robot)).__name__}.workspace_joints) are within the robot's joint limits"
    )


def calibration_workspace_error(
    calibration: Calibration, n_targets: int = WORKSPACE_REPORT_POSES, seed: int = 0
) -> WorkspaceError:
    """TCP error over the workspace before and after compensation, from a calibration alone.

    The joints are spread over the workspace as in simulation (:func:`pkmcal.simulation.workspace_joints`,
    seeded), within the robot's joint limits when it has them, with the robot's tool. Any kind: the
    calibration's own model predicts (:attr:`Calibration.robot_model`). (Also importable from
    :mod:`pkmcal.studies.rotary_delta`, where it was first written.)

    The predicted error after compensation (``after_sd_mm``) includes the uncertainty of the estimated
    robot parameters (``record.covariance``, at the compensated joints) and, when the calibration records
    it, that of the registration that defines its base frame (``record.registration.covariance``,
    :func:`pkmcal.identification.registration.registration_tcp_variance`, at the targets): the two are
    independent and their variances add. A calibration without a record predicts no error after
    compensation (zeros). It does not include the robot's repeatability, model errors beyond the
    calibration's model, or the accuracy of the targets. Calibrations written before the registration's
    covariance was recorded give the robot parameters' term only.

    Parameters
    ----------
    calibration : Calibration
        An identified robot, e.g. read back with
        :func:`pkmcal.io.calibration_file.calibration_from_dict`;
        its ``record.covariance`` (parameters in display units) gives the prediction after compensation.
    n_targets : int
    seed : int

    Returns
    -------
    WorkspaceError

    Raises
    ------
    PkmcalError
        If the covariance has non-finite values, the registration's covariance is not a finite 6x6
        matrix, or too few workspace joints are within the robot's joint limits.
    """
    model = calibration.robot_model
    lay = calibration.layout
    q = _joints_within_limits(calibration.robot, n_targets, np.random.default_rng(seed))
    dk = calibration.dk
    x = model.forward_pose(q).tcp
    before = np.linalg.norm(model.forward_pose(q, dk).tcp - x, axis=1)
    rec = calibration.record
    names = [] if rec is None else list(rec.covariance.parameters)
    matrix = np.zeros((0, 0)) if rec is None else rec.covariance.matrix
    # Parameters of the robot only (a tracker frame, if estimated, moves no TCP in the base frame).
    keep = [k for k, s in enumerate(names) if s in lay.names]
    idx = tuple(lay.index(names[k]) for k in keep)
    scale = lay.display_scale()[list(idx)]
    C = matrix[np.ix_(keep, keep)] / np.outer(scale, scale)
    if not np.all(np.isfinite(C)):
        raise PkmcalError("calibration: the covariance matrix has non-finite values")
    try:
        q_c = calibration.compensate(model.forward_operational(q))  # the targets (a HEXA's: full poses)
        compensated = True
    except PkmcalError:
        q_c, compensated = q, False
    after: FloatArray = tcp_standard_deviation(model, q_c, dk, idx, C) if idx else np.zeros(n_targets)
    reg = None if rec is None else rec.registration
    frame = None
    if reg is not None and reg.covariance is not None:
        frame = registration_tcp_variance(registration_info(reg.covariance), x)
    if frame is not None:
        after = np.sqrt(after**2 + frame)
    return WorkspaceError(targets=x, before_mm=before, after_sd_mm=after, compensated=compensated)
