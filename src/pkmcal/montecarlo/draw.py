"""One Monte-Carlo draw: a robot from the tolerances, measured, identified, compensated and judged.

The engine (:mod:`pkmcal.montecarlo.engine`) builds a :class:`StudySetup` once (:func:`build_setup`),
sends it to its workers and calls :func:`run_draws` on batches of draw numbers. Inputs:
:func:`pkmcal.montecarlo.tolerances.load_tolerances`, :func:`pkmcal.montecarlo.instrument.load_instrument`,
:func:`pkmcal.montecarlo.effects.load_effects` (each ``None`` for its defaults; command-line options map one
to one onto the fields of :class:`~pkmcal.montecarlo.effects.Effects`, ``dataclasses.replace``).

Draw ``k`` (random numbers from ``np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(k,)))``
and nothing else, in this order):

1. the robot's complete errors (:meth:`~pkmcal.montecarlo.tolerances.ResolvedTolerances.draw`);
2. the measurement noise at the plan's poses: positions (per pose, the tracker's ``sigma(d)``), then
   (full poses) orientations;
3. with ball-joint play, the plate's offsets at the plan's poses, then at the region's poses.

The drawn robot (its exact complete model; with the payload sag of calibration) is measured at the plan:
TCP positions (and plate orientations for ``measure = "full"``), or heights of a level surface touched
above the plan's poses (``measure = "heights"``, the probe's noise), with that noise (and play). Each
strategy then identifies and compensates:

* ``none``: the nominal controller (``IPR_S`` of the nominal robot);
* ``classical``: the kind's classical virtual-rod model (``simplified`` for the rotary Delta,
  ``classical`` for the linear one) identified from the positions (or the heights; first order, then
  nonlinear), compensated through its own exact inverse;
* ``first-order``: the complete model, the paper's single linear step (eq. 26) and first-order
  compensation (eqs. 29-33, ``compensate_approximate``);
* ``nonlinear``: the complete model, nonlinear identification from the first-order solution, exact
  compensation.

Identification weights: the RMS of the per-pose position sigmas and the angle sigma, because
``pkmcal identify`` (and :class:`~pkmcal.identification.problem.Problem`) weight every position row with
one ``sigma_mm``; :func:`predicted_floor` uses the covariance of that estimator under the real per-pose noise
(the sandwich form), not the optimal one. The lean identification is :mod:`pkmcal.montecarlo.fastfit`.

Evaluation: the nominal TCP of ``region_poses`` poses of the kind's workspace sampler (seeded by
``region_seed``, the same for every draw) for each tool (the robot's first); the TCP error is the distance
between the target and where the drawn robot goes at the strategy's joints, with the effects of use
(temperature scale, payload sag, play). A strategy that fails (no convergence, a target out of reach or out
of the joint limits) is recorded with its reason in :attr:`~pkmcal.montecarlo.record.DrawResult.failures`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from pkmcal.data import Heights, Measurements
from pkmcal.errors import PkmcalError
from pkmcal.montecarlo import fastfit
from pkmcal.montecarlo.effects import Effects, ball_offsets, sag_displacement
from pkmcal.montecarlo.instrument import Instrument
from pkmcal.montecarlo.record import DrawResult
from pkmcal.montecarlo.tolerances import ResolvedTolerances, Tolerances, default_tolerances
from pkmcal.params import FloatArray
from pkmcal.robots import as_model, as_robot, get_kind
from pkmcal.robots.base import Robot, RobotModel
from pkmcal.rotations import rotation_matrix, rotation_vector

#: The strategies, in the order of the results.
STRATEGIES: tuple[str, ...] = ("none", "classical", "first-order", "nonlinear")
#: What the plan measures: full poses (tracker with a 6-dof probe), TCP positions (a reflector) or heights
#: (a touch probe on a surface).
MEASURES = ("full", "positions", "heights")
#: How the nonlinear strategy chooses its free parameters: the nominal base once (fast), or identify's
#: selection at every draw (:func:`pkmcal.identification.nonlinear.identify_nonlinear`, slower).
FREE_SETS = ("structural", "identify")
#: The sample of the ball-joint play: RMS length (mm) of the plate's offsets at the plan's poses.
PLAY_SAMPLE = "effect:play_rms_mm"


@dataclass(frozen=True)
class StudySetup:
    """Everything a draw needs, built once (:func:`build_setup`) and sent once to the workers.

    Plain data and the :class:`~pkmcal.robots.base.Robot` (picklable); models are bound where used.

    Attributes
    ----------
    robot : Robot
        Nominal, with the measured tool.
    strategies : tuple of str
    sample_names : tuple of str
        Keys of :attr:`DrawResult.samples`, in order: the tolerance groups, then the effects'.
    measure : {"full", "positions", "heights"}
    plan_q : ndarray, shape (N, n_q)
        The plan's joints (internal units); for heights, the nominal robot's with its TCP on the surface.
    tolerances : Tolerances
    resolved : ResolvedTolerances
        The tolerances on the complete model's parameters.
    instrument : Instrument
    tracker_mm : ndarray, shape (3,)
        Where the tracker stands (base frame, mm).
    pose_sigma_mm : ndarray, shape (N,)
        Noise of each coordinate of each plan pose's TCP (mm); for heights, the probe's.
    fit_sigma_mm : float
        The position (or height) weight of the identifications: the RMS of ``pose_sigma_mm``.
    effects : Effects
    tools : ndarray, shape (T, 3)
        The evaluation tools (plate frame, mm); the robot's first.
    region_q : ndarray, shape (R, n_q)
    region_seed : int
    targets : ndarray, shape (T, R, 3)
        The nominal TCP of each region pose with each tool: the targets (mm).
    complete_fit, classical_fit : FitSpec or None
        The identifications of the complete model (``None`` only when the plan cannot identify it and no
        strategy needs it) and of the classical one (``None`` without the ``classical`` strategy).
    free_set : {"structural", "identify"}
    sag_calibration : tuple of ndarray (N, 3) and (N, 3), or None
        TCP displacement (mm) and plate rotation (rad) of the plan's poses under the calibration payload.
    sag_use : ndarray, shape (T, R, 3), or None
        TCP displacement (mm) of each region pose and tool under the payload of use.
    surface_mm : float or None
        For heights: the height of the surface the probe touches (base frame z, mm).
    surface_points : ndarray, shape (N, 3), or None
        For heights: the nominal TCP of each plan pose, on the surface (the points the probe touches).
    """

    robot: Robot
    strategies: tuple[str, ...]
    sample_names: tuple[str, ...]
    measure: str
    plan_q: FloatArray
    tolerances: Tolerances
    resolved: ResolvedTolerances
    instrument: Instrument
    tracker_mm: FloatArray
    pose_sigma_mm: FloatArray
    fit_sigma_mm: float
    effects: Effects
    tools: FloatArray
    region_q: FloatArray
    region_seed: int
    targets: FloatArray
    complete_fit: fastfit.FitSpec | None
    classical_fit: fastfit.FitSpec | None
    free_set: str
    sag_calibration: tuple[FloatArray, FloatArray] | None
    sag_use: FloatArray | None
    surface_mm: float | None = None
    surface_points: FloatArray | None = None

    def describe(self) -> dict[str, Any]:
        """The study's inputs, JSON-able (for ``summary.json``)."""
        kind = get_kind(self.robot.kind)
        lay = self.resolved.layout

        def fit(spec: fastfit.FitSpec | None) -> dict[str, Any] | None:
            if spec is None:
                return None
            names = get_kind(self.robot.kind).models[spec.model].layout.names
            return {
                "model": spec.model,
                "orientation": spec.use_orientation,
                "sigma_mm": spec.sigma_mm,
                "sigma_deg": math.degrees(spec.sigma_rad),
                "base": [names[j] for j in spec.base],
            }

        return {
            "robot": {
                "kind": self.robot.kind,
                "name": self.robot.name,
                "geometry": kind.write_geometry(self.robot.geometry),
                "tool_mm": list(self.robot.tool),
            },
            "strategies": list(self.strategies),
            "measure": self.measure,
            "surface_mm": self.surface_mm,
            "plan_poses": int(self.plan_q.shape[0]),
            "tolerances": self.tolerances.describe(),
            "tolerance_std": dict(
                zip(lay.names, (self.resolved.std * lay.display_scale()).tolist(), strict=True)
            ),
            "instrument": {
                **self.instrument.describe(),
                "tracker_position_mm": self.tracker_mm.tolist(),
                "pose_sigma_mm": {
                    "min": float(self.pose_sigma_mm.min()),
                    "max": float(self.pose_sigma_mm.max()),
                    "rms": self.fit_sigma_mm,
                },
                "identification_weights": "RMS of the per-pose sigma (identify takes one sigma_mm)",
                "used": "probe" if self.measure == "heights" else "tracker",
            },
            "effects": self.effects.describe(),
            "tools_mm": self.tools.tolist(),
            "region_poses": int(self.region_q.shape[0]),
            "region_seed": self.region_seed,
            "identification": {
                "complete": fit(self.complete_fit),
                "classical": fit(self.classical_fit),
                "free_set": self.free_set,
            },
            "sample_names": list(self.sample_names),
        }


def build_setup(
    robot: Robot,
    plan_q: FloatArray,
    *,
    tolerances: Tolerances | None = None,
    instrument: Instrument | None = None,
    effects: Effects | None = None,
    measure: str = "full",
    strategies: Sequence[str] = STRATEGIES,
    tools: Sequence[ArrayLike] = (),
    region_poses: int = 100,
    region_seed: int = 0,
    free_set: str = "structural",
    surface_mm: float | None = None,
) -> StudySetup:
    """Check the inputs and precompute what every draw shares.

    Parameters
    ----------
    robot : Robot
        A robot of a registered kind (its file), with the measured tool.
    plan_q : ndarray, shape (N, n_q)
        The plan's joints (internal units: rad or mm).
    tolerances, instrument, effects : optional
        Defaults: :func:`~pkmcal.montecarlo.tolerances.default_tolerances`, ``Instrument()``, no effect.
    measure : {"full", "positions", "heights"}
        Heights: the probe touches a level surface at the plan poses' ``x, y`` (the plan's joints are moved
        onto it, nominally), with the instrument's probe repeatability as noise.
    strategies : sequence of str
        A subset of :data:`STRATEGIES` (kept in that order).
    tools : sequence of array_like (3,)
        Extra evaluation tools (plate frame, mm), after the robot's.
    region_poses, region_seed : int
        The evaluation region: poses of the kind's sampler (within the joint limits), seeded.
    free_set : {"structural", "identify"}
        See :data:`FREE_SETS`.
    surface_mm : float, optional
        For heights: the surface's height (base frame z, mm); the mean TCP height of the plan's poses by
        default.

    Raises
    ------
    PkmcalError
        For a robot that is not of a registered kind (the paper's planar mechanism is not one: it has no
        robot file or workspace sampler), an unknown strategy or measure, a strategy or effect the kind
        does not have (``classical`` without a classical model, the sag without rods), bad joints, or a plan
        too small for the identifiable base.
    """
    from pkmcal.planning.planner import sample_joints

    if not isinstance(robot, Robot):
        try:
            robot = as_robot(robot)
        except PkmcalError as exc:
            raise PkmcalError(
                f"a Monte-Carlo study needs a robot of a registered kind ({exc}); the paper's planar "
                "mechanism is not one (no robot file, no workspace sampler)"
            ) from exc
    kind = get_kind(robot.kind)
    bad = [s for s in strategies if s not in STRATEGIES]
    if bad or not strategies:
        raise PkmcalError(
            f"strategies must be among {', '.join(STRATEGIES)}, "
            f"got {', '.join(map(str, strategies)) or 'none'}"
        )
    chosen = tuple(s for s in STRATEGIES if s in strategies)
    if measure not in MEASURES:
        raise PkmcalError(f"measure must be one of {', '.join(MEASURES)}, got {measure!r}")
    if free_set not in FREE_SETS:
        raise PkmcalError(f"free_set must be one of {', '.join(FREE_SETS)}, got {free_set!r}")
    truth = as_model(robot, "complete")
    full = measure == "full"
    if full and not truth.predicts_orientation:
        raise PkmcalError(
            f"the {kind.name} kind's complete model does not predict the plate's orientation: "
            "measure positions"
        )
    q = np.asarray(plan_q, dtype=float)
    nq = truth.joints.size
    if q.ndim != 2 or q.shape[1] != nq or q.shape[0] == 0:
        raise PkmcalError(f"the plan's joints must have shape (N, {nq}) with N >= 1, got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise PkmcalError("the plan's joints contain non-finite values")
    if not isinstance(region_poses, int) or region_poses < 1:
        raise PkmcalError(f"region_poses must be an integer >= 1, got {region_poses!r}")
    tol = tolerances or default_tolerances()
    resolved = tol.resolve(truth.layout)
    inst = instrument or Instrument()
    eff = effects or Effects(source="defaults")

    nominal = truth.forward_pose(q)
    tracker = inst.tracker_position(nominal.tcp)
    surface_points = None
    if measure == "heights":
        z_s = float(np.mean(nominal.tcp[:, 2])) if surface_mm is None else float(surface_mm)
        if not math.isfinite(z_s):
            raise PkmcalError(f"the surface height must be a finite number (mm), got {surface_mm!r}")
        surface_points = np.column_stack([nominal.tcp[:, :2], np.full(q.shape[0], z_s)])
        try:
            q = truth.inverse_joints(surface_points, q_start=q)
        except PkmcalError as exc:
            raise PkmcalError(
                f"the surface z = {z_s:g} mm is out of reach above the plan's poses: {exc}"
            ) from exc
        surface_mm = z_s
        pose_sigma = np.full(q.shape[0], inst.probe_sigma_mm)
    else:
        surface_mm = None
        pose_sigma = inst.position_sigma_mm(nominal.tcp, tracker)
    fit_sigma = float(np.sqrt(np.mean(pose_sigma**2)))

    tool_list = [robot.tool_vector] + [np.asarray(t, dtype=float).reshape(3) for t in tools]
    tool_arr = np.array(tool_list)
    if not np.all(np.isfinite(tool_arr)):
        raise PkmcalError("the evaluation tools must be finite (mm, plate frame)")
    region_q = sample_joints(truth, region_poses, np.random.default_rng(region_seed))
    targets = np.stack(
        [as_model(robot.with_tool(t), "complete").forward_operational(region_q) for t in tool_arr]
    )

    # The complete model's identification: for its strategies, and for the predicted floor of any study.
    complete_fit = None
    try:
        complete_fit = fastfit.structural_base(
            robot, q, "complete", full, fit_sigma, inst.angle_sigma_rad, surface_mm
        )
    except PkmcalError:
        if {"first-order", "nonlinear"} & set(chosen):
            raise
    classical_fit = None
    if "classical" in chosen:
        name = kind.classical_model
        if name is None:
            raise PkmcalError(f"strategy classical: the {kind.name} kind has no classical model")
        classical_fit = fastfit.structural_base(
            robot, q, name, False, fit_sigma, inst.angle_sigma_rad, surface_mm
        )

    sag_cal = sag_use = None
    if "sag" in eff.active:
        dC, dth = sag_displacement(
            truth, q, eff.calibration_payload_kg, eff.compliance_mm_per_n, robot.tool_vector
        )
        sag_cal = (dC[:, 0], dth[:, 0])
        dCu, _ = sag_displacement(truth, region_q, eff.payload_kg, eff.compliance_mm_per_n, tool_arr)
        sag_use = np.swapaxes(dCu, 0, 1).copy()  # (T, R, 3)
    names = resolved.sample_names + ((PLAY_SAMPLE,) if "play" in eff.active else ())
    return StudySetup(
        robot=robot,
        strategies=chosen,
        sample_names=names,
        measure=measure,
        plan_q=q.copy(),
        tolerances=tol,
        resolved=resolved,
        instrument=inst,
        tracker_mm=tracker,
        pose_sigma_mm=pose_sigma,
        fit_sigma_mm=fit_sigma,
        effects=eff,
        tools=tool_arr,
        region_q=region_q,
        region_seed=region_seed,
        targets=targets,
        complete_fit=complete_fit,
        classical_fit=classical_fit,
        free_set=free_set,
        sag_calibration=sag_cal,
        sag_use=sag_use,
        surface_mm=surface_mm,
        surface_points=surface_points,
    )


def draw_rng(seed: int, k: int) -> np.random.Generator:
    """The random numbers of draw ``k`` of a study seeded ``seed``: the same wherever it runs."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(k,)))


def run_draws(setup: StudySetup, seed: int, indices: Sequence[int]) -> list[DrawResult]:
    """The draws ``indices`` of the study seeded ``seed`` (see the module notes).

    A strategy that fails in a draw is in that draw's ``failures`` with its reason; so is every strategy
    of a draw whose robot cannot be measured (a plan pose it cannot reach). Raises only for a bug.
    """
    models = _Models(setup.robot)
    return [_one_draw(setup, int(k), draw_rng(seed, int(k)), models) for k in indices]


class _Models:
    """The models bound to the robot with each tool, made once per batch."""

    def __init__(self, robot: Robot) -> None:
        self.robot = robot
        self._cache: dict[tuple[str, tuple[float, ...]], RobotModel] = {}

    def get(self, model: str, tool: FloatArray) -> RobotModel:
        key = (model, tuple(float(v) for v in tool))
        if key not in self._cache:
            self._cache[key] = as_model(self.robot.with_tool(tool), model)
        return self._cache[key]


#: Errors that fail one strategy of one draw (not a bug): pkmcal's own, and a singular linear solve.
_DRAW_ERRORS = (PkmcalError, np.linalg.LinAlgError)


def _one_draw(setup: StudySetup, k: int, rng: np.random.Generator, models: _Models) -> DrawResult:
    robot, eff, q = setup.robot, setup.effects, setup.plan_q
    n = q.shape[0]
    dk = setup.resolved.draw(rng)
    samples = setup.resolved.samples(dk)
    heights = setup.measure == "heights"
    noise_pos = rng.standard_normal((n, 1) if heights else (n, 3)) * setup.pose_sigma_mm[:, None]
    full = setup.measure == "full"
    noise_rot = rng.standard_normal((n, 3)) * setup.instrument.angle_sigma_rad if full else None
    play_cal = play_use = None
    if "play" in eff.active:
        play_cal = ball_offsets(rng, n, eff.play_mm)
        play_use = ball_offsets(rng, setup.region_q.shape[0], eff.play_mm)
        samples[PLAY_SAMPLE] = float(np.sqrt(np.mean(np.sum(play_cal**2, axis=1))))
    truth = models.get("complete", robot.tool_vector)
    try:
        meas = _measure(setup, truth, dk, noise_pos, noise_rot, play_cal, k)
    except _DRAW_ERRORS as exc:
        reason = f"the drawn robot cannot be measured at the plan: {exc}"
        return DrawResult(index=k, failures=dict.fromkeys(setup.strategies, reason), samples=samples)
    rms: dict[str, float] = {}
    mx: dict[str, float] = {}
    failures: dict[str, str] = {}
    complete: dict[str, Any] = {}

    def identified(strategy: str) -> tuple[str, FloatArray, str]:
        """(model, errors, compensation method) of a strategy."""
        if strategy == "none":
            return "complete", np.zeros(dk.size), "approx"
        if strategy == "classical":
            spec = setup.classical_fit
            assert spec is not None  # built for the strategy
            data = (
                meas
                if heights
                else Measurements(q=meas.q, position=meas.position, rotvec=None, source=meas.source)
            )
            prob = fastfit.problem_of(robot, spec, data)
            return spec.model, _nonlinear(setup, prob, spec, fastfit.first_order(prob, spec)), "exact"
        spec = setup.complete_fit
        assert spec is not None
        if "first" not in complete:  # shared by first-order and nonlinear (both set, or neither)
            prob = fastfit.problem_of(robot, spec, meas)
            complete.update(problem=prob, first=fastfit.first_order(prob, spec))
        if strategy == "first-order":
            return "complete", complete["first"], "approx"
        return "complete", _nonlinear(setup, complete["problem"], spec, complete["first"]), "exact"

    for strategy in setup.strategies:
        try:
            model, dk_hat, method = identified(strategy)
            e = _tcp_errors(setup, models, model, dk_hat, method, dk, play_use)
        except _DRAW_ERRORS as exc:
            failures[strategy] = str(exc)
            continue
        rms[strategy] = float(np.sqrt(np.mean(e**2)))
        mx[strategy] = float(np.max(e))
    return DrawResult(index=k, tcp_rms_mm=rms, tcp_max_mm=mx, failures=failures, samples=samples)


def _measure(
    setup: StudySetup,
    truth: RobotModel,
    dk: FloatArray,
    noise: FloatArray,
    noise_rot: FloatArray | None,
    play: FloatArray | None,
    k: int,
) -> Measurements:
    """What the drawn robot ``dk`` gives at the plan: measured = model + play + sag + noise.

    Poses: the TCP (and plate rotation) at the plan's joints. Heights: the joints at which the drawn
    robot's TCP is on the surface above each plan pose (its exact inverse), and the surface's height with
    the probe's noise; the play and the sag of calibration enter as the height the TCP is off by.
    """
    q = setup.plan_q
    if setup.measure == "heights":
        assert setup.surface_points is not None and setup.surface_mm is not None  # set for heights
        q_touch = truth.inverse_joints(setup.surface_points, dk, q_start=q)
        z = setup.surface_mm + noise[:, 0]
        if setup.sag_calibration is not None:
            z = z + setup.sag_calibration[0][:, 2]
        if play is not None:
            z = z + play[:, 2]
        return Measurements(
            q=np.zeros((0, q.shape[1])),
            position=None,
            rotvec=None,
            source=f"draw {k}",
            heights=Heights(q=q_touch, z=z, source=f"draw {k} heights"),
        )
    sol = truth.forward_pose(q, dk)
    tcp, R = sol.tcp.copy(), sol.R
    if setup.sag_calibration is not None:
        tcp += setup.sag_calibration[0]
        R = rotation_matrix(setup.sag_calibration[1]) @ R
    if play is not None:
        tcp += play
    return Measurements(
        q=q.copy(),
        position=tcp + noise,
        rotvec=rotation_vector(rotation_matrix(noise_rot) @ R) if noise_rot is not None else None,
        source=f"draw {k}",
    )


def _nonlinear(setup: StudySetup, prob: Any, spec: fastfit.FitSpec, start: FloatArray) -> FloatArray:
    if setup.free_set == "identify":
        return fastfit.nonlinear_as_identify(prob, start)
    return fastfit.nonlinear(prob, spec, start)


def _tcp_errors(
    setup: StudySetup,
    models: _Models,
    model: str,
    dk_hat: FloatArray,
    method: str,
    dk: FloatArray,
    play_use: FloatArray | None,
) -> FloatArray:
    """TCP error (mm) of every region pose and tool, shape (T * R,), after compensation by ``model`` with
    ``dk_hat`` on the drawn robot ``dk`` with the effects of use."""
    out = []
    scale = setup.effects.scale
    for t, tool in enumerate(setup.tools):
        x = setup.targets[t]
        q_c = models.get(model, tool).compensate(x, dk_hat, method)  # type: ignore[arg-type]
        reached = models.get("complete", tool).forward_operational(q_c, dk)
        if scale != 1.0:
            reached = reached * scale
        if setup.sag_use is not None:
            reached = reached + setup.sag_use[t]
        if play_use is not None:
            reached = reached + play_use
        out.append(np.linalg.norm(reached - x, axis=1))
    return np.concatenate(out)


def predicted_floor(setup: StudySetup) -> dict[str, float]:
    """The first-order prediction of the ``nonlinear`` strategy's TCP error with the modelled errors only
    (the instrument's noise, the tolerances; no effect), over the setup's region and tools.

    The identified base errors have the covariance of the weighted least squares the identification runs
    (rows weighted by :attr:`StudySetup.fit_sigma_mm` and the angle sigma) under the real per-pose noise:
    ``C = (A^T W A)^-1 A^T W Sigma W A (A^T W A)^-1`` (``A`` the base columns of the rows at the nominal
    robot, ``W`` the weights, ``Sigma`` the real noise); with one sigma for every pose it is
    :func:`pkmcal.planning.criteria.evaluate`'s ``M^-1``. The TCP error of tool ``t`` at a region pose is
    ``G_b (dk_b - dk_b_hat)`` (:func:`pkmcal.planning.criteria.tool_sensitivity`), so its expected square is
    ``trace(G_b C G_b^T)``.

    Returns
    -------
    dict
        ``tcp_rms_mm`` (root of the mean over the region and tools), ``tcp_max_mm`` (the largest 1-sigma
        value of a region pose and tool, as :class:`pkmcal.planning.criteria.PlanQuality`) and
        ``unseen_rms_mm`` (the RMS TCP error of the errors the measurements cannot see, for the
        tolerances' standard deviations, over the region and tools: no plan removes it).

    Raises
    ------
    PkmcalError
        When the plan cannot identify the complete model (too few measurements for its base).
    """
    from pkmcal.identification.linear import triangular_factor
    from pkmcal.planning.criteria import tool_sensitivity

    spec = setup.complete_fit
    if spec is None:
        raise PkmcalError(
            "no predicted floor: the plan's measurements cannot identify the complete model (too few for "
            "its base)"
        )
    meas = fastfit.nominal_measurements(
        setup.robot, setup.plan_q, "complete", spec.use_orientation, setup.surface_mm
    )
    prob = fastfit.problem_of(setup.robot, spec, meas)
    n = prob.layout.size
    J = prob.jacobian(np.zeros(n))
    sig_fit, _, _ = prob.rows()
    sig_true = sig_fit.copy()
    if meas.n_poses:  # the point rows come first (heights: one sigma, the probe's)
        sig_true[: 3 * meas.n_poses] = np.repeat(setup.pose_sigma_mm, 3)
    base = list(spec.base)
    A = J[:, base] / sig_fit[:, None]
    Ainv = np.linalg.pinv(A)  # (A^T W A)^-1 A^T W^(1/2), A already weighted
    K = Ainv * (sig_true / sig_fit)[None, :]
    C = K @ K.T
    truth = as_model(setup.robot, "complete")
    G = tool_sensitivity(truth, setup.region_q, setup.tools)  # (R, T, 3, n)
    Gb = G[..., base]
    var = np.maximum(np.einsum("rtib,bc,rtic->rt", Gb, C, Gb), 0.0)
    # The unseen part: E maps the true errors to what a noise-free identification returns.
    W = triangular_factor(J, 1.0 / sig_fit)
    others = [j for j in range(n) if j not in base]
    E = np.zeros((n, n))
    E[base, base] = 1.0
    if others:
        coef, *_ = np.linalg.lstsq(W[:, base], W[:, others], rcond=None)
        E[np.ix_(base, others)] = coef
    U = G @ ((E - np.eye(n)) * setup.resolved.std)
    unseen = float(np.sqrt(np.einsum("rtin,rtin->", U, U) / (U.shape[0] * U.shape[1])))
    return {
        "tcp_rms_mm": float(np.sqrt(var.mean())),
        "tcp_max_mm": float(np.sqrt(var.max())),
        "unseen_rms_mm": unseen,
    }


#: The type of :func:`run_draws`, what the engine calls.
BatchFunction = Callable[[StudySetup, int, Sequence[int]], list[DrawResult]]

__all__ = [
    "FREE_SETS",
    "MEASURES",
    "PLAY_SAMPLE",
    "STRATEGIES",
    "BatchFunction",
    "StudySetup",
    "build_setup",
    "draw_rng",
    "predicted_floor",
    "run_draws",
]
