"""identify --plan (issue 12, section 2): the plan's prediction beside what the calibration achieved, and
the warnings when the data are not the plan's."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import pkmcal
from pkmcal.cli import STRICT_EXIT, app
from pkmcal.errors import PkmcalError
from pkmcal.io.calibration_file import calibration_from_dict, read_calibration, write_calibration
from pkmcal.io.plan_file import plan_from_dict, plan_to_dict, read_plan
from pkmcal.planning.compare import JOINT_TOLERANCE, WORSE_BY, compare_with_plan

ROOT = Path(__file__).resolve().parents[1]
IRB = ROOT / "examples" / "irb360.toml"


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    """A plan of 12 poses, measurements simulated at it, and the calibration identified with --plan."""
    tmp = tmp_path_factory.mktemp("pi")
    runner = CliRunner()
    plan, meas, cal = tmp / "plan.csv", tmp / "meas.csv", tmp / "cal.json"
    for args in (
        ["plan", "--robot", str(IRB), "--poses", "12", "--out", str(plan), "--candidates", "300",
         "--region-poses", "100"],
        ["simulate", "--robot", str(IRB), "--joints", str(plan), "--out", str(meas), "--seed", "3"],
        ["identify", "--robot", str(IRB), "--measurements", str(meas), "--out", str(cal), "--plan",
         str(tmp / "plan.json"), "--validate", "none"],
    ):  # fmt: skip
        res = runner.invoke(app, args)
        assert res.exit_code == 0, (args[0], res.output)
    return {"dir": tmp, "output": res.output}


def test_identify_records_the_plan_beside_its_own_prediction(planned):
    tmp = planned["dir"]
    data = json.loads((tmp / "cal.json").read_text())
    summary = json.loads((tmp / "plan.json").read_text())
    p = data["plan"]
    assert p["file"] == str(tmp / "plan.json") and p["poses"] == 12 and p["measure"] == "full"
    assert p["predicted_tool_rms_mm"] == summary["predicted"]["per_tool"][0]["rms_mm"]
    assert p["predicted_tcp_rms_mm"] == summary["predicted"]["tcp_rms_mm"]
    assert p["poses_match"] is True and p["joint_mismatch"] < 1e-9 and p["joint_unit"] == "deg"
    # The calibration measured at the plan predicts what the plan predicted (same quantity, same poses;
    # the region and geometry differ slightly: 400 workspace targets at the identified robot).
    assert p["achieved_tcp_rms_mm"] / p["predicted_tool_rms_mm"] == pytest.approx(1.0, abs=0.1)
    assert not [w for w in data["warnings"] if w["code"].startswith("plan-")]
    out = planned["output"]
    assert "against the plan" in out and "measured poses are the plan's" in out
    assert f"{p['achieved_tcp_rms_mm']:.4g}" in out and f"{p['predicted_tool_rms_mm']:.4g}" in out


def test_printed_summary_labels_each_figure(planned):
    """The plan's prediction, the calibration's and the validation's held-out RMS, each said for what it
    is (the validation row from a scored validation)."""
    from dataclasses import replace

    from pkmcal.cli import console
    from pkmcal.cli.plan import print_plan_comparison
    from pkmcal.identification.result import ValidationResult, ValidationScores

    rec = read_calibration(json.loads((planned["dir"] / "cal.json").read_text()))
    scores = ValidationScores(
        folds=3, points=12, achieved_rms_mm=0.0321, achieved_max_mm=0.0654, predicted_rms_mm=0.03,
        floor_rms_mm=0.01, ratio=1.07, note="",
    )  # fmt: skip
    rec = replace(rec, validation=ValidationResult.scored("kfold", 3, scores))
    with console.capture() as cap:
        print_plan_comparison(rec)
    text = cap.get()
    assert rec.plan is not None and rec.plan.achieved_tcp_rms_mm is not None
    for label, v in (
        ("predicted by the plan", rec.plan.predicted_tool_rms_mm),
        ("predicted from its", rec.plan.achieved_tcp_rms_mm),
        ("not the same", 0.0321),
    ):
        assert label in text and f"{v:.4g}" in text, label


def test_the_report_section_on_the_plan(planned):
    from pkmcal.report import _plan_section

    rec = read_calibration(json.loads((planned["dir"] / "cal.json").read_text()))
    section = _plan_section(rec)
    p = rec.plan
    assert p is not None and p.achieved_tcp_rms_mm is not None
    for v in (p.predicted_tool_rms_mm, p.predicted_tcp_rms_mm, p.achieved_tcp_rms_mm):
        assert f"{v:.4g}" in section
    assert "the poses actually measured" in section and "measured poses are the plan" in section


@pytest.mark.benchmark
def test_the_report_shows_the_plan(planned, tmp_path):
    html = tmp_path / "r.html"
    res = CliRunner().invoke(app, ["report", str(planned["dir"] / "cal.json"), "--out", str(html)])
    assert res.exit_code == 0, res.output
    text = html.read_text()
    p = json.loads((planned["dir"] / "cal.json").read_text())["plan"]
    i = text.index("Against the measurement plan")
    section = text[i : text.index("<h2>", i + 10)]
    for v in (p["predicted_tool_rms_mm"], p["achieved_tcp_rms_mm"]):
        assert f"{v:.4g}" in section


def test_plan_key_round_trips_and_old_files_read(planned):
    data = json.loads((planned["dir"] / "cal.json").read_text())
    assert data["format_version"] == 1
    rec = read_calibration(data)
    assert rec.plan is not None and not rec.unknown_keys
    assert write_calibration(rec)["plan"] == data["plan"]
    old = {k: v for k, v in data.items() if k != "plan"}
    assert read_calibration(old).plan is None
    bad = copy.deepcopy(data)
    bad["plan"]["poses"] = "twelve"
    with pytest.raises(PkmcalError, match=r"plan\.poses"):
        read_calibration(bad)


@pytest.fixture(scope="module")
def calibration(planned):
    tmp = planned["dir"]
    cal = calibration_from_dict(json.loads((tmp / "cal.json").read_text()))
    meas = pkmcal.read_measurements(tmp / "meas.csv")
    return cal, meas, json.loads((tmp / "plan.json").read_text())


def _codes(warnings):
    return [w.code for w in warnings]


def _compare(cal, meas, data, source):
    """compare_with_plan on a plan summary given as its parsed JSON (read by the file's reader)."""
    return compare_with_plan(cal, meas, plan_from_dict(data, source), source)


def test_warnings_when_the_data_are_not_the_plans(calibration):
    cal, meas, plan = calibration
    comp, warns = _compare(cal, meas, plan, "plan.json")
    assert not warns and comp.poses_match and comp.ratio == pytest.approx(1.0, abs=0.1)
    # One planned pose moved by twice the tolerance: not the plan's poses.
    moved = copy.deepcopy(plan)
    moved["joints"][3][1] += 2 * JOINT_TOLERANCE
    comp, warns = _compare(cal, meas, moved, "plan.json")
    assert _codes(warns) == ["plan-poses-differ"] and comp.poses_match is False
    assert comp.joint_mismatch == pytest.approx(2 * JOINT_TOLERANCE, rel=1e-6)
    assert "measured pose 4 is not a planned one" in warns[0].message
    # Within the tolerance, and in another order: the same poses.
    near = copy.deepcopy(plan)
    near["joints"] = [[v + 0.4 * JOINT_TOLERANCE / np.sqrt(3) for v in row] for row in plan["joints"][::-1]]
    assert _compare(cal, meas, near, "plan.json")[1] == []
    # One more planned pose than measured.
    more = copy.deepcopy(plan)
    more["poses"] += 1
    more["joints"].append([-10.0, -10.0, -10.0])
    comp, warns = _compare(cal, meas, more, "plan.json")
    assert (
        _codes(warns) == ["plan-poses-differ"]
        and "12 poses measured, the plan plan.json has 13" in warns[0].message
    )
    # A plan file without joints: the count only.
    nojoints = {k: v for k, v in plan.items() if k not in ("joints", "included_joints")}
    comp, warns = _compare(cal, meas, nojoints, "plan.json")
    assert warns == [] and comp.poses_match is None
    # Another kind of measurement.
    positions = copy.deepcopy(plan)
    positions["measure"] = "positions"
    assert _codes(_compare(cal, meas, positions, "plan.json")[1]) == ["plan-measure-differs"]


def test_warning_when_the_accuracy_is_worse_than_planned(calibration):
    cal, meas, plan = calibration
    achieved = _compare(cal, meas, plan, "p")[0].achieved_tcp_rms_mm
    for factor, warned in ((0.95 * WORSE_BY, False), (1.05 * WORSE_BY, True)):
        better = copy.deepcopy(plan)
        better["predicted"]["per_tool"][0]["rms_mm"] = achieved / factor
        comp, warns = _compare(cal, meas, better, "p")
        assert comp.ratio == pytest.approx(factor)
        assert (_codes(warns) == ["plan-accuracy-worse"]) is warned, factor


def test_bad_plan_files(calibration, planned, tmp_path):
    cal, meas, plan = calibration
    broken = copy.deepcopy(plan)
    del broken["predicted"]["tcp_rms_mm"]
    with pytest.raises(PkmcalError, match=r"p\.json: missing key predicted\.tcp_rms_mm"):
        _compare(cal, meas, broken, "p.json")
    wrong = copy.deepcopy(plan)
    wrong["joints"] = [[1.0, 2.0]] * 12
    with pytest.raises(PkmcalError, match="rows of 3 numbers"):
        _compare(cal, meas, wrong, "p.json")
    text = tmp_path / "p.json"
    text.write_text("{not json")
    res = CliRunner().invoke(
        app,
        ["identify", "--robot", str(IRB), "--measurements", str(planned["dir"] / "meas.csv"), "--out",
         str(tmp_path / "c.json"), "--plan", str(text), "--validate", "none"],
    )  # fmt: skip
    assert res.exit_code != 0 and "not a readable JSON plan summary" in str(res.exception)
    assert not (tmp_path / "c.json").exists()
    res = CliRunner().invoke(
        app,
        ["identify", "--robot", str(IRB), "--measurements", str(planned["dir"] / "meas.csv"), "--out",
         str(tmp_path / "c.json"), "--plan", str(planned["dir"] / "cal.json"), "--validate", "none"],
    )  # fmt: skip
    assert res.exit_code != 0 and "not a plan summary" in str(res.exception)
    assert not (tmp_path / "c.json").exists()


def test_strict_counts_the_plan_warnings(calibration, planned, tmp_path):
    _, _, plan = calibration
    more = copy.deepcopy(plan)
    more["poses"] += 2
    path = tmp_path / "p.json"
    path.write_text(json.dumps(more))
    out = tmp_path / "c.json"
    res = CliRunner().invoke(
        app,
        ["identify", "--robot", str(IRB), "--measurements", str(planned["dir"] / "meas.csv"), "--out",
         str(out), "--plan", str(path), "--validate", "none", "--strict"],
    )  # fmt: skip
    assert res.exit_code == STRICT_EXIT, res.output
    assert "plan-poses-differ" in res.output and not out.exists()


def test_plan_summary_reads_and_writes_back(calibration, planned):
    # The one reader and writer of plan.json: what plan writes reads back to the same JSON.
    _, _, plan = calibration
    summary = read_plan(planned["dir"] / "plan.json")
    assert plan_to_dict(summary) == plan
    assert json.dumps(plan_to_dict(summary)) == json.dumps(plan)
    assert summary.all_poses == plan["poses"] + plan["included"]
    assert summary.joints is not None and summary.joints.shape == (plan["poses"], 3)
    assert summary.predicted.per_tool[0].rms_mm == plan["predicted"]["per_tool"][0]["rms_mm"]
    # A summary of an earlier version, with the required keys only, reads with the rest absent.
    keep = ("measure", "poses", "sigma", "predicted")
    old = plan_from_dict({k: v for k, v in plan.items() if k in keep}, "old.json")
    assert old.joints is None and old.included == 0 and old.how_many == () and old.kind is None


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d.update(poses="twelve"), r"^p\.json: poses must be a finite number, got 'twelve'$"),
        (lambda d: d.update(poses=2.5), r"^p\.json: poses must be a whole number >= 0, got 2\.5$"),
        (lambda d: d["sigma"].pop("deg"), r"^p\.json: missing key sigma\.deg \(is it the summary"),
        (lambda d: d["predicted"].update(per_tool=[]), r"predicted\.per_tool must be a non-empty list"),
        (
            lambda d: d["predicted"]["per_tool"][0].pop("max_mm"),
            r"missing key predicted\.per_tool\.0\.max_mm",
        ),
        (lambda d: d.update(joints=[[1.0, 2.0, 3.0], [1.0]]), r"^p\.json: joints must be rows of numbers"),
        (lambda d: d.update(joints=[[1.0, float("nan"), 3.0]]), r"^p\.json: joints must be finite numbers$"),
        (lambda d: d.update(base="x"), r"^p\.json: base must be a list of texts, got 'x'$"),
        (lambda d: d.update(how_many=[{"poses": -1}]), r"how_many\.0\.poses must be a whole number >= 0"),
        (lambda d: d.update(measure=None), r"^p\.json: missing key measure"),
    ],
)
def test_bad_plan_summaries_name_the_key(calibration, edit, message):
    _, _, plan = calibration
    bad = copy.deepcopy(plan)
    edit(bad)
    with pytest.raises(PkmcalError, match=message):
        plan_from_dict(bad, "p.json")
