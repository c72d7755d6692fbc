"""Each row of the bad-input table in docs/formats.md: a clear error, exit code 2, no output file left."""

import subprocess
from pathlib import Path

import numpy as np
import pytest

from cli_runner import run_cli
from pkmcal.identification.calibration import random_errors, simulate_measurements, workspace_joints
from pkmcal.io.measurements import write_measurements
from pkmcal.io.robot_file import robot_to_toml
from pkmcal.robots.rotary_delta import complete as delta
from pkmcal.robots.rotary_delta.classical import DeltaGeometry

G = DeltaGeometry(targets=(("T1", (60.0, 0.0, -20.0)),))


def pkmcal(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return run_cli(*args)


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("bad")
    robot = d / "robot.toml"
    robot.write_text(robot_to_toml(G))
    rng = np.random.default_rng(0)
    dk = random_errors(delta.COMPLETE_LAYOUT, 0.3, 0.03, rng)
    meas = d / "meas.csv"
    write_measurements(meas, simulate_measurements(G, dk, workspace_joints(G, 30, rng), 0.01, 0.002, rng))
    return {"dir": d, "robot": robot, "meas": meas}


def failing_identify(files: dict[str, Path], csv_text: str | None, *extra: str) -> str:
    d = files["dir"]
    meas = files["meas"]
    if csv_text is not None:
        meas = d / "case.csv"
        meas.write_text(csv_text)
    out = d / "out" / "calib.json" if "--out" not in extra else None
    if out is not None:
        out.parent.mkdir(exist_ok=True)
        out.unlink(missing_ok=True)
    args = ["identify", "--robot", files["robot"], "--measurements", meas, "--validate", "none", *extra]
    proc = pkmcal(*args, *(["--out", out] if out is not None else []))
    assert proc.returncode == 2, proc.stderr
    if out is not None:
        assert not out.exists()
        assert not list(out.parent.glob(".*.tmp"))
    return proc.stderr


def good_lines(files: dict[str, Path]) -> list[str]:
    return files["meas"].read_text().splitlines()


def test_missing_column(files: dict[str, Path]) -> None:
    text = "\n".join(",".join(line.split(",")[:5]) for line in good_lines(files)) + "\n"
    err = failing_identify(files, text)
    assert "case.csv needs columns q1,q2,q3,x,y,z; missing: z" in err


def test_duplicated_column(files: dict[str, Path]) -> None:
    lines = good_lines(files)
    text = "\n".join([lines[0] + ",x"] + [ln + ",1" for ln in lines[1:]]) + "\n"
    assert "duplicated column(s) x" in failing_identify(files, text)


def test_nan_and_text_in_numbers(files: dict[str, Path]) -> None:
    lines = good_lines(files)
    cells = lines[3].split(",")
    cells[4] = "nan"
    err = failing_identify(files, "\n".join([*lines[:3], ",".join(cells), *lines[4:]]) + "\n")
    assert "row 4, column y: 'nan' is not a finite number" in err
    cells[4] = "12.5.3"
    err = failing_identify(files, "\n".join([*lines[:3], ",".join(cells), *lines[4:]]) + "\n")
    assert "row 4, column y: '12.5.3' is not a number" in err


def test_angles_that_look_like_radians(files: dict[str, Path]) -> None:
    lines = good_lines(files)
    rows = []
    for ln in lines[1:]:
        c = ln.split(",")
        c[:3] = [f"{np.radians(float(v)):.6f}" for v in c[:3]]
        rows.append(",".join(c))
    err = failing_identify(files, "\n".join([lines[0], *rows]) + "\n")
    assert "look like radians" in err and "must be in degrees" in err


def test_unknown_target_name(files: dict[str, Path]) -> None:
    text = "pose,target,q1,q2,q3,x,y,z\n" + "".join(
        f"{k},{name},{-20 + k},{-10 + k},{k - 5},1,2,-1000\n" for k in range(1, 12) for name in ("T1", "T9")
    )
    err = failing_identify(files, text)
    assert "target 'T9' (pose 1) is not defined in the robot file's [targets] (T1)" in err


def test_fewer_poses_than_parameters(files: dict[str, Path]) -> None:
    text = "\n".join(good_lines(files)[:6]) + "\n"
    assert "too few measurements" in failing_identify(files, text)


def test_solver_that_does_not_converge(files: dict[str, Path]) -> None:
    assert "did not converge" in failing_identify(files, None, "--max-evaluations", "1")


def test_malformed_options(files: dict[str, Path]) -> None:
    assert "--fix 'l11': expected NAME=VALUE" in failing_identify(files, None, "--fix", "l11")
    assert "--prior 'l11=0.1': expected NAME=VALUE+-STD" in failing_identify(
        files, None, "--prior", "l11=0.1"
    )
    assert "unknown parameter 'l99'" in failing_identify(files, None, "--fix", "l99=1")
    assert "--registration needs --frame tracker" in failing_identify(
        files, None, "--registration", str(files["meas"])
    )
    assert "validation must be" in failing_identify(files, None, "--validate", "kfold:1")


def test_bad_registration(files: dict[str, Path]) -> None:
    reg = files["dir"] / "reg.csv"
    reg.write_text("x_base,y_base,z_base,x,y,z\n0,0,0,1,1,1\n1,0,0,2,1,1\n")
    err = failing_identify(files, None, "--frame", "tracker", "--registration", str(reg))
    assert "reg.csv: a registration needs at least 3 points" in err
    reg.write_text("x_base,y_base,z_base,x,y,z\n0,0,0,0,0,0\n1,0,0,1,0,0\n2,0,0,2,0,0\n")
    assert "collinear" in failing_identify(files, None, "--frame", "tracker", "--registration", str(reg))


def test_unwritable_output(files: dict[str, Path]) -> None:
    blocker = files["dir"] / "a_file"
    blocker.write_text("x")
    err = failing_identify(files, None, "--out", str(blocker / "calib.json"))
    assert "cannot write" in err and "calib.json" in err


def test_target_out_of_reach_names_the_row(files: dict[str, Path]) -> None:
    d = files["dir"]
    calib = d / "good.json"
    proc = pkmcal(
        "identify",
        "--robot",
        files["robot"],
        "--measurements",
        files["meas"],
        "--out",
        calib,
        "--validate",
        "none",
    )
    assert proc.returncode == 0, proc.stderr
    targets = d / "t.csv"
    targets.write_text("x,y,z\n0,0,-1000\n0,0,-5000\n10,0,-1000\n")
    out = d / "joints.csv"
    proc = pkmcal(
        "compensate", "--robot", files["robot"], "--calibration", calib, "--targets", targets, "--out", out
    )
    assert proc.returncode == 2
    assert "t.csv: row 3 (x, y, z = 0, 0, -5000 mm)" in proc.stderr and "out of reach" in proc.stderr
    assert "row 2 " not in proc.stderr and "row 4 " not in proc.stderr
    assert not out.exists()
    proc = pkmcal("report", d / "nope.json", "--out", d / "r.html")
    assert proc.returncode == 2 and "cannot read calibration file" in proc.stderr
    proc = pkmcal("report", calib, "--out", d / "r.html")
    assert proc.returncode == 0 and (d / "r.html").read_text().startswith("<!DOCTYPE html>")


# --- issue 9: the readers' new bad-input rows ----------------------------------------------------------


def test_semicolon_or_tab_separated_measurements(files: dict[str, Path]) -> None:
    lines = good_lines(files)
    err = failing_identify(files, "\n".join(ln.replace(",", ";") for ln in lines) + "\n")
    assert "case.csv: the file seems to use ';' as separator" in err
    assert "pkmcal reads comma-separated files" in err
    err = failing_identify(files, "\n".join(ln.replace(",", "\t") for ln in lines) + "\n")
    assert "case.csv: the file seems to use tabs as separator" in err


def test_implausible_number_and_wide_row(files: dict[str, Path]) -> None:
    lines = good_lines(files)
    cells = lines[2].split(",")
    cells[3] = "1e300"
    err = failing_identify(files, "\n".join([*lines[:2], ",".join(cells), *lines[3:]]) + "\n")
    assert "case.csv, row 3, column x: '1e300' is not a plausible value (|x| must be at most 1e+06 mm)" in err
    assert "RuntimeWarning" not in err
    err = failing_identify(files, "\n".join([*lines[:4], lines[4] + ",7", *lines[5:]]) + "\n")
    assert "case.csv, row 5: 10 cells but the header has 9 columns" in err


def failing_robot(files: dict[str, Path], text: str) -> str:
    robot = files["dir"] / "case.toml"
    robot.write_text(text)
    out = files["dir"] / "out" / "calib.json"
    out.parent.mkdir(exist_ok=True)
    out.unlink(missing_ok=True)
    proc = pkmcal(
        "identify", "--robot", robot, "--measurements", files["meas"], "--validate", "none", "--out", out
    )
    assert proc.returncode == 2, proc.stderr
    assert not out.exists()
    return proc.stderr


def test_robot_file_in_metres(files: dict[str, Path]) -> None:
    g = DeltaGeometry(
        base_radius=0.2, arm_length=0.5, rod_length=1.10593, platform_radius=0.04802, rod_spacing=0.1
    )
    err = failing_robot(files, robot_to_toml(g))
    assert "case.toml: every length in [geometry] is below 5 mm" in err
    assert "robot files are in millimetres" in err and "multiply them (and tcp) by 1000" in err


def test_rods_too_short_blame_the_robot_file(files: dict[str, Path]) -> None:
    text = robot_to_toml(G).replace("rod_length = 1105.93", "rod_length = 100.0")
    err = failing_robot(files, text)
    assert "case.toml: the robot of [geometry] cannot be assembled at q = 0" in err
    assert "rod_length = 100 mm" in err
    assert "meas.csv" not in err


def test_bad_joint_limits_and_names(files: dict[str, Path]) -> None:
    text = robot_to_toml(G) + "\n[limits]\nq_min_deg = 80\nq_max_deg = -60\n"
    err = failing_robot(files, text)
    assert "case.toml: [limits] of joint 1: q_min_deg = 80 must be below q_max_deg = -60" in err
    err = failing_robot(files, "serial = 42\n" + robot_to_toml(G))
    assert "case.toml: serial must be a string (in quotes), got 42" in err
