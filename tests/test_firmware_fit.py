"""The generic fits of a firmware's settings: the print volume grid, the export fit on a printer with per-rod
errors (an exact optimum), the error summary, and the probe fit against Klipper's coordinate descent."""

from __future__ import annotations

import numpy as np
import pytest

from klipper_reference import delta_calibrate, position_from_stable, probe_pattern, stable_positions
from pkmcal.errors import PkmcalError
from pkmcal.robots import get_kind
from pkmcal.robots.base import Robot
from pkmcal.robots.firmware import error_summary
from pkmcal.robots.linear_delta.complete import LinearDeltaGeometry
from pkmcal.robots.linear_delta.firmware.core import print_volume_grid
from pkmcal.robots.linear_delta.firmware.fit import fit_probe, fit_settings, fit_summary
from pkmcal.simulation import random_errors

KIND = get_kind("linear_delta")
KLIPPER = KIND.firmware_named("klipper")
STEP = 0.0125


def _robot() -> Robot:
    g = LinearDeltaGeometry()
    return Robot(
        kind="linear_delta", geometry=g, tool=g.tcp, firmware={"name": "klipper", "q_home_mm": [600.0] * 3}
    )


def test_print_volume_grid() -> None:
    robot = _robot()
    grid = print_volume_grid(robot, height=50.0, n=3)
    assert grid.shape == ((1 + 3 * 3 * 4) * 4, 3)
    r = np.hypot(grid[:, 0], grid[:, 1])
    assert r.max() == pytest.approx(robot.geometry.print_radius)
    assert sorted(set(grid[:, 2].round(9))) == pytest.approx([0.0, 50 / 3, 100 / 3, 50.0])
    assert print_volume_grid(robot, height=0.0, n=2).shape == (19, 3)
    for bad in ({"height": -1.0}, {"height": float("nan")}, {"n": 0}):
        with pytest.raises(PkmcalError):
            print_volume_grid(robot, **bad)  # type: ignore[arg-type]


def test_error_summary() -> None:
    grid = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 0.0, 5.0]])
    err = np.array([[0.3, 0.4, 0.0], [0.0, 0.0, -0.2], [0.0, 0.0, 1.0]])
    s = error_summary(grid, err)
    assert s.max_mm == pytest.approx(1.0)
    assert s.rms_mm == pytest.approx(np.sqrt((0.25 + 0.04 + 1.0) / 3))
    assert s.xy_max_mm == pytest.approx(0.5)
    assert s.z_max_mm == pytest.approx(1.0)
    assert s.flatness_max_mm == pytest.approx(0.2)
    assert s.flatness_range_mm == pytest.approx(0.2)
    assert (s.points, s.bed_points) == (3, 2)
    with pytest.raises(PkmcalError, match="no point on the bed plane"):
        error_summary(grid[2:], err[2:])


def test_export_fit_of_a_printer_with_per_rod_errors_is_the_exact_optimum() -> None:
    """The fit leaves what Klipper cannot remove, and nothing it can: moving any fitted value a little
    increases the error (the gradient of the exact cost vanishes, not that of a stale linearisation)."""
    robot = _robot()
    model = KIND.model(robot, "complete")
    dk = random_errors(model.layout, 0.1, 0.05, np.random.default_rng(3), sigma_ratio=1e-4)
    grid = print_volume_grid(robot, height=60.0, n=3)
    fit = fit_settings(KLIPPER, model, dk, robot, KLIPPER.FIT_KEYS, grid=grid)
    nominal = model.forward_operational(KLIPPER.joints_of(grid, KLIPPER.nominal_settings(robot), robot), dk)
    before = error_summary(grid, nominal - grid)
    after = fit_summary(fit)
    assert after.rms_mm < 0.5 * before.rms_mm
    assert after.rms_mm > 0.01  # per-rod errors: the firmware's model cannot follow them

    def cost(settings: dict[str, float]) -> float:
        e = model.forward_operational(KLIPPER.joints_of(grid, settings, robot), dk) - grid
        return float(np.sum(e**2))

    best = cost(dict(fit.settings))
    assert best == pytest.approx(float(np.sum(fit.error**2)), rel=1e-12)
    for k in KLIPPER.FIT_KEYS:
        for h in (1e-3, -1e-3):
            assert cost({**fit.settings, k: fit.settings[k] + h}) > best, k
    assert np.all(np.isfinite(fit.std)) and np.all(fit.std > 0)


def test_export_fit_refuses_bad_keys() -> None:
    robot = _robot()
    model = KIND.model(robot, "classical")
    with pytest.raises(PkmcalError, match="no setting"):
        fit_settings(KLIPPER, model, np.zeros(12), robot, ("delta_radius", "tower_height"))
    with pytest.raises(PkmcalError, match="repeated"):
        fit_settings(KLIPPER, model, np.zeros(12), robot, ("delta_radius", "delta_radius"))
    with pytest.raises(PkmcalError, match="starting Klipper settings have no"):
        fit_settings(KLIPPER, model, np.zeros(12), robot, ("delta_radius",), start={"angle_a": 210.0})


def _probe_data(dense: int, seed: int = 5) -> tuple[Robot, dict[str, float], np.ndarray, np.ndarray]:
    """Probe data of a printer whose real geometry is Klipper's model with other settings plus noise."""
    robot = _robot()
    start = KLIPPER.nominal_settings(robot)
    true = {**start, "delta_radius": 140.8, "angle_a": 210.3, "angle_b": 329.8, "arm_length_b": 300.4}
    true.update({"position_endstop_a": start["position_endstop_a"] + 0.6})
    xy = probe_pattern(0.9 * robot.geometry.print_radius, dense)
    z_offset = 0.8
    x = np.c_[xy, np.full(len(xy), z_offset)]
    steps = stable_positions(true, x, np.full(3, STEP))
    steps += np.random.default_rng(seed).normal(0.0, 0.4, steps.shape)  # ~5 um of carriage noise
    q = np.array(robot.firmware["q_home_mm"]) - steps * STEP
    return robot, start, q, steps


@pytest.mark.parametrize("dense", [0, 3])
def test_probe_fit_reaches_the_coordinate_descents_optimum(dense: int) -> None:
    robot, start, q, steps = _probe_data(dense)
    z = np.full(q.shape[0], 0.8)
    fit = fit_probe(KLIPPER, robot, q, z, KLIPPER.PROBE_KEYS, start=start)
    heights = list(zip(z, steps, strict=True))
    cd_settings, cd_cost, cd_evals = delta_calibrate(start, heights, np.full(3, STEP))
    # Same objective (Klipper's delta_errorfunc): our optimum is at least as good, and the descent's
    # close to it (it stops when its steps sum below 1e-5).
    assert fit.cost <= cd_cost * (1 + 1e-9) + 1e-15
    assert cd_cost <= fit.cost * 1.01 + 1e-9
    assert fit.evaluations * 10 < cd_evals
    # Both describe the same nozzle heights at the probed points.
    ours = KLIPPER.nozzle_of(q, fit.settings, robot)[:, 2]
    theirs = position_from_stable(cd_settings, steps, np.full(3, STEP))[:, 2]
    np.testing.assert_allclose(ours, theirs, atol=2e-3)
    assert np.all(np.isfinite(fit.std))


def test_probe_fit_says_what_heights_cannot_see() -> None:
    """Heights cannot see a rotation of all towers: fitting angle_c too leaves the angles undetermined."""
    robot, start, q, _ = _probe_data(2)
    z = np.full(q.shape[0], 0.8)
    fit = fit_probe(KLIPPER, robot, q, z, (*KLIPPER.PROBE_KEYS, "angle_c"), start=start)
    assert any("does not determine" in n and "angle_c" in n for n in fit.notes)
    assert np.isnan(fit.std[fit.layout.index("angle_c")])
    with pytest.raises(PkmcalError, match="cannot determine"):
        fit_probe(KLIPPER, robot, q[:4], z[:4], KLIPPER.PROBE_KEYS, start=start)


def test_probe_fit_with_distances_fits_the_arms() -> None:
    """With distances (Klipper's DELTA_ANALYZE), the arm lengths too, each within its std of the truth.

    (Klipper's descent is not run here: with 9 values it takes minutes; bench/bench_probe_fit.py compares.)
    """
    robot, start, q, _ = _probe_data(1)
    z = np.full(q.shape[0], 0.8)
    true = {**start, "delta_radius": 140.8, "angle_a": 210.3, "angle_b": 329.8, "arm_length_b": 300.4}
    true.update({"position_endstop_a": start["position_endstop_a"] + 0.6})
    a = np.array([[-50.0, 0.0, 0.0], [0.0, -50.0, 0.0], [30.0, 30.0, 0.0], [-40.0, 40.0, 0.0]])
    b = -a
    d = np.linalg.norm(a - b, axis=1)
    sa = stable_positions(true, a, np.full(3, STEP))
    sb = stable_positions(true, b, np.full(3, STEP))
    home = np.array(robot.firmware["q_home_mm"])
    w = len(d) / (0.5 * len(z))
    fit = fit_probe(
        KLIPPER, robot, q, z, KLIPPER.EXTENDED_PROBE_KEYS, start=start, height_weight=w,
        distances=(home - sa * STEP, home - sb * STEP, d),
    )  # fmt: skip
    # The truth lies within what the stated std allow (the residuals here are the carriage noise).
    for k in KLIPPER.EXTENDED_PROBE_KEYS:
        i = fit.layout.index(k)
        shown = fit.values[i] / (np.pi / 180 if k.startswith("angle") else 1.0)
        std = fit.std[i] / (np.pi / 180 if k.startswith("angle") else 1.0)
        assert abs(shown - true[k]) < 4 * std, (k, shown, true[k], std)
    assert fit.distance_residuals.shape == (4,)


def test_weighted_export_fit_is_the_weighted_optimum() -> None:
    """With the heights-only weights the fit minimises the weighted cost: it matches the identified
    robot's heights at least as well as the equal-weight fit, and no small change improves it."""
    from pkmcal.robots.linear_delta.firmware.fit import HEIGHTS_ONLY_WEIGHTS

    robot = _robot()
    model = KIND.model(robot, "complete")
    dk = random_errors(model.layout, 0.1, 0.05, np.random.default_rng(4), sigma_ratio=1e-4)
    grid = print_volume_grid(robot, height=60.0, n=3)
    equal = fit_settings(KLIPPER, model, dk, robot, KLIPPER.FIT_KEYS, grid=grid)
    w = np.array(HEIGHTS_ONLY_WEIGHTS)
    heights = fit_settings(KLIPPER, model, dk, robot, KLIPPER.FIT_KEYS, grid=grid, weights=w)
    assert np.sum(heights.error[:, 2] ** 2) < np.sum(equal.error[:, 2] ** 2)

    def cost(settings: dict[str, float]) -> float:
        e = model.forward_operational(KLIPPER.joints_of(grid, settings, robot), dk) - grid
        return float(np.sum((e * w) ** 2))

    best = cost(dict(heights.settings))
    assert best == pytest.approx(float(np.sum((heights.error * w) ** 2)), rel=1e-10)
    for k in KLIPPER.FIT_KEYS:
        for h in (1e-3, -1e-3):
            assert cost({**heights.settings, k: heights.settings[k] + h}) > best, k
    ones = fit_settings(KLIPPER, model, dk, robot, KLIPPER.FIT_KEYS, grid=grid, weights=(1.0, 1.0, 1.0))
    np.testing.assert_allclose(ones.values, equal.values, rtol=0, atol=1e-12)
    for bad in ((1.0, 1.0), (1.0, 0.0, 1.0), (1.0, float("nan"), 1.0)):
        with pytest.raises(PkmcalError, match="weights must be 3 positive"):
            fit_settings(KLIPPER, model, dk, robot, KLIPPER.FIT_KEYS, grid=grid, weights=bad)
