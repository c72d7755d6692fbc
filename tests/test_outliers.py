"""Outlier detection on data that can fool it: unequal blunders (masking, swamping), positions only and plate
targets, a wrongly stated noise, and more blunders than the detection may flag (the outlier-fraction cap).

Each case plants blunders of known sizes on known poses and checks the flagged poses (by their labels) and
the limit the detection reports. The fits are first order (the detection's own fit) without validation, to
keep the file fast.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import scipy.stats

from pkmcal import Validation, identify
from pkmcal.data import Measurements
from pkmcal.identification.calibration import random_errors, simulate_measurements, workspace_joints
from pkmcal.identification.outliers import DEFAULT_OUTLIER_THRESHOLD, MAX_OUTLIER_FRACTION
from pkmcal.io.calibration_file import calibration_info
from pkmcal.robots.rotary_delta import complete as delta
from pkmcal.robots.rotary_delta.classical import DeltaGeometry
from pkmcal.rotations import rotation_matrix, rotation_vector

TARGETS = (("T1", (60.0, 0.0, -20.0)), ("T2", (-30.0, 52.0, -20.0)), ("T3", (-30.0, -52.0, -60.0)))
G = DeltaGeometry(targets=TARGETS)
SIGMA_MM, SIGMA_DEG = 0.01, 0.002
NO_VAL = Validation("none")
KINDS = {
    "full pose": {},
    "positions": {"position_only": True},
    "plate targets": {"targets": ("T1", "T2", "T3")},
}


def small_errors(rng: np.random.Generator) -> np.ndarray:
    """0.03 mm / 0.003 deg: the first-order fit of the detection is then exact to well below the noise."""
    return random_errors(delta.COMPLETE_LAYOUT, 0.03, 0.003, rng)


def plant(m: Measurements, poses: list[int], sizes: list[float], rng: np.random.Generator) -> Measurements:
    """Blunders of ``sizes`` mm in random directions on the measured point of ``poses`` (0-based).

    With plate targets the blunder is on the first target of the pose only.
    """
    d = rng.normal(size=(len(poses), 3))
    d *= (np.asarray(sizes) / np.linalg.norm(d, axis=1))[:, None]
    if m.has_targets:
        assert m.target_position is not None and m.target_pose is not None
        pos = m.target_position.copy()
        for k, p in enumerate(poses):
            pos[np.nonzero(m.target_pose == p)[0][0]] += d[k]
        return replace(m, target_position=pos)
    assert m.position is not None
    pos = m.position.copy()
    pos[poses] += d
    return replace(m, position=pos)


def flagged(cal: object) -> set[str]:
    return {o["pose"] for o in calibration_info(cal)["outliers"]["poses"]}  # type: ignore[attr-defined]


def labels(poses: list[int]) -> set[str]:
    return {str(p + 1) for p in poses}


@pytest.mark.parametrize("kind", ["full pose", "plate targets"])
def test_unequal_blunders_are_all_found_and_no_clean_pose_with_them(kind: str) -> None:
    """A 4 mm blunder beside 0.8 and 0.4 mm ones. The big one inflates the first fit's residuals: judged in
    one pass the small ones are masked (measured: first-pass limit 33 sigma, the 0.8 and 0.4 mm poses at
    18-19; plate targets 25 against 22 and 15). The forward search drops the big one first, refits and
    finds the others, and flags no clean pose (no swamping)."""
    rng = np.random.default_rng(31)
    dk = small_errors(rng)
    m = simulate_measurements(G, dk, workspace_joints(G, 40, rng), SIGMA_MM, SIGMA_DEG, rng, **KINDS[kind])
    bad = [3, 17, 29]
    cal = identify(
        G,
        plant(m, bad, [4.0, 0.8, 0.4], rng),
        method="first-order",
        validation=NO_VAL,
        sigma_mm=SIGMA_MM,
        sigma_deg=SIGMA_DEG,
    )
    assert flagged(cal) == labels(bad)
    worst = calibration_info(cal)["outliers"]["poses"][0]
    assert worst["pose"] == "4"  # listed worst first
    assert all(
        o["residual_sigma"] > calibration_info(cal)["outliers"]["limit_sigma"]
        for o in calibration_info(cal)["outliers"]["poses"]
    )


def test_positions_only_blunders_are_found() -> None:
    rng = np.random.default_rng(32)
    dk = small_errors(rng)
    m = simulate_measurements(
        G, dk, workspace_joints(G, 100, rng), SIGMA_MM, SIGMA_DEG, rng, position_only=True
    )
    bad = [10, 50, 90]
    cal = identify(
        G, plant(m, bad, [2.0, 0.5, 0.3], rng), method="first-order", validation=NO_VAL, sigma_mm=SIGMA_MM
    )
    assert flagged(cal) == labels(bad)


@pytest.mark.parametrize("seed", range(100, 108))
def test_positions_only_one_big_blunder_in_few_poses_is_found(seed: int) -> None:
    """A 5 mm blunder among 60 positions-only poses. The first-order fit about the nominal robot leaves the
    poorly determined parameters at 10-36 mm and inflates every residual; the second search, linearised about
    the fit without the provisional set, finds it (before that fix: missed with 4 of these 8 seeds)."""
    rng = np.random.default_rng(seed)
    dk = small_errors(rng)
    m = simulate_measurements(
        G, dk, workspace_joints(G, 60, rng), SIGMA_MM, SIGMA_DEG, rng, position_only=True
    )
    pos = m.position.copy()  # type: ignore[union-attr]
    pos[5] += [3.0, 0.0, 4.0]
    cal = identify(G, replace(m, position=pos), method="first-order", validation=NO_VAL, sigma_mm=SIGMA_MM)
    assert flagged(cal) == {"6"}


def test_at_the_cap_the_largest_blunders_are_the_ones_flagged() -> None:
    """11 blunders of 1 to 3 mm in 40 poses, where at most 10 (25 %) may be flagged: the forward search takes
    the worst pose first, so the ten largest are flagged and the smallest (1 mm) is the one left.

    The fit is restricted to 9 parameters (rod lengths, joint offsets) and the robot has errors in those
    only, so that 11 blunders in 40 poses do not spoil the first fit beyond recovery.
    """
    only = [f"l{i}{j}" for i in (1, 2, 3) for j in (1, 2)] + [f"beta{i}_z" for i in (1, 2, 3)]
    rng = np.random.default_rng(33)
    dk = np.zeros(delta.COMPLETE_LAYOUT.size)
    idx = [delta.COMPLETE_LAYOUT.index(n) for n in only]
    dk[idx] = small_errors(rng)[idx]
    m = simulate_measurements(G, dk, workspace_joints(G, 40, rng), SIGMA_MM, SIGMA_DEG, rng)
    bad = list(range(2, 35, 3))
    sizes = list(np.linspace(1.0, 3.0, len(bad)))
    rng.shuffle(sizes)
    cal = identify(
        G,
        plant(m, bad, sizes, rng),
        only=only,
        method="first-order",
        validation=NO_VAL,
        sigma_mm=SIGMA_MM,
        sigma_deg=SIGMA_DEG,
    )
    cap = int(MAX_OUTLIER_FRACTION * 40)
    largest = [p for _, p in sorted(zip(sizes, bad, strict=True))][-cap:]
    assert len(flagged(cal)) == cap == 10
    assert flagged(cal) == labels(largest)


def equal_rms_noise(n: int, rows: int, rms: float, rng: np.random.Generator) -> np.ndarray:
    """Standardised noise whose RMS over each pose's ``rows`` rows is exactly ``rms``, shape (n, rows)."""
    z = rng.normal(size=(n, rows))
    return z * (rms / np.sqrt(np.mean(z**2, axis=1)))[:, None]


def test_the_limit_is_relative_to_what_noise_gives_for_six_rows_per_pose() -> None:
    """Full poses (6 rows each) whose standardised noise has the same RMS, 3, on every pose (the stated
    sigma is 3 times too small). The typical residual is the median pose RMS over what pure noise gives for
    an RMS of 6 rows, sqrt(median(chi2_6) / 6) = 0.944; after the fit each pose keeps sqrt(1 - leverage)
    of its RMS (leverage about 42 / 900 here, spread over the poses: measured 0.97-0.99 of it at the median).
    So the limit is 5 x 3 / 0.944 x [0.95, 1.0]. Judged as if 3 rows (0.888) it would be 6.3 % higher.
    """
    rng = np.random.default_rng(34)
    n = 150
    m = simulate_measurements(G, small_errors(rng), workspace_joints(G, n, rng), 0.0, 0.0, rng)
    z = equal_rms_noise(n, 6, 3.0, rng)
    assert m.position is not None and m.rotvec is not None
    pos = m.position + z[:, :3] * SIGMA_MM
    rot = rotation_vector(
        np.einsum(
            "nij,njk->nik", rotation_matrix(z[:, 3:] * np.radians(SIGMA_DEG)), rotation_matrix(m.rotvec)
        )
    )
    cal = identify(
        G,
        replace(m, position=pos, rotvec=rot),
        method="first-order",
        validation=NO_VAL,
        sigma_mm=SIGMA_MM,
        sigma_deg=SIGMA_DEG,
    )
    c6 = np.sqrt(scipy.stats.chi2.median(6) / 6)
    expected = DEFAULT_OUTLIER_THRESHOLD * 3.0 / c6
    assert flagged(cal) == set()
    assert 0.95 * expected < calibration_info(cal)["outliers"]["limit_sigma"] < 1.0 * expected


@pytest.mark.parametrize("factor", [1 / 3, 3.0])
def test_a_wrongly_stated_sigma_neither_hides_blunders_nor_flags_clean_poses(factor: float) -> None:
    """The noise is 3 times the stated sigma, or a third of it. Too small a sigma scales every pose's
    statistic alike, and the limit follows the typical one; too big a sigma leaves the limit at 5 stated
    sigma (never below what noise gives), i.e. 15 true sigma, which blunders of 0.5 mm and more exceed."""
    rng = np.random.default_rng(35)
    m = simulate_measurements(
        G, small_errors(rng), workspace_joints(G, 40, rng), SIGMA_MM / factor, SIGMA_DEG / factor, rng
    )
    bad = [5, 20, 33]
    cal = identify(
        G,
        plant(m, bad, [3.0, 1.0, 0.5], rng),
        method="first-order",
        outliers="drop",
        validation=NO_VAL,
        sigma_mm=SIGMA_MM,
        sigma_deg=SIGMA_DEG,
    )
    assert flagged(cal) == labels(bad)
    # sigma0 of the fit without the blunders estimates the misstatement: sigma0^2 dof / (1/factor)^2 is
    # chi-square with dof = 37 poses x 6 rows - 42 = 180; its 5e-5 and 1 - 5e-5 quantiles bound sigma0
    # (a 1e-4 false-failure window: [0.75, 1.28] of 1/factor).
    dof = calibration_info(cal)["n_equations"] - calibration_info(cal)["rank"]
    lo, hi = np.sqrt(scipy.stats.chi2.ppf([5e-5, 1 - 5e-5], dof) / dof)
    assert lo / factor < calibration_info(cal)["sigma0"] < hi / factor
