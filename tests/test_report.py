"""HTML report of a calibration: one self-contained document with the sections, values and figures."""

import base64
import re
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pkmcal import PkmcalError, delta, identify
from pkmcal.delta_calibration import random_errors, simulate_measurements, workspace_joints
from pkmcal.delta_simplified import DeltaGeometry
from pkmcal.report import correlation_matrix, render_report, write_report

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
SECTIONS = (
    "Summary",
    "Residuals",
    "Flagged poses",
    "Validation",
    "Parameters",
    "Identifiability",
    "Correlation of the estimates",
)


@pytest.fixture(scope="module")
def measurements() -> Any:
    g = DeltaGeometry()
    rng = np.random.default_rng(0)
    dk = random_errors(delta.COMPLETE_LAYOUT, 0.3, 0.03, rng)
    return g, simulate_measurements(g, dk, workspace_joints(g, 40, rng), 0.01, 0.002, rng)


@pytest.fixture(scope="module")
def calibration(measurements: Any) -> dict[str, Any]:
    """Nonlinear fit of positions and orientations, with poses 5 and 18 (indices 4, 17) made outliers."""
    g, m = measurements
    pos = m.position.copy()
    pos[[4, 17]] += 0.6
    cal = identify(g, replace(m, position=pos), sigma_mm=0.01, sigma_deg=0.002)
    return dict(cal.info) | {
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
            report, label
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


def test_write_report_is_atomic(tmp_path: Path, calibration: dict[str, Any], report: str) -> None:
    out = tmp_path / "report.html"
    write_report(calibration, out)
    assert out.read_text(encoding="utf-8") == report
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
    text = render_report(dict(cal.info))
    assert "first-order" in row_of(text, "method")
    assert ">yes<" in row_of(text, "position only")
    assert "position RMS (mm)" in text
    assert "orientation" not in row_of(text, "position max (mm)")
    assert "orientation RMS" not in text
    assert "Nonlinear fit" not in text
    assert "none flagged" in text
    assert f"{cal.info['rank']} of {cal.info['n_parameters']}" in row_of(text, "rank")
    assert len(images(text)) == 3


def test_validation_not_run_or_skipped(calibration: dict[str, Any]) -> None:
    assert "<p>not run</p>" in render_report(calibration | {"validation": {"kind": "none"}})
    skipped = {"kind": "kfold", "value": 5, "skipped": "a training fold <could not> be identified"}
    text = render_report(calibration | {"validation": skipped})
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
    text = render_report(calibration | {"frame_estimate": frame})
    assert text.count('<div class="warning">') == 2  # at the top and in the section
    assert "frame_tz &lt;cannot&gt; be separated" in text
    assert "<h2>Frame estimate</h2>" in text
    assert "1, 2, 3.5" in row_of(text, "base from tracker translation (mm)")
    assert ">3.5<" in row_of(text, "frame_tz")


def test_dropped_poses_keep_their_labels(calibration: dict[str, Any]) -> None:
    """Poses dropped from the fit are in the labels but have no statistics: the others keep their labels."""
    pr = calibration["pose_residuals"]
    keep = [k for k, s in enumerate(pr["labels"]) if s not in ("5", "18")]
    dropped = pr | {
        "before_sigma": [pr["before_sigma"][k] for k in keep],
        "after_sigma": [pr["after_sigma"][k] for k in keep],
    }
    assert len(images(render_report(calibration | {"pose_residuals": dropped}))) == 3
    broken = pr | {"after_sigma": pr["after_sigma"][:-3]}
    with pytest.raises(PkmcalError, match="pose_residuals"):
        render_report(calibration | {"pose_residuals": broken})


def test_correlation_matrix_handles_zero_variance() -> None:
    corr = correlation_matrix([[4.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(corr[:2, :2], [[1.0, 0.5], [0.5, 1.0]])
    assert np.isnan(corr[2]).all()
    assert np.isnan(corr[:, 2]).all()
