"""Plant small bugs in a copy of the tree and check that the test suite notices each one (issue 9, section 7).

Each mutant is a one-line text substitution in a library file. For each, the script copies ``src/``,
``tests/``, ``examples/`` (the robot files tests load), ``pyproject.toml`` and ``README.md`` to a temporary
folder, checks that the line to replace is there exactly once (it stops with an error if an anchor is
gone: the mutant must then be updated to the code), applies it, and runs the tests that should catch it
with the project's Python and ``PYTHONPATH`` pointing at the copy's ``src``. The unmutated copy must pass
the same tests first.

Usage::

    .venv/bin/python bench/plant_bugs.py            # the tests meant to catch each mutant
    .venv/bin/python bench/plant_bugs.py --suite    # the whole suite (not the benchmarks) on each mutant

Prints a table and writes ``bench/plant_bugs.json``. Exit status 0 when the unmutated tree passes and every
mutant is caught, 1 otherwise.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
COPIED = ("src", "tests", "examples", "pyproject.toml", "README.md")


@dataclass(frozen=True)
class Mutant:
    name: str
    what: str
    file: str
    old: str
    new: str
    tests: tuple[str, ...]


MUTANTS = (
    Mutant(
        "least-bad-first",
        "the outlier forward search drops the least bad candidate first instead of the worst",
        "src/pkmcal/identification/outliers.py",
        "flagged.add(int(keep[max(candidates, key=lambda c: stat[keep][c])]))",
        "flagged.add(int(keep[min(candidates, key=lambda c: stat[keep][c])]))",
        ("tests/test_outliers.py",),
    ),
    Mutant(
        "rows-per-pose-3",
        "the typical residual assumes 3 rows per pose whatever is measured",
        "src/pkmcal/identification/outliers.py",
        "return int(np.median(counts[counts > 0]))",
        "return 3",
        ("tests/test_outliers.py",),
    ),
    Mutant(
        "target-joints-unchecked",
        "the plate-target reader no longer checks that all rows of a pose carry the same joints",
        "src/pkmcal/io/measurements.py",
        "if np.max(np.abs(qd[r] - qd[r0])) > 1e-6:",
        "if False:",
        ("tests/test_delta.py", "-k", "target_measurement"),
    ),
    Mutant(
        "qr-raw-columns",
        "the pivoted QR of the identifiability analysis runs on the raw weighted columns, not unit-norm ones",
        "src/pkmcal/identification/linear.py",
        "Wn[:, active] = W[:, active] / norms[active]",
        "Wn[:, active] = W[:, active]",
        ("tests/test_identification.py",),
    ),
    Mutant(
        "predistortion-measured-tool",
        "the pre-distorted targets x' are the nominal forward of the joints with the calibration's "
        "(measured) tool, not the robot file's",
        "src/pkmcal/predistortion.py",
        "return nominal_targets(now, q)",
        "return nominal_targets(calibration.robot, q)",
        ("tests/test_predistortion.py",),
    ),
    Mutant(
        "height-distance-noise-swapped",
        "the height rows are weighted with the distance noise and the distance rows with the height noise",
        "src/pkmcal/identification/problem.py",
        "sig += [np.full(n_h, self.height_sigma), np.full(n_d, self.distance_sigma)]",
        "sig += [np.full(n_h, self.distance_sigma), np.full(n_d, self.height_sigma)]",
        ("tests/test_measurement_noise.py",),
    ),
    Mutant(
        "resume-forgets-failures",
        "a resumed Monte-Carlo study counts its failed draws from zero, forgetting those already written",
        "src/pkmcal/montecarlo/engine.py",
        "failed = results.failed_count(out_dir, layout) if done else 0",
        "failed = 0",
        ("tests/test_montecarlo_engine.py", "-k", "resume"),
    ),
)


def copy_tree(dest: Path) -> None:
    for name in COPIED:
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, dest / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy2(src, dest / name)


def apply(dest: Path, m: Mutant) -> None:
    path = dest / m.file
    text = path.read_text()
    count = text.count(m.old)
    if count != 1:
        raise SystemExit(
            f"mutant {m.name}: the line to replace occurs {count} times in {m.file} (expected once): "
            f"{m.old!r}; update the mutant to the current code"
        )
    path.write_text(text.replace(m.old, m.new))


def run_tests(dest: Path, args: tuple[str, ...]) -> dict[str, Any]:
    env = dict(os.environ, PYTHONPATH=str(dest / "src"), PYTHONDONTWRITEBYTECODE="1")
    # Small least-squares problems: BLAS threads only cost time (20x on a busy 2-core machine).
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    check = subprocess.run(
        [sys.executable, "-c", "import pkmcal; print(pkmcal.__file__)"],
        cwd=dest,
        env=env,
        capture_output=True,
        text=True,
        check=False,
    )
    imported = Path(check.stdout.strip() or "?").resolve()
    if not imported.is_relative_to(dest.resolve()):
        raise SystemExit(
            f"the copy imports pkmcal from {imported}, not from {dest}: cannot test a mutant there"
        )
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rfE", *args],
        cwd=dest,
        env=env,
        capture_output=True,
        text=True,
        check=False,
    )
    failed = sorted(set(re.findall(r"^(?:FAILED|ERROR) (\S+)", proc.stdout, flags=re.M)))
    last = proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else proc.stderr.strip()[-200:]
    return {
        "returncode": proc.returncode,
        "failed_tests": failed,
        "summary": last,
        "seconds": round(time.perf_counter() - t0, 1),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--suite", action="store_true", help="run the whole suite (not the benchmarks)")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "plant_bugs.json")
    opts = parser.parse_args()
    suite = ("tests", "-m", "not benchmark")

    def tests_for(m: Mutant | None) -> tuple[str, ...]:
        if opts.suite:
            return suite
        if m is not None:
            return m.tests
        files = dict.fromkeys(t for mm in MUTANTS for t in mm.tests if t.startswith("tests/"))
        return tuple(files)

    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory(prefix="pkmcal-plant-") as tmp:
        base = Path(tmp) / "unmutated"
        base.mkdir()
        copy_tree(base)
        for m in MUTANTS:  # check every anchor before spending time on the tests
            if (base / m.file).read_text().count(m.old) != 1:
                apply(base, m)  # raises with the explanation
        res = run_tests(base, tests_for(None))
        verdict = "passes" if res["returncode"] == 0 else "FAILS"
        rows.append(
            {"mutant": "none", "what": "the tree as it is", "file": "", "tests": list(tests_for(None))}
            | res
            | {"verdict": verdict}
        )
        for m in MUTANTS:
            dest = Path(tmp) / m.name
            dest.mkdir()
            copy_tree(dest)
            apply(dest, m)
            res = run_tests(dest, tests_for(m))
            # pytest: 1 = some tests failed (caught); 0 = all passed (survived); others = could not run.
            verdict = {0: "SURVIVED", 1: "caught"}.get(res["returncode"], "ERROR")
            rows.append(
                {"mutant": m.name, "what": m.what, "file": m.file, "tests": list(tests_for(m))}
                | res
                | {"verdict": verdict}
            )
    width = max(len(str(r["mutant"])) for r in rows)
    print(f"{'mutant':<{width}}  {'verdict':<8}  {'s':>6}  failing tests")
    for r in rows:
        failing = r["failed_tests"] or [r["summary"]]
        print(f"{r['mutant']!s:<{width}}  {r['verdict']!s:<8}  {r['seconds']!s:>6}  {failing[0]}")
        for extra in failing[1:]:
            print(f"{'':<{width}}  {'':<8}  {'':>6}  {extra}")
    opts.out.write_text(
        json.dumps({"suite": opts.suite, "python": sys.version.split()[0], "runs": rows}, indent=2)
    )
    print(f"written {opts.out}")
    ok = rows[0]["verdict"] == "passes" and all(r["verdict"] == "caught" for r in rows[1:])
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
