"""The HEXA kind (issue 20, section 2): its robot file, its structural ranks and redundancies, and the
commands on it. The conformance suite (tests/robots/test_conformance.py) checks its kinematics like every
kind's: sensitivity against central differences, round trips, rod closure, identification, compensation."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cli_runner import run_cli
from pkmcal.errors import PkmcalError
from pkmcal.io.robot_file import load_robot
from pkmcal.robots import get_kind
from pkmcal.robots.hexa import HexaComplete, default_robot
from pkmcal.robots.hexa.kinematics import COMPLETE_LAYOUT, HexaGeometry

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "hexa_321.toml"


@pytest.fixture(scope="module")
def model() -> HexaComplete:
    return HexaComplete(default_robot())


def test_the_example_file_is_the_built_in_hexa() -> None:
    robot = load_robot(EXAMPLE)
    built_in = default_robot()
    assert robot.kind == "hexa" and robot.tool == built_in.tool
    for key in ("base_points", "axes", "arm_zero", "arm_length", "rod_length", "plate_points"):
        np.testing.assert_allclose(getattr(robot.geometry, key), getattr(built_in.geometry, key), atol=1e-8)
    np.testing.assert_allclose(robot.joint_limits, built_in.joint_limits, atol=1e-12)


def test_its_targets_are_full_poses() -> None:
    """The HEXA's operational layout: a target gives the whole pose, angles in degrees in the files."""
    model = get_kind("hexa").model(default_robot())
    assert model.operational.names == ("x", "y", "z", "rx", "ry", "rz")
    assert model.operational.display_units == ("mm", "mm", "mm", "deg", "deg", "deg")


def test_its_study_is_registered() -> None:
    study = get_kind("hexa").study
    assert study is not None and study.command == "hexa" and study.module == "pkmcal.studies.hexa"


def test_the_geometry_reads_as_the_issue_fixes_it() -> None:
    """Axes normalised, arms made orthogonal to them, one length for six; errors name the key."""
    read = get_kind("hexa").read_geometry
    g = default_robot().geometry
    table = {
        "base_points": [list(p) for p in g.base_points],
        "axes": [[2.0 * c for c in u] for u in g.axes],
        "arm_zero": [
            [w[0] + 0.3 * u[0], w[1] + 0.3 * u[1], w[2]] for w, u in zip(g.arm_zero, g.axes, strict=True)
        ],
        "arm_length": 250.0,
        "rod_length": [650.0] * 6,
        "plate_points": [list(p) for p in g.plate_points],
    }
    got = read(table, "r.toml")
    np.testing.assert_allclose(got.axes, g.axes, atol=1e-12)
    np.testing.assert_allclose(got.arm_zero, g.arm_zero, atol=1e-12)
    assert got.arm_length == (250.0,) * 6
    with pytest.raises(PkmcalError, match=r"r.toml: \[geometry\] needs rod_length"):
        read({k: v for k, v in table.items() if k != "rod_length"}, "r.toml")
    with pytest.raises(PkmcalError, match=r"r.toml: unknown key\(s\) rods"):
        read({**table, "rods": 1.0}, "r.toml")
    with pytest.raises(PkmcalError, match=r"geometry.rod_length must be one length > 0"):
        HexaGeometry(**{**table, "rod_length": [650.0] * 5})  # type: ignore[arg-type]
    with pytest.raises(PkmcalError, match="arm 1 is along its axis"):
        HexaGeometry(**{**table, "arm_zero": [list(u) for u in g.axes]})  # type: ignore[arg-type]


def test_the_structural_ranks_and_the_redundancies(model: HexaComplete) -> None:
    """At 60 workspace poses: full poses see 66 of the 72 errors, positions 63. The six invisible with full
    poses are the chains' redundancy by construction: moving a base point along its own axis moves the
    elbow as the elbow offset does (``b_i . u_i`` against ``e_i``)."""
    q = model.workspace_joints(60, np.random.default_rng(2))
    S = model.sensitivity(q)
    L = model.characteristic_length

    def rank(rows: list[int], weights: list[float]) -> int:
        A = (S[:, rows] * np.array(weights)[None, :, None]).reshape(-1, COMPLETE_LAYOUT.size)
        sv = np.linalg.svd(A / np.linalg.norm(A, axis=0), compute_uv=False)
        return int((sv > 1e-8 * sv[0]).sum())

    assert rank([0, 1, 2, 3, 4, 5], [1, 1, 1, L, L, L]) == 66
    assert rank([0, 1, 2], [1, 1, 1]) == 63
    g = default_robot().geometry
    for i, u in enumerate(np.array(g.axes)):
        v = np.zeros(COMPLETE_LAYOUT.size)
        v[[COMPLETE_LAYOUT.index(f"b{i + 1}_{c}") for c in "xyz"]] = u
        v[COMPLETE_LAYOUT.index(f"e{i + 1}")] = -1.0
        assert np.abs(S @ v).max() < 1e-9 * np.abs(S).max(), i


def test_the_forward_model_refuses_what_it_cannot_assemble(model: HexaComplete) -> None:
    with pytest.raises(PkmcalError, match=r"HEXA joints must have shape \(N, 6\)"):
        model.forward_pose(np.zeros((2, 3)))
    with pytest.raises(PkmcalError, match="pose 2"):
        model.forward_pose(np.radians([[0.0] * 6, [170.0, -170.0, 170.0, -170.0, 170.0, -170.0]]))
    far = np.array([[0.0, 0.0, -2000.0, 0.0, 0.0, 0.0]])
    with pytest.raises(PkmcalError, match="out of reach of chain"):
        model.inverse_joints(far)


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """``simulate`` 60 full poses of the example (seed 1, with the truth) and ``identify`` them, once: the
    measurements, the truth and the calibration file, which the tests only read."""
    d = tmp_path_factory.mktemp("hexa")
    meas, truth, cal = d / "m.csv", d / "t.json", d / "c.json"
    res = run_cli(
        "simulate", "--robot", EXAMPLE, "--poses", "60", "--seed", "1", "--out", meas, "--truth", truth
    )
    assert res.returncode == 0, res.stderr
    res = run_cli("identify", "--robot", EXAMPLE, "--measurements", meas, "--out", cal)
    assert res.returncode == 0, res.stderr
    return {"meas": meas, "truth": truth, "cal": cal}


def test_the_commands_identify_at_the_structural_rank_and_compensate(
    calibrated: dict[str, Path], tmp_path: Path
) -> None:
    """60 simulated full poses: identify finds the 66 combinations; compensating targets ``x, y, z, rx,
    ry, rz`` with the calibration puts the simulated robot on them to the identification's accuracy."""
    meas, truth, cal = calibrated["meas"], calibrated["truth"], calibrated["cal"]
    assert meas.read_text().splitlines()[0] == "q1,q2,q3,q4,q5,q6,x,y,z,rx,ry,rz"
    data = json.loads(cal.read_text())
    assert data["rank"] == 66 and data["verdict"].startswith("ok"), data["verdict"]
    model = HexaComplete(load_robot(EXAMPLE))
    x = model.forward_operational(model.workspace_joints(20, np.random.default_rng(5)))
    targets, joints = tmp_path / "x.csv", tmp_path / "q.csv"
    shown = np.column_stack([x[:, :3], np.degrees(x[:, 3:])])
    targets.write_text("x,y,z,rx,ry,rz\n" + "".join(",".join(f"{v:.9f}" for v in r) + "\n" for r in shown))
    res = run_cli(
        "compensate", "--robot", EXAMPLE, "--calibration", cal, "--targets", targets, "--out", joints
    )
    assert res.returncode == 0, res.stderr
    q = np.radians(np.loadtxt(joints, delimiter=",", skiprows=1))
    values = {p["name"]: p["value"] for p in json.loads(truth.read_text())["parameters"]}
    dk = model.layout.from_display(np.array([values[n] for n in model.layout.names]))
    reached = model.forward_operational(q, dk)
    assert np.linalg.norm(reached[:, :3] - x[:, :3], axis=1).max() < 0.05  # mm
    assert np.degrees(np.abs(reached[:, 3:] - x[:, 3:])).max() < 0.01  # deg


def test_compensation_reaches_the_noise_floor() -> None:
    """The issue's done-when: 60 full poses (0.1 mm / 0.01 deg errors, noise 0.01 mm / 0.002 deg)
    identify at the structural rank, and the compensated TCP on the simulated robot is within 2 times the
    noise floor (the predicted 1-sigma error after compensation, as in the Delta study), RMS over 200
    workspace targets (measured: 0.85 to 1.18 times on seeds 0-3)."""
    from pkmcal.identification.calibration import calibration_workspace_error
    from pkmcal.identification.workflow import Validation, identify
    from pkmcal.simulation import random_errors, simulate_measurements

    robot = default_robot()
    model = HexaComplete(robot)
    rng = np.random.default_rng(0)
    dk = random_errors(model.layout, 0.1, 0.01, rng)
    meas = simulate_measurements(robot, dk, model.workspace_joints(60, rng), 0.01, 0.002, rng)
    cal = identify(robot, meas, sigma_mm=0.01, sigma_deg=0.002, validation=Validation("none", 0))
    assert cal.record is not None and cal.record.identifiability.rank == 66
    x = model.forward_operational(model.workspace_joints(200, np.random.default_rng(100)), dk)
    reached = model.forward_operational(cal.compensate(x, robot), dk)
    achieved = float(np.sqrt(np.mean(np.sum((reached[:, :3] - x[:, :3]) ** 2, axis=1))))
    floor = float(np.sqrt(np.mean(calibration_workspace_error(cal, n_targets=200).after_sd_mm ** 2)))
    assert 0.5 * floor < achieved < 2.0 * floor, (achieved, floor)


def test_the_321_closed_form_is_the_implicit_model() -> None:
    """The simplified model's three trilaterations give the complete model's Newton poses to 1e-9 mm, at
    the nominal robot and with errors mapped to the complete ones; its sensitivity is the complete one's
    through that map."""
    from pkmcal.robots.hexa import HexaSimplified
    from pkmcal.robots.hexa.kinematics import SIMPLIFIED_LAYOUT

    robot = default_robot()
    complete, simplified = HexaComplete(robot), HexaSimplified(robot)
    assert simplified.layout is SIMPLIFIED_LAYOUT and SIMPLIFIED_LAYOUT.size == 63
    assert simplified._groups == ((1, 2, 5), (0, 3), (4,))  # chains 2, 3, 6; 1, 4; 5
    q = complete.workspace_joints(40, np.random.default_rng(0))
    a, b = complete.forward_pose(q), simplified.forward_pose(q)
    assert np.abs(a.tcp - b.tcp).max() < 1e-9 and np.abs(a.R - b.R).max() < 1e-12
    rng = np.random.default_rng(1)
    dks = rng.standard_normal(63) * np.where(np.array(SIMPLIFIED_LAYOUT.units) == "mm", 0.2, 3e-4)
    dkc = simplified._to_complete @ dks
    assert np.abs(complete.forward_pose(q, dkc).tcp - simplified.forward_pose(q, dks).tcp).max() < 1e-9
    np.testing.assert_allclose(
        simplified.sensitivity(q, dks), complete.sensitivity(q, dkc) @ simplified._to_complete, atol=1e-9
    )


def test_the_321_model_is_for_a_321_platform() -> None:
    from dataclasses import replace

    from pkmcal.robots.hexa import HexaSimplified

    robot = default_robot()
    g = robot.geometry
    spread = replace(
        robot,
        geometry=replace(g, plate_points=tuple((p[0] + k, p[1], p[2]) for k, p in enumerate(g.plate_points))),
    )
    HexaComplete(spread)  # the complete model takes any plate points
    with pytest.raises(PkmcalError, match=r"the simplified \(321\) model is for a 3-2-1 platform"):
        HexaSimplified(spread)


def test_the_hexa_study_orders_the_strategies(tmp_path: Path) -> None:
    """``pkmcal reproduce hexa`` (fewer evaluation poses): no calibration is millimetres off, the 321 model
    leaves its plate points' departures, the complete model reaches about the noise floor at both tools."""
    from pkmcal.studies.hexa import HexaStudyConfig, run_hexa_study, study_summary

    summary = study_summary(run_hexa_study(HexaStudyConfig(eval_poses=80)))
    assert summary["rank"] == 66
    for h, per in summary["evaluation"].items():  # type: ignore[attr-defined]
        rms = {s: v["rms_mm"] for s, v in per.items()}
        assert rms["none"] > 0.5 > rms["simplified"] > rms["nonlinear"], (h, rms)
        assert per["nonlinear"]["ratio_to_floor"] < 3.0, (h, per["nonlinear"])
    res = run_cli("reproduce", "hexa", "--out", tmp_path / "h", "--poses", "40")
    assert res.returncode == 0, res.stderr
    assert json.loads((tmp_path / "h" / "summary.json").read_text())["mechanism"] == "hexa"


def test_a_target_file_of_positions_keeps_the_home_orientation(
    calibrated: dict[str, Path], tmp_path: Path
) -> None:
    """``compensate`` on a HEXA with targets ``x, y, z`` only: the plate keeps its home orientation (the
    same joints as with ``rx, ry, rz = 0`` given), and it says so."""
    cal = calibrated["cal"]  # a calibration of the example (which one does not matter here)
    xyz, full = tmp_path / "xyz.csv", tmp_path / "full.csv"
    rows = [(10.0, -20.0, -560.0), (-35.5, 12.25, -600.0)]
    xyz.write_text("x,y,z\n" + "".join(f"{a},{b},{c}\n" for a, b, c in rows))
    full.write_text("x,y,z,rx,ry,rz\n" + "".join(f"{a},{b},{c},0,0,0\n" for a, b, c in rows))
    outs = []
    for targets in (xyz, full):
        out = tmp_path / f"q_{targets.stem}.csv"
        res = run_cli(
            "compensate", "--robot", EXAMPLE, "--calibration", cal, "--targets", targets, "--out", out
        )
        assert res.returncode == 0, res.stderr
        outs.append((out.read_text(), res.stderr))
    assert outs[0][0] == outs[1][0]
    assert "keeps the home orientation" in " ".join(outs[0][1].split())
    assert "keeps the home" not in " ".join(outs[1][1].split())


def test_a_target_out_of_reach_is_named_with_its_coordinates(
    calibrated: dict[str, Path], tmp_path: Path
) -> None:
    """The refusal names the file's row and each coordinate with its unit (angles in deg)."""
    cal = calibrated["cal"]  # a calibration of the example (which one does not matter here)
    bad = tmp_path / "bad.csv"
    bad.write_text("x,y,z,rx,ry,rz\n0,0,-560,0,0,0\n0,0,-2000,0,0,5\n")
    out = tmp_path / "q.csv"
    res = run_cli("compensate", "--robot", EXAMPLE, "--calibration", cal, "--targets", bad, "--out", out)
    message = " ".join(res.stderr.split())
    assert res.returncode == 2 and not out.exists()
    assert "row 3 (x 0 mm, y 0 mm, z -2000 mm, rx 0 deg, ry 0 deg, rz 5 deg)" in message, message
    assert "out of reach of chain" in message


def test_the_compensation_accuracy_says_the_angle_apart(model: HexaComplete) -> None:
    """For full-pose targets the accuracy in mm is the TCP's position and the angle is reported in deg on
    its own (the angle between the orientations, not a difference of rotation vectors)."""
    from pkmcal.compensation import compensation_accuracy, position_columns, rotation_columns

    assert position_columns(model) == [0, 1, 2] and rotation_columns(model) == [3, 4, 5]
    rng = np.random.default_rng(4)
    dk = rng.standard_normal(COMPLETE_LAYOUT.size) * np.where(
        np.array(COMPLETE_LAYOUT.units) == "mm", 0.1, 2e-4
    )
    x = model.forward_operational(model.workspace_joints(30, rng))
    acc = compensation_accuracy(model, x, dk)
    exact, approx = acc["exact"], acc["approx"]
    assert isinstance(exact, dict) and isinstance(approx, dict)
    assert exact["model_error_max_mm"] < 1e-9 and exact["model_error_max_deg"] < 1e-9
    assert 0 < approx["model_error_max_deg"] < 0.5 and 0 < approx["model_error_max_mm"] < 0.5
