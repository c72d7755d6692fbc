"""The kinematics every delta printer firmware runs, and the linear Delta's print volume.

:class:`FirmwareDelta` is the core Klipper, RepRapFirmware and Marlin map their settings onto (vertical
columns, one virtual rod per tower meeting at the nozzle); :func:`carriage` and :func:`nozzle` are its
inverse and forward kinematics; :func:`print_volume_grid` the targets the export fits over. Each of the
linear Delta's firmware is a :class:`DeltaFirmware`: the contract of :class:`pkmcal.robots.firmware.Firmware`
with its joints and nozzle from that core, and the print volume from the robot's ``print_radius``.
"""

from __future__ import annotations

import abc
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from pkmcal.errors import PkmcalError
from pkmcal.params import FloatArray
from pkmcal.robots.base import Robot
from pkmcal.robots.firmware import DEFAULT_HEIGHT_MM, Firmware

__all__ = [
    "DEFAULT_RINGS",
    "DeltaFirmware",
    "FirmwareDelta",
    "carriage",
    "nozzle",
    "print_volume_grid",
]

#: Rings of the print disc in :func:`print_volume_grid` by default (127 points per level, 7 levels).
DEFAULT_RINGS = 6


@dataclass(frozen=True)
class FirmwareDelta:
    """The kinematics every delta firmware runs: vertical columns, virtual rods meeting at the nozzle.

    Carriage ``i`` slides on the vertical line through ``(towers[i, 0], towers[i, 1])``; its carriage
    coordinate ``s_i`` is the height of the virtual rod's upper end; the nozzle is the lower meeting point
    of the three virtual rods of lengths ``arms``. Inverse: ``s_i = z + sqrt(arms_i^2 - (x - X_i)^2 -
    (y - Y_i)^2)``; forward by trilateration. A firmware that corrects a bed tilt (RepRapFirmware's
    ``M666 A B``) does it in :attr:`tilt`: the firmware moves to ``z + tilt[0] x + tilt[1] y`` for a
    target at ``z``.

    Attributes
    ----------
    towers : ndarray, shape (3, 2)
        Column positions ``(X_i, Y_i)`` (mm), towers A, B, C.
    arms : ndarray, shape (3,)
        Virtual rod (diagonal rod, arm) lengths (mm).
    homed : ndarray, shape (3,)
        Carriage coordinate at the endstops (mm): where homing leaves carriage ``i``.
    tilt : ndarray, shape (2,)
        Bed-tilt correction ``dz/dx, dz/dy`` (dimensionless), zeros when the firmware has none.
    """

    towers: FloatArray
    arms: FloatArray
    homed: FloatArray
    tilt: FloatArray = field(default_factory=lambda: np.zeros(2))


def carriage(core: FirmwareDelta, x: ArrayLike) -> FloatArray:
    """The firmware's inverse kinematics: carriage coordinates (N, 3) (mm) for nozzle targets ``x`` (N, 3).

    Raises
    ------
    PkmcalError
        For a target out of reach of a tower's arm, naming the target row and the tower.
    """
    xa = np.atleast_2d(np.asarray(x, dtype=float))
    z = xa[:, 2] + core.tilt[0] * xa[:, 0] + core.tilt[1] * xa[:, 1]
    dx = xa[:, None, 0] - core.towers[:, 0]
    dy = xa[:, None, 1] - core.towers[:, 1]
    disc = core.arms**2 - dx**2 - dy**2
    if np.any(disc <= 0):
        k, i = (int(m) for m in np.argwhere(disc <= 0)[0])
        raise PkmcalError(
            f"target {k + 1} (x = {xa[k].round(6).tolist()} mm) is out of reach of tower {'ABC'[i]}'s arm "
            f"({core.arms[i]:.6g} mm) in the firmware's kinematics"
        )
    out: FloatArray = z[:, None] + np.sqrt(disc)
    return out


def nozzle(core: FirmwareDelta, s: ArrayLike) -> FloatArray:
    """The firmware's forward kinematics: nozzle (N, 3) (mm) for carriage coordinates ``s`` (N, 3) (mm).

    The lower of the two points at the arm lengths from the three carriages (trilateration), with the
    bed-tilt correction undone.

    Raises
    ------
    PkmcalError
        For carriages whose arms cannot meet, or meet tangentially, naming the row.
    """
    sa = np.atleast_2d(np.asarray(s, dtype=float))
    n = sa.shape[0]
    M = np.concatenate([np.broadcast_to(core.towers, (n, 3, 2)), sa[:, :, None]], axis=2)
    p1, p2, p3 = M[:, 0], M[:, 1], M[:, 2]
    d12 = p2 - p1
    d = np.linalg.norm(d12, axis=1)
    ex = d12 / d[:, None]
    d13 = p3 - p1
    i_ = np.einsum("nk,nk->n", ex, d13)
    ey_raw = d13 - i_[:, None] * ex
    j = np.linalg.norm(ey_raw, axis=1)
    if np.any(j <= 1e-9 * core.arms[0]):
        k = int(np.argmax(j <= 1e-9 * core.arms[0]))
        raise PkmcalError(f"row {k + 1}: the firmware's carriages are in line, the nozzle is undetermined")
    ey = ey_raw / j[:, None]
    ez = np.cross(ex, ey)
    r1, r2, r3 = core.arms
    X = (r1**2 - r2**2 + d**2) / (2.0 * d)
    Y = (r1**2 - r3**2 + i_**2 + j**2) / (2.0 * j) - i_ * X / j
    Z2 = r1**2 - X**2 - Y**2
    if np.any(Z2 <= 0):
        k = int(np.argmax(Z2 <= 0))
        raise PkmcalError(
            f"row {k + 1} (carriages at {sa[k].round(6).tolist()} mm): the firmware's arms cannot meet below "
            "the carriages (out of its workspace)"
        )
    sign = np.where(ez[:, 2] > 0, -1.0, 1.0)
    p = p1 + X[:, None] * ex + Y[:, None] * ey + (sign * np.sqrt(Z2))[:, None] * ez
    p[:, 2] -= core.tilt[0] * p[:, 0] + core.tilt[1] * p[:, 1]
    out: FloatArray = p
    return out


def print_volume_grid(
    robot: Robot, *, height: float | None = None, n: int = DEFAULT_RINGS, radius: float | None = None
) -> FloatArray:
    """Nozzle targets filling the print cylinder (mm): radius ``robot.geometry.print_radius`` (or
    ``radius``), from the bed ``z = 0`` to ``height``.

    Each level is the disc's centre and ``n`` rings at radii ``k / n`` of the print radius with ``6 k``
    points each (``1 + 3 n (n + 1)`` points); ``n + 1`` levels from ``z = 0`` to ``height`` (one level, the
    bed, for ``height = 0``). The bed level ``z = 0`` is always there: the flatness of
    :func:`error_summary` is read on it.

    Parameters
    ----------
    robot : Robot
        A linear Delta (its geometry has ``print_radius``).
    height : float, optional
        Top of the volume above the bed (mm), default :data:`DEFAULT_HEIGHT_MM`.
    n : int
        Rings per level (>= 1).
    radius : float, optional
        Radius of the cylinder (mm, > 0), default the robot's print radius.

    Returns
    -------
    ndarray, shape (K, 3)
    """
    h = DEFAULT_HEIGHT_MM if height is None else float(height)
    if not math.isfinite(h) or h < 0:
        raise PkmcalError(f"the print volume's height must be a finite number >= 0 mm, got {height!r}")
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
        raise PkmcalError(f"the print volume grid needs n >= 1 rings, got {n!r}")
    radius = float(robot.geometry.print_radius) if radius is None else float(radius)
    if not (math.isfinite(radius) and radius > 0):
        raise PkmcalError(f"the print volume's radius must be a finite number > 0 mm, got {radius!r}")
    disc = [np.zeros((1, 2))]
    for k in range(1, int(n) + 1):
        a = 2.0 * np.pi * np.arange(6 * k) / (6 * k) + np.pi / 2.0
        disc.append((radius * k / n) * np.stack([np.cos(a), np.sin(a)], axis=-1))
    xy = np.concatenate(disc)
    levels = np.linspace(0.0, h, int(n) + 1) if h > 0 else np.zeros(1)
    out: FloatArray = np.concatenate([np.c_[xy, np.full(len(xy), z)] for z in levels])
    return out


class DeltaFirmware(Firmware):
    """A delta printer firmware: :class:`Firmware` whose kinematics are a :class:`FirmwareDelta`.

    Subclasses implement :meth:`delta` (the core of their settings) and the rest of the contract; the
    joints, the nozzle and the print volume follow from it here.
    """

    @abc.abstractmethod
    def delta(self, settings: Mapping[str, Any]) -> FirmwareDelta:
        """The kinematic core of ``settings`` (raises :class:`PkmcalError` naming a bad key)."""

    def joints_of(self, x: ArrayLike, settings: Mapping[str, Any], robot: Robot) -> FloatArray:
        """pkmcal joints (N, 3) (mm) this firmware commands for nozzle targets ``x`` (N, 3) (mm)."""
        core = self.delta(settings)
        ref = self.reference(robot)
        return carriage(core, x) - core.homed + ref.q_home

    def nozzle_of(self, q: ArrayLike, settings: Mapping[str, Any], robot: Robot) -> FloatArray:
        """Where this firmware believes the nozzle is (N, 3) (mm) with the carriages at joints ``q``."""
        core = self.delta(settings)
        ref = self.reference(robot)
        qa = np.atleast_2d(np.asarray(q, dtype=float))
        return nozzle(core, qa - ref.q_home + core.homed)

    def print_radius(self, robot: Robot) -> float:
        """The robot file's ``print_radius`` (mm)."""
        return float(robot.geometry.print_radius)

    def print_volume(
        self, robot: Robot, *, height: float | None = None, radius: float | None = None
    ) -> FloatArray:
        """:func:`print_volume_grid` of ``robot``."""
        return print_volume_grid(robot, height=height, radius=radius)
