"""Heights and distances are spoken of as heights and distances, not as poses (issue 19).

Seen before: warnings named ``--sigma-mm, --sigma-deg`` for heights (whose noise is ``--sigma-height-mm``),
"2 pose(s) look like bad measurements ... distance distance9", and the report of a heights-only calibration
said "measured: none", "position only: yes", labelled its bars "height height0" and charted the heights
under "Position residual of each pose".
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

import pkmcal
from cli_runner import run_cli
from figure_digest import digest_figures
from pkmcal import robots
from pkmcal.data import Distances, Heights
from pkmcal.identification import checks
from pkmcal.io.measurements import write_distances, write_heights
from pkmcal.simulation import random_errors

ROOT = Path(__file__).resolve().parents[1]
PRINTER = ROOT / "examples" / "kit_printer.toml"


@pytest.fixture(scope="module")
def printer_data(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    """A classical printer probed at 40 points (labels ``height0`` ..., as an import names them) and 12
    distances (``distance0`` ...), one distance 1 mm off; 0.01 mm noise."""
    d = tmp_path_factory.mktemp("wording")
    printer = pkmcal.load_robot(PRINTER)
    real = robots.model_of(printer, "classical")
    rng = np.random.default_rng(5)
    dk = random_errors(real.layout, 0.1, 0.05, rng)
    r = 110.0 * np.sqrt(rng.uniform(0.0, 1.0, 40))
    a = rng.uniform(0.0, 2 * np.pi, 40)
    x = np.column_stack([r * np.cos(a), r * np.sin(a), np.zeros(40)])
    h = Heights(
        q=real.inverse_joints(x, dk),
        z=rng.normal(size=40) * 0.01,
        labels=tuple(f"height{k}" for k in range(40)),
    )
    write_heights(d / "h.csv", h, real.joints)

    def points() -> np.ndarray:
        return np.column_stack([rng.uniform(-80, 80, (12, 2)), rng.uniform(5.0, 150.0, 12)])

    qa, qb = real.inverse_joints(points(), dk), real.inverse_joints(points(), dk)
    dist = np.linalg.norm(real.forward_operational(qa, dk) - real.forward_operational(qb, dk), axis=1)
    dist += rng.normal(size=12) * 0.01
    dist[9] += 1.0
    write_distances(
        d / "d.csv",
        Distances(q_a=qa, q_b=qb, distance=dist, labels=tuple(f"distance{k}" for k in range(12))),
        real.joints,
    )
    return {"dir": d}


def _identify(d: Path, *args: str | Path) -> tuple[str, dict[str, object], str]:
    out, report = d / "c.json", d / "r.html"
    with digest_figures():  # the report's words are checked, not its figures (tests/figure_digest.py)
        res = run_cli(
            "identify", "--robot", PRINTER, "--model", "classical", "--out", out, "--report", report, *args
        )
    assert res.returncode == 0, res.stderr
    return re.sub(r"\s+", " ", res.stdout + res.stderr), json.loads(out.read_text()), report.read_text()


def test_heights_alone_are_spoken_of_as_heights(printer_data: dict[str, object]) -> None:
    d = printer_data["dir"]
    assert isinstance(d, Path)
    # The stated height noise 10 times too small: sigma0 is high, and the warning names the height noise.
    text, data, report = _identify(d, "--heights", d / "h.csv", "--sigma-height-mm", "0.001")
    warnings = {w["code"]: w["message"] for w in data["warnings"]}  # type: ignore[union-attr]
    assert "sigma0-high" in warnings
    sigma0 = warnings["sigma0-high"]
    assert "(--sigma-height-mm)" in sigma0 and "--sigma-deg" not in sigma0 and "--sigma-mm," not in sigma0
    assert "the heights with the largest residuals" in sigma0
    assert "held-out heights are predicted" in warnings["validation-ratio"]
    # Labels are not doubled: "height0", never "height height0".
    assert "height height" not in text + report
    assert data["pose_residuals"]["labels"][:2] == ["height0", "height1"]  # type: ignore[index]
    # The report: what was measured, no "position only" for no poses, the charts by their kind.
    assert "<th>measured</th><td>heights</td>" in report
    assert "position only" not in report
    assert "Position residual of each pose" not in report and "Flagged heights" in report
    assert "measurements / equations" in report
    assert "<th>sigma (stated noise)</th><td>heights 0.001 mm</td>" in report  # no pose noise to state


def test_distances_flagged_are_distances(printer_data: dict[str, object]) -> None:
    d = printer_data["dir"]
    assert isinstance(d, Path)
    text, data, report = _identify(d, "--heights", d / "h.csv", "--distances", d / "d.csv")
    warnings = {w["code"]: w["message"] for w in data["warnings"]}  # type: ignore[union-attr]
    kept = warnings["outliers-kept"]
    assert kept.startswith("1 distance looks like a bad measurement and is kept in the fit: distance9 (")
    assert "pose" not in kept and "distance distance" not in text + report
    sigma0 = warnings.get("sigma0-high", "")
    assert "(--sigma-height-mm, --sigma-distance-mm)" in sigma0 and "measurements with the largest" in sigma0
    assert "outliers (kept in the fit): distance9" in text and "outlier poses" not in text
    assert "<th>measured</th><td>heights, distances</td>" in report and "Flagged observations" in report


def test_pose_wording_is_unchanged_for_poses() -> None:
    """Poses alone keep their words (and the old defaults of the checks)."""
    w = checks.check_sigma0(2.0, 300)
    assert (
        w is not None
        and "(--sigma-mm, --sigma-deg)" in w.message
        and "the poses with the largest" in w.message
    )
    w = checks.check_sigma0(2.0, 300, "--sigma-mm", "poses")
    assert w is not None and "(--sigma-mm)" in w.message
