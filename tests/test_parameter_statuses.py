"""One status per parameter, the same in the summary, the calibration file and the report (issue 19).

Seen before: ``rank 42 of 51 (42 identified, 7 held, 2 absorbed)`` named ``bp11_x`` "identified as
bp11_x - 0.57735*bp11_y" while ``bp11_y`` had a value and a std of its own; the report marked ``bp11_y``
"identifiable: no / estimated: yes"; a parameter "held at its first-order value" kept that value in the
file (``a11_x = -0.52 mm`` here) and a held parameter was warned about as "identified beyond 5 mm".
"""

from __future__ import annotations

import html
import json
import re
from pathlib import Path

import numpy as np
import pytest

import pkmcal
from cli_runner import run_cli
from figure_digest import digest_figures
from pkmcal import robots
from pkmcal.data import Heights, combine_measurements
from pkmcal.identification import checks
from pkmcal.identification import workflow as wf
from pkmcal.identification.nonlinear import identify_nonlinear
from pkmcal.identification.result import STATUSES, status_text
from pkmcal.io.calibration_file import read_calibration
from pkmcal.params import ParameterLayout
from pkmcal.simulation import random_errors

ROOT = Path(__file__).resolve().parents[1]
IRB360 = ROOT / "examples" / "irb360.toml"
PRINTER = ROOT / "examples" / "kit_printer.toml"


def _words(text: str) -> str:
    """The console's text with its line wrapping undone."""
    return re.sub(r"\s+", " ", text)


def _listed(summary: str, head: str) -> list[str]:
    """The names the summary lists after ``head ...: `` (one line of the summary, wrapped or not)."""
    m = re.search(
        re.escape(head) + r"[^)]*\): (.*?) (?:residuals before|bed plane|fixed by|excluded by|held at)",
        summary,
    )
    return [] if m is None else [n.split(" = ")[0] for n in m.group(1).split(", ")]


def _report_statuses(report: str) -> dict[str, str]:
    """``{name: status text}`` of the report's parameter table (its 5-column rows)."""
    row = re.compile(
        r"<tr[^>]*><td>([A-Za-z0-9_]+)</td><td[^>]*>[^<]*</td><td[^>]*>[^<]*</td><td>[^<]*</td><td>([^<]*)</td></tr>"
    )
    return {m.group(1): html.unescape(m.group(2)) for m in row.finditer(report)}


@pytest.fixture(scope="module")
def delta_run(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    """The issue's reproduction: 60 simulated full poses of the rotary Delta, identified (nonlinear)."""
    d = tmp_path_factory.mktemp("statuses")
    res = run_cli(
        "simulate", "--robot", IRB360, "--poses", "60", "--seed", "1",
        "--out", d / "m.csv", "--truth", d / "t.json",
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    with digest_figures():  # the report's words are checked, not its figures (tests/figure_digest.py)
        res = run_cli(
            "identify", "--robot", IRB360, "--measurements", d / "m.csv", "--out", d / "c.json",
            "--report", d / "r.html", "--validate", "none",
        )  # fmt: skip
    assert res.returncode == 0, res.stderr
    return {
        "summary": _words(res.stdout),
        "file": json.loads((d / "c.json").read_text()),
        "report": (d / "r.html").read_text(),
    }


def test_each_parameter_has_one_status_in_the_summary_the_file_and_the_report(
    delta_run: dict[str, object],
) -> None:
    summary, data, report = delta_run["summary"], delta_run["file"], delta_run["report"]
    assert isinstance(summary, str) and isinstance(data, dict) and isinstance(report, str)
    rec = read_calibration(data)
    status = {p.name: p.resolved_status for p in rec.parameters}
    assert set(status.values()) <= set(STATUSES) and len(status) == 51
    # The file: only identified parameters have a std and count as estimated; the lists agree.
    for p in rec.parameters:
        assert (p.std is not None) == (status[p.name] == "identified") == bool(p.estimated)
        assert p.identifiable == (status[p.name] in ("identified", "held"))
    ident = rec.identifiability
    assert ident.rank == len(ident.base) == sum(1 for s in status.values() if s == "identified")
    assert set(ident.base) == {n for n, s in status.items() if s == "identified"}
    assert set(ident.unidentifiable) == {n for n, s in status.items() if s == "absorbed"}
    assert (
        set(ident.poorly_determined) == set(ident.held or ()) == {n for n, s in status.items() if s == "held"}
    )
    assert ident.status_counts == {st: list(status.values()).count(st) for st in STATUSES}
    # The summary: the rank line's counts, the table of the identified ones, the absorbed list.
    counts = re.search(r"rank (\d+) of 51 \(([^)]*)\)", summary)
    assert counts is not None and int(counts.group(1)) == ident.rank
    said = {
        m.group(2): int(m.group(1))
        for m in re.finditer(r"(\d+) (identified|absorbed|held|fixed|excluded)", counts.group(2))
    }
    assert said == {st: n for st, n in ident.status_counts.items() if n}
    in_table = set(re.findall(r"│ ([a-z0-9_]+) +│ +-?[0-9.e-]+ │", summary))
    assert in_table == set(ident.base)
    assert set(_listed(summary, "absorbed (")) == set(ident.unidentifiable)
    # The report: the same status, in the same words, for every parameter.
    shown = _report_statuses(report)
    assert set(shown) >= set(status)
    for p in rec.parameters:
        assert shown[p.name] == status_text(p, ident.combinations, ident.held or ()), p.name
    assert "identifiable</th>" not in report and "estimated</th>" not in report


def test_a_combination_names_only_absorbed_parameters(delta_run: dict[str, object]) -> None:
    """A base member "identified as X - c*Y": Y is absorbed into X (no value, no std of its own)."""
    data = delta_run["file"]
    assert isinstance(data, dict)
    rec = read_calibration(data)
    by_name = {p.name: p for p in rec.parameters}
    combos = rec.identifiability.combinations
    assert combos, "the full-pose Delta has absorbed parameters"
    for base, text in combos.items():
        assert by_name[base].resolved_status == "identified" and text.startswith(base)
        for other in re.findall(r"[+-] (?:[0-9.e-]+\*)?([A-Za-z0-9_]+)", text[len(base) :]):
            p = by_name[other]
            assert p.resolved_status == "absorbed", (base, text, other)
            assert p.std is None and p.value == 0.0 and base in (p.absorbed_into or ())
    # Every parameter not estimated is at its nominal value (error 0): none keeps a first-order value.
    assert all(p.value == 0.0 for p in rec.parameters if p.resolved_status != "identified")


def test_a_held_parameter_is_at_its_nominal_value_and_not_judged_as_identified() -> None:
    """Heights alone see one direction of the classical printer only weakly: it is held at 0 (the config's
    value), the others refitted without it, and the error-size check judges identified errors only."""
    printer = pkmcal.load_robot(PRINTER)
    real = robots.model_of(printer, "classical")
    rng = np.random.default_rng(11)
    dk = random_errors(real.layout, 0.3, 0.2, rng)
    r = 110.0 * np.sqrt(rng.uniform(0.0, 1.0, 60))
    a = rng.uniform(0.0, 2 * np.pi, 60)
    x = np.column_stack([r * np.cos(a), r * np.sin(a), np.zeros(60)])
    heights = Heights(q=real.inverse_joints(x, dk), z=rng.normal(size=60) * 0.01)
    m = combine_measurements(None, heights, None, real.joints)
    # The weak-direction hold (the robot file's own tolerances off: they would hold the rods first).
    rec = pkmcal.identify(
        printer, m, model="classical", validation=wf.Validation("none"), config_priors=False
    ).record
    held = [p for p in rec.parameters if p.resolved_status == "held"]
    assert len(held) == 1 and rec.identifiability.held == (held[0].name,)
    assert held[0].value == 0.0 and held[0].std is None and "nominal value" in (held[0].reason or "")
    assert rec.nonlinear is not None and held[0].name not in rec.nonlinear.free
    # With a prior too wide to determine it, the held parameter sits at the prior's value.
    wide = (0.05, 1.0) if held[0].unit == "deg" else (0.05, 10.0)
    with_prior = pkmcal.identify(
        printer,
        m,
        model="classical",
        priors={held[0].name: wide},
        validation=wf.Validation("none"),
        config_priors=False,
    ).record.parameter(held[0].name)
    assert with_prior.resolved_status == "held" and with_prior.value == pytest.approx(0.05, abs=1e-12)
    assert "prior" in (with_prior.reason or "")
    # A held parameter (whatever its value) is not an identified error; an identified one is judged.
    big = [*rec.parameters]
    k = big.index(held[0])
    from dataclasses import replace

    big[k] = replace(held[0], value=7.08)
    assert checks.check_error_sizes(big, printer) is None
    big[k] = replace(held[0], value=7.08, status="identified", std=0.1)
    w = checks.check_error_sizes(big, printer)
    assert w is not None and f"{held[0].name} = 7.08" in w.message


def test_identify_nonlinear_holds_the_parameters_outside_the_free_set_at_hold() -> None:
    """Two parameters, the second invisible to the data: it stays at ``hold`` (not at the start)."""
    lay = ParameterLayout(names=("a", "b"), units=("mm", "mm"))
    t = np.linspace(0.0, 1.0, 20)
    y = 0.3 + 0.1 * t

    def residual(p: np.ndarray) -> np.ndarray:
        return y - (p[0] + 0.1 * t + 1e-9 * p[1] * t)

    def jacobian(p: np.ndarray) -> np.ndarray:
        return np.column_stack([np.ones_like(t), 1e-9 * t])

    sig = np.full(t.size, 0.01)
    out = identify_nonlinear(
        residual, jacobian, lay, sig, ["mm"] * t.size, np.array([0.2, 5.0]), hold=[0.0, 0.25]
    )
    assert out.identifiability.base == (0,)
    assert out.full_vector()[1] == 0.25 and abs(out.full_vector()[0] - 0.3) < 1e-9
    default = identify_nonlinear(residual, jacobian, lay, sig, ["mm"] * t.size, np.array([0.2, 5.0]))
    assert default.full_vector()[1] == 5.0  # without hold: the start, as documented
