"""Tests of the simplified (virtual-rod) Delta models and the classical 33-error sensitivity."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pkmcal.errors import PkmcalError
from pkmcal.params import FloatArray
from pkmcal.robots.rotary_delta.classical import (
    CLASSICAL_LAYOUT,
    ClassicalDelta,
    DeltaGeometry,
    forward_simplified,
    inverse_jacobian_simplified,
    inverse_simplified,
    jacobian_simplified,
    sensitivity_classical,
)

GEOM = DeltaGeometry()


def random_joints(rng: np.random.Generator, n: int) -> FloatArray:
    """Joint values in [-60, 30] deg per joint."""
    return np.radians(rng.uniform(-60.0, 30.0, size=(n, 3)))


def random_targets(rng: np.random.Generator, n: int) -> FloatArray:
    """TCP targets in the cylinder of radius 400 mm, z in [-1300, -800] mm."""
    r = 400.0 * np.sqrt(rng.uniform(0.0, 1.0, n))
    a = rng.uniform(0.0, 2.0 * np.pi, n)
    return np.stack([r * np.cos(a), r * np.sin(a), rng.uniform(-1300.0, -800.0, n)], axis=1)


def random_errors(rng: np.random.Generator) -> FloatArray:
    """Classical errors of about 1 mm and 0.01 rad."""
    scale = np.where(np.array(CLASSICAL_LAYOUT.units) == "rad", 0.01, 1.0)
    return scale * rng.normal(size=CLASSICAL_LAYOUT.size)


def reference_arm_ends(q: FloatArray, g: DeltaGeometry, dk: FloatArray) -> FloatArray:
    """Arm ends from the matrices of eqs. (9)-(11), written independently of the module; (N, 3, 3)."""
    e = dk.reshape(3, 11)
    out = np.zeros((q.shape[0], 3, 3))
    for i, th in enumerate(np.radians([60.0, 180.0, 300.0])):
        Pm = np.array([[np.cos(th), -np.sin(th), 0.0], [np.sin(th), np.cos(th), 0.0], [0.0, 0.0, 1.0]])
        v = Pm[:, 1]
        W = Rotation.from_rotvec(e[i, 3] * v + e[i, 4] * np.array([0.0, 0.0, 1.0])).as_matrix()
        for n in range(q.shape[0]):
            a = q[n, i] + e[i, 5]
            Q = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(a), -np.sin(a)], [0.0, np.sin(a), np.cos(a)]])
            arm = W @ Pm @ Q @ np.array([0.0, g.arm_length + e[i, 6], 0.0])
            out[n, i] = g.base_radius * v + e[i, :3] + arm
    return out


def rod_lengths(x: FloatArray, q: FloatArray, g: DeltaGeometry, dk: FloatArray) -> FloatArray:
    """Lengths ``|O_p + r v_i + db_i - E_i|`` of the virtual rods, shape (N, 3)."""
    th = np.radians([60.0, 180.0, 300.0])
    v = np.stack([-np.sin(th), np.cos(th), np.zeros(3)], axis=1)
    plate = (x - g.tool)[:, None, :] + g.platform_radius * v + dk.reshape(3, 11)[:, 8:11]
    return np.linalg.norm(plate - reference_arm_ends(q, g, dk), axis=2)


def test_layout_names_and_units() -> None:
    assert CLASSICAL_LAYOUT.size == 33
    assert CLASSICAL_LAYOUT.names[:11] == (
        "P1x", "P1y", "P1z", "axis1_v", "axis1_z", "q0_1", "LA_1", "LB_1", "b1x", "b1y", "b1z",
    )  # fmt: skip
    assert CLASSICAL_LAYOUT.index("b3z") == 32
    assert CLASSICAL_LAYOUT.units[CLASSICAL_LAYOUT.index("q0_2")] == "rad"
    assert CLASSICAL_LAYOUT.units[CLASSICAL_LAYOUT.index("LB_3")] == "mm"


def test_geometry_validation_names_field() -> None:
    with pytest.raises(PkmcalError, match="rod_length"):
        DeltaGeometry(rod_length=-1.0)
    with pytest.raises(PkmcalError, match="tcp"):
        DeltaGeometry(tcp=(0.0, 0.0))  # type: ignore[arg-type]
    np.testing.assert_array_equal(DeltaGeometry(tcp=(1, 2, 3)).tool, [1.0, 2.0, 3.0])


def test_nominal_plate_height_at_zero() -> None:
    x = forward_simplified(np.zeros((1, 3)), GEOM)
    op = x[0] - GEOM.tool
    expected = -np.sqrt(1105.93**2 - (200.0 + 500.0 - 48.02) ** 2)
    np.testing.assert_allclose(op, [0.0, 0.0, expected], atol=1e-9)
    assert op[2] == pytest.approx(-893.31, abs=0.01)
    np.testing.assert_allclose(inverse_simplified(x, GEOM), np.zeros((1, 3)), atol=1e-12)


@pytest.mark.parametrize("a_deg", [-55.0, -20.0, 0.0, 25.0])
def test_symmetric_joints_give_centred_plate(a_deg: float) -> None:
    a = np.radians(a_deg)
    x = forward_simplified(np.full((1, 3), a), GEOM)
    z = 500.0 * np.sin(a) - np.sqrt(1105.93**2 - (200.0 + 500.0 * np.cos(a) - 48.02) ** 2) - 100.0
    np.testing.assert_allclose(x[0], [0.0, 0.0, z], atol=1e-9)


def test_round_trip_from_joints() -> None:
    rng = np.random.default_rng(1)
    q = random_joints(rng, 500)
    for dk in (np.zeros(33), random_errors(rng)):
        x = forward_simplified(q, GEOM, dk)
        assert np.all(x[:, 2] < -700.0)
        np.testing.assert_allclose(inverse_simplified(x, GEOM, dk), q, rtol=0, atol=1e-10)


def test_round_trip_from_targets_and_rods_closed() -> None:
    rng = np.random.default_rng(2)
    x = random_targets(rng, 500)
    for dk in (np.zeros(33), random_errors(rng)):
        q = inverse_simplified(x, GEOM, dk)
        np.testing.assert_allclose(forward_simplified(q, GEOM, dk), x, rtol=0, atol=1e-9)
        lb = GEOM.rod_length + dk.reshape(3, 11)[:, 7]
        np.testing.assert_allclose(rod_lengths(x[:40], q[:40], GEOM, dk), np.tile(lb, (40, 1)), atol=1e-9)


def test_forward_solution_is_lower_and_inverse_is_elbow_out() -> None:
    rng = np.random.default_rng(3)
    dk = random_errors(rng)
    x = random_targets(rng, 200)
    q = inverse_simplified(x, GEOM, dk)
    E = reference_arm_ends(q, GEOM, dk)
    # the plate is below every arm end (the other sphere intersection is above the arms)
    assert np.all((x - GEOM.tool)[:, None, 2] < E[:, :, 2])
    # the other root of IPR_S (knee): the arm mirrored about the direction of the rod's plate end D in
    # the arm plane; the returned arm end is further from the z axis than the knee one
    e = dk.reshape(3, 11)
    z = np.array([0.0, 0.0, 1.0])
    for i, th in enumerate(np.radians([60.0, 180.0, 300.0])):
        v = np.array([-np.sin(th), np.cos(th), 0.0])
        W = Rotation.from_rotvec(e[i, 3] * v + e[i, 4] * z).as_matrix()
        P = GEOM.base_radius * v + e[i, :3]
        B = x - GEOM.tool + GEOM.platform_radius * v + e[i, 8:11]
        D = (B - P) @ W  # W^T (B - P)
        d = np.stack([D @ v, D @ z], axis=1)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        arm = np.stack([np.cos(q[:, i] + e[i, 5]), np.sin(q[:, i] + e[i, 5])], axis=1)
        knee = 2.0 * np.sum(arm * d, axis=1, keepdims=True) * d - arm
        E_knee = P + (GEOM.arm_length + e[i, 6]) * (knee[:, :1] * v + knee[:, 1:] * z) @ W.T
        # the knee root closes the rod too
        np.testing.assert_allclose(np.linalg.norm(B - E_knee, axis=1), GEOM.rod_length + e[i, 7], atol=1e-9)
        assert np.all(np.hypot(E[:, i, 0], E[:, i, 1]) > np.hypot(E_knee[:, 0], E_knee[:, 1]) + 100.0)


def test_batch_equals_loop() -> None:
    rng = np.random.default_rng(4)
    dk = random_errors(rng)
    q = random_joints(rng, 8)
    x = forward_simplified(q, GEOM, dk)
    funcs = (jacobian_simplified, inverse_jacobian_simplified, sensitivity_classical)
    batch = [f(q, GEOM, dk) for f in funcs]
    xb = inverse_simplified(x, GEOM, dk)
    for n in range(q.shape[0]):
        np.testing.assert_array_equal(forward_simplified(q[n : n + 1], GEOM, dk)[0], x[n])
        np.testing.assert_array_equal(inverse_simplified(x[n : n + 1], GEOM, dk)[0], xb[n])
        for f, b in zip(funcs, batch, strict=True):
            np.testing.assert_allclose(f(q[n : n + 1], GEOM, dk)[0], b[n], rtol=1e-13, atol=1e-12)


def test_zero_errors_are_the_nominal_model() -> None:
    rng = np.random.default_rng(5)
    q = random_joints(rng, 20)
    np.testing.assert_array_equal(forward_simplified(q, GEOM, np.zeros(33)), forward_simplified(q, GEOM))
    np.testing.assert_array_equal(
        sensitivity_classical(q, GEOM, np.zeros(33)), sensitivity_classical(q, GEOM, None)
    )
    robot = ClassicalDelta(GEOM)
    np.testing.assert_array_equal(robot.forward(q), forward_simplified(q, GEOM))
    # and a non-zero error does change the model
    dk = np.zeros(33)
    dk[CLASSICAL_LAYOUT.index("LB_2")] = 1.0
    assert np.min(np.linalg.norm(forward_simplified(q, GEOM, dk) - forward_simplified(q, GEOM), axis=1)) > 0.1


def _fd_forward_jacobian(q: FloatArray, dk: FloatArray, h: float = 1e-5) -> FloatArray:
    J = np.zeros((q.shape[0], 3, 3))
    for j in range(3):
        dq = np.zeros(3)
        dq[j] = h
        J[:, :, j] = (forward_simplified(q + dq, GEOM, dk) - forward_simplified(q - dq, GEOM, dk)) / (2 * h)
    return J


def _fd_inverse_jacobian(x: FloatArray, dk: FloatArray, h: float = 1e-3) -> FloatArray:
    J = np.zeros((x.shape[0], 3, 3))
    for j in range(3):
        dx = np.zeros(3)
        dx[j] = h
        J[:, :, j] = (inverse_simplified(x + dx, GEOM, dk) - inverse_simplified(x - dx, GEOM, dk)) / (2 * h)
    return J


def _rel_err(a: FloatArray, b: FloatArray) -> float:
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


@pytest.mark.parametrize("seed", [6, 7])
def test_jacobians_match_finite_differences(seed: int) -> None:
    rng = np.random.default_rng(seed)
    dk = np.zeros(33) if seed == 6 else random_errors(rng)
    q = random_joints(rng, 30)
    J = jacobian_simplified(q, GEOM, dk)
    Jm = inverse_jacobian_simplified(q, GEOM, dk)
    assert _rel_err(J, _fd_forward_jacobian(q, dk)) < 1e-7
    assert _rel_err(Jm, _fd_inverse_jacobian(forward_simplified(q, GEOM, dk), dk)) < 1e-7
    np.testing.assert_allclose(J @ Jm, np.broadcast_to(np.eye(3), J.shape), atol=1e-10)


@pytest.mark.parametrize("seed", [8, 9])
def test_sensitivity_matches_finite_differences(seed: int) -> None:
    rng = np.random.default_rng(seed)
    dk = np.zeros(33) if seed == 8 else random_errors(rng)
    q = random_joints(rng, 12)
    S = sensitivity_classical(q, GEOM, dk)
    steps = np.where(np.array(CLASSICAL_LAYOUT.units) == "rad", 1e-6, 1e-3)
    for j, name in enumerate(CLASSICAL_LAYOUT.names):
        e = np.zeros(33)
        e[j] = steps[j]
        fd = (forward_simplified(q, GEOM, dk + e) - forward_simplified(q, GEOM, dk - e)) / (2 * steps[j])
        assert np.max(np.abs(S[:, :, j] - fd)) <= 1e-7 * max(1.0, float(np.max(np.abs(fd)))), name
    # every column acts: no error is invisible to the TCP position
    assert np.all(np.max(np.abs(S), axis=(0, 1)) > 1e-3)


def test_sensitivity_of_lengths_and_offsets_at_symmetric_pose() -> None:
    # with q = 0 all rods lie in vertical planes through the z axis, so a rod length error of chain 1
    # moves the TCP in the plane of chain 1: dx is orthogonal to u_1
    S = sensitivity_classical(np.zeros((1, 3)), GEOM)[0]
    u1 = np.array([np.cos(np.radians(60.0)), np.sin(np.radians(60.0)), 0.0])
    col = S[:, CLASSICAL_LAYOUT.index("LB_1")]
    assert abs(col @ u1) < 1e-12
    assert col[2] < 0.0  # a longer rod lowers the plate
    # a plate point error acts like minus the same actuator centre error
    for a in "xyz":
        np.testing.assert_allclose(
            S[:, CLASSICAL_LAYOUT.index(f"b2{a}")], -S[:, CLASSICAL_LAYOUT.index(f"P2{a}")], atol=1e-12
        )


def test_out_of_reach_target_raises_with_its_1_based_number() -> None:
    x = np.array([[0.0, 0.0, -1000.0], [0.0, 0.0, -3000.0]])
    with pytest.raises(PkmcalError, match=r"target 2 \(x = .*out of reach"):
        inverse_simplified(x, GEOM)


def test_target_putting_rod_end_on_actuator_axis_raises() -> None:
    # plate point of chain 1 at the actuator centre P_1: the arm angle of chain 1 is undetermined
    v1 = np.array([-np.sin(np.radians(60.0)), np.cos(np.radians(60.0)), 0.0])
    x = (GEOM.tool + (GEOM.base_radius - GEOM.platform_radius) * v1)[None, :]
    with pytest.raises(PkmcalError, match="chain 1 on its actuator axis"):
        inverse_simplified(x, GEOM)


def test_forward_raises_when_spheres_do_not_meet() -> None:
    short = DeltaGeometry(rod_length=300.0)
    with pytest.raises(PkmcalError, match="do not intersect"):
        forward_simplified(np.zeros((2, 3)), short)


def test_forward_raises_on_collinear_centres() -> None:
    # move actuator 3 so that its sphere centre is the midpoint of the other two at q = 0
    th = np.radians([60.0, 180.0, 300.0])
    v = np.stack([-np.sin(th), np.cos(th), np.zeros(3)], axis=1)
    c = (200.0 + 500.0 - 48.02) * v
    dk = np.zeros(33)
    dk[22:25] = 0.5 * (c[0] + c[1]) - c[2]
    with pytest.raises(PkmcalError, match="collinear"):
        forward_simplified(np.zeros((1, 3)), GEOM, dk)


def test_parallel_singularity_raises() -> None:
    # rods exactly as long as the horizontal distance: plate in the plane of the sphere centres (tangent)
    flat = DeltaGeometry(rod_length=200.0 + 500.0 - 48.02)
    with pytest.raises(PkmcalError, match=r"tangent|do not intersect"):
        forward_simplified(np.zeros((1, 3)), flat)
    # slightly longer: FPR_S still solves, but the Jacobian is singular beyond the threshold
    near = DeltaGeometry(rod_length=float(np.hypot(651.98, 1e-4)))
    x = forward_simplified(np.zeros((1, 3)), near)
    assert abs(x[0, 2] + 100.0) == pytest.approx(1e-4, rel=1e-2)
    with pytest.raises(PkmcalError, match="parallel singularity"):
        jacobian_simplified(np.zeros((1, 3)), near)
    with pytest.raises(PkmcalError, match="parallel singularity"):
        sensitivity_classical(np.zeros((1, 3)), near)


def test_serial_singularity_raises_in_inverse_jacobian_only() -> None:
    # arm and rod aligned (fully stretched, plate centred): cos a = -(R - r) / (L_A + L_B)
    a = -np.arccos(-(200.0 - 48.02) / (500.0 + 1105.93))
    q = np.full((1, 3), a)
    J = jacobian_simplified(q, GEOM)
    assert np.max(np.abs(J)) < 1e-9  # no TCP motion for any joint motion
    with pytest.raises(PkmcalError, match="serial singularity"):
        inverse_jacobian_simplified(q, GEOM)


def test_bad_shapes_raise() -> None:
    with pytest.raises(PkmcalError, match=r"shape \(N, 3\)"):
        forward_simplified(np.zeros(3), GEOM)
    with pytest.raises(PkmcalError, match="33"):
        forward_simplified(np.zeros((1, 3)), GEOM, np.zeros(32))
    with pytest.raises(PkmcalError, match="non-finite"):
        inverse_simplified(np.array([[0.0, np.nan, -1000.0]]), GEOM)


def test_classical_delta_wraps_functions() -> None:
    rng = np.random.default_rng(10)
    dk = random_errors(rng)
    robot = ClassicalDelta(GEOM, dk)
    q = random_joints(rng, 5)
    np.testing.assert_array_equal(robot.forward(q), forward_simplified(q, GEOM, dk))
    np.testing.assert_array_equal(robot.sensitivity(q), sensitivity_classical(q, GEOM, dk))
    assert not robot.errors.flags.writeable
