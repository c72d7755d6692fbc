"""Bad measurements: the standardised residual of each observation, the flags, and the refits without them.

Part of :func:`pkmcal.identification.workflow.identify` (``--outliers flag | drop | robust``). Pure
computation.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from pkmcal.chi2 import chi2_median
from pkmcal.data import Measurements
from pkmcal.identification.problem import (
    Problem,
)
from pkmcal.identification.result import (
    OutlierMode,
)
from pkmcal.identification.stages import Fit, Spec, build_problem, solve
from pkmcal.params import FloatArray

#: What to do with outlier poses (:data:`pkmcal.identification.result.OUTLIER_MODES`).
Outliers = OutlierMode


#: A pose is flagged when the RMS of its standardised residuals exceeds this many times the typical one.
DEFAULT_OUTLIER_THRESHOLD = 5.0


#: At most this fraction of the poses is flagged as outliers.
MAX_OUTLIER_FRACTION = 0.25


def fit_with_outliers(
    spec: Spec, m: Measurements, outliers: Outliers, threshold: float
) -> tuple[Fit, set[int], FloatArray]:
    """The outlier search and the final fit.

    A first search linearised about the nominal robot gives a provisional set; the fit without it is the
    linearisation point of a second search, which starts without the provisional set. The first-order
    fit about the nominal robot leaves the linearisation error in the residuals (it grows with the
    robot's errors: with 1 mm errors the typical pose was 5-6 sigma, so the limit was 27-31 sigma and a
    0.3 mm blunder went unseen); about the fitted robot the typical pose is at the noise and the limit is
    ``threshold`` sigma.
    """
    flagged0, _ = detect_outliers(spec, m, threshold)
    keep0 = np.array([k for k in range(m.n_observations) if k not in flagged0], dtype=int)
    fit0 = solve(spec, m.select(keep0) if flagged0 else m)
    flagged, stats = detect_outliers(spec, m, threshold, about=fit0, start=frozenset(flagged0))
    keep = np.array([k for k in range(m.n_observations) if k not in flagged], dtype=int)
    # The final fit starts from its own first-order solution (from fit0, a fit that kept out a gross
    # blunder the final fit keeps, the nonlinear iterations diverged in our tests).
    if outliers == "robust":
        return solve(spec, m, loss="huber"), flagged, stats
    if outliers == "drop" and flagged:
        return (fit0 if flagged == flagged0 else solve(spec, m.select(keep))), flagged, stats
    return (fit0 if not flagged0 else solve(spec, m)), flagged, stats


def pose_statistics(problem: Problem, residuals: FloatArray) -> FloatArray:
    """RMS standardised residual of each observation (a pose over its point and orientation rows, a height,
    a distance), shape (n_observations,)."""
    sig, _, owner = problem.rows()
    z = residuals / sig
    n = problem.measurements.n_observations
    sums = np.bincount(owner[owner >= 0], weights=z[owner >= 0] ** 2, minlength=n)
    counts = np.bincount(owner[owner >= 0], minlength=n)
    return np.sqrt(sums / np.maximum(counts, 1))


def residual_rows_per_pose(problem: Problem) -> int:
    """Typical number of measurement rows per observation (3 per point, 3 for an orientation, 1 per height
    or distance)."""
    _, _, owner = problem.rows()
    counts = np.bincount(owner[owner >= 0])
    return int(np.median(counts[counts > 0]))


def typical_statistic(stat: FloatArray, rows_per_pose: int) -> float:
    """The median pose statistic relative to what pure noise gives for an RMS over ``rows_per_pose``
    standardised residuals (``sqrt(median(chi2_k) / k)``), at least 1."""
    k = max(1, rows_per_pose)
    return max(1.0, float(np.median(stat)) / float(np.sqrt(chi2_median(k) / k)))


def flag_poses(stat: FloatArray, threshold: float, rows_per_pose: int = 3) -> set[int]:
    """Poses whose statistic exceeds ``threshold`` times the typical one (:func:`typical_statistic`)."""
    limit = threshold * typical_statistic(stat, rows_per_pose)
    return {int(k) for k in np.nonzero(stat > limit)[0]}


def detect_outliers(
    spec: Spec,
    m: Measurements,
    threshold: float,
    about: Fit | None = None,
    start: frozenset[int] = frozenset(),
) -> tuple[set[int], FloatArray]:
    """Forward search with the first-order fit: drop the worst pose while it is far out, then recheck.

    The first-order fits are linearised about the nominal robot, or about the solution of ``about``. The
    search starts with the poses of ``start`` left out (a provisional set, so that a gross blunder does not
    spoil the first fit); at the end those of them that are no longer far out are taken back once.
    Returns the flagged poses and every pose's statistic from the fit without the flagged ones.
    """
    first = replace(spec, method="first-order")
    flagged: set[int] = set(start)
    cap = int(MAX_OUTLIER_FRACTION * m.n_observations)
    rechecked = False
    full_problem, _, _ = build_problem(spec, m)
    rpp = residual_rows_per_pose(full_problem)
    while True:
        keep = np.array([k for k in range(m.n_observations) if k not in flagged], dtype=int)
        fit = solve(first, m.select(keep), about=about)
        stat = pose_statistics(full_problem, full_problem.residual(fit.theta_for(full_problem)))
        candidates = flag_poses(stat[keep], threshold, rpp)
        if candidates and len(flagged) < cap:
            flagged.add(int(keep[max(candidates, key=lambda c: stat[keep][c])]))
            continue
        limit = threshold * typical_statistic(stat[keep], rpp)
        back = {k for k in flagged & start if stat[k] <= limit}
        if not back or rechecked:
            return flagged, stat
        flagged -= back
        rechecked = True
