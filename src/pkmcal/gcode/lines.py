"""The per-line path: the reference of the array path."""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Iterator

from pkmcal.gcode import common
from pkmcal.gcode.common import _Item
from pkmcal.gcode.emit import _Emit


class _LinePath(_Emit):
    """The per-line path: the reference of the array path."""

    # ------------------------------------------------------------------------------------ the stream
    def run(self, lines: Iterable[str]) -> Iterator[str]:
        """Filter ``lines`` (each with its line ending), yielding the output text chunk by chunk: the
        per-line path, the reference of :meth:`run_bytes`.

        Raises
        ------
        PkmcalError
            Naming the source and the line: a file that is not text, a move the filter cannot rewrite
            (line numbers or checksums, RepRapFirmware's ``G1 H`` / ``R`` moves, an arc before the position
            is known or outside the XY plane, with missing or inconsistent parameters), a program that
            changes the firmware's delta settings (``G33``, ``M665``, ``M666``), inches for Klipper, a
            point out of reach, absolute extrusion from an unknown E position in a move that is cut.
        """
        return self._run_lines(iter(lines), 0)

    def _run_lines(self, it: Iterator[str], number: int) -> Iterator[str]:
        """The per-line path from line ``number + 1`` on, in chunks of :data:`CHUNK_LINES` lines."""
        while True:
            chunk = list(itertools.islice(it, common.CHUNK_LINES))  # read when called (tests set it)
            if not chunk:
                break
            yield self._chunk_reference(chunk, number)
            number += len(chunk)

    def _chunk_reference(self, chunk: list[str], number: int) -> str:
        """One chunk by the per-line parser (its lines numbered from ``number + 1``)."""
        items: list[_Item] = []
        append = items.append
        parse = self._parse
        for line in chunk:
            number += 1
            append(parse(number, line))
        self.report.lines = number
        self.report.bytes_read += sum(map(len, chunk))
        self._predistort_chunk(items)
        return self._emit(items)
