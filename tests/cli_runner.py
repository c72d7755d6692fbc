"""Run the ``pkmcal`` command line inside the test process, as a user's shell would see it.

A subprocess per command pays the interpreter's start-up and every import again (about 3 s a command on
the 2-core CI machine, most of the suite's time); this runs :func:`pkmcal.cli.main` in-process with its
own ``sys.argv``, standard streams, working directory and environment, and returns what a subprocess would:
the exit code, stdout and stderr. Warnings take Python's default filters, as in a fresh interpreter
(pytest's turn them into errors), and are written to the captured stderr. An exception that escapes
``main`` is what a user would see as a traceback and exit code 1.

``tests/test_cli.py`` keeps running real subprocesses, through the installed entry points.
"""

from __future__ import annotations

import contextlib
import io
import os
import subprocess
import sys
import traceback
import warnings
from collections.abc import Iterator, Mapping
from pathlib import Path


@contextlib.contextmanager
def _environment(cwd: Path | str | None, env: Mapping[str, str] | None) -> Iterator[None]:
    old_cwd = os.getcwd()
    old_env = dict(os.environ)
    try:
        if env is not None:
            os.environ.clear()
            os.environ.update(env)
        if cwd is not None:
            os.chdir(cwd)
        yield
    finally:
        os.chdir(old_cwd)
        os.environ.clear()
        os.environ.update(old_env)


def run_cli(
    *args: str | Path, cwd: Path | str | None = None, env: Mapping[str, str] | None = None
) -> subprocess.CompletedProcess[str]:
    """``pkmcal ARGS...`` run in-process; the result as :func:`subprocess.run` would give it."""
    from pkmcal import cli

    argv = ["pkmcal", *map(str, args)]
    out, err = io.StringIO(), io.StringIO()
    old_argv = sys.argv
    code: int
    with (
        _environment(cwd, env),
        contextlib.redirect_stdout(out),
        contextlib.redirect_stderr(err),
        warnings.catch_warnings(),
    ):
        warnings.resetwarnings()
        warnings.simplefilter("default")
        sys.argv = argv
        try:
            cli.main()
            code = 0
        except SystemExit as exc:
            if exc.code is None:
                code = 0
            elif isinstance(exc.code, int):
                code = exc.code
            else:
                print(exc.code, file=sys.stderr)
                code = 1
        except Exception:  # what the interpreter would print before exiting with 1
            traceback.print_exc()
            code = 1
        finally:
            sys.argv = old_argv
    return subprocess.CompletedProcess(argv, code, out.getvalue(), err.getvalue())
