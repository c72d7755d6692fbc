"""The one exception type of pkmcal."""

from __future__ import annotations


class PkmcalError(Exception):
    """Raised for every failure pkmcal reports to its user.

    Bad input (naming the file, row, column or value and what was expected), a pose that does not exist or
    is singular, a target out of reach, too few measurements for the parameters asked for, and a solver
    that did not converge all raise this type, never return NaN.
    """
