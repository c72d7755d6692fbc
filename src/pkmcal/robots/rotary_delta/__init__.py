"""The rotary Delta (ABB FlexPicker / IRB 360 class): the kind, its complete and classical error models.

Modules: :mod:`~pkmcal.robots.rotary_delta.classical` (the geometry, the virtual-rod model in closed form),
:mod:`~pkmcal.robots.rotary_delta.complete` (the 51 complete errors), :mod:`~pkmcal.robots.rotary_delta.fast`
and :mod:`~pkmcal.robots.rotary_delta.kernels` (the compensation's fast path), and
:mod:`~pkmcal.robots.rotary_delta.workspace` (the pose sampler). This module binds them to the contract
:class:`~pkmcal.robots.base.RobotModel` and exports the kind, :data:`KIND`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from pkmcal.errors import PkmcalError
from pkmcal.params import FloatArray, ParameterLayout, as_points
from pkmcal.robots import rodplate
from pkmcal.robots.base import (
    POSITION_ROWS,
    CompensationMethod,
    Kind,
    Pose,
    Robot,
    RobotModel,
    StudyOption,
    StudySpec,
)
from pkmcal.robots.rotary_delta import classical, complete, fast, workspace
from pkmcal.robots.rotary_delta.classical import LENGTH_FIELDS, DeltaGeometry

NAME = "delta"
JOINT_LAYOUT = ParameterLayout(names=("q1", "q2", "q3"), units=("rad", "rad", "rad"))


def delta_geometry(robot: Robot) -> DeltaGeometry:
    """The :class:`DeltaGeometry` the kinematics use: the robot's dimensions, tool, targets and limits."""
    g: DeltaGeometry = robot.geometry
    return replace(
        g,
        tcp=robot.tool,
        targets=robot.targets,
        name=robot.name,
        serial=robot.serial,
        joint_limits=robot.joint_limits,
    )


def robot_of(geometry: DeltaGeometry) -> Robot:
    """The generic :class:`Robot` of a :class:`DeltaGeometry` (which carries its tool and targets)."""
    return Robot(
        kind=NAME,
        # The dimensions only: the tool, targets, names and limits are the Robot's (one source of truth).
        geometry=replace(geometry, targets=(), name="", serial="", joint_limits=None),
        tool=geometry.tcp,
        targets=geometry.targets,
        name=geometry.name,
        serial=geometry.serial,
        joint_limits=geometry.joint_limits,
    )


class _RotaryDelta(RobotModel):
    kind = NAME
    joints = JOINT_LAYOUT

    def __init__(self, robot: Robot) -> None:
        super().__init__(robot)
        self.geometry = delta_geometry(robot)

    @property
    def characteristic_length(self) -> float:
        """The rod length (mm)."""
        return float(self.geometry.rod_length)

    @classmethod
    def from_geometry(cls, geometry: DeltaGeometry) -> _RotaryDelta:
        """The model of a :class:`DeltaGeometry` (its tool, targets and limits)."""
        return cls(robot_of(geometry))

    def inverse_nominal(self, x: ArrayLike) -> FloatArray:
        """``IPR_S`` in closed form (elbows outward), eq. (29)."""
        return classical.inverse_simplified(x, self.geometry)

    def inverse_jacobian_nominal(self, q: ArrayLike) -> FloatArray:
        """``J_S^m`` of the nominal virtual-rod model, eq. (32)."""
        return classical.inverse_jacobian_simplified(q, self.geometry)

    def workspace_joints(
        self, n: int, rng: np.random.Generator, *, progress: Callable[[float], None] | None = None
    ) -> FloatArray:
        """Uniform in :data:`~pkmcal.robots.rotary_delta.workspace.WORKSPACE_Q_DEG`, well conditioned."""
        return workspace.workspace_joints(self.geometry, n, rng, progress=progress)

    def check_targets(self, x: FloatArray, what: str) -> None:
        """Refuse targets at or above the base plane and non-finite ones."""
        fast.check_targets(as_points(x, "TCP targets"), self.geometry, what)

    def check_joints(self, q: FloatArray, x: FloatArray, what: str) -> None:
        """Refuse joints outside the robot's ``[limits]`` (the fast path's message, in degrees)."""
        fast.check_joint_limits(q, x, self.geometry, what)


class RotaryDeltaComplete(_RotaryDelta):
    """The rotary Delta's 51 complete errors (eq. 20), exact (Newton on the six rod equations)."""

    model = "complete"
    layout = complete.COMPLETE_LAYOUT
    #: Rod ij's length error ``l_ij`` (chain i, rod j).
    rod_length_errors = tuple(f"l{i}{j}" for i in (1, 2, 3) for j in (1, 2))

    def forward_pose(self, q: ArrayLike, dk: ArrayLike | None = None) -> Pose:
        """:func:`~pkmcal.robots.rotary_delta.complete.forward_complete`."""
        sol = complete.forward_complete(q, self.geometry, dk)
        return Pose(tcp=sol.tcp, R=sol.R, extra=sol)

    def sensitivity(
        self, q: ArrayLike, dk: ArrayLike | None = None, *, pose: Pose | None = None
    ) -> FloatArray:
        """``S_C = J_X^-1 J_kC`` (eq. 21), ``(N, 6, 51)``."""
        if pose is None:
            return complete.sensitivity_complete(q, self.geometry, dk)
        # With the forward solution known (the identification's residual gave it), J_X has passed the
        # forward model's condition test: its inverse times J_kC has the error of a solve (the condition
        # number times the rounding) at a fifth of the time.
        JX, Jk, _ = complete.constraint_jacobians(q, self.geometry, dk, pose=pose.extra)
        out: FloatArray = np.linalg.inv(JX) @ Jk
        return out

    def rod_closure(self, q: ArrayLike, pose: Pose, dk: ArrayLike | None = None) -> FloatArray:
        """``|A_ij B_ij| - l_ij`` of the six rods, shape (N, 6) (mm)."""
        p = complete.parts(self.geometry, dk)
        A, _ = complete.rod_ends(as_points(q, "joints q"), p)
        return rodplate.rod_closure(A, pose.tcp, pose.R, p.b, p.tool, p.lengths)

    def inverse_joints(
        self, x: ArrayLike, dk: ArrayLike | None = None, *, q_start: ArrayLike | None = None
    ) -> FloatArray:
        """:func:`~pkmcal.robots.rotary_delta.complete.inverse_complete` (Newton on ``(q, alpha)``)."""
        return complete.inverse_complete(x, self.geometry, dk, q_start=q_start).q

    def compensate(self, x: ArrayLike, dk: ArrayLike, method: CompensationMethod = "exact") -> FloatArray:
        """The fast path (closed form / compiled), :mod:`pkmcal.robots.rotary_delta.fast`."""
        if method == "approx":
            return fast.compensate_approximate(x, self.geometry, dk)
        if method == "exact":
            return fast.compensate_exact(x, self.geometry, dk)
        return super().compensate(x, dk, method)


class RotaryDeltaClassical(_RotaryDelta):
    """The classical 33-error virtual-rod model (Table 1), positions only, in closed form."""

    model = "simplified"
    layout = classical.CLASSICAL_LAYOUT
    pose_rows = POSITION_ROWS

    def forward_pose(self, q: ArrayLike, dk: ArrayLike | None = None) -> Pose:
        """:func:`~pkmcal.robots.rotary_delta.classical.forward_simplified`; the plate never turns."""
        x = classical.forward_simplified(q, self.geometry, dk)
        return Pose(tcp=x, R=np.broadcast_to(np.eye(3), (x.shape[0], 3, 3)).copy())

    def sensitivity(
        self, q: ArrayLike, dk: ArrayLike | None = None, *, pose: Pose | None = None
    ) -> FloatArray:
        """The exact sensitivity of the classical model in the position rows, ``(N, 6, 33)``."""
        S = classical.sensitivity_classical(q, self.geometry, dk)
        out = np.zeros((S.shape[0], 6, S.shape[2]))
        out[:, :3] = S
        return out

    def rod_closure(self, q: ArrayLike, pose: Pose, dk: ArrayLike | None = None) -> FloatArray:
        """The three virtual rods: TCP distance to each sphere centre minus its radius, (N, 3) (mm)."""
        return classical.virtual_rod_closure(q, pose.tcp, self.geometry, dk)

    def inverse_joints(
        self, x: ArrayLike, dk: ArrayLike | None = None, *, q_start: ArrayLike | None = None
    ) -> FloatArray:
        """:func:`~pkmcal.robots.rotary_delta.classical.inverse_simplified`, closed form."""
        return classical.inverse_simplified(x, self.geometry, dk)

    def compensate(self, x: ArrayLike, dk: ArrayLike, method: CompensationMethod = "exact") -> FloatArray:
        """The closed-form ``IPR_S`` with the identified errors: exact for this model (either method)."""
        xa = as_points(x, "TCP targets")
        self.check_targets(xa, "compensation")
        q = classical.inverse_simplified(xa, self.geometry, dk)
        self.check_joints(q, xa, "compensation")
        return q


def read_geometry(table: Mapping[str, Any], source: str) -> DeltaGeometry:
    """The ``[geometry]`` lengths (mm) of a rotary Delta robot file (``tcp`` is read generically)."""
    known = set(LENGTH_FIELDS)
    unknown = sorted(set(table) - known)
    if unknown:
        raise PkmcalError(
            f"{source}: unknown key(s) in [geometry]: {', '.join(unknown)} "
            f"(expected {', '.join(sorted({*known, 'tcp'}))})"
        )
    missing = sorted(known - set(table))
    if missing:
        raise PkmcalError(f"{source}: missing key(s) in [geometry]: {', '.join(missing)}")
    values: dict[str, float] = {}
    for name in LENGTH_FIELDS:
        v = table[name]
        if not isinstance(v, int | float) or isinstance(v, bool):
            raise PkmcalError(f"{source}: geometry.{name} must be a number (mm), got {v!r}")
        if not np.isfinite(v) or abs(v) > 1e6:
            raise PkmcalError(f"{source}: geometry.{name} = {v!r} is not a plausible length (mm)")
        if v <= 0:
            raise PkmcalError(f"{source}: geometry.{name} must be a positive length in mm, got {v!r}")
        values[name] = float(v)
    return DeltaGeometry(**values)  # type: ignore[arg-type]


def write_geometry(geometry: DeltaGeometry) -> dict[str, Any]:
    """The ``[geometry]`` lengths of ``geometry`` (mm), robot-file order."""
    return {k: float(getattr(geometry, k)) for k in LENGTH_FIELDS}


def check_robot(robot: Robot, source: str) -> None:
    """Refuse a robot that cannot be assembled at ``q = 0`` (arms horizontal)."""
    from pkmcal.robots.rotary_delta.workspace import check_assembly

    check_assembly(delta_geometry(robot), source)


def default_robot() -> Robot:
    """The paper's Delta (:class:`DeltaGeometry` defaults, tool 100 mm below the plate)."""
    return robot_of(DeltaGeometry())


KIND = Kind(
    name=NAME,
    geometry_type=DeltaGeometry,
    models={"complete": RotaryDeltaComplete, "simplified": RotaryDeltaClassical},
    read_geometry=read_geometry,
    write_geometry=write_geometry,
    check_robot=check_robot,
    default_robot=default_robot,
    aliases={"classical": "simplified"},
    classical_model="simplified",
    joint_display="deg",
    robot_of=robot_of,
    study=StudySpec(
        command="delta",
        module="pkmcal.studies.rotary_delta",
        help="The paper's comparison on the Delta: no, classical and improved calibration at several tools.",
        title="the Delta",
        options=(
            StudyOption("seed", 0, "Seed of errors, poses and noise."),
            StudyOption("poses", 60, "Identification poses."),
            StudyOption("noise_mm", 0.01, "Position noise, std per axis (mm)."),
            StudyOption("noise_deg", 0.002, "Orientation noise, std per axis (deg)."),
            StudyOption("errors_mm", 0.3, "Std of the length and position errors (mm)."),
            StudyOption("errors_deg", 0.03, "Std of the actuator rotation errors (deg)."),
        ),
    ),
)

__all__ = [
    "KIND",
    "DeltaGeometry",
    "RotaryDeltaClassical",
    "RotaryDeltaComplete",
    "delta_geometry",
    "robot_of",
]
