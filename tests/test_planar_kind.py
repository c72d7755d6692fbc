"""The paper's planar mechanism as a registered kind (issue 20): its robot file, its rows, the commands.

The model itself is checked by the conformance suite (tests/robots/test_conformance.py, parametrised over
every kind); here what is the planar kind's own: a pose of 4 rows (the TCP and the plate's angle ``rz``),
a measured orientation used on ``rz`` alone, the example file, and the generic commands on it.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from cli_runner import run_cli
from pkmcal.data import Measurements
from pkmcal.errors import PkmcalError
from pkmcal.identification.linear import analyse_identifiability, triangular_factor
from pkmcal.identification.problem import Problem
from pkmcal.io.robot_file import load_robot
from pkmcal.robots import get_kind
from pkmcal.robots.planar import PlanarGeometry, forward_complete
from pkmcal.rotations import rotation_vector
from pkmcal.simulation import random_errors, simulate_measurements

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "planar.toml"


def test_the_example_file_is_the_papers_mechanism() -> None:
    robot = load_robot(EXAMPLE)
    assert robot.kind == "planar" and robot.geometry == PlanarGeometry()
    assert replace(robot, name="") == get_kind("planar").default_robot()
    np.testing.assert_allclose(robot.tool_vector, [0.0, -200.0, 0.0])


def test_the_pose_is_the_papers_with_the_tool_h() -> None:
    """The paper's C = O_p - h y_p is the tool [0, -h, 0]; the plate's angle is the pose's rz."""
    model = get_kind("planar").model(get_kind("planar").default_robot())
    q = np.radians([[-30.0], [0.0], [20.0]])
    g = PlanarGeometry().perturbed(np.array([0.0, 1.0, 0.0, 3.0, 0.0, -2.0, 0.0, 1.0, -1.0]))
    dk = g.to_vector() - PlanarGeometry().to_vector()
    pose = model.forward_pose(q, dk)
    paper = forward_complete(q[:, 0], g, 200.0)
    np.testing.assert_allclose(pose.tcp[:, :2], np.c_[paper.x, paper.y], atol=1e-9)
    np.testing.assert_allclose(pose.tcp[:, 2], 0.0)
    np.testing.assert_allclose(rotation_vector(pose.R), np.c_[np.zeros((3, 2)), paper.alpha], atol=1e-12)
    assert model.pose_rows == (0, 1, 2, 5) and model.rotation_rows == (5,)
    assert model.operational.names == ("x",)


def test_a_full_pose_gives_four_rows_and_rx_ry_are_not_used() -> None:
    robot = get_kind("planar").default_robot()
    model = get_kind("planar").model(robot)
    rng = np.random.default_rng(3)
    dk = random_errors(model.layout, 0.1, 0.01, rng)
    q = model.workspace_joints(20, rng)
    meas = simulate_measurements(robot, dk, q, 0.01, 0.002, rng)
    assert meas.rotvec is not None
    prob = Problem(robot, meas, "complete", True, None, False, 0.01, np.radians(0.002))
    _, units, _ = prob.rows()
    assert units.count("rad") == 20 and units.count("mm") == 60  # x, y, z and rz per pose
    J = prob.jacobian(np.zeros(prob.layout.size))
    assert J.shape == (80, 9)
    # rx, ry of the measurement (noise, for a plane mechanism) are not used: zeroed, the same fit rows.
    flat = Measurements(q=meas.q, position=meas.position, rotvec=meas.rotvec * [0.0, 0.0, 1.0], source="x")
    r1 = prob.residual(np.zeros(9))
    r2 = Problem(robot, flat, "complete", True, None, False, 0.01, np.radians(0.002)).residual(np.zeros(9))
    np.testing.assert_allclose(r1, r2, rtol=0, atol=1e-8)  # second order in the tilt noise (3.5e-5 rad)


def test_a_priority_cannot_take_a_direction_the_pivoted_qr_finds_dependent() -> None:
    """Away from the nominal geometry the plate tilts and a2x, b2x become faintly visible: in the first-order
    base's order the set of 9 passes the tolerance, though its pivoted QR shows a residual of 2e-9."""
    kind = get_kind("planar")
    model = kind.model(kind.default_robot())
    rng = np.random.default_rng(9)
    dk = random_errors(model.layout, 0.1, 0.01, rng, sigma_ratio=1e-4)
    q = model.workspace_joints(30, rng)
    S = model.sensitivity(q, dk)[:, list(model.pose_rows)]
    w = np.array([1e9, 1e9, 1e9, 1.0 / np.radians(1e-9)])
    W = triangular_factor((S * w[None, :, None]).reshape(-1, 9))
    plain = analyse_identifiability(W, model.layout, tol=1e-8, combinations=False)
    first = ("q0", "a1x", "a2x", "a2y", "l1", "l2")
    ordered = analyse_identifiability(W, model.layout, priority=first, tol=1e-8, combinations=False)
    assert plain.rank == ordered.rank == 8
    assert "a2x" not in ordered.base_names  # the dependent one, though first in the priority


def test_the_commands_run_on_the_example(tmp_path: Path) -> None:
    meas, truth, cal = tmp_path / "m.csv", tmp_path / "t.json", tmp_path / "c.json"
    run_cli("simulate", "--robot", EXAMPLE, "--out", meas, "--truth", truth, "--poses", "30", "--seed", "1")
    assert meas.read_text().splitlines()[0] == "q1,x,y,z,rx,ry,rz"
    res = run_cli("identify", "--robot", EXAMPLE, "--measurements", meas, "--out", cal)
    record = json.loads(cal.read_text())
    assert record["rank"] == 6, res.stdout  # 6 of 9 from full poses at the nominal geometry
    assert record["verdict"].startswith("ok"), record["warnings"]
    targets = tmp_path / "x.csv"
    targets.write_text("x\n-300\n0\n250.5\n")
    joints = tmp_path / "q.csv"
    run_cli("compensate", "--robot", EXAMPLE, "--calibration", cal, "--targets", targets, "--out", joints)
    q = np.loadtxt(joints, delimiter=",", skiprows=1, ndmin=2)
    assert q.shape == (3, 1)
    # The true robot (the simulation's errors) puts the TCP on the targets to the calibration's accuracy.
    model = get_kind("planar").model(load_robot(EXAMPLE))
    true_dk = np.array([p["value"] for p in json.loads(truth.read_text())["parameters"]])
    scale = model.layout.display_scale()
    x = model.forward_operational(np.radians(q), true_dk / scale)
    np.testing.assert_allclose(x[:, 0], [-300.0, 0.0, 250.5], atol=0.05)
    far = tmp_path / "far.csv"
    far.write_text("x\n0\n5000\n")
    bad = run_cli("compensate", "--robot", EXAMPLE, "--calibration", cal, "--targets", far, "--out", joints)
    assert bad.returncode == 2 and "far.csv: row 3 (x = 5000 mm)" in bad.stderr, bad.stderr
    assert "out of reach" in bad.stderr
    np.testing.assert_array_equal(np.loadtxt(joints, delimiter=",", skiprows=1, ndmin=2), q)  # left as it was
    plan = tmp_path / "plan.csv"
    run_cli("plan", "--robot", EXAMPLE, "--poses", "12", "--out", plan, "--candidates", "200")
    assert json.loads(plan.with_suffix(".json").read_text())["rows_per_pose"] == 4


def test_a_target_out_of_reach_is_named(tmp_path: Path) -> None:
    model = get_kind("planar").model(get_kind("planar").default_robot())
    with pytest.raises(PkmcalError, match=r"target 2 \(x = 5000 mm\)"):
        model.inverse_joints(np.array([[0.0], [5000.0]]))
