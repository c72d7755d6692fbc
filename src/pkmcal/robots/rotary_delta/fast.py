"""Fast compensation for the rotary Delta: the paper's approximation in closed form, and exact Newton.

The generic path (:func:`pkmcal.compensation.compensate_approximate` with
:class:`pkmcal.robots.rotary_delta.RotaryDeltaComplete`)
is the reference: it solves ``FPR_C`` by Newton, forms the 6 x 51 ``J_kC`` and inverts ``J_S``. Here the
same mathematics is written for the rotary Delta at its nominal geometry, where everything is explicit:

* ``q = IPR_S(x)`` in closed form (elbows outward), eq. (29);
* at the nominal geometry the complete pose is the simplified one (plate not turned, ``O_p = x - t``), so the
  rod ends ``A_ij``, ``B_ij`` follow without iteration;
* ``J_kC dk`` is assembled directly as a 6-vector per pose (never the 6 x 51 matrix), and
  ``dX = J_X^-1 J_kC dk`` (eq. 30) is one batched 6 x 6 solve;
* ``dq = J_S^m dx`` (eq. 32) with ``J_S^m`` row ``i`` equal to ``n_i^T / (n_i . dE_i/dq_i)`` for the virtual
  rod ``n_i``: no matrix inverse.

:func:`compensate_exact` then runs Newton on the six rod equations of the identified robot, vectorised, each
pose leaving the batch once its rods close to the tolerance. Both are checked against the generic path in
``tests/test_delta_fast.py``.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from pkmcal.errors import PkmcalError
from pkmcal.params import FloatArray, as_points
from pkmcal.robots.rotary_delta import complete as delta
from pkmcal.robots.rotary_delta.classical import DeltaGeometry, chain_frames
from pkmcal.rotations import rotation_matrix

Backend = Literal["auto", "numpy", "numba"]
BACKENDS: tuple[Backend, ...] = ("auto", "numpy", "numba")

_RODS_I = delta.ROD_CHAIN  # chain of each rod, (6,)
_S = delta.ROD_SIGNS  # s_j of each rod, (6,)
#: 6 x 6 Newton matrices with unit rows whose |det| is below this are singular (condition > ~1e10).
_DET_MIN = 1e-10


_U, _V = chain_frames()
_Z = np.array([0.0, 0.0, 1.0])


def inverse_simplified_nominal(x: FloatArray, g: DeltaGeometry) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Closed-form ``IPR_S`` of the nominal robot; also the plate-side vectors used downstream.

    For chain ``i`` with ``c = x - t + r v_i - P_i`` the virtual rod closes when
    ``a cos q + b sin q = K`` with ``a = c . v_i``, ``b = c . z``, ``K = (|c|^2 + L_A^2 - L_B^2) / (2 L_A)``;
    elbows outward: ``q = atan2(b, a) + arccos(K / hypot(a, b))`` (the root of
    :func:`pkmcal.robots.rotary_delta.classical.inverse_simplified`).

    Returns
    -------
    q : ndarray, shape (N, 3)
        Joints (rad).
    c : ndarray, shape (N, 3, 3)
        ``c_i`` per chain (mm).
    cq : ndarray, shape (N, 3, 2)
        ``cos q_i, sin q_i``.
    """
    LA, LB, R, r = g.arm_length, g.rod_length, g.base_radius, g.platform_radius
    c = (x - g.tool)[:, None, :] + (r - R) * _V[None, :, :]
    a = c[..., 0] * _V[:, 0] + c[..., 1] * _V[:, 1]
    b = c[..., 2]
    K = (np.einsum("nij,nij->ni", c, c) + LA**2 - LB**2) / (2.0 * LA)
    rho = np.hypot(a, b)
    ratio = K / rho
    if np.any(np.abs(ratio) > 1.0):
        k, i = (int(m) for m in np.argwhere(np.abs(ratio) > 1.0)[0])
        raise PkmcalError(f"{_where(x, k)} is out of reach of chain {i + 1}")
    q = np.arctan2(b, a) + np.arccos(ratio)
    q = (q + np.pi) % (2.0 * np.pi) - np.pi
    return q, c, np.stack([np.cos(q), np.sin(q)], axis=-1)


def _nth(k: int, n: int) -> str:
    """Target ``k`` (0-based) of a batch of ``n``, numbered from 1; a batch of one is just the target."""
    return "the target" if n == 1 else f"target {k + 1}"


def _where(x: FloatArray, k: int) -> str:
    where = "" if x.shape[0] == 1 else f" ({_nth(k, x.shape[0])})"
    return f"target x = {x[k].tolist()} mm{where}"


def check_targets(x: FloatArray, g: DeltaGeometry, what: str) -> None:
    """Refuse, naming the first such target, targets that no Delta of this size reaches: beyond the sum of
    its lengths from the base centre, or with the plate centre at or above the base (the plate hangs
    below it; the closed-form inverse would return the mirrored branch, joints near -90 deg).

    ``x`` (N, 3) must be finite (:func:`pkmcal.params.as_points`). Uses only comparisons of coordinates, so
    huge values (1e300) are refused without overflow.
    """
    reach = g.base_radius + g.arm_length + g.rod_length + g.platform_radius
    centre = x - g.tool
    far = np.max(np.abs(centre), axis=1) > reach
    if np.any(far):
        k = int(np.argmax(far))
        raise PkmcalError(
            f"{what}: {_where(x, k)} is out of reach: the plate centre would be more than {reach:.6g} mm "
            "(the sum of the robot's lengths) from the base centre"
        )
    above = centre[:, 2] >= 0.0
    if np.any(above):
        k = int(np.argmax(above))
        raise PkmcalError(
            f"{what}: {_where(x, k)} is above the base: the plate centre would be at "
            f"z = {centre[k, 2]:.6g} mm, and the plate hangs below the base (z < 0)"
        )


def check_joint_limits(q: FloatArray, x: FloatArray, g: DeltaGeometry, what: str) -> None:
    """Refuse joints outside the robot file's ``[limits]`` (when given), naming the first such target."""
    if g.joint_limits is None:
        return
    lo = np.array([a for a, _ in g.joint_limits])
    hi = np.array([b for _, b in g.joint_limits])
    bad = (q < lo) | (q > hi)
    rows = np.nonzero(np.any(bad, axis=1))[0]
    if rows.size == 0:
        return
    k = int(rows[0])
    i = int(np.nonzero(bad[k])[0][0])
    raise PkmcalError(
        f"{what}: {_where(x, k)} needs q{i + 1} = {np.degrees(q[k, i]):.4g} deg, outside the robot's joint "
        f"limits [{np.degrees(lo[i]):.4g}, {np.degrees(hi[i]):.4g}] deg"
        + (f" ({rows.size} targets in all)" if rows.size > 1 else "")
    )


def _dk_blocks(dk: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    e = delta.COMPLETE_LAYOUT.error_vector(dk, "dk")
    blocks = e[:42].reshape(6, 7)
    return blocks[:, 0:3], blocks[:, 3:6], blocks[:, 6], e[42:].reshape(3, 3)


def _use_numba(backend: Backend) -> bool:
    if backend not in BACKENDS:
        raise PkmcalError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if backend == "numpy":
        return False
    try:
        import numba  # noqa: F401
    except ImportError:
        if backend == "numba":
            raise PkmcalError("backend 'numba' asked for, but numba is not installed") from None
        return False
    return True


def _raise_status(status: np.ndarray, x: FloatArray, what: str) -> None:
    from pkmcal.robots.rotary_delta import kernels as K

    bad = np.nonzero(status != K.OK)[0]
    if bad.size == 0:
        return
    k = int(bad[0])
    why = {
        K.OUT_OF_REACH: "is out of reach",
        K.SINGULAR: "is at a singular pose",
        K.NOT_CONVERGED: "did not converge (the target may be out of reach)",
    }[int(status[k])]
    raise PkmcalError(f"{what}: {_where(x, k)} {why}")


def compensate_approximate(
    x: ArrayLike, geometry: DeltaGeometry, dk: ArrayLike, *, backend: Backend = "auto"
) -> FloatArray:
    """The paper's approximated complete inverse (eqs. 29-33) for the rotary Delta, batched.

    Same result as :func:`pkmcal.compensation.compensate_approximate` with
    :class:`pkmcal.robots.rotary_delta.RotaryDeltaComplete` (to rounding), an order of magnitude and more
    faster.

    Parameters
    ----------
    x : array_like, shape (N, 3)
        TCP targets (mm), base frame, for the tool of ``geometry``.
    geometry : DeltaGeometry
        Nominal geometry and the tool in use now.
    dk : array_like, shape (51,)
        Identified complete errors.
    backend : {"auto", "numpy", "numba"}
        ``"auto"``: the compiled kernel when Numba is installed, else NumPy. Same result to rounding.

    Returns
    -------
    q : ndarray, shape (N, 3)
        Corrected joints (rad).
    """
    g = geometry
    xa = as_points(x, "TCP targets")
    check_targets(xa, g, "approximate compensation")
    q = _approximate(xa, g, dk, backend, "approximate compensation")
    check_joint_limits(q, xa, g, "approximate compensation")
    return q


def _approximate(xa: FloatArray, g: DeltaGeometry, dk: ArrayLike, backend: Backend, what: str) -> FloatArray:
    """:func:`compensate_approximate` on checked targets; errors are labelled ``what``."""
    dbp, da, dl, dbeta = _dk_blocks(dk)
    if _use_numba(backend):
        from pkmcal.robots.rotary_delta import kernels as delta_kernels

        q_out = np.empty_like(xa)
        status = np.zeros(xa.shape[0], dtype=np.int64)
        geo = np.array([g.base_radius, g.arm_length, g.rod_length, g.platform_radius, 0.5 * g.rod_spacing])
        delta_kernels.approximate(
            xa, _U, _V, _RODS_I.astype(np.int64), _S, geo, g.tool, dbp.copy(), da.copy(), dl.copy(),
            dbeta.copy(), q_out, status,
        )  # fmt: skip
        _raise_status(status, xa, what)
        return q_out
    q, _c, cq = inverse_simplified_nominal(xa, g)
    d = 0.5 * g.rod_spacing
    LA = g.arm_length
    # Arm directions per chain: w = cos q v + sin q z (along the arm), w' = -sin q v + cos q z.
    w = cq[..., 0:1] * _V + cq[..., 1:2] * _Z  # (N, 3, 3)
    wp = -cq[..., 1:2] * _V + cq[..., 0:1] * _Z
    P = g.base_radius * _V
    E = P + LA * w  # arm ends (N, 3, 3)
    # Rod ends at the nominal pose (plate not turned).
    side = (_S * d)[:, None] * _U[_RODS_I]  # (6, 3)
    A = E[:, _RODS_I] + side
    b_plate = g.platform_radius * _V[_RODS_I] + side  # plate frame (6, 3)
    B = (xa - g.tool)[:, None, :] + b_plate
    e = B - A  # (N, 6, 3)
    BC = b_plate - g.tool  # B - C, (6, 3)
    JX = np.concatenate([e, np.cross(BC, e)], axis=-1)  # (N, 6, 6)
    # J_kC dk, rod by rod: -e.dbp + e.(R_arm da) + l dl - e.((A - P) x dbeta).
    da_base = da[:, 0:1] * _U[_RODS_I] + da[:, 1:2] * w[:, _RODS_I] + da[:, 2:3] * wp[:, _RODS_I]
    AP = A - P[_RODS_I]
    rhs = (
        -np.einsum("nmi,mi->nm", e, dbp)
        + np.einsum("nmi,nmi->nm", e, da_base)
        + g.rod_length * dl
        - np.einsum("nmi,nmi->nm", e, np.cross(AP, dbeta[_RODS_I]))
    )
    dX = _solve6(JX, rhs, what)
    # J_S^m: virtual rod n_i = (O_p + r v_i) - E_i, dq_i = n_i . dx / (n_i . dE_i/dq_i).
    n = (xa - g.tool)[:, None, :] + g.platform_radius * _V - E
    denom = LA * np.einsum("nij,nij->ni", n, wp)
    if np.any(np.abs(denom) < 1e-9 * LA * g.rod_length):
        k = int(np.argmax(np.any(np.abs(denom) < 1e-9 * LA * g.rod_length, axis=1)))
        raise PkmcalError(
            f"{what}: {_where(xa, k)} is at a serial singularity (a rod orthogonal to its arm's motion)"
        )
    dq = np.einsum("nij,nj->ni", n, dX[:, :3]) / denom
    return q - dq


def _solve6(J: FloatArray, rhs: FloatArray, what: str) -> FloatArray:
    """Batched 6 x 6 solve with a cheap singularity test (determinant of the row-normalised matrix)."""
    rows = np.linalg.norm(J, axis=-1, keepdims=True)
    Jn = J / rows
    det = np.abs(np.linalg.det(Jn))
    if np.any(~(det > _DET_MIN)):
        k = int(np.argmax(~(det > _DET_MIN)))
        raise PkmcalError(
            f"{what}: {_nth(k, det.shape[0])} is at a singular pose of the robot (the rods' directions are "
            f"nearly dependent: |det| {det[k]:.3g})"
        )
    return np.linalg.solve(Jn, (rhs / rows[..., 0])[..., None])[..., 0]


def compensate_exact(
    x: ArrayLike,
    geometry: DeltaGeometry,
    dk: ArrayLike,
    *,
    tol: float = 1e-10,
    max_iter: int = 20,
    backend: Backend = "auto",
) -> FloatArray:
    """Exact compensation: joints at which the identified robot puts its TCP on ``x``, by Newton.

    Starts from :func:`compensate_approximate`; unknowns are the joints and the plate rotation (the TCP is
    the target), equations the six rods of the robot with errors ``dk``. Each target leaves the batch when
    every rod length is met to ``tol`` mm.

    Raises
    ------
    PkmcalError
        Target out of reach, singular pose, or not converged in ``max_iter`` iterations.
    """
    g = geometry
    xa = as_points(x, "TCP targets")
    dbp, da, dl, dbeta = _dk_blocks(dk)
    numba = _use_numba(backend)
    check_targets(xa, g, "exact compensation")
    q = _approximate(xa, g, dk, backend, "exact compensation")
    n = xa.shape[0]
    Rp = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    d = 0.5 * g.rod_spacing
    a_arm = np.stack([_S * d, np.full(6, g.arm_length), np.zeros(6)], axis=-1) + da  # (6, 3) arm frame
    side = (_S * d)[:, None] * _U[_RODS_I]
    b_plate = g.platform_radius * _V[_RODS_I] + side + dbp - g.tool  # B - C in the plate frame
    lengths = g.rod_length + dl
    Rb = rotation_matrix(dbeta)  # (3, 3, 3)
    P = (g.base_radius * _V)[_RODS_I]
    Pm = np.stack([_U, _V, np.tile(_Z, (3, 1))], axis=-1)  # columns u, v, z
    RbPm = (Rb @ Pm)[_RODS_I]  # (6, 3, 3)
    # Arm-frame rod end rotated by Q(q): [ax, ay cos q - az sin q, ay sin q + az cos q].
    if numba:
        from pkmcal.robots.rotary_delta import kernels as delta_kernels

        q_out = np.empty_like(xa)
        status = np.zeros(n, dtype=np.int64)
        delta_kernels.exact(
            xa, q, _RODS_I.astype(np.int64), P.copy(), RbPm.copy(), a_arm.copy(), b_plate.copy(),
            lengths.copy(), float(tol), int(max_iter), q_out, status,
        )  # fmt: skip
        _raise_status(status, xa, "exact compensation")
        check_joint_limits(q_out, xa, g, "exact compensation")
        return q_out
    ax, ay, az = a_arm[:, 0], a_arm[:, 1], a_arm[:, 2]
    active = np.arange(n)
    for _ in range(max_iter + 1):
        qa = q[active][:, _RODS_I]  # (k, 6)
        cs, sn = np.cos(qa), np.sin(qa)
        loc = np.stack([np.broadcast_to(ax, qa.shape), ay * cs - az * sn, ay * sn + az * cs], axis=-1)
        dloc = np.stack([np.zeros_like(qa), -ay * sn - az * cs, ay * cs - az * sn], axis=-1)
        A = P + np.einsum("mij,kmj->kmi", RbPm, loc)
        dA = np.einsum("mij,kmj->kmi", RbPm, dloc)
        BC = np.einsum("kij,mj->kmi", Rp[active], b_plate)
        e = xa[active][:, None, :] + BC - A
        dist = np.linalg.norm(e, axis=-1)
        done = np.max(np.abs(dist - lengths), axis=1) <= tol
        keep = ~done
        active, e, dA, BC = active[keep], e[keep], dA[keep], BC[keep]
        if active.size == 0:
            check_joint_limits(q, xa, g, "exact compensation")
            return q
        f = 0.5 * (np.sum(e**2, axis=-1) - lengths**2)
        J = np.empty((active.size, 6, 6))
        J[:, :, :3] = 0.0
        jq = -np.einsum("kmi,kmi->km", e, dA)
        J[:, np.arange(6), _RODS_I] = jq
        J[:, :, 3:] = np.cross(BC, e)
        step = _solve6(J, -f, "exact compensation")
        q[active] += step[:, :3]
        Rp[active] = rotation_matrix(step[:, 3:]) @ Rp[active]
    raise PkmcalError(
        f"exact compensation did not converge for {active.size} target(s) (first: target {int(active[0])}) "
        f"after {max_iter} Newton iterations: the target may be out of reach"
    )
