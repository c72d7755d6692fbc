"""The command line, run as a user runs it."""

import json
import subprocess
import sys
from pathlib import Path

import pytest


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-c", "from pkmcal.cli import main; main()", *args],
        capture_output=True,
        text=True,
        check=False,
    )


def test_reproduce_planar_writes_figures_and_summary(tmp_path: Path) -> None:
    out = tmp_path / "planar"
    proc = run("reproduce", "planar", "--out", str(out), "--seed", "1")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mechanism"] == "planar" and summary["seed"] == 1
    assert summary["noise"] == {"mm": 0.003, "deg": 0.003}
    assert summary["rank"] == 6
    assert set(summary["identified"]) == set(summary["base"]) == set(summary["truth"])
    assert summary["identified"]["q0"]["unit"] == "deg"
    assert set(summary["evaluation"]) == {"0", "200"}
    for per in summary["evaluation"].values():
        assert set(per) == {"none", "classical", "improved", "nonlinear"}
        assert all(set(v) == {"max_abs_mm", "rms_mm", "ratio_to_floor"} for v in per.values())
    assert set(summary["floor_mm"]) == {"0", "200"} and all(v > 0 for v in summary["floor_mm"].values())
    for name in summary["figures"]:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(summary["figures"]) == 3
    header = (out / "errors.csv").read_text().splitlines()[0]
    assert header.startswith("q_deg,err_none_h0_mm")
    assert "rank 6 of 9" in proc.stdout
    assert not list(out.glob(".*.tmp"))


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--noise-mm", "-1"], "noise must be >= 0"),
        (["--step-deg", "0"], "steps must be > 0"),
        (["--seed", "abc"], "seed"),
    ],
)
def test_bad_options_give_clear_errors(tmp_path: Path, args: list[str], message: str) -> None:
    proc = run("reproduce", "planar", "--out", str(tmp_path / "x"), *args)
    assert proc.returncode == 2
    assert message in proc.stderr
    assert not (tmp_path / "x" / "summary.json").exists()


def test_unwritable_output_is_an_error(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    proc = run("reproduce", "planar", "--out", str(blocker / "sub"))
    assert proc.returncode == 2
    assert "cannot create output folder" in proc.stderr
