"""Beyond first order: nonlinear identification, exact compensation, the noise floor (issue 4)."""

from dataclasses import replace

import numpy as np
import pytest
import scipy.optimize
import scipy.stats

from pkmcal import PkmcalError, compensate_exact, identify
from pkmcal.identification.calibration import random_errors, simulate_measurements, workspace_joints
from pkmcal.identification.nonlinear import NOISELESS_SIGMA, identify_nonlinear
from pkmcal.io.calibration_file import calibration_info
from pkmcal.robots.planar import (
    COMPLETE_LAYOUT,
    TABLE2_ERRORS,
    PlanarGeometry,
    PlanarModel,
    forward_complete,
    sensitivity_complete,
)
from pkmcal.robots.rotary_delta import RotaryDeltaComplete
from pkmcal.robots.rotary_delta import complete as delta
from pkmcal.robots.rotary_delta.classical import DeltaGeometry
from pkmcal.studies.planar import (
    PlanarStudyConfig,
    joint_grid,
    monte_carlo_floor,
    run_planar_study,
    study_summary,
)


@pytest.fixture(scope="module")
def paper_case() -> dict:
    return study_summary(run_planar_study(PlanarStudyConfig()))


def test_planar_nonlinear_reaches_the_floor_where_the_paper_does_not(paper_case: dict) -> None:
    for h in ("0", "200"):
        ev = paper_case["evaluation"][h]
        assert ev["nonlinear"]["ratio_to_floor"] < 3.0
        assert ev["improved"]["ratio_to_floor"] > 5.0
        assert ev["nonlinear"]["max_abs_mm"] < 0.2 * ev["improved"]["max_abs_mm"]
    conv = paper_case["nonlinear_identification"]["convergence"]
    assert 1 <= conv["status"] <= 4 and conv["evaluations"] > 1
    # sigma0^2 dof is chi-square with dof = 57 rows - 7 free parameters = 50: the 1e-4 window (5e-5 each
    # side) is [0.634, 1.404]. One fit of 57 rows cannot see a 25 % weighting error; the pooled sigma0 of
    # many draws does (tests/test_identification.py, tests/test_statistics.py).
    dof = (
        3 * paper_case["configurations"]["identification"] - paper_case["nonlinear_identification"]["n_free"]
    )
    lo, hi = np.sqrt(scipy.stats.chi2.ppf([5e-5, 1 - 5e-5], dof) / dof)
    assert lo < paper_case["nonlinear_identification"]["sigma0"] < hi


def test_planar_noiseless_round_trip_is_exact() -> None:
    result = run_planar_study(PlanarStudyConfig(noise_mm=0.0, noise_deg=0.0))
    for h in (0.0, 200.0):
        assert np.max(np.abs(result.errors[h]["nonlinear"])) < 1e-6
        # The paper's method leaves its linearisation error, noise or not.
        assert np.max(np.abs(result.errors[h]["improved"])) > 0.01
    np.testing.assert_allclose(result.nonlinear.full_vector(), TABLE2_ERRORS, atol=1e-6)


def test_linear_base_is_not_the_right_parameterisation_for_the_exact_model() -> None:
    """Fitting only the first-order base (others at nominal) cannot reproduce noiseless data."""
    nominal = PlanarGeometry()
    real = nominal.perturbed(TABLE2_ERRORS)
    q = joint_grid(-45, 45, 5)
    X = forward_complete(q, real, 100.0).as_array()
    base = [COMPLETE_LAYOUT.index(n) for n in ("q0", "a2x", "a2y", "b1x", "l1", "l2")]

    def residual(p: np.ndarray) -> np.ndarray:
        dk = np.zeros(9)
        dk[base] = p
        return (X - forward_complete(q, nominal.perturbed(dk), 100.0).as_array()).ravel()

    fit = scipy.optimize.least_squares(residual, np.zeros(6), xtol=1e-14, ftol=1e-14)
    assert np.max(np.abs(fit.fun)) > 1e-3  # mm or rad: far from exact
    sig = np.full(X.size, NOISELESS_SIGMA)
    full = identify_nonlinear(
        lambda dk: (X - forward_complete(q, nominal.perturbed(dk), 100.0).as_array()).ravel(),
        lambda dk: sensitivity_complete(q, nominal.perturbed(dk), 100.0).reshape(-1, 9),
        COMPLETE_LAYOUT,
        sig,
        ("mm", "mm", "rad") * q.size,
        np.zeros(9),
    )
    assert np.max(np.abs(full.residuals_after)) < 1e-9


@pytest.mark.benchmark  # a Monte-Carlo study (bench/bench_floor_mc.py runs it at 1000 draws), 9 s
def test_predicted_floor_matches_monte_carlo() -> None:
    draws = 100
    for h in (0.0, 200.0):
        errors, floor = monte_carlo_floor(PlanarStudyConfig(), draws, h)
        # Per draw d, t_d = mean over the targets of (e_dk - mean_k)^2 / floor_k^2 (times n / (n - 1)) has
        # mean 1 when the floor is right. The targets are strongly correlated (the errors come from 6
        # identified parameters), so t_d varies much more than a mean of independent terms would: its
        # standard error is taken from the draws themselves, s_t / sqrt(n) (s_t measured 0.9-1.0), and the
        # window is 3.89 of them (1e-4 two-sided). With 100 draws that is about +-0.38 on t: a floor wrong
        # by 30 % (t = 0.59 or 1.69) fails. (60 draws, +-0.47, let a 35 % error pass; a 20 % one needs ~300
        # draws here, 40 s: tests/test_statistics.py checks tcp_standard_deviation itself to 10 % with
        # 200 linear draws.)
        n = errors.shape[0]
        t = np.mean(((errors - errors.mean(axis=0)) / floor) ** 2, axis=1) * n / (n - 1)
        se = t.std(ddof=1) / np.sqrt(n)
        assert abs(t.mean() - 1.0) < scipy.stats.norm.isf(5e-5) * se
        assert scipy.stats.norm.isf(5e-5) * se < 1 - 1 / 1.3**2


def test_exact_compensation_reaches_the_target_on_the_identified_model() -> None:
    rng = np.random.default_rng(3)
    dk = rng.normal(size=9) * np.where(np.array(COMPLETE_LAYOUT.units) == "rad", np.radians(0.05), 1.5)
    model = PlanarModel(PlanarGeometry(), 250.0)
    x = np.linspace(-600, 600, 41)[:, None]
    q = compensate_exact(model, x, dk)
    np.testing.assert_allclose(model.forward_operational(q, dk), x, rtol=0, atol=1e-9)

    g = replace(DeltaGeometry(), tcp=(20.0, -10.0, -300.0))
    dkd = random_errors(delta.COMPLETE_LAYOUT, 0.5, 0.05, rng)
    targets = delta.forward_complete(workspace_joints(g, 200, rng), g).tcp
    qd = compensate_exact(RotaryDeltaComplete.from_geometry(g), targets, dkd)
    np.testing.assert_allclose(delta.forward_complete(qd, g, dkd).tcp, targets, rtol=0, atol=1e-9)


def test_delta_noiseless_round_trip_recovers_the_tcp() -> None:
    g = DeltaGeometry()
    rng = np.random.default_rng(8)
    dk = random_errors(delta.COMPLETE_LAYOUT, 0.3, 0.03, rng)
    meas = simulate_measurements(g, dk, workspace_joints(g, 40, rng), 0.0, 0.0, rng)
    cal = identify(g, meas, sigma_mm=NOISELESS_SIGMA, sigma_deg=NOISELESS_SIGMA)
    assert calibration_info(cal)["method"] == "nonlinear"
    # Noiseless: the exact model separates more than the first-order 42 directions, and fits them all (the
    # rank counts the identified parameters, issue 19).
    assert calibration_info(cal)["rank"] == calibration_info(cal)["nonlinear"]["n_free"] > 42
    first = identify(g, meas, method="first-order", sigma_mm=NOISELESS_SIGMA, sigma_deg=NOISELESS_SIGMA)
    for h in (0.0, 100.0, 400.0):
        gh = replace(g, tcp=(0.0, 0.0, -h))
        x = delta.forward_complete(workspace_joints(gh, 50, rng), gh).tcp
        err = np.linalg.norm(delta.forward_complete(cal.compensate(x, gh), gh, dk).tcp - x, axis=1)
        assert err.max() < 1e-6
        approx = first.compensate(x, gh, method="approx")
        assert np.linalg.norm(delta.forward_complete(approx, gh, dk).tcp - x, axis=1).max() > 1e-3


def test_a_fit_that_does_not_converge_is_an_error() -> None:
    nominal = PlanarGeometry()
    q = joint_grid(-45, 45, 5)
    X = forward_complete(q, nominal.perturbed(TABLE2_ERRORS), 100.0).as_array()
    with pytest.raises(PkmcalError, match="did not converge"):
        identify_nonlinear(
            lambda dk: (X - forward_complete(q, nominal.perturbed(dk), 100.0).as_array()).ravel(),
            lambda dk: sensitivity_complete(q, nominal.perturbed(dk), 100.0).reshape(-1, 9),
            COMPLETE_LAYOUT,
            np.tile([0.003, 0.003, np.radians(0.003)], q.size),
            ("mm", "mm", "rad") * q.size,
            np.zeros(9),
            max_evaluations=1,
        )
