"""The G-code filter: a printer program rewritten so that its firmware moves the nozzle where it says.

A printer's firmware runs its own kinematic model with its settings; a printer with per-rod errors does not
follow it, and no settings of that model remove the error (``pkmcal export`` reports what is left). For
each point ``x`` of the program, the pre-distortion ``P(x) = firmware.nozzle_of(q*(x), settings)`` is the
point that the firmware turns into the calibration's compensated joints ``q*(x)``
(:func:`pkmcal.predistortion.firmware_predistortion`); fed ``P(x)``, the firmware puts the real nozzle on
``x``. :class:`GcodeFilter` streams a program through ``P``:

* ``G0`` / ``G1`` moves: X, Y and Z are replaced by those of ``P`` (all three, since ``P`` moves every axis
  for a move along one; an axis whose written value does not change is left out, as the program would);
  absolute (``G90``) and relative (``G91``) modes, relative output staying relative (deltas of ``P``
  against the position the firmware holds, so that rounding never accumulates), missing axes modal,
  ``G92`` positions rewritten, inches (``G20``) and millimetres (``G21``), written in the program's units.
* A move is cut where ``P`` is not linear enough between its ends: the firmware moves in a straight line
  between the points it is sent, so the nozzle leaves the programmed line by about
  ``|P(m) - (P(a) + P(b)) / 2|`` at a segment's midpoint ``m``; segments are halved (adaptive bisection,
  vectorised over a chunk of moves) until that deviation is at most the tolerance.
* Arcs ``G2`` / ``G3`` (XY plane, ``I J`` or ``R`` forms, helical with Z) are turned into ``G1`` segments:
  chords whose sagitta is at most half the tolerance, each then cut for ``P`` to the other half.
* Extrusion: amounts pass unchanged; a move cut into segments has its absolute ``E`` interpolated and its
  relative ``E`` split in proportion to length, the total exactly the program's (integer arithmetic on the
  written decimals). ``F`` and every other word of a move stay on its first segment, with its comments.
* Every other line passes byte for byte (comments, temperatures, fans, macros, ``M117`` texts, ...).

The program's position is known from the first absolute move that gives X, Y and Z (or a ``G92`` of all
three), and lost at ``G28`` / ``G29`` / ``G30`` / ``G32`` (the firmware homes or probes to a place of its
own): moves while it is unknown pass unchanged and are counted (:attr:`FilterReport.passed`). See
``docs/gcode.md`` for what is refused and why.

Two paths, one output: :meth:`GcodeFilter.run` takes lines (``str``, one byte per character: decode files
as Latin-1 so that every byte passes unchanged) and reads each with the per-line parser: the reference.
:meth:`GcodeFilter.run_bytes` takes the bytes and reads the plain ``G0`` / ``G1`` lines of slicer output
with array operations (:mod:`pkmcal.gcode_scan`), every other line with the same per-line parser and one
state; it writes the same bytes, several times faster (what ``pkmcal filter-gcode`` runs).

Pure: the filter yields the output; it reads and writes no file.

The package, by concern: :mod:`~pkmcal.gcode.dialect` (the firmware's G-code), :mod:`~pkmcal.gcode.common`
(constants, the records of a chunk, the line syntax, number formatting), and the filter's parts, each a
class of one chain that :class:`GcodeFilter` (:mod:`~pkmcal.gcode.filter`) completes:
:mod:`~pkmcal.gcode.state`, :mod:`~pkmcal.gcode.extrusion`, :mod:`~pkmcal.gcode.words`,
:mod:`~pkmcal.gcode.arcs`, :mod:`~pkmcal.gcode.parse`, :mod:`~pkmcal.gcode.cutting`,
:mod:`~pkmcal.gcode.emit`, :mod:`~pkmcal.gcode.lines` (the per-line path) and :mod:`~pkmcal.gcode.array`
(the array path); :mod:`~pkmcal.gcode.report` (what it did).
"""

from __future__ import annotations

from pkmcal.gcode.common import DEFAULT_DECIMALS, DEFAULT_TOLERANCE_MM, MIN_TOLERANCE_MM
from pkmcal.gcode.dialect import DIALECTS, Dialect, dialect_of
from pkmcal.gcode.filter import GcodeFilter
from pkmcal.gcode.report import FilterReport

__all__ = [
    "DEFAULT_DECIMALS",
    "DEFAULT_TOLERANCE_MM",
    "DIALECTS",
    "MIN_TOLERANCE_MM",
    "Dialect",
    "FilterReport",
    "GcodeFilter",
    "dialect_of",
]
