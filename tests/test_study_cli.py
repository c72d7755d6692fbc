"""``pkmcal study montecarlo`` through the command line, with the real draw (issue 13)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from pkmcal.cli import app

ROOT = Path(__file__).resolve().parents[1]
IRB = ROOT / "examples" / "irb360.toml"


@pytest.fixture(scope="module")
def irb_plan(tmp_path_factory):
    """A poses CSV of 30 workspace poses of the rotary Delta (as ``pkmcal plan`` writes one)."""
    import pkmcal
    from pkmcal.io.measurements import write_joints
    from pkmcal.robots import as_model
    from pkmcal.simulation import workspace_joints

    model = as_model(pkmcal.load_robot(IRB), "complete")
    q = workspace_joints(model, 30, np.random.default_rng(3))
    path = tmp_path_factory.mktemp("plan") / "poses.csv"
    write_joints(path, q, model.joints)
    return path, q


def _args(out, plan, *extra, draws=3, strategy="none,nonlinear", region=8):
    return [
        "study", "montecarlo", "--robot", str(IRB), "--out", str(out), "--plan", str(plan),
        "--draws", str(draws), "--seed", "5", "--region-poses", str(region), "--strategy", strategy,
        "--scheduler", "sync", "--no-progress", *extra,
    ]  # fmt: skip


@pytest.mark.benchmark
def test_tiny_study_through_the_cli(irb_plan, tmp_path):
    """Files, columns, summary and figures of a 3-draw study; its rows are run_draws' bit for bit;
    --resume refuses other inputs; a non-empty folder is refused (the engine's tests resume studies)."""
    import pyarrow.parquet as pq

    from pkmcal.montecarlo.draw import build_setup, run_draws
    from pkmcal.montecarlo.results import sample_column

    plan, q = irb_plan
    out = tmp_path / "study"
    runner = CliRunner()
    res = runner.invoke(app, _args(out, plan, "--batch-size", "2"))
    assert res.exit_code == 0, res.output
    assert "nonlinear" in res.output and "3 of 3 draws done" in res.output
    files = sorted((out / "draws").glob("*.parquet"))
    assert [f.name for f in files] == ["draws_0000000_0000001.parquet", "draws_0000002_0000002.parquet"]
    table = pq.read_table(out / "draws")
    summary = json.loads((out / "summary.json").read_text())
    setup_names = summary["inputs"]["sample_names"]
    assert table.column_names == [
        "draw",
        *(f"{s}_{c}" for s in ("none", "nonlinear") for c in ("rms_mm", "max_mm", "failure")),
        *(sample_column(n) for n in setup_names),
    ]
    # The rows are exactly what run_draws gives for draws 0..2 of seed 5 with this setup.
    import pkmcal
    from pkmcal.io.measurements import read_joints
    from pkmcal.robots import as_model

    robot = pkmcal.load_robot(IRB)
    q_file = read_joints(plan, as_model(robot, "complete").joints)  # as the command reads them
    np.testing.assert_allclose(q_file, q, rtol=1e-14)
    setup = build_setup(robot, q_file, strategies=("none", "nonlinear"), region_poses=8, region_seed=5)
    direct = run_draws(setup, 5, [0, 1, 2])
    rows = table.sort_by("draw").to_pydict()
    for r in direct:
        for s in ("none", "nonlinear"):
            if s in r.failures:
                assert rows[f"{s}_failure"][r.index] == r.failures[s]
            else:
                assert rows[f"{s}_rms_mm"][r.index] == r.tcp_rms_mm[s]
                assert rows[f"{s}_max_mm"][r.index] == r.tcp_max_mm[s]
        for n, v in r.samples.items():
            assert rows[sample_column(n)][r.index] == v
    nl = summary["strategies"]["nonlinear"]
    assert summary["draws"] == {"requested": 3, "done": 3, "with_failures": 0}
    assert nl["succeeded"] == 3 and nl["rms_mm"]["p50"]["value"] == pytest.approx(
        float(np.median([r.tcp_rms_mm["nonlinear"] for r in direct])), rel=1e-15
    )
    assert summary["predicted_floor"]["tcp_rms_mm"] > 0
    assert summary["floor_comparison"]["strategy"] == "nonlinear"
    assert summary["run"]["scheduler"] == "sync" and summary["run"]["ran_draws"] == 3
    for name in ("cdf_rms.png", "histogram_max.png", "sensitivity.png"):
        assert (out / name).read_bytes()[:4] == b"\x89PNG"
    # Other inputs: refused, naming what differs; the folder is untouched.
    res = runner.invoke(app, [*_args(out, plan, "--resume"), "--play-mm", "0.01"])
    assert res.exit_code != 0
    assert "setup.effects.play_mm: study has 0.0, now 0.01" in str(res.exception)
    res = runner.invoke(app, _args(out, plan))
    assert res.exit_code != 0 and "never overwrites a study" in str(res.exception)
    assert sorted((out / "draws").glob("*.parquet")) == files


def test_smallest_study_through_the_cli(irb_plan, tmp_path):
    """Two draws of the uncalibrated strategy (no identification): the folder's files and summary."""
    out = tmp_path / "study"
    args = _args(out, irb_plan[0], draws=2, strategy="none", region=4)
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    summary = json.loads((out / "summary.json").read_text())
    assert summary["draws"]["done"] == 2 and summary["strategies"]["none"]["succeeded"] == 2
    assert summary["inputs"]["seed"] == 5 and summary["inputs"]["strategies"] == ["none"]
    assert sorted(p.name for p in out.iterdir()) == [
        "cdf_rms.png", "draws", "histogram_max.png", "sensitivity.png", "study.json", "summary.json",
    ]  # fmt: skip


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--plan-poses", "20"], "either --plan FILE"),
        (["--strategy", "best"], "--strategy must name each of none, classical"),
        (["--scheduler", "fast"], "--scheduler must be local, sync or the address"),
        (["--tool", "1,2"], "--tool must be three numbers"),
        (["--draws", "0"], "--draws must be >= 1"),
        (["--region-poses", "0"], "--region-poses must be >= 1"),
        (["--batch-size", "0"], "--batch-size must be >= 1"),
        (["--resume"], "holds no study.json"),
    ],
)
def test_bad_input_is_refused_before_any_work(irb_plan, tmp_path, extra, message):
    res = CliRunner().invoke(app, [*_args(tmp_path / "s", irb_plan[0]), *extra])
    assert res.exit_code != 0
    assert message in str(res.exception)
    assert not (tmp_path / "s").exists()


@pytest.mark.benchmark
def test_local_cluster_equals_sync(irb_plan, tmp_path):
    """The real draw on a 2-worker local cluster (processes, pinned threads) gives the sync rows bit for
    bit (takes tens of seconds: the workers start and compile)."""
    import pkmcal
    from pkmcal.montecarlo.draw import build_setup
    from pkmcal.montecarlo.engine import run_study
    from pkmcal.montecarlo.results import Layout, read_draws

    _, q = irb_plan
    setup = build_setup(pkmcal.load_robot(IRB), q, region_poses=8, region_seed=1)
    kw = {"draws": 8, "seed": 11}
    run_study(setup, out_dir=tmp_path / "sync", scheduler="sync", **kw)
    run = run_study(setup, out_dir=tmp_path / "local", scheduler="local", workers=2, batch_size=3, **kw)
    assert run.engine.workers == 2 and len({b.worker for b in run.batches}) >= 1
    lay = Layout(setup.strategies, setup.sample_names)
    a, b = read_draws(tmp_path / "sync", lay), read_draws(tmp_path / "local", lay)
    for s in setup.strategies:
        np.testing.assert_array_equal(a.rms_mm[s], b.rms_mm[s])
        np.testing.assert_array_equal(a.max_mm[s], b.max_mm[s])
        assert a.failure[s] == b.failure[s]
    for n in setup.sample_names:
        np.testing.assert_array_equal(a.samples[n], b.samples[n])
