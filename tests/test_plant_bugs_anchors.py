"""bench/plant_bugs.py plants each bug by replacing one line of the library: that line must still exist,
exactly once, or the script would stop (run it with `.venv/bin/python bench/plant_bugs.py`)."""

import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("plant_bugs", ROOT / "bench" / "plant_bugs.py")
assert _spec is not None and _spec.loader is not None
plant_bugs = importlib.util.module_from_spec(_spec)
sys.modules["plant_bugs"] = plant_bugs  # its dataclasses look their module up
_spec.loader.exec_module(plant_bugs)


@pytest.mark.parametrize("mutant", plant_bugs.MUTANTS, ids=lambda m: m.name)
def test_each_planted_bug_still_has_its_line(mutant: object) -> None:
    text = (ROOT / mutant.file).read_text(encoding="utf-8")  # type: ignore[attr-defined]
    assert text.count(mutant.old) == 1, mutant  # type: ignore[attr-defined]
    for arg in mutant.tests:  # type: ignore[attr-defined]
        if arg.startswith("tests/"):  # pytest arguments: test files and options such as -k
            assert (ROOT / arg.split("::")[0]).is_file(), arg
