"""Generic linear identification: identifiability by pivoted QR and weighted least squares.

Works on any model that provides a sensitivity matrix with named columns (a :class:`ParameterLayout`).
The equations are those of the paper's section II-B:

* the global sensitivity matrix stacks the per-pose matrices, eq. (23): ``dX_G = S_G dk``;
* the base of identifiable parameters comes from a QR decomposition with column pivoting of ``S_G``
  (section II-B, "Identifiability"), here on the weighted matrix with unit-norm columns so that neither the
  units of the rows (mm, rad) nor those of the columns decide the rank;
* the base errors are the weighted least-squares solution of eq. (25), ``dX_G = S_G^b dk^b``, eq. (26).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike

from pkmcal.errors import PkmcalError
from pkmcal.params import FloatArray, ParameterLayout

#: Default rank tolerance on the unit-norm, weighted columns (the residual of a column after projection
#: on the columns already in the base, relative to its own norm): the numerical rank.
DEFAULT_RANK_TOL = 1e-8
#: Rank tolerance of the first-order identification. Away from the nominal geometry (a fixed parameter,
#: for example, tilts the plate at the linearisation point) first-order dependent directions become
#: independent by a hair (residuals of 1e-9 to 1e-7); fitted, they take absurd values. A direction below
#: this tolerance would have a standard deviation a million times that of its column alone.
LINEAR_RANK_TOL = 1e-6
#: Largest standard deviation (internal units) of an identified parameter: a parameter the data determine
#: worse than this (given the others) is reported as poorly determined and left out of the base. Lengths
#: (mm), angles (rad) and dimensionless errors (unit "1": a linear axis's step-distance error).
DEFAULT_MAX_STD = {"mm": 1.0, "rad": float(np.radians(0.1)), "1": 1e-3}


@dataclass(frozen=True)
class Identifiability:
    """Which parameters the data identifies, and what the others are absorbed into.

    Attributes
    ----------
    layout : ParameterLayout
        Layout of the columns of the analysed sensitivity matrix.
    base : tuple of int
        Indices (into ``layout``) of the base of identifiable parameters, in layout order.
    absorbed : dict
        For each parameter outside the base whose column is not zero: ``{base name: coefficient}`` with
        ``column_j = sum_b coefficient_b * column_b``. The identified value of base parameter ``b`` is then
        ``dk_b + sum_j coefficient_bj * dk_j``.
    no_effect : tuple of str
        Parameters whose column is zero: the data cannot see them at all.
    poorly_determined : tuple of str
        Numerically independent parameters left out of the base because the data determine them with a
        standard deviation above ``max_std`` (see :func:`analyse_identifiability`).
    condition_number : float
        Condition number of the weighted base matrix with unit-norm columns.
    singular_values : ndarray, shape (b,)
        Singular values of that matrix.
    """

    layout: ParameterLayout
    base: tuple[int, ...]
    absorbed: dict[str, dict[str, float]]
    no_effect: tuple[str, ...]
    condition_number: float
    singular_values: FloatArray = field(repr=False)
    poorly_determined: tuple[str, ...] = ()

    @property
    def rank(self) -> int:
        """Number of identifiable parameters (the size of the base)."""
        return len(self.base)

    @property
    def base_names(self) -> tuple[str, ...]:
        """Names of the base parameters, in layout order."""
        return tuple(self.layout.names[i] for i in self.base)

    @property
    def unidentifiable(self) -> tuple[str, ...]:
        """Names of the parameters outside the base, in layout order."""
        chosen = set(self.base)
        return tuple(n for i, n in enumerate(self.layout.names) if i not in chosen)

    @property
    def combinations(self) -> dict[str, str]:
        """Readable combination identified in place of each base parameter that absorbs others.

        Keys are base names, values strings such as ``"a2x - b2x"``. Coefficients are in internal units
        (mm, rad); a coefficient of exactly +-1 is written as a sign.
        """
        terms: dict[str, list[tuple[str, float]]] = {}
        for other, coeffs in self.absorbed.items():
            for base_name, c in coeffs.items():
                terms.setdefault(base_name, []).append((other, c))
        out = {}
        for base_name in self.base_names:
            if base_name in terms:
                text = base_name
                for other, c in terms[base_name]:
                    text += " " + _format_term(c, other)
                out[base_name] = text
        return out


def _format_term(c: float, name: str) -> str:
    sign = "-" if c < 0 else "+"
    mag = abs(c)
    if abs(mag - 1.0) < 1e-6:
        return f"{sign} {name}"
    return f"{sign} {mag:.6g}*{name}"


def global_sensitivity(sensitivity: ArrayLike, rows: Sequence[int] | None = None) -> FloatArray:
    """Stack per-pose sensitivity matrices into the global matrix of eq. (23).

    Parameters
    ----------
    sensitivity : array_like, shape (m, n_X, n)
        ``S_C(q_k)`` for the ``m`` configurations.
    rows : sequence of int, optional
        Rows of ``dX`` to keep (for example the position rows only); all rows by default.

    Returns
    -------
    S_G : ndarray, shape (m * len(rows), n)
        Pose-major stacking: the rows of pose 1, then those of pose 2, ...
    """
    S = np.asarray(sensitivity, dtype=float)
    if S.ndim != 3:
        raise PkmcalError(f"sensitivity must have shape (m, n_X, n), got {S.shape}")
    if rows is not None:
        S = S[:, list(rows), :]
    return S.reshape(-1, S.shape[-1])


def analyse_identifiability(
    S_G: ArrayLike,
    layout: ParameterLayout,
    row_sigma: ArrayLike | None = None,
    *,
    priority: Sequence[str] | None = None,
    tol: float = DEFAULT_RANK_TOL,
    max_std: dict[str, float] | None = None,
    combinations: bool = True,
    deferred: Sequence[str] = (),
) -> Identifiability:
    """Find the base of identifiable parameters by QR with column pivoting.

    Parameters
    ----------
    S_G : array_like, shape (M, n)
        Global sensitivity matrix, eq. (23).
    layout : ParameterLayout
        Names and units of the ``n`` columns.
    row_sigma : array_like, shape (M,), optional
        Measurement standard deviation of each row (internal units); rows are divided by it so that mm and
        rad rows are comparable. Unit weights by default.
    priority : sequence of str, optional
        Preferred order in which to take parameters into the base when several choices span the same
        space (the rank does not depend on it). By default the pivot order of the QR decomposition.
    tol : float
        Rank tolerance: a column enters the base when its residual after projection on the columns already
        chosen exceeds ``tol`` times its norm (columns are unit-norm at that point).
    max_std : dict, optional
        ``{"mm": ..., "rad": ...}``: after the rank selection, drop from the base, worst first, every
        parameter whose standard deviation (from the base's covariance, with ``row_sigma`` as the noise)
        exceeds this. Off by default.
    combinations : bool
        Compute the absorbed combinations (``False`` when only the base is wanted).
    deferred : sequence of str
        Parameters taken into the base only after every other (the bed plane's: a bed height that the
        robot's offsets can carry is then reported as absorbed into them, and the base of the robot's own
        parameters is the one without the bed).

    Returns
    -------
    Identifiability
    """
    S = np.asarray(S_G, dtype=float)
    if S.ndim != 2 or S.shape[1] != layout.size:
        raise PkmcalError(f"S_G must have shape (M, {layout.size}), got {S.shape}")
    # Every quantity below depends on the columns only through their inner products, which the triangular
    # factor of the weighted matrix keeps: work on that (n x n) instead of the (M x n) matrix.
    W = triangular_factor(S, _row_weights(S.shape[0], row_sigma), name="S_G")
    return _analyse_factor(
        W, layout, priority=priority, tol=tol, max_std=max_std, combinations=combinations, deferred=deferred
    )


def _analyse_factor(
    W: FloatArray,
    layout: ParameterLayout,
    *,
    priority: Sequence[str] | None,
    tol: float,
    max_std: dict[str, float] | None,
    combinations: bool,
    deferred: Sequence[str] = (),
) -> Identifiability:
    """:func:`analyse_identifiability` on the triangular factor ``W`` of the weighted matrix."""
    norms = np.linalg.norm(W, axis=0)
    ref = norms.max() if norms.size else 0.0
    if ref == 0.0:
        raise PkmcalError("the sensitivity matrix is zero: the data sees no parameter")
    active = norms > 1e-12 * ref
    no_effect = tuple(n for n, a in zip(layout.names, active, strict=True) if not a)
    Wn = np.zeros_like(W)
    Wn[:, active] = W[:, active] / norms[active]

    order = pivot_order(Wn, active)
    if priority is not None:
        pri = [layout.index(p) for p in priority]
        order = [p for p in pri if active[p]] + [p for p in order if p not in pri]
    if deferred:
        late = {layout.index(p) for p in deferred}
        order = [p for p in order if p not in late] + [p for p in order if p in late]

    chosen = _greedy(Wn, order, tol)
    if priority is not None:
        # Taken in the priority's order, a combination the data do not see can pass the tolerance spread
        # over two or three columns; the numerical rank does not depend on the order. The columns the
        # pivoted QR of the chosen set finds dependent (residual below the tolerance) are left out.
        sub = Wn[:, chosen]
        kept = _greedy(sub, pivot_order(sub, np.ones(len(chosen), dtype=bool)), tol)
        chosen = [chosen[k] for k in sorted(kept)]
    poor: list[int] = []
    if max_std is not None and chosen:
        limit = np.array([max_std[u] for u in layout.units])
        keep = sorted(chosen)
        while keep:
            std = np.sqrt(np.diag(covariance_of(W[:, keep])))
            ratio = std / limit[keep]
            worst = int(np.argmax(ratio))
            if ratio[worst] <= 1.0:
                break
            poor.append(keep.pop(worst))
        chosen = keep
    base = tuple(sorted(chosen))

    absorbed = absorbed_combinations(W, layout, base, threshold=1e-8) if combinations else {}
    sv = np.linalg.svd(Wn[:, list(base)], compute_uv=False)
    cond = float(sv[0] / sv[-1]) if sv.size else float("inf")
    return Identifiability(
        layout=layout,
        base=base,
        absorbed=absorbed,
        no_effect=no_effect,
        condition_number=cond,
        singular_values=sv,
        poorly_determined=tuple(layout.names[j] for j in sorted(poor)),
    )


def _greedy(Wn: FloatArray, order: Sequence[int], tol: float) -> list[int]:
    """The columns of ``Wn`` taken in ``order`` whose residual after projection on those already taken is
    above ``tol``: modified Gram-Schmidt (twice, for stability) on the unit-norm columns."""
    basis: list[FloatArray] = []
    chosen: list[int] = []
    for j in order:
        v = Wn[:, j].copy()
        for _ in range(2):
            for b in basis:
                v -= (b @ v) * b
        res = float(np.linalg.norm(v))
        if res > tol:
            basis.append(v / res)
            chosen.append(j)
    return chosen


#: Columns whose residual norms agree to this relative amount count as tied in :func:`pivot_order`.
PIVOT_TIE_TOL = 1e-10


def pivot_order(Wn: FloatArray, active: np.ndarray) -> list[int]:
    """Column order of a QR decomposition with column pivoting, ties broken by the lowest index.

    At each step the column with the largest norm after projection on the columns already taken comes
    next, as in LAPACK's ``geqp3``; columns within :data:`PIVOT_TIE_TOL` of that norm count as tied and
    the first in layout order is taken. Symmetric mechanisms have exactly tied columns (equivalent
    parameters of the three chains), and without the tolerance rounding would decide between them: the
    base would then change with the order of the poses or the blocking of the computation.

    Parameters
    ----------
    Wn : ndarray, shape (k, n)
        Unit-norm columns (or their triangular factor).
    active : ndarray of bool, shape (n,)
        Columns to order (the others, with no effect, are left out).

    Returns
    -------
    list of int
    """
    V = Wn.copy()
    left = [int(j) for j in np.nonzero(active)[0]]
    order: list[int] = []
    while left:
        res = np.linalg.norm(V[:, left], axis=0)
        top = float(res.max())
        if top == 0.0:
            order += left
            break
        j = left[int(np.argmax(res >= top * (1.0 - PIVOT_TIE_TOL)))]
        order.append(j)
        left.remove(j)
        u = V[:, j] / np.linalg.norm(V[:, j])
        for _ in range(2):  # twice, for orthogonality to working precision
            V[:, left] -= np.outer(u, u @ V[:, left])
    return order


def absorbed_combinations(
    W: FloatArray, layout: ParameterLayout, base: tuple[int, ...], threshold: float
) -> dict[str, dict[str, float]]:
    """``{other: {base name: c}}`` with ``column_other ~ sum_b c_b column_b`` (one least-squares solve).

    Coefficients whose contribution (relative to the other column's norm) is below ``threshold`` are left
    out; zero columns are skipped.
    """
    norms = np.linalg.norm(W, axis=0)
    others = [j for j in range(layout.size) if j not in base and norms[j] > 0]
    if not others or not base:
        return {}
    C, *_ = np.linalg.lstsq(W[:, list(base)], W[:, others], rcond=None)
    out: dict[str, dict[str, float]] = {}
    for col, j in enumerate(others):
        contrib = np.abs(C[:, col]) * norms[list(base)] / norms[j]
        out[layout.names[j]] = {
            layout.names[b]: float(C[k, col]) for k, b in enumerate(base) if contrib[k] > threshold
        }
    return out


def covariance_of(A: FloatArray) -> FloatArray:
    """``(A^T A)^-1`` through a QR decomposition of the column-scaled ``A`` (shape (M, b))."""
    cs = np.linalg.norm(A, axis=0)
    R = np.linalg.qr(A / cs, mode="r")
    Rinv = scipy.linalg.solve_triangular(R, np.eye(A.shape[1]))
    return (Rinv @ Rinv.T) / np.outer(cs, cs)


#: Rows per block of :func:`triangular_factor` (a block of the (M, n) matrix is formed at a time).
CHUNK_ROWS = 16384


def _row_weights(n_rows: int, row_sigma: ArrayLike | None) -> FloatArray | None:
    """``1 / row_sigma`` after checking it, or ``None`` for unit weights."""
    if row_sigma is None:
        return None
    sig = np.asarray(row_sigma, dtype=float)
    if sig.shape != (n_rows,):
        raise PkmcalError(f"row_sigma must have shape ({n_rows},), got {sig.shape}")
    if not np.all(sig > 0):
        raise PkmcalError("measurement standard deviations must be positive")
    return 1.0 / sig


def triangular_factor(
    A: FloatArray,
    row_weight: FloatArray | None = None,
    *,
    rhs: FloatArray | None = None,
    name: str = "matrix",
    chunk_rows: int = CHUNK_ROWS,
) -> FloatArray:
    """Triangular factor ``R`` of ``D A`` (``D = diag(row_weight)``), by blocks of rows (TSQR).

    ``R^T R = A^T D^2 A``, so inner products, norms, projections and least-squares solutions of the
    columns are those of ``D A``, without forming the weighted (M, n) matrix or its ``Q``: memory is one
    block of :data:`CHUNK_ROWS` rows. Householder QR of the stacked ``[R; next block]`` keeps the backward
    stability of a QR of the whole matrix (no normal equations, whose condition is squared).

    Parameters
    ----------
    A : ndarray, shape (M, n)
    row_weight : ndarray, shape (M,), optional
        Row weights (the inverse noise standard deviations); unit weights by default.
    rhs : ndarray, shape (M,), optional
        A right-hand side appended as column ``n``: then ``R`` is that of ``D [A, rhs]``, whose first
        ``n`` columns are the factor of ``D A`` and whose last column is ``Q^T D rhs`` (with the norm of
        the part of ``D rhs`` outside the span of ``D A`` in its last row).
    name : str
        Name of ``A`` in the error for non-finite values.

    Returns
    -------
    R : ndarray, shape (min(M, n'), n')
        Upper triangular (``n' = n``, or ``n + 1`` with ``rhs``).
    """
    M, n = A.shape
    width = n + (rhs is not None)
    R = np.zeros((0, width))
    step = max(chunk_rows, 4 * width)
    for start in range(0, M, step):
        stop = min(M, start + step)
        block = np.empty((R.shape[0] + stop - start, width))
        block[: R.shape[0]] = R
        rows = block[R.shape[0] :]
        rows[:, :n] = A[start:stop]
        if rhs is not None:
            rows[:, n] = rhs[start:stop]
        if not np.all(np.isfinite(rows)):
            raise PkmcalError(f"{name} contains non-finite values")
        if row_weight is not None:
            rows *= row_weight[start:stop, None]
        # SciPy's QR asks LAPACK for its blocked workspace: NumPy's takes a minimal one, which on a tall
        # block with threaded BLAS was 10-30 times slower on this project's 2-core benchmark machine.
        (full,) = scipy.linalg.qr(block, mode="r", overwrite_a=True, check_finite=False)
        R = full[: min(full.shape)]
    return R


@dataclass(frozen=True)
class ResidualStats:
    """RMS and maximum absolute value of residuals, per kind of row (internal units)."""

    rms: dict[str, float]
    max_abs: dict[str, float]


def residual_stats(residuals: FloatArray, row_units: Sequence[str]) -> ResidualStats:
    """Residual statistics grouped by row unit (``"mm"`` rows and ``"rad"`` rows)."""
    units = np.asarray(row_units)
    rms: dict[str, float] = {}
    mx: dict[str, float] = {}
    for u in dict.fromkeys(row_units):
        r = residuals[units == u]
        rms[u] = float(np.sqrt(np.mean(r**2)))
        mx[u] = float(np.max(np.abs(r)))
    return ResidualStats(rms=rms, max_abs=mx)


@dataclass(frozen=True)
class LinearIdentification:
    """Result of the weighted least-squares identification of eq. (26).

    Attributes
    ----------
    identifiability : Identifiability
        Rank, base and absorbed combinations.
    base_values : ndarray, shape (b,)
        Identified base errors (internal units), in the order of ``identifiability.base``.
    covariance : ndarray, shape (b, b)
        ``(S_b^T W S_b)^-1`` with ``W`` the inverse noise variances: the covariance of ``base_values`` if
        the stated noise is right.
    sigma0 : float
        A-posteriori standard deviation of unit weight, ``sqrt(r^T W r / (M - b))``; near 1 when the model
        and the stated noise are right.
    residuals_before, residuals_after : ndarray, shape (M,)
        ``dX_G`` and ``dX_G - S_b dk_b`` (internal units).
    row_units : tuple of str
        Unit of each row (``"mm"`` or ``"rad"``).
    """

    identifiability: Identifiability
    base_values: FloatArray
    covariance: FloatArray
    sigma0: float
    residuals_before: FloatArray
    residuals_after: FloatArray
    row_units: tuple[str, ...]

    @property
    def layout(self) -> ParameterLayout:
        """Layout of the full parameter vector."""
        return self.identifiability.layout

    @property
    def base_std(self) -> FloatArray:
        """Standard deviations of the base errors, shape (b,)."""
        return np.sqrt(np.diag(self.covariance))

    def full_vector(self) -> FloatArray:
        """Errors as a full vector, shape (n,): base values in place, zero elsewhere.

        ``S_C @ full_vector()`` equals ``S_C^b @ base_values``, which is what compensation (eq. 30) needs.
        """
        v = np.zeros(self.layout.size)
        v[list(self.identifiability.base)] = self.base_values
        return v

    def value(self, name: str) -> float | None:
        """Identified value of parameter ``name`` (internal units), ``None`` if it is outside the base."""
        i = self.layout.index(name)
        base = self.identifiability.base
        return float(self.base_values[base.index(i)]) if i in base else None

    def std(self, name: str) -> float | None:
        """Standard deviation of parameter ``name`` (internal units), ``None`` if it is outside the base."""
        i = self.layout.index(name)
        base = self.identifiability.base
        return float(self.base_std[base.index(i)]) if i in base else None

    def floor_parameters(self) -> tuple[tuple[int, ...], FloatArray]:
        """``(indices, covariance)`` of the identified parameters, from which the noise floor follows."""
        return self.identifiability.base, self.covariance

    def crb_parameters(self) -> tuple[tuple[int, ...], FloatArray]:
        """``(indices, covariance)`` of every identifiable parameter (for a linear fit, the same)."""
        return self.floor_parameters()

    def stats_before(self) -> ResidualStats:
        """Residual statistics before identification."""
        return residual_stats(self.residuals_before, self.row_units)

    def stats_after(self) -> ResidualStats:
        """Residual statistics after identification."""
        return residual_stats(self.residuals_after, self.row_units)


def solve_on_columns(Raug: FloatArray, columns: Sequence[int]) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The least-squares solution on ``columns`` of the factor ``Raug`` of the weighted ``[S_G, dX_G]``
    (:func:`triangular_factor` with its ``rhs``, so its last column is the right-hand side), eq. (26).

    The columns are scaled to unit norm for a well-conditioned solve (undone on the solution).

    Returns
    -------
    values : ndarray, shape (b,)
        The solution on ``columns`` (internal units).
    R : ndarray, shape (b, b)
        The triangular factor of the scaled columns (for the covariance).
    cs : ndarray, shape (b,)
        The column scales.
    """
    A = Raug[:, list(columns)]
    cs = np.linalg.norm(A, axis=0)
    Q, R = np.linalg.qr(A / cs)
    z = scipy.linalg.solve_triangular(R, Q.T @ Raug[:, -1])
    values: FloatArray = z / cs
    return values, R, cs


def identify_linear(
    S_G: ArrayLike,
    dX_G: ArrayLike,
    layout: ParameterLayout,
    row_sigma: ArrayLike,
    row_units: Sequence[str],
    *,
    priority: Sequence[str] | None = None,
    tol: float = LINEAR_RANK_TOL,
    max_std: dict[str, float] | None = DEFAULT_MAX_STD,
    deferred: Sequence[str] = (),
) -> LinearIdentification:
    """Identify the base errors by weighted least squares, eqs. (23)-(26).

    Parameters
    ----------
    S_G : array_like, shape (M, n)
        Global sensitivity matrix at the nominal geometry.
    dX_G : array_like, shape (M,)
        Measured minus nominal pose components, stacked like ``S_G`` (mm and rad).
    layout : ParameterLayout
        Names and units of the ``n`` columns.
    row_sigma : array_like, shape (M,)
        Measurement noise standard deviation of each row (mm or rad).
    row_units : sequence of str, length M
        ``"mm"`` or ``"rad"`` for each row, for the residual statistics.
    priority, tol, max_std, deferred
        See :func:`analyse_identifiability` (``max_std`` on by default here: a parameter the data cannot
        determine to 1 mm / 0.1 deg is not fitted).

    Returns
    -------
    LinearIdentification
    """
    S = np.asarray(S_G, dtype=float)
    y = np.asarray(dX_G, dtype=float)
    if S.ndim != 2 or S.shape[1] != layout.size:
        raise PkmcalError(f"S_G must have shape (M, {layout.size}), got {S.shape}")
    if y.shape != (S.shape[0],):
        raise PkmcalError(f"dX_G must have shape ({S.shape[0]},), got {y.shape}")
    if not np.all(np.isfinite(y)):
        raise PkmcalError("measured deviations dX_G contain non-finite values")
    if len(row_units) != S.shape[0]:
        raise PkmcalError(f"row_units must have {S.shape[0]} entries, got {len(row_units)}")
    M, n = S.shape
    weight = _row_weights(M, row_sigma)
    if weight is None:
        raise PkmcalError("row_sigma is required: the measurement noise of each row")
    # One pass over the data: the factor of the weighted [S_G, dX_G] gives the identifiability (its first
    # n columns) and the least-squares solution on any set of columns (with its last column).
    Raug = triangular_factor(S, weight, rhs=y, name="S_G")
    ident = _analyse_factor(
        Raug[:, :n], layout, priority=priority, tol=tol, max_std=max_std, combinations=True, deferred=deferred
    )
    b = ident.rank
    numeric = b + len(ident.poorly_determined)
    if M <= numeric:
        raise PkmcalError(
            f"too few measurements: {M} equations for {numeric} identifiable parameters; "
            f"at least {numeric + 1} are needed (more poses, heights or distances, or fewer parameters)"
        )
    base = list(ident.base)
    values, R, cs = solve_on_columns(Raug, base)
    Rinv = scipy.linalg.solve_triangular(R, np.eye(b))
    cov = (Rinv @ Rinv.T) / np.outer(cs, cs)
    full = np.zeros(n)
    full[base] = values
    after = y - S @ full
    sigma0 = float(np.sqrt(np.sum((after * weight) ** 2) / (M - b)))
    return LinearIdentification(
        identifiability=ident,
        base_values=values,
        covariance=cov,
        sigma0=sigma0,
        residuals_before=y.copy(),
        residuals_after=after,
        row_units=tuple(row_units),
    )
