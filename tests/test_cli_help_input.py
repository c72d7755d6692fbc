"""The command line's help and its refusals of bad input (issue 19, section 3).

Help: no value type after a flag, square brackets shown (not eaten as Rich markup), choices listed. Input:
values that were accepted without a word are refused with an error naming the file, option or line and
the value.
"""

from __future__ import annotations

import functools
import os
import re
from collections.abc import Iterator
from pathlib import Path

import pytest
import typer

from cli_runner import run_cli
from pkmcal import cli

WIDE = {**os.environ, "COLUMNS": "250", "TERMINAL_WIDTH": "250"}


def _commands() -> Iterator[tuple[tuple[str, ...], object]]:
    """Every command and group of ``pkmcal`` (its path of names, its Click command)."""
    root = typer.main.get_command(cli.app)
    todo: list[tuple[tuple[str, ...], object]] = [((), root)]
    while todo:
        path, command = todo.pop()
        yield path, command
        for name, sub in getattr(command, "commands", {}).items():
            todo.append(((*path, name), sub))


#: Every command of ``pkmcal`` by its path of names (the Click command tree, built once).
TREE = dict(_commands())
COMMANDS = sorted(TREE)


@functools.cache
def _help(path: tuple[str, ...]) -> str:
    """``pkmcal <path> --help`` (250 columns), run once per command: several tests read the same help."""
    done = run_cli(*path, "--help", env=WIDE)
    assert done.returncode == 0, done.stderr
    return done.stdout


def _flat(text: str) -> str:
    """The help's words on one line: the panels' borders and the wrapping removed."""
    return " ".join(text.replace("\u2502", " ").split())


def test_every_command_is_walked() -> None:
    names = {" ".join(p) for p in COMMANDS}
    assert {
        "",
        "identify",
        "plan",
        "import klipper",
        "export",
        "study montecarlo",
        "reproduce printer",
    } <= names


@pytest.mark.parametrize("path", COMMANDS, ids=lambda p: " ".join(p) or "pkmcal")
def test_help_shows_no_type_after_a_flag(path: tuple[str, ...]) -> None:
    """A flag takes no value: ``--version``, ``--strict / --no-strict``, ``--help``, never ``<bool>``."""
    command = TREE[path]
    text = _help(path)
    assert "<bool>" not in text
    flags = [p for p in getattr(command, "params", []) if getattr(p, "is_flag", False)]
    for flag in flags:
        for opt in (*flag.opts, *flag.secondary_opts):
            # the flag's names are followed by other names or its help, never by a <type>
            assert re.search(re.escape(opt) + r"\s+<", text) is None, (opt, text)
    # the value options keep their type
    if path == ("identify",):
        assert re.search(r"--sigma-mm\s+<float>", text)
        assert re.search(r"--strict\s+--no-strict\s+Treat every warning", text)


def test_the_root_help_lists_version_without_a_type() -> None:
    text = _help(())
    assert re.search(r"--version\s+Print the version and exit", text)


def _bracketed(command: object) -> set[str]:
    """The ``[words]`` a command's help texts give (escaped for Rich or not)."""
    texts = [getattr(command, "help", None) or ""]
    texts += [getattr(p, "help", None) or "" for p in getattr(command, "params", [])]
    found = set()
    for text in texts:
        for m in re.finditer(r"\\?\[([A-Za-z_|*.0-9 ]+)\]", text):
            found.add(m.group(1))
    return found


@pytest.mark.parametrize("path", COMMANDS, ids=lambda p: " ".join(p) or "pkmcal")
def test_help_shows_its_square_brackets(path: tuple[str, ...]) -> None:
    """Rich markup would eat ``[printer]``: every bracketed word of a help text is shown as written."""
    command = TREE[path]
    words = _bracketed(command)
    text = _flat(_help(path))
    for word in words:
        assert f"[{word}]" in text, (word, text)


def test_import_klipper_help_names_the_sections() -> None:
    text = _flat(_help(("import", "klipper")))
    for section in ("[printer]", "[stepper_a|b|c]", "[delta_calibrate]", "[firmware]"):
        assert section in text


def test_plan_model_lists_its_choices() -> None:
    text = _flat(_help(("plan",)))
    assert "kind linear_delta: <complete|classical|classical-tilt>" in text
    assert "kind delta: <complete|simplified>" in text


# ------------------------------------------------------------------------------------------ bad input
ROOT = Path(__file__).resolve().parents[1]
KIT = ROOT / "examples" / "kit_printer.toml"
IRB = ROOT / "examples" / "irb360.toml"


def _refused(*args: str | Path, cwd: Path) -> str:
    done = run_cli(*args, cwd=cwd)
    assert done.returncode == 2, (done.stdout, done.stderr)
    assert "Traceback" not in done.stderr
    return " ".join(done.stderr.split())


@pytest.mark.parametrize("command", ["plan", "study"])
def test_an_implausible_tool_is_refused(tmp_path: Path, command: str) -> None:
    """A tool 5 m from the plate of a printer with 300 mm rods is a typing or unit error."""
    args: tuple[str, ...] = (
        ("plan", "--robot", str(KIT), "--out", "p.csv", "--poses", "20")
        if command == "plan"
        else ("study", "montecarlo", "--robot", str(KIT), "--out", "study")
    )
    err = _refused(*args, "--tool", "0,0,-5000", cwd=tmp_path)
    assert "--tool '0,0,-5000': 5000 mm from the plate's centre" in err
    assert "characteristic length (300 mm" in err
    assert not any(tmp_path.iterdir())


def test_a_tool_within_the_robots_size_is_taken(tmp_path: Path) -> None:
    done = run_cli(
        "plan", "--robot", KIT, "--out", "p.csv", "--poses", "12", "--tool", "0,0,-400",
        "--candidates", "300", cwd=tmp_path,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "0, 0, -400" in done.stdout


@pytest.mark.parametrize(
    ("args", "option"),
    [
        (("plan", "--robot", str(IRB), "--out", "p.csv", "--poses", "20", "--candidates"), "--candidates"),
        (
            ("study", "montecarlo", "--robot", str(IRB), "--out", "s", "--plan-candidates"),
            "--plan-candidates",
        ),
    ],
)
def test_too_many_candidates_are_refused_before_drawing_them(
    tmp_path: Path, args: tuple[str, ...], option: str
) -> None:
    """A billion candidates ended in a MemoryError traceback: refused at the stated limit."""
    from pkmcal.cli.plan import MAX_CANDIDATES

    err = _refused(*args, "1000000000", cwd=tmp_path)
    assert f"{option} must be between 10 and {MAX_CANDIDATES}" in err
    assert "got 1000000000" in err


def test_a_huge_number_in_a_csv_is_cut_in_its_error(tmp_path: Path) -> None:
    (tmp_path / "h.csv").write_text("q1,q2,q3,z\n" + "1" * 100_000 + ",300,300,0\n")
    err = _refused("identify", "--robot", KIT, "--heights", "h.csv", "--out", "c.json", cwd=tmp_path)
    assert "h.csv, row 2, column q1: '1111111111111111111111111111111111111111'... (100000 characters)" in err
    assert len(err) < 300


def test_a_fixed_value_that_is_not_finite_names_the_option(tmp_path: Path) -> None:
    (tmp_path / "h.csv").write_text("q1,q2,q3,z\n300,300,300,0\n")
    err = _refused(
        "identify", "--robot", KIT, "--heights", "h.csv", "--out", "c.json", "--fix", "rod1=nan", cwd=tmp_path
    )
    assert "--fix 'rod1=nan': expected NAME=VALUE with finite numbers" in err


def test_main_cuts_a_huge_word_no_reader_cut() -> None:
    from pkmcal.errors import SHOWN_CHARS

    text = cli._cut_long_words("bad value " + "7" * 5000 + " here")
    assert text == f"bad value {'7' * SHOWN_CHARS}... (5000 characters) here"
    assert cli._cut_long_words("a short/path/name 12.5") == "a short/path/name 12.5"


def test_a_simulate_truth_file_is_not_taken_as_a_calibration(tmp_path: Path) -> None:
    """The truth file has a minimal calibration's keys (model, robot, parameters): each command that reads
    a calibration refuses it, saying what it is."""
    done = run_cli(
        "simulate", "--robot", KIT, "--out", "m.csv", "--truth", "truth.json", "--poses", "12", cwd=tmp_path
    )
    assert done.returncode == 0, done.stderr
    (tmp_path / "targets.csv").write_text("x,y,z\n0,0,10\n")
    (tmp_path / "p.gcode").write_text("G1 X0 Y0 Z5\n")
    commands = [
        ("export", "klipper", "truth.json"),
        ("report", "truth.json", "--out", "r.html"),
        (
            "compensate",
            "--robot",
            str(KIT),
            "--calibration",
            "truth.json",
            "--targets",
            "targets.csv",
            "--out",
            "q.csv",
        ),
        (
            "filter-gcode",
            "p.gcode",
            "--calibration",
            "truth.json",
            "--firmware",
            "klipper",
            "--out",
            "o.gcode",
        ),
        ("plan", "--robot", str(KIT), "--out", "p.csv", "--poses", "20", "--from", "truth.json"),
    ]
    for args in commands:
        err = _refused(*args, cwd=tmp_path)
        assert "truth.json" in err and "is a pkmcal simulate truth file" in err, (args, err)
        assert "not a calibration" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.csv", "p.gcode", "targets.csv", "truth.json"]


# ----------------------------------------------------------------------------- the README's printer path
def _readme_printer_commands() -> list[list[str]]:
    """The README's printer workflow: the fenced block that starts with ``pkmcal import klipper``."""
    import shlex

    text = (ROOT / "README.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```\n(pkmcal import klipper.*?)```", text, flags=re.S)
    assert len(blocks) == 1
    return [shlex.split(line.split("  #")[0])[1:] for line in blocks[0].splitlines() if line.strip()]


def test_the_readme_printer_workflow_runs_on_the_example_printer_cfg(tmp_path: Path) -> None:
    """import klipper -> identify (heights and distances) -> export klipper -> filter-gcode, as the README
    writes them, on examples/printer.cfg; then the same with heights only."""
    import shutil

    (tmp_path / "examples").mkdir()
    shutil.copy(ROOT / "examples" / "printer.cfg", tmp_path / "examples" / "printer.cfg")
    (tmp_path / "print.gcode").write_text("G28\nM83\nG1 X0 Y0 Z5 F3000\nG1 X30 Y20 Z0.3\nG1 X-30 Y20 E1.5\n")
    commands = _readme_printer_commands()
    assert [c[0] for c in commands] == ["import", "identify", "export", "filter-gcode"]
    assert "examples/printer.cfg" in commands[0]
    outputs = {}
    for args in commands:
        done = run_cli(*args, cwd=tmp_path)
        assert done.returncode == 0, (args, done.stderr)
        outputs[args[0]] = done
    assert "43 heights to heights.csv, 12 distances to d.csv (Klipper import)" in _flat(
        outputs["import"].stdout
    )
    export = outputs["export"].stdout
    for section in ("[printer]", "[stepper_a]", "[stepper_b]", "[stepper_c]"):
        assert section in export
    assert "delta_radius = 14" in export and "arm_length = 30" in export
    assert (tmp_path / "print-cal.gcode").read_text().count("G1 ") >= 3
    # The path: heights alone, the classical model, Klipper's settings back.
    done = run_cli(
        "identify",
        "--robot",
        "robot.toml",
        "--heights",
        "heights.csv",
        "--model",
        "classical",
        "--out",
        "h.json",
        cwd=tmp_path,
    )
    assert done.returncode == 0, done.stderr
    done = run_cli("export", "klipper", "h.json", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "position_endstop = " in done.stdout
    # --height beyond the printer's reach (it gave the numbers of --height 100): refused, naming it
    err = _refused("export", "klipper", "h.json", "--height", "1e6", cwd=tmp_path)
    assert "--height 1e+06 mm is out of the printer's reach" in err
    reach = float(re.search(r"the nozzle reaches ([0-9.]+) mm above the bed at most", err).group(1))  # type: ignore[union-attr]
    assert 200 < reach < 300  # the kit printer: carriages homed 300 mm above the nozzle's bed height
    # another firmware than the one imported from: refused by design (the README says so)
    err = _refused("export", "reprap", "h.json", cwd=tmp_path)
    assert "the robot's [firmware] table is for 'klipper', not 'reprap'" in err
    done = run_cli("export", "klipper", "h.json", "--height", f"{reach - 1:g}", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert f"z 0-{reach - 1:g} mm" in _flat(done.stderr)


def test_the_example_printer_cfg_is_the_kit_printer() -> None:
    """examples/printer.cfg and examples/kit_printer.toml describe the same printer (delta radius R - r,
    arms, print radius); its saved block holds the 43 points its [delta_calibrate] lists."""
    from pkmcal.io.robot_file import load_robot
    from pkmcal.robots import get_kind
    from pkmcal.robots.firmware import ImportOptions

    kit = load_robot(KIT).geometry
    text = (ROOT / "examples" / "printer.cfg").read_text(encoding="utf-8")
    imp = (
        get_kind("linear_delta").firmware_named("klipper").import_config(text, "printer.cfg", ImportOptions())
    )
    g = imp.robot.geometry
    assert g.effector_radius == kit.effector_radius and g.print_radius == kit.print_radius
    assert abs(g.tower_radius - kit.tower_radius) < 0.5 and abs(g.rod_length - kit.rod_length) < 1.0
    assert tuple(g.tcp) == tuple(kit.tcp)
    assert imp.heights_z.size == 43 and imp.distances.size == 12
    points = re.search(r"^points:\n((?:    .*\n)+)", text, flags=re.M)
    assert points is not None and len(points.group(1).splitlines()) == 43


@pytest.mark.parametrize(
    ("line", "bad", "message"),
    [
        ("#*# height3 = 1.25", "#*# height3 = 1e9", "height3 = 1e+09 mm is not a plausible height"),
        ("#*# height0 = 1.25", "#*# height0 = -400", "height0 = -400 mm is not a plausible height"),
        ("#*# distance2 = ", "#*# distance2 = 5000", "distance2 = 5000 mm is not a plausible distance"),
    ],
)
def test_an_implausible_saved_value_is_refused_at_import(
    tmp_path: Path, line: str, bad: str, message: str
) -> None:
    """``#*# height3 = 1e9`` was imported with exit 0 and refused by identify later: the import names the
    file, the line, the key and the value."""
    text = (ROOT / "examples" / "printer.cfg").read_text(encoding="utf-8")
    lines = text.splitlines(keepends=True)
    k = next(i for i, ln in enumerate(lines) if ln.startswith(line))
    lines[k] = bad + "\n"
    (tmp_path / "printer.cfg").write_text("".join(lines))
    err = _refused(
        "import", "klipper", "printer.cfg", "--robot-out", "r.toml", "--heights-out", "h.csv", cwd=tmp_path
    )
    assert f"printer.cfg line {k + 1} ([delta_calibrate] {bad.split()[1]} in the SAVE_CONFIG block)" in err
    assert message in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["printer.cfg"]


def test_study_says_what_a_missing_interval_bound_is(tmp_path: Path) -> None:
    """Two draws give no interval bound for any percentile: the table's ``-`` is explained, with the draws
    each percentile needs (the distribution-free interval's order statistics)."""
    import numpy as np

    import pkmcal
    from pkmcal.io.measurements import write_joints
    from pkmcal.montecarlo.results import min_draws_for
    from pkmcal.robots import as_model
    from pkmcal.simulation import workspace_joints

    model = as_model(pkmcal.load_robot(IRB), "complete")
    write_joints(tmp_path / "poses.csv", workspace_joints(model, 30, np.random.default_rng(3)), model.joints)
    done = run_cli(
        "study", "montecarlo", "--robot", IRB, "--out", "study", "--plan", "poses.csv", "--draws", "2",
        "--seed", "5", "--region-poses", "4", "--strategy", "none", "--scheduler", "sync", "--no-progress",
        cwd=tmp_path,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    out = _flat(done.stdout)
    assert "[-, -]" in out
    need = ", ".join(f"p{p} {min_draws_for(p / 100)}" for p in (50, 95, 99))
    assert need == "p50 6, p95 72, p99 368"
    assert (
        "-: an interval bound that 2 draws cannot give (the distribution-free 95 % interval from order "
        f"statistics); both bounds need at least: {need} draws"
    ) in out


def test_the_low_rank_warning_and_the_summary_give_the_same_rank() -> None:
    """Poses bunched in a corner: the summary's rank (well-determined parameters) and the warning's count
    of independent combinations (the held ones too) were printed side by side unexplained (rank 18 of 51
    beside 'the data identify 34'); the warning now splits its count into the summary's rank and the rest."""
    import numpy as np

    from pkmcal import Validation, identify
    from pkmcal.robots.rotary_delta import complete as delta
    from pkmcal.robots.rotary_delta.classical import DeltaGeometry
    from pkmcal.simulation import random_errors, simulate_measurements

    g = DeltaGeometry()
    rng = np.random.default_rng(3)
    dk = random_errors(delta.COMPLETE_LAYOUT, 0.3, 0.03, rng)
    q = np.radians(-10.0) + rng.uniform(0.0, np.radians(0.5), (40, 3))
    meas = simulate_measurements(g, dk, q, 0.01, 0.002, rng)
    cal = identify(
        g, meas, method="first-order", validation=Validation("none"), sigma_mm=0.01, sigma_deg=0.002
    )
    rec = cal.record
    assert rec is not None
    ident = rec.identifiability
    (warning,) = [w for w in rec.warnings if w.code == "rank-low"]
    m = re.search(
        r"the data see (\d+) independent combinations of the 51 parameters left free \((\d+) well "
        r"determined: the summary's rank; (\d+) determined too poorly to fit: held\)",
        warning.message,
    )
    assert m is not None, warning.message
    total, well, poor = (int(v) for v in m.groups())
    assert well == ident.rank and poor == len(ident.poorly_determined) and total == well + poor
    assert ident.rank < total  # the case of the issue: the two numbers differ, and the warning says why


def test_plan_explains_unseen_rms_and_prints_the_planned_count(tmp_path: Path) -> None:
    done = run_cli(
        "plan", "--robot", KIT, "--out", "p.csv", "--poses", "30", "--measure", "heights",
        "--model", "classical", cwd=tmp_path,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    out = _flat(done.stdout)
    assert (
        "unseen RMS: the part of a tool's error these measurements cannot see (for errors of 0.3 mm, "
        "0.03 deg)" in out
    )
    assert "30 (the plan)" in out
    assert "the last row is the plan of 30 poses" in out


def test_the_how_many_table_keeps_the_plans_row_below_full_rank() -> None:
    """Greedy nested plans all below full rank (no row to show): the table still gives the plan's row."""
    from pkmcal.cli import console
    from pkmcal.cli.plan import _print_how_many

    rec = {
        "poses": 9,
        "included": 0,
        "how_many": [{"poses": k, "tcp_rms_mm": None, "tcp_max_mm": None} for k in range(1, 10)],
        "efficiency": {"tcp_bound_rms_mm": 0.2},
        "predicted": {"tcp_rms_mm": 0.25, "tcp_max_mm": 0.4},
    }
    with console.capture() as cap:
        _print_how_many(rec, Path("p_how_many.png"))
    out = _flat(cap.get())
    assert "9 (the plan)" in out and "0.25" in out and "0.4" in out
    assert "(the greedy selection is below full rank up to it)" in out


@pytest.mark.benchmark
def test_the_example_printer_cfg_is_what_its_generator_writes() -> None:
    """The saved block of examples/printer.cfg is tests/example_printer_cfg.py's simulation, to the byte.

    A benchmark (15 s: Klipper's coordinate descent in Python): run ``pytest -m benchmark -k example_printer``
    after changing the generator, the kit printer or the firmware import; the example's use is tested on
    every run (``test_the_readme_printer_workflow_runs_on_the_example_printer_cfg``)."""
    from example_printer_cfg import EXAMPLE, example_text

    current = EXAMPLE.read_text(encoding="utf-8")
    assert example_text(current) == current


@pytest.mark.parametrize("text", ["kfold:abc", "kfold:nan", "kfold:inf", "kfold:" + "9" * 5000])
def test_a_validation_that_is_not_a_number_is_refused_not_a_traceback(text: str) -> None:
    from pkmcal.errors import PkmcalError
    from pkmcal.identification.workflow import Validation

    with pytest.raises(PkmcalError, match=r"validation must be kfold:K \(K >= 2\)") as info:
        Validation.parse(text)
    assert len(str(info.value)) < 200


def test_more_folds_than_measurements_skip_the_validation_at_once(tmp_path: Path) -> None:
    """kfold:1e20 built 1e20 folds (endless); more folds than poses is skipped, as too few poses."""
    done = run_cli("simulate", "--robot", KIT, "--out", "m.csv", "--poses", "20", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    done = run_cli(
        "identify", "--robot", KIT, "--measurements", "m.csv", "--out", "c.json", "--validate", "kfold:1e20",
        cwd=tmp_path,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "validation skipped: too few poses (20) for this validation" in _flat(done.stdout + done.stderr)
