"""Identification honesty (issue 9, section 2 and the identify side of 3): warnings, verdict, statuses,
validation of the written model, the tracker's base frame, compensation refusals."""

from dataclasses import replace

import numpy as np
import pytest

from pkmcal import PkmcalError, Validation, identify
from pkmcal.identification import checks, result, stages
from pkmcal.identification import workflow as di
from pkmcal.identification.calibration import (
    Calibration,
    calibration_from_record,
    random_errors,
    simulate_measurements,
    workspace_joints,
)
from pkmcal.identification.problem import RigidTransform
from pkmcal.identification.result import (
    CalibrationWarning,
    ParameterEstimate,
    ValidationResult,
    ValidationScores,
)
from pkmcal.io.calibration_file import (
    calibration_from_dict,
    calibration_info,
    read_calibration,
    write_calibration,
)
from pkmcal.robots.rotary_delta import complete as delta
from pkmcal.robots.rotary_delta import fast as delta_fast
from pkmcal.robots.rotary_delta.classical import DeltaGeometry
from pkmcal.rotations import rotation_matrix

G = DeltaGeometry()
SIG = {"sigma_mm": 0.01, "sigma_deg": 0.002}
NO_VAL = Validation("none")


@pytest.fixture(scope="module")
def robot() -> dict:
    rng = np.random.default_rng(10)
    dk = random_errors(delta.COMPLETE_LAYOUT, 0.3, 0.03, rng)
    q = workspace_joints(G, 40, rng)
    return {"dk": dk, "q": q, "meas": simulate_measurements(G, dk, q, 0.01, 0.002, rng)}


def codes(cal: Calibration) -> list[str]:
    assert cal.record is not None and cal.record.warnings is not None
    return [w.code for w in cal.record.warnings]


# ------------------------------------------------------------------------------ outliers and validation
def test_kept_outliers_warn_and_the_validation_scores_the_written_model(robot: dict) -> None:
    pos = robot["meas"].position.copy()
    pos[5] += [1.5, 0.0, 0.0]
    pos[22] += [0.0, -1.0, 0.8]
    bad = replace(robot["meas"], position=pos)
    val = Validation("kfold", 4)
    flag = identify(G, bad, validation=val, **SIG)
    drop = identify(G, bad, outliers="drop", validation=val, **SIG)
    assert [p["pose"] for p in calibration_info(flag)["outliers"]["poses"]] == ["6", "23"] or sorted(
        p["pose"] for p in calibration_info(flag)["outliers"]["poses"]
    ) == ["23", "6"]
    assert (
        "outliers-kept" in codes(flag)
        and "--outliers drop" in calibration_info(flag)["warnings"][0]["message"]
    )
    assert (
        calibration_info(flag)["verdict"].startswith("check:")
        and "outliers-kept" in calibration_info(flag)["verdict"]
    )
    # The written model was fitted with the two bad poses: its validation says so (it said 1.05 before).
    assert calibration_info(flag)["validation"]["ratio"] > 2.0 and "validation-ratio" in codes(flag)
    assert 0.75 < calibration_info(drop)["validation"]["ratio"] < 1.3
    assert "outliers-kept" not in codes(drop)
    # The held-out points scored are the unflagged ones, the same in both modes.
    pp = calibration_info(flag)["validation"]["per_point"]
    assert "6" not in pp["pose"] and "23" not in pp["pose"] and len(pp["pose"]) == 38
    assert sorted(pp["pose"]) == sorted(calibration_info(drop)["validation"]["per_point"]["pose"])
    rms = float(np.sqrt(np.mean(np.square(pp["achieved_mm"]))))
    assert rms == pytest.approx(calibration_info(flag)["validation"]["achieved_rms_mm"], rel=1e-12)


@pytest.mark.parametrize("registration", [False, True])
def test_a_small_blunder_is_found_on_a_robot_with_large_errors(registration: bool) -> None:
    # With 1 mm errors the search linearised about the nominal robot had a limit of 27-31 sigma (in the
    # tracker frame, with a registration or not) and missed this 0.3 mm blunder (12 sigma).
    rng = np.random.default_rng(1)
    dk = random_errors(delta.COMPLETE_LAYOUT, 1.0, 0.1, rng)
    q = workspace_joints(G, 60, rng)
    R, t = rotation_matrix(np.array([0.2, -0.1, 1.0])), np.array([1500.0, -300.0, 800.0])
    meas = simulate_measurements(G, dk, q, 0.01, 0.002, rng, tracker_from_base=(R, t))
    pos = meas.position.copy()
    pos[7] += R @ np.array([0.3, 0.0, 0.0])
    reg = RigidTransform(R=R.T, t=-R.T @ t) if registration else None
    cal = identify(
        G, replace(meas, position=pos), frame="tracker", registration=reg, validation=NO_VAL, **SIG
    )
    out = calibration_info(cal)["outliers"]
    assert [p["pose"] for p in out["poses"]] == ["8"]
    assert out["limit_sigma"] < 5.5 < out["poses"][0]["residual_sigma"]


@pytest.mark.parametrize("seed", [103, 107])
def test_a_gross_blunder_in_positions_only_is_found_by_the_second_search(seed: int) -> None:
    # Positions only, tiny robot errors, a 5 mm blunder: the first-order fit about the nominal robot takes
    # parameters of 10-36 mm and its limit was 250-1000 sigma (missed with 4 of 8 seeds, these two among
    # them); the search linearised about the fit without the provisional set finds it, limit 5 sigma.
    rng = np.random.default_rng(seed)
    dk = random_errors(delta.COMPLETE_LAYOUT, 0.03, 0.003, rng)
    m = simulate_measurements(G, dk, workspace_joints(G, 60, rng), 0.01, 0.002, rng, position_only=True)
    assert m.position is not None
    pos = m.position.copy()
    pos[5] += [3.0, 0.0, 4.0]
    cal = identify(G, replace(m, position=pos), method="first-order", validation=NO_VAL, sigma_mm=0.01)
    assert [p["pose"] for p in calibration_info(cal)["outliers"]["poses"]] == ["6"]


def test_clean_data_verdict_ok_statuses_and_pose_residuals_in_mm(robot: dict) -> None:
    cal = identify(G, robot["meas"], validation=Validation("kfold", 4), **SIG)
    info = calibration_info(cal)
    assert info["warnings"] == [] and info["verdict"].startswith("ok:")
    for p in info["parameters"]:
        assert p["status"] in result.STATUSES
        assert (p["status"] == "identified") == (p["std"] is not None)
        if p["status"] == "absorbed":
            assert p["absorbed_into"]
    assert set(info["unidentifiable"]) == {p["name"] for p in info["parameters"] if p["status"] == "absorbed"}
    assert sum(info["status_counts"].values()) == 51
    # after_mm is the RMS over the pose's points of the position residual norm.
    fin = cal.identification
    assert fin is not None
    r = fin.residuals_after[: 3 * 40].reshape(40, 3)
    np.testing.assert_allclose(info["pose_residuals"]["after_mm"], np.linalg.norm(r, axis=1), rtol=1e-12)
    assert len(info["pose_residuals"]["before_mm"]) == 40
    assert max(info["pose_residuals"]["after_mm"]) < 0.06 < max(info["pose_residuals"]["before_mm"])


# ------------------------------------------------------------------------------------------- checks
def test_check_sigma0_is_a_chi_square_test() -> None:
    assert checks.check_sigma0(1.02, 300) is None
    high = checks.check_sigma0(1.5, 300)
    assert high is not None and high.code == "sigma0-high" and "p = " in high.message
    assert "300 degrees of freedom" in high.message
    # The same sigma0 on 4 degrees of freedom is chance (p ~ 0.2), not a finding.
    assert checks.check_sigma0(1.5, 4) is None
    low = checks.check_sigma0(0.5, 300)
    assert low is not None and low.code == "sigma0-low"


def scored(ratio: float, achieved_rms_mm: float, predicted_rms_mm: float = 0.02) -> ValidationResult:
    """A scored 5-fold validation with these figures (the others do not enter the check)."""
    scores = ValidationScores(
        folds=5,
        points=40,
        achieved_rms_mm=achieved_rms_mm,
        achieved_max_mm=achieved_rms_mm,
        predicted_rms_mm=predicted_rms_mm,
        floor_rms_mm=0.0,
        ratio=ratio,
        note="",
    )
    return ValidationResult.scored("kfold", 5, scores)


def test_check_validation_ratio() -> None:
    assert checks.check_validation(scored(1.0, 0.02)) is None
    assert checks.check_validation(ValidationResult.not_run()) is None
    w = checks.check_validation(scored(2.0, 0.04))
    assert w is not None and w.code == "validation-ratio" and "2 times" in w.message
    assert checks.check_validation(scored(0.5, 0.02)) is not None


def test_expected_rank_is_the_structural_rank_of_the_measured_quantities(robot: dict) -> None:
    m = robot["meas"]
    spec = stages.Spec(
        G, "complete", "first-order", 0.01, np.radians(0.002), "base", None, {}, {}, None, None
    )
    assert checks.expected_rank(spec, m) == 42
    assert checks.expected_rank(spec, replace(m, rotvec=None)) == 38
    assert checks.expected_rank(replace(spec, model="simplified"), replace(m, rotvec=None)) == 24
    # A fixed parameter leaves one fewer to identify.
    assert checks.expected_rank(replace(spec, fix={"l11": 0.0}), m) == 41
    assert checks.check_rank(42, 42, 51) is None
    w = checks.check_rank(30, 42, 51)
    assert w is not None and w.code == "rank-low" and "42" in w.message


def test_poses_bunched_in_one_corner_give_a_low_rank_warning(robot: dict) -> None:
    rng = np.random.default_rng(3)
    q = np.radians(-10.0) + rng.uniform(0.0, np.radians(0.5), (40, 3))
    meas = simulate_measurements(G, robot["dk"], q, 0.01, 0.002, rng)
    cal = identify(G, meas, method="first-order", validation=NO_VAL, **SIG)
    assert calibration_info(cal)["rank"] < 42 and "rank-low" in codes(cal)


def test_check_repeated_poses_names_them() -> None:
    q = np.radians([[0.0, 1.0, 2.0], [3.0, 4.0, 5.0], [0.0, 1.0, 2.0], [6.0, 7.0, 8.0]])
    labels = ("1", "2", "3", "4")
    w = checks.check_repeated_poses(q, labels)
    assert w is not None and w.code == "repeated-poses" and "poses 1, 3" in w.message
    assert checks.check_repeated_poses(q[:2], labels[:2]) is None


def test_check_error_sizes() -> None:
    ok = [ParameterEstimate(name="l11", value=0.3, unit="mm", status="identified")]
    assert checks.check_error_sizes(ok, G) is None
    big = [*ok, ParameterEstimate(name="a11_x", value=6.0, unit="mm", status="identified")]
    w = checks.check_error_sizes(big, G)
    assert w is not None and w.code == "errors-large" and "a11_x = 6 mm" in w.message
    ang = [*ok, ParameterEstimate(name="beta1_x", value=1.5, unit="deg", status="identified")]
    assert checks.check_error_sizes(ang, G) is not None
    # 2 % of the rod length bounds a small robot's errors.
    small = DeltaGeometry(base_radius=50, arm_length=100, rod_length=200, platform_radius=20, rod_spacing=30)
    assert checks.check_error_sizes(
        [ParameterEstimate(name="l11", value=4.5, unit="mm", status="identified")], small
    )
    # Only identified parameters are judged: the others were not estimated (issue 19: a held parameter was
    # warned about as "identified beyond 5 mm").
    for status in ("absorbed", "held", "fixed", "excluded"):
        assert (
            checks.check_error_sizes([ParameterEstimate(name="l11", value=9.0, unit="mm", status=status)], G)
            is None
        )


def test_orientations_in_radians_are_noticed(robot: dict) -> None:
    m = robot["meas"]
    assert m.rotvec is not None
    wrong = replace(m, rotvec=m.rotvec * np.pi / 180.0)  # radians written in the degree columns
    cal = identify(G, wrong, method="first-order", validation=NO_VAL, **SIG)
    assert "orientation-radians" in codes(cal)
    good = identify(G, m, method="first-order", validation=NO_VAL, **SIG)
    assert "orientation-radians" not in codes(good)


def test_check_metres() -> None:
    metres = DeltaGeometry(
        base_radius=0.2, arm_length=0.5, rod_length=1.106, platform_radius=0.048, rod_spacing=0.1
    )
    w = checks.check_metres(metres)
    assert w is not None and w.code == "robot-in-metres" and "arm_length = 0.5" in w.message
    assert checks.check_metres(G) is None


def test_check_joint_limits_names_the_poses() -> None:
    g = replace(G, joint_limits=((-1.0, 0.5),) * 3)
    q = np.array([[0.0, 0.0, 0.0], [0.0, 0.6, 0.0], [-1.1, 0.0, 0.0]])
    w = checks.check_joint_limits(q, ("a", "b", "c"), g)
    assert w is not None and w.code == "joints-outside-limits" and "poses b, c" in w.message
    assert checks.check_joint_limits(q[:1], ("a",), g) is None
    assert checks.check_joint_limits(q, ("a", "b", "c"), G) is None


def test_verdict() -> None:
    assert di.verdict([]).startswith("ok:")
    w = [CalibrationWarning("sigma0-high", ""), CalibrationWarning("outliers-kept", "")]
    assert di.verdict(w) == "check: 2 warnings (sigma0-high, outliers-kept)"


# ------------------------------------------------------------------------------ blame the right input
def test_unknown_names_blame_the_option(robot: dict) -> None:
    for kw, option in (({"fix": {"l99": 1.0}}, "--fix"), ({"only": ["l11", "zz"]}, "--only")):
        with pytest.raises(PkmcalError, match=f"^{option} ") as exc:
            identify(G, robot["meas"], validation=NO_VAL, **kw, **SIG)  # type: ignore[arg-type]
        assert "simulation" not in str(exc.value)
    with pytest.raises(PkmcalError, match=r"^--prior q9: unknown parameter 'q9'"):
        identify(G, robot["meas"], priors={"q9": (0.0, 1.0)}, validation=NO_VAL, **SIG)


def test_a_robot_that_cannot_be_assembled_blames_the_robot_file(robot: dict) -> None:
    with pytest.raises(PkmcalError, match="robot file's nominal geometry cannot be assembled") as exc:
        identify(replace(G, rod_length=100.0), robot["meas"], validation=NO_VAL, **SIG)
    assert not str(exc.value).startswith("simulation")


def test_only_and_fix_are_excluded_not_unidentifiable(robot: dict) -> None:
    only = [n for n in delta.COMPLETE_LAYOUT.names if n.startswith("l")]
    cal = identify(
        G, robot["meas"], method="first-order", only=only, fix={"l11": 0.0}, validation=NO_VAL, **SIG
    )
    st = {p["name"]: p for p in calibration_info(cal)["parameters"]}
    assert st["l11"]["status"] == "fixed" and "--fix" in st["l11"]["reason"]
    assert st["a11_x"]["status"] == "excluded" and "--only" in st["a11_x"]["reason"]
    assert calibration_info(cal)["unidentifiable"] == [] and len(calibration_info(cal)["excluded"]) == 46
    assert all(st[n]["status"] == "identified" for n in only[1:])


def smallest_coefficient(combinations: dict[str, str]) -> float:
    out = np.inf
    for text in combinations.values():
        for term in text.split(" ")[2::2]:
            if "*" in term:
                out = min(out, abs(float(term.split("*")[0])))
    return float(out)


def test_combinations_after_fix_have_no_negligible_terms(robot: dict) -> None:
    cal = identify(G, robot["meas"], method="first-order", fix={"l11": 0.5}, validation=NO_VAL, **SIG)
    assert cal.identification is not None
    # Off the nominal geometry the exact dependencies leave rounding terms (1e-8 and below) ...
    assert smallest_coefficient(cal.identification.identifiability.combinations) < 1e-7
    # ... which the calibration file drops (contribution below 1e-6 of the absorbed column).
    assert smallest_coefficient(calibration_info(cal)["combinations"]) > 1e-7
    assert "a12_z" in calibration_info(cal)["combinations"]["a11_z"]


# ------------------------------------------------------------------------------ the tracker's base frame
def test_joint_frame_calibration_refuses_base_frame_compensation(robot: dict) -> None:
    rng = np.random.default_rng(4)
    R, t = rotation_matrix(np.array([0.2, -0.1, 1.0])), np.array([1500.0, -300.0, 800.0])
    meas = simulate_measurements(G, robot["dk"], robot["q"], 0.01, 0.002, rng, tracker_from_base=(R, t))
    joint = identify(G, meas, frame="tracker", validation=NO_VAL, **SIG)
    fe = calibration_info(joint)["frame_estimate"]
    assert fe["base_frame_determined"] is False and codes(joint) == ["base-frame-shifted"]
    assert "--registration" in calibration_info(joint)["warnings"][0]["message"]
    # With the held parameters free the rotation is determined to degrees, not to the 0.002 deg of the
    # conditional std.
    assert min(fe["rotation_std_all_free_deg"]) > 0.05
    rot = [p for p in fe["parameters"] if p["name"].startswith("frame_r")]
    assert [p["std"] for p in rot] == fe["rotation_std_all_free_deg"]
    assert all(p["std_given_held"] < 0.05 * p["std"] for p in rot)
    x = delta.forward_complete(robot["q"][:5], G).tcp
    with pytest.raises(PkmcalError, match="--accept-frame-shift"):
        joint.compensate(x)
    q = joint.compensate(x, accept_frame_shift=True)
    # Accepted, the shift is real: the base-frame targets are missed by the absorbed translation.
    miss = np.linalg.norm(delta.forward_complete(q, G, robot["dk"]).tcp - x, axis=1)
    assert miss.max() > 0.1
    reg = identify(
        G, meas, frame="tracker", registration=RigidTransform(R=R.T, t=-R.T @ t), validation=NO_VAL
    )
    assert calibration_info(reg)["frame_estimate"]["base_frame_determined"] is True
    assert "base-frame-shifted" not in codes(reg)
    miss = np.linalg.norm(delta.forward_complete(reg.compensate(x), G, robot["dk"]).tcp - x, axis=1)
    assert miss.max() < 0.05


def test_every_reader_of_the_file_keeps_the_base_frame_shift(robot: dict) -> None:
    """The record of a joint frame estimate says its base frame is shifted; the calibration read back from
    the full file, from the record, and from a minimal file with the frame estimate refuse base-frame
    targets alike."""
    rng = np.random.default_rng(4)
    R, t = rotation_matrix(np.array([0.2, -0.1, 1.0])), np.array([1500.0, -300.0, 800.0])
    meas = simulate_measurements(G, robot["dk"], robot["q"], 0.01, 0.002, rng, tracker_from_base=(R, t))
    joint = identify(G, meas, frame="tracker", validation=NO_VAL, **SIG)
    rec = joint.record
    assert rec is not None and rec.frame_estimate is not None and not rec.frame_estimate.determines_base_frame
    assert joint.frame_shift == rec.frame_estimate.base_frame_reason
    assert joint.frame_shift is not None and "(no registration)" in joint.frame_shift
    data = write_calibration(rec)
    minimal = {k: data[k] for k in ("model", "robot", "parameters", "frame_estimate")}
    x = delta.forward_complete(robot["q"][:2], G).tcp
    readers = (calibration_from_dict(data), calibration_from_record(read_calibration(data)))
    for back in (*readers, calibration_from_dict(minimal)):
        assert back.frame_shift == joint.frame_shift
        with pytest.raises(PkmcalError, match="in the base frame: the base frame was estimated with the"):
            back.compensate(x)
        np.testing.assert_array_equal(
            back.compensate(x, accept_frame_shift=True), readers[0].compensate(x, accept_frame_shift=True)
        )
    assert all(back.record is not None for back in readers)
    assert calibration_from_dict(minimal).record is None


# -------------------------------------------------------------------------------------- compensation
def test_compensation_refuses_targets_above_the_base_or_outside_the_limits() -> None:
    cal = Calibration("complete", G, np.zeros(51))
    for method in ("exact", "approx"):
        with pytest.raises(PkmcalError, match="above the base"):
            cal.compensate(np.array([[0.0, 0.0, -1000.0], [0.0, 0.0, 500.0]]), method=method)  # type: ignore[arg-type]
    simple = Calibration("simplified", G, np.zeros(33))
    with pytest.raises(PkmcalError, match="above the base"):
        simple.compensate(np.array([[0.0, 0.0, 500.0]]))
    limited = replace(G, joint_limits=((np.radians(-40.0), np.radians(60.0)),) * 3)
    x = np.array([[0.0, 0.0, -1000.0], [0.0, 0.0, -1500.0]])  # q = -0.8 and -52 deg
    q = cal.compensate(x[:1], limited)
    assert np.all(np.degrees(q) > -40.0)
    for c in (cal, simple):
        with pytest.raises(PkmcalError, match=r"target 2\).*q1 = .* deg, outside the robot's joint limits"):
            c.compensate(x, limited)


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_huge_targets_are_unreachable_without_a_runtime_warning(backend: str) -> None:
    x = np.array([[1e300, 0.0, -1000.0]])
    with pytest.raises(PkmcalError, match=r"^exact compensation: .* out of reach"):
        delta_fast.compensate_exact(x, G, np.zeros(51), backend=backend)  # type: ignore[arg-type]
    with pytest.raises(PkmcalError, match=r"^approximate compensation: .* out of reach"):
        delta_fast.compensate_approximate(x, G, np.zeros(51), backend=backend)  # type: ignore[arg-type]


def test_exact_compensation_errors_say_exact() -> None:
    x = np.array([[0.0, 0.0, -600.0]])  # too close to the base: out of reach
    with pytest.raises(PkmcalError, match=r"^exact compensation: "):
        delta_fast.compensate_exact(x, G, np.zeros(51))


def test_another_robot_is_named_field_by_field() -> None:
    cal = Calibration("complete", G, np.zeros(51))
    with pytest.raises(PkmcalError) as exc:
        cal.check_robot(replace(G, rod_length=1100.0, arm_length=480.0))
    text = str(exc.value)
    assert "arm_length 500 mm in the calibration, 480 mm in the robot file" in text
    assert "rod_length 1105.93 mm in the calibration, 1100 mm" in text and "DeltaGeometry(" not in text
    cal.check_robot(replace(G, tcp=(0.0, 0.0, -300.0)))
