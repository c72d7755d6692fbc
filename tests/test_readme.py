"""The README's worked examples run, and each ``print(...)`` prints exactly the comment line below it."""

from __future__ import annotations

import io
import re
import tempfile
from pathlib import Path
from typing import Any

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def expected_outputs(code: str) -> list[list[str]]:
    """For each line that starts with ``print(``, the ``# ...`` comment lines right below it."""
    lines = code.splitlines()
    out: list[list[str]] = []
    for k, line in enumerate(lines):
        if line.startswith("print("):
            shown = []
            for following in lines[k + 1 :]:
                if not following.startswith("# "):
                    break
                shown.append(following[2:])
            assert shown, f"README: {line!r} has no '# output' comment below it"
            out.append(shown)
    return out


def test_every_block_has_its_outputs_shown() -> None:
    blocks = python_blocks()
    assert len(blocks) >= 3, "README has lost its python examples"
    assert all(expected_outputs(code) for code in blocks)


@pytest.mark.parametrize("number", range(len(python_blocks())))
def test_readme_example_prints_what_its_comments_say(
    number: int, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    code = python_blocks()[number]
    expected = expected_outputs(code)
    # Files the example writes (tempfile.mkdtemp) go to this test's own folder, not a shared one.
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    calls: list[list[str]] = []

    def recording_print(*args: Any, **kwargs: Any) -> None:
        buffer = io.StringIO()
        print(*args, **{**kwargs, "file": buffer})
        calls.append(buffer.getvalue().splitlines())

    exec(compile(code, f"{README} (python block {number + 1})", "exec"), {"print": recording_print})
    # One call per print statement (no print in a loop), and call k prints the comment of statement k.
    assert len(calls) == len(expected)
    for k, (printed, shown) in enumerate(zip(calls, expected, strict=True)):
        assert printed == shown, (
            f"print number {k + 1} of block {number + 1}: printed {printed}, README {shown}"
        )
