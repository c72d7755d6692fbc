"""The linear Delta's kinematics: complete model (54 errors), classical model, nominal batched inverse.

Every derivative is checked against central differences of the exact model; the firmware view is checked
against the firmware's own formula written out here, not against the module.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pkmcal.compensation import compensate_approximate, compensate_exact
from pkmcal.errors import PkmcalError
from pkmcal.identification.linear import analyse_identifiability, global_sensitivity
from pkmcal.robots.linear_delta import LinearDeltaComplete
from pkmcal.robots.linear_delta import classical as ldc
from pkmcal.robots.linear_delta import complete as ld
from pkmcal.rotations import rotation_vector

GEOM = ld.LinearDeltaGeometry()
LAYOUT = ld.COMPLETE_LAYOUT
UNITS = np.array(LAYOUT.units)


def random_errors(rng: np.random.Generator, scale: float = 1.0) -> np.ndarray:
    """Errors of a badly built printer: 0.3 mm offsets, 1 mrad tilts, 0.5 mm endstops, 0.2 % scale."""
    sigma = np.where(UNITS == "mm", 0.3, np.where(UNITS == "rad", 1e-3, 2e-3))
    for i in (1, 2, 3):
        sigma[LAYOUT.index(f"o{i}")] = 0.5
    return scale * rng.normal(0.0, sigma)


def paired_errors(rng: np.random.Generator, *, tilt: bool) -> np.ndarray:
    """Errors with both rods of each pair equal, no scale error, rail tilt only if ``tilt``."""
    dk = random_errors(rng)
    for i in (1, 2, 3):
        for name in ("a", "b"):
            for c in "xyz":
                dk[LAYOUT.index(f"{name}{i}2_{c}")] = dk[LAYOUT.index(f"{name}{i}1_{c}")]
        dk[LAYOUT.index(f"l{i}2")] = dk[LAYOUT.index(f"l{i}1")]
        dk[LAYOUT.index(f"s{i}")] = 0.0
        if not tilt:
            dk[LAYOUT.index(f"tilt{i}_u")] = dk[LAYOUT.index(f"tilt{i}_t")] = 0.0
    return dk


@pytest.fixture(scope="module")
def q() -> np.ndarray:
    return ld.workspace_joints(GEOM, 12, np.random.default_rng(3))


def fd_pose(q: np.ndarray, dk: np.ndarray, k: int, h: float) -> np.ndarray:
    """Central difference of the exact forward pose with respect to error ``k``: (N, 6)."""
    dp, dm = dk.copy(), dk.copy()
    dp[k] += h
    dm[k] -= h
    P, M = ld.forward_pose(q, GEOM, dp), ld.forward_pose(q, GEOM, dm)
    rot = rotation_vector(P.R @ np.swapaxes(M.R, 1, 2))
    return np.concatenate([P.tcp - M.tcp, rot], axis=1) / (2 * h)


def assert_close_rowwise(S: np.ndarray, fd: np.ndarray, rel: float) -> None:
    """``|S - fd| <= rel * max|S|`` per pose and row."""
    scale = np.abs(S).max(axis=-1, keepdims=True)
    assert np.all(scale > 0)
    assert np.all(np.abs(S - fd) <= rel * scale), np.max(np.abs(S - fd) / scale)


# --- geometry and the firmware view ---------------------------------------------------------------------


def test_geometry_defaults_and_table_round_trip() -> None:
    assert GEOM.delta_radius == 140.0
    assert GEOM.half_spacing == 25.0
    assert GEOM.tcp == (0.0, 0.0, -30.0)
    table = GEOM.to_dict()
    assert table == {
        "tower_radius": 180.0,
        "effector_radius": 40.0,
        "rod_length": 300.0,
        "rod_spacing": 50.0,
        "tcp": [0.0, 0.0, -30.0],
        "print_radius": 120.0,
    }
    other = ld.LinearDeltaGeometry(200, 50, 320, 40, (1.0, 2.0, -25.0), 100)
    assert ld.LinearDeltaGeometry.from_dict(other.to_dict()) == other
    without = {k: v for k, v in other.to_dict().items() if k != "print_radius"}
    assert ld.LinearDeltaGeometry.from_dict(without).print_radius == 120.0


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"rod_length": None}, "missing key(s) in [geometry]: rod_length"),
        ({"arm_length": 300.0}, "unknown key(s) in [geometry]: arm_length"),
        ({"tower_radius": "180"}, "geometry.tower_radius must be a number (mm), got '180'"),
        ({"rod_spacing": True}, "geometry.rod_spacing must be a number (mm), got True"),
        ({"effector_radius": -40.0}, "geometry.effector_radius must be a positive length in mm, got -40.0"),
        ({"tcp": [0.0, -30.0]}, "geometry.tcp must be a list of 3 numbers (mm)"),
        ({"print_radius": float("nan")}, "geometry.print_radius must be a positive length in mm"),
        ({"effector_radius": 190.0, "rod_length": 400.0}, "the delta radius R - r must be positive"),
        ({"rod_length": 250.0}, "geometry.rod_length (250 mm) must exceed the delta radius plus the print"),
    ],
)
def test_geometry_table_errors_name_the_key(change: dict[str, object], message: str) -> None:
    table: dict[str, object] = dict(GEOM.to_dict())
    for key, value in change.items():
        if value is None:
            del table[key]
        else:
            table[key] = value
    with pytest.raises(PkmcalError) as exc:
        ld.LinearDeltaGeometry.from_dict(table, source="printer.toml")
    assert str(exc.value).startswith("printer.toml: ")
    assert message in str(exc.value)


def test_nominal_nozzle_is_the_virtual_rods_meeting_point_shifted_by_the_tcp(q: np.ndarray) -> None:
    pose = ld.forward_pose(q, GEOM)
    np.testing.assert_allclose(pose.R, np.broadcast_to(np.eye(3), pose.R.shape), atol=1e-12)
    centre = pose.tcp - np.array([0.0, 0.0, -30.0])
    for i, deg in enumerate((210.0, 330.0, 90.0)):
        th = np.radians(deg)
        carriage = np.stack(
            [np.full(len(q), 140.0 * np.cos(th)), np.full(len(q), 140.0 * np.sin(th)), q[:, i]], 1
        )
        np.testing.assert_allclose(np.linalg.norm(centre - carriage, axis=1), 300.0, rtol=0, atol=1e-10)
        assert np.all(centre[:, 2] < q[:, i])


def test_nominal_inverse_is_the_firmware_formula() -> None:
    x = ld.workspace_targets(GEOM, 200, np.random.default_rng(5))
    q = ld.inverse_nominal(x, GEOM)
    centre = x - np.array([0.0, 0.0, -30.0])
    for i, deg in enumerate((210.0, 330.0, 90.0)):
        X, Y = 140.0 * np.cos(np.radians(deg)), 140.0 * np.sin(np.radians(deg))
        firmware = centre[:, 2] + np.sqrt(300.0**2 - (centre[:, 0] - X) ** 2 - (centre[:, 1] - Y) ** 2)
        np.testing.assert_allclose(q[:, i], firmware, rtol=0, atol=1e-10)
    # ... and it is the complete model's exact inverse at zero errors (the effector does not rotate).
    exact = ld.inverse_joints(x, GEOM)
    np.testing.assert_allclose(exact.q, q, rtol=0, atol=1e-9)
    assert np.all(exact.iterations == 0)


def test_towers_and_frames_follow_the_firmware_convention() -> None:
    u, t = ld.tower_frames()
    np.testing.assert_allclose(u[2], [0.0, 1.0, 0.0], atol=1e-15)  # tower C at 90 deg
    np.testing.assert_allclose(u[0], [-np.sqrt(3) / 2, -0.5, 0.0], atol=1e-15)  # tower A at 210 deg
    np.testing.assert_allclose(t, np.cross([0.0, 0.0, 1.0], u), atol=1e-15)
    # At the centre every carriage is at the same height.
    q = ld.inverse_nominal([[0.0, 0.0, 0.0]], GEOM)
    np.testing.assert_allclose(q, np.full((1, 3), 30.0 + np.sqrt(300.0**2 - 140.0**2)), atol=1e-12)


# --- the complete model -----------------------------------------------------------------------------------


def test_rod_closure_forward_and_inverse(q: np.ndarray) -> None:
    dk = random_errors(np.random.default_rng(11))
    pose = ld.forward_pose(q, GEOM, dk)
    assert np.max(np.abs(ld.rod_closure(q, pose, GEOM, dk))) < 1e-10
    assert np.max(np.abs(pose.rotvec)) > 1e-4, "unequal pairs must turn the effector"
    inv = ld.inverse_joints(pose.tcp, GEOM, dk)
    assert np.max(np.abs(ld.rod_closure(inv.q, inv, GEOM, dk))) < 1e-10
    np.testing.assert_allclose(inv.q, q, rtol=0, atol=1e-9)
    np.testing.assert_allclose(inv.R, pose.R, rtol=0, atol=1e-12)


def test_inverse_then_forward_round_trip() -> None:
    rng = np.random.default_rng(12)
    dk = random_errors(rng)
    x = ld.workspace_targets(GEOM, 50, rng)
    inv = ld.inverse_joints(x, GEOM, dk)
    np.testing.assert_allclose(ld.forward_pose(inv.q, GEOM, dk).tcp, x, rtol=0, atol=1e-9)
    # The errors matter: the nominal inverse misses by about their size.
    miss = np.abs(inv.q - ld.inverse_nominal(x, GEOM)).max()
    assert 0.1 < miss < 10.0


@pytest.mark.parametrize("at", ["nominal", "errors"])
def test_sensitivity_complete_against_central_differences(q: np.ndarray, at: str) -> None:
    dk = np.zeros(LAYOUT.size) if at == "nominal" else random_errors(np.random.default_rng(13), 3.0)
    S = ld.sensitivity_complete(q, GEOM, dk)
    assert S.shape == (len(q), 6, LAYOUT.size)
    h = np.where(UNITS == "mm", 1e-4, 1e-6)
    fd = np.stack([fd_pose(q, dk, k, h[k]) for k in range(LAYOUT.size)], axis=-1)
    assert_close_rowwise(S, fd, 1e-6)


def test_forward_jacobian_against_central_differences(q: np.ndarray) -> None:
    dk = random_errors(np.random.default_rng(14), 3.0)
    J = ld.forward_jacobian(q, GEOM, dk)
    h = 1e-4
    cols = []
    for k in range(3):
        dq = np.zeros(3)
        dq[k] = h
        P, M = ld.forward_pose(q + dq, GEOM, dk), ld.forward_pose(q - dq, GEOM, dk)
        rot = rotation_vector(P.R @ np.swapaxes(M.R, 1, 2))
        cols.append(np.concatenate([P.tcp - M.tcp, rot], axis=1) / (2 * h))
    assert_close_rowwise(J, np.stack(cols, axis=-1), 1e-6)


def test_nominal_inverse_jacobian_inverts_the_forward_jacobian(q: np.ndarray) -> None:
    Jm = ld.inverse_jacobian_nominal(q, GEOM)
    J = ld.forward_jacobian(q, GEOM)[:, :3, :]
    np.testing.assert_allclose(Jm @ J, np.broadcast_to(np.eye(3), Jm.shape), rtol=0, atol=1e-10)


def test_batch_equals_loop(q: np.ndarray) -> None:
    rng = np.random.default_rng(15)
    dk = random_errors(rng)
    x = ld.workspace_targets(GEOM, len(q), rng)
    batched = {
        "forward": ld.forward_pose(q, GEOM, dk).as_array(),
        "inverse": ld.inverse_joints(x, GEOM, dk).q,
        "S_C": ld.sensitivity_complete(q, GEOM, dk),
        "nominal inverse": ld.inverse_nominal(x, GEOM),
        "J^m": ld.inverse_jacobian_nominal(q, GEOM),
    }
    dks = rng.normal(0, 0.1, 18)
    batched["classical S"] = ldc.sensitivity_classical(q, GEOM, dks, tilt=True)
    batched["classical inverse"] = ldc.inverse_classical(x, GEOM, dks, tilt=True)
    for k in range(len(q)):
        qk, xk = q[k : k + 1], x[k : k + 1]
        single = {
            "forward": ld.forward_pose(qk, GEOM, dk).as_array(),
            "inverse": ld.inverse_joints(xk, GEOM, dk).q,
            "S_C": ld.sensitivity_complete(qk, GEOM, dk),
            "nominal inverse": ld.inverse_nominal(xk, GEOM),
            "J^m": ld.inverse_jacobian_nominal(qk, GEOM),
            "classical S": ldc.sensitivity_classical(qk, GEOM, dks, tilt=True),
            "classical inverse": ldc.inverse_classical(xk, GEOM, dks, tilt=True),
        }
        for name, value in single.items():
            np.testing.assert_allclose(batched[name][k], value[0], rtol=1e-12, atol=1e-12, err_msg=name)


# --- the classical model -------------------------------------------------------------------------------


@pytest.mark.parametrize("tilt", [False, True])
def test_classical_equals_complete_for_a_printer_with_equal_pairs(q: np.ndarray, tilt: bool) -> None:
    dk = paired_errors(np.random.default_rng(16), tilt=tilt)
    dk_s = ldc.classical_from_complete(GEOM, dk, tilt=tilt)
    assert dk_s.shape == (18 if tilt else 12,)
    pose = ld.forward_pose(q, GEOM, dk)
    np.testing.assert_allclose(pose.R, np.broadcast_to(np.eye(3), pose.R.shape), atol=1e-12)
    np.testing.assert_allclose(ldc.forward_classical(q, GEOM, dk_s, tilt=tilt), pose.tcp, rtol=0, atol=1e-9)
    x = ld.workspace_targets(GEOM, 30, np.random.default_rng(17))
    np.testing.assert_allclose(
        ldc.inverse_classical(x, GEOM, dk_s, tilt=tilt), ld.inverse_joints(x, GEOM, dk).q, rtol=0, atol=1e-9
    )


def test_classical_is_only_an_approximation_when_pairs_differ(q: np.ndarray) -> None:
    dk = random_errors(np.random.default_rng(18))
    dk_s = ldc.classical_from_complete(GEOM, dk, tilt=True)
    miss = np.abs(ldc.forward_classical(q, GEOM, dk_s, tilt=True) - ld.forward_pose(q, GEOM, dk).tcp).max()
    assert miss > 1e-3


def test_classical_errors_are_firmware_values() -> None:
    # Tower B's endstop 1 mm high, tower C turned by 0.5 deg, tower A's radius 2 mm more, rod 3 mm longer.
    lay = ldc.CLASSICAL_LAYOUT
    dk = np.zeros(lay.size)
    dk[lay.index("o2")] = 1.0
    dk[lay.index("angle3")] = np.radians(0.5)
    dk[lay.index("radius1")] = 2.0
    dk[lay.index("rod1")] = 3.0
    x = np.array([[10.0, -20.0, 5.0]])
    q = ldc.inverse_classical(x, GEOM, dk)
    c = x[0] + [0.0, 0.0, 30.0]
    for i, (deg, radius, rod, endstop) in enumerate(
        [(210.0, 142.0, 303.0, 0.0), (330.0, 140.0, 300.0, 1.0), (90.5, 140.0, 300.0, 0.0)]
    ):
        X, Y = radius * np.cos(np.radians(deg)), radius * np.sin(np.radians(deg))
        assert q[0, i] == pytest.approx(c[2] + np.sqrt(rod**2 - (c[0] - X) ** 2 - (c[1] - Y) ** 2) - endstop)


@pytest.mark.parametrize("tilt", [False, True])
def test_classical_derivatives_against_central_differences(q: np.ndarray, tilt: bool) -> None:
    lay = ldc.classical_layout(tilt)
    rng = np.random.default_rng(19)
    dk = rng.normal(0.0, np.where(np.array(lay.units) == "mm", 0.5, 2e-3))
    S = ldc.sensitivity_classical(q, GEOM, dk, tilt=tilt)
    fd = np.zeros_like(S)
    for k in range(lay.size):
        h = 1e-4 if lay.units[k] == "mm" else 1e-6
        dp, dm = dk.copy(), dk.copy()
        dp[k] += h
        dm[k] -= h
        fd[:, :, k] = (
            ldc.forward_classical(q, GEOM, dp, tilt=tilt) - ldc.forward_classical(q, GEOM, dm, tilt=tilt)
        ) / (2 * h)
    assert_close_rowwise(S, fd, 1e-6)
    J = ldc.jacobian_classical(q, GEOM, dk, tilt=tilt)
    Jm = ldc.inverse_jacobian_classical(q, GEOM, dk, tilt=tilt)
    x = ldc.forward_classical(q, GEOM, dk, tilt=tilt)
    fdm = np.zeros_like(Jm)
    for k in range(3):
        dx = np.zeros(3)
        dx[k] = 1e-4
        fdm[:, :, k] = (
            ldc.inverse_classical(x + dx, GEOM, dk, tilt=tilt)
            - ldc.inverse_classical(x - dx, GEOM, dk, tilt=tilt)
        ) / 2e-4
    assert_close_rowwise(Jm, fdm, 1e-6)
    np.testing.assert_allclose(Jm @ J, np.broadcast_to(np.eye(3), J.shape), rtol=0, atol=1e-10)
    np.testing.assert_allclose(ldc.inverse_classical(x, GEOM, dk, tilt=tilt), q, rtol=0, atol=1e-9)


# --- structural rank and its null directions -------------------------------------------------------------


def rod_pair_shift(i: int, j: int, c: int) -> np.ndarray:
    """Both ends of rod (i, j) moved by 1 mm along axis ``c`` (base = plate frame at the nominal)."""
    n = np.zeros(LAYOUT.size)
    n[LAYOUT.index(f"a{i}{j}_{'xyz'[c]}")] = n[LAYOUT.index(f"b{i}{j}_{'xyz'[c]}")] = 1.0
    return n


def endstop(i: int) -> np.ndarray:
    """Tower i's endstop 1 mm up, both its carriage ends 1 mm down."""
    n = np.zeros(LAYOUT.size)
    n[LAYOUT.index(f"o{i}")] = 1.0
    n[LAYOUT.index(f"a{i}1_z")] = n[LAYOUT.index(f"a{i}2_z")] = -1.0
    return n


def effector_turn(axis: int) -> np.ndarray:
    """The six effector ends turned by 1 mrad about the nozzle: db_ij = w x (b_ij - t)."""
    p = ld.parts(GEOM)
    w = np.zeros(3)
    w[axis] = 1e-3
    n = np.zeros(LAYOUT.size)
    for m, (i, j) in enumerate(ld.RODS):
        d = np.cross(w, p.b[m] - p.tool)
        for c in range(3):
            n[LAYOUT.index(f"b{i}{j}_{'xyz'[c]}")] = d[c]
    return n


FULL_POSE_NULL = [rod_pair_shift(i, j, c) for i, j in ld.RODS for c in range(3)] + [
    endstop(i) for i in (1, 2, 3)
]
POSITION_NULL = FULL_POSE_NULL + [effector_turn(a) for a in range(3)]


@pytest.fixture(scope="module")
def S60() -> np.ndarray:
    return ld.sensitivity_complete(ld.workspace_joints(GEOM, 60, np.random.default_rng(20)), GEOM)


@pytest.mark.parametrize(
    ("rows", "null", "rank"), [(None, FULL_POSE_NULL, 33), ((0, 1, 2), POSITION_NULL, 30)]
)
def test_structural_rank_and_its_null_directions(
    S60: np.ndarray, rows: tuple[int, ...] | None, null: list[np.ndarray], rank: int
) -> None:
    S = S60 if rows is None else S60[:, list(rows), :]
    for n in null:
        moved = np.einsum("kij,j->ki", S, n)
        single = np.max(np.abs(S * n))
        assert single > 1e-3
        assert np.max(np.abs(moved)) < 1e-9 * single
    N = np.stack(null, axis=1)
    assert np.linalg.matrix_rank(N / np.linalg.norm(N, axis=0)) == len(null)
    idf = analyse_identifiability(global_sensitivity(S60, rows), LAYOUT)
    assert idf.rank == rank == LAYOUT.size - len(null)
    # Not a null direction for positions: the effector turned about its centre moves the nozzle.
    if rows is not None:
        turn = np.zeros(LAYOUT.size)
        p = ld.parts(GEOM)
        for m, (i, j) in enumerate(ld.RODS):
            d = np.cross([1e-3, 0.0, 0.0], p.b[m])
            for c in range(3):
                turn[LAYOUT.index(f"b{i}{j}_{'xyz'[c]}")] = d[c]
        assert np.max(np.abs(np.einsum("kij,j->ki", S, turn))) > 1e-3


@pytest.mark.parametrize("tilt", [False, True])
def test_classical_model_is_fully_identifiable(tilt: bool) -> None:
    q = ld.workspace_joints(GEOM, 60, np.random.default_rng(21))
    S = ldc.sensitivity_classical(q, GEOM, tilt=tilt)
    assert analyse_identifiability(global_sensitivity(S), ldc.classical_layout(tilt)).rank == (
        18 if tilt else 12
    )


# --- compensation and bad input --------------------------------------------------------------------------


def test_compensation_reaches_the_target() -> None:
    rng = np.random.default_rng(22)
    dk = random_errors(rng, 0.5)
    model = LinearDeltaComplete.from_geometry(GEOM)
    x = ld.workspace_targets(GEOM, 40, rng)
    exact = compensate_exact(model, x, dk)
    np.testing.assert_allclose(model.forward_operational(exact, dk), x, rtol=0, atol=1e-9)
    before = np.abs(model.forward_operational(model.inverse_nominal(x), dk) - x).max()
    after = np.abs(model.forward_operational(compensate_approximate(model, x, dk), dk) - x).max()
    assert after < 0.05 * before


def test_out_of_reach_and_bad_input_are_reported() -> None:
    with pytest.raises(PkmcalError, match=r"out of reach of tower [ABC]: the effector would be"):
        ld.inverse_nominal([[0.0, 0.0, 10.0], [400.0, 0.0, 10.0]], GEOM)
    with pytest.raises(PkmcalError, match="target 2"):
        ld.inverse_joints([[0.0, 0.0, 10.0], [0.0, 400.0, 10.0]], GEOM)
    with pytest.raises(PkmcalError, match="have no effector position"):
        ld.forward_pose([[0.0, 0.0, 900.0]], GEOM)
    with pytest.raises(PkmcalError, match="non-finite"):
        ld.inverse_nominal([[0.0, np.nan, 10.0]], GEOM)
    with pytest.raises(PkmcalError, match=r"must have shape \(54,\)"):
        ld.forward_pose([[300.0, 300.0, 300.0]], GEOM, np.zeros((2, 54)))
    with pytest.raises(PkmcalError, match="54 entries"):
        ld.forward_pose([[300.0, 300.0, 300.0]], GEOM, np.zeros(51))
    with pytest.raises(PkmcalError, match="LinearDeltaGeometry"):
        ld.forward_pose([[300.0, 300.0, 300.0]], object())  # type: ignore[arg-type]


@pytest.mark.parametrize("tcp", [(0.0, 0.0, -30.0), (8.0, -5.0, -40.0)])
def test_closed_form_first_order_compensation_is_the_papers(tcp: tuple[float, float, float]) -> None:
    geom = ld.LinearDeltaGeometry(tcp=tcp)
    rng = np.random.default_rng(23)
    dk = random_errors(rng)
    x = ld.workspace_targets(geom, 300, rng)
    generic = compensate_approximate(LinearDeltaComplete.from_geometry(geom), x, dk)
    np.testing.assert_allclose(ld.compensate_first_order(x, geom, dk), generic, rtol=0, atol=1e-10)
    assert np.abs(generic - ld.inverse_nominal(x, geom)).max() > 0.1


def test_blocks_of_the_batched_paths(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(24)
    dk = random_errors(rng)
    x = ld.workspace_targets(GEOM, 40, rng)
    whole_q, whole_c = ld.inverse_nominal(x, GEOM), ld.compensate_first_order(x, GEOM, dk)
    monkeypatch.setattr(ld, "COMPENSATION_BLOCK", 7)
    np.testing.assert_array_equal(ld.inverse_nominal(x, GEOM), whole_q)
    np.testing.assert_array_equal(ld.compensate_first_order(x, GEOM, dk), whole_c)
    x[23] = [0.0, -400.0, 10.0]
    for f in (lambda: ld.inverse_nominal(x, GEOM), lambda: ld.compensate_first_order(x, GEOM, dk)):
        with pytest.raises(PkmcalError, match=r"^target 24 \(x = \[0.0, -400.0, 10.0\] mm\) is out of reach"):
            f()


@settings(max_examples=40, deadline=None)
@given(
    n=st.integers(1, 9),
    seed=st.integers(0, 2**32 - 1),
    tilt=st.booleans(),
    size=st.floats(0.0, 3.0),
)
def test_property_forward_inverse_and_batches(n: int, seed: int, tilt: bool, size: float) -> None:
    rng = np.random.default_rng(seed)
    x = ld.workspace_targets(GEOM, n, rng)
    dk = random_errors(rng, size)
    inv = ld.inverse_joints(x, GEOM, dk)
    assert np.max(np.abs(ld.rod_closure(inv.q, inv, GEOM, dk))) < 1e-10
    np.testing.assert_allclose(ld.forward_pose(inv.q, GEOM, dk).tcp, x, rtol=0, atol=1e-9)
    dk_s = ldc.classical_from_complete(GEOM, dk, tilt=tilt)
    q_s = ldc.inverse_classical(x, GEOM, dk_s, tilt=tilt)
    np.testing.assert_allclose(ldc.forward_classical(q_s, GEOM, dk_s, tilt=tilt), x, rtol=0, atol=1e-9)
    k = int(rng.integers(n))
    np.testing.assert_allclose(
        ld.inverse_nominal(x, GEOM)[k], ld.inverse_nominal(x[k : k + 1], GEOM)[0], atol=0
    )
    np.testing.assert_allclose(
        ld.compensate_first_order(x, GEOM, dk)[k],
        ld.compensate_first_order(x[k : k + 1], GEOM, dk)[0],
        atol=0,
    )
