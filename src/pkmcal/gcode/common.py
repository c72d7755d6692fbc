"""What every part of the filter shares: its constants, the records of a chunk, the regular expressions
of a line, and the number formatting."""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pkmcal import gcode_scan
from pkmcal.params import FloatArray

#: Millimetres per inch (``G20``).
INCH_MM = 25.4


#: Default largest deviation of the nozzle path from the programmed line between segment ends (mm).
DEFAULT_TOLERANCE_MM = 0.005


#: The smallest tolerance accepted (mm): ten times the rounding of the written coordinates.
MIN_TOLERANCE_MM = 0.0005


#: Decimals of the X, Y, Z written in millimetres (two more in inches): rounding at most 5e-5 mm.
DEFAULT_DECIMALS = 4


#: Decimals at least of an E value written for a segment (more if the program wrote more).
E_DECIMALS = 5


#: Lines parsed, pre-distorted and written per chunk: memory stays bounded for any program.
CHUNK_LINES = 20_000


#: Halvings of a segment at most: beyond, the pre-distortion is not smooth there (an error).
MAX_BISECTIONS = 30


#: An arc whose end is farther than this from its circle (radius at the end against the start) is refused:
#: the larger of an absolute (mm) and a relative bound.
ARC_RADIUS_MISMATCH_MM = 0.05


ARC_RADIUS_MISMATCH_RATIO = 1e-3


#: Largest chord angle of an arc (rad), whatever the tolerance.
ARC_MAX_CHORD_RAD = math.pi / 4


#: Largest plausible coordinate (mm).
MAX_ABS_MM = 1e6


#: Two letters side by side in a move's words: a value that is not a number (``Xnan``, ``X inf``).
_GLUED = re.compile(r"[A-Za-z]{2,}")


# ----------------------------------------------------------------------------------------- parsed items
@dataclass(slots=True, eq=False)
class _Move:
    """A move (or an arc's chords) to rewrite: a polyline of program points (mm)."""

    line: int
    indent: str
    cmd: str
    points: list[list[float]]  #: m + 1 points (mm) from the start, or 1: the end only (no known start)
    started: bool
    fractions: list[float] | None  #: m + 1 shares of the move's E at the vertices (None: [0, 1])
    tol: float
    relative: bool
    scale: float
    e_letter: str
    e_text: str | None
    e_relative: bool
    e_start: float | None  #: absolute E position before the move (mm), if known
    e_end: float | None  #: after (mm), if known
    other: str  #: the other words (F, ...), written on the first segment
    comment: str
    eol: str
    first_point: int = 0  #: index of points[0] in the chunk's point array
    out_x: list[list[float]] | None = None  #: K pre-distorted segment ends (mm)
    out_f: list[float] | None = None  #: their E fractions


@dataclass(slots=True, eq=False)
class _SetPosition:
    """A ``G92`` with X, Y and Z known afterwards: rewritten to the pre-distorted position."""

    line: int
    indent: str
    cmd: str
    point: list[float]  #: program position (mm)
    scale: float
    other: str
    comment: str
    eol: str
    first_point: int = 0
    out_x: list[float] | None = None


_Item = str | _Move | _SetPosition


#: A block's cut moves (their indices in the block), the ranges of their segments in the chunk's arrays
#: of segment ends (mm) and E fractions, and those two arrays.
_Cut = tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.int64], FloatArray, FloatArray]


@dataclass(slots=True, eq=False)
class _Block:
    """A run of plain absolute moves read by the fast path, the position known at its start."""

    rows: NDArray[np.int64]  #: the moves' lines in the chunk (0-based)
    lines: NDArray[np.int64]  #: their line numbers
    start: list[float]  #: the program position before the first move (mm): the state's own list
    end: list[float]  #: after the last one: the state's list afterwards
    points: FloatArray  #: (m, 3) the moves' end points (mm)
    scale: float
    e_relative: bool
    e_start: FloatArray  #: (m,) absolute E before each move (mm), NaN where unknown
    e_end: FloatArray  #: after
    first_point: int = 0
    #: the moves cut into segments, the ranges of their segments in the two arrays: ends (mm), E fractions
    cut: _Cut | None = None


_Record = _Move | _SetPosition | _Block


@dataclass(slots=True, eq=False)
class _Chunk:
    """A chunk read by the array path, waiting to be pre-distorted and written."""

    buf: NDArray[np.uint8]
    text: str
    ls: NDArray[np.int64]
    le: NDArray[np.int64]
    ce: NDArray[np.int64]
    scan: gcode_scan.MoveScan
    records: list[tuple[int, _Record]]
    n_lines: int


_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)"


#: The common move line of slicers (upper case, single spaces, F first or last, no parenthesis comment):
#: parsed by one match; any other line goes through the general parser, with the same meaning.
_V = r"([-+.0-9]+)"


_FAST = re.compile(
    rf"(G0?[01])(?: F{_V})?(?: X{_V})?(?: Y{_V})?(?: Z{_V})?(?: E{_V})?(?: F{_V})?((?:[ \t]*;[^\r\n]*)?)"
    r"(\r\n|\n|\r)?\Z"
)


# A command at the start of a line: optional line number, letter, number (leading zeros), optional .n.
_HEAD = re.compile(r"([ \t]*)([Nn][ \t]*\d+[ \t]*)?([GgMm])0*(\d+)(?:\.(\d+))?(?![\d.])")


_WORD = re.compile(r"([A-Za-z])[ \t]*([^A-Za-z \t]*)[ \t]*")


_WORDS = re.compile(r"[ \t]*(?:[A-Za-z][ \t]*[^A-Za-z \t]*[ \t]*)*")


_PAREN = re.compile(r"\([^()]*\)")


_NUMBER = re.compile(_NUM)


_POSITION_LOST = frozenset({"G28", "G29", "G30", "G32"})


_SETTINGS_CHANGED = {
    "G33": "runs the firmware's delta auto-calibration",
    "M665": "sets the firmware's delta geometry",
    "M666": "sets the firmware's endstop adjustments",
}


_AXES = ("X", "Y", "Z")


#: The codes whose lines the per-line parser reads for state (moves, modes, positions) or refuses: a line
#: with another code (or none) passes unchanged and changes nothing (``_inert``).
_STATEFUL = frozenset(
    {"G0", "G1", "G2", "G3", "G92", "G90", "G91", "M82", "M83", "G20", "G21", "G17", "G18", "G19"}
    | _POSITION_LOST
    | set(_SETTINGS_CHANGED)
)


#: Fewest moves in a run for the array path; shorter runs go through the per-line parser.
MIN_BLOCK = 8


_HOST_WORDS = (
    "line numbers (N) and checksums (*) are added by the host that sends a file; filter the file without them"
)


Words = dict[str, tuple[str, str]]


def _maybe_float(text: str, scale: float) -> float | None:
    """``float(text) * scale``, or None for a text that is not a number (an E the filter cannot follow)."""
    try:
        return float(text) * scale
    except ValueError:
        return None


def _decimals(text: str) -> int:
    """Decimals written in a number's text."""
    dot = text.find(".")
    return 0 if dot < 0 else len(text) - dot - 1


def _text(v: float, d: int) -> str:
    """``v`` rounded to ``d`` decimals, without trailing zeros (``-0`` written ``0``)."""
    s = repr(round(v, d) + 0.0)  # the shortest text of the rounded value: its decimals, no more
    if "e" in s:  # below 1e-4: repr writes an exponent, G-code has none
        s = f"{v:.{d}f}".rstrip("0").rstrip(".")
        return "0" if s in ("-0", "") else s
    return s[:-2] if s.endswith(".0") else s


#: The bytes a line that may change the state starts with (blanks, G, M, N): others pass unchanged.
_MAY_READ_STATE = np.zeros(256, dtype=bool)
_MAY_READ_STATE[list(b" \tGgMmNn")] = True


#: Constant words of the array writer.
_CONST = b" X Y Z E\n"


def _inert(line: str) -> bool:
    """Whether :meth:`GcodeFilter._parse` passes ``line`` unchanged without reading or changing any state."""
    m = _HEAD.match(line)
    if m is None:
        return True
    code = f"{m.group(3).upper()}{int(m.group(4))}"
    if (m.group(5) or "").rstrip("0"):
        return code != "G92"
    return code not in _STATEFUL


def _byte_chunks(blocks: Iterable[bytes]) -> Iterator[bytes]:
    """``blocks`` cut into chunks of :data:`CHUNK_LINES` lines (split at ``\\n``), the last one shorter."""
    pending = b""
    for block in blocks:
        pending += block
        nl = np.flatnonzero(np.frombuffer(pending, dtype=np.uint8) == 10)
        cuts = nl[CHUNK_LINES - 1 :: CHUNK_LINES] + 1
        start = 0
        for cut in cuts.tolist():
            yield pending[start:cut]
            start = cut
        pending = pending[start:]
    if pending:
        yield pending


_LINE = re.compile(r"[^\r\n]*(?:\r\n|\r|\n)|[^\r\n]+\Z")


def _text_lines(chunks: Iterable[bytes]) -> Iterator[str]:
    """Lines of byte chunks decoded as Latin-1, split as a text file reader with ``newline=""`` does
    (at ``\\n``, ``\\r\\n`` and ``\\r``), with their line endings."""
    rest = ""
    for chunk in chunks:
        text = rest + chunk.decode("latin-1")
        lines = _LINE.findall(text)
        # The last line may continue in the next chunk (or be a CR whose LF comes next).
        rest = lines.pop() if lines else ""
        if rest.endswith("\n"):
            lines.append(rest)
            rest = ""
        yield from lines
    if rest:
        yield rest
