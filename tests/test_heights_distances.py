"""Identification from heights and distances, alone or with poses (issue 11, section 1)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import pkmcal
from pkmcal import robots
from pkmcal.data import Distances, Heights, combine_measurements
from pkmcal.errors import PkmcalError
from pkmcal.identification.linear import LINEAR_RANK_TOL, analyse_identifiability
from pkmcal.identification.problem import BED_LAYOUT, Problem
from pkmcal.identification.workflow import Validation
from pkmcal.io.calibration_file import read_calibration, write_calibration
from pkmcal.io.measurements import write_heights
from pkmcal.robots.base import RobotModel
from pkmcal.simulation import random_errors, simulate_measurements

ROOT = Path(__file__).resolve().parents[1]
PRINTER = ROOT / "examples" / "kit_printer.toml"
NONE = Validation("none", 0)


@pytest.fixture(scope="module")
def printer() -> pkmcal.robots.base.Robot:
    return pkmcal.load_robot(PRINTER)


def _bed_points(rng: np.random.Generator, n: int, radius: float = 110.0) -> np.ndarray:
    """``n`` nozzle positions on the bed plane z = 0, spread over a disc (mm)."""
    r = radius * np.sqrt(rng.uniform(0.0, 1.0, n))
    a = rng.uniform(0.0, 2 * np.pi, n)
    return np.column_stack([r * np.cos(a), r * np.sin(a), np.zeros(n)])


def _probe(real: RobotModel, dk: np.ndarray, x: np.ndarray, bed: np.ndarray | None = None) -> Heights:
    """Joints at which the real printer's nozzle touches the (tilted) bed above ``x, y``; z in the file 0.

    With ``bed = [bed_z, tilt_x, tilt_y]`` (mm, rad) the nozzle is on the surface of the documented plane.
    """
    pts = x.copy()
    if bed is not None:
        pts[:, 2] = bed[0] + np.tan(bed[1]) * pts[:, 1] - np.tan(bed[2]) * pts[:, 0]
    return Heights(q=real.inverse_joints(pts, dk), z=np.zeros(len(x)), source="heights.csv")


def _pairs(real: RobotModel, dk: np.ndarray, rng: np.random.Generator, n: int) -> Distances:
    def points() -> np.ndarray:
        return np.column_stack([rng.uniform(-80, 80, (n, 2)), rng.uniform(5.0, 150.0, n)])

    qa, qb = real.inverse_joints(points(), dk), real.inverse_joints(points(), dk)
    d = np.linalg.norm(real.forward_operational(qa, dk) - real.forward_operational(qb, dk), axis=1)
    return Distances(q_a=qa, q_b=qb, distance=d, source="distances.csv")


# ------------------------------------------------------------------------------ Jacobian and residual
@pytest.mark.parametrize("model", ["complete", "classical"])
def test_height_and_distance_rows_match_finite_differences(printer: object, model: str) -> None:
    real = robots.model_of(printer, model)
    rng = np.random.default_rng(3)
    dk = random_errors(real.layout, 0.1, 0.05, rng)
    q = real.workspace_joints(8, rng)
    m = combine_measurements(
        None,
        Heights(q=q[:4], z=rng.normal(size=4)),
        Distances(q_a=q[4:6], q_b=q[6:8], distance=np.full(2, 50.0)),
        real.joints,
    )
    P = Problem(printer, m, model, False, None, False, 0.01, 1e-4, bed="plane")
    theta = np.concatenate([dk, [0.1, 0.01, -0.02]])
    J = P.jacobian(theta)
    assert J.shape == (6, real.layout.size + 3)
    eps = 1e-6
    fd = np.empty_like(J)
    for j in range(theta.size):
        e = np.zeros_like(theta)
        e[j] = eps
        fd[:, j] = -(P.residual(theta + e) - P.residual(theta - e)) / (2 * eps)
    np.testing.assert_allclose(J, fd, atol=1e-6 * np.abs(J).max())


def test_height_residual_is_the_documented_plane(printer: object) -> None:
    """z_surface(x, y) = z + bed_z + tan(tilt_x) y - tan(tilt_y) x; the row is z_surface - z_tcp."""
    nominal = robots.model_of(printer, "classical")
    x = np.array([[50.0, 20.0, 3.0], [-40.0, 60.0, 1.0]])
    q = nominal.inverse_joints(x)
    m = combine_measurements(None, Heights(q=q, z=np.array([0.5, -0.25])), None, nominal.joints)
    P = Problem(printer, m, "classical", False, None, False, 0.01, 1e-4, bed="plane")
    bed = np.array([0.2, 0.01, -0.03])
    r = P.residual(np.concatenate([np.zeros(12), bed]))
    surface = np.array([0.5, -0.25]) + bed[0] + np.tan(bed[1]) * x[:, 1] - np.tan(bed[2]) * x[:, 0]
    np.testing.assert_allclose(r, surface - x[:, 2], atol=1e-9)
    assert P.layout.names[-3:] == BED_LAYOUT.names


# ------------------------------------------------------------------------------------------ heights
def test_heights_alone_classical_recover_what_they_see(printer: object) -> None:
    """Noise-free probing of a classical printer: the fit leaves ~0 and predicts every other probe point."""
    real = robots.model_of(printer, "classical")
    rng = np.random.default_rng(11)
    dk = random_errors(real.layout, 0.3, 0.2, rng)
    heights = _probe(real, dk, _bed_points(rng, 60))
    m = combine_measurements(None, heights, None, real.joints)
    # The model's own reach: the robot file's values are not taken as known (config_priors, tested in
    # tests/test_config_priors.py), the rods are free.
    cal = pkmcal.identify(printer, m, model="classical", sigma_mm=1e-4, validation=NONE, config_priors=False)
    rec = cal.record
    assert rec.measurement.measured == "none" and rec.measurement.n_heights == 60
    assert rec.identifiability.rank + len(rec.identifiability.poorly_determined) == 9
    assert rec.residuals.after.height_rms_mm is not None and rec.residuals.after.height_rms_mm < 1e-6
    assert rec.residuals.after.position_rms_mm is None
    # What heights see: the nozzle height anywhere on the bed, at the real joints of other points.
    q_new = real.inverse_joints(_bed_points(rng, 30), dk)
    z_ident = real.forward_operational(q_new, cal.dk)[:, 2]
    np.testing.assert_allclose(z_ident, 0.0, atol=1e-5)
    # What they cannot see: the xy placement (the fit is not the truth).
    assert (
        np.abs(
            real.forward_operational(q_new, cal.dk)[:, :2] - real.forward_operational(q_new, dk)[:, :2]
        ).max()
        > 1e-3
    )


def _ranks(printer: object, model: str, bed: str = "none") -> dict[str, int]:
    """Structural ranks (nominal printer) of the free columns for each mix: 60 heights on the bed, 30
    distances, 60 positions."""
    nominal = robots.model_of(printer, model)
    rng = np.random.default_rng(0)
    H = _probe(nominal, np.zeros(nominal.layout.size), _bed_points(rng, 60))
    D = _pairs(nominal, np.zeros(nominal.layout.size), rng, 30)
    P = simulate_measurements(printer, np.zeros(nominal.layout.size), nominal.workspace_joints(60, rng), 0, 0,
                              rng, model=model, position_only=True)  # fmt: skip
    mixes = {
        "heights": combine_measurements(None, H, None, nominal.joints),
        "heights+distances": combine_measurements(None, H, D, nominal.joints),
        "distances": combine_measurements(None, None, D, nominal.joints),
        "positions+heights": combine_measurements(P, H, None),
    }
    out = {}
    for name, m in mixes.items():
        if bed == "plane" and m.heights is None:
            continue
        prob = Problem(printer, m, model, False, None, False, 0.01, 1e-4, bed=bed)
        sig, _, _ = prob.rows()
        J = prob.jacobian(np.zeros(prob.layout.size))
        out[name] = analyse_identifiability(J, prob.layout, sig, tol=LINEAR_RANK_TOL, combinations=False).rank
    return out


@pytest.mark.parametrize(
    ("model", "bed", "expected"),
    [
        (
            "classical",
            "none",
            {"heights": 9, "heights+distances": 9, "distances": 8, "positions+heights": 12},
        ),
        ("classical", "plane", {"heights": 11, "heights+distances": 11, "positions+heights": 15}),
        (
            "classical-tilt",
            "none",
            {"heights": 15, "heights+distances": 15, "distances": 12, "positions+heights": 18},
        ),
        (
            "complete",
            "none",
            {"heights": 26, "heights+distances": 27, "distances": 24, "positions+heights": 30},
        ),
        ("complete", "plane", {"heights": 26, "heights+distances": 27, "positions+heights": 33}),
    ],
)
def test_structural_ranks_of_each_mix(
    printer: object, model: str, bed: str, expected: dict[str, int]
) -> None:
    """The ranks docs/measurement-types.md tabulates (free columns: the model's errors, and the bed's)."""
    assert _ranks(printer, model, bed) == expected


def test_distances_add_the_rod_lengths(printer: object) -> None:
    """Heights alone see the rods only weakly (one direction held at 0.01 mm noise); distances make every
    direction well determined and the rods' std several times smaller."""
    real = robots.model_of(printer, "classical")
    rng = np.random.default_rng(11)
    dk = random_errors(real.layout, 0.3, 0.2, rng)
    H = _probe(real, dk, _bed_points(rng, 60))
    D = _pairs(real, dk, rng, 20)
    alone = pkmcal.identify(printer, combine_measurements(None, H, None, real.joints), model="classical",
                            validation=NONE, config_priors=False).record  # fmt: skip
    both = pkmcal.identify(printer, combine_measurements(None, H, D, real.joints), model="classical",
                           validation=NONE, config_priors=False).record  # fmt: skip
    assert alone.identifiability.rank == 8 and len(alone.identifiability.held or ()) == 1
    assert both.identifiability.rank == 9 and not both.identifiability.held
    assert both.measurement.n_distances == 20
    for i in (1, 2, 3):
        a, b = alone.parameter(f"rod{i}"), both.parameter(f"rod{i}")
        assert a.std is not None and b.std is not None and b.std < a.std / 2
        assert abs(b.value - dk[real.layout.index(f"rod{i}")]) < 1e-6  # noise-free data


# ---------------------------------------------------------------------------------------- bed plane
def _tilted(printer: object, model: str, seed: int = 4, n: int = 60, noise: float = 0.0):  # type: ignore[no-untyped-def]
    real = robots.model_of(printer, model)
    rng = np.random.default_rng(seed)
    dk = random_errors(real.layout, 0.1, 0.05, rng)
    bed = np.array([0.15, np.radians(0.1), np.radians(-0.08)])
    H = _probe(real, dk, _bed_points(rng, n), bed)
    H = Heights(q=H.q, z=H.z + rng.normal(size=n) * noise, source=H.source)
    P = simulate_measurements(printer, dk, real.workspace_joints(30, rng), noise, 0.0, rng, model=model,
                              position_only=True)  # fmt: skip
    return real, dk, bed, combine_measurements(P, H, None)


def test_bed_plane_recovered_when_tilted(printer: object) -> None:
    _, _, bed, m = _tilted(printer, "classical")
    rec = pkmcal.identify(printer, m, model="classical", bed="plane", sigma_mm=1e-3, validation=NONE,
                          config_priors=False).record  # fmt: skip
    assert rec.bed is not None and rec.bed.surface.startswith("z_surface(x, y) = z + bed_z")
    got = {p.name: p for p in rec.bed.parameters}
    assert got["bed_z"].unit == "mm" and got["bed_tilt_x"].unit == "deg"
    np.testing.assert_allclose(got["bed_z"].value, bed[0], atol=1e-6)
    np.testing.assert_allclose(got["bed_tilt_x"].value, np.degrees(bed[1]), atol=1e-6)
    np.testing.assert_allclose(got["bed_tilt_y"].value, np.degrees(bed[2]), atol=1e-6)
    assert rec.parameter("bed_tilt_y") is got["bed_tilt_y"]
    assert "bed-tilted" not in {w.code for w in rec.warnings or ()}
    # Fixed by name, in degrees: the fit is then worse (the geometry absorbs what it can of the tilt).
    fixed = pkmcal.identify(printer, m, model="classical", bed="plane", sigma_mm=1e-3, validation=NONE,
                            fix={"bed_tilt_x": 0.0}, config_priors=False).record  # fmt: skip
    assert fixed.bed is not None and fixed.bed.parameters[1].status == "fixed"
    assert fixed.sigma0 > 10 * max(rec.sigma0, 1e-3)


def test_tilted_bed_warned_without_the_plane(printer: object) -> None:
    _, _, _, m = _tilted(printer, "classical", noise=0.005)
    rec = pkmcal.identify(printer, m, model="classical", sigma_mm=0.005, validation=NONE).record
    warned = {w.code: w.message for w in rec.warnings or ()}
    assert "bed-tilted" in warned and "--bed plane" in warned["bed-tilted"]
    assert "bed_tilt_x = 0.1" in warned["bed-tilted"] or "bed_tilt_y = -0.08" in warned["bed-tilted"]
    planed = pkmcal.identify(
        printer, m, model="classical", sigma_mm=0.005, bed="plane", validation=NONE
    ).record
    assert "bed-tilted" not in {w.code for w in planed.warnings or ()}
    # A level bed is not warned about.
    real2 = robots.model_of(printer, "classical")
    rng = np.random.default_rng(9)
    dk2 = random_errors(real2.layout, 0.1, 0.05, rng)
    H = _probe(real2, dk2, _bed_points(rng, 60))
    H = Heights(q=H.q, z=rng.normal(size=60) * 0.005)
    level = pkmcal.identify(printer, combine_measurements(None, H, None, real2.joints), model="classical",
                            sigma_mm=0.005, validation=NONE).record  # fmt: skip
    assert "bed-tilted" not in {w.code for w in level.warnings or ()}


# ------------------------------------------------------------------------------ outliers, validation
def test_outliers_and_validation_count_observations(printer: object) -> None:
    real = robots.model_of(printer, "classical")
    rng = np.random.default_rng(21)
    dk = random_errors(real.layout, 0.1, 0.05, rng)
    H = _probe(real, dk, _bed_points(rng, 50))
    z = H.z + rng.normal(size=50) * 0.005
    z[7] += 0.2  # a blunder: 40 sigma
    H = Heights(q=H.q, z=z, labels=tuple(f"p{k}" for k in range(50)), source="heights.csv")
    D = _pairs(real, dk, rng, 15)
    D = Distances(q_a=D.q_a, q_b=D.q_b, distance=D.distance + rng.normal(size=15) * 0.005)
    m = combine_measurements(None, H, D, real.joints)
    rec = pkmcal.identify(printer, m, model="classical", sigma_mm=0.005, outliers="drop").record
    assert rec.flagged_poses == ("height p7",)
    assert rec.validation.scores is not None
    per = rec.validation.scores.per_point
    assert per is not None and len(per.poses) == 64  # every kept observation scored once
    assert {p.split()[0] for p in per.poses} == {"height", "distance"}
    assert 0.6 < rec.validation.scores.ratio < 1.5
    labels = rec.pose_residuals.labels  # the fit's observations: the dropped one is left out
    assert labels[:1] == ("height p0",) and len(labels) == 64 and "height p7" not in labels


# ------------------------------------------------------------------------------- refusals and file
def test_refusals(printer: object) -> None:
    real = robots.model_of(printer, "classical")
    rng = np.random.default_rng(1)
    H = _probe(real, np.zeros(12), _bed_points(rng, 20))
    m = combine_measurements(None, H, None, real.joints)
    with pytest.raises(
        PkmcalError, match=r"heights are measured in the robot's base frame .* cannot be used"
    ):
        pkmcal.identify(printer, m, model="classical", frame="tracker")
    P = simulate_measurements(printer, np.zeros(12), real.workspace_joints(10, rng), 0, 0, rng,
                              model="classical")  # fmt: skip
    with pytest.raises(PkmcalError, match=r"--bed plane needs heights"):
        pkmcal.identify(printer, P, model="classical", bed="plane")
    with pytest.raises(PkmcalError, match=r"the height noise must be > 0 mm"):
        pkmcal.identify(printer, m, model="classical", sigma_height_mm=0.0)
    few = combine_measurements(None, H.subset(np.arange(5)), None, real.joints)
    with pytest.raises(PkmcalError, match=r"too few measurements: 5 equations"):
        pkmcal.identify(printer, few, model="classical", validation=NONE)
    with pytest.raises(PkmcalError, match=r"no measurements"):
        combine_measurements(None, None, None)
    with pytest.raises(PkmcalError, match=r"unknown parameter 'bed_z'"):
        pkmcal.identify(printer, m, model="classical", fix={"bed_z": 0.0})


def test_calibration_file_round_trip_with_heights_distances_and_bed(printer: object) -> None:
    real, dk, _, m = _tilted(printer, "classical", noise=0.005)
    D = _pairs(real, dk, np.random.default_rng(2), 10)
    m = combine_measurements(replace_heights(m), m.heights, D)
    rec = pkmcal.identify(printer, m, model="classical", bed="plane", sigma_mm=0.005, sigma_height_mm=0.004,
                          sigma_distance_mm=0.006, validation=Validation("kfold", 3)).record  # fmt: skip
    data = json.loads(json.dumps(write_calibration(rec), allow_nan=False))
    assert data["n_heights"] == 60 and data["n_distances"] == 10 and data["n_poses"] == 30
    assert data["sigma"] == {"mm": 0.005, "deg": 0.002, "height_mm": 0.004, "distance_mm": 0.006}
    assert data["heights"] == "heights.csv" and data["distances"] == "distances.csv"
    assert [p["name"] for p in data["bed"]["parameters"]] == list(BED_LAYOUT.names)
    assert "height_rms_mm" in data["residuals"]["after"] and "distance_rms_mm" in data["residuals"]["after"]
    back = read_calibration(data)
    assert write_calibration(back) == data
    assert back.bed is not None and back.bed.parameters == rec.bed.parameters  # type: ignore[union-attr]
    # Compensation reads the geometry only: the bed is not a robot parameter.
    assert all(not p["name"].startswith("bed_") for p in data["parameters"])


def replace_heights(m: pkmcal.Measurements) -> pkmcal.Measurements:
    """The poses of ``m`` without its heights and distances."""
    from dataclasses import replace

    return replace(m, heights=None, distances=None)


def test_cli_identify_from_heights(tmp_path: Path, printer: object) -> None:
    from typer.testing import CliRunner

    from pkmcal.cli import app

    real = robots.model_of(printer, "classical")
    rng = np.random.default_rng(5)
    dk = random_errors(real.layout, 0.1, 0.05, rng)
    H = _probe(real, dk, _bed_points(rng, 40))
    write_heights(tmp_path / "h.csv", Heights(q=H.q, z=H.z + rng.normal(size=40) * 0.01), real.joints)
    out = tmp_path / "c.json"
    runner = CliRunner()
    args = ["identify", "--robot", str(PRINTER), "--heights", str(tmp_path / "h.csv"), "--model", "classical"]
    res = runner.invoke(app, [*args, "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "no poses, 40 heights: rank" in res.output and "height RMS" in res.output
    data = json.loads(out.read_text())
    assert (
        data["measured"] == "none" and data["n_heights"] == 40 and data["heights"] == str(tmp_path / "h.csv")
    )
    assert write_calibration(read_calibration(data)) == data  # no poses: no position statistics either
    assert "position_rms_mm" not in data["residuals"]["after"]
    res = runner.invoke(app, ["identify", "--robot", str(PRINTER), "--out", str(tmp_path / "d.json")])
    # main() turns the PkmcalError into exit code 2 with its message.
    assert isinstance(res.exception, PkmcalError)
    assert "give --measurements (poses), --heights or --distances" in str(res.exception)
    assert not (tmp_path / "d.json").exists()
    res = runner.invoke(
        app, [*args, "--bed", "plane", "--validate", "none", "--out", str(tmp_path / "p.json")]
    )
    assert res.exit_code == 0, res.output
    assert "bed plane (z_surface(x, y) = z + bed_z" in res.output.replace("\n", " ")
    assert [p["name"] for p in json.loads((tmp_path / "p.json").read_text())["bed"]["parameters"]] == list(
        BED_LAYOUT.names
    )


@pytest.mark.benchmark  # about 9 s: the report's workspace figures
def test_report_shows_the_counts_and_the_bed(tmp_path: Path, printer: object) -> None:
    from pkmcal.report import render_report

    _, _, _, m = _tilted(printer, "classical", noise=0.005)
    rec = pkmcal.identify(printer, m, model="classical", bed="plane", sigma_mm=0.005, validation=NONE).record
    html = render_report(rec)
    assert "Bed plane" in html and "30 poses, 60 heights" in html and "height RMS (mm)" in html


def test_rotary_delta_ranks() -> None:
    """docs/measurement-types.md's rotary-Delta rows: heights on the workspace's median plane (60 over a
    disc of 226 mm), 30 distances between well-spread poses."""
    irb = pkmcal.load_robot(ROOT / "examples" / "irb360.toml")
    expected = {"simplified": (20, 20, 21, 18), "complete": (28, 28, 35, 30)}
    for model, want in expected.items():
        nominal = robots.model_of(irb, model)
        rng = np.random.default_rng(0)
        x = _bed_points(rng, 60, radius=226.0)
        x[:, 2] = -1003.0
        H = Heights(q=nominal.inverse_joints(x), z=x[:, 2])
        q = nominal.workspace_joints(60, rng)
        tcp = nominal.forward_operational(q)
        D = Distances(q_a=q[:30], q_b=q[30:], distance=np.linalg.norm(tcp[:30] - tcp[30:], axis=1))
        got = []
        for heights, distances, bed in (
            (H, None, "none"),
            (H, None, "plane"),
            (H, D, "none"),
            (None, D, "none"),
        ):
            m = combine_measurements(None, heights, distances, nominal.joints)
            prob = Problem(irb, m, model, False, None, False, 0.01, 1e-4, bed=bed)
            sig, _, _ = prob.rows()
            J = prob.jacobian(np.zeros(prob.layout.size))
            got.append(
                analyse_identifiability(J, prob.layout, sig, tol=LINEAR_RANK_TOL, combinations=False).rank
            )
        assert tuple(got) == want, model


def test_distances_with_tracker_frame_poses(printer: object) -> None:
    """A distance is the same in every frame: with tracker-frame poses its rows have no frame columns,
    and the fit uses both."""
    from pkmcal.identification.problem import Problem, RigidTransform
    from pkmcal.rotations import rotation_matrix

    real = robots.model_of(printer, "classical")
    rng = np.random.default_rng(7)
    dk = np.zeros(12)
    dk[9:12] = [0.3, -0.2, 0.1]  # rod lengths: what distances see best
    R, t = rotation_matrix(np.array([0.01, -0.02, 0.3])), np.array([500.0, -200.0, 40.0])
    P = simulate_measurements(printer, dk, real.workspace_joints(30, rng), 0, 0, rng, model="classical",
                              position_only=True, tracker_from_base=(R, t))  # fmt: skip
    q = real.workspace_joints(20, rng)
    tcp = real.forward_operational(q, dk)
    D = Distances(q_a=q[:10], q_b=q[10:], distance=np.linalg.norm(tcp[:10] - tcp[10:], axis=1))
    m = combine_measurements(P, None, D, real.joints)
    prob = Problem(printer, m, "classical", False, RigidTransform(), True, 0.01, 1e-4)
    J = prob.jacobian(np.zeros(prob.layout.size))
    assert J.shape[0] == 3 * 30 + 10
    np.testing.assert_array_equal(J[90:, 12:], 0.0)
    assert np.any(J[90:, :12] != 0.0)
    # With the frame from a registration (held), the rods come back exactly from the two together.
    frame = RigidTransform(R=R.T, t=-R.T @ t)
    cal = pkmcal.identify(printer, m, model="classical", frame="tracker", registration=frame, sigma_mm=0.01,
                          config_priors=False)  # fmt: skip
    np.testing.assert_allclose(cal.dk[9:12], dk[9:12], atol=1e-6)
    # Estimated jointly, the frame's rows and the distances' rows still agree (no residual left).
    joint = pkmcal.identify(
        printer, m, model="classical", frame="tracker", sigma_mm=0.01, config_priors=False
    )
    assert joint.record is not None and joint.record.residuals.after.position_rms_mm < 1e-6


def test_cli_only_with_heights_names_no_parameter_the_user_did_not_give(
    tmp_path: Path, printer: object
) -> None:
    """Issue 19: ``--only`` on heights (no bed model) ran the bed-tilt check with the bed's parameters left
    out of the refit, and failed with "unknown parameter 'bed_tilt_x'" listing 8 of the 12 names; an
    unknown name given by the user lists every parameter of the model (and the bed's with --bed plane)."""
    from cli_runner import run_cli

    real = robots.model_of(printer, "classical")
    rng = np.random.default_rng(5)
    dk = random_errors(real.layout, 0.1, 0.05, rng)
    H = _probe(real, dk, _bed_points(rng, 40))
    write_heights(tmp_path / "h.csv", Heights(q=H.q, z=H.z + rng.normal(size=40) * 0.01), real.joints)
    only = "o1,o2,o3,angle1,angle2,radius1,radius2,radius3"
    args = ["identify", "--robot", PRINTER, "--heights", tmp_path / "h.csv", "--model", "classical"]
    res = run_cli(*args, "--only", only, "--out", tmp_path / "c.json", "--validate", "none")
    assert res.returncode == 0, res.stderr
    data = json.loads((tmp_path / "c.json").read_text())
    status = {p["name"]: p["status"] for p in data["parameters"]}
    assert {n for n, s in status.items() if s == "excluded"} == {"rod1", "rod2", "rod3", "angle3"}
    assert "bed_tilt" not in res.stdout + res.stderr
    # A name the model does not have: the error names it and lists all the model's parameters.
    res = run_cli(*args, "--only", "o1,bogus", "--out", tmp_path / "d.json")
    assert res.returncode != 0
    assert "'bogus'" in res.stderr and "bed_tilt" not in res.stderr
    assert all(n in res.stderr for n in real.layout.names)
    res = run_cli(*args, "--bed", "plane", "--only", "o1,bogus", "--out", tmp_path / "d.json")
    assert res.returncode != 0 and all(n in res.stderr for n in (*real.layout.names, *BED_LAYOUT.names))
