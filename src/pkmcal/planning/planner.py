"""Planning a calibration: the candidate pool, the plan, its predictions, how many poses.

:func:`prepare` draws the candidates (the kind's workspace sampler, within the joint limits), their
measurement rows, the identifiable base and the working region; :func:`plan_poses` chooses ``n`` poses
(:func:`pkmcal.planning.search.select`), bounds them by the relaxed optimum
(:func:`pkmcal.planning.search.relaxed_bound`), predicts their accuracy
(:func:`pkmcal.planning.criteria.evaluate`) and orders them (:func:`pkmcal.planning.order.measuring_order`);
:func:`how_many` finds the smallest plan reaching a requested accuracy and :func:`accuracy_curve` the
predicted accuracy against the number of poses. Pure: no file is read or written here.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from pkmcal.errors import PkmcalError
from pkmcal.params import FloatArray
from pkmcal.planning.constraints import LineOfSight, line_of_sight_mask, reflector_points
from pkmcal.planning.criteria import (
    InformationBase,
    Measured,
    PlanQuality,
    Region,
    check_measurable,
    evaluate,
    information_base,
    make_region,
    observation_blocks,
    surface_joints,
    within_limits,
)
from pkmcal.planning.order import measuring_order, path_length
from pkmcal.planning.search import (
    DEFAULT_STARTS,
    RelaxedBound,
    Selection,
    criterion_value,
    relaxed_bound,
    select,
)
from pkmcal.robots.base import RobotModel

#: Candidate poses drawn by default, and poses of the working region.
DEFAULT_CANDIDATES = 5000
DEFAULT_REGION_POSES = 400
#: Draws of the joint sampler allowed to fill the pool within the joint limits.
SAMPLER_ROUNDS = 20


@dataclass(frozen=True)
class PlanProblem:
    """Everything a plan is chosen from.

    Attributes
    ----------
    model : RobotModel
        The model identified, bound to the robot with the measured tool.
    measured : Measured
    q : ndarray, shape (K, n_q)
        Candidate joints (internal units).
    tcp : ndarray, shape (K, 3)
        Their nominal TCP (mm), for the minimum spacing.
    blocks : ndarray, shape (K, r, b)
        Their scaled measurement rows over the base.
    basis : InformationBase
    region : Region
    included_q : ndarray, shape (F, n_q)
        Poses already measured (in every plan).
    included_blocks : ndarray, shape (F, r, b)
    removed_by_line_of_sight : int
        Candidates removed because the tracker did not see their reflectors (``line_of_sight``).
    reflector_normal : ndarray, shape (3,) or None
        The reflectors' normal used for the line of sight (plate frame, unit); ``None`` without one.
    """

    model: RobotModel
    measured: Measured
    q: FloatArray
    tcp: FloatArray
    blocks: FloatArray
    basis: InformationBase
    region: Region
    included_q: FloatArray
    included_blocks: FloatArray
    removed_by_line_of_sight: int = 0
    reflector_normal: FloatArray | None = None

    @property
    def rows_per_pose(self) -> int:
        """``r``."""
        return int(self.blocks.shape[1])

    @property
    def min_poses(self) -> int:
        """The fewest poses that could reach full rank without included poses: ``ceil(b / r)``."""
        return math.ceil(self.basis.rank / self.rows_per_pose)


def sample_joints(model: RobotModel, n: int, rng: np.random.Generator) -> FloatArray:
    """``n`` workspace joints of the kind's sampler within the robot's joint limits, shape (n, n_q).

    Raises
    ------
    PkmcalError
        If the sampler gives too few within the limits.
    """
    limits = model.robot.joint_limits
    out = np.zeros((0, model.joints.size))
    for _ in range(SAMPLER_ROUNDS):
        q = model.workspace_joints(max(n - out.shape[0], 1) * (1 if limits is None else 2), rng)
        out = np.concatenate([out, q[within_limits(q, limits)]])[:n]
        if out.shape[0] == n:
            return out
    raise PkmcalError(
        f"fewer than {n} of the workspace poses the kind's sampler draws are within the robot's joint limits"
    )


def prepare(
    model: RobotModel,
    measured: Measured,
    *,
    tools: ArrayLike | None = None,
    candidates: int = DEFAULT_CANDIDATES,
    region_poses: int = DEFAULT_REGION_POSES,
    rng: np.random.Generator | None = None,
    included_q: ArrayLike | None = None,
    dk: ArrayLike | None = None,
    error_sizes: dict[str, float] | None = None,
    line_of_sight: LineOfSight | None = None,
) -> PlanProblem:
    """Draw the candidates and the region and compute their rows.

    Parameters
    ----------
    model : RobotModel
        The model to identify (bound to the robot and its measured tool).
    measured : Measured
    tools : array_like, shape (T, 3), optional
        Extra tools the accuracy must hold for (plate frame, mm); the robot's tool always comes first.
    candidates, region_poses : int
        Candidate poses, and poses of the working region (both from the kind's sampler, within the limits;
        for heights the candidates are moved onto the surface).
    rng : numpy.random.Generator, optional
    included_q : array_like, shape (F, n_q), optional
        Poses already measured (internal units).
    dk : array_like, shape (n,), optional
        Errors at which the sensitivities are evaluated (an identified robot; nominal by default). The
        identifiable base is the nominal robot's either way.
    error_sizes : dict, optional
        Sizes of the errors for the unseen part (:data:`pkmcal.planning.criteria.DEFAULT_ERROR_SIZES`).
    line_of_sight : LineOfSight, optional
        The tracker and its acceptance angle: candidates whose reflectors (the TCP, or each measured plate
        target) it does not see are removed (:func:`pkmcal.planning.constraints.line_of_sight_mask`, at
        the geometry of ``dk``). Not with heights (touched, not tracked).

    Raises
    ------
    PkmcalError
        If the model does not predict what is measured, a surface is out of reach, or the tracker sees
        none of the candidates.
    """
    check_measurable(model, measured)
    if candidates < 1 or region_poses < 1:
        raise PkmcalError(f"candidates and region poses must be >= 1, got {candidates} and {region_poses}")
    rand = rng or np.random.default_rng(0)
    q = sample_joints(model, candidates, rand)
    if measured.what == "heights":
        q = surface_joints(model, q, measured.surface_mm)
        q = q[within_limits(q, model.robot.joint_limits)]
        if q.shape[0] == 0:
            raise PkmcalError("no candidate pose on the surface is within the joint limits")
    removed, normal = 0, None
    if line_of_sight is not None:
        if measured.what == "heights":
            raise PkmcalError("heights are touched, not measured by a tracker: no line of sight to plan for")
        points = reflector_points(model, measured.targets)
        mask, normal = line_of_sight_mask(model, q, line_of_sight, points, dk)
        removed = int(np.count_nonzero(~mask))
        if not mask.any():
            raise PkmcalError(
                f"the tracker at {np.round(line_of_sight.tracker_mm, 3).tolist()} mm sees none of the "
                f"{q.shape[0]} candidate poses within {math.degrees(line_of_sight.max_incidence_rad):g} deg "
                f"of the reflector normal {np.round(normal, 4).tolist()} (plate frame): move the tracker, "
                "turn the reflector or accept a larger incidence angle"
            )
        q = q[mask]
    q_region = sample_joints(model, region_poses, rand)
    tool_list = [model.robot.tool_vector]
    if tools is not None:
        tool_list += [np.asarray(t, dtype=float) for t in np.asarray(tools, dtype=float).reshape(-1, 3)]
    raw = observation_blocks(model, q, measured, dk)
    # The identifiable base is the structural one, at the nominal geometry, as identify's first step
    # finds it: away from it the exact model sees a few null directions faintly (rank tolerance 1e-6),
    # which no plan of a few dozen poses determines and identify leaves out.
    basis = information_base(raw if dk is None else observation_blocks(model, q, measured), model.layout)
    region = make_region(model, q_region, np.array(tool_list), basis, dk=dk, error_sizes=error_sizes)
    tcp = model.forward_operational(q, dk)
    if included_q is None:
        inc = np.zeros((0, model.joints.size))
    else:
        inc = np.asarray(included_q, dtype=float).reshape(-1, model.joints.size)
    inc_blocks = (
        basis.scaled(observation_blocks(model, inc, measured, dk))
        if inc.shape[0]
        else np.zeros((0, raw.shape[1], basis.rank))
    )
    return PlanProblem(
        model=model,
        measured=measured,
        q=q,
        tcp=tcp,
        blocks=basis.scaled(raw),
        basis=basis,
        region=region,
        included_q=inc,
        included_blocks=inc_blocks,
        removed_by_line_of_sight=removed,
        reflector_normal=normal,
    )


@dataclass(frozen=True)
class Plan:
    """A planned set of poses and what it predicts.

    Attributes
    ----------
    q : ndarray, shape (N, n_q)
        The planned joints in measuring order (internal units; the included poses are not repeated).
    chosen : ndarray of int, shape (N,)
        Their indices among the candidates, in measuring order.
    selection_order : ndarray of int, shape (N,)
        The same poses in the order the search selected them.
    quality : PlanQuality
        Predictions of the plan with the included poses.
    criterion : str
    d_bound, tcp_bound : RelaxedBound or None
        The relaxed optima over the pool (``None`` when not computed).
    d_efficiency, tcp_efficiency : float or None
        The plan's efficiency against each bound (a lower bound on the true efficiency).
    path_selection, path_measuring : float
        Length of the joint-space path (display units: deg or mm) in selection order and in measuring
        order.
    n_full_rank_greedy : int or None
        Poses the greedy selection needed to reach full rank.
    swaps : int
    """

    q: FloatArray
    chosen: np.ndarray
    selection_order: np.ndarray
    quality: PlanQuality
    criterion: str
    d_bound: RelaxedBound | None
    tcp_bound: RelaxedBound | None
    d_efficiency: float | None
    tcp_efficiency: float | None
    path_selection: float
    path_measuring: float
    n_full_rank_greedy: int | None
    swaps: int
    selection: Selection


def _with_included(problem: PlanProblem, chosen: np.ndarray) -> FloatArray:
    blocks = problem.blocks[chosen]
    if problem.included_blocks.shape[0]:
        return np.concatenate([problem.included_blocks, blocks])
    return blocks


def display_joints(model: RobotModel, q: FloatArray) -> FloatArray:
    """Joints in their display units (deg, mm)."""
    out: FloatArray = q * model.joints.display_scale()
    return out


def plan_poses(
    problem: PlanProblem,
    n: int,
    *,
    criterion: str = "tcp",
    min_spacing: float = 0.0,
    starts: int = DEFAULT_STARTS,
    rng: np.random.Generator | None = None,
    bounds: Sequence[str] = ("d", "tcp"),
) -> Plan:
    """Plan ``n`` poses (besides the included ones) and predict what they give.

    Parameters
    ----------
    problem : PlanProblem
    n : int
    criterion : {"tcp", "d"}
        The predicted TCP variance over the region and tools (default), or D-optimality.
    min_spacing : float
        Minimum distance between the TCPs of two planned poses (mm; 0: none).
    starts : int
        Starts of the exchange (:func:`pkmcal.planning.search.select`).
    rng : numpy.random.Generator, optional
    bounds : sequence of {"d", "tcp"}
        Relaxed optima to compute (each a multiplicative algorithm over the pool).

    Raises
    ------
    PkmcalError
        If the plan does not reach the full rank of the base (too few poses), or the pool is too small.
    """
    rand = rng or np.random.default_rng(0)
    inc = problem.included_blocks if problem.included_blocks.shape[0] else None
    sel = select(
        problem.blocks,
        problem.region.A,
        n,
        criterion=criterion,
        included=inc,
        points=problem.tcp,
        min_spacing=min_spacing,
        starts=starts,
        rng=rand,
    )
    quality = evaluate(_with_included(problem, sel.chosen), problem.region)
    if not quality.full_rank:
        need = "" if sel.n_full_rank is None else f" (the greedy selection needed {sel.n_full_rank})"
        raise PkmcalError(
            f"{n} poses reach rank {quality.rank} of the {quality.n_base} identifiable parameters: plan at "
            f"least {max(problem.min_poses, n + 1)} poses{need}"
        )
    b = problem.basis.rank
    found: dict[str, RelaxedBound] = {}
    eff: dict[str, float] = {}
    for c in bounds:
        rb = relaxed_bound(problem.blocks, problem.region.A, n, c, included=inc)
        found[c] = rb
        M = problem.blocks[sel.chosen].reshape(-1, b)
        M = M.T @ M + (0.0 if inc is None else inc.reshape(-1, b).T @ inc.reshape(-1, b))
        eff[c] = rb.efficiency(criterion_value(M, problem.region.A, c), b)
    shown = display_joints(problem.model, problem.q[sel.chosen])
    order = measuring_order(shown)
    chosen = sel.chosen[order]
    return Plan(
        q=problem.q[chosen],
        chosen=chosen,
        selection_order=sel.chosen,
        quality=quality,
        criterion=criterion,
        d_bound=found.get("d"),
        tcp_bound=found.get("tcp"),
        d_efficiency=eff.get("d"),
        tcp_efficiency=eff.get("tcp"),
        path_selection=path_length(shown),
        path_measuring=path_length(shown, order),
        n_full_rank_greedy=sel.n_full_rank,
        swaps=sel.swaps,
        selection=sel,
    )


def accuracy_curve(problem: PlanProblem, selection: Selection) -> list[tuple[int, PlanQuality]]:
    """Predicted accuracy of the greedy start's nested plans (its first ``k`` poses, ``k = 1 .. N``), with
    the included poses: ``inf`` below full rank."""
    out = []
    for k in range(1, selection.greedy_chosen.size + 1):
        out.append((k, evaluate(_with_included(problem, selection.greedy_chosen[:k]), problem.region)))
    return out


def how_many(
    problem: PlanProblem,
    target_rms_mm: float,
    *,
    max_poses: int,
    criterion: str = "tcp",
    min_spacing: float = 0.0,
    starts: int = DEFAULT_STARTS,
    rng: np.random.Generator | None = None,
) -> int:
    """The smallest number of poses whose plan predicts a TCP RMS at most ``target_rms_mm``.

    The greedy selection, continued up to ``max_poses``, gives the first count that reaches it; plans with
    exchange (:func:`plan_poses`) are then tried with fewer poses while they still reach it.

    Raises
    ------
    PkmcalError
        If ``max_poses`` poses do not reach it (naming what they reach, and the floor the unseen errors set
        when it is above the target).
    """
    if not (math.isfinite(target_rms_mm) and target_rms_mm > 0):
        raise PkmcalError(f"the target accuracy must be a finite number > 0 mm, got {target_rms_mm}")
    rand = rng or np.random.default_rng(0)
    inc = problem.included_blocks if problem.included_blocks.shape[0] else None
    sel = select(
        problem.blocks,
        problem.region.A,
        max_poses,
        criterion=criterion,
        included=inc,
        points=problem.tcp,
        min_spacing=min_spacing,
        starts=1,
        passes=0,
        rng=rand,
    )
    reached = None
    last = None
    for k, q in accuracy_curve(problem, sel):
        last = q
        if q.tcp_rms_mm <= target_rms_mm:
            reached = k
            break
    if reached is None:
        got = "no full rank" if last is None or not last.full_rank else f"{last.tcp_rms_mm:.4g} mm RMS"
        raise PkmcalError(
            f"{max_poses} planned poses predict {got} over the region and tools, not the "
            f"{target_rms_mm:g} mm asked for: measure more poses (raise the maximum), with less noise, "
            "or ask for less"
        )
    n = reached
    while n > 1:
        try:
            p = plan_poses(
                problem,
                n - 1,
                criterion=criterion,
                min_spacing=min_spacing,
                starts=starts,
                rng=rand,
                bounds=(),
            )
        except PkmcalError:
            break
        if p.quality.tcp_rms_mm > target_rms_mm:
            break
        n -= 1
    return n


def random_quality(problem: PlanProblem, n: int, draws: int, rng: np.random.Generator) -> list[PlanQuality]:
    """Predictions of ``draws`` random plans of ``n`` candidates each (with the included poses), the
    baseline a plan is compared with."""
    K = problem.blocks.shape[0]
    if n > K:
        raise PkmcalError(f"{n} random poses from {K} candidates")
    out = []
    for _ in range(draws):
        chosen = rng.choice(K, size=n, replace=False)
        out.append(evaluate(_with_included(problem, chosen), problem.region))
    return out
