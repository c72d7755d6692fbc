"""The linear Delta (3D printers, linear pick-and-place): the kind, its complete and classical models.

Modules: :mod:`~pkmcal.robots.linear_delta.complete` (geometry, the 54 complete errors, closed-form nominal
inverse and first-order compensation) and :mod:`~pkmcal.robots.linear_delta.classical` (the firmware's
virtual-rod model). This module binds them to the contract :class:`~pkmcal.robots.base.RobotModel` and
exports the kind, :data:`KIND`. Conventions: docs/conventions.md, "The linear Delta".
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import replace
from typing import Any, ClassVar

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
from pkmcal.robots.linear_delta import classical, complete
from pkmcal.robots.linear_delta.complete import JOINT_LAYOUT, LinearDeltaGeometry

NAME = "linear_delta"


def linear_geometry(robot: Robot) -> LinearDeltaGeometry:
    """The :class:`LinearDeltaGeometry` the kinematics use, with the robot's tool as its nozzle."""
    g: LinearDeltaGeometry = robot.geometry
    return g if g.tcp == robot.tool else replace(g, tcp=robot.tool)


class _LinearDelta(RobotModel):
    kind = NAME
    joints = JOINT_LAYOUT

    def __init__(self, robot: Robot) -> None:
        super().__init__(robot)
        self.geometry = linear_geometry(robot)

    @property
    def characteristic_length(self) -> float:
        """The rod length (mm)."""
        return float(self.geometry.rod_length)

    @classmethod
    def from_geometry(cls, geometry: LinearDeltaGeometry) -> _LinearDelta:
        """The model of a :class:`LinearDeltaGeometry` (its nozzle as the tool)."""
        return cls(Robot(kind=NAME, geometry=geometry, tool=geometry.tcp))

    def inverse_nominal(self, x: ArrayLike) -> FloatArray:
        """The firmware's closed-form inverse at the nominal geometry, eq. (29)."""
        return complete.inverse_nominal(x, self.geometry)

    def inverse_jacobian_nominal(self, q: ArrayLike) -> FloatArray:
        """``J_S^m`` of the nominal virtual rods, eq. (32)."""
        return complete.inverse_jacobian_nominal(q, self.geometry)

    def workspace_joints(
        self, n: int, rng: np.random.Generator, *, progress: Callable[[float], None] | None = None
    ) -> FloatArray:
        """Well-conditioned poses spread over the print cylinder."""
        q = complete.workspace_joints(self.geometry, n, rng)
        if progress is not None:
            progress(1.0)
        return q

    def check_targets(self, x: FloatArray, what: str) -> None:
        """Refuse non-finite targets (the closed forms name a target out of reach)."""
        as_points(x, "nozzle targets")


class LinearDeltaComplete(_LinearDelta):
    """The linear Delta's 54 complete errors, exact (Newton on the six rod equations)."""

    model = "complete"
    layout = complete.COMPLETE_LAYOUT
    #: Rod ij's length error ``l_ij`` (chain i, rod j).
    rod_length_errors = tuple(f"l{i}{j}" for i in (1, 2, 3) for j in (1, 2))

    def forward_pose(self, q: ArrayLike, dk: ArrayLike | None = None) -> Pose:
        """:func:`~pkmcal.robots.linear_delta.complete.forward_pose`."""
        sol = complete.forward_pose(q, self.geometry, dk)
        return Pose(tcp=sol.tcp, R=sol.R, extra=sol)

    def sensitivity(
        self, q: ArrayLike, dk: ArrayLike | None = None, *, pose: Pose | None = None
    ) -> FloatArray:
        """``S_C`` by the implicit-function theorem on the rod equations (eq. 21), ``(N, 6, 54)``."""
        known = None if pose is None else pose.extra
        return complete.sensitivity_complete(q, self.geometry, dk, pose=known)

    def rod_closure(self, q: ArrayLike, pose: Pose, dk: ArrayLike | None = None) -> FloatArray:
        """``|A_ij B_ij| - l_ij`` of the six rods, shape (N, 6) (mm)."""
        p = complete.parts(self.geometry, dk)
        A, _ = complete.rod_ends(as_points(q, "joints q"), p)
        return rodplate.rod_closure(A, pose.tcp, pose.R, p.b, p.tool, p.lengths)

    def inverse_joints(
        self, x: ArrayLike, dk: ArrayLike | None = None, *, q_start: ArrayLike | None = None
    ) -> FloatArray:
        """:func:`~pkmcal.robots.linear_delta.complete.inverse_joints` (Newton on ``(q, alpha)``)."""
        return complete.inverse_joints(x, self.geometry, dk, q_start=q_start).q

    def compensate(self, x: ArrayLike, dk: ArrayLike, method: CompensationMethod = "exact") -> FloatArray:
        """``"approx"``: the paper's eqs. 29-33 in closed form (>= 1e6 targets/s); ``"exact"``: Newton from
        it.
        """
        if method == "approx":
            xa = as_points(x, "nozzle targets")
            q = complete.compensate_first_order(xa, self.geometry, dk)
            self.check_joints(q, xa, "approximate compensation")
            return q
        if method == "exact":
            xa = as_points(x, "nozzle targets")
            q0 = complete.compensate_first_order(xa, self.geometry, dk)
            q = self.inverse_joints(xa, dk, q_start=q0)
            self.check_joints(q, xa, "compensation")
            return q
        return super().compensate(x, dk, method)


class LinearDeltaClassical(_LinearDelta):
    """The firmware's virtual-rod model (per tower: endstop, angle, radius, rod), positions only."""

    model = "classical"
    layout: ClassVar[ParameterLayout] = classical.CLASSICAL_LAYOUT
    pose_rows = POSITION_ROWS
    tilt: ClassVar[bool] = False

    def forward_pose(self, q: ArrayLike, dk: ArrayLike | None = None) -> Pose:
        """:func:`~pkmcal.robots.linear_delta.classical.forward_classical`; the effector never turns."""
        x = classical.forward_classical(q, self.geometry, dk, tilt=self.tilt)
        return Pose(tcp=x, R=np.broadcast_to(np.eye(3), (x.shape[0], 3, 3)).copy())

    def sensitivity(
        self, q: ArrayLike, dk: ArrayLike | None = None, *, pose: Pose | None = None
    ) -> FloatArray:
        """The exact sensitivity of the classical model in the position rows, ``(N, 6, n)``."""
        S = classical.sensitivity_classical(q, self.geometry, dk, tilt=self.tilt)
        out = np.zeros((S.shape[0], 6, S.shape[2]))
        out[:, :3] = S
        return out

    def rod_closure(self, q: ArrayLike, pose: Pose, dk: ArrayLike | None = None) -> FloatArray:
        """The three virtual rods: effector centre to each virtual carriage minus its length, (N, 3) (mm)."""
        cols = classical.columns(self.geometry, dk, tilt=self.tilt)
        M = cols.carriages(as_points(q, "joints q"))
        centre = as_points(pose.tcp, "nozzle") - cols.tool
        out: FloatArray = np.linalg.norm(centre[:, None, :] - M, axis=-1) - cols.lengths
        return out

    def inverse_joints(
        self, x: ArrayLike, dk: ArrayLike | None = None, *, q_start: ArrayLike | None = None
    ) -> FloatArray:
        """:func:`~pkmcal.robots.linear_delta.classical.inverse_classical`, closed form per tower."""
        return classical.inverse_classical(x, self.geometry, dk, tilt=self.tilt)

    def compensate(self, x: ArrayLike, dk: ArrayLike, method: CompensationMethod = "exact") -> FloatArray:
        """The closed-form inverse with the identified errors: exact for this model (either method)."""
        xa = as_points(x, "nozzle targets")
        q = self.inverse_joints(xa, dk)
        self.check_joints(q, xa, "compensation")
        return q


class LinearDeltaClassicalTilt(LinearDeltaClassical):
    """The classical model with the towers' tilt (two small rotations per tower), as some firmware has."""

    model = "classical-tilt"
    layout = classical.CLASSICAL_TILT_LAYOUT
    tilt = True


def read_geometry(table: Mapping[str, Any], source: str) -> LinearDeltaGeometry:
    """The ``[geometry]`` table (mm) of a linear Delta robot file (``tcp`` is read generically)."""
    return LinearDeltaGeometry.from_dict({**table, "tcp": [0.0, 0.0, 0.0]}, source)


def write_geometry(geometry: LinearDeltaGeometry) -> dict[str, Any]:
    """The ``[geometry]`` lengths of ``geometry`` (mm)."""
    return {k: v for k, v in geometry.to_dict().items() if k != "tcp"}


def check_robot(robot: Robot, source: str) -> None:
    """Refuse a printer whose nominal inverse fails at the centre of the bed."""
    g = linear_geometry(robot)
    try:
        complete.inverse_nominal(np.zeros((1, 3)), g)
    except PkmcalError as exc:
        raise PkmcalError(f"{source}: the printer of [geometry] cannot reach the bed centre: {exc}") from exc


def default_robot() -> Robot:
    """A common kit printer (:class:`LinearDeltaGeometry` defaults, nozzle 30 mm below the effector)."""
    g = LinearDeltaGeometry()
    return Robot(kind=NAME, geometry=g, tool=g.tcp)


#: How well a printer's config knows its rods (mm): rods are cut in a jig and measured; probe heights see
#: them only against the tower radii, weakly, and a bed that is not flat pulls them by millimetres.
ROD_TOLERANCE_MM = 0.1

KIND = Kind(
    name=NAME,
    geometry_type=LinearDeltaGeometry,
    models={
        "complete": LinearDeltaComplete,
        "classical": LinearDeltaClassical,
        "classical-tilt": LinearDeltaClassicalTilt,
    },
    read_geometry=read_geometry,
    write_geometry=write_geometry,
    check_robot=check_robot,
    default_robot=default_robot,
    aliases={"simplified": "classical"},
    classical_model="classical",
    joint_display="mm",
    probe_model="classical",
    config_tolerances={
        model: {f"rod{i}": ROD_TOLERANCE_MM for i in (1, 2, 3)} for model in ("classical", "classical-tilt")
    },
    study=StudySpec(
        command="linear-delta",
        module="pkmcal.studies.linear_delta",
        help="The same comparison on a linear Delta (a 3D printer): no, classical and complete calibration "
        "at several nozzle offsets.",
        title="the linear Delta",
        options=(
            StudyOption("seed", 0, "Seed of errors, poses and noise."),
            StudyOption("poses", 60, "Identification poses."),
            StudyOption("noise_mm", 0.01, "Nozzle position noise, std per axis (mm)."),
            StudyOption("noise_deg", 0.002, "Effector orientation noise, std per axis (deg)."),
            StudyOption("errors_mm", 0.1, "Std of the length, offset and endstop errors (mm)."),
            StudyOption("errors_deg", 0.05, "Std of the towers' tilt errors (deg)."),
            StudyOption(
                "errors_ratio", 1e-4, "Std of the joint-scale (step-distance) errors (dimensionless)."
            ),
        ),
    ),
)

__all__ = [
    "KIND",
    "LinearDeltaClassical",
    "LinearDeltaClassicalTilt",
    "LinearDeltaComplete",
    "LinearDeltaGeometry",
    "linear_geometry",
]
