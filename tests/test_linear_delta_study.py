"""The linear-Delta study (``pkmcal reproduce linear-delta``): small settings, relations rather than numbers.

The study is run once with 30 identification poses, 100 evaluation targets and three nozzles (0, the
measured 30, and 100 mm); every assertion is a relation the model implies, with its reason beside it.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from pkmcal.errors import PkmcalError
from pkmcal.identification.nonlinear import NOISELESS_SIGMA
from pkmcal.identification.workflow import Validation, identify
from pkmcal.io.calibration_file import calibration_info
from pkmcal.robots import as_model, get_kind
from pkmcal.simulation import random_errors, simulate_measurements, workspace_joints
from pkmcal.studies.linear_delta import (
    RECIPES,
    STRATEGIES,
    LinearDeltaStudyConfig,
    LinearDeltaStudyResult,
    run_linear_delta_study,
    study_summary,
)

H_MEASURED, H_LONG = 30.0, 100.0
TOOLS = (0.0, H_MEASURED, H_LONG)
#: A norm over K targets of a 3-D Gaussian error whose RMS is the floor stays below about 2.2 floors for
#: K = 100 (the 99.8 % quantile of chi(3) / sqrt(3)); 3 leaves room for the floor's variation over the
#: targets and for the floor being an estimate at the identified geometry.
FLOOR_FACTOR = 3.0


def rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(e**2)))


@pytest.fixture(scope="module")
def cfg() -> LinearDeltaStudyConfig:
    return LinearDeltaStudyConfig(poses=30, eval_poses=100, tool_lengths=TOOLS)


@pytest.fixture(scope="module")
def result(cfg: LinearDeltaStudyConfig) -> LinearDeltaStudyResult:
    return run_linear_delta_study(cfg)


def test_config_defaults_are_the_kit_printer_and_its_measured_nozzle() -> None:
    cfg = LinearDeltaStudyConfig()
    robot = get_kind("linear_delta").default_robot()
    assert cfg.robot == robot
    assert cfg.measured_h == -robot.tool[2] == H_MEASURED
    assert cfg.measured_h in cfg.tool_lengths
    assert cfg.robot_with(60.0).tool == (0.0, 0.0, -60.0)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"poses": 0}, "poses must be >= 1"),
        ({"noise_mm": -0.01}, "noise and error sizes"),
        ({"errors_ratio": float("nan")}, "noise and error sizes"),
        ({"tool_lengths": ()}, "tool_lengths"),
        ({"robot": get_kind("delta").default_robot()}, "linear_delta Robot"),
    ],
)
def test_config_refuses_bad_values(change: dict[str, object], message: str) -> None:
    with pytest.raises(PkmcalError, match=message):
        LinearDeltaStudyConfig(**change)  # type: ignore[arg-type]


def test_result_has_every_strategy_at_every_nozzle(result: LinearDeltaStudyResult) -> None:
    assert set(result.calibrations) == set(RECIPES) == set(STRATEGIES) - {"none"}
    assert tuple(result.errors) == TOOLS == tuple(result.targets) == tuple(result.floor)
    for h in TOOLS:
        assert tuple(result.errors[h]) == STRATEGIES
        assert all(e.shape == (100,) and np.all(np.isfinite(e)) for e in result.errors[h].values())
        assert result.targets[h].shape == (100, 3)
        assert set(result.floor[h]) == {"full", "full_crb", "positions", "positions_crb"}
    # Each nozzle's targets are the same joints' nominal nozzle: they differ by the nozzle offset only
    # (a perfect printer's effector does not turn).
    np.testing.assert_allclose(
        result.targets[H_LONG] - result.targets[0.0], [[0, 0, -H_LONG]] * 100, atol=1e-9
    )
    assert result.dk_true.shape == (54,)


def test_ranks_are_the_structural_ones(result: LinearDeltaStudyResult) -> None:
    # docs/conventions.md, "What the data identify": 33 of 54 from full poses, 30 from positions (the
    # effector's turn about the nozzle unseen), the classical models fully identifiable. The structural rank
    # is the first-order one; the record's rank counts the identified parameters (issue 19), which the exact
    # model may make more (the nonlinear full-pose fit identifies 36 here).
    ranks = {
        s: (calibration_info(c)["first_order_rank"], calibration_info(c)["n_parameters"])
        for s, c in result.calibrations.items()
    }
    nl = calibration_info(result.calibrations["nonlinear"])
    assert nl["rank"] == nl["nonlinear"]["n_free"] >= nl["first_order_rank"]
    assert ranks == {
        "classical": (12, 12),
        "classical_tilt": (18, 18),
        "improved": (33, 54),
        "nonlinear": (33, 54),
        "improved_position_only": (30, 54),
        "nonlinear_position_only": (30, 54),
    }


def test_complete_full_pose_calibration_reaches_the_noise_floor_at_every_nozzle(
    result: LinearDeltaStudyResult,
) -> None:
    # The complete model holds the effector's tilt, so a nozzle change needs no new calibration: what is
    # left is the identification's noise (the floor), at every nozzle. With 0.1 mm errors the first-order
    # terms the paper's method drops are ~ (0.1 mm)^2 / 300 mm, far below the 0.01 mm noise, so it is
    # there too.
    for h in TOOLS:
        floor = float(np.max(result.floor[h]["full"]))
        assert 0 < floor < 0.05  # 0.01 mm noise, 30 poses: the floor is of the noise's size
        for s in ("nonlinear", "improved"):
            assert np.max(result.errors[h][s]) < FLOOR_FACTOR * floor, (h, s)


def test_classical_is_good_at_the_measured_nozzle_only(result: LinearDeltaStudyResult) -> None:
    err = {h: {s: rms(e) for s, e in per.items()} for h, per in result.errors.items()}
    # The firmware's model holds the mean of each pair (endstop, radius, rod length, angle per tower), which
    # moves the nozzle one to one; what it lacks (pair differences, joint scales) is a small part of the
    # error at the nozzle it was fitted with.
    assert err[H_MEASURED]["classical"] < err[H_MEASURED]["none"] / 3
    # Away from it the effector's tilt, which it does not model, adds (R - I) (t_h - t_measured).
    for h in (0.0, H_LONG):
        assert err[h]["classical"] > err[H_MEASURED]["classical"]
    # Its residuals at the measured nozzle are not noise: it fits the data worse than they allow.
    assert calibration_info(result.calibrations["classical"])["sigma0"] > 2
    assert 0.5 < calibration_info(result.calibrations["nonlinear"])["sigma0"] < 2


def test_complete_beats_classical_at_a_long_nozzle_by_the_tilt_it_cannot_see(
    cfg: LinearDeltaStudyConfig, result: LinearDeltaStudyResult
) -> None:
    cal = result.calibrations["classical"]
    robot_long = cfg.robot_with(H_LONG)
    x = result.targets[H_LONG]
    q = cal.compensate(x, robot_long, method="exact")
    true_long = as_model(robot_long, "complete").forward_pose(q, result.dk_true)
    true_measured = as_model(cfg.robot, "complete").forward_pose(q, result.dk_true)
    # The classical model moves its nozzle by t_h - t_measured without turning, the real effector turns it:
    # the error at the long nozzle is exactly the classical model's error at the measured nozzle (at the same
    # joints) plus the lever of the effector's tilt, (R - I) (t_long - t_measured).
    lever = (true_long.R - np.eye(3)) @ np.array([0.0, 0.0, -(H_LONG - H_MEASURED)])
    classical_measured = as_model(cfg.robot, "classical").forward_pose(q, cal.dk).tcp
    error = true_long.tcp - x
    np.testing.assert_allclose(error, (true_measured.tcp - classical_measured) + lever, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(error, axis=1), result.errors[H_LONG]["classical"], atol=1e-12)
    # So (Minkowski) the classical RMS error is at least the tilt's lever less its own error at the measured
    # nozzle; and that lever (errors of 0.1 mm across 50 mm rod pairs: mrad tilts, over 70 mm) is far above
    # the noise floor the complete calibration reaches: a clear factor.
    lever_rms = rms(np.linalg.norm(lever, axis=1))
    at_measured = rms(np.linalg.norm(true_measured.tcp - classical_measured, axis=1))
    assert rms(result.errors[H_LONG]["classical"]) >= lever_rms - at_measured - 1e-12
    assert lever_rms > 10 * rms(result.errors[H_LONG]["nonlinear"])
    assert np.max(result.errors[H_LONG]["classical"]) > 10 * np.max(result.errors[H_LONG]["nonlinear"])


def test_positions_only_cannot_follow_a_nozzle_change(result: LinearDeltaStudyResult) -> None:
    # Positions at one nozzle do not see the effector turned about that nozzle (3 null directions): fine
    # there, within its own floor; at another nozzle that turn's lever shows, far above the full-pose result.
    positions_floor = float(np.max(result.floor[H_MEASURED]["positions"]))
    assert np.max(result.errors[H_MEASURED]["nonlinear_position_only"]) < FLOOR_FACTOR * positions_floor
    for s in ("nonlinear_position_only", "improved_position_only"):
        assert np.max(result.errors[H_LONG][s]) > 5 * np.max(result.errors[H_LONG]["nonlinear"]), s


def test_noiseless_full_poses_at_one_nozzle_compensate_another_exactly(cfg: LinearDeltaStudyConfig) -> None:
    # The study's claim without noise, through the same generic calls: the complete model identified by
    # nonlinear least squares from full poses with the 30 mm nozzle reproduces the 100 mm nozzle's targets
    # to the solvers' tolerance, while the classical model misses them by the effector's tilt.
    rng = np.random.default_rng(5)
    robot = cfg.robot
    truth = as_model(robot, "complete")
    dk = random_errors(truth.layout, cfg.errors_mm, cfg.errors_deg, rng, sigma_ratio=cfg.errors_ratio)
    meas = simulate_measurements(robot, dk, workspace_joints(robot, 30, rng), 0.0, 0.0, rng)
    robot_long = cfg.robot_with(H_LONG)
    model_long = truth.with_robot(robot_long)
    x = model_long.forward_pose(workspace_joints(robot, 40, rng)).tcp
    miss = {}
    for model, data in (("complete", meas), ("classical", replace(meas, rotvec=None))):
        cal = identify(
            robot,
            data,
            model=model,
            sigma_mm=NOISELESS_SIGMA,
            sigma_deg=NOISELESS_SIGMA,
            validation=Validation("none", 0),
        )
        q = cal.compensate(x, robot_long, method="exact")
        miss[model] = float(np.max(np.linalg.norm(model_long.forward_pose(q, dk).tcp - x, axis=1)))
    assert miss["complete"] < 1e-9
    assert miss["classical"] > 0.05


def test_summary_has_the_rotary_studys_shape(result: LinearDeltaStudyResult) -> None:
    s = study_summary(result)
    assert set(s) == {
        "mechanism", "seed", "noise", "scenario", "rank", "base", "combinations", "identified",
        "true_errors", "identification", "compensation", "floor_mm", "floor_position_only_mm", "crb_mm",
        "crb_position_only_mm", "evaluation",
    }  # fmt: skip
    assert s["mechanism"] == "linear_delta"
    assert s["rank"] == 33 and len(s["base"]) == 33
    assert s["scenario"]["measured_tcp_mm"] == [0.0, 0.0, -H_MEASURED]
    assert s["scenario"]["errors_std"] == {"mm": 0.1, "deg": 0.05, "ratio": 1e-4}
    assert set(s["identification"]) == set(RECIPES)
    assert s["identification"]["classical"]["model"] == "classical"
    assert list(s["evaluation"]) == ["0", "30", "100"]
    for h, per in result.errors.items():
        for strategy, e in per.items():
            block = s["evaluation"][f"{h:g}"][strategy]
            assert block["max_abs_mm"] == float(np.max(e))
            assert block["rms_mm"] == pytest.approx(rms(e), rel=1e-12)
    # The improved strategy's ratio is over the full-pose floor, the classical one's over the positions one.
    ev = s["evaluation"]["100"]
    assert ev["improved"]["ratio_to_floor"] == pytest.approx(
        ev["improved"]["max_abs_mm"] / s["floor_mm"]["100"], rel=1e-12
    )
    assert ev["classical"]["ratio_to_floor"] == pytest.approx(
        ev["classical"]["max_abs_mm"] / s["floor_position_only_mm"]["100"], rel=1e-12
    )
    # The identified parameters of the paper's calibration are its base, in display units.
    assert set(s["identified"]) == set(s["base"])
    comp = s["compensation"]
    assert comp["tool_mm"] == H_LONG
    assert comp["exact"]["model_error_max_mm"] < 1e-9 < comp["approx"]["model_error_max_mm"]
