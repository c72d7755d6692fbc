"""Constraints on the candidate poses of a plan: the tracker's line of sight to its reflectors.

A laser tracker measures a retro-reflector only while its beam enters the reflector within the acceptance
half-angle of the reflector (about 30 deg for a corner cube in a nest, :data:`DEFAULT_MAX_INCIDENCE_DEG`).
The reflector (the TCP, or each plate target) sits on the plate with its normal ``n`` fixed in the plate
frame; at joints ``q`` (nominal robot, or an identified one) it is at ``p`` with the plate turned by ``R``,
and the beam from the tracker at ``T`` (mm, base frame) meets it at the incidence angle

.. math:: \\theta = \\arccos \\frac{(R n) \\cdot (T - p)}{\\lVert T - p \\rVert}.

A candidate pose whose reflectors are not all seen within the acceptance angle is removed from the pool
before the plan is chosen (:func:`line_of_sight_mask`). Pure: no file is read or written here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from pkmcal.errors import PkmcalError
from pkmcal.params import FloatArray
from pkmcal.robots.base import RobotModel

#: Acceptance half-angle of a retro-reflector (deg): the usual figure for a corner cube in a nest.
DEFAULT_MAX_INCIDENCE_DEG = 30.0


@dataclass(frozen=True)
class LineOfSight:
    """Where the tracker stands and which reflectors it must see.

    Attributes
    ----------
    tracker_mm : ndarray, shape (3,)
        The tracker's position (mm, base frame).
    max_incidence_rad : float
        Largest incidence angle accepted (rad), in (0, pi/2].
    normal : ndarray, shape (3,) or None
        The reflectors' normal (unit, plate frame); ``None``: aimed at the tracker from the middle of the
        pool (:func:`aimed_normal`).
    """

    tracker_mm: FloatArray
    max_incidence_rad: float
    normal: FloatArray | None = None

    def __post_init__(self) -> None:
        t = np.asarray(self.tracker_mm, dtype=float).reshape(-1)
        if t.shape != (3,) or not np.all(np.isfinite(t)):
            raise PkmcalError(f"the tracker position must be 3 finite numbers (mm), got {self.tracker_mm!r}")
        object.__setattr__(self, "tracker_mm", t)
        a = self.max_incidence_rad
        if not (math.isfinite(a) and 0 < a <= math.pi / 2):
            raise PkmcalError(
                f"the largest incidence angle must be in (0, 90] deg, got {math.degrees(a):g} deg"
            )
        if self.normal is not None:
            object.__setattr__(self, "normal", unit_normal(self.normal))


def unit_normal(normal: ArrayLike) -> FloatArray:
    """``normal`` (3,) scaled to unit length.

    Raises
    ------
    PkmcalError
        If it is not three finite numbers or is (nearly) zero.
    """
    n = np.asarray(normal, dtype=float).reshape(-1)
    if n.shape != (3,) or not np.all(np.isfinite(n)) or float(np.linalg.norm(n)) < 1e-9:
        raise PkmcalError(f"the reflector normal must be 3 finite numbers, not all 0, got {normal!r}")
    out: FloatArray = n / np.linalg.norm(n)
    return out


def reflector_points(model: RobotModel, targets: tuple[str, ...] = ()) -> FloatArray:
    """The reflectors' positions in the plate frame (mm), shape (P, 3): each named plate target, or the
    robot's tool point (the TCP) without targets."""
    if targets:
        return np.array([model.robot.target(t) for t in targets], dtype=float)
    return np.asarray(model.robot.tool_vector, dtype=float).reshape(1, 3)


def incidence_angles(
    model: RobotModel,
    q: ArrayLike,
    tracker_mm: ArrayLike,
    normal: ArrayLike,
    points: ArrayLike,
    dk: ArrayLike | None = None,
) -> FloatArray:
    """Incidence angle of the tracker's beam on each reflector at each pose (rad), shape (N, P).

    Parameters
    ----------
    model : RobotModel
        The model (its robot's tool is the TCP).
    q : array_like, shape (N, n_q)
        Joints (internal units).
    tracker_mm : array_like, shape (3,)
        Tracker position (mm, base frame).
    normal : array_like, shape (3,)
        The reflectors' normal (plate frame; scaled to unit length).
    points : array_like, shape (P, 3)
        The reflectors (plate frame, mm): :func:`reflector_points`.
    dk : array_like, shape (n,), optional
        Errors of the robot (nominal by default).

    Returns
    -------
    theta : ndarray, shape (N, P)
        ``arccos((R n) . (T - p) / |T - p|)`` in [0, pi]; a reflector at the tracker itself is an error.
    """
    qa = np.asarray(q, dtype=float)
    n = unit_normal(normal)
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    sol = model.forward_pose(qa, dk)
    t0 = np.asarray(model.robot.tool_vector, dtype=float)
    # A point p of the plate is at C + R (p - t0), C the TCP.
    pos = sol.tcp[:, None, :] + np.einsum("nij,pj->npi", sol.R, pts - t0)  # (N, P, 3)
    d = np.asarray(tracker_mm, dtype=float).reshape(1, 1, 3) - pos
    dist = np.linalg.norm(d, axis=-1)
    if np.any(dist < 1e-6):
        raise PkmcalError("a reflector is at the tracker's position: put the tracker outside the workspace")
    nb = sol.R @ n  # (N, 3)
    c = np.einsum("ni,npi->np", nb, d) / dist
    out: FloatArray = np.arccos(np.clip(c, -1.0, 1.0))
    return out


def aimed_normal(
    model: RobotModel,
    q: ArrayLike,
    tracker_mm: ArrayLike,
    points: ArrayLike,
    dk: ArrayLike | None = None,
) -> FloatArray:
    """The default reflector normal (plate frame, unit): aimed at the tracker from the pose of ``q`` (N,
    n_q) whose TCP is nearest their mean TCP (the middle of the workspace), from the reflectors' centre.

    This is how a reflector is set up on a plate: pointing at the tracker from the middle of the working
    range. For the rotary Delta (plate below the base, ``z`` up) with a tracker on the floor in front of
    it, it points down and out, towards the tracker; for the linear Delta beside the printer, sideways.
    """
    qa = np.asarray(q, dtype=float)
    sol = model.forward_pose(qa, dk)
    k = int(np.argmin(np.linalg.norm(sol.tcp - sol.tcp.mean(axis=0), axis=1)))
    t0 = np.asarray(model.robot.tool_vector, dtype=float)
    centre = np.asarray(points, dtype=float).reshape(-1, 3).mean(axis=0)
    p = sol.tcp[k] + sol.R[k] @ (centre - t0)
    d = np.asarray(tracker_mm, dtype=float) - p
    if float(np.linalg.norm(d)) < 1e-6:
        raise PkmcalError("the tracker stands at the middle of the workspace: put it outside")
    return unit_normal(sol.R[k].T @ d)


def line_of_sight_mask(
    model: RobotModel,
    q: ArrayLike,
    sight: LineOfSight,
    points: ArrayLike,
    dk: ArrayLike | None = None,
) -> tuple[np.ndarray, FloatArray]:
    """Which poses the tracker sees: every reflector within the acceptance angle.

    Returns
    -------
    mask : ndarray of bool, shape (N,)
    normal : ndarray, shape (3,)
        The normal used (``sight.normal``, or :func:`aimed_normal` over ``q``).
    """
    normal = (
        sight.normal if sight.normal is not None else aimed_normal(model, q, sight.tracker_mm, points, dk)
    )
    theta = incidence_angles(model, q, sight.tracker_mm, normal, points, dk)
    mask: np.ndarray = np.all(theta <= sight.max_incidence_rad, axis=1)
    return mask, normal
