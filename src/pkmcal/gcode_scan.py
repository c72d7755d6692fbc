"""Vectorised reading and writing of G-code text for the filter's fast path (:mod:`pkmcal.gcode`).

Pure array functions on the bytes of a chunk of lines (one byte per character, as the filter reads files):

* :func:`line_bounds`: where each line starts, where its text ends and where its line ending ends;
* :func:`scan_moves`: the plain ``G0`` / ``G1`` lines of slicer output (``G1 X12.5 Y-3 E0.0321 F1800``,
  single spaces, words ``X Y Z E F`` each at most once, optionally a ``;`` comment) read all at once: which
  lines they are, their word values (exactly ``float(text)``: integer digits over a power of ten, both
  exact in binary, one correctly rounded division) and where each word's text is;
* :func:`format_fixed`: numbers written with ``d`` decimals, trailing zeros dropped, exactly as
  ``pkmcal.gcode.common._text`` writes them (correct decimal rounding of the binary value; the rare values
  within a few ulps of a rounding tie are written by Python's own formatting);
* :func:`gather`: output text assembled from byte ranges of several sources in one indexing operation.

Any line the scan is not sure of is left to the filter's general per-line parser, which gives every line
its meaning; the scan only has to be right about the lines it accepts.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["LETTERS", "MoveScan", "format_fixed", "formattable", "gather", "line_bounds", "scan_moves"]

IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
ByteArray = NDArray[np.uint8]

#: The words of a scanned move line, in the order of the columns of :class:`MoveScan`.
LETTERS = "XYZEF"
#: Most digits of a scanned number: its digits as an integer stay exact in float64 (below 2**53).
MAX_DIGITS = 15
#: Largest magnitude of a scanned X, Y or Z (in the program's units): larger ones go to the general parser
#: (which checks them against the filter's plausibility bound in either unit).
MAX_SCANNED_COORDINATE = 39_000.0

#: Most bytes of a scanned value (``-1234.56789`` is 11).
MAX_VALUE_BYTES = 15

_CLASS = np.zeros(256, dtype=np.int8)
for _k, _c in enumerate(LETTERS):
    _CLASS[ord(_c)] = 2 + _k
_IS_LETTER = _CLASS >= 2
_OTHER, _DIGIT, _DOT, _MINUS, _PAST = 0, 1, 2, 3, 4
_VALUE_KIND = np.full(256, _OTHER, dtype=np.int8)
_VALUE_KIND[ord("0") : ord("9") + 1] = _DIGIT
_VALUE_KIND[ord(".")] = _DOT
_VALUE_KIND[ord("-")] = _MINUS


def _windows(pad: ByteArray, width: int) -> ByteArray:
    """Row ``i`` is ``pad[i : i + width]`` (a view: rows picked by index are copied, nothing else)."""
    out: ByteArray = np.lib.stride_tricks.sliding_window_view(pad, width)
    return out


_POW10 = 10 ** np.arange(19, dtype=np.int64)
#: Powers of ten as floats, each exact (10**22 is the largest power of ten a float64 holds exactly).
_POW10F = np.array([float(10**k) for k in range(23)])


def line_bounds(buf: ByteArray) -> tuple[IntArray, IntArray, IntArray]:
    """Lines of ``buf`` split at ``\\n`` (a ``\\r`` before it belongs to the line ending).

    Returns
    -------
    starts, ends, text_ends : ndarray of int, shape (L,)
        Offset of each line's first byte, of the byte after its line ending, and of its line ending
        (``\\r\\n`` or ``\\n``; ``text_ends == ends`` for a last line without one).
    """
    n = buf.size
    nl = np.flatnonzero(buf == 10)
    ends = nl + 1
    if n and (nl.size == 0 or nl[-1] != n - 1):
        ends = np.append(ends, n)
    starts = np.empty_like(ends)
    if ends.size:
        starts[0] = 0
        starts[1:] = ends[:-1]
    has_nl = np.zeros(ends.size, dtype=bool)
    has_nl[: nl.size] = True
    text_ends = ends - has_nl
    cr = np.zeros(ends.size, dtype=bool)
    nonempty = text_ends > starts
    cr[nonempty] = buf[text_ends[nonempty] - 1] == 13
    text_ends = text_ends - (cr & has_nl)
    return starts.astype(np.int64), ends.astype(np.int64), text_ends.astype(np.int64)


@dataclass(frozen=True)
class MoveScan:
    """The plain ``G0`` / ``G1`` lines of a chunk (see :func:`scan_moves`).

    Attributes
    ----------
    fast : ndarray of bool, shape (L,)
        Lines read here.
    has : ndarray of bool, shape (L, 5)
        Which of the words ``X Y Z E F`` (:data:`LETTERS`) each line has.
    value : ndarray of float, shape (L, 5)
        Their values in the program's units (``F``'s is not read: its text passes unchanged).
    word_start, word_end : ndarray of int, shape (L, 5)
        Byte range of each word's text with the space before it (`` E0.5``).
    comment_start : ndarray of int, shape (L,)
        Where the comment (with the blanks before its ``;``) begins, or the line's text end.
    """

    fast: BoolArray
    has: BoolArray
    value: NDArray[np.float64]
    word_start: IntArray
    word_end: IntArray
    comment_start: IntArray


def scan_moves(buf: ByteArray, starts: IntArray, text_ends: IntArray) -> MoveScan:
    """Read the plain ``G0`` / ``G1`` lines of a chunk at once.

    A line is read when it is ``G0`` or ``G1`` (upper case, first on the line) followed by nothing or by
    words each one space before it, letters among ``X Y Z E F``, each at most once, values of the form
    ``[-]digits[.digits]`` or ``[-].digits`` (at most :data:`MAX_VALUE_BYTES` characters, at most
    :data:`MAX_DIGITS` digits; X, Y, Z at most :data:`MAX_SCANNED_COORDINATE`), then optionally blanks,
    ``;`` and a comment (for a line with X, Y or Z and a comment, the words in the order ``F X Y Z E F``, as
    the filter's one-match parser reads them). Every other line is ``fast = False``.

    The words are found as a space followed by one of the letters; each word's value is read in a small
    window of bytes after its letter; a line is accepted when its words tile its text exactly (each value
    ends where the next word's space or the comment begins), so that no other byte can hide in it.

    Parameters
    ----------
    buf : ndarray of uint8, shape (n,)
        The chunk's bytes.
    starts, text_ends : ndarray of int, shape (L,)
        From :func:`line_bounds`.
    """
    n = buf.size
    L = starts.size
    pad = np.zeros(n + MAX_VALUE_BYTES + 4, dtype=np.uint8)
    pad[:n] = buf
    length = text_ends - starts
    b1, b2 = pad[starts + 1], pad[starts + 2]
    cand = (length >= 2) & (pad[starts] == ord("G")) & ((b1 == ord("0")) | (b1 == ord("1")))
    cand &= (length == 2) | (b2 == ord(" "))
    # Comments: the first ';' of a candidate line; the blanks before it belong to the comment.
    comment_start = text_ends.copy()
    semi = np.flatnonzero(buf == ord(";"))
    if semi.size:
        semi_line = np.searchsorted(starts, semi, side="right") - 1
        first, at = np.unique(semi_line, return_index=True)
        keep = cand[first]
        first, pos = first[keep], semi[at[keep]]
        back = pos[:, None] - 1 - np.arange(16)[None, :]
        blank = (pad[back] == ord(" ")) | (pad[back] == ord("\t"))
        run = np.cumprod(blank, axis=1).sum(axis=1)
        ws = pos - run
        for i in np.flatnonzero(run == 16).tolist():  # a long run of blanks: walk it
            while pad[ws[i] - 1] in (ord(" "), ord("\t")):
                ws[i] -= 1
        comment_start[first] = np.maximum(ws, starts[first] + 2)
    # Words: a space then a letter, inside a candidate line's text before its comment.
    is_letter = _IS_LETTER[pad[1 : n + 1]] & (buf == ord(" "))
    lp = np.flatnonzero(is_letter) + 1
    wline = np.searchsorted(starts, lp, side="right") - 1
    inside = cand[wline] & (lp < comment_start[wline])
    lp, wline = lp[inside], wline[inside]
    W = lp.size
    letter = _CLASS[buf[lp]].astype(np.int64) - 2
    # The words tile the text: each value runs to the next word's space, the last one to the comment.
    same = np.zeros(W, dtype=bool)
    same[:-1] = wline[1:] == wline[:-1]
    follow = np.where(same, np.append(lp[1:], 0) - 1, comment_start[wline])
    wend = follow
    vlen = follow - lp - 1
    first_word = np.ones(W, dtype=bool)
    first_word[1:] = ~same[:-1]
    bad_word = (vlen < 1) | (vlen > MAX_VALUE_BYTES) | (first_word & (lp != starts[wline] + 3))
    key = wline * 5 + letter
    bad_word |= np.bincount(key, minlength=5 * L)[key] > 1  # each letter at most once per line
    # Each value in a window of bytes after its letter: digits, at most one dot, a minus first.
    width = int(min(MAX_VALUE_BYTES, vlen.max(initial=1)))
    win = np.ascontiguousarray(_windows(pad, MAX_VALUE_BYTES)[lp + 1, :width].T)  # (width, W)
    past = np.arange(width)[:, None] >= vlen[None, :]
    kind = np.where(past, np.int8(_PAST), _VALUE_KIND[win])
    bad_word |= np.any(kind == _OTHER, axis=0) | np.any(kind[1:] == _MINUS, axis=0)
    is_dot = kind == _DOT
    ndot = is_dot.sum(axis=0)
    negative = kind[0] == _MINUS
    nd = vlen - ndot - negative
    bad_word |= (nd < 1) | (nd > MAX_DIGITS) | (ndot > 1)
    # Values: the digits as an integer (exact), over 10**(digits after the dot): float(text) exactly.
    is_digit = kind == _DIGIT
    mantissa = np.zeros(W)
    for c in range(width):  # Horner over the columns, each an integer below 1e15: exact
        mantissa = np.where(is_digit[c], mantissa * 10.0 + (win[c] - 48.0), mantissa)
    dot_at = np.argmax(is_dot, axis=0)
    frac = np.where(ndot > 0, vlen - dot_at - 1, 0)
    value = mantissa / _POW10F[np.clip(frac, 0, 22)]
    value[negative] = -value[negative]
    bad_word |= (letter < 3) & ~(np.abs(value) <= MAX_SCANNED_COORDINATE)
    # With a comment, a move's words must come in the one-match parser's order (F X Y Z E F).
    rank_of = np.where(letter == 4, np.where(first_word, -1, 4), letter)
    bad_order = np.zeros(W, dtype=bool)
    bad_order[1:] = same[:-1] & (rank_of[1:] <= rank_of[:-1])
    bad_line = np.zeros(L, dtype=bool)
    bad_line[wline[bad_word]] = True
    # A candidate with text but no word (``G1 Q5``, ``G1 X``) is not read either.
    words_in = np.bincount(wline, minlength=L)
    bad_line |= (words_in == 0) & (comment_start > starts + 2)
    order_lines = np.zeros(L, dtype=bool)
    order_lines[wline[bad_order]] = True
    axes_lines = np.zeros(L, dtype=bool)
    axes_lines[wline[letter < 3]] = True
    bad_line |= order_lines & axes_lines & (comment_start < text_ends)
    fast = cand & ~bad_line
    has = np.zeros(L * 5, dtype=bool)
    val = np.zeros(L * 5)
    w_start = np.zeros(L * 5, dtype=np.int64)
    w_end = np.zeros(L * 5, dtype=np.int64)
    keep = fast[wline]
    at = key[keep]
    has[at] = True
    val[at] = value[keep]
    w_start[at] = lp[keep] - 1
    w_end[at] = wend[keep]
    shape = (L, 5)
    return MoveScan(
        fast, has.reshape(shape), val.reshape(shape), w_start.reshape(shape), w_end.reshape(shape),
        comment_start,
    )  # fmt: skip


def _digit_table(n: int, prefix: bytes = b"") -> NDArray[np.uint32]:
    """``prefix`` and the ``n`` zero-padded digits of each of 0 .. 10**n - 1, as 4-byte words."""
    g = np.arange(10**n)
    cols = [np.full(g.size, c, dtype=np.uint8) for c in prefix]
    cols += [((g // 10 ** (n - 1 - i)) % 10 + 48).astype(np.uint8) for i in range(n)]
    cols += [np.zeros(g.size, dtype=np.uint8)] * (4 - len(cols))
    table: NDArray[np.uint32] = np.ascontiguousarray(np.stack(cols, axis=1)).view(np.uint32).ravel()
    return table


def _trailing_zeros(n: int) -> IntArray:
    """Trailing zeros of the ``n`` zero-padded digits of each of 0 .. 10**n - 1 (``n`` for 0)."""
    g = np.arange(10**n)
    tz = np.zeros(g.size, dtype=np.int64)
    for i in range(1, n + 1):
        tz += g % 10**i == 0
    return tz


_DIGITS4 = _digit_table(4)  # "dddd"
_DOT_DIGITS3 = _digit_table(3, b".")  # ".ddd"
_DIGITS1 = _digit_table(1)  # "d"
_TRAILING4 = _trailing_zeros(4)
_TRAILING3 = _trailing_zeros(3)
#: Largest magnitude :func:`format_fixed` writes: 8 digits before the dot.
MAX_FORMATTED = 1e8
#: Bytes of a number's row in :func:`format_fixed`: sign and 8 digits, the dot, 8 decimals (and padding).
FORMAT_WIDTH = 24


def formattable(values: NDArray[np.floating[Any]], decimals: int) -> BoolArray:
    """Which ``values`` :func:`format_fixed` writes with ``decimals`` decimals: at most 8 decimals, 8 digits
    before the dot, 15 significant digits (below, the shortest text of the rounded value has its decimals)."""
    bound = min(MAX_FORMATTED, 10.0 ** (15 - decimals)) if decimals <= 8 else 0.0
    ok: BoolArray = np.abs(values) < bound
    return ok


def format_fixed(values: NDArray[np.floating[Any]], decimals: int) -> tuple[ByteArray, IntArray, IntArray]:
    """Numbers as text with ``decimals`` decimals, trailing zeros and a trailing dot dropped, ``-0`` as ``0``.

    The text is that of the value correctly rounded to ``decimals`` decimals (as Python's ``f"{v:.4f}"``
    and ``round(v, 4)``): ``v * 10**d`` rounded to an integer, except for values within a few ulps of a
    rounding tie, which Python rounds. Digits come four at a time from a table.

    Parameters
    ----------
    values : ndarray of float, shape (n,)
        Finite numbers that are :func:`formattable`.
    decimals : int
        Decimals (0 to 8).

    Returns
    -------
    text : ndarray of uint8, shape (n, FORMAT_WIDTH)
        Row ``i`` holds number ``i`` at bytes ``offset[i] : offset[i] + length[i]``.
    offset, length : ndarray of int, shape (n,)
    """
    v = np.asarray(values, dtype=np.float64)
    d = int(decimals)
    if not np.all(formattable(v, d)):
        raise ValueError(f"format_fixed cannot write these values with {d} decimals")
    y = v * _POW10F[d]
    r = np.rint(y)
    near_tie = np.abs(np.abs(y - np.trunc(y)) - 0.5) <= 4 * np.spacing(np.abs(y))
    a = np.abs(r)
    for i in np.flatnonzero(near_tie).tolist():
        s = f"{v[i]:.{d}f}"
        a[i] = float(s.replace(".", "").replace("-", ""))
        r[i] = -a[i] if s.startswith("-") else a[i]
    neg = r < 0
    # Integer part and decimals (float arithmetic on integers below 1e15: every step exact).
    ip = np.floor(a / _POW10F[d])
    fp8 = (a - ip * _POW10F[d]) * _POW10F[8 - d]  # the decimals padded to 8 digits
    f3 = np.floor(fp8 / 1e5)
    rest = fp8 - f3 * 1e5
    f4 = np.floor(rest / 10.0)
    f1 = rest - f4 * 10.0
    i_hi = np.floor(ip / 1e4)
    i_lo = ip - i_hi * 1e4
    g3, g4, g1 = f3.astype(np.int64), f4.astype(np.int64), f1.astype(np.int64)
    tz = np.where(g1 != 0, 0, np.where(g4 != 0, 1 + _TRAILING4[g4], np.where(g3 != 0, 5, 8)))
    tz = np.where((g1 == 0) & (g4 == 0) & (g3 != 0), 5 + _TRAILING3[g3], tz)
    f = 8 - tz  # decimals written
    n_int = 1 + np.searchsorted(_POW10F[1:8], ip, side="right")  # digits before the dot
    words = np.empty((v.size, FORMAT_WIDTH // 4), dtype=np.uint32)
    words[:, 0] = _SIGN_WORD
    words[:, 1] = _DIGITS4[i_hi.astype(np.int64)]
    words[:, 2] = _DIGITS4[i_lo.astype(np.int64)]
    words[:, 3] = _DOT_DIGITS3[g3]
    words[:, 4] = _DIGITS4[g4]
    words[:, 5] = _DIGITS1[g1]
    text = words.view(np.uint8).reshape(v.size, FORMAT_WIDTH)
    offset = 12 - n_int - neg
    rows = np.flatnonzero(neg)
    text.reshape(-1)[rows * FORMAT_WIDTH + offset[rows]] = ord("-")
    length = 12 - offset + np.where(f > 0, f + 1, 0)
    return text, offset.astype(np.int64), length.astype(np.int64)


_SIGN_WORD = np.frombuffer(b"----", dtype=np.uint32)[0]


def gather(src: ByteArray, starts: IntArray, lengths: IntArray) -> bytes:
    """The bytes ``src[starts[i] : starts[i] + lengths[i]]`` for every ``i``, concatenated."""
    keep = lengths > 0
    s, n = starts[keep], lengths[keep]
    if n.size == 0:
        return b""
    index_type = np.dtype(np.int32 if src.size < 2**31 else np.int64)
    ends = np.cumsum(n)
    # Each output byte's source: a run of +1 steps, with a jump at each piece's start.
    step = np.ones(int(ends[-1]), dtype=index_type)
    jump = np.empty(s.size, dtype=np.int64)
    jump[0] = s[0]
    jump[1:] = s[1:] - (s[:-1] + n[:-1] - 1)
    step[ends - n] = jump
    return src[np.cumsum(step, dtype=index_type)].tobytes()
