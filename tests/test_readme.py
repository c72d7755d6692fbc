"""The README's worked example runs, and prints what the README says it prints."""

import contextlib
import io
import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_readme_example_runs_and_prints_what_it_says() -> None:
    blocks = python_blocks()
    assert blocks, "README has no python example"
    for code in blocks:
        expected = [line[2:] for line in code.splitlines() if line.startswith("# ") and "print" not in line]
        out = io.StringIO()
        with contextlib.redirect_stdout(out):
            exec(compile(code, str(README), "exec"), {})
        printed = out.getvalue().splitlines()
        for line in printed:
            assert line in expected, f"README example printed {line!r}, not shown in the README"
        assert len(printed) == sum(1 for ln in code.splitlines() if ln.startswith("print("))
