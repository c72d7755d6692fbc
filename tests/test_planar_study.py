"""The paper's planar study (Fig. 4): improved beats classical, the more so the longer the tool."""

import numpy as np
import pytest

from pkmcal import PkmcalError
from pkmcal.studies.planar import PlanarStudyConfig, error_stats, run_planar_study, study_summary


@pytest.fixture(scope="module")
def paper_case() -> dict[str, object]:
    return study_summary(run_planar_study(PlanarStudyConfig()))


def test_identification_of_the_paper_case(paper_case: dict) -> None:
    assert paper_case["rank"] == 6
    assert paper_case["base"] == ["q0", "a2x", "a2y", "b1x", "l1", "l2"]
    assert paper_case["combinations"] == {"a2x": "a2x - b2x", "a2y": "a2y - b2y", "b1x": "b1x - a1x"}
    assert paper_case["truth"] == pytest.approx(
        {"q0": 0.01, "a2x": 2.0, "a2y": 3.0, "b1x": -1.0, "l1": 1.0, "l2": -1.0}
    )
    # Identified within 0.2 mm / 0.005 deg of the first-order truth (the bias is the linearisation,
    # far larger than the std: see the closing note of the foundation issue).
    for name, rec in paper_case["identified"].items():
        tol = 0.005 if rec["unit"] == "deg" else 0.2
        assert abs(rec["value"] - paper_case["truth"][name]) < tol


def test_improved_beats_classical_and_the_gap_grows_with_h(paper_case: dict) -> None:
    ev = paper_case["evaluation"]
    for h in ("0", "200"):
        assert ev[h]["improved"]["max_abs_mm"] < 0.1 * ev[h]["classical"]["max_abs_mm"]
        assert ev[h]["improved"]["rms_mm"] < 0.1 * ev[h]["classical"]["rms_mm"]
        assert ev[h]["improved"]["max_abs_mm"] < 0.1 * ev[h]["none"]["max_abs_mm"]
    gap = {h: ev[h]["classical"]["max_abs_mm"] - ev[h]["improved"]["max_abs_mm"] for h in ("0", "200")}
    assert gap["200"] > gap["0"]
    # Without calibration the tool amplifies the plate tilt.
    assert ev["200"]["none"]["max_abs_mm"] > 2 * ev["0"]["none"]["max_abs_mm"]


def test_remaining_error_is_not_the_noise() -> None:
    """Zero noise barely changes the improved error: it comes from the linearisation (issue 4)."""
    noisy = run_planar_study(PlanarStudyConfig())
    clean = run_planar_study(PlanarStudyConfig(noise_mm=0.0, noise_deg=0.0))
    for h in (0.0, 200.0):
        a = error_stats(noisy.errors[h]["improved"])["max_abs_mm"]
        b = error_stats(clean.errors[h]["improved"])["max_abs_mm"]
        assert b > 0.5 * a > 0.01


def test_seeded_runs_repeat_and_seeds_differ() -> None:
    a = run_planar_study(PlanarStudyConfig(seed=3)).improved.base_values
    b = run_planar_study(PlanarStudyConfig(seed=3)).improved.base_values
    c = run_planar_study(PlanarStudyConfig(seed=4)).improved.base_values
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c, rtol=0, atol=1e-9)


def test_bad_config_is_an_error() -> None:
    with pytest.raises(PkmcalError, match="noise"):
        PlanarStudyConfig(noise_mm=-1.0)
    with pytest.raises(PkmcalError, match="steps"):
        PlanarStudyConfig(step_deg=0.0)
