"""Each measurement type's noise weights its own rows (issue 19, section 3).

``sigma_height_mm`` weights the height rows and ``sigma_distance_mm`` the distance rows, the poses keep
``sigma_mm``; the a-priori standard deviations of a fit from one type scale with that type's noise; and a
noise given for a type that is not measured changes nothing in the result (library and CLI).
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import pkmcal
from cli_runner import run_cli
from pkmcal import robots
from pkmcal.data import Distances, Heights, combine_measurements
from pkmcal.identification.problem import Problem
from pkmcal.identification.result import CalibrationRecord
from pkmcal.identification.workflow import Validation
from pkmcal.io.calibration_file import write_calibration
from pkmcal.io.measurements import write_heights
from pkmcal.simulation import random_errors, simulate_measurements

ROOT = Path(__file__).resolve().parents[1]
PRINTER = ROOT / "examples" / "kit_printer.toml"
NONE = Validation("none", 0)
#: Three different noises (mm): poses, heights, distances.
SIGMA_MM, SIGMA_HEIGHT_MM, SIGMA_DISTANCE_MM = 0.01, 0.003, 0.007


@pytest.fixture(scope="module")
def data() -> dict[str, Any]:
    """A classical printer with errors: 30 measured positions, 40 bed heights and 25 distances (noisy)."""
    printer = pkmcal.load_robot(PRINTER)
    real = robots.model_of(printer, "classical")
    rng = np.random.default_rng(19)
    dk = random_errors(real.layout, 0.1, 0.05, rng)
    r = 110.0 * np.sqrt(rng.uniform(0.0, 1.0, 40))
    a = rng.uniform(0.0, 2 * np.pi, 40)
    bed = np.column_stack([r * np.cos(a), r * np.sin(a), np.zeros(40)])
    heights = Heights(q=real.inverse_joints(bed, dk), z=rng.normal(size=40) * 0.003, source="heights.csv")

    def points() -> np.ndarray:
        return np.column_stack([rng.uniform(-80, 80, (25, 2)), rng.uniform(5.0, 150.0, 25)])

    qa, qb = real.inverse_joints(points(), dk), real.inverse_joints(points(), dk)
    d = np.linalg.norm(real.forward_operational(qa, dk) - real.forward_operational(qb, dk), axis=1)
    distances = Distances(q_a=qa, q_b=qb, distance=d + rng.normal(size=25) * 0.007, source="distances.csv")
    poses = simulate_measurements(printer, dk, real.workspace_joints(30, rng), 0.01, 0.0, rng,
                                  model="classical", position_only=True)  # fmt: skip
    return {"printer": printer, "real": real, "heights": heights, "distances": distances, "poses": poses}


def _problem(data: dict[str, Any], m: pkmcal.Measurements, **sigmas: float) -> Problem:
    return Problem(data["printer"], m, "classical", False, None, False, SIGMA_MM, 1e-4, **sigmas)


def test_each_noise_weights_its_own_rows(data: dict[str, Any]) -> None:
    """Positions, heights and distances together, three different noises: each row's sigma is its type's,
    and the rows given a type's sigma are the residual rows of that type's measurements."""
    m = combine_measurements(data["poses"], data["heights"], data["distances"])
    prob = _problem(data, m, sigma_height_mm=SIGMA_HEIGHT_MM, sigma_distance_mm=SIGMA_DISTANCE_MM)
    sig, _, owner = prob.rows()
    n_p, n_h, n_d = m.n_poses, m.n_heights, m.n_distances
    assert (n_p, n_h, n_d) == (30, 40, 25)
    # Observations are numbered poses, then heights, then distances (Measurements.observation_labels).
    is_h = (owner >= n_p) & (owner < n_p + n_h)
    is_d = owner >= n_p + n_h
    assert is_h.sum() == n_h and is_d.sum() == n_d and sig.size == 3 * n_p + n_h + n_d
    np.testing.assert_array_equal(sig[is_h], SIGMA_HEIGHT_MM)
    np.testing.assert_array_equal(sig[is_d], SIGMA_DISTANCE_MM)
    np.testing.assert_array_equal(sig[~(is_h | is_d)], SIGMA_MM)
    # The weighted rows are the measurements' own: 1 mm more on every height (distance) moves exactly the
    # rows that carry the height (distance) sigma, by 1 mm.
    theta = np.zeros(prob.layout.size)
    before = prob.residual(theta)
    h, d = data["heights"], data["distances"]
    for moved, rows in (
        (combine_measurements(data["poses"], replace(h, z=h.z + 1.0), d), is_h),
        (combine_measurements(data["poses"], h, replace(d, distance=d.distance + 1.0)), is_d),
    ):
        after = _problem(data, moved, sigma_height_mm=SIGMA_HEIGHT_MM).residual(theta)
        np.testing.assert_allclose(after[rows] - before[rows], 1.0, atol=1e-9)
        np.testing.assert_array_equal(after[~rows], before[~rows])


def _identify(
    data: dict[str, Any], what: str, sigma_mm: float = SIGMA_MM, **sigmas: float
) -> CalibrationRecord:
    """The classical fit from the heights alone or the distances alone."""
    heights = data["heights"] if what == "heights" else None
    distances = data["distances"] if what == "distances" else None
    m = combine_measurements(None, heights, distances, data["real"].joints)
    # config_priors off: a prior row's weight does not scale with the measurement noise.
    cal = pkmcal.identify(
        data["printer"],
        m,
        model="classical",
        sigma_mm=sigma_mm,
        validation=NONE,
        config_priors=False,
        **sigmas,
    )
    assert cal.record is not None
    return cal.record


def _stds(rec: CalibrationRecord) -> dict[str, float]:
    return {p.name: p.std for p in rec.parameters if p.std is not None}


@pytest.mark.parametrize(("what", "own", "other"), [
    ("heights", "sigma_height_mm", "sigma_distance_mm"),
    ("distances", "sigma_distance_mm", "sigma_height_mm"),
])  # fmt: skip
def test_the_std_scales_with_the_measured_types_noise(
    data: dict[str, Any], what: str, own: str, other: str
) -> None:
    """From one type alone, the a-priori standard deviations are proportional to that type's noise (twice
    the noise, twice the std) and do not follow ``sigma_mm``, the poses' noise, or the other type's. Small
    noises: every parameter stays estimated (none held for a std above its limit)."""
    base = _stds(_identify(data, what, **{own: 0.001}))
    double = _stds(_identify(data, what, **{own: 0.002, other: 0.5}))
    assert len(base) >= 8 and base.keys() == double.keys()
    for name, std in base.items():
        assert double[name] == pytest.approx(2 * std, rel=1e-6), name
    # Not given, the type's noise is sigma_mm.
    default = _stds(_identify(data, what, sigma_mm=0.002))
    assert default.keys() == base.keys()
    for name, std in base.items():
        assert default[name] == pytest.approx(2 * std, rel=1e-6), name


@pytest.mark.parametrize(("what", "absent"), [
    ("heights", "sigma_distance_mm"),
    ("distances", "sigma_height_mm"),
])  # fmt: skip
def test_a_noise_for_an_absent_type_changes_nothing(data: dict[str, Any], what: str, absent: str) -> None:
    """A distance noise with heights alone (a height noise with distances alone) leaves the calibration
    bit-identical, the file too (it records the noise of the types measured)."""
    without = write_calibration(_identify(data, what, sigma_mm=0.002))
    given = write_calibration(_identify(data, what, sigma_mm=0.002, **{absent: 0.5}))
    present = "height_mm" if what == "heights" else "distance_mm"
    assert without["sigma"] == {"mm": 0.002, "deg": 0.002, present: 0.002}
    assert json.dumps(given) == json.dumps(without)


def test_cli_sigma_distance_without_distances_changes_nothing(data: dict[str, Any], tmp_path: Path) -> None:
    """``identify --heights ... --sigma-distance-mm``: the same calibration as without the option; and
    ``--sigma-height-mm`` does change it (the option reaches the heights' rows: twice the noise, twice the
    std)."""
    write_heights(tmp_path / "h.csv", data["heights"], data["real"].joints)
    args = ["identify", "--robot", str(PRINTER), "--heights", str(tmp_path / "h.csv"), "--model", "classical",
            "--no-config-priors",
            "--validate", "none", "--sigma-mm", "0.001"]  # fmt: skip
    files = {}
    for name, extra in (
        ("none", []),
        ("distance", ["--sigma-distance-mm", "0.5"]),
        ("height", ["--sigma-height-mm", "0.002"]),
    ):
        out = tmp_path / f"{name}.json"
        res = run_cli(*args, *extra, "--out", out)
        assert res.returncode == 0, res.stderr
        files[name] = json.loads(out.read_text())
    none, distance, height = files["none"], files["distance"], files["height"]
    assert none["sigma"]["height_mm"] == 0.001 and height["sigma"]["height_mm"] == 0.002
    # Bit-identical but for the provenance: the command line and the time it ran.
    provenance = {"command": None, "created": None}
    assert distance["command"] != none["command"]
    assert json.dumps(distance | provenance) == json.dumps(none | provenance)
    std = {p["name"]: p["std"] for p in none["parameters"] if p["std"] is not None}
    std_h = {p["name"]: p["std"] for p in height["parameters"] if p["std"] is not None}
    assert std and std_h.keys() == std.keys()
    for name, s in std.items():
        assert std_h[name] == pytest.approx(2 * s, rel=1e-6), name
