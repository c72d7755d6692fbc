"""No generic module assumes a kind's shape (issue 20): the patterns removed from the generic code stay out.

The generic code (everything but the kinds' own modules and their studies) reads a kind's shape from the
contract: ``RobotModel.predicts_orientation`` / ``plate_turns`` (the rows of the pose it predicts),
``rod_length_errors`` (which errors are rod lengths), ``characteristic_length``, the geometry's
``with_tool`` hook and ``Kind.classical_model``. These patterns were how it guessed before; a new one
would be a kind's shape decided outside the kind.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from pkmcal.errors import PkmcalError
from pkmcal.robots import get_kind, kinds
from pkmcal.robots.base import ROTATION_ROWS, Kind

SRC = Path(__file__).resolve().parents[2] / "src" / "pkmcal"
#: The kinds' own modules and their studies: where a kind's shape is the kind's business.
KIND_OWN = ("robots/rotary_delta", "robots/linear_delta", "robots/planar.py", "studies/")

PATTERNS = {
    "a copy of the rotation rows": re.compile(r"^ROTATION_ROWS\s*=|^POSITION_ROWS\s*=", re.M),
    "the rotation rows counted out": re.compile(r"\{3, 4, 5\}|\(3, 4, 5\)"),
    "rod lengths found by their names": re.compile(r"""re\.compile\(r["']l\\d"""),
    "a geometry's fields read by name": re.compile(r"__dataclass_fields__"),
    "the rods' length read off the geometry": re.compile(r"""getattr\([^)]*["']rod_length["']"""),
    "a model called classical assumed": re.compile(r"""model_name\(["']classical["']\)"""),
    "a kind as a parameter's default": re.compile(r"""kind: str = ["']"""),
}


def _generic_files() -> list[Path]:
    out = []
    for path in sorted(SRC.rglob("*.py")):
        rel = path.relative_to(SRC).as_posix()
        if not rel.startswith(KIND_OWN):
            out.append(path)
    return out


@pytest.mark.parametrize("what", list(PATTERNS))
def test_no_generic_module_guesses_a_kinds_shape(what: str) -> None:
    pattern = PATTERNS[what]
    found = []
    for path in _generic_files():
        text = path.read_text(encoding="utf-8")
        if path.name == "base.py" and path.parent.name == "robots" and "rotation rows" in what:
            continue  # the contract defines them, once
        for m in pattern.finditer(text):
            line = text.count("\n", 0, m.start()) + 1
            found.append(f"{path.relative_to(SRC.parent)}:{line}: {m.group(0)}")
    assert not found, f"{what}:\n" + "\n".join(found)


def test_the_patterns_would_be_found() -> None:
    """Each pattern matches the form it replaced (a pattern that matches nothing cannot fail)."""
    old = {
        "a copy of the rotation rows": "ROTATION_ROWS = (3, 4, 5)\n",
        "the rotation rows counted out": "if {3, 4, 5} <= set(rows):",
        "rod lengths found by their names": 'ROD_LENGTH = re.compile(r"l\\d+")',
        "a geometry's fields read by name": 'if "tcp" in g.__dataclass_fields__:',
        "the rods' length read off the geometry": 'getattr(g, "rod_length", 1000.0)',
        "a model called classical assumed": 'kind.model_name("classical")',
        "a kind as a parameter's default": 'def layout_of(model: str, kind: str = "delta"):',
    }
    for what, text in old.items():
        assert PATTERNS[what].search(text), what
    assert len(_generic_files()) > 40


@pytest.mark.parametrize("name", kinds())
def test_each_kind_says_its_shape(name: str) -> None:
    kind = get_kind(name)
    for model_name in kind.models:
        model = kind.model(kind.default_robot(), model_name)
        assert model.characteristic_length > 0
        assert model.rotation_rows == tuple(r for r in ROTATION_ROWS if r in model.pose_rows)
        assert model.predicts_orientation == bool(model.rotation_rows) == model.plate_turns
        for rod in model.rod_length_errors:
            assert rod in model.layout.names
    complete = kind.model(kind.default_robot())
    assert complete.rod_length_errors, "the Deltas' complete models name their rod lengths"
    assert kind.classical_model is None or kind.classical_model in kind.models


def test_a_kind_names_models_it_has() -> None:
    kind = get_kind("linear_delta")
    with pytest.raises(PkmcalError, match="classical_model 'virtual' is not one of its models"):
        Kind(**{**{f: getattr(kind, f) for f in kind.__dataclass_fields__}, "classical_model": "virtual"})


def test_the_registry_finds_what_generic_code_once_named() -> None:
    """The built-in robot's kind, and the kind a firmware belongs to, come from the registry (issue 20:
    no ``DEFAULT_KIND = "delta"`` or ``IMPORT_KIND = "linear_delta"`` in the command line)."""
    from pkmcal.robots import default_kind, firmware_kind

    assert default_kind().name == kinds()[0]
    for fw in ("klipper", "reprap", "marlin"):
        kind = firmware_kind(fw)
        assert fw in kind.firmware
    with pytest.raises(PkmcalError, match="no registered kind runs the firmware 'grbl'"):
        firmware_kind("grbl")
    cli = (SRC / "cli").rglob("*.py")
    for path in cli:
        text = path.read_text(encoding="utf-8")
        assert 'DEFAULT_KIND = "' not in text and 'IMPORT_KIND = "' not in text, path


def test_the_target_files_follow_the_operational_layout(tmp_path: Path) -> None:
    """A kind's targets are its ``operational`` layout: the Deltas' ``x,y,z`` (mm) by default, and the files
    read and write any layout, with angles in degrees in the file and radians inside."""
    import numpy as np

    from pkmcal.io.measurements import TARGET_LAYOUT, iter_targets, read_targets, write_targets
    from pkmcal.params import ParameterLayout

    for name in ("delta", "linear_delta"):
        kind = get_kind(name)
        assert kind.model(kind.default_robot()).operational == TARGET_LAYOUT
    turn = ParameterLayout(names=("x", "y", "z", "rz"), units=("mm", "mm", "mm", "rad"))
    x = np.array([[1.0, 2.0, -300.0, np.radians(30.0)], [0.5, -1.0, -310.0, np.radians(-5.0)]])
    path = tmp_path / "targets.csv"
    write_targets(path, x, turn)
    lines = path.read_text().splitlines()
    assert lines[0] == "x,y,z,rz"
    assert float(lines[1].split(",")[-1]) == pytest.approx(30.0, abs=1e-12)  # degrees in the file
    assert np.allclose(read_targets(path, turn), x, rtol=0, atol=1e-12)
    chunks = list(iter_targets(path, layout=turn))
    assert len(chunks) == 1 and np.allclose(chunks[0][1], x, rtol=0, atol=1e-12)
    with pytest.raises(PkmcalError, match="needs columns x,y,z,rz; missing: rz"):
        list(iter_targets(_write(tmp_path / "xyz.csv", "x,y,z\n1,2,3\n"), layout=turn))
    with pytest.raises(PkmcalError, match="column rz: '400' is not a plausible value"):
        list(iter_targets(_write(tmp_path / "big.csv", "x,y,z,rz\n1,2,3,400\n"), layout=turn))
    with pytest.raises(PkmcalError, match=r"targets must have shape \(N, 4\)"):
        write_targets(tmp_path / "bad.csv", x[:, :3], turn)


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path
