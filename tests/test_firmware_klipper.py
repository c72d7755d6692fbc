"""Klipper: its kinematics against the published formulas, the export of a printer that follows them
exactly, and the import of a printer.cfg with a saved block (written here from the documented format)."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pytest

from klipper_reference import abs_endstops, carriages, nozzle_from_carriages, stable_positions
from pkmcal.errors import PkmcalError
from pkmcal.robots import get_kind
from pkmcal.robots.base import Robot
from pkmcal.robots.firmware import ImportOptions
from pkmcal.robots.linear_delta.complete import LinearDeltaGeometry
from pkmcal.robots.linear_delta.firmware.core import carriage, nozzle, print_volume_grid

KLIPPER = get_kind("linear_delta").firmware_named("klipper")
#: A printer's settings, every tower different.
SETTINGS = {
    "delta_radius": 141.2,
    "angle_a": 209.7,
    "angle_b": 330.4,
    "angle_c": 90.15,
    "arm_length_a": 300.3,
    "arm_length_b": 299.6,
    "arm_length_c": 300.1,
    "position_endstop_a": 298.1,
    "position_endstop_b": 297.6,
    "position_endstop_c": 298.4,
}
STEP = 40.0 / (200 * 16)  # rotation_distance 40, 200 full steps, 16 microsteps


def test_kinematics_follow_klippers_formulas() -> None:
    core = KLIPPER.delta(SETTINGS)
    rng = np.random.default_rng(0)
    x = np.c_[rng.uniform(-100, 100, (50, 2)), rng.uniform(0, 150, 50)]
    np.testing.assert_allclose(carriage(core, x), carriages(SETTINGS, x), atol=1e-9)
    np.testing.assert_allclose(core.homed, abs_endstops(SETTINGS), atol=1e-12)
    c = carriages(SETTINGS, x)
    np.testing.assert_allclose(nozzle(core, c), nozzle_from_carriages(SETTINGS, c), atol=1e-9)
    np.testing.assert_allclose(nozzle(core, c), x, atol=1e-9)


def _robot(q_home: np.ndarray, h: float = 30.0) -> Robot:
    g = LinearDeltaGeometry(tower_radius=180.0, effector_radius=40.0, rod_length=300.0, tcp=(0.0, 0.0, -h))
    table = {"name": "klipper", "q_home_mm": [float(v) for v in q_home]}
    return Robot(kind="linear_delta", geometry=g, tool=g.tcp, firmware=table)


def test_export_of_a_printer_that_follows_klippers_model_reproduces_it() -> None:
    """The classical model with equal radius errors is Klipper's model: the export finds its settings and
    Klipper's kinematics (written in the test) with them put the nozzle on every target to 1e-6 mm."""
    q_home = np.array([600.0, 601.0, 599.5])
    robot = _robot(q_home)
    model = get_kind("linear_delta").model(robot, "classical")
    # Per tower (o, angle, radius, rod): endstops, angles and rods differ, the radius error is common.
    o = np.array([0.8, -0.4, 0.3])
    dtheta = np.radians([0.2, -0.15, 0.1])
    dL = np.array([0.5, -0.3, 0.2])
    dR = 0.7
    dk = np.stack([o, dtheta, np.full(3, dR), dL], axis=1).reshape(-1)
    fit = KLIPPER.fit(model, dk, robot)
    s = fit.settings
    h = 30.0
    arm = 300.0 + dL
    radius = 140.0 + dR
    expected = {"delta_radius": radius}
    for i, t in enumerate("abc"):
        expected[f"angle_{t}"] = (210.0, 330.0, 90.0)[i] + np.degrees(dtheta[i])
        expected[f"arm_length_{t}"] = arm[i]
        # the virtual carriage is at q + o; Klipper's carriage at the nozzle, h lower; homed at q_home.
        expected[f"position_endstop_{t}"] = q_home[i] + o[i] - h - np.sqrt(arm[i] ** 2 - radius**2)
    for k, v in expected.items():
        assert s[k] == pytest.approx(v, abs=1e-6), k
    # Klipper's own kinematics with the exported settings: carriage heights for each target, the joints
    # they are (q = s - e + q_home), and where the simulated printer puts the nozzle there.
    grid = print_volume_grid(robot)
    c = carriages(s, grid)
    q = c - abs_endstops(s) + q_home
    reached = model.forward_operational(q, dk)
    assert np.max(np.linalg.norm(reached - grid, axis=1)) < 1e-6
    assert fit.max_mm < 1e-6
    assert np.all(fit.std < 1e-6)  # nothing left: the fit's sensitivity is zero


def test_nominal_settings_put_a_perfect_printer_on_its_targets() -> None:
    robot = _robot(np.array([600.0, 600.0, 600.0]))
    s = KLIPPER.nominal_settings(robot)
    model = get_kind("linear_delta").model(robot, "complete")
    x = print_volume_grid(robot, n=2)
    reached = model.forward_operational(KLIPPER.joints_of(x, s, robot), np.zeros(model.layout.size))
    assert np.max(np.abs(reached - x)) < 1e-9


# ---------------------------------------------------------------------------------------------- import


def _cfg(saved: str = "", main_extra: str = "", printer: str | None = None) -> str:
    """A realistic printer.cfg: main sections with comments, a macro, and the SAVE_CONFIG block."""
    printer = (
        printer or "kinematics: delta\nmax_velocity: 300\nmax_accel: 3000\ndelta_radius: 140  ; kit value"
    )
    text = f"""# This file contains common pin mappings for a delta printer
[stepper_a]
step_pin: PF0
dir_pin: PF1
enable_pin: !PD7
microsteps: 16
rotation_distance: 40
endstop_pin: ^PE4
homing_speed: 60
#position_endstop: 297.05
#arm_length: 333.0
position_endstop: 290   # replaced by the saved value
arm_length = 300.0

[stepper_b]
step_pin: PF6
dir_pin: PF7
microsteps: 16
rotation_distance: 40
full_steps_per_rotation: 200
endstop_pin: ^PJ0

[stepper_c]
step_pin: PL3
dir_pin: PL1
microsteps: 16
rotation_distance: 40
endstop_pin: ^PD2

[printer]
{printer}
print_radius: 120
{main_extra}
[gcode_macro START_PRINT]
gcode:
    G28
    G1 Z10 F3000

[delta_calibrate]
radius: 120
"""
    if saved:
        text += (
            "\n#*# <---------------------- SAVE_CONFIG ---------------------->\n"
            "#*# DO NOT EDIT THIS BLOCK OR BELOW. The contents are auto-generated.\n#*#\n" + saved
        )
    return text


def _saved_block(
    s: Mapping[str, float], heights: list[tuple[str, float, np.ndarray]], distances: str = ""
) -> str:
    lines = ["[printer]", f"delta_radius = {s['delta_radius']:.6f}", ""]
    for t in "abc":
        lines += [
            f"[stepper_{t}]",
            f"angle = {s[f'angle_{t}']:.6f}",
            f"arm_length = {s[f'arm_length_{t}']:.6f}",
            f"position_endstop = {s[f'position_endstop_{t}']:.6f}",
            "",
        ]
    lines.append("[delta_calibrate]")
    for name, z, steps in heights:
        lines.append(f"{name} = {z}")
        lines.append(f"{name}_pos = {steps[0]:.3f},{steps[1]:.3f},{steps[2]:.3f}")
    block = "\n".join(lines) + ("\n" + distances if distances else "")
    return "\n".join(("#*# " + ln) if ln else "#*#" for ln in block.split("\n")) + "\n"


def _probe_steps(s: Mapping[str, float], z: float, n: int = 7) -> list[np.ndarray]:
    a = np.radians(90.0 + 60.0 * np.arange(n - 1))
    xy = np.r_[np.zeros((1, 2)), 100.0 * np.c_[np.cos(a), np.sin(a)]]
    x = np.c_[xy, np.full(n, z)]
    return list(stable_positions(s, x, np.full(3, STEP)))


def test_import_round_trips_the_saved_heights() -> None:
    """The saved block overrides the main values; each height's joints put the printer (Klipper's model
    with the saved settings, and pkmcal's model of the imported robot) at the saved height."""
    z_probe = 1.234
    steps = _probe_steps(SETTINGS, z_probe)
    manual = stable_positions(SETTINGS, np.array([[20.0, -30.0, 0.0]]), np.full(3, STEP))[0]
    heights = [(f"height{k}", z_probe, st) for k, st in enumerate(steps)]
    heights.append(("manual_height0", 0.0, manual))
    d1 = stable_positions(SETTINGS, np.array([[-40.0, 10.0, 0.0], [45.0, 20.0, 0.0]]), np.full(3, STEP))
    distances = f"distance0 = 85.5\ndistance0_pos1 = {','.join(f'{v:.3f}' for v in d1[0])}\n"
    distances += f"distance0_pos2 = {','.join(f'{v:.3f}' for v in d1[1])}"
    text = _cfg(_saved_block(SETTINGS, heights, distances))
    imp = KLIPPER.import_config(text, "printer.cfg", ImportOptions(nozzle_offset=25.0))
    robot = imp.robot
    assert imp.height_labels == ("manual_height0", *(f"height{k}" for k in range(7)))
    assert imp.heights_z.tolist() == [0.0] + [z_probe] * 7
    assert imp.distance_labels == ("distance0",)
    assert imp.distances.tolist() == [85.5]
    # The saved block's values, not the main part's (position_endstop 290, delta_radius 140).
    for k, v in SETTINGS.items():
        assert robot.firmware[k] == pytest.approx(v, abs=1e-12), k
    assert robot.firmware["print_radius"] == 120.0
    np.testing.assert_allclose(robot.firmware["step_distance_mm"], [STEP] * 3)
    h = 25.0
    assert robot.tool == (0.0, 0.0, -h)
    np.testing.assert_allclose(robot.firmware["q_home_mm"], abs_endstops(SETTINGS) + h)
    g = robot.geometry
    assert g.tower_radius - g.effector_radius == pytest.approx(SETTINGS["delta_radius"])
    assert g.rod_length == pytest.approx(np.mean([SETTINGS[f"arm_length_{t}"] for t in "abc"]))
    assert g.print_radius == 120.0
    # Klipper's model (test's own) with the stable positions: joints -> carriages s = q - h.
    pos = nozzle_from_carriages(SETTINGS, imp.heights_q - h)
    np.testing.assert_allclose(pos[:, 2], imp.heights_z, atol=1e-4)  # steps saved to 0.001 step
    np.testing.assert_allclose(KLIPPER.nozzle_of(imp.heights_q, SETTINGS, robot), pos, atol=1e-9)
    a = nozzle_from_carriages(SETTINGS, imp.distances_qa - h)
    b = nozzle_from_carriages(SETTINGS, imp.distances_qb - h)
    np.testing.assert_allclose(a, [[-40.0, 10.0, 0.0]], atol=1e-4)
    np.testing.assert_allclose(b, [[45.0, 20.0, 0.0]], atol=1e-4)
    assert any("within" in n for n in imp.notes)
    for what in ("effector radius", "rod spacing"):
        assert any(what in n for n in imp.notes), what
    assert not any("nozzle offset" in n for n in imp.notes)  # given


def test_import_of_a_nominal_printer_puts_pkmcals_model_at_the_heights() -> None:
    """Equal arms, default angles: the imported robot's nominal classical model is Klipper's model."""
    s = {**SETTINGS, "angle_a": 210.0, "angle_b": 330.0, "angle_c": 90.0}
    s.update({f"arm_length_{t}": 300.0 for t in "abc"})
    steps = _probe_steps(s, 0.5)
    text = _cfg(_saved_block(s, [(f"height{k}", 0.5, st) for k, st in enumerate(steps)]))
    imp = KLIPPER.import_config(text, "printer.cfg", ImportOptions())
    model = get_kind("linear_delta").model(imp.robot, "classical")
    reached = model.forward_operational(imp.heights_q, np.zeros(model.layout.size))
    np.testing.assert_allclose(reached[:, 2], 0.5, atol=1e-4)
    assert any("nozzle offset h" in n and "30 mm assumed" in n for n in imp.notes)


def test_defaults_follow_klipper() -> None:
    """Angles 210/330/90, arm_length and position_endstop of B and C from A, print radius from the
    delta radius (cut to Klipper's build radius where it is too large)."""
    s = KLIPPER.read_settings(_cfg().replace("print_radius: 120\n", ""), "printer.cfg")
    assert [s[f"angle_{t}"] for t in "abc"] == [210.0, 330.0, 90.0]
    assert [s[f"arm_length_{t}"] for t in "abc"] == [300.0] * 3
    assert [s[f"position_endstop_{t}"] for t in "abc"] == [290.0] * 3
    assert s["delta_radius"] == 140.0 and "print_radius" not in s
    imp = KLIPPER.import_config(_cfg().replace("print_radius: 120\n", ""), "printer.cfg", ImportOptions())
    assert imp.robot.geometry.print_radius == 140.0
    assert imp.heights_z.size == 0
    assert any("no saved [delta_calibrate] measurements" in n for n in imp.notes)


def test_step_distance_with_gear_ratio() -> None:
    old = "rotation_distance: 40\nendstop_pin: ^PD2"
    assert old in _cfg()
    text = _cfg().replace(old, "rotation_distance: 40\ngear_ratio: 5:1, 2:1\nendstop_pin: ^PD2")
    imp = KLIPPER.import_config(text, "printer.cfg", ImportOptions())
    np.testing.assert_allclose(imp.robot.firmware["step_distance_mm"], [STEP, STEP, STEP / 10])


def test_format_reads_back() -> None:
    text = KLIPPER.format({**SETTINGS, "print_radius": 110.0})
    back = KLIPPER.read_settings(text.replace("[printer]", "[printer]\nkinematics: delta"), "export")
    for k, v in {**SETTINGS, "print_radius": 110.0}.items():
        assert back[k] == pytest.approx(v, abs=1e-6), k


def test_export_text_shows_the_previous_values() -> None:
    robot = _robot(np.full(3, 600.0))
    robot = Robot(
        kind=robot.kind, geometry=robot.geometry, tool=robot.tool, firmware={**robot.firmware, **SETTINGS}
    )
    new = {**SETTINGS, "delta_radius": 140.5}
    text = KLIPPER.export_text(new, robot)
    assert "delta_radius = 140.500000  # was 141.200000" in text
    assert "angle = 209.700000\n" in text  # unchanged: no comment


# ------------------------------------------------------------------------------------------- bad input

STEPS_OK = "100.000,200.000,300.000"


def _sub(old: str, new: str) -> str:
    """The test config with one edit (which must apply: a test of an unchanged file tests nothing)."""
    text = _cfg()
    assert old in text, old
    return text.replace(old, new, 1)


def _dc(*lines: str) -> str:
    """The test config with a saved [delta_calibrate] block of ``lines``."""
    return _cfg("".join(f"#*# {ln}\n" for ln in ("[delta_calibrate]", *lines)))


C_STEPS = "microsteps: 16\nrotation_distance: 40\nendstop_pin: ^PD2"
BAD = [
    ("[stepper_a]\nmicrosteps: 16\n", "no [printer] section"),
    (_cfg(printer="kinematics: corexy\ndelta_radius: 140"), "kinematics is 'corexy'"),
    (_cfg(printer="max_velocity: 300\ndelta_radius: 140"), "[printer] has no kinematics"),
    (_sub("rotation_distance: 40\nfull_steps", "full_steps"), "[stepper_b] has no rotation_distance"),
    (
        _sub("delta_radius: 140  ; kit value", "delta_radius: 14O"),
        "line 34 ([printer] delta_radius): expected a number, got '14O'",
    ),
    (_sub("arm_length = 300.0", "arm_length = 100.0"), "must be longer than delta_radius"),
    (_sub("[stepper_c]", "[stepper_x]"), "no [stepper_c] section"),
    (_dc("height0 = 0.5", "height0_pos = 10.0,-3.0,12.0"), "tower B is -3 steps below its endstop"),
    (_dc("height0 = 0.5", "height0_pos = 10.0,3.0"), "a stable position is 3 step counts"),
    (_dc("height0 = 0.5"), "[delta_calibrate] has no height0_pos"),
    (
        _dc("height0 = 0.5", "height0_pos = 1e6,1e6,0"),
        "height0: its stable position puts the carriages where the arms cannot meet",
    ),
    (_dc("distance0 = 70", f"distance0_pos1 = {STEPS_OK}"), "distance0_pos2 is missing"),
    (_dc("distance0 = -70", f"distance0_pos1 = {STEPS_OK}"), "a distance must be > 0 mm"),
    (_cfg("#*# [printer]\n[printer]\n#*# delta_radius = 141\n"), "does not start with '#*# '"),
    (_sub("[printer]\n", "[printer\n"), "expected [section], 'key: value' or a comment"),
    ("delta_radius: 140\n[printer]\nkinematics: delta\n", "before any [section]"),
    (_sub(C_STEPS, C_STEPS.replace("16", "0")), "[stepper_c] microsteps): must be a whole number >= 1"),
    (_sub("full_steps_per_rotation: 200", "full_steps_per_rotation: 202"), "multiple of 4"),
    (
        _sub("rotation_distance: 40\nfull", "rotation_distance: 40\ngear_ratio: 5-1\nfull"),
        "expected ratios like",
    ),
]


@pytest.mark.parametrize(("text", "message"), BAD)
def test_bad_configs_are_refused_naming_the_place(text: str, message: str) -> None:
    with pytest.raises(PkmcalError) as exc:
        KLIPPER.import_config(text, "printer.cfg", ImportOptions())
    assert message in str(exc.value)
    assert "printer.cfg" in str(exc.value) or "[delta_calibrate]" in str(exc.value)


def test_an_include_is_named_when_a_key_is_missing() -> None:
    text = "[include steppers.cfg]\n[printer]\nkinematics: delta\ndelta_radius: 140\n"
    with pytest.raises(PkmcalError, match=r"includes steppers.cfg, which pkmcal does not read"):
        KLIPPER.read_settings(text, "printer.cfg")


def test_probe_points_are_refused_for_klipper() -> None:
    with pytest.raises(PkmcalError, match="probe points are not needed"):
        KLIPPER.import_config(_cfg(), "printer.cfg", ImportOptions(), np.zeros((3, 3)))


def test_bad_settings_are_refused() -> None:
    with pytest.raises(PkmcalError, match="Klipper settings have no arm_length_b"):
        KLIPPER.delta({k: v for k, v in SETTINGS.items() if k != "arm_length_b"})
    with pytest.raises(PkmcalError, match="delta_radius must be > 0"):
        KLIPPER.delta({**SETTINGS, "delta_radius": -1.0})
    with pytest.raises(PkmcalError, match="must be a finite number"):
        KLIPPER.delta({**SETTINGS, "angle_a": "210"})
