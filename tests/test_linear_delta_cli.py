"""The linear Delta (kind = "linear_delta") through the command line, end to end, as a user runs it.

A printer's robot file -> ``pkmcal simulate`` -> ``pkmcal identify`` (complete and classical) -> ``pkmcal
report`` -> ``pkmcal compensate`` (both methods, another nozzle), checked against the simulated truth; and
the bad-input cases that are particular to a kind whose joints are lengths (mm).
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from cli_runner import run_cli
from pkmcal.io.measurements import write_targets
from pkmcal.io.robot_file import load_robot
from pkmcal.params import FloatArray
from pkmcal.robots import Robot, get_kind, model_of

#: Measurement noise of the simulation (mm, deg) and what identify is told.
NOISE_MM = 0.01
NOISE_DEG = 0.002
#: Simulated errors: lengths and offsets (mm), rail tilts (deg), joint scales (dimensionless).
ERRORS_MM = 0.3
ERRORS_DEG = 0.03

PRINTER = """kind = "linear_delta"
name = "kossel"
serial = "K-7"

[geometry]  # mm
tower_radius = 180.0
effector_radius = 40.0
rod_length = 300.0
rod_spacing = 50.0
print_radius = 120.0
tcp = [0.0, 0.0, -30.0]  # the nozzle, effector frame

[limits]  # carriage heights, mm
q_min_mm = 0
q_max_mm = 600
"""


def pkmcal(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return run_cli(*args)


def ok(*args: str | Path) -> str:
    proc = pkmcal(*args)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def fails(*args: str | Path) -> str:
    proc = pkmcal(*args)
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    assert "error:" in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    return " ".join(proc.stderr.split())


def read_csv(path: Path) -> tuple[list[str], FloatArray]:
    lines = path.read_text().splitlines()
    return lines[0].split(","), np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]])


def truth_errors(path: Path, robot: Robot) -> FloatArray:
    """The simulated printer's complete errors (internal units) from ``simulate --truth``."""
    record = json.loads(path.read_text())
    lay = model_of(robot, "complete").layout
    shown = {p["name"]: p["value"] for p in record["parameters"]}
    return lay.from_display(np.array([shown[n] for n in lay.names]))


@pytest.fixture(scope="module")
def printer(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("printer")
    robot = d / "printer.toml"
    robot.write_text(PRINTER)
    common = ["--robot", robot, "--seed", "5", "--noise-mm", str(NOISE_MM), "--noise-deg", str(NOISE_DEG)]
    errors = ["--errors-mm", str(ERRORS_MM), "--errors-deg", str(ERRORS_DEG)]
    ok("simulate", *common, *errors, "--poses", "60", "--out", d / "meas.csv", "--truth", d / "truth.json")
    ok("identify", "--robot", robot, "--measurements", d / "meas.csv", "--out", d / "complete.json")
    ok(
        "identify",
        "--robot",
        robot,
        "--measurements",
        d / "meas.csv",
        "--model",
        "classical",
        "--validate",
        "none",
        "--out",
        d / "classical.json",
    )
    # Targets: nominal nozzle positions at other poses of the print cylinder.
    nominal = model_of(load_robot(robot))
    q = nominal.workspace_joints(40, np.random.default_rng(9))
    x = nominal.forward_pose(q).tcp
    write_targets(d / "targets.csv", x)
    return {"dir": d, "robot": robot, "meas": d / "meas.csv", "truth": d / "truth.json"}


def test_simulate_writes_mm_joints_that_the_truth_explains(printer: dict[str, Path]) -> None:
    header, values = read_csv(printer["meas"])
    assert header == ["q1", "q2", "q3", "x", "y", "z", "rx", "ry", "rz"]
    assert values.shape == (60, 9)
    robot = load_robot(printer["robot"])
    lo, hi = np.array(robot.joint_limits).T
    q = values[:, :3]
    assert np.all((q > lo) & (q < hi))  # carriage heights in mm (degrees or radians would not be)
    # The measured nozzle is where the simulated printer puts it at these carriage heights (in mm).
    dk = truth_errors(printer["truth"], robot)
    tcp = model_of(robot).forward_pose(q, dk).tcp
    assert np.max(np.abs(values[:, 3:6] - tcp)) < 6 * NOISE_MM
    nominal = model_of(robot).forward_pose(q).tcp
    assert np.max(np.linalg.norm(values[:, 3:6] - nominal, axis=1)) > 20 * NOISE_MM  # the errors show
    record = json.loads(printer["truth"].read_text())
    assert record["model"] == "complete" and record["robot"]["kind"] == "linear_delta"
    assert record["robot"]["limits"] == {"q_min_mm": [0.0] * 3, "q_max_mm": [600.0] * 3}
    assert record["errors_std"] == {"mm": ERRORS_MM, "deg": ERRORS_DEG, "ratio": 1e-4}
    units = {p["unit"] for p in record["parameters"]}
    assert len(record["parameters"]) == model_of(robot).layout.size and units == {"mm", "deg", "1"}


def test_simulate_errors_ratio_scales_the_joint_scales(printer: dict[str, Path], tmp_path: Path) -> None:
    for ratio in ("1e-4", "2e-4"):
        ok(
            "simulate",
            "--robot",
            printer["robot"],
            "--seed",
            "5",
            "--poses",
            "3",
            "--errors-ratio",
            ratio,
            "--out",
            tmp_path / f"m{ratio}.csv",
            "--truth",
            tmp_path / f"t{ratio}.json",
        )
    a, b = (json.loads((tmp_path / f"t{r}.json").read_text())["parameters"] for r in ("1e-4", "2e-4"))
    for pa, pb in zip(a, b, strict=True):
        factor = 2.0 if pa["unit"] == "1" else 1.0
        assert pb["value"] == pytest.approx(factor * pa["value"], rel=1e-12), pa["name"]


def test_identify_records_the_kind_and_the_model(printer: dict[str, Path]) -> None:
    robot = load_robot(printer["robot"])
    for name, model in (("complete", "complete"), ("classical", "classical")):
        info = json.loads((printer["dir"] / f"{name}.json").read_text())
        assert info["model"] == model
        assert info["robot"]["kind"] == "linear_delta"
        assert info["robot"]["geometry"]["rod_length"] == 300.0
        assert info["robot"]["limits"]["q_max_mm"] == [600.0] * 3
        layout = model_of(robot, model).layout
        assert info["n_parameters"] == layout.size
        assert [p["name"] for p in info["parameters"]] == list(layout.names)
        assert 0 < info["rank"] <= layout.size
        after = info["residuals"]["after"]["position_rms_mm"]
        assert after < info["residuals"]["before"]["position_rms_mm"]
    complete = json.loads((printer["dir"] / "complete.json").read_text())
    # The complete model explains the data to the noise; the classical one cannot (tilt, rods, scales).
    assert 0.7 < complete["sigma0"] < 1.4
    assert complete["residuals"]["after"]["position_rms_mm"] < 2 * NOISE_MM
    assert complete["validation"]["kind"] == "kfold" and 0.6 < complete["validation"]["ratio"] < 1.6
    classical = json.loads((printer["dir"] / "classical.json").read_text())
    assert classical["residuals"]["after"]["position_rms_mm"] > 3 * NOISE_MM


def test_model_aliases_and_wrong_model_names(printer: dict[str, Path], tmp_path: Path) -> None:
    args = ["identify", "--robot", printer["robot"], "--measurements", printer["meas"], "--validate", "none"]
    ok(*args, "--model", "simplified", "--out", tmp_path / "s.json")  # the linear Delta's alias
    assert json.loads((tmp_path / "s.json").read_text())["model"] == "classical"
    ok(*args, "--model", "classical-tilt", "--out", tmp_path / "t.json")
    tilt = json.loads((tmp_path / "t.json").read_text())
    assert tilt["model"] == "classical-tilt"
    assert tilt["n_parameters"] == model_of(load_robot(printer["robot"]), "classical-tilt").layout.size
    err = fails(*args, "--model", "quadratic", "--out", tmp_path / "q.json")
    kind = get_kind("linear_delta")
    names = ", ".join([*kind.models, *kind.aliases])
    assert f"--model must be one of {names} for a linear_delta robot" in err and "'quadratic'" in err
    assert not (tmp_path / "q.json").exists()


def test_report_of_a_linear_delta_calibration(printer: dict[str, Path]) -> None:
    out = printer["dir"] / "report.html"
    ok("report", printer["dir"] / "complete.json", "--out", out)
    html = out.read_text()
    assert html.startswith("<!DOCTYPE html>")
    assert "kossel" in html and "K-7" in html
    assert "tower_radius" in html


@pytest.mark.parametrize(("calibration", "method"), [("complete", "exact"), ("complete", "approx")])
def test_compensate_reaches_the_targets_on_the_truth(
    printer: dict[str, Path], calibration: str, method: str
) -> None:
    d = printer["dir"]
    out = d / f"joints_{calibration}_{method}.csv"
    stdout = ok(
        "compensate",
        "--robot",
        printer["robot"],
        "--calibration",
        d / f"{calibration}.json",
        "--targets",
        d / "targets.csv",
        "--method",
        method,
        "--out",
        out,
    )
    assert "wrote 40 joint rows" in stdout
    header, q = read_csv(out)
    assert header == ["q1", "q2", "q3"]
    robot = load_robot(printer["robot"])
    _, x = read_csv(d / "targets.csv")
    real = model_of(robot)
    dk = truth_errors(printer["truth"], robot)
    reached = np.linalg.norm(real.forward_pose(q, dk).tcp - x, axis=1)
    uncalibrated = np.linalg.norm(real.forward_pose(real.inverse_nominal(x), dk).tcp - x, axis=1)
    # Noise of 0.01 mm over 60 full poses: the complete calibration puts the nozzle within a few noise
    # sigmas of the targets (the first-order compensation adds its linearisation error), where the
    # uncalibrated printer is off by far more.
    assert np.max(reached) < (3 if method == "exact" else 5) * NOISE_MM
    assert np.max(uncalibrated) > 20 * NOISE_MM
    # mm joints: near the nominal carriage heights, not degrees or radians of them
    assert np.max(np.abs(q - real.inverse_nominal(x))) < 5.0


def test_classical_calibration_compensates_with_its_closed_form(printer: dict[str, Path]) -> None:
    d = printer["dir"]
    out = d / "joints_classical.csv"
    stdout = ok(
        "compensate",
        "--robot",
        printer["robot"],
        "--calibration",
        d / "classical.json",
        "--targets",
        d / "targets.csv",
        "--out",
        out,
    )
    assert "classical model" in stdout
    robot = load_robot(printer["robot"])
    _, q = read_csv(out)
    _, x = read_csv(d / "targets.csv")
    real = model_of(robot)
    dk = truth_errors(printer["truth"], robot)
    reached = np.linalg.norm(real.forward_pose(q, dk).tcp - x, axis=1)
    uncalibrated = np.linalg.norm(real.forward_pose(real.inverse_nominal(x), dk).tcp - x, axis=1)
    # Better than nothing, worse than the complete model (it cannot see the effector's tilt).
    assert np.sqrt(np.mean(reached**2)) < 0.5 * np.sqrt(np.mean(uncalibrated**2))
    classical = model_of(robot, "classical")
    cal = json.loads((d / "classical.json").read_text())
    dk_s = classical.layout.from_display(np.array([p["value"] for p in cal["parameters"]]))
    # The joints are the identified classical model's closed-form inverse of the targets.
    np.testing.assert_allclose(q, classical.inverse_joints(x, dk_s), atol=1e-9)


def test_another_nozzle_needs_no_new_calibration(printer: dict[str, Path]) -> None:
    d = printer["dir"]
    longer = d / "longer.toml"
    longer.write_text(PRINTER.replace("tcp = [0.0, 0.0, -30.0]", "tcp = [0.0, 0.0, -70.0]"))
    robot = load_robot(longer)
    nominal = model_of(robot)
    x = nominal.forward_pose(nominal.workspace_joints(30, np.random.default_rng(2))).tcp
    write_targets(d / "targets70.csv", x)
    out = d / "joints70.csv"
    ok(
        "compensate",
        "--robot",
        longer,
        "--calibration",
        d / "complete.json",
        "--targets",
        d / "targets70.csv",
        "--out",
        out,
    )
    _, q = read_csv(out)
    dk = truth_errors(printer["truth"], robot)
    reached = np.linalg.norm(nominal.forward_pose(q, dk).tcp - x, axis=1)
    assert np.max(reached) < 5 * NOISE_MM


# --- bad input particular to a kind with mm joints -----------------------------------------------------


def test_a_linear_robot_file_with_a_rotary_key(printer: dict[str, Path], tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(PRINTER.replace("tower_radius", "base_radius"))
    err = fails("simulate", "--robot", bad, "--out", tmp_path / "m.csv")
    assert f"{bad}: unknown key(s) in [geometry]: base_radius" in err
    assert "tower_radius" in err  # the keys it expects
    assert not (tmp_path / "m.csv").exists()


def test_limits_in_degrees_for_mm_joints(printer: dict[str, Path], tmp_path: Path) -> None:
    bad = tmp_path / "deg.toml"
    bad.write_text(PRINTER.replace("q_min_mm", "q_min_deg").replace("q_max_mm", "q_max_deg"))
    err = fails("identify", "--robot", bad, "--measurements", printer["meas"], "--out", tmp_path / "c.json")
    assert "unknown key(s) in [limits]: q_max_deg, q_min_deg (expected q_min_mm, q_max_mm)" in err
    assert "the joints of a linear_delta robot are in mm" in err
    assert not (tmp_path / "c.json").exists()


def test_small_carriage_heights_are_not_taken_for_radians(printer: dict[str, Path], tmp_path: Path) -> None:
    from pkmcal.io.measurements import read_measurements

    # Joints within +-1.6 over three poses: refused as radians for angles, read as they are for mm joints.
    text = "q1,q2,q3,x,y,z\n0.5,1.2,0.9,1,2,3\n1.0,0.2,1.5,1,2,3\n0.7,0.7,0.7,1,2,3\n"
    path = tmp_path / "low.csv"
    path.write_text(text)
    joints = model_of(load_robot(printer["robot"])).joints
    np.testing.assert_array_equal(read_measurements(path, joints).q[:, 0], [0.5, 1.0, 0.7])
    rotary = tmp_path / "rotary.toml"
    from pkmcal.io.robot_file import robot_to_toml

    rotary.write_text(robot_to_toml(get_kind("delta").default_robot()))
    err = fails("identify", "--robot", rotary, "--measurements", path, "--out", tmp_path / "c.json")
    assert "look like radians" in err
    # The printer reads the file (no unit error): it fails later, on what the joints mean.
    err = fails("identify", "--robot", printer["robot"], "--measurements", path, "--out", tmp_path / "c.json")
    assert "look like radians" not in err


def test_joints_beyond_a_km_and_a_calibration_of_another_kind(
    printer: dict[str, Path], tmp_path: Path
) -> None:
    lines = printer["meas"].read_text().splitlines()
    cells = lines[2].split(",")
    cells[1] = "2e6"
    bad = tmp_path / "far.csv"
    bad.write_text("\n".join([*lines[:2], ",".join(cells), *lines[3:]]) + "\n")
    err = fails("identify", "--robot", printer["robot"], "--measurements", bad, "--out", tmp_path / "c.json")
    assert "far.csv, row 3, column q2: '2e6' is not a plausible value (|q2| must be at most 1e+06 mm)" in err
    # A rotary Delta's robot file with the printer's calibration: refused, naming the kinds.
    from pkmcal.io.robot_file import robot_to_toml

    rotary = tmp_path / "rotary.toml"
    rotary.write_text(robot_to_toml(get_kind("delta").default_robot()))
    targets = tmp_path / "t.csv"
    targets.write_text("x,y,z\n0,0,-1000\n")
    err = fails(
        "compensate",
        "--robot",
        rotary,
        "--calibration",
        printer["dir"] / "complete.json",
        "--targets",
        targets,
        "--out",
        tmp_path / "j.csv",
    )
    assert "kind 'linear_delta' in the calibration, 'delta' in the robot file" in err
    assert not (tmp_path / "j.csv").exists()


def test_a_target_beyond_the_carriage_limits_names_the_row_in_mm(
    printer: dict[str, Path], tmp_path: Path
) -> None:
    tight = tmp_path / "tight.toml"
    tight.write_text(PRINTER.replace("q_max_mm = 600", "q_max_mm = 330"))
    robot = model_of(load_robot(tight))
    x = np.array([[0.0, 0.0, 10.0], [0.0, 0.0, 150.0]])
    targets = tmp_path / "t.csv"
    write_targets(targets, x)
    needs = float(np.max(robot.inverse_nominal(x[1:])))
    assert needs > 330.0  # the second target needs a carriage above the limit
    err = fails(
        "compensate",
        "--robot",
        tight,
        "--calibration",
        printer["dir"] / "complete.json",
        "--targets",
        targets,
        "--out",
        tmp_path / "j.csv",
    )
    assert "t.csv: row 3 " in err and "row 2 " not in err
    assert "outside the robot's joint limits" in err and "mm" in err and "deg" not in err
    assert not (tmp_path / "j.csv").exists()


def test_reproduce_linear_delta_writes_the_studys_figures_and_summary(tmp_path: Path) -> None:
    out = tmp_path / "study"
    proc = pkmcal("reproduce", "linear-delta", "--out", out, "--seed", "2", "--poses", "50")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mechanism"] == "linear_delta" and summary["seed"] == 2
    assert summary["scenario"]["identification_poses"] == 50
    from pkmcal.studies.linear_delta import STRATEGIES, LinearDeltaStudyConfig

    tools = LinearDeltaStudyConfig().tool_lengths
    assert list(summary["evaluation"]) == [f"{h:g}" for h in tools]
    for per in summary["evaluation"].values():
        assert list(per) == list(STRATEGIES)
        # the complete model, identified nonlinearly from full poses, beats the firmware's at every nozzle
        assert per["nonlinear"]["max_abs_mm"] < per["classical"]["max_abs_mm"] < per["none"]["max_abs_mm"]
    figures = [f"workspace_h{h:g}.png" for h in tools] + ["histograms.png"]
    assert summary["figures"] == figures
    for name in figures:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "linear_delta: ranks" in proc.stdout and "nozzle error after compensation" in proc.stdout
    assert not list(out.glob(".*.tmp"))


def test_plate_targets_on_the_effector(tmp_path: Path) -> None:
    robot = tmp_path / "targets.toml"
    robot.write_text(
        PRINTER + "\n[targets]  # effector frame, mm\nT1 = [40.0, 0.0, -5.0]\nT2 = [-20.0, 35.0, -5.0]\n"
        "T3 = [-20.0, -35.0, -25.0]\n"
    )
    meas = tmp_path / "targets.csv"
    ok(
        "simulate",
        "--robot",
        robot,
        "--plate-targets",
        "T1,T2,T3",
        "--poses",
        "40",
        "--seed",
        "2",
        "--out",
        meas,
    )
    header, values = read_csv_rows(meas)
    assert header == ["pose", "target", "q1", "q2", "q3", "x", "y", "z"]
    assert [row[1] for row in values[:3]] == ["T1", "T2", "T3"]
    q = np.array([[float(c) for c in row[2:5]] for row in values])
    lo, hi = np.array(load_robot(robot).joint_limits).T
    assert np.all((q > lo) & (q < hi))  # mm
    ok(
        "identify",
        "--robot",
        robot,
        "--measurements",
        meas,
        "--validate",
        "none",
        "--out",
        tmp_path / "c.json",
    )
    info = json.loads((tmp_path / "c.json").read_text())
    assert info["measured"] == "targets" and info["robot"]["targets"]["T3"] == [-20.0, -35.0, -25.0]
    assert 0.7 < info["sigma0"] < 1.4


def read_csv_rows(path: Path) -> tuple[list[str], list[list[str]]]:
    lines = path.read_text().splitlines()
    return lines[0].split(","), [ln.split(",") for ln in lines[1:]]
