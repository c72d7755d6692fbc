"""Compiled kernels (Numba) for plates on rods: Newton on the six rod equations per pose, one pose per loop.

Shared by every rod-and-plate kind (:func:`pkmcal.robots.rodplate.solve_forward` calls
:func:`forward_newton` from :data:`~pkmcal.robots.rodplate.COMPILED_FROM` poses; the rotary Delta's
compensation kernels use the 6 x 6 solve). The NumPy code of :mod:`pkmcal.robots.rodplate` is the reference
in the tests. Status per pose: 0 ok, 1 out of reach, 2 singular, 3 not converged.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

OK, OUT_OF_REACH, SINGULAR, NOT_CONVERGED = 0, 1, 2, 3
#: Smallest pivot (on unit rows) of the 6 x 6 elimination before a pose counts as singular.
PIVOT_MIN = 1e-10


@njit(cache=True, fastmath=False)
def _solve6(J: np.ndarray, rhs: np.ndarray, out: np.ndarray) -> bool:  # pragma: no cover - compiled
    """Solve ``J out = rhs`` (6 x 6) in place by Gaussian elimination with partial pivoting on unit rows."""
    for r in range(6):
        s = 0.0
        for c in range(6):
            s += J[r, c] * J[r, c]
        s = math.sqrt(s)
        if s == 0.0:
            return False
        for c in range(6):
            J[r, c] /= s
        rhs[r] /= s
    for k in range(6):
        p = k
        best = abs(J[k, k])
        for r in range(k + 1, 6):
            if abs(J[r, k]) > best:
                best = abs(J[r, k])
                p = r
        if best < PIVOT_MIN:
            return False
        if p != k:
            for c in range(6):
                t = J[k, c]
                J[k, c] = J[p, c]
                J[p, c] = t
            t = rhs[k]
            rhs[k] = rhs[p]
            rhs[p] = t
        for r in range(k + 1, 6):
            f = J[r, k] / J[k, k]
            if f != 0.0:
                for c in range(k, 6):
                    J[r, c] -= f * J[k, c]
                rhs[r] -= f * rhs[k]
    for k in range(5, -1, -1):
        s = rhs[k]
        for c in range(k + 1, 6):
            s -= J[k, c] * out[c]
        out[k] = s / J[k, k]
    return True


@njit(cache=True)
def _well_conditioned(  # pragma: no cover - compiled
    J: np.ndarray, cond_max: float, work: np.ndarray, rhs: np.ndarray, col: np.ndarray
) -> bool:
    """Whether the 2-norm condition number of ``J`` (6 x 6) is finite and at most ``cond_max``.

    ``|J|_F |J^-1|_F`` bounds the condition number from above: at most ``cond_max / 10`` (the inverse by
    elimination, accurate there to far better than the margin) settles it; otherwise the singular values
    decide, as ``numpy.linalg.cond`` does. ``work``, ``rhs``, ``col``: scratch (6 x 6, 6, 6).
    """
    nJ = 0.0
    for r in range(6):
        for c in range(6):
            nJ += J[r, c] * J[r, c]
    nI = 0.0
    ok = True
    for j in range(6):
        for r in range(6):
            for c in range(6):
                work[r, c] = J[r, c]
            rhs[r] = 1.0 if r == j else 0.0
        if not _solve6(work, rhs, col):
            ok = False
            break
        for r in range(6):
            nI += col[r] * col[r]
    if ok and math.isfinite(nI) and math.sqrt(nJ * nI) <= 0.1 * cond_max:
        return True
    c = np.linalg.cond(J)
    return math.isfinite(c) and c <= cond_max


@njit(cache=True, parallel=True)
def forward_newton(  # pragma: no cover - compiled
    A: np.ndarray,
    bt: np.ndarray,
    lengths: np.ndarray,
    C0: np.ndarray,
    R0: np.ndarray,
    tol: float,
    max_iter: int,
    cond_max: float,
    C_out: np.ndarray,
    R_out: np.ndarray,
    iters: np.ndarray,
    status: np.ndarray,
) -> None:
    """Newton on six rod equations per pose (see ``rodplate.solve_forward``, the reference).

    ``A`` (N, 6, 3) base-side rod ends, ``bt`` (6, 3) plate-side rod ends minus the TCP (plate frame),
    ``C0``, ``R0`` the starting pose. The same iteration as the NumPy code: stop when every rod length is
    met to ``tol``, judge the condition number of the rod equations at the solution (``cond_max``), step
    ``J dX = -f``, ``C += dC``, ``R <- Rot(dalpha) R`` (Rodrigues, with the series of
    :func:`pkmcal.rotations.rotation_matrix` below 1e-4 rad).
    """
    for n in prange(A.shape[0]):
        C = np.empty(3)
        for k in range(3):
            C[k] = C0[n, k]
        R = R0[n].copy()
        Rn = np.empty((3, 3))
        J = np.empty((6, 6))
        Jc = np.empty((6, 6))
        f = np.empty(6)
        step = np.empty(6)
        e = np.empty(3)
        w = np.empty(3)
        st = NOT_CONVERGED
        it = 0
        while True:
            worst = 0.0
            for m in range(6):
                ss = 0.0
                for k in range(3):
                    w[k] = R[k, 0] * bt[m, 0] + R[k, 1] * bt[m, 1] + R[k, 2] * bt[m, 2]
                    e[k] = C[k] + w[k] - A[n, m, k]
                    ss += e[k] * e[k]
                dev = abs(math.sqrt(ss) - lengths[m])
                if dev > worst:
                    worst = dev
                f[m] = -0.5 * (ss - lengths[m] * lengths[m])
                J[m, 0], J[m, 1], J[m, 2] = e[0], e[1], e[2]
                J[m, 3] = w[1] * e[2] - w[2] * e[1]
                J[m, 4] = w[2] * e[0] - w[0] * e[2]
                J[m, 5] = w[0] * e[1] - w[1] * e[0]
            if worst <= tol:
                st = OK if _well_conditioned(J, cond_max, Jc, f, step) else SINGULAR
                break
            if it >= max_iter:
                break
            for r in range(6):
                for c6 in range(6):
                    Jc[r, c6] = J[r, c6]
            if not _solve6(Jc, f, step):
                st = SINGULAR
                break
            for k in range(3):
                C[k] += step[k]
            wx, wy, wz = step[3], step[4], step[5]
            th2 = wx * wx + wy * wy + wz * wz
            th = math.sqrt(th2)
            if th < 1e-4:
                sa, ca = 1.0 - th2 / 6.0, 0.5 - th2 / 24.0
            else:
                sa, ca = math.sin(th) / th, (1.0 - math.cos(th)) / th2
            # Rot(w) = I + sa [w]x + ca [w]x^2, [w]x^2 = w w^T - |w|^2 I
            W = ((0.0, -wz, wy), (wz, 0.0, -wx), (-wy, wx, 0.0))
            ww = (wx, wy, wz)
            for i in range(3):
                for j in range(3):
                    rij = sa * W[i][j] + ca * (ww[i] * ww[j] - (th2 if i == j else 0.0))
                    if i == j:
                        rij += 1.0
                    Rn[i, j] = rij
            for i in range(3):
                r0 = Rn[i, 0] * R[0, 0] + Rn[i, 1] * R[1, 0] + Rn[i, 2] * R[2, 0]
                r1 = Rn[i, 0] * R[0, 1] + Rn[i, 1] * R[1, 1] + Rn[i, 2] * R[2, 1]
                r2 = Rn[i, 0] * R[0, 2] + Rn[i, 1] * R[1, 2] + Rn[i, 2] * R[2, 2]
                e[i] = r0
                w[i] = r1
                f[i] = r2
            for i in range(3):
                R[i, 0], R[i, 1], R[i, 2] = e[i], w[i], f[i]
            it += 1
        for k in range(3):
            C_out[n, k] = C[k]
        R_out[n] = R
        iters[n] = it
        status[n] = st
