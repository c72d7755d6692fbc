"""Nonlinear identification: iterated least squares on the exact model (beyond the paper's first order).

The paper identifies with one linear least-squares step at the nominal geometry (eq. 26). Here the exact
model is fitted by ``scipy.optimize.least_squares`` with the analytic Jacobian (the exact sensitivity at
the current geometry), started from the first-order solution.

Which parameters are free. The base of the linear model is not the right set of free parameters for the
exact one: at the nominal geometry (a perfect mechanism, a plate that never turns) some columns of the
sensitivity are exactly dependent, e.g. ``a2x`` and ``b2x`` of the planar mechanism, but the exact model only
has them as first-order equivalents (moving ``A2`` and ``B2`` together is not a symmetry once the plate
turns, because ``B2`` moves in the plate frame). Fitting the linear base with the other parameters held at
nominal therefore cannot fit noiseless data exactly. So the free set is chosen again at the current
geometry: of the numerically independent parameters, those the data determine with a standard deviation
above ``max_std`` (1 mm for lengths, 0.1 deg for angles by default) are dropped one by one, worst first.
With noiseless data (tiny sigma) every parameter that has any effect is freed and the fit is exact; with
real noise the directions the tilt makes only faintly visible are held (at ``hold``: the caller's nominal
or prior value, not a first-order value that noise moved) instead of wandering to absurd values, and the
free ones are refitted without them. The selection is repeated at the solution until it no longer
changes (with a hysteresis, and after a few rounds only removals, so that it always settles).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.optimize
from numpy.typing import ArrayLike

from pkmcal.errors import PkmcalError
from pkmcal.identification.linear import (
    DEFAULT_MAX_STD,
    DEFAULT_RANK_TOL,
    Identifiability,
    LinearIdentification,
    absorbed_combinations,
    analyse_identifiability,
    covariance_of,
    triangular_factor,
)
from pkmcal.params import FloatArray, ParameterLayout

#: Weight (standard deviation, mm or deg) given to rows of noiseless simulated data: weights need a positive
#: sigma, and it must be small enough that every parameter with an effect counts as determined.
NOISELESS_SIGMA = 1e-9
#: Scale of the robust loss, in units of the measurement noise: residuals beyond 3 sigma are down-weighted.
ROBUST_SCALE = 3.0
#: Outer iterations (re-selections of the free set) before giving up.
MAX_OUTER = 8
#: After this many rounds the free set may only shrink, which guarantees that the selection settles.
MONOTONE_AFTER = 3
#: A parameter already free stays free up to this multiple of ``max_std``.
HYSTERESIS = 1.5
#: Tolerances of every least-squares run (``xtol``, ``ftol``, ``gtol`` of SciPy).
FIT_TOL = 1e-12


@dataclass(frozen=True)
class Convergence:
    """How the nonlinear fit ended.

    Attributes
    ----------
    outer_iterations : int
        Number of free-set selections (each followed by a least-squares run).
    evaluations : int
        Residual evaluations, all runs together.
    jacobians : int
        Jacobian evaluations, all runs together.
    cost : float
        Final cost, half the sum of squared weighted residuals.
    status : int
        Status of the last ``least_squares`` run (1-4: converged; see SciPy).
    message : str
        Its message (why it stopped).
    """

    outer_iterations: int
    evaluations: int
    jacobians: int
    cost: float
    status: int
    message: str

    def as_dict(self) -> dict[str, object]:
        """JSON-ready form."""
        return {
            "outer_iterations": self.outer_iterations,
            "evaluations": self.evaluations,
            "jacobians": self.jacobians,
            "cost": self.cost,
            "status": self.status,
            "message": self.message,
        }


@dataclass(frozen=True)
class NonlinearIdentification(LinearIdentification):
    """Result of :func:`identify_nonlinear`: the interface of :class:`LinearIdentification` plus the fit.

    ``identifiability.base`` is the free set at the solution, ``base_values`` the fitted values of those
    parameters (no longer first-order combinations: the values of the exact model), ``covariance`` their
    covariance from the Jacobian at the solution. Parameters outside the free set keep the value in ``dk``.

    ``crb_base`` and ``crb_covariance`` are all the numerically identifiable parameters at the solution
    (before the ``max_std`` pruning) and their covariance: the Cramer-Rao bound of the exact model with
    every parameter the data can see at all. The noise floor (:meth:`floor_parameters`) uses the free set,
    which is what predicts the spread of this estimator; the bound with all parameters says what the held
    ones could cost (for example, positions measured with one tool say almost nothing about the plate
    tilt that a tool change turns into TCP error, and there this bound is metres).
    """

    dk: FloatArray = field(default_factory=lambda: np.zeros(0))
    convergence: Convergence | None = None
    crb_base: tuple[int, ...] = ()
    crb_covariance: FloatArray = field(default_factory=lambda: np.zeros((0, 0)))

    def crb_parameters(self) -> tuple[tuple[int, ...], FloatArray]:
        """``(indices, covariance)`` of every numerically identifiable parameter at the solution."""
        return self.crb_base, self.crb_covariance

    def full_vector(self) -> FloatArray:
        """The identified errors, shape (n,): free parameters fitted, the others at their held value."""
        return self.dk.copy()


def select_free(
    S_w: FloatArray,
    layout: ParameterLayout,
    max_std: dict[str, float],
    *,
    priority: Sequence[str] | None = None,
    tol: float = DEFAULT_RANK_TOL,
    current: tuple[int, ...] = (),
) -> tuple[int, ...]:
    """Free set of the nonlinear fit at one geometry.

    Start from the numerically independent columns (pivoted QR, :func:`analyse_identifiability`), then
    drop, one at a time, the parameter whose standard deviation (from the covariance of the current set,
    relative to its ``max_std``) is the largest, until every parameter left is determined to better than
    ``max_std``.

    Parameters
    ----------
    S_w : ndarray, shape (M, n)
        Weighted Jacobian (rows divided by their noise standard deviation), or its triangular factor
        (:func:`pkmcal.identification.linear.triangular_factor`): the result depends only on ``S_w^T S_w``.
    layout : ParameterLayout
    max_std : dict
        Largest standard deviation (internal units, by unit ``"mm"``/``"rad"``) of a freed parameter.
    priority, tol
        As :func:`analyse_identifiability`.
    current : tuple of int
        The free set so far: its members are dropped only above ``HYSTERESIS`` times ``max_std``, so that
        a parameter near the limit does not flip in and out from one round to the next.

    Returns
    -------
    tuple of int
        Indices of the free parameters, in layout order.
    """
    W = triangular_factor(np.asarray(S_w, dtype=float), name="the weighted Jacobian")
    ident = analyse_identifiability(W, layout, priority=priority, tol=tol, combinations=False)
    free = list(ident.base)
    limit = np.array([max_std[u] for u in layout.units])
    limit[list(current)] *= HYSTERESIS
    while free:
        std = np.sqrt(np.diag(covariance_of(W[:, free])))
        ratio = std / limit[free]
        worst = int(np.argmax(ratio))
        if ratio[worst] <= 1.0:
            break
        del free[worst]
    return tuple(free)


def identify_nonlinear(
    residual: Callable[[FloatArray], FloatArray],
    jacobian: Callable[[FloatArray], FloatArray],
    layout: ParameterLayout,
    row_sigma: ArrayLike,
    row_units: Sequence[str],
    dk_start: ArrayLike,
    *,
    max_std: dict[str, float] | None = None,
    priority: Sequence[str] | None = None,
    tol: float = DEFAULT_RANK_TOL,
    max_evaluations: int | None = None,
    loss: str = "linear",
    progress: Callable[[float], None] | None = None,
    jacobian_owned: bool = False,
    hold: ArrayLike | None = None,
) -> NonlinearIdentification:
    """Fit the exact model to the measurements by iterated weighted least squares.

    Parameters
    ----------
    residual : callable
        ``dk -> measured - predicted``, shape (M,) (mm, rad), for the full error vector ``dk`` (n,).
    jacobian : callable
        ``dk -> d predicted / d dk``, shape (M, n): the exact sensitivity at ``dk``.
    layout : ParameterLayout
    row_sigma : array_like, shape (M,)
        Noise standard deviation of each row.
    row_units : sequence of str, length M
    dk_start : array_like, shape (n,)
        Starting point, normally the first-order solution.
    max_std : dict, optional
        See :func:`select_free`; :data:`DEFAULT_MAX_STD` by default.
    max_evaluations : int, optional
        Residual evaluations allowed to each ``least_squares`` run (SciPy's default by default).
    loss : str
        ``"linear"`` (least squares, Levenberg-Marquardt) or a robust loss of ``least_squares`` such as
        ``"huber"`` (trust-region reflective, ``f_scale`` = :data:`ROBUST_SCALE` weighted units).
    progress : callable, optional
        Called with the fraction done, in [0, 1], after each residual evaluation and at the end (with
        1.0). The number of iterations is not known in advance, so the fraction before the end is an
        estimate (evaluations so far over those plus :data:`PROGRESS_EXPECTED` more); it never decreases.
    jacobian_owned : bool
        ``jacobian`` returns a new array at each call, which may be overwritten: then it is weighted in
        place, which saves one (M, n) copy per evaluation. ``False`` (default): it is left alone.
    hold : array_like, shape (n,), optional
        The value each parameter takes while it is outside the free set (the nominal value 0, or a
        prior's value); ``dk_start`` by default.

    Notes
    -----
    Memory: the Jacobian is held once (plus the copy ``least_squares`` makes); the identifiability, the
    free set and the covariances come from its triangular factor
    (:func:`pkmcal.identification.linear.triangular_factor`), computed by blocks of rows.

    Raises
    ------
    PkmcalError
        When ``least_squares`` stops without converging, the free set keeps changing, or there are no
        more equations than free parameters.
    """
    sig = np.asarray(row_sigma, dtype=float)
    weight = 1.0 / sig
    lim = DEFAULT_MAX_STD if max_std is None else max_std
    start = layout.check_vector(dk_start, "dk_start").astype(float, copy=True)
    held_at = start.copy() if hold is None else layout.check_vector(hold, "hold").astype(float, copy=True)
    dk = start.copy()
    report = _Progress(progress)
    before = residual(np.zeros(layout.size))  # at the nominal geometry, as for the linear fit
    M = before.size
    evaluations = jacobians = 0

    # The Jacobian of the last factor and where it was evaluated: the next least-squares run starts there
    # and asks for it first (handed over, not copied, so that the memory stays one Jacobian plus the
    # copy ``least_squares`` makes).
    last: list[tuple[FloatArray, FloatArray]] = []

    def factor(at: FloatArray) -> FloatArray:
        """Triangular factor of the weighted Jacobian at ``at`` (the (M, n) matrix is kept in ``last``)."""
        J = jacobian(at)
        last.clear()
        last.append((at.copy(), J))
        return triangular_factor(J, weight, name="the Jacobian")

    W = factor(dk)
    free = select_free(W, layout, lim, priority=priority, tol=tol)
    result = None
    rounds = 0
    for rounds in range(1, MAX_OUTER + 1):
        if M <= len(free):
            raise PkmcalError(
                f"too few measurements: {M} equations for {len(free)} free parameters in the nonlinear fit"
            )
        # Parameters outside the free set are held at ``hold``, so that a parameter freed in one round and
        # dropped in the next cannot leave a drifted value behind; what moving them there changes in the
        # prediction is taken up, to first order, by the free ones (a least-squares step on the factor
        # ``W`` of the weighted Jacobian at ``dk``): the run starts near its optimum.
        out = [j for j in range(layout.size) if j not in free and dk[j] != held_at[j]]
        held = held_at.copy()
        held[list(free)] = dk[list(free)]
        if out and free:
            shift = W[:, out] @ (dk[out] - held_at[out])
            held[list(free)] += np.linalg.lstsq(W[:, list(free)], shift, rcond=None)[0]
        dk = held
        result = fit_free(
            residual, jacobian, weight, dk, list(free), max_evaluations, loss, report, jacobian_owned, last
        )
        last.clear()
        evaluations += int(result.nfev)
        jacobians += int(result.njev or 0)
        if result.status <= 0:
            raise PkmcalError(
                f"nonlinear identification did not converge: {result.message} "
                f"(status {result.status}, {result.nfev} evaluations, cost {result.cost:.6g})"
            )
        dk[list(free)] = result.x
        W = factor(dk)
        new_free = select_free(W, layout, lim, priority=priority, tol=tol, current=free)
        if rounds >= MONOTONE_AFTER:
            new_free = tuple(j for j in new_free if j in free)
        if new_free == free:
            last.clear()
            break
        free = new_free
    else:
        raise PkmcalError(
            f"nonlinear identification did not settle on a set of free parameters in {MAX_OUTER} rounds"
        )
    assert result is not None
    idx = list(free)
    # W is the factor of the weighted Jacobian at the final dk (computed for the last selection).
    cov = covariance_of(W[:, idx])
    after = residual(dk)
    ident_all = analyse_identifiability(W, layout, tol=tol, combinations=False)
    ident = _free_identifiability(W, layout, free, ident_all)
    sigma0 = float(np.sqrt(np.sum((after * weight) ** 2) / (M - len(idx))))
    conv = Convergence(
        outer_iterations=rounds,
        evaluations=evaluations,
        jacobians=jacobians,
        cost=float(0.5 * np.sum((after * weight) ** 2)),
        status=int(result.status),
        message=str(result.message),
    )
    report.done()
    return NonlinearIdentification(
        identifiability=ident,
        base_values=dk[idx].copy(),
        covariance=cov,
        sigma0=sigma0,
        residuals_before=before,
        residuals_after=after,
        row_units=tuple(row_units),
        dk=dk,
        convergence=conv,
        crb_base=ident_all.base,
        crb_covariance=covariance_of(W[:, list(ident_all.base)]),
    )


#: Residual evaluations still expected at any time, for the progress estimate of :func:`identify_nonlinear`.
PROGRESS_EXPECTED = 10


class _Progress:
    """Monotone progress estimate from the number of residual evaluations."""

    def __init__(self, callback: Callable[[float], None] | None) -> None:
        self.callback = callback
        self.count = 0
        self.last = 0.0

    def step(self) -> None:
        self.count += 1
        self._send(self.count / (self.count + PROGRESS_EXPECTED))

    def done(self) -> None:
        self._send(1.0)

    def _send(self, fraction: float) -> None:
        if self.callback is not None and fraction >= self.last:
            self.last = fraction
            self.callback(fraction)


def fit_free(
    residual: Callable[[FloatArray], FloatArray],
    jacobian: Callable[[FloatArray], FloatArray],
    weight: FloatArray,
    dk: FloatArray,
    idx: list[int],
    max_evaluations: int | None,
    loss: str = "linear",
    report: _Progress | None = None,
    owned: bool = False,
    known: list[tuple[FloatArray, FloatArray]] | None = None,
) -> scipy.optimize.OptimizeResult:
    """One Levenberg-Marquardt run (a robust ``loss``: trust-region reflective) over the parameters
    ``idx``, the others held at ``dk`` (tolerances :data:`FIT_TOL`, ``x_scale="jac"``); SciPy's result,
    its ``x`` the values of ``idx``. Shared by :func:`identify_nonlinear` and the Monte-Carlo draws
    (:func:`pkmcal.montecarlo.fastfit.nonlinear`).

    ``weight`` is the inverse noise standard deviation of each row; ``owned``: the arrays ``jacobian``
    returns may be overwritten; ``known``: at most one ``(point, jacobian(point))`` already evaluated,
    used (once, then emptied) when the run asks for the Jacobian at that point.
    """
    held = dk.copy()
    every = idx == list(range(dk.size))
    neg_weight = -weight[:, None]

    def full(p: FloatArray) -> FloatArray:
        v = held.copy()
        v[idx] = p
        return v

    def fun(p: FloatArray) -> FloatArray:
        r = residual(full(p)) * weight
        if report is not None:
            report.step()
        return r

    def jac(p: FloatArray) -> FloatArray:
        at = full(p)
        if known and np.array_equal(known[0][0], at):
            J = known[0][1]
            known.clear()
        else:
            if known is not None:
                known.clear()
            J = jacobian(at)
        if every and owned:
            J *= neg_weight
            return J
        if every:
            return np.multiply(J, neg_weight)  # one new array: the caller's is left alone
        sub = J[:, idx]  # already a copy: scale it in place
        sub *= neg_weight
        return sub

    robust = {} if loss == "linear" else {"loss": loss, "f_scale": ROBUST_SCALE}
    try:
        return scipy.optimize.least_squares(
            fun,
            held[idx],
            jac=jac,
            method="lm" if loss == "linear" else "trf",
            x_scale="jac",
            xtol=FIT_TOL,
            ftol=FIT_TOL,
            gtol=FIT_TOL,
            max_nfev=max_evaluations,
            **robust,
        )
    except PkmcalError as exc:
        raise PkmcalError(f"nonlinear identification failed: {exc}") from exc


def _free_identifiability(
    S_w: FloatArray, layout: ParameterLayout, free: tuple[int, ...], numeric: Identifiability
) -> Identifiability:
    """Identifiability record for the free set (combinations to first order at the solution)."""
    norms = np.linalg.norm(S_w, axis=0)
    absorbed = absorbed_combinations(S_w, layout, free, threshold=1e-3)
    Sb = S_w[:, list(free)]
    sv = np.linalg.svd(Sb / norms[list(free)], compute_uv=False)
    return Identifiability(
        layout=layout,
        base=free,
        absorbed=absorbed,
        no_effect=numeric.no_effect,
        condition_number=float(sv[0] / sv[-1]),
        singular_values=sv,
    )
