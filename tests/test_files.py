"""Robot, measurement, target and calibration files: round trips and clear errors for bad input."""

from pathlib import Path

import numpy as np
import pytest

from pkmcal import PkmcalError
from pkmcal.data import Measurements
from pkmcal.io.calibration_file import calibration_from_dict
from pkmcal.io.measurements import read_measurements, read_targets, write_joints, write_measurements
from pkmcal.io.robot_file import load_robot, robot_to_dict, robot_to_toml
from pkmcal.params import ParameterLayout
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


# --- issue 10: robot files and joint columns for every kind -------------------------------------------

LINEAR = (
    'kind = "linear_delta"\n\n[geometry]  # mm\ntower_radius = 180.0\neffector_radius = 40.0\n'
    "rod_length = 300.0\nrod_spacing = 50.0\nprint_radius = 120.0\n"
    "tcp = [0.0, 0.0, -30.0]  # tool point, plate frame\n"
)


def test_linear_delta_robot_file_round_trip(tmp_path: Path) -> None:
    from pkmcal.robots import get_kind

    robot = load_robot(write(tmp_path, "printer.toml", LINEAR))
    assert robot == get_kind("linear_delta").default_robot()
    assert robot_to_toml(robot) == LINEAR
    limited = LINEAR + "\n[limits]\nq_min_mm = 5\nq_max_mm = [400, 410.5, 420]\n"
    robot = load_robot(write(tmp_path, "limited.toml", 'name = "kossel"\n' + limited))
    # Prismatic joints: limits in mm in the file and inside, as typed.
    assert robot.joint_limits == ((5.0, 400.0), (5.0, 410.5), (5.0, 420.0))
    assert robot.name == "kossel"
    d = robot_to_dict(robot)
    assert d["limits"] == {"q_min_mm": [5.0, 5.0, 5.0], "q_max_mm": [400.0, 410.5, 420.0]}
    assert d["geometry"]["tcp"] == [0.0, 0.0, -30.0] and d["kind"] == "linear_delta"
    assert load_robot(write(tmp_path, "again.toml", robot_to_toml(robot))) == robot


def test_rotary_robot_to_dict_accepts_a_robot_or_a_geometry() -> None:
    from pkmcal.robots import as_robot

    g = DeltaGeometry(targets=(("T1", (60.0, 0.0, -20.0)),), joint_limits=((-1.0, 1.0),) * 3)
    assert robot_to_dict(as_robot(g)) == robot_to_dict(g)
    assert robot_to_toml(as_robot(g)) == robot_to_toml(g)
    assert robot_to_dict(g)["limits"]["q_min_deg"] == [float(f"{np.degrees(-1.0):.12g}")] * 3


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (LINEAR.replace("tower_radius", "base_radius"), "unknown key(s) in [geometry]: base_radius"),
        (LINEAR.replace("rod_spacing = 50.0\n", ""), "missing key(s) in [geometry]: rod_spacing"),
        (LINEAR.replace("tcp = [0.0, 0.0, -30.0]", "tcp = [0.0, -30.0]"), "tcp must be a list of 3"),
        (LINEAR.replace("rod_length = 300.0", "rod_length = 200.0"), "geometry.rod_length (200 mm) must"),
        (
            LINEAR.replace("rod_length = 300.0", "rod_length = 1e300"),
            "geometry.rod_length = 1e+300 is not a plausible value (a finite number of mm",
        ),
        (
            LINEAR.replace("rod_spacing = 50.0", "rod_spacing = nan"),
            "geometry.rod_spacing = nan is not a plausible",
        ),
        (
            LINEAR + "\n[limits]\nq_min_deg = -60\nq_max_deg = 80\n",
            "unknown key(s) in [limits]: q_max_deg, q_min_deg (expected q_min_mm, q_max_mm); the joints of "
            "a linear_delta robot are in mm",
        ),
        (
            LINEAR + "\n[limits]\nq_min_mm = [0, 0]\nq_max_mm = 400\n",
            "limits.q_min_mm must be a number (mm) for all three joints or a list of 3 numbers",
        ),
        (
            LINEAR + "\n[limits]\nq_min_mm = 400\nq_max_mm = 300\n",
            "[limits] of joint 1: q_min_mm = 400 must be below q_max_mm = 300",
        ),
        (
            LINEAR + "\n[limits]\nq_min_mm = 0\nq_max_mm = inf\n",
            "limits.q_max_mm of joint 1 must be a finite",
        ),
        (
            "\n".join(
                ln.replace("180.0", "0.18")
                .replace("40.0", "0.04")
                .replace("300.0", "0.3")
                .replace("50.0", "0.05")
                .replace("120.0", "0.12")
                for ln in LINEAR.splitlines()
            ),
            "every length in [geometry] is below 5 mm (the longest is rod_length = 0.3); robot files are in "
            "millimetres",
        ),
        (
            LINEAR.replace("print_radius = 120.0\n", "")
            .replace("180.0", "0.18")
            .replace("40.0", "0.04")
            .replace("300.0", "0.3")
            .replace("50.0", "0.05"),
            "these look like metres",
        ),
    ],
)
def test_bad_linear_delta_robot_files(tmp_path: Path, text: str, message: str) -> None:
    path = write(tmp_path, "printer.toml", text)
    with pytest.raises(PkmcalError) as exc:
        load_robot(path)
    assert message in str(exc.value)
    assert str(exc.value).startswith(str(path))


def test_degree_limits_are_still_degrees_for_the_rotary_delta(tmp_path: Path) -> None:
    text = GOOD_ROBOT + "\n[limits]\nq_min_mm = -60\nq_max_mm = 80\n"
    with pytest.raises(
        PkmcalError, match=r"expected q_min_deg, q_max_deg\); the joints of a delta robot are in deg"
    ):
        load_robot(write(tmp_path, "r.toml", text))


def linear_joints() -> ParameterLayout:
    from pkmcal.robots import get_kind

    return get_kind("linear_delta").models["complete"].joints


def test_mm_joints_are_read_and_written_as_they_are(tmp_path: Path) -> None:
    joints = linear_joints()
    rng = np.random.default_rng(4)
    q = rng.uniform(0.2, 1.4, (5, 3))  # small carriage heights: would look like radians as angles
    pos = rng.uniform(-100, 100, (5, 3))
    path = tmp_path / "m.csv"
    write_measurements(path, Measurements(q=q, position=pos, rotvec=None), joints)
    rows = [[float(v) for v in ln.split(",")] for ln in path.read_text().splitlines()[1:]]
    np.testing.assert_array_equal(np.array(rows)[:, :3], q)  # mm in the file, not degrees
    back = read_measurements(path, joints)
    np.testing.assert_array_equal(back.q, q)
    # The same file read as angles (no layout: the rotary Delta) is refused as radians.
    with pytest.raises(PkmcalError, match="look like radians"):
        read_measurements(path)
    # Plate-target rows too, and the joints of the compensation.
    targets = Measurements(
        q=q[:2],
        position=None,
        rotvec=None,
        target_pose=np.array([0, 0, 1, 1]),
        target_names=("T1", "T2", "T1", "T2"),
        target_position=rng.uniform(-100, 100, (4, 3)),
    )
    write_measurements(path, targets, joints)
    assert path.read_text().splitlines()[0] == "pose,target,q1,q2,q3,x,y,z"
    np.testing.assert_array_equal(read_measurements(path, joints).q, q[:2])
    write_joints(tmp_path / "j.csv", q, joints)
    lines = (tmp_path / "j.csv").read_text().splitlines()
    assert lines[0] == "q1,q2,q3"
    np.testing.assert_array_equal([[float(v) for v in ln.split(",")] for ln in lines[1:]], q)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            "q1,q2,q3,x,y,z\n1,2,3e7,4,5,6\n",
            "row 2, column q3: '3e7' is not a plausible value (|q3| must be at most 1e+06 mm)",
        ),
        ("q1,q2,x,y,z\n1,2,4,5,6\n", "needs columns q1,q2,q3,x,y,z; missing: q3"),
        (
            "pose,target,q1,q2,q3,x,y,z\n1,T1,100,200,300,1,2,3\n1,T2,100,200,300.5,1,2,3\n",
            "row 3: joints of pose '1' differ from its row 2 ([100.0, 200.0, 300.5] vs [100.0, 200.0, "
            "300.0] mm)",
        ),
    ],
)
def test_bad_mm_joint_files(tmp_path: Path, text: str, message: str) -> None:
    path = write(tmp_path, "meas.csv", text)
    with pytest.raises(PkmcalError) as exc:
        read_measurements(path, linear_joints())
    assert message in str(exc.value) and "meas.csv" in str(exc.value)
    # 3600 is a plausible carriage height in mm, not an angle
    ok = write(tmp_path, "ok.csv", "q1,q2,q3,x,y,z\n3600,2,3,4,5,6\n")
    assert read_measurements(ok, linear_joints()).q[0, 0] == 3600.0


def test_joint_files_check_the_number_of_joints(tmp_path: Path) -> None:
    with pytest.raises(PkmcalError, match=r"joints must have shape \(N, 3\) for the joints q1,q2,q3"):
        write_joints(tmp_path / "j.csv", np.zeros((2, 4)), linear_joints())
    assert not (tmp_path / "j.csv").exists()
