"""The fast Delta compensation (closed form, compiled kernels) against the generic reference path."""

from dataclasses import replace

import numpy as np
import pytest

from pkmcal import PkmcalError, compensate_approximate, compensate_exact
from pkmcal.identification.calibration import random_errors, workspace_joints
from pkmcal.robots.rotary_delta import RotaryDeltaComplete
from pkmcal.robots.rotary_delta import complete as delta
from pkmcal.robots.rotary_delta import fast as delta_fast
from pkmcal.robots.rotary_delta.classical import DeltaGeometry, inverse_simplified

G = replace(DeltaGeometry(), tcp=(20.0, -10.0, -250.0))


@pytest.fixture(scope="module")
def case() -> dict:
    rng = np.random.default_rng(0)
    dk = random_errors(delta.COMPLETE_LAYOUT, 0.3, 0.03, rng)
    x = delta.forward_complete(workspace_joints(G, 300, rng), G).tcp
    return {"dk": dk, "x": x}


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_approximation_equals_the_generic_path(case: dict, backend: str) -> None:
    ref = compensate_approximate(RotaryDeltaComplete.from_geometry(G), case["x"], case["dk"])
    fast = delta_fast.compensate_approximate(case["x"], G, case["dk"], backend=backend)
    np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-12)


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_exact_reaches_the_target_on_the_identified_model(case: dict, backend: str) -> None:
    q = delta_fast.compensate_exact(case["x"], G, case["dk"], backend=backend)
    np.testing.assert_allclose(delta.forward_complete(q, G, case["dk"]).tcp, case["x"], rtol=0, atol=1e-9)
    ref = compensate_exact(RotaryDeltaComplete.from_geometry(G), case["x"], case["dk"])
    np.testing.assert_allclose(q, ref, rtol=0, atol=1e-11)


def test_nominal_inverse_matches_the_simplified_model(case: dict) -> None:
    q, _, _ = delta_fast.inverse_simplified_nominal(case["x"], G)
    np.testing.assert_allclose(q, inverse_simplified(case["x"], G), rtol=0, atol=1e-12)


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_batch_equals_loop(case: dict, backend: str) -> None:
    x = case["x"][:7]
    batch = delta_fast.compensate_exact(x, G, case["dk"], backend=backend)
    for k in range(7):
        one = delta_fast.compensate_exact(x[k : k + 1], G, case["dk"], backend=backend)
        np.testing.assert_allclose(one[0], batch[k], rtol=0, atol=1e-13)


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_errors_name_the_target(case: dict, backend: str) -> None:
    x = np.vstack([case["x"][:3], [[0.0, 0.0, -5000.0]]])
    with pytest.raises(PkmcalError, match=r"target 4\b.*out of reach|out of reach.*target 4"):
        delta_fast.compensate_approximate(x, G, case["dk"], backend=backend)
    with pytest.raises(PkmcalError, match="out of reach"):
        delta_fast.compensate_exact(x, G, case["dk"], backend=backend)
    with pytest.raises(PkmcalError, match="non-finite"):
        delta_fast.compensate_approximate(np.array([[np.nan, 0, -1000]]), G, case["dk"], backend=backend)
    with pytest.raises(PkmcalError, match="backend must be one of"):
        delta_fast.compensate_approximate(case["x"], G, case["dk"], backend="fortran")
