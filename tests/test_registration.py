"""The registration's covariance (pkmcal.identification.registration) against a Monte Carlo of fit_rigid."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from pkmcal import identify
from pkmcal.errors import PkmcalError
from pkmcal.identification.calibration import random_errors, simulate_measurements, workspace_joints
from pkmcal.identification.problem import RigidTransform, fit_rigid
from pkmcal.identification.registration import (
    COVARIANCE_UNITS,
    registration_info,
    registration_tcp_variance,
    rigid_fit_covariance,
    tcp_covariance_from_frame,
)
from pkmcal.identification.result import RegistrationRecord
from pkmcal.robots.rotary_delta import complete as delta
from pkmcal.robots.rotary_delta.classical import DeltaGeometry
from pkmcal.rotations import rotation_matrix, rotation_vector
from pkmcal.studies.rotary_delta import calibration_workspace_error

SIGMA = 0.005


def _setup(seed: int = 3, k: int = 8) -> tuple[RigidTransform, np.ndarray, np.ndarray]:
    """A tracker 1.5 m away, turned; ``k`` base points and their exact tracker coordinates."""
    rng = np.random.default_rng(seed)
    R = rotation_matrix(np.array([0.3, -0.5, 1.1]))
    t = np.array([1200.0, -900.0, 400.0])  # p_tracker = R p_base + t
    base = rng.uniform(-300.0, 300.0, (k, 3))
    truth = RigidTransform(R=R.T, t=-R.T @ t)  # base from tracker
    return truth, base, base @ R.T + t


def _perturbation(T: RigidTransform, truth: RigidTransform) -> np.ndarray:
    """``[w, dt]`` with ``T = truth.perturbed([w, dt])``."""
    return np.concatenate([rotation_vector(T.R @ truth.R.T), T.t - truth.t])


def test_covariance_matches_monte_carlo_of_fit_rigid() -> None:
    truth, base, tracker = _setup()
    rng = np.random.default_rng(11)
    n = 2000
    d = np.empty((n, 6))
    for i in range(n):
        T, _ = fit_rigid(base, tracker + rng.normal(size=tracker.shape) * SIGMA)
        d[i] = _perturbation(T, truth)
    T0, r0 = fit_rigid(base, tracker)
    cov = rigid_fit_covariance(base, tracker, T0, r0, sigma_mm=SIGMA)
    assert cov.sigma_source == "stated"
    assert cov.degrees_of_freedom == 18
    np.testing.assert_allclose(cov.rotation_about_mm, truth.t, atol=1e-9)
    emp = np.cov(d, rowvar=False)
    # Variances: the sample variance of 2000 Gaussian draws has a relative se sqrt(2/1999) = 3.2 %.
    rel = np.diag(emp) / np.diag(cov.matrix)
    assert np.all(np.abs(rel - 1.0) < 4 * np.sqrt(2.0 / (n - 1))), rel
    # Correlations (large here: the rotation turns about the tracker, 1.5 m away): se ~ (1 - rho^2) / sqrt(n).
    sd = np.sqrt(np.diag(cov.matrix))
    rho = cov.matrix / np.outer(sd, sd)
    emp_sd = np.sqrt(np.diag(emp))
    rho_emp = emp / np.outer(emp_sd, emp_sd)
    assert np.max(np.abs(rho)) > 0.9  # the test sees the correlation it is about
    assert np.all(np.abs(rho_emp - rho) < 4 * (1 - rho**2) / np.sqrt(n) + 1e-12)
    # The mean perturbation is zero within its sampling error.
    assert np.all(np.abs(d.mean(axis=0)) < 4 * sd / np.sqrt(n))


def test_point_covariance_matches_monte_carlo() -> None:
    truth, base, tracker = _setup(seed=5)
    rng = np.random.default_rng(12)
    x = np.array([[0.0, 0.0, -400.0], [150.0, -80.0, -600.0], [1200.0, 300.0, 0.0]])
    n = 2000
    moved = np.empty((n, *x.shape))
    for i in range(n):
        T, _ = fit_rigid(base, tracker + rng.normal(size=tracker.shape) * SIGMA)
        # Where the fitted registration puts the tracker point that truly lies at x.
        moved[i] = T.apply((x - truth.t) @ truth.R)
    T0, r0 = fit_rigid(base, tracker)
    cov = rigid_fit_covariance(base, tracker, T0, r0, sigma_mm=SIGMA)
    P = tcp_covariance_from_frame(cov.matrix, x, cov.rotation_about_mm)
    assert P.shape == (3, 3, 3)
    for k in range(len(x)):
        emp = np.cov(moved[:, k, :] - x[k], rowvar=False)
        rel = np.trace(emp) / np.trace(P[k])
        assert abs(rel - 1.0) < 4 * np.sqrt(2.0 / (n - 1)), (k, rel)
    # One point is the batch of one.
    np.testing.assert_allclose(tcp_covariance_from_frame(cov.matrix, x[1], cov.rotation_about_mm), P[1])
    tv = registration_tcp_variance(registration_info(cov), x)
    assert tv is not None
    np.testing.assert_allclose(tv, np.trace(P, axis1=1, axis2=2))


def test_sigma_from_residuals() -> None:
    _, base, tracker = _setup(k=12)
    rng = np.random.default_rng(4)
    s2 = []
    for _ in range(400):
        meas = tracker + rng.normal(size=tracker.shape) * SIGMA
        T, r = fit_rigid(base, meas)
        c = rigid_fit_covariance(base, meas, T, r)
        assert c.sigma_source == "residuals"
        assert c.degrees_of_freedom == 30
        np.testing.assert_allclose(c.matrix, rigid_fit_covariance(base, meas, T, r, c.sigma_mm).matrix)
        s2.append(c.sigma_mm**2)
    # E[s^2] = sigma^2 with 3K - 6 degrees of freedom; relative se of the mean sqrt(2/30/400) = 1.3 %.
    assert abs(np.mean(s2) / SIGMA**2 - 1.0) < 4 * np.sqrt(2.0 / 30 / 400)


def test_info_keys_and_old_files() -> None:
    _, base, tracker = _setup()
    T, r = fit_rigid(base, tracker + 0.001)
    info = registration_info(rigid_fit_covariance(base, tracker, T, r, sigma_mm=SIGMA))
    assert info["covariance_units"] == list(COVARIANCE_UNITS)
    assert np.asarray(info["covariance"]).shape == (6, 6)
    assert info["sigma_source"] == "stated" and info["sigma_mm"] == SIGMA
    assert registration_tcp_variance(None, np.zeros((2, 3))) is None
    assert registration_tcp_variance({"file": "reg.csv", "points": 8}, np.zeros((2, 3))) is None


def test_refusals() -> None:
    _, base, tracker = _setup()
    T, r = fit_rigid(base, tracker)
    with pytest.raises(PkmcalError, match="positive"):
        rigid_fit_covariance(base, tracker, T, r, sigma_mm=0.0)
    with pytest.raises(PkmcalError, match="at least 3"):
        rigid_fit_covariance(base[:2], tracker[:2], T, r[:2], sigma_mm=SIGMA)
    assert rigid_fit_covariance(base[:3], tracker[:3], T, r[:3]).degrees_of_freedom == 3
    line = np.outer(np.arange(5.0), [1.0, 2.0, 3.0])
    with pytest.raises(PkmcalError, match="collinear"):
        rigid_fit_covariance(line, line, RigidTransform(), np.zeros(5), sigma_mm=SIGMA)
    with pytest.raises(PkmcalError, match="6x6"):
        tcp_covariance_from_frame(np.eye(5), np.zeros(3), np.zeros(3))
    bad = registration_info(rigid_fit_covariance(base, tracker, T, r, sigma_mm=SIGMA))
    bad["covariance_units"] = ["deg"] * 3 + ["mm"] * 3
    with pytest.raises(PkmcalError, match="covariance_units"):
        registration_tcp_variance(bad, np.zeros((1, 3)))
    del bad["covariance_units"], bad["rotation_about_mm"]
    with pytest.raises(PkmcalError, match="rotation_about_mm"):
        registration_tcp_variance(bad, np.zeros((1, 3)))


def test_workspace_error_adds_the_registration_term() -> None:
    """``after_sd_mm`` adds the registration's variance at the targets; without it, today's figure."""
    g = DeltaGeometry()
    rng = np.random.default_rng(7)
    dk = random_errors(delta.COMPLETE_LAYOUT, 0.3, 0.03, rng)
    m = simulate_measurements(g, dk, workspace_joints(g, 30, rng), 0.01, 0.002, rng)
    cal = identify(g, m, method="first-order", sigma_mm=0.01, sigma_deg=0.002)
    old = calibration_workspace_error(cal, n_targets=40)
    truth, base, tracker = _setup()
    T, r = fit_rigid(base, tracker)
    cov = rigid_fit_covariance(base, tracker, T, r, sigma_mm=SIGMA)
    reg = registration_info(cov)
    registered = RegistrationRecord(
        file="reg.csv",
        points=8,
        residual_rms_mm=float(np.sqrt(np.mean(r**2))),
        residual_max_mm=float(np.max(r)),
        residuals_mm=r,
        covariance=cov,
    )
    assert cal.record is not None
    with_reg = replace(cal, record=replace(cal.record, registration=registered))
    new = calibration_workspace_error(with_reg, n_targets=40)
    np.testing.assert_array_equal(new.targets, old.targets)
    P = tcp_covariance_from_frame(reg["covariance"], old.targets, truth.t)
    np.testing.assert_allclose(
        new.after_sd_mm**2, old.after_sd_mm**2 + np.trace(P, axis1=1, axis2=2), rtol=1e-9
    )
    # The registration matters here (a tracker 1.5 m away, 8 points, 0.005 mm): it is not a rounding term.
    assert np.mean(new.after_sd_mm**2) > 1.2 * np.mean(old.after_sd_mm**2)
    no_cov = replace(cal, record=replace(cal.record, registration=replace(registered, covariance=None)))
    np.testing.assert_array_equal(
        calibration_workspace_error(no_cov, n_targets=40).after_sd_mm, old.after_sd_mm
    )
