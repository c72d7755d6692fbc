"""No data loss: an output never replaces an input or another output, and a failing command writes nothing.

Every case runs the command line as a user does, on copies of one simulated data set, and checks both the exit
code and that every input is byte for byte what it was.
"""

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

from cli_runner import run_cli

ROBOT = Path(__file__).resolve().parents[1] / "examples" / "irb360.toml"


def run(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return run_cli(*args, cwd=cwd, env=os.environ | {"COLUMNS": "250"})  # help text on one line per option


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A robot file, measurements, targets and a calibration, made once; tests work on copies."""
    d = tmp_path_factory.mktemp("dataset")
    shutil.copy(ROBOT, d / "robot.toml")
    proc = run("simulate", "--robot", str(d / "robot.toml"), "--out", str(d / "meas.csv"), "--poses", "25")
    assert proc.returncode == 0, proc.stderr
    proc = run(
        "identify",
        "--robot",
        str(d / "robot.toml"),
        "--measurements",
        str(d / "meas.csv"),
        "--out",
        str(d / "calib.json"),
        "--validate",
        "none",
        "--method",
        "first-order",
    )
    assert proc.returncode == 0, proc.stderr
    (d / "targets.csv").write_text("x,y,z\n0,0,-1000\n50,-20,-1050\n")
    return d


@pytest.fixture
def work(dataset: Path, tmp_path: Path) -> Path:
    for f in dataset.iterdir():
        shutil.copy(f, tmp_path / f.name)
    return tmp_path


def snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file() and not p.is_symlink()}


def identify_args(w: Path, out: str = "calib2.json") -> list[str]:
    return [
        "identify",
        "--robot",
        str(w / "robot.toml"),
        "--measurements",
        str(w / "meas.csv"),
        "--out",
        str(w / out) if not out.startswith("/") else out,
        "--validate",
        "none",
        "--method",
        "first-order",
    ]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (lambda w: identify_args(w, "meas.csv"), "is the same file as the input --measurements"),
        (lambda w: [*identify_args(w, "robot.toml")], "is the same file as the input --robot"),
        (lambda w: [*identify_args(w, "c.json"), "--report", str(w / "c.json")], "are the same file"),
        (
            lambda w: ["report", str(w / "calib.json"), "--out", str(w / "calib.json")],
            "same file as the input",
        ),
        (
            lambda w: [
                "compensate",
                "--robot",
                str(w / "robot.toml"),
                "--calibration",
                str(w / "calib.json"),
                "--targets",
                str(w / "targets.csv"),
                "--out",
                str(w / "targets.csv"),
            ],
            "is the same file as the input --targets",
        ),
        (
            lambda w: [
                "compensate",
                "--robot",
                str(w / "robot.toml"),
                "--calibration",
                str(w / "calib.json"),
                "--targets",
                str(w / "targets.csv"),
                "--out",
                str(w / "calib.json"),
            ],
            "is the same file as the input --calibration",
        ),
        (
            lambda w: [
                "simulate",
                "--robot",
                str(w / "robot.toml"),
                "--out",
                str(w / "s.csv"),
                "--truth",
                str(w / "s.csv"),
            ],
            "are the same file",
        ),
        (
            lambda w: ["simulate", "--robot", str(w / "robot.toml"), "--out", str(w / "robot.toml")],
            "is the same file as the input --robot",
        ),
    ],
)
def test_an_output_never_replaces_an_input(work: Path, args: object, message: str) -> None:
    before = snapshot(work)
    proc = run(*args(work))  # type: ignore[operator]
    assert proc.returncode == 2, proc.stdout
    assert message in proc.stderr
    assert snapshot(work) == before  # nothing changed, nothing added


def test_relative_paths_symlinks_and_hard_links_are_seen_through(work: Path) -> None:
    before = snapshot(work)
    (work / "sub").mkdir()
    os.symlink(work / "meas.csv", work / "link.csv")
    os.link(work / "meas.csv", work / "hard.csv")
    before = snapshot(work)
    cases = [
        ["--out", "./sub/../meas.csv"],  # relative, through a folder
        ["--out", str(work / "link.csv")],  # a symlink to the input
        ["--out", str(work / "hard.csv")],  # a hard link to the input
    ]
    for extra in cases:
        proc = run(
            "identify", "--robot", "robot.toml", "--measurements", "meas.csv", *extra, "--validate", "none",
            cwd=work,
        )  # fmt: skip
        assert proc.returncode == 2, (extra, proc.stdout)
        assert "same file as the input --measurements" in proc.stderr, extra
    assert snapshot(work) == before


def test_a_failing_command_leaves_no_output(work: Path) -> None:
    before = snapshot(work)
    proc = run(*identify_args(work, "c.json"), "--report", "/nonexistent/folder/r.html")
    assert proc.returncode == 2
    assert "folder /nonexistent/folder does not exist" in proc.stderr
    assert snapshot(work) == before
    assert not (work / "c.json").exists()
    # A failure in the middle of the work (a parameter the model does not have) leaves nothing either.
    proc = run(*identify_args(work, "c.json"), "--report", str(work / "r.html"), "--fix", "l99=1")
    assert proc.returncode == 2
    assert snapshot(work) == before
    assert not list(work.glob(".*.tmp"))


def test_both_outputs_appear_together(work: Path) -> None:
    proc = run(*identify_args(work, "c.json"), "--report", str(work / "r.html"))
    assert proc.returncode == 0, proc.stderr
    assert (work / "c.json").read_text().lstrip().startswith("{")
    assert "<html" in (work / "r.html").read_text().lower()
    assert not list(work.glob(".*.tmp"))


@pytest.mark.parametrize(
    ("option", "value"),
    [("--noise-mm", "inf"), ("--noise-deg", "nan"), ("--errors-mm", "-1"), ("--poses", "0")],
)
def test_simulate_refuses_values_that_are_not_finite(work: Path, option: str, value: str) -> None:
    proc = run("simulate", "--robot", str(work / "robot.toml"), "--out", str(work / "s.csv"), option, value)
    assert proc.returncode == 2
    assert option in proc.stderr
    assert not (work / "s.csv").exists()


def test_simulate_old_targets_option_says_what_it_became(work: Path) -> None:
    proc = run(
        "simulate", "--robot", str(work / "robot.toml"), "--out", str(work / "s.csv"), "--targets", "a"
    )
    assert proc.returncode == 2
    assert "--plate-targets" in proc.stderr


def test_version_and_choices_in_help() -> None:
    from pkmcal import __version__

    proc = run("--version")
    assert proc.returncode == 0 and proc.stdout.strip() == f"pkmcal {__version__}"
    proc = run("identify", "--help")
    for choice in (
        "<flag|drop|robust>",
        "<base|tracker>",
        "<nonlinear|first-order>",
        "<complete|simplified>",
    ):
        assert choice in proc.stdout, choice
    proc = run("identify", "--robot", "r", "--measurements", "m", "--out", "o", "--outliers", "keep")
    assert proc.returncode == 2 and "'keep' is not one of" in proc.stderr


def test_strict_turns_warnings_into_exit_3_with_nothing_written(work: Path) -> None:
    # The data were simulated with 0.01 mm noise: stating 0.002 mm makes sigma0 about 5, a warning.
    args = [*identify_args(work, "c.json"), "--sigma-mm", "0.002", "--report", str(work / "r.html")]
    before = snapshot(work)
    proc = run(*args, "--strict")
    assert proc.returncode == 3, proc.stderr
    assert "sigma0" in proc.stdout and "strict: " in proc.stderr and "nothing written" in proc.stderr
    assert snapshot(work) == before
    proc = run(*args)
    assert proc.returncode == 0, proc.stderr
    lines = [ln for ln in proc.stdout.splitlines() if ln.strip()]
    assert lines[-1].startswith("verdict: check: ") and "sigma0-high" in lines[-1]
    assert "warning:" in proc.stdout
    info = json.loads((work / "c.json").read_text())
    assert info["verdict"] == lines[-1].removeprefix("verdict: ")
    assert any(w["code"] == "sigma0-high" for w in info["warnings"])
