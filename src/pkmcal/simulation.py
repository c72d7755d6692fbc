"""Simulated robots and measurements, for any registered kind.

A simulated robot is a kind's nominal robot plus errors ``dk`` (:func:`random_errors`) in the layout of one
of its error models (the complete one by default); its measurements (:func:`simulate_measurements`) are the
exact forward model of that error model at joints spread over the workspace (:func:`workspace_joints`),
with Gaussian noise. Written once against the contract :class:`pkmcal.robots.base.RobotModel`: no kind is
imported here.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike

from pkmcal.data import Measurements
from pkmcal.errors import PkmcalError
from pkmcal.params import FloatArray, ParameterLayout
from pkmcal.robots import as_model
from pkmcal.robots.base import Pose, RobotModel
from pkmcal.rotations import rotation_matrix, rotation_vector

#: Poses solved per block by :func:`simulate_measurements` (the progress callback is called after each).
SIMULATION_BLOCK = 8192


def random_errors(
    layout: ParameterLayout,
    sigma_mm: float,
    sigma_deg: float,
    rng: np.random.Generator,
    *,
    sigma_ratio: float = 1e-4,
) -> FloatArray:
    """Gaussian errors in the internal units of ``layout``, shape (n,).

    Each parameter is drawn with the standard deviation of its unit: ``sigma_mm`` for lengths (``"mm"``),
    ``radians(sigma_deg)`` for angles (``"rad"``) and ``sigma_ratio`` for dimensionless ones (``"1"``, e.g. a
    linear axis's step-distance error). One draw of ``rng.standard_normal(n)`` in layout order.

    Raises
    ------
    PkmcalError
        For a negative size.
    """
    if sigma_mm < 0 or sigma_deg < 0 or sigma_ratio < 0:
        raise PkmcalError(
            f"error sizes must be >= 0, got {sigma_mm} mm, {sigma_deg} deg and a ratio of {sigma_ratio}"
        )
    by_unit = {"mm": sigma_mm, "rad": float(np.radians(sigma_deg)), "1": sigma_ratio}
    scale = np.array([by_unit[u] for u in layout.units], dtype=float)
    return rng.standard_normal(layout.size) * scale


def workspace_joints(
    robot: object, n: int, rng: np.random.Generator, *, progress: Callable[[float], None] | None = None
) -> FloatArray:
    """``n`` well-conditioned joint configurations spread over the workspace of ``robot``, shape (n, n_q).

    ``robot`` is a :class:`~pkmcal.robots.base.Robot`, a :class:`~pkmcal.robots.base.RobotModel` or a
    kind's geometry that carries its tool; the sampler is the kind's
    (:meth:`~pkmcal.robots.base.RobotModel.workspace_joints`). Joints in the kind's internal units (rad or
    mm).
    """
    model = robot if isinstance(robot, RobotModel) else as_model(robot)
    return model.workspace_joints(n, rng, progress=progress)


def simulate_measurements(
    robot: object,
    dk: ArrayLike,
    q: FloatArray,
    noise_mm: float,
    noise_deg: float,
    rng: np.random.Generator,
    *,
    model: str = "complete",
    position_only: bool = False,
    targets: tuple[str, ...] | None = None,
    tracker_from_base: tuple[FloatArray, FloatArray] | None = None,
    progress: Callable[[float], None] | None = None,
) -> Measurements:
    """Measurements of the real robot ``robot + dk`` (exact model ``model``) at joints ``q``, with noise.

    Position noise is isotropic Gaussian (``noise_mm`` per axis); the orientation noise is a Gaussian
    rotation vector (``noise_deg`` per axis) applied on the left of the true plate rotation. The random
    draws, in order: the position noise of every point, then (full poses) the orientation noise.

    Parameters
    ----------
    robot : Robot, RobotModel or a kind's geometry
        The nominal robot, its tool and its plate targets (:func:`pkmcal.robots.as_model`).
    dk : array_like, shape (n,)
        The real robot's errors in the layout of ``model`` (internal units: mm, rad, 1).
    q : ndarray, shape (N, n_q)
        Joints in the kind's internal units (rad or mm).
    noise_mm, noise_deg : float
        Measurement noise, standard deviation per axis.
    rng : numpy.random.Generator
    model : str
        The kind's error model that plays the real robot (aliases accepted).
    position_only : bool
        Measure the TCP position without the plate orientation. A model that does not predict the plate's
        orientation (a classical virtual-rod model) always gives positions only.
    targets : tuple of str, optional
        Measure these plate targets of ``robot`` (one row per pose and target) instead of the TCP and the
        orientation.
    tracker_from_base : (R, t), optional
        Express the measurements in a tracker frame: ``p_tracker = R p_base + t``, orientations
        ``R R_plate``.
    progress : callable, optional
        Called with the fraction of the poses solved so far, in [0, 1] (the forward model is solved by
        blocks of :data:`SIMULATION_BLOCK` poses).

    Returns
    -------
    Measurements
        Joints ``q`` (a copy), positions (mm) and rotation vectors (rad) or target positions, in the base
        frame or the tracker's.

    Raises
    ------
    PkmcalError
        For negative noise, an unknown model or target, or a pose the real robot cannot reach (naming it).
    """
    if noise_mm < 0 or noise_deg < 0:
        raise PkmcalError(f"noise must be >= 0, got {noise_mm} mm and {noise_deg} deg")
    rm = as_model(robot, model)
    Rt, tt = (np.eye(3), np.zeros(3)) if tracker_from_base is None else tracker_from_base
    q = np.asarray(q, dtype=float)
    n = q.shape[0]
    if targets is not None:
        tools = np.array([rm.robot.target(t) for t in targets]).reshape(-1, 3)
        tcp, R = _forward_blocks(rm.with_tool(np.zeros(3)), q, dk, progress)
        pts = tcp[:, None, :] + np.einsum("nij,tj->nti", R, tools)
        pts = pts.reshape(-1, 3) @ Rt.T + tt
        pts = pts + rng.standard_normal(pts.shape) * noise_mm
        return Measurements(
            q=q.copy(),
            position=None,
            rotvec=None,
            source="simulation",
            target_pose=np.repeat(np.arange(n), len(targets)),
            target_names=tuple(targets) * n,
            target_position=pts,
        )
    tcp, R = _forward_blocks(rm, q, dk, progress)
    pos = tcp @ Rt.T + tt + rng.standard_normal(tcp.shape) * noise_mm
    rot = None
    if not position_only and rm.predicts_orientation:
        noise = rotation_matrix(rng.standard_normal(tcp.shape) * np.radians(noise_deg))
        rot = rotation_vector(noise @ Rt @ R)
    return Measurements(q=q.copy(), position=pos, rotvec=rot, source="simulation")


def _forward_blocks(
    model: RobotModel, q: FloatArray, dk: ArrayLike, progress: Callable[[float], None] | None
) -> tuple[FloatArray, FloatArray]:
    """TCP positions (N, 3) and plate rotations (N, 3, 3) of ``model`` with errors ``dk``, by blocks.

    Each pose's solution is its own (Newton per pose, or closed form), so the blocks give the same numbers
    as one batch; a pose that fails is named among all of them.
    """
    n = q.shape[0]
    if n == 0:
        sol = model.forward_pose(q, dk)
        return sol.tcp, sol.R
    tcp = np.empty((n, 3))
    R = np.empty((n, 3, 3))
    for a in range(0, n, SIMULATION_BLOCK):
        b = min(n, a + SIMULATION_BLOCK)
        try:
            block: Pose = model.forward_pose(q[a:b], dk)
        except PkmcalError:
            model.forward_pose(q, dk)  # names the pose among all of them
            raise
        tcp[a:b], R[a:b] = block.tcp, block.R
        if progress is not None:
            progress(b / n)
    return tcp, R


__all__ = ["SIMULATION_BLOCK", "random_errors", "simulate_measurements", "workspace_joints"]
