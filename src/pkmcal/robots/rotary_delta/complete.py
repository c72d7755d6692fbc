"""The rotary Delta robot with its complete parallelogram geometry (paper section II, eqs. 9-21).

Conventions (see ``docs/conventions.md``): base frame at the centre of the actuator axes, z up, plate
below. Chain ``i = 1, 2, 3`` at ``theta_i = 60, 180, 300 deg`` (eq. 10), axis ``u_i``, outward ``v_i``,
actuator centre ``P_i = R v_i``; arm rotation ``R_i = P_i Q_i`` (eqs. 9-11). Rod ``(i, j)``, ``j = 1, 2``
with ``s_1 = -1, s_2 = +1`` and half spacing ``d``:

* ``A_ij = P_i + Rot(dbeta_i) R_i (a_ij + da_ij)``, ``a_ij = [s_j d, L_A, 0]`` (arm frame);
* ``B_ij = O_p + Rot(alpha) (b_ij + dbp_ij)``, ``b_ij = r v_i + s_j d u_i`` (plate frame);
* ``|A_ij B_ij| = L_B + dl_ij``; TCP ``C = O_p + Rot(alpha) t``.

The 51 errors in the paper's order (eq. 20): for each rod (1,1), (1,2), (2,1), (2,2), (3,1), (3,2):
``bp{ij}_x, bp{ij}_y, bp{ij}_z`` (plate frame), ``a{ij}_x, a{ij}_y, a{ij}_z`` (arm frame), ``l{ij}``; then
``beta{i}_x, beta{i}_y, beta{i}_z`` for ``i = 1, 2, 3`` (rotation vector of actuator ``i`` about ``P_i``,
base frame; its ``u_i`` component is the joint offset). The model with errors is exact, not linearised.

The complete pose is ``X = [x, y, z, alpha_x, alpha_y, alpha_z]``: the TCP (mm) and the plate rotation
vector (rad), both in the base frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from pkmcal.errors import PkmcalError
from pkmcal.params import FloatArray, ParameterLayout, as_points, pose_error
from pkmcal.robots import rodplate
from pkmcal.robots.rotary_delta import classical as simplified
from pkmcal.robots.rotary_delta.classical import DeltaGeometry, chain_frames
from pkmcal.rotations import left_jacobian, rotation_matrix, rotation_vector

#: Rods in the paper's order: (chain, rod) = (1,1), (1,2), (2,1), (2,2), (3,1), (3,2).
RODS = ((1, 1), (1, 2), (2, 1), (2, 2), (3, 1), (3, 2))
N_RODS = len(RODS)
#: Sign ``s_j`` of each rod across its parallelogram.
ROD_SIGNS = np.array([-1.0 if j == 1 else 1.0 for _, j in RODS])
#: Chain index (0-based) of each rod.
ROD_CHAIN = np.array([i - 1 for i, _ in RODS])

_ROD_BLOCK = 7
_BETA0 = _ROD_BLOCK * N_RODS


def _complete_layout() -> ParameterLayout:
    names: list[str] = []
    units: list[str] = []
    for i, j in RODS:
        names += [f"bp{i}{j}_{c}" for c in "xyz"] + [f"a{i}{j}_{c}" for c in "xyz"] + [f"l{i}{j}"]
        units += ["mm"] * _ROD_BLOCK
    for i in (1, 2, 3):
        names += [f"beta{i}_{c}" for c in "xyz"]
        units += ["rad"] * 3
    return ParameterLayout(names=tuple(names), units=tuple(units))


#: The 51 complete errors ``dk_C``, eq. (20).
COMPLETE_LAYOUT = _complete_layout()

#: Components of the complete pose ``X`` (eq. 1) and their units.
POSE_NAMES = ("x", "y", "z", "alpha_x", "alpha_y", "alpha_z")
POSE_UNITS = ("mm", "mm", "mm", "rad", "rad", "rad")
POSITION_ROWS = (0, 1, 2)


@dataclass(frozen=True)
class DeltaParts:
    """The geometry with errors, unpacked per rod (mm, rad).

    Attributes
    ----------
    P : ndarray, shape (3, 3)
        Actuator centres ``P_i``.
    Pmat : ndarray, shape (3, 3, 3)
        ``P_i`` matrices of eq. (10) (columns ``u_i, v_i, z``).
    beta : ndarray, shape (3, 3)
        Actuator rotation errors ``dbeta_i``; ``Rbeta`` their rotation matrices, shape (3, 3, 3).
    a : ndarray, shape (6, 3)
        Arm-frame rod ends with errors, ``a_ij + da_ij``.
    b : ndarray, shape (6, 3)
        Plate-frame rod ends with errors, ``b_ij + dbp_ij``.
    lengths : ndarray, shape (6,)
        Rod lengths ``L_B + dl_ij``.
    tool : ndarray, shape (3,)
        TCP in the plate frame.
    """

    P: FloatArray
    Pmat: FloatArray
    beta: FloatArray
    Rbeta: FloatArray
    a: FloatArray
    b: FloatArray
    lengths: FloatArray
    tool: FloatArray


def parts(geometry: DeltaGeometry, dk: ArrayLike | None = None) -> DeltaParts:
    """Unpack the nominal geometry plus errors ``dk`` (shape (51,)) into per-rod quantities."""
    e = COMPLETE_LAYOUT.error_vector(dk, "complete errors dk")
    u, v = chain_frames()
    d = 0.5 * geometry.rod_spacing
    blocks = e[:_BETA0].reshape(N_RODS, _ROD_BLOCK)
    beta = e[_BETA0:].reshape(3, 3)
    a_nom = np.stack([ROD_SIGNS * d, np.full(N_RODS, geometry.arm_length), np.zeros(N_RODS)], axis=-1)
    b_nom = geometry.platform_radius * v[ROD_CHAIN] + (ROD_SIGNS * d)[:, None] * u[ROD_CHAIN]
    lengths = geometry.rod_length + blocks[:, 6]
    if np.any(lengths <= 0):
        raise PkmcalError(f"rod lengths must stay positive, got {lengths.tolist()} mm")
    return DeltaParts(
        P=geometry.base_radius * v,
        Pmat=np.stack([u, v, np.tile([0.0, 0.0, 1.0], (3, 1))], axis=-1),
        beta=beta,
        Rbeta=rotation_matrix(beta),
        a=a_nom + blocks[:, 3:6],
        b=b_nom + blocks[:, 0:3],
        lengths=lengths,
        tool=geometry.tool,
    )


def _arm_rotations(q: FloatArray, p: DeltaParts) -> FloatArray:
    """``Rot(dbeta_i) R_i(q_i)``, shape (N, 3, 3, 3)."""
    c, s = np.cos(q), np.sin(q)
    one, zero = np.ones_like(q), np.zeros_like(q)
    Q = np.stack(
        [
            np.stack([one, zero, zero], axis=-1),
            np.stack([zero, c, -s], axis=-1),
            np.stack([zero, s, c], axis=-1),
        ],
        axis=-2,
    )
    return np.matmul(p.Rbeta @ p.Pmat, Q)


_EX = np.array([1.0, 0.0, 0.0])


def _rod_points(Rarm: FloatArray, p: DeltaParts) -> FloatArray:
    """``A_ij = P_i + Rot(dbeta_i) R_i(q_i) a_ij`` from the per-rod arm rotations ``Rarm`` (N, 6, 3, 3)."""
    return p.P[ROD_CHAIN] + np.matmul(Rarm, p.a[:, :, None])[..., 0]


def rod_ends(q: FloatArray, p: DeltaParts) -> tuple[FloatArray, FloatArray]:
    """Base-side rod ends ``A_ij`` and their joint derivatives.

    Parameters
    ----------
    q : ndarray, shape (N, 3)
        Joint values (rad).
    p : DeltaParts

    Returns
    -------
    A : ndarray, shape (N, 6, 3)
    dA_dq : ndarray, shape (N, 6, 3, 3)
        ``dA_ij / dq_k`` (non-zero only for ``k = i``).
    """
    Rarm = _arm_rotations(q, p)[:, ROD_CHAIN]  # (N, 6, 3, 3)
    A = _rod_points(Rarm, p)
    dA_own = np.matmul(Rarm, np.cross(_EX, p.a)[:, :, None])[..., 0]
    dA = np.zeros((*A.shape, 3))
    dA[:, np.arange(N_RODS), :, ROD_CHAIN] = dA_own.transpose(1, 0, 2)
    return A, dA


def virtual_rod_errors(geometry: DeltaGeometry, dk: ArrayLike | None = None) -> FloatArray:
    """The classical 33 errors that approximate the complete errors ``dk``: the mid-line of each pair.

    Per chain: ``q0_i, axis_v, axis_z`` = the ``u_i, v_i, z`` components of ``dbeta_i``; ``LA_i`` = the mean
    of ``a_i1_y, a_i2_y``; ``LB_i`` = the mean rod error; ``b_i`` = the mean plate point error; no actuator
    centre error. Exact for perfect parallelograms without arm-frame ``x, z`` errors, and otherwise a
    starting point for Newton (:func:`forward_complete`, :func:`inverse_complete`) that knows the reach of
    the robot with its errors.

    Returns
    -------
    dk_S : ndarray, shape (33,)
        In the order of :data:`pkmcal.robots.rotary_delta.classical.CLASSICAL_LAYOUT`.
    """
    e = COMPLETE_LAYOUT.error_vector(dk, "complete errors dk")
    u, v = chain_frames()
    blocks = e[:_BETA0].reshape(3, 2, _ROD_BLOCK)
    beta = e[_BETA0:].reshape(3, 3)
    lay = simplified.CLASSICAL_LAYOUT
    out = np.zeros(lay.size)
    for i in range(3):
        n = i + 1
        out[lay.index(f"q0_{n}")] = beta[i] @ u[i]
        out[lay.index(f"axis{n}_v")] = beta[i] @ v[i]
        out[lay.index(f"axis{n}_z")] = beta[i, 2]
        out[lay.index(f"LA_{n}")] = blocks[i, :, 4].mean()
        out[lay.index(f"LB_{n}")] = blocks[i, :, 6].mean()
        for c, name in enumerate("xyz"):
            out[lay.index(f"b{n}{name}")] = blocks[i, :, c].mean()
    return out


@dataclass(frozen=True)
class DeltaPose:
    """Complete poses of the Delta.

    Attributes
    ----------
    tcp : ndarray, shape (N, 3)
        TCP position (mm), base frame.
    R : ndarray, shape (N, 3, 3)
        Plate rotation (plate to base).
    q : ndarray, shape (N, 3)
        Joint values (rad).
    iterations : ndarray of int, shape (N,)
        Newton iterations used.
    """

    tcp: FloatArray
    R: FloatArray
    q: FloatArray
    iterations: np.ndarray

    @property
    def rotvec(self) -> FloatArray:
        """Plate rotation vector (rad), base frame, shape (N, 3)."""
        return rotation_vector(self.R)

    def as_array(self) -> FloatArray:
        """``X = [x, y, z, alpha_x, alpha_y, alpha_z]``, shape (N, 6) (mm, rad)."""
        return np.concatenate([self.tcp, self.rotvec], axis=-1)


def forward_complete(
    q: ArrayLike,
    geometry: DeltaGeometry,
    dk: ArrayLike | None = None,
    *,
    tol: float = rodplate.DEFAULT_TOL_MM,
) -> DeltaPose:
    """Complete forward position relationship ``FPR_C``: joints to TCP position and plate rotation.

    Newton on the six rod equations (2) with the analytic ``J_X`` of eq. (18), started from the simplified
    model's solution, until every rod length is met to ``tol`` mm.

    Parameters
    ----------
    q : array_like, shape (N, 3)
        Joint values (rad).
    geometry : DeltaGeometry
        Nominal geometry and tool.
    dk : array_like, shape (51,), optional
        Complete errors (mm, rad); zero by default.

    Raises
    ------
    PkmcalError
        Out of the workspace, singular, or not converged.
    """
    qa = as_points(q, "joint values q")
    p = parts(geometry, dk)
    x0 = simplified.forward_simplified(qa, geometry, virtual_rod_errors(geometry, dk))
    A = _rod_points(_arm_rotations(qa, p)[:, ROD_CHAIN], p)
    R0 = np.broadcast_to(np.eye(3), (qa.shape[0], 3, 3))
    sol = rodplate.solve_forward(A, p.b, p.lengths, p.tool, x0, R0, tol=tol)
    return DeltaPose(tcp=sol.C, R=sol.R, q=qa, iterations=sol.iterations)


def inverse_complete(
    x: ArrayLike,
    geometry: DeltaGeometry,
    dk: ArrayLike | None = None,
    *,
    q_start: ArrayLike | None = None,
    tol: float = rodplate.DEFAULT_TOL_MM,
) -> DeltaPose:
    """Complete inverse position relationship ``IPR_C``: TCP position to joints and plate rotation.

    Newton on ``(q, alpha)`` for the six rod equations, started from the simplified inverse of the
    virtual-rod approximation of the errors (:func:`virtual_rod_errors`; working mode: elbows outward, plate
    below the base).

    Parameters
    ----------
    x : array_like, shape (N, 3)
        TCP targets (mm), base frame.
    geometry : DeltaGeometry
    dk : array_like, shape (51,), optional
    q_start : array_like, shape (N, 3), optional
        Starting joints (rad), for example the first-order compensation; the virtual-rod inverse by default.

    Raises
    ------
    PkmcalError
        Target out of reach, singular pose, or not converged.
    """
    xa = as_points(x, "TCP targets x")
    p = parts(geometry, dk)
    if q_start is None:
        q0 = simplified.inverse_simplified(xa, geometry, virtual_rod_errors(geometry, dk))
    else:
        q0 = as_points(q_start, "starting joints q_start")
        if q0.shape != xa.shape:
            raise PkmcalError(f"q_start must have shape {xa.shape}, got {q0.shape}")
    R0 = np.broadcast_to(np.eye(3), (xa.shape[0], 3, 3))
    sol = rodplate.solve_inverse(lambda qq: rod_ends(qq, p), p.b, p.lengths, p.tool, xa, q0, R0, tol=tol)
    return DeltaPose(tcp=xa.copy(), R=sol.R, q=sol.q, iterations=sol.iterations)


def constraint_jacobians(
    q: ArrayLike,
    geometry: DeltaGeometry,
    dk: ArrayLike | None = None,
    *,
    pose: DeltaPose | None = None,
) -> tuple[FloatArray, FloatArray, DeltaPose]:
    """``J_X`` and ``J_kC`` of eq. (17), ``J_X dX = J_kC dk_C``, exact at any geometry.

    For ``f_ij = (|A_ij B_ij|^2 - l_ij^2) / 2``: ``J_X = df/dX`` (eq. 18, rows
    ``[e^T, ((B - C) x e)^T]``) and ``J_kC = -df/dk`` with, per rod (eqs. 12-16),

    * ``dbp_ij``: ``-e^T Rot(alpha)``;
    * ``da_ij``: ``e^T Rot(dbeta_i) R_i``;
    * ``dl_ij``: ``l_ij``;
    * ``dbeta_i``: ``-e^T [A_ij - P_i]x J_l(dbeta_i)`` (``J_l`` the left Jacobian of SO(3), the identity
      at ``dbeta = 0``, where this is the paper's ``e^T hat(A_ij P_i)``).

    Note the sign of the ``dbp`` block: eq. (12) prints ``+A_ijB_ij^T``; finite differences of the exact
    model give ``-`` for a plate point error added to ``b_ij``.

    Parameters
    ----------
    q : array_like, shape (N, 3)
        Joint values (rad).
    geometry : DeltaGeometry
    dk : array_like, shape (51,), optional
    pose : DeltaPose, optional
        The forward solution :func:`forward_complete` gave for these ``q``, ``geometry`` and ``dk``, when
        the caller already has it (it is not solved again).

    Returns
    -------
    J_X : ndarray, shape (N, 6, 6)
    J_kC : ndarray, shape (N, 6, 51)
    pose : DeltaPose
        The forward solution at which they were evaluated.
    """
    if pose is None:
        pose = forward_complete(q, geometry, dk)
    p = parts(geometry, dk)
    qa = pose.q
    n = qa.shape[0]
    Rarm = _arm_rotations(qa, p)[:, ROD_CHAIN]
    A = _rod_points(Rarm, p)
    B = rodplate.plate_points(pose.tcp, pose.R, p.b, p.tool)
    e = B - A
    JX = rodplate.pose_jacobian(A, B, pose.tcp)
    Jk = np.zeros((n, N_RODS, COMPLETE_LAYOUT.size))
    rods = np.arange(N_RODS)
    base = rods * _ROD_BLOCK
    Jbp = -np.matmul(e, pose.R)
    Ja = np.matmul(e[:, :, None, :], Rarm)[:, :, 0, :]
    for c in range(3):
        Jk[:, rods, base + c] = Jbp[:, :, c]
        Jk[:, rods, base + 3 + c] = Ja[:, :, c]
    Jk[:, rods, base + 6] = p.lengths
    Jl = left_jacobian(p.beta)[ROD_CHAIN]  # (6, 3, 3)
    # e^T [v]x = (e x v)^T
    Jb = -np.matmul(np.cross(e, A - p.P[ROD_CHAIN])[:, :, None, :], Jl)[:, :, 0, :]
    for m_, i in enumerate(ROD_CHAIN):
        Jk[:, m_, _BETA0 + 3 * i : _BETA0 + 3 * i + 3] = Jb[:, m_, :]
    return JX, Jk, pose


def sensitivity_complete(q: ArrayLike, geometry: DeltaGeometry, dk: ArrayLike | None = None) -> FloatArray:
    """Complete sensitivity ``S_C = J_X^-1 J_kC``, eq. (21): ``dX = S_C dk_C``.

    Parameters
    ----------
    q : array_like, shape (N, 3)
        Joint values (rad).
    geometry : DeltaGeometry
        Nominal geometry and tool.
    dk : array_like, shape (51,), optional
        Errors at which to linearise (zero, the nominal geometry, for the paper's method).

    Returns
    -------
    S_C : ndarray, shape (N, 6, 51)
        Rows ``[dx, dy, dz, dalpha_x, dalpha_y, dalpha_z]`` (mm, rad), columns in the order of
        :data:`COMPLETE_LAYOUT`.
    """
    JX, Jk, _ = constraint_jacobians(q, geometry, dk)
    cond = np.linalg.cond(JX)
    bad = ~np.isfinite(cond) | (cond > rodplate.SINGULAR_COND)
    if np.any(bad):
        k = int(np.argmax(bad))
        raise pose_error(
            f"the complete model is singular at {{pose}} (condition number of the rod equations "
            f"{cond[k]:.3g} > {rodplate.SINGULAR_COND:.0e})",
            k,
            cond.shape[0],
        )
    return np.linalg.solve(JX, Jk)
