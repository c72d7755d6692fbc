"""Measurement and target files (CSV with a header).

Measurements: ``q1,q2,q3,x,y,z`` and optionally ``rx,ry,rz``. Joints in degrees; TCP position in mm, base
frame; plate orientation as a rotation vector (axis times angle) in degrees, base frame. Extra columns are
ignored; a missing column, an empty, NaN or non-numeric cell is an error naming the file, row and column.
Targets: ``x,y,z`` (mm, base frame). Joints out: ``q1,q2,q3`` (degrees).

Rows are numbered as a spreadsheet shows them: the header is row 1, the first data row is row 2.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np

from pkmcal.errors import PkmcalError
from pkmcal.files import write_with
from pkmcal.params import FloatArray

JOINT_COLUMNS = ("q1", "q2", "q3")
POSITION_COLUMNS = ("x", "y", "z")
ORIENTATION_COLUMNS = ("rx", "ry", "rz")


@dataclass(frozen=True)
class Measurements:
    """Measured poses (internal units).

    Attributes
    ----------
    q : ndarray, shape (N, 3)
        Joint values (rad).
    position : ndarray, shape (N, 3)
        Measured TCP (mm), base frame.
    rotvec : ndarray, shape (N, 3) or None
        Measured plate rotation vector (rad), base frame; ``None`` for position-only data.
    source : str
        Where they came from (file name), for messages.
    """

    q: FloatArray
    position: FloatArray
    rotvec: FloatArray | None
    source: str = "measurements"

    @property
    def n_poses(self) -> int:
        """Number of poses."""
        return int(self.q.shape[0])

    @property
    def position_only(self) -> bool:
        """True when the plate orientation was not measured."""
        return self.rotvec is None


def _read_table(path: Path) -> tuple[list[str], list[list[str]]]:
    try:
        with path.open(newline="", encoding="utf-8-sig") as fh:
            rows = list(csv.reader(fh))
    except OSError as exc:
        raise PkmcalError(f"cannot read {path}: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise PkmcalError(f"{path} is not a UTF-8 text file: {exc}") from exc
    rows = [r for r in rows if any(c.strip() for c in r)]
    if not rows:
        raise PkmcalError(f"{path} is empty (expected a header line)")
    header = [h.strip() for h in rows[0]]
    dup = sorted({h for h in header if header.count(h) > 1 and h})
    if dup:
        raise PkmcalError(f"{path}: duplicated column(s) {', '.join(dup)}")
    return header, rows[1:]


def _columns(path: Path, header: list[str], data: list[list[str]], names: Sequence[str]) -> FloatArray:
    missing = [n for n in names if n not in header]
    if missing:
        raise PkmcalError(
            f"{path} needs columns {','.join(names)}; missing: {', '.join(missing)} "
            f"(header: {','.join(header)})"
        )
    idx = [header.index(n) for n in names]
    out = np.empty((len(data), len(names)))
    for r, row in enumerate(data):
        for c, (name, i) in enumerate(zip(names, idx, strict=True)):
            cell = row[i].strip() if i < len(row) else ""
            try:
                value = float(cell)
            except ValueError:
                raise PkmcalError(
                    f"{path}, row {r + 2}, column {name}: {cell!r} is not a number"
                    if cell
                    else f"{path}, row {r + 2}, column {name}: empty cell"
                ) from None
            if not math.isfinite(value):
                raise PkmcalError(f"{path}, row {r + 2}, column {name}: {cell!r} is not a finite number")
            out[r, c] = value
    return out


def read_measurements(path: str | Path) -> Measurements:
    """Read a measurement CSV file (see the module docstring); degrees are converted to radians.

    Raises
    ------
    PkmcalError
        Naming the file, row and column, for a missing or duplicated column, an empty, NaN or non-numeric
        cell, an incomplete orientation (some of ``rx, ry, rz`` only), or a file without data rows.
    """
    p = Path(path)
    header, data = _read_table(p)
    if not data:
        raise PkmcalError(f"{p} has a header but no data rows")
    q = np.radians(_columns(p, header, data, JOINT_COLUMNS))
    pos = _columns(p, header, data, POSITION_COLUMNS)
    present = [c for c in ORIENTATION_COLUMNS if c in header]
    rot = None
    if present:
        if len(present) != 3:
            missing = [c for c in ORIENTATION_COLUMNS if c not in header]
            raise PkmcalError(
                f"{p}: orientation needs all of rx,ry,rz; missing: {', '.join(missing)} "
                "(leave all three out for position-only data)"
            )
        rot = np.radians(_columns(p, header, data, ORIENTATION_COLUMNS))
    return Measurements(q=q, position=pos, rotvec=rot, source=str(p))


def read_targets(path: str | Path) -> FloatArray:
    """Read a target CSV file with columns ``x,y,z`` (mm, base frame); shape (N, 3)."""
    p = Path(path)
    header, data = _read_table(p)
    if not data:
        raise PkmcalError(f"{p} has a header but no data rows")
    return _columns(p, header, data, POSITION_COLUMNS)


def _fmt(v: float) -> str:
    return repr(float(v))


def write_measurements(path: str | Path, m: Measurements) -> None:
    """Write measurements to CSV (degrees, mm), atomically."""

    def writer(fh: IO[Any]) -> None:
        w = csv.writer(fh, lineterminator="\n")
        cols = list(JOINT_COLUMNS + POSITION_COLUMNS)
        if m.rotvec is not None:
            cols += list(ORIENTATION_COLUMNS)
        w.writerow(cols)
        qd = np.degrees(m.q)
        rd = None if m.rotvec is None else np.degrees(m.rotvec)
        for k in range(m.n_poses):
            row = [*map(_fmt, qd[k]), *map(_fmt, m.position[k])]
            if rd is not None:
                row += list(map(_fmt, rd[k]))
            w.writerow(row)

    write_with(Path(path), writer)


def write_joints(path: str | Path, q: FloatArray) -> None:
    """Write joints ``q`` (rad, shape (N, 3)) as CSV ``q1,q2,q3`` in degrees, atomically."""

    def writer(fh: IO[Any]) -> None:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(JOINT_COLUMNS)
        for row in np.degrees(q):
            w.writerow([_fmt(v) for v in row])

    write_with(Path(path), writer)


def write_targets(path: str | Path, x: FloatArray) -> None:
    """Write TCP targets ``x`` (mm, shape (N, 3)) as CSV ``x,y,z``, atomically."""

    def writer(fh: IO[Any]) -> None:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(POSITION_COLUMNS)
        for row in x:
            w.writerow([_fmt(v) for v in row])

    write_with(Path(path), writer)
