"""Criteria of a measurement plan: the information a set of poses gives and the accuracy it predicts.

Written once against the contract :class:`pkmcal.robots.base.RobotModel`, for every kind and error model.

A *candidate pose* ``k`` (joints ``q_k``) measured with one of :data:`MEASURES` gives the weighted rows
``B_k = S_k / sigma`` (shape ``(r, n)``, ``r`` rows per pose: 6 for a full pose, 3 for a position, ``3 T``
for ``T`` plate targets, 1 for a height) of the model's sensitivity (eq. 21) at ``q_k``, divided by the
noise of each row. The identification sees the *identifiable base* of the errors (pivoted QR of the stacked
rows of the whole candidate pool, :func:`information_base`, as ``pkmcal identify`` finds it), and a set of
poses ``P`` its information matrix

.. math:: M = \\sum_{k \\in P} B_{k,b}^T B_{k,b}

over the base columns ``b``: ``M^{-1}`` is the covariance of the identified base errors. After
compensation, the TCP error at joints ``q`` with tool ``t`` is, to first order, ``G (dk - dk_hat)``
(``G = dC_t/dk``, the TCP sensitivity, eq. 30), so its expected squared norm is ``trace(G_b M^-1 G_b^T)``
(:func:`pkmcal.compensation.tcp_standard_deviation`). The **TCP criterion** is its mean over the working
region and the tools,

.. math:: \\phi(M) = \\frac{1}{R\\,T} \\sum_{r, t} \\operatorname{trace}(G_{rt,b} M^{-1} G_{rt,b}^T)
    = \\operatorname{trace}(A M^{-1}), \\quad A = \\frac{1}{R\\,T} \\sum_{r,t} G_{rt,b}^T G_{rt,b},

the predicted mean squared TCP error (mm^2); its square root is the predicted TCP RMS. The **D criterion**
is ``log det M`` (the volume of the confidence ellipsoid of the base errors).

Unseen errors. A tool whose TCP moves with directions the measurements cannot see (positions measured with
one tool say nothing of the plate's turn about it, which moves any other tool) keeps part of the errors
whatever the plan: ``G (E - I) dk`` with ``E`` the map from the true errors to what a noise-free
identification returns (the base values absorb the combinations, the others are 0). Its RMS for errors of
a stated size is reported beside the criterion (:attr:`PlanQuality.unseen_rms_mm`); no number of poses
reduces it.

Column scaling. The base columns are divided by their RMS per pose over the pool (:attr:`InformationBase.
scale`), so that ``M`` of a pose is of order 1 whatever the units: the TCP criterion and the efficiencies
do not depend on the scaling; ``log det M`` changes by a constant.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.linalg.lapack
from numpy.typing import ArrayLike

from pkmcal.errors import PkmcalError
from pkmcal.identification.linear import LINEAR_RANK_TOL, analyse_identifiability, triangular_factor
from pkmcal.params import FloatArray, ParameterLayout
from pkmcal.robots.base import POSITION_ROWS, Pose, RobotModel
from pkmcal.rotations import skew

#: What is measured at a pose: the full pose (TCP and plate orientation), the TCP position, named plate
#: targets, or a height (the TCP touched a surface).
MEASURES = ("full", "positions", "targets", "heights")
#: Relative ridge added to ``M`` while the plan is below full rank (times the mean diagonal of one pose's
#: scaled information, which the scaling makes 1 / r on average): small enough to leave the criterion of a
#: full-rank plan unchanged to about 1e-9 of its value, large enough to keep ``M + ridge I`` invertible.
DEFAULT_RIDGE = 1e-9
#: A plan is of full rank when the smallest singular value of its scaled base matrix (unit-norm columns)
#: is above this times the largest one (the identification's first-order rank tolerance).
RANK_TOL = LINEAR_RANK_TOL
#: Sizes of the errors for the unseen part of a tool's error (mm, deg, dimensionless): those of
#: ``pkmcal simulate`` by default.
DEFAULT_ERROR_SIZES = {"mm": 0.3, "deg": 0.03, "1": 1e-4}


@dataclass(frozen=True)
class Measured:
    """What a plan measures at each pose, and how well.

    Attributes
    ----------
    what : {"full", "positions", "targets", "heights"}
    sigma_mm : float
        Noise of a position coordinate, a target coordinate or a height (mm, standard deviation).
    sigma_rad : float
        Noise of an orientation component (rad).
    targets : tuple of str
        The plate targets (names in the robot's ``targets``) for ``what = "targets"``.
    surface_mm : float
        Height of the surface the TCP touches for ``what = "heights"`` (mm, base frame ``z``).
    """

    what: str
    sigma_mm: float
    sigma_rad: float
    targets: tuple[str, ...] = ()
    surface_mm: float = 0.0

    def __post_init__(self) -> None:
        if self.what not in MEASURES:
            raise PkmcalError(f"measure must be one of {', '.join(MEASURES)}, got {self.what!r}")
        for name, v in (("sigma_mm", self.sigma_mm), ("sigma_rad", self.sigma_rad)):
            if not (math.isfinite(v) and v > 0):
                raise PkmcalError(f"the noise {name} must be a finite number > 0, got {v}")
        if self.what == "targets" and not self.targets:
            raise PkmcalError("measuring plate targets needs at least one target name")


def check_measurable(model: RobotModel, measured: Measured) -> None:
    """Raise unless ``model`` predicts what ``measured`` measures (a full pose needs the plate's rotation)."""
    if measured.what == "full" and not model.predicts_orientation:
        raise PkmcalError(
            f"the {model.model} model of the {model.kind} kind does not predict the plate's orientation: "
            "plan positions, targets or heights"
        )
    for name in measured.targets:
        model.robot.target(name)


def surface_joints(model: RobotModel, q: ArrayLike, surface_mm: float) -> FloatArray:
    """Joints (N, n_q) of the nominal robot with its TCP on the surface ``z = surface_mm`` above the TCP
    of ``q`` (same ``x, y``): where heights can be measured.

    Raises
    ------
    PkmcalError
        If the surface is out of reach there.
    """
    qa = np.asarray(q, dtype=float)
    xy = model.forward_operational(qa)[:, :2]
    x = np.column_stack([xy, np.full(xy.shape[0], surface_mm)])
    try:
        return model.inverse_joints(x)
    except PkmcalError as exc:
        raise PkmcalError(
            f"the surface z = {surface_mm:g} mm is out of reach above the sampled poses ({exc}); "
            "give the height of a surface inside the workspace"
        ) from exc


def tool_sensitivity(
    model: RobotModel, q: ArrayLike, tools: ArrayLike, dk: ArrayLike | None = None
) -> FloatArray:
    """TCP sensitivity of each tool at joints ``q``: ``dC_t/dk`` with ``C_t = O_p + R t``.

    Parameters
    ----------
    model : RobotModel
        The model (with its robot's tool ``t0``).
    q : array_like, shape (N, n_q)
    tools : array_like, shape (T, 3)
        Tools (plate frame, mm).
    dk : array_like, shape (n,), optional
        Errors at which the sensitivity is evaluated (the nominal robot by default).

    Returns
    -------
    G : ndarray, shape (N, T, 3, n)
        ``S_pos - [R (t - t0)]x S_rot``; for a model whose plate never turns, ``S_pos`` for every tool.
    """
    qa = np.asarray(q, dtype=float)
    T = np.asarray(tools, dtype=float).reshape(-1, 3)
    sol = model.forward_pose(qa, dk)
    S = model.sensitivity(qa, dk, pose=sol)
    S_pos = S[:, :3, :]
    out = np.repeat(S_pos[:, None], T.shape[0], axis=1)
    if model.plate_turns:
        rel = T - model.robot.tool_vector  # (T, 3)
        v = np.einsum("nij,tj->nti", sol.R, rel)  # (N, T, 3)
        out = out - skew(v) @ S[:, None, 3:, :]
    return out


def observation_blocks(
    model: RobotModel, q: ArrayLike, measured: Measured, dk: ArrayLike | None = None
) -> FloatArray:
    """Weighted rows ``B_k = S_k / sigma`` of each pose's measurement, shape (N, r, n).

    Parameters
    ----------
    model : RobotModel
        The model identified (its robot's tool is the measured one).
    q : array_like, shape (N, n_q)
        Joints (internal units); for heights, joints with the TCP on the surface
        (:func:`surface_joints`).
    measured : Measured
    dk : array_like, shape (n,), optional
        Errors at which the sensitivity is evaluated (the nominal robot by default; an identified one for a
        sequential plan).

    Returns
    -------
    B : ndarray, shape (N, r, n)
        Full pose: ``[S_pos / sigma_mm; S_rot / sigma_rad]`` (the rotation rows the model predicts);
        positions: ``S_pos / sigma_mm``; targets: the
        sensitivity of each target point (``S_pos - [R (p - t)]x S_rot``) over ``sigma_mm``, targets in
        order; heights: ``S_z / sigma_mm`` (the TCP height, row 2).
    """
    check_measurable(model, measured)
    qa = np.asarray(q, dtype=float)
    if measured.what == "targets":
        points = np.array([model.robot.target(t) for t in measured.targets])
        G = tool_sensitivity(model, qa, points, dk)  # (N, T, 3, n)
        return G.reshape(qa.shape[0], -1, G.shape[-1]) / measured.sigma_mm
    sol: Pose = model.forward_pose(qa, dk)
    S = model.sensitivity(qa, dk, pose=sol)
    if measured.what == "full":
        rows = [*POSITION_ROWS, *model.rotation_rows]  # the rotation the model predicts
        w = np.array([1.0 / measured.sigma_mm] * 3 + [1.0 / measured.sigma_rad] * len(model.rotation_rows))
        out: FloatArray = S[:, rows, :] * w[None, :, None]
        return out
    if measured.what == "positions":
        return S[:, :3, :] / measured.sigma_mm
    return S[:, 2:3, :] / measured.sigma_mm


@dataclass(frozen=True)
class InformationBase:
    """The identifiable base of a candidate pool and the column scaling of the search.

    Attributes
    ----------
    layout : ParameterLayout
        The model's errors (``n``).
    base : tuple of int
        Indices of the identifiable base (``b``), as the identification's pivoted QR finds it.
    scale : ndarray, shape (b,)
        RMS per pose of each base column over the pool: the search works on ``B[:, :, base] / scale``.
    absorb : ndarray, shape (n, n)
        ``E``: the errors a noise-free identification returns (base values absorbing the others, the rest 0)
        from the true errors, ``dk_hat = E dk``.
    """

    layout: ParameterLayout
    base: tuple[int, ...]
    scale: FloatArray
    absorb: FloatArray

    @property
    def rank(self) -> int:
        """``b``."""
        return len(self.base)

    @property
    def base_names(self) -> tuple[str, ...]:
        """Names of the base parameters."""
        return tuple(self.layout.names[i] for i in self.base)

    def scaled(self, blocks: FloatArray) -> FloatArray:
        """``blocks[..., base] / scale``: the base columns of ``blocks`` (..., n), scaled."""
        out: FloatArray = blocks[..., list(self.base)] / self.scale
        return out


def information_base(
    blocks: FloatArray, layout: ParameterLayout, *, tol: float = RANK_TOL
) -> InformationBase:
    """The identifiable base of the pool ``blocks`` (K, r, n) (pivoted QR, :func:`pkmcal.identification.
    linear.analyse_identifiability`) and the column scaling.

    Raises
    ------
    PkmcalError
        If the pool sees no parameter.
    """
    K, r, n = blocks.shape
    flat = blocks.reshape(K * r, n)
    ident = analyse_identifiability(flat, layout, tol=tol, combinations=False)
    base = ident.base
    if not base:
        raise PkmcalError("the candidate poses see no parameter: nothing can be identified")
    W = triangular_factor(flat)
    others = [j for j in range(n) if j not in base]
    E = np.zeros((n, n))
    E[list(base), list(base)] = 1.0
    if others:
        C, *_ = np.linalg.lstsq(W[:, list(base)], W[:, others], rcond=None)
        E[np.ix_(list(base), others)] = C
    scale = np.linalg.norm(W[:, list(base)], axis=0) / math.sqrt(K)
    return InformationBase(layout=layout, base=base, scale=scale, absorb=E)


@dataclass(frozen=True)
class Region:
    """The working region and tools where the accuracy matters.

    Attributes
    ----------
    G : ndarray, shape (R, T, 3, b)
        Scaled base columns of the TCP sensitivity of each tool at each region pose.
    A : ndarray, shape (b, b)
        ``mean over (r, t) of G_rt^T G_rt``: the TCP criterion is ``trace(A M^-1)``.
    tools : ndarray, shape (T, 3)
        The tools (plate frame, mm); the first is the robot's.
    unseen_var : ndarray, shape (T,)
        Mean squared TCP error (mm^2) per tool that no plan removes, for errors of the stated sizes.
    """

    G: FloatArray
    A: FloatArray
    tools: FloatArray
    unseen_var: FloatArray


def make_region(
    model: RobotModel,
    q: ArrayLike,
    tools: ArrayLike,
    basis: InformationBase,
    *,
    dk: ArrayLike | None = None,
    error_sizes: dict[str, float] | None = None,
) -> Region:
    """The region's criterion matrix from its joints ``q`` (R, n_q) and tools ``tools`` (T, 3, mm).

    ``error_sizes`` (``{"mm", "deg", "1"}``, default :data:`DEFAULT_ERROR_SIZES`) are the standard deviations
    of the true errors for the unseen part of the TCP error.
    """
    G_full = tool_sensitivity(model, q, tools, dk)  # (R, T, 3, n)
    Gb = basis.scaled(G_full)
    R_, T_ = Gb.shape[:2]
    flat = Gb.reshape(-1, Gb.shape[-1])
    A = flat.T @ flat / (R_ * T_)
    sizes = DEFAULT_ERROR_SIZES if error_sizes is None else error_sizes
    lay = basis.layout
    by_unit = {"mm": sizes["mm"], "rad": math.radians(sizes["deg"]), "1": sizes["1"]}
    sd = np.array([by_unit[u] for u in lay.units])
    D = (basis.absorb - np.eye(lay.size)) * sd  # columns scaled by the error sizes
    U = G_full @ D  # (R, T, 3, n): the unseen TCP error per unit-size error
    unseen = np.einsum("rtin,rtin->t", U, U) / R_
    return Region(G=Gb, A=A, tools=np.asarray(tools, dtype=float).reshape(-1, 3), unseen_var=unseen)


def information(blocks: FloatArray) -> FloatArray:
    """``sum_k B_k^T B_k`` of scaled blocks (K, r, b), shape (b, b)."""
    flat = blocks.reshape(-1, blocks.shape[-1])
    out: FloatArray = flat.T @ flat
    return out


def cholesky_inverse(M: FloatArray) -> tuple[FloatArray, FloatArray] | None:
    """``(M^-1, L)`` of a symmetric positive definite ``M`` from its Cholesky factor ``L`` (LAPACK
    ``potrf`` / ``potri``), ``None`` if ``M`` is not positive definite."""
    c, info = scipy.linalg.lapack.dpotrf(M, lower=1, clean=1)
    if info != 0:
        return None
    inv, info = scipy.linalg.lapack.dpotri(c, lower=1)
    if info != 0:
        return None
    full: FloatArray = np.tril(inv) + np.tril(inv, -1).T
    return full, c


def inverse_spd(M: FloatArray) -> FloatArray | None:
    """``M^-1`` of a symmetric positive definite ``M`` (Cholesky), ``None`` if it is not."""
    out = cholesky_inverse(M)
    return None if out is None else out[0]


@dataclass(frozen=True)
class PlanQuality:
    """What a plan predicts (every figure at the stated noise).

    Attributes
    ----------
    n_poses : int
        Poses in the plan (with the included ones).
    rank, n_base : int
        Rank the plan reaches, of the ``n_base`` identifiable parameters of the pool.
    tcp_rms_mm, tcp_max_mm : float
        Predicted TCP error after compensation over the region and tools: RMS of the error norm, and the
        largest 1-sigma value ``sqrt(trace(G M^-1 G^T))`` of a region pose and tool; ``inf`` below full rank.
    per_tool_rms_mm, per_tool_max_mm : tuple of float
        The same per tool.
    unseen_rms_mm : tuple of float
        Per tool, the RMS TCP error that the measurements cannot see (for errors of the stated sizes): no
        plan removes it.
    log_det : float
        ``log det M`` (scaled columns); ``-inf`` below full rank.
    o1, o2, o3, o4 : float
        Observability indices of the plan's weighted base matrix with unit-norm columns (singular values
        ``s``, ``m`` rows): O1 ``(prod s)^(1/b) / sqrt(m)`` (Borm and Menq, as ``pkmcal identify``
        reports it), O2 ``s_min / s_max`` (inverse condition number), O3 ``s_min``, O4 ``s_min^2 / s_max``
        (noise amplification index, Nahvi and Hollerbach).
    """

    n_poses: int
    rank: int
    n_base: int
    tcp_rms_mm: float
    tcp_max_mm: float
    per_tool_rms_mm: tuple[float, ...]
    per_tool_max_mm: tuple[float, ...]
    unseen_rms_mm: tuple[float, ...]
    log_det: float
    o1: float
    o2: float
    o3: float
    o4: float

    @property
    def full_rank(self) -> bool:
        """Whether the plan identifies every parameter of the base."""
        return self.rank == self.n_base

    @property
    def total_rms_mm(self) -> float:
        """The TCP RMS with the unseen part added (errors of the stated sizes): ``sqrt(tcp_rms^2 + mean over
        the tools of unseen_rms^2)``, what a robot with errors of those sizes is expected to keep."""
        unseen2 = float(np.mean(np.square(self.unseen_rms_mm))) if self.unseen_rms_mm else 0.0
        return math.sqrt(self.tcp_rms_mm**2 + unseen2)


def plan_rank(blocks: FloatArray, tol: float = RANK_TOL) -> tuple[int, FloatArray]:
    """Numerical rank and singular values of the stacked scaled blocks with unit-norm columns."""
    flat = blocks.reshape(-1, blocks.shape[-1])
    norms = np.linalg.norm(flat, axis=0)
    if flat.shape[0] == 0 or not np.all(norms > 0):
        s = np.zeros(flat.shape[1])
        if flat.shape[0]:
            s[: min(flat.shape)] = np.linalg.svd(flat, compute_uv=False)[: min(flat.shape)]
        return int(np.count_nonzero(s > tol * max(s.max(initial=0.0), 1e-300))), s
    s = np.linalg.svd(flat / norms, compute_uv=False)
    full = np.zeros(flat.shape[1])
    full[: s.size] = s
    return int(np.count_nonzero(full > tol * full[0])), full


def evaluate(blocks: FloatArray, region: Region) -> PlanQuality:
    """The predictions of a plan from its scaled blocks (N, r, b) (included poses among them).

    The TCP figures and ``log det`` use ``M`` without a ridge; below full rank they are ``inf`` and
    ``-inf``, never a number that looks like an accuracy.
    """
    N, r, b = blocks.shape
    rank, s = plan_rank(blocks)
    unseen = tuple(float(math.sqrt(max(v, 0.0))) for v in region.unseen_var)
    T_ = region.G.shape[1]
    inf = math.inf
    P = inverse_spd(information(blocks)) if rank == b else None
    if P is None:
        rms, mx = inf, inf
        per_rms, per_max = (inf,) * T_, (inf,) * T_
        logdet = -inf
    else:
        var = np.einsum("rtib,bc,rtic->rt", region.G, P, region.G)  # (R, T)
        var = np.maximum(var, 0.0)
        rms = float(np.sqrt(var.mean()))
        mx = float(np.sqrt(var.max()))
        per_rms = tuple(float(v) for v in np.sqrt(var.mean(axis=0)))
        per_max = tuple(float(v) for v in np.sqrt(var.max(axis=0)))
        logdet = float(np.linalg.slogdet(information(blocks))[1])
    m_rows = N * r
    pos = s[s > 0]
    full = rank == b and pos.size == b
    o1 = float(np.exp(np.mean(np.log(pos))) / math.sqrt(m_rows)) if full else 0.0
    smin = float(s[-1]) if full else 0.0
    smax = float(s[0]) if s.size else 0.0
    return PlanQuality(
        n_poses=N,
        rank=rank,
        n_base=b,
        tcp_rms_mm=rms,
        tcp_max_mm=mx,
        per_tool_rms_mm=per_rms,
        per_tool_max_mm=per_max,
        unseen_rms_mm=unseen,
        log_det=logdet,
        o1=o1,
        o2=smin / smax if smax > 0 else 0.0,
        o3=smin,
        o4=smin**2 / smax if smax > 0 else 0.0,
    )


def within_limits(q: FloatArray, limits: Sequence[tuple[float, float]] | None) -> np.ndarray:
    """Mask (N,) of the joints ``q`` (N, n_q) within ``limits`` ((min, max) per joint, internal units)."""
    if limits is None:
        return np.ones(q.shape[0], dtype=bool)
    lo, hi = np.array(limits, dtype=float).T
    ok: np.ndarray = np.all((q >= lo) & (q <= hi), axis=1)
    return ok
