"""The measuring instrument of a Monte-Carlo study: a laser tracker (and a probe), docs/montecarlo-inputs.md.

A laser tracker's maximum permissible error of a point is ``MPE(d) = a + b d`` (``d`` the distance from the
tracker to the point, e.g. 15 um + 6 um/m). The noise of each coordinate of a measured point is Gaussian
with the standard deviation

.. math:: \\sigma(d) = \\mathrm{MPE}(d) / k

with the coverage factor ``k`` = 2 by default: trackers' data sheets state the MPE as about twice the
typical error (Leica: "typical values are half the MPE"), which is the ~95 % coverage of a Gaussian
(ISO 14253-1 and the GUM use k = 2 for the same reason). Each pose's noise comes from its own distance to
the tracker (the nominal TCP of the pose, which is within a millimetre of the real one). The plate
orientation of a full pose (a 6-dof probe) has an independent Gaussian noise of ``angle_sigma_deg`` per axis
(a rotation vector on the left, as :func:`pkmcal.simulation.simulate_measurements`). A touch probe's
repeatability (1 sigma) is the noise of a height.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from pkmcal.errors import PkmcalError
from pkmcal.montecarlo.tomlinput import check_keys, number, read_toml, sub_table, vector3
from pkmcal.params import FloatArray

#: Where the tracker stands when its position is not given: this far (mm) from the centre of the plan's
#: nominal TCPs, along the base frame's +x axis, at the same height.
DEFAULT_TRACKER_DISTANCE_MM = 2000.0


@dataclass(frozen=True)
class Instrument:
    """A laser tracker (and a touch probe) as a noise model.

    Attributes
    ----------
    mpe_a_mm : float
        Constant part of the tracker's MPE (mm), default 0.015 (15 um).
    mpe_b_mm_per_m : float
        Distance part (mm per metre of distance), default 0.006 (6 um/m).
    coverage : float
        ``k`` in ``MPE = k sigma`` (default 2, see the module notes).
    tracker_mm : tuple of 3 float or None
        Tracker position in the robot's base frame (mm); ``None``: :data:`DEFAULT_TRACKER_DISTANCE_MM` from
        the centre of the plan's TCPs along +x (:meth:`tracker_position`).
    angle_sigma_deg : float
        Standard deviation of each component of a measured plate orientation (deg), default 0.002.
    probe_sigma_mm : float
        A touch probe's repeatability (1 sigma, mm) for heights, default 0.002.
    source : str
        The file read, or ``"defaults"``.
    """

    mpe_a_mm: float = 0.015
    mpe_b_mm_per_m: float = 0.006
    coverage: float = 2.0
    tracker_mm: tuple[float, float, float] | None = None
    angle_sigma_deg: float = 0.002
    probe_sigma_mm: float = 0.002
    source: str = "defaults"

    def __post_init__(self) -> None:
        for name in ("mpe_a_mm", "mpe_b_mm_per_m", "angle_sigma_deg", "probe_sigma_mm"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise PkmcalError(f"{self.source}: the instrument's {name} must be a number >= 0, got {v!r}")
        if not (math.isfinite(self.coverage) and self.coverage > 0):
            raise PkmcalError(f"{self.source}: the coverage factor must be > 0, got {self.coverage!r}")
        if self.mpe_a_mm == 0 and self.mpe_b_mm_per_m == 0:
            raise PkmcalError(f"{self.source}: the tracker's MPE is zero: give a (mm) or b (mm/m) > 0")

    def tracker_position(self, tcp: ArrayLike) -> FloatArray:
        """The tracker in the base frame (mm), shape (3,): the given one, or the default beside ``tcp``
        (the plan's nominal TCPs, (N, 3))."""
        if self.tracker_mm is not None:
            return np.array(self.tracker_mm, dtype=float)
        c = np.asarray(tcp, dtype=float).reshape(-1, 3).mean(axis=0)
        return c + np.array([DEFAULT_TRACKER_DISTANCE_MM, 0.0, 0.0])

    def mpe_mm(self, distance_mm: ArrayLike) -> FloatArray:
        """``a + b d``: the MPE (mm) at distances ``d`` (mm)."""
        d = np.asarray(distance_mm, dtype=float)
        out: FloatArray = self.mpe_a_mm + self.mpe_b_mm_per_m * d / 1000.0
        return out

    def position_sigma_mm(self, points: ArrayLike, tracker: ArrayLike) -> FloatArray:
        """Standard deviation (mm) of each coordinate of points ``points`` (N, 3) measured from ``tracker``
        (3,): ``MPE(d) / k``, shape (N,)."""
        p = np.asarray(points, dtype=float).reshape(-1, 3)
        d = np.linalg.norm(p - np.asarray(tracker, dtype=float), axis=1)
        out: FloatArray = self.mpe_mm(d) / self.coverage
        return out

    @property
    def angle_sigma_rad(self) -> float:
        """:attr:`angle_sigma_deg` in rad."""
        return math.radians(self.angle_sigma_deg)

    def describe(self) -> dict[str, Any]:
        """JSON-able form (for ``summary.json``)."""
        return {
            "source": self.source,
            "mpe_a_mm": self.mpe_a_mm,
            "mpe_b_mm_per_m": self.mpe_b_mm_per_m,
            "coverage_factor": self.coverage,
            "tracker_mm": None if self.tracker_mm is None else list(self.tracker_mm),
            "angle_sigma_deg": self.angle_sigma_deg,
            "probe_sigma_mm": self.probe_sigma_mm,
        }


def load_instrument(path: str | Path | None) -> Instrument:
    """Read an instrument file (TOML: ``[tracker]``, ``[probe]``, docs/montecarlo-inputs.md); the defaults
    for ``None``.

    Raises
    ------
    PkmcalError
        Naming the file, the key, the value and what was expected.
    """
    if path is None:
        return Instrument()
    src = str(path)
    data = read_toml(path, "instrument")
    check_keys(data, {"tracker", "probe"}, src, "")
    t = sub_table(data, "tracker", src)
    check_keys(
        t, {"mpe_a_um", "mpe_b_um_per_m", "coverage_factor", "position_mm", "angle_sigma_deg"}, src, "tracker"
    )
    p = sub_table(data, "probe", src)
    check_keys(p, {"repeatability_um"}, src, "probe")
    d = Instrument()
    a = number(t, "mpe_a_um", src, "tracker", default=d.mpe_a_mm * 1000, minimum=0.0, unit="um")
    b = number(t, "mpe_b_um_per_m", src, "tracker", default=d.mpe_b_mm_per_m * 1000, minimum=0.0, unit="um/m")
    if a == 0 and b == 0:
        raise PkmcalError(
            f"{src}: tracker.mpe_a_um and tracker.mpe_b_um_per_m are both 0: the MPE must be > 0"
        )
    return Instrument(
        mpe_a_mm=a / 1000.0,
        mpe_b_mm_per_m=b / 1000.0,
        coverage=number(t, "coverage_factor", src, "tracker", default=d.coverage, positive=True),
        tracker_mm=vector3(t, "position_mm", src, "tracker") if "position_mm" in t else None,
        angle_sigma_deg=number(
            t, "angle_sigma_deg", src, "tracker", default=d.angle_sigma_deg, positive=True, unit="deg"
        ),
        probe_sigma_mm=number(
            p, "repeatability_um", src, "probe", default=d.probe_sigma_mm * 1000, positive=True, unit="um"
        )
        / 1000.0,
        source=src,
    )


__all__ = ["DEFAULT_TRACKER_DISTANCE_MM", "Instrument", "load_instrument"]
