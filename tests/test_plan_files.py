"""pkmcal plan's files used downstream: simulate at the planned joints, identify from the result, the
how-many figure and table (issue 12)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import pkmcal
from pkmcal.cli import app
from pkmcal.robots import as_model

ROOT = Path(__file__).resolve().parents[1]
IRB = ROOT / "examples" / "irb360.toml"
KIT = ROOT / "examples" / "kit_printer.toml"
SMALL = ["--candidates", "300", "--region-poses", "60"]


def _plan(tmp_path: Path, robot: Path, poses: int, *extra: str) -> Path:
    out = tmp_path / "plan.csv"
    res = CliRunner().invoke(
        app, ["plan", "--robot", str(robot), "--poses", str(poses), "--out", str(out), *SMALL, *extra]
    )
    assert res.exit_code == 0, res.output
    return out


@pytest.fixture(scope="module")
def irb_plan(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("plan")
    out = _plan(tmp, IRB, 12, "--tool", "0,0,-300")
    return out


def test_simulate_at_the_plan_then_identify(irb_plan, tmp_path):
    """plan -> simulate --joints -> identify, through the command line: the simulated poses are the
    planned ones (extra columns ignored), and the measurement reader accepts them."""
    plan = tmp_path / "plan_extra.csv"
    # An extra column (a note) is ignored.
    lines = irb_plan.read_text().splitlines()
    plan.write_text("\n".join([lines[0] + ",note"] + [r + ",x" for r in lines[1:]]) + "\n")
    meas, truth = tmp_path / "meas.csv", tmp_path / "truth.json"
    runner = CliRunner()
    res = runner.invoke(
        app,
        ["simulate", "--robot", str(IRB), "--joints", str(plan), "--out", str(meas), "--truth", str(truth)],
    )
    assert res.exit_code == 0, res.output
    q_plan = np.radians(np.loadtxt(irb_plan, delimiter=",", skiprows=1))
    m = pkmcal.read_measurements(meas)
    np.testing.assert_allclose(m.q, q_plan, rtol=0, atol=1e-12)
    assert m.rotvec is not None and m.q.shape == (12, 3)
    rec = json.loads(truth.read_text())
    assert rec["poses"] == 12 and rec["joints"] == str(plan)
    # The simulated TCPs are those of the real robot at the planned joints (not of random poses).
    model = as_model(pkmcal.load_robot(IRB), "complete")
    dk = model.layout.from_display([p["value"] for p in rec["parameters"]])
    np.testing.assert_allclose(m.position, model.forward_operational(q_plan, dk), atol=0.1)
    cal = tmp_path / "cal.json"
    res = runner.invoke(
        app,
        [
            "identify",
            "--robot",
            str(IRB),
            "--measurements",
            str(meas),
            "--out",
            str(cal),
            "--validate",
            "none",
        ],
    )
    assert res.exit_code == 0, res.output
    assert json.loads(cal.read_text())["rank"] == 42


def test_simulate_joints_on_the_linear_delta(tmp_path):
    """Prismatic joints (mm) read as they are, with plate targets too."""
    plan = tmp_path / "q.csv"
    q = np.array([[200.0, 210.0, 220.0], [230.0, 200.0, 215.0], [205.0, 225.0, 210.0]])
    plan.write_text("q1,q2,q3\n" + "".join(",".join(map(repr, r)) + "\n" for r in q.tolist()))
    meas = tmp_path / "m.csv"
    res = CliRunner().invoke(
        app, ["simulate", "--robot", str(KIT), "--joints", str(plan), "--out", str(meas), "--position-only"]
    )
    assert res.exit_code == 0, res.output
    model = as_model(pkmcal.load_robot(KIT), "complete")
    m = pkmcal.read_measurements(meas, model.joints)
    np.testing.assert_allclose(m.q, q)


def test_simulate_joints_bad_input(irb_plan, tmp_path):
    runner = CliRunner()
    meas = tmp_path / "m.csv"
    bad = tmp_path / "bad.csv"
    bad.write_text("q1,q2\n1,2\n")
    rad = tmp_path / "rad.csv"
    rad.write_text("q1,q2,q3\n0.1,0.2,0.3\n0.2,0.1,0.3\n-0.3,0.1,0.2\n")
    cell = tmp_path / "cell.csv"
    cell.write_text("q1,q2,q3\n-10,-20,-5\n-10,abc,-5\n")
    for extra, words in (
        (["--joints", str(irb_plan), "--poses", "5"], "exclusive"),
        (["--joints", str(bad)], "missing: q3"),
        (["--joints", str(rad)], "look like radians"),
        (["--joints", str(cell)], "row 3, column q2"),
        (["--joints", str(tmp_path / "none.csv")], "none.csv"),
    ):
        res = runner.invoke(app, ["simulate", "--robot", str(IRB), "--out", str(meas), *extra])
        assert res.exit_code != 0 and words in str(res.exception) + res.output, (extra, res.output)
    assert not meas.exists()


def test_plan_writes_the_how_many_figure_and_table(irb_plan):
    fig = irb_plan.with_name("plan_how_many.png")
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rec = json.loads(irb_plan.with_suffix(".json").read_text())
    rows = rec["how_many"]
    assert [r["poses"] for r in rows] == list(range(1, rec["poses"] + 1))
    assert rows[0]["tcp_rms_mm"] is None and rows[-1]["tcp_rms_mm"] is not None
    bound = rec["efficiency"]["tcp_bound_rms_mm"]
    assert 0 < bound <= rec["predicted"]["tcp_rms_mm"]


def test_how_many_table_is_printed(irb_plan):
    from pkmcal.cli.plan import _print_how_many

    rec = json.loads(irb_plan.with_suffix(".json").read_text())
    from pkmcal.cli import console

    with console.capture() as cap:
        _print_how_many(rec, irb_plan.with_name("plan_how_many.png"))
    text = cap.get()
    last = rec["how_many"][-1]
    assert "how many" in text and f"{last['tcp_rms_mm']:.4g}" in text
    assert f"{rec['predicted']['tcp_rms_mm']:.4g}" in text
    assert f"{rec['efficiency']['tcp_bound_rms_mm']:.4g}" in text


def test_how_many_figure_marks_target_plan_and_bound():
    from pkmcal.plots import how_many_figure

    n = np.arange(1.0, 11.0)
    rms = np.where(n < 4, np.inf, 1.0 / n)
    fig = how_many_figure(
        n, rms, 2 * rms, chosen_poses=10, chosen_rms_mm=0.08, chosen_max_mm=0.15, bound_rms_mm=0.07,
        target_mm=0.09,
    )  # fmt: skip
    ax = fig.axes[0]
    assert ax.get_yscale() == "log"
    assert "mm" in ax.get_ylabel() and "poses" in ax.get_xlabel()
    ys = [tuple(np.asarray(line.get_ydata(), dtype=float)) for line in ax.get_lines()]
    assert (0.09, 0.09) in ys  # the target line
    assert (0.08,) in ys and (0.07,) in ys  # the plan, the bound
    assert all(np.isfinite(y).all() for y in ys)  # below full rank is not drawn
    import matplotlib.pyplot as plt

    plt.close(fig)


def test_plan_failure_writes_no_figure(tmp_path):
    res = CliRunner().invoke(
        app, ["plan", "--robot", str(IRB), "--poses", "3", "--out", str(tmp_path / "p.csv"), *SMALL]
    )
    assert res.exit_code != 0
    assert not list(tmp_path.iterdir())
