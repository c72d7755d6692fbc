"""The per-line parser: each line to a move, a set position or a line passed as it is."""

from __future__ import annotations

import re
from typing import cast

from pkmcal.errors import shown
from pkmcal.gcode.arcs import _Arcs
from pkmcal.gcode.common import (
    _AXES,
    _FAST,
    _GLUED,
    _HEAD,
    _HOST_WORDS,
    _PAREN,
    _POSITION_LOST,
    _SETTINGS_CHANGED,
    _WORD,
    _WORDS,
    INCH_MM,
    MAX_ABS_MM,
    Words,
    _Item,
    _maybe_float,
    _Move,
    _SetPosition,
)


class _Parse(_Arcs):
    """The per-line parser: each line to a move, a set position or a line passed as it is."""

    def _parse(self, number: int, line: str) -> _Item:
        if "\x00" in line:
            raise self._error(
                number,
                "a NUL byte: this is not a text G-code file (binary G-code, such as PrusaSlicer's .bgcode, "
                "must be converted to text first)",
            )
        fast = _FAST.match(line)
        if fast is not None:
            cmd, f1, x, y, z, e, f2, comment, eol = fast.groups()
            if f1 is None or f2 is None:
                if x is None and y is None and z is None:
                    if e is not None:
                        self._advance_e(self._float(number, "E", e) * self._scale)
                    return line
                f = f1 or f2
                other = "" if f is None else " F" + f
                return self._linear(number, line, "", cmd, (x, y, z), "E", e, other, comment, eol or "")
        m = _HEAD.match(line)
        if m is None:
            return line
        letter = m.group(3).upper()
        code = f"{letter}{int(m.group(4))}"
        if (m.group(5) or "").rstrip("0"):
            if code == "G92":
                return self._lost(line)  # G92.1, G92.2, ...: coordinate offsets reset or suspended
            return line
        if code in ("G0", "G1", "G2", "G3", "G92"):
            return self._motion(number, line, m, code)
        if code in ("G90", "G91"):
            self._relative = code == "G91"
            if self.dialect.extrusion == "last":
                self._e_flag = self._relative
        elif code in ("M82", "M83"):
            self._e_flag = code == "M83"
        elif code in ("G20", "G21"):
            if code == "G20" and not self.dialect.inches:
                raise self._error(number, f"G20 (inches): {self.dialect.title} does not accept it")
            self._scale = INCH_MM if code == "G20" else 1.0
        elif code in ("G17", "G18", "G19"):
            self._plane = code
        elif code in _POSITION_LOST:
            return self._lost(line)
        elif code in _SETTINGS_CHANGED:
            raise self._error(
                number,
                f"{code} {_SETTINGS_CHANGED[code]}: the filter pre-distorts for the settings it was given, "
                "so the program must not change them; remove the line",
            )
        self._e_relative = self._e_flag or (self.dialect.extrusion == "either" and self._relative)
        return line

    def _motion(self, number: int, line: str, head: re.Match[str], code: str) -> _Item:
        """The general parser of G0-G3 and G92: any case, spacing, order, comments."""
        body = line.rstrip("\r\n")
        eol = line[len(body) :]
        rest = body[head.end() :]
        comments: list[str] = []
        cut = rest.find(";")
        tail = ""
        if cut >= 0:
            tail = rest[cut:]
            rest = rest[:cut]
        if "(" in rest or ")" in rest:
            comments = _PAREN.findall(rest)
            rest = _PAREN.sub(" ", rest)
            if "(" in rest or ")" in rest:
                raise self._error(number, "a '(' comment is not closed on its line")
        if tail:
            comments.append(tail)
        if "*" in rest:
            raise self._error(number, f"a checksum (*): {_HOST_WORDS}")
        if _WORDS.fullmatch(rest) is None:
            raise self._error(number, f"cannot read the words {shown(rest.strip())}")
        glued = _GLUED.search(rest)
        if glued is not None:
            raise self._error(number, self._not_a_number(rest, glued.start()))
        words: Words = {}
        for letter, value in _WORD.findall(rest):
            key = letter.upper()
            if key in words:
                raise self._error(number, f"{key} is given twice")
            words[key] = (letter, value)
        has_axes = any(a in words for a in _AXES)
        if code in ("G0", "G1") and not has_axes:
            if "E" in words:
                self._advance_e(self._e_value(words))  # no X, Y, Z: nothing moves that the filter maps
            return line
        if code == "G92" and not has_axes:
            if not words:
                raise self._error(
                    number,
                    "G92 without axes: firmware differ on what it does (Klipper zeroes every axis, Marlin "
                    "none); give the axes (G92 X0 Y0 Z0 E0)",
                )
            if "E" in words:
                self._e = self._e_value(words)
            return line
        if head.group(2):
            raise self._error(number, f"a line number (N): {_HOST_WORDS}")
        comment = " " + " ".join(comments) if comments else ""
        indent = head.group(1)
        cmd = head.group(0)[len(indent) :].strip()
        if code == "G92":
            return self._set_position(number, line, indent, cmd, words, comment, eol)
        if code in ("G0", "G1"):
            for bad, what in (
                ("H", "an endstop-checking or raw motor move"),
                ("R", "a move to a restore point"),
            ):
                if bad in words:
                    raise self._error(
                        number, f"{code} with {bad} ({what} in RepRapFirmware) cannot be pre-distorted"
                    )
        axes = tuple(self._checked(number, a, words[a][1]) if a in words else None for a in _AXES)
        e_letter, e_text = words.get("E", ("E", None))
        other = "".join(f" {ltr}{val}" for key, (ltr, val) in words.items() if key not in "XYZEIJR")
        if code in ("G2", "G3"):
            return self._arc(number, code, indent, axes, words, e_letter, e_text, other, comment, eol)
        return self._linear(number, line, indent, cmd, axes, e_letter, e_text, other, comment, eol)

    def _linear(
        self,
        number: int,
        line: str,
        indent: str,
        cmd: str,
        axes: tuple[str | None, ...],
        e_letter: str,
        e_text: str | None,
        other: str,
        comment: str,
        eol: str,
    ) -> _Item:
        target = self._target(number, axes)
        e_start = self._e
        if e_text is not None:
            self._advance_e(_maybe_float(e_text, self._scale))
        if None in target:
            return self._pass_unknown(number, line, target)
        if self._tracking:
            points = cast(list[list[float]], [self._prog, target])
        elif not self._relative:
            points = cast(list[list[float]], [target])
        else:
            return self._pass_unknown(number, line, target)
        move = _Move(
            number,
            indent,
            cmd,
            points,
            self._tracking,
            None,
            self.tolerance,
            self._relative,
            self._scale,
            e_letter,
            e_text,
            self._e_relative,
            e_start,
            self._e,
            other,
            comment,
            eol,
        )
        self._prog = target
        self._tracking = True
        self.report.moves += 1
        return move

    def _set_position(
        self, number: int, line: str, indent: str, cmd: str, words: Words, comment: str, eol: str
    ) -> _Item:
        self._prog = list(self._prog)  # a new point: the previous one may be a move's end, not yet written
        for i, axis in enumerate(_AXES):
            if axis in words:
                v = float(self._checked(number, axis, words[axis][1])) * self._scale
                if abs(v) > MAX_ABS_MM:
                    raise self._error(
                        number, f"{shown(axis + words[axis][1], quote=False)} is not a plausible coordinate"
                    )
                self._prog[i] = v
        if "E" in words:
            self._e = self._e_value(words)
        if None in self._prog:
            self._tracking = False
            return line
        self._tracking = True
        self.report.positions += 1
        other = "".join(f" {ltr}{val}" for key, (ltr, val) in words.items() if key not in _AXES)
        point = cast(list[float], self._prog)
        return _SetPosition(number, indent, cmd, point, self._scale, other, comment, eol)
