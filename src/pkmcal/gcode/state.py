"""The filter's state: the program's position, modes and extrusion (parse), the position the firmware holds
(emit), the settings."""

from __future__ import annotations

import math
from collections.abc import Callable

from pkmcal.errors import PkmcalError
from pkmcal.gcode.common import DEFAULT_DECIMALS, DEFAULT_TOLERANCE_MM, MIN_TOLERANCE_MM
from pkmcal.gcode.dialect import Dialect
from pkmcal.gcode.report import FilterReport
from pkmcal.params import FloatArray


class _FilterState:
    """The filter's state: the program's position, modes and extrusion (parse), the position the firmware
    holds (emit), the settings."""

    def __init__(
        self,
        predistort: Callable[[FloatArray], FloatArray],
        dialect: Dialect,
        tolerance_mm: float = DEFAULT_TOLERANCE_MM,
        *,
        source: str = "G-code",
        decimals: int = DEFAULT_DECIMALS,
    ) -> None:
        if not (math.isfinite(tolerance_mm) and tolerance_mm >= MIN_TOLERANCE_MM):
            raise PkmcalError(
                f"the tolerance must be a finite number >= {MIN_TOLERANCE_MM:g} mm (ten times the rounding "
                f"of the written coordinates), got {tolerance_mm:g}"
            )
        if not 2 <= decimals <= 8:
            raise PkmcalError(f"decimals must be between 2 and 8, got {decimals}")
        self._predistort = predistort
        self.dialect = dialect
        self.tolerance = float(tolerance_mm)
        self.source = source
        self.decimals = decimals
        self.report = FilterReport()
        # Program state (parse): millimetres; an axis is None while unknown.
        self._scale = 1.0
        self._relative = False
        self._e_flag = False  # M83 in force (and, for Marlin, G91 after it)
        self._e_relative = False
        self._prog: list[float | None] = [None, None, None]
        self._tracking = False
        self._e: float | None = None
        self._plane = "G17"
        # Firmware state (emit): the position it holds (mm) after the last rewritten line; after an
        # absolute line, kept as (point, scale) and rounded as written when a relative move needs it.
        self._fw = [0.0, 0.0, 0.0]
        self._fw_written: tuple[list[float], float] | None = None

    # --------------------------------------------------------------------------------------- parsing
    def _error(self, number: int, message: str) -> PkmcalError:
        return PkmcalError(f"{self.source}, line {number}: {message}")

    def _decimals_for(self, scale: float) -> int:
        return self.decimals if scale == 1.0 else self.decimals + 2
