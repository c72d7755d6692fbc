"""The words of a line: numbers checked, targets in millimetres, the position lost and moves passed while it
is."""

from __future__ import annotations

import re

from pkmcal.errors import shown
from pkmcal.gcode.common import _AXES, _NUMBER, MAX_ABS_MM
from pkmcal.gcode.dialect import _below_bed
from pkmcal.gcode.extrusion import _Extrusion


class _Words(_Extrusion):
    """The words of a line: numbers checked, targets in millimetres, the position lost and moves passed while
    it is."""

    def _float(self, number: int, key: str, text: str) -> float:
        """``float(text)``, or an error naming the line and the word (the fast path reads ``[-+.0-9]+``)."""
        try:
            return float(text)
        except ValueError:
            raise self._error(
                number, f"{shown(key + text, quote=False)}: {shown(text)} is not a number"
            ) from None

    def _checked(self, number: int, key: str, text: str) -> str:
        """``text`` if it is a number, else an error naming the line and the word."""
        if _NUMBER.fullmatch(text) is None:
            raise self._error(number, f"{shown(key + text, quote=False)}: {shown(text)} is not a number")
        return text

    @staticmethod
    def _not_a_number(rest: str, at: int) -> str:
        """The message for the word of ``rest`` whose value holds letters from ``at`` on (``Xnan``,
        ``X1nan``, ``X nan``): the word and its value, cut if long."""
        tokens = [(m.start(), m.group()) for m in re.finditer(r"[^ \t]+", rest)]
        k = max(n for n, (start, _) in enumerate(tokens) if start <= at)
        token = tokens[k][1]
        if k > 0 and len(tokens[k - 1][1]) == 1 and tokens[k - 1][1].isalpha():  # "X nan"
            word, value = f"{tokens[k - 1][1]} {token}", token
        else:
            word, value = token, token[1:]
        return f"{shown(word, quote=False)}: {shown(value)} is not a number"

    def _target(self, number: int, axes: tuple[str | None, ...]) -> list[float | None]:
        """Where a move's X, Y, Z words (texts, None where missing) take the program (mm)."""
        target = list(self._prog)
        scale = self._scale
        for i in range(3):
            text = axes[i]
            if text is None:
                continue
            v = self._float(number, _AXES[i], text) * scale
            if abs(v) > MAX_ABS_MM:
                raise self._error(
                    number,
                    f"{shown(_AXES[i] + text, quote=False)} is not a plausible coordinate (at most "
                    f"{MAX_ABS_MM:g} mm)",
                )
            if self._relative:
                p = target[i]
                target[i] = None if p is None else p + v
            else:
                target[i] = v
        z = target[2]
        if z is not None and z < 0:
            raise self._error(number, _below_bed(z))
        return target

    def _lost(self, line: str) -> str:
        self._prog = [None, None, None]
        self._tracking = False
        return line

    def _pass_unknown(self, number: int, line: str, target: list[float | None]) -> str:
        """A move while the position is unknown: passed unchanged; the axes it sets become known."""
        self._prog = target
        self._tracking = False
        self.report.passed += 1
        if len(self.report.passed_lines) < 10:
            self.report.passed_lines.append(number)
        return line
