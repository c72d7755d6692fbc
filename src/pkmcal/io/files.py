"""Writing output files without ever leaving one half written, and never over an input.

Every output goes to a temporary file in the destination folder first and is renamed into place once
complete, so that a failure leaves either the previous file or none. A command with several outputs stages
them all in an :class:`OutputBatch` and renames them together at the end, after its work succeeded; before
any work, :func:`check_paths` refuses an output that is also an input or another output.
"""

from __future__ import annotations

import json
import os
import tempfile
import tomllib
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

from pkmcal.errors import PkmcalError


def ensure_dir(path: Path) -> Path:
    """Create folder ``path`` (and parents) or raise a :class:`PkmcalError` naming it."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise PkmcalError(f"cannot create output folder {path}: {exc.strerror or exc}") from exc
    return path


def _identity(path: Path) -> tuple[str, tuple[int, int] | None]:
    """The resolved path (symlinks and ``..`` followed) and, for an existing file, its device and inode (hard
    links), used to tell whether two paths name the same file."""
    resolved = os.path.realpath(path)
    try:
        st = os.stat(resolved)
    except OSError:
        return resolved, None
    return resolved, (st.st_dev, st.st_ino)


def _same_file(a: tuple[str, tuple[int, int] | None], b: tuple[str, tuple[int, int] | None]) -> bool:
    return a[0] == b[0] or (a[1] is not None and a[1] == b[1])


def check_paths(inputs: Mapping[str, Path | None], outputs: Mapping[str, Path | None]) -> None:
    """Refuse, before any work, outputs that would destroy an input or another output, or cannot be written.

    Parameters
    ----------
    inputs, outputs : mapping of str to Path or None
        The command's files by the option that names them (``{"--measurements": Path("meas.csv")}``); ``None``
        entries (options not given) are skipped.

    Raises
    ------
    PkmcalError
        An output that resolves to the same file as an input or as another output (relative paths, symlinks
        and hard links included), an output that is an existing folder, or one whose folder does not exist or
        is not writable.
    """
    ins = [(opt, Path(p), _identity(Path(p))) for opt, p in inputs.items() if p is not None]
    outs = [(opt, Path(p), _identity(Path(p))) for opt, p in outputs.items() if p is not None]
    for k, (opt, path, ident) in enumerate(outs):
        for in_opt, in_path, in_ident in ins:
            if _same_file(ident, in_ident):
                raise PkmcalError(
                    f"{opt} {path} is the same file as the input {in_opt} {in_path}: pkmcal never "
                    "writes over an input; choose another output file"
                )
        for other_opt, other_path, other_ident in outs[:k]:
            if _same_file(ident, other_ident):
                raise PkmcalError(
                    f"{opt} {path} and {other_opt} {other_path} are the same file: give each output its "
                    "own name"
                )
        if path.is_dir():
            raise PkmcalError(f"{opt} {path} is a folder; expected a file name")
        folder = path.parent if str(path.parent) else Path(".")
        if not folder.is_dir():
            raise PkmcalError(f"cannot write {opt} {path}: folder {folder} does not exist")
        if not os.access(folder, os.W_OK | os.X_OK):
            raise PkmcalError(f"cannot write {opt} {path}: folder {folder} is not writable")


def _umask() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return umask


def _temp_beside(path: Path) -> str:
    """A new empty temporary file in ``path``'s folder (the usual permissions, not mkstemp's 0600)."""
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise PkmcalError(f"cannot write {path}: folder {folder} does not exist")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
        os.close(fd)
        os.chmod(tmp, 0o666 & ~_umask())
    except OSError as exc:
        raise PkmcalError(f"cannot write {path}: {exc.strerror or exc}") from exc
    return tmp


class OutputBatch:
    """Outputs staged as temporary files and renamed into place together by :meth:`commit`.

    Use through :func:`output_batch`: ``batch.stage(path)`` returns the temporary path to write in place of
    ``path`` (by any writer); nothing appears under the final names unless the whole block succeeds.
    """

    def __init__(self) -> None:
        self._staged: list[tuple[str, Path]] = []

    def stage(self, path: Path) -> Path:
        """Reserve a temporary file beside ``path``, to be renamed to ``path`` on commit."""
        tmp = _temp_beside(Path(path))
        self._staged.append((tmp, Path(path)))
        return Path(tmp)

    def commit(self) -> None:
        """Rename every staged file to its final name."""
        for tmp, path in self._staged:
            try:
                os.replace(tmp, path)
            except OSError as exc:
                raise PkmcalError(f"cannot write {path}: {exc.strerror or exc}") from exc
        self._staged.clear()

    def discard(self) -> None:
        """Remove every staged file (the outputs keep what they had before)."""
        for tmp, _ in self._staged:
            if os.path.exists(tmp):
                os.unlink(tmp)
        self._staged.clear()


@contextmanager
def output_batch() -> Iterator[OutputBatch]:
    """Stage outputs in a block; commit them together if it succeeds, discard them all if it fails."""
    batch = OutputBatch()
    try:
        yield batch
        batch.commit()
    finally:
        batch.discard()


@contextmanager
def atomic_open(path: Path, mode: str = "w") -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path``; rename it to ``path`` only if the block succeeds."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise PkmcalError(f"cannot write {path}: folder {folder} does not exist")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    except OSError as exc:
        raise PkmcalError(f"cannot write {path}: {exc.strerror or exc}") from exc
    ok = False
    try:
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; outputs get the usual permissions
        fh: IO[Any] = (
            os.fdopen(fd, mode) if "b" in mode else os.fdopen(fd, mode, encoding="utf-8", newline="")
        )
        with fh:
            yield fh
        os.replace(tmp, path)
        ok = True
    except OSError as exc:
        raise PkmcalError(f"cannot write {path}: {exc.strerror or exc}") from exc
    finally:
        if not ok and os.path.exists(tmp):
            os.unlink(tmp)


def write_json(path: Path, data: object) -> None:
    """Write ``data`` as indented JSON to ``path``, atomically."""
    with atomic_open(path) as fh:
        json.dump(data, fh, indent=2, allow_nan=False)
        fh.write("\n")


def write_with(path: Path, writer: Callable[[IO[Any]], None], binary: bool = False) -> None:
    """Call ``writer(file)`` on a temporary file and rename it to ``path`` when it returns."""
    with atomic_open(path, "wb" if binary else "w") as fh:
        writer(fh)


def read_toml(path: str | Path, what: str) -> dict[str, Any]:
    """The parsed TOML file ``path``, a ``what`` file (``"robot"``, ``"tolerance"``, ...) named in errors.

    Raises
    ------
    PkmcalError
        For a file that cannot be read, is not UTF-8 text (the line of the first bad byte named) or is not
        valid TOML.
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise PkmcalError(f"cannot read {what} file {p}: {exc.strerror or exc}") from exc
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise PkmcalError(
            f"{what} file {p} is not UTF-8 text (line {line}: byte {raw[exc.start]:#04x}); save it as UTF-8"
        ) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise PkmcalError(f"{what} file {p} is not valid TOML: {exc}") from exc
