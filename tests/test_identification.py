"""Generic identification on the planar mechanism: rank, base, combinations, recovery, uncertainty."""

import numpy as np
import pytest
import scipy.stats

from pkmcal import ParameterLayout, PkmcalError, analyse_identifiability, global_sensitivity, identify_linear
from pkmcal.identification.calibration import random_errors, workspace_joints
from pkmcal.identification.linear import LINEAR_RANK_TOL
from pkmcal.robots.planar import (
    COMPLETE_LAYOUT,
    PAPER_BASE_PRIORITY,
    POSE_UNITS,
    TABLE2_ERRORS,
    PlanarGeometry,
    sensitivity_complete,
)
from pkmcal.robots.rotary_delta import complete as delta
from pkmcal.robots.rotary_delta.classical import DeltaGeometry
from pkmcal.studies.planar import joint_grid, true_base_values

Q = joint_grid(-45.0, 45.0, 5.0)
S = sensitivity_complete(Q, PlanarGeometry(), 100.0)
SIGMA = np.array([0.003, 0.003, np.radians(0.003)])


def test_rank_and_combinations_of_eqs_70_72() -> None:
    ident = analyse_identifiability(global_sensitivity(S), COMPLETE_LAYOUT, np.tile(SIGMA, Q.size))
    assert ident.rank == 6
    # Without a preferred order, one parameter of each dependent pair stays out of the base.
    for pair in ({"a1x", "b1x"}, {"a2x", "b2x"}, {"a2y", "b2y"}):
        assert len(pair & set(ident.unidentifiable)) == 1
    with_paper = analyse_identifiability(
        global_sensitivity(S), COMPLETE_LAYOUT, np.tile(SIGMA, Q.size), priority=PAPER_BASE_PRIORITY
    )
    assert with_paper.base_names == ("q0", "a2x", "a2y", "b1x", "l1", "l2")
    assert with_paper.combinations == {"a2x": "a2x - b2x", "a2y": "a2y - b2y", "b1x": "b1x - a1x"}
    assert with_paper.absorbed == {
        "a1x": {"b1x": pytest.approx(-1.0)},
        "b2x": {"a2x": pytest.approx(-1.0)},
        "b2y": {"a2y": pytest.approx(-1.0)},
    }


def test_rank_does_not_depend_on_units() -> None:
    """Expressing q0 in micro-radians (column times 1e6) changes nothing in the rank or base."""
    scaled = S.copy()
    scaled[:, :, 0] *= 1e-6
    a = analyse_identifiability(global_sensitivity(S), COMPLETE_LAYOUT, priority=PAPER_BASE_PRIORITY)
    b = analyse_identifiability(global_sensitivity(scaled), COMPLETE_LAYOUT, priority=PAPER_BASE_PRIORITY)
    assert a.base == b.base
    assert a.condition_number == pytest.approx(b.condition_number, rel=1e-9)


def test_position_only_rows() -> None:
    x_only = analyse_identifiability(global_sensitivity(S, rows=[0]), COMPLETE_LAYOUT)
    xy = analyse_identifiability(global_sensitivity(S, rows=[0, 1]), COMPLETE_LAYOUT)
    assert xy.rank == 6
    # x alone at one tool length cannot separate the plate tilt from the rod geometry as well.
    assert x_only.rank == 5


def test_no_effect_columns_are_reported() -> None:
    at_h0 = sensitivity_complete(Q, PlanarGeometry(), 0.0)
    ident = analyse_identifiability(global_sensitivity(at_h0, rows=[0]), COMPLETE_LAYOUT)
    # With the TCP on the plate and x only, the plate tilt is invisible to first order.
    assert set(ident.no_effect) == {"a2x", "a2y", "b2x", "b2y", "l2"}
    assert ident.rank == 3


def test_exact_recovery_from_noiseless_linear_data() -> None:
    SG = global_sensitivity(S)
    dX = SG @ TABLE2_ERRORS
    res = identify_linear(
        SG, dX, COMPLETE_LAYOUT, np.tile(SIGMA, Q.size), POSE_UNITS * Q.size, priority=PAPER_BASE_PRIORITY
    )
    np.testing.assert_allclose(res.base_values, true_base_values(res, TABLE2_ERRORS), rtol=1e-9, atol=1e-12)
    assert res.value("a2x") == pytest.approx(2.0)  # a2x - b2x = 0 - (-2)
    assert res.value("b1x") == pytest.approx(-1.0)  # b1x - a1x = 0 - 1
    assert res.value("a1x") is None and res.std("a1x") is None
    np.testing.assert_allclose(SG @ res.full_vector(), dX, atol=1e-10)
    assert res.stats_after().max_abs["mm"] < 1e-10


def test_standard_deviations_match_monte_carlo() -> None:
    rng = np.random.default_rng(7)
    SG = global_sensitivity(S)
    sig = np.tile(SIGMA, Q.size)
    clean = SG @ TABLE2_ERRORS
    draws = 400
    est, sigma0 = [], []
    for _ in range(draws):
        res = identify_linear(
            SG,
            clean + rng.standard_normal(sig.size) * sig,
            COMPLETE_LAYOUT,
            sig,
            POSE_UNITS * Q.size,
            priority=PAPER_BASE_PRIORITY,
        )
        est.append(res.base_values)
        sigma0.append(res.sigma0)
    spread = np.std(np.array(est), axis=0, ddof=1)
    # Sampling error of a standard deviation from n draws is about 1/sqrt(2n) = 3.5 %; allow 4 of them.
    np.testing.assert_allclose(spread, res.base_std, rtol=4 / np.sqrt(2 * draws))
    # And sigma0 comes out near 1 when the noise is what we said: sigma0^2 dof is chi-square with
    # dof = 57 - 6 = 51 degrees of freedom, so pooled over the draws sum(sigma0^2) dof is chi-square with
    # 400 x 51 = 20400; its 1e-4 window (5e-5 each side) is [0.981, 1.019] for the pooled sigma0, which a
    # 25 % (or a 5 %) weighting error cannot pass. (One draw alone, 51 dof, allows [0.64, 1.40].)
    dof = sig.size - res.identifiability.rank
    assert dof == 51
    lo, hi = np.sqrt(scipy.stats.chi2.ppf([5e-5, 1 - 5e-5], draws * dof) / (draws * dof))
    assert hi < 1.05
    assert lo < np.sqrt(np.mean(np.square(sigma0))) < hi


def test_too_few_measurements_is_an_error() -> None:
    SG = global_sensitivity(S[:1])
    with pytest.raises(PkmcalError, match="too few measurements: 3 equations for 3"):
        identify_linear(SG, np.zeros(3), COMPLETE_LAYOUT, np.ones(3), POSE_UNITS)


def test_bad_shapes_and_values_are_errors() -> None:
    lay = ParameterLayout(("a", "b"), ("mm", "rad"))
    with pytest.raises(PkmcalError, match="shape"):
        analyse_identifiability(np.zeros((4, 3)), lay)
    with pytest.raises(PkmcalError, match="zero"):
        analyse_identifiability(np.zeros((4, 2)), lay)
    with pytest.raises(PkmcalError, match="non-finite"):
        identify_linear(np.eye(3, 2), np.array([0, np.nan, 0]), lay, np.ones(3), ("mm",) * 3)
    with pytest.raises(PkmcalError, match="positive"):
        analyse_identifiability(np.eye(3, 2), lay, np.array([1.0, 0.0, 1.0]))
    with pytest.raises(PkmcalError, match="unknown parameter 'c'"):
        lay.index("c")


def test_delta_rank_away_from_the_nominal_does_not_depend_on_the_units() -> None:
    """The rank test is relative to each column's norm, so neither units nor weights decide the rank.

    Away from the nominal geometry the 9 first-order dependent directions of the Delta (full pose) become
    independent by a hair, growing with the errors: with 0.03 mm / 0.003 deg errors the relative residuals
    after projection stay below the first-order tolerance (1e-6), rank 42 (with 0.3 mm / 0.03 deg some
    cross it: 44). On raw weighted columns (norms of 5e2 to 4e5) the same hair is an absolute residual
    above the tolerance: rank 48 (measured). Rescaling the columns (some
    parameters in micrometres or microradians, others in km or krad) changes nothing.
    """
    g = DeltaGeometry()
    rng = np.random.default_rng(21)
    dk = random_errors(delta.COMPLETE_LAYOUT, 0.03, 0.003, rng)
    S_d = delta.sensitivity_complete(workspace_joints(g, 50, rng), g, dk)
    sig = np.tile([0.01] * 3 + [np.radians(0.002)] * 3, 50)
    SG = global_sensitivity(S_d)
    ref = analyse_identifiability(SG, delta.COMPLETE_LAYOUT, sig, tol=LINEAR_RANK_TOL)
    assert ref.rank == 42
    for scale in (1e-6, 1e6):
        units = scale ** rng.integers(0, 2, delta.COMPLETE_LAYOUT.size)
        got = analyse_identifiability(SG * units, delta.COMPLETE_LAYOUT, sig, tol=LINEAR_RANK_TOL)
        # (The base itself may differ: within each dependent set the choice is a tie broken by round-off.)
        assert got.rank == 42, scale
