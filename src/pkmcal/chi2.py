"""The chi-square and chi distributions, from :mod:`scipy.special` alone.

``scipy.stats`` costs about a second of start-up on every command that imports it (2.7 s on the 2-core CI
machine, against 0.7 s for ``scipy.special``), and pkmcal needs only these few functions of it; they are
tested equal to ``scipy.stats.chi2`` and ``scipy.stats.chi`` (``tests/test_chi2.py``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.special
from numpy.typing import ArrayLike, NDArray


def chi2_sf(x: ArrayLike, dof: float) -> NDArray[np.floating[Any]]:
    """P(X > x) for X chi-square with ``dof`` degrees of freedom (``scipy.stats.chi2.sf``)."""
    return np.asarray(scipy.special.chdtrc(dof, np.asarray(x, dtype=float)), dtype=float)


def chi2_cdf(x: ArrayLike, dof: float) -> NDArray[np.floating[Any]]:
    """P(X <= x) for X chi-square with ``dof`` degrees of freedom (``scipy.stats.chi2.cdf``)."""
    return np.asarray(scipy.special.chdtr(dof, np.asarray(x, dtype=float)), dtype=float)


def chi2_median(dof: float) -> float:
    """The median of the chi-square distribution with ``dof`` degrees of freedom."""
    return float(scipy.special.chdtri(dof, 0.5))


def chi_cdf(x: ArrayLike, dof: float) -> NDArray[np.floating[Any]]:
    """P(X <= x) for X = sqrt of a chi-square with ``dof`` degrees of freedom (``scipy.stats.chi.cdf``)."""
    x = np.asarray(x, dtype=float)
    return np.where(x > 0.0, chi2_cdf(np.maximum(x, 0.0) ** 2, dof), 0.0)


def chi_ppf(p: float, dof: float) -> float:
    """The ``p`` quantile of the chi distribution with ``dof`` degrees of freedom (``chi.ppf``)."""
    return float(np.sqrt(scipy.special.chdtri(dof, 1.0 - p)))
