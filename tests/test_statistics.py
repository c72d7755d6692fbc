"""The uncertainties pkmcal reports, against Monte Carlo directly, with windows derived from the sampling
distributions (about 1e-4 false-failure probability each) rather than picked by eye.

The Delta is identified to first order from linear data (``dX = S_G dk + noise``), for which the weighted
least squares is exact: the spread of the identified errors is then entirely the noise, and the reported
covariance, the predicted TCP accuracy after compensation (:func:`pkmcal.tcp_standard_deviation`) and
sigma0 must match what the draws show.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import scipy.stats

from pkmcal import global_sensitivity, identify_linear, tcp_standard_deviation
from pkmcal.identification.calibration import random_errors, workspace_joints
from pkmcal.robots.rotary_delta import RotaryDeltaComplete
from pkmcal.robots.rotary_delta import complete as delta
from pkmcal.robots.rotary_delta.classical import DeltaGeometry

G = DeltaGeometry()
LAYOUT = delta.COMPLETE_LAYOUT
N_POSES = 30
#: 200 draws take 0.4 s on an idle machine; with many processes on 2 cores OpenBLAS threads make each small
#: QR 20 times slower (OPENBLAS_NUM_THREADS=1 avoids it).
DRAWS = 200
#: Two-sided 1e-4: a standard normal leaves [-Z, Z] with probability 1e-4.
Z = float(scipy.stats.norm.isf(5e-5))  # 3.89


@pytest.fixture(scope="module")
def draws() -> dict[str, object]:
    rng = np.random.default_rng(50)
    dk = random_errors(LAYOUT, 0.3, 0.03, rng)
    S = delta.sensitivity_complete(workspace_joints(G, N_POSES, rng), G)
    SG = global_sensitivity(S)
    sig = np.tile([0.01] * 3 + [np.radians(0.002)] * 3, N_POSES)
    units = delta.POSE_UNITS * N_POSES
    clean = SG @ dk
    tool = replace(G, tcp=(30.0, 0.0, -400.0))  # used at another tool than the one measured
    q_eval = workspace_joints(tool, 20, rng)
    S_eval = delta.sensitivity_complete(q_eval, tool)[:, list(delta.POSITION_ROWS), :]
    errors, sigma0, base_values = [], [], []
    for _ in range(DRAWS):
        res = identify_linear(SG, clean + rng.standard_normal(sig.size) * sig, LAYOUT, sig, units)
        # TCP error after a first-order compensation with the identified errors: S (dk_true - dk_identified)
        errors.append(np.einsum("kij,j->ki", S_eval, dk - res.full_vector()))
        sigma0.append(res.sigma0)
        base_values.append(res.base_values)
    return {
        "errors": np.array(errors),  # (draws, 20, 3)
        "sigma0": np.array(sigma0),
        "base_values": np.array(base_values),
        "last": res,
        "dof": SG.shape[0] - res.identifiability.rank,
        "predicted": tcp_standard_deviation(
            RotaryDeltaComplete.from_geometry(tool), q_eval, np.zeros(LAYOUT.size), *res.floor_parameters()
        ),
    }


def test_predicted_tcp_accuracy_matches_the_monte_carlo(draws: dict) -> None:
    """``tcp_standard_deviation`` (the RMS of the TCP error norm) against the spread of 200 identifications.

    Per draw d, t_d = mean over the 20 targets of |e_dk|^2 / predicted_k^2 has mean 1 if the prediction is
    right. The draws are independent, so the mean of t over the draws is normal to a good approximation with
    the standard error s_t / sqrt(200) (s_t the sample standard deviation of t_d; measured 0.39, a standard
    error of 0.028): the window 1 +- 3.89 standard errors is exceeded with probability 1e-4. It excludes a
    predicted accuracy wrong by 10 % (t = 0.83 or 1.23), so a 20 % floor error cannot pass.
    """
    e, pred = draws["errors"], draws["predicted"]
    t = np.mean(np.sum(e**2, axis=2) / pred**2, axis=1)
    se = t.std(ddof=1) / np.sqrt(t.size)
    assert abs(t.mean() - 1.0) < Z * se
    assert Z * se < 1 - 1 / 1.1**2, "the window must be able to see a 10 % error"
    # Each target alone: mean |e|^2 over the draws; |e|^2 is a sum of 3 correlated squared normals, its
    # relative standard deviation is sqrt(2 tr(C^2)) / tr(C) <= sqrt(2), so the mean of 200 has a relative
    # standard error <= sqrt(2 / 200) = 10 %; 4.4 of them (1e-5 each, 2e-4 over 20 targets) is the window.
    ms = np.mean(np.sum(e**2, axis=2), axis=0)
    np.testing.assert_allclose(ms / pred**2, 1.0, atol=4.4 * np.sqrt(2 / DRAWS))


def test_reported_covariance_matches_the_spread_of_the_identified_errors(draws: dict) -> None:
    """The whole reported covariance C of the 42 base errors (correlations included), against the draws.

    With b_d the identified base errors of draw d and m their mean over the draws, the sum over the draws
    of (b_d - m)^T C^-1 (b_d - m) is chi-square with 42 (n - 1) degrees of freedom when C is right; its
    1e-4 window is [0.941, 1.061] times that (n = 200). A covariance 10 % too small or too large in
    variance, or with the wrong correlations, lands outside.
    """
    b = draws["base_values"]
    res = draws["last"]
    base, C = res.floor_parameters()
    assert len(base) == 42
    d = b - b.mean(axis=0)
    stat = float(np.einsum("di,ij,dj->", d, np.linalg.inv(C), d))
    dof = 42 * (DRAWS - 1)
    lo, hi = scipy.stats.chi2.ppf([5e-5, 1 - 5e-5], dof) / dof
    assert hi < 1.1 and lo > 1 / 1.1
    assert lo < stat / dof < hi


def test_sigma0_follows_the_chi_square_distribution(draws: dict) -> None:
    """sigma0^2 dof is chi-square with dof = 180 - 42 = 138 degrees of freedom when the noise is as stated.

    Pooled over the draws, sum(sigma0^2) dof is chi-square with 200 dof degrees of freedom, so the pooled
    sigma0 has the window sqrt(chi2.ppf(5e-5 and 1 - 5e-5, 200 dof) / (200 dof)) = [0.984, 1.017]: a 25 %
    (or even a 2 %) weighting error cannot pass. Each draw's own sigma0 stays in its 1e-4 window divided by
    the number of draws (Bonferroni)."""
    s0, dof = draws["sigma0"], draws["dof"]
    assert dof == 6 * N_POSES - 42
    total = DRAWS * dof
    lo, hi = np.sqrt(scipy.stats.chi2.ppf([5e-5, 1 - 5e-5], total) / total)
    assert hi < 1.02 and lo > 0.98
    assert lo < np.sqrt(np.mean(s0**2)) < hi
    lo1, hi1 = np.sqrt(scipy.stats.chi2.ppf([5e-5 / DRAWS, 1 - 5e-5 / DRAWS], dof) / dof)
    assert np.all((lo1 < s0) & (s0 < hi1))
