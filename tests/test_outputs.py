"""Where the outputs go (issue 19, section 3): paths that are not regular files, ``-`` for stdout, a
standard output that fails, a full disk, a study that failed before its first draw, and a filtered
program much larger than its source."""

from __future__ import annotations

import contextlib
import errno
import io
import json
import os
import re
import socket
import stat
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from cli_runner import run_cli
from test_interruptions import IRB, OLD, arc_program, data  # noqa: F401  (data: the inputs fixture)

# ------------------------------------------------------------------------ outputs that are not files


def _found(pattern: str, text: str) -> re.Match[str] | None:
    """``pattern`` searched in the console's ``text`` however it wrapped the line (at a space, or inside a
    long path, which depends on the temporary folder's length): newlines removed, its spaces optional."""
    return re.search(pattern.replace(" ", r"\s*"), text.replace("\n", ""))


def _commands(d: Path, out: Path) -> dict[str, list[str | Path]]:
    return {
        "identify": ["identify", "--robot", IRB, "--measurements", d / "meas.csv", "--out", out,
                     "--validate", "none", "--method", "first-order"],
        "compensate": ["compensate", "--robot", IRB, "--calibration", d / "calib.json", "--targets",
                       d / "targets.csv", "--out", out],
        "export": ["export", "klipper", d / "kcalib.json", "--height", "50", "--out", out],
        "filter-gcode": ["filter-gcode", d / "prog.gcode", "--calibration", d / "kcalib.json",
                         "--firmware", "klipper", "--firmware-config", d / "printer.cfg", "--out", out],
        "simulate": ["simulate", "--robot", IRB, "--poses", "5", "--out", out],
        "report": ["report", d / "calib.json", "--out", out],
        "import klipper": ["import", "klipper", d / "printer.cfg", "--robot-out", out],
    }  # fmt: skip


@pytest.mark.parametrize(
    "command", ["identify", "compensate", "export", "filter-gcode", "simulate", "report", "import klipper"]
)
def test_a_fifo_or_a_folder_as_output_is_refused(data: Path, tmp_path: Path, command: str) -> None:  # noqa: F811
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    link = tmp_path / "link"
    link.symlink_to(fifo)
    folder = tmp_path / "folder"
    folder.mkdir()
    for out, what in ((fifo, "is a FIFO (named pipe), not a regular file"), (link, "FIFO"),
                      (folder, "is a folder")):  # fmt: skip
        proc = run_cli(*_commands(data, out)[command])
        assert proc.returncode == 2, proc.stdout + proc.stderr
        assert str(out) in proc.stderr and what in proc.stderr, proc.stderr
        assert stat.S_ISFIFO(os.stat(fifo).st_mode) and link.is_symlink() and folder.is_dir()
        assert not any(folder.iterdir())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["folder", "link", "pipe"]


def test_a_device_is_refused_before_any_work() -> None:
    """The check only looks at /dev/full (os.stat): nothing is ever written there."""
    from pkmcal.errors import PkmcalError
    from pkmcal.io.files import check_paths

    with pytest.raises(PkmcalError, match=r"--out /dev/full is a character device, not a regular file"):
        check_paths({}, {"--out": Path("/dev/full")})


def test_an_output_that_becomes_a_fifo_while_it_is_written_is_not_replaced(tmp_path: Path) -> None:
    from pkmcal.errors import PkmcalError
    from pkmcal.io.files import atomic_open

    out = tmp_path / "o.txt"
    with pytest.raises(PkmcalError, match="FIFO"), atomic_open(out) as fh:
        fh.write("data")
        os.mkfifo(out)
    assert stat.S_ISFIFO(os.stat(out).st_mode)
    assert [p.name for p in tmp_path.iterdir()] == ["o.txt"]


# ---------------------------------------------------------------------------------------- - for stdout


def test_dash_writes_to_stdout_where_a_command_has_one_text_output(data: Path, tmp_path: Path) -> None:  # noqa: F811
    """export, compensate and filter-gcode take ``--out -``: the same bytes as the file, on stdout, and
    their summary on stderr."""
    for command in ("export", "compensate", "filter-gcode"):
        out = tmp_path / f"{command}.out"
        to_file = run_cli(*_commands(data, out)[command])
        assert to_file.returncode == 0, to_file.stderr
        to_stdout = run_cli(*_commands(data, Path("-"))[command])
        assert to_stdout.returncode == 0, to_stdout.stderr
        assert to_stdout.stdout == out.read_text(encoding="latin-1"), command
        if command != "export":
            assert _found(re.escape(str(out)), to_file.stdout), to_file.stdout
            assert "wrote " in to_stdout.stderr and "wrote " not in to_stdout.stdout
    assert not Path("-").exists()


@pytest.mark.parametrize("command", ["identify", "simulate", "report"])
def test_dash_is_refused_where_the_output_cannot_be_stdout(data: Path, tmp_path: Path, command: str) -> None:  # noqa: F811
    proc = run_cli(*_commands(data, Path("-"))[command], cwd=tmp_path)
    assert proc.returncode == 2
    assert "-: this output cannot go to stdout; give a file name" in proc.stderr
    assert not list(tmp_path.iterdir())


# ------------------------------------------------------------------------------ a failing stdout


def _pkmcal_to(stdout: str, *args: str | Path) -> subprocess.CompletedProcess[str]:
    """``pkmcal ARGS`` in a real process whose stdout is /dev/full (``full``) or closed (``closed``)."""
    cmd = [sys.executable, "-c", "from pkmcal.cli import main; main()", *map(str, args)]
    if stdout == "full":
        with open("/dev/full", "w") as full:  # writing there only fails
            return subprocess.run(cmd, stdout=full, stderr=subprocess.PIPE, text=True, timeout=120)
    return subprocess.run(
        ["sh", "-c", '"$@" >&-', "sh", *cmd], stderr=subprocess.PIPE, text=True, timeout=120
    )


@pytest.mark.parametrize("stdout", ["full", "closed"])
def test_export_to_a_stdout_that_fails_is_an_error(data: Path, stdout: str) -> None:  # noqa: F811
    proc = _pkmcal_to(stdout, "export", "klipper", data / "kcalib.json", "--height", "50")
    assert proc.returncode == 2, proc.stderr
    reason = "No space left on device (the disk is full)" if stdout == "full" else "it is closed"
    assert f"error: cannot write to stdout: {reason}; the output is lost" in proc.stderr
    assert "Traceback" not in proc.stderr and "Exception ignored" not in proc.stderr


class _FullStream(io.TextIOBase):
    """A text stream on a full disk."""

    def writable(self) -> bool:
        return True

    def write(self, text: str) -> int:
        raise OSError(errno.ENOSPC, "No space left on device")


def _run_with_stdout(stream: Any, *args: str | Path) -> tuple[int, str]:
    """``pkmcal ARGS`` in-process with ``stream`` as stdout (None: closed); the exit code and stderr."""
    from pkmcal import cli

    err = io.StringIO()
    old = sys.argv
    sys.argv = ["pkmcal", *map(str, args)]
    try:
        with contextlib.redirect_stdout(stream), contextlib.redirect_stderr(err):
            try:
                cli.main()
                code = 0
            except SystemExit as exc:
                code = exc.code if isinstance(exc.code, int) else 1
    finally:
        sys.argv = old
    return code, err.getvalue()


@pytest.mark.parametrize("stdout", ["full", "closed"])
@pytest.mark.parametrize("command", ["export", "compensate -", "filter-gcode -", "identify", "--version"])
def test_every_result_printed_to_a_failing_stdout_is_an_error(
    data: Path,  # noqa: F811
    tmp_path: Path,
    command: str,
    stdout: str,
) -> None:
    """The main result on stdout (export's settings, ``--out -``), or a command's summary (identify's
    calibration summary and verdict), not written: exit 2 and the reason on stderr."""
    name = command.split()[0]
    if name == "--version":
        args: list[str | Path] = ["--version"]
    elif name == "export":
        args = ["export", "klipper", data / "kcalib.json", "--height", "50"]
    else:
        args = _commands(data, Path("-") if command.endswith("-") else tmp_path / "c.json")[name]
    code, err = _run_with_stdout(_FullStream() if stdout == "full" else None, *args)
    assert code == 2, err
    assert "error: cannot write to stdout: " in err
    assert ("the disk is full" if stdout == "full" else "it is closed") in err
    assert "Traceback" not in err


# ----------------------------------------------------------------------------------------- a full disk


@pytest.fixture
def full_disk(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every file pkmcal opens to write fails as on a full disk (ENOSPC at the first write)."""
    from pkmcal.io import files

    real = os.fdopen

    class Full:
        def __init__(self, fh: Any) -> None:
            self._fh = fh

        def write(self, text: Any) -> int:
            raise OSError(errno.ENOSPC, "No space left on device")

        def __enter__(self) -> Full:
            return self

        def __exit__(self, *exc: Any) -> None:
            self._fh.close()

        def __getattr__(self, name: str) -> Any:
            return getattr(self._fh, name)

    monkeypatch.setattr(files.os, "fdopen", lambda *a, **k: Full(real(*a, **k)))


@pytest.mark.parametrize(
    ("command", "outputs"),
    [
        ("simulate", ["s.csv", "t.json"]),
        ("identify", ["c.json"]),
        ("import klipper", ["r.toml", "h.csv"]),
    ],
)
def test_a_full_disk_names_the_output_not_the_temporary_file(
    data: Path,  # noqa: F811
    tmp_path: Path,
    full_disk: None,
    command: str,
    outputs: list[str],
) -> None:
    d, w = data, tmp_path
    args = {
        "simulate": ["simulate", "--robot", IRB, "--poses", "5", "--out", w / "s.csv", "--truth",
                     w / "t.json"],
        "identify": ["identify", "--robot", IRB, "--measurements", d / "meas.csv", "--out", w / "c.json",
                     "--validate", "none", "--method", "first-order"],
        "import klipper": ["import", "klipper", d / "printer.cfg", "--robot-out", w / "r.toml",
                           "--heights-out", w / "h.csv"],
    }[command]  # fmt: skip
    for name in outputs:
        (w / name).write_bytes(OLD)
    proc = run_cli(*args)
    assert proc.returncode == 2, proc.stderr
    message = " ".join(proc.stderr.split())
    shown = re.escape(str(w / outputs[0]))
    pattern = rf"cannot write {shown}: No space left on device \(the disk is full\)"
    assert _found(pattern, proc.stderr), message
    assert ".tmp" not in message
    assert sorted(p.name for p in w.iterdir()) == sorted(outputs)
    assert all((w / name).read_bytes() == OLD for name in outputs)


# ----------------------------------------------------------------------------- a study that failed


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_a_study_that_cannot_reach_its_scheduler_can_be_run_again(
    data: Path,  # noqa: F811
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """An unreachable --scheduler (a closed loopback port) fails before any draw: the study's folder is
    removed, and the same command with --scheduler sync then runs (it was refused as not empty)."""
    from pkmcal.montecarlo import engine

    monkeypatch.setattr(engine, "CONNECT_TIMEOUT", "1s")
    out = tmp_path / "study"
    args = ["study", "montecarlo", "--robot", IRB, "--out", out, "--plan", data / "poses.csv", "--draws", "2",
            "--region-poses", "8", "--strategy", "none", "--no-progress", "--scheduler"]  # fmt: skip
    proc = run_cli(*args, f"tcp://127.0.0.1:{_closed_port()}")
    assert proc.returncode == 2, proc.stderr
    assert "cannot connect to a Dask scheduler" in proc.stderr
    assert not out.exists()
    proc = run_cli(*args, "sync")
    assert proc.returncode == 0, proc.stderr
    assert json.loads((out / "summary.json").read_text())["draws"]["done"] == 2


def test_a_study_that_fails_before_a_draw_removes_only_what_it_made(tmp_path: Path) -> None:
    """A full disk at the first batch: study.json and draws/ go, an empty folder the user made stays; a
    study with a finished batch is kept for --resume; a folder that was not empty is never touched."""
    from pkmcal.errors import PkmcalError
    from pkmcal.montecarlo import results
    from pkmcal.montecarlo.engine import run_study
    from test_montecarlo_engine import FakeSetup, fake_draws

    real = results.write_batch
    calls = []

    def write_batch(out_dir: Path, res: Any, layout: Any) -> Path:
        calls.append(out_dir)
        if len(calls) >= limit:
            raise PkmcalError(f"cannot write {out_dir}/draws/x.parquet: No space left on device")
        return real(out_dir, res, layout)

    import pkmcal.montecarlo.results as module

    for made, limit in ((False, 1), (True, 1), (False, 2)):
        calls.clear()
        out = tmp_path / f"s{made}{limit}"
        if made:
            out.mkdir()
        module.write_batch = write_batch  # type: ignore[assignment]
        try:
            with pytest.raises(PkmcalError, match="No space left"):
                run_study(
                    FakeSetup(), fake_draws, draws=4, seed=1, out_dir=out, scheduler="sync", batch_size=2
                )
        finally:
            module.write_batch = real  # type: ignore[assignment]
        if limit == 2:  # one batch written: kept, and --resume finishes it
            assert results.done_draws(out) == {0, 1}
            run = run_study(FakeSetup(), fake_draws, draws=4, seed=1, out_dir=out, scheduler="sync",
                            batch_size=2, resume=True)  # fmt: skip
            assert (run.resumed, run.ran) == (2, 2)
        else:
            assert out.exists() == made and (not made or not any(out.iterdir()))
    # A folder with a file in it is refused, and left as it was.
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "notes.txt").write_text("mine")
    with pytest.raises(PkmcalError, match="is not empty"):
        run_study(FakeSetup(), fake_draws, draws=4, seed=1, out_dir=busy, scheduler="sync")
    assert [p.name for p in busy.iterdir()] == ["notes.txt"]


# ------------------------------------------------------------------ a filtered program much larger


def test_filter_gcode_announces_a_large_output_with_its_expected_size(
    data: Path,  # noqa: F811
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Arcs expand into many segments: after the first chunk, the output's expected size (from the
    expansion so far) is said on stderr; it is the real size to within 20 %."""
    from pkmcal.cli import gcode as cli_gcode
    from pkmcal.gcode import common as gcode_common

    monkeypatch.setattr(gcode_common, "CHUNK_LINES", 20)
    monkeypatch.setattr(cli_gcode, "LARGE_OUTPUT_BYTES", 10_000)
    program, out = tmp_path / "arcs.gcode", tmp_path / "o.gcode"
    arc_program(program, 40)
    proc = run_cli(*_commands(data, out)["filter-gcode"][:1], program,
                   *_commands(data, out)["filter-gcode"][2:])  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    message = " ".join(proc.stderr.split())
    pattern = r"o\.gcode will be about ([\d.]+) (kB|MB) \(([\d.]+) times .*arcs\.gcode's"
    found = _found(pattern, proc.stderr)
    assert found, message
    expected = float(found.group(1)) * {"kB": 1e3, "MB": 1e6}[found.group(2)]
    size = out.stat().st_size
    assert 0.8 * size < expected < 1.2 * size
    assert float(found.group(3)) > 10  # the expansion is said
    # A small output is not announced.
    monkeypatch.setattr(cli_gcode, "LARGE_OUTPUT_BYTES", 10 * size)
    proc = run_cli(*_commands(data, tmp_path / "o2.gcode")["filter-gcode"][:1], program,
                   *_commands(data, tmp_path / "o2.gcode")["filter-gcode"][2:])  # fmt: skip
    assert proc.returncode == 0 and "will be about" not in proc.stderr


def test_filter_gcode_refuses_an_output_larger_than_the_free_space(
    data: Path,  # noqa: F811
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from pkmcal.cli import gcode as cli_gcode
    from pkmcal.gcode import common as gcode_common

    monkeypatch.setattr(gcode_common, "CHUNK_LINES", 20)
    chunks = []
    real_usage = cli_gcode.shutil.disk_usage

    def disk_usage(path: Any) -> Any:
        chunks.append(path)
        return real_usage(path)._replace(free=50_000)

    monkeypatch.setattr(cli_gcode.shutil, "disk_usage", disk_usage)
    program, out = tmp_path / "arcs.gcode", tmp_path / "o.gcode"
    arc_program(program, 200)
    out.write_bytes(OLD)
    args = _commands(data, out)["filter-gcode"]
    proc = run_cli(args[0], program, *args[2:])
    assert proc.returncode == 2, proc.stderr
    message = " ".join(proc.stderr.split())
    shown, folder = re.escape(str(out)), re.escape(str(tmp_path))
    pattern = (
        rf"{shown}: the filtered program would be about [\d.]+ MB .* but only 50 kB are free in {folder}"
    )
    assert _found(pattern, proc.stderr), message
    assert len(chunks) == 1  # refused at the first chunk, not at the end
    assert out.read_bytes() == OLD
    assert sorted(p.name for p in tmp_path.iterdir()) == ["arcs.gcode", "o.gcode"]
