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

from pkmcal.robots.rodplate_kernels import (
    NOT_CONVERGED,
    OK,
    OUT_OF_REACH,
    PIVOT_MIN,
    SINGULAR,
    _solve6,
    forward_newton,
)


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


__all__ = [
    "NOT_CONVERGED",
    "OK",
    "OUT_OF_REACH",
    "PIVOT_MIN",
    "SINGULAR",
    "approximate",
    "exact",
    "forward_newton",
]
