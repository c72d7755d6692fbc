"""Named, ordered parameter layouts.

Every column of a sensitivity matrix has a name and a unit, so that identification results, bases of
identifiable parameters and the combinations they absorb can be printed in words.

Units inside pkmcal are millimetres (``"mm"``) and radians (``"rad"``); :meth:`ParameterLayout.to_display`
converts radians to degrees for files, the command line and plots.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pkmcal.errors import PkmcalError

FloatArray = NDArray[np.floating[Any]]

#: Units a parameter may have inside pkmcal.
INTERNAL_UNITS = ("mm", "rad", "1")


@dataclass(frozen=True)
class ParameterLayout:
    """Ordered names and internal units of a parameter vector.

    Parameters
    ----------
    names : tuple of str
        Parameter names, in vector order.
    units : tuple of str
        ``"mm"`` or ``"rad"`` for each name.
    """

    names: tuple[str, ...]
    units: tuple[str, ...]

    def __post_init__(self) -> None:
        if len(self.names) != len(self.units):
            raise PkmcalError(f"layout has {len(self.names)} names but {len(self.units)} units")
        if len(set(self.names)) != len(self.names):
            raise PkmcalError(f"layout names must be unique, got {self.names}")
        bad = [u for u in self.units if u not in INTERNAL_UNITS]
        if bad:
            raise PkmcalError(f"layout units must be one of {INTERNAL_UNITS}, got {bad}")

    @property
    def size(self) -> int:
        """Number of parameters."""
        return len(self.names)

    def index(self, name: str) -> int:
        """Position of parameter ``name`` in the vector."""
        try:
            return self.names.index(name)
        except ValueError:
            raise PkmcalError(
                f"unknown parameter {name!r}; expected one of {', '.join(self.names)}"
            ) from None

    def check_vector(self, values: ArrayLike, what: str = "parameter vector") -> FloatArray:
        """Return ``values`` as a float array of shape ``(..., size)`` or raise."""
        arr = np.asarray(values, dtype=float)
        if arr.ndim == 0 or arr.shape[-1] != self.size:
            raise PkmcalError(
                f"{what} must have {self.size} entries ({', '.join(self.names)}), got {arr.shape}"
            )
        return arr

    def error_vector(self, dk: ArrayLike | None, what: str) -> FloatArray:
        """An error vector of exactly this layout, shape ``(size,)``, finite; zeros for ``None``."""
        if dk is None:
            return np.zeros(self.size)
        v = self.check_vector(dk, what)
        if v.shape != (self.size,):
            raise PkmcalError(f"{what} must have shape ({self.size},), got {v.shape}")
        if not np.all(np.isfinite(v)):
            raise PkmcalError(f"{what} contain non-finite values")
        return v

    @property
    def display_units(self) -> tuple[str, ...]:
        """Units used at the edges: ``"deg"`` for angles, ``"mm"`` for lengths."""
        return tuple("deg" if u == "rad" else u for u in self.units)

    def display_scale(self) -> FloatArray:
        """Factor from internal to display units, shape ``(size,)``."""
        return np.array([np.degrees(1.0) if u == "rad" else 1.0 for u in self.units])

    def to_display(self, values: ArrayLike) -> FloatArray:
        """Convert internal values (mm, rad) to display values (mm, deg), shape ``(..., size)``."""
        return self.check_vector(values) * self.display_scale()

    def from_display(self, values: ArrayLike) -> FloatArray:
        """Convert display values (mm, deg) to internal values (mm, rad), shape ``(..., size)``."""
        return self.check_vector(values) / self.display_scale()


def as_points(values: ArrayLike, what: str) -> FloatArray:
    """``values`` as a finite float array of shape ``(N, 3)`` (joints or points), or a clear error."""
    arr = np.asarray(values, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise PkmcalError(f"{what} must have shape (N, 3), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        k = int(np.argmax(~np.all(np.isfinite(arr), axis=1)))
        raise pose_error(f"{what} contain non-finite values ({{pose}})", k, arr.shape[0])
    return arr


def pose_error(template: str, index: int, count: int, noun: str = "pose") -> PkmcalError:
    """A :class:`PkmcalError` about one pose (or target) of a batch, numbered from 1.

    The kinematics see arrays, not files: they number a pose by its place in the batch, from 1 as the
    files do. ``{pose}`` in ``template`` becomes ``"pose 3"`` (``index`` 2; ``"the pose"`` for a batch of
    one), which is the pose's label when the batch is a whole measurement file without a ``pose`` column. The
    error keeps ``template``, ``index`` and ``noun`` so that a caller that knows the poses' labels (the
    file's rows or ``pose`` column, :attr:`pkmcal.data.Measurements.labels`) can say it in the
    file's terms with :func:`relabel_pose`.

    Parameters
    ----------
    template : str
        Message with one ``{pose}`` field.
    index : int
        0-based place of the pose in the batch.
    count : int
        Size of the batch.
    noun : str
        ``"pose"`` (joints given) or ``"target"`` (TCP positions given).
    """
    where = f"the {noun}" if count == 1 else f"{noun} {index + 1}"
    exc = PkmcalError(template.replace("{pose}", where))
    exc.pose_template = template  # type: ignore[attr-defined]
    exc.pose_index = index  # type: ignore[attr-defined]
    exc.pose_noun = noun  # type: ignore[attr-defined]
    return exc


def relabel_pose(exc: PkmcalError, labels: Sequence[str]) -> PkmcalError:
    """``exc`` with its pose named by ``labels`` (``"pose 17"``), when it came from :func:`pose_error`.

    ``labels[k]`` names the pose at place ``k`` of the batch that raised. Any other error, or one already
    relabelled, comes back unchanged.
    """
    template = getattr(exc, "pose_template", None)
    index = getattr(exc, "pose_index", None)
    if not isinstance(template, str) or not isinstance(index, int) or not 0 <= index < len(labels):
        return exc
    noun = getattr(exc, "pose_noun", "pose")
    return PkmcalError(template.replace("{pose}", f"{noun} {labels[index]}"))
