"""Calibrating a real robot (issue 5): targets, tracker frame, priors and subsets, outliers, validation."""

from dataclasses import replace

import numpy as np
import pytest

from pkmcal import PkmcalError, Validation, identify
from pkmcal.identification.calibration import (
    Calibration,
    random_errors,
    simulate_measurements,
    workspace_joints,
)
from pkmcal.identification.problem import fit_rigid
from pkmcal.io.calibration_file import calibration_info
from pkmcal.robots.rotary_delta import complete as delta
from pkmcal.robots.rotary_delta.classical import DeltaGeometry
from pkmcal.rotations import rotation_matrix, rotation_vector

TARGETS = (("T1", (60.0, 0.0, -20.0)), ("T2", (-30.0, 52.0, -20.0)), ("T3", (-30.0, -52.0, -60.0)))
G = DeltaGeometry(targets=TARGETS)
SIG = {"sigma_mm": 0.01, "sigma_deg": 0.002}
NO_VAL = Validation("none")


@pytest.fixture(scope="module")
def robot() -> dict:
    rng = np.random.default_rng(0)
    dk = random_errors(delta.COMPLETE_LAYOUT, 0.3, 0.03, rng)
    return {"dk": dk, "q": workspace_joints(G, 50, rng), "q_eval": workspace_joints(G, 150, rng), "rng": rng}


def tcp_error(robot: dict, cal: Calibration, h: float) -> float:
    gh = replace(G, tcp=(0.0, 0.0, -h))
    x = delta.forward_complete(robot["q_eval"], gh).tcp
    return float(
        np.max(np.linalg.norm(delta.forward_complete(cal.compensate(x, gh), gh, robot["dk"]).tcp - x, axis=1))
    )


def test_three_targets_identify_what_full_pose_does_one_does_not(robot: dict) -> None:
    rng = np.random.default_rng(1)
    full = identify(
        G, simulate_measurements(G, robot["dk"], robot["q"], 0.01, 0.002, rng), validation=NO_VAL, **SIG
    )
    three = simulate_measurements(G, robot["dk"], robot["q"], 0.01, 0.002, rng, targets=("T1", "T2", "T3"))
    one = simulate_measurements(G, robot["dk"], robot["q"], 0.01, 0.002, rng, targets=("T1",))
    c3 = identify(G, three, validation=NO_VAL, **SIG)
    c1 = identify(G, one, validation=NO_VAL, **SIG)
    assert calibration_info(c3)["measured"] == "targets" and calibration_info(c3)["n_equations"] == 50 * 9
    assert calibration_info(c3)["rank"] == calibration_info(full)["rank"] == 42
    assert calibration_info(c1)["rank"] == 38
    for h in (100.0, 400.0):
        assert tcp_error(robot, c3, h) < 0.1
        assert tcp_error(robot, full, h) < 0.1
    # One target is one point on the plate: the tilt is not determined, a tool change is not compensated.
    assert tcp_error(robot, c1, 400.0) > 1.0


def test_tracker_frame_by_registration_and_jointly(robot: dict) -> None:
    rng = np.random.default_rng(2)
    R, t = rotation_matrix(np.array([0.2, -0.1, 1.0])), np.array([1500.0, -300.0, 800.0])
    meas = simulate_measurements(G, robot["dk"], robot["q"], 0.01, 0.002, rng, tracker_from_base=(R, t))
    base_pts = rng.uniform(-300, 300, (8, 3))
    T, res = fit_rigid(base_pts, base_pts @ R.T + t + rng.normal(size=(8, 3)) * 0.005)
    assert res.max() < 0.03
    np.testing.assert_allclose(T.R, R.T, atol=1e-4)
    reg = identify(G, meas, frame="tracker", registration=T, validation=NO_VAL, **SIG)
    assert (
        calibration_info(reg)["rank"] == 42
        and calibration_info(reg)["frame_estimate"]["source"] == "registration"
    )
    assert tcp_error(robot, reg, 100.0) < 0.1 and tcp_error(robot, reg, 400.0) < 0.15
    joint = identify(G, meas, frame="tracker", validation=NO_VAL, **SIG)
    fe = calibration_info(joint)["frame_estimate"]
    # At the nominal robot a tracker shift or rotation is an exact combination of the robot's errors: on
    # the measured points the rotation separates only by about 1e-3 (through the robot's own errors).
    assert fe["separable"] == []
    assert fe["not_separable"] == ["frame_rx", "frame_ry", "frame_rz", "frame_x", "frame_y", "frame_z"]
    assert "registration" in fe["warning"] and fe["base_frame_determined"] is False
    # The rotation comes out near the truth but biased beyond its reported std (we measured 10-20 std,
    # 0.02-0.07 deg): the inseparable translation is absorbed by the plate points only to first order.
    # That is why the docs recommend a registration; this checks only that the estimate is sane.
    est = rotation_matrix(np.radians(fe["base_from_tracker_rotation_deg"]))
    err = np.degrees(rotation_vector(est @ R))  # est should be R^T
    assert np.all(np.abs(err) < 0.2)


def test_fix_prior_and_subset(robot: dict) -> None:
    rng = np.random.default_rng(3)
    meas = simulate_measurements(G, robot["dk"], robot["q"], 0.01, 0.002, rng)
    fixed = identify(G, meas, fix={"l11": 0.25}, validation=NO_VAL, **SIG)
    p = {q["name"]: q for q in calibration_info(fixed)["parameters"]}
    assert p["l11"]["value"] == 0.25 and p["l11"].get("fixed") and p["l11"]["std"] is None
    assert calibration_info(fixed)["fixed"] == {"l11": 0.25}
    free = identify(G, meas, validation=NO_VAL, **SIG)
    tight = identify(G, meas, priors={"l12": (0.0, 0.001)}, validation=NO_VAL, **SIG)
    pf = {q["name"]: q for q in calibration_info(free)["parameters"]}
    pt = {q["name"]: q for q in calibration_info(tight)["parameters"]}
    # A tight prior at 0 pulls the estimate to it and shrinks its standard deviation.
    assert abs(pt["l12"]["value"]) < 0.2 * abs(pf["l12"]["value"])
    assert pt["l12"]["std"] < 0.1 * pf["l12"]["std"]
    subset = identify(G, meas, only=["l11", "l12", "l21"], method="first-order", validation=NO_VAL, **SIG)
    est = [q["name"] for q in calibration_info(subset)["parameters"] if q["estimated"]]
    assert est == ["l11", "l12", "l21"] and calibration_info(subset)["rank"] == 3
    with pytest.raises(PkmcalError, match="unknown parameter 'l99'"):
        identify(G, meas, fix={"l99": 1.0}, validation=NO_VAL, **SIG)
    with pytest.raises(PkmcalError, match="both fixed and given a prior"):
        identify(G, meas, fix={"l11": 0.0}, priors={"l11": (0.0, 0.1)}, validation=NO_VAL, **SIG)


@pytest.fixture(scope="module")
def gross(robot: dict) -> dict:
    rng = np.random.default_rng(4)
    meas = simulate_measurements(G, robot["dk"], robot["q"], 0.01, 0.002, rng)
    bad = [4, 17, 33]
    pos = meas.position.copy()
    pos[bad] += rng.normal(size=(3, 3)) / np.linalg.norm(rng.normal(size=(3, 3)), axis=1)[
        :, None
    ] * 0 + 1.0 / np.sqrt(3)
    return {
        "clean": meas,
        "bad": replace(meas, position=pos),
        "labels": {str(k + 1) for k in bad},
        "idx": bad,
    }


@pytest.fixture(scope="module")
def reference_error(robot: dict, gross: dict) -> dict[float, float]:
    """The TCP error at each tool of the clean data without the poses the blunders are in (the same for
    every mode below, computed once)."""
    keep = np.array([k for k in range(50) if k not in gross["idx"]])
    reference = identify(G, gross["clean"].subset(keep), validation=NO_VAL, **SIG)
    return {h: tcp_error(robot, reference, h) for h in (100.0, 400.0)}


@pytest.mark.parametrize("mode", ["flag", "drop", "robust"])
def test_gross_errors_are_found_and_handled(
    robot: dict, gross: dict, reference_error: dict[float, float], mode: str
) -> None:
    cal = identify(G, gross["bad"], outliers=mode, validation=NO_VAL, **SIG)
    listed = {o["pose"] for o in calibration_info(cal)["outliers"]["poses"]}
    assert listed == gross["labels"]
    assert all(o["residual_sigma"] > 10 for o in calibration_info(cal)["outliers"]["poses"])
    for h in (100.0, 400.0):
        err, ref = tcp_error(robot, cal, h), reference_error[h]
        if mode == "flag":
            assert err > 5 * ref  # kept in the fit, the gross errors spoil it
        else:
            assert err < 1.5 * ref + 0.005


def test_clean_data_have_no_outliers_and_validate(robot: dict, gross: dict) -> None:
    cal = identify(G, gross["clean"], validation=Validation("kfold", 5), **SIG)
    assert calibration_info(cal)["outliers"]["poses"] == []
    v = calibration_info(cal)["validation"]
    assert v["folds"] == 5 and v["points"] == 50
    assert 0.75 < v["ratio"] < 1.3
    assert v["floor_rms_mm"] < v["predicted_rms_mm"] < 2 * v["achieved_rms_mm"]
    hold = identify(G, gross["clean"], validation=Validation.parse("holdout:0.2"), **SIG)
    assert calibration_info(hold)["validation"]["points"] == 10


def test_unknown_target_and_bad_validation_are_errors(robot: dict) -> None:
    rng = np.random.default_rng(5)
    meas = simulate_measurements(G, robot["dk"], robot["q"], 0.01, 0.002, rng, targets=("T1", "T2"))
    with pytest.raises(
        PkmcalError, match=r"target 'T2' .* not defined in the robot file's \[targets\] \(T1\)"
    ):
        identify(replace(G, targets=TARGETS[:1]), meas, **SIG)
    for bad in ("kfold:1", "holdout:2", "cv"):
        with pytest.raises(PkmcalError, match="validation must be"):
            Validation.parse(bad)
