"""Compiled kernels (Numba) for Delta compensation at controller rates.

One target per loop iteration, two cores through ``prange``; the same mathematics as the NumPy code of
:mod:`pkmcal.robots.rotary_delta.fast`, which stays the reference in the tests. Each kernel returns a status
per target
(0 ok, 1 out of reach, 2 singular, 3 not converged) so that the caller raises a clear error.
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


@njit(cache=True, parallel=True)
def approximate(  # pragma: no cover - compiled
    x: np.ndarray,
    U: np.ndarray,
    V: np.ndarray,
    chain: np.ndarray,
    sign: np.ndarray,
    geo: np.ndarray,
    tool: np.ndarray,
    dbp: np.ndarray,
    da: np.ndarray,
    dl: np.ndarray,
    dbeta: np.ndarray,
    q_out: np.ndarray,
    status: np.ndarray,
) -> None:
    """The paper's approximated complete inverse for each target (see ``delta_fast.compensate_approximate``).

    ``geo = [R, L_A, L_B, r, d]`` (mm).
    """
    R, LA, LB, r, d = geo[0], geo[1], geo[2], geo[3], geo[4]
    for n in prange(x.shape[0]):
        xt = np.empty(3)
        for k in range(3):
            xt[k] = x[n, k] - tool[k]
        q = np.empty(3)
        w = np.empty((3, 3))
        wp = np.empty((3, 3))
        E = np.empty((3, 3))
        st = OK
        for i in range(3):
            c0 = xt[0] + (r - R) * V[i, 0]
            c1 = xt[1] + (r - R) * V[i, 1]
            c2 = xt[2]
            a = c0 * V[i, 0] + c1 * V[i, 1]
            b = c2
            K = (c0 * c0 + c1 * c1 + c2 * c2 + LA * LA - LB * LB) / (2.0 * LA)
            ratio = K / math.hypot(a, b)
            if abs(ratio) > 1.0:
                st = OUT_OF_REACH
                break
            qi = math.atan2(b, a) + math.acos(ratio)
            qi = (qi + math.pi) % (2.0 * math.pi) - math.pi
            q[i] = qi
            cq, sq = math.cos(qi), math.sin(qi)
            for k in range(3):
                zk = 1.0 if k == 2 else 0.0
                w[i, k] = cq * V[i, k] + sq * zk
                wp[i, k] = -sq * V[i, k] + cq * zk
                E[i, k] = R * V[i, k] + LA * w[i, k]
        if st != OK:
            status[n] = st
            continue
        J = np.empty((6, 6))
        rhs = np.empty(6)
        for m in range(6):
            i = chain[m]
            e = np.empty(3)
            bc = np.empty(3)
            ap = np.empty(3)
            dab = np.empty(3)
            for k in range(3):
                side = sign[m] * d * U[i, k]
                A = E[i, k] + side
                bpl = r * V[i, k] + side
                e[k] = xt[k] + bpl - A
                bc[k] = bpl - tool[k]
                ap[k] = A - R * V[i, k]
                dab[k] = da[m, 0] * U[i, k] + da[m, 1] * w[i, k] + da[m, 2] * wp[i, k]
            J[m, 0], J[m, 1], J[m, 2] = e[0], e[1], e[2]
            J[m, 3] = bc[1] * e[2] - bc[2] * e[1]
            J[m, 4] = bc[2] * e[0] - bc[0] * e[2]
            J[m, 5] = bc[0] * e[1] - bc[1] * e[0]
            cx = ap[1] * dbeta[i, 2] - ap[2] * dbeta[i, 1]
            cy = ap[2] * dbeta[i, 0] - ap[0] * dbeta[i, 2]
            cz = ap[0] * dbeta[i, 1] - ap[1] * dbeta[i, 0]
            rhs[m] = (
                -(e[0] * dbp[m, 0] + e[1] * dbp[m, 1] + e[2] * dbp[m, 2])
                + (e[0] * dab[0] + e[1] * dab[1] + e[2] * dab[2])
                + LB * dl[m]
                - (e[0] * cx + e[1] * cy + e[2] * cz)
            )
        dX = np.empty(6)
        if not _solve6(J, rhs, dX):
            status[n] = SINGULAR
            continue
        for i in range(3):
            num = 0.0
            den = 0.0
            for k in range(3):
                nk = xt[k] + r * V[i, k] - E[i, k]
                num += nk * dX[k]
                den += nk * wp[i, k]
            den *= LA
            if abs(den) < 1e-9 * LA * LB:
                st = SINGULAR
                break
            q_out[n, i] = q[i] - num / den
        status[n] = st


@njit(cache=True, parallel=True)
def exact(  # pragma: no cover - compiled
    x: np.ndarray,
    q_start: np.ndarray,
    chain: np.ndarray,
    P: np.ndarray,
    RbPm: np.ndarray,
    a_arm: np.ndarray,
    b_plate: np.ndarray,
    lengths: np.ndarray,
    tol: float,
    max_iter: int,
    q_out: np.ndarray,
    status: np.ndarray,
) -> None:
    """Newton on the six rod equations per target (see ``delta_fast.compensate_exact``)."""
    for n in prange(x.shape[0]):
        q = np.empty(3)
        for k in range(3):
            q[k] = q_start[n, k]
        Rp = np.eye(3)
        J = np.empty((6, 6))
        f = np.empty(6)
        step = np.empty(6)
        e = np.empty(3)
        bc = np.empty(3)
        st = NOT_CONVERGED
        for _ in range(max_iter + 1):
            worst = 0.0
            for m in range(6):
                i = chain[m]
                cs, sn = math.cos(q[i]), math.sin(q[i])
                l0 = a_arm[m, 0]
                l1 = a_arm[m, 1] * cs - a_arm[m, 2] * sn
                l2 = a_arm[m, 1] * sn + a_arm[m, 2] * cs
                d1 = -a_arm[m, 1] * sn - a_arm[m, 2] * cs
                d2 = a_arm[m, 1] * cs - a_arm[m, 2] * sn
                ss = 0.0
                jq = 0.0
                for k in range(3):
                    A = P[m, k] + RbPm[m, k, 0] * l0 + RbPm[m, k, 1] * l1 + RbPm[m, k, 2] * l2
                    dA = RbPm[m, k, 1] * d1 + RbPm[m, k, 2] * d2
                    bc[k] = Rp[k, 0] * b_plate[m, 0] + Rp[k, 1] * b_plate[m, 1] + Rp[k, 2] * b_plate[m, 2]
                    e[k] = x[n, k] + bc[k] - A
                    ss += e[k] * e[k]
                    jq -= e[k] * dA
                dev = abs(math.sqrt(ss) - lengths[m])
                if dev > worst:
                    worst = dev
                f[m] = -0.5 * (ss - lengths[m] * lengths[m])
                for c in range(3):
                    J[m, c] = 0.0
                J[m, i] = jq
                J[m, 3] = bc[1] * e[2] - bc[2] * e[1]
                J[m, 4] = bc[2] * e[0] - bc[0] * e[2]
                J[m, 5] = bc[0] * e[1] - bc[1] * e[0]
            if worst <= tol:
                st = OK
                break
            if not _solve6(J, f, step):
                st = SINGULAR
                break
            for k in range(3):
                q[k] += step[k]
            # Rp <- Rot(step[3:]) Rp (Rodrigues)
            wx, wy, wz = step[3], step[4], step[5]
            th = math.sqrt(wx * wx + wy * wy + wz * wz)
            if th < 1e-12:
                sa, ca = 1.0, 0.5
            else:
                sa, ca = math.sin(th) / th, (1.0 - math.cos(th)) / (th * th)
            K = np.array([[0.0, -wz, wy], [wz, 0.0, -wx], [-wy, wx, 0.0]])
            Rw = np.eye(3) + sa * K + ca * (K @ K)
            Rp = Rw @ Rp
        for k in range(3):
            q_out[n, k] = q[k]
        status[n] = st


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
