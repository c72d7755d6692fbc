"""Writing output files without ever leaving one half written.

Every output goes to a temporary file in the destination folder first and is renamed into place once
complete, so that a failure leaves either the previous file or none.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable, Iterator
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
    umask = os.umask(0)
    os.umask(umask)
    try:
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; outputs get the usual permissions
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
