"""simulate -> identify -> compensate on the command line, full pose and position only, and a tool change."""

import json
import subprocess
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import scipy.stats

from cli_runner import run_cli
from pkmcal.identification.calibration import workspace_joints
from pkmcal.io.measurements import write_targets
from pkmcal.io.robot_file import robot_to_toml
from pkmcal.robots.rotary_delta import complete as delta
from pkmcal.robots.rotary_delta.classical import DeltaGeometry


def pkmcal(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return run_cli(*args)


def ok(*args: str | Path) -> str:
    proc = pkmcal(*args)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def bad_choice(option: str, stderr: str) -> bool:
    """The error names the option and says the value is not one of its choices (ours or Click's)."""
    text = " ".join(stderr.split())
    return f"{option} must be one of" in text or f"Invalid value for '{option}'" in text


@pytest.fixture(scope="module")
def simulated(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("delta")
    robot = d / "robot.toml"
    robot.write_text(robot_to_toml(DeltaGeometry()))
    ok(
        "simulate",
        "--robot",
        robot,
        "--poses",
        "60",
        "--seed",
        "11",
        "--noise-mm",
        "0.01",
        "--noise-deg",
        "0.002",
        "--out",
        d / "meas.csv",
        "--truth",
        d / "truth.json",
    )
    ok(
        "simulate",
        "--robot",
        robot,
        "--poses",
        "60",
        "--seed",
        "11",
        "--noise-mm",
        "0.01",
        "--noise-deg",
        "0.002",
        "--out",
        d / "meas_pos.csv",
        "--position-only",
    )
    return {
        "dir": d,
        "robot": robot,
        "meas": d / "meas.csv",
        "meas_pos": d / "meas_pos.csv",
        "truth": d / "truth.json",
    }


def tcp_errors(
    files: dict[str, Path], calib: Path, tcp: tuple[float, float, float]
) -> tuple[np.ndarray, np.ndarray]:
    """TCP error norms (mm) of the real robot at 80 targets, with and without the calibration."""
    d = files["dir"]
    truth = json.loads(files["truth"].read_text())
    dk = delta.COMPLETE_LAYOUT.from_display(np.array([p["value"] for p in truth["parameters"]]))
    g = replace(DeltaGeometry(), tcp=tcp)
    robot = d / f"robot_{tcp[2]:g}.toml"
    robot.write_text(robot_to_toml(g))
    q_nom = workspace_joints(g, 80, np.random.default_rng(5))
    x_t = delta.forward_complete(q_nom, g).tcp
    write_targets(d / "targets.csv", x_t)
    ok(
        "compensate",
        "--robot",
        robot,
        "--calibration",
        calib,
        "--targets",
        d / "targets.csv",
        "--out",
        d / "j.csv",
    )
    q = np.radians(np.loadtxt(d / "j.csv", delimiter=",", skiprows=1))
    assert q.shape == (80, 3)
    after = np.linalg.norm(delta.forward_complete(q, g, dk).tcp - x_t, axis=1)
    before = np.linalg.norm(delta.forward_complete(q_nom, g, dk).tcp - x_t, axis=1)
    return before, after


@pytest.fixture(scope="module")
def calibrated(simulated: dict[str, Path]) -> tuple[Path, str]:
    """``identify`` of the full poses with the stated noise (the defaults): the file and what it printed.
    Tests only read the file."""
    calib = simulated["dir"] / "calib.json"
    out = ok(
        "identify",
        "--robot",
        simulated["robot"],
        "--measurements",
        simulated["meas"],
        "--out",
        calib,
        "--sigma-mm",
        "0.01",
        "--sigma-deg",
        "0.002",
    )
    return calib, out


@pytest.fixture(scope="module")
def calibrated_unvalidated(simulated: dict[str, Path]) -> Path:
    """``identify --validate none`` of the full poses (nonlinear, the default method). Tests only read it."""
    calib = simulated["dir"] / "calib_unvalidated.json"
    ok("identify", "--validate", "none", "--robot", simulated["robot"], "--measurements", simulated["meas"],
       "--out", calib)  # fmt: skip
    return calib


def test_full_pose_round_trip_and_tool_change(
    simulated: dict[str, Path], calibrated: tuple[Path, str]
) -> None:
    calib, out = calibrated
    info = json.loads(calib.read_text())
    assert info["model"] == "complete" and not info["position_only"]
    assert info["rank"] == 42 and info["n_parameters"] == 51 and len(info["parameters"]) == 51
    # One status per parameter: the absorbed ones are the unidentifiable ones, outside the first-order base.
    assert {p["name"] for p in info["parameters"] if p["status"] == "absorbed"} == set(info["unidentifiable"])
    assert all(not p["identifiable"] for p in info["parameters"] if p["status"] == "absorbed")
    assert all((p["std"] is not None) == (p["status"] == "identified") for p in info["parameters"])
    assert info["verdict"].startswith("ok:") and info["warnings"] == []
    # sigma0^2 * dof is chi-square with dof = equations - free parameters when the stated noise is right:
    # the window holds with probability 1 - 1e-4 (about [0.85, 1.16] at 318 degrees of freedom); a 25 %
    # weighting error moves sigma0 by 25 % and fails it.
    dof = info["n_equations"] - info["nonlinear"]["n_free"]
    lo, hi = np.sqrt(scipy.stats.chi2.ppf([5e-5, 1 - 5e-5], dof) / dof)
    assert lo < info["sigma0"] < hi
    assert (
        info["residuals"]["after"]["position_rms_mm"] < 0.015 < info["residuals"]["before"]["position_rms_mm"]
    )
    assert "rank 42 of 51" in out
    for tcp, bound in (((0.0, 0.0, -100.0), 0.05), ((0.0, 0.0, -350.0), 0.1), ((40.0, 0.0, -200.0), 0.1)):
        before, after = tcp_errors(simulated, calib, tcp)
        assert before.max() > 1.0
        assert after.max() < bound, (tcp, after.max())


def test_methods_are_chosen_and_recorded(simulated: dict[str, Path], calibrated_unvalidated: Path) -> None:
    d = simulated["dir"]
    first = d / "calib_first.json"
    ok(
        "identify",
        "--robot",
        simulated["robot"],
        "--measurements",
        simulated["meas"],
        "--out",
        first,
        "--method",
        "first-order",
        "--sigma-mm",
        "0.01",
        "--sigma-deg",
        "0.002",
    )
    info = json.loads(first.read_text())
    assert info["method"] == "first-order" and "nonlinear" not in info
    nonlinear = calibrated_unvalidated  # identify --validate none (the fixture's file, only read here)
    info = json.loads(nonlinear.read_text())
    assert info["method"] == "nonlinear" and info["nonlinear"]["convergence"]["status"] >= 1
    assert len(info["covariance"]["parameters"]) == info["nonlinear"]["n_free"]
    targets = d / "t_methods.csv"
    targets.write_text("x,y,z\n0,0,-1000\n150,-80,-1050\n")
    joints = {}
    for method in ("approx", "exact"):
        out = ok(
            "compensate",
            "--robot",
            simulated["robot"],
            "--calibration",
            nonlinear,
            "--targets",
            targets,
            "--out",
            d / f"j_{method}.csv",
            "--method",
            method,
        )
        assert method in out
        joints[method] = np.loadtxt(d / f"j_{method}.csv", delimiter=",", skiprows=1)
    # Same calibration, two compensations: they differ by the first-order approximation only.
    assert 1e-6 < np.max(np.abs(joints["approx"] - joints["exact"])) < 0.05  # deg
    proc = pkmcal(
        "compensate",
        "--robot",
        simulated["robot"],
        "--calibration",
        nonlinear,
        "--targets",
        targets,
        "--out",
        d / "j_magic.csv",
        "--method",
        "magic",
    )
    assert proc.returncode == 2 and bad_choice("--method", proc.stderr)


def test_position_only_round_trip(simulated: dict[str, Path]) -> None:
    calib = simulated["dir"] / "calib_pos.json"
    ok(
        "identify",
        "--validate",
        "none",
        "--robot",
        simulated["robot"],
        "--measurements",
        simulated["meas_pos"],
        "--out",
        calib,
    )
    info = json.loads(calib.read_text())
    assert info["position_only"] and info["rank"] == 38
    before, after = tcp_errors(simulated, calib, (0.0, 0.0, -100.0))
    assert after.max() < 0.05 < 1.0 < before.max()
    # Positions at one tool do not pin the plate tilt down: a tool change is not compensated.
    _, far = tcp_errors(simulated, calib, (0.0, 0.0, -350.0))
    assert far.max() > 0.3


def test_classical_model_fails_the_tool_change(simulated: dict[str, Path]) -> None:
    calib = simulated["dir"] / "calib_cls.json"
    ok(
        "identify",
        "--robot",
        simulated["robot"],
        "--measurements",
        simulated["meas"],
        "--out",
        calib,
        "--model",
        "simplified",
    )
    info = json.loads(calib.read_text())
    assert info["model"] == "simplified" and info["n_parameters"] == 33 and info["rank"] == 24
    _, at_measured = tcp_errors(simulated, calib, (0.0, 0.0, -100.0))
    _, far = tcp_errors(simulated, calib, (0.0, 0.0, -350.0))
    assert far.max() > 5 * at_measured.max()


def test_command_line_errors(
    simulated: dict[str, Path], calibrated: tuple[Path, str], tmp_path: Path
) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("q1,q2,q3,x,y\n1,2,3,4,5\n")
    proc = pkmcal(
        "identify", "--robot", simulated["robot"], "--measurements", bad, "--out", tmp_path / "c.json"
    )
    assert proc.returncode == 2 and "missing: z" in proc.stderr and "bad.csv" in proc.stderr
    assert not (tmp_path / "c.json").exists()
    proc = pkmcal(
        "identify",
        "--robot",
        simulated["robot"],
        "--measurements",
        simulated["meas"],
        "--out",
        tmp_path / "c.json",
        "--model",
        "quadratic",
    )
    assert proc.returncode == 2 and bad_choice("--model", proc.stderr)
    few = tmp_path / "few.csv"
    few.write_text("\n".join(simulated["meas"].read_text().splitlines()[:5]) + "\n")
    proc = pkmcal(
        "identify", "--robot", simulated["robot"], "--measurements", few, "--out", tmp_path / "c.json"
    )
    assert proc.returncode == 2 and "too few measurements" in proc.stderr
    other = tmp_path / "other.toml"
    other.write_text(robot_to_toml(DeltaGeometry(arm_length=510.0)))
    calib, _ = calibrated  # identify of these measurements (the default noise, stated)
    targets = tmp_path / "t.csv"
    targets.write_text("x,y,z\n0,0,-1000\n")
    proc = pkmcal(
        "compensate",
        "--robot",
        other,
        "--calibration",
        calib,
        "--targets",
        targets,
        "--out",
        tmp_path / "j.csv",
    )
    assert proc.returncode == 2 and "only the tool (tcp) may change" in proc.stderr
    targets.write_text("x,y,z\n0,0,-1000\n0,0,-4000\n")
    proc = pkmcal(
        "compensate",
        "--robot",
        simulated["robot"],
        "--calibration",
        calib,
        "--targets",
        targets,
        "--out",
        tmp_path / "j.csv",
    )
    assert proc.returncode == 2 and "out of reach" in proc.stderr
    assert not (tmp_path / "j.csv").exists()


def test_reproduce_delta(tmp_path: Path) -> None:
    out = tmp_path / "delta"
    ok("reproduce", "delta", "--out", out)
    s = json.loads((out / "summary.json").read_text())
    assert s["mechanism"] == "delta" and s["rank"] == 42
    assert {k: v["rank"] for k, v in s["identification"].items()} == {
        "classical": 24,
        "improved": 42,
        "nonlinear": 42,
        "improved_position_only": 38,
        # The rank counts the parameters the final fit identified (issue 19: one status per parameter):
        # with positions only the exact model separates one direction more than the first-order 38.
        "nonlinear_position_only": 39,
    }
    nl = s["identification"]["nonlinear_position_only"]
    assert nl["rank"] == len(nl["base"]) == nl["nonlinear"]["n_free"]
    ev = s["evaluation"]
    assert set(ev) == {"0", "100", "250", "400"} == set(s["floor_mm"])
    for h, per in ev.items():
        assert per["improved"]["max_abs_mm"] < 0.1 * per["none"]["max_abs_mm"]
        if h != "100":  # away from the measured tool the classical model cannot follow
            assert per["improved"]["max_abs_mm"] < 0.1 * per["classical"]["max_abs_mm"]
        # Nonlinear identification + exact compensation reaches the noise floor at every tool.
        assert per["nonlinear"]["ratio_to_floor"] < 3.0
    # The paper's first-order method drifts away from the floor as the tool grows; ours does not.
    assert ev["400"]["improved"]["max_abs_mm"] > 2 * ev["400"]["nonlinear"]["max_abs_mm"]
    # Positions measured with one tool do not determine the TCP for another: the bound with every
    # parameter says so (metres), the position-only floor is far above the full-pose one, and so is the
    # error. (Before issue 19 the directions not fitted were held at first-order values: the error was
    # 4.3 mm, 6 times a floor that ignored them; held at nominal, with the first-order base freed first,
    # the fit frees 39 and its floor, 3.5 mm, covers its 1.7 mm error.)
    assert s["crb_position_only_mm"]["400"] > 1000 * s["crb_mm"]["400"]
    assert s["floor_position_only_mm"]["400"] > 10 * s["floor_mm"]["400"]
    assert ev["400"]["nonlinear_position_only"]["max_abs_mm"] > 20 * ev["400"]["nonlinear"]["max_abs_mm"]
    comp = s["compensation"]
    assert comp["exact"]["model_error_max_mm"] < 1e-9 < comp["approx"]["model_error_max_mm"]
    for name in s["figures"]:
        assert (out / name).read_bytes()[:4] == b"\x89PNG"


def test_streamed_compensation_equals_the_in_memory_path(
    simulated: dict[str, Path], calibrated_unvalidated: Path
) -> None:
    from pkmcal.io.calibration_file import calibration_from_dict

    d = simulated["dir"]
    calib = calibrated_unvalidated
    g = DeltaGeometry()
    x = delta.forward_complete(workspace_joints(g, 300, np.random.default_rng(9)), g).tcp
    write_targets(d / "t_stream.csv", x)
    ok("compensate", "--robot", simulated["robot"], "--calibration", calib, "--targets", d / "t_stream.csv",
       "--out", d / "j_stream.csv")  # fmt: skip
    cal = calibration_from_dict(json.loads(calib.read_text()))
    expected = np.degrees(cal.compensate(x, g))
    got = np.loadtxt(d / "j_stream.csv", delimiter=",", skiprows=1)
    np.testing.assert_array_equal(got, expected)
