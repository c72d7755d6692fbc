"""Generic complete model: a rigid travelling plate held by rods with spherical joints at both ends.

Nothing here knows how many chains, rods or actuators there are, nor what kind of actuator moves the
base-side rod ends. The robot module (for example :mod:`pkmcal.robots.rotary_delta.complete`) supplies

* ``A``: base-side rod ends, shape ``(N, m, 3)``, and their derivatives with respect to the joints;
* ``b``: plate-side rod ends in the plate frame, shape ``(m, 3)``;
* ``l``: rod lengths, shape ``(m,)``;
* ``t``: the TCP in the plate frame, shape ``(3,)``.

The plate pose is the TCP position ``C`` (base frame) and the plate rotation ``R`` (plate to base); the
plate-side rod ends are ``B_k = C + R (b_k - t)``. The constraints are eq. (2), written
``f_k = (|B_k - A_k|^2 - l_k^2) / 2 = 0``. Small pose changes are ``dX = [dC, dalpha]`` with ``dalpha``
a rotation vector in the base frame (``R -> Rot(dalpha) R``), so that, as eqs. (4)-(7),

.. math:: df_k = e_k^T dC + ((B_k - C) \\times e_k)^T d\\alpha - e_k^T dA_k - l_k dl_k
          + e_k^T R\\, db_k, \\qquad e_k = B_k - A_k .
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from pkmcal.errors import PkmcalError
from pkmcal.params import FloatArray, pose_error
from pkmcal.rotations import rotation_matrix

#: Newton on the rod equations stops when every rod length is met to this (mm).
DEFAULT_TOL_MM = 1e-10
#: Newton iterations before a pose is reported as not converged.
DEFAULT_MAX_ITER = 30
#: Condition number above which the 6 x 6 Newton matrix is taken as singular.
SINGULAR_COND = 1e12
#: Poses from which :func:`solve_forward` uses the compiled kernel by default (its first compilation,
#: without a writable cache, takes seconds: worth it only for large batches).
COMPILED_FROM = 2000


def plate_points(C: FloatArray, R: FloatArray, b: FloatArray, t: FloatArray) -> FloatArray:
    """Plate-side rod ends ``B_k = C + R (b_k - t)``, shape ``(N, m, 3)``."""
    return C[:, None, :] + np.matmul(b - t, np.swapaxes(R, -1, -2))


def rod_closure(
    A: FloatArray, C: FloatArray, R: FloatArray, b: FloatArray, t: FloatArray, lengths: FloatArray
) -> FloatArray:
    """``|A B| - l`` (mm) of each rod, shape (N, m).

    Base ends ``A`` (N, m, 3); the plate at ``C`` (N, 3), ``R`` (N, 3, 3) with plate ends ``b`` (m, 3) and
    tool ``t`` (3,) (see :func:`plate_points`); rod lengths ``lengths`` (m,).
    """
    out: FloatArray = np.linalg.norm(plate_points(C, R, b, t) - A, axis=-1) - lengths
    return out


def pose_jacobian(A: FloatArray, B: FloatArray, C: FloatArray) -> FloatArray:
    """``J_X = df/dX`` of the rod equations, eq. (18): rows ``[e_k^T, ((B_k - C) x e_k)^T]``.

    Parameters
    ----------
    A, B : ndarray, shape (N, m, 3)
        Base-side and plate-side rod ends (mm).
    C : ndarray, shape (N, 3)
        TCP (mm).

    Returns
    -------
    J_X : ndarray, shape (N, m, 6)
    """
    e = B - A
    return np.concatenate([e, np.cross(B - C[:, None, :], e)], axis=-1)


@dataclass(frozen=True)
class PlatePose:
    """Solved plate poses.

    Attributes
    ----------
    C : ndarray, shape (N, 3)
        TCP position (mm), base frame.
    R : ndarray, shape (N, 3, 3)
        Plate rotation (plate to base).
    iterations : ndarray of int, shape (N,)
        Newton iterations each pose took.
    """

    C: FloatArray
    R: FloatArray
    iterations: np.ndarray


def _check_singular(J: FloatArray, index: np.ndarray, what: str, count: int, noun: str = "pose") -> None:
    """Raise where the Newton matrices ``J`` (shape (n, 6, 6)) are singular (condition number test).

    ``index`` places each matrix in the batch of ``count`` poses (or targets, ``noun``) the caller gave.
    """
    if J.shape[0] == 0:
        return
    cond = np.linalg.cond(J)
    bad = ~np.isfinite(cond) | (cond > SINGULAR_COND)
    if np.any(bad):
        k = int(np.argmax(bad))
        raise pose_error(
            f"{what}: {{pose}} is singular (condition number of the rod equations {cond[k]:.3g})",
            int(index[k]),
            count,
            noun,
        )


def _newton_step(
    J: FloatArray, f: FloatArray, index: np.ndarray, what: str, count: int, noun: str = "pose"
) -> FloatArray:
    """Solve ``J step = -f`` for a batch; a singular matrix is reported with its pose (1-based)."""
    try:
        step = np.linalg.solve(J, -f[..., None])[..., 0]
    except np.linalg.LinAlgError:
        _check_singular(J, index, what, count, noun)
        raise PkmcalError(f"{what}: singular Newton matrix") from None
    if not np.all(np.isfinite(step)):
        _check_singular(J, index, what, count, noun)
        raise PkmcalError(f"{what}: Newton step is not finite")
    return step


def _length_residual(A: FloatArray, B: FloatArray, lengths: FloatArray) -> FloatArray:
    return np.linalg.norm(B - A, axis=-1) - lengths


def solve_forward(
    A: FloatArray,
    b: FloatArray,
    lengths: FloatArray,
    t: FloatArray,
    C0: FloatArray,
    R0: FloatArray,
    *,
    tol: float = DEFAULT_TOL_MM,
    max_iter: int = DEFAULT_MAX_ITER,
    compiled: bool | None = None,
) -> PlatePose:
    """Complete forward position relationship: the plate pose that closes every rod, by Newton.

    Each pose iterates until ``max_k ||B_k - A_k| - l_k| <= tol``; converged poses drop out of the batch.
    With six rods and ``compiled`` the iteration runs in the compiled kernel
    :func:`pkmcal.robots.rodplate_kernels.forward_newton` (one pose per loop, the same steps); should any
    pose fail
    there, the NumPy iteration below, the reference, runs the whole batch again and reports it. By default
    (``compiled=None``) the kernel serves batches from :data:`COMPILED_FROM` poses, so that small problems
    never wait for its first compilation.

    Parameters
    ----------
    A : ndarray, shape (N, m, 3)
        Base-side rod ends at the given joints (mm), ``m >= 6``.
    b : ndarray, shape (m, 3)
        Plate-side rod ends, plate frame (mm).
    lengths : ndarray, shape (m,)
        Rod lengths (mm).
    t : ndarray, shape (3,)
        TCP in the plate frame (mm).
    C0, R0 : ndarray, shapes (N, 3) and (N, 3, 3)
        Starting pose (for example the simplified model's solution with ``R0 = I``).

    Raises
    ------
    PkmcalError
        At a singular pose, or where Newton has not converged after ``max_iter`` iterations.
    """
    if compiled is None:
        compiled = A.shape[0] >= COMPILED_FROM
    if compiled and A.ndim == 3 and A.shape[1] == 6 and b.shape == (6, 3):
        from pkmcal.robots import rodplate_kernels as delta_kernels

        N = A.shape[0]
        Ck, Rk = np.empty((N, 3)), np.empty((N, 3, 3))
        it_k, status = np.zeros(N, dtype=np.int64), np.zeros(N, dtype=np.int64)
        delta_kernels.forward_newton(
            np.ascontiguousarray(A, dtype=float),
            np.ascontiguousarray(b - t, dtype=float),
            np.ascontiguousarray(lengths, dtype=float),
            np.ascontiguousarray(C0, dtype=float),
            np.ascontiguousarray(R0, dtype=float),
            float(tol),
            int(max_iter),
            float(SINGULAR_COND),
            Ck,
            Rk,
            it_k,
            status,
        )
        if np.all(status == delta_kernels.OK):
            return PlatePose(C=Ck, R=Rk, iterations=it_k.astype(int))
    C = C0.astype(float, copy=True)
    R = R0.astype(float, copy=True)
    n = C.shape[0]
    iters = np.zeros(n, dtype=int)
    active = np.arange(n)
    for _ in range(max_iter + 1):
        B = plate_points(C[active], R[active], b, t)
        Aa = A[active]
        res = _length_residual(Aa, B, lengths)
        done = np.max(np.abs(res), axis=1) <= tol
        J = pose_jacobian(Aa, B, C[active])
        if np.any(done):
            # Singularity is judged once, at the solution (the condition number costs an SVD).
            _check_singular(J[done], active[done], "forward complete model", n)
        active, B, Aa, J = active[~done], B[~done], Aa[~done], J[~done]
        if active.size == 0:
            return PlatePose(C=C, R=R, iterations=iters)
        if np.all(iters[active] >= max_iter):
            break
        f = 0.5 * (np.sum((B - Aa) ** 2, axis=-1) - lengths**2)
        step = _newton_step(J, f, active, "forward complete model", n)
        C[active] += step[:, :3]
        R[active] = rotation_matrix(step[:, 3:]) @ R[active]
        iters[active] += 1
    B = plate_points(C[active], R[active], b, t)
    worst = np.max(np.abs(_length_residual(A[active], B, lengths)), axis=1)
    k = int(np.argmax(worst))
    raise pose_error(
        f"forward complete model did not converge at {{pose}} after {max_iter} Newton iterations (rod "
        f"length residual {worst[k]:.3g} mm > {tol:g} mm)",
        int(active[k]),
        n,
    )


#: Callback giving base-side rod ends and their joint derivatives: ``q (N, n_q) -> (A, dA/dq)`` with
#: shapes ``(N, m, 3)`` and ``(N, m, 3, n_q)``.
RodEnds = Callable[[FloatArray], tuple[FloatArray, FloatArray]]


@dataclass(frozen=True)
class InversePose:
    """Solved inverse poses: joints and plate rotation for each TCP target.

    Attributes
    ----------
    q : ndarray, shape (N, n_q)
    R : ndarray, shape (N, 3, 3)
    iterations : ndarray of int, shape (N,)
    """

    q: FloatArray
    R: FloatArray
    iterations: np.ndarray


def solve_inverse(
    rod_ends: RodEnds,
    b: FloatArray,
    lengths: FloatArray,
    t: FloatArray,
    C: FloatArray,
    q0: FloatArray,
    R0: FloatArray,
    *,
    tol: float = DEFAULT_TOL_MM,
    max_iter: int = DEFAULT_MAX_ITER,
) -> InversePose:
    """Complete inverse position relationship: joints and plate rotation that put the TCP at ``C``.

    For robots whose ``n_q`` joints control the TCP position while the plate orientation follows
    (``m = n_q + 3`` rods, as the Delta's six). Newton on ``(q, dalpha)`` with the Jacobian
    ``[-e_k^T dA_k/dq, ((B_k - C) x e_k)^T]``.

    Raises
    ------
    PkmcalError
        At a singular pose, or where Newton has not converged after ``max_iter`` iterations.
    """
    q = q0.astype(float, copy=True)
    R = R0.astype(float, copy=True)
    n, n_q = q.shape
    if lengths.shape[0] != n_q + 3:
        raise PkmcalError(f"inverse model needs m = n_q + 3 rods, got m = {lengths.shape[0]}, n_q = {n_q}")
    iters = np.zeros(n, dtype=int)
    active = np.arange(n)
    for _ in range(max_iter + 1):
        A, dA = rod_ends(q[active])
        B = plate_points(C[active], R[active], b, t)
        res = _length_residual(A, B, lengths)
        done = np.max(np.abs(res), axis=1) <= tol
        e = B - A
        Jq = -np.einsum("nmi,nmij->nmj", e, dA)
        Ja = np.cross(B - C[active][:, None, :], e)
        J = np.concatenate([Jq, Ja], axis=-1)
        if np.any(done):
            _check_singular(J[done], active[done], "inverse complete model", n, "target")
        keep = ~done
        active, e, J = active[keep], e[keep], J[keep]
        if active.size == 0:
            return InversePose(q=q, R=R, iterations=iters)
        if np.all(iters[active] >= max_iter):
            break
        f = 0.5 * (np.sum(e**2, axis=-1) - lengths**2)
        step = _newton_step(J, f, active, "inverse complete model", n, "target")
        q[active] += step[:, :n_q]
        R[active] = rotation_matrix(step[:, n_q:]) @ R[active]
        iters[active] += 1
    A, _ = rod_ends(q[active])
    B = plate_points(C[active], R[active], b, t)
    worst = np.max(np.abs(_length_residual(A, B, lengths)), axis=1)
    k = int(np.argmax(worst))
    raise pose_error(
        f"inverse complete model did not converge at {{pose}} after {max_iter} Newton iterations (rod "
        f"length residual {worst[k]:.3g} mm > {tol:g} mm): the target may be out of reach",
        int(active[k]),
        n,
        "target",
    )
