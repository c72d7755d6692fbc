"""The linear Delta (3D printers, linear pick-and-place) with its complete parallelogram geometry.

Conventions (issue 10, section 2; they follow the common firmware defaults so that firmware values map
onto them exactly):

* Base frame: origin on the bed plane at the centre of the towers, ``z`` up; the bed is ``z = 0``.
* Towers A, B, C (``i = 1, 2, 3``) at ``theta_i = 210, 330, 90 deg``; radial unit
  ``u_i = (cos theta_i, sin theta_i, 0)``, tangential ``t_i = (-sin theta_i, cos theta_i, 0)``.
* Joint ``q_i`` (mm): height above the bed of the midpoint of carriage ``i``'s two rod joints, along a
  vertical rail through ``P_i = R u_i`` (``R`` = ``tower_radius``).
* Rods ``(i, j)``, ``j = 1, 2``, ``s_1 = -1``, ``s_2 = +1``, half spacing ``d`` (``rod_spacing = 2 d``):
  ``A_ij = P_i + q_i z + s_j d t_i``; ``B_ij = O_p + Rot(alpha) (r u_i + s_j d t_i)``, ``r`` =
  ``effector_radius``; ``|A_ij B_ij| = L`` (``rod_length``). Nozzle (TCP) ``C = O_p + Rot(alpha) t``,
  ``t`` = ``tcp``, default ``(0, 0, -h)``.
* Firmware view: delta radius ``R - r``, arm length ``L``; a perfect printer's nozzle sits at the meeting
  point of the three virtual rods (one per tower, from ``(R - r) u_i + q_i z``) shifted by ``t``.

The complete model with errors ``dk`` (exact, not linearised):

* tower ``i``'s rail direction is ``w_i = Rot(tilt_u u_i + tilt_t t_i) z``: the vertical turned by two small
  rotations (about ``u_i`` and ``t_i``, rad) about the rail's bed-level point ``P_i``;
* the carriage sits at ``lambda_i = q_i (1 + s_i) + o_i`` along the rail (``o_i`` the joint offset, the
  endstop, mm; ``s_i`` the joint scale, the step-distance error, dimensionless);
* ``A_ij = P_i + lambda_i w_i + s_j d t_i + da_ij`` (``da_ij`` the carriage-end offset, base frame; a tilt
  of the carriage with its rail changes its rod ends by constants, which ``da_ij`` holds);
* ``B_ij = O_p + Rot(alpha) (r u_i + s_j d t_i + db_ij)`` (``db_ij`` the effector-end offset, plate
  frame); ``|A_ij B_ij| = L + dl_ij``; ``C = O_p + Rot(alpha) t``.

The 54 complete errors, in order (:data:`COMPLETE_LAYOUT`): for each rod (1,1), (1,2), (2,1), (2,2),
(3,1), (3,2): ``a{ij}_x, a{ij}_y, a{ij}_z`` (carriage end, base frame, mm), ``b{ij}_x, b{ij}_y, b{ij}_z``
(effector end, plate frame, mm), ``l{ij}`` (mm); then for each tower ``i = 1, 2, 3``: ``tilt{i}_u,
tilt{i}_t`` (rad), ``o{i}`` (mm), ``s{i}`` (dimensionless, unit ``"1"``).

The complete pose is ``X = [x, y, z, alpha_x, alpha_y, alpha_z]``: the nozzle (mm) and the plate rotation
vector (rad), both in the base frame, as for the rotary Delta (:mod:`pkmcal.robots.rotary_delta.complete`).
The forward model is
Newton on the six rod equations (:func:`pkmcal.robots.rodplate.solve_forward`); the sensitivity ``S_C`` is
eq. (21) by the implicit-function theorem on the rod equations.

At the nominal geometry (a perfect printer) the effector never rotates and the inverse is closed form per
tower: :func:`inverse_nominal` (the firmware's formula, batched) and :func:`compensate_first_order` (the
paper's eqs. 29-33 in closed form) are the compensation's fast path. The classical (virtual-rod) model
that firmware holds is :mod:`pkmcal.robots.linear_delta.classical`.

Structural rank at the nominal geometry (60 well-spread poses, ``tests/test_linear_delta.py``): 33 of 54
from full poses, 30 from nozzle positions only. Null directions: per rod, both ends moved by the same
vector (only ``a_ij - b_ij`` is seen, 18); per tower, the endstop ``o_i`` against both carriage ends
moved down by as much (3); from positions only also the six effector ends turned about the nozzle,
``db_ij = w x (b_ij - t)`` (3: the effector's orientation is not measured).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from pkmcal.errors import PkmcalError
from pkmcal.params import INTERNAL_UNITS, FloatArray, ParameterLayout, as_points, pose_error
from pkmcal.robots import rodplate
from pkmcal.rotations import left_jacobian, rotation_matrix, rotation_vector

#: Angles ``theta_i`` of towers A, B, C (rad).
TOWER_ANGLES = np.radians([210.0, 330.0, 90.0])
#: Rods in order: (tower, rod) = (1,1), (1,2), (2,1), (2,2), (3,1), (3,2).
RODS = ((1, 1), (1, 2), (2, 1), (2, 2), (3, 1), (3, 2))
N_RODS = len(RODS)
#: Sign ``s_j`` of each rod across its pair.
ROD_SIGNS = np.array([-1.0 if j == 1 else 1.0 for _, j in RODS])
#: Tower index (0-based) of each rod.
ROD_TOWER = np.array([i - 1 for i, _ in RODS])
#: Unit of a dimensionless parameter (the joint scale).
DIMENSIONLESS = "1"

_Z = np.array([0.0, 0.0, 1.0])


def tower_frames() -> tuple[FloatArray, FloatArray]:
    """Radial units ``u_i`` and tangential units ``t_i`` of towers A, B, C, each shape (3, 3)."""
    th = TOWER_ANGLES
    u = np.stack([np.cos(th), np.sin(th), np.zeros(3)], axis=-1)
    t = np.stack([-np.sin(th), np.cos(th), np.zeros(3)], axis=-1)
    return u, t


class LinearDeltaLayout(ParameterLayout):
    """A :class:`~pkmcal.params.ParameterLayout` that also admits dimensionless parameters (unit ``"1"``).

    ``pkmcal.params`` knows only ``"mm"`` and ``"rad"``; the joint scale of the linear Delta is a ratio.
    Displayed as is (factor 1), like a length.
    """

    def __post_init__(self) -> None:
        if len(self.names) != len(self.units):
            raise PkmcalError(f"layout has {len(self.names)} names but {len(self.units)} units")
        if len(set(self.names)) != len(self.names):
            raise PkmcalError(f"layout names must be unique, got {self.names}")
        allowed = (*INTERNAL_UNITS, DIMENSIONLESS)
        bad = [u for u in self.units if u not in allowed]
        if bad:
            raise PkmcalError(f"layout units must be one of {allowed}, got {bad}")


_ROD_BLOCK = 7
_TOWER0 = _ROD_BLOCK * N_RODS
_TOWER_BLOCK = 4


def _complete_layout() -> LinearDeltaLayout:
    names: list[str] = []
    units: list[str] = []
    for i, j in RODS:
        names += [f"a{i}{j}_{c}" for c in "xyz"] + [f"b{i}{j}_{c}" for c in "xyz"] + [f"l{i}{j}"]
        units += ["mm"] * _ROD_BLOCK
    for i in (1, 2, 3):
        names += [f"tilt{i}_u", f"tilt{i}_t", f"o{i}", f"s{i}"]
        units += ["rad", "rad", "mm", DIMENSIONLESS]
    return LinearDeltaLayout(names=tuple(names), units=tuple(units))


#: The 54 complete errors ``dk_C`` of the linear Delta (module docstring).
COMPLETE_LAYOUT = _complete_layout()

#: Components of the complete pose ``X`` and their units.
POSE_NAMES = ("x", "y", "z", "alpha_x", "alpha_y", "alpha_z")
POSE_UNITS = ("mm", "mm", "mm", "rad", "rad", "rad")
POSITION_ROWS = (0, 1, 2)
#: Joints ``q1..q3``, carriage heights (mm).
JOINT_LAYOUT = ParameterLayout(names=("q1", "q2", "q3"), units=("mm", "mm", "mm"))


#: The fields of :class:`LinearDeltaGeometry` that are lengths (mm), in robot-file order.
LENGTH_FIELDS = ("tower_radius", "effector_radius", "rod_length", "rod_spacing", "print_radius")
#: Largest magnitude accepted for a length of the geometry (mm): 1 km.
MAX_ABS_MM = 1e6
#: Keys a robot file's ``[geometry]`` must have; ``print_radius`` may be left out (default 120 mm).
REQUIRED_KEYS = ("tower_radius", "effector_radius", "rod_length", "rod_spacing", "tcp")


@dataclass(frozen=True)
class LinearDeltaGeometry:
    """Nominal geometry of a linear Delta (mm), the robot file's ``[geometry]`` table.

    Parameters
    ----------
    tower_radius : float
        ``R``, horizontal distance from the centre to the midpoint of a carriage's two rod joints.
    effector_radius : float
        ``r``, horizontal distance from the effector centre ``O_p`` to the midpoint of a rod pair's joints.
    rod_length : float
        ``L``, the length of every rod (the firmware's arm length).
    rod_spacing : float
        ``2 d``, the full distance between the two rods of a pair.
    tcp : tuple of 3 float
        The nozzle ``t`` in the effector frame (from ``O_p``), default ``(0, 0, -30)``.
    print_radius : float
        Radius of the printable disc on the bed, centred on the towers' centre.

    Raises
    ------
    PkmcalError
        Naming the field: a length that is not a positive finite number, a ``tcp`` that is not three
        finite numbers, a delta radius ``R - r`` that is not positive, or rods too short to reach the edge
        of the print disc (``L <= R - r + print_radius``).
    """

    tower_radius: float = 180.0
    effector_radius: float = 40.0
    rod_length: float = 300.0
    rod_spacing: float = 50.0
    tcp: tuple[float, float, float] = (0.0, 0.0, -30.0)
    print_radius: float = 120.0

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name not in LENGTH_FIELDS:
                continue
            value = getattr(self, f.name)
            try:
                length = float(value)
            except (TypeError, ValueError):
                length = float("nan")
            if isinstance(value, bool) or not np.isfinite(length) or length <= 0:
                raise PkmcalError(f"geometry.{f.name} must be a positive length in mm, got {value!r}")
            object.__setattr__(self, f.name, length)
        try:
            tcp = np.asarray(self.tcp, dtype=float)
        except (TypeError, ValueError):
            tcp = np.empty(0)
        if tcp.shape != (3,) or not np.all(np.isfinite(tcp)) or isinstance(self.tcp, str):
            raise PkmcalError(f"geometry.tcp must be 3 finite numbers (mm), got {self.tcp!r}")
        object.__setattr__(self, "tcp", (float(tcp[0]), float(tcp[1]), float(tcp[2])))
        if self.delta_radius <= 0:
            raise PkmcalError(
                f"geometry.tower_radius ({self.tower_radius:g} mm) must exceed geometry.effector_radius "
                f"({self.effector_radius:g} mm): the delta radius R - r must be positive"
            )
        reach = self.delta_radius + self.print_radius
        if self.rod_length <= reach:
            raise PkmcalError(
                f"geometry.rod_length ({self.rod_length:g} mm) must exceed the delta radius plus the print "
                f"radius ({reach:g} mm), or the nozzle cannot reach the edge of the print disc"
            )

    @property
    def delta_radius(self) -> float:
        """The firmware's delta radius ``R - r`` (mm)."""
        return self.tower_radius - self.effector_radius

    @property
    def half_spacing(self) -> float:
        """``d = rod_spacing / 2`` (mm)."""
        return 0.5 * self.rod_spacing

    @property
    def tool(self) -> FloatArray:
        """The nozzle ``t`` in the effector frame, shape (3,) (mm)."""
        return np.array(self.tcp, dtype=float)

    def with_tool(self, tool: tuple[float, float, float]) -> LinearDeltaGeometry:
        """The geometry carrying the robot's tool (the contract's hook, :class:`pkmcal.robots.base.Robot`):
        itself when it already does."""
        return self if self.tcp == tool else replace(self, tcp=tool)

    def to_dict(self) -> dict[str, Any]:
        """The robot file's ``[geometry]`` table (mm): lengths as floats, ``tcp`` as a list of 3."""
        out: dict[str, Any] = {name: getattr(self, name) for name in LENGTH_FIELDS if name != "print_radius"}
        out["tcp"] = list(self.tcp)
        out["print_radius"] = self.print_radius
        return out

    @classmethod
    def from_dict(cls, table: Mapping[str, Any], source: str = "robot file") -> LinearDeltaGeometry:
        """Read a robot file's ``[geometry]`` table (mm); errors name ``source`` and the key.

        Required keys: ``tower_radius``, ``effector_radius``, ``rod_length``, ``rod_spacing``, ``tcp``;
        ``print_radius`` is optional (120 mm).

        Raises
        ------
        PkmcalError
            For a missing, unknown or non-numeric key, a non-positive length, a ``tcp`` that is not a list
            of three numbers, or a geometry :class:`LinearDeltaGeometry` refuses.
        """
        if not isinstance(table, Mapping):
            raise PkmcalError(f"{source}: [geometry] must be a table of keys, got {type(table).__name__}")
        known = (*REQUIRED_KEYS, "print_radius")
        unknown = sorted(set(table) - set(known))
        if unknown:
            raise PkmcalError(
                f"{source}: unknown key(s) in [geometry]: {', '.join(unknown)} (expected {', '.join(known)})"
            )
        missing = [k for k in REQUIRED_KEYS if k not in table]
        if missing:
            raise PkmcalError(f"{source}: missing key(s) in [geometry]: {', '.join(missing)}")
        values: dict[str, Any] = {}
        for key in known:
            if key not in table:
                continue
            v = table[key]
            if key == "tcp":
                if not (isinstance(v, list | tuple) and len(v) == 3 and all(_is_number(c) for c in v)):
                    raise PkmcalError(f"{source}: geometry.tcp must be a list of 3 numbers (mm), got {v!r}")
                values[key] = tuple(float(c) for c in v)
            else:
                if not _is_number(v):
                    raise PkmcalError(f"{source}: geometry.{key} must be a number (mm), got {v!r}")
                if abs(v) > MAX_ABS_MM:  # NaN falls through to the positive-length check
                    raise PkmcalError(f"{source}: geometry.{key} = {v!r} is not a plausible length (mm)")
                values[key] = float(v)
        try:
            return cls(**values)
        except PkmcalError as exc:
            raise PkmcalError(f"{source}: {exc}") from exc


def _is_number(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _check_geometry(geometry: object) -> LinearDeltaGeometry:
    if not isinstance(geometry, LinearDeltaGeometry):
        raise PkmcalError(f"geometry must be a LinearDeltaGeometry, got {type(geometry).__name__}")
    return geometry


# --------------------------------------------------------------------------------------------------------
# Virtual columns: the closed-form kernel shared by the classical model and the complete model's start.
# --------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class VirtualColumns:
    """Three virtual rods, one per tower, each from a point sliding on a straight column.

    Virtual carriage ``i`` is at ``M_i = Q_i + lambda_i w_i``, ``lambda_i = q_i (1 + scale_i) + offset_i``;
    the effector centre ``O_p`` is at ``lengths_i`` from every ``M_i`` (below them); the nozzle is
    ``O_p + tool`` (the effector does not rotate).

    Attributes
    ----------
    Q : ndarray, shape (3, 3)
        Column points at ``lambda = 0`` (mm).
    w : ndarray, shape (3, 3)
        Unit column directions.
    lengths, offset, scale : ndarray, shape (3,)
        Virtual rod lengths (mm), joint offsets (mm), joint scales (dimensionless).
    tool : ndarray, shape (3,)
        Nozzle from the effector centre (mm).
    """

    Q: FloatArray
    w: FloatArray
    lengths: FloatArray
    offset: FloatArray
    scale: FloatArray
    tool: FloatArray

    def travel(self, q: FloatArray) -> FloatArray:
        """``lambda_i`` of joints ``q`` (N, 3), shape (N, 3) (mm)."""
        return q * (1.0 + self.scale) + self.offset

    def carriages(self, q: FloatArray) -> FloatArray:
        """Virtual carriages ``M_i``, shape (N, 3, 3) (tower on axis 1)."""
        return self.Q + self.travel(q)[..., None] * self.w

    def forward(self, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Nozzle (N, 3) and the virtual rod vectors ``n_i = O_p - M_i`` (N, 3, 3) by trilateration.

        Of the two points at the rod lengths from the three carriages this takes the lower one (the
        effector below the carriages).

        Raises
        ------
        PkmcalError
            Where the carriages are coincident or collinear, or the rods cannot meet (out of the
            workspace), or meet tangentially (singular); the message names the pose and its joints.
        """
        M = self.carriages(q)
        centre = trilaterate(M, self.lengths, q)
        return centre + self.tool, centre[:, None, :] - M

    def inverse(self, x: FloatArray) -> FloatArray:
        """Joints (N, 3) that put the nozzle at ``x`` (N, 3): closed form per tower.

        With ``D = O_p - Q_i`` the carriage sits at ``lambda = w.D + sqrt((w.D)^2 - |D|^2 + L_i^2)`` (the
        root with the carriage above the effector); for a vertical column this is the firmware's
        ``z + sqrt(L^2 - (x - X_i)^2 - (y - Y_i)^2)``.

        Raises
        ------
        PkmcalError
            For a target out of reach of a tower's rod, naming the target and the tower.
        """
        D = (x - self.tool)[:, None, :] - self.Q
        wD = np.einsum("nij,ij->ni", D, self.w)
        disc = wD**2 - np.einsum("nij,nij->ni", D, D) + self.lengths**2
        if np.any(disc < 0):
            k, i = (int(m) for m in np.argwhere(disc < 0)[0])
            gap = float(np.sqrt(self.lengths[i] ** 2 - disc[k, i]))
            raise pose_error(
                f"{{pose}} (x = {x[k].round(6).tolist()} mm) is out of reach of tower "
                f"{'ABC'[i]}: the effector would be {gap:.6g} mm from the tower's column, its rods are "
                f"{self.lengths[i]:.6g} mm long",
                k,
                x.shape[0],
                "target",
            )
        lam = wD + np.sqrt(disc)
        q: FloatArray = (lam - self.offset) / (1.0 + self.scale)
        return q

    def inverse_jacobian(self, q: FloatArray) -> FloatArray:
        """Inverse Jacobian ``dq = J^m dx`` at joints ``q`` (N, 3), shape (N, 3, 3).

        Row ``i`` is ``n_i^T / ((1 + s_i) n_i . w_i)`` with ``n_i = O_p - M_i`` the virtual rod of tower
        ``i`` (eq. 32 with virtual rods; the nozzle moves with the effector centre, which does not rotate).

        Raises
        ------
        PkmcalError
            At a serial singularity, a rod orthogonal to its carriage's motion
            (``|n_i . w_i| <= SERIAL_TOL L_i``), naming the pose and the tower.
        """
        _, n = self.forward(q)
        nw = np.einsum("nij,ij->ni", n, self.w)
        bad = np.abs(nw) <= SERIAL_TOL * self.lengths
        if np.any(bad):
            k, i = (int(m) for m in np.argwhere(bad)[0])
            raise pose_error(
                f"serial singularity at {{pose}} (q = {_mm(q[k])} mm): the rods of tower {'ABC'[i]} are "
                "orthogonal to its carriage's motion",
                k,
                q.shape[0],
            )
        out: FloatArray = n / (nw * (1.0 + self.scale))[:, :, None]
        return out


#: Relative tolerances of the trilateration: degenerate carriages, tangent spheres.
DEGENERATE_TOL = 1e-6
TANGENT_TOL = 1e-7
#: ``|n_i . w_i| / L_i`` at or below which a rod is orthogonal to its carriage's motion (a horizontal rod:
#: serial singularity).
SERIAL_TOL = 1e-7


def _mm(q: FloatArray) -> str:
    return ", ".join(f"{v:.6g}" for v in q)


def trilaterate(M: FloatArray, rho: FloatArray, q: FloatArray) -> FloatArray:
    """The lower point at distances ``rho`` (3,) from the three points ``M`` (N, 3, 3).

    ``q`` (N, 3) only names the pose in errors (joints in mm).
    """
    n = M.shape[0]
    d12 = M[:, 1] - M[:, 0]
    d13 = M[:, 2] - M[:, 0]
    d = np.linalg.norm(d12, axis=1)
    ex = d12 / np.where(d > 0, d, 1.0)[:, None]
    i_ = np.einsum("nk,nk->n", ex, d13)
    ey_raw = d13 - i_[:, None] * ex
    j = np.linalg.norm(ey_raw, axis=1)
    n13 = np.linalg.norm(d13, axis=1)
    bad = (d <= DEGENERATE_TOL * rho[0]) | (j <= DEGENERATE_TOL * n13) | (n13 <= DEGENERATE_TOL * rho[0])
    if np.any(bad):
        k = int(np.argmax(bad))
        raise pose_error(
            f"the carriages of {{pose}} (q = {_mm(q[k])} mm) are coincident or in line: the effector "
            "position is undetermined",
            k,
            n,
        )
    ey = ey_raw / j[:, None]
    ez = np.cross(ex, ey)
    X = (rho[0] ** 2 - rho[1] ** 2 + d**2) / (2.0 * d)
    Y = (rho[0] ** 2 - rho[2] ** 2 + i_**2 + j**2) / (2.0 * j) - i_ * X / j
    Z2 = rho[0] ** 2 - X**2 - Y**2
    tol2 = (TANGENT_TOL * rho[0]) ** 2
    if np.any(Z2 <= tol2):
        k = int(np.argmax(Z2 <= tol2))
        what = (
            "the rods cannot reach one common point from the three carriages (out of the workspace)"
            if Z2[k] < -tol2
            else "the rods lie in the plane of the carriages (singular pose)"
        )
        raise pose_error(
            f"the joints of {{pose}} (q = {_mm(q[k])} mm) have no effector position: {what}", k, n
        )
    Z = np.sqrt(Z2)
    sign = np.where(ez[:, 2] > 0, -1.0, 1.0)
    out: FloatArray = M[:, 0] + X[:, None] * ex + Y[:, None] * ey + (sign * Z)[:, None] * ez
    return out


# --------------------------------------------------------------------------------------------------------
# The complete model.
# --------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LinearDeltaParts:
    """The geometry with errors, unpacked per rod and tower (mm, rad).

    Attributes
    ----------
    P : ndarray, shape (3, 3)
        Rail points at the bed, ``P_i = R u_i``.
    tilt : ndarray, shape (3, 3)
        Rail tilt rotation vectors ``tilt_u u_i + tilt_t t_i`` (base frame, rad).
    w : ndarray, shape (3, 3)
        Rail directions ``Rot(tilt_i) z``.
    offset, scale : ndarray, shape (3,)
        Joint offsets ``o_i`` (mm) and scales ``s_i``.
    a : ndarray, shape (6, 3)
        Carriage ends relative to the carriage point, ``s_j d t_i + da_ij`` (base frame).
    b : ndarray, shape (6, 3)
        Effector ends, ``r u_i + s_j d t_i + db_ij`` (plate frame).
    lengths : ndarray, shape (6,)
        Rod lengths ``L + dl_ij``.
    tool : ndarray, shape (3,)
    """

    P: FloatArray
    tilt: FloatArray
    w: FloatArray
    offset: FloatArray
    scale: FloatArray
    a: FloatArray
    b: FloatArray
    lengths: FloatArray
    tool: FloatArray

    def travel(self, q: FloatArray) -> FloatArray:
        """Carriage travel ``lambda_i = q_i (1 + s_i) + o_i`` along each rail, shape (N, 3) (mm)."""
        return q * (1.0 + self.scale) + self.offset


def parts(geometry: LinearDeltaGeometry, dk: ArrayLike | None = None) -> LinearDeltaParts:
    """Unpack the nominal geometry plus complete errors ``dk`` (shape (54,)) into per-rod quantities."""
    g = _check_geometry(geometry)
    e = COMPLETE_LAYOUT.error_vector(dk, "complete errors dk")
    u, t = tower_frames()
    d = g.half_spacing
    blocks = e[:_TOWER0].reshape(N_RODS, _ROD_BLOCK)
    towers = e[_TOWER0:].reshape(3, _TOWER_BLOCK)
    tilt = towers[:, 0, None] * u + towers[:, 1, None] * t
    lengths = g.rod_length + blocks[:, 6]
    if np.any(lengths <= 0):
        raise PkmcalError(f"rod lengths must stay positive, got {lengths.tolist()} mm")
    scale = towers[:, 3]
    if np.any(scale <= -1.0):
        raise PkmcalError(f"joint scales s_i must be above -1 (a carriage that moves), got {scale.tolist()}")
    side = (ROD_SIGNS * d)[:, None] * t[ROD_TOWER]
    return LinearDeltaParts(
        P=g.tower_radius * u,
        tilt=tilt,
        w=rotation_matrix(tilt) @ _Z,
        offset=towers[:, 2],
        scale=scale,
        a=side + blocks[:, 0:3],
        b=g.effector_radius * u[ROD_TOWER] + side + blocks[:, 3:6],
        lengths=lengths,
        tool=g.tool,
    )


def rod_ends(q: FloatArray, p: LinearDeltaParts) -> tuple[FloatArray, FloatArray]:
    """Carriage-side rod ends ``A_ij`` and their joint derivatives.

    Parameters
    ----------
    q : ndarray, shape (N, 3)
        Joints (mm).
    p : LinearDeltaParts

    Returns
    -------
    A : ndarray, shape (N, 6, 3)
    dA_dq : ndarray, shape (N, 6, 3, 3)
        ``dA_ij / dq_k = (1 + s_i) w_i`` for ``k = i``, zero otherwise.
    """
    lam = p.travel(q)[:, ROD_TOWER]  # (N, 6)
    A = p.P[ROD_TOWER] + lam[..., None] * p.w[ROD_TOWER] + p.a
    dA = np.zeros((*A.shape, 3))
    own = (1.0 + p.scale)[ROD_TOWER, None] * p.w[ROD_TOWER]  # (6, 3)
    dA[:, np.arange(N_RODS), :, ROD_TOWER] = own[:, None, :]  # advanced indices first: (6, N, 3)
    return A, dA


def virtual_columns(geometry: LinearDeltaGeometry, dk: ArrayLike | None = None) -> VirtualColumns:
    """The virtual-rod approximation of the complete model with errors ``dk``: the mid-line of each pair.

    Column ``i`` goes through ``P_i - r u_i + mean_j(da_ij - db_ij)`` along the rail direction ``w_i``,
    with the mean rod length and the tower's joint offset and scale. Exact (the effector then never
    rotates) when the two rods of each pair have equal errors; otherwise the start of Newton.
    """
    p = parts(geometry, dk)
    g = _check_geometry(geometry)
    u, _ = tower_frames()
    e = COMPLETE_LAYOUT.error_vector(dk, "complete errors dk")
    blocks = e[:_TOWER0].reshape(3, 2, _ROD_BLOCK)
    rel = (blocks[:, :, 0:3] - blocks[:, :, 3:6]).mean(axis=1)
    return VirtualColumns(
        Q=p.P - g.effector_radius * u + rel,
        w=p.w,
        lengths=p.lengths.reshape(3, 2).mean(axis=1),
        offset=p.offset,
        scale=p.scale,
        tool=p.tool,
    )


@dataclass(frozen=True)
class LinearDeltaPose:
    """Complete poses of the linear Delta.

    Attributes
    ----------
    tcp : ndarray, shape (N, 3)
        Nozzle position (mm), base frame.
    R : ndarray, shape (N, 3, 3)
        Effector rotation (plate to base).
    q : ndarray, shape (N, 3)
        Joints (mm).
    iterations : ndarray of int, shape (N,)
        Newton iterations used.
    """

    tcp: FloatArray
    R: FloatArray
    q: FloatArray
    iterations: np.ndarray

    @property
    def rotvec(self) -> FloatArray:
        """Effector rotation vector (rad), base frame, shape (N, 3)."""
        return rotation_vector(self.R)

    def as_array(self) -> FloatArray:
        """``X = [x, y, z, alpha_x, alpha_y, alpha_z]``, shape (N, 6) (mm, rad)."""
        return np.concatenate([self.tcp, self.rotvec], axis=-1)


def forward_pose(
    q: ArrayLike,
    geometry: LinearDeltaGeometry,
    dk: ArrayLike | None = None,
    *,
    tol: float = rodplate.DEFAULT_TOL_MM,
) -> LinearDeltaPose:
    """Complete forward model: joints to nozzle position and effector rotation.

    Newton on the six rod equations (eq. 2) with ``J_X`` of eq. (18)
    (:func:`pkmcal.robots.rodplate.solve_forward`),
    started from :func:`virtual_columns`, until every rod length is met to ``tol`` mm.

    Parameters
    ----------
    q : array_like, shape (N, 3)
        Joints (mm).
    geometry : LinearDeltaGeometry
    dk : array_like, shape (54,), optional
        Complete errors (mm, rad, dimensionless) in the order of :data:`COMPLETE_LAYOUT`; zero by default.

    Raises
    ------
    PkmcalError
        Out of the workspace, singular, or not converged; the message names the pose.
    """
    qa = as_points(q, "joints q")
    p = parts(geometry, dk)
    x0, _ = virtual_columns(geometry, dk).forward(qa)
    A, _ = rod_ends(qa, p)
    R0 = np.broadcast_to(np.eye(3), (qa.shape[0], 3, 3))
    sol = rodplate.solve_forward(A, p.b, p.lengths, p.tool, x0, R0, tol=tol)
    return LinearDeltaPose(tcp=sol.C, R=sol.R, q=qa, iterations=sol.iterations)


def inverse_joints(
    x: ArrayLike,
    geometry: LinearDeltaGeometry,
    dk: ArrayLike | None = None,
    *,
    q_start: ArrayLike | None = None,
    tol: float = rodplate.DEFAULT_TOL_MM,
) -> LinearDeltaPose:
    """Complete inverse model: nozzle position to joints and effector rotation (exact).

    The effector rotation is unknown and couples the towers: Newton on ``(q, alpha)`` for the six rod
    equations (:func:`pkmcal.robots.rodplate.solve_inverse`), started from the closed-form inverse of
    :func:`virtual_columns` (exact, with no iteration, for pairs with equal errors).

    Parameters
    ----------
    x : array_like, shape (N, 3)
        Nozzle targets (mm), base frame.
    geometry : LinearDeltaGeometry
    dk : array_like, shape (54,), optional
    q_start : array_like, shape (N, 3), optional
        Starting joints (mm); the virtual-rod inverse by default.

    Raises
    ------
    PkmcalError
        Target out of reach, singular pose, or not converged.
    """
    xa = as_points(x, "nozzle targets x")
    p = parts(geometry, dk)
    if q_start is None:
        q0 = virtual_columns(geometry, dk).inverse(xa)
    else:
        q0 = as_points(q_start, "starting joints q_start")
        if q0.shape != xa.shape:
            raise PkmcalError(f"q_start must have shape {xa.shape}, got {q0.shape}")
    R0 = np.broadcast_to(np.eye(3), (xa.shape[0], 3, 3))
    sol = rodplate.solve_inverse(lambda qq: rod_ends(qq, p), p.b, p.lengths, p.tool, xa, q0, R0, tol=tol)
    return LinearDeltaPose(tcp=xa.copy(), R=sol.R, q=sol.q, iterations=sol.iterations)


def constraint_jacobians(
    q: ArrayLike,
    geometry: LinearDeltaGeometry,
    dk: ArrayLike | None = None,
    *,
    pose: LinearDeltaPose | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray, LinearDeltaPose]:
    """``J_X``, ``J_kC`` and ``J_q`` of the rod equations at the exact pose: ``J_X dX = J_kC dk + J_q dq``.

    For ``f_ij = (|A_ij B_ij|^2 - l_ij^2) / 2`` and ``e = B_ij - A_ij``: ``J_X`` has rows
    ``[e^T, ((B_ij - C) x e)^T]`` (eq. 18) and ``J_kC = -df/dk`` (as eqs. 12-17) has, per rod,

    * ``da_ij``: ``e^T``;  ``db_ij``: ``-e^T Rot(alpha)``;  ``dl_ij``: ``l_ij``;
    * ``tilt_u``, ``tilt_t`` of tower ``i``: ``lambda_i e^T ((J_l(tilt_i) a) x w_i)``, ``a = u_i`` or ``t_i``
      (``J_l`` the left Jacobian of SO(3), exact at any tilt);
    * ``o_i``: ``e^T w_i``;  ``s_i``: ``q_i e^T w_i``;

    and ``J_q`` (shape (N, 6, 3)) the column ``(1 + s_i) e^T w_i`` of tower ``i``.

    Returns
    -------
    J_X : ndarray, shape (N, 6, 6)
    J_kC : ndarray, shape (N, 6, 54)
    J_q : ndarray, shape (N, 6, 3)
    pose : LinearDeltaPose
        The forward solution at which they were evaluated (the one given, when given: it must be
        :func:`forward_pose` at the same ``q`` and ``dk``).
    """
    if pose is None:
        pose = forward_pose(q, geometry, dk)
    p = parts(geometry, dk)
    qa = pose.q
    n = qa.shape[0]
    A, dA = rod_ends(qa, p)
    B = rodplate.plate_points(pose.tcp, pose.R, p.b, p.tool)
    e = B - A
    JX = rodplate.pose_jacobian(A, B, pose.tcp)
    Jq = np.einsum("nmi,nmij->nmj", e, dA)
    rods = np.arange(N_RODS)
    base = rods * _ROD_BLOCK
    Jk = np.zeros((n, N_RODS, COMPLETE_LAYOUT.size))
    Jb = -np.einsum("nmi,nij->nmj", e, pose.R)
    for c in range(3):
        Jk[:, rods, base + c] = e[:, :, c]
        Jk[:, rods, base + 3 + c] = Jb[:, :, c]
    Jk[:, rods, base + 6] = p.lengths
    u, t = tower_frames()
    Jl = left_jacobian(p.tilt)  # (3, 3, 3)
    dw_du = np.cross(np.einsum("ijk,ik->ij", Jl, u), p.w)  # (3, 3)
    dw_dt = np.cross(np.einsum("ijk,ik->ij", Jl, t), p.w)
    lam = p.travel(qa)[:, ROD_TOWER]  # (N, 6)
    ew = np.einsum("nmi,mi->nm", e, p.w[ROD_TOWER])
    cols = _TOWER0 + _TOWER_BLOCK * ROD_TOWER
    Jk[:, rods, cols] = lam * np.einsum("nmi,mi->nm", e, dw_du[ROD_TOWER])
    Jk[:, rods, cols + 1] = lam * np.einsum("nmi,mi->nm", e, dw_dt[ROD_TOWER])
    Jk[:, rods, cols + 2] = ew
    Jk[:, rods, cols + 3] = qa[:, ROD_TOWER] * ew
    return JX, Jk, Jq, pose


def _solve_checked(JX: FloatArray, rhs: FloatArray) -> FloatArray:
    cond = np.linalg.cond(JX)
    bad = ~np.isfinite(cond) | (cond > rodplate.SINGULAR_COND)
    if np.any(bad):
        k = int(np.argmax(bad))
        raise pose_error(
            f"the linear Delta is singular at {{pose}} (condition number of the rod equations "
            f"{cond[k]:.3g} > {rodplate.SINGULAR_COND:.0e})",
            k,
            cond.shape[0],
        )
    out: FloatArray = np.linalg.solve(JX, rhs)
    return out


def sensitivity_complete(
    q: ArrayLike,
    geometry: LinearDeltaGeometry,
    dk: ArrayLike | None = None,
    *,
    pose: LinearDeltaPose | None = None,
) -> FloatArray:
    """Complete sensitivity ``S_C = J_X^-1 J_kC``, eq. (21): ``dX = S_C dk_C`` at the exact pose.

    Parameters
    ----------
    q : array_like, shape (N, 3)
        Joints (mm).
    geometry : LinearDeltaGeometry
    dk : array_like, shape (54,), optional
        Errors at which to linearise; zero (the nominal geometry) by default.
    pose : LinearDeltaPose, optional
        :func:`forward_pose` at the same ``q`` and ``dk``, to save the forward solve.

    Returns
    -------
    S_C : ndarray, shape (N, 6, 54)
        Rows ``[dx, dy, dz, dalpha_x, dalpha_y, dalpha_z]`` (mm, rad; ``dalpha`` a left perturbation in
        the base frame), columns in the order of :data:`COMPLETE_LAYOUT`.

    Raises
    ------
    PkmcalError
        Where the forward model fails, or at a singular pose.
    """
    JX, Jk, _, _ = constraint_jacobians(q, geometry, dk, pose=pose)
    return _solve_checked(JX, Jk)


def forward_jacobian(q: ArrayLike, geometry: LinearDeltaGeometry, dk: ArrayLike | None = None) -> FloatArray:
    """Jacobian of the complete forward model with respect to the joints, ``dX = J_X^-1 J_q dq``.

    Returns
    -------
    J : ndarray, shape (N, 6, 3)
        ``dX/dq`` (mm/mm for the nozzle rows, rad/mm for the rotation rows).
    """
    JX, _, Jq, _ = constraint_jacobians(q, geometry, dk)
    return _solve_checked(JX, Jq)


def rod_closure(
    q: ArrayLike, pose: LinearDeltaPose, geometry: LinearDeltaGeometry, dk: ArrayLike | None = None
) -> FloatArray:
    """``|A_ij B_ij| - l_ij`` (mm) for each rod at joints ``q`` and effector pose ``pose``, shape (N, 6)."""
    p = parts(geometry, dk)
    A, _ = rod_ends(as_points(q, "joints q"), p)
    return rodplate.rod_closure(A, pose.tcp, pose.R, p.b, p.tool, p.lengths)


# --------------------------------------------------------------------------------------------------------
# The nominal (perfect printer) model, batched for compensation, and well-spread poses.
# --------------------------------------------------------------------------------------------------------


#: Targets per block of :func:`inverse_nominal` and :func:`compensate_first_order`.
COMPENSATION_BLOCK = 16384


def inverse_nominal(x: ArrayLike, geometry: LinearDeltaGeometry) -> FloatArray:
    """Nominal inverse (eq. 29) in closed form, vectorised: nozzle targets (N, 3) to joints (N, 3) (mm).

    The firmware's formula: ``q_i = (z - t_z) + sqrt(L^2 - (x - t_x - X_i)^2 - (y - t_y - Y_i)^2)`` with
    ``(X_i, Y_i) = (R - r) (cos theta_i, sin theta_i)``. Equal to the complete model's inverse at ``dk = 0``
    (a perfect printer's effector never rotates). A few in-place array operations per tower on blocks of
    :data:`COMPENSATION_BLOCK` targets (which stay in cache): this is the compensation's hot path.

    Raises
    ------
    PkmcalError
        For a non-finite target, or a target out of reach of a tower (naming the target and the tower).
    """
    g = _check_geometry(geometry)
    xa = as_points(x, "nozzle targets x")
    out = np.empty_like(xa)
    for start in range(0, xa.shape[0], COMPENSATION_BLOCK):
        block = slice(start, start + COMPENSATION_BLOCK)
        if not _inverse_nominal_block(xa[block], g, out[block]):
            # The general kernel words the error (target, tower, distance).
            virtual_columns(g).inverse(xa)
    return out


def _inverse_nominal_block(xa: FloatArray, g: LinearDeltaGeometry, q: FloatArray) -> bool:
    """:func:`inverse_nominal` of one block into ``q``; ``False`` when a target is out of reach."""
    p = xa.T - g.tool[:, None]  # (3, n), contiguous rows: nozzle to effector centre
    L2 = g.rod_length**2
    r2 = np.empty(xa.shape[0])
    dx = np.empty(xa.shape[0])
    for i, th in enumerate(TOWER_ANGLES):
        np.subtract(p[0], g.delta_radius * np.cos(th), out=dx)
        np.multiply(dx, dx, out=r2)
        np.subtract(p[1], g.delta_radius * np.sin(th), out=dx)
        np.multiply(dx, dx, out=dx)
        r2 += dx
        np.subtract(L2, r2, out=r2)
        if r2.min(initial=np.inf) < 0:
            return False
        np.sqrt(r2, out=r2)
        r2 += p[2]
        q[:, i] = r2
    return True


def inverse_jacobian_nominal(q: ArrayLike, geometry: LinearDeltaGeometry) -> FloatArray:
    """Nominal inverse Jacobian ``J_S^m``, ``dq = J_S^m dx`` (eq. 32), shape (N, 3, 3) (mm/mm).

    Row ``i`` is ``n_i^T / n_{i,z}`` with ``n_i`` the virtual rod of tower ``i`` (from its carriage to the
    effector centre).
    """
    qa = as_points(q, "joints q")
    return virtual_columns(_check_geometry(geometry)).inverse_jacobian(qa)


#: Condition number of the nominal ``J_X`` above which :func:`workspace_joints` draws a pose again.
WORKSPACE_COND_MAX = 1e3


def workspace_targets(
    geometry: LinearDeltaGeometry, n: int, rng: np.random.Generator, *, height: float | None = None
) -> FloatArray:
    """``n`` nozzle targets uniform in the print cylinder, shape (n, 3) (mm).

    The disc of radius ``print_radius`` on the bed, from ``z = 0`` up to ``height`` (default
    ``print_radius``).
    """
    g = _check_geometry(geometry)
    if n < 1:
        raise PkmcalError(f"number of poses must be >= 1, got {n}")
    top = g.print_radius if height is None else float(height)
    if not np.isfinite(top) or top <= 0:
        raise PkmcalError(f"height must be a positive length in mm, got {height!r}")
    rad = g.print_radius * np.sqrt(rng.uniform(0.0, 1.0, n))
    ang = rng.uniform(0.0, 2.0 * np.pi, n)
    return np.stack([rad * np.cos(ang), rad * np.sin(ang), rng.uniform(0.0, top, n)], axis=-1)


def workspace_joints(
    geometry: LinearDeltaGeometry, n: int, rng: np.random.Generator, *, height: float | None = None
) -> FloatArray:
    """``n`` well-conditioned joint configurations spread over the print cylinder, shape (n, 3) (mm).

    The nominal inverse of :func:`workspace_targets`, keeping poses where the condition number of the
    nominal rod equations ``J_X`` is at most :data:`WORKSPACE_COND_MAX` (the print cylinder of a sound
    geometry is far from that).

    Raises
    ------
    PkmcalError
        When 100 draws do not give ``n`` such poses.
    """
    g = _check_geometry(geometry)
    out = np.empty((0, 3))
    for _ in range(100):
        x = workspace_targets(g, 2 * (n - out.shape[0]) + 8, rng, height=height)
        q = inverse_nominal(x, g)
        p = parts(g)
        A, _ = rod_ends(q, p)
        B = rodplate.plate_points(x, np.broadcast_to(np.eye(3), (x.shape[0], 3, 3)), p.b, p.tool)
        cond = np.linalg.cond(rodplate.pose_jacobian(A, B, x))
        out = np.concatenate([out, q[cond <= WORKSPACE_COND_MAX]])[:n]
        if out.shape[0] == n:
            return out
    raise PkmcalError(f"could not find {n} well-conditioned poses in the print cylinder of this geometry")


#: ``|det K| / prod |k_i|`` at or below which the parallelograms do not hold the effector's orientation
#: (:func:`compensate_first_order`).
ORIENTATION_TOL = 1e-9


def compensate_first_order(x: ArrayLike, geometry: LinearDeltaGeometry, dk: ArrayLike) -> FloatArray:
    """The paper's approximated complete inverse (eqs. 29-33) at the nominal geometry, in closed form.

    Equal to :func:`pkmcal.compensation.compensate_approximate` with
    :class:`pkmcal.robots.linear_delta.LinearDeltaComplete` (the same
    equations), without its Newton forward solutions and 6 x 6 solves: at the nominal geometry the pose of
    ``q = IPR(x)`` is known (nozzle ``x``, effector not rotated) and both rods of a pair are parallel,
    ``e_i = x - t - (R - r) u_i - q_i z``. With ``r_ij`` the row of ``J_kC dk`` of rod ``(i, j)``, the
    difference of a pair's rod equations fixes the effector rotation,
    ``2 d (t_i x e_i) . dalpha = r_i2 - r_i1`` (3 x 3, by Cramer's rule), and their mean gives the nozzle
    error along the virtual rod, ``e_i . dx = (r_i1 + r_i2) / 2 - ((r u_i - t) x e_i) . dalpha``; then
    ``dq_i = (e_i . dx) / e_{i,z}`` (eq. 32) and ``q = IPR(x) - dq`` (eq. 33).

    Parameters
    ----------
    x : array_like, shape (N, 3)
        Nozzle targets (mm), base frame.
    geometry : LinearDeltaGeometry
        Nominal geometry with the nozzle in use now.
    dk : array_like, shape (54,)
        Complete errors (identified base values in place, zero elsewhere).

    Returns
    -------
    q : ndarray, shape (N, 3)
        Compensated joints (mm).

    Raises
    ------
    PkmcalError
        For a target out of reach, or one where the rod pairs do not hold the effector's orientation.
    """
    g = _check_geometry(geometry)
    e_all = COMPLETE_LAYOUT.error_vector(dk, "complete errors dk")
    xa = as_points(x, "nozzle targets x")
    out = np.empty((xa.shape[0], 3))
    # Blocks small enough for the temporaries to stay in cache (about 3x faster than one pass at 1e6).
    for start in range(0, xa.shape[0], COMPENSATION_BLOCK):
        block = slice(start, start + COMPENSATION_BLOCK)
        try:
            out[block] = _compensate_block(xa[block], g, e_all)
        except PkmcalError as exc:
            index = getattr(exc, "pose_index", None)
            if index is None:
                raise
            raise pose_error(exc.pose_template, start + index, xa.shape[0], "target") from None  # type: ignore[attr-defined]
    return out


def _compensate_block(xa: FloatArray, g: LinearDeltaGeometry, e_all: FloatArray) -> FloatArray:
    """:func:`compensate_first_order` on one block of targets (checked by the caller)."""
    q = inverse_nominal(xa, g).T  # (3, N), contiguous rows
    blocks = e_all[:_TOWER0].reshape(3, 2, _ROD_BLOCK)
    towers = e_all[_TOWER0:].reshape(3, _TOWER_BLOCK)
    u, t = tower_frames()
    cx, cy, cz = xa.T - g.tool[:, None]  # effector centre, rows of (3, N)
    # Component arithmetic on (N,) arrays: a few dozen passes, no (N, 3) temporaries.
    e, k, lever, mean, diff = [], [], [], [], []
    for i in range(3):
        ex = cx - g.delta_radius * u[i, 0]
        ey = cy - g.delta_radius * u[i, 1]
        ez = cz - q[i]
        rel = blocks[i, :, 0:3] - blocks[i, :, 3:6]  # (2, 3): da - db of each rod
        m = 0.5 * (rel[0] + rel[1])
        dd = rel[1] - rel[0]
        tilt_u, tilt_t, offset, scale = towers[i]
        gx, gy, _ = tilt_t * u[i] - tilt_u * t[i]
        dl_mean = 0.5 * g.rod_length * (blocks[i, 0, 6] + blocks[i, 1, 6])
        mean.append(
            ex * m[0]
            + ey * m[1]
            + ez * m[2]
            + dl_mean
            + q[i] * (ex * gx + ey * gy)
            + ez * (offset + scale * q[i])
        )
        diff.append(ex * dd[0] + ey * dd[1] + ez * dd[2] + g.rod_length * (blocks[i, 1, 6] - blocks[i, 0, 6]))
        tx, ty = g.rod_spacing * t[i, 0], g.rod_spacing * t[i, 1]
        k.append((ty * ez, -tx * ez, tx * ey - ty * ex))  # 2 d (t_i x e_i)
        ax, ay, az = g.effector_radius * u[i] - g.tool
        lever.append((ay * ez - az * ey, az * ex - ax * ez, ax * ey - ay * ex))  # (r u_i - t) x e_i
        e.append(ez)
    c23, c31, c12 = _cross(k[1], k[2]), _cross(k[2], k[0]), _cross(k[0], k[1])
    det = _dot(k[0], c23)
    size = np.sqrt(_dot(k[0], k[0]) * _dot(k[1], k[1]) * _dot(k[2], k[2]))
    bad = np.abs(det) <= ORIENTATION_TOL * size
    if np.any(bad):
        n = int(np.argmax(bad))
        raise pose_error(
            f"{{pose}} (x = {xa[n].round(6).tolist()} mm): the rod pairs do not hold the effector's "
            "orientation there (singular)",
            n,
            xa.shape[0],
            "target",
        )
    inv_det = 1.0 / det
    dalpha = tuple((diff[0] * c23[c] + diff[1] * c31[c] + diff[2] * c12[c]) * inv_det for c in range(3))
    out = np.empty((xa.shape[0], 3))
    for i in range(3):
        out[:, i] = q[i] - (mean[i] - _dot(lever[i], dalpha)) / e[i]
    return out


_Vec = tuple[FloatArray, FloatArray, FloatArray]


def _cross(a: _Vec, b: _Vec) -> _Vec:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _dot(a: _Vec | tuple[FloatArray, ...], b: _Vec | tuple[FloatArray, ...]) -> FloatArray:
    out: FloatArray = a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
    return out
