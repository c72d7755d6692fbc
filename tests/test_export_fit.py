"""The export's free motion of the print, its first-layer weight and its print volume (issue 19)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from pkmcal.errors import PkmcalError
from pkmcal.robots import as_model, get_kind
from pkmcal.robots.base import Robot
from pkmcal.robots.firmware import XY_SEEN_WEIGHTS, export_fit
from pkmcal.robots.linear_delta.firmware.core import print_volume_grid
from pkmcal.studies.linear_delta.printer import printer_robot

KIND = get_kind("linear_delta")


def _shifted(robot: Robot, dx: float, dy: float, turn_deg: float = 0.0) -> np.ndarray:
    """Complete errors of a printer whose towers are shifted by (dx, dy) mm and turned about z: the
    carriage ends of every rod moved rigidly (the effector and the rods as built)."""
    model = as_model(robot, "complete")
    dk = np.zeros(model.layout.size)
    g = robot.geometry
    c, s = np.cos(np.radians(turn_deg)), np.sin(np.radians(turn_deg))
    for i in range(3):
        psi = np.radians(210.0 + 120.0 * i)  # towers A, B, C at 210, 330, 90 deg
        u, t = np.array([np.cos(psi), np.sin(psi)]), np.array([-np.sin(psi), np.cos(psi)])
        for j, sign in ((1, -1.0), (2, 1.0)):
            p = g.tower_radius * u + sign * 0.5 * g.rod_spacing * t
            moved = np.array([c * p[0] - s * p[1] + dx, s * p[0] + c * p[1] + dy])
            dk[model.layout.index(f"a{i + 1}{j}_x")] = moved[0] - p[0]
            dk[model.layout.index(f"a{i + 1}{j}_y")] = moved[1] - p[1]
    return dk


@pytest.mark.parametrize("name", ["klipper", "reprap", "marlin"])
def test_a_shifted_and_turned_printer_is_exported_exactly_with_the_motion_free(name: str) -> None:
    """A printer whose towers are shifted by (0.4, -0.3) mm and turned by 0.2 deg is the nominal one moved:
    with the print's motion free, every firmware's nominal values reproduce it to 1e-6 mm, the motion is
    found and named, and the turn key stays; without, the fit trades it against the rest and leaves tens
    of micrometres."""
    robot = printer_robot()
    model = as_model(robot, "complete")
    dk = _shifted(robot, 0.4, -0.3, 0.2)
    fw = KIND.firmware_named(name)
    grid = print_volume_grid(robot, height=50.0, n=3)
    free = fw.fit(model, dk, robot, grid=grid, planar_motion=True)
    assert np.abs(free.error).max() < 1e-6
    assert fw.TURN_KEY not in free.layout.names
    nominal = fw.nominal_settings(robot)
    assert free.settings[fw.TURN_KEY] == nominal[fw.TURN_KEY]
    note = next(n for n in free.notes if "rigid motion" in n)
    assert "shift (0.4000, -0.3000) mm" in note and "turn 0.2000 deg" in note
    held = fw.fit(model, dk, robot, grid=grid)
    assert np.abs(held.error).max() > 0.01  # the shift, traded against everything else


def test_the_first_layer_weight_trades_the_volume_for_the_bed() -> None:
    robot = printer_robot()
    model = as_model(robot, "complete")
    rng = np.random.default_rng(3)
    dk = 0.1 * rng.standard_normal(model.layout.size) * (np.array(model.layout.units) == "mm")
    fw = KIND.firmware_named("klipper")
    grid = print_volume_grid(robot, height=100.0, n=4)
    bed = np.abs(grid[:, 2]) < 1e-9
    plain = fw.fit(model, dk, robot, grid=grid, planar_motion=True)
    heavy = fw.fit(model, dk, robot, grid=grid, planar_motion=True, bed_weight=100.0)
    assert np.abs(heavy.error[bed, 2]).max() < 0.8 * np.abs(plain.error[bed, 2]).max()
    assert np.sqrt(np.mean(heavy.error[~bed] ** 2)) > np.sqrt(np.mean(plain.error[~bed] ** 2))
    with pytest.raises(PkmcalError, match="bed_weight must be a finite number >= 1"):
        fw.fit(model, dk, robot, grid=grid, bed_weight=0.5)


def test_the_export_covers_what_the_printer_reaches() -> None:
    """A print radius at the edge of the nominal reach (rods 300, delta radius 140, print radius 159) and
    rods 2 mm shorter: the firmware's arms follow the rods and cannot reach the grid's edge. The fit shrinks
    the grid and says how much of the radius it covered, instead of failing on the edge."""
    robot = printer_robot()
    wide = replace(robot, geometry=replace(robot.geometry, print_radius=159.0))
    model = as_model(wide, "complete")
    dk = np.zeros(model.layout.size)
    for name in model.layout.names:
        if name.startswith("l"):
            dk[model.layout.index(name)] = -2.0
    fw = KIND.firmware_named("klipper")
    with pytest.raises(PkmcalError, match="out of reach"):
        fw.fit(model, dk, wide, planar_motion=True)
    res = export_fit(fw, model, dk, wide, planar_motion=True)
    assert 0.5 <= res.covered_fraction < 1.0
    assert res.radius_mm == pytest.approx(159.0 * res.covered_fraction)
    assert any(f"covers the print radius to {res.radius_mm:.1f} mm of 159 mm" in n for n in res.notes)
    assert res.fit.settings["arm_length_a"] == pytest.approx(298.0, abs=0.05)
    full = export_fit(fw, model, np.zeros(model.layout.size), wide, planar_motion=True)
    assert full.covered_fraction == 1.0 and not any("covers the print radius" in n for n in full.notes)


def test_an_error_that_is_not_the_edges_reach_is_raised_as_it_is() -> None:
    """Only a target out of reach shrinks the grid: any other failure is the first one, unchanged."""
    robot = printer_robot()
    model = as_model(robot, "complete")
    fw = KIND.firmware_named("klipper")
    with pytest.raises(PkmcalError, match=r"^bed_weight must be a finite number >= 1, got 0.5$"):
        export_fit(fw, model, np.zeros(model.layout.size), robot, bed_weight=0.5)


def test_the_heights_weight_trades_xy_for_the_layers() -> None:
    """XY_SEEN_WEIGHTS (z 3 times x and y) against equal weights on a printer with per-rod errors: the
    largest height error over the volume goes down, the RMS of the horizontal errors goes up (what the
    firmware's values cannot follow goes into XY before the layers)."""
    robot = printer_robot()
    model = as_model(robot, "complete")
    rng = np.random.default_rng(5)
    dk = 0.1 * rng.standard_normal(model.layout.size) * (np.array(model.layout.units) == "mm")
    fw = KIND.firmware_named("klipper")
    grid = print_volume_grid(robot, height=100.0, n=4)
    equal = fw.fit(model, dk, robot, grid=grid, planar_motion=True, bed_weight=10.0)
    layers = fw.fit(model, dk, robot, grid=grid, weights=XY_SEEN_WEIGHTS, planar_motion=True, bed_weight=10.0)
    assert np.abs(layers.error[:, 2]).max() < 0.9 * np.abs(equal.error[:, 2]).max()
    assert np.sqrt(np.mean(layers.error[:, :2] ** 2)) > np.sqrt(np.mean(equal.error[:, :2] ** 2))
