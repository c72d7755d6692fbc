"""Arcs ``G2`` / ``G3``: their centre, and their chords within half the tolerance."""

from __future__ import annotations

import math
from typing import cast

import numpy as np

from pkmcal.gcode.common import (
    ARC_MAX_CHORD_RAD,
    ARC_RADIUS_MISMATCH_MM,
    ARC_RADIUS_MISMATCH_RATIO,
    Words,
    _maybe_float,
    _Move,
)
from pkmcal.gcode.words import _Words
from pkmcal.params import FloatArray


class _Arcs(_Words):
    """Arcs ``G2`` / ``G3``: their centre, and their chords within half the tolerance."""

    def _arc(
        self,
        number: int,
        code: str,
        indent: str,
        axes: tuple[str | None, ...],
        words: Words,
        e_letter: str,
        e_text: str | None,
        other: str,
        comment: str,
        eol: str,
    ) -> _Move:
        if not self._tracking:
            raise self._error(
                number,
                f"{code}: an arc before the position is known (home, then an absolute move with X, Y and Z, "
                "or G92 X Y Z, first)",
            )
        if self._plane != "G17":
            raise self._error(number, f"{code} in the {self._plane} plane: the filter turns arcs in XY only")
        for bad in ("K", "P"):
            if bad in words:
                raise self._error(number, f"{code} with {bad}: the filter turns single XY arcs (I J or R)")
        has_ij = "I" in words or "J" in words
        if has_ij and "R" in words:
            raise self._error(number, f"{code} with both I/J and R: give one form")
        if not has_ij and "R" not in words:
            raise self._error(number, f"{code} without I, J or R: the arc's centre or radius is missing")
        start = np.array(self._prog, dtype=float)
        end = np.array(self._target(number, axes), dtype=float)
        scale = self._scale
        if has_ij:
            i = float(self._checked(number, "I", words["I"][1])) * scale if "I" in words else 0.0
            j = float(self._checked(number, "J", words["J"][1])) * scale if "J" in words else 0.0
            centre = start[:2] + np.array([i, j])
        else:
            r = float(self._checked(number, "R", words["R"][1])) * scale
            centre = self._centre_of(number, code, start, end, r)
        pts, f = self._arc_points(number, code, start, end, centre, clockwise=code == "G2")
        e_start = self._e
        if e_text is not None:
            self._advance_e(_maybe_float(e_text, scale))
        points: list[list[float]] = pts.tolist()
        self._prog = cast(list[float | None], points[-1])
        self.report.arcs += 1
        return _Move(
            number,
            indent,
            "G1",
            points,
            True,
            f.tolist(),
            0.5 * self.tolerance,
            self._relative,
            scale,
            e_letter,
            e_text,
            self._e_relative,
            e_start,
            self._e,
            other,
            comment,
            eol,
        )

    def _centre_of(self, number: int, code: str, start: FloatArray, end: FloatArray, r: float) -> FloatArray:
        """The centre of an ``R`` arc: ``R > 0`` the shorter arc, ``R < 0`` the longer one."""
        chord = end[:2] - start[:2]
        d = float(np.hypot(*chord))
        if d < 1e-9:
            raise self._error(
                number, f"{code} with R from a point to itself: give a full circle with I and J"
            )
        if r == 0 or d > 2 * abs(r) + ARC_RADIUS_MISMATCH_MM:
            raise self._error(
                number,
                f"{code}: radius R = {abs(r) / self._scale:g} is too small for the chord of "
                f"{d / self._scale:g} between the ends",
            )
        h = math.sqrt(max(r * r - 0.25 * d * d, 0.0))
        left = np.array([-chord[1], chord[0]]) / d
        # Counterclockwise (G3) shorter arc: centre on the left of the chord; clockwise on the right.
        side = (1.0 if code == "G3" else -1.0) * (1.0 if r > 0 else -1.0)
        centre: FloatArray = 0.5 * (start[:2] + end[:2]) + side * h * left
        return centre

    def _arc_points(
        self, number: int, code: str, start: FloatArray, end: FloatArray, centre: FloatArray, clockwise: bool
    ) -> tuple[FloatArray, FloatArray]:
        """Chord vertices of an arc (sagitta at most half the tolerance) and their fractions of it."""
        a = start[:2] - centre
        b = end[:2] - centre
        r0 = float(np.hypot(*a))
        r1 = float(np.hypot(*b))
        if r0 < 1e-9:
            raise self._error(number, f"{code}: the arc's centre is its start point (I = J = 0)")
        if abs(r1 - r0) > max(ARC_RADIUS_MISMATCH_MM, ARC_RADIUS_MISMATCH_RATIO * r0):
            raise self._error(
                number,
                f"{code}: the end is not on the arc's circle (radius {r0 / self._scale:g} at the start, "
                f"{r1 / self._scale:g} at the end)",
            )
        t0 = math.atan2(a[1], a[0])
        t1 = math.atan2(b[1], b[0])
        sweep = ((t0 - t1) if clockwise else (t1 - t0)) % (2 * math.pi)
        if sweep < 1e-12:
            sweep = 2 * math.pi  # start and end on the same point: a full circle
        half = 0.5 * self.tolerance
        r = max(r0, r1)
        step = ARC_MAX_CHORD_RAD if half >= r else min(ARC_MAX_CHORD_RAD, 2 * math.acos(1 - half / r))
        n = max(1, math.ceil(sweep / step))
        f = np.arange(n + 1) / n
        ang = t0 + (-1.0 if clockwise else 1.0) * sweep * f
        rad = r0 + (r1 - r0) * f
        pts = np.empty((n + 1, 3))
        pts[:, 0] = centre[0] + rad * np.cos(ang)
        pts[:, 1] = centre[1] + rad * np.sin(ang)
        pts[:, 2] = start[2] + (end[2] - start[2]) * f
        pts[0] = start
        pts[-1] = end
        return pts, f
