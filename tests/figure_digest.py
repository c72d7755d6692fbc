"""Render reports without rasterising their figures, for tests about what the report says.

Drawing a report's figures to PNG (text layout, constrained layout, the raster) is most of a report's cost
and most of the suite's time on the 2-core CI machine. Inside :func:`digest_figures`, ``render_report``
builds every figure exactly as usual and only :func:`pkmcal.report._img` is replaced: instead of the PNG it
embeds ``src="digest:<sha256>"``, a digest of what each axes holds (titles, labels, limits, and the data of
every line, patch, collection, image and text). Two reports with equal digests drew the same things.

The tests of the figures themselves (PNG signature, sizes, the TCP figure) render them for real.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import pytest

#: An embedded figure of either kind.
FIGURE = re.compile(r'<figure><img alt="[^"]*" src="(?:data:image/png;base64,|digest:)')


def figure_count(html: str) -> int:
    """Figures embedded in ``html``, real or digested."""
    return len(FIGURE.findall(html))


def _feed(h: Any, value: Any) -> None:
    if value is None:
        return
    if isinstance(value, str):
        h.update(value.encode())
        return
    arr = np.ma.filled(np.ma.asarray(value, dtype=float), np.nan)
    h.update(repr(arr.shape).encode())
    h.update(np.ascontiguousarray(arr).tobytes())


def figure_digest(fig: Any) -> str:
    """SHA-256 of what the axes of ``fig`` hold (no drawing)."""
    h = hashlib.sha256()
    for ax in fig.axes:
        for text in (ax.get_title(), ax.get_xlabel(), ax.get_ylabel()):
            _feed(h, text)
        _feed(h, np.array([*ax.get_xlim(), *ax.get_ylim()]))
        for artist in ax.get_children():
            h.update(type(artist).__name__.encode())
            for getter in ("get_xydata", "get_offsets", "get_array", "get_text"):
                fn = getattr(artist, getter, None)
                if fn is not None:
                    _feed(h, fn())
            if hasattr(artist, "get_height") and hasattr(artist, "get_xy"):  # bars and other rectangles
                _feed(h, np.array([*np.ravel(artist.get_xy()), artist.get_width(), artist.get_height()]))
    return h.hexdigest()


def _digest_img(fig: Any, alt: str) -> str:
    from pkmcal.report import _e

    return f'<figure><img alt="{_e(alt)}" src="digest:{figure_digest(fig)}"></figure>'


@contextmanager
def digest_figures() -> Iterator[None]:
    """Within the block, reports embed figure digests instead of PNGs (see the module notes)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr("pkmcal.report._img", _digest_img)
        yield
