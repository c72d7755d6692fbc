"""Measurement and target files (CSV with a header).

Measurements: ``q1,q2,q3,x,y,z`` and optionally ``rx,ry,rz``. Joints in the display unit of the robot
kind's joints (:class:`~pkmcal.params.ParameterLayout` ``joints``: degrees for revolute joints, the rotary
Delta's, mm for prismatic ones, the linear Delta's; ``q1 .. qn`` for ``n`` joints; without a layout, three
angles in degrees); TCP position in mm, base frame; plate orientation as a rotation vector (axis times angle)
in degrees, base frame. Or, with targets on the plate, ``pose,target,q1,q2,q3,x,y,z``: one row per pose and
target, the target's measured position (a file with a ``target`` column). A ``pose`` column without a
``target`` column holds the poses' labels (unique, not empty; as a measuring campaign writes them), used in
messages, the outlier list and the report. Extra columns are ignored; a missing column, an empty, NaN,
non-numeric or implausible cell (a coordinate or a prismatic joint beyond :data:`MAX_ABS_MM`, an angle
beyond :data:`MAX_ABS_DEG`) is an error naming the file, row and column. Files are comma-separated, UTF-8
(a byte order mark is accepted), with any line ending; a file separated by semicolons or tabs is refused
with a hint.
Targets: the columns of the kind's operational coordinates (:attr:`pkmcal.robots.base.RobotModel.operational`:
``x,y,z``, mm, base frame, for the Deltas; an angle in degrees). Joints out: ``q1,q2,q3`` (the joints'
display unit).

Heights (:func:`read_heights`): ``q1..qn,z``, the TCP touched a surface of height ``z`` (mm) at those
joints; distances (:func:`read_distances`): ``q1a..qna,q1b..qnb,distance``, the TCP at the joints ``a``
and at the joints ``b`` are ``distance`` (mm, > 0) apart. Both take an optional ``pose`` column (the
labels, unique) and follow the same reading rules (``docs/measurement-types.md``).

Rows are numbered as a spreadsheet shows them: the header is row 1, the first data row is row 2.
"""

from __future__ import annotations

import csv
import io
import itertools
import math
import re
import warnings
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np

# The data types live in pkmcal.data (no files there); the names stay importable from here.
from pkmcal.data import Distances as Distances
from pkmcal.data import Heights as Heights
from pkmcal.data import Measurements as Measurements
from pkmcal.data import combine_measurements as combine_measurements
from pkmcal.data import observation_name as observation_name
from pkmcal.errors import PkmcalError, shown
from pkmcal.io.files import write_with
from pkmcal.params import FloatArray, ParameterLayout

#: The joint columns without a joint layout: three angles (deg), the rotary Delta's.
JOINT_COLUMNS = ("q1", "q2", "q3")
#: The joints of a file read or written without a layout: three revolute joints (rad inside, deg in files).
DEFAULT_JOINTS = ParameterLayout(names=JOINT_COLUMNS, units=("rad", "rad", "rad"))
POSITION_COLUMNS = ("x", "y", "z")
ORIENTATION_COLUMNS = ("rx", "ry", "rz")

#: Largest magnitude accepted for a coordinate (mm): 1 km, beyond any robot or tracker.
MAX_ABS_MM = 1e6
#: Largest magnitude accepted for an angle (deg): a joint or a rotation-vector component.
MAX_ABS_DEG = 360.0
_ANGLE_COLUMNS = frozenset(JOINT_COLUMNS + ORIENTATION_COLUMNS)


def _bound(name: str, unit: str | None = None) -> tuple[float, str]:
    """Largest magnitude accepted in column ``name`` and its unit (``unit`` when given, else the column's
    default: degrees for ``q1,q2,q3`` and ``rx,ry,rz``, mm otherwise)."""
    if unit is None:
        unit = "deg" if name in _ANGLE_COLUMNS else "mm"
    return (MAX_ABS_DEG, "deg") if unit == "deg" else (MAX_ABS_MM, unit)


@dataclass(frozen=True)
class _Joints:
    """The joint columns of a file: names and display units (``"deg"`` or ``"mm"``)."""

    names: tuple[str, ...]
    units: tuple[str, ...]

    @property
    def angles(self) -> np.ndarray:
        """Mask of the revolute joints (degrees in the file), shape (n,)."""
        return np.array([u == "deg" for u in self.units])


def _joints(joints: ParameterLayout | None) -> _Joints:
    lay = DEFAULT_JOINTS if joints is None else joints
    bad = [u for u in lay.display_units if u not in ("deg", "mm")]
    if bad:
        raise PkmcalError(f"joints must be in rad or mm to be read or written, got units {', '.join(bad)}")
    return _Joints(lay.names, lay.display_units)


def joint_columns(joints: ParameterLayout | None = None) -> tuple[str, ...]:
    """The joint columns of a file for the joints ``joints`` (``q1,q2,q3`` without a layout)."""
    return _joints(joints).names


def _separator_hint(path: Path, header: list[str]) -> None:
    """Refuse a header that is one cell holding ';' or tabs: the file is not comma-separated."""
    if len(header) == 1:
        for sep, name in ((";", "';'"), ("\t", "tabs")):
            if sep in header[0]:
                raise PkmcalError(
                    f"{path}: the file seems to use {name} as separator (header {header[0]!r}); pkmcal reads "
                    "comma-separated files with a point as decimal mark"
                )


@dataclass(frozen=True)
class _Table:
    """A CSV file's header, its non-blank data rows and the file row (line, header = 1) of each."""

    header: list[str]
    data: list[list[str]]
    rows: list[int]


def _decode(path: Path) -> str:
    """The text of ``path`` (UTF-8, an optional byte order mark), or an error naming the row."""
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise PkmcalError(f"cannot read {path}: {exc.strerror or exc}") from exc
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        row = raw[: exc.start].count(b"\n") + 1
        raise PkmcalError(
            f"{path}, row {row}: byte {raw[exc.start]:#04x} is not UTF-8 text; save the file as UTF-8 CSV"
        ) from None


def _read_table(path: Path) -> _Table:
    text = _decode(path)
    reader = csv.reader(io.StringIO(text, newline=""))
    rows: list[list[str]] = []
    numbers: list[int] = []
    try:
        for row in reader:
            if any(c.strip() for c in row):
                rows.append(row)
                numbers.append(reader.line_num)
    except csv.Error as exc:
        raise PkmcalError(f"{path}, row {reader.line_num + 1}: not readable as CSV ({exc})") from None
    if not rows:
        raise PkmcalError(f"{path} is empty (expected a header line)")
    for row, number in zip(rows, numbers, strict=True):
        if any("\n" in c or "\r" in c for c in row):
            _unmatched_quote(path, number)
    header = [h.strip() for h in rows[0]]
    _check_header(path, header)
    table = _Table(header, rows[1:], numbers[1:])
    for row, number in zip(table.data, table.rows, strict=True):
        _check_width(path, header, row, number)
    return table


def _unmatched_quote(path: Path, row: int) -> None:
    """Refuse a quoted cell that runs over the end of its line (an unmatched ``"``): both target readers,
    whole-file and streamed, read a file line by line the same way."""
    raise PkmcalError(
        f'{path}, row {row}: a quote (") opens a cell that runs past the end of the line; pkmcal files have '
        "one row per line: remove the quote or close it on the same line"
    )


def _check_header(path: Path, header: list[str]) -> None:
    _separator_hint(path, header)
    dup = sorted({h for h in header if header.count(h) > 1 and h})
    if dup:
        raise PkmcalError(f"{path}: duplicated column(s) {', '.join(dup)}")


def _check_width(path: Path, header: list[str], row: list[str], number: int) -> None:
    """Refuse a row with values beyond the header's columns (a shifted or merged row)."""
    if len(row) > len(header) and any(c.strip() for c in row[len(header) :]):
        raise PkmcalError(
            f"{path}, row {number}: {len(row)} cells but the header has {len(header)} columns "
            f"({','.join(header)}); is a separator missing or doubled?"
        )


def _columns(
    path: Path,
    header: list[str],
    data: list[list[str]],
    names: Sequence[str],
    first_row: int = 2,
    rows: Sequence[int] | None = None,
    units: Sequence[str] | None = None,
) -> FloatArray:
    """Columns ``names`` of ``data`` as floats.

    ``rows`` are the file rows of ``data`` (header = 1); without it they follow from ``first_row``, the
    file row of ``data[0]``. ``units`` (``"deg"`` or ``"mm"`` per name) set the plausibility bounds;
    without them, see :func:`_bound`.
    """
    missing = [n for n in names if n not in header]
    if missing:
        near = [h for h in header if h.lower() in missing and h not in names]
        hint = f"; column names are lower case: found {', '.join(near)}" if near else ""
        raise PkmcalError(
            f"{path} needs columns {','.join(names)}; missing: {', '.join(missing)} "
            f"(header: {','.join(header)}{hint})"
        )
    idx = [header.index(n) for n in names]
    width = max(idx) + 1
    col_units: list[str | None] = [None] * len(names) if units is None else list(units)
    bounds = np.array([_bound(n, u)[0] for n, u in zip(names, col_units, strict=True)])
    try:
        # Fast path: NumPy converts the strings in C; any problem falls back to the cell-by-cell scan.
        if any(len(row) < width for row in data):
            raise ValueError
        out = np.array([[row[i] for i in idx] for row in data], dtype=float).reshape(len(data), len(names))
        if np.all(np.abs(out) <= bounds):  # false for NaN and inf too
            return out
    except ValueError:
        pass
    out = np.empty((len(data), len(names)))
    for r, row in enumerate(data):
        for c, (name, i, col_unit) in enumerate(zip(names, idx, col_units, strict=True)):
            cell = row[i].strip() if i < len(row) else ""
            where = f"{path}, row {r + first_row if rows is None else rows[r]}, column {name}"
            try:
                value = float(cell)
            except ValueError:
                hint = ""
                if ";" in cell or "\t" in cell:
                    hint = (
                        " (the row seems to use ';' or tabs as separator; pkmcal reads comma-separated files)"
                    )
                raise PkmcalError(
                    f"{where}: {shown(cell)} is not a number{hint}" if cell else f"{where}: empty cell"
                ) from None
            if not math.isfinite(value):
                raise PkmcalError(f"{where}: {shown(cell)} is not a finite number")
            bound, unit = _bound(name, col_unit)
            if abs(value) > bound:
                raise PkmcalError(
                    f"{where}: {shown(cell)} is not a plausible value (|{name}| must be at most "
                    f"{bound:g} {unit})"
                )
            out[r, c] = value
    return out


#: The columns of a target file without a layout (the Deltas' targets): ``x, y, z`` in mm.
TARGET_LAYOUT = ParameterLayout(names=POSITION_COLUMNS, units=("mm", "mm", "mm"))


def _target_layout(layout: ParameterLayout | None) -> ParameterLayout:
    lay = TARGET_LAYOUT if layout is None else layout
    bad = [u for u in lay.display_units if u not in ("deg", "mm")]
    if bad:
        raise PkmcalError(f"targets must be in mm or rad to be read or written, got units {', '.join(bad)}")
    return lay


def _to_internal(values: FloatArray, lay: ParameterLayout) -> FloatArray:
    """Target values as the file holds them (mm, deg) in internal units (mm, rad); the same array when
    every column is a length."""
    scale = lay.display_scale()
    return values if np.all(scale == 1.0) else values / scale


def iter_targets(
    path: str | Path,
    chunk_rows: int = 100_000,
    layout: ParameterLayout | None = None,
    defaults: Mapping[str, float] | None = None,
) -> Iterator[tuple[int, FloatArray]]:
    """Targets read in chunks: yields ``(file row of the chunk's first line, (n, n_op))``, internal units.

    The columns are ``layout``'s names (a model's :attr:`~pkmcal.robots.base.RobotModel.operational`;
    angles in degrees in the file), ``x,y,z`` (mm) without one. A column of ``defaults`` (name: value in
    internal units, a model's :attr:`~pkmcal.robots.base.RobotModel.target_defaults`) may be left out of
    the file: every row then takes its value. Memory stays bounded whatever the file's length. Chunks are
    parsed by NumPy's C reader; a chunk it refuses (text, an empty or quoted cell, NaN, a row wider than
    the header, a byte that is not UTF-8) is parsed again cell by cell so that the error names the row and
    column, as :func:`read_targets` does.
    """
    p = Path(path)
    try:
        # Undecodable bytes become lone surrogates, found per line below so that the error names the row.
        fh = p.open(newline="", encoding="utf-8-sig", errors="surrogateescape")
    except OSError as exc:
        raise PkmcalError(f"cannot read {p}: {exc.strerror or exc}") from exc
    with fh:
        header_line = ""
        row_no = 0
        for line in fh:
            row_no += 1
            if line.strip():
                header_line = line
                break
        if not header_line:
            raise PkmcalError(f"{p} is empty (expected a header line)")
        _check_bytes(p, [(row_no, header_line)])
        try:
            header = [h.strip() for h in next(csv.reader([header_line]))]
        except csv.Error as exc:
            raise PkmcalError(f"{p}, row {row_no}: not readable as CSV ({exc})") from None
        _check_header(p, header)
        full = _target_layout(layout)
        fill = {n: float(v) for n, v in (defaults or {}).items() if n in full.names and n not in header}
        keep = [j for j, n in enumerate(full.names) if n not in fill]
        lay = ParameterLayout(
            names=tuple(full.names[j] for j in keep), units=tuple(full.units[j] for j in keep)
        )
        _columns(p, header, [], lay.names)
        idx = [header.index(n) for n in lay.names]
        bounds = np.array([_bound(n, u)[0] for n, u in zip(lay.names, lay.display_units, strict=True)])

        def complete(values: FloatArray) -> FloatArray:
            if not fill:
                return values
            out = np.empty((values.shape[0], full.size))
            out[:, keep] = values
            for n, v in fill.items():
                out[:, full.names.index(n)] = v
            return out

        count = 0
        while True:
            lines = list(itertools.islice(fh, chunk_rows))
            if not lines:
                break
            first = row_no + 1
            row_no += len(lines)
            values = _parse_chunk(lines, idx, len(header), bounds)
            if values is None:
                numbered = [(first + k, ln) for k, ln in enumerate(lines) if ln.strip()]
                values = _scan_chunk(p, header, numbered, lay)
            if values.shape[0]:
                yield first, complete(_to_internal(values, lay))
                count += values.shape[0]
        if count == 0:
            raise PkmcalError(f"{p} has a header but no data rows")


_NOT_UTF8 = re.compile("[\udc80-\udcff]")


def _check_bytes(p: Path, numbered: list[tuple[int, str]]) -> None:
    """Refuse lines holding bytes that were not UTF-8 (read with ``errors="surrogateescape"``)."""
    for row_no, line in numbered:
        bad = _NOT_UTF8.search(line)
        if bad:
            raise PkmcalError(
                f"{p}, row {row_no}: byte {ord(bad.group()) - 0xDC00:#04x} is not UTF-8 text; save the file "
                "as UTF-8 CSV"
            )


def _parse_chunk(lines: list[str], idx: list[int], width: int, bounds: FloatArray) -> FloatArray | None:
    """NumPy's fast reader on plain numeric CSV lines; ``None`` when anything is unusual (a value beyond
    its column's plausibility ``bounds`` too)."""
    if _NOT_UTF8.search("".join(lines)) or any(ln.count(",") >= width for ln in lines):
        return None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            out = np.loadtxt(lines, delimiter=",", usecols=idx, ndmin=2, dtype=float, comments=None)
    except (ValueError, UserWarning):
        return None
    if out.shape[0] != sum(1 for ln in lines if ln.strip()) or not np.all(np.abs(out) <= bounds):
        return None
    return out


def _scan_chunk(
    p: Path, header: list[str], numbered: list[tuple[int, str]], lay: ParameterLayout
) -> FloatArray:
    """Cell-by-cell parse of a chunk (file units), raising with the file row and column of the first bad
    cell."""
    _check_bytes(p, numbered)
    out = np.empty((len(numbered), lay.size))
    for k, (row_no, line) in enumerate(numbered):
        if line.count('"') % 2:
            _unmatched_quote(p, row_no)
        try:
            row = next(csv.reader([line]))
        except csv.Error as exc:
            raise PkmcalError(f"{p}, row {row_no}: not readable as CSV ({exc})") from None
        _check_width(p, header, row, row_no)
        out[k] = _columns(p, header, [row], lay.names, first_row=row_no, units=lay.display_units)[0]
    return out


def read_measurements(path: str | Path, joints: ParameterLayout | None = None) -> Measurements:
    """Read a measurement CSV file (see the module docstring); degrees are converted to radians.

    Parameters
    ----------
    path : str or Path
        The CSV file.
    joints : ParameterLayout, optional
        The robot's joints (:attr:`pkmcal.robots.base.RobotModel.joints`): the columns ``q1 .. qn`` and
        their units, degrees in the file for ``"rad"`` joints, mm for ``"mm"`` ones. Default: three
        angles (the rotary Delta).

    Raises
    ------
    PkmcalError
        Naming the file, row and column, for a missing or duplicated column, an empty, NaN or non-numeric
        cell, an incomplete orientation (some of ``rx, ry, rz`` only), angle joints that look like radians,
        or a file without data rows.
    """
    p = Path(path)
    j = _joints(joints)
    t = _read_table(p)
    header, data = t.header, t.data
    if not data:
        raise PkmcalError(f"{p} has a header but no data rows")
    if "target" in header:
        return _read_target_measurements(p, t, j)
    _columns(p, header, [], j.names + POSITION_COLUMNS)  # all missing columns named at once
    q_shown = _columns(p, header, data, j.names, rows=t.rows, units=j.units)
    _check_degrees(p, q_shown, j)
    q = _internal(q_shown, j)
    pos = _columns(p, header, data, POSITION_COLUMNS, rows=t.rows)
    present = [c for c in ORIENTATION_COLUMNS if c in header]
    rot = None
    if present:
        if len(present) != 3:
            missing = [c for c in ORIENTATION_COLUMNS if c not in header]
            raise PkmcalError(
                f"{p}: orientation needs all of rx,ry,rz; missing: {', '.join(missing)} "
                "(leave all three out for position-only data)"
            )
        rot = np.radians(_columns(p, header, data, ORIENTATION_COLUMNS, rows=t.rows))
    return Measurements(q=q, position=pos, rotvec=rot, labels=_file_labels(p, t), source=str(p))


#: Joint values whose largest magnitude is below this (deg) over several poses look like radians.
RADIANS_LIKE_DEG = 1.6


def _check_degrees(path: Path, q_shown: FloatArray, joints: _Joints) -> None:
    """Refuse angle joints that look like radians: all within +-1.6 'degrees' over three or more poses.

    Only the revolute joints (degrees in the file) are checked: a prismatic joint in mm may be small.
    """
    mask = joints.angles
    if not np.any(mask) or q_shown.shape[0] < 3:
        return
    q_deg = q_shown[:, mask]
    largest = float(np.max(np.abs(q_deg)))
    if 0 < largest <= RADIANS_LIKE_DEG:
        names = ",".join(n for n, a in zip(joints.names, mask, strict=True) if a)
        raise PkmcalError(
            f"{path}: joint columns {names} look like radians (largest |q| = {largest:.4g} "
            f"over {q_deg.shape[0]} poses); they must be in degrees"
        )


def _read_target_measurements(p: Path, t: _Table, j: _Joints) -> Measurements:
    """``pose,target,q1,q2,q3,x,y,z`` rows: group by pose, check the joints agree within a pose."""
    header, data, rows = t.header, t.data, t.rows
    for col in ("pose", "target"):
        if col not in header:
            raise PkmcalError(f"{p}: target measurements need both columns pose and target; missing: {col}")
    present = [c for c in ORIENTATION_COLUMNS if c in header]
    if present:
        raise PkmcalError(
            f"{p}: columns {','.join(present)} are not read with pose,target rows: with targets on the plate "
            "the orientation follows from the target positions"
        )
    _columns(p, header, [], ("pose", "target", *j.names, *POSITION_COLUMNS))
    qd = _columns(p, header, data, j.names, rows=rows, units=j.units)
    _check_degrees(p, qd, j)
    pos = _columns(p, header, data, POSITION_COLUMNS, rows=rows)
    ip, it = header.index("pose"), header.index("target")
    labels: list[str] = []
    first_row: dict[str, int] = {}
    pose_of_row = np.empty(len(data), dtype=int)
    names: list[str] = []
    seen: set[tuple[str, str]] = set()
    for r, row in enumerate(data):
        pose = row[ip].strip() if ip < len(row) else ""
        target = row[it].strip() if it < len(row) else ""
        if not pose:
            raise PkmcalError(f"{p}, row {rows[r]}, column pose: empty cell")
        if not target:
            raise PkmcalError(f"{p}, row {rows[r]}, column target: empty cell")
        if (pose, target) in seen:
            raise PkmcalError(f"{p}, row {rows[r]}: target {target!r} of pose {pose!r} is measured twice")
        seen.add((pose, target))
        if pose not in first_row:
            first_row[pose] = r
            labels.append(pose)
        k = labels.index(pose)
        pose_of_row[r] = k
        r0 = first_row[pose]
        if np.max(np.abs(qd[r] - qd[r0])) > 1e-6:
            unit = j.units[0] if len(set(j.units)) == 1 else "/".join(j.units)
            raise PkmcalError(
                f"{p}, row {rows[r]}: joints of pose {pose!r} differ from its row {rows[r0]} "
                f"({qd[r].tolist()} vs {qd[r0].tolist()} {unit})"
            )
        names.append(target)
    q = _internal(np.array([qd[first_row[lab]] for lab in labels]).reshape(len(labels), len(j.names)), j)
    return Measurements(
        q=q,
        position=None,
        rotvec=None,
        source=str(p),
        labels=tuple(labels),
        target_pose=pose_of_row,
        target_names=tuple(names),
        target_position=pos,
    )


REGISTRATION_COLUMNS = ("x_base", "y_base", "z_base", "x", "y", "z")


def read_registration(path: str | Path) -> tuple[FloatArray, FloatArray]:
    """Registration points: ``x_base,y_base,z_base,x,y,z`` (mm): base coordinates and tracker coordinates.

    Returns
    -------
    base, tracker : ndarray, shape (K, 3)
    """
    p = Path(path)
    t = _read_table(p)
    if len(t.data) < 3:
        raise PkmcalError(f"{p}: a registration needs at least 3 points (rows), got {len(t.data)}")
    v = _columns(p, t.header, t.data, REGISTRATION_COLUMNS, rows=t.rows)
    return v[:, :3], v[:, 3:]


def read_targets(path: str | Path, layout: ParameterLayout | None = None) -> FloatArray:
    """Read a target CSV file (base frame): the columns of ``layout`` (a model's
    :attr:`~pkmcal.robots.base.RobotModel.operational`; angles in degrees in the file), ``x,y,z`` (mm)
    without one; shape (N, n_op), internal units (mm, rad)."""
    p = Path(path)
    t = _read_table(p)
    if not t.data:
        raise PkmcalError(f"{p} has a header but no data rows")
    lay = _target_layout(layout)
    return _to_internal(_columns(p, t.header, t.data, lay.names, rows=t.rows, units=lay.display_units), lay)


def _fmt(v: float) -> str:
    return repr(float(v))


def _check_joint_shape(q: FloatArray, j: _Joints, what: str) -> None:
    if q.ndim != 2 or q.shape[1] != len(j.names):
        raise PkmcalError(
            f"{what} must have shape (N, {len(j.names)}) for the joints {','.join(j.names)}, got {q.shape}"
        )


def write_measurements(path: str | Path, m: Measurements, joints: ParameterLayout | None = None) -> None:
    """Write measurements to CSV (joints in their display unit, mm, orientation in degrees), atomically.

    ``joints``: the robot's joints (columns and units), as for :func:`read_measurements`; default three
    angles written in degrees.
    """
    j = _joints(joints)
    _check_joint_shape(np.asarray(m.q), j, "measurement joints")
    if m.has_targets:
        _write_target_measurements(Path(path), m, j)
        return
    if m.position is None:
        raise PkmcalError("measurements have neither TCP positions nor targets")
    position = m.position

    def writer(fh: IO[Any]) -> None:
        w = csv.writer(fh, lineterminator="\n")
        cols = list(j.names + POSITION_COLUMNS)
        if m.rotvec is not None:
            cols += list(ORIENTATION_COLUMNS)
        w.writerow(cols)
        qd = _shown(m.q, j)
        rd = None if m.rotvec is None else np.degrees(m.rotvec)
        for k in range(m.n_poses):
            row = [*map(_fmt, qd[k]), *map(_fmt, position[k])]
            if rd is not None:
                row += list(map(_fmt, rd[k]))
            w.writerow(row)

    write_with(Path(path), writer)


def _internal(q_shown: FloatArray, j: _Joints) -> FloatArray:
    """Joints of a file (their display units) in internal units: radians for angles (as ``np.radians``),
    mm as they are."""
    out = np.array(q_shown, dtype=float)
    mask = j.angles
    out[:, mask] = np.radians(out[:, mask])
    return out


def _shown(q: FloatArray, j: _Joints) -> FloatArray:
    """Joints (internal units) in their display units: degrees for angles (as ``np.degrees``), mm as
    they are."""
    out = np.array(q, dtype=float)
    mask = j.angles
    out[:, mask] = np.degrees(out[:, mask])
    return out


def _write_target_measurements(path: Path, m: Measurements, j: _Joints) -> None:
    if m.target_pose is None or m.target_position is None:
        raise PkmcalError("target measurements need target_pose and target_position")
    tp, pos = m.target_pose, m.target_position

    def writer(fh: IO[Any]) -> None:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(("pose", "target", *j.names, *POSITION_COLUMNS))
        qd = _shown(m.q, j)
        for k in range(tp.size):
            w.writerow([m.labels[tp[k]], m.target_names[k], *map(_fmt, qd[tp[k]]), *map(_fmt, pos[k])])

    write_with(path, writer)


def format_joint_rows(q: FloatArray, joints: ParameterLayout | None = None) -> str:
    """Joint rows as CSV text in the joints' display units, shortest round-trip form, one line each.

    Parameters
    ----------
    q : ndarray, shape (N, n)
        Joints in internal units (rad, mm).
    joints : ParameterLayout, optional
        Their layout; default three angles (radians in, degrees out).
    """
    j = _joints(joints)
    qa = np.asarray(q, dtype=float)
    _check_joint_shape(qa, j, "joints")
    values = _shown(qa, j)
    line = ",".join(["%r"] * len(j.names)) + "\n"
    return (line * values.shape[0]) % tuple(values.ravel().tolist())


def write_joints(path: str | Path, q: FloatArray, joints: ParameterLayout | None = None) -> None:
    """Write joints ``q`` (internal units, shape (N, n)) as CSV ``q1,...,qn`` in their display units
    (degrees for angles, mm for prismatic joints), atomically."""
    text = format_joint_rows(q, joints)
    names = _joints(joints).names

    def writer(fh: IO[Any]) -> None:
        fh.write(",".join(names) + "\n")
        fh.write(text)

    write_with(Path(path), writer)


def write_targets(path: str | Path, x: FloatArray, layout: ParameterLayout | None = None) -> None:
    """Write targets ``x`` (internal units, shape (N, n_op)) as CSV with ``layout``'s columns (angles in
    degrees), ``x,y,z`` (mm) without one, atomically."""
    lay = _target_layout(layout)
    xa = np.asarray(x, dtype=float)
    if xa.ndim != 2 or xa.shape[1] != lay.size:
        raise PkmcalError(
            f"targets must have shape (N, {lay.size}) for columns {','.join(lay.names)}, got {xa.shape}"
        )
    scale = lay.display_scale()
    shown_values = xa if np.all(scale == 1.0) else xa * scale

    def writer(fh: IO[Any]) -> None:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(lay.names)
        for row in shown_values:
            w.writerow([_fmt(v) for v in row])

    write_with(Path(path), writer)


# ------------------------------------------------------------------------------ heights and distances
HEIGHT_COLUMN = "z"
DISTANCE_COLUMN = "distance"
LABEL_COLUMN = "pose"


def distance_columns(joints: ParameterLayout | None = None) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The joint columns of a distance file: ``(q1a .. qna, q1b .. qnb)`` for the joints ``joints``."""
    names = _joints(joints).names
    return tuple(f"{n}a" for n in names), tuple(f"{n}b" for n in names)


def _file_labels(p: Path, t: _Table) -> tuple[str, ...]:
    """The ``pose`` column's labels (unique, not empty), or ``()`` without that column."""
    if LABEL_COLUMN not in t.header:
        return ()
    i = t.header.index(LABEL_COLUMN)
    labels: list[str] = []
    first: dict[str, int] = {}
    for row, number in zip(t.data, t.rows, strict=True):
        lab = row[i].strip() if i < len(row) else ""
        if not lab:
            raise PkmcalError(f"{p}, row {number}, column {LABEL_COLUMN}: empty cell")
        if lab in first:
            raise PkmcalError(
                f"{p}, row {number}, column {LABEL_COLUMN}: label {lab!r} is already used in row "
                f"{first[lab]}; each row needs its own label"
            )
        first[lab] = number
        labels.append(lab)
    return tuple(labels)


def _data_table(p: Path) -> _Table:
    t = _read_table(p)
    if not t.data:
        raise PkmcalError(f"{p} has a header but no data rows (at least 1 row expected)")
    return t


def read_joints(path: str | Path, joints: ParameterLayout | None = None) -> FloatArray:
    """The joint columns ``q1..qn`` of a poses CSV (as ``pkmcal plan`` writes), by the measurement
    readers' rules: the file, row and column of any bad value named, joints that look like radians
    refused, extra columns ignored.

    Parameters
    ----------
    path : str or Path
    joints : ParameterLayout, optional
        The robot's joint layout (names and units); the rotary Delta's ``q1..q3`` in deg when not given.

    Returns
    -------
    ndarray, shape (N, n_q)
        Joints in internal units (rad or mm).
    """
    p = Path(path)
    j = _joints(joints)
    table = _data_table(p)
    shown = _columns(p, table.header, table.data, j.names, rows=table.rows, units=j.units)
    _check_degrees(p, shown, j)
    return _internal(shown, j)


def read_heights(path: str | Path, joints: ParameterLayout | None = None) -> Heights:
    """Read a height file ``q1..qn,z`` (optional ``pose`` column with the labels).

    Joints in the kind's display unit (mm for prismatic joints, degrees for revolute ones, as
    :func:`read_measurements`); ``z`` the surface height where the TCP touched it (mm, base frame).

    Parameters
    ----------
    path : str or Path
        The CSV file (UTF-8, comma-separated, any line ending; rows numbered as a spreadsheet shows them).
    joints : ParameterLayout, optional
        The robot's joints (:attr:`pkmcal.robots.base.RobotModel.joints`); default three angles in degrees.

    Raises
    ------
    PkmcalError
        Naming the file, row and column: a missing or duplicated column, an empty, non-numeric, infinite
        or NaN cell, an implausible value, angle joints that look like radians, an empty or repeated
        label, or a file without data rows.
    """
    p = Path(path)
    j = _joints(joints)
    t = _data_table(p)
    _columns(p, t.header, [], (*j.names, HEIGHT_COLUMN))
    qd = _columns(p, t.header, t.data, j.names, rows=t.rows, units=j.units)
    _check_degrees(p, qd, j)
    z = _columns(p, t.header, t.data, (HEIGHT_COLUMN,), rows=t.rows, units=("mm",))[:, 0]
    return Heights(q=_internal(qd, j), z=z, labels=_file_labels(p, t), source=str(p))


def read_distances(path: str | Path, joints: ParameterLayout | None = None) -> Distances:
    """Read a distance file ``q1a..qna,q1b..qnb,distance`` (optional ``pose`` column with the labels).

    Each row: the TCP at joints ``a`` and at joints ``b`` are ``distance`` mm apart. Joints in the kind's
    display unit (as :func:`read_heights`).

    Raises
    ------
    PkmcalError
        As :func:`read_heights`, and: a row with all the joints of one end empty (the pair misses that
        pose: both are named), the same joints at both ends, a distance that is not > 0.
    """
    p = Path(path)
    j = _joints(joints)
    t = _data_table(p)
    cols_a, cols_b = distance_columns(joints)
    _columns(p, t.header, [], (*cols_a, *cols_b, DISTANCE_COLUMN))
    ia = [t.header.index(c) for c in cols_a]
    ib = [t.header.index(c) for c in cols_b]
    for row, number in zip(t.data, t.rows, strict=True):
        empty_a = all((row[i].strip() if i < len(row) else "") == "" for i in ia)
        empty_b = all((row[i].strip() if i < len(row) else "") == "" for i in ib)
        for empty, end, other, cols in ((empty_a, "a", "b", cols_a), (empty_b, "b", "a", cols_b)):
            if empty and not (empty_a and empty_b):
                raise PkmcalError(
                    f"{p}, row {number}: the distance pair misses its pose {end} (columns {','.join(cols)} "
                    f"are empty); a distance needs the joints of both poses, {end} and {other}"
                )
        if empty_a and empty_b:
            raise PkmcalError(
                f"{p}, row {number}: the distance pair misses both poses (columns "
                f"{','.join(cols_a + cols_b)} are empty)"
            )
    units = j.units
    qa = _columns(p, t.header, t.data, cols_a, rows=t.rows, units=units)
    qb = _columns(p, t.header, t.data, cols_b, rows=t.rows, units=units)
    _check_degrees(p, np.concatenate([qa, qb]), j)
    d = _columns(p, t.header, t.data, (DISTANCE_COLUMN,), rows=t.rows, units=("mm",))[:, 0]
    i_d = t.header.index(DISTANCE_COLUMN)
    for r, number in enumerate(t.rows):
        if d[r] <= 0:
            raise PkmcalError(
                f"{p}, row {number}, column {DISTANCE_COLUMN}: {shown(t.data[r][i_d].strip())} is not a "
                "distance; it must be > 0 mm"
            )
        if np.array_equal(qa[r], qb[r]):
            raise PkmcalError(
                f"{p}, row {number}: the joints of poses a and b are identical ({qa[r].tolist()}); the two "
                "ends of a distance must be different poses"
            )
    return Distances(
        q_a=_internal(qa, j), q_b=_internal(qb, j), distance=d, labels=_file_labels(p, t), source=str(p)
    )


def write_heights(path: str | Path, heights: Heights, joints: ParameterLayout | None = None) -> None:
    """Write heights as CSV ``pose,q1..qn,z`` (joints in their display unit, z in mm), atomically.

    ``joints``: the robot's joints (columns and units), as for :func:`read_heights`.
    """
    j = _joints(joints)
    _check_joint_shape(heights.q, j, "height joints")

    def writer(fh: IO[Any]) -> None:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow((LABEL_COLUMN, *j.names, HEIGHT_COLUMN))
        qd = _shown(heights.q, j)
        for k in range(heights.count):
            w.writerow([heights.labels[k], *map(_fmt, qd[k]), _fmt(heights.z[k])])

    write_with(Path(path), writer)


def write_distances(path: str | Path, distances: Distances, joints: ParameterLayout | None = None) -> None:
    """Write distances as CSV ``pose,q1a..qna,q1b..qnb,distance`` (joints in their display unit, mm),
    atomically. ``joints``: the robot's joints, as for :func:`read_distances`."""
    j = _joints(joints)
    _check_joint_shape(distances.q_a, j, "distance joints q_a")
    _check_joint_shape(distances.q_b, j, "distance joints q_b")
    cols_a, cols_b = distance_columns(joints)

    def writer(fh: IO[Any]) -> None:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow((LABEL_COLUMN, *cols_a, *cols_b, DISTANCE_COLUMN))
        qa, qb = _shown(distances.q_a, j), _shown(distances.q_b, j)
        for k in range(distances.count):
            w.writerow(
                [distances.labels[k], *map(_fmt, qa[k]), *map(_fmt, qb[k]), _fmt(distances.distance[k])]
            )

    write_with(Path(path), writer)
