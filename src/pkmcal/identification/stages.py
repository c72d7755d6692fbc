"""The stages every identification shares: its specification, its problem, and the solve.

:class:`Spec` is what :func:`pkmcal.identification.workflow.identify` was asked (robot, model, noise,
priors, fixed and free parameters); :func:`build_problem` the :class:`~pkmcal.identification.problem.Problem`
of a set of measurements; :func:`solve` the first-order step and the nonlinear fit (:class:`Fit`).
Pure computation.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from pkmcal.data import Measurements
from pkmcal.errors import PkmcalError
from pkmcal.identification.calibration import (
    Method,
    Model,
)
from pkmcal.identification.linear import (
    LinearIdentification,
    identify_linear,
)
from pkmcal.identification.nonlinear import identify_nonlinear
from pkmcal.identification.problem import (
    BED_LAYOUT,
    Prior,
    Problem,
    RigidTransform,
    fit_rigid,
)
from pkmcal.params import FloatArray, ParameterLayout
from pkmcal.robots import as_model, as_robot, get_kind
from pkmcal.robots.base import Robot, RobotModel
from pkmcal.rotations import rotation_vector

Frame = Literal["base", "tracker"]


#: The bed model of heights (:data:`pkmcal.identification.problem.BED_MODELS`).
Bed = Literal["none", "plane"]


@dataclass(frozen=True)
class Spec:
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
    stages: Stages | None = field(default=None, compare=False)
    progress: Callable[[float], None] | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "robot", as_robot(self.robot))

    @property
    def robot_model(self) -> RobotModel:
        """The error model identified, bound to the robot."""
        return as_model(self.robot, self.model)

    def in_span(self, start: float, stop: float) -> Spec:
        """This spec with its nonlinear fits reporting into ``[start, stop]`` of the whole progress."""
        if self.stages is None:
            return self
        return replace(self, progress=self.stages.span(start, stop))


class Stages:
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
FIT_SHARE = 0.4


@dataclass(frozen=True)
class Fit:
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


def build_problem(spec: Spec, m: Measurements) -> tuple[Problem, tuple[int, ...], FloatArray]:
    """The problem, the free columns and the starting vector (fixed values in place)."""
    predicts = spec.robot_model.predicts_orientation
    use_orientation = predicts and m.rotvec is not None and not m.has_targets
    frame0: RigidTransform | None = None
    estimate = False
    if spec.frame == "tracker":
        if spec.registration is not None:
            frame0 = spec.registration
        else:
            frame0 = initial_frame(spec.robot, m)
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


def nominal_problem(robot: Robot, m: Measurements) -> Problem:
    """A problem on the kind's default model (:func:`default_model`), for the nominal robot's points."""
    return Problem(robot, m, default_model(robot).model, False, None, False, 1.0, 1.0)


def initial_frame(robot: Robot, m: Measurements) -> RigidTransform:
    """Rigid fit of the measured points (tracker frame) to the nominal model's points (base frame)."""
    probe = nominal_problem(robot, m)
    pose, points, measured, _ = probe.point_rows()
    nominal = probe.predicted_points(probe.forward(np.zeros(probe.model_layout.size)), pose, points)
    T, _ = fit_rigid(nominal, measured)
    return T


def default_model(robot: Robot) -> RobotModel:
    """The kind's default (first, complete) error model bound to ``robot``: the nominal robot that the
    sanity checks, the initial tracker frame and the expected rank compare with, whatever model is
    identified (its exact forward model at zero errors)."""
    kind = get_kind(robot.kind)
    return kind.model(robot, next(iter(kind.models)))


def deferred_names(sub: ParameterLayout) -> tuple[str, ...]:
    """The bed plane's parameters among ``sub``: taken into the base after the robot's."""
    return tuple(n for n in BED_LAYOUT.names if n in sub.names)


def sub_layout(lay: ParameterLayout, allowed: tuple[int, ...]) -> ParameterLayout:
    return ParameterLayout(
        names=tuple(lay.names[j] for j in allowed), units=tuple(lay.units[j] for j in allowed)
    )


def solve(
    spec: Spec,
    m: Measurements,
    loss: str = "linear",
    warm: Fit | None = None,
    about: Fit | None = None,
) -> Fit:
    """First-order identification, then (nonlinear method) the exact fit.

    With ``warm`` (a fit of the same robot on more poses), the nonlinear fit starts from its solution and
    there is no first-order step (the fit's ``linear`` is then its nonlinear result: the validation folds,
    the only users, need the final fit alone). With ``about`` (a fit of the same robot),
    the first-order step is linearised about its solution instead of the nominal robot (one Gauss-Newton
    step from there: the outlier search uses it, free of the linearisation error of the nominal start).
    """
    problem, allowed, start = build_problem(spec, m)
    idx = list(allowed)
    sub = sub_layout(problem.layout, allowed)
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
        linear = identify_linear(jacobian(p0), residual(p0), sub, sig, units, deferred=deferred_names(sub))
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
    return Fit(problem, allowed, start, final if linear is None else linear, final, embed(p), problem.frame)


def touch_kinds(m: Measurements) -> list[str]:
    """What each set of :func:`touch_joint_sets` is: ``"height"``, ``"distance"`` (its ends a, b)."""
    return (["height"] if m.heights is not None else []) + (
        ["distance"] * 2 if m.distances is not None else []
    )


def touch_joint_sets(m: Measurements) -> list[tuple[str, FloatArray, tuple[str, ...]]]:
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


def joint_unit_words(robot: Robot) -> str:
    """How the measurement files give the kind's joints: ``"degrees"`` or ``"mm"``."""
    return "degrees" if get_kind(robot.kind).joint_display == "deg" else "mm"
