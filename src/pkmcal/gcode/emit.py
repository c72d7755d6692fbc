"""Writing: the rewritten moves and set positions, absolute or relative to what the firmware holds."""

from __future__ import annotations

from typing import cast

from pkmcal.gcode.common import _AXES, _Item, _Move, _SetPosition, _text
from pkmcal.gcode.cutting import _Cutting


class _Emit(_Cutting):
    """Writing: the rewritten moves and set positions, absolute or relative to what the firmware holds."""

    # --------------------------------------------------------------------------------------- writing
    def _emit(self, items: list[_Item]) -> str:
        out: list[str] = []
        append = out.append
        for it in items:
            if type(it) is str:
                append(it)
            elif type(it) is _Move:
                self._emit_move(it, out)
            else:
                self._emit_position(cast(_SetPosition, it), out)
        return "".join(out)

    def _absolute_words(self, xp: list[float], scale: float) -> str:
        """`` X.. Y.. Z..`` of a point (mm) in the program's units; the firmware then holds it."""
        d = self._decimals_for(scale)
        self._fw_written = (xp, scale)
        return f" X{_text(xp[0] / scale, d)} Y{_text(xp[1] / scale, d)} Z{_text(xp[2] / scale, d)}"

    def _relative_words(self, xp: list[float], scale: float) -> str:
        """`` X.. Y.. Z..`` deltas from the position the firmware holds to ``xp`` (mm), rounded as written
        and added to it, so that rounding never accumulates."""
        fw = self._fw
        if self._fw_written is not None:
            last, s = self._fw_written
            dw = self._decimals_for(s)
            fw[:] = [round(v / s, dw) * s for v in last]
            self._fw_written = None
        d = self._decimals_for(scale)
        unit = 10.0**d
        words = []
        for i in range(3):
            n = round((xp[i] - fw[i]) / scale * unit)
            fw[i] += n / unit * scale
            words.append(f" {_AXES[i]}{_text(n / unit, d)}")
        return "".join(words)

    def _emit_move(self, mv: _Move, out: list[str]) -> None:
        xs = cast(list[list[float]], mv.out_x)
        K = len(xs)
        head = mv.indent + mv.cmd
        if K == 1:
            words = (
                self._relative_words(xs[0], mv.scale)
                if mv.relative
                else self._absolute_words(xs[0], mv.scale)
            )
            e = "" if mv.e_text is None else f" {mv.e_letter}{mv.e_text}"
            out.append(head + words + e + mv.other + mv.comment + mv.eol)
            self.report.segments += 1
            return
        e_words = self._e_split(mv, K)
        sep = mv.eol or "\n"
        for k in range(K):
            words = (
                self._relative_words(xs[k], mv.scale)
                if mv.relative
                else self._absolute_words(xs[k], mv.scale)
            )
            if k == 0:
                out.append(head + words + e_words[0] + mv.other + mv.comment + sep)
            else:
                out.append(head + words + e_words[k] + (mv.eol if k == K - 1 else sep))
        self.report.segments += K
        self.report.cut += 1

    def _emit_position(self, sp: _SetPosition, out: list[str]) -> None:
        words = self._absolute_words(cast(list[float], sp.out_x), sp.scale)
        out.append(sp.indent + sp.cmd + words + sp.other + sp.comment + sp.eol)
