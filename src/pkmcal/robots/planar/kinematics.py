"""The paper's 1-dof planar parallelogram mechanism (section III, Fig. 3).

Base frame ``(O_b, x_b, y_b)``; plate frame ``(O_p, x_p, y_p)`` turned by ``alpha`` from the base frame.
Points, as listed under Fig. 3::

    A1 = (-a1x, 0)                       A2 = (a2x, a2y)
    B1 = O_p - b1x x_p                   B2 = O_p + b2x x_p + b2y y_p
    C  = O_p - h y_p                     (the TCP, tool length h)
    B1 = A1 + l1 u,   u = [sin(q0 + q), -cos(q0 + q)]      eq. (61)
    |A2 B2| = l2

The operational coordinate is the x of C. The complete pose is ``X = [x, y, alpha]`` of C (mm, mm, rad).
The simplified model (Fig. 3, right) is one virtual rod of length ``l`` turning about ``O_b``:
``x = l sin(q + q0)``, eq. (34).

Departures from the printed equations (checked against finite differences of the closed-form models,
see ``docs/conventions.md``):

* (37) reads ``qdot = xdot / cos(q + q0)``; it is ``qdot = xdot / (l cos(q + q0))``.
* (38) reads ``-dl``; it is ``+dl``: ``dx/dl = sin(q + q0)``.
* (48) gives ``G = (h - b2y) / l2``; the tool length cancels from the loop (42)-(43): ``G = -b2y / l2``.
  (52) subtracts ``gamma_b``; (50) is solved for ``alpha + gamma_p``. We solve the loop as a circle
  intersection (same two roots as (52)).
* Row 3 of (65): the actuator relation (55) ignores that A1 itself moves with ``a1x`` (an entry ``v`` is
  missing in the ``da1x`` column), and the ``dq0`` entry is ``+l``, not ``-l``, for the ``u`` of (61).
"""

from __future__ import annotations

from dataclasses import astuple, dataclass, fields

import numpy as np
from numpy.typing import ArrayLike

from pkmcal.errors import PkmcalError
from pkmcal.params import FloatArray, ParameterLayout, pose_error

#: Complete parameters ``k_C``, eq. (39); also the order of the errors ``dk_C``, eq. (40).
COMPLETE_LAYOUT = ParameterLayout(
    names=("q0", "a1x", "a2x", "a2y", "b1x", "b2x", "b2y", "l1", "l2"),
    units=("rad", "mm", "mm", "mm", "mm", "mm", "mm", "mm", "mm"),
)

#: Simplified parameters ``k_S = [q0, l]``, eq. (74).
SIMPLIFIED_LAYOUT = ParameterLayout(names=("q0", "l"), units=("rad", "mm"))

#: Components of the complete pose ``X`` of the TCP, eq. (68).
POSE_NAMES = ("x", "y", "alpha")
POSE_UNITS = ("mm", "mm", "rad")

#: Preferred order of parameters in the base: reproduces the paper's base (73).
PAPER_BASE_PRIORITY = ("q0", "l1", "l2", "a2x", "a2y", "b1x")

# Below this |cos|, the circle intersection or the virtual rod is taken as singular.
_SINGULAR_TOL = 1e-9


@dataclass(frozen=True)
class PlanarGeometry:
    """Complete geometry ``k_C`` of the planar mechanism (mm, rad), eq. (39), nominal values of Table 2."""

    q0: float = 0.0
    a1x: float = 125.0
    a2x: float = 125.0
    a2y: float = 0.0
    b1x: float = 125.0
    b2x: float = 125.0
    b2y: float = 0.0
    l1: float = 950.0
    l2: float = 950.0

    def to_vector(self) -> FloatArray:
        """Parameters as a vector, shape (9,), in the order of :data:`COMPLETE_LAYOUT`."""
        return np.array(astuple(self), dtype=float)

    @classmethod
    def from_vector(cls, values: ArrayLike) -> PlanarGeometry:
        """Geometry from a vector, shape (9,), in the order of :data:`COMPLETE_LAYOUT`."""
        v = COMPLETE_LAYOUT.check_vector(values, "planar geometry")
        if v.shape != (COMPLETE_LAYOUT.size,):
            raise PkmcalError(f"planar geometry must have shape (9,), got {v.shape}")
        return cls(*(float(x) for x in v))

    def perturbed(self, dk: ArrayLike) -> PlanarGeometry:
        """Geometry with errors ``dk`` (shape (9,), mm and rad) added."""
        return PlanarGeometry.from_vector(self.to_vector() + COMPLETE_LAYOUT.check_vector(dk, "dk"))

    def simplified(self) -> FloatArray:
        """Simplified parameters ``k_S = [q0, l]`` of this geometry, shape (2,); ``l`` is the mean rod."""
        return np.array([self.q0, 0.5 * (self.l1 + self.l2)])


assert [f.name for f in fields(PlanarGeometry)] == list(COMPLETE_LAYOUT.names)

#: Errors of Table 2 (mm, rad), in the order of :data:`COMPLETE_LAYOUT`.
TABLE2_ERRORS = np.array([np.radians(0.01), 1.0, 0.0, 3.0, 0.0, -2.0, 0.0, 1.0, -1.0])


@dataclass(frozen=True)
class PlanarPose:
    """Solution of the complete forward position relationship for ``N`` joint values.

    Attributes
    ----------
    x, y : ndarray, shape (N,)
        TCP position (mm), base frame.
    alpha : ndarray, shape (N,)
        Plate angle (rad) from ``x_b`` to ``x_p``, counter-clockwise positive.
    A1, A2, B1, B2, Op, C : ndarray, shape (N, 2)
        The points of Fig. 3 (mm), base frame.
    """

    x: FloatArray
    y: FloatArray
    alpha: FloatArray
    A1: FloatArray
    A2: FloatArray
    B1: FloatArray
    B2: FloatArray
    Op: FloatArray
    C: FloatArray

    def as_array(self) -> FloatArray:
        """The complete pose ``X = [x, y, alpha]``, shape (N, 3)."""
        return np.stack([self.x, self.y, self.alpha], axis=-1)


def _joints(q: ArrayLike) -> FloatArray:
    qa = np.atleast_1d(np.asarray(q, dtype=float))
    if qa.ndim != 1:
        raise PkmcalError(f"joint values q must have shape (N,), got {qa.shape}")
    if not np.all(np.isfinite(qa)):
        raise PkmcalError("joint values q contain non-finite values")
    return qa


def _plate_axes(alpha: FloatArray) -> tuple[FloatArray, FloatArray]:
    c, s = np.cos(alpha), np.sin(alpha)
    return np.stack([c, s], axis=-1), np.stack([-s, c], axis=-1)


def forward_complete(q: ArrayLike, geometry: PlanarGeometry, h: float) -> PlanarPose:
    """Complete forward position relationship ``FPR_C``, eqs. (41)-(52), in closed form.

    ``B1 = A1 + l1 u`` is known from ``q``; ``B2`` lies on the circle of centre ``B1`` and radius
    ``l_p = |B1 B2|`` and on the circle of centre ``A2`` and radius ``l2``. With ``D = B1 - A2`` and
    ``psi = alpha + gamma_p`` the direction of ``B1 B2``, the loop (42)-(43) gives
    ``D . [cos psi, sin psi] = (l2^2 - |D|^2 - l_p^2) / (2 l_p)``, the form of eq. (50), whence
    ``psi = atan2(D_y, D_x) + arccos(.)``. Of the two roots (the sign of the square root in (52)) this is
    the one with ``B1 B2`` counter-clockwise from ``B1 A2``: the open parallelogram, ``alpha = 0`` at the
    nominal geometry. The other root is the crossed assembly.

    Parameters
    ----------
    q : array_like, shape (N,)
        Joint values (rad).
    geometry : PlanarGeometry
    h : float
        Tool length (mm), ``C = O_p - h y_p``.

    Returns
    -------
    PlanarPose

    Raises
    ------
    PkmcalError
        Where the mechanism cannot be assembled (the circles do not meet) or is at a singular pose (they
        touch).
    """
    g = geometry
    qa = _joints(q)
    n = qa.size
    th = qa + g.q0
    u = np.stack([np.sin(th), -np.cos(th)], axis=-1)
    A1 = np.broadcast_to(np.array([-g.a1x, 0.0]), (n, 2)).copy()
    A2 = np.broadcast_to(np.array([g.a2x, g.a2y]), (n, 2)).copy()
    B1 = A1 + g.l1 * u
    D = B1 - A2
    rho = np.hypot(D[:, 0], D[:, 1])
    lp = float(np.hypot(g.b1x + g.b2x, g.b2y))
    if lp <= 0.0:
        raise PkmcalError("plate points B1 and B2 coincide (b1x + b2x = b2y = 0): no mechanism")
    gamma_p = float(np.arctan2(g.b2y, g.b1x + g.b2x))
    c = (g.l2**2 - rho**2 - lp**2) / (2.0 * lp * rho)
    bad = np.abs(c) >= 1.0 - _SINGULAR_TOL
    if np.any(bad):
        k = int(np.argmax(bad))
        what = "cannot be assembled" if abs(c[k]) > 1.0 else "is singular (rod 2 aligned with B1 B2)"
        raise pose_error(
            f"planar mechanism {what} at q = {np.degrees(qa[k]):.6g} deg "
            f"({{pose}}; cos of the loop angle = {c[k]:.9g})",
            k,
            n,
        )
    psi = np.arctan2(D[:, 1], D[:, 0]) + np.arccos(c)
    alpha = np.angle(np.exp(1j * (psi - gamma_p)))
    xp, yp = _plate_axes(alpha)
    Op = B1 + g.b1x * xp
    B2 = Op + g.b2x * xp + g.b2y * yp
    C = Op - h * yp
    return PlanarPose(x=C[:, 0], y=C[:, 1], alpha=alpha, A1=A1, A2=A2, B1=B1, B2=B2, Op=Op, C=C)


def constraint_jacobians(
    q: ArrayLike, geometry: PlanarGeometry, h: float
) -> tuple[FloatArray, FloatArray, PlanarPose]:
    """``J_X`` and ``J_kC`` of the linearised loop equations, eq. (63): ``J_X dX = J_kC dk_C``.

    Exact derivatives at any geometry (not only the nominal one) of the three equations

    * ``f1 = (|A1 B1|^2 - l1^2) / 2``,
    * ``f2 = (|A2 B2|^2 - l2^2) / 2``,
    * ``f3 = w . A1B1`` with ``w = [cos(q + q0), sin(q + q0)]`` (the actuator relation, eq. 55),

    with ``J_X = df/dX`` and ``J_kC = -df/dk_C``. At the nominal geometry rows 1 and 2 are ``l`` times those
    of (64)-(65), and row 3 is (64)-(65) corrected (module docstring).

    Parameters
    ----------
    q : array_like, shape (N,)
        Joint values (rad).
    geometry : PlanarGeometry
        Geometry at which to linearise.
    h : float
        Tool length (mm).

    Returns
    -------
    J_X : ndarray, shape (N, 3, 3)
    J_kC : ndarray, shape (N, 3, 9)
    pose : PlanarPose
        The forward solution at which they were evaluated.
    """
    g = geometry
    pose = forward_complete(q, g, h)
    n = pose.x.size
    th = _joints(q) + g.q0
    xp, yp = _plate_axes(pose.alpha)
    e1 = pose.B1 - pose.A1
    e2 = pose.B2 - pose.A2
    w = np.stack([np.cos(th), np.sin(th)], axis=-1)
    dw = np.stack([-np.sin(th), np.cos(th)], axis=-1)
    dB1_da = -h * xp - g.b1x * yp
    dB2_da = -h * xp + g.b2x * yp - g.b2y * xp

    def dot(a: FloatArray, b: FloatArray) -> FloatArray:
        return np.einsum("ni,ni->n", a, b)

    JX = np.zeros((n, 3, 3))
    JX[:, 0, :2] = e1
    JX[:, 0, 2] = dot(e1, dB1_da)
    JX[:, 1, :2] = e2
    JX[:, 1, 2] = dot(e2, dB2_da)
    JX[:, 2, :2] = w
    JX[:, 2, 2] = dot(w, dB1_da)

    Fk = np.zeros((n, 3, 9))
    i = COMPLETE_LAYOUT.index
    Fk[:, 0, i("a1x")] = e1[:, 0]
    Fk[:, 0, i("b1x")] = -dot(e1, xp)
    Fk[:, 0, i("l1")] = -g.l1
    Fk[:, 1, i("a2x")] = -e2[:, 0]
    Fk[:, 1, i("a2y")] = -e2[:, 1]
    Fk[:, 1, i("b2x")] = dot(e2, xp)
    Fk[:, 1, i("b2y")] = dot(e2, yp)
    Fk[:, 1, i("l2")] = -g.l2
    Fk[:, 2, i("q0")] = dot(dw, e1)
    Fk[:, 2, i("a1x")] = w[:, 0]
    Fk[:, 2, i("b1x")] = -dot(w, xp)
    return JX, -Fk, pose


def sensitivity_complete(q: ArrayLike, geometry: PlanarGeometry, h: float) -> FloatArray:
    """Complete sensitivity ``S_C = J_X^-1 J_kC``, eqs. (63)-(67): ``dX = S_C dk_C``.

    Parameters
    ----------
    q : array_like, shape (N,)
        Joint values (rad).
    geometry : PlanarGeometry
        Geometry at which to linearise (the nominal one for the paper's method).
    h : float
        Tool length (mm).

    Returns
    -------
    S_C : ndarray, shape (N, 3, 9)
        Rows ``[dx, dy, dalpha]`` (mm, mm, rad), columns in the order of :data:`COMPLETE_LAYOUT`.
    """
    JX, JkC, _ = constraint_jacobians(q, geometry, h)
    cond = np.linalg.cond(JX)
    if np.any(~np.isfinite(cond) | (cond > 1e12)):
        k = int(np.argmax(~np.isfinite(cond) | (cond > 1e12)))
        raise pose_error(
            f"the planar mechanism is at a singular configuration at {{pose}} (the closure equations do "
            f"not determine the plate pose: condition number {cond[k]:.3g})",
            k,
            cond.size,
        )
    return np.linalg.solve(JX, JkC)


def _simplified(ks: ArrayLike) -> tuple[float, float]:
    k = SIMPLIFIED_LAYOUT.check_vector(ks, "simplified parameters k_S")
    if k.shape != (2,):
        raise PkmcalError(f"simplified parameters k_S must have shape (2,), got {k.shape}")
    if k[1] <= 0:
        raise PkmcalError(f"virtual rod length l must be positive, got {k[1]}")
    return float(k[0]), float(k[1])


def forward_simplified(q: ArrayLike, ks: ArrayLike) -> FloatArray:
    """Simplified forward position relationship ``x = l sin(q + q0)``, eq. (34).

    Parameters
    ----------
    q : array_like, shape (N,)
        Joint values (rad).
    ks : array_like, shape (2,)
        ``[q0, l]`` (rad, mm).

    Returns
    -------
    x : ndarray, shape (N,)
        TCP x (mm).
    """
    q0, length = _simplified(ks)
    return length * np.sin(_joints(q) + q0)


def inverse_simplified(x: ArrayLike, ks: ArrayLike) -> FloatArray:
    """Simplified inverse position relationship ``q = arcsin(x / l) - q0``, eq. (35).

    Raises
    ------
    PkmcalError
        For a target out of reach (``|x| >= l``).
    """
    q0, length = _simplified(ks)
    xa = _joints(x)
    r = xa / length
    if np.any(np.abs(r) >= 1.0):
        k = int(np.argmax(np.abs(r) >= 1.0))
        raise PkmcalError(
            f"target x = {xa[k]:.6g} mm is out of reach (|x| must be below l = {length:.6g} mm)"
        )
    return np.arcsin(r) - q0


def jacobian_simplified(q: ArrayLike, ks: ArrayLike) -> FloatArray:
    """Simplified forward Jacobian ``J_S = dx/dq = l cos(q + q0)``, eq. (36); shape (N,)."""
    q0, length = _simplified(ks)
    return length * np.cos(_joints(q) + q0)


def inverse_jacobian_simplified(q: ArrayLike, ks: ArrayLike) -> FloatArray:
    """Simplified inverse Jacobian ``J_S^m = 1 / (l cos(q + q0))``, eq. (37) corrected; shape (N,).

    Raises
    ------
    PkmcalError
        At a singular pose (``cos(q + q0) = 0``).
    """
    J = jacobian_simplified(q, ks)
    _, length = _simplified(ks)
    if np.any(np.abs(J) < _SINGULAR_TOL * length):
        raise PkmcalError("simplified planar Jacobian is singular (q + q0 = +-90 deg)")
    return 1.0 / J


def sensitivity_simplified(q: ArrayLike, ks: ArrayLike) -> FloatArray:
    """Simplified sensitivity ``dx = [l cos(q + q0), sin(q + q0)] [dq0, dl]``, eq. (38) corrected.

    Returns
    -------
    S_S : ndarray, shape (N, 1, 2)
    """
    q0, length = _simplified(ks)
    th = _joints(q) + q0
    return np.stack([length * np.cos(th), np.sin(th)], axis=-1)[:, None, :]


def inverse_complete(
    x: ArrayLike,
    geometry: PlanarGeometry,
    h: float,
    q_start: ArrayLike,
    *,
    tol: float = 1e-10,
    max_iter: int = 30,
) -> FloatArray:
    """Exact complete inverse: the joint that puts the TCP x of the complete model at ``x``, by Newton.

    ``dx/dq`` is the ``q0`` column of the complete sensitivity (``q`` and ``q0`` enter only as ``q + q0``).

    Parameters
    ----------
    x : array_like, shape (N,)
        Targets (mm).
    geometry : PlanarGeometry
    h : float
        Tool length (mm).
    q_start : array_like, shape (N,)
        Starting joints (rad), e.g. the first-order compensation.
    tol : float
        Stop when ``|x(q) - x| <= tol`` (mm) for every target.

    Raises
    ------
    PkmcalError
        Where Newton does not converge in ``max_iter`` iterations (target out of reach) or the pose is
        singular.
    """
    xt = _joints(x)
    q = _joints(q_start).copy()
    if q.shape != xt.shape:
        raise PkmcalError(f"q_start must have shape {xt.shape}, got {q.shape}")
    j_q0 = COMPLETE_LAYOUT.index("q0")
    for _ in range(max_iter):
        err = forward_complete(q, geometry, h).x - xt
        if np.all(np.abs(err) <= tol):
            return q
        dxdq = sensitivity_complete(q, geometry, h)[:, 0, j_q0]
        if np.any(np.abs(dxdq) < _SINGULAR_TOL * geometry.l1):
            raise PkmcalError("planar complete inverse: singular pose (dx/dq = 0)")
        q = q - err / dxdq
    err = forward_complete(q, geometry, h).x - xt
    k = int(np.argmax(np.abs(err)))
    if abs(err[k]) <= tol:
        return q
    raise PkmcalError(
        f"planar complete inverse did not converge for target x = {xt[k]:.6g} mm after {max_iter} Newton "
        f"iterations (residual {err[k]:.3g} mm > {tol:g} mm): the target may be out of reach"
    )


@dataclass(frozen=True)
class PlanarModel:
    """The planar mechanism with a fixed nominal geometry and tool, for generic compensation.

    Implements :class:`pkmcal.compensation.CompensableModel` with ``n_op = n_q = 1``.
    """

    geometry: PlanarGeometry
    h: float

    @property
    def layout(self) -> ParameterLayout:
        """Complete error layout, eq. (40)."""
        return COMPLETE_LAYOUT

    @property
    def operational_rows(self) -> tuple[int, ...]:
        """The operational coordinate is ``x``, row 0 of ``dX``."""
        return (0,)

    def inverse_nominal(self, x: FloatArray) -> FloatArray:
        """Eq. (35) with nominal ``k_S``; ``(N, 1) -> (N, 1)``."""
        return inverse_simplified(np.asarray(x)[:, 0], self.geometry.simplified())[:, None]

    def inverse_jacobian_nominal(self, q: FloatArray) -> FloatArray:
        """Eq. (37) with nominal ``k_S``; shape ``(N, 1, 1)``."""
        return inverse_jacobian_simplified(np.asarray(q)[:, 0], self.geometry.simplified())[:, None, None]

    def _geometry(self, dk: FloatArray | None) -> PlanarGeometry:
        return self.geometry if dk is None else self.geometry.perturbed(dk)

    def sensitivity(self, q: FloatArray, dk: FloatArray | None = None) -> FloatArray:
        """Eq. (67) at the nominal geometry (plus ``dk``) and this tool; shape ``(N, 3, 9)``."""
        return sensitivity_complete(np.asarray(q)[:, 0], self._geometry(dk), self.h)

    def forward_operational(self, q: FloatArray, dk: FloatArray | None = None) -> FloatArray:
        """TCP x of the complete model with errors ``dk``; ``(N, 1) -> (N, 1)``."""
        return forward_complete(np.asarray(q)[:, 0], self._geometry(dk), self.h).x[:, None]

    def inverse_joints(
        self, x: FloatArray, dk: FloatArray | None = None, *, q_start: FloatArray | None = None
    ) -> FloatArray:
        """Exact inverse of the model with errors ``dk``; ``(N, 1) -> (N, 1)``."""
        g = self._geometry(dk)
        q0 = self.inverse_nominal(x) if q_start is None else np.asarray(q_start)
        return inverse_complete(np.asarray(x)[:, 0], g, self.h, q0[:, 0])[:, None]
