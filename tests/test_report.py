"""HTML report of a calibration: one self-contained document with the sections, values and figures."""

import base64
import re
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from figure_digest import digest_figures, figure_count
from pkmcal import PkmcalError, identify
from pkmcal.compensation import tcp_standard_deviation
from pkmcal.identification.calibration import (
    random_errors,
    simulate_measurements,
    workspace_joints,
)
from pkmcal.io.calibration_file import calibration_from_dict, calibration_info
from pkmcal.report import correlation_matrix, render_report, write_report
from pkmcal.robots.rotary_delta import RotaryDeltaComplete
from pkmcal.robots.rotary_delta import complete as delta
from pkmcal.robots.rotary_delta.classical import DeltaGeometry
from pkmcal.studies.rotary_delta import calibration_workspace_error

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
SECTIONS = (
    "Summary",
    "Robot: nominal geometry",
    "Residuals",
    "Flagged poses",
    "Validation",
    "TCP error over the workspace",
    "Parameters",
    "Identifiability",
    "Correlation of the estimates",
)


#: Keys a calibration file written before the sanity checks and the per-pose / per-point figures lacks.
NEW_KEYS = ("verdict", "warnings", "created")


@pytest.fixture(scope="module")
def truth() -> Any:
    rng = np.random.default_rng(0)
    return rng, random_errors(delta.COMPLETE_LAYOUT, 0.3, 0.03, rng)


@pytest.fixture(scope="module")
def measurements(truth: Any) -> Any:
    g = DeltaGeometry()
    rng, dk = truth
    return g, simulate_measurements(g, dk, workspace_joints(g, 40, rng), 0.01, 0.002, rng)


def old_format(cal: dict[str, Any]) -> dict[str, Any]:
    """``cal`` as an older pkmcal wrote it: no verdict, warnings, mm residuals, per-point validation."""
    old = {k: v for k, v in cal.items() if k not in NEW_KEYS}
    old["pose_residuals"] = {
        k: v for k, v in cal["pose_residuals"].items() if k in ("labels", "before_sigma", "after_sigma")
    }
    old["validation"] = {k: v for k, v in cal["validation"].items() if k != "per_point"}
    old["robot"] = {k: v for k, v in cal["robot"].items() if k in ("kind", "geometry", "targets")}
    return old


@pytest.fixture(scope="module")
def calibration(measurements: Any) -> dict[str, Any]:
    """Nonlinear fit of positions and orientations, with poses 5 and 18 (indices 4, 17) made outliers."""
    g, m = measurements
    pos = m.position.copy()
    pos[[4, 17]] += 0.6
    cal = identify(g, replace(m, position=pos), sigma_mm=0.01, sigma_deg=0.002)
    return dict(calibration_info(cal)) | {
        "pkmcal_version": "0.1.0",
        "command": ["pkmcal", "identify", "--robot", "r<>.toml"],
    }


@pytest.fixture(scope="module")
def report(calibration: dict[str, Any]) -> str:
    return render_report(calibration)


def images(text: str) -> list[bytes]:
    return [
        base64.b64decode(d, validate=True) for d in re.findall(r'src="data:image/png;base64,([^"]*)"', text)
    ]


def text_of(data: Any) -> str:
    """The report of ``data`` with its figures digested, not drawn (tests/figure_digest.py): for tests of
    what the report says; the figures themselves are drawn in the tests that use :func:`render_report`."""
    with digest_figures():
        return render_report(data)


def section(text: str, name: str) -> str:
    """The HTML of section ``name``: from its heading to the next one."""
    start = text.index(f"<h2>{name}</h2>")
    end = text.find("<h2>", start + 1)
    return text[start : end if end > 0 else None]


def row_of(text: str, name: str) -> str:
    """The table row whose first cell is ``name``."""
    match = re.search(rf"<tr[^>]*><t[dh][^>]*>{re.escape(name)}</t[dh]>.*?</tr>", text)
    assert match is not None, f"no row {name!r}"
    return match.group(0)


def test_report_is_one_document_with_sections(report: str) -> None:
    assert report.startswith("<!DOCTYPE html>")
    assert report.count("<html") == 1
    assert report.rstrip().endswith("</html>")
    assert [s for s in SECTIONS if f"<h2>{s}</h2>" not in report] == []
    assert "<h2>Frame estimate</h2>" not in report  # only when the file has one


def test_report_shows_values_of_the_file(calibration: dict[str, Any], report: str) -> None:
    assert f"{calibration['rank']} of {calibration['n_parameters']}" in row_of(report, "rank")
    p = next(p for p in calibration["parameters"] if p["name"] == "bp11_z")
    row = row_of(report, "bp11_z")
    assert f">{p['value']:.4g}<" in row
    assert f">{p['std']:.4g}<" in row
    flagged = [p["pose"] for p in calibration["outliers"]["poses"]]
    assert sorted(flagged) == ["18", "5"]
    for label in flagged:
        assert f"{calibration['outliers']['poses'][flagged.index(label)]['residual_sigma']:.4g}" in row_of(
            section(report, "Flagged poses"), label
        )
    assert f">{calibration['validation']['ratio']:.4g}<" in row_of(report, "ratio achieved / predicted")
    assert "r&lt;&gt;.toml" in row_of(report, "command")
    assert "r<>.toml" not in report
    assert "orientation RMS (deg)" in report
    assert "<h3>Nonlinear fit</h3>" in report


def test_report_embeds_png_figures_and_nothing_external(report: str) -> None:
    pngs = images(report)
    assert len(pngs) >= 3
    assert all(b.startswith(PNG_SIGNATURE) and len(b) > 1000 for b in pngs)
    lowered = report.lower()
    for external in ('src="http', "<link", "<script src", "url(", "@import"):
        assert external not in lowered


def test_write_report_is_atomic(
    tmp_path: Path, calibration: dict[str, Any], decorated_calibration: dict[str, Any], decorated: str
) -> None:
    out = tmp_path / "report.html"
    with digest_figures():
        write_report(decorated_calibration, out)
    assert out.read_text(encoding="utf-8") == decorated
    assert [p.name for p in tmp_path.iterdir()] == ["report.html"]
    with pytest.raises(PkmcalError, match="rank"):
        write_report({k: v for k, v in calibration.items() if k != "rank"}, tmp_path / "bad.html")
    assert [p.name for p in tmp_path.iterdir()] == ["report.html"]


def test_missing_keys_are_named(calibration: dict[str, Any]) -> None:
    with pytest.raises(PkmcalError, match=r"missing: parameters$"):
        render_report({k: v for k, v in calibration.items() if k != "parameters"})
    with pytest.raises(PkmcalError, match="missing: rank, parameters"):
        render_report({k: v for k, v in calibration.items() if k not in ("parameters", "rank")})
    with pytest.raises(PkmcalError, match="must be a dict"):
        render_report([])  # type: ignore[arg-type]


def test_first_order_position_only_renders(measurements: Any) -> None:
    g, m = measurements
    cal = identify(g, replace(m, rotvec=None), method="first-order", sigma_mm=0.01, sigma_deg=0.002)
    text = render_report(old_format(dict(calibration_info(cal))))
    assert "first-order" in row_of(text, "method")
    assert ">yes<" in row_of(text, "position only")
    assert "position RMS (mm)" in text
    assert "orientation" not in row_of(text, "position max (mm)")
    assert "orientation RMS" not in text
    assert "Nonlinear fit" not in text
    assert "none flagged" in text
    assert f"{calibration_info(cal)['rank']} of {calibration_info(cal)['n_parameters']}" in row_of(
        text, "rank"
    )
    # pose residuals (sigma), their histogram, validation summary bars, TCP over the workspace, correlation
    assert len(images(text)) == 5
    assert "first-order identification: its linearisation error adds" in text


def test_validation_not_run_or_skipped(calibration: dict[str, Any]) -> None:
    assert "<p>not run</p>" in text_of(calibration | {"validation": {"kind": "none"}})
    skipped = {"kind": "kfold", "value": 5, "skipped": "a training fold <could not> be identified"}
    text = text_of(calibration | {"validation": skipped})
    assert "skipped: a training fold &lt;could not&gt; be identified" in text
    assert "achieved RMS" not in text


def test_frame_estimate_warning_is_prominent_and_escaped(calibration: dict[str, Any]) -> None:
    frame = {
        "source": "joint",
        "separable": ["frame_rx"],
        "not_separable": ["frame_tz"],
        "warning": "frame_tz <cannot> be separated",
        "base_from_tracker_rotation_deg": [0.1, 0.2, 0.3],
        "base_from_tracker_translation_mm": [1.0, 2.0, 3.5],
        "parameters": [{"name": "frame_tz", "value": 3.5, "std": None, "unit": "mm", "identifiable": False}],
    }
    text = text_of(calibration | {"frame_estimate": frame})
    top = text[: text.index("<h2>Summary</h2>")]
    assert top.count('<div class="warning">⚠ frame estimate: frame_tz &lt;cannot&gt;') == 1
    assert section(text, "Frame estimate").count('<div class="warning">') == 1
    assert '<div class="warning">⚠ The base frame is not fully determined' in section(
        text, "TCP error over the workspace"
    )
    assert "frame_tz &lt;cannot&gt; be separated" in text
    assert "<h2>Frame estimate</h2>" in text
    assert "1, 2, 3.5" in row_of(text, "base from tracker translation (mm)")
    assert ">3.5<" in row_of(text, "frame_tz")


def test_dropped_poses_keep_their_labels(calibration: dict[str, Any]) -> None:
    """Poses dropped from the fit are in the labels but have no statistics: the others keep their labels."""
    pr = calibration["pose_residuals"]
    keep = [k for k, s in enumerate(pr["labels"]) if s not in ("5", "18")]
    dropped = pr | {
        key: [pr[key][k] for k in keep] for key in ("before_sigma", "after_sigma", "before_mm", "after_mm")
    }
    text = text_of(calibration | {"pose_residuals": dropped})
    assert figure_count(text) == 6
    assert row_of(section(text, "Residuals"), "6").startswith("<tr><td>6</td>")  # labels kept
    assert "<td>5</td>" not in section(text, "Residuals")
    broken = pr | {"after_sigma": pr["after_sigma"][:-3]}
    with pytest.raises(PkmcalError, match="pose_residuals"):
        render_report(calibration | {"pose_residuals": broken})


def test_correlation_matrix_handles_zero_variance() -> None:
    corr = correlation_matrix([[4.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(corr[:2, :2], [[1.0, 0.5], [0.5, 1.0]])
    assert np.isnan(corr[2]).all()
    assert np.isnan(corr[:, 2]).all()


WARNINGS = [
    {"code": "sigma0-high", "message": "sigma0 = 12 <b>: check the stated noise"},
    {"code": "outliers-kept", "message": "poses 5, 18 are kept: run again with --outliers drop"},
]
VERDICT = "check: 2 warnings (sigma0-high, outliers-kept)"


@pytest.fixture(scope="module")
def decorated_calibration(calibration: dict[str, Any]) -> dict[str, Any]:
    """The calibration with given warnings, a creation time, a robot name and serial."""
    robot = calibration["robot"] | {"name": "picker <3>", "serial": "D-0042"}
    extra = {"verdict": VERDICT, "warnings": WARNINGS, "created": "2026-12-01T09:30:00+00:00", "robot": robot}
    return calibration | extra


@pytest.fixture(scope="module")
def decorated(decorated_calibration: dict[str, Any]) -> str:
    return text_of(decorated_calibration)


@pytest.fixture(scope="module")
def old_report(calibration: dict[str, Any]) -> str:
    return text_of(old_format(calibration))


def test_verdict_and_warnings_are_at_the_top_and_escaped(decorated: str) -> None:
    top = decorated[: decorated.index("<h2>Summary</h2>")]
    assert f'<div class="verdict check">⚠ verdict: {VERDICT}</div>' in top
    assert "<code>sigma0-high</code> sigma0 = 12 &lt;b&gt;: check the stated noise" in top
    assert '<span class="opt">--outliers</span> drop' in top
    assert "<b>:" not in decorated


def test_the_identify_warnings_reach_the_report(calibration: dict[str, Any], report: str) -> None:
    """Two poses 0.6 mm off, kept by the default --outliers flag: identify warns; so does the report."""
    codes = [w["code"] for w in calibration["warnings"]]
    assert "outliers-kept" in codes
    top = report[: report.index("<h2>Summary</h2>")]
    assert all(f"<code>{c}</code>" in top for c in codes)
    assert '<div class="verdict check">' in top


def test_old_file_renders_without_the_new_keys(old_report: str) -> None:
    text = old_report
    assert [s for s in SECTIONS if f"<h2>{s}</h2>" not in text] == []
    assert '<div class="verdict unknown">no verdict in this file' in text
    assert "the calibration file records no creation time" in row_of(text, "report written")
    assert "no per-pose residuals in millimetres" in text
    assert "This file has no per-point validation values" in text
    assert figure_count(text) == 5  # sigma bars, histogram, validation bars, TCP, correlation (no mm bars)
    assert "Cannot compute the TCP error" not in text


def test_date_name_serial_and_nominal_geometry(decorated: str) -> None:
    text = decorated
    assert "2026-12-01T09:30:00+00:00" in row_of(text, "calibration created")
    assert "picker &lt;3&gt;" in row_of(text, "robot name")
    assert "D-0042" in row_of(text, "robot serial")
    assert ">1105.93<" in row_of(text, "rod_length (mm)")  # every digit of the nominal value
    assert "0.0, 0.0, -100.0" in row_of(text, "tcp (mm, plate frame)")
    assert "Cannot compute the TCP error" not in text  # the robot file's name and serial are read back


def test_per_pose_residuals_in_mm(calibration: dict[str, Any], report: str) -> None:
    pr = calibration["pose_residuals"]
    assert len(pr["after_mm"]) == len(pr["labels"]) == len(pr["after_sigma"])
    for k in (0, 4, 17):
        row = row_of(report, pr["labels"][k])
        assert f">{pr['after_mm'][k]:.4g}<" in row and f">{pr['after_sigma'][k]:.4g}<" in row
    assert 'class="flagged"><td>5</td>' in report
    # The shifted poses are 0.6 * sqrt(3) = 1.04 mm off before the fit; a residual in mm says so.
    assert pr["before_mm"][4] > 0.7
    assert len(images(report)) == 6  # mm bars, sigma bars, histogram, validation, TCP, correlation
    broken = pr | {"after_mm": pr["after_mm"][:-1]}
    with pytest.raises(PkmcalError, match="after_mm"):
        render_report(calibration | {"pose_residuals": broken})


def test_validation_figure_from_per_point_or_summary(
    calibration: dict[str, Any], report: str, old_report: str
) -> None:
    val = calibration["validation"]
    pp = val["per_point"]
    assert len(pp["pose"]) == len(pp["achieved_mm"]) == len(pp["predicted_mm"]) == val["points"]
    figure = 'alt="validation: achieved against predicted error"'
    assert figure in section(report, "Validation") and figure in section(old_report, "Validation")
    assert "no per-point validation values" not in report
    broken = val | {"per_point": pp | {"predicted_mm": pp["predicted_mm"][:-1]}}
    with pytest.raises(PkmcalError, match="per_point"):
        render_report(calibration | {"validation": broken})


def test_tcp_error_over_the_workspace(measurements: Any, truth: Any) -> None:
    """Before: the identified robot at nominal joints against the nominal one; after: the covariance
    propagated to the TCP; both checked independently and against the simulated truth."""
    g, m = measurements
    _, dk_true = truth
    cal = identify(g, m, sigma_mm=0.01, sigma_deg=0.002)
    ws = calibration_workspace_error(calibration_from_dict(dict(calibration_info(cal))))
    q = workspace_joints(g, ws.targets.shape[0], np.random.default_rng(0))
    np.testing.assert_allclose(ws.targets, delta.forward_complete(q, g).tcp)
    true_before = np.linalg.norm(delta.forward_complete(q, g, dk_true).tcp - ws.targets, axis=1)
    np.testing.assert_allclose(ws.before_mm, true_before, atol=0.05)  # identification error << 0.5 mm
    assert 0.2 < np.sqrt(np.mean(true_before**2)) < 2.0
    assert ws.compensated
    assert cal.identification is not None
    base, cov = cal.identification.floor_parameters()  # internal units (rad), not the file's degrees
    q_c = cal.compensate(ws.targets)
    expected = tcp_standard_deviation(RotaryDeltaComplete.from_geometry(g), q_c, cal.dk, base, cov)
    np.testing.assert_allclose(ws.after_sd_mm, expected, rtol=1e-6)
    achieved = np.linalg.norm(delta.forward_complete(q_c, g, dk_true).tcp - ws.targets, axis=1)
    assert 0.3 < np.sqrt(np.mean(achieved**2)) / np.sqrt(np.mean(ws.after_sd_mm**2)) < 3.0
    text = text_of(calibration_info(cal))  # the table's words (the figures are drawn for `report` above)
    table = section(text, "TCP error over the workspace")
    assert f">{np.sqrt(np.mean(ws.before_mm**2)):.4g}<" in row_of(table, "before compensation")
    assert f">{np.max(ws.after_sd_mm):.4g}<" in row_of(table, "after compensation (predicted 1 σ)")
    assert calibration_info(cal)["sigma0"] < 1.5 and '<div class="warning">' not in table


def test_tcp_prediction_is_flagged_when_the_fit_does_not_match_the_noise(
    calibration: dict[str, Any], report: str
) -> None:
    """Kept outliers: sigma0 and the validation ratio are far above 1, so the covariance is too optimistic."""
    assert calibration["sigma0"] > 3
    table = section(report, "TCP error over the workspace")
    assert '<div class="warning">⚠ The prediction after compensation holds only' in table
    assert f"σ0 = {calibration['sigma0']:.3g}" in table
    assert f"predicted {calibration['validation']['ratio']:.3g} times worse" in table


def test_classical_calibration_says_what_its_prediction_leaves_out(measurements: Any) -> None:
    g, m = measurements
    cal = identify(g, replace(m, rotvec=None), model="simplified", sigma_mm=0.01, sigma_deg=0.002)
    verdict = "ok: fit consistent with the stated noise"
    text = text_of(calibration_info(cal) | {"verdict": verdict, "warnings": []})
    assert f'<div class="verdict ok">✔ verdict: {verdict}</div>' in text
    assert '<ul class="warnings">' not in text
    assert "the classical virtual-rod model cannot represent every error" in text
    assert "Cannot compute the TCP error" not in text


def test_tcp_section_explains_a_file_it_cannot_use(calibration: dict[str, Any]) -> None:
    text = text_of({k: v for k, v in calibration.items() if k != "robot"})
    assert "Cannot compute the TCP error over the workspace from this file: calibration: missing key" in text
    assert "No robot recorded in this file." in text


def test_figure_digests_see_the_data() -> None:
    """The stand-in of tests/figure_digest.py tells figures apart by what they draw."""
    from matplotlib.figure import Figure

    from figure_digest import figure_digest

    def bars(heights: list[float], title: str = "t") -> Figure:
        fig = Figure()
        ax = fig.subplots()
        ax.bar([1, 2, 3], heights)
        ax.plot([0, 1], [2, 3])
        ax.set_title(title)
        return fig

    assert figure_digest(bars([1, 2, 3])) == figure_digest(bars([1, 2, 3]))
    assert figure_digest(bars([1, 2, 3.5])) != figure_digest(bars([1, 2, 3]))
    assert figure_digest(bars([1, 2, 3], "u")) != figure_digest(bars([1, 2, 3]))
