"""The ``pkmcal`` command line (thin: parses options, calls the library, writes files).

Every command works for any registered robot kind (:mod:`pkmcal.robots`), picked by the robot file's
``kind``: the command line imports the registry only, never a kind's module.
"""

from __future__ import annotations

import errno
import functools
import io
import os
import signal
import sys
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, TYPE_CHECKING, Annotated, Any, cast

import numpy as np
import typer
from rich.console import Console
from rich.markup import escape

from pkmcal.errors import PkmcalError, shown
from pkmcal.robots import Kind, Robot, RobotModel, get_kind, kinds

if TYPE_CHECKING:
    from pkmcal.identification.result import Provenance


def _flags_show_no_type() -> None:
    """Show no value type after a flag in ``--help`` (``--version``, not ``--version <bool>``).

    Typer (0.29) prints every option's type in its Rich help, a flag's ``<bool>`` too, as if the flag took a
    value. A flag takes none: its type is left out (for every command, ``--help`` included). Versions of
    Typer without :meth:`typer.core.TyperOption.display_type_rich` print no type after flags already.
    """
    from typer.core import TyperOption

    shown = getattr(TyperOption, "display_type_rich", None)
    if shown is None or getattr(shown, "flags_show_no_type", False):
        return

    def display_type_rich(self: TyperOption, ctx: Any) -> str | None:
        if self.is_flag or self.count:
            return None
        value: str | None = shown(self, ctx=ctx)
        return value

    display_type_rich.flags_show_no_type = True  # type: ignore[attr-defined]
    TyperOption.display_type_rich = display_type_rich  # type: ignore[method-assign]


_flags_show_no_type()

app: typer.Typer = typer.Typer(
    name="pkmcal",
    help="Geometric calibration of parallelogram-based parallel robots with their complete geometry.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
reproduce_app: typer.Typer = typer.Typer(help="Reproduce the paper's studies.", no_args_is_help=True)
app.add_typer(reproduce_app, name="reproduce")

console = Console()
err_console = Console(stderr=True)

#: Exit code of ``identify --strict`` when the calibration has warnings (errors exit with 2).
STRICT_EXIT = 3


def _version(value: bool) -> None:
    if value:
        from pkmcal import __version__

        console.print(f"pkmcal {__version__}", highlight=False)
        raise typer.Exit()


@app.callback()
def _main_options(
    version: Annotated[
        bool,
        typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit."),
    ] = False,
) -> None:
    """Geometric calibration of parallelogram-based parallel robots with their complete geometry."""


def _finite(option: str, value: float, *, positive: bool = False) -> float:
    """``value`` if it is finite and >= 0 (> 0 with ``positive``), else an error naming ``option``."""
    if not np.isfinite(value) or value < 0 or (positive and value == 0):
        want = "a finite number > 0" if positive else "a finite number >= 0"
        raise PkmcalError(f"{option} must be {want}, got {value:g}")
    return value


#: A ``--tool`` longer than this many times the robot's characteristic length (its rods) is refused.
MAX_TOOL_LENGTHS = 3.0


def _tools(items: list[str] | None, model: RobotModel) -> list[list[float]]:
    """``--tool x,y,z`` (mm, plate frame), repeated, each within :data:`MAX_TOOL_LENGTHS` times
    ``model``'s characteristic length (:attr:`~pkmcal.robots.base.RobotModel.characteristic_length`) of the
    plate's centre: a longer tool is a typing or unit error (metres, inches), not a tool."""
    out = []
    limit = MAX_TOOL_LENGTHS * model.characteristic_length
    for item in items or []:
        parts = [p.strip() for p in item.split(",")]
        try:
            values = [float(p) for p in parts]
        except ValueError:
            values = []
        if len(values) != 3 or not all(np.isfinite(v) for v in values):
            raise PkmcalError(f"--tool must be three numbers x,y,z (mm, plate frame), got {shown(item)}")
        length = float(np.linalg.norm(values))
        if length > limit:
            raise PkmcalError(
                f"--tool {shown(item)}: {length:.6g} mm from the plate's centre, more than "
                f"{MAX_TOOL_LENGTHS:g} times the robot's characteristic length "
                f"({model.characteristic_length:g} mm, its rods): give the tool in mm, plate frame"
            )
        out.append(values)
    return out


def _names(items: list[str] | None) -> list[str]:
    """Values of an option that may be repeated and may hold comma-separated lists."""
    return [part.strip() for item in items or [] for part in item.split(",") if part.strip()]


#: The paper's Fig. 7 case ("more configurations and lower noise"): our documented choice.
FIG7_STEP_DEG = 1.0
FIG7_NOISE = 0.001


ROBOT_OPT = typer.Option("--robot", help="Robot file (TOML), see docs/formats.md.")


def _model_choices(kind: Kind) -> str:
    """``<complete|simplified>``: the model names of ``kind``, then its aliases."""
    names = "|".join(kind.models)
    aliases = ", ".join(f"{a} = {t}" for a, t in kind.aliases.items())
    return f"<{names}>" + (f" ({aliases})" if aliases else "")


def _model_help() -> str:
    """The ``--model`` help: each kind's models, their sizes and aliases."""
    per = []
    for name in kinds():
        kind = get_kind(name)
        sizes = ", ".join(f"{m} {cls.layout.size}" for m, cls in kind.models.items())
        per.append(f"kind {name}: {_model_choices(kind)}, errors: {sizes}")
    return (
        "Error model of the robot file's kind, or auto (default): the kind's first model, or for heights and "
        "distances alone its firmware's model (linear_delta: classical); " + "; ".join(per) + "."
    )


def _model(robot: Robot, model: str) -> RobotModel:
    """The error model ``model`` (a name or an alias) of ``robot``'s kind, or an error naming ``--model``."""
    kind = get_kind(robot.kind)
    try:
        kind.model_name(model)
    except PkmcalError:
        names = ", ".join([*kind.models, *kind.aliases])
        raise PkmcalError(
            f"--model must be one of {names} for a {kind.name} robot (its error models), got {model!r}"
        ) from None
    return kind.model(robot, model)


def _command_record() -> dict[str, Any]:
    """Provenance written into every output file: version, command line and creation time (UTC)."""
    from datetime import UTC, datetime

    from pkmcal import __version__

    return {
        "pkmcal_version": __version__,
        "command": ["pkmcal", *sys.argv[1:]],
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
    }


def _with_command(provenance: Provenance) -> Provenance:
    """``provenance`` with this command's version, command line and creation time
    (:func:`_command_record`)."""
    from dataclasses import replace

    cmd = _command_record()
    return replace(
        provenance,
        pkmcal_version=cmd["pkmcal_version"],
        command=tuple(cmd["command"]),
        created=cmd["created"],
    )


@contextmanager
def _progress_bar(what: str, show: bool) -> Iterator[Callable[[float], None] | None]:
    """A Rich progress bar on stderr for a long step that reports fractions in [0, 1] (none when
    ``show`` is false or stderr is not a terminal)."""
    if not show or not err_console.is_terminal:
        yield None
        return
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.percentage:>3.0f} %"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=err_console,
        transient=True,
    ) as bar:
        task = bar.add_task(what, total=1.0)
        yield lambda f: bar.update(task, completed=f)


def summary_console(out: Path | None) -> Console:
    """Where a command's summary goes: stdout, or stderr when its output ``out`` is stdout (``-``)."""
    return err_console if out is not None and str(out) == "-" else console


def stdout_folder(out: Path) -> Path:
    """The folder whose free space an output ``out`` uses: its own, or for ``-`` (stdout, staged in an
    anonymous temporary file) the temporary folder."""
    if str(out) == "-":
        return Path(tempfile.gettempdir())
    return out.parent if str(out.parent) else Path(".")


@contextmanager
def result_file(out: Path, mode: str = "w") -> Iterator[IO[Any]]:
    """The file a command writes its one output to: :func:`pkmcal.io.files.atomic_open` of ``out``, or
    for ``-`` an anonymous temporary file (gone whatever happens) copied to stdout once the block
    succeeded, so that stdout gets the whole output or nothing."""
    from pkmcal.io.files import atomic_open

    if str(out) != "-":
        with atomic_open(out, mode) as fh:
            yield fh
        return
    where = tempfile.gettempdir()
    try:
        raw = tempfile.TemporaryFile()  # noqa: SIM115 (closed by the with below)
    except OSError as exc:
        raise PkmcalError(f"cannot make a temporary file in {where} for stdout: {exc.strerror}") from exc
    with raw:
        text = None if "b" in mode else io.TextIOWrapper(raw, encoding="utf-8", newline="")
        try:
            yield raw if text is None else text
            if text is not None:
                text.flush()
                text.detach()
        except OSError as exc:
            raise PkmcalError(
                f"cannot write the output for stdout (staged in {where}): {exc.strerror or exc}"
            ) from exc
        raw.seek(0)
        for block in iter(functools.partial(raw.read, 1 << 20), b""):
            write_stdout(block)


class _StdoutFailed(PkmcalError):
    """A write to the standard output failed (a full disk, a closed stream, a broken pipe)."""


class _CheckedStdout:
    """``sys.stdout`` while :func:`main` runs: a write or flush that fails (``> /dev/full``), or any write
    when there is no standard output (``>&-``), raises :class:`_StdoutFailed`, so that a result that did
    not reach its reader is an error, never a traceback or a silent exit 0."""

    def __init__(self, stream: IO[str] | None) -> None:
        self._stream = stream

    def _failed(self, exc: OSError | ValueError | None) -> _StdoutFailed:
        if exc is None or isinstance(exc, ValueError):
            return _StdoutFailed("cannot write to stdout: it is closed; the output is lost")
        reason = exc.strerror or str(exc)
        if exc.errno in (errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC)):
            reason += " (the disk is full)"
        return _StdoutFailed(f"cannot write to stdout: {reason}; the output is lost")

    def write(self, text: str) -> int:
        if self._stream is None:
            if not text:
                return 0
            raise self._failed(None)
        try:
            return self._stream.write(text)
        except (OSError, ValueError) as exc:  # ValueError: a closed file
            raise self._failed(exc) from exc

    def flush(self) -> None:
        if self._stream is None:
            return
        try:
            self._stream.flush()
        except (OSError, ValueError) as exc:
            raise self._failed(exc) from exc

    def isatty(self) -> bool:
        return self._stream is not None and self._stream.isatty()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stream, name)


def _quiet_stdout(stream: IO[str] | None) -> None:
    """After a failed write: point the process's stdout at /dev/null, so that the interpreter's own final
    flush of what is still buffered does not fail again (and exit 120 with a second message)."""
    real = sys.__stdout__
    if real is None or stream is not real:
        return  # not the process's own stdout (the in-process test runner's): nothing buffered outlives it
    try:
        fd = real.fileno()
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, fd)
        os.close(null)
    except (OSError, ValueError):  # pragma: no cover (nothing more can be done)
        pass


def write_stdout(data: bytes | str) -> None:
    """Write ``data`` (a command's result) to the standard output, flushed; a failure is a
    :class:`PkmcalError` (exit 2), never a silent loss."""
    out: Any = sys.stdout
    try:
        if isinstance(data, bytes):
            out.flush()
            buffer = getattr(out, "buffer", None)
            if buffer is None:  # a text stream without bytes (the in-process test runner's)
                out.write(data.decode("latin-1"))
            else:
                buffer.write(data)
                buffer.flush()
        else:
            out.write(data)
        out.flush()
    except _StdoutFailed:
        raise
    except (OSError, ValueError, AttributeError) as exc:
        raise _CheckedStdout(None)._failed(exc if isinstance(exc, OSError) else None) from exc


# Commands defined in the package's submodules register themselves on ``app`` when imported here; they
# import ``app``, ``console`` and the helpers above from this module, so these imports stay at the end.
# One line per submodule, in the order of the commands in --help (they register in import order):
# isort: off
from pkmcal.cli import simulate as _simulate  # noqa: E402, F401  (simulate)
from pkmcal.cli import identify as _identify  # noqa: E402, F401  (identify, report)
from pkmcal.cli import compensate as _compensate  # noqa: E402, F401  (compensate)
from pkmcal.cli import reproduce as _reproduce  # noqa: E402, F401  (reproduce planar, each kind's study)
from pkmcal.cli import firmware as _firmware  # noqa: E402, F401  (import, export)
from pkmcal.cli import gcode as _gcode  # noqa: E402, F401  (filter-gcode)
from pkmcal.cli import plan as _plan  # noqa: E402, F401  (plan)
from pkmcal.cli import printer as _printer  # noqa: E402, F401  (reproduce printer)
from pkmcal.cli import study as _study  # noqa: E402, F401  (study montecarlo)

# isort: on

# (end of the submodule imports)


def _interruption(exc: BaseException) -> KeyboardInterrupt | None:
    """The interruption (Ctrl-C, a signal) that ``exc`` was raised for, if any (its causes searched)."""
    seen: BaseException | None = exc
    for _ in range(10):
        if seen is None or isinstance(seen, KeyboardInterrupt):
            return seen
        seen = seen.__cause__ or seen.__context__
    return None  # pragma: no cover


def _interrupted(exc: KeyboardInterrupt) -> None:
    """Say that the command was stopped, and exit with ``128 + signal`` as a shell expects."""
    signum = int(getattr(exc, "signum", signal.SIGINT))
    err_console.print(
        f"[bold red]interrupted[/bold red] by {signal.Signals(signum).name}: the outputs not finished were "
        "not written",
        highlight=False,
    )
    sys.exit(128 + signum)


#: A run of this many characters without a space in an error message is cut (:func:`pkmcal.errors.shown`):
#: the last guard against echoing a huge value that a reader did not cut itself.
LONGEST_WORD = 1000


def _cut_long_words(message: str) -> str:
    """``message`` with every run of :data:`LONGEST_WORD` or more non-space characters cut."""
    import re

    return re.sub(rf"\S{{{LONGEST_WORD},}}", lambda m: shown(m.group(), quote=False), message)


def main() -> None:
    """Console entry point: turns :class:`PkmcalError` into a message on stderr and exit code 2.

    Usage errors (unknown options, values of the wrong type) are reported by Typer, also with exit code 2.
    SIGINT (Ctrl-C), SIGTERM and SIGHUP stop the command as Ctrl-C does, removing the temporary files of
    unfinished outputs (:func:`pkmcal.io.files.interruptions_raise`), and exit with ``128 + signal`` (130,
    143, 129), the previous handlers restored. A result that cannot be written to stdout is an error.
    """
    from pkmcal.io.files import interruptions_raise

    stdout = sys.stdout
    sys.stdout = cast(IO[str], _CheckedStdout(stdout))
    try:
        with interruptions_raise():
            try:
                app()
            finally:
                sys.stdout.flush()  # what is still buffered: a failure is an error here too
    except KeyboardInterrupt as exc:
        _interrupted(exc)
    except SystemExit as exc:  # Typer turns an interruption into exit 130 (SIGTERM's too)
        stop = _interruption(exc)
        if stop is None:
            raise
        _interrupted(stop)
    except PkmcalError as exc:
        if isinstance(exc, _StdoutFailed):
            _quiet_stdout(stdout)
        text = escape(_cut_long_words(str(exc)))
        err_console.print(f"[bold red]error:[/bold red] {text}", highlight=False, soft_wrap=True)
        sys.exit(2)
    finally:
        sys.stdout = stdout
