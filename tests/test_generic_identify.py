"""The generic simulation, identification and compensation on a kind other than the rotary Delta.

The linear Delta (kind ``linear_delta``, its default kit printer) goes through the same code as the rotary
Delta: :mod:`pkmcal.simulation`, :func:`pkmcal.identify` (every method, model and option) and
:class:`pkmcal.identification.calibration.Calibration`, with no line of it knowing the kind.

Ranks (60 well-spread poses, first-order rank tolerance):

* complete model: 33 of 54 from full poses (nozzle and effector orientation), 30 of 54 from nozzle
  positions only (the null directions are named in :mod:`pkmcal.robots.linear_delta.complete`: per rod
  only ``a_ij - b_ij`` is seen, per tower the endstop trades against both carriage ends, and without the
  orientation three turns of the effector ends about the nozzle are invisible).
* classical model (the firmware's per-tower endstop, tower angle, tower radius, rod length): 12 of 12,
  and the classical model with tower tilt 18 of 18. Measured in the base frame (the bed's), nothing of
  the firmware's model is hidden: a common turn of the three towers turns every predicted nozzle about z,
  a common endstop moves it up, and radius and rod length bend the predicted nozzle plane differently
  across the bed. These models see positions only (the effector of a virtual-rod model never turns), so
  full poses and positions give the same rank. What they cannot do is fit the complete robot: their
  residuals stay far above the noise (the per-rod errors and the effector tilt are not in them).
  With the tracker's frame estimated jointly (no registration) the frame's z shift and rotation about z
  become combinations of the endstops and tower angles, and the rank drops (10 of 12).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from pkmcal import PkmcalError, Validation, identify
from pkmcal.identification import checks
from pkmcal.identification.calibration import (
    Calibration,
    calibration_from_record,
    calibration_workspace_error,
)
from pkmcal.identification.nonlinear import NOISELESS_SIGMA
from pkmcal.identification.problem import Problem, RigidTransform
from pkmcal.identification.result import ParameterEstimate
from pkmcal.io.calibration_file import calibration_from_dict, calibration_info, write_calibration
from pkmcal.robots import get_kind
from pkmcal.rotations import rotation_matrix
from pkmcal.simulation import random_errors, simulate_measurements, workspace_joints

KIND = get_kind("linear_delta")
ROBOT = KIND.default_robot()
COMPLETE = KIND.models["complete"].layout
NO_VAL = Validation("none", 0)
NOISELESS = {"sigma_mm": NOISELESS_SIGMA, "sigma_deg": NOISELESS_SIGMA, "validation": NO_VAL}
NOISY = {"sigma_mm": 0.01, "sigma_deg": 0.002, "validation": NO_VAL}
#: The base-from-tracker transform's inverse, the simulated tracker's pose: p_tracker = R p_base + t.
TRACKER_R = rotation_matrix(np.array([0.1, -0.2, 0.9]))
TRACKER_T = np.array([800.0, -200.0, 300.0])


@pytest.fixture(scope="module")
def printer() -> dict[str, Any]:
    """The real printer (0.1 mm, 0.01 deg, step errors 1e-4), 60 poses, noisy and noiseless data."""
    rng = np.random.default_rng(0)
    dk = random_errors(COMPLETE, 0.1, 0.01, rng, sigma_ratio=1e-4)
    q = workspace_joints(ROBOT, 60, rng)
    exact = simulate_measurements(ROBOT, dk, q, 0.0, 0.0, rng)
    noisy = simulate_measurements(ROBOT, dk, q, 0.01, 0.002, rng)
    return {"dk": dk, "q": q, "exact": exact, "noisy": noisy, "rng": rng}


def test_random_errors_use_the_size_of_each_unit() -> None:
    draws = random_errors(COMPLETE, 0.1, 0.01, np.random.default_rng(3), sigma_ratio=1e-4)
    z = np.random.default_rng(3).standard_normal(COMPLETE.size)  # one draw, in layout order
    units = np.array(COMPLETE.units)
    np.testing.assert_allclose(draws[units == "mm"], 0.1 * z[units == "mm"], rtol=1e-15)
    np.testing.assert_allclose(draws[units == "rad"], np.radians(0.01) * z[units == "rad"], rtol=1e-15)
    np.testing.assert_allclose(draws[units == "1"], 1e-4 * z[units == "1"], rtol=1e-15)
    assert set(units) == {"mm", "rad", "1"}


def test_simulated_measurements_are_the_model_plus_noise(printer: dict[str, Any]) -> None:
    model = KIND.model(ROBOT, "complete")
    pose = model.forward_pose(printer["q"], printer["dk"])
    np.testing.assert_array_equal(printer["exact"].position, pose.tcp)
    assert printer["exact"].q.shape == (60, 3) and KIND.models["complete"].joints.units == ("mm",) * 3
    d = printer["noisy"].position - pose.tcp
    assert 0.007 < float(np.std(d)) < 0.013  # 180 draws of 0.01 mm
    # A model that never turns its effector gives positions only.
    classical = simulate_measurements(
        ROBOT, np.zeros(12), printer["q"], 0.0, 0.0, printer["rng"], model="classical"
    )
    assert classical.rotvec is None


@pytest.mark.parametrize(
    ("model", "positions", "rank", "n"),
    [
        ("complete", False, 33, 54),
        ("complete", True, 30, 54),
        ("classical", True, 12, 12),
        ("classical", False, 12, 12),
        ("classical-tilt", True, 18, 18),
    ],
)
def test_ranks(printer: dict[str, Any], model: str, positions: bool, rank: int, n: int) -> None:
    m = replace(printer["noisy"], rotvec=None) if positions else printer["noisy"]
    cal = identify(ROBOT, m, model=model, method="first-order", **NOISY)  # type: ignore[arg-type]
    assert calibration_info(cal)["rank"] == rank and calibration_info(cal)["n_parameters"] == n
    assert (
        calibration_info(cal)["model"] == model and calibration_info(cal)["robot"]["kind"] == "linear_delta"
    )
    assert calibration_info(cal)["position_only"] is (positions or model != "complete")
    assert not any(w["code"] == "rank-low" for w in calibration_info(cal)["warnings"])


def test_classical_models_cannot_fit_the_complete_printer(printer: dict[str, Any]) -> None:
    m = replace(printer["noisy"], rotvec=None)
    complete = identify(ROBOT, m, **NOISY)  # type: ignore[arg-type]
    classical = identify(ROBOT, m, model="simplified", **NOISY)  # type: ignore[arg-type]
    assert classical.model == "classical"  # the alias, resolved
    assert 0.8 < calibration_info(complete)["sigma0"] < 1.25
    assert calibration_info(classical)["sigma0"] > 2.0 and "sigma0-high" in [
        w["code"] for w in calibration_info(classical)["warnings"]
    ]


@pytest.mark.parametrize("method", ["first-order", "nonlinear"])
def test_noisy_identification_predicts_other_poses(printer: dict[str, Any], method: str) -> None:
    cal = identify(ROBOT, printer["noisy"], method=method, **NOISY)  # type: ignore[arg-type]
    q = workspace_joints(ROBOT, 50, np.random.default_rng(5))
    model = cal.robot_model
    err = np.linalg.norm(model.forward_pose(q, cal.dk).tcp - model.forward_pose(q, printer["dk"]).tcp, axis=1)
    before = np.linalg.norm(model.forward_pose(q).tcp - model.forward_pose(q, printer["dk"]).tcp, axis=1)
    # The identified printer predicts unseen poses to the noise level (0.01 mm per axis, 60 poses), far
    # better than the nominal one (off by the 0.1 mm errors).
    assert err.max() < 0.03 < before.max()
    assert (
        calibration_info(cal)["n_parameters"] == 54
        and [p["unit"] for p in calibration_info(cal)["parameters"]][-1] == "1"
    )


def _reproduces(cal: Calibration, dk_true: np.ndarray, q: np.ndarray, model: str = "complete") -> float:
    truth = get_kind("linear_delta").model(ROBOT, model)
    return float(
        np.max(np.abs(cal.robot_model.forward_pose(q, cal.dk).tcp - truth.forward_pose(q, dk_true).tcp))
    )


def test_noiseless_nonlinear_identification_is_exact(printer: dict[str, Any]) -> None:
    cal = identify(ROBOT, printer["exact"], **NOISELESS)  # type: ignore[arg-type]
    # The structural (first-order) rank is 33; on noiseless data the exact model separates and fits more
    # (the rank counts the identified parameters, issue 19).
    assert calibration_info(cal)["method"] == "nonlinear" and calibration_info(cal)["first_order_rank"] == 33
    assert calibration_info(cal)["rank"] == calibration_info(cal)["nonlinear"]["n_free"] > 33
    assert calibration_info(cal)["residuals"]["after"]["position_max_mm"] < 1e-9
    assert _reproduces(cal, printer["dk"], printer["q"]) < 1e-9
    assert _reproduces(cal, printer["dk"], workspace_joints(ROBOT, 50, np.random.default_rng(6))) < 1e-9
    # The paper's single first-order step leaves its linearisation error.
    first = identify(ROBOT, printer["exact"], method="first-order", **NOISELESS)  # type: ignore[arg-type]
    assert _reproduces(first, printer["dk"], printer["q"]) > 1e-6


def test_noiseless_nonlinear_identification_from_positions_is_exact(printer: dict[str, Any]) -> None:
    """The slowest test here (about 6 s, 1400 evaluations against 18 with full poses): at the real printer
    the three turns of the effector ends about the nozzle are only nearly null, the nonlinear fit frees
    them (48 free for a structural rank of 30) and converges slowly along them."""
    m = replace(printer["exact"], rotvec=None)
    cal = identify(ROBOT, m, **NOISELESS)  # type: ignore[arg-type]
    assert (
        calibration_info(cal)["first_order_rank"] == 30
        and calibration_info(cal)["rank"] == calibration_info(cal)["nonlinear"]["n_free"]
    )
    assert _reproduces(cal, printer["dk"], printer["q"]) < 1e-9
    assert _reproduces(cal, printer["dk"], workspace_joints(ROBOT, 50, np.random.default_rng(6))) < 1e-9


@pytest.mark.parametrize("model", ["classical", "classical-tilt"])
def test_noiseless_classical_printer_is_identified_exactly(model: str) -> None:
    """A printer that is a classical model is identified exactly by that model."""
    rng = np.random.default_rng(9)
    lay = KIND.models[model].layout
    dk = random_errors(lay, 0.5, 0.05, rng)
    q = workspace_joints(ROBOT, 40, rng)
    m = simulate_measurements(ROBOT, dk, q, 0.0, 0.0, rng, model=model)
    cal = identify(ROBOT, m, model=model, **NOISELESS)  # type: ignore[arg-type]
    assert calibration_info(cal)["rank"] == lay.size
    assert _reproduces(cal, dk, q, model) < 1e-9
    assert _reproduces(cal, dk, workspace_joints(ROBOT, 50, rng), model) < 1e-9


def test_tracker_frame_with_a_registration(printer: dict[str, Any]) -> None:
    rng = np.random.default_rng(11)
    m = simulate_measurements(
        ROBOT, printer["dk"], printer["q"], 0.0, 0.0, rng, tracker_from_base=(TRACKER_R, TRACKER_T)
    )
    reg = RigidTransform(R=TRACKER_R.T, t=-TRACKER_R.T @ TRACKER_T)
    cal = identify(ROBOT, m, frame="tracker", registration=reg, **NOISELESS)  # type: ignore[arg-type]
    fe = calibration_info(cal)["frame_estimate"]
    assert fe["source"] == "registration" and fe["base_frame_determined"] is True
    assert calibration_info(cal)["first_order_rank"] == 33
    assert _reproduces(cal, printer["dk"], printer["q"]) < 1e-9
    # Without the registration the frame is estimated with the geometry: shifted, and compensation says so.
    joint = identify(ROBOT, replace(m, rotvec=None), frame="tracker", **NOISY)  # type: ignore[arg-type]
    assert calibration_info(joint)["frame_estimate"]["base_frame_determined"] is False
    assert "base-frame-shifted" in [w["code"] for w in calibration_info(joint)["warnings"]]
    with pytest.raises(PkmcalError, match="--accept-frame-shift"):
        joint.compensate(np.array([[0.0, 0.0, 50.0]]))


@pytest.fixture(scope="module")
def exact_calibration(printer: dict[str, Any]) -> Calibration:
    return identify(ROBOT, printer["exact"], **NOISELESS)  # type: ignore[arg-type]


@pytest.mark.parametrize("nozzle", [30.0, 60.0])
def test_compensation_reaches_the_targets_on_the_identified_model(
    printer: dict[str, Any], exact_calibration: Calibration, nozzle: float
) -> None:
    robot = ROBOT.with_tool((0.0, 0.0, -nozzle))  # another nozzle: no new calibration
    nominal = KIND.model(robot, "complete")
    x = nominal.forward_pose(workspace_joints(robot, 200, np.random.default_rng(12))).tcp
    identified = exact_calibration.robot_model.with_robot(robot)
    q = exact_calibration.compensate(x, robot)
    assert q.shape == (200, 3)
    assert np.max(np.linalg.norm(identified.forward_pose(q, exact_calibration.dk).tcp - x, axis=1)) < 1e-9
    # The paper's approximation is exact to first order: what it leaves is second order in the errors,
    # so halving the errors quarters it (a third-order remainder moves the ratio by about approx/before,
    # a per cent here), while the uncompensated error only halves.
    approx, before = [], []
    for scale in (1.0, 0.5):
        dk = scale * exact_calibration.dk
        qa = identified.compensate(x, dk, "approx")
        approx.append(np.linalg.norm(identified.forward_pose(qa, dk).tcp - x, axis=1).max())
        q0 = nominal.inverse_nominal(x)
        before.append(np.linalg.norm(identified.forward_pose(q0, dk).tcp - x, axis=1).max())
    assert 3.8 < approx[0] / approx[1] < 4.2 and 1.9 < before[0] / before[1] < 2.1
    assert 1e-9 < approx[0] < before[0]
    via_calibration = exact_calibration.compensate(x, robot, method="approx")
    np.testing.assert_array_equal(via_calibration, identified.compensate(x, exact_calibration.dk, "approx"))


def test_the_calibration_file_reads_back(exact_calibration: Calibration) -> None:
    back = calibration_from_dict(dict(calibration_info(exact_calibration)), source="c.json")
    assert back.model == "complete" and back.robot == exact_calibration.robot
    np.testing.assert_allclose(back.dk, exact_calibration.dk, rtol=1e-12, atol=1e-15)
    x = np.array([[0.0, 0.0, 40.0], [50.0, -30.0, 100.0]])
    np.testing.assert_allclose(back.compensate(x), exact_calibration.compensate(x), rtol=0, atol=1e-9)
    assert [p["unit"] for p in calibration_info(back)["parameters"] if p["name"] == "s1"] == ["1"]
    other = replace(ROBOT, geometry=replace(ROBOT.geometry, rod_length=310.0))
    with pytest.raises(PkmcalError, match="rod_length 300 mm in the calibration, 310 mm in the robot file"):
        back.compensate(x, other)


def test_identify_builds_the_record_the_file_is_written_from(exact_calibration: Calibration) -> None:
    """The record holds the identified errors in display units; ``calibration_info`` is its file (version
    first); a full file read back carries its record, a minimal one none."""
    cal = exact_calibration
    rec = cal.record
    assert rec is not None and rec.model == cal.model == "complete" and rec.measurement.frame == "base"
    lay = cal.layout
    assert [p.name for p in rec.parameters] == list(lay.names)
    assert [p.unit for p in rec.parameters] == list(lay.display_units)
    np.testing.assert_allclose([p.value for p in rec.parameters], lay.to_display(cal.dk), rtol=1e-12)
    assert rec.identifiability.first_order_rank == 33 and rec.identifiability.n_parameters == 54
    assert rec.identifiability.rank == len(rec.identifiability.base) == len(rec.covariance.parameters)
    assert sum(p.status == "identified" for p in rec.parameters) == len(rec.covariance.parameters)
    assert rec.validation.outcome == "not-run" and rec.provenance.command is None
    data = write_calibration(rec)
    assert calibration_info(cal) == data and next(iter(data)) == "format_version"
    full = calibration_from_dict(data, source="c.json")
    assert full.record is not None and write_calibration(full.record) == data
    minimal = calibration_from_dict({k: data[k] for k in ("model", "robot", "parameters")})
    assert minimal.record is None and calibration_info(minimal) == {}
    for back in (full, minimal, calibration_from_record(rec)):
        np.testing.assert_array_equal(back.dk, full.dk)
        assert back.frame_shift is None and back.robot == cal.robot
    with pytest.raises(PkmcalError, match="the calibration record is of the complete model, not classical"):
        Calibration("classical", ROBOT, np.zeros(12), record=rec)


def test_workspace_error_of_a_calibration_file(printer: dict[str, Any]) -> None:
    cal = identify(ROBOT, printer["noisy"], **NOISY)  # type: ignore[arg-type]
    ws = calibration_workspace_error(calibration_from_dict(dict(calibration_info(cal))), n_targets=60)
    assert ws.compensated and ws.targets.shape == (60, 3)
    q = workspace_joints(ROBOT, 60, np.random.default_rng(0))  # the same seeded joints
    nominal = KIND.model(ROBOT, "complete")
    np.testing.assert_allclose(ws.targets, nominal.forward_pose(q).tcp, rtol=0, atol=1e-12)
    true_before = np.linalg.norm(nominal.forward_pose(q, printer["dk"]).tcp - ws.targets, axis=1)
    # The calibration sees the uncompensated error as it is, to its own accuracy (noise 0.01 mm, 60 poses).
    assert np.max(np.abs(ws.before_mm - true_before)) < 0.03 < true_before.max()
    # After compensation the predicted 1-sigma error is the identification's: below the noise of one
    # measured point (0.01 mm per axis) and above a tenth of it (60 poses for 33 combinations).
    assert 1e-3 < float(np.median(ws.after_sd_mm)) < 0.0173


def test_every_option_works_for_the_linear_delta(printer: dict[str, Any]) -> None:
    m = printer["noisy"]
    pos = m.position.copy()
    pos[7] += [0.0, 0.0, 0.5]  # a blunder of 50 sigma
    bad = replace(m, position=pos)
    cal = identify(
        ROBOT,
        bad,
        outliers="drop",
        fix={"s1": 0.0},
        priors={"o2": (0.0, 0.2)},
        validation=Validation("kfold", 3),
        sigma_mm=0.01,
        sigma_deg=0.002,
    )
    assert [p["pose"] for p in calibration_info(cal)["outliers"]["poses"]] == ["8"]
    status = {p["name"]: p for p in calibration_info(cal)["parameters"]}
    assert status["s1"]["status"] == "fixed" and status["s1"]["value"] == 0.0
    assert 0.75 < calibration_info(cal)["validation"]["ratio"] < 1.3
    only = [n for n in COMPLETE.names if n.startswith(("o", "s"))]
    sub = identify(ROBOT, m, only=only, method="first-order", **NOISY)  # type: ignore[arg-type]
    assert len(calibration_info(sub)["excluded"]) == 48 and calibration_info(sub)["rank"] == 6
    robust = identify(ROBOT, bad, outliers="robust", **NOISY)  # type: ignore[arg-type]
    assert [p["pose"] for p in calibration_info(robust)["outliers"]["poses"]] == ["8"]


def test_plate_targets_on_the_effector(printer: dict[str, Any]) -> None:
    robot = replace(
        ROBOT, targets=(("A", (20.0, 0.0, 0.0)), ("B", (-10.0, 17.0, 0.0)), ("C", (-10.0, -17.0, -5.0)))
    )
    rng = np.random.default_rng(13)
    m = simulate_measurements(robot, printer["dk"], printer["q"], 0.0, 0.0, rng, targets=("A", "B", "C"))
    cal = identify(robot, m, **NOISELESS)  # type: ignore[arg-type]
    # three points give the orientation: the first-order rank of full poses
    assert calibration_info(cal)["measured"] == "targets" and calibration_info(cal)["first_order_rank"] == 33
    assert _reproduces(cal, printer["dk"], printer["q"]) < 1e-9


def test_sanity_checks_use_the_kind() -> None:
    w = checks.check_error_sizes(
        [ParameterEstimate(name="s1", value=0.02, unit="1", status="identified")], ROBOT
    )
    assert w is not None and "s1 = 0.02 1" in w.message and "/ 0.01" in w.message
    assert (
        checks.check_error_sizes(
            [ParameterEstimate(name="s1", value=0.002, unit="1", status="identified")], ROBOT
        )
        is None
    )
    limited = replace(ROBOT, joint_limits=((0.0, 400.0),) * 3)
    q = np.array([[10.0, 20.0, 30.0], [10.0, 450.0, 30.0]])
    w = checks.check_joint_limits(q, ("1", "2"), limited)
    assert w is not None and "poses 2" in w.message and "(mm, sign, order)" in w.message
    assert checks.check_metres(ROBOT) is None
    metres = replace(ROBOT, geometry=replace(ROBOT.geometry, rod_spacing=0.05))
    w = checks.check_metres(metres)
    assert w is not None and "rod_spacing = 0.05" in w.message


def test_problem_refuses_orientations_a_model_does_not_predict(printer: dict[str, Any]) -> None:
    with pytest.raises(PkmcalError, match="does not predict the plate's orientation"):
        Problem(ROBOT, printer["noisy"], "classical", True, None, False, 0.01, 1e-4)
    p = Problem(ROBOT, printer["noisy"], "simplified", False, None, False, 0.01, 1e-4)
    assert p.model == "classical" and p.layout.size == 12
    J = p.jacobian(np.zeros(12))
    assert J.shape == (180, 12) and np.all(np.isfinite(J))


def test_an_unknown_model_names_the_kinds_models(printer: dict[str, Any]) -> None:
    with pytest.raises(PkmcalError, match="model must be one of auto, complete, classical, classical-tilt"):
        identify(ROBOT, printer["noisy"], model="quadratic", **NOISY)  # type: ignore[arg-type]
