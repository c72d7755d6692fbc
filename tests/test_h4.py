"""The H4's own facts (issue 21): its closures' Jacobians, the simplified model's polynomial, the singular
plane, the example file. The kind is not registered yet (docs/conventions.md, "The H4": its noiseless
nonlinear identification does not yet meet the conformance suite's tolerance in time), so the contract's
tests (sensitivity against the forward model, round trips, compensation) are run here on its models
directly, with the conformance suite's own checks."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from pkmcal.errors import PkmcalError
from pkmcal.robots.base import Robot
from pkmcal.robots.h4 import KIND, NEAR_SINGULAR_SIGMA, H4Complete, H4Simplified
from pkmcal.robots.h4.kinematics import (
    COMPLETE_LAYOUT,
    SIMPLIFIED_LAYOUT,
    State,
    chains,
    closures,
    forward_simplified,
    home_state,
    inverse_simplified,
    jacobians,
    scaled_sigma_min,
    simple_chains,
    simple_closures,
    simple_sensitivity,
    theta_gradient,
)
from pkmcal.rotations import rotation_matrix, rotation_vector

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "h4.toml"


def _errors(layout, rng: np.random.Generator, mm: float = 0.3, deg: float = 0.03) -> np.ndarray:  # type: ignore[no-untyped-def]
    units = np.array(layout.units)
    return np.where(units == "rad", np.radians(deg), mm) * rng.standard_normal(layout.size)


def _targets(rng: np.random.Generator, n: int) -> np.ndarray:
    return np.stack(
        [
            rng.uniform(250.0, 400.0, n),
            rng.uniform(-100.0, 100.0, n),
            rng.uniform(-900.0, -750.0, n),
            np.radians(rng.uniform(-30.0, 30.0, n)),
        ],
        axis=1,
    )


@pytest.fixture(scope="module")
def robot() -> Robot:
    table = tomllib.loads(EXAMPLE.read_text())
    geometry = dict(table["geometry"])
    tool = tuple(geometry.pop("tcp"))
    return Robot(kind=table["kind"], geometry=KIND.read_geometry(geometry, str(EXAMPLE)), tool=tool)


def test_the_example_is_the_default_robot(robot) -> None:  # type: ignore[no-untyped-def]
    default = KIND.default_robot()
    assert robot.kind == "h4" and robot.geometry == default.geometry and robot.tool == default.tool
    assert COMPLETE_LAYOUT.size == 82 and SIMPLIFIED_LAYOUT.size == 48


def test_closure_jacobians_are_the_derivatives_of_the_closures(robot) -> None:  # type: ignore[no-untyped-def]
    """``J_X``, ``J_q`` and ``J_k`` against central differences, at a state that closes nothing (the
    formulas hold at any state) and at random errors."""
    rng = np.random.default_rng(1)
    g, tool = robot.geometry, np.array([10.0, -5.0, -50.0])
    dk = _errors(COMPLETE_LAYOUT, rng)
    ch = chains(g, tool, dk)
    q = np.radians([[-20.0, -25.0, -30.0, -15.0], [-10.0, -40.0, -35.0, -20.0]])
    s = State(
        p=rng.normal(0.0, 50.0, (2, 3, 3)) - [0.0, 0.0, 700.0],
        R=rotation_matrix(rng.normal(0, 0.1, (2, 3, 3))),
    )
    JX, Jq, Jk = jacobians(ch, q, s)
    h = 1e-6
    for c in range(18):
        step = np.zeros((2, 18))
        step[:, c] = h
        fd = (closures(ch, q, s.moved(step)) - closures(ch, q, s.moved(-step))) / (2 * h)
        np.testing.assert_allclose(JX[:, :, c], fd, rtol=0, atol=1e-7 * np.abs(JX).max())
    for c in range(4):
        dq = np.zeros((2, 4))
        dq[:, c] = h
        fd = (closures(ch, q + dq, s) - closures(ch, q - dq, s)) / (2 * h)
        np.testing.assert_allclose(Jq[:, :, c], fd, rtol=0, atol=1e-7 * np.abs(Jq).max())
    for c in range(COMPLETE_LAYOUT.size):
        e = np.zeros(COMPLETE_LAYOUT.size)
        e[c] = h
        fd = (closures(chains(g, tool, dk + e), q, s) - closures(chains(g, tool, dk - e), q, s)) / (2 * h)
        np.testing.assert_allclose(
            Jk[:, :, c], fd, rtol=0, atol=1e-7 * np.abs(Jk).max(), err_msg=COMPLETE_LAYOUT.names[c]
        )


def test_the_polynomial_root_is_the_implicit_solution(robot) -> None:  # type: ignore[no-untyped-def]
    """The simplified forward model (the eighth-degree polynomial's root, polished) equals Newton on its four
    virtual rods from a start 3 mm and 1 deg off, to 1e-9 mm, nominal and with errors; and it inverts the
    closed-form inverse."""
    rng = np.random.default_rng(2)
    g, tool = robot.geometry, robot.tool_vector
    x = _targets(rng, 40)
    q, reach = inverse_simplified(simple_chains(g, tool), x)
    assert reach.all()
    for dk in (None, _errors(SIMPLIFIED_LAYOUT, rng)):
        sc = simple_chains(g, tool, dk)
        centre, theta, ok = forward_simplified(sc, q)
        assert ok.all()
        assert np.abs(simple_closures(sc, q, centre, theta)).max() <= 1e-9 * sc.rod.max()
        c, t = centre + 3.0, theta + np.radians(1.0)
        for _ in range(20):
            _, J = simple_sensitivity(sc, q, c, t)
            step = np.linalg.solve(J, -simple_closures(sc, q, c, t)[..., None])[..., 0]
            c, t = c + step[:, :3], t + step[:, 3]
        np.testing.assert_allclose(c, centre, rtol=0, atol=1e-9)
        np.testing.assert_allclose(t * 800.0, theta * 800.0, rtol=0, atol=1e-9)
        if dk is None:
            model = H4Simplified(robot)
            np.testing.assert_allclose(model.forward_operational(q), x, rtol=0, atol=1e-9)


def test_with_perfect_parallelograms_the_bodies_translate(robot) -> None:  # type: ignore[no-untyped-def]
    """At the nominal geometry the complete model is the simplified one: bodies parallel to the base, the
    bar level; with 0.3 mm / 0.03 deg errors the bodies tilt and the TCP moves by millimetres."""
    rng = np.random.default_rng(3)
    complete, simplified = H4Complete(robot), H4Simplified(robot)
    q = complete.workspace_joints(30, rng)
    pose = complete.forward_pose(q)
    np.testing.assert_allclose(
        complete.forward_operational(q), simplified.forward_operational(q), rtol=0, atol=1e-9
    )
    np.testing.assert_allclose(
        pose.extra.R[:, :2], np.broadcast_to(np.eye(3), (30, 2, 3, 3)), rtol=0, atol=1e-12
    )
    dk = _errors(COMPLETE_LAYOUT, rng)
    real = complete.forward_pose(q, dk)
    tilt = np.degrees(np.linalg.norm(rotation_vector(real.extra.R[:, 0]), axis=-1))
    assert tilt.max() > 0.1
    assert np.linalg.norm(real.tcp - pose.tcp, axis=1).max() > 1.0


def test_theta_is_the_bars_azimuth_and_its_gradient(robot) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(4)
    R = rotation_matrix(rng.normal(0.0, 0.3, (5, 3)))
    g = theta_gradient(R)
    h = 1e-7
    for k in range(3):
        d = np.zeros((5, 3))
        d[:, k] = h
        plus = State(p=np.zeros((5, 3, 3)), R=np.stack([R, R, rotation_matrix(d) @ R], axis=1)).theta()
        minus = State(p=np.zeros((5, 3, 3)), R=np.stack([R, R, rotation_matrix(-d) @ R], axis=1)).theta()
        np.testing.assert_allclose(g[:, k], (plus - minus) / (2 * h), rtol=0, atol=1e-7)
    turned = State(
        p=np.zeros((1, 3, 3)), R=np.broadcast_to(rotation_matrix([0.0, 0.0, 0.4]), (1, 3, 3, 3)).copy()
    )
    assert turned.theta()[0] == pytest.approx(0.4, abs=1e-15)


def test_the_mirror_plane_is_singular(robot) -> None:  # type: ignore[no-untyped-def]
    """On the plane TCP x = 0 the plate's closures lose rank (0 to rounding at theta = 0, below 1e-3 at
    other turns); the measure grows about as |x|; the forward model refuses the singular pose, compensation
    a target near it, both naming it; the workspace stays off it."""
    model = H4Complete(robot)
    ch = model._nominal

    def sigma(x: np.ndarray) -> np.ndarray:
        q = model.inverse_nominal(x)
        centre, theta, _ = forward_simplified(model._simple, q)
        s = home_state(len(q), centre, theta, ch)
        return scaled_sigma_min(jacobians(ch, q, s)[0], model._plate)

    rng = np.random.default_rng(5)
    x = _targets(rng, 12)
    on = x.copy()
    on[:, 0] = 0.0
    assert sigma(on).max() < 1e-3
    at_zero = np.array([[0.0, 20.0, -800.0, 0.0]])
    assert sigma(at_zero)[0] < 1e-12
    near = on.copy()
    near[:, 0] = 10.0
    s10, s50 = sigma(near), sigma(near + np.array([40.0, 0.0, 0.0, 0.0]))
    assert np.all(s50 > 3.0 * s10) and np.all(sigma(x) > 2 * NEAR_SINGULAR_SIGMA)
    with pytest.raises(PkmcalError, match="singular pose at the pose"):
        model.forward_pose(model.inverse_nominal(at_zero))
    with pytest.raises(PkmcalError, match=r"target 2 \(x 30 mm, y .*too close to the H4's singular plane"):
        model.compensate(np.array([x[0], [30.0, 0.0, -800.0, 0.1]]), np.zeros(82))
    q = model.workspace_joints(50, rng)
    assert np.all(sigma(model.forward_operational(q)) >= 2 * NEAR_SINGULAR_SIGMA)


MODELS = [pytest.param(H4Complete, id="complete"), pytest.param(H4Simplified, id="simplified")]
STEP = {"mm": 1e-3, "rad": 1e-6}


def _size(model) -> np.ndarray:  # type: ignore[no-untyped-def]
    return np.array([0.2 if u == "mm" else np.radians(0.02) for u in model.layout.units])


@pytest.mark.parametrize("cls", MODELS)
def test_sensitivity_is_the_derivative_of_the_forward_model(robot, cls) -> None:  # type: ignore[no-untyped-def]
    """As the conformance suite: central differences of ``forward_pose`` (TCP, and the rotation vector of
    ``R(dk+h) R(dk-h)^T``), each column to 1e-6 of its size; rows outside ``pose_rows`` zero."""
    model = cls(robot.with_tool((15.0, -10.0, -120.0)))
    rng = np.random.default_rng(2)
    q = model.workspace_joints(4, rng)
    dk = rng.standard_normal(model.layout.size) * _size(model)
    S = model.sensitivity(q, dk)
    assert np.all(S[:, [r for r in range(6) if r not in model.pose_rows]] == 0.0)
    fd = np.zeros_like(S)
    for j, unit in enumerate(model.layout.units):
        e = np.zeros_like(dk)
        e[j] = STEP[unit]
        plus, minus = model.forward_pose(q, dk + e), model.forward_pose(q, dk - e)
        fd[:, :3, j] = (plus.tcp - minus.tcp) / (2 * e[j])
        fd[:, 3:, j] = rotation_vector(plus.R @ np.swapaxes(minus.R, -1, -2)) / (2 * e[j])
    pos = np.abs(fd[:, :3]).max(axis=(0, 1))
    rot = np.maximum(np.abs(fd[:, 3:]).max(axis=(0, 1)), pos / model.characteristic_length)
    assert np.all(np.abs(S[:, :3] - fd[:, :3]).max(axis=(0, 1)) <= 1e-6 * pos)
    assert np.all(np.abs(S[:, 3:] - fd[:, 3:]).max(axis=(0, 1)) <= 1e-6 * rot)
    np.testing.assert_allclose(
        model.sensitivity(q, dk, pose=model.forward_pose(q, dk)), S, rtol=1e-12, atol=1e-13 * np.abs(S).max()
    )


@pytest.mark.parametrize("cls", MODELS)
def test_round_trips_batches_and_compensation(robot, cls) -> None:  # type: ignore[no-untyped-def]
    """Forward then inverse gives the joints back (1e-11 rad); a batch equals its poses one by one; exact
    compensation puts the TCP and theta on the target (1e-9 mm); the paper's first order leaves a
    second-order error (halving the errors quarters it)."""
    model = cls(robot)
    rng = np.random.default_rng(3)
    q = model.workspace_joints(8, rng)
    dk = rng.standard_normal(model.layout.size) * _size(model)
    x = model.forward_operational(q, dk)
    assert np.abs(model.inverse_joints(x, dk) - q).max() <= 1e-11
    assert np.abs(model.inverse_joints(x, dk, q_start=model.inverse_nominal(x)) - q).max() <= 1e-11
    one = np.concatenate([model.forward_operational(q[i : i + 1], dk) for i in range(3)])
    np.testing.assert_allclose(model.forward_operational(q[:3], dk), one, rtol=1e-12, atol=1e-10)
    np.testing.assert_allclose(model.inverse_nominal(model.forward_operational(q)), q, rtol=0, atol=1e-11)
    qc = model.compensate(x, dk, "exact")
    np.testing.assert_allclose(model.forward_operational(qc, dk), x, rtol=0, atol=1e-9)

    def errors(d: np.ndarray) -> tuple[float, float]:
        plain = np.abs(model.forward_operational(model.inverse_nominal(x), d) - x)[:, :3].max()
        approx = np.abs(model.forward_operational(model.compensate(x, d, "approx"), d) - x)[:, :3].max()
        return float(plain), float(approx)

    plain, approx = errors(dk)
    plain_half, approx_half = errors(dk / 2)
    assert plain > 0.05 and approx < 0.1 * plain
    assert 0.4 < plain_half / plain < 0.6 and 0.15 < approx_half / approx < 0.35


def test_inverse_jacobian_nominal_is_the_derivative_of_inverse_nominal(robot) -> None:  # type: ignore[no-untyped-def]
    model = H4Complete(robot)
    q = model.workspace_joints(5, np.random.default_rng(5))
    x = model.forward_operational(q)
    J = model.inverse_jacobian_nominal(q)
    h = np.array([1e-3, 1e-3, 1e-3, 1e-6])
    fd = np.stack([(model.inverse_nominal(x + hk * e) - model.inverse_nominal(x - hk * e)) / (2 * hk)
                   for hk, e in zip(h, np.eye(4), strict=True)], axis=-1)  # fmt: skip
    np.testing.assert_allclose(J, fd, rtol=0, atol=1e-6 * np.abs(fd).max())
