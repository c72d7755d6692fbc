"""Property tests of every reader: a mutated file gives a valid parse or a PkmcalError naming the file.

Each test starts from a valid file, applies a few random mutations (a cell replaced by garbage, an empty,
NaN, inf or huge number; a row truncated, duplicated or deleted; a column dropped or renamed; another
separator; a flipped byte; a byte order mark; CRLF line endings) and reads it back. Allowed outcomes:

* a :class:`PkmcalError` whose message names the file, and, for a single bad cell, its row and column;
* a parse whose values are finite and plausible, and that equals the original where the mutation cannot
  have changed the content (line endings, a byte order mark, a cell replaced by another valid number).

Anything else (another exception type, a warning, NaN or inf in a result) fails the test.
"""

from __future__ import annotations

import copy
import json
import math
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pkmcal import PkmcalError
from pkmcal.io.calibration_file import calibration_from_dict
from pkmcal.io.measurements import (
    MAX_ABS_DEG,
    MAX_ABS_MM,
    iter_targets,
    read_measurements,
    read_registration,
    read_targets,
)
from pkmcal.io.robot_file import load_robot, robot_to_dict, robot_to_toml
from pkmcal.robots import Robot
from pkmcal.robots.linear_delta import LinearDeltaGeometry
from pkmcal.robots.rotary_delta import delta_geometry
from pkmcal.robots.rotary_delta.classical import CLASSICAL_LAYOUT, DeltaGeometry
from pkmcal.robots.rotary_delta.complete import COMPLETE_LAYOUT

SETTINGS = settings(
    max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)

#: Replacement cells: garbage, empty, non-finite, huge, and valid numbers in odd spellings.
GARBAGE = st.one_of(
    st.sampled_from(
        [
            "",
            " ",
            "nan",
            "NaN",
            "inf",
            "-inf",
            "Infinity",
            "1e300",
            "-1e309",
            "1e-320",
            "abc",
            "1,5",
            "1;5",
            "12.5.3",
            '"',
            '"1"',
            "0x10",
            "1_000",
            "+-1",
            "\x00",
            "#1",
            "1#2",
            "\u00a0",
            "\ufeff1",
        ]
    ),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.text(max_size=6),
)


@dataclass
class Csv:
    """A CSV file being mutated: header, rows of cells, and how it is written out."""

    header: list[str]
    rows: list[list[str]]
    sep: str = ","
    newline: str = "\n"
    bom: bool = False
    flips: list[tuple[int, int]] = field(default_factory=list)
    blank_lines: list[int] = field(default_factory=list)
    cut: int | None = None

    def lines(self) -> list[str]:
        out = [self.sep.join(self.header)] + [self.sep.join(r) for r in self.rows]
        for k in sorted(self.blank_lines, reverse=True):
            out.insert(min(k, len(out)), "")
        return out

    def to_bytes(self) -> bytes:
        raw = (self.newline.join(self.lines()) + self.newline).encode("utf-8")
        if self.bom:
            raw = b"\xef\xbb\xbf" + raw
        buf = bytearray(raw)
        for pos, mask in self.flips:
            buf[pos % len(buf)] ^= mask
        if self.cut is not None:
            buf = buf[: self.cut % (len(buf) + 1)]
        return bytes(buf)


@dataclass
class Mutated:
    file: Csv
    #: ``(data row index, column name, new text)`` when the only content change is one cell.
    cell: tuple[int, str, str] | None
    #: True when the content cannot have changed (line endings, byte order mark, blank lines).
    lossless: bool


def mutations(header: list[str], rows: list[list[str]]) -> st.SearchStrategy[Mutated]:
    """A strategy of mutated copies of the CSV ``header`` / ``rows``."""
    ops = st.lists(
        st.one_of(
            st.tuples(st.just("cell"), st.integers(0, 10**6), st.integers(0, 10**6), GARBAGE),
            st.tuples(st.just("truncate"), st.integers(0, 10**6), st.integers(0, 8)),
            st.tuples(st.just("duplicate"), st.integers(0, 10**6)),
            st.tuples(st.just("delete"), st.integers(0, 10**6)),
            st.tuples(st.just("drop_column"), st.integers(0, 10**6)),
            st.tuples(st.just("rename_column"), st.integers(0, 10**6), st.text(max_size=4)),
            st.tuples(st.just("extra_cell"), st.integers(0, 10**6), GARBAGE),
            st.tuples(st.just("separator"), st.sampled_from([";", "\t", " ", "|"])),
            st.tuples(st.just("flip"), st.integers(0, 10**6), st.integers(1, 255)),
            st.tuples(st.just("cut"), st.integers(0, 10**6)),
            st.tuples(st.just("bom")),
            st.tuples(st.just("crlf"), st.sampled_from(["\r\n", "\r"])),
            st.tuples(st.just("blank"), st.integers(0, 10**6)),
        ),
        min_size=1,
        max_size=3,
    )
    return ops.map(lambda o: _apply(header, rows, o))


def _apply(header: list[str], rows: list[list[str]], ops: list[tuple[Any, ...]]) -> Mutated:
    f = Csv(list(header), [list(r) for r in rows])
    content_ops = [op for op in ops if op[0] not in ("bom", "crlf", "blank")]
    cell = None
    for op in ops:
        kind = op[0]
        n = len(f.rows)
        if kind == "cell" and n and f.header:
            r, c = op[1] % n, op[2] % len(f.header)
            if c < len(f.rows[r]):
                f.rows[r][c] = op[3]
                cell = (r, f.header[c], op[3])
        elif kind == "truncate" and n:
            r = op[1] % n
            f.rows[r] = f.rows[r][: op[2]]
        elif kind == "duplicate" and n:
            r = op[1] % n
            f.rows.insert(r, list(f.rows[r]))
        elif kind == "delete" and n:
            del f.rows[op[1] % n]
        elif kind == "drop_column" and f.header:
            c = op[1] % len(f.header)
            del f.header[c]
            for row in f.rows:
                del row[c : c + 1]
        elif kind == "rename_column" and f.header:
            f.header[op[1] % len(f.header)] = op[2]
        elif kind == "extra_cell" and n:
            f.rows[op[1] % n].append(op[2])
        elif kind == "separator":
            f.sep = op[1]
        elif kind == "flip":
            f.flips.append((op[1], op[2]))
        elif kind == "cut":
            f.cut = op[1]
        elif kind == "bom":
            f.bom = True
        elif kind == "crlf":
            f.newline = op[1]
        elif kind == "blank":
            f.blank_lines.append(op[1] % (len(f.rows) + 2))
    structural = cell is not None and any(ch in cell[2] for ch in ',;"\t\r\n\x00')
    single_cell = cell if len(content_ops) == 1 and content_ops[0][0] == "cell" and not structural else None
    return Mutated(f, single_cell, lossless=not content_ops)


@pytest.fixture(scope="module")
def workdir() -> Iterator[Path]:
    with tempfile.TemporaryDirectory() as d:
        yield Path(d)


def _fmt(v: float) -> str:
    return repr(float(v))


def _row_of(m: Mutated, r: int) -> int:
    """File row (header = 1) of data row ``r`` of the written file."""
    # a blank line inserted at k lands before the line that was k-th (0-based; the header is line 0)
    return r + 2 + sum(1 for k in m.file.blank_lines if k <= r + 1)


def _check(m: Mutated, path: Path, read: Callable[[Path], Any], columns: dict[str, float]) -> Any | None:
    """Read ``path``; on a PkmcalError check it names the file (and the cell); return the parse or None.

    ``columns`` maps each column the reader converts to its largest plausible magnitude.
    """
    try:
        result = read(path)
    except PkmcalError as exc:
        msg = str(exc)
        assert path.name in msg, msg
        if m.cell is not None:
            r, name, text = m.cell
            if name in columns and not _valid_number(text, columns[name]):
                assert f"row {_row_of(m, r)}" in msg, msg
                assert f"column {name}" in msg or "separator" in msg or "cells but the header" in msg, msg
        return None
    if m.cell is not None:
        r, name, text = m.cell
        # a bad cell in a column the reader converts is never accepted
        assert name not in columns or _valid_number(text, columns[name]), (name, text)
    return result


def _valid_number(text: str, bound: float) -> bool:
    try:
        v = float(text.strip())
    except ValueError:
        return False
    return math.isfinite(v) and abs(v) <= bound


def _finite(*arrays: Any) -> None:
    for a in arrays:
        if a is not None:
            arr = np.asarray(a, dtype=float)
            assert np.all(np.isfinite(arr))


# --- measurements -----------------------------------------------------------------------------------------

RNG = np.random.default_rng(7)
N = 6
Q = RNG.uniform(-30.0, 60.0, (N, 3))
X = RNG.uniform(-300.0, 300.0, (N, 3)) + np.array([0.0, 0.0, -900.0])
RV = RNG.uniform(-5.0, 5.0, (N, 3))
MEAS_HEADER = ["q1", "q2", "q3", "x", "y", "z", "rx", "ry", "rz"]
MEAS_ROWS = [[_fmt(v) for v in (*Q[k], *X[k], *RV[k])] for k in range(N)]
ANGLE = MAX_ABS_DEG
MEAS_COLUMNS = {c: (ANGLE if c[0] in "qr" else MAX_ABS_MM) for c in MEAS_HEADER}


@SETTINGS
@given(mutations(MEAS_HEADER, MEAS_ROWS))
def test_measurement_csv(workdir: Path, m: Mutated) -> None:
    path = workdir / "meas.csv"
    path.write_bytes(m.file.to_bytes())
    result = _check(m, path, read_measurements, MEAS_COLUMNS)
    if result is None:
        return
    _finite(result.q, result.position, result.rotvec)
    assert result.q.shape[0] >= 1 and result.q.shape == result.position.shape
    assert np.all(np.abs(np.degrees(result.q)) <= ANGLE + 1e-9)
    if m.lossless:
        np.testing.assert_array_equal(result.q, np.radians(Q))
        np.testing.assert_array_equal(result.position, X)
        np.testing.assert_array_equal(result.rotvec, np.radians(RV))
    if m.cell is not None:
        r, name, text = m.cell
        c = MEAS_HEADER.index(name)
        expect = np.hstack([Q, X, RV])
        expect[r, c] = float(text)
        got = np.hstack([result.q, result.position, result.rotvec])
        np.testing.assert_array_equal(got[:, :3], np.radians(expect[:, :3]))
        np.testing.assert_array_equal(got[:, 3:6], expect[:, 3:6])
        np.testing.assert_array_equal(got[:, 6:], np.radians(expect[:, 6:]))


TARGET_HEADER = ["pose", "target", "q1", "q2", "q3", "x", "y", "z"]
TARGET_ROWS = [
    [str(k + 1), name, *map(_fmt, Q[k]), *map(_fmt, X[k] + off)]
    for k in range(N)
    for name, off in (("T1", 0.0), ("T2", 10.0))
]
TARGET_COLUMNS = {c: MEAS_COLUMNS[c] for c in TARGET_HEADER[2:]}


@SETTINGS
@given(mutations(TARGET_HEADER, TARGET_ROWS))
def test_target_measurement_csv(workdir: Path, m: Mutated) -> None:
    path = workdir / "targets_meas.csv"
    path.write_bytes(m.file.to_bytes())
    result = _check(m, path, read_measurements, TARGET_COLUMNS)
    if result is None:
        return
    if not result.has_targets:
        # the pose or target column was renamed away and q,x rows read as TCP measurements
        _finite(result.q, result.position)
        return
    _finite(result.q, result.target_position)
    assert result.target_position.shape == (len(result.target_names), 3)
    assert result.target_pose.max() < result.n_poses
    if m.lossless:
        assert result.labels == tuple(str(k + 1) for k in range(N))
        np.testing.assert_array_equal(result.q, np.radians(Q))


# --- targets and registration --------------------------------------------------------------------------

XYZ_HEADER = ["x", "y", "z"]
XYZ_ROWS = [[_fmt(v) for v in X[k]] for k in range(N)]
XYZ_COLUMNS = dict.fromkeys(XYZ_HEADER, MAX_ABS_MM)


def _iter_all(path: Path, chunk_rows: int) -> np.ndarray:
    firsts, chunks = [], []
    for first, x in iter_targets(path, chunk_rows=chunk_rows):
        firsts.append(first)
        chunks.append(x)
    assert firsts == sorted(firsts)
    return np.vstack(chunks)


@SETTINGS
@given(mutations(XYZ_HEADER, XYZ_ROWS), st.sampled_from([1, 2, 100_000]))
def test_target_csv_both_readers_agree(workdir: Path, m: Mutated, chunk_rows: int) -> None:
    path = workdir / "targets.csv"
    path.write_bytes(m.file.to_bytes())
    whole = _check(m, path, read_targets, XYZ_COLUMNS)
    streamed = _check(m, path, lambda p: _iter_all(p, chunk_rows), XYZ_COLUMNS)
    # the streaming reader (compensate) and the whole-file reader accept the same files, with the same values
    assert (whole is None) == (streamed is None), (whole, streamed)
    if whole is None:
        return
    _finite(whole)
    np.testing.assert_array_equal(whole, streamed)
    if m.lossless:
        np.testing.assert_array_equal(whole, X)


def test_readers_number_rows_as_the_file_shows_them(workdir: Path) -> None:
    """Blank lines before a bad cell: every reader gives the row a text editor or spreadsheet shows."""
    path = workdir / "blank.csv"
    path.write_text("x,y,z\n\n1,2,3\n\n4,five,6\n")
    for read in (read_targets, lambda p: _iter_all(p, 1), lambda p: _iter_all(p, 100)):
        with pytest.raises(PkmcalError, match=r"blank.csv, row 5, column y: 'five' is not a number"):
            read(path)
    lines = [",".join(MEAS_HEADER), "", *(",".join(r) for r in MEAS_ROWS)]
    lines[4] = lines[4].replace(MEAS_ROWS[2][7], "x")
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(PkmcalError, match=r"blank.csv, row 5, column ry: 'x' is not a number"):
        read_measurements(path)
    lines = [",".join(REG_HEADER), *(",".join(r) for r in REG_ROWS)]
    lines.insert(3, "")
    lines[5] = lines[5].replace(REG_ROWS[3][0], "")
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(PkmcalError, match=r"blank.csv, row 6, column x_base: empty cell"):
        read_registration(path)


REG_HEADER = ["x_base", "y_base", "z_base", "x", "y", "z"]
REG_ROWS = [[_fmt(v) for v in (*X[k], *(X[k] + 1000.0))] for k in range(N)]
REG_COLUMNS = dict.fromkeys(REG_HEADER, MAX_ABS_MM)


@SETTINGS
@given(mutations(REG_HEADER, REG_ROWS))
def test_registration_csv(workdir: Path, m: Mutated) -> None:
    path = workdir / "reg.csv"
    path.write_bytes(m.file.to_bytes())
    result = _check(m, path, read_registration, REG_COLUMNS)
    if result is None:
        return
    base, tracker = result
    _finite(base, tracker)
    assert base.shape == tracker.shape and base.shape[0] >= 3
    if m.lossless:
        np.testing.assert_array_equal(base, X)


# --- robot files --------------------------------------------------------------------------------------

ROBOT = DeltaGeometry(
    targets=(("T1", (60.0, 0.0, -20.0)),),
    name="picker 3",
    serial="D-0042",
    joint_limits=((math.radians(-60.0), math.radians(80.0)),) * 3,
)
ROBOT_LINES = robot_to_toml(ROBOT).splitlines()

TOML_VALUES = st.sampled_from(
    [
        "nan",
        "inf",
        "-inf",
        "1e300",
        "-1e308",
        "0",
        "-1",
        "0.001",
        "1e-300",
        '"text"',
        "true",
        "[]",
        "[1, 2]",
        "[1, 2, 3]",
        "[nan, 0, 0]",
        '["a", "b", "c"]',
        "{}",
        "{ a = 1 }",
        "2024-01-01",
        "",
        "=",
        "100",
        "[-180, 180, 200]",
        "[90, 80, 70]",
    ]
)


@st.composite
def robot_texts(draw: st.DrawFn, base: tuple[str, ...] = tuple(ROBOT_LINES)) -> tuple[bytes, bool]:
    lines = list(base)
    lossless = True
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(["value", "delete", "duplicate", "rename", "flip", "bom", "crlf", "cut"]))
        k = draw(st.integers(0, len(lines) - 1))
        if kind == "value" and "=" in lines[k]:
            key = lines[k].split("=", 1)[0]
            lines[k] = f"{key}= {draw(TOML_VALUES)}"
            lossless = False
        elif kind == "delete":
            del lines[k]
            lossless = False
        elif kind == "duplicate":
            lines.insert(k, lines[k])
            lossless = False
        elif kind == "rename" and "=" in lines[k]:
            lines[k] = draw(st.text("abcdxyz_", min_size=1, max_size=5)) + " =" + lines[k].split("=", 1)[1]
            lossless = False
        elif kind in ("flip", "bom", "crlf", "cut"):
            lines.append(f"#{kind}")  # applied to the bytes below
        if not lines:
            lines = [""]
    newline = "\r\n" if "#crlf" in lines else "\n"
    raw = newline.join(ln for ln in lines if not ln.startswith("#")).encode() + newline.encode()
    if "#bom" in lines:
        raw = b"\xef\xbb\xbf" + raw
    if "#flip" in lines:
        buf = bytearray(raw)
        buf[draw(st.integers(0, len(buf) - 1))] ^= draw(st.integers(1, 255))
        raw = bytes(buf)
        lossless = False
    if "#cut" in lines:
        raw = raw[: draw(st.integers(0, len(raw)))]
        lossless = False
    return raw, lossless


@SETTINGS
@given(robot_texts())
def test_robot_toml(workdir: Path, case: tuple[bytes, bool]) -> None:
    raw, lossless = case
    path = workdir / "robot.toml"
    path.write_bytes(raw)
    try:
        g = delta_geometry(load_robot(path))
    except PkmcalError as exc:
        assert "robot.toml" in str(exc), str(exc)
        assert not lossless, str(exc)
        return
    # a valid parse: finite, in millimetres, assemblable, and written back as it was read
    for name in ("base_radius", "arm_length", "rod_length", "platform_radius", "rod_spacing"):
        assert 0 < getattr(g, name) <= 1e6
    _finite(g.tcp, [p for _, p in g.targets])
    if g.joint_limits is not None:
        assert all(-math.pi <= lo < hi <= math.pi for lo, hi in g.joint_limits)
    again = workdir / "again.toml"
    again.write_text(robot_to_toml(g))
    assert delta_geometry(load_robot(again)) == g
    if lossless:
        assert g == ROBOT


#: A printer (kind = "linear_delta", joints in mm) with every optional key of a robot file.
PRINTER = Robot(
    kind="linear_delta",
    geometry=LinearDeltaGeometry(),
    tool=(0.0, 0.0, -30.0),
    targets=(("T1", (20.0, 0.0, -5.0)),),
    name="kossel",
    serial="K-7",
    joint_limits=((0.0, 600.0),) * 3,
)


@SETTINGS
@given(robot_texts(tuple(robot_to_toml(PRINTER).splitlines())))
def test_linear_delta_robot_toml(workdir: Path, case: tuple[bytes, bool]) -> None:
    raw, lossless = case
    path = workdir / "printer.toml"
    path.write_bytes(raw)
    try:
        robot = load_robot(path)
    except PkmcalError as exc:
        assert "printer.toml" in str(exc), str(exc)
        assert not lossless, str(exc)
        return
    # A valid parse: a printer of finite millimetres, written back as it was read.
    if robot.kind == "linear_delta":
        g = robot.geometry
        for name in ("tower_radius", "effector_radius", "rod_length", "rod_spacing", "print_radius"):
            assert 0 < getattr(g, name) <= 1e6
        assert g.tcp == robot.tool
    _finite(robot.tool, [p for _, p in robot.targets])
    if robot.joint_limits is not None:
        assert all(np.isfinite(lo) and np.isfinite(hi) and lo < hi for lo, hi in robot.joint_limits)
    again = workdir / "again.toml"
    again.write_text(robot_to_toml(robot))
    assert load_robot(again) == robot
    if lossless:
        assert robot == PRINTER


# --- calibration files ----------------------------------------------------------------------------------


def _calibration(model: str) -> dict[str, Any]:
    layout = COMPLETE_LAYOUT if model == "complete" else CLASSICAL_LAYOUT  # "simplified": 33 errors
    values = np.random.default_rng(3).normal(0.0, 0.1, layout.size)
    return {
        "model": model,
        "robot": robot_to_dict(ROBOT),
        "parameters": [
            {"name": n, "value": float(v), "unit": u}
            for n, v, u in zip(layout.names, values, layout.display_units, strict=True)
        ],
    }


#: Replacement values of a calibration file's entries. The lists and dicts are mutated in the file
#: being built (a later mutation may pick a path inside one): each draw gets a copy of its own, so a
#: draw never changes the examples (that made the strategy's draws depend on the earlier examples, and
#: hypothesis stop with FlakyStrategyDefinition when it replayed one).
JSON_EXAMPLES: tuple[Any, ...] = (
    None, True, 0, -1, 1e300, "x", "nan", [], {}, [1, 2, 3], {"a": 1}, "complete", "simplified", "deg",
)  # fmt: skip
JSON_VALUES = st.sampled_from(JSON_EXAMPLES).map(copy.deepcopy)


def _paths(obj: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = [prefix]
    if isinstance(obj, dict):
        for k, v in obj.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out += _paths(v, (*prefix, i))
    return out


@st.composite
def calibration_texts(draw: st.DrawFn) -> tuple[bytes, bool]:
    data = _calibration(draw(st.sampled_from(["complete", "simplified"])))
    lossless = True
    for _ in range(draw(st.integers(1, 3))):
        paths = [p for p in _paths(data) if p]
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = data
        for key in path[:-1]:
            parent = parent[key]
        kind = draw(st.sampled_from(["value", "delete", "nan"]))
        lossless = False
        if kind == "delete":
            del parent[path[-1]]
        elif kind == "nan":
            parent[path[-1]] = float(draw(st.sampled_from(["nan", "inf", "-inf"])))
        else:
            parent[path[-1]] = draw(JSON_VALUES)
    raw = json.dumps(data).encode()
    if draw(st.booleans()):
        buf = bytearray(raw)
        buf[draw(st.integers(0, len(buf) - 1))] ^= draw(st.integers(1, 255))
        raw = bytes(buf)
        lossless = False
    return raw, lossless


def test_calibration_strategy_builds_fresh_values() -> None:
    """Deterministic: two runs of the calibration strategy with the same seed draw the same files, and a
    drawn list or dict is never one of :data:`JSON_EXAMPLES` (which a mutation would then change)."""
    examples = copy.deepcopy(JSON_EXAMPLES)

    def draws() -> list[tuple[bytes, bool]]:
        seen: list[tuple[bytes, bool]] = []

        @settings(derandomize=True, database=None, max_examples=200, deadline=None)
        @given(calibration_texts(), JSON_VALUES)
        def run(case: tuple[bytes, bool], value: Any) -> None:
            seen.append(case)
            assert all(value is not e for e in JSON_EXAMPLES if isinstance(e, (list, dict)))

        run()
        return seen

    first = draws()
    assert len(first) == 200 and first == draws()
    assert JSON_EXAMPLES == examples


def _read_calibration(path: Path) -> Any:
    """The JSON object of the file (the CLI's reader), then :func:`calibration_from_dict`."""
    from pkmcal.io.calibration_file import read_calibration_json

    return calibration_from_dict(read_calibration_json(path), source=str(path))


@SETTINGS
@given(calibration_texts())
def test_calibration_json(workdir: Path, case: tuple[bytes, bool]) -> None:
    raw, lossless = case
    path = workdir / "calib.json"
    path.write_bytes(raw)
    try:
        cal = _read_calibration(path)
    except PkmcalError as exc:
        assert "calib.json" in str(exc), str(exc)
        assert not lossless
        return
    _finite(cal.dk)
    assert cal.dk.shape == (cal.layout.size,)
    assert np.all(np.abs(cal.layout.to_display(cal.dk)) <= 1e6)
