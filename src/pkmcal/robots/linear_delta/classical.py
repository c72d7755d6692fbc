"""The classical (virtual-rod) model of the linear Delta: what printer firmware holds.

Each rod pair is one virtual rod from a virtual carriage on tower ``i``'s column to the effector centre
``O_p``; the effector never rotates and the nozzle is ``O_p + t``. Column ``i`` stands on the bed at
``Q_i = (R - r + dR_i) (cos(theta_i + dtheta_i), sin(theta_i + dtheta_i), 0)`` (the delta radius ``R - r``
with the effector radius folded in); its direction is ``w_i = Rot(tilt_u u_i + tilt_t t_i) z`` (vertical
without the optional tilt, rotated about the nominal ``u_i`` and ``t_i``); the virtual carriage sits at
``M_i = Q_i + (q_i + o_i) w_i`` and ``|O_p - M_i| = L + dL_i``.

Errors, tower by tower (``i = 1, 2, 3`` = A, B, C), :data:`CLASSICAL_LAYOUT` (12):

* ``o{i}``: joint offset, the endstop (mm): the carriage is at ``q_i + o_i``;
* ``angle{i}``: tower angle error ``dtheta_i`` (rad);
* ``radius{i}``: tower (delta) radius error ``dR_i`` (mm);
* ``rod{i}``: virtual rod (diagonal rod) length error ``dL_i`` (mm);

and, in :data:`CLASSICAL_TILT_LAYOUT` (18), after them for each tower ``tilt{i}_u, tilt{i}_t`` (rad).

Closed forms (no iteration): the inverse per tower
``q_i = w.D + sqrt((w.D)^2 - |D|^2 + L_i^2) - o_i`` with ``D = x - t - Q_i`` (for a vertical column the
firmware's ``q_i = z + sqrt(L_i^2 - (x - X_i)^2 - (y - Y_i)^2) - o_i``, ``x`` the effector centre), the
forward by trilateration (the lower of the two meeting points), and the sensitivity by implicit
differentiation of ``g_i = (|O_p - M_i|^2 - L_i^2) / 2``:
``n_i^T dx = n_i^T dM_i + L_i dL_i``, ``n_i = O_p - M_i``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from pkmcal.errors import PkmcalError
from pkmcal.params import FloatArray, as_points, pose_error
from pkmcal.robots.linear_delta.complete import (
    COMPLETE_LAYOUT,
    TOWER_ANGLES,
    LinearDeltaGeometry,
    LinearDeltaLayout,
    VirtualColumns,
    tower_frames,
    virtual_columns,
)
from pkmcal.rotations import left_jacobian, rotation_matrix

_Z = np.array([0.0, 0.0, 1.0])
_BASIC = (("o{i}", "mm"), ("angle{i}", "rad"), ("radius{i}", "mm"), ("rod{i}", "mm"))
_TILT = (("tilt{i}_u", "rad"), ("tilt{i}_t", "rad"))


def _layout(per_tower: tuple[tuple[str, str], ...]) -> LinearDeltaLayout:
    return LinearDeltaLayout(
        names=tuple(n.format(i=i) for i in (1, 2, 3) for n, _ in per_tower),
        units=tuple(u for _ in (1, 2, 3) for _, u in per_tower),
    )


#: The 12 classical errors: per tower ``o, angle, radius, rod``.
CLASSICAL_LAYOUT = _layout(_BASIC)
#: The 18 classical errors with the tower tilt: per tower ``o, angle, radius, rod, tilt_u, tilt_t``.
CLASSICAL_TILT_LAYOUT = _layout(_BASIC + _TILT)

#: Condition number (rows scaled to unit length) of the virtual rod directions above which a pose is a
#: parallel singularity.
COND_MAX = 1e6


def classical_layout(tilt: bool = False) -> LinearDeltaLayout:
    """:data:`CLASSICAL_TILT_LAYOUT` when ``tilt``, else :data:`CLASSICAL_LAYOUT`."""
    return CLASSICAL_TILT_LAYOUT if tilt else CLASSICAL_LAYOUT


def _errors(dk: ArrayLike | None, tilt: bool) -> FloatArray:
    """Classical errors as (3, 6) per tower: o, angle, radius, rod, tilt_u, tilt_t (zeros without tilt)."""
    lay = classical_layout(tilt)
    e = lay.error_vector(dk, "classical errors dk").reshape(3, -1)
    if not tilt:
        e = np.concatenate([e, np.zeros((3, 2))], axis=1)
    return e


def columns(
    geometry: LinearDeltaGeometry, dk: ArrayLike | None = None, *, tilt: bool = False
) -> VirtualColumns:
    """The virtual columns of the classical model with errors ``dk`` (module docstring).

    Raises
    ------
    PkmcalError
        For a wrong-sized ``dk``, a non-positive delta radius or rod length.
    """
    if not isinstance(geometry, LinearDeltaGeometry):
        raise PkmcalError(f"geometry must be a LinearDeltaGeometry, got {type(geometry).__name__}")
    e = _errors(dk, tilt)
    u, t = tower_frames()
    phi = TOWER_ANGLES + e[:, 1]
    rho = geometry.delta_radius + e[:, 2]
    L = geometry.rod_length + e[:, 3]
    if np.any(rho <= 0) or np.any(L <= 0):
        raise PkmcalError(
            f"tower radii ({rho.round(6).tolist()} mm) and rod lengths ({L.round(6).tolist()} mm) with the "
            "classical errors must stay positive"
        )
    tilt_vec = e[:, 4, None] * u + e[:, 5, None] * t
    return VirtualColumns(
        Q=rho[:, None] * np.stack([np.cos(phi), np.sin(phi), np.zeros(3)], axis=-1),
        w=rotation_matrix(tilt_vec) @ _Z,
        lengths=L,
        offset=e[:, 0],
        scale=np.zeros(3),
        tool=geometry.tool,
    )


def forward_classical(
    q: ArrayLike, geometry: LinearDeltaGeometry, dk: ArrayLike | None = None, *, tilt: bool = False
) -> FloatArray:
    """Classical forward model in closed form: joints (N, 3) (mm) to nozzle positions (N, 3) (mm).

    Raises
    ------
    PkmcalError
        Where the virtual rods cannot meet (out of the workspace), or the pose is singular.
    """
    qa = as_points(q, "joints q")
    return columns(geometry, dk, tilt=tilt).forward(qa)[0]


def inverse_classical(
    x: ArrayLike, geometry: LinearDeltaGeometry, dk: ArrayLike | None = None, *, tilt: bool = False
) -> FloatArray:
    """Classical inverse model in closed form per tower: nozzle targets (N, 3) to joints (N, 3) (mm).

    Raises
    ------
    PkmcalError
        For a target out of reach of a tower, naming the target and the tower.
    """
    xa = as_points(x, "nozzle targets x")
    return columns(geometry, dk, tilt=tilt).inverse(xa)


def _solve_forward(
    q: ArrayLike, geometry: LinearDeltaGeometry, dk: ArrayLike | None, tilt: bool
) -> tuple[FloatArray, FloatArray, VirtualColumns, FloatArray]:
    qa = as_points(q, "joints q")
    cols = columns(geometry, dk, tilt=tilt)
    _, n = cols.forward(qa)
    s = np.linalg.svd(n / cols.lengths[:, None], compute_uv=False)
    bad = s[:, -1] * COND_MAX < s[:, 0]
    if np.any(bad):
        k = int(np.argmax(bad))
        cond = s[k, 0] / s[k, -1] if s[k, -1] > 0 else np.inf
        raise pose_error(
            f"parallel singularity at {{pose}} (q = {', '.join(f'{v:.6g}' for v in qa[k])} mm): the rods "
            f"cannot hold the effector (condition number of the rod directions {cond:.3g} > {COND_MAX:.0e})",
            k,
            qa.shape[0],
        )
    return qa, n, cols, np.einsum("nij,ij->ni", n, cols.w)


def jacobian_classical(
    q: ArrayLike, geometry: LinearDeltaGeometry, dk: ArrayLike | None = None, *, tilt: bool = False
) -> FloatArray:
    """Forward Jacobian ``dx = J dq`` of the classical model, ``J = N^-1 diag(n_i . w_i)``, shape (N, 3, 3).

    ``N = [n_1 n_2 n_3]^T``, ``n_i = O_p - M_i`` the virtual rods.
    """
    _, n, _, nw = _solve_forward(q, geometry, dk, tilt)
    out: FloatArray = np.linalg.solve(n, nw[:, :, None] * np.eye(3))
    return out


def inverse_jacobian_classical(
    q: ArrayLike, geometry: LinearDeltaGeometry, dk: ArrayLike | None = None, *, tilt: bool = False
) -> FloatArray:
    """Inverse Jacobian ``dq = J^m dx`` of the classical model (eq. 32 with virtual rods), shape (N, 3, 3).

    Row ``i`` is ``n_i^T / (n_i . w_i)``.

    Raises
    ------
    PkmcalError
        At a serial singularity: a rod orthogonal to its carriage's motion (``|n_i . w_i| <= 1e-7 L_i``,
        :data:`pkmcal.robots.linear_delta.complete.SERIAL_TOL`).
    """
    qa = as_points(q, "joints q")
    return columns(geometry, dk, tilt=tilt).inverse_jacobian(qa)


def sensitivity_classical(
    q: ArrayLike, geometry: LinearDeltaGeometry, dk: ArrayLike | None = None, *, tilt: bool = False
) -> FloatArray:
    """Sensitivity of the classical forward model to its errors, ``dx = S dk_S``, exact at ``dk``.

    ``N dx = G dk`` with row ``i`` of ``G`` non-zero only in tower ``i``'s columns:

    * ``o_i``: ``n_i . w_i``;  ``angle_i``: ``rho_i n_i . t'_i``;  ``radius_i``: ``n_i . u'_i``
      (``u'_i, t'_i`` radial and tangential at the perturbed angle, ``rho_i = R - r + dR_i``);
    * ``rod_i``: ``L_i``;  ``tilt_u, tilt_t``: ``(q_i + o_i) n_i . ((J_l(tilt_i) a) x w_i)``,
      ``a = u_i, t_i``.

    Returns
    -------
    S : ndarray, shape (N, 3, 12) or (N, 3, 18) with ``tilt``
        Rows ``dx, dy, dz`` (mm), columns in the order of :func:`classical_layout`.
    """
    qa, n, cols, nw = _solve_forward(q, geometry, dk, tilt)
    e = _errors(dk, tilt)
    lay = classical_layout(tilt)
    per = 6 if tilt else 4
    u, t = tower_frames()
    phi = TOWER_ANGLES + e[:, 1]
    u_p = np.stack([np.cos(phi), np.sin(phi), np.zeros(3)], axis=-1)
    t_p = np.stack([-np.sin(phi), np.cos(phi), np.zeros(3)], axis=-1)
    rho = geometry.delta_radius + e[:, 2]
    G = np.zeros((qa.shape[0], 3, lay.size))
    lam = cols.travel(qa)
    for i in range(3):
        o = per * i
        ni = n[:, i]
        G[:, i, o] = nw[:, i]
        G[:, i, o + 1] = rho[i] * (ni @ t_p[i])
        G[:, i, o + 2] = ni @ u_p[i]
        G[:, i, o + 3] = cols.lengths[i]
        if tilt:
            tv = e[i, 4] * u[i] + e[i, 5] * t[i]
            Jl = left_jacobian(tv)
            G[:, i, o + 4] = lam[:, i] * (ni @ np.cross(Jl @ u[i], cols.w[i]))
            G[:, i, o + 5] = lam[:, i] * (ni @ np.cross(Jl @ t[i], cols.w[i]))
    out: FloatArray = np.linalg.solve(n, G)
    return out


def classical_from_complete(
    geometry: LinearDeltaGeometry, dk: ArrayLike | None = None, *, tilt: bool = False
) -> FloatArray:
    """The classical errors of the virtual-rod approximation of the complete errors ``dk`` (54,).

    The virtual column of tower ``i`` (:func:`pkmcal.robots.linear_delta.complete.virtual_columns`: through
    ``P_i - r u_i + mean_j(da_ij - db_ij)`` along the rail, mean rod length) is written as the classical
    column: its bed point gives ``radius_i`` and ``angle_i``, the height of that point along the column
    joins the joint offset, the tilt is kept when ``tilt``. Exact (the classical model then equals the
    complete one) when the two rods of each pair have equal errors, the joint scales are zero, and
    either ``tilt`` or the rails are not tilted; otherwise an approximation (scales and the difference of
    a pair are dropped).

    Returns
    -------
    dk_S : ndarray, shape (12,) or (18,) with ``tilt``
    """
    COMPLETE_LAYOUT.error_vector(dk, "complete errors dk")
    cols = virtual_columns(geometry, dk)
    shift = cols.Q[:, 2] / cols.w[:, 2]
    Q = cols.Q - shift[:, None] * cols.w
    e = np.zeros((3, 6 if tilt else 4))
    e[:, 0] = cols.offset + shift
    angle = np.arctan2(Q[:, 1], Q[:, 0]) - TOWER_ANGLES
    e[:, 1] = np.mod(angle + np.pi, 2.0 * np.pi) - np.pi
    e[:, 2] = np.hypot(Q[:, 0], Q[:, 1]) - geometry.delta_radius
    e[:, 3] = cols.lengths - geometry.rod_length
    if tilt:
        c = COMPLETE_LAYOUT.error_vector(dk, "complete errors dk")[42:].reshape(3, 4)
        e[:, 4:6] = c[:, 0:2]
    out: FloatArray = e.reshape(-1)
    return out
