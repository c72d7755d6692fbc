"""``pkmcal import klipper`` and ``pkmcal export``: files written, read back, refused inputs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from pkmcal.cli import app
from pkmcal.io.measurements import read_heights
from pkmcal.io.robot_file import load_robot
from pkmcal.robots import get_kind
from pkmcal.robots.linear_delta.firmware.core import print_volume_grid
from test_firmware_klipper import SETTINGS, STEP, _cfg, _probe_steps, _saved_block

runner = CliRunner()
KLIPPER = get_kind("linear_delta").firmware_named("klipper")
ROOT = Path(__file__).resolve().parents[1]


def _printer_cfg(tmp_path: Path) -> Path:
    steps = _probe_steps(SETTINGS, 0.9)
    cfg = tmp_path / "printer.cfg"
    cfg.write_text(_cfg(_saved_block(SETTINGS, [(f"height{k}", 0.9, s) for k, s in enumerate(steps)])))
    return cfg


def test_import_klipper_writes_a_robot_and_heights_that_read_back(tmp_path: Path) -> None:
    cfg = _printer_cfg(tmp_path)
    robot_out, heights_out = tmp_path / "robot.toml", tmp_path / "heights.csv"
    res = runner.invoke(
        app, ["import", "klipper", str(cfg), "--robot-out", str(robot_out), "--heights-out", str(heights_out),
              "--nozzle-offset", "28"],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    robot = load_robot(robot_out)
    assert robot.firmware["name"] == "klipper"
    assert robot.tool == (0.0, 0.0, -28.0)
    joints = get_kind("linear_delta").model(robot).joints
    heights = read_heights(heights_out, joints)
    assert heights.labels == tuple(f"height{k}" for k in range(7))
    np.testing.assert_allclose(heights.z, 0.9)
    # The heights' joints, through the firmware's model with the imported settings: the saved heights.
    pos = KLIPPER.nozzle_of(heights.q, KLIPPER.reference(robot).settings, robot)
    np.testing.assert_allclose(pos[:, 2], 0.9, atol=1e-4)
    np.testing.assert_allclose(robot.firmware["step_distance_mm"], [STEP] * 3)


def test_import_without_saved_heights_writes_the_robot_only(tmp_path: Path) -> None:
    cfg = tmp_path / "printer.cfg"
    cfg.write_text(_cfg())
    robot_out, heights_out = tmp_path / "robot.toml", tmp_path / "heights.csv"
    res = runner.invoke(
        app, ["import", "klipper", str(cfg), "--robot-out", str(robot_out), "--heights-out", str(heights_out)]
    )
    assert res.exit_code == 0, res.output
    assert robot_out.exists() and not heights_out.exists()
    assert "no saved [delta_calibrate] measurements" in res.output


def test_import_refuses_to_write_over_its_input(tmp_path: Path) -> None:
    cfg = _printer_cfg(tmp_path)
    before = cfg.read_text()
    res = runner.invoke(app, ["import", "klipper", str(cfg), "--robot-out", str(cfg)])
    assert res.exit_code != 0
    assert cfg.read_text() == before


def test_a_bad_config_writes_nothing(tmp_path: Path) -> None:
    cfg = tmp_path / "printer.cfg"
    cfg.write_text(_cfg().replace("kinematics: delta", "kinematics: cartesian"))
    robot_out = tmp_path / "robot.toml"
    res = runner.invoke(app, ["import", "klipper", str(cfg), "--robot-out", str(robot_out)])
    assert res.exit_code != 0
    assert "kinematics is 'cartesian'" in str(res.exception) + res.output
    assert not robot_out.exists()


@pytest.fixture(scope="module")
def calibration(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("export")
    robot = ROOT / "examples" / "kit_printer.toml"
    meas, calib = folder / "meas.csv", folder / "calib.json"
    res = runner.invoke(
        app, ["simulate", "--robot", str(robot), "--poses", "30", "--seed", "2", "--out", str(meas)]
    )
    assert res.exit_code == 0, res.output
    res = runner.invoke(
        app, ["identify", "--robot", str(robot), "--measurements", str(meas), "--model", "classical",
              "--validate", "none", "--out", str(calib)],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    return calib


def test_export_klipper_prints_settings_that_read_back(calibration: Path, tmp_path: Path) -> None:
    out = tmp_path / "klipper.cfg"
    res = runner.invoke(app, ["export", "klipper", str(calibration), "--out", str(out), "--height", "50"])
    assert res.exit_code == 0, res.output
    assert "What Klipper cannot remove" in res.output and "flatness" in res.output
    text = out.read_text()
    settings = KLIPPER.read_settings(text.replace("[printer]", "[printer]\nkinematics: delta"), str(out))
    assert set(KLIPPER.FIT_KEYS) <= set(settings)
    res = runner.invoke(app, ["export", "klipper", str(calibration)])
    assert res.exit_code == 0
    assert "[stepper_c]" in res.output and "position_endstop = " in res.output


def test_export_of_a_rotary_delta_is_refused(tmp_path: Path) -> None:
    meas, calib = tmp_path / "meas.csv", tmp_path / "calib.json"
    robot = ROOT / "examples" / "irb360.toml"
    assert (
        runner.invoke(app, ["simulate", "--robot", str(robot), "--poses", "40", "--out", str(meas)]).exit_code
        == 0
    )
    res = runner.invoke(
        app,
        [
            "identify",
            "--robot",
            str(robot),
            "--measurements",
            str(meas),
            "--validate",
            "none",
            "--out",
            str(calib),
        ],
    )
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["export", "klipper", str(calib)])
    assert res.exit_code != 0
    assert "cannot be exported to a printer firmware" in str(res.exception)


def test_export_refuses_an_unknown_firmware_and_a_bad_height(calibration: Path) -> None:
    res = runner.invoke(app, ["export", "smoothie", str(calibration)])
    assert "no firmware 'smoothie'" in str(res.exception)
    res = runner.invoke(app, ["export", "klipper", str(calibration), "--height", "-5"])
    assert "--height must be" in str(res.exception)


@pytest.mark.parametrize(
    ("firmware", "config"),
    [
        (
            "marlin",
            "Recv: echo:  M666 X0.00 Y-0.65 Z-0.35\nRecv: echo:  M665 L300.00 R140.40 H249.75 S200.00\n",
        ),
        ("reprap", "M665 L300.000 R140.000 H250.000 B120.0\nM666 X0.1 Y-0.2 Z0.1\n"),
    ],
)
def test_import_gcode_firmware_with_probe_points(tmp_path: Path, firmware: str, config: str) -> None:
    cfg = tmp_path / "settings.gcode"
    cfg.write_text(config)
    points = tmp_path / "probe.csv"
    points.write_text("x,y,z\n0,0,0.12\n60,0,-0.05\n-30,50,0.08\n-30,-50,0.02\n")
    robot_out, heights_out = tmp_path / "robot.toml", tmp_path / "heights.csv"
    res = runner.invoke(
        app, ["import", firmware, str(cfg), "--probe-points", str(points), "--robot-out", str(robot_out),
              "--heights-out", str(heights_out)],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    robot = load_robot(robot_out)
    fw = get_kind("linear_delta").firmware_named(firmware)
    assert robot.firmware["name"] == firmware
    heights = read_heights(heights_out, get_kind("linear_delta").model(robot).joints)
    # Each height's joints are where the firmware, with its imported settings, put the nozzle when the probe
    # triggered: its own forward kinematics gives the probe point back.
    pos = fw.nozzle_of(heights.q, fw.reference(robot).settings, robot)
    np.testing.assert_allclose(pos, np.loadtxt(points, delimiter=",", skiprows=1), atol=1e-9)
    np.testing.assert_allclose(heights.z, 0.0)
    # Nothing is written over the input, and a missing probe file is named.
    res = runner.invoke(
        app, ["import", firmware, str(cfg), "--probe-points", str(tmp_path / "none.csv"), "--robot-out",
              str(tmp_path / "r2.toml"), "--heights-out", str(tmp_path / "h2.csv")],
    )  # fmt: skip
    assert res.exit_code != 0
    assert not (tmp_path / "r2.toml").exists()


def test_export_of_a_heights_only_calibration_matches_its_heights(tmp_path: Path) -> None:
    """A calibration from heights alone is exported with the x, y errors weighted down, and says so."""
    from pkmcal.io.measurements import write_heights
    from pkmcal.io.robot_file import robot_to_toml
    from pkmcal.studies.linear_delta import printer as study

    data = study.simulate_printer(study.PrinterStudyConfig(poses=12, dense_rings=3))
    robot_file, heights = tmp_path / "robot.toml", tmp_path / "heights.csv"
    robot_file.write_text(robot_to_toml(data.robot))
    write_heights(heights, data.probe_dense, get_kind("linear_delta").model(data.robot).joints)
    calib = tmp_path / "calib.json"
    res = runner.invoke(
        app, ["identify", "--robot", str(robot_file), "--heights", str(heights), "--model", "classical",
              "--sigma-height-mm", "0.005", "--validate", "none", "--out", str(calib)],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["export", "klipper", str(calib), "--out", str(tmp_path / "k.cfg")])
    assert res.exit_code == 0, res.output
    assert "saw 37 heights and nothing in x, y" in " ".join(res.output.split())
    pasted = (tmp_path / "k.cfg").read_text().replace("[printer]\n", "[printer]\nkinematics = delta\n")
    settings = KLIPPER.read_settings(pasted, "printer.cfg")
    # On the printer, the exported values' first layer is flatter than the nominal values'.
    grid = print_volume_grid(data.robot, height=0.0)
    true = get_kind("linear_delta").model(data.robot, "complete")
    before = true.forward_operational(
        KLIPPER.joints_of(grid, KLIPPER.nominal_settings(data.robot), data.robot), data.dk
    )
    after = true.forward_operational(KLIPPER.joints_of(grid, settings, data.robot), data.dk)
    assert np.ptp(after[:, 2]) < 0.5 * np.ptp(before[:, 2])
