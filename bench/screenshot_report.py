"""Render the HTML report of a simulated calibration and screenshot it in headless Chromium.

Run from the repository root::

    .venv/bin/python bench/screenshot_report.py --out /tmp/pkmcal_screens

A Delta robot with random errors is simulated (60 full poses, two of them shifted by 1.5 mm so that the
report has flagged poses and warnings to show), identified with the defaults of ``pkmcal identify``, and its
report written to ``OUT/report.html``. Chromium (Debian's ``chromium`` package) then screenshots it at desktop
(1440 px), laptop (1280 x 800) and narrow (1024 px) widths, the top of the page and the whole page, into
``OUT/*.png``; look at them. ``--calibration FILE`` renders an existing calibration file instead.

Without Chromium on the PATH the script writes the report, says that it skips the screenshots, and exits 0.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from pkmcal import identify
from pkmcal.identification.calibration import random_errors, simulate_measurements, workspace_joints
from pkmcal.io.calibration_file import calibration_info
from pkmcal.report import render_report
from pkmcal.robots.rotary_delta import complete as delta
from pkmcal.robots.rotary_delta.classical import DeltaGeometry

#: (file name, window width, window height) of each screenshot. The tall ones show the whole page.
VIEWS = (
    ("desktop_1440_top.png", 1440, 900),
    ("laptop_1280x800.png", 1280, 800),
    ("narrow_1024_top.png", 1024, 768),
    ("desktop_1440_full.png", 1440, 14000),
    ("narrow_1024_full.png", 1024, 16000),
)
CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--hide-scrollbars",
)


def simulated_calibration(seed: int = 0) -> dict[str, Any]:
    """The calibration dict of a simulated Delta with two shifted poses (flagged as outliers)."""
    g = DeltaGeometry()
    rng = np.random.default_rng(seed)
    dk = random_errors(delta.COMPLETE_LAYOUT, 0.3, 0.03, rng)
    m = simulate_measurements(g, dk, workspace_joints(g, 60, rng), 0.01, 0.002, rng)
    pos = m.position.copy() if m.position is not None else None
    assert pos is not None
    pos[[6, 31]] += np.array([1.5, -0.8, 0.4])
    cal = identify(g, replace(m, position=pos), sigma_mm=0.01, sigma_deg=0.002)
    return dict(calibration_info(cal)) | {"measurements": "simulated (bench/screenshot_report.py)"}


def screenshot(chromium: str, page: Path, out: Path, width: int, height: int) -> None:
    """One headless screenshot of ``page`` at a window of ``width`` x ``height`` px into ``out``."""
    with tempfile.TemporaryDirectory() as profile:
        cmd = [
            chromium,
            *CHROMIUM_FLAGS,
            f"--user-data-dir={profile}",
            f"--window-size={width},{height}",
            f"--screenshot={out}",
            page.resolve().as_uri(),
        ]
        subprocess.run(cmd, check=True, capture_output=True, timeout=120)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("/tmp/pkmcal_screens"))
    parser.add_argument("--calibration", type=Path, help="render this calibration file instead")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    if args.calibration is not None:
        cal = json.loads(args.calibration.read_text(encoding="utf-8"))
    else:
        cal = simulated_calibration(args.seed)
    page = args.out / "report.html"
    page.write_text(render_report(cal), encoding="utf-8")
    print(f"wrote {page}")
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        print(
            "skipping the screenshots: no chromium on the PATH (Debian: apt-get install chromium)",
            file=sys.stderr,
        )
        return 0
    for name, width, height in VIEWS:
        screenshot(chromium, page, args.out / name, width, height)
        print(f"wrote {args.out / name} ({width} x {height})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
