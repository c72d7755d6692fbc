"""The kind ``planar``: the paper's 1-dof planar parallelogram mechanism (section III, Fig. 3) (issue 20).

The kinematics are :mod:`pkmcal.robots.planar.kinematics` (the paper's closed forms, its 9 complete and 2
simplified parameters, and the corrections of its misprints); this module binds them to
:class:`pkmcal.robots.base.RobotModel`, so that the mechanism runs through the generic commands like any
kind. The mechanism's plane is the base's ``x, y`` plane (the paper's ``x_b, y_b``): the TCP is
``(x, y, z)`` with ``z`` the tool's own offset out of the plane, and the plate turns about the base's ``z``
by ``alpha`` (the pose's ``rz``). The model predicts the rows ``x, y, z, rz`` of ``X``
(:attr:`PlanarComplete.pose_rows`): a full pose measured is the TCP and the plate's angle (a measured
rotation's other two components are not used). One joint ``q1`` (the paper's ``q``, degrees in files); a
target is the TCP's ``x`` (the paper's operational coordinate, eq. 31).

Robot file (``kind = "planar"``)::

    [geometry]          # mm (Fig. 3, Table 2); every key optional, the paper's nominal values by default
    a1x = 125.0         # A1 = (-a1x, 0), the actuated rod's base joint
    a2x = 125.0         # A2 = (a2x, a2y), the passive rod's base joint
    a2y = 0.0
    b1x = 125.0         # B1 = O_p - b1x x_p, B2 = O_p + b2x x_p + b2y y_p (plate frame)
    b2x = 125.0
    b2y = 0.0
    l1 = 950.0          # rod lengths
    l2 = 950.0
    q0_deg = 0.0        # joint offset (degrees)
    tcp = [0.0, -200.0, 0.0]   # tool, plate frame: the paper's C = O_p - h y_p is [0, -h, 0]
    [limits]
    q_min_deg = -45
    q_max_deg = 45

Two models: ``complete`` (the 9 errors of eq. 40, exact) and ``simplified`` (alias ``classical``: one
virtual rod of length ``l`` turning about ``A1 + b1x x_b``, the plate never turning, errors ``q0, l``,
eq. 34).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import astuple
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from pkmcal.errors import PkmcalError
from pkmcal.params import FloatArray, ParameterLayout
from pkmcal.robots.base import POSITION_ROWS, CompensationMethod, Kind, Pose, Robot, RobotModel
from pkmcal.robots.planar.kinematics import (
    COMPLETE_LAYOUT,
    PAPER_BASE_PRIORITY,
    POSE_NAMES,
    POSE_UNITS,
    SIMPLIFIED_LAYOUT,
    TABLE2_ERRORS,
    PlanarGeometry,
    PlanarModel,
    PlanarPose,
    constraint_jacobians,
    forward_complete,
    forward_simplified,
    inverse_complete,
    inverse_jacobian_simplified,
    inverse_simplified,
    jacobian_simplified,
    sensitivity_complete,
    sensitivity_simplified,
)
from pkmcal.rotations import rotation_matrix

NAME = "planar"
JOINT_LAYOUT = ParameterLayout(names=("q1",), units=("rad",))
#: The rows of ``X`` the complete model predicts: the TCP, and the plate's turn about the base's z.
PLANAR_POSE_ROWS = (0, 1, 2, 5)
#: The workspace of :meth:`PlanarComplete.workspace_joints` when the robot file sets no limits (deg).
WORKSPACE_DEG = (-45.0, 45.0)
#: Newton's tolerance (mm) and iterations of the exact inverse.
INVERSE_TOL_MM = 1e-10
INVERSE_ITERATIONS = 30
GEOMETRY_KEYS = ("a1x", "a2x", "a2y", "b1x", "b2x", "b2y", "l1", "l2", "q0_deg")


def _q(q: ArrayLike) -> FloatArray:
    qa = np.atleast_2d(np.asarray(q, dtype=float))
    if qa.ndim != 2 or qa.shape[1] != 1:
        raise PkmcalError(f"planar joints must have shape (N, 1), got {qa.shape}")
    if not np.all(np.isfinite(qa)):
        raise PkmcalError("planar joints must be finite numbers")
    return qa


def _x(x: ArrayLike) -> FloatArray:
    xa = np.atleast_2d(np.asarray(x, dtype=float))
    if xa.ndim != 2 or xa.shape[1] != 1 or not np.all(np.isfinite(xa)):
        raise PkmcalError(f"planar targets must be finite numbers of shape (N, 1) (x), got {xa.shape}")
    return xa


class PlanarComplete(RobotModel):
    """The complete model: the 9 errors of eq. (40) (:data:`COMPLETE_LAYOUT`), exact in closed form."""

    kind = NAME
    model = "complete"
    layout = COMPLETE_LAYOUT
    joints = JOINT_LAYOUT
    pose_rows: ClassVar[tuple[int, ...]] = PLANAR_POSE_ROWS
    operational_rows = (0,)
    rod_length_errors: ClassVar[tuple[str, ...]] = ("l1", "l2")

    def __init__(self, robot: Robot) -> None:
        super().__init__(robot)
        self.geometry: PlanarGeometry = robot.geometry

    @property
    def characteristic_length(self) -> float:
        """The longer rod (mm)."""
        return float(max(self.geometry.l1, self.geometry.l2))

    def _g(self, dk: ArrayLike | None) -> PlanarGeometry:
        return self.geometry if dk is None else self.geometry.perturbed(self.layout.error_vector(dk, "dk"))

    def _tool(self) -> tuple[float, float, float]:
        t = self.robot.tool_vector
        return float(t[0]), float(t[1]), float(t[2])

    def _pose(self, sol: PlanarPose) -> Pose:
        tx, ty, tz = self._tool()
        c, s = np.cos(sol.alpha), np.sin(sol.alpha)
        tcp = np.stack(
            [sol.Op[:, 0] + c * tx - s * ty, sol.Op[:, 1] + s * tx + c * ty, np.full(c.shape, tz)], axis=-1
        )
        R = rotation_matrix(np.stack([np.zeros_like(c), np.zeros_like(c), sol.alpha], axis=-1))
        return Pose(tcp=tcp, R=R, extra=sol)

    def forward_pose(self, q: ArrayLike, dk: ArrayLike | None = None) -> Pose:
        """The closed form of eqs. (41)-(52), the open assembly (``alpha = 0`` at the nominal geometry)."""
        return self._pose(forward_complete(_q(q)[:, 0], self._g(dk), 0.0))

    def sensitivity(
        self, q: ArrayLike, dk: ArrayLike | None = None, *, pose: Pose | None = None
    ) -> FloatArray:
        """``S_C`` (N, 6, 9), eq. (67) for the plate's origin, moved to the tool: ``dC = dO_p + (t_x y_p -
        t_y x_p) dalpha``; rows ``rx, ry`` zero, ``z`` zero (the tool's offset is not an error)."""
        qa = _q(q)[:, 0]
        g = self._g(dk)
        S0 = sensitivity_complete(qa, g, 0.0)  # rows x, y, alpha of O_p
        alpha = pose.extra.alpha if pose is not None and isinstance(pose.extra, PlanarPose) else None
        if alpha is None:
            alpha = forward_complete(qa, g, 0.0).alpha
        tx, ty, _ = self._tool()
        c, s = np.cos(alpha), np.sin(alpha)
        lever = np.stack([-s * tx - c * ty, c * tx - s * ty], axis=-1)  # d(R t)/dalpha, (N, 2)
        out = np.zeros((qa.size, 6, self.layout.size))
        out[:, :2, :] = S0[:, :2, :] + lever[:, :, None] * S0[:, 2:3, :]
        out[:, 5, :] = S0[:, 2, :]
        return out

    def forward_operational(self, q: ArrayLike, dk: ArrayLike | None = None) -> FloatArray:
        """The TCP's ``x`` (N, 1) (mm)."""
        return self.forward_pose(q, dk).tcp[:, :1]

    def inverse_joints(
        self, x: ArrayLike, dk: ArrayLike | None = None, *, q_start: ArrayLike | None = None
    ) -> FloatArray:
        """The joint that puts the TCP's ``x`` at each target (N, 1): Newton from ``q_start`` (the nominal
        inverse by default), ``dx/dq`` the ``q0`` column of the sensitivity (``q`` and ``q0`` enter as
        ``q + q0``)."""
        xa = _x(x)
        q = _q(self.inverse_nominal(xa) if q_start is None else q_start).copy()
        j = self.layout.index("q0")
        for _ in range(INVERSE_ITERATIONS):
            pose = self.forward_pose(q, dk)
            err = pose.tcp[:, 0] - xa[:, 0]
            if np.all(np.abs(err) <= INVERSE_TOL_MM):
                return q
            dxdq = self.sensitivity(q, dk, pose=pose)[:, 0, j]
            if np.any(np.abs(dxdq) < 1e-9 * self.characteristic_length):
                k = int(np.argmax(np.abs(dxdq) < 1e-9 * self.characteristic_length))
                raise PkmcalError(f"target {k + 1} (x = {xa[k, 0]:.6g} mm): singular pose (dx/dq = 0)")
            q[:, 0] -= err / dxdq
        err = self.forward_pose(q, dk).tcp[:, 0] - xa[:, 0]
        if np.all(np.abs(err) <= INVERSE_TOL_MM):
            return q
        k = int(np.argmax(np.abs(err)))
        raise PkmcalError(
            f"target {k + 1} (x = {xa[k, 0]:.6g} mm): the exact inverse did not converge in "
            f"{INVERSE_ITERATIONS} Newton iterations (residual {err[k]:.3g} mm): out of reach?"
        )

    def rod_closure(self, q: ArrayLike, pose: Pose, dk: ArrayLike | None = None) -> FloatArray:
        """How far the plate ``pose`` is from closing each rod (N, 2) (mm): the distance of ``B1`` from where
        the actuated rod puts it (``A1 + l1 u(q + q0)``, so the joint's angle counts too), and
        ``|A2 B2| - l2``."""
        qa = _q(q)[:, 0]
        g = self._g(dk)
        tx, ty, _ = self._tool()
        R = pose.R[:, :2, :2]
        Op = pose.tcp[:, :2] - R @ np.array([tx, ty])
        xp, yp = R[:, :, 0], R[:, :, 1]
        B1 = Op - g.b1x * xp
        B2 = Op + g.b2x * xp + g.b2y * yp
        th = qa + g.q0
        A1 = np.array([-g.a1x, 0.0])
        A2 = np.array([g.a2x, g.a2y])
        u = np.stack([np.sin(th), -np.cos(th)], axis=-1)
        r1 = np.linalg.norm(B1 - (A1 + g.l1 * u), axis=1)
        r2 = np.linalg.norm(B2 - A2, axis=1) - g.l2
        return np.stack([r1, r2], axis=-1)

    def inverse_nominal(self, x: ArrayLike) -> FloatArray:
        """Eq. (35) of the nominal simplified model with this tool: ``q = arcsin((x - c) / l) - q0``."""
        return PlanarSimplified(self.robot).inverse_joints(x)

    def inverse_jacobian_nominal(self, q: ArrayLike) -> FloatArray:
        """Eq. (37) corrected, ``dq/dx = 1 / (l cos(q + q0))`` of the nominal simplified model; (N, 1, 1)."""
        return PlanarSimplified(self.robot).inverse_jacobian(q)

    def workspace_joints(
        self, n: int, rng: np.random.Generator, *, progress: Callable[[float], None] | None = None
    ) -> FloatArray:
        """``n`` joints drawn uniformly within the robot's limits (:data:`WORKSPACE_DEG` without), where
        the complete model assembles."""
        lim = self.robot.joint_limits
        lo, hi = (np.radians(WORKSPACE_DEG[0]), np.radians(WORKSPACE_DEG[1])) if lim is None else lim[0]
        q = rng.uniform(lo, hi, (n, 1))
        self.forward_pose(q)
        if progress is not None:
            progress(1.0)
        return q


class PlanarSimplified(PlanarComplete):
    """The simplified model, eq. (34): one virtual rod of length ``l`` (the rods' mean) turning about
    ``c = A1 + b1x x_b`` (the paper's ``O_b`` when ``a1x = b1x``), the plate never turning; errors
    ``q0, l`` (:data:`SIMPLIFIED_LAYOUT`). The TCP is ``c + l u(q + q0) + t``."""

    model = "simplified"
    layout = SIMPLIFIED_LAYOUT
    pose_rows = POSITION_ROWS
    rod_length_errors = ("l",)

    def _ks(self, dk: ArrayLike | None) -> tuple[float, float]:
        ks = self.geometry.simplified()
        if dk is not None:
            ks = ks + self.layout.error_vector(dk, "dk")
        if not ks[1] > 0:
            raise PkmcalError(f"virtual rod length l must be positive, got {ks[1]}")
        return float(ks[0]), float(ks[1])

    def _centre(self) -> tuple[float, float]:
        return self.geometry.b1x - self.geometry.a1x, 0.0

    def forward_pose(self, q: ArrayLike, dk: ArrayLike | None = None) -> Pose:
        qa = _q(q)[:, 0]
        q0, length = self._ks(dk)
        tx, ty, tz = self._tool()
        cx, cy = self._centre()
        th = qa + q0
        tcp = np.stack(
            [cx + length * np.sin(th) + tx, cy - length * np.cos(th) + ty, np.full(qa.shape, tz)], axis=-1
        )
        return Pose(tcp=tcp, R=np.broadcast_to(np.eye(3), (qa.size, 3, 3)).copy())

    def sensitivity(
        self, q: ArrayLike, dk: ArrayLike | None = None, *, pose: Pose | None = None
    ) -> FloatArray:
        """Eq. (38) corrected, with the ``y`` row: ``d(x, y) = (l cos, l sin) dq0 + (sin, -cos) dl``."""
        qa = _q(q)[:, 0]
        q0, length = self._ks(dk)
        th = qa + q0
        out = np.zeros((qa.size, 6, 2))
        out[:, 0, 0], out[:, 1, 0] = length * np.cos(th), length * np.sin(th)
        out[:, 0, 1], out[:, 1, 1] = np.sin(th), -np.cos(th)
        return out

    def inverse_joints(
        self, x: ArrayLike, dk: ArrayLike | None = None, *, q_start: ArrayLike | None = None
    ) -> FloatArray:
        """Eq. (35): ``q = arcsin((x - c_x - t_x) / l) - q0``; (N, 1) -> (N, 1)."""
        xa = _x(x)
        q0, length = self._ks(dk)
        r = (xa[:, 0] - self._centre()[0] - self._tool()[0]) / length
        if np.any(np.abs(r) >= 1.0):
            k = int(np.argmax(np.abs(r) >= 1.0))
            raise PkmcalError(
                f"target {k + 1} (x = {xa[k, 0]:.6g} mm) is out of reach of the virtual rod ({length:.6g} mm)"
            )
        out: FloatArray = (np.arcsin(r) - q0)[:, None]
        return out

    def compensate(self, x: ArrayLike, dk: ArrayLike, method: CompensationMethod = "exact") -> FloatArray:
        """Eq. (35) with the identified errors: exact for this model (either method)."""
        xa = np.asarray(x, dtype=float)
        self.check_targets(xa, "compensation")
        q = self.inverse_joints(xa, dk)
        self.check_joints(q, xa, "compensation")
        return q

    def inverse_jacobian(self, q: ArrayLike, dk: ArrayLike | None = None) -> FloatArray:
        """``dq/dx = 1 / (l cos(q + q0))`` (N, 1, 1)."""
        qa = _q(q)[:, 0]
        q0, length = self._ks(dk)
        J = length * np.cos(qa + q0)
        if np.any(np.abs(J) < 1e-9 * length):
            k = int(np.argmax(np.abs(J) < 1e-9 * length))
            raise PkmcalError(f"pose {k + 1}: the virtual rod is horizontal (q + q0 = +-90 deg): singular")
        out: FloatArray = (1.0 / J)[:, None, None]
        return out

    def rod_closure(self, q: ArrayLike, pose: Pose, dk: ArrayLike | None = None) -> FloatArray:
        """``|c B| - l`` (N, 1) (mm), ``B`` the TCP less the tool."""
        _, length = self._ks(dk)
        tx, ty, _ = self._tool()
        cx, cy = self._centre()
        B = pose.tcp[:, :2] - np.array([tx + cx, ty + cy])
        out: FloatArray = (np.linalg.norm(B, axis=1) - length)[:, None]
        return out


def read_geometry(table: Mapping[str, Any], source: str) -> PlanarGeometry:
    """The ``[geometry]`` table (without ``tcp``): lengths in mm, ``q0_deg`` in degrees, every key optional
    (Table 2's nominal values); errors name ``source`` and the key."""
    unknown = sorted(set(table) - set(GEOMETRY_KEYS))
    if unknown:
        keys = ", ".join(GEOMETRY_KEYS)
        raise PkmcalError(f"{source}: unknown key(s) {', '.join(unknown)} in [geometry] (expected {keys})")
    values: dict[str, float] = {}
    for key in GEOMETRY_KEYS:
        if key not in table:
            continue
        v = table[key]
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            unit = "deg" if key.endswith("_deg") else "mm"
            raise PkmcalError(f"{source}: geometry.{key} must be a finite number ({unit}), got {v!r}")
        values["q0" if key == "q0_deg" else key] = math.radians(v) if key == "q0_deg" else float(v)
    g = PlanarGeometry(**values)
    for key in ("l1", "l2"):
        if not getattr(g, key) > 0:
            raise PkmcalError(f"{source}: geometry.{key} must be > 0 mm, got {getattr(g, key)}")
    return g


def write_geometry(g: PlanarGeometry) -> dict[str, Any]:
    """The ``[geometry]`` table of ``g`` (``q0`` in degrees)."""
    out: dict[str, Any] = {k: float(v) for k, v in zip(COMPLETE_LAYOUT.names, astuple(g), strict=True)}
    out["q0_deg"] = math.degrees(out.pop("q0"))
    return out


def check_robot(robot: Robot, source: str) -> None:
    """The mechanism assembles at ``q = 0`` (or the middle of its limits)."""
    lim = robot.joint_limits
    q = 0.0 if lim is None else 0.5 * (lim[0][0] + lim[0][1])
    try:
        PlanarComplete(robot).forward_pose(np.array([[q]]))
    except PkmcalError as exc:
        raise PkmcalError(
            f"{source}: the planar mechanism does not assemble at q = {math.degrees(q):g} deg: {exc}"
        ) from exc


def default_robot() -> Robot:
    """The paper's mechanism (Table 2's nominal values), tool ``h = 200`` mm (``C = O_p - h y_p``), joint
    within -45 .. 45 deg."""
    lim = (math.radians(WORKSPACE_DEG[0]), math.radians(WORKSPACE_DEG[1]))
    return Robot(kind=NAME, geometry=PlanarGeometry(), tool=(0.0, -200.0, 0.0), joint_limits=(lim,))


KIND = Kind(
    name=NAME,
    geometry_type=PlanarGeometry,
    models={"complete": PlanarComplete, "simplified": PlanarSimplified},
    read_geometry=read_geometry,
    write_geometry=write_geometry,
    check_robot=check_robot,
    default_robot=default_robot,
    joint_display="deg",
    aliases={"classical": "simplified"},
    classical_model="simplified",
)

__all__ = [
    "COMPLETE_LAYOUT",
    "KIND",
    "PAPER_BASE_PRIORITY",
    "POSE_NAMES",
    "POSE_UNITS",
    "SIMPLIFIED_LAYOUT",
    "TABLE2_ERRORS",
    "PlanarComplete",
    "PlanarGeometry",
    "PlanarModel",
    "PlanarPose",
    "PlanarSimplified",
    "constraint_jacobians",
    "default_robot",
    "forward_complete",
    "forward_simplified",
    "inverse_complete",
    "inverse_jacobian_simplified",
    "inverse_simplified",
    "jacobian_simplified",
    "sensitivity_complete",
    "sensitivity_simplified",
]
