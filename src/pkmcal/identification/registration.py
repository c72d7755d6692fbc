"""Uncertainty of a registration: the base-from-tracker transform fitted to corresponding points.

The registration (:func:`pkmcal.identification.problem.fit_rigid`) maps tracker coordinates to the robot's
base frame,
``p_base = R p_tracker + t``. Its error is a small perturbation in pkmcal's frame parameterisation
(:meth:`pkmcal.identification.problem.RigidTransform.perturbed`): ``R -> Rot(w) R``, ``t -> t + dt`` with the
six
parameters ``[w, dt]`` (rotation vector in rad, translation in mm). To first order a point moves by

.. math:: \\delta p_{base} = w \\times (R p_{tracker}) + \\delta t = w \\times (p_{base} - t) + \\delta t,

a rotation about the tracker's origin as seen in the base frame (``t``), not about the base origin. The
covariance of ``[w, dt]`` is therefore strongly correlated when the tracker stands far from the robot;
:func:`tcp_covariance_from_frame` maps it to base-frame points.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from pkmcal.errors import PkmcalError
from pkmcal.identification.problem import RigidTransform
from pkmcal.params import FloatArray

__all__ = [
    "COVARIANCE_UNITS",
    "RegistrationCovariance",
    "registration_info",
    "registration_tcp_variance",
    "rigid_fit_covariance",
    "tcp_covariance_from_frame",
]

#: Units of the six frame parameters, in order.
COVARIANCE_UNITS = ("rad", "rad", "rad", "mm", "mm", "mm")


@dataclass(frozen=True)
class RegistrationCovariance:
    """Covariance of a registration's six frame parameters.

    Attributes
    ----------
    matrix : ndarray, shape (6, 6)
        Covariance of ``[w, dt]`` (rad, rad, rad, mm, mm, mm), the perturbation of
        :meth:`~pkmcal.identification.problem.RigidTransform.perturbed`; its rotation is about
        ``rotation_about_mm``.
    sigma_mm : float
        Isotropic noise of one registration point (mm) the covariance is scaled with.
    sigma_source : {"stated", "residuals"}
        Whether ``sigma_mm`` was given or estimated from the fit residuals (``3K - 6`` degrees of freedom).
    degrees_of_freedom : int
        ``3K - 6`` for ``K`` points.
    rotation_about_mm : ndarray, shape (3,)
        The point (base frame, mm) the rotation ``w`` turns about: the transform's translation ``t``.
    """

    matrix: FloatArray
    sigma_mm: float
    sigma_source: Literal["stated", "residuals"]
    degrees_of_freedom: int
    rotation_about_mm: FloatArray


def _skew(v: FloatArray) -> FloatArray:
    """``[v]_x`` for ``v`` of shape (..., 3): ``[v]_x u = v x u``."""
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack(
        [np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)],
        axis=-2,
    )


def rigid_fit_covariance(
    base_pts: ArrayLike,
    tracker_pts: ArrayLike,
    T: RigidTransform,
    residuals: ArrayLike,
    sigma_mm: float | None = None,
) -> RegistrationCovariance:
    """First-order covariance of a registration fitted by :func:`pkmcal.identification.problem.fit_rigid`.

    Linearising the point equations ``b_k = Rot(w) R a_k + t + dt`` at the fit,
    ``b_k - (R a_k + t) = -[R a_k]_x w + dt``, gives the 3K x 6 Jacobian ``J`` with rows
    ``[-[R a_k]_x, I]``; with isotropic residual noise ``sigma`` per coordinate the least-squares
    covariance is ``sigma^2 (J^T J)^-1``.

    Parameters
    ----------
    base_pts, tracker_pts : array_like, shape (K, 3)
        The registration points in the base frame and as the tracker measured them (mm).
    T : RigidTransform
        The fitted base-from-tracker transform.
    residuals : array_like, shape (K,)
        Distance (mm) of each base point from its transformed tracker point (as ``fit_rigid`` returns).
    sigma_mm : float, optional
        Noise of one point, per coordinate (mm), covering both point sets. ``None``: estimated from the
        residuals, ``sqrt(sum(residuals^2) / (3K - 6))``.

    Returns
    -------
    RegistrationCovariance

    Raises
    ------
    PkmcalError
        If the point sets do not match, there are fewer than three points, the points are collinear,
        or ``sigma_mm`` is not a positive finite number.
    """
    b = np.asarray(base_pts, dtype=float)
    a = np.asarray(tracker_pts, dtype=float)
    r = np.asarray(residuals, dtype=float).reshape(-1)
    if b.shape != a.shape or b.ndim != 2 or b.shape[1] != 3:
        raise PkmcalError(f"registration needs matching (K, 3) point sets, got {b.shape} and {a.shape}")
    k = b.shape[0]
    if r.size != k:
        raise PkmcalError(f"registration: {r.size} residuals for {k} points")
    if k < 3:
        raise PkmcalError(f"registration needs at least 3 points, got {k}")
    dof = 3 * k - 6
    if sigma_mm is None:
        sigma = float(np.sqrt(np.sum(r**2) / dof))
        source: Literal["stated", "residuals"] = "residuals"
    else:
        sigma = float(sigma_mm)
        if not np.isfinite(sigma) or sigma <= 0.0:
            raise PkmcalError(
                f"registration: the point noise must be a positive number of mm, got {sigma_mm}"
            )
        source = "stated"
    Ra = a @ T.R.T
    J = np.concatenate([-_skew(Ra), np.broadcast_to(np.eye(3), (k, 3, 3))], axis=2).reshape(3 * k, 6)
    N = J.T @ J
    s = np.linalg.svd(N, compute_uv=False)
    if s[-1] <= 1e-12 * s[0]:
        raise PkmcalError("registration points are collinear: the rotation is not determined")
    cov = sigma**2 * np.linalg.inv(N)
    cov = 0.5 * (cov + cov.T)
    return RegistrationCovariance(
        matrix=cov,
        sigma_mm=sigma,
        sigma_source=source,
        degrees_of_freedom=dof,
        rotation_about_mm=np.array(T.t, dtype=float),
    )


def tcp_covariance_from_frame(cov6: ArrayLike, x: ArrayLike, rotation_about_mm: ArrayLike) -> FloatArray:
    """Covariance of base-frame points due to the registration's error.

    A point ``x`` of the base frame moves by ``w x (x - c) + dt`` (``c``: ``rotation_about_mm``), so its
    covariance is ``G C G^T`` with ``G = [-[x - c]_x, I]``.

    Parameters
    ----------
    cov6 : array_like, shape (6, 6)
        Covariance of ``[w, dt]`` (rad, mm), e.g. :attr:`RegistrationCovariance.matrix`.
    x : array_like, shape (N, 3) or (3,)
        Points in the base frame (mm), e.g. the TCP targets.
    rotation_about_mm : array_like, shape (3,)
        The point the rotation turns about (base frame, mm): the registration's translation ``t``
        (:attr:`RegistrationCovariance.rotation_about_mm`).

    Returns
    -------
    ndarray, shape (N, 3, 3) or (3, 3)
        Covariance of each point (mm^2).

    Raises
    ------
    PkmcalError
        If ``cov6`` is not a finite 6x6 matrix or the shapes do not fit.
    """
    C = np.asarray(cov6, dtype=float)
    if C.shape != (6, 6) or not np.all(np.isfinite(C)):
        raise PkmcalError(f"registration covariance must be a finite 6x6 matrix, got shape {C.shape}")
    p = np.asarray(x, dtype=float)
    c = np.asarray(rotation_about_mm, dtype=float)
    if p.shape[-1:] != (3,) or c.shape != (3,):
        raise PkmcalError(
            f"points must have shape (..., 3) and the rotation centre (3,), got {p.shape}, {c.shape}"
        )
    G = np.concatenate([-_skew(p - c), np.broadcast_to(np.eye(3), (*p.shape[:-1], 3, 3))], axis=-1)
    out: FloatArray = G @ C @ np.swapaxes(G, -1, -2)
    return out


def registration_info(cov: RegistrationCovariance) -> dict[str, Any]:
    """The keys a calibration file's ``registration`` table gets from the registration's covariance.

    Returns
    -------
    dict
        ``covariance`` (6x6 list), ``covariance_units`` (``rad`` x3, ``mm`` x3), ``covariance_parameters``
        (``frame_rx`` ... ``frame_z``), ``rotation_about_mm``, ``sigma_mm``, ``sigma_source``
        (``stated`` or ``residuals``) and ``degrees_of_freedom``.
    """
    return {
        "covariance": cov.matrix.tolist(),
        "covariance_units": list(COVARIANCE_UNITS),
        "covariance_parameters": ["frame_rx", "frame_ry", "frame_rz", "frame_x", "frame_y", "frame_z"],
        "rotation_about_mm": cov.rotation_about_mm.tolist(),
        "sigma_mm": cov.sigma_mm,
        "sigma_source": cov.sigma_source,
        "degrees_of_freedom": cov.degrees_of_freedom,
    }


def registration_tcp_variance(registration: dict[str, Any] | None, x: ArrayLike) -> FloatArray | None:
    """Mean squared TCP position error (mm^2) at base-frame points due to a calibration's registration.

    Parameters
    ----------
    registration : dict or None
        A calibration's ``info["registration"]`` (see :func:`registration_info`); files written before
        the registration's covariance was recorded have none.
    x : array_like, shape (N, 3)
        Base-frame points (mm).

    Returns
    -------
    ndarray, shape (N,) or None
        ``trace`` of each point's covariance (:func:`tcp_covariance_from_frame`); ``None`` when
        ``registration`` carries no covariance.

    Raises
    ------
    PkmcalError
        If the covariance is present but not a finite 6x6 matrix in rad and mm with its rotation centre.
    """
    if not registration or registration.get("covariance") is None:
        return None
    units = registration.get("covariance_units")
    if units is not None and [str(u) for u in units] != list(COVARIANCE_UNITS):
        raise PkmcalError(
            f"calibration: registration.covariance_units must be {list(COVARIANCE_UNITS)}, got {units}"
        )
    about = registration.get("rotation_about_mm")
    if about is None:
        raise PkmcalError(
            "calibration: registration.covariance needs registration.rotation_about_mm "
            "(the point in the base frame, mm, its rotation turns about)"
        )
    try:
        C = np.asarray(registration["covariance"], dtype=float)
        c = np.asarray(about, dtype=float)
    except (TypeError, ValueError) as exc:
        raise PkmcalError(f"calibration: registration.covariance is not a matrix of numbers ({exc})") from exc
    if C.shape != (6, 6) or not np.all(np.isfinite(C)):
        raise PkmcalError(
            f"calibration: registration.covariance must be a finite 6x6 matrix, got shape {C.shape}"
        )
    if c.shape != (3,) or not np.all(np.isfinite(c)):
        raise PkmcalError(f"calibration: registration.rotation_about_mm must be 3 numbers, got {about}")
    cov = tcp_covariance_from_frame(C, np.asarray(x, dtype=float), c)
    out: FloatArray = np.maximum(np.trace(cov, axis1=-2, axis2=-1), 0.0)
    return out
