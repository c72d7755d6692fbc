"""Cutting: the pre-distortion of a chunk's moves, each halved until the path is within the tolerance."""

from __future__ import annotations

from typing import cast

import numpy as np
from numpy.typing import NDArray

from pkmcal.errors import PkmcalError
from pkmcal.gcode.common import MAX_BISECTIONS, _Item, _Move, _SetPosition
from pkmcal.gcode.parse import _Parse
from pkmcal.params import FloatArray


class _Cutting(_Parse):
    """Cutting: the pre-distortion of a chunk's moves, each halved until the path is within the tolerance."""

    # --------------------------------------------------------------------------- the pre-distortion
    def _evaluate(self, x: FloatArray, lines: FloatArray, what: str) -> FloatArray:
        """``P(x)`` for a batch, or an error naming the line of the first point it cannot map."""
        try:
            out = np.asarray(self._predistort(x), dtype=float)
        except PkmcalError:
            k = self._first_failing(x)
            try:
                self._predistort(x[k : k + 1])
            except PkmcalError as exc:
                raise self._error(
                    int(lines[k]),
                    f"{what} (x, y, z = {', '.join(f'{v:.6g}' for v in x[k])} mm) cannot be pre-distorted: "
                    f"{exc}",
                ) from exc
            raise  # pragma: no cover - a batch failed but none of its points alone
        if out.shape != x.shape or not np.all(np.isfinite(out)):
            bad = int(np.argmax(~np.all(np.isfinite(out), axis=1))) if out.shape == x.shape else 0
            raise self._error(int(lines[bad]), f"the pre-distortion gave no finite point for {what}")
        self.report.evaluations += x.shape[0]
        return out

    def _first_failing(self, x: FloatArray) -> int:
        """Index of a point of ``x`` that ``P`` refuses (``P`` refuses the whole batch): bisection."""
        lo, hi = 0, x.shape[0]
        while hi - lo > 1:
            mid = (lo + hi) // 2
            try:
                self._predistort(x[lo:mid])
            except PkmcalError:
                hi = mid
            else:
                lo = mid
        return lo

    def _predistort_chunk(self, items: list[_Item]) -> None:
        """``P`` at every point of the chunk's moves, then adaptive bisection of their segments."""
        flat: list[list[float]] = []
        lines: list[int] = []
        ia: list[int] = []  # index of each straight piece's start in flat
        tol: list[float] = []
        piece_lines: list[int] = []
        fr0: list[float] = []
        fr1: list[float] = []
        spans: list[tuple[_Move, int, int]] = []
        last: object = None  # the last point added: a started move from it reuses it
        records = [it for it in items if type(it) is not str]
        for it in records:
            if type(it) is _Move:
                pts = it.points
                if it.started and pts[0] is last:
                    first = it.first_point = len(flat) - 1
                    if len(pts) == 2:
                        flat.append(pts[1])
                        lines.append(it.line)
                    else:
                        flat.extend(pts[1:])
                        lines.extend([it.line] * (len(pts) - 1))
                else:
                    first = it.first_point = len(flat)
                    flat.extend(pts)
                    lines.extend([it.line] * len(pts))
                last = pts[-1]
                if it.started:
                    m = len(pts) - 1
                    spans.append((it, len(ia), m))
                    if it.fractions is None:
                        ia.append(first)
                        tol.append(it.tol)
                        piece_lines.append(it.line)
                        fr0.append(0.0)
                        fr1.append(1.0)
                    else:
                        ia.extend(range(first, first + m))
                        tol.extend([it.tol] * m)
                        piece_lines.extend([it.line] * m)
                        fr0.extend(it.fractions[:-1])
                        fr1.extend(it.fractions[1:])
            else:
                sp = cast(_SetPosition, it)
                sp.first_point = len(flat)
                flat.append(sp.point)
                lines.append(sp.line)
                last = sp.point
        if not flat:
            return
        X = np.array(flat, dtype=float)
        L = np.array(lines)
        PX = self._evaluate(X, L, "the point")
        shift = float(np.max(np.linalg.norm(PX - X, axis=1)))
        self.report.max_shift_mm = max(self.report.max_shift_mm, shift)
        PL: list[list[float]] = PX.tolist()
        for it in records:
            if type(it) is _SetPosition:
                it.out_x = PL[it.first_point]
            elif type(it) is _Move and not it.started:
                it.out_x = [PL[it.first_point]]
                it.out_f = [1.0]
        if not ia:
            return
        a = np.array(ia, dtype=np.intp)
        pc, pt, pf = self._bisect(X[a], X[a + 1], PX[a], PX[a + 1], np.array(tol), np.array(piece_lines))
        f0 = np.array(fr0)[pc]
        f = f0 + pt * (np.array(fr1)[pc] - f0)
        offsets = np.concatenate([[0], np.cumsum(np.bincount(pc, minlength=len(ia)))]).tolist()
        FL: list[float] = f.tolist()
        PFL: list[list[float]] = pf.tolist()
        for mv, first, m in spans:
            lo, hi = offsets[first], offsets[first + m]
            mv.out_x = PFL[lo:hi]
            mv.out_f = FL[lo:hi]

    def _bisect(
        self, A: FloatArray, B: FloatArray, PA: FloatArray, PB: FloatArray, tol: FloatArray, line: FloatArray
    ) -> tuple[NDArray[np.intp], FloatArray, FloatArray]:
        """Adaptive bisection of pieces ``A -> B`` (mm) until ``P`` is linear to ``tol`` on each part.

        Returns, sorted by piece then position, each accepted part's piece index, its end's parameter
        ``t`` in (0, 1] along the piece and ``P`` there.
        """
        D = B - A
        seg = np.arange(A.shape[0])
        t0 = np.zeros(seg.size)
        t1 = np.ones(seg.size)
        f0, f1 = PA, PB
        acc_piece: list[NDArray[np.intp]] = []
        acc_t: list[FloatArray] = []
        acc_f: list[FloatArray] = []
        for _ in range(MAX_BISECTIONS + 1):
            if seg.size == 0:
                break
            tm = 0.5 * (t0 + t1)
            xm = A[seg] + tm[:, None] * D[seg]
            fm = self._evaluate(xm, line[seg], "a point along the move")
            dev = np.linalg.norm(fm - 0.5 * (f0 + f1), axis=1)
            ok = dev <= tol[seg]
            if np.any(ok):
                self.report.max_deviation_mm = max(self.report.max_deviation_mm, float(np.max(dev[ok])))
                acc_piece.append(seg[ok])
                acc_t.append(t1[ok])
                acc_f.append(f1[ok])
            bad = ~ok
            seg = np.concatenate([seg[bad], seg[bad]])
            t0, t1 = np.concatenate([t0[bad], tm[bad]]), np.concatenate([tm[bad], t1[bad]])
            f0, f1 = np.concatenate([f0[bad], fm[bad]]), np.concatenate([fm[bad], f1[bad]])
        if seg.size:
            raise self._error(
                int(line[seg[0]]),
                f"the pre-distortion does not become straight along the move after {MAX_BISECTIONS} halvings "
                f"(tolerance {self.tolerance:g} mm): is the move through a singular place of the printer?",
            )
        pc = np.concatenate(acc_piece)
        pt = np.concatenate(acc_t)
        pf = np.concatenate(acc_f)
        order = np.lexsort((pt, pc))
        return pc[order], pt[order], pf[order]
