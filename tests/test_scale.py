"""Scale: memory linear in the number of poses, blocked computations equal to one batch, progress."""

from __future__ import annotations

import tracemalloc
from dataclasses import replace

import numpy as np
import pytest

import pkmcal.identification.calibration as dc
import pkmcal.identification.problem as dp
import pkmcal.simulation as sim
from pkmcal import Validation, identify
from pkmcal.errors import PkmcalError
from pkmcal.identification.linear import analyse_identifiability, identify_linear, triangular_factor
from pkmcal.identification.nonlinear import identify_nonlinear
from pkmcal.identification.problem import DeltaProblem, RigidTransform
from pkmcal.params import ParameterLayout
from pkmcal.robots.rotary_delta import classical as delta_simplified
from pkmcal.robots.rotary_delta import complete as delta
from pkmcal.robots.rotary_delta import workspace as ws
from pkmcal.robots.rotary_delta.classical import DeltaGeometry

GEOMETRY = DeltaGeometry(targets=(("a", (30.0, 0.0, 0.0)), ("b", (-15.0, 26.0, 0.0))))


def _data(n: int, seed: int = 0, **kw: object) -> tuple[np.ndarray, dc.Measurements]:
    rng = np.random.default_rng(seed)
    dk = dc.random_errors(delta.COMPLETE_LAYOUT, 0.1, 0.05, rng)
    m = dc.simulate_measurements(GEOMETRY, dk, dc.workspace_joints(GEOMETRY, n, rng), 0.01, 0.002, rng, **kw)  # type: ignore[arg-type]
    return dk, m


def test_triangular_factor_keeps_the_inner_products() -> None:
    rng = np.random.default_rng(1)
    A = rng.standard_normal((1000, 7)) * np.array([1e-3, 1.0, 1e3, 1.0, 1.0, 10.0, 1e-2])
    A[:, 4] = A[:, 1] - 2.0 * A[:, 3]  # an exactly dependent column
    w = rng.uniform(0.5, 2.0, 1000)
    y = rng.standard_normal(1000)
    for rows in (16, 333, 5000):
        R = triangular_factor(A, w, rhs=y, chunk_rows=rows)
        assert R.shape == (8, 8)
        assert np.allclose(np.tril(R, -1), 0.0)
        D = np.column_stack([A, y]) * w[:, None]
        G = D.T @ D
        assert np.allclose(R.T @ R, G, rtol=1e-12, atol=1e-12 * np.max(np.abs(G)))
    # The least-squares solution from the factor is that of the weighted problem.
    cols = [0, 1, 2, 3, 5, 6]
    z_ref, *_ = np.linalg.lstsq(A[:, cols] * w[:, None], y * w, rcond=None)
    z, *_ = np.linalg.lstsq(R[:, cols], R[:, 7], rcond=None)
    assert np.allclose(z, z_ref, rtol=1e-10)
    with pytest.raises(PkmcalError, match="non-finite"):
        B = A.copy()
        B[700, 2] = np.inf
        triangular_factor(B, w, chunk_rows=100)


def test_identifiability_from_the_factor_is_the_rank_of_the_matrix() -> None:
    _, m = _data(40)
    p = DeltaProblem(GEOMETRY, m, "complete", True, None, False, 0.01, 1e-4)
    S = p.jacobian(np.zeros(51))
    sig, _, _ = p.rows()
    ident = analyse_identifiability(S, delta.COMPLETE_LAYOUT, sig)
    W = S / sig[:, None]
    Wn = W / np.linalg.norm(W, axis=0)
    sv = np.linalg.svd(Wn, compute_uv=False)
    assert ident.rank == int(np.sum(sv > 1e-8 * sv[0])) == 42
    assert ident.condition_number == pytest.approx(np.linalg.cond(Wn[:, list(ident.base)]), rel=1e-8)


def test_base_does_not_depend_on_the_order_of_the_poses() -> None:
    """Equivalent parameters of the three chains tie exactly: the base must not be left to rounding."""
    _, m = _data(60, seed=5, position_only=True)
    p = DeltaProblem(GEOMETRY, m, "complete", False, None, False, 0.01, 1e-4)
    S, y = p.jacobian(np.zeros(51)), p.residual(np.zeros(51))
    sig, units, _ = p.rows()
    ref = identify_linear(S, y, delta.COMPLETE_LAYOUT, sig, units)
    assert ref.identifiability.rank == 38
    for seed in range(3):
        perm = (np.arange(S.shape[0]).reshape(-1, 3)[np.random.default_rng(seed).permutation(60)]).ravel()
        got = identify_linear(S[perm], y[perm], delta.COMPLETE_LAYOUT, sig[perm], [units[i] for i in perm])
        assert got.identifiability.base == ref.identifiability.base
        assert np.allclose(got.base_values, ref.base_values, rtol=1e-9, atol=0.0)
        assert got.sigma0 == pytest.approx(ref.sigma0, rel=1e-12)


@pytest.mark.parametrize("case", ["full", "targets", "tracker", "simplified"])
def test_jacobian_by_blocks_equals_one_block(case: str, monkeypatch: pytest.MonkeyPatch) -> None:
    kw: dict[str, object] = {"targets": ("a", "b")} if case == "targets" else {}
    if case == "simplified":
        kw = {"position_only": True}
    dk, m = _data(50, **kw)
    if case == "targets":  # rows of a pose need not be together
        perm = np.random.default_rng(2).permutation(m.target_pose.size)  # type: ignore[union-attr]
        m = replace(
            m,
            target_pose=m.target_pose[perm],  # type: ignore[index]
            target_names=tuple(m.target_names[i] for i in perm),
            target_position=m.target_position[perm],  # type: ignore[index]
        )
    p = DeltaProblem(
        GEOMETRY,
        m,
        "simplified" if case == "simplified" else "complete",
        case in ("full", "tracker"),
        RigidTransform(np.eye(3), np.array([1.0, 2.0, 3.0])) if case == "tracker" else None,
        case == "tracker",
        0.01,
        1e-4,
        priors={3: dp.Prior(0.0, 1.0)},
    )
    theta = np.zeros(p.layout.size)
    theta[: p.model_layout.size] = 0.5 * dk[: p.model_layout.size] if case != "simplified" else 0.01
    whole = p.jacobian(theta)
    monkeypatch.setattr(dp, "CHUNK_POSES", 7)
    blocks = p.jacobian(theta)
    assert whole.shape == (p.residual(theta).size, p.layout.size)
    # Equal to rounding (vectorised kernels sum in another order on other batch sizes).
    assert np.max(np.abs(whole - blocks)) <= 1e-14 * np.max(np.abs(whole))
    assert np.count_nonzero(whole[-1]) == 1  # the prior row


def _workspace_joints_loop(geometry: DeltaGeometry, n: int, rng: np.random.Generator) -> np.ndarray:
    """The former per-pose implementation (reference)."""
    lo, hi = np.radians(ws.WORKSPACE_Q_DEG)
    out = np.empty((0, 3))
    while out.shape[0] < n:
        q = rng.uniform(lo, hi, size=(2 * (n - out.shape[0]) + 8, 3))
        ok = np.ones(q.shape[0], dtype=bool)
        for k in range(q.shape[0]):
            try:
                J = delta_simplified.jacobian_simplified(q[k : k + 1], geometry)
                ok[k] = np.linalg.cond(J[0]) < ws.WORKSPACE_COND_MAX
            except PkmcalError:
                ok[k] = False
        out = np.concatenate([out, q[ok]])[:n]
    return out


@pytest.mark.parametrize("geometry", [DeltaGeometry(), DeltaGeometry(arm_length=250.0, rod_length=500.0)])
def test_workspace_joints_batch_equals_loop(geometry: DeltaGeometry, monkeypatch: pytest.MonkeyPatch) -> None:
    ref = _workspace_joints_loop(geometry, 300, np.random.default_rng(4))
    monkeypatch.setattr(ws, "WORKSPACE_BLOCK", 64)
    seen: list[float] = []
    got = ws.workspace_joints(geometry, 300, np.random.default_rng(4), progress=seen.append)
    assert np.array_equal(got, ref)
    assert seen == sorted(seen) and seen[-1] == 1.0 and 0.0 <= seen[0]


def test_workspace_joints_isolates_failing_configurations() -> None:
    # Joints without a forward solution inside a batch: only they are rejected.
    ok = np.zeros(5, dtype=bool)
    q = np.radians(np.array([[0, 0, 0], [10, 10, 10], [41.5, -41.9, 179], [5, -5, 0], [41.5, -41.9, 179]]))
    with pytest.raises(PkmcalError, match="no forward solution"):
        delta_simplified.jacobian_simplified(q[2:3], DeltaGeometry())
    ws._mark_well_conditioned(q, DeltaGeometry(), 0, 5, ok)
    assert ok.tolist() == [True, True, False, True, False]


def test_simulation_by_blocks_equals_one_batch(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(6)
    dk = dc.random_errors(delta.COMPLETE_LAYOUT, 0.1, 0.05, rng)
    q = dc.workspace_joints(GEOMETRY, 40, rng)
    ref = dc.simulate_measurements(GEOMETRY, dk, q, 0.01, 0.002, np.random.default_rng(7))
    sol = delta.forward_complete(q, GEOMETRY, dk)
    monkeypatch.setattr(sim, "SIMULATION_BLOCK", 6)
    seen: list[float] = []
    got = dc.simulate_measurements(
        GEOMETRY, dk, q, 0.01, 0.002, np.random.default_rng(7), progress=seen.append
    )
    assert np.array_equal(got.position, ref.position) and np.array_equal(got.rotvec, ref.rotvec)
    assert np.max(np.abs(got.position - sol.tcp)) < 0.1  # noise of 0.01 mm, not a shifted pose
    assert len(seen) == 7 and seen == sorted(seen) and seen[-1] == 1.0


def test_nonlinear_progress_is_monotone_and_ends_at_one() -> None:
    rng = np.random.default_rng(8)
    x = np.linspace(0.0, 1.0, 200)
    lay = ParameterLayout(names=("a", "b"), units=("mm", "mm"))
    y = 2.0 * np.exp(-1.5 * x) + rng.normal(0.0, 1e-3, x.size)

    def predicted(p: np.ndarray) -> np.ndarray:
        return (2.0 + p[0]) * np.exp(-(1.5 + p[1]) * x)

    def jac(p: np.ndarray) -> np.ndarray:
        e = np.exp(-(1.5 + p[1]) * x)
        return np.column_stack([e, -(2.0 + p[0]) * x * e])

    seen: list[float] = []
    res = identify_nonlinear(
        lambda p: y - predicted(p), jac, lay, np.full(x.size, 1e-3), ("mm",) * x.size, np.array([0.3, -0.2]),
        progress=seen.append,
    )  # fmt: skip
    assert res.convergence is not None
    assert len(seen) >= res.convergence.evaluations
    assert seen == sorted(seen) and seen[-1] == 1.0 and all(0.0 <= s <= 1.0 for s in seen[:-1])
    assert np.allclose(res.dk, [0.0, 0.0], atol=5e-3)


def test_nonlinear_leaves_the_callers_jacobian_alone_unless_owned() -> None:
    rng = np.random.default_rng(10)
    S = rng.standard_normal((120, 4))
    y = S @ np.array([0.5, -1.0, 2.0, 0.1]) + rng.normal(0.0, 0.01, 120)
    lay = ParameterLayout(names=("a", "b", "c", "d"), units=("mm",) * 4)
    keep = S.copy()

    def run(owned: bool) -> np.ndarray:
        res = identify_nonlinear(
            lambda p: y - S @ p, (lambda p: S.copy()) if owned else (lambda p: S), lay, np.full(120, 0.01),
            ("mm",) * 120, np.zeros(4), jacobian_owned=owned,
        )  # fmt: skip
        return res.dk

    shared, owned = run(False), run(True)
    assert np.array_equal(S, keep)
    assert np.allclose(shared, [0.5, -1.0, 2.0, 0.1], atol=0.01)
    assert np.allclose(owned, shared, rtol=1e-12, atol=0.0)


def _identify_peak(n: int, method: str) -> int:
    _, m = _data(n, seed=9)
    tracemalloc.start()
    try:
        identify(GEOMETRY, m, method=method, validation=Validation("none"))  # type: ignore[arg-type]
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


@pytest.mark.benchmark  # memory targets are checked by benchmarks (bench/bench_identify_scale.py), 8 s
def test_identify_memory_grows_linearly() -> None:
    """Four times the poses take about four times the memory (quadratic growth would give 16).

    The whole of ``identify`` (outlier search, first-order and nonlinear fits) without the validation,
    whose folds are the same fits on fewer poses.
    """
    small = 1000
    a, b = _identify_peak(small, "nonlinear"), _identify_peak(4 * small, "nonlinear")
    jacobian_bytes = 4 * small * 6 * 51 * 8
    assert b > jacobian_bytes  # it does hold the (6N x 51) Jacobian
    assert 2.0 < b / a < 5.0
    # Per-pose cost: a few copies of the Jacobian's 2.4 kB per full pose, not tens.
    assert b / (4 * small) < 8 * 6 * 51 * 8


def _rod_problem(n: int, seed: int) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    dk = dc.random_errors(delta.COMPLETE_LAYOUT, 0.3, 0.05, rng)
    q = dc.workspace_joints(GEOMETRY, n, rng)
    p = delta.parts(GEOMETRY, dk)
    A, _ = delta.rod_ends(q, p)
    x0 = delta_simplified.forward_simplified(q, GEOMETRY, delta.virtual_rod_errors(GEOMETRY, dk))
    return A, p.b, p.lengths, p.tool, x0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_compiled_forward_equals_the_numpy_newton(seed: int) -> None:
    from pkmcal.robots import rodplate

    A, b, lengths, tool, x0 = _rod_problem(3000, seed)
    R0 = np.broadcast_to(np.eye(3), (x0.shape[0], 3, 3))
    ref = rodplate.solve_forward(A, b, lengths, tool, x0, R0, compiled=False)
    fast = rodplate.solve_forward(A, b, lengths, tool, x0, R0, compiled=True)
    assert np.array_equal(fast.iterations, ref.iterations)
    assert np.max(np.abs(fast.C - ref.C)) < 1e-11  # both close the rods to 1e-10 mm
    assert np.max(np.abs(fast.R - ref.R)) < 1e-13
    # Every rod length is met to the tolerance by the compiled solution itself.
    B = rodplate.plate_points(fast.C, fast.R, b, tool)
    assert np.max(np.abs(np.linalg.norm(B - A, axis=-1) - lengths)) <= rodplate.DEFAULT_TOL_MM


@pytest.mark.parametrize("case", ["singular", "not converged"])
def test_compiled_forward_reports_failures_as_the_numpy_newton(case: str) -> None:
    from pkmcal.robots import rodplate

    A, b, lengths, tool, x0 = _rod_problem(50, 3)
    R0 = np.broadcast_to(np.eye(3), (x0.shape[0], 3, 3))
    kw: dict[str, int] = {}
    if case == "singular":
        # Pose 8 starts closed with every rod vertical: the rod equations cannot move the plate sideways.
        A = A.copy()
        A[7] = x0[7] + (b - tool) + lengths[:, None] * np.array([0.0, 0.0, 1.0])
    else:
        kw = {"max_iter": 1}
    messages = []
    for compiled in (False, True):
        with pytest.raises(PkmcalError) as err:
            rodplate.solve_forward(A, b, lengths, tool, x0, R0, compiled=compiled, **kw)  # type: ignore[arg-type]
        messages.append(str(err.value))
    assert messages[0] == messages[1]
