"""Planar mechanism: closed-form models, their Jacobians against finite differences, and the misprints."""

import numpy as np
import pytest

from pkmcal import PkmcalError
from pkmcal.robots.planar import (
    COMPLETE_LAYOUT,
    TABLE2_ERRORS,
    PlanarGeometry,
    constraint_jacobians,
    forward_complete,
    forward_simplified,
    inverse_jacobian_simplified,
    inverse_simplified,
    jacobian_simplified,
    sensitivity_complete,
    sensitivity_simplified,
)

NOMINAL = PlanarGeometry()
REAL = NOMINAL.perturbed(TABLE2_ERRORS)
TOOLS = (0.0, 100.0, 200.0, -60.0)


def random_joints(rng: np.random.Generator, n: int = 40) -> np.ndarray:
    return np.radians(rng.uniform(-60.0, 60.0, n))


def random_geometry(rng: np.random.Generator) -> PlanarGeometry:
    scale = np.array([np.radians(0.05), 2, 2, 3, 2, 2, 3, 2, 2])
    return NOMINAL.perturbed(rng.uniform(-1, 1, 9) * scale)


def fd_sensitivity(q: np.ndarray, geom: PlanarGeometry, h: float) -> np.ndarray:
    k0 = geom.to_vector()
    steps = np.where(np.array(COMPLETE_LAYOUT.units) == "rad", 1e-4, 1e-2)

    def X(dk: np.ndarray) -> np.ndarray:
        return forward_complete(q, PlanarGeometry.from_vector(k0 + dk), h).as_array()

    # Five-point central differences: truncation O(eps^4), round-off well below the tolerances.
    out = np.zeros((q.size, 3, 9))
    for j, eps in enumerate(steps):
        e = np.zeros(9)
        e[j] = eps
        out[:, :, j] = (-X(2 * e) + 8 * X(e) - 8 * X(-e) + X(-2 * e)) / (12 * eps)
    return out


@pytest.mark.parametrize("h", TOOLS)
@pytest.mark.parametrize("where", ["nominal", "perturbed"])
def test_complete_sensitivity_matches_finite_differences(h: float, where: str) -> None:
    rng = np.random.default_rng(1)
    q = random_joints(rng)
    geom = NOMINAL if where == "nominal" else random_geometry(rng)
    S = sensitivity_complete(q, geom, h)
    Sfd = fd_sensitivity(q, geom, h)
    # Rows in mm/mm and mm/rad (x, y) and rad/mm, rad/rad (alpha); compare each row on its own scale.
    for row in range(3):
        scale = np.max(np.abs(Sfd[:, row]))
        np.testing.assert_allclose(S[:, row], Sfd[:, row], rtol=0, atol=1e-8 * scale)


def test_nominal_constraint_matrices_match_printed_rows_1_2_of_64_65() -> None:
    q = np.radians(np.array([-40.0, -10.0, 0.0, 25.0]))
    h = 100.0
    JX, JkC, _ = constraint_jacobians(q, NOMINAL, h)
    L = NOMINAL.l1
    u, v = np.sin(q), -np.cos(q)
    b1x, b2x = NOMINAL.b1x, NOMINAL.b2x
    JX_paper = np.stack(
        [
            np.stack([u, v, -u * h - v * b1x], -1),
            np.stack([u, v, -u * h + v * b2x], -1),
            np.stack([-v, u, v * h - u * b1x], -1),
        ],
        axis=1,
    )
    z = np.zeros_like(u)
    one = np.ones_like(u)
    Jk_paper_12 = np.stack(
        [
            np.stack([z, -u, z, z, u, z, z, one, z], -1),
            np.stack([z, z, u, v, z, -u, -v, z, one], -1),
        ],
        axis=1,
    )
    # Rows 1 and 2 of our equations are l times the paper's (we do not divide |AB|^2 by l).
    np.testing.assert_allclose(JX[:, :2] / L, JX_paper[:, :2], atol=1e-12)
    np.testing.assert_allclose(JX[:, 2], JX_paper[:, 2], atol=1e-12)
    np.testing.assert_allclose(JkC[:, :2] / L, Jk_paper_12, atol=1e-12)
    # Row 3 corrected: +l for dq0 (printed -l) and v for da1x (printed 0).
    row3 = np.stack([L * one, v, z, z, -v, z, z, z, z], -1)
    np.testing.assert_allclose(JkC[:, 2], row3, atol=1e-9)


def test_printed_row_3_of_65_disagrees_with_finite_differences() -> None:
    """The misprint is real: the printed row gives a sensitivity that finite differences refute."""
    q = np.radians(np.array([-30.0, 0.0, 20.0]))
    h = 100.0
    JX, JkC, _ = constraint_jacobians(q, NOMINAL, h)
    printed = JkC.copy()
    printed[:, 2, COMPLETE_LAYOUT.index("q0")] *= -1.0
    printed[:, 2, COMPLETE_LAYOUT.index("a1x")] = 0.0
    S_printed = np.linalg.solve(JX, printed)
    Sfd = fd_sensitivity(q, NOMINAL, h)
    for name in ("q0", "a1x"):
        j = COMPLETE_LAYOUT.index(name)
        assert np.max(np.abs(S_printed[:, :, j] - Sfd[:, :, j])) > 1e-3
    others = [j for j in range(9) if COMPLETE_LAYOUT.names[j] not in ("q0", "a1x")]
    np.testing.assert_allclose(S_printed[:, :2, others], Sfd[:, :2, others], atol=1e-6)


@pytest.mark.parametrize("h", TOOLS)
def test_forward_complete_closes_the_loop(h: float) -> None:
    rng = np.random.default_rng(2)
    for _ in range(5):
        geom = random_geometry(rng)
        q = random_joints(rng, 60)
        p = forward_complete(q, geom, h)
        np.testing.assert_allclose(np.linalg.norm(p.B1 - p.A1, axis=1), geom.l1, rtol=0, atol=1e-9)
        np.testing.assert_allclose(np.linalg.norm(p.B2 - p.A2, axis=1), geom.l2, rtol=0, atol=1e-9)
        th = q + geom.q0
        np.testing.assert_allclose(p.B1 - p.A1, geom.l1 * np.stack([np.sin(th), -np.cos(th)], -1), atol=1e-9)
        # Plate points are where the plate frame puts them.
        xp = np.stack([np.cos(p.alpha), np.sin(p.alpha)], -1)
        yp = np.stack([-np.sin(p.alpha), np.cos(p.alpha)], -1)
        np.testing.assert_allclose(p.B1, p.Op - geom.b1x * xp, atol=1e-9)
        np.testing.assert_allclose(p.B2, p.Op + geom.b2x * xp + geom.b2y * yp, atol=1e-9)
        np.testing.assert_allclose(p.C, p.Op - h * yp, atol=1e-9)
        # The open (not crossed) assembly: the plate turns by a small angle.
        assert np.all(np.abs(p.alpha) < np.radians(5.0))


def test_nominal_complete_equals_simplified() -> None:
    q = np.radians(np.linspace(-60, 60, 25))
    for h in TOOLS:
        p = forward_complete(q, NOMINAL, h)
        np.testing.assert_allclose(p.alpha, 0.0, atol=1e-12)
        np.testing.assert_allclose(p.x, forward_simplified(q, NOMINAL.simplified()), atol=1e-9)


def test_table2_errors_tilt_the_plate() -> None:
    p = forward_complete(np.radians([-45.0, 0.0, 45.0]), REAL, 100.0)
    # delta a2y = 3 mm over A1A2 = 250 mm tilts the plate by about a degree.
    assert np.all(np.degrees(np.abs(p.alpha)) > 0.5)


def test_batch_equals_loop() -> None:
    q = np.radians(np.linspace(-45, 45, 7))
    batch = forward_complete(q, REAL, 150.0).as_array()
    S = sensitivity_complete(q, REAL, 150.0)
    for k, qk in enumerate(q):
        np.testing.assert_array_equal(forward_complete(qk, REAL, 150.0).as_array()[0], batch[k])
        np.testing.assert_allclose(sensitivity_complete(np.array([qk]), REAL, 150.0)[0], S[k], rtol=1e-13)


def test_simplified_round_trip_and_jacobians() -> None:
    rng = np.random.default_rng(3)
    ks = np.array([np.radians(0.3), 951.0])
    q = random_joints(rng)
    x = forward_simplified(q, ks)
    np.testing.assert_allclose(inverse_simplified(x, ks), q, atol=1e-12)
    eps = 1e-7
    J_fd = (forward_simplified(q + eps, ks) - forward_simplified(q - eps, ks)) / (2 * eps)
    np.testing.assert_allclose(jacobian_simplified(q, ks), J_fd, rtol=1e-7)
    ex = 1e-4
    Jm_fd = (inverse_simplified(x + ex, ks) - inverse_simplified(x - ex, ks)) / (2 * ex)
    # Eq. (37) as printed (1/cos) is off by the factor l; the corrected form matches.
    np.testing.assert_allclose(inverse_jacobian_simplified(q, ks), Jm_fd, rtol=1e-7)
    assert not np.allclose(1.0 / np.cos(q + ks[0]), Jm_fd, rtol=0.5)


def test_simplified_sensitivity_has_plus_dl() -> None:
    rng = np.random.default_rng(4)
    ks = np.array([np.radians(0.2), 950.0])
    q = random_joints(rng)
    S = sensitivity_simplified(q, ks)[:, 0, :]
    for j, eps in enumerate((1e-7, 1e-5)):
        e = np.zeros(2)
        e[j] = eps
        fd = (forward_simplified(q, ks + e) - forward_simplified(q, ks - e)) / (2 * eps)
        np.testing.assert_allclose(S[:, j], fd, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(S[:, 1], np.sin(q + ks[0]), rtol=1e-12)


def test_pose_that_cannot_be_assembled_is_an_error() -> None:
    short = PlanarGeometry(l2=600.0)
    with pytest.raises(PkmcalError, match="cannot be assembled"):
        forward_complete(np.radians([0.0]), short, 100.0)


def test_unreachable_target_and_singular_jacobian_are_errors() -> None:
    ks = NOMINAL.simplified()
    with pytest.raises(PkmcalError, match="out of reach"):
        inverse_simplified(np.array([0.0, 960.0]), ks)
    with pytest.raises(PkmcalError, match="singular"):
        inverse_jacobian_simplified(np.array([np.pi / 2]), ks)


def test_bad_inputs_are_errors() -> None:
    with pytest.raises(PkmcalError, match="9 entries"):
        PlanarGeometry.from_vector(np.zeros(8))
    with pytest.raises(PkmcalError, match="non-finite"):
        forward_complete(np.array([np.nan]), NOMINAL, 0.0)
    with pytest.raises(PkmcalError, match="shape"):
        forward_complete(np.zeros((2, 2)), NOMINAL, 0.0)


def test_projections_44_47_hold_with_corrected_G() -> None:
    geom = PlanarGeometry(b2y=4.0, a2y=2.0, l2=948.0, a1x=126.0)
    h = 150.0
    q = np.radians(np.linspace(-45, 45, 11))
    p = forward_complete(q, geom, h)
    w = (p.B2 - p.A2) / geom.l2  # [sin(phi), -cos(phi)]: phi from -y_b to A2B2
    th = q + geom.q0
    E = (geom.l1 * np.sin(th) - (geom.a1x + geom.a2x)) / geom.l2
    Ep = (geom.l1 * np.cos(th) + geom.a2y) / geom.l2
    F = (geom.b1x + geom.b2x) / geom.l2
    G = -geom.b2y / geom.l2
    ca, sa = np.cos(p.alpha), np.sin(p.alpha)
    np.testing.assert_allclose(w[:, 0], E + F * ca + G * sa, atol=1e-12)
    np.testing.assert_allclose(-w[:, 1], Ep + G * ca - F * sa, atol=1e-12)
    G_printed = (h - geom.b2y) / geom.l2
    assert np.max(np.abs(w[:, 0] - (E + F * ca + G_printed * sa))) > 1e-4
