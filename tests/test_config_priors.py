"""What the robot file's values are known to (identification.config_priors) and the default model (issue 19).

The default path of a printer owner (``identify`` with heights and no ``--model``): the classical model, the
rods kept at the config's values where the data do not determine them, fitted with a prior where they do;
7 heights are used, never refused; and the export then gives the firmware's own calibration back.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cli_runner import run_cli
from pkmcal.errors import PkmcalError
from pkmcal.identification.config_priors import HOLD_FACTOR, data_std
from pkmcal.identification.firmware_export import export_calibration, export_terms
from pkmcal.identification.problem import Problem
from pkmcal.identification.workflow import Validation, identify
from pkmcal.io.calibration_file import read_calibration, write_calibration
from pkmcal.io.measurements import write_heights
from pkmcal.robots import get_kind
from pkmcal.robots.firmware import HEIGHTS_ONLY_WEIGHTS, XY_SEEN_WEIGHTS
from pkmcal.robots.linear_delta import ROD_TOLERANCE_MM
from pkmcal.robots.linear_delta.firmware.fit import fit_probe
from pkmcal.studies.linear_delta import side_by_side as sbs
from pkmcal.studies.linear_delta.printer import PrinterStudyConfig

NONE = Validation.parse("none")
RODS = ("rod1", "rod2", "rod3")


@pytest.fixture(scope="module")
def printer() -> sbs.Printer:
    return sbs.simulate(PrinterStudyConfig(seed=1))


def _identify(printer: sbs.Printer, which: str, **kw: object) -> object:
    h, d = printer.sets[which]
    return identify(
        printer.data.robot,
        sbs._measurements(h, d),
        sigma_height_mm=0.005,
        sigma_distance_mm=0.02,
        validation=NONE,
        **kw,  # type: ignore[arg-type]
    )


def test_the_default_model_follows_the_data() -> None:
    kind = get_kind("linear_delta")
    assert kind.model_for(has_positions=False) == "classical"
    assert kind.model_for(has_positions=True) == "complete"
    assert get_kind("delta").model_for(has_positions=False) == "complete"


def test_data_std_is_the_marginal_std_of_the_free_fit(printer: sbs.Printer) -> None:
    """The data's std of a rod (the Schur complement) is the std the fit without priors gives it, when the
    problem has full column rank over the free columns (here: the towers' rigid motion fixed)."""
    h, d = printer.sets["44+object"]
    m = sbs._measurements(h, d)
    rigid = {"radius1": 0.0, "radius2": 0.0, "angle3": 0.0}
    cal = identify(printer.data.robot, m, model="classical", sigma_height_mm=0.005, sigma_distance_mm=0.02,
                   validation=NONE, method="first-order", config_priors=False, fix=rigid)  # fmt: skip
    problem = Problem(printer.data.robot, m, "classical", False, None, False, 0.01, 1e-4,
                      sigma_height_mm=0.005, sigma_distance_mm=0.02)  # fmt: skip
    lay = problem.layout
    free = [j for j, n in enumerate(lay.names) if n not in rigid]
    got = data_std(problem, [lay.index(n) for n in RODS], free)
    assert cal.record is not None
    want = [cal.record.parameter(n).std for n in RODS]
    assert all(g is not None for g in got)
    np.testing.assert_allclose(got, want, rtol=1e-6)


@pytest.mark.parametrize(("which", "action"), [("7", "held"), ("44", "held"), ("44+object", "prior")])
def test_rods_held_where_the_data_do_not_determine_them(
    printer: sbs.Printer, which: str, action: str
) -> None:
    cal = _identify(printer, which)
    rec = cal.record  # type: ignore[attr-defined]
    assert cal.model == "classical"  # type: ignore[attr-defined]
    assert set(rec.options.config) == set(RODS)
    for name in RODS:
        p = rec.parameter(name)
        reason = rec.options.config[name]
        if action == "held":
            assert p.status == "held" and p.value == 0.0 and p.std is None
            assert reason.startswith("kept at the config's value")
            assert not rec.options.fixed  # the user fixed nothing: the config's holds are not --fix
        else:
            assert p.status == "identified" and p.std is not None and p.std < ROD_TOLERANCE_MM
            assert reason.startswith("fitted with the config's value as a prior")
        assert name not in rec.options.fixed and name not in rec.options.priors
    if which == "44":  # the data see the rods, but worse than twice what the config knows
        stds = [float(rec.options.config[n].split(" to ")[1].split(" mm")[0]) for n in RODS]
        assert min(stds) > HOLD_FACTOR * ROD_TOLERANCE_MM


def test_the_decisions_survive_the_file(printer: sbs.Printer) -> None:
    rec = _identify(printer, "44").record  # type: ignore[attr-defined]
    back = read_calibration(write_calibration(rec), source="test")
    assert dict(back.options.config) == dict(rec.options.config)
    assert [p.status for p in back.parameters] == [p.status for p in rec.parameters]


def test_the_users_fix_and_prior_win(printer: sbs.Printer) -> None:
    rec = _identify(printer, "44", fix={"rod1": 0.2}, priors={"rod2": (0.0, 1.0)}).record  # type: ignore[attr-defined]
    assert "rod1" not in rec.options.config and "rod2" not in rec.options.config
    assert rec.options.fixed == {"rod1": 0.2} and set(rec.options.priors) == {"rod2"}
    assert rec.parameter("rod1").status == "fixed" and rec.parameter("rod1").value == pytest.approx(0.2)
    off = _identify(printer, "44", config_priors=False).record  # type: ignore[attr-defined]
    assert not off.options.config and off.parameter("rod1").status == "identified"


@pytest.mark.parametrize("which", ["7", "13", "44"])
@pytest.mark.parametrize("name", ["klipper", "reprap", "marlin"])
def test_the_default_path_gives_the_firmwares_own_calibration_from_heights(
    printer: sbs.Printer, which: str, name: str
) -> None:
    """Heights alone: what the default path exports leaves the printer as the firmware's own calibration
    does (the same six directions, the same optimum), to a micrometre on each score."""
    cal = _identify(printer, which)
    result, terms = export_calibration(cal, cal.record, name)  # type: ignore[attr-defined]
    assert terms.planar_motion and result.covered_fraction == 1.0
    fw = get_kind("linear_delta").firmware_named(name)
    ours = sbs._scores(printer, fw, dict(result.fit.settings))
    own = sbs.firmware_own(printer, name, which)
    for k in sbs.SCORES:
        assert ours[k] == pytest.approx(own[k], abs=1e-3), k


def test_seven_heights_are_used_and_export_refits_klippers_values(printer: sbs.Printer) -> None:
    """Klipper's 7 default points: identify fits what they determine; the export, in Klipper's
    kinematics, puts the nozzle at the probed heights as well as DELTA_CALIBRATE's own values do."""
    h, _ = printer.sets["7"]
    cal = _identify(printer, "7")
    rec = cal.record  # type: ignore[attr-defined]
    assert rec.identifiability.rank == 6 and rec.measurement.n_heights == 7
    kl = get_kind("linear_delta").firmware_named("klipper")
    result, _ = export_calibration(cal, rec, kl)  # type: ignore[arg-type]
    own = fit_probe(kl, printer.data.robot, h.q, h.z, kl.PROBE_KEYS)
    ours = kl.nozzle_of(h.q, result.fit.settings, printer.data.robot)[:, 2] - h.z
    assert np.sqrt(np.mean(ours**2)) <= own.height_rms_mm + 1e-6


def test_cli_default_path_on_seven_heights(tmp_path: Path, printer: sbs.Printer) -> None:
    """``identify --heights`` (no --model) on 7 heights: no refusal; the summary says which values stay."""
    from pkmcal.io.robot_file import robot_to_toml

    robot = tmp_path / "robot.toml"
    robot.write_text(robot_to_toml(printer.data.robot), encoding="utf-8")
    h, _ = printer.sets["7"]
    write_heights(
        tmp_path / "h.csv", h, get_kind("linear_delta").model(printer.data.robot, "classical").joints
    )
    out = tmp_path / "c.json"
    res = run_cli("identify", "--robot", robot, "--heights", tmp_path / "h.csv", "--sigma-height-mm", "0.005",
                  "--out", out)  # fmt: skip
    assert res.returncode == 0, res.stderr
    text = res.stdout + res.stderr
    assert "classical" in text and "kept at the config's value" in text
    res = run_cli("export", "klipper", out)
    assert res.returncode == 0, res.stderr
    assert "delta_radius" in res.stdout


def test_an_unknown_model_lists_auto() -> None:
    kind = get_kind("linear_delta")
    with pytest.raises(PkmcalError, match="model must be one of auto, complete"):
        identify(kind.default_robot(), sbs._measurements(*sbs.simulate(PrinterStudyConfig()).sets["7"]),
                 model="virtual")  # fmt: skip


@pytest.mark.parametrize(
    ("which", "expected"), [("44", HEIGHTS_ONLY_WEIGHTS), ("44+object", XY_SEEN_WEIGHTS)]
)
def test_the_export_weights_follow_what_was_measured(
    printer: sbs.Printer, which: str, expected: tuple[float, float, float]
) -> None:
    """Heights alone: x, y weighted down (nothing saw them); with distances, x and y were seen and the
    heights weigh 3 times them. Each choice is in the notes."""
    terms = export_terms(_identify(printer, which).record)  # type: ignore[attr-defined]
    assert terms.weights == expected
    word = "nothing in x, y" if which == "44" else "saw x and y"
    assert any(word in n for n in terms.notes), terms.notes
    assert export_terms(None).weights is None  # a parameters-only file: nothing known, equal weights
