"""The HEXA's geometry and its complete kinematics (issue 20): six rotary arms, six rods, one plate.

Base frame ``z`` up. Chain ``i`` (``i = 1 .. 6``): the actuator axis passes through ``B_i`` along the unit
``u_i``; the arm, of length ``a_i``, points along ``w_i`` at ``q_i = 0`` (``w_i`` orthogonal to ``u_i``)
and turns right-handed about ``u_i``: the elbow is

    E_i = B_i + e_i u_i + a_i (cos q_i w_i + sin q_i v_i),    v_i = u_i x w_i,

(``e_i``, the elbow's offset along the axis, is 0 nominally). Rod ``i``, of length ``l_i``, joins ``E_i``
to the plate point ``P_i = p + R c_i`` (``c_i`` in the plate frame, ``p`` and ``R`` the plate's position
and orientation). The TCP is ``p + R t``.

Complete errors, 12 per chain, in this order (:data:`COMPLETE_LAYOUT`, 72):

* ``b{i}_x, b{i}_y, b{i}_z``: the base point ``B_i`` (mm, base frame);
* ``axis{i}_1, axis{i}_2``: small rotations (rad) of the actuator's frame (axis and arm together) about
  ``B_i``, about ``e1 = unit(u_i x z)`` (``unit(u_i x x)`` for an axis along ``z``) and ``e2 = u_i x e1``;
* ``q{i}_0``: the joint offset (rad), added to ``q_i``;
* ``a{i}``: the arm length (mm);
* ``e{i}``: the elbow's offset along the axis (mm);
* ``l{i}``: the rod length (mm);
* ``c{i}_x, c{i}_y, c{i}_z``: the plate point (mm, plate frame).

Closure ``f_i = (|P_i - E_i|^2 - l_i^2) / 2 = 0``. With ``d_i = P_i - E_i`` and the plate's pose perturbed
on the left (``R <- exp([dphi]x) R``): ``df_i = d_i . dp + (R c_i x d_i) . dphi - d_i . dE_i - l_i dl_i +
(R^T d_i) . dc_i``, so ``J_X [dp; dphi] = -J_k dk`` and the sensitivity of the plate's pose is
``-J_X^-1 J_k``; the TCP moves by ``dp - [R t]x dphi``. The forward model is Newton on the six closures
(the assembly with the plate below the elbows, found from the plate's home pose or a pose given); the
inverse is closed form per chain (``A cos q + B sin q = C``), the elbow out: of the two roots, the elbow
farther, horizontally, from the plate point it carries.

The 3-2-1 platform (:func:`groups_321`, :func:`forward_321`): three rods meet at one plate point, two at a
second, one at a third; its forward model is closed form, three successive trilaterations
(:func:`trilaterate`), and its simplified errors (:data:`SIMPLIFIED_LAYOUT`, 63) map to the complete ones
(:func:`simplified_to_complete`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pkmcal.errors import PkmcalError
from pkmcal.params import FloatArray, ParameterLayout, pose_error
from pkmcal.rotations import left_jacobian, rotation_matrix, skew

N_CHAINS = 6
_PER_CHAIN = (
    ("b{i}_x", "mm"),
    ("b{i}_y", "mm"),
    ("b{i}_z", "mm"),
    ("axis{i}_1", "rad"),
    ("axis{i}_2", "rad"),
    ("q{i}_0", "rad"),
    ("a{i}", "mm"),
    ("e{i}", "mm"),
    ("l{i}", "mm"),
    ("c{i}_x", "mm"),
    ("c{i}_y", "mm"),
    ("c{i}_z", "mm"),
)
#: The 72 complete errors (12 per chain, chain by chain).
COMPLETE_LAYOUT = ParameterLayout(
    names=tuple(n.format(i=i) for i in range(1, N_CHAINS + 1) for n, _ in _PER_CHAIN),
    units=tuple(u for _ in range(N_CHAINS) for _, u in _PER_CHAIN),
)
PER_CHAIN = len(_PER_CHAIN)

#: Newton of the forward model: stop when every closure is below this (mm), at most this many steps.
FORWARD_TOL_MM = 1e-11
FORWARD_MAX_ITER = 40
#: Condition number of ``J_X`` (rows scaled to unit length) above which a pose is singular.
COND_MAX = 1e8


@dataclass(frozen=True)
class HexaGeometry:
    """The HEXA's nominal geometry (mm); arrays of shape (6, 3) or (6,), chain by chain.

    ``axes`` are normalised and ``arm_zero`` made orthogonal to them (and normalised) when built.
    """

    base_points: tuple[tuple[float, float, float], ...]
    axes: tuple[tuple[float, float, float], ...]
    arm_zero: tuple[tuple[float, float, float], ...]
    arm_length: tuple[float, ...]
    rod_length: tuple[float, ...]
    plate_points: tuple[tuple[float, float, float], ...]

    def __post_init__(self) -> None:
        B = _rows(self.base_points, "base_points")
        u = _rows(self.axes, "axes")
        w = _rows(self.arm_zero, "arm_zero")
        c = _rows(self.plate_points, "plate_points")
        nu = np.linalg.norm(u, axis=1)
        if np.any(nu < 1e-9):
            raise PkmcalError(f"geometry.axes: axis {int(np.argmin(nu)) + 1} is zero")
        u = u / nu[:, None]
        w = w - np.einsum("ij,ij->i", w, u)[:, None] * u
        nw = np.linalg.norm(w, axis=1)
        if np.any(nw < 1e-9):
            raise PkmcalError(
                f"geometry.arm_zero: arm {int(np.argmin(nw)) + 1} is along its axis (it must turn about it)"
            )
        w = w / nw[:, None]
        a = _lengths(self.arm_length, "arm_length")
        lr = _lengths(self.rod_length, "rod_length")
        for name, value in (("base_points", B), ("axes", u), ("arm_zero", w), ("plate_points", c)):
            object.__setattr__(self, name, tuple(tuple(float(x) for x in row) for row in value))
        object.__setattr__(self, "arm_length", tuple(float(x) for x in a))
        object.__setattr__(self, "rod_length", tuple(float(x) for x in lr))


def _rows(v: object, key: str) -> FloatArray:
    a = np.asarray(v, dtype=float)
    if a.shape != (N_CHAINS, 3) or not np.all(np.isfinite(a)):
        raise PkmcalError(f"geometry.{key} must be 6 points of 3 finite numbers (mm), got shape {a.shape}")
    return a


def _lengths(v: object, key: str) -> FloatArray:
    a = np.asarray(v, dtype=float)
    a = np.full(N_CHAINS, float(a)) if a.ndim == 0 else a
    if a.shape != (N_CHAINS,) or not np.all(np.isfinite(a)) or np.any(a <= 0):
        raise PkmcalError(f"geometry.{key} must be one length > 0 (mm) or a list of 6, got {v!r}")
    return a


@dataclass(frozen=True)
class Chains:
    """The six chains with errors applied (arrays chain by chain): what the kinematics use."""

    B: FloatArray  # (6, 3) base points
    u: FloatArray  # (6, 3) axes
    w: FloatArray  # (6, 3) arms at q = 0
    v: FloatArray  # (6, 3) u x w
    q0: FloatArray  # (6,) joint offsets (rad)
    a: FloatArray  # (6,) arms (mm)
    e: FloatArray  # (6,) elbow offsets along the axes (mm)
    rod: FloatArray  # (6,) rods (mm)
    c: FloatArray  # (6, 3) plate points, plate frame
    turn1: FloatArray  # (6, 3) the axis about which axis{i}_1 turns the actuator's frame, at these errors
    turn2: FloatArray  # (6, 3) the same for axis{i}_2


def axis_frames(u: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The rotation axes ``e1 = unit(u x z)`` (``unit(u x x)`` for ``u`` along ``z``) and ``e2 = u x e1``."""
    z = np.array([0.0, 0.0, 1.0])
    e1 = np.cross(u, z)
    along = np.linalg.norm(e1, axis=1) < 1e-9
    e1[along] = np.cross(u[along], np.array([1.0, 0.0, 0.0]))
    e1 /= np.linalg.norm(e1, axis=1)[:, None]
    return e1, np.cross(u, e1)


def chains(g: HexaGeometry, dk: ArrayLike | None) -> Chains:
    """The chains of ``g`` with the complete errors ``dk`` (72,) applied (``None``: nominal)."""
    B = np.array(g.base_points)
    u = np.array(g.axes)
    w = np.array(g.arm_zero)
    a = np.array(g.arm_length)
    rod = np.array(g.rod_length)
    c = np.array(g.plate_points)
    q0: FloatArray = np.zeros(N_CHAINS)
    e: FloatArray = np.zeros(N_CHAINS)
    e1, e2 = axis_frames(u)  # of the nominal axes: the rotations' frame
    turn1, turn2 = e1, e2
    if dk is not None:
        d = COMPLETE_LAYOUT.check_vector(dk, "dk").reshape(N_CHAINS, PER_CHAIN)
        phi = d[:, 3:4] * e1 + d[:, 4:5] * e2
        rot = rotation_matrix(phi)
        # d Rot(phi) / d axis_k = [J_l(phi) e_k]x Rot(phi): the derivatives turn about J_l e_k
        Jl = left_jacobian(phi)
        turn1, turn2 = np.einsum("nij,nj->ni", Jl, e1), np.einsum("nij,nj->ni", Jl, e2)
        u = np.einsum("nij,nj->ni", rot, u)
        w = np.einsum("nij,nj->ni", rot, w)
        B = B + d[:, 0:3]
        q0 = d[:, 5]
        a = a + d[:, 6]
        e = d[:, 7]
        rod = rod + d[:, 8]
        c = c + d[:, 9:12]
    return Chains(B=B, u=u, w=w, v=np.cross(u, w), q0=q0, a=a, e=e, rod=rod, c=c, turn1=turn1, turn2=turn2)


def elbows(ch: Chains, q: FloatArray) -> FloatArray:
    """Elbows ``E`` (N, 6, 3) at joints ``q`` (N, 6) (rad)."""
    th = q + ch.q0
    cos, sin = np.cos(th)[..., None], np.sin(th)[..., None]
    return ch.B + ch.e[:, None] * ch.u + ch.a[:, None] * (cos * ch.w + sin * ch.v)


def _closure_jacobian(d: FloatArray, Rc: FloatArray) -> FloatArray:
    """``J_X`` (N, 6, 6) of the closures ``f_i = (|d_i|^2 - l_i^2) / 2`` in ``[dp, dphi]``."""
    return np.concatenate([d, np.cross(Rc, d)], axis=-1)


def forward(
    ch: Chains, q: FloatArray, p0: FloatArray, R0: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Newton on the six closures from the plate poses ``(p0, R0)`` (N, 3), (N, 3, 3).

    Returns ``p, R, E, d`` (``d = P - E`` per chain, (N, 6, 3)). Raises for a pose that does not converge
    or is singular, naming it.
    """
    n = q.shape[0]
    E = elbows(ch, q)
    p, R = p0.copy(), R0.copy()
    for _ in range(FORWARD_MAX_ITER):
        Rc = np.einsum("nij,kj->nki", R, ch.c)
        d = p[:, None, :] + Rc - E
        f = 0.5 * (np.einsum("nki,nki->nk", d, d) - ch.rod**2)
        if np.all(np.abs(f) <= FORWARD_TOL_MM * ch.rod):
            return p, R, E, d
        J = _closure_jacobian(d, Rc)
        try:
            step = np.linalg.solve(J, -f[..., None])[..., 0]
        except np.linalg.LinAlgError:
            k = _singular(J)
            raise pose_error("the HEXA's closures are singular at {pose}", k, n) from None
        p = p + step[:, :3]
        R = np.einsum("nij,njk->nik", rotation_matrix(step[:, 3:]), R)
    bad = np.abs(f) > FORWARD_TOL_MM * ch.rod
    k = int(np.argmax(bad.any(axis=1)))
    raise pose_error(
        f"the HEXA's forward model did not converge at {{pose}} in {FORWARD_MAX_ITER} Newton steps "
        f"(closure {np.abs(f[k]).max():.3g} mm^2): no assembly near the start",
        k,
        n,
    )


def _singular(J: FloatArray) -> int:
    scaled = J / np.linalg.norm(J, axis=-1, keepdims=True)
    cond = np.linalg.cond(scaled)
    return int(np.argmax(~np.isfinite(cond) | (cond > COND_MAX)))


def check_conditioning(J: FloatArray, what: str) -> None:
    """Raise for a pose whose closure Jacobian is singular (rows scaled to unit length)."""
    scaled = J / np.linalg.norm(J, axis=-1, keepdims=True)
    cond = np.linalg.cond(scaled)
    bad = ~np.isfinite(cond) | (cond > COND_MAX)
    if np.any(bad):
        k = int(np.argmax(bad))
        raise pose_error(
            f"the HEXA is at a singular pose at {{pose}} ({what}: condition number {cond[k]:.3g})",
            k,
            J.shape[0],
        )


def inverse(ch: Chains, p: FloatArray, R: FloatArray) -> FloatArray:
    """Joints (N, 6) (rad) that put the plate at ``(p, R)``: per chain the elbow out (of the two roots,
    the elbow farther, horizontally, from its plate point). Raises for a pose out of a chain's reach."""
    q, reach = inverse_reach(ch, p, R)
    bad = ~reach
    if np.any(bad):
        k, i = (int(x) for x in np.argwhere(bad)[0])
        raise pose_error(f"{{pose}} is out of reach of chain {i + 1}", k, p.shape[0])
    return q


def inverse_reach(ch: Chains, p: FloatArray, R: FloatArray) -> tuple[FloatArray, NDArray[np.bool_]]:
    """:func:`inverse` without raising: the joints (N, 6) and which chains reach (N, 6) (the joints of a
    chain out of reach are NaN)."""
    n = p.shape[0]
    P = p[:, None, :] + np.einsum("nij,kj->nki", R, ch.c)
    D = P - ch.B - ch.e[:, None] * ch.u
    A = np.einsum("nki,ki->nk", D, ch.w)
    Bv = np.einsum("nki,ki->nk", D, ch.v)
    C = (np.einsum("nki,nki->nk", D, D) + ch.a**2 - ch.rod**2) / (2.0 * ch.a)
    r = np.hypot(A, Bv)
    ratio = C / np.where(r > 0, r, np.inf)
    reach = np.abs(ratio) < 1.0 - 1e-12
    base = np.arctan2(Bv, A)
    delta = np.arccos(np.where(reach, ratio, 0.0))
    best = np.empty((n, N_CHAINS))
    far = np.full((n, N_CHAINS), -np.inf)
    for sign in (1.0, -1.0):
        th = base + sign * delta
        E = (
            ch.B
            + ch.e[:, None] * ch.u
            + ch.a[:, None] * (np.cos(th)[..., None] * ch.w + np.sin(th)[..., None] * ch.v)
        )
        h = np.linalg.norm((E - P)[..., :2], axis=-1)
        take = h > far
        best[take] = th[take]
        far[take] = h[take]
    q: FloatArray = np.where(reach, np.angle(np.exp(1j * (best - ch.q0))), np.nan)
    return q, reach


def error_jacobian(ch: Chains, q: FloatArray, R: FloatArray, d: FloatArray) -> FloatArray:
    """``J_k`` (N, 6, 72): the closures' derivatives in the complete errors at a solved pose."""
    n = q.shape[0]
    th = q + ch.q0
    cos, sin = np.cos(th)[..., None], np.sin(th)[..., None]
    arm = ch.a[:, None] * (cos * ch.w + sin * ch.v)  # E - B - e u
    lever = arm + ch.e[:, None] * ch.u  # E - B
    dE = np.zeros((n, N_CHAINS, 3, PER_CHAIN))
    dE[..., 0:3] = np.eye(3)
    dE[..., 3] = np.cross(ch.turn1, lever)
    dE[..., 4] = np.cross(ch.turn2, lever)
    dE[..., 5] = ch.a[:, None] * (-sin * ch.w + cos * ch.v)
    dE[..., 6] = cos * ch.w + sin * ch.v
    dE[..., 7] = np.broadcast_to(ch.u, (n, N_CHAINS, 3))
    out = np.zeros((n, N_CHAINS, COMPLETE_LAYOUT.size))
    for i in range(N_CHAINS):
        cols = slice(i * PER_CHAIN, (i + 1) * PER_CHAIN)
        block = -np.einsum("nk,nkj->nj", d[:, i], dE[:, i])
        block[:, 8] = -ch.rod[i]
        block[:, 9:12] = np.einsum("nji,nj->ni", R, d[:, i])  # (R^T d) . dc
        out[:, i, cols] = block
    return out


def pose_sensitivity(
    ch: Chains, q: FloatArray, R: FloatArray, d: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """``[dp; dphi] = S dk`` (N, 6, 72) at a solved pose, and ``J_X`` (N, 6, 6)."""
    Rc = np.einsum("nij,kj->nki", R, ch.c)
    J = _closure_jacobian(d, Rc)
    check_conditioning(J, "the closure equations do not determine the plate")
    S: FloatArray = -np.linalg.solve(J, error_jacobian(ch, q, R, d))
    return S, J


def joint_jacobian(ch: Chains, q: FloatArray, d: FloatArray) -> FloatArray:
    """``df_i/dq_i`` (N, 6): the closures' derivative in their own joint (``-d_i . dE_i/dq_i``)."""
    th = q + ch.q0
    cos, sin = np.cos(th)[..., None], np.sin(th)[..., None]
    dEdq = ch.a[:, None] * (-sin * ch.w + cos * ch.v)
    out: FloatArray = -np.einsum("nki,nki->nk", d, dEdq)
    return out


def tcp_rows(S: FloatArray, R: FloatArray, tool: FloatArray) -> FloatArray:
    """The contract's sensitivity rows (N, 6, n): the TCP ``dp - [R t]x dphi`` and the plate's ``dphi``."""
    rt = np.einsum("nij,j->ni", R, tool)
    out = S.copy()
    out[:, :3] = S[:, :3] - skew(rt) @ S[:, 3:]
    return out


# ------------------------------------------------------------------------------------- the 321 model
#: Plate points closer than this (mm) are one point (the 3-2-1 platform's groups).
COINCIDENT_MM = 1e-9


def groups_321(plate_points: ArrayLike) -> tuple[tuple[int, ...], tuple[int, ...], tuple[int, ...]]:
    """The chains of each plate point of a 3-2-1 platform, largest group first: ``(three, two, one)``.

    Raises
    ------
    PkmcalError
        When the plate points are not three points carrying three, two and one rods.
    """
    c = np.asarray(plate_points, dtype=float)
    groups: list[list[int]] = []
    for i in range(N_CHAINS):
        for g in groups:
            if np.linalg.norm(c[i] - c[g[0]]) <= COINCIDENT_MM:
                g.append(i)
                break
        else:
            groups.append([i])
    sizes = sorted((len(g) for g in groups), reverse=True)
    if sizes != [3, 2, 1]:
        raise PkmcalError(
            "the simplified (321) model is for a 3-2-1 platform: three rods at one plate point, two at a "
            f"second, one at a third; these plate points carry {', '.join(map(str, sizes))} rods"
        )
    ordered = sorted(groups, key=len, reverse=True)
    return tuple(ordered[0]), tuple(ordered[1]), tuple(ordered[2])


def trilaterate(
    c1: FloatArray, r1: ArrayLike, c2: FloatArray, r2: ArrayLike, c3: FloatArray, r3: ArrayLike
) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """The two points (N, 3) at distances ``r1, r2, r3`` from ``c1, c2, c3`` (N, 3), the one on the
    ``+ (c2 - c1) x (c3 - c1)`` side first, and where they exist (N,)."""
    r1, r2, r3 = (np.asarray(r, dtype=float) for r in (r1, r2, r3))
    d12 = c2 - c1
    d = np.linalg.norm(d12, axis=-1)
    ex = d12 / d[:, None]
    d13 = c3 - c1
    i = np.einsum("ni,ni->n", ex, d13)
    ey = d13 - i[:, None] * ex
    j = np.linalg.norm(ey, axis=-1)
    ey = ey / j[:, None]
    ez = np.cross(ex, ey)
    x = (r1**2 - r2**2 + d**2) / (2.0 * d)
    y = (r1**2 - r3**2 + i**2 + j**2) / (2.0 * j) - (i / j) * x
    z2 = r1**2 - x**2 - y**2
    ok = z2 > 0.0
    z = np.sqrt(np.where(ok, z2, 0.0))
    base = c1 + x[:, None] * ex + y[:, None] * ey
    return base + z[:, None] * ez, base - z[:, None] * ez, ok


def plate_from_points(P: FloatArray, c: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The plate pose ``(p, R)`` (N, 3), (N, 3, 3) that puts plate points ``c`` (3, 3) at ``P`` (N, 3, 3)
    (three points of a rigid triangle: exact)."""

    def frame(a: FloatArray, b: FloatArray, cc: FloatArray) -> FloatArray:
        e1 = b - a
        e1 = e1 / np.linalg.norm(e1, axis=-1, keepdims=True)
        e2 = (cc - a) - np.einsum("...i,...i->...", cc - a, e1)[..., None] * e1
        e2 = e2 / np.linalg.norm(e2, axis=-1, keepdims=True)
        return np.stack([e1, e2, np.cross(e1, e2)], axis=-1)

    Fb = frame(P[:, 0], P[:, 1], P[:, 2])
    Fp = frame(c[0], c[1], c[2])
    R = Fb @ Fp.T
    p = P[:, 0] - R @ c[0]
    return p, R


def forward_321(
    ch: Chains, q: FloatArray, groups: tuple[tuple[int, ...], ...], R_ref: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, NDArray[np.bool_]]:
    """The 3-2-1 platform's forward model in closed form: three successive trilaterations.

    The point of three rods meets their three spheres (the lower of the two roots); the point of two rods
    meets their spheres and the sphere about the first point (the plate's side); the point of one rod the
    same with the first two. Of the four assemblies left, the one whose orientation is nearest ``R_ref``
    (the home pose). Returns ``p, R, E, d`` and where the mechanism assembles (N,).
    """
    A, B, C = groups
    E = elbows(ch, q)
    cA, cB, cC = ch.c[A[0]], ch.c[B[0]], ch.c[C[0]]
    up, down, ok = trilaterate(E[:, A[0]], ch.rod[A[0]], E[:, A[1]], ch.rod[A[1]], E[:, A[2]], ch.rod[A[2]])
    PA = np.where((up[:, 2] < down[:, 2])[:, None], up, down)
    best_R = np.zeros((q.shape[0], 3, 3))
    best_p = np.zeros((q.shape[0], 3))
    best_turn = np.full(q.shape[0], np.inf)
    B_up, B_down, ok_b = trilaterate(
        E[:, B[0]], ch.rod[B[0]], E[:, B[1]], ch.rod[B[1]], PA, np.linalg.norm(cB - cA)
    )
    for PB in (B_up, B_down):
        sols = trilaterate(E[:, C[0]], ch.rod[C[0]], PA, np.linalg.norm(cC - cA), PB, np.linalg.norm(cC - cB))
        for PC in sols[:2]:
            p, R = plate_from_points(np.stack([PA, PB, PC], axis=1), np.stack([cA, cB, cC]))
            cos = (np.trace(np.swapaxes(R_ref, -1, -2) @ R, axis1=-2, axis2=-1) - 1.0) / 2.0
            turn = np.where(ok_b & sols[2], -cos, np.inf)
            take = turn < best_turn
            best_turn[take], best_R[take], best_p[take] = turn[take], R[take], p[take]
    ok = ok & np.isfinite(best_turn)
    d = best_p[:, None, :] + np.einsum("nij,kj->nki", best_R, ch.c) - E
    return best_p, best_R, E, d, ok


#: The simplified (321) model's errors: per chain the first 9 of the complete ones, then the plate point of
#: each group (``p3``: the point of three rods, ``p2``, ``p1``), 63.
SIMPLIFIED_LAYOUT = ParameterLayout(
    names=tuple(
        [n.format(i=i) for i in range(1, N_CHAINS + 1) for n, _ in _PER_CHAIN[:9]]
        + [f"p{k}_{c}" for k in (3, 2, 1) for c in "xyz"]
    ),
    units=tuple([u for _ in range(N_CHAINS) for _, u in _PER_CHAIN[:9]] + ["mm"] * 9),
)


def simplified_to_complete(groups: tuple[tuple[int, ...], ...]) -> FloatArray:
    """The (72, 63) matrix taking the simplified errors to the complete ones: a chain's first 9 are its
    own; its plate point's error is its group's."""
    M = np.zeros((COMPLETE_LAYOUT.size, SIMPLIFIED_LAYOUT.size))
    for i in range(N_CHAINS):
        for k in range(9):
            M[i * PER_CHAIN + k, i * 9 + k] = 1.0
    for g, chains_of in enumerate(groups):
        for i in chains_of:
            for c in range(3):
                M[i * PER_CHAIN + 9 + c, N_CHAINS * 9 + 3 * g + c] = 1.0
    return M
