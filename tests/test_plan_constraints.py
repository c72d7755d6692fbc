"""The tracker's line of sight in pkmcal plan (issue 12): incidence angles by hand, the pool it leaves."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import pkmcal
from pkmcal.cli import app
from pkmcal.errors import PkmcalError
from pkmcal.planning import LineOfSight, Measured, incidence_angles, prepare
from pkmcal.planning.constraints import aimed_normal, line_of_sight_mask, reflector_points
from pkmcal.robots import as_model

ROOT = Path(__file__).resolve().parents[1]
IRB = ROOT / "examples" / "irb360.toml"
KIT = ROOT / "examples" / "kit_printer.toml"
SIGMA = (0.01, math.radians(0.002))
#: The rotary Delta at q = 0 (docs/conventions.md): plate centre sqrt(L_B^2 - (R + L_A - r)^2) below the
#: base, the TCP 100 mm below it.
PLATE_Z = -math.sqrt(1105.93**2 - (200.0 + 500.0 - 48.02) ** 2)
TCP_Z = PLATE_Z - 100.0


@pytest.fixture(scope="module")
def irb():
    return as_model(pkmcal.load_robot(IRB), "complete")


def test_incidence_by_hand_at_the_home_pose(irb):
    q = np.zeros((1, 3))
    np.testing.assert_allclose(irb.forward_operational(q)[0], [0, 0, TCP_Z], atol=1e-6)
    tcp = reflector_points(irb)
    down = [0.0, 0.0, -1.0]
    cases = (
        ([1000.0, 0.0, TCP_Z - 1000.0], down, 45.0),  # 45 deg below and beside
        ([0.0, 0.0, TCP_Z - 500.0], down, 0.0),  # straight below
        ([0.0, 0.0, TCP_Z - 500.0], [1.0, 0.0, 0.0], 90.0),  # reflector facing sideways
        ([0.0, 2000.0, TCP_Z + 2000.0 * math.sqrt(3.0)], [0.0, 0.0, 2.0], 30.0),  # normal not unit
    )
    for tracker, normal, deg in cases:
        theta = incidence_angles(irb, q, tracker, normal, tcp)
        assert theta.shape == (1, 1)
        assert math.degrees(theta[0, 0]) == pytest.approx(deg, abs=1e-9), (tracker, normal)


def test_incidence_of_plate_targets_by_hand(irb):
    """A target at (48.02, 0, 0) of the plate frame is at (48.02, 0, plate z) at q = 0 (the plate does not
    turn), a second one at (0, 48.02, 0); the tracker 30 deg off the first's downward normal, along x."""
    q = np.zeros((1, 3))
    pts = np.array([[48.02, 0.0, 0.0], [0.0, 48.02, 0.0]])
    tracker = np.array([48.02 + 300.0, 0.0, PLATE_Z - 300.0 * math.sqrt(3.0)])
    theta = np.degrees(incidence_angles(irb, q, tracker, [0, 0, -1], pts)[0])
    d2 = tracker - [0.0, 48.02, PLATE_Z]
    assert theta[0] == pytest.approx(30.0, abs=1e-9)
    assert theta[1] == pytest.approx(math.degrees(math.acos(-d2[2] / np.linalg.norm(d2))), abs=1e-9)
    # Both must be seen: a limit between the two angles removes the pose, one above both keeps it.
    assert theta[1] > theta[0] + 1.0  # about 34.1 deg
    for limit, kept in ((0.5 * (theta[0] + theta[1]), False), (theta[1] + 0.5, True)):
        normal = np.array([0, 0, -1.0])
        mask, _ = line_of_sight_mask(irb, q, LineOfSight(tracker, math.radians(limit), normal), pts)
        assert bool(mask[0]) is kept, limit


def test_linear_delta_sideways_tracker():
    model = as_model(pkmcal.load_robot(KIT), "complete")
    q = model.workspace_joints(5, np.random.default_rng(0))
    tcp = model.forward_operational(q)
    pts = reflector_points(model)
    for k in range(5):
        tracker = tcp[k] + [0.0, 800.0, 0.0]
        side = incidence_angles(model, q[k : k + 1], tracker, [0, 1, 0], pts)
        below = incidence_angles(model, q[k : k + 1], tracker, [0, 0, -1], pts)
        assert math.degrees(side[0, 0]) == pytest.approx(0.0, abs=1e-6)
        assert math.degrees(below[0, 0]) == pytest.approx(90.0, abs=1e-6)


def test_aimed_normal_points_at_the_tracker_from_the_middle(irb):
    q = irb.workspace_joints(200, np.random.default_rng(3))
    tracker = np.array([1500.0, -500.0, -2500.0])
    n = aimed_normal(irb, q, tracker, reflector_points(irb))
    tcp = irb.forward_operational(q)
    k = int(np.argmin(np.linalg.norm(tcp - tcp.mean(axis=0), axis=1)))
    theta = incidence_angles(irb, q[k : k + 1], tracker, n, reflector_points(irb))
    assert theta[0, 0] == pytest.approx(0.0, abs=1e-6)
    assert n[2] < -0.5  # a floor tracker below the plate: the normal points down


def test_prepare_removes_what_the_tracker_does_not_see(irb):
    tracker = np.array([0.0, 0.0, TCP_Z - 600.0])  # close below: the pool's edge is seen obliquely
    sight = LineOfSight(tracker, math.radians(25.0), np.array([0.0, 0.0, -1.0]))
    kw = {"candidates": 300, "region_poses": 30}
    pb = prepare(irb, Measured("full", *SIGMA), rng=np.random.default_rng(4), line_of_sight=sight, **kw)
    every = prepare(irb, Measured("full", *SIGMA), rng=np.random.default_rng(4), **kw)
    theta = np.degrees(incidence_angles(irb, every.q, tracker, [0, 0, -1], reflector_points(irb)))[:, 0]
    assert 0 < pb.removed_by_line_of_sight == int(np.count_nonzero(theta > 25.0)) < 300
    np.testing.assert_array_equal(pb.q, every.q[theta <= 25.0])
    assert pb.blocks.shape[0] == pb.q.shape[0] == 300 - pb.removed_by_line_of_sight
    with pytest.raises(PkmcalError, match="sees none of the 300 candidate poses"):
        prepare(
            irb,
            Measured("full", *SIGMA),
            rng=np.random.default_rng(4),
            line_of_sight=LineOfSight(tracker, math.radians(25.0), np.array([0.0, 0.0, 1.0])),
            **kw,
        )
    with pytest.raises(PkmcalError, match="heights are touched"):
        prepare(irb, Measured("heights", *SIGMA, surface_mm=-1000.0), line_of_sight=sight, **kw)


def test_plan_command_line_of_sight(tmp_path):
    out = tmp_path / "p.csv"
    runner = CliRunner()
    base = ["plan", "--robot", str(IRB), "--out", str(out), "--candidates", "300", "--region-poses", "40"]
    tracker = f"0,0,{TCP_Z - 600.0}"
    res = runner.invoke(app, [*base, "--poses", "10", "--tracker", tracker, "--max-incidence-deg", "25",
                              "--reflector-normal", "0,0,-1"])  # fmt: skip
    assert res.exit_code == 0, res.output
    los = json.loads((tmp_path / "p.json").read_text())["line_of_sight"]
    assert los["removed"] > 0 and los["removed"] + los["kept"] == 300 and los["normal_given"]
    assert los["reflector_normal"] == [0.0, 0.0, -1.0] and los["max_incidence_deg"] == pytest.approx(25.0)
    assert f"{los['removed']} of 300 candidates removed" in res.output.replace("\n", " ")
    for extra, words in (
        (["--max-incidence-deg", "20"], "goes with --tracker"),
        (["--reflector-normal", "0,0,1"], "goes with --tracker"),
        (["--tracker", "1,2"], "--tracker must be three numbers"),
        (["--tracker", tracker, "--max-incidence-deg", "95"], "(0, 90]"),
        (["--tracker", tracker, "--reflector-normal", "0,0,0"], "must not be 0,0,0"),
        (["--tracker", tracker, "--reflector-normal", "0,0,1"], "sees none"),
    ):
        out.unlink(missing_ok=True)
        res = runner.invoke(app, [*base, "--poses", "10", *extra])
        assert res.exit_code != 0 and words in str(res.exception) + res.output, (extra, res.output)
        assert not out.exists()
