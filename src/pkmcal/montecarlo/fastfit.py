"""The lean identification of one Monte-Carlo draw: what ``identify`` computes, without what a study
does not need.

``pkmcal.identification.workflow.identify`` (validation ``none``) runs an outlier search (two extra
first-order fits), picks the identifiable base and the nonlinear free set by pivoted QR at every call,
checks the expected rank, the sanity warnings and builds the record. A study's draws all share the plan,
the noise model and the nominal robot, so here:

* the base (:func:`structural_base`) is found once, at the nominal robot, by the same first-order
  identification (:func:`pkmcal.identification.linear.identify_linear`: rank tolerance
  ``LINEAR_RANK_TOL``, the ``DEFAULT_MAX_STD`` pruning) on the plan's nominal rows;
* per draw, the first-order step (:func:`first_order`) is identify's: the same rows and residuals
  (:class:`pkmcal.identification.problem.Problem`, its analytic Jacobian at the nominal robot), the same
  weighted triangular factor and column-scaled solve on the base
  (:func:`pkmcal.identification.linear.solve_on_columns`);
* the nonlinear fit (:func:`nonlinear`) is identify's Levenberg-Marquardt run
  (:func:`pkmcal.identification.nonlinear.fit_free`) on the base from the first-order solution, the
  others held at zero, with the exact sensitivity at the current geometry.

Departure from ``identify``: it chooses the nonlinear free set again at the solution (numerically
independent and determined to better than 1 mm / 0.1 deg); here it stays the nominal base. For the rotary
Delta from full poses the two are the same (42 parameters) and the estimates agree to rounding (tested);
for the linear Delta the exact model sees a few null directions faintly away from the nominal geometry
(about 38 free instead of 33, docs/conventions.md), which this fit holds at zero.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pkmcal.data import Heights, Measurements
from pkmcal.errors import PkmcalError
from pkmcal.identification.linear import identify_linear, solve_on_columns, triangular_factor
from pkmcal.identification.nonlinear import fit_free
from pkmcal.identification.problem import Problem
from pkmcal.params import FloatArray
from pkmcal.robots import as_model
from pkmcal.robots.base import Robot
from pkmcal.rotations import rotation_vector


@dataclass(frozen=True)
class FitSpec:
    """One identification of a study: the model, what it uses and its base.

    Attributes
    ----------
    model : str
        The kind's canonical model name.
    use_orientation : bool
        Whether measured plate orientations are used.
    sigma_mm, sigma_rad : float
        The noise the rows are weighted with (identify's ``sigma_mm`` and ``sigma_deg``).
    base : tuple of int
        The identifiable base at the nominal robot (:func:`structural_base`).
    sigma_height_mm : float or None
        The noise of a height (mm) for heights, ``None`` for poses.
    """

    model: str
    use_orientation: bool
    sigma_mm: float
    sigma_rad: float
    base: tuple[int, ...]
    sigma_height_mm: float | None = None


def nominal_measurements(
    robot: Robot, q: FloatArray, model: str, use_orientation: bool, surface_mm: float | None = None
) -> Measurements:
    """What the nominal robot measures at ``q``: its TCP (and plate orientation), noise-free; or, with
    ``surface_mm``, the heights of a surface at that height touched at joints ``q``."""
    qa = np.asarray(q, dtype=float)
    if surface_mm is not None:
        return Measurements(
            q=np.zeros((0, qa.shape[1])),
            position=None,
            rotvec=None,
            source="nominal",
            heights=Heights(q=qa.copy(), z=np.full(qa.shape[0], float(surface_mm)), source="nominal heights"),
        )
    sol = as_model(robot, model).forward_pose(qa)
    return Measurements(
        q=qa.copy(),
        position=sol.tcp,
        rotvec=rotation_vector(sol.R) if use_orientation else None,
        source="nominal",
    )


def structural_base(
    robot: Robot,
    q: FloatArray,
    model: str,
    use_orientation: bool,
    sigma_mm: float,
    sigma_rad: float,
    surface_mm: float | None = None,
) -> FitSpec:
    """The base ``identify``'s first-order step finds for measurements at ``q`` of a robot near nominal
    (heights of the surface ``surface_mm``, with the noise ``sigma_mm``, when given).

    Raises
    ------
    PkmcalError
        For too few measurements for the base.
    """
    meas = nominal_measurements(robot, q, model, use_orientation, surface_mm)
    height = None if surface_mm is None else sigma_mm
    prob = Problem(
        robot, meas, model, use_orientation, None, False, sigma_mm, sigma_rad, sigma_height_mm=height
    )
    zero = np.zeros(prob.layout.size)
    sig, units, _ = prob.rows()
    lin = identify_linear(prob.jacobian(zero), prob.residual(zero), prob.layout, sig, units)
    return FitSpec(
        model=prob.model,
        use_orientation=use_orientation,
        sigma_mm=sigma_mm,
        sigma_rad=sigma_rad,
        base=lin.identifiability.base,
        sigma_height_mm=height,
    )


def problem_of(robot: Robot, spec: FitSpec, measurements: Measurements) -> Problem:
    """The identification problem of ``spec`` for ``measurements`` (base frame, no priors)."""
    return Problem(
        robot,
        measurements,
        spec.model,
        spec.use_orientation,
        None,
        False,
        spec.sigma_mm,
        spec.sigma_rad,
        sigma_height_mm=spec.sigma_height_mm,
    )


def first_order(problem: Problem, spec: FitSpec) -> FloatArray:
    """The paper's single linear step (eq. 26) on the base, at the nominal robot: errors (n,), zero
    outside the base. The same arithmetic as :func:`pkmcal.identification.linear.identify_linear`."""
    n = problem.layout.size
    zero = np.zeros(n)
    sig, _, _ = problem.rows()
    Raug = triangular_factor(problem.jacobian(zero), 1.0 / sig, rhs=problem.residual(zero), name="S_G")
    out = np.zeros(n)
    out[list(spec.base)] = solve_on_columns(Raug, spec.base)[0]
    return out


def nonlinear(
    problem: Problem, spec: FitSpec, start: FloatArray, max_evaluations: int | None = None
) -> FloatArray:
    """The exact model fitted on the base by Levenberg-Marquardt from ``start`` (n,), the other errors
    held at their value in ``start``; errors (n,). The run is identify's own
    (:func:`pkmcal.identification.nonlinear.fit_free`: ``x_scale="jac"``, tolerances 1e-12), on the
    nominal base instead of a free set chosen again.

    (A Gauss-Newton loop with step halving was tried instead: on this machine it was not faster, 0.12-0.44
    s against 0.12-0.20 s at 60 poses, and fell back to this in a third of the fits.)

    Raises
    ------
    PkmcalError
        When the fit does not converge, or a pose cannot be assembled on the way.
    """
    sig, _, _ = problem.rows()
    held = np.asarray(start, dtype=float).copy()
    res = fit_free(problem.residual, problem.jacobian, 1.0 / sig, held, list(spec.base), max_evaluations)
    if res.status <= 0:
        raise PkmcalError(
            f"nonlinear identification did not converge: {res.message} (status {res.status}, "
            f"{res.nfev} evaluations)"
        )
    held[list(spec.base)] = res.x
    return held


def nonlinear_as_identify(problem: Problem, start: FloatArray) -> FloatArray:
    """The nonlinear fit exactly as ``identify`` runs it, free set chosen again at every geometry
    (:func:`pkmcal.identification.nonlinear.identify_nonlinear`), from ``start`` (n,); errors (n,).

    Slower than :func:`nonlinear` (two free-set selections and the record's covariances per draw).
    """
    from pkmcal.identification.nonlinear import identify_nonlinear

    sig, units, _ = problem.rows()
    lay = problem.layout
    # As identify: the first-order base (the parameters ``start`` moves) taken first into the free set, the
    # others held at their nominal value (or their prior's).
    hold = np.array([problem.priors[j].value if j in problem.priors else 0.0 for j in range(lay.size)])
    base = tuple(n for n, v in zip(lay.names, start, strict=True) if v != 0.0)
    try:
        res = identify_nonlinear(
            problem.residual,
            problem.jacobian,
            lay,
            sig,
            units,
            start,
            jacobian_owned=True,
            priority=base,
            hold=hold,
        )
    except PkmcalError as exc:
        raise PkmcalError(f"nonlinear identification failed: {exc}") from exc
    return res.full_vector()


__all__ = [
    "FitSpec",
    "first_order",
    "nominal_measurements",
    "nonlinear",
    "nonlinear_as_identify",
    "problem_of",
    "structural_base",
]
