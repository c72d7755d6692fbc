"""The H4's geometry and kinematics (issue 21): four Delta legs on a plate of three bodies.

Base frame ``z`` up, origin at the centre of the actuators. Chain ``i = 1 .. 4`` at azimuth
``psi_i = 45, 135, 225, 315`` deg: outward ``u_i = (cos psi_i, sin psi_i, 0)``, tangent
``t_i = (-sin psi_i, cos psi_i, 0)``; the actuator's axis passes through ``P_i = R u_i`` along ``t_i``. The
arm's frame ``F_i = [-t_i, u_i, z]`` (right-handed) turns by the joint ``q_i`` about its ``x`` axis
(``-t_i``): the elbow is ``E_i = P_i + a (cos q_i u_i + sin q_i z)``, so ``q_i = 0`` is the arm horizontal
and pointing outward and ``q_i < 0`` below horizontal, as for the rotary Delta. Rod ``(i, j)`` (``j = 1, 2``,
``s_1 = -1``, ``s_2 = +1``, ``d = rod_spacing / 2``) joins the arm's end ``A_ij = P_i + F_i Q(q_i)
[-s_j d, a, 0]`` (``s_j d`` along ``t_i``) to its body's point.

The plate is three bodies: body ``A`` carries chains 1 and 2, body ``B`` chains 3 and 4, and the central
bar, of length ``m``, joins the two bodies' joint centres through two revolute joints with vertical axes.
Each body's frame has its origin at its joint centre and is parallel to the base at home; chain ``i``'s rods
end at ``b_ij = e u_i + s_j d t_i`` in it (``e = plate_offset``). The bar's frame has its origin midway
between the joint centres, ``y`` from B's to A's, ``z`` along the joint axes: A's joint centre is at
``(0, m / 2, 0)`` in it, B's at ``(0, -m / 2, 0)``; identity at home. The tool is fixed to the bar: TCP =
bar centre ``+ R_bar t``. The fourth operational coordinate ``theta`` is the azimuth of the bar's ``y``
axis: ``theta = atan2(-y_x, y_y)``, ``y = R_bar e_y`` (not a component of a rotation vector).

The complete model (:data:`COMPLETE_LAYOUT`, 82 errors) is exact, with the plate as three bodies: per rod
the plate end (body frame), the arm end (arm frame) and the length (7 x 8); per actuator a small rotation
vector about ``P_i`` (base frame; its ``-t_i`` part is the joint offset; 3 x 4); per revolute joint the
axis's tilt on its body (two small rotations about the body's ``x`` and ``y``) and the joint centre on its
body (2 x 5); the bar length; the tool (bar frame). The 18 unknowns (each body's position and left
rotation: ``[p_A, phi_A, p_B, phi_B, c, phi_bar]``) meet 18 closures (:func:`closures`): the 8 rods
``(|B_ij - A_ij|^2 - l_ij^2) / 2``, each joint's centres coinciding (3) and its axis on the body
perpendicular to the bar's ``x`` and ``y`` (2).

The simplified model (perfect parallelograms, :data:`SIMPLIFIED_LAYOUT`): each chain one virtual rod from
its elbow to its body's point ``e u_i``; the bodies translate and the bar stays horizontal, turned by
``theta``. Its forward model is closed form up to the root of an eighth-degree polynomial
(:func:`forward_simplified`): each body lies on a circle (two spheres), and the bar's length and level tie
the two circles' angles; the resultant in one half-angle is of degree 8.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pkmcal.errors import PkmcalError
from pkmcal.params import FloatArray, ParameterLayout, pose_error
from pkmcal.rotations import left_jacobian, rotation_matrix, skew

N_CHAINS = 4
N_RODS = 8
#: Azimuths of the chains (deg).
AZIMUTHS_DEG = (45.0, 135.0, 225.0, 315.0)
#: The body of each chain: 0 = A, 1 = B.
BODY_OF_CHAIN = (0, 0, 1, 1)
#: Side of each body's joint on the bar (``+1``: A at ``+y``).
BAR_SIDE = (1.0, -1.0)
SIGNS = (-1.0, 1.0)
N_UNKNOWNS = 18

_ROD = (("bp{ij}_x", "mm"), ("bp{ij}_y", "mm"), ("bp{ij}_z", "mm"),
        ("a{ij}_x", "mm"), ("a{ij}_y", "mm"), ("a{ij}_z", "mm"), ("l{ij}", "mm"))  # fmt: skip
_ACTUATOR = (("beta{i}_x", "rad"), ("beta{i}_y", "rad"), ("beta{i}_z", "rad"))
_JOINT = (("n{k}_x", "rad"), ("n{k}_y", "rad"), ("j{k}_x", "mm"), ("j{k}_y", "mm"), ("j{k}_z", "mm"))
ROD_NAMES = tuple(f"{i}{j}" for i in range(1, N_CHAINS + 1) for j in (1, 2))
#: The 82 complete errors, in this order: per rod ``11, 12, 21, ..., 42`` its 7; per actuator its 3; per
#: joint ``A``, ``B`` its 5; the bar length ``m``; the tool ``tcp_x, tcp_y, tcp_z``.
COMPLETE_LAYOUT = ParameterLayout(
    names=tuple(
        [n.format(ij=ij) for ij in ROD_NAMES for n, _ in _ROD]
        + [n.format(i=i) for i in range(1, N_CHAINS + 1) for n, _ in _ACTUATOR]
        + [n.format(k=k) for k in "AB" for n, _ in _JOINT]
        + ["m", "tcp_x", "tcp_y", "tcp_z"]
    ),
    units=tuple(
        [u for _ in ROD_NAMES for _, u in _ROD]
        + [u for _ in range(N_CHAINS) for _, u in _ACTUATOR]
        + [u for _ in "AB" for _, u in _JOINT]
        + ["mm"] * 4
    ),
)
ROD_OFFSET = 0
ACTUATOR_OFFSET = 7 * N_RODS  # 56
JOINT_OFFSET = ACTUATOR_OFFSET + 3 * N_CHAINS  # 68
BAR_INDEX = JOINT_OFFSET + 10  # 78
TOOL_OFFSET = BAR_INDEX + 1  # 79

_CHAIN = (("P{i}_x", "mm"), ("P{i}_y", "mm"), ("P{i}_z", "mm"), ("axis{i}_u", "rad"), ("axis{i}_z", "rad"),
          ("q0_{i}", "rad"), ("LA_{i}", "mm"), ("LB_{i}", "mm"), ("b{i}_x", "mm"), ("b{i}_y", "mm"),
          ("b{i}_z", "mm"))  # fmt: skip
#: The simplified model's 48 errors: per chain its actuator centre, the axis's two small rotations (about
#: ``u_i`` and ``z``), the joint offset, the arm and the virtual rod, the body point (body frame); then the
#: bar length ``m`` and the tool.
SIMPLIFIED_LAYOUT = ParameterLayout(
    names=tuple(
        [n.format(i=i) for i in range(1, N_CHAINS + 1) for n, _ in _CHAIN] + ["m", "tcp_x", "tcp_y", "tcp_z"]
    ),
    units=tuple([u for _ in range(N_CHAINS) for _, u in _CHAIN] + ["mm"] * 4),
)

#: Newton of the complete forward and inverse models: rods to this (mm), joints' centres to this (mm), at
#: most this many steps.
NEWTON_TOL_MM = 1e-10
NEWTON_MAX_ITER = 30
#: A pose whose scaled closure Jacobian's smallest singular value is below this is singular.
SINGULAR_SIGMA = 1e-9


@dataclass(frozen=True)
class H4Geometry:
    """The H4's nominal geometry (mm): the robot file's ``[geometry]`` without ``tcp``."""

    base_radius: float
    arm_length: float
    rod_length: float
    rod_spacing: float
    plate_offset: float
    bar_length: float

    def __post_init__(self) -> None:
        for name in ("base_radius", "arm_length", "rod_length", "rod_spacing", "plate_offset", "bar_length"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v) or v <= 0:
                raise PkmcalError(f"geometry.{name} must be a length > 0 (mm), got {v!r}")
            object.__setattr__(self, name, float(v))
        if self.rod_length <= self.arm_length / 4:
            raise PkmcalError(
                f"geometry.rod_length ({self.rod_length:g} mm) is too short for the arms "
                f"({self.arm_length:g} mm)"
            )


def chain_frames() -> tuple[FloatArray, FloatArray]:
    """``u_i`` and ``t_i`` (4, 3): each chain's outward direction and its actuator's axis."""
    psi = np.radians(AZIMUTHS_DEG)
    u = np.stack([np.cos(psi), np.sin(psi), np.zeros(4)], axis=1)
    t = np.stack([-np.sin(psi), np.cos(psi), np.zeros(4)], axis=1)
    return u, t


@dataclass(frozen=True)
class Chains:
    """The complete model's geometry with errors applied (what the kinematics use)."""

    P: FloatArray  # (4, 3) actuator centres
    F: FloatArray  # (4, 3, 3) arm frames at q = 0 with the actuator's rotation: Rot(beta_i) [-t_i, u_i, z]
    Jl_beta: FloatArray  # (4, 3, 3) left Jacobians of the actuators' rotations
    a: FloatArray  # (4, 2, 3) rod ends on the arms, arm frame
    b: FloatArray  # (4, 2, 3) rod ends on the bodies, body frame
    rod: FloatArray  # (4, 2) rod lengths
    j: FloatArray  # (2, 3) joint centres on the bodies, body frame
    n: FloatArray  # (2, 3) joint axes on the bodies, body frame
    Jl_n: FloatArray  # (2, 3, 3) left Jacobians of the axes' tilts
    half_bar: float  # half the bar (mm)
    tool: FloatArray  # (3,) the tool, bar frame


def chains(g: H4Geometry, tool: ArrayLike, dk: ArrayLike | None = None) -> Chains:
    """The chains of ``g`` with the tool ``tool`` (bar frame, mm) and the complete errors ``dk`` (82,)."""
    u, t = chain_frames()
    z = np.array([0.0, 0.0, 1.0])
    F0 = np.stack([np.stack([-t[i], u[i], z], axis=1) for i in range(N_CHAINS)])
    d = g.rod_spacing / 2.0
    a = np.zeros((N_CHAINS, 2, 3))
    b = np.zeros((N_CHAINS, 2, 3))
    for i in range(N_CHAINS):
        for jj, s in enumerate(SIGNS):
            a[i, jj] = (-s * d, g.arm_length, 0.0)
            b[i, jj] = g.plate_offset * u[i] + s * d * t[i]
    rod = np.full((N_CHAINS, 2), g.rod_length)
    P = g.base_radius * u
    jc: FloatArray = np.zeros((2, 3))
    tilt = np.zeros((2, 3))
    half = g.bar_length / 2.0
    tl = np.asarray(tool, dtype=float).reshape(3).copy()
    beta: FloatArray = np.zeros((N_CHAINS, 3))
    if dk is not None:
        e = COMPLETE_LAYOUT.check_vector(dk, "dk")
        r = e[:ACTUATOR_OFFSET].reshape(N_CHAINS, 2, 7)
        b = b + r[..., 0:3]
        a = a + r[..., 3:6]
        rod = rod + r[..., 6]
        beta = e[ACTUATOR_OFFSET:JOINT_OFFSET].reshape(N_CHAINS, 3)
        jt = e[JOINT_OFFSET:BAR_INDEX].reshape(2, 5)
        tilt[:, :2] = jt[:, 0:2]
        jc = jt[:, 2:5].copy()
        half = half + e[BAR_INDEX] / 2.0
        tl = tl + e[TOOL_OFFSET:]
    F = rotation_matrix(beta) @ F0
    n = np.einsum("kij,j->ki", rotation_matrix(tilt), z)
    return Chains(P=P, F=F, Jl_beta=left_jacobian(beta), a=a, b=b, rod=rod, j=jc, n=n,
                  Jl_n=left_jacobian(tilt), half_bar=float(half), tool=tl)  # fmt: skip


def _arm_turn(q: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``Q(q)`` and ``dQ/dq`` (N, 4, 3, 3): the turn about the arm frame's ``x``."""
    c, s = np.cos(q), np.sin(q)
    Q = np.zeros((*q.shape, 3, 3))
    dQ = np.zeros((*q.shape, 3, 3))
    Q[..., 0, 0] = 1.0
    Q[..., 1, 1], Q[..., 1, 2], Q[..., 2, 1], Q[..., 2, 2] = c, -s, s, c
    dQ[..., 1, 1], dQ[..., 1, 2], dQ[..., 2, 1], dQ[..., 2, 2] = -s, -c, c, -s
    return Q, dQ


def arm_ends(ch: Chains, q: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The rods' arm ends ``A`` (N, 4, 2, 3), their derivative in the chain's joint (N, 4, 2, 3), and the
    arm-frame-to-base rotations ``F_i Q(q_i)`` (N, 4, 3, 3), at joints ``q`` (N, 4) (rad)."""
    Q, dQ = _arm_turn(q)
    M = np.einsum("kij,nkjl->nkil", ch.F, Q)
    dM = np.einsum("kij,nkjl->nkil", ch.F, dQ)
    A = ch.P[None, :, None, :] + np.einsum("nkij,kmj->nkmi", M, ch.a)
    dA = np.einsum("nkij,kmj->nkmi", dM, ch.a)
    return A, dA, M


@dataclass(frozen=True)
class State:
    """The plate's three bodies at N poses: positions ``p`` (N, 3, 3) and rotations ``R`` (N, 3, 3, 3),
    in the order A, B, bar (A's and B's origins at their joint centres, the bar's at its centre)."""

    p: FloatArray
    R: FloatArray

    def moved(self, step: FloatArray) -> State:
        """The state after a Newton step ``[dp_A, dphi_A, dp_B, dphi_B, dc, dphi_bar]`` (N, 18) (left
        rotations)."""
        s = step.reshape(-1, 3, 2, 3)
        return State(p=self.p + s[:, :, 0], R=rotation_matrix(s[:, :, 1]) @ self.R)

    def tcp(self, ch: Chains) -> FloatArray:
        """The TCP (N, 3) (mm)."""
        out: FloatArray = self.p[:, 2] + self.R[:, 2] @ ch.tool
        return out

    def theta(self) -> FloatArray:
        """The bar's azimuth ``theta`` (N,) (rad)."""
        y = self.R[:, 2, :, 1]
        out: FloatArray = np.arctan2(-y[:, 0], y[:, 1])
        return out


def home_state(n: int, centre: ArrayLike, theta: ArrayLike, ch: Chains) -> State:
    """Bodies parallel to the base, the bar level at azimuth ``theta`` (N,) with its centre at ``centre``
    (N, 3): the simplified model's state (with the joint centres of ``ch``)."""
    th = np.broadcast_to(np.asarray(theta, dtype=float), (n,))
    c = np.broadcast_to(np.asarray(centre, dtype=float), (n, 3))
    Rz = rotation_matrix(np.stack([np.zeros(n), np.zeros(n), th], axis=1))
    p = np.zeros((n, 3, 3))
    for k in range(2):
        p[:, k] = c + BAR_SIDE[k] * ch.half_bar * Rz[:, :, 1] - ch.j[k]
    p[:, 2] = c
    R = np.broadcast_to(np.eye(3), (n, 3, 3, 3)).copy()
    R[:, 2] = Rz
    return State(p=p, R=R)


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """``a x b`` over the last axis (broadcast), without :func:`numpy.cross`'s axis handling."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


#: The body of each rod (8,) and its chain.
_ROD_BODY = np.repeat(np.array(BODY_OF_CHAIN), 2)
_ROD_CHAIN = np.repeat(np.arange(N_CHAINS), 2)


def _rod_vectors(ch: Chains, q: FloatArray, s: State) -> tuple[FloatArray, ...]:
    """Per rod (N, 8, 3): the arm end ``A``, its derivative in its joint, the arm's rotation (N, 8, 3, 3),
    the body end's lever ``R b`` and ``e = B - A``."""
    A, dA, M = arm_ends(ch, q)
    n = q.shape[0]
    A8, dA8 = A.reshape(n, N_RODS, 3), dA.reshape(n, N_RODS, 3)
    M8 = np.repeat(M, 2, axis=1)
    R8 = s.R[:, _ROD_BODY]
    Rb = np.einsum("nrij,rj->nri", R8, ch.b.reshape(N_RODS, 3))
    e = s.p[:, _ROD_BODY] + Rb - A8
    return A8, dA8, M8, R8, Rb, e


def closures(ch: Chains, q: FloatArray, s: State) -> FloatArray:
    """The 18 closures (N, 18): 8 rods ``(|B - A|^2 - l^2) / 2`` (mm^2), then per joint A, B its centres'
    gap (3, mm) and its axis's components along the bar's ``x`` and ``y`` (2)."""
    _, _, _, _, _, e = _rod_vectors(ch, q, s)
    out = np.zeros((q.shape[0], N_UNKNOWNS))
    out[:, :N_RODS] = 0.5 * (np.einsum("nri,nri->nr", e, e) - ch.rod.reshape(N_RODS) ** 2)
    for k in range(2):
        r0 = N_RODS + 5 * k
        hbar = np.array([0.0, BAR_SIDE[k] * ch.half_bar, 0.0])
        out[:, r0 : r0 + 3] = s.p[:, k] + s.R[:, k] @ ch.j[k] - s.p[:, 2] - s.R[:, 2] @ hbar
        nw = s.R[:, k] @ ch.n[k]
        out[:, r0 + 3] = np.einsum("ni,ni->n", nw, s.R[:, 2, :, 0])
        out[:, r0 + 4] = np.einsum("ni,ni->n", nw, s.R[:, 2, :, 1])
    return out


def jacobians(
    ch: Chains, q: FloatArray, s: State, *, errors: bool = True
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The closures' derivatives at ``(q, s)``: in the unknowns ``J_X`` (N, 18, 18), in the joints
    ``J_q`` (N, 18, 4) and in the complete errors ``J_k`` (N, 18, 82) (``errors=False``: left at zero, for
    the solvers that need the first two only).

    Unknowns ``[dp_A, dphi_A, dp_B, dphi_B, dc, dphi_bar]`` (left rotations, base frame). Rod ``(i, j)``
    with ``e = B - A``: ``e`` on its body's ``dp``, ``(R b) x e`` on its ``dphi``, ``-e . dA/dq_i``; in the
    errors ``e^T R`` (plate end), ``-e^T F Q`` (arm end), ``-l`` (length), ``-((A - P) x e)^T J_l(beta)``
    (actuator). Joint ``k``'s centres ``g = p_k + R_k j_k - c - R_bar h_k`` (``h_k = (0, +-m/2, 0)``):
    ``I, -[R_k j_k]x, -I, [R_bar h_k]x``; errors ``R_k`` (centre), ``-+ R_bar (0, 1/2, 0)`` (bar).
    Its axis ``n_w = R_k n_k`` against the bar's ``x_b`` (and ``y_b``): ``n_w x x_b`` on ``dphi_k``,
    ``x_b x n_w`` on ``dphi_bar``; errors ``(n_k x R_k^T x_b)^T J_l(tilt)`` (the axis's two tilts).
    """
    nq = q.shape[0]
    A8, dA8, M8, R8, Rb, e = _rod_vectors(ch, q, s)
    JX = np.zeros((nq, N_UNKNOWNS, N_UNKNOWNS))
    Jq = np.zeros((nq, N_UNKNOWNS, N_CHAINS))
    Jk = np.zeros((nq, N_UNKNOWNS, COMPLETE_LAYOUT.size))
    rods = np.arange(N_RODS)
    cols = 6 * _ROD_BODY
    lever_b = _cross(Rb, e)
    for c in range(3):
        JX[:, rods, cols + c] = e[:, :, c]
        JX[:, rods, cols + 3 + c] = lever_b[:, :, c]
    Jq[:, rods, _ROD_CHAIN] = -np.einsum("nri,nri->nr", e, dA8)
    eye = np.eye(3)
    for k in range(2):
        r0 = N_RODS + 5 * k
        hbar = np.array([0.0, BAR_SIDE[k] * ch.half_bar, 0.0])
        JX[:, r0 : r0 + 3, 6 * k : 6 * k + 3] = eye
        JX[:, r0 : r0 + 3, 6 * k + 3 : 6 * k + 6] = -skew(s.R[:, k] @ ch.j[k])
        JX[:, r0 : r0 + 3, 12:15] = -eye
        JX[:, r0 : r0 + 3, 15:18] = skew(s.R[:, 2] @ hbar)
        nw = s.R[:, k] @ ch.n[k]
        for a_row, col in ((3, 0), (4, 1)):
            xb = s.R[:, 2, :, col]
            JX[:, r0 + a_row, 6 * k + 3 : 6 * k + 6] = _cross(nw, xb)
            JX[:, r0 + a_row, 15:18] = _cross(xb, nw)
    if not errors:
        return JX, Jq, Jk
    c0 = 7 * rods
    eR = np.einsum("nri,nrij->nrj", e, R8)
    eM = np.einsum("nri,nrij->nrj", e, M8)
    lever = _cross(A8 - ch.P[_ROD_CHAIN], e)
    Jl8 = ch.Jl_beta[_ROD_CHAIN]
    act = -np.einsum("nri,rij->nrj", lever, Jl8)
    c1 = ACTUATOR_OFFSET + 3 * _ROD_CHAIN
    for c in range(3):
        Jk[:, rods, c0 + c] = eR[:, :, c]
        Jk[:, rods, c0 + 3 + c] = -eM[:, :, c]
        Jk[:, rods, c1 + c] = act[:, :, c]
    Jk[:, rods, c0 + 6] = -ch.rod.reshape(N_RODS)
    for k in range(2):
        r0 = N_RODS + 5 * k
        c0k = JOINT_OFFSET + 5 * k
        Jk[:, r0 : r0 + 3, c0k + 2 : c0k + 5] = s.R[:, k]
        Jk[:, r0 : r0 + 3, BAR_INDEX] = -BAR_SIDE[k] * 0.5 * s.R[:, 2, :, 1]
        for a_row, col in ((3, 0), (4, 1)):
            xb = s.R[:, 2, :, col]
            w = np.einsum("nji,nj->ni", s.R[:, k], xb)  # R_k^T x_b
            Jk[:, r0 + a_row, c0k : c0k + 2] = (_cross(ch.n[k], w) @ ch.Jl_n[k])[:, :2]
    return JX, Jq, Jk


def scaled_sigma_min(JX: FloatArray, length: float) -> FloatArray:
    """The smallest singular value (N,) of ``J_X`` with the rotation columns divided by ``length`` (mm, the
    plate's size: a rotation then moves the plate's points by as much as a translation) and unit rows: a
    unit-free measure of how far a pose is from a singular one (the closures then do not determine the
    plate)."""
    J = JX.copy()
    for k in range(3):
        J[..., 6 * k + 3 : 6 * k + 6] /= length
    J = J / np.linalg.norm(J, axis=-1, keepdims=True)
    out: FloatArray = np.linalg.svd(J, compute_uv=False)[:, -1]
    return out


def _converged(ch: Chains, f: FloatArray) -> NDArray[np.bool_]:
    rods = np.abs(f[:, :N_RODS]) <= NEWTON_TOL_MM * ch.rod.reshape(-1)
    rest = np.abs(f[:, N_RODS:]) <= NEWTON_TOL_MM
    ok: NDArray[np.bool_] = np.logical_and(rods.all(axis=1), rest.all(axis=1))
    return ok


def _check_singular(JX: FloatArray, length: float, what: str) -> None:
    sig = scaled_sigma_min(JX, length)
    if np.any(~(sig >= SINGULAR_SIGMA)):
        k = int(np.argmin(np.where(np.isfinite(sig), sig, -1.0)))
        raise pose_error(
            f"the H4's plate is at a singular pose at {{pose}} ({what}: the closures do not determine it, "
            f"scaled smallest singular value {sig[k]:.3g})",
            k,
            JX.shape[0],
        )


def forward(ch: Chains, q: FloatArray, start: State, length: float) -> State:
    """Newton on the 18 closures at joints ``q`` (N, 4) from ``start``; raises naming the pose for one that
    is singular (:data:`SINGULAR_SIGMA`, :func:`scaled_sigma_min` with ``length``, the plate's size in mm)
    or does not converge."""
    n = q.shape[0]
    s = start
    polished = False
    for _ in range(NEWTON_MAX_ITER + 2):
        f = closures(ch, q, s)
        JX, _, _ = jacobians(ch, q, s, errors=False)
        if np.all(_converged(ch, f)):
            _check_singular(JX, length, "forward model")
            if polished:
                return s
            # One step more once every pose has converged: to rounding, so that a pose's solution does
            # not depend on the batch it is solved in (the batch steps until its slowest pose converges).
            polished = True
        try:
            step = np.linalg.solve(JX, -f[..., None])[..., 0]
        except np.linalg.LinAlgError:
            _check_singular(JX, length, "forward model")
            raise
        if not np.all(np.isfinite(step)):
            _check_singular(JX, length, "forward model")
        s = s.moved(step)
    bad = ~_converged(ch, closures(ch, q, s))
    k = int(np.argmax(bad))
    raise pose_error(
        f"the H4's forward model did not converge at {{pose}} in {NEWTON_MAX_ITER} Newton steps", k, n
    )


def pose_sensitivity(ch: Chains, q: FloatArray, s: State, length: float) -> FloatArray:
    """``dX / dk`` (N, 6, 82) at a solved pose: the TCP and the bar's left rotation, ``-J_X^-1 J_k`` and the
    tool's own column (the TCP moves by ``dc - [R_bar t]x dphi_bar + R_bar dt``)."""
    JX, _, Jk = jacobians(ch, q, s)
    _check_singular(JX, length, "sensitivity")
    dX = -np.linalg.solve(JX, Jk)
    rt = s.R[:, 2] @ ch.tool
    out = np.zeros((q.shape[0], 6, COMPLETE_LAYOUT.size))
    out[:, :3] = dX[:, 12:15] - skew(rt) @ dX[:, 15:18]
    out[:, 3:] = dX[:, 15:18]
    out[:, :3, TOOL_OFFSET:] += s.R[:, 2]
    return out


def theta_gradient(R_bar: FloatArray) -> FloatArray:
    """``d theta / d phi_bar`` (N, 3) for a left rotation of the bar: ``(-y_x y_z, -y_y y_z, y_x^2 +
    y_y^2) / (y_x^2 + y_y^2)`` with ``y`` the bar's ``y`` axis."""
    y = R_bar[:, :, 1]
    rho2 = y[:, 0] ** 2 + y[:, 1] ** 2
    out: FloatArray = np.stack([-y[:, 0] * y[:, 2], -y[:, 1] * y[:, 2], rho2], axis=1) / rho2[:, None]
    return out


def inverse(
    ch: Chains, x: FloatArray, q0: FloatArray, start: State, length: float
) -> tuple[FloatArray, State]:
    """Joints (N, 4) that put the TCP at ``x[:, :3]`` with the bar's azimuth ``x[:, 3]`` (rad): Newton on
    the 18 closures and the 4 targets in the joints and the 18 unknowns, from ``q0`` and ``start``.

    Raises naming the target for one that is singular or does not converge (out of reach).
    """
    n = x.shape[0]
    q, s = q0.copy(), start
    for it in range(NEWTON_MAX_ITER + 1):
        f = closures(ch, q, s)
        g = np.concatenate(
            [s.tcp(ch) - x[:, :3], np.angle(np.exp(1j * (s.theta() - x[:, 3])))[:, None]], axis=1
        )
        done = (
            _converged(ch, f) & (np.abs(g[:, :3]) <= NEWTON_TOL_MM).all(axis=1) & (np.abs(g[:, 3]) <= 1e-13)
        )
        if np.all(done):
            return q, s
        if it == NEWTON_MAX_ITER:
            break
        JX, Jq, _ = jacobians(ch, q, s, errors=False)
        J = np.zeros((n, 22, 22))
        J[:, :18, :18] = JX
        J[:, :18, 18:] = Jq
        rt = s.R[:, 2] @ ch.tool
        J[:, 18:21, 12:15] = np.eye(3)
        J[:, 18:21, 15:18] = -skew(rt)
        J[:, 21, 15:18] = theta_gradient(s.R[:, 2])
        try:
            step = np.linalg.solve(J, -np.concatenate([f, g], axis=1)[..., None])[..., 0]
        except np.linalg.LinAlgError:
            k = int(np.argmin(np.abs(np.linalg.det(J))))
            raise pose_error("the H4 is at a singular pose at {pose} (inverse)", k, n, "target") from None
        s = s.moved(step[:, :18])
        q = q + step[:, 18:]
    raise pose_error(
        f"the H4's inverse did not converge at {{pose}} in {NEWTON_MAX_ITER} Newton steps (out of reach?)",
        int(np.argmax(~done)),
        n,
        "target",
    )


# ------------------------------------------------------------------------------- the simplified model
@dataclass(frozen=True)
class SimpleChains:
    """The simplified model's geometry with its errors applied."""

    P: FloatArray  # (4, 3) actuator centres
    w: FloatArray  # (4, 3) arm at q = 0 (outward)
    v: FloatArray  # (4, 3) arm at q = pi / 2 (up, turned with the axis)
    q0: FloatArray  # (4,) joint offsets
    arm: FloatArray  # (4,)
    rod: FloatArray  # (4,) virtual rods
    b: FloatArray  # (4, 3) body points, body frame (the joint centre at the origin)
    half_bar: float
    tool: FloatArray  # (3,)
    turn_u: FloatArray  # (4, 3) the axis about which axis{i}_u turns the actuator, at these errors
    turn_z: FloatArray  # (4, 3) the same for axis{i}_z


def simple_chains(g: H4Geometry, tool: ArrayLike, dk: ArrayLike | None = None) -> SimpleChains:
    """The simplified model's chains with errors ``dk`` (48,) (``None``: nominal)."""
    u, _ = chain_frames()
    z = np.array([0.0, 0.0, 1.0])
    P = g.base_radius * u
    w, v = u.copy(), np.broadcast_to(z, (4, 3)).copy()
    q0: FloatArray = np.zeros(4)
    arm = np.full(4, g.arm_length)
    rod = np.full(4, g.rod_length)
    b = g.plate_offset * u
    half = g.bar_length / 2.0
    tl = np.asarray(tool, dtype=float).reshape(3).copy()
    turn_u, turn_z = u.copy(), v.copy()
    if dk is not None:
        e = SIMPLIFIED_LAYOUT.check_vector(dk, "dk")
        c = e[:44].reshape(4, 11)
        P = P + c[:, 0:3]
        alpha = c[:, 3:4] * u + c[:, 4:5] * z
        rot = rotation_matrix(alpha)
        # d Rot(alpha) / d alpha_k = [J_l(alpha) e_k]x Rot(alpha): the derivatives turn about J_l e_k
        Jl = left_jacobian(alpha)
        turn_u = np.einsum("kij,kj->ki", Jl, u)
        turn_z = np.einsum("kij,j->ki", Jl, z)
        w = np.einsum("kij,kj->ki", rot, w)
        v = np.einsum("kij,kj->ki", rot, v)
        q0 = c[:, 5]
        arm = arm + c[:, 6]
        rod = rod + c[:, 7]
        b = b + c[:, 8:11]
        half = half + e[44] / 2.0
        tl = tl + e[45:48]
    return SimpleChains(P=P, w=w, v=v, q0=q0, arm=arm, rod=rod, b=b, half_bar=float(half), tool=tl,
                        turn_u=turn_u, turn_z=turn_z)  # fmt: skip


def simple_elbows(sc: SimpleChains, q: FloatArray) -> FloatArray:
    """Elbows (N, 4, 3) at joints ``q`` (N, 4)."""
    th = q + sc.q0
    out: FloatArray = sc.P + sc.arm[:, None] * (np.cos(th)[..., None] * sc.w + np.sin(th)[..., None] * sc.v)
    return out


def _circle(
    c1: FloatArray, r1: float, c2: FloatArray, r2: float
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, NDArray[np.bool_]]:
    """The circle where two spheres meet: centre (N, 3), radius (N,), an orthonormal basis ``(e1, e2)`` of
    its plane with ``e1`` horizontal (N, 3), and where it exists (N,)."""
    d12 = c2 - c1
    dist = np.linalg.norm(d12, axis=-1)
    nrm = d12 / dist[:, None]
    x = (dist**2 + r1**2 - r2**2) / (2.0 * dist)
    rr = r1**2 - x**2
    ok = rr > 0.0
    centre = c1 + x[:, None] * nrm
    e1 = np.cross(nrm, np.array([0.0, 0.0, 1.0]))
    e1 = e1 / np.linalg.norm(e1, axis=-1, keepdims=True)
    e2 = np.cross(nrm, e1)
    e2 = np.where((e2[:, 2] > 0)[:, None], -e2, e2)  # e2 points down: angle 0 .. pi below the centre's level
    return centre, np.sqrt(np.where(ok, rr, 0.0)), e1, e2, ok


#: ``(cos, sin, 1)`` of an angle times ``1 + s^2`` with ``s = tan(angle / 2)``: ``(1 - s^2, 2 s, 1 + s^2)``,
#: row by row the coefficients of ``s^0, s^1, s^2``.
_HALF_ANGLE = np.array([[1.0, 0.0, -1.0], [0.0, 2.0, 0.0], [1.0, 0.0, 1.0]])


def _biquadratic(K: FloatArray) -> FloatArray:
    """The bilinear form ``x^T K y`` (``x, y = (cos, sin, 1)`` of the two circles' angles) times ``(1 + s^2)
    (1 + t^2)``: coefficients (N, 3, 3), ``[a, b]`` that of ``s^a t^b``."""
    out: FloatArray = np.einsum("nij,ia,jb->nab", K, _HALF_ANGLE, _HALF_ANGLE)
    return out


def forward_simplified(
    sc: SimpleChains, q: FloatArray, reference_theta: float = 0.0
) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """The simplified forward model in closed form: the bar's centre (N, 3) and azimuth ``theta`` (N,), and
    where the mechanism assembles (N,).

    Body ``A`` (its joint centre) lies on the circle of the spheres about ``E_1 - b_1``, ``E_2 - b_2`` (radii
    the virtual rods), ``p_A = c_A + r_A (cos phi e1_A + sin phi e2_A)``; body ``B`` on its circle, angle
    ``psi``. The bar is level (``p_A_z = p_B_z``) and of length ``m`` (``|p_A - p_B| = m``): both are
    bilinear in ``(cos phi, sin phi, 1)`` and ``(cos psi, sin psi, 1)``, biquadratic in the half-angles ``s
    = tan(phi / 2)``, ``t = tan(psi / 2)`` once multiplied by ``(1 + s^2)(1 + t^2)``; the resultant of the
    two quadratics in ``t`` is a polynomial of degree 8 in ``s``. Its real roots (companion matrix
    eigenvalues, batched), each polished by Newton on the two equations, give up to 8 assemblies; the one
    kept has both bodies below their elbows' circles' centres (the working mode: ``sin phi, sin psi > 0``)
    and the bar's azimuth nearest ``reference_theta`` (rad).
    """
    n = q.shape[0]
    E = simple_elbows(sc, q)
    C = E - sc.b  # sphere centres for the joint centres
    cA, rA, a1, a2, okA = _circle(C[:, 0], sc.rod[0], C[:, 1], sc.rod[1])
    cB, rB, b1, b2, okB = _circle(C[:, 2], sc.rod[2], C[:, 3], sc.rod[3])
    m = 2.0 * sc.half_bar
    # Level: (cA - cB)_z + rA (cos phi a1_z + sin phi a2_z) - rB (cos psi b1_z + sin psi b2_z) = 0
    # as sum_ij K[i, j] x_i y_j with x = (cos phi, sin phi, 1), y = (cos psi, sin psi, 1)
    K1 = np.zeros((n, 3, 3))
    K1[:, 0, 2] = rA * a1[:, 2]
    K1[:, 1, 2] = rA * a2[:, 2]
    K1[:, 2, 0] = -rB * b1[:, 2]
    K1[:, 2, 1] = -rB * b2[:, 2]
    K1[:, 2, 2] = cA[:, 2] - cB[:, 2]
    # Length: |D + rA x_A - rB y_B|^2 - m^2 with D = cA - cB
    D = cA - cB
    UA = np.stack([rA[:, None] * a1, rA[:, None] * a2], axis=1)  # (N, 2, 3)
    UB = np.stack([rB[:, None] * b1, rB[:, None] * b2], axis=1)
    K2 = np.zeros((n, 3, 3))
    K2[:, :2, :2] = -2.0 * np.einsum("nai,nbi->nab", UA, UB)
    K2[:, :2, 2] = 2.0 * np.einsum("nai,ni->na", UA, D)
    K2[:, 2, :2] = -2.0 * np.einsum("nbi,ni->nb", UB, D)
    # |x_A|^2 = 1 and |y_B|^2 = 1 on the circles: rA^2 + rB^2 go to the constant term
    K2[:, 2, 2] = np.einsum("ni,ni->n", D, D) + rA**2 + rB**2 - m**2
    P1 = _biquadratic(K1)
    P2 = _biquadratic(K2)
    # each P[:, a, b]: coefficient of s^a t^b. As quadratics in t: alpha = P[:, :, 2], beta = P[:, :, 1],
    # gamma = P[:, :, 0], each a polynomial in s (ascending powers, degree 2).
    al1, be1, ga1 = P1[:, :, 2], P1[:, :, 1], P1[:, :, 0]
    al2, be2, ga2 = P2[:, :, 2], P2[:, :, 1], P2[:, :, 0]

    def mul(x: FloatArray, y: FloatArray) -> FloatArray:
        out = np.zeros((n, x.shape[1] + y.shape[1] - 1))
        for i in range(x.shape[1]):
            out[:, i : i + y.shape[1]] += x[:, i : i + 1] * y
        return out

    u1 = mul(al1, ga2) - mul(al2, ga1)  # degree 4
    u2 = mul(al1, be2) - mul(al2, be1)
    u3 = mul(be1, ga2) - mul(be2, ga1)
    res = mul(u1, u1) - mul(u2, u3)  # degree 8, ascending
    ok = okA & okB
    lead = res[:, ::-1]  # descending powers
    # Companion matrices (batched) of the monic polynomials of degree 8
    top = lead[:, 0]
    good = ok & (np.abs(top) > 1e-300)
    comp = np.zeros((n, 8, 8))
    comp[:, 0, :] = -lead[:, 1:] / np.where(good, top, 1.0)[:, None]
    comp[:, 1:, :-1] = np.eye(7)
    roots = np.linalg.eigvals(comp)  # (N, 8)
    real = good[:, None] & (np.abs(roots.imag) <= 1e-6 * (1.0 + np.abs(roots.real)))
    sr = roots.real
    # t from the common root: t = (gamma2 alpha1 - gamma1 alpha2) / (beta1 alpha2 - beta2 alpha1)
    pw = np.stack([np.ones_like(sr), sr, sr**2], axis=-1)  # (N, 8, 3)
    A1, B1, G1 = (np.einsum("na,nra->nr", x, pw) for x in (al1, be1, ga1))
    A2, B2, G2 = (np.einsum("na,nra->nr", x, pw) for x in (al2, be2, ga2))
    den = B1 * A2 - B2 * A1
    t_ = (G2 * A1 - G1 * A2) / np.where(np.abs(den) > 0, den, 1.0)
    phi, psi, conv = _polish(K1, K2, 2.0 * np.arctan(sr), 2.0 * np.arctan(t_))
    cph, sph, cps, sps = np.cos(phi), np.sin(phi), np.cos(psi), np.sin(psi)
    pA = cA[:, None] + rA[:, None, None] * (cph[..., None] * a1[:, None] + sph[..., None] * a2[:, None])
    pB = cB[:, None] + rB[:, None, None] * (cps[..., None] * b1[:, None] + sps[..., None] * b2[:, None])
    bar = pA - pB
    th = np.arctan2(-bar[..., 0], bar[..., 1])
    score = np.abs(np.angle(np.exp(1j * (th - reference_theta))))
    score = np.where(real & conv & (sph > 0) & (sps > 0), score, np.inf)
    pick = np.argmin(score, axis=1)
    rows = np.arange(n)
    ok = ok & np.isfinite(score[rows, pick])
    centre: FloatArray = 0.5 * (pA[rows, pick] + pB[rows, pick])
    theta: FloatArray = th[rows, pick]
    return centre, theta, ok


def _polish(
    K1: FloatArray, K2: FloatArray, phi: FloatArray, psi: FloatArray
) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """Newton on the two bilinear equations in ``(phi, psi)`` (N, R); where it converged (to 1e-10 of the
    equations' scale)."""

    def ev(K: FloatArray, ph: FloatArray, ps: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        x = np.stack([np.cos(ph), np.sin(ph), np.ones_like(ph)], axis=-1)
        y = np.stack([np.cos(ps), np.sin(ps), np.ones_like(ps)], axis=-1)
        dx = np.stack([-np.sin(ph), np.cos(ph), np.zeros_like(ph)], axis=-1)
        dy = np.stack([-np.sin(ps), np.cos(ps), np.zeros_like(ps)], axis=-1)
        Ky = np.einsum("nij,nrj->nri", K, y)
        Kdy = np.einsum("nij,nrj->nri", K, dy)
        return (np.einsum("nri,nri->nr", x, Ky), np.einsum("nri,nri->nr", dx, Ky),
                np.einsum("nri,nri->nr", x, Kdy))  # fmt: skip

    scale1 = np.abs(K1).max(axis=(1, 2))[:, None]
    scale2 = np.abs(K2).max(axis=(1, 2))[:, None]
    for _ in range(5):
        f1, f1a, f1b = ev(K1, phi, psi)
        f2, f2a, f2b = ev(K2, phi, psi)
        det = f1a * f2b - f1b * f2a
        det = np.where(np.abs(det) > 0, det, np.inf)
        phi = phi - (f1 * f2b - f2 * f1b) / det
        psi = psi - (f2 * f1a - f1 * f2a) / det
    f1, _, _ = ev(K1, phi, psi)
    f2, _, _ = ev(K2, phi, psi)
    conv = (np.abs(f1) <= 1e-10 * scale1) & (np.abs(f2) <= 1e-10 * scale2)
    return phi, psi, conv


def simple_body_points(sc: SimpleChains, x: FloatArray) -> FloatArray:
    """Where each chain's virtual rod meets its body (N, 4, 3) for targets ``x`` (N, 4) (TCP mm, ``theta``
    rad): the bar level at ``theta``, its centre ``TCP - Rz(theta) t``."""
    n = x.shape[0]
    Rz = rotation_matrix(np.stack([np.zeros(n), np.zeros(n), x[:, 3]], axis=1))
    c = x[:, :3] - Rz @ sc.tool
    out = np.zeros((n, N_CHAINS, 3))
    for i in range(N_CHAINS):
        k = BODY_OF_CHAIN[i]
        out[:, i] = c + BAR_SIDE[k] * sc.half_bar * Rz[:, :, 1] + sc.b[i]
    return out


def inverse_simplified(sc: SimpleChains, x: FloatArray) -> tuple[FloatArray, NDArray[np.bool_]]:
    """The simplified inverse in closed form: joints (N, 4) (rad) for targets ``x`` (N, 4), and which chains
    reach (N, 4) (NaN joints where not). Per chain ``A cos phi + B sin phi = C`` with ``D = W - P``,
    ``A = D . w``, ``B = D . v``, ``C = (|D|^2 + a^2 - l^2) / (2 a)``; the elbow out, as for the rotary
    Delta: ``phi = atan2(B, A) + arccos(C / sqrt(A^2 + B^2))`` (the elbow on the upper, outer side of the line
    from the actuator to the rod's body end)."""
    W = simple_body_points(sc, x)
    D = W - sc.P
    A = np.einsum("nki,ki->nk", D, sc.w)
    B = np.einsum("nki,ki->nk", D, sc.v)
    C = (np.einsum("nki,nki->nk", D, D) + sc.arm**2 - sc.rod**2) / (2.0 * sc.arm)
    r = np.hypot(A, B)
    ratio = C / np.where(r > 0, r, np.inf)
    reach = np.abs(ratio) < 1.0 - 1e-12
    best = np.arctan2(B, A) + np.arccos(np.where(reach, ratio, 0.0))
    q: FloatArray = np.where(reach, np.angle(np.exp(1j * (best - sc.q0))), np.nan)
    return q, reach


def simple_closures(sc: SimpleChains, q: FloatArray, centre: FloatArray, theta: FloatArray) -> FloatArray:
    """The simplified model's 4 closures ``(|W_i - E_i|^2 - l_i^2) / 2`` (N, 4) (mm^2) at the bar's centre
    (N, 3) and azimuth (N,)."""
    x = np.concatenate([centre + turned_tool(sc, theta), theta[:, None]], axis=1)
    e = simple_body_points(sc, x) - simple_elbows(sc, q)
    out: FloatArray = 0.5 * (np.einsum("nki,nki->nk", e, e) - sc.rod**2)
    return out


def turned_tool(sc: SimpleChains, theta: FloatArray) -> FloatArray:
    """``Rz(theta) t`` (N, 3): the tool of a level bar turned by ``theta`` (N,)."""
    c, s = np.cos(theta), np.sin(theta)
    t = sc.tool
    return np.stack([c * t[0] - s * t[1], s * t[0] + c * t[1], np.full_like(theta, t[2])], axis=1)


def simple_sensitivity(
    sc: SimpleChains, q: FloatArray, centre: FloatArray, theta: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """The simplified model's ``dX / dk`` (N, 6, 48) at a solved pose (the TCP and the bar's turn about
    ``z``: rows 0-2 and 5; the bar stays level, rows 3, 4 are zero), and its closure Jacobian (N, 4, 4)
    in ``[dc, dtheta]``.

    With ``e_i = W_i - E_i``: ``J_X = [e_i^T, e_i . s_i h dy/dtheta]`` (``y = Rz(theta) e_y``, ``s_i`` the
    body's side, ``h`` half the bar); ``J_k``: ``-e_i`` (actuator centre), ``-(r_i x e_i)^T J_l`` (the
    axis's rotations about ``u_i``, ``z``; ``r_i = E_i - P_i``), ``-e_i . dE_i/dphi`` (joint offset),
    ``-e_i . (cos w + sin v)`` (arm), ``-l_i`` (rod), ``e_i`` (body point), ``e_i . s_i y / 2`` (bar).
    """
    n = q.shape[0]
    x = np.concatenate([centre + turned_tool(sc, theta), theta[:, None]], axis=1)
    W = simple_body_points(sc, x)
    E = simple_elbows(sc, q)
    e = W - E
    c, s = np.cos(theta), np.sin(theta)
    y = np.stack([-s, c, np.zeros(n)], axis=1)
    dy = np.stack([-c, -s, np.zeros(n)], axis=1)
    JX = np.zeros((n, 4, 4))
    Jk = np.zeros((n, 4, SIMPLIFIED_LAYOUT.size))
    th = q + sc.q0
    for i in range(N_CHAINS):
        side = BAR_SIDE[BODY_OF_CHAIN[i]]
        ei = e[:, i]
        JX[:, i, :3] = ei
        JX[:, i, 3] = side * sc.half_bar * np.einsum("ni,ni->n", ei, dy)
        c0 = 11 * i
        Jk[:, i, c0 : c0 + 3] = -ei
        # the axis's small rotation alpha_u u + alpha_z z turns w and v about P: dE = (J_l dalpha) x r
        lever = np.cross(E[:, i] - sc.P[i], ei)
        Jk[:, i, c0 + 3] = -lever @ sc.turn_u[i]
        Jk[:, i, c0 + 4] = -lever @ sc.turn_z[i]
        dE = sc.arm[i] * (-np.sin(th[:, i])[:, None] * sc.w[i] + np.cos(th[:, i])[:, None] * sc.v[i])
        Jk[:, i, c0 + 5] = -np.einsum("ni,ni->n", ei, dE)
        Jk[:, i, c0 + 6] = -np.einsum(
            "ni,ni->n", ei, np.cos(th[:, i])[:, None] * sc.w[i] + np.sin(th[:, i])[:, None] * sc.v[i]
        )
        Jk[:, i, c0 + 7] = -sc.rod[i]
        Jk[:, i, c0 + 8 : c0 + 11] = ei
        Jk[:, i, 44] = side * 0.5 * np.einsum("ni,ni->n", ei, y)
    dX = -np.linalg.solve(JX, Jk)
    dtool = np.stack([-s * sc.tool[0] - c * sc.tool[1], c * sc.tool[0] - s * sc.tool[1], np.zeros(n)], axis=1)
    out = np.zeros((n, 6, SIMPLIFIED_LAYOUT.size))
    out[:, :3] = dX[:, :3] + dtool[:, :, None] * dX[:, 3:4]
    out[:, 5] = dX[:, 3]
    Rz = np.zeros((n, 3, 3))
    Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = c, -s, s, c, 1.0
    out[:, :3, 45:48] += Rz
    return out, JX
