"""What the filter did: :class:`FilterReport`."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class FilterReport:
    """What :class:`GcodeFilter` did (filled as it runs).

    Attributes
    ----------
    lines : int
        Lines read.
    bytes_read : int
        Bytes of the program filtered so far (of the lines read).
    moves : int
        ``G0`` / ``G1`` moves rewritten.
    arcs : int
        ``G2`` / ``G3`` arcs turned into ``G1`` segments.
    cut : int
        Moves and arcs written as more than one segment.
    segments : int
        Move lines written for the rewritten moves and arcs.
    positions : int
        ``G92`` positions rewritten.
    passed : int
        Moves with X, Y or Z passed unchanged because the position was not known (before the first
        absolute move with X, Y and Z, or after homing); :attr:`passed_lines` holds the first of them.
    max_deviation_mm : float
        Largest deviation from linear of the pre-distortion at an accepted segment's midpoint (mm).
    max_shift_mm : float
        Largest pre-distortion ``|P(x) - x|`` at a point of the program (mm).
    evaluations : int
        Points pre-distorted (segment ends and midpoints).
    """

    lines: int = 0
    bytes_read: int = 0
    moves: int = 0
    arcs: int = 0
    cut: int = 0
    segments: int = 0
    positions: int = 0
    passed: int = 0
    passed_lines: list[int] = field(default_factory=list)
    max_deviation_mm: float = 0.0
    max_shift_mm: float = 0.0
    evaluations: int = 0
