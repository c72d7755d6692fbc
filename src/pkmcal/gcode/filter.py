"""The filter: :class:`GcodeFilter`, the parts of :mod:`pkmcal.gcode` put together."""

from __future__ import annotations

from pkmcal.gcode.array import _ArrayPath


class GcodeFilter(_ArrayPath):
    """Streaming G-code rewriter through a pre-distortion ``P`` (see the module docstring).

    Parameters
    ----------
    predistort : callable
        ``P``: program points ``(N, 3)`` (mm) to the points to send ``(N, 3)`` (mm), vectorised; raises
        :class:`PkmcalError` for a point it cannot map (the filter then names the line).
    dialect : Dialect
        The firmware's G-code interpretation (:data:`DIALECTS`).
    tolerance_mm : float
        Largest deviation of the nozzle path from the programmed line between segment ends (mm), at least
        :data:`MIN_TOLERANCE_MM`.
    source : str
        Named in errors (the input file).
    decimals : int
        Decimals of the written X, Y, Z in millimetres (two more in inches).

    Attributes
    ----------
    report : FilterReport
        Counts and figures, complete once :meth:`run` is exhausted.
    """
