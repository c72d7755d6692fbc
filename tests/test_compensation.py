"""Generic first-order compensation, eqs. (29)-(33), exercised on the planar mechanism."""

from dataclasses import replace

import numpy as np
import pytest

from pkmcal import PkmcalError, compensate_approximate, predicted_pose_error
from pkmcal.identification.calibration import random_errors, workspace_joints
from pkmcal.robots.planar import (
    TABLE2_ERRORS,
    PlanarGeometry,
    PlanarModel,
    forward_complete,
    forward_simplified,
    inverse_simplified,
)
from pkmcal.robots.rotary_delta import RotaryDeltaComplete
from pkmcal.robots.rotary_delta import complete as delta
from pkmcal.robots.rotary_delta.classical import DeltaGeometry

NOMINAL = PlanarGeometry()
Q = np.radians(np.linspace(-45, 45, 31))
X_T = forward_simplified(Q, NOMINAL.simplified())


def test_zero_errors_give_the_nominal_inverse() -> None:
    q = compensate_approximate(PlanarModel(NOMINAL, 100.0), X_T[:, None], np.zeros(9))
    np.testing.assert_allclose(q[:, 0], inverse_simplified(X_T, NOMINAL.simplified()), atol=1e-15)


@pytest.mark.parametrize("h", [0.0, 200.0])
def test_remaining_error_is_second_order_in_the_errors(h: float) -> None:
    """With the true errors, what compensation leaves is the linearisation: it scales with the square."""
    remaining = []
    for scale in (1.0, 0.5, 0.25):
        dk = scale * TABLE2_ERRORS
        real = NOMINAL.perturbed(dk)
        q = compensate_approximate(PlanarModel(NOMINAL, h), X_T[:, None], dk)[:, 0]
        none = np.max(np.abs(forward_complete(Q, real, h).x - X_T))
        err = np.max(np.abs(forward_complete(q, real, h).x - X_T))
        assert err < 0.1 * none
        remaining.append(err)
    ratios = np.array(remaining[:-1]) / np.array(remaining[1:])
    np.testing.assert_allclose(ratios, 4.0, rtol=0.1)


def test_predicted_pose_error_is_first_order_exact() -> None:
    dk = 1e-4 * TABLE2_ERRORS
    real = NOMINAL.perturbed(dk)
    dX = predicted_pose_error(PlanarModel(NOMINAL, 100.0), Q[:, None], dk)
    true = forward_complete(Q, real, 100.0).as_array() - forward_complete(Q, NOMINAL, 100.0).as_array()
    np.testing.assert_allclose(dX, true, rtol=1e-3, atol=1e-12)


def test_wrong_shapes_are_errors() -> None:
    with pytest.raises(PkmcalError, match="targets"):
        compensate_approximate(PlanarModel(NOMINAL, 0.0), X_T, np.zeros(9))
    with pytest.raises(PkmcalError, match="dk"):
        compensate_approximate(PlanarModel(NOMINAL, 0.0), X_T[:, None], np.zeros(8))


@pytest.mark.parametrize("tool", [(0.0, 0.0, -100.0), (30.0, -20.0, -400.0)])
def test_delta_remaining_error_is_second_order_in_the_errors(tool: tuple[float, float, float]) -> None:
    """The Delta as the planar mechanism above: compensating with the true errors by the paper's first-order
    relationship (eqs. 29-33) leaves the linearisation error, which shrinks as the square of the errors.

    Error sizes 0.4, 0.2, 0.1, 0.05 mm (and 0.04 ... 0.005 deg): each halving must divide the RMS remaining
    error by 4 (measured 4.003-4.020; within 3 %: the next term of the expansion, relative size ~ dk / L,
    is below 1 %). A first-order error would divide by 2, a second-order exact one by 8."""
    g = replace(DeltaGeometry(), tcp=tool)
    rng = np.random.default_rng(41)
    dk0 = random_errors(delta.COMPLETE_LAYOUT, 0.4, 0.04, rng)
    x = delta.forward_complete(workspace_joints(g, 200, rng), g).tcp
    model = RotaryDeltaComplete.from_geometry(g)
    remaining = []
    for scale in (1.0, 0.5, 0.25, 0.125):
        dk = scale * dk0
        q = compensate_approximate(model, x, dk)
        none = np.linalg.norm(delta.forward_complete(delta.inverse_complete(x, g).q, g, dk).tcp - x, axis=1)
        err = np.linalg.norm(delta.forward_complete(q, g, dk).tcp - x, axis=1)
        assert np.sqrt(np.mean(err**2)) < 0.05 * np.sqrt(np.mean(none**2))
        remaining.append(np.sqrt(np.mean(err**2)))
    ratios = np.array(remaining[:-1]) / np.array(remaining[1:])
    np.testing.assert_allclose(ratios, 4.0, rtol=0.03)
