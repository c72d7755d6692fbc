"""Conformance suite: the tests every robot kind gets by registering (issue 10, section 4).

Parametrised over every registered kind (:func:`pkmcal.robots.kinds`) x each of its error models, on two
robots per kind: the kind's default robot and the same robot with an off-axis tool and three plate
targets. Everything goes through the contract (:class:`pkmcal.robots.base.RobotModel`), the generic
simulation and the generic identification; nothing here knows a kind.

What is checked, and why the tolerances are what they are:

* ``sensitivity`` against central differences of the exact ``forward_pose`` (TCP rows, and rotation rows
  from the rotation vector of ``R(dk+h) R(dk-h)^T``), at ``dk = 0`` and at random errors; rows outside
  ``pose_rows`` exactly zero. Steps of 1e-3 mm, 1e-6 rad, 1e-6 (dimensionless): truncation ``(h/L)^2`` and
  round-off ``eps |X| / h`` are both about 1e-10 relative, so 1e-6 of the column's size is a margin of
  1000 that still catches any wrong term (a wrong term is wrong by its own size).
* batch == loop, on shapes and poses drawn by hypothesis: every method on ``n`` poses equals ``n`` calls on
  one pose (to round-off: each pose's Newton is its own).
* round trips: ``inverse_joints(forward_pose(q, dk).tcp, dk) == q``; ``inverse_nominal`` inverts the
  error-free forward model; ``inverse_jacobian_nominal`` equals central differences of ``inverse_nominal``.
* rod closure (``rod_closure``: the rods, or the virtual rods of a classical model) to 1e-10 mm at solved
  poses (forward and inverse).
* ``compensate`` (exact) puts the TCP on the target to 1e-9 mm; ``approx`` leaves a second-order error.
* simulate -> identify -> recover, noiseless, nonlinear method: the identified model reproduces the measured
  poses and 50 other poses to 1e-9 mm; the identified errors equal the true ones within the base (the
  errors outside it are invisible, so the true errors are projected on the base with the sensitivity at
  the solution; that projection is first order, so they agree to second order in the distance between
  the two); compensation on the identified model reaches its targets to 1e-9 mm.
"""

from __future__ import annotations

from dataclasses import replace
from functools import cache
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pkmcal import compensation
from pkmcal.params import INTERNAL_UNITS, FloatArray
from pkmcal.robots import get_kind, kinds
from pkmcal.robots.base import ALL_POSE_ROWS, POSE_COLUMNS, POSITION_ROWS, Pose, Robot, RobotModel
from pkmcal.rotations import rotation_matrix, rotation_vector

# ------------------------------------------------------------------------------------------ the cases
CASES = [pytest.param(k, m, id=f"{k}-{m}") for k in kinds() for m in get_kind(k).models]
VARIANTS = ("default", "tool+targets")

#: An off-axis tool and three plate targets (plate frame, mm), non-collinear so they fix the orientation.
TOOL = (15.0, -10.0, -120.0)
TARGETS = (("t1", (40.0, 0.0, 5.0)), ("t2", (-20.0, 35.0, 0.0)), ("t3", (-20.0, -35.0, -10.0)))

#: Size of the random errors of the kinematic tests, by internal unit: a robot a little out of shape.
ERROR_SIZE = {"mm": 0.2, "rad": float(np.radians(0.02)), "1": 2e-4}
#: Central-difference steps by internal unit (see the module docstring).
FD_STEP = {"mm": 1e-3, "rad": 1e-6, "1": 1e-6}
FD_RTOL = 1e-6

#: Batch == loop: each pose's solution is its own, so the two agree to round-off.
BATCH_RTOL, BATCH_ATOL = 1e-12, 1e-10
#: Exact round trips and compensation (mm at the TCP; joints in rad or mm).
EXACT_MM = 1e-9
EXACT_JOINT = {"rad": 1e-11, "mm": 1e-9}
ROD_CLOSURE_MM = 1e-10

HYPOTHESIS = settings(max_examples=4, deadline=None, database=None)


def robot_for(kind: str, variant: str) -> Robot:
    robot = get_kind(kind).default_robot()
    if variant == "default":
        return robot
    return replace(robot, tool=TOOL, targets=TARGETS)


@cache
def model_for(kind: str, model: str, variant: str = "default") -> RobotModel:
    return get_kind(kind).model(robot_for(kind, variant), model)


def random_dk(model: RobotModel, rng: np.random.Generator) -> FloatArray:
    size = np.array([ERROR_SIZE[u] for u in model.layout.units])
    return rng.standard_normal(model.layout.size) * size


def joint_tol(model: RobotModel) -> FloatArray:
    return np.array([EXACT_JOINT[u] for u in model.joints.units])


def transpose(R: FloatArray) -> FloatArray:
    return np.swapaxes(R, -1, -2)


# --------------------------------------------------------------------------------------- the contract
@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize(("kind", "name"), CASES)
def test_contract_attributes(kind: str, name: str, variant: str) -> None:
    K = get_kind(kind)
    model = model_for(kind, name, variant)
    assert model.kind == kind == K.name and model.model == name
    assert isinstance(model, RobotModel) and type(model) is K.models[name]
    assert K.model_name(name) == name and all(K.model_name(a) in K.models for a in K.aliases)
    assert set(model.layout.units) <= set(INTERNAL_UNITS) and model.layout.size > 0
    assert set(model.joints.units) <= {"rad", "mm"} and model.n_joints == model.joints.size
    assert model.pose_rows == tuple(sorted(set(model.pose_rows))) and set(model.pose_rows) <= set(
        ALL_POSE_ROWS
    )
    assert set(POSITION_ROWS) <= set(model.pose_rows)
    assert set(model.operational_rows) <= set(model.pose_rows)
    assert model.characteristic_length > 0
    q = model.workspace_joints(6, np.random.default_rng(0))
    assert q.shape == (6, model.n_joints) and np.all(np.isfinite(q))
    assert model.with_robot(model.robot) == model and hash(model.with_robot(model.robot)) == hash(model)


@pytest.mark.parametrize(("kind", "name"), CASES)
def test_tool_and_plate_points(kind: str, name: str) -> None:
    """``with_tool`` moves the TCP by ``R (t' - t)``; plate points are ``C + R (p - t)``."""
    model = model_for(kind, name, "tool+targets")
    rng = np.random.default_rng(1)
    q = model.workspace_joints(5, rng)
    dk = random_dk(model, rng)
    pose = model.forward_pose(q, dk)
    other = model.with_tool((0.0, 0.0, 0.0))
    assert other.robot.tool == (0.0, 0.0, 0.0) and other.robot.targets == model.robot.targets
    plate = other.forward_pose(q, dk)
    np.testing.assert_allclose(plate.R, pose.R, atol=1e-13)
    expected = plate.tcp + np.einsum("nij,j->ni", plate.R, np.array(TOOL))
    np.testing.assert_allclose(pose.tcp, expected, rtol=0, atol=EXACT_MM)
    for tname, p in TARGETS:
        pts = model.plate_points(pose, np.tile(p, (5, 1)))
        np.testing.assert_allclose(pts, plate.tcp + pose.R @ np.array(p), rtol=0, atol=EXACT_MM)
        np.testing.assert_array_equal(model.robot.target(tname), p)
    np.testing.assert_allclose(model.plate_points(pose, np.tile(TOOL, (5, 1))), pose.tcp, rtol=0, atol=1e-12)
    # The operational coordinates named as rows of X (the files' x, y, z, rx, ry, rz) are those rows: the
    # TCP's, and the plate's rotation vector. A coordinate of the kind's own (the H4's theta, the bar's
    # azimuth) is the kind's to test.
    op = model.forward_operational(q, dk)
    assert op.shape == (5, model.operational.size)
    assert len(model.operational_rows) == model.operational.size
    for col, (row, name) in enumerate(zip(model.operational_rows, model.operational.names, strict=True)):
        if name != POSE_COLUMNS[row]:
            continue
        expected = pose.tcp[:, row] if row < 3 else rotation_vector(pose.R)[:, row - 3]
        np.testing.assert_allclose(op[:, col], expected, rtol=0, atol=0)


# -------------------------------------------------------------------------------------- sensitivity
def perturbed_poses(model: RobotModel, q: FloatArray, dk: FloatArray) -> list[tuple[Pose, Pose]]:
    """``forward_pose(q, dk + h e_j)`` and ``forward_pose(q, dk - h e_j)`` for each error ``j`` (steps
    :data:`FD_STEP`): the poses both central differences below are taken from, solved once."""
    out = []
    for j, unit in enumerate(model.layout.units):
        e = np.zeros_like(dk)
        e[j] = FD_STEP[unit]
        out.append((model.forward_pose(q, dk + e), model.forward_pose(q, dk - e)))
    return out


def central_differences(model: RobotModel, poses: list[tuple[Pose, Pose]]) -> FloatArray:
    """``dX/dk`` by central differences of ``forward_pose``, from :func:`perturbed_poses`, (N, 6, n)."""
    out = np.zeros((poses[0][0].tcp.shape[0], 6, model.layout.size))
    for j, (unit, (plus, minus)) in enumerate(zip(model.layout.units, poses, strict=True)):
        h = FD_STEP[unit]
        out[:, :3, j] = (plus.tcp - minus.tcp) / (2 * h)
        out[:, 3:, j] = rotation_vector(plus.R @ transpose(minus.R)) / (2 * h)
    return out


def assert_columns_close(S: FloatArray, ref: FloatArray, length: float, what: str) -> None:
    """Each block (position rows, rotation rows) of each column agrees to ``FD_RTOL`` of its size.

    A rotation block's size is at least its position block's over the robot's length (a column that moves
    the TCP by 1 mm turns the plate by about 1/length rad), so a rotation block near zero is held to the
    same standard as the positions.
    """
    pos_scale = np.abs(ref[:, :3]).max(axis=(0, 1))
    rot_scale = np.maximum(np.abs(ref[:, 3:]).max(axis=(0, 1)), pos_scale / length)
    for rows, scale in ((slice(0, 3), pos_scale), (slice(3, 6), rot_scale)):
        err = np.abs(S[:, rows] - ref[:, rows]).max(axis=(0, 1))
        bad = np.flatnonzero(err > FD_RTOL * np.maximum(scale, 1e-300))
        assert bad.size == 0, f"{what}: columns {bad.tolist()} differ by {err[bad]} (size {scale[bad]})"


@pytest.mark.parametrize("at", ["nominal", "random errors"])
@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize(("kind", "name"), CASES)
def test_sensitivity_is_the_derivative_of_the_forward_model(
    kind: str, name: str, variant: str, at: str
) -> None:
    model = model_for(kind, name, variant)
    rng = np.random.default_rng(2)
    q = model.workspace_joints(4, rng)
    dk = np.zeros(model.layout.size) if at == "nominal" else random_dk(model, rng)
    S = model.sensitivity(q, dk)
    assert S.shape == (4, 6, model.layout.size)
    off = [r for r in range(6) if r not in model.pose_rows]
    assert np.all(S[:, off] == 0.0), "rows outside pose_rows must be zero"
    poses = perturbed_poses(model, q, dk)
    fd = central_differences(model, poses)
    length = model.characteristic_length
    assert_columns_close(S, fd, length, f"{kind} {name} sensitivity")
    # The same with the pose handed over (the contract's shortcut; a kind may then solve differently, e.g.
    # inv(J_X) J_kC instead of a solve: equal to rounding, so entries that are structurally zero differ
    # at 1e-16 of the matrix's size).
    np.testing.assert_allclose(
        model.sensitivity(q, dk, pose=model.forward_pose(q, dk)), S, rtol=1e-12, atol=1e-13 * np.abs(S).max()
    )
    # Plate points: S_pos - [R (p - t)]x S_rot against differences of plate_points.
    p = np.tile(TARGETS[0][1], (4, 1))
    Sp = model.point_sensitivity(q, p, dk)
    fdp = np.zeros_like(Sp)
    for j, (unit, (plus_pose, minus_pose)) in enumerate(zip(model.layout.units, poses, strict=True)):
        plus, minus = model.plate_points(plus_pose, p), model.plate_points(minus_pose, p)
        fdp[:, :, j] = (plus - minus) / (2 * FD_STEP[unit])
    scale = np.abs(fdp).max(axis=(0, 1))
    err = np.abs(Sp - fdp).max(axis=(0, 1))
    assert np.all(err <= FD_RTOL * np.maximum(scale, 1e-300)), np.flatnonzero(err > FD_RTOL * scale)


# ----------------------------------------------------------------------------------- batch == loop
def _stack(parts: list[FloatArray]) -> FloatArray:
    return np.concatenate(parts, axis=0)


def _close(batch: FloatArray, loop: FloatArray, what: str) -> None:
    assert batch.shape == loop.shape, f"{what}: {batch.shape} != {loop.shape}"
    np.testing.assert_allclose(batch, loop, rtol=BATCH_RTOL, atol=BATCH_ATOL, err_msg=what)


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize(("kind", "name"), CASES)
@HYPOTHESIS
@given(n=st.integers(min_value=1, max_value=7), seed=st.integers(min_value=0, max_value=2**32 - 1))
def test_batch_equals_loop(kind: str, name: str, variant: str, n: int, seed: int) -> None:
    model = model_for(kind, name, variant)
    rng = np.random.default_rng(seed)
    q = model.workspace_joints(n, rng)
    assert q.shape == (n, model.n_joints)
    dk = random_dk(model, rng)
    one = [q[i : i + 1] for i in range(n)]

    pose = model.forward_pose(q, dk)
    loops = [model.forward_pose(qi, dk) for qi in one]
    assert pose.tcp.shape == (n, 3) and pose.R.shape == (n, 3, 3)
    _close(pose.tcp, _stack([p.tcp for p in loops]), "forward_pose tcp")
    _close(pose.R, _stack([p.R for p in loops]), "forward_pose R")
    _close(model.sensitivity(q, dk), _stack([model.sensitivity(qi, dk) for qi in one]), "sensitivity")
    x = model.forward_operational(q, dk)
    xs = [x[i : i + 1] for i in range(n)]
    _close(model.inverse_joints(x, dk), _stack([model.inverse_joints(xi, dk) for xi in xs]), "inverse_joints")
    x0 = model.forward_operational(q)
    x0s = [x0[i : i + 1] for i in range(n)]
    _close(model.inverse_nominal(x0), _stack([model.inverse_nominal(xi) for xi in x0s]), "inverse_nominal")
    _close(
        model.inverse_jacobian_nominal(q),
        _stack([model.inverse_jacobian_nominal(qi) for qi in one]),
        "inverse_jacobian_nominal",
    )
    _close(
        model.forward_operational(q, dk),
        _stack([model.forward_operational(qi, dk) for qi in one]),
        "forward_op",
    )
    pts = rng.uniform(-50.0, 50.0, (n, 3))
    _close(
        model.point_sensitivity(q, pts, dk),
        _stack([model.point_sensitivity(q[i : i + 1], pts[i : i + 1], dk) for i in range(n)]),
        "point_sensitivity",
    )
    _close(
        model.plate_points(pose, pts),
        _stack([model.plate_points(loops[i], pts[i : i + 1]) for i in range(n)]),
        "plate_points",
    )
    for method in ("approx", "exact"):
        _close(
            model.compensate(x, dk, method),
            _stack([model.compensate(xi, dk, method) for xi in xs]),
            f"compensate {method}",
        )


# ------------------------------------------------------------------------------------- round trips
@pytest.mark.parametrize("at", ["nominal", "random errors"])
@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize(("kind", "name"), CASES)
def test_forward_then_inverse_round_trip(kind: str, name: str, variant: str, at: str) -> None:
    model = model_for(kind, name, variant)
    rng = np.random.default_rng(3)
    q = model.workspace_joints(8, rng)
    dk = np.zeros(model.layout.size) if at == "nominal" else random_dk(model, rng)
    x = model.forward_operational(q, dk)
    back = model.inverse_joints(x, dk)
    assert np.all(np.abs(back - q) <= joint_tol(model)), np.abs(back - q).max(axis=0)
    # ... and from a start that is not the answer.
    back = model.inverse_joints(x, dk, q_start=model.inverse_nominal(x))
    assert np.all(np.abs(back - q) <= joint_tol(model)), np.abs(back - q).max(axis=0)
    np.testing.assert_allclose(model.forward_operational(back, dk), x, rtol=0, atol=EXACT_MM)


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize(("kind", "name"), CASES)
def test_inverse_nominal_inverts_the_error_free_model(kind: str, name: str, variant: str) -> None:
    model = model_for(kind, name, variant)
    q = model.workspace_joints(8, np.random.default_rng(4))
    nominal = model.forward_pose(q)
    if model.operational_rows == POSITION_ROWS:
        # A translational robot of perfect parallelograms: at the nominal geometry the plate does not turn.
        np.testing.assert_allclose(nominal.R, np.broadcast_to(np.eye(3), nominal.R.shape), rtol=0, atol=1e-12)
    back = model.inverse_nominal(model.forward_operational(q))
    assert np.all(np.abs(back - q) <= joint_tol(model)), np.abs(back - q).max(axis=0)


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize(("kind", "name"), CASES)
def test_inverse_jacobian_nominal_is_the_derivative_of_inverse_nominal(
    kind: str, name: str, variant: str
) -> None:
    model = model_for(kind, name, variant)
    q = model.workspace_joints(5, np.random.default_rng(5))
    x = model.forward_operational(q)
    J = model.inverse_jacobian_nominal(q)
    n_op = len(model.operational_rows)
    assert J.shape == (5, model.n_joints, n_op)
    h = 1e-3  # mm; truncation (h/L)^2 and round-off eps |q| / h both ~1e-10 relative
    fd = np.stack(
        [
            (model.inverse_nominal(x + h * e) - model.inverse_nominal(x - h * e)) / (2 * h)
            for e in np.eye(n_op)
        ],
        axis=-1,
    )
    np.testing.assert_allclose(J, fd, rtol=0, atol=FD_RTOL * np.abs(fd).max())


# --------------------------------------------------------------------------------------- rod closure
@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize(("kind", "name"), CASES)
def test_rod_closure(kind: str, name: str, variant: str) -> None:
    model = model_for(kind, name, variant)

    def closure(model: RobotModel, q: FloatArray, pose: Pose, dk: FloatArray) -> FloatArray:
        return model.rod_closure(q, pose, dk)

    rng = np.random.default_rng(6)
    q = model.workspace_joints(8, rng)
    dk = random_dk(model, rng)
    pose = model.forward_pose(q, dk)
    r = closure(model, q, pose, dk)
    assert r.shape[0] == 8 and np.abs(r).max() <= ROD_CLOSURE_MM, np.abs(r).max()
    # The check is not vacuous: the real robot's pose does not close the nominal rods.
    assert np.abs(closure(model, q, pose, np.zeros_like(dk))).max() > 1e-3
    # At the joints the exact inverse gives for other targets.
    x = model.forward_operational(model.workspace_joints(8, rng), dk)
    # Other targets nearby: 1 mm in a position, 1 mrad in an angle (a 6-dof kind's rotation vector).
    step = np.where(np.array(model.operational.units) == "rad", 1e-3, 1.0)
    x = x + rng.uniform(-1.0, 1.0, x.shape) * step
    q2 = model.inverse_joints(x, dk)
    pose2 = model.forward_pose(q2, dk)
    np.testing.assert_allclose(model.forward_operational(q2, dk), x, rtol=0, atol=EXACT_MM)
    assert np.abs(closure(model, q2, pose2, dk)).max() <= ROD_CLOSURE_MM


# -------------------------------------------------------------------------------------- compensation
def uncompensated_and_approx_error(model: RobotModel, x: FloatArray, dk: FloatArray) -> tuple[float, float]:
    """Largest TCP error (mm) of the robot with errors ``dk`` at targets ``x``: nominal joints, approx."""
    plain = np.abs(model.forward_operational(model.inverse_nominal(x), dk) - x).max()
    approx = np.abs(model.forward_operational(model.compensate(x, dk, "approx"), dk) - x).max()
    return float(plain), float(approx)


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize(("kind", "name"), CASES)
def test_compensation_reaches_the_target(kind: str, name: str, variant: str) -> None:
    """Exact: on the target to 1e-9 mm. Approx (eqs. 29-33): first order, so its error is second order."""
    model = model_for(kind, name, variant)
    rng = np.random.default_rng(8)
    dk = random_dk(model, rng)
    x = model.forward_operational(model.workspace_joints(10, rng), dk)
    q = model.compensate(x, dk, "exact")
    assert q.shape == (10, model.n_joints)
    np.testing.assert_allclose(model.forward_operational(q, dk), x, rtol=0, atol=EXACT_MM)
    # A kind may override compensate for speed; the generic eqs. 29-33 (pkmcal.compensation) are the
    # reference it must agree with.
    reference = compensation.compensate_exact(model, x, dk)
    assert np.all(np.abs(q - reference) <= joint_tol(model)), np.abs(q - reference).max(axis=0)
    plain, approx = uncompensated_and_approx_error(model, x, dk)
    if model.pose_rows == POSITION_ROWS:
        # A virtual-rod model's inverse is closed form: its "approximation" is exact.
        assert approx <= EXACT_MM
        return
    qa = model.compensate(x, dk, "approx")
    reference = compensation.compensate_approximate(model, x, dk)
    assert np.all(np.abs(qa - reference) <= joint_tol(model)), np.abs(qa - reference).max(axis=0)
    assert plain > 0.05  # the errors are visible ...
    # ... the first-order compensation removes their first-order part: halving the errors quarters what
    # is left (a first-order residual would halve), and what is left is a small part of the error.
    plain_half, approx_half = uncompensated_and_approx_error(model, x, dk / 2)
    assert 0.4 < plain_half / plain < 0.6
    assert 0.15 < approx_half / approx < 0.35, (approx, approx_half)
    assert approx < 0.1 * plain, (approx, plain)


# ----------------------------------------------------------------------- simulate -> identify -> recover
#: Poses of the identification (6 or 9 rows each, for at most 54 errors).
ID_POSES = 30
#: Size of the simulated robot's errors (pkmcal.simulation.random_errors: mm, deg, dimensionless).
ID_ERRORS = (0.1, 0.01, 1e-4)
#: The projection of the true errors on the base is first order in the distance ``D`` (mm at the TCP)
#: between the identified and the true errors, so what is left is at most ``K D^2 / L`` (``L`` the robot's
#: length). Measured ``K`` on these cases: 1.3 at most (rotary Delta, complete, tool and targets; 0.3 with
#: full poses, 1e-3 for the linear Delta; the classical models are recovered exactly, D ~ 1e-13 mm).
RECOVERY_K = 10.0


def unit_lengths(model: RobotModel) -> FloatArray:
    """mm of TCP motion per unit of each error, roughly: 1 for mm, the robot's length for rad and ratios."""
    length = model.characteristic_length
    return np.array([1.0 if u == "mm" else length for u in model.layout.units])


def weighted_sensitivity(model: RobotModel, q: FloatArray, dk: FloatArray) -> FloatArray:
    """The stacked sensitivity of the rows the model predicts, rotation rows in mm at the robot's length."""
    S = model.sensitivity(q, dk)[:, list(model.pose_rows)]
    w = np.array([1.0 if r < 3 else model.characteristic_length for r in model.pose_rows])
    return (S * w[None, :, None]).reshape(-1, model.layout.size)


def held_effect(
    model: RobotModel, q: FloatArray, dk: FloatArray, base: tuple[int, ...], d: FloatArray
) -> float:
    """What the errors outside the base, off by ``d`` there, do at joints ``q`` that no change of the base
    can (mm, rotations at the robot's length): the part of ``S_o d_o`` outside the span of ``S_b``.

    Zero, to rounding, for a structural base (the Deltas', the HEXA's). The rank tolerance (1e-8 of a
    column) holds a direction the data see more faintly than that: the planar mechanism's ``a2x`` away
    from its nominal geometry, seen only through the plate's tilt (1.7e-9 of its column), whose 0.17 mm
    error then turns the plate by 2.5e-12 rad.
    """
    others = [j for j in range(model.layout.size) if j not in base]
    if not others:
        return 0.0
    S = weighted_sensitivity(model, q, dk)
    Q, _ = np.linalg.qr(S[:, list(base)])
    v = S[:, others] @ d[others]
    return float(np.abs(v - Q @ (Q.T @ v)).max())


def predicted(model: RobotModel, meas: Any, dk: FloatArray) -> tuple[FloatArray, FloatArray | None]:
    """What the measurements hold, predicted by ``model`` with errors ``dk``: points (M, 3), rotations."""
    pose = model.forward_pose(meas.q, dk)
    if meas.target_position is not None:
        k = meas.target_pose
        pts = np.array([model.robot.target(t) for t in meas.target_names])
        sub = type(pose)(tcp=pose.tcp[k], R=pose.R[k])
        return model.plate_points(sub, pts), None
    return pose.tcp, pose.R


@pytest.mark.parametrize("variant", VARIANTS)
@pytest.mark.parametrize(("kind", "name"), CASES)
def test_simulate_identify_recover(kind: str, name: str, variant: str) -> None:
    from pkmcal.identification.nonlinear import NOISELESS_SIGMA
    from pkmcal.identification.workflow import Validation, identify
    from pkmcal.simulation import random_errors, simulate_measurements

    model = model_for(kind, name, variant)
    robot = model.robot
    rng = np.random.default_rng(9)
    mm, deg, ratio = ID_ERRORS
    dk = random_errors(model.layout, mm, deg, rng, sigma_ratio=ratio)
    q = model.workspace_joints(ID_POSES, rng)
    targets = tuple(t for t, _ in TARGETS) if variant == "tool+targets" else None
    meas = simulate_measurements(robot, dk, q, 0.0, 0.0, rng, model=name, targets=targets)
    cal = identify(
        robot,
        meas,
        model=name,
        method="nonlinear",
        sigma_mm=NOISELESS_SIGMA,
        sigma_deg=NOISELESS_SIGMA,
        validation=Validation("none", 0),
    )
    found = np.asarray(cal.dk, dtype=float)
    assert found.shape == dk.shape
    length = model.characteristic_length

    # The identified model reproduces the measurements (to what the errors held outside the base do
    # there that the base cannot: nothing for a structural base) ...
    assert cal.identification is not None
    base = cal.identification.identifiability.base
    held = held_effect(model, meas.q, dk, base, found - dk)
    pts, R = predicted(model, meas, found)
    measured = meas.target_position if meas.target_position is not None else meas.position
    assert measured is not None
    np.testing.assert_allclose(pts, measured, rtol=0, atol=EXACT_MM + held)
    if meas.rotvec is not None:
        assert R is not None
        turn = rotation_vector(R @ transpose(rotation_matrix(meas.rotvec)))
        assert np.abs(turn).max() * length <= EXACT_MM + held
    # ... and other poses: TCP, plate targets, plate rotation.
    q_new = model.workspace_joints(50, np.random.default_rng(10))
    held = held_effect(model, q_new, dk, base, found - dk)
    true_pose, found_pose = model.forward_pose(q_new, dk), model.forward_pose(q_new, found)
    np.testing.assert_allclose(found_pose.tcp, true_pose.tcp, rtol=0, atol=EXACT_MM + held)
    turn = np.abs(rotation_vector(found_pose.R @ transpose(true_pose.R))).max() * length
    assert turn <= EXACT_MM + held, (turn, held)
    for _, p in TARGETS:
        pp = np.tile(p, (50, 1))
        atol = EXACT_MM + held * (1.0 + float(np.linalg.norm(p)) / length)
        np.testing.assert_allclose(
            model.plate_points(found_pose, pp), model.plate_points(true_pose, pp), rtol=0, atol=atol
        )

    # The errors, within the base: the difference d = found - true is invisible, S d = 0 to second order,
    # so its base part is fixed by the rest: d_b = -C d_o with S_o = S_b C (C by least squares).
    assert cal.identification is not None
    ident = cal.identification.identifiability
    base = list(ident.base)
    others = [j for j in range(model.layout.size) if j not in base]
    assert 0 < len(base) <= model.layout.size
    S = weighted_sensitivity(model, meas.q, found)
    C = np.linalg.lstsq(S[:, base], S[:, others], rcond=None)[0] if others else np.zeros((len(base), 0))
    d = found - dk
    expected = dk[base] - C @ d[others]
    scale = unit_lengths(model)
    gap = np.abs(found[base] - expected) * scale[base]  # mm at the TCP
    distance = np.abs(d * scale).max()
    bound = RECOVERY_K * distance**2 / length + EXACT_MM
    assert gap.max() <= bound, (
        f"base errors off the projected truth by {gap.max():.3g} mm-equivalent "
        f"({model.layout.names[base[int(np.argmax(gap))]]}); second-order bound {bound:.3g} "
        f"(distance {distance:.3g})"
    )

    # Compensation on the identified model reaches the targets (and so does the real robot).
    x = model.forward_operational(q_new[:20], dk)
    qc = cal.compensate(x, method="exact")
    np.testing.assert_allclose(model.forward_operational(qc, found), x, rtol=0, atol=EXACT_MM)
    np.testing.assert_allclose(model.forward_operational(qc, dk), x, rtol=0, atol=2 * EXACT_MM)
    # The paper's approximation, as the model gives it with the identified errors: a second-order error.
    qa = cal.compensate(x, method="approx")
    assert np.all(np.abs(qa - model.compensate(x, found, "approx")) <= joint_tol(model))
    plain, approx = uncompensated_and_approx_error(model, x, found)
    assert approx <= max(0.1 * plain, EXACT_MM), (approx, plain)
