"""A kind of another shape runs through every generic command (issue 20, section 1).

A throwaway kind is written here, in the test, as a kind module would be: an XY table (a gantry of two
prismatic axes, 2 joints in mm) whose plate translates in the plane, so that its model predicts two rows
of the pose (``x, y``) and a target is two coordinates (``x, y``): no Delta's three joints, three
operational rows or rods. Its errors are the axes' offsets and scales and their squareness; its classical
model is the one without the squareness. Registered for the test only, it runs simulate, identify (with a
report), compensate, plan and a Monte-Carlo study from the command line, with no generic module changed.
The conformance checks that every kind passes (sensitivity against central differences, round trips) run
on it here too.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest
from numpy.typing import ArrayLike
from typer.testing import CliRunner

from pkmcal import robots
from pkmcal.cli import app
from pkmcal.errors import PkmcalError
from pkmcal.params import FloatArray, ParameterLayout
from pkmcal.robots.base import Kind, Pose, Robot, RobotModel

NAME = "xy_table"
JOINTS = ParameterLayout(names=("q1", "q2"), units=("mm", "mm"))
#: Offsets (mm) and scales of the two axes, and the squareness of axis 2 to axis 1 (rad).
COMPLETE = ParameterLayout(names=("o1", "o2", "s1", "s2", "gamma"), units=("mm", "mm", "1", "1", "rad"))
CLASSICAL = ParameterLayout(names=("o1", "o2", "s1", "s2"), units=("mm", "mm", "1", "1"))


@dataclass(frozen=True)
class TableGeometry:
    """The table's travel (mm): each axis runs over ``[-travel / 2, travel / 2]``."""

    travel: float = 400.0

    def __post_init__(self) -> None:
        if not self.travel > 0:
            raise PkmcalError(f"travel must be > 0 mm, got {self.travel}")


class _Table(RobotModel):
    kind = NAME
    joints = JOINTS
    pose_rows: ClassVar[tuple[int, ...]] = (0, 1)
    operational_rows: ClassVar[tuple[int, ...]] = (0, 1)

    def __init__(self, robot: Robot) -> None:
        super().__init__(robot)
        self.geometry = robot.geometry

    @property
    def characteristic_length(self) -> float:
        return float(self.geometry.travel)

    def _errors(self, dk: ArrayLike | None) -> FloatArray:
        """The complete five errors of this model's ``dk`` (zeros for those it does not have)."""
        e = self.layout.error_vector(dk, "dk") if dk is not None else np.zeros(self.layout.size)
        full = np.zeros(COMPLETE.size)
        for j, name in enumerate(self.layout.names):
            full[COMPLETE.index(name)] = e[j]
        return full

    def _q(self, q: ArrayLike) -> FloatArray:
        qa = np.atleast_2d(np.asarray(q, dtype=float))
        if qa.ndim != 2 or qa.shape[1] != 2:
            raise PkmcalError(f"joints must have shape (N, 2), got {qa.shape}")
        return qa

    def forward_pose(self, q: ArrayLike, dk: ArrayLike | None = None) -> Pose:
        qa = self._q(q)
        o1, o2, s1, s2, g = self._errors(dk)
        u1, u2 = (qa[:, 0] + o1) * (1 + s1), (qa[:, 1] + o2) * (1 + s2)
        p = np.column_stack([u1 - u2 * np.sin(g), u2 * np.cos(g), np.zeros(len(qa))])
        R = np.broadcast_to(np.eye(3), (len(qa), 3, 3)).copy()
        return Pose(tcp=p + self.robot.tool_vector, R=R)

    def forward_operational(self, q: ArrayLike, dk: ArrayLike | None = None) -> FloatArray:
        out: FloatArray = self.forward_pose(q, dk).tcp[:, :2]
        return out

    def sensitivity(
        self, q: ArrayLike, dk: ArrayLike | None = None, *, pose: Pose | None = None
    ) -> FloatArray:
        qa = self._q(q)
        o1, o2, s1, s2, g = self._errors(dk)
        u2 = (qa[:, 1] + o2) * (1 + s2)
        S = np.zeros((len(qa), 6, COMPLETE.size))
        S[:, 0, 0] = 1 + s1
        S[:, 0, 1], S[:, 1, 1] = -(1 + s2) * np.sin(g), (1 + s2) * np.cos(g)
        S[:, 0, 2] = qa[:, 0] + o1
        S[:, 0, 3], S[:, 1, 3] = -(qa[:, 1] + o2) * np.sin(g), (qa[:, 1] + o2) * np.cos(g)
        S[:, 0, 4], S[:, 1, 4] = -u2 * np.cos(g), -u2 * np.sin(g)
        cols = [COMPLETE.index(n) for n in self.layout.names]
        out: FloatArray = S[:, :, cols]
        return out

    def inverse_joints(
        self, x: ArrayLike, dk: ArrayLike | None = None, *, q_start: ArrayLike | None = None
    ) -> FloatArray:
        xa = np.atleast_2d(np.asarray(x, dtype=float))
        if xa.shape[1] != 2:
            raise PkmcalError(f"targets must have shape (N, 2), got {xa.shape}")
        o1, o2, s1, s2, g = self._errors(dk)
        p = xa - self.robot.tool_vector[:2]
        u2 = p[:, 1] / np.cos(g)
        u1 = p[:, 0] + u2 * np.sin(g)
        out: FloatArray = np.column_stack([u1 / (1 + s1) - o1, u2 / (1 + s2) - o2])
        return out

    def rod_closure(self, q: ArrayLike, pose: Pose, dk: ArrayLike | None = None) -> FloatArray:
        return np.zeros((self._q(q).shape[0], 0))  # no rods

    def inverse_nominal(self, x: ArrayLike) -> FloatArray:
        return self.inverse_joints(x)

    def inverse_jacobian_nominal(self, q: ArrayLike) -> FloatArray:
        return np.broadcast_to(np.eye(2), (self._q(q).shape[0], 2, 2)).copy()

    def workspace_joints(
        self, n: int, rng: np.random.Generator, *, progress: Callable[[float], None] | None = None
    ) -> FloatArray:
        half = 0.5 * self.geometry.travel
        out: FloatArray = rng.uniform(-half, half, size=(n, 2))
        if progress is not None:
            progress(1.0)
        return out


class TableComplete(_Table):
    model = "complete"
    layout = COMPLETE


class TableClassical(_Table):
    model = "classical"
    layout = CLASSICAL


def _read(table: Mapping[str, Any], source: str) -> TableGeometry:
    unknown = sorted(set(table) - {"travel"})
    if unknown:
        raise PkmcalError(f"{source}: unknown key(s) {', '.join(unknown)} in [geometry] (expected travel)")
    return TableGeometry(travel=float(table.get("travel", 400.0)))


KIND = Kind(
    name=NAME,
    geometry_type=TableGeometry,
    models={"complete": TableComplete, "classical": TableClassical},
    read_geometry=_read,
    write_geometry=lambda g: {"travel": g.travel},
    check_robot=lambda robot, source: None,
    default_robot=lambda: Robot(kind=NAME, geometry=TableGeometry(), tool=(0.0, 0.0, -50.0)),
    joint_display="mm",
    classical_model="classical",
)

ROBOT_FILE = f"""kind = "{NAME}"
[geometry]
travel = 400.0
tcp = [0.0, 0.0, -50.0]
[limits]
q_min_mm = -200.0
q_max_mm = 200.0
"""


@pytest.fixture
def registered() -> Iterator[Kind]:
    """The kind registered for one test (the registry is global), then removed."""
    robots.register(KIND)
    try:
        yield KIND
    finally:
        robots._KINDS.pop(NAME)


def run(*args: str | Path) -> str:
    result = CliRunner().invoke(app, [str(a) for a in args])
    assert result.exit_code == 0, result.output
    return result.output


def test_the_table_passes_the_conformance_checks(registered: Kind) -> None:
    """Sensitivity against central differences, forward / inverse round trip, its shapes."""
    rng = np.random.default_rng(1)
    for name in registered.models:
        model = registered.model(registered.default_robot(), name)
        q = model.workspace_joints(20, rng)
        dk = rng.normal(0.0, 1.0, model.layout.size) * np.where(
            np.array(model.layout.units) == "mm", 0.5, 1e-3
        )
        S = model.sensitivity(q, dk)
        assert S.shape == (20, 6, model.layout.size)
        for j in range(model.layout.size):
            h = np.zeros(model.layout.size)
            h[j] = 1e-6
            fd = (model.forward_pose(q, dk + h).tcp - model.forward_pose(q, dk - h).tcp) / 2e-6
            assert np.allclose(S[:, :3, j], fd, atol=1e-6), model.layout.names[j]
        x = model.forward_operational(q, dk)
        assert x.shape == (20, model.operational.size) and model.operational.names == ("x", "y")
        assert np.allclose(model.inverse_joints(x, dk), q, atol=1e-9)
        assert not model.predicts_orientation and not model.plate_turns


def test_the_table_runs_through_every_generic_command(registered: Kind, tmp_path: Path) -> None:
    robot = tmp_path / "r.toml"
    robot.write_text(ROBOT_FILE)
    meas, truth, cal, report = (tmp_path / n for n in ("m.csv", "t.json", "c.json", "r.html"))
    run("simulate", "--robot", robot, "--poses", "30", "--seed", "3", "--errors-mm", "0.2", "--out", meas,
        "--truth", truth)  # fmt: skip
    header = meas.read_text().splitlines()[0].split(",")
    assert header[:2] == ["q1", "q2"] and "q3" not in header and "rx" not in header
    run("identify", "--robot", robot, "--measurements", meas, "--out", cal, "--report", report)
    data = json.loads(cal.read_text())
    assert data["robot"]["kind"] == NAME and data["model"] == "complete" and data["rank"] == 5
    assert data["verdict"].startswith("ok")
    truth_values = {p["name"]: p["value"] for p in json.loads(truth.read_text())["parameters"]}
    for p in data["parameters"]:  # the simulated errors, to within 4 std
        assert abs(p["value"] - truth_values[p["name"]]) < 4 * p["std"], p
    assert "<html" in report.read_text().lower()
    classical = tmp_path / "c_classical.json"
    run("identify", "--robot", robot, "--measurements", meas, "--model", "classical", "--out", classical)
    assert json.loads(classical.read_text())["rank"] == 4

    # Compensation: targets are x, y (the kind's operational layout); the joints put the real table there.
    rng = np.random.default_rng(0)
    x = rng.uniform(-150.0, 150.0, (20, 2))
    targets, joints, cart = tmp_path / "x.csv", tmp_path / "q.csv", tmp_path / "xc.csv"
    targets.write_text("x,y\n" + "\n".join(",".join(f"{v:.6f}" for v in row) for row in x) + "\n")
    run("compensate", "--robot", robot, "--calibration", cal, "--targets", targets, "--out", joints)
    assert joints.read_text().splitlines()[0] == "q1,q2"
    q = np.loadtxt(joints, delimiter=",", skiprows=1)
    real = registered.model(registered.default_robot(), "complete")
    dk = real.layout.from_display(np.array([truth_values[n] for n in real.layout.names]))
    err = np.linalg.norm(real.forward_operational(q, dk) - x, axis=1)
    assert err.max() < 0.05, err.max()
    run("compensate", "--robot", robot, "--calibration", cal, "--targets", targets, "--out", cart,
        "--output", "cartesian")  # fmt: skip
    assert cart.read_text().splitlines()[0] == "x,y"

    # Planning and a Monte-Carlo study on the same robot file.
    plan = tmp_path / "plan.csv"
    run("plan", "--robot", robot, "--poses", "12", "--candidates", "300", "--seed", "1", "--out", plan)
    assert plan.read_text().splitlines()[0] == "q1,q2"
    study = tmp_path / "study"
    run("study", "montecarlo", "--robot", robot, "--plan", plan, "--draws", "4", "--out", study,
        "--scheduler", "sync")  # fmt: skip
    summary = json.loads((study / "summary.json").read_text())
    assert summary["draws"] == {"requested": 4, "done": 4, "with_failures": 0}
    assert set(summary["strategies"]) == {"none", "classical", "first-order", "nonlinear"}


def test_an_unregistered_kind_is_refused_by_name(tmp_path: Path) -> None:
    (tmp_path / "r.toml").write_text(ROBOT_FILE)
    out = tmp_path / "m.csv"
    result = CliRunner().invoke(app, ["simulate", "--robot", str(tmp_path / "r.toml"), "--out", str(out)])
    # Through the app (not main(), which prints the error and exits 2): the PkmcalError itself.
    assert isinstance(result.exception, PkmcalError), result.output
    assert f"kind = '{NAME}' is not supported" in str(result.exception) and not out.exists()
