"""Simplified (virtual-rod) models of the Delta robot and the classical 33-error calibration model.

Each parallelogram ``i`` is replaced by one virtual rod along its mid-line, so the travelling plate never
rotates and the forward position relationship ``FPR_S`` is a three-sphere intersection (Table 1 of the
paper, left column). The arm rotation follows eqs. (9)-(11).

Conventions (base frame, millimetres and radians)::

    origin at the centre of the actuator axes, z up, plate below the base (z < 0)
    chain i = 1, 2, 3 at theta_i = 60, 180, 300 deg
    u_i = (cos th, sin th, 0)       actuator axis
    v_i = (-sin th, cos th, 0)      outward
    P_i = R v_i                     actuator centre, R = base_radius
    R_i = Pmat_i Q_i(q_i)           eqs. (9)-(11), Pmat_i = [u_i v_i z], Q_i rotation q_i about local x
    E_i = P_i + R_i [0, L_A, 0]^T = P_i + L_A (cos q_i v_i + sin q_i z)      arm end
    B_i = O_p + r v_i               plate end of the virtual rod, |B_i - E_i| = L_B
    x   = O_p + t                   operational point (TCP), t = tool vector, default [0, 0, -h]

``q_i = 0`` is the arm horizontal pointing outward, ``q_i < 0`` below horizontal.

Classical error model (the strongest the literature uses with virtual rods): per chain, the actuator
centre becomes ``P_i + dP_i``; the actuator axis is turned by ``Rot(w_i)``,
``w_i = axis_v v_i + axis_z z`` (the rotation about ``u_i`` is the joint offset); the arm is
``Rot(w_i) R_i(q_i + q0_i) [0, L_A + dLA_i, 0]^T``; the rod length is ``L_B + dLB_i``; the plate point
is ``r v_i + db_i`` (plate frame = base orientation).
The perturbed model is exact, not linearised. With ``c_i = E_i - r v_i - db_i + t`` and
``rho_i = L_B + dLB_i`` the constraints are

.. math:: f_i = \\tfrac12 (|x - c_i|^2 - \\rho_i^2) = 0, \\qquad i = 1, 2, 3,

the form of eq. (2) for a virtual rod. Their differential, the analogue of eqs. (4)-(5),
``n_i^T dx = n_i^T dc_i + rho_i drho_i`` with ``n_i = x - c_i``, gives every Jacobian of this module.

Singularity thresholds (all relative, so independent of the robot's size):

* ``FPR_S``: the sphere centres are degenerate (coincident or collinear) when the sine of the angle at
  ``c_1`` of the triangle ``c_1 c_2 c_3`` or ``|c_2 - c_1| / rho_1`` is at most ``1e-6``; the spheres are
  tangent (plate in the plane of the centres, the two assembly modes merge) when ``|Z^2| <= (1e-7 rho_1)^2``
  with ``Z`` the distance of the solution from that plane, and do not meet when ``Z^2 < -(1e-7 rho_1)^2``.
* ``J_S`` and the sensitivity (parallel singularity): condition number of the constraint matrix
  ``A = [n_1 n_2 n_3]^T`` with rows scaled to unit length above ``1e6``.
* ``J_S^m`` (serial singularity): ``|n_i . dE_i/dq_i| / (rho_i |dE_i/dq_i|) <= 1e-7`` (rod orthogonal to
  the arm's motion).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace

import numpy as np
from numpy.typing import ArrayLike

from pkmcal.errors import PkmcalError
from pkmcal.params import FloatArray, ParameterLayout, as_points, pose_error
from pkmcal.rotations import left_jacobian, rotation_matrix

#: Angles ``theta_i`` of the chains (rad), eq. (10).
CHAIN_ANGLES = np.radians([60.0, 180.0, 300.0])


def chain_frames() -> tuple[FloatArray, FloatArray]:
    """Actuator axes ``u_i`` and outward directions ``v_i`` of the three chains, each shape (3, 3)."""
    th = CHAIN_ANGLES
    u = np.stack([np.cos(th), np.sin(th), np.zeros(3)], axis=-1)
    v = np.stack([-np.sin(th), np.cos(th), np.zeros(3)], axis=-1)
    return u, v


_PER_CHAIN = (
    ("P{i}x", "mm"),
    ("P{i}y", "mm"),
    ("P{i}z", "mm"),
    ("axis{i}_v", "rad"),
    ("axis{i}_z", "rad"),
    ("q0_{i}", "rad"),
    ("LA_{i}", "mm"),
    ("LB_{i}", "mm"),
    ("b{i}x", "mm"),
    ("b{i}y", "mm"),
    ("b{i}z", "mm"),
)

#: Number of classical errors per chain.
N_PER_CHAIN = len(_PER_CHAIN)

#: Classical errors ``dk_S``, chain by chain (i = 1, 2, 3), 11 per chain:
#:
#: * ``P{i}x, P{i}y, P{i}z``: actuator centre position error ``dP_i`` (mm, base frame);
#: * ``axis{i}_v, axis{i}_z``: axis direction errors, small rotations about ``v_i`` and ``z`` (rad);
#: * ``q0_{i}``: joint offset, the arm angle is ``q_i + q0_i`` (rad);
#: * ``LA_{i}``: arm length error (mm);
#: * ``LB_{i}``: virtual rod length error (mm);
#: * ``b{i}x, b{i}y, b{i}z``: plate attachment point error ``db_i`` (mm, plate frame).
CLASSICAL_LAYOUT = ParameterLayout(
    names=tuple(name.format(i=i) for i in (1, 2, 3) for name, _ in _PER_CHAIN),
    units=tuple(unit for _ in (1, 2, 3) for _, unit in _PER_CHAIN),
)

# Offsets of each error inside the block of one chain.
_P, _AXV, _AXZ, _Q0, _LA, _LB, _B = 0, 3, 4, 5, 6, 7, 8

_DEGENERATE_TOL = 1e-6
_TANGENT_TOL = 1e-7
_COND_MAX = 1e6
_SERIAL_TOL = 1e-7


@dataclass(frozen=True)
class DeltaGeometry:
    """Nominal geometry of a Delta robot with virtual rods (mm).

    Parameters
    ----------
    base_radius : float
        ``R``, distance from the base centre to each actuator centre ``P_i``.
    arm_length : float
        ``L_A``, from the actuator axis to the arm end ``E_i``.
    rod_length : float
        ``L_B``, length of the rods (of the virtual rod of each parallelogram).
    platform_radius : float
        ``r``, distance from the plate centre ``O_p`` to the mid-point of each parallelogram's plate side.
    rod_spacing : float
        ``2d``, distance between the two rods of a parallelogram (not used by the simplified model).
    tcp : tuple of 3 float
        Tool vector ``t`` from ``O_p`` to the TCP, plate frame.
    targets : tuple of (str, (x, y, z))
        Named measurement targets (reflectors) on the plate, plate frame (mm); may be empty.
    name, serial : str
        The robot's name and serial number, for reports; empty when not given.
    joint_limits : tuple of 3 (min, max) or None
        Joint range of each actuator (rad), ``min < max`` within ``[-pi, pi]``; ``None`` when not given.

    The defaults are the nominal geometry; at ``q = 0`` the plate centre is
    ``sqrt(L_B^2 - (R + L_A - r)^2) = 893.31`` mm below the base.

    Raises
    ------
    PkmcalError
        Naming the field, for a length that is not a positive finite number, a ``tcp`` that is not
        three finite numbers, a name or serial that is not a string, or joint limits that are not three
        finite ``(min, max)`` pairs with ``min < max`` within ``[-pi, pi]``.
    """

    base_radius: float = 200.0
    arm_length: float = 500.0
    rod_length: float = 1105.93
    platform_radius: float = 48.02
    rod_spacing: float = 100.0
    tcp: tuple[float, float, float] = (0.0, 0.0, -100.0)
    targets: tuple[tuple[str, tuple[float, float, float]], ...] = ()
    name: str = ""
    serial: str = ""
    joint_limits: tuple[tuple[float, float], ...] | None = None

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
                raise PkmcalError(f"DeltaGeometry.{f.name} must be a positive length in mm, got {value!r}")
            object.__setattr__(self, f.name, length)
        tcp = np.asarray(self.tcp, dtype=float)
        if tcp.shape != (3,) or not np.all(np.isfinite(tcp)):
            raise PkmcalError(f"DeltaGeometry.tcp must be 3 finite numbers (mm), got {self.tcp!r}")
        object.__setattr__(self, "tcp", (float(tcp[0]), float(tcp[1]), float(tcp[2])))
        clean = []
        for item in self.targets:
            try:
                name, point = item
                vec = np.asarray(point, dtype=float)
            except (TypeError, ValueError):
                raise PkmcalError(
                    f"DeltaGeometry.targets entries must be (name, [x, y, z]), got {item!r}"
                ) from None
            if not isinstance(name, str) or not name or vec.shape != (3,) or not np.all(np.isfinite(vec)):
                raise PkmcalError(f"DeltaGeometry.targets: {item!r} must be a name and 3 finite numbers (mm)")
            clean.append((name, (float(vec[0]), float(vec[1]), float(vec[2]))))
        names = [n for n, _ in clean]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise PkmcalError(f"DeltaGeometry.targets: duplicated target name(s) {', '.join(dup)}")
        object.__setattr__(self, "targets", tuple(clean))
        for key in ("name", "serial"):
            if not isinstance(getattr(self, key), str):
                raise PkmcalError(f"DeltaGeometry.{key} must be a string, got {getattr(self, key)!r}")
        if self.joint_limits is not None:
            object.__setattr__(self, "joint_limits", _check_limits(self.joint_limits))

    def target(self, name: str) -> FloatArray:
        """Position of the named plate target, plate frame (mm), shape (3,)."""
        for n, p in self.targets:
            if n == name:
                return np.array(p, dtype=float)
        known = ", ".join(n for n, _ in self.targets) or "none defined"
        raise PkmcalError(f"unknown target {name!r} (the robot file's [targets]: {known})")

    @property
    def tool(self) -> FloatArray:
        """Tool vector ``t``, shape (3,) (mm): the TCP is ``x = O_p + t``."""
        return np.array(self.tcp, dtype=float)

    def with_tool(self, tool: tuple[float, float, float]) -> DeltaGeometry:
        """The geometry carrying the robot's tool (the contract's hook, :class:`pkmcal.robots.base.Robot`):
        itself when it already does."""
        return self if self.tcp == tool else replace(self, tcp=tool)


#: The fields of :class:`DeltaGeometry` that are lengths (mm), in robot-file order.
LENGTH_FIELDS = ("base_radius", "arm_length", "rod_length", "platform_radius", "rod_spacing")


def _check_limits(limits: object) -> tuple[tuple[float, float], ...]:
    """``limits`` as three ``(min, max)`` float pairs (rad), or a PkmcalError saying what is wrong."""
    try:
        arr = np.asarray(limits, dtype=float)
    except (TypeError, ValueError):
        arr = np.empty(0)
    if arr.shape != (3, 2) or not np.all(np.isfinite(arr)):
        raise PkmcalError(
            f"DeltaGeometry.joint_limits must be three finite (min, max) pairs in rad, got {limits!r}"
        )
    for i in range(3):
        lo, hi = arr[i]
        if not lo < hi:
            raise PkmcalError(
                f"joint {i + 1}: the lower limit {np.degrees(lo):.6g} deg must be below the upper limit "
                f"{np.degrees(hi):.6g} deg"
            )
        if lo < -np.pi or hi > np.pi:
            raise PkmcalError(
                f"joint {i + 1}: limits {np.degrees(lo):.6g} to {np.degrees(hi):.6g} deg must lie within "
                "-180 to 180 deg"
            )
    return tuple((float(lo), float(hi)) for lo, hi in arr)


def _deg(q: FloatArray) -> str:
    """Joint values of one pose (rad) as a readable string in degrees."""
    return ", ".join(f"{d:.6g}" for d in np.degrees(q))


@dataclass(frozen=True)
class _Chains:
    """Perturbed per-chain quantities, row ``i`` for chain ``i + 1``."""

    v: FloatArray  # (3, 3) outward directions v_i
    P: FloatArray  # (3, 3) actuator centres P_i + dP_i
    W: FloatArray  # (3, 3, 3) axis misalignment rotations Rot(w_i)
    Jv: FloatArray  # (3, 3) J_l(w_i) v_i
    Jz: FloatArray  # (3, 3) J_l(w_i) z
    q0: FloatArray  # (3,)
    LA: FloatArray  # (3,)
    LB: FloatArray  # (3,)
    b: FloatArray  # (3, 3) plate points r v_i + db_i
    t: FloatArray  # (3,)


def _chains(geometry: DeltaGeometry, dk: ArrayLike | None) -> _Chains:
    if not isinstance(geometry, DeltaGeometry):
        raise PkmcalError(f"geometry must be a DeltaGeometry, got {type(geometry).__name__}")
    e = CLASSICAL_LAYOUT.error_vector(dk, "classical errors dk").reshape(3, N_PER_CHAIN)
    g = geometry
    _, v = chain_frames()
    z = np.array([0.0, 0.0, 1.0])
    w = e[:, _AXV, None] * v + e[:, _AXZ, None] * z
    W = rotation_matrix(w)
    Jl = left_jacobian(w)
    LA = g.arm_length + e[:, _LA]
    LB = g.rod_length + e[:, _LB]
    for i in range(3):
        if LA[i] <= 0 or LB[i] <= 0:
            raise PkmcalError(
                f"chain {i + 1}: perturbed arm ({LA[i]:.6g} mm) and rod ({LB[i]:.6g} mm) must be > 0"
            )
    return _Chains(
        v=v,
        P=g.base_radius * v + e[:, _P : _P + 3],
        W=W,
        Jv=np.einsum("ijk,ik->ij", Jl, v),
        Jz=Jl @ z,
        q0=e[:, _Q0],
        LA=LA,
        LB=LB,
        b=g.platform_radius * v + e[:, _B : _B + 3],
        t=g.tool,
    )


def _arms(q: FloatArray, ch: _Chains) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Arm ends ``E`` (N, 3, 3), unit arm directions ``W e`` and ``dE/dq`` (N, 3, 3), chain on axis 1."""
    phi = q + ch.q0
    z = np.array([0.0, 0.0, 1.0])
    c, s = np.cos(phi)[..., None], np.sin(phi)[..., None]
    e_loc = c * ch.v + s * z
    t_loc = -s * ch.v + c * z
    We = np.einsum("ijk,nik->nij", ch.W, e_loc)
    E = ch.P + ch.LA[:, None] * We
    dE = ch.LA[:, None] * np.einsum("ijk,nik->nij", ch.W, t_loc)
    return E, We, dE


def _centres(E: FloatArray, ch: _Chains) -> FloatArray:
    """Sphere centres ``c_i = E_i - r v_i - db_i + t`` on which the TCP lies, shape (N, 3, 3)."""
    return E - ch.b + ch.t


def _trilaterate(c: FloatArray, rho: FloatArray, q: FloatArray) -> FloatArray:
    """Lower intersection of the spheres of centres ``c`` (N, 3, 3) and radii ``rho`` (3,)."""
    n = c.shape[0]
    d12 = c[:, 1] - c[:, 0]
    d13 = c[:, 2] - c[:, 0]
    d = np.linalg.norm(d12, axis=1)
    ex = d12 / np.where(d > 0, d, 1.0)[:, None]
    i_ = np.einsum("nk,nk->n", ex, d13)
    ey_raw = d13 - i_[:, None] * ex
    j = np.linalg.norm(ey_raw, axis=1)
    n13 = np.linalg.norm(d13, axis=1)
    bad = (d <= _DEGENERATE_TOL * rho[0]) | (j <= _DEGENERATE_TOL * n13) | (n13 <= _DEGENERATE_TOL * rho[0])
    if np.any(bad):
        k = int(np.argmax(bad))
        raise pose_error(
            f"the joints of {{pose}} (q = {_deg(q[k])} deg) are a singular pose of the robot: the arm ends "
            "(less the plate offsets) are coincident or collinear, so the plate position is undetermined",
            k,
            n,
        )
    ey = ey_raw / j[:, None]
    ez = np.cross(ex, ey)
    X = (rho[0] ** 2 - rho[1] ** 2 + d**2) / (2.0 * d)
    Y = (rho[0] ** 2 - rho[2] ** 2 + i_**2 + j**2) / (2.0 * j) - i_ * X / j
    Z2 = rho[0] ** 2 - X**2 - Y**2
    tol2 = (_TANGENT_TOL * rho[0]) ** 2
    if np.any(Z2 <= tol2):
        k = int(np.argmax(Z2 <= tol2))
        what = (
            "no plate position closes the three rods (out of the workspace: the spheres of the rods do not "
            "intersect)"
            if Z2[k] < -tol2
            else "the pose is singular: the rods are tangent to one another's spheres (plate in the plane of "
            "the arm ends)"
        )
        raise pose_error(
            f"the joints of {{pose}} (q = {_deg(q[k])} deg) have no forward solution: {what}", k, n
        )
    Z = np.sqrt(Z2)
    sign = np.where(ez[:, 2] > 0, -1.0, 1.0)
    x: FloatArray = c[:, 0] + X[:, None] * ex + Y[:, None] * ey + (sign * Z)[:, None] * ez
    return x


def _solve_forward(q: FloatArray, ch: _Chains) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """``x`` (N, 3), rod vectors ``n_i = x - c_i`` (N, 3, 3), ``W e`` and ``dE/dq`` (N, 3, 3)."""
    E, We, dE = _arms(q, ch)
    c = _centres(E, ch)
    x = _trilaterate(c, ch.LB, q)
    return x, x[:, None, :] - c, We, dE


def _check_parallel(A: FloatArray, rho: FloatArray, q: FloatArray) -> None:
    s = np.linalg.svd(A / rho[:, None], compute_uv=False)
    bad = s[:, -1] * _COND_MAX < s[:, 0]
    if np.any(bad):
        k = int(np.argmax(bad))
        cond = s[k, 0] / s[k, -1] if s[k, -1] > 0 else np.inf
        raise pose_error(
            f"parallel singularity at {{pose}} (q = {_deg(q[k])} deg): the rods cannot hold the plate "
            f"(condition number of the rod directions {cond:.3g} > {_COND_MAX:.0e})",
            k,
            q.shape[0],
        )


def forward_simplified(q: ArrayLike, geometry: DeltaGeometry, dk: ArrayLike | None = None) -> FloatArray:
    """Simplified forward position relationship ``x = FPR_S(q, k_S)`` (Table 1), in closed form.

    The TCP lies on the three spheres of centres ``c_i = E_i(q_i) - r v_i - db_i + t`` and radii
    ``L_B + dLB_i``; of their two intersections this returns the lower one (smaller ``z``, plate below
    the base), by trilateration in the frame of the centres.

    Parameters
    ----------
    q : array_like, shape (N, 3)
        Joint values (rad).
    geometry : DeltaGeometry
        Nominal geometry.
    dk : array_like, shape (33,), optional
        Classical errors in the order of :data:`CLASSICAL_LAYOUT` (mm, rad); zero when omitted.

    Returns
    -------
    x : ndarray, shape (N, 3)
        TCP positions (mm), base frame.

    Raises
    ------
    PkmcalError
        Where the spheres do not intersect (out of the workspace), are tangent or their centres are
        degenerate (singular); the message names the pose.
    """
    qa = as_points(q, "joint values q")
    return _solve_forward(qa, _chains(geometry, dk))[0]


def virtual_rod_closure(
    q: ArrayLike, x: ArrayLike, geometry: DeltaGeometry, dk: ArrayLike | None = None
) -> FloatArray:
    """``|x - c_i| - (L_B + dLB_i)`` for the three virtual rods at joints ``q`` and TCP ``x``, (N, 3) (mm).

    ``c_i`` are the sphere centres of :func:`forward_simplified`; zero where ``x`` solves the model.
    """
    qa = as_points(q, "joint values q")
    ch = _chains(geometry, dk)
    E, _, _ = _arms(qa, ch)
    c = _centres(E, ch)
    out: FloatArray = np.linalg.norm(as_points(x, "TCP x")[:, None, :] - c, axis=-1) - ch.LB
    return out


def inverse_simplified(x: ArrayLike, geometry: DeltaGeometry, dk: ArrayLike | None = None) -> FloatArray:
    """Simplified inverse position relationship ``q = IPR_S(x, k_S)`` (Table 1), in closed form.

    For chain ``i``, with ``D = Rot(w_i)^T (x - t + r v_i + db_i - P_i - dP_i)`` and
    ``phi = q_i + q0_i`` the arm angle, the rod constraint reads

    .. math:: a \\cos\\phi + b \\sin\\phi = c, \\quad a = 2 L_A' D\\cdot v_i, \\quad
              b = 2 L_A' D\\cdot z, \\quad c = |D|^2 + L_A'^2 - L_B'^2

    (primes: perturbed lengths). Its roots are ``phi = atan2(b, a) +- arccos(c / sqrt(a^2 + b^2))``,
    mirror images about the direction of ``D`` in the arm plane. This returns the ``+`` root, which turns
    the arm from ``D`` (pointing down to the plate) towards ``+v_i``: the elbow outward, arm end further
    from the axis of symmetry than with the ``-`` (knee inward) root. It is the root equal to 0 at the
    nominal pose ``q = 0`` and continuous in the workspace; ``q`` is wrapped to ``[-pi, pi)``.

    Parameters
    ----------
    x : array_like, shape (N, 3)
        TCP positions (mm), base frame.
    geometry : DeltaGeometry
        Nominal geometry.
    dk : array_like, shape (33,), optional
        Classical errors in the order of :data:`CLASSICAL_LAYOUT` (mm, rad); zero when omitted.

    Returns
    -------
    q : ndarray, shape (N, 3)
        Joint values (rad).

    Raises
    ------
    PkmcalError
        For a target out of reach of a chain (``|c| > sqrt(a^2 + b^2)``), and for one that puts a rod's
        plate end on that chain's actuator axis (``sqrt(a^2 + b^2) <= 1e-6 L_A' L_B'``, arm angle
        undetermined); the message names the pose, the target and the chain.
    """
    xa = as_points(x, "TCP positions x")
    ch = _chains(geometry, dk)
    z = np.array([0.0, 0.0, 1.0])
    B = (xa - ch.t)[:, None, :] + ch.b
    D = np.einsum("ikj,nik->nij", ch.W, B - ch.P)
    a = 2.0 * ch.LA * np.einsum("nij,ij->ni", D, ch.v)
    b = 2.0 * ch.LA * (D @ z)
    c = np.einsum("nij,nij->ni", D, D) + ch.LA**2 - ch.LB**2
    M = np.hypot(a, b)
    axial = M <= _DEGENERATE_TOL * ch.LA * ch.LB
    if np.any(axial):
        k, i = (int(m) for m in np.argwhere(axial)[0])
        raise pose_error(
            f"{{pose}} (x = {xa[k].round(6).tolist()} mm) puts the rod end of chain {i + 1} on its actuator "
            "axis: the arm angle is undetermined",
            k,
            xa.shape[0],
            "target",
        )
    bad = np.abs(c) > M
    if np.any(bad):
        k, i = (int(m) for m in np.argwhere(bad)[0])
        raise pose_error(
            f"{{pose}} (x = {xa[k].round(6).tolist()} mm) is out of reach of chain {i + 1}: its rod cannot "
            f"join the arm at any joint angle (reach ratio {abs(c[k, i]) / M[k, i]:.6g} > 1)",
            k,
            xa.shape[0],
            "target",
        )
    phi = np.arctan2(b, a) + np.arccos(c / M)
    q: FloatArray = np.mod(phi - ch.q0 + np.pi, 2.0 * np.pi) - np.pi
    return q


def _velocity_matrices(
    q: ArrayLike, geometry: DeltaGeometry, dk: ArrayLike | None
) -> tuple[FloatArray, FloatArray, FloatArray, _Chains, FloatArray]:
    """``A`` (N, 3, 3), diagonal of ``B`` (N, 3) with ``A dx = B dq``, ``|dE/dq|`` (N, 3), chains, ``q``."""
    qa = as_points(q, "joint values q")
    ch = _chains(geometry, dk)
    _, A, _, dE = _solve_forward(qa, ch)
    Bd = np.einsum("nij,nij->ni", A, dE)
    return A, Bd, np.linalg.norm(dE, axis=2), ch, qa


def jacobian_simplified(q: ArrayLike, geometry: DeltaGeometry, dk: ArrayLike | None = None) -> FloatArray:
    """Simplified forward Jacobian ``J_S``, ``dx = J_S dq`` (Table 1).

    From the differentiated rod constraints ``n_i^T dx = n_i^T (dE_i/dq_i) dq_i`` with
    ``n_i = x - c_i``: ``A dx = B dq``, ``A = [n_1 n_2 n_3]^T``, ``B = diag(n_i^T dE_i/dq_i)``, so
    ``J_S = A^-1 B``.

    Parameters
    ----------
    q : array_like, shape (N, 3)
        Joint values (rad).
    geometry : DeltaGeometry
        Nominal geometry.
    dk : array_like, shape (33,), optional
        Classical errors in the order of :data:`CLASSICAL_LAYOUT` (mm, rad); zero when omitted.

    Returns
    -------
    J_S : ndarray, shape (N, 3, 3)
        ``dx/dq`` (mm/rad); column ``j`` is the TCP velocity for a unit velocity of joint ``j``.

    Raises
    ------
    PkmcalError
        Where ``FPR_S`` fails, and at a parallel singularity (condition number of ``A`` with unit rows
        above 1e6).
    """
    A, Bd, _, ch, qa = _velocity_matrices(q, geometry, dk)
    _check_parallel(A, ch.LB, qa)
    return np.linalg.solve(A, Bd[:, :, None] * np.eye(3))


def inverse_jacobian_simplified(
    q: ArrayLike, geometry: DeltaGeometry, dk: ArrayLike | None = None
) -> FloatArray:
    """Simplified inverse Jacobian ``J_S^m``, ``dq = J_S^m dx`` (Table 1): ``J_S^m = B^-1 A``.

    Row ``i`` is ``n_i^T / (n_i^T dE_i/dq_i)``, with ``A``, ``B`` and ``n_i`` as in
    :func:`jacobian_simplified`.

    Parameters
    ----------
    q : array_like, shape (N, 3)
        Joint values (rad).
    geometry : DeltaGeometry
        Nominal geometry.
    dk : array_like, shape (33,), optional
        Classical errors in the order of :data:`CLASSICAL_LAYOUT` (mm, rad); zero when omitted.

    Returns
    -------
    J_Sm : ndarray, shape (N, 3, 3)
        ``dq/dx`` (rad/mm).

    Raises
    ------
    PkmcalError
        Where ``FPR_S`` fails, and at a serial singularity: a rod orthogonal to its arm's motion,
        ``|n_i . dE_i/dq_i| <= 1e-7 |n_i| |dE_i/dq_i|``.
    """
    A, Bd, dEn, ch, qa = _velocity_matrices(q, geometry, dk)
    bad = np.abs(Bd) <= _SERIAL_TOL * ch.LB * dEn
    if np.any(bad):
        k, i = (int(m) for m in np.argwhere(bad)[0])
        raise pose_error(
            f"serial singularity at {{pose}} (q = {_deg(qa[k])} deg): rod {i + 1} is orthogonal to the "
            "motion of its arm end",
            k,
            qa.shape[0],
        )
    return A / Bd[:, :, None]


def sensitivity_classical(q: ArrayLike, geometry: DeltaGeometry, dk: ArrayLike | None = None) -> FloatArray:
    """Sensitivity of ``FPR_S`` to the classical errors, ``dx = S dk_S`` (Table 1, ``S_S``).

    Implicit differentiation of the three sphere constraints at the perturbed geometry
    ``geometry + dk``: ``A dx = G dk`` with ``A = [n_1 n_2 n_3]^T`` and row ``i`` of ``G`` equal to
    ``n_i^T dc_i/dk + rho_i drho_i/dk``, non-zero only in the 11 columns of chain ``i``:

    * ``dP_i``: ``n_i^T``;  ``db_i``: ``-n_i^T``;  ``dLB_i``: ``rho_i``;
    * ``dLA_i``: ``n_i . (Rot(w_i) e_i)`` with ``e_i = cos(phi) v_i + sin(phi) z``;
    * ``q0_i``: ``n_i . dE_i/dq_i``;
    * ``axis_v``, ``axis_z``: ``n_i . ((J_l(w_i) a) x (E_i - P_i))`` with ``a = v_i`` or ``z`` and
      ``J_l`` the left Jacobian of SO(3), exact for non-zero ``w_i``.

    Parameters
    ----------
    q : array_like, shape (N, 3)
        Joint values (rad).
    geometry : DeltaGeometry
        Nominal geometry.
    dk : array_like, shape (33,), optional
        Classical errors at which to linearise (mm, rad); zero (the nominal model) when omitted.

    Returns
    -------
    S : ndarray, shape (N, 3, 33)
        Rows ``dx, dy, dz`` (mm), columns in the order of :data:`CLASSICAL_LAYOUT` (mm/mm, mm/rad).

    Raises
    ------
    PkmcalError
        Where ``FPR_S`` fails, and at a parallel singularity (as :func:`jacobian_simplified`).
    """
    qa = as_points(q, "joint values q")
    ch = _chains(geometry, dk)
    _, nvec, We, dE = _solve_forward(qa, ch)
    _check_parallel(nvec, ch.LB, qa)
    arm = ch.LA[:, None] * We
    G = np.zeros((qa.shape[0], 3, CLASSICAL_LAYOUT.size))
    for i in range(3):
        o = N_PER_CHAIN * i
        ni = nvec[:, i]
        G[:, i, o + _P : o + _P + 3] = ni
        G[:, i, o + _AXV] = np.einsum("nk,nk->n", ni, np.cross(ch.Jv[i], arm[:, i]))
        G[:, i, o + _AXZ] = np.einsum("nk,nk->n", ni, np.cross(ch.Jz[i], arm[:, i]))
        G[:, i, o + _Q0] = np.einsum("nk,nk->n", ni, dE[:, i])
        G[:, i, o + _LA] = np.einsum("nk,nk->n", ni, We[:, i])
        G[:, i, o + _LB] = ch.LB[i]
        G[:, i, o + _B : o + _B + 3] = -ni
    return np.linalg.solve(nvec, G)


@dataclass(frozen=True, eq=False)
class ClassicalDelta:
    """A Delta robot with virtual rods: a nominal geometry and its 33 classical errors.

    Parameters
    ----------
    geometry : DeltaGeometry
        Nominal geometry.
    errors : ndarray, shape (33,)
        Classical errors ``dk_S`` in the order of :data:`CLASSICAL_LAYOUT` (mm, rad); zero by default.
    """

    geometry: DeltaGeometry
    errors: FloatArray = field(default_factory=lambda: np.zeros(CLASSICAL_LAYOUT.size))

    def __post_init__(self) -> None:
        if not isinstance(self.geometry, DeltaGeometry):
            raise PkmcalError(f"geometry must be a DeltaGeometry, got {type(self.geometry).__name__}")
        e = CLASSICAL_LAYOUT.error_vector(self.errors, "classical errors dk").copy()
        e.setflags(write=False)
        object.__setattr__(self, "errors", e)

    @property
    def layout(self) -> ParameterLayout:
        """Layout of :attr:`errors`, :data:`CLASSICAL_LAYOUT`."""
        return CLASSICAL_LAYOUT

    def forward(self, q: ArrayLike) -> FloatArray:
        """:func:`forward_simplified` with this geometry and errors; ``(N, 3) -> (N, 3)``."""
        return forward_simplified(q, self.geometry, self.errors)

    def inverse(self, x: ArrayLike) -> FloatArray:
        """:func:`inverse_simplified` with this geometry and errors; ``(N, 3) -> (N, 3)``."""
        return inverse_simplified(x, self.geometry, self.errors)

    def jacobian(self, q: ArrayLike) -> FloatArray:
        """:func:`jacobian_simplified` with this geometry and errors; shape ``(N, 3, 3)``."""
        return jacobian_simplified(q, self.geometry, self.errors)

    def inverse_jacobian(self, q: ArrayLike) -> FloatArray:
        """:func:`inverse_jacobian_simplified` with this geometry and errors; shape ``(N, 3, 3)``."""
        return inverse_jacobian_simplified(q, self.geometry, self.errors)

    def sensitivity(self, q: ArrayLike) -> FloatArray:
        """:func:`sensitivity_classical` at this geometry and errors; shape ``(N, 3, 33)``."""
        return sensitivity_classical(q, self.geometry, self.errors)
