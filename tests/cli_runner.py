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
from typing import Any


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


#: The Click command built from each Typer app run here, with what it was built from (see
#: :func:`_commands_built_once`).
_BUILT: dict[int, tuple[Any, tuple[Any, ...], Any]] = {}


def _made_of(app: Any) -> tuple[Any, ...]:
    """What Typer builds an app's Click command from: its commands, groups and callback, at any depth."""
    return (
        tuple((c.name, c.callback) for c in app.registered_commands),
        tuple((g.name, _made_of(g.typer_instance)) for g in app.registered_groups),
        app.registered_callback,
    )


@contextlib.contextmanager
def _commands_built_once() -> Iterator[None]:
    """``typer.main.get_command`` builds an app's Click command once and hands out that command again.

    Typer builds the whole command tree on every call of the app, inspecting every command's signature
    (about 50 ms for pkmcal's); a process, as a user runs one, does that once. The command is built again
    if the app's commands changed. Click makes a new context for every invocation: nothing of one run is
    kept in the command for the next.
    """
    import typer.main

    build = typer.main.get_command

    def get_command(app: Any) -> Any:
        made_of = _made_of(app)
        built = _BUILT.get(id(app))
        if built is None or built[0] is not app or built[1] != made_of:
            built = _BUILT[id(app)] = (app, made_of, build(app))
        return built[2]

    typer.main.get_command = get_command
    try:
        yield
    finally:
        typer.main.get_command = build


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
        _commands_built_once(),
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
