"""The array path: plain ``G0`` / ``G1`` runs read, pre-distorted, cut and written with array operations
(:mod:`pkmcal.gcode_scan`), the same bytes as the per-line path."""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Iterator
from typing import cast

import numpy as np
from numpy.typing import NDArray

from pkmcal import gcode_scan
from pkmcal.gcode import common
from pkmcal.gcode.common import (
    _CONST,
    _MAY_READ_STATE,
    _Block,
    _byte_chunks,
    _Chunk,
    _Cut,
    _inert,
    _Move,
    _Record,
    _SetPosition,
    _text_lines,
)
from pkmcal.gcode.dialect import _below_bed
from pkmcal.gcode.lines import _LinePath
from pkmcal.params import FloatArray


class _ArrayPath(_LinePath):
    """The array path: plain ``G0`` / ``G1`` runs read, pre-distorted, cut and written with array operations
    (:mod:`pkmcal.gcode_scan`), the same bytes as the per-line path."""

    def run_bytes(self, blocks: Iterable[bytes]) -> Iterator[bytes]:
        """Filter a program given as bytes (blocks of any size), yielding the output bytes chunk by chunk.

        The same output and errors as :meth:`run` on the program's lines (decoded as Latin-1, split at
        LF, CR LF and CR), faster: each chunk's plain ``G0`` / ``G1`` lines are read, mapped and written
        with array operations (:mod:`pkmcal.gcode_scan`), every other line by the per-line parser, with one
        program state. A chunk with a NUL byte goes through the per-line path (which names the
        line), and from a chunk with a lone CR line ending on, the rest of the program does.
        """
        number = 0
        chunks = _byte_chunks(blocks)
        for data in chunks:
            if data.count(b"\r") != data.count(b"\r\n"):  # a lone CR ends lines: the per-line path
                rest = _text_lines(itertools.chain([data], chunks))
                for text in self._run_lines(rest, number):
                    yield text.encode("latin-1")
                return
            if b"\x00" in data:
                lines = list(_text_lines(iter([data])))
                yield self._chunk_reference(lines, number).encode("latin-1")
                return  # pragma: no cover - the NUL byte's line raises
            chunk = self._read_chunk(data, number)
            number += chunk.n_lines
            yield self._write_chunk(chunk)

    # ------------------------------------------------------------------------------- the array path
    def _read_chunk(self, data: bytes, number: int) -> _Chunk:
        """Read one chunk (lines split at ``\\n``, numbered from ``number + 1``), the state carried on.

        Plain moves (:func:`pkmcal.gcode_scan.scan_moves`) in runs that start with the position known, in
        absolute mode, are read as arrays (:class:`_Block`); lines that may change the state go through
        :meth:`_parse` in order between the runs; the rest pass unchanged.
        """
        buf = np.frombuffer(data, dtype=np.uint8)
        ls, le, ce = gcode_scan.line_bounds(buf)
        n_lines = int(ls.size)
        scan = gcode_scan.scan_moves(buf, ls, ce)
        text = data.decode("latin-1")
        lsl: list[int] = ls.tolist()
        lel: list[int] = le.tolist()
        maybe = np.flatnonzero(~scan.fast & _MAY_READ_STATE[buf[ls]]).tolist()
        stateful = [i for i in maybe if not _inert(text[lsl[i] : lel[i]])]
        fidx = np.flatnonzero(scan.fast)
        stops: list[int] = np.searchsorted(fidx, [*stateful, n_lines]).tolist()
        records: list[tuple[int, _Record]] = []
        parse = self._parse
        pos = 0
        for k, stop in zip([*stateful, n_lines], stops, strict=True):
            if stop > pos:
                self._fast_run(fidx[pos:stop], scan, text, lsl, lel, number, records)
                pos = stop
            if k < n_lines:
                item = parse(number + k + 1, text[lsl[k] : lel[k]])
                if type(item) is not str:
                    records.append((k, cast(_Record, item)))
        self.report.lines = number + n_lines
        self.report.bytes_read += len(data)
        return _Chunk(buf, text, ls, le, ce, scan, records, n_lines)

    def _write_chunk(self, chunk: _Chunk) -> bytes:
        """Pre-distort a read chunk exactly as :meth:`_predistort_chunk` does (the same batches) and
        write it."""
        px = self._predistort_records(chunk.records)
        return self._emit_records(
            chunk.buf, chunk.text, chunk.ls, chunk.le, chunk.ce, chunk.scan, chunk.records, px
        )

    def _fast_run(
        self,
        run: NDArray[np.int64],
        scan: gcode_scan.MoveScan,
        text: str,
        lsl: list[int],
        lel: list[int],
        number: int,
        records: list[tuple[int, _Record]],
    ) -> None:
        """Plain moves between two state lines: per line until the position is known, then a block."""
        rows: list[int] = run.tolist()
        i = 0
        n = len(rows)
        parse = self._parse
        while i < n and (n - i < common.MIN_BLOCK or not self._tracking or self._relative):
            k = rows[i]
            item = parse(number + k + 1, text[lsl[k] : lel[k]])
            if type(item) is not str:
                records.append((k, cast(_Record, item)))
            i += 1
        if i < n:
            block = self._block(run[i:], scan, number)
            if block is not None:
                records.append((int(block.rows[0]), block))

    def _block(self, rows: NDArray[np.int64], scan: gcode_scan.MoveScan, number: int) -> _Block | None:
        """The state after plain lines ``rows`` in absolute mode from a known position, and their moves."""
        has = scan.has[rows]
        val = scan.value[rows]
        axes = has[:, :3].any(axis=1)
        scale = self._scale
        moves = rows[axes]
        m = int(moves.size)
        start = cast(list[float], self._prog)
        given = has[axes, :3]
        coords = val[axes, :3] * scale
        points = np.empty((m, 3))
        order = np.arange(m)
        for i in range(3):
            last = np.maximum.accumulate(np.where(given[:, i], order, -1))
            points[:, i] = np.where(last >= 0, coords[np.maximum(last, 0), i], start[i])
        below = points[:, 2] < 0
        if below.any():  # as the per-line path (_target) says it
            k = int(np.argmax(below))
            raise self._error(number + int(moves[k]) + 1, _below_bed(float(points[k, 2])))
        # Extrusion: relative adds in order (cumsum is sequential, as the per-line sum); absolute sets.
        has_e = has[:, 3]
        ev = val[:, 3] * scale
        e0 = self._e
        e_start = e_end = np.full(m, np.nan)
        if self._e_relative:
            if e0 is not None and has_e.any():
                self._e = float(np.cumsum(np.concatenate([[e0], ev[has_e]]))[-1])
        else:
            seen = np.maximum.accumulate(np.where(has_e, np.arange(rows.size), -1))
            after = np.where(seen >= 0, ev[np.maximum(seen, 0)], np.nan if e0 is None else e0)
            before = np.concatenate([[np.nan if e0 is None else e0], after[:-1]])
            e_start, e_end = before[axes], after[axes]
            if has_e.any():
                self._e = float(after[-1])
        if m == 0:
            return None
        self._prog = cast(list[float | None], points[-1].tolist())
        self.report.moves += m
        return _Block(
            moves,
            number + moves + 1,
            start,
            cast(list[float], self._prog),
            points,
            scale,
            self._e_relative,
            e_start,
            e_end,
        )

    def _predistort_records(self, records: list[tuple[int, _Record]]) -> FloatArray | None:
        """:meth:`_predistort_chunk` for records and blocks: the same points in the same order (so the
        same batches of ``P``), the same bisection; returns ``P`` at the chunk's points."""
        parts: list[FloatArray] = []
        line_parts: list[NDArray[np.int64]] = []
        flat: list[list[float]] = []
        lines: list[int] = []
        ia: list[NDArray[np.int64]] = []
        tol: list[FloatArray] = []
        piece_lines: list[NDArray[np.int64]] = []
        fr0: list[FloatArray] = []
        fr1: list[FloatArray] = []
        p_ia: list[int] = []
        p_tol: list[float] = []
        p_lines: list[int] = []
        p_f0: list[float] = []
        p_f1: list[float] = []
        spans: list[tuple[_Move | _Block, int, int]] = []
        n_points = 0
        n_pieces = 0
        last: object = None

        def flush() -> None:
            if flat:
                parts.append(np.array(flat, dtype=float))
                line_parts.append(np.array(lines, dtype=np.int64))
                flat.clear()
                lines.clear()
            if p_ia:
                ia.append(np.array(p_ia, dtype=np.int64))
                tol.append(np.array(p_tol))
                piece_lines.append(np.array(p_lines, dtype=np.int64))
                fr0.append(np.array(p_f0))
                fr1.append(np.array(p_f1))
                for buffer in (p_ia, p_tol, p_lines, p_f0, p_f1):
                    buffer.clear()

        for _, it in records:
            if type(it) is _Block:
                flush()
                m = it.points.shape[0]
                if it.start is last:
                    first = n_points - 1
                    parts.append(it.points)
                    line_parts.append(it.lines)
                    n_points += m
                else:
                    first = n_points
                    parts.append(np.vstack([np.array([it.start], dtype=float), it.points]))
                    line_parts.append(np.concatenate([it.lines[:1], it.lines]))
                    n_points += m + 1
                it.first_point = first
                spans.append((it, n_pieces, m))
                ia.append(first + np.arange(m, dtype=np.int64))
                tol.append(np.full(m, self.tolerance))
                piece_lines.append(it.lines)
                fr0.append(np.zeros(m))
                fr1.append(np.ones(m))
                n_pieces += m
                last = it.end
            elif type(it) is _Move:
                pts = it.points
                if it.started and pts[0] is last:
                    first = it.first_point = n_points - 1
                    flat.extend(pts[1:])
                    lines.extend([it.line] * (len(pts) - 1))
                    n_points += len(pts) - 1
                else:
                    first = it.first_point = n_points
                    flat.extend(pts)
                    lines.extend([it.line] * len(pts))
                    n_points += len(pts)
                last = pts[-1]
                if it.started:
                    m = len(pts) - 1
                    spans.append((it, n_pieces, m))
                    if it.fractions is None:
                        p_ia.append(first)
                        p_tol.append(it.tol)
                        p_lines.append(it.line)
                        p_f0.append(0.0)
                        p_f1.append(1.0)
                        n_pieces += 1
                    else:
                        p_ia.extend(range(first, first + m))
                        p_tol.extend([it.tol] * m)
                        p_lines.extend([it.line] * m)
                        p_f0.extend(it.fractions[:-1])
                        p_f1.extend(it.fractions[1:])
                        n_pieces += m
            else:
                sp = cast(_SetPosition, it)
                sp.first_point = n_points
                flat.append(sp.point)
                lines.append(sp.line)
                n_points += 1
                last = sp.point
        flush()
        if not n_points:
            return None
        X = np.concatenate(parts)
        PX = self._evaluate(X, np.concatenate(line_parts), "the point")
        shift = float(np.max(np.linalg.norm(PX - X, axis=1)))
        self.report.max_shift_mm = max(self.report.max_shift_mm, shift)
        for _, it in records:
            if type(it) is _SetPosition:
                it.out_x = PX[it.first_point].tolist()
            elif type(it) is _Move and not it.started:
                it.out_x = [PX[it.first_point].tolist()]
                it.out_f = [1.0]
        if not n_pieces:
            return PX
        a = np.concatenate(ia)
        pc, pt, pf = self._bisect(
            X[a], X[a + 1], PX[a], PX[a + 1], np.concatenate(tol), np.concatenate(piece_lines)
        )
        f0 = np.concatenate(fr0)[pc]
        f = f0 + pt * (np.concatenate(fr1)[pc] - f0)
        offsets = np.concatenate([[0], np.cumsum(np.bincount(pc, minlength=n_pieces))])
        for rec, p0, m in spans:
            if type(rec) is _Move:
                lo, hi = int(offsets[p0]), int(offsets[p0 + m])
                rec.out_x = pf[lo:hi].tolist()
                rec.out_f = f[lo:hi].tolist()
            else:
                block = cast(_Block, rec)
                counts = np.diff(offsets[p0 : p0 + m + 1])
                cut = np.flatnonzero(counts > 1)
                block.cut = (cut, offsets[p0 + cut], offsets[p0 + cut + 1], pf, f)
        return PX

    def _emit_records(
        self,
        buf: NDArray[np.uint8],
        text: str,
        ls: NDArray[np.int64],
        le: NDArray[np.int64],
        ce: NDArray[np.int64],
        scan: gcode_scan.MoveScan,
        records: list[tuple[int, _Record]],
        px: FloatArray | None,
    ) -> bytes:
        """The chunk's output: every line unchanged but the records' (written by the per-line writer) and
        the blocks' uncut moves (written as arrays), assembled by :func:`pkmcal.gcode_scan.gather`."""
        n_lines = ls.size
        starts = np.zeros((n_lines, 10), dtype=np.int64)
        lengths = np.zeros((n_lines, 10), dtype=np.int64)
        starts[:, 0] = ls
        lengths[:, 0] = le - ls
        extra: list[str] = []
        extra_rows: list[int] = []
        extra_blobs: list[bytes] = []  # cut moves written as arrays, with their sizes and lines
        extra_sizes: list[NDArray[np.int64]] = []
        extra_rows_arr: list[NDArray[np.int64]] = []
        numbers: list[tuple[NDArray[np.uint8], NDArray[np.int64], NDArray[np.int64]]] = []
        uncut_rows: list[NDArray[np.int64]] = []
        for row, it in records:
            if type(it) is _Block:
                px = cast(FloatArray, px)  # a block has points: the chunk was pre-distorted
                m = it.rows.size
                out = px[it.first_point + 1 : it.first_point + 1 + m]
                scale = it.scale
                d = self._decimals_for(scale)
                values: FloatArray = np.asarray(out / scale, dtype=np.float64)
                written = np.all(gcode_scan.formattable(values, d), axis=1)
                cut, lo, hi, pf, pfr = cast(_Cut, it.cut)  # set for every block pre-distorted
                fallback = ~written
                fallback[cut] |= ~self._cut_writable(it, cut, lo, hi, pf, pfr, text, scan)
                written[cut] = False
                quick = np.setdiff1d(cut, np.flatnonzero(fallback))
                if quick.size:
                    at = np.searchsorted(cut, quick)
                    blob, sizes = self._write_cut(
                        it, quick, lo[at], hi[at], pf, pfr, buf, text, ls, le, ce, scan
                    )
                    extra_blobs.append(blob)
                    extra_sizes.append(sizes)
                    extra_rows_arr.append(it.rows[quick])
                for j in np.flatnonzero(fallback).tolist():
                    q = int(np.searchsorted(cut, j))
                    if q < cut.size and cut[q] == j:
                        xs, fs = pf[lo[q] : hi[q]].tolist(), pfr[lo[q] : hi[q]].tolist()
                    else:
                        xs, fs = [out[j].tolist()], [1.0]
                    mv = self._block_move(it, j, text, ls, le, ce, scan, xs, fs)
                    chunk: list[str] = []
                    self._emit_move(mv, chunk)
                    extra.append("".join(chunk))
                    extra_rows.append(int(it.rows[j]))
                    written[j] = False
                numbers.append(gcode_scan.format_fixed(values[written].ravel(), d))
                uncut_rows.append(it.rows[written])
                self.report.segments += int(written.sum())
                self._fw_written = (out[-1].tolist(), scale)
            else:
                chunk = []
                if type(it) is _Move:
                    self._emit_move(it, chunk)
                else:
                    self._emit_position(cast(_SetPosition, it), chunk)
                extra.append("".join(chunk))
                extra_rows.append(row)
        width = gcode_scan.FORMAT_WIDTH
        num_text = (
            np.concatenate([t.reshape(-1) for t, _, _ in numbers]) if numbers else np.zeros(0, np.uint8)
        )
        num_off = np.concatenate([o for _, o, _ in numbers]) if numbers else np.zeros(0, np.int64)
        num_len = np.concatenate([n for _, _, n in numbers]) if numbers else np.zeros(0, np.int64)
        base_num = buf.size
        base_const = base_num + num_text.size
        base_extra = base_const + len(_CONST)
        extra_text = "".join(extra).encode("latin-1")
        src = np.concatenate(
            [buf, num_text, np.frombuffer(_CONST, dtype=np.uint8), np.frombuffer(extra_text, np.uint8)]
            + [np.frombuffer(b, dtype=np.uint8) for b in extra_blobs]
        )
        sizes = np.concatenate([np.array([len(e) for e in extra], dtype=np.int64), *extra_sizes])
        if sizes.size:
            r = np.concatenate([np.array(extra_rows, dtype=np.int64), *extra_rows_arr])
            starts[r, 0] = base_extra + np.cumsum(sizes) - sizes
            lengths[r, 0] = sizes
        if uncut_rows:
            r = np.concatenate(uncut_rows)
            u = r.size
            st = np.empty((u, 10), dtype=np.int64)
            ln = np.empty((u, 10), dtype=np.int64)
            st[:, 0] = ls[r]
            ln[:, 0] = 2
            k = np.arange(3 * u, dtype=np.int64).reshape(u, 3)
            st[:, 1:7:2] = base_const + np.array([0, 2, 4])
            ln[:, 1:7:2] = 2
            st[:, 2:7:2] = base_num + k * width + num_off[k]
            ln[:, 2:7:2] = num_len[k]
            ws, we = scan.word_start[r], scan.word_end[r]
            st[:, 7:9] = ws[:, 3:5]
            ln[:, 7:9] = np.where(scan.has[r, 3:5], we[:, 3:5] - ws[:, 3:5], 0)
            st[:, 9] = scan.comment_start[r]
            ln[:, 9] = le[r] - st[:, 9]
            starts[r] = st
            lengths[r] = ln
        return gcode_scan.gather(src, starts.ravel(), lengths.ravel())

    def _cut_writable(
        self,
        block: _Block,
        cut: NDArray[np.int64],
        lo: NDArray[np.int64],
        hi: NDArray[np.int64],
        pf: FloatArray,
        pfr: FloatArray,
        text: str,
        scan: gcode_scan.MoveScan,
    ) -> NDArray[np.bool_]:
        """Which cut moves :meth:`_write_cut` writes (the others, the per-line writer: it names errors)."""
        ok = np.ones(cut.size, dtype=bool)
        if not cut.size:
            return ok
        d = self._decimals_for(block.scale)
        k = np.repeat(np.arange(cut.size), hi - lo)
        sel = np.concatenate([np.arange(a, b) for a, b in zip(lo.tolist(), hi.tolist(), strict=True)])
        bad = ~np.all(gcode_scan.formattable(pf[sel] / block.scale, d), axis=1)
        ok &= np.bincount(k[bad], minlength=cut.size) == 0
        _, decimals = self._cut_e(block, cut, text, scan)
        dec = np.array(decimals, dtype=np.int64)
        has_e = scan.has[block.rows[cut], 3]
        # The E words: relative, integers of the written decimals exact in float64 (as Python's ints);
        # absolute, from a known position; either way within what format_fixed writes.
        if block.e_relative:
            e = np.abs(scan.value[block.rows[cut], 3])
            ends = np.stack([e, e], axis=1)
            ok &= ~has_e | (e * 10.0**dec < 2.0**52)
        else:
            ends = np.abs(np.stack([block.e_start[cut], block.e_end[cut]], axis=1)) / block.scale
            ok &= ~has_e | np.all(np.isfinite(ends), axis=1)
        for d in np.unique(dec).tolist():
            fits = np.all(gcode_scan.formattable(np.nan_to_num(ends, nan=0.0), d), axis=1)
            ok &= ~has_e | (dec != d) | fits
        return ok

    def _write_cut(
        self,
        block: _Block,
        js: NDArray[np.int64],
        lo: NDArray[np.int64],
        hi: NDArray[np.int64],
        pf: FloatArray,
        pfr: FloatArray,
        buf: NDArray[np.uint8],
        text: str,
        ls: NDArray[np.int64],
        le: NDArray[np.int64],
        ce: NDArray[np.int64],
        scan: gcode_scan.MoveScan,
    ) -> tuple[bytes, NDArray[np.int64]]:
        """Moves ``js`` of a block written as segments (as :meth:`_emit_move` writes them): their text
        and the size of each move's."""
        c = js.size
        counts = hi - lo
        n = int(counts.sum())
        move = np.repeat(np.arange(c), counts)
        begin = np.cumsum(counts) - counts
        seg = np.arange(n) - begin[move] + lo[move]
        first = np.zeros(n, dtype=bool)
        first[begin] = True
        last = np.zeros(n, dtype=bool)
        last[begin + counts - 1] = True
        scale = block.scale
        rows = block.rows[js]
        srow = rows[move]
        coords = gcode_scan.format_fixed((pf[seg] / scale).ravel(), self._decimals_for(scale))
        # E of each segment: relative split in integer units of the written decimals, absolute
        # interpolated (the last segment keeps the program's text).
        _, e_dec = self._cut_e(block, js, text, scan)
        has_e = scan.has[rows, 3]
        dec = np.array(e_dec, dtype=np.int64)
        unit = 10.0 ** dec.astype(np.float64)
        fr = pfr[seg]
        verbatim = np.zeros(n, dtype=bool)
        if block.e_relative:
            total = np.rint(scan.value[rows, 3] * unit)
            upto = np.where(last, total[move], np.rint(total[move] * fr))
            before = np.concatenate([[0.0], upto[:-1]])
            before[first] = 0.0
            amount = upto - before
            e_value = amount / unit[move]
            e_word = has_e[move] & (amount != 0)
        else:
            e0, e1 = block.e_start[js][move], block.e_end[js][move]
            e_value = (e0 + (e1 - e0) * fr) / scale
            e_word = has_e[move] & ~last
            verbatim = has_e[move] & last
            e_value[~e_word] = 0.0
        e_text = np.zeros((n, gcode_scan.FORMAT_WIDTH), dtype=np.uint8)
        e_off = np.zeros(n, dtype=np.int64)
        e_len = np.zeros(n, dtype=np.int64)
        for d in np.unique(dec).tolist():
            at = np.flatnonzero(e_word & (dec[move] == d))
            e_text[at], e_off[at], e_len[at] = gcode_scan.format_fixed(e_value[at], d)
        # Pieces of each segment line: G1, X.., Y.., Z.., E.., (first: F.., comment), line ending.
        width = gcode_scan.FORMAT_WIDTH
        base_c = buf.size
        base_e = base_c + coords[0].size
        base_k = base_e + e_text.size
        src = np.concatenate(
            [buf, coords[0].reshape(-1), e_text.reshape(-1), np.frombuffer(_CONST, dtype=np.uint8)]
        )
        starts = np.zeros((n, 12), dtype=np.int64)
        lengths = np.zeros((n, 12), dtype=np.int64)
        starts[:, 0] = ls[srow]
        lengths[:, 0] = 2
        k = np.arange(3 * n, dtype=np.int64).reshape(-1, 3)
        for i in range(3):
            starts[:, 1 + 2 * i] = base_k + 2 * i
            lengths[:, 1 + 2 * i] = 2
            starts[:, 2 + 2 * i] = base_c + k[:, i] * width + coords[1][k[:, i]]
            lengths[:, 2 + 2 * i] = coords[2][k[:, i]]
        # " E" and the number, or the program's own E word on an absolute move's last segment.
        starts[:, 7] = base_k + _CONST.index(b" E")
        lengths[:, 7] = np.where(e_word, 2, 0)
        starts[:, 8] = base_e + np.arange(n) * width + e_off
        lengths[:, 8] = np.where(e_word, e_len, 0)
        vw = np.flatnonzero(verbatim)
        starts[vw, 8] = scan.word_start[srow[vw], 3]
        lengths[vw, 8] = scan.word_end[srow[vw], 3] - scan.word_start[srow[vw], 3]
        # The other words (F) and the comment on the first segment.
        fs = np.flatnonzero(first & scan.has[srow, 4])
        starts[fs, 9] = scan.word_start[srow[fs], 4]
        lengths[fs, 9] = scan.word_end[srow[fs], 4] - scan.word_start[srow[fs], 4]
        f1 = np.flatnonzero(first)
        starts[f1, 10] = scan.comment_start[srow[f1]]
        lengths[f1, 10] = ce[srow[f1]] - scan.comment_start[srow[f1]]
        # The line's own ending on the last segment; before, the same ending (or LF where it has none).
        eol = le[srow] - ce[srow]
        starts[:, 11] = np.where(last | (eol > 0), ce[srow], base_k + _CONST.index(b"\n"))
        lengths[:, 11] = np.where(last | (eol > 0), eol, 1)
        self.report.segments += n
        self.report.cut += c
        sizes = np.bincount(move, weights=lengths.sum(axis=1), minlength=c).astype(np.int64)
        return gcode_scan.gather(src, starts.ravel(), lengths.ravel()), sizes

    def _block_move(
        self,
        block: _Block,
        j: int,
        text: str,
        ls: NDArray[np.int64],
        le: NDArray[np.int64],
        ce: NDArray[np.int64],
        scan: gcode_scan.MoveScan,
        out_x: list[list[float]],
        out_f: list[float],
    ) -> _Move:
        """Move ``j`` of a block as the per-line parser makes it, with its pre-distorted segments."""
        r = int(block.rows[j])
        has = scan.has[r]
        ws, we = scan.word_start[r], scan.word_end[r]
        e_text = text[int(ws[3]) + 2 : int(we[3])] if has[3] else None
        other = text[int(ws[4]) : int(we[4])] if has[4] else ""
        e0, e1 = float(block.e_start[j]), float(block.e_end[j])
        return _Move(
            int(block.lines[j]),
            "",
            text[int(ls[r]) : int(ls[r]) + 2],
            [],
            True,
            None,
            self.tolerance,
            False,
            block.scale,
            "E",
            e_text,
            block.e_relative,
            None if math.isnan(e0) else e0,
            None if math.isnan(e1) else e1,
            other,
            text[int(scan.comment_start[r]) : int(ce[r])],
            text[int(ce[r]) : int(le[r])],
            out_x=out_x,
            out_f=out_f,
        )
