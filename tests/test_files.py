"""Robot, measurement, target and calibration files: round trips and clear errors for bad input."""

from pathlib import Path

import numpy as np
import pytest

from pkmcal import PkmcalError
from pkmcal.identification.calibration import calibration_from_dict
from pkmcal.io.measurements import (
    Measurements,
    read_measurements,
    read_targets,
    write_joints,
    write_measurements,
)
from pkmcal.io.robot_file import load_robot, robot_to_dict, robot_to_toml
from pkmcal.robots.rotary_delta import delta_geometry
from pkmcal.robots.rotary_delta.classical import DeltaGeometry

GOOD_ROBOT = robot_to_toml(DeltaGeometry())


def load_delta(path: Path) -> DeltaGeometry:
    """The rotary Delta's geometry (with the tool, targets, name and limits) of a robot file."""
    return delta_geometry(load_robot(path))


def write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_robot_file_round_trip(tmp_path: Path) -> None:
    g = DeltaGeometry(base_radius=180.0, tcp=(1.0, 2.0, -250.0))
    assert load_delta(write(tmp_path, "r.toml", robot_to_toml(g))) == g
    assert load_delta(write(tmp_path, "d.toml", GOOD_ROBOT)) == DeltaGeometry()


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
    from pkmcal.io.measurements import format_joint_rows, iter_targets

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


# --- issue 9: new robot-file keys and messages ---------------------------------------------------------

LIMITED = GOOD_ROBOT.replace('kind = "delta"\n', 'kind = "delta"\nname = "picker 3"\nserial = "D-0042"\n') + (
    "\n[limits]\nq_min_deg = -60\nq_max_deg = [80, 85.5, 90]\n"
)


def test_robot_name_serial_and_joint_limits(tmp_path: Path) -> None:
    g = load_delta(write(tmp_path, "r.toml", LIMITED))
    assert (g.name, g.serial) == ("picker 3", "D-0042")
    assert g.joint_limits == (
        (np.radians(-60.0), np.radians(80.0)),
        (np.radians(-60.0), np.radians(85.5)),
        (np.radians(-60.0), np.radians(90.0)),
    )
    d = robot_to_dict(g)
    assert d["name"] == "picker 3" and d["serial"] == "D-0042"
    assert d["limits"] == {"q_min_deg": [-60.0, -60.0, -60.0], "q_max_deg": [80.0, 85.5, 90.0]}
    # written back and read again: the same robot; without the keys, none of them is written
    assert load_delta(write(tmp_path, "again.toml", robot_to_toml(g))) == g
    plain = robot_to_dict(DeltaGeometry())
    assert "name" not in plain and "serial" not in plain and "limits" not in plain
    assert DeltaGeometry().joint_limits is None and DeltaGeometry().name == ""
    # names with quotes, backslashes and non-ASCII survive the round trip
    odd = DeltaGeometry(name='Zelle "Süd" \\ 2', serial="\t7", targets=(("T 1", (1.0, 2.0, 3.0)),))
    assert load_delta(write(tmp_path, "odd.toml", robot_to_toml(odd))) == odd


@pytest.mark.parametrize(
    ("limits", "message"),
    [
        ("q_min_deg = 10\nq_max_deg = 10\n", "joint 1: q_min_deg = 10 must be below q_max_deg = 10"),
        ("q_min_deg = [-60, -60, 95]\nq_max_deg = 90\n", "joint 3: q_min_deg = 95 must be below"),
        ("q_min_deg = [-60, -60]\nq_max_deg = 90\n", "limits.q_min_deg must be a number (deg) for all three"),
        ("q_min_deg = '-60'\nq_max_deg = 90\n", "limits.q_min_deg must be a number"),
        ("q_min_deg = -60\n", "[limits] needs both q_min_deg and q_max_deg; missing: q_max_deg"),
        (
            "q_min_deg = -60\nq_max_deg = 200\n",
            "limits.q_max_deg of joint 1 must be a finite angle within -180",
        ),
        ("q_min_deg = nan\nq_max_deg = 90\n", "must be a finite angle"),
        ("q_min = -60\nq_max_deg = 90\n", "unknown key(s) in [limits]: q_min"),
    ],
)
def test_bad_joint_limits(tmp_path: Path, limits: str, message: str) -> None:
    path = write(tmp_path, "lim.toml", GOOD_ROBOT + "\n[limits]\n" + limits)
    with pytest.raises(PkmcalError) as exc:
        load_robot(path)
    assert message in str(exc.value) and "lim.toml" in str(exc.value)


def test_bad_limits_and_names_in_code() -> None:
    with pytest.raises(PkmcalError, match="joint 2: the lower limit 10 deg must be below the upper limit 5"):
        DeltaGeometry(joint_limits=((-1.0, 1.0), (np.radians(10), np.radians(5)), (-1.0, 1.0)))
    with pytest.raises(PkmcalError, match="three finite"):
        DeltaGeometry(joint_limits=((-1.0, 1.0),))
    with pytest.raises(PkmcalError, match="within -180 to 180 deg"):
        DeltaGeometry(joint_limits=((-4.0, 1.0),) * 3)
    with pytest.raises(PkmcalError, match=r"DeltaGeometry\.serial must be a string"):
        DeltaGeometry(serial=42)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (GOOD_ROBOT.replace('kind = "delta"\n', 'kind = "delta"\nname = 3\n'), "name must be a string"),
        (GOOD_ROBOT + "owner = 'me'\n", "unknown key(s) in [geometry]: owner"),
        ("colour = 3\n" + GOOD_ROBOT, "unknown key(s) colour (expected kind, name, serial"),
        (
            GOOD_ROBOT.replace("rod_length = 1105.93", "rod_length = 100.0"),
            "cannot be assembled at q = 0 (arms horizontal): rod_length = 100 mm is not longer than "
            "base_radius + arm_length - platform_radius = 651.98 mm",
        ),
        (
            GOOD_ROBOT.replace("rod_length = 1105.93", "rod_length = 651.98"),
            "cannot be assembled at q = 0",
        ),
        (
            "\n".join(
                ln.replace(" = 200.0", " = 0.2")
                .replace(" = 500.0", " = 0.5")
                .replace(" = 1105.93", " = 1.10593")
                .replace(" = 48.02", " = 0.04802")
                .replace(" = 100.0", " = 0.1")
                for ln in GOOD_ROBOT.splitlines()
            ),
            "every length in [geometry] is below 5 mm (the longest is rod_length = 1.10593); robot files "
            "are in millimetres",
        ),
        (
            GOOD_ROBOT.replace("rod_length = 1105.93", "rod_length = 1e300"),
            "rod_length = 1e+300 is not a plausible",
        ),
        (
            GOOD_ROBOT.replace("rod_length = 1105.93", "rod_length = inf"),
            "rod_length = inf is not a plausible",
        ),
        (GOOD_ROBOT.replace("tcp = [0.0, 0.0, -100.0]", "tcp = [0.0, 0.0, nan]"), "geometry.tcp = nan"),
    ],
)
def test_bad_robot_files_issue_9(tmp_path: Path, text: str, message: str) -> None:
    path = write(tmp_path, "bad.toml", text)
    with pytest.raises(PkmcalError) as exc:
        load_robot(path)
    assert message in str(exc.value) and "bad.toml" in str(exc.value)


def test_robot_file_with_bom_crlf_or_other_bytes(tmp_path: Path) -> None:
    g = load_robot(write(tmp_path, "r.toml", LIMITED))
    bom = tmp_path / "bom.toml"
    bom.write_bytes(b"\xef\xbb\xbf" + LIMITED.replace("\n", "\r\n").encode())
    assert load_robot(bom) == g
    latin = tmp_path / "latin.toml"
    latin.write_bytes(LIMITED.replace("picker 3", "Zelle S\xfcd").encode("latin-1"))
    with pytest.raises(PkmcalError, match=r"latin.toml is not UTF-8 text \(line 2: byte 0xfc\); save it as"):
        load_robot(latin)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("q1;q2;q3;x;y;z\n1;2;3;4;5;6\n", "the file seems to use ';' as separator"),
        ("q1\tq2\tq3\tx\ty\tz\n1\t2\t3\t4\t5\t6\n", "the file seems to use tabs as separator"),
        (
            "q1,q2,q3,x,y,z\n1,2,3;4;5;6\n",
            "row 2, column q3: '3;4;5;6' is not a number (the row seems to use",
        ),
        ("q1,q2,q3,x,y,z\n1,2,3,4,5,6,7\n", "row 2: 7 cells but the header has 6 columns"),
        (
            "q1,q2,q3,x,y,z\n1,2,3,1e300,5,6\n",
            "row 2, column x: '1e300' is not a plausible value (|x| must be",
        ),
        (
            "q1,q2,q3,x,y,z\n1,2,3600,4,5,6\n",
            "row 2, column q3: '3600' is not a plausible value (|q3| must be",
        ),
        ("q1,q2,q3,x,y,z\n\n\n1,2,3,4,5,6\n1,2,3,4,,6\n", "row 5, column y: empty cell"),
        (
            "Q1,Q2,Q3,X,Y,Z\n1,2,3,4,5,6\n",
            "missing: q1, q2, q3, x, y, z (header: Q1,Q2,Q3,X,Y,Z; column names",
        ),
    ],
)
def test_bad_measurement_files_issue_9(tmp_path: Path, text: str, message: str) -> None:
    path = write(tmp_path, "meas.csv", text)
    with pytest.raises(PkmcalError) as exc:
        read_measurements(path)
    assert message in str(exc.value) and "meas.csv" in str(exc.value)


def test_csv_with_bom_crlf_trailing_comma_or_other_bytes(tmp_path: Path) -> None:
    path = tmp_path / "m.csv"
    path.write_bytes(b"\xef\xbb\xbfq1,q2,q3,x,y,z\r\n10,20,30,4,5,6,\r\n")
    m = read_measurements(path)
    np.testing.assert_array_equal(m.position, [[4.0, 5.0, 6.0]])
    path.write_bytes(b"x,y,z\n1,2,3\n4,5,6\xb0\n")
    for read in (read_targets, read_measurements):
        with pytest.raises(PkmcalError, match=r"m.csv, row 3: byte 0xb0 is not UTF-8 text"):
            read(path)


def test_kinematics_errors_number_poses_from_1_in_the_users_terms() -> None:
    from pkmcal.params import relabel_pose
    from pkmcal.robots.rotary_delta.classical import forward_simplified, inverse_simplified

    g = DeltaGeometry(rod_length=700.0)
    q = np.radians([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 0.0, 150.0]])  # the third has no solution
    with pytest.raises(PkmcalError) as exc:
        forward_simplified(q, g)
    msg = str(exc.value)
    assert msg.startswith("the joints of pose 3 (q = 0, 0, 150 deg) have no forward solution")
    assert "FPR" not in msg and "pose 2" not in msg
    # a caller that knows the file's labels names the pose as the file does
    assert str(relabel_pose(exc.value, ["7", "8", "12"])).startswith("the joints of pose 12 (q = 0, 0, 150")
    with pytest.raises(PkmcalError) as exc:
        inverse_simplified([[0.0, 0.0, -1000.0], [0.0, 0.0, -3000.0]], g)
    assert str(exc.value).startswith("target 2 (x = [0.0, 0.0, -3000.0] mm) is out of reach of chain 1")
    with pytest.raises(PkmcalError) as exc:
        inverse_simplified([[0.0, 0.0, -3000.0]], g)
    assert str(exc.value).startswith("the target (x = [0.0, 0.0, -3000.0] mm) is out of reach")
    other = PkmcalError("not about a pose")
    assert relabel_pose(other, ["1"]) is other
