"""Robot, measurement, target and calibration files: round trips and clear errors for bad input."""

from pathlib import Path

import numpy as np
import pytest

from pkmcal import PkmcalError
from pkmcal.delta_calibration import calibration_from_dict
from pkmcal.delta_simplified import DeltaGeometry
from pkmcal.measurements import (
    Measurements,
    read_measurements,
    read_targets,
    write_joints,
    write_measurements,
)
from pkmcal.robotfile import load_robot, robot_to_dict, robot_to_toml

GOOD_ROBOT = robot_to_toml(DeltaGeometry())


def write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_robot_file_round_trip(tmp_path: Path) -> None:
    g = DeltaGeometry(base_radius=180.0, tcp=(1.0, 2.0, -250.0))
    assert load_robot(write(tmp_path, "r.toml", robot_to_toml(g))) == g
    assert load_robot(write(tmp_path, "d.toml", GOOD_ROBOT)) == DeltaGeometry()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("kind = 'delta'\n[geometry\n", "not valid TOML"),
        ("[geometry]\nbase_radius = 1\n", "missing key 'kind'"),
        (GOOD_ROBOT.replace('"delta"', '"hexapod"'), "kind = 'hexapod' is not supported"),
        (GOOD_ROBOT.replace("arm_length = 500.0\n", ""), "missing key(s) in [geometry]: arm_length"),
        (GOOD_ROBOT + "colour = 3\n", "unknown key(s) in [geometry]: colour"),
        (
            GOOD_ROBOT.replace("rod_length = 1105.93", 'rod_length = "long"'),
            "geometry.rod_length must be a number",
        ),
        (GOOD_ROBOT.replace("rod_length = 1105.93", "rod_length = -5.0"), "rod_length must be a positive"),
        (GOOD_ROBOT.replace("tcp = [0.0, 0.0, -100.0]", "tcp = [0.0, -100.0]"), "tcp must be a list of 3"),
    ],
)
def test_bad_robot_files(tmp_path: Path, text: str, message: str) -> None:
    path = write(tmp_path, "bad.toml", text)
    with pytest.raises(PkmcalError) as exc:
        load_robot(path)
    assert message in str(exc.value)
    assert "bad.toml" in str(exc.value)


def test_missing_robot_file(tmp_path: Path) -> None:
    with pytest.raises(PkmcalError, match="cannot read robot file"):
        load_robot(tmp_path / "nope.toml")


def test_measurement_round_trip_with_and_without_orientation(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    q = rng.uniform(-0.5, 0.5, (4, 3))
    pos = rng.uniform(-500, 500, (4, 3))
    rot = rng.uniform(-0.01, 0.01, (4, 3))
    for r in (rot, None):
        m = Measurements(q=q, position=pos, rotvec=r)
        path = tmp_path / "m.csv"
        write_measurements(path, m)
        back = read_measurements(path)
        np.testing.assert_allclose(back.q, q, rtol=1e-15)
        np.testing.assert_array_equal(back.position, pos)
        assert back.position_only == (r is None)
        if r is not None:
            assert back.rotvec is not None
            np.testing.assert_allclose(back.rotvec, r, rtol=1e-15)


def test_extra_columns_are_ignored_and_degrees_are_read(tmp_path: Path) -> None:
    path = write(tmp_path, "m.csv", "note,q1,q2,q3,x,y,z\nhello,90,0,-45,1,2,3\n")
    m = read_measurements(path)
    np.testing.assert_allclose(m.q, np.radians([[90, 0, -45]]))
    assert m.position_only


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "is empty"),
        ("q1,q2,q3,x,y,z\n", "no data rows"),
        ("q1,q2,q3,x,y\n1,2,3,4,5\n", "missing: z"),
        ("q1,q2,q3,x,y,z,x\n1,2,3,4,5,6,7\n", "duplicated column(s) x"),
        ("q1,q2,q3,x,y,z\n1,2,3,4,5,6\n1,2,abc,4,5,6\n", "row 3, column q3: 'abc' is not a number"),
        ("q1,q2,q3,x,y,z\n1,2,3,4,nan,6\n", "row 2, column y: 'nan' is not a finite number"),
        ("q1,q2,q3,x,y,z\n1,2,3,4,,6\n", "row 2, column y: empty cell"),
        ("q1,q2,q3,x,y,z,rx,ry\n1,2,3,4,5,6,0,0\n", "orientation needs all of rx,ry,rz; missing: rz"),
    ],
)
def test_bad_measurement_files(tmp_path: Path, text: str, message: str) -> None:
    path = write(tmp_path, "meas.csv", text)
    with pytest.raises(PkmcalError) as exc:
        read_measurements(path)
    assert message in str(exc.value)
    assert "meas.csv" in str(exc.value)


def test_targets_and_joints(tmp_path: Path) -> None:
    x = read_targets(write(tmp_path, "t.csv", "x,y,z\n0,0,-1000\n1.5,2,-900\n"))
    np.testing.assert_array_equal(x, [[0, 0, -1000], [1.5, 2, -900]])
    with pytest.raises(PkmcalError, match="missing: y"):
        read_targets(write(tmp_path, "t2.csv", "x,z\n0,1\n"))
    write_joints(tmp_path / "j.csv", np.radians([[10.0, -20.0, 30.0]]))
    lines = (tmp_path / "j.csv").read_text().splitlines()
    assert lines[0] == "q1,q2,q3"
    np.testing.assert_allclose([float(v) for v in lines[1].split(",")], [10, -20, 30])


def test_bad_calibration_dicts() -> None:
    with pytest.raises(PkmcalError, match="missing key 'model'"):
        calibration_from_dict({})
    with pytest.raises(PkmcalError, match="model must be one of"):
        calibration_from_dict({"model": "quadratic", "robot": {}, "parameters": []})
    robot = robot_to_dict(DeltaGeometry())
    with pytest.raises(PkmcalError, match="parameters missing"):
        calibration_from_dict({"model": "simplified", "robot": robot, "parameters": []})
    bad = [{"name": "P1x", "value": 0.1, "unit": "deg"}]
    with pytest.raises(PkmcalError, match="unit 'deg', expected 'mm'"):
        calibration_from_dict({"model": "simplified", "robot": robot, "parameters": bad})


def test_chunked_targets_equal_the_whole_file_and_name_bad_rows(tmp_path: Path) -> None:
    from pkmcal.measurements import format_joint_rows, iter_targets

    rng = np.random.default_rng(1)
    x = rng.normal(size=(25, 3)) * 300
    path = tmp_path / "t.csv"
    lines = ["note,x,y,z"] + [f"a,{r[0]!r},{r[1]!r},{r[2]!r}" for r in x.tolist()]
    lines.insert(10, "")  # a blank line is skipped
    path.write_text("\n".join(lines) + "\n")
    chunks = list(iter_targets(path, chunk_rows=7))
    np.testing.assert_array_equal(np.concatenate([c for _, c in chunks]), x)
    np.testing.assert_array_equal(read_targets(path), x)
    assert chunks[0][0] == 2 and chunks[1][0] == 9
    lines[20] = "a,1.0,oops,3.0"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(PkmcalError, match="row 21, column y: 'oops' is not a number"):
        list(iter_targets(path, chunk_rows=7))
    # The joint text round-trips exactly (shortest repr, degrees).
    q = rng.normal(size=(4, 3))
    back = np.radians(
        np.array([[float(v) for v in ln.split(",")] for ln in format_joint_rows(q).splitlines()])
    )
    np.testing.assert_allclose(back, q, rtol=1e-15)
