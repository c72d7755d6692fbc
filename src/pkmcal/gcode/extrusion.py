"""Extrusion: the E position followed, and the E of a move split over its segments (the total exactly the
program's)."""

from __future__ import annotations

from typing import cast

import numpy as np
from numpy.typing import NDArray

from pkmcal import gcode_scan
from pkmcal.gcode.common import _NUMBER, E_DECIMALS, Words, _Block, _decimals, _Move, _text
from pkmcal.gcode.state import _FilterState


class _Extrusion(_FilterState):
    """Extrusion: the E position followed, and the E of a move split over its segments (the total exactly the
    program's)."""

    def _advance_e(self, v: float | None) -> None:
        """The E position after an E word of ``v`` (mm; None: not a number) in the current mode."""
        if v is None:
            self._e = None
        elif self._e_relative:
            if self._e is not None:
                self._e += v
        else:
            self._e = v

    def _e_value(self, words: Words) -> float | None:
        text = words["E"][1]
        return float(text) * self._scale if _NUMBER.fullmatch(text) else None

    def _cut_e(
        self, block: _Block, js: NDArray[np.int64], text: str, scan: gcode_scan.MoveScan
    ) -> tuple[list[str | None], list[int]]:
        """The E texts of moves ``js`` of a block (None: no E) and the decimals of their split E."""
        texts: list[str | None] = []
        decimals: list[int] = []
        for r in block.rows[js].tolist():
            if scan.has[r, 3]:
                t = text[int(scan.word_start[r, 3]) + 2 : int(scan.word_end[r, 3])]
                texts.append(t)
                decimals.append(max(E_DECIMALS, _decimals(t)))
            else:
                texts.append(None)
                decimals.append(E_DECIMALS)
        return texts, decimals

    def _e_split(self, mv: _Move, K: int) -> list[str]:
        """The E word of each of the K segments (" E..", or "" for none)."""
        if mv.e_text is None:
            return [""] * K
        if _NUMBER.fullmatch(mv.e_text) is None:
            raise self._error(
                mv.line, f"E{mv.e_text} is not a number; the move has to be cut into {K} segments"
            )
        fractions = cast(list[float], mv.out_f)
        d = max(E_DECIMALS, _decimals(mv.e_text))
        unit = 10.0**d
        letter = " " + mv.e_letter
        words = []
        if mv.e_relative:
            total = round(float(mv.e_text) * unit)
            before = 0
            for f in fractions[:-1]:
                upto = round(total * f)
                words.append(letter + _text((upto - before) / unit, d) if upto != before else "")
                before = upto
            rest = total - before
            words.append(letter + _text(rest / unit, d) if rest else "")
            return words
        if mv.e_start is None or mv.e_end is None:
            raise self._error(
                mv.line,
                f"the move is cut into {K} segments but its absolute extrusion E{mv.e_text} starts from an "
                "unknown E position (no G92 E or absolute E before it); add G92 E0 before the first "
                "extrusion, or use relative extrusion (M83)",
            )
        e0, e1, s = mv.e_start, mv.e_end, mv.scale
        for f in fractions[:-1]:
            words.append(letter + _text((e0 + (e1 - e0) * f) / s, d))
        words.append(letter + mv.e_text)
        return words
