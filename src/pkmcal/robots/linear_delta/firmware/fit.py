"""Fits of a firmware's settings, generic for every linear-Delta firmware (docs/firmware.md).

* :func:`fit_settings`, the export fit: the settings that make the firmware's kinematics move the
  identified robot's nozzle closest to its targets over the print volume (:func:`print_volume_grid`), and
  what they leave (:func:`error_summary`; both are generic and live in :mod:`pkmcal.robots.firmware`,
  where the command line reaches them, re-exported here).
* :func:`fit_probe`, the firmware-style probe fit: settings from heights (and distances) measured at
  stable carriage positions, as a firmware's own calibration does (Klipper's ``DELTA_CALIBRATE``), by
  least squares, with the standard deviation of every parameter.

Settings are flat scalar keys in the firmware's units (:attr:`Firmware.SETTING_UNITS`: ``"mm"``,
``"deg"``, ``"%"``, ``"1"``); the fits work in internal units: mm, rad (for ``"deg"``) and ratios (``"%"``
divided by 100), the units of :attr:`ExportFit.layout`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from pkmcal.errors import PkmcalError
from pkmcal.params import FloatArray, ParameterLayout, as_points
from pkmcal.robots.base import Robot, RobotModel
from pkmcal.robots.firmware import (
    DEFAULT_HEIGHT_MM,
    HEIGHTS_ONLY_WEIGHTS,
    UNIT_FACTORS,
    ErrorSummary,
    ExportFit,
    Firmware,
    error_summary,
)
from pkmcal.robots.linear_delta.firmware.core import DEFAULT_RINGS, print_volume_grid

__all__ = [
    "DEFAULT_HEIGHT_MM",
    "DEFAULT_RINGS",
    "HEIGHTS_ONLY_WEIGHTS",
    "UNIT_FACTORS",
    "ErrorSummary",
    "ProbeFit",
    "error_summary",
    "fit_probe",
    "fit_settings",
    "fit_summary",
    "print_volume_grid",
    "settings_layout",
]

#: Passes of the export fit (each re-linearises the identified robot's forward model) before it gives up.
#: A direction the fit barely sees (heights only: x, y weighted 1/100, the print's motion free) converges
#: slowly: a classical-tilt calibration from 44 heights needed 9-20 passes to RepRapFirmware.
MAX_PASSES = 30
#: The export fit has converged when a pass moves no parameter by more than this (internal units).
STEP_TOL = 1e-11
#: Finite-difference step of the identified robot's forward Jacobian (mm of joint travel).
JOINT_STEP_MM = 1e-4
#: Relative rank threshold of the fits' Jacobians (columns scaled to unit length).
RANK_TOL = 1e-9


def settings_layout(firmware: Firmware, keys: Sequence[str]) -> ParameterLayout:
    """The :class:`ParameterLayout` (internal units) of the settings ``keys`` of ``firmware``.

    Raises
    ------
    PkmcalError
        For no key, a repeated key, a key that is not one of the firmware's settings, or a unit that is not
        one of :data:`UNIT_FACTORS`.
    """
    keys = tuple(keys)
    if not keys:
        raise PkmcalError(f"no {firmware.title} settings to fit")
    unknown = [k for k in keys if k not in firmware.SETTING_UNITS]
    if unknown:
        raise PkmcalError(
            f"{firmware.title} has no setting(s) {', '.join(unknown)} "
            f"(its settings: {', '.join(firmware.SETTING_UNITS)})"
        )
    if len(set(keys)) != len(keys):
        raise PkmcalError(f"settings to fit are repeated: {', '.join(keys)}")
    units = []
    for k in keys:
        unit = firmware.SETTING_UNITS[k]
        if unit not in UNIT_FACTORS:
            raise PkmcalError(
                f"{firmware.title} setting {k} has unit {unit!r}, expected one of mm, deg, %, 1"
            )
        units.append(UNIT_FACTORS[unit][0])
    return ParameterLayout(names=keys, units=tuple(units))


def _factors(firmware: Firmware, keys: Sequence[str]) -> FloatArray:
    return np.array([UNIT_FACTORS[firmware.SETTING_UNITS[k]][1] for k in keys])


def _start(
    firmware: Firmware, robot: Robot, keys: Sequence[str], start: Mapping[str, Any] | None
) -> dict[str, Any]:
    base = dict(firmware.nominal_settings(robot) if start is None else start)
    missing = [k for k in keys if k not in base]
    if missing:
        raise PkmcalError(f"the starting {firmware.title} settings have no {', '.join(missing)}")
    for k in keys:
        v = base[k]
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise PkmcalError(f"the starting {firmware.title} setting {k} must be a finite number, got {v!r}")
    return base


class _Settings:
    """The map between the fitted vector (internal units) and the firmware's settings."""

    def __init__(self, firmware: Firmware, base: Mapping[str, Any], keys: Sequence[str]) -> None:
        self.firmware = firmware
        self.base = dict(base)
        self.keys = tuple(keys)
        self.factor = _factors(firmware, self.keys)

    def vector(self, settings: Mapping[str, Any]) -> FloatArray:
        out: FloatArray = np.array([float(settings[k]) for k in self.keys]) * self.factor
        return out

    def settings(self, p: FloatArray) -> dict[str, Any]:
        out = dict(self.base)
        for k, v in zip(self.keys, np.asarray(p) / self.factor, strict=True):
            out[k] = float(v)
        return out

    def bounds(self) -> tuple[FloatArray, FloatArray]:
        lo = np.full(len(self.keys), -np.inf)
        hi = np.full(len(self.keys), np.inf)
        for i, k in enumerate(self.keys):
            if k in self.firmware.SETTING_BOUNDS:
                a, b = self.firmware.SETTING_BOUNDS[k]
                lo[i], hi[i] = a * self.factor[i], b * self.factor[i]
        return lo, hi

    def bound_notes(self, p: FloatArray) -> list[str]:
        lo, hi = self.bounds()
        notes = []
        for i, k in enumerate(self.keys):
            for bound, side in ((lo[i], "lower"), (hi[i], "upper")):
                if np.isfinite(bound) and abs(p[i] - bound) <= 1e-9 * max(1.0, abs(bound)):
                    unit = self.firmware.SETTING_UNITS[k]
                    notes.append(
                        f"{k} ended on its {side} bound ({bound / self.factor[i]:g} {unit}): the best fit "
                        "lies beyond what this firmware accepts, the error left is larger than it would be"
                    )
        return notes


def _step(p: FloatArray) -> FloatArray:
    """Central-difference steps for the settings vector (internal units)."""
    out: FloatArray = 1e-6 * np.maximum(1.0, np.abs(p))
    return out


def _settings_jacobian(fun: Any, p: FloatArray) -> FloatArray:
    """``d fun / d p`` by central differences; ``fun`` maps (P,) to any shape; result shape (..., P)."""
    h = _step(p)
    cols = []
    for i in range(p.size):
        e = np.zeros_like(p)
        e[i] = h[i]
        cols.append((np.asarray(fun(p + e)) - np.asarray(fun(p - e))) / (2.0 * h[i]))
    out: FloatArray = np.stack(cols, axis=-1)
    return out


def _forward_jacobian(model: RobotModel, q: FloatArray, dk: FloatArray) -> FloatArray:
    """``dx / dq`` (K, 3, 3) of the identified robot's nozzle at joints ``q`` (K, 3), central differences."""
    cols = []
    for i in range(3):
        e = np.zeros(3)
        e[i] = JOINT_STEP_MM
        cols.append(
            (model.forward_operational(q + e, dk) - model.forward_operational(q - e, dk))
            / (2 * JOINT_STEP_MM)
        )
    out: FloatArray = np.stack(cols, axis=-1)
    return out


def _chain(JF: FloatArray, joints: Any, p: FloatArray) -> FloatArray:
    """``dF/dq dq/dp`` as a (3 K, P) Jacobian: ``JF`` (K, 3, 3), ``joints`` the firmware's closed form."""
    out: FloatArray = np.einsum("kij,kjp->kip", JF, _settings_jacobian(joints, p)).reshape(-1, p.size)
    return out


def _std(J: FloatArray, residual: FloatArray, names: Sequence[str]) -> tuple[FloatArray, list[str]]:
    """Standard deviations ``s sqrt(diag((J^T J)^-1))``, ``s`` the RMS residual per degree of freedom;
    ``nan`` for parameters in the null space of ``J`` (named in the notes)."""
    m, p = J.shape
    norms = np.linalg.norm(J, axis=0)
    norms[norms == 0] = 1.0
    _, s, Vt = np.linalg.svd(J / norms, full_matrices=False)
    rank = int(np.sum(s > RANK_TOL * s[0])) if s.size and s[0] > 0 else 0
    dof = max(m - rank, 1)
    sigma = math.sqrt(float(residual @ residual) / dof)
    V = Vt[:rank].T / s[:rank]
    std: FloatArray = sigma * np.sqrt(np.sum(V**2, axis=1)) / norms
    notes: list[str] = []
    if rank < p:
        null = Vt[rank:]
        weak = np.max(np.abs(null), axis=0) > 1e-3
        std[weak] = np.nan
        notes.append(
            f"the fit does not determine {', '.join(n for n, w in zip(names, weak, strict=True) if w)} "
            f"(rank {rank} of {p}): their standard deviations are not given"
        )
    return std, notes


def fit_settings(
    firmware: Firmware,
    model: RobotModel,
    dk: ArrayLike,
    robot: Robot,
    keys: Sequence[str],
    start: Mapping[str, Any] | None = None,
    grid: FloatArray | None = None,
    *,
    bed: ArrayLike | None = None,
    weights: ArrayLike | None = None,
    planar_motion: bool = False,
    bed_weight: float = 1.0,
) -> ExportFit:
    """The values of the settings ``keys`` that make ``firmware`` move the identified robot's nozzle
    closest to its targets over the print volume.

    Minimises, over the grid targets ``x`` (K, 3), the nozzle error ``e(x) = F(J(x, settings), dk) - x``:
    ``J`` the joints the firmware commands for ``x`` (:meth:`Firmware.joints_of`, through the robot's
    ``[firmware]`` reference), ``F`` the identified robot's forward model (``model.forward_operational``).
    Least squares (``scipy.optimize.least_squares``, trust region) on all ``3 K`` components, with the
    Jacobian ``dF/dq (dJ/dsettings)``: ``dF/dq`` by central differences of the identified model, refreshed
    at every pass until a pass moves no parameter by more than :data:`STEP_TOL` (so the optimum is the
    exact one: a printer that follows the firmware's model exactly comes back to 1e-9 mm), ``dJ/dsettings``
    by central differences of the firmware's closed form.

    Parameters
    ----------
    firmware : Firmware
    model : RobotModel
        The identified model, bound to ``robot``.
    dk : array_like, shape (n,)
        Its identified errors (internal units).
    robot : Robot
        The robot (its ``[firmware]`` table ties the firmware's carriages to the joints).
    keys : sequence of str
        The settings to fit (:attr:`Firmware.FIT_KEYS` for an export); every other setting is held at
        ``start``.
    start : mapping, optional
        Starting settings, default ``firmware.nominal_settings(robot)``.
    grid : ndarray, shape (K, 3), optional
        The targets (mm), default :func:`print_volume_grid` of ``robot``.
    bed : array_like, shape (3,), optional
        An identified bed plane ``(height mm, dz/dx, dz/dy)``: the targets are then heights above it
        (``x`` is moved to ``z + height + sx x + sy y``), as a firmware that assumes a flat level bed must
        place the nozzle; a tilt it cannot express is named in the notes.
    weights : array_like, shape (3,), optional
        Weights of the x, y and z components of the nozzle error in the fit, default ``(1, 1, 1)``. A
        calibration that saw heights only knows the nozzle's height, not where it is in x and y: its export
        weights the horizontal components down (:data:`HEIGHTS_ONLY_WEIGHTS`) so that the firmware
        reproduces the heights it identified, with x and y held close to it as a tie-break.
    planar_motion : bool
        Leave a rigid motion of the whole print in the bed plane free: the targets become
        ``(R_z(w) (x, y) + (t_x, t_y), z)`` with ``t_x, t_y`` (mm) and ``w`` (rad) fitted with the settings,
        and the firmware's :attr:`~pkmcal.robots.firmware.Firmware.TURN_KEY` (the angle whose change with
        the others turns every tower) kept at its starting value: the turn is the print's, not the
        settings'. Such a motion changes no printed dimension; heights and distances cannot see it at all,
        so a calibration from them places its printer anywhere in the bed plane, and no firmware can shift
        its towers (Klipper's circumcentre is the origin): without it the fit would trade flatness for a
        motion that does not matter, and turn the towers by what the data cannot determine. The motion is in
        the notes; ``error`` is measured from the moved targets.
    bed_weight : float
        Weight of the z error of the targets on the bed plane ``z = 0`` (the first layer) relative to the
        other targets' (>= 1).

    Returns
    -------
    ExportFit
        ``values`` and ``std`` (internal units of ``layout``); ``std`` is the fit's sensitivity: how much
        each value could move for the error left (RMS residual per degree of freedom times the Jacobian's
        covariance), not a measurement uncertainty (the identified robot's own uncertainty is not in it).
        ``error`` (K, 3): the nozzle minus the target with the fitted settings (mm).

    Raises
    ------
    PkmcalError
        For bad keys or start values, targets the firmware or the identified robot cannot reach, or a fit
        that does not converge (said so, never a quietly wrong value).
    """
    from scipy.optimize import least_squares  # imported here: registering the kind stays cheap

    keys = tuple(k for k in keys if not (planar_motion and k == firmware.TURN_KEY))
    lay = settings_layout(firmware, keys)
    conv = _Settings(firmware, _start(firmware, robot, keys, start), keys)
    x = print_volume_grid(robot) if grid is None else as_points(grid, "export grid")
    target = x.copy()
    notes: list[str] = []
    if bed is not None:
        b = np.asarray(bed, dtype=float).reshape(-1)
        if b.shape != (3,) or not np.all(np.isfinite(b)):
            raise PkmcalError(f"bed must be 3 finite numbers (height mm, dz/dx, dz/dy), got {bed!r}")
        target[:, 2] += b[0] + b[1] * x[:, 0] + b[2] * x[:, 1]
        tilt = math.hypot(b[1], b[2])
        if tilt > 0:
            notes.append(
                f"the identified bed is tilted by {math.degrees(math.atan(tilt)):.4f} deg "
                f"({tilt * robot.geometry.print_radius * 2:.3f} mm across the print disc); the fit absorbs "
                "what it can of it into the other values"
            )
    dkv = model.layout.error_vector(dk, "identified errors dk")
    w = np.ones(3) if weights is None else np.asarray(weights, dtype=float).reshape(-1)
    if w.shape != (3,) or not np.all(np.isfinite(w)) or np.any(w <= 0):
        raise PkmcalError(f"weights must be 3 positive numbers (x, y, z), got {weights!r}")
    if not (math.isfinite(bed_weight) and bed_weight >= 1.0):
        raise PkmcalError(f"bed_weight must be a finite number >= 1, got {bed_weight!r}")
    w = np.tile(w, (x.shape[0], 1))
    w[np.abs(x[:, 2]) <= 1e-9, 2] *= math.sqrt(bed_weight)

    n_set = len(keys)
    n_motion = 3 if planar_motion else 0

    def joints(p: FloatArray) -> FloatArray:
        return firmware.joints_of(x, conv.settings(p[:n_set]), robot)

    def moved_target(p: FloatArray) -> FloatArray:
        if not n_motion:
            return target
        tx, ty, wz = p[n_set:]
        c, s = math.cos(wz), math.sin(wz)
        out = target.copy()
        out[:, 0] = c * target[:, 0] - s * target[:, 1] + tx
        out[:, 1] = s * target[:, 0] + c * target[:, 1] + ty
        return out

    def motion_jacobian(p: FloatArray) -> FloatArray:
        """``-d T(x) / d (t_x, t_y, w)`` weighted, as (3 K, 3)."""
        wz = p[n_set + 2]
        c, s = math.cos(wz), math.sin(wz)
        out = np.zeros((target.shape[0], 3, 3))
        out[:, 0, 0] = -w[:, 0]
        out[:, 1, 1] = -w[:, 1]
        out[:, 0, 2] = w[:, 0] * (s * target[:, 0] + c * target[:, 1])
        out[:, 1, 2] = -w[:, 1] * (c * target[:, 0] - s * target[:, 1])
        return out.reshape(-1, 3)

    def residual_at(q: FloatArray, p: FloatArray) -> FloatArray:
        out: FloatArray = (model.forward_operational(q, dkv) - moved_target(p)) * w
        return out

    lo, hi = conv.bounds()
    lo = np.concatenate([lo, np.full(n_motion, -np.inf)])
    hi = np.concatenate([hi, np.full(n_motion, np.inf)])
    p = np.clip(np.concatenate([conv.vector(conv.base), np.zeros(n_motion)]), lo, hi)
    q = joints(p)
    r = residual_at(q, p)
    JF = _forward_jacobian(model, q, dkv) * w[:, :, None]
    fresh = True  # JF was computed at the current q
    tol = STEP_TOL * max(1.0, float(np.max(np.abs(p))))
    for _ in range(MAX_PASSES):
        # One pass: the identified robot linearised at the current joints (F + JF dq), the firmware's
        # closed form exact, the targets' free motion exact; then the exact error at the new settings.
        Fq = r / w + moved_target(p)

        def inner(
            p_new: FloatArray, q: FloatArray = q, Fq: FloatArray = Fq, JF: FloatArray = JF
        ) -> FloatArray:
            lin = Fq + np.einsum("kij,kj->ki", JF, joints(p_new) - q) / w
            out: FloatArray = ((lin - moved_target(p_new)) * w).reshape(-1)
            return out

        def jac(p_new: FloatArray, JF: FloatArray = JF) -> FloatArray:
            Js = _chain(JF, lambda v: joints(np.concatenate([v, p_new[n_set:]])), p_new[:n_set])
            return np.hstack([Js, motion_jacobian(p_new)]) if n_motion else Js

        res = least_squares(
            inner, p, jac=jac, bounds=(lo, hi), method="trf", x_scale="jac", ftol=1e-15, xtol=1e-15,
            gtol=1e-15, max_nfev=100,
        )  # fmt: skip
        if res.status == 0:
            raise PkmcalError(
                f"the {firmware.title} export fit did not converge within {res.nfev} evaluations "
                f"({res.message})"
            )
        moved = float(np.max(np.abs(res.x - p)))
        p = res.x
        q = joints(p)
        r = residual_at(q, p)
        if moved <= tol and fresh:
            break
        # Re-linearise where the settings moved: at once while they move much, and once more at the end
        # so that the optimum is the exact one (not that of a Jacobian taken elsewhere).
        fresh = moved <= 1e-6 * max(1.0, float(np.max(np.abs(p)))) or moved > 1e-2
        if fresh:
            JF = _forward_jacobian(model, q, dkv) * w[:, :, None]
    else:
        raise PkmcalError(
            f"the {firmware.title} export fit did not converge: its last pass still moved a value by "
            f"{moved:.3g}"
        )
    J = jac(p)
    names = (*keys, "shift_x", "shift_y", "turn_z")[: n_set + n_motion]
    std, rank_notes = _std(J, r.reshape(-1), names)
    notes += rank_notes + conv.bound_notes(p[:n_set])
    if n_motion:
        tx, ty, wz = p[n_set:]
        notes.append(
            f"a rigid motion of the whole print in the bed plane was left free (it changes no printed "
            f"dimension; {firmware.TURN_KEY} kept): shift ({tx:.4f}, {ty:.4f}) mm, turn "
            f"{math.degrees(wz):.4f} deg; the error left is measured after it"
        )
    return ExportFit(
        settings=conv.settings(p[:n_set]),
        layout=lay,
        values=p[:n_set],
        std=std[:n_set],
        grid=x,
        error=r / w,
        notes=tuple(notes),
    )


def fit_summary(fit: ExportFit) -> ErrorSummary:
    """:func:`error_summary` of an export fit's grid and error."""
    return error_summary(fit.grid, fit.error)


@dataclass(frozen=True)
class ProbeFit:
    """A firmware's settings fitted to probe data (:func:`fit_probe`).

    Attributes
    ----------
    settings : dict
        All the settings, fitted ones included (the firmware's units).
    layout : ParameterLayout
        The fitted settings (internal units).
    values, std : ndarray, shape (p,)
        Fitted values and standard deviations (internal units): the RMS weighted residual per degree of
        freedom times the Jacobian's covariance, so an estimate of the uncertainty when the residuals are
        the measurement noise (and only then: a model error left in them inflates it).
    height_residuals : ndarray, shape (H,)
        The firmware's nozzle height at each probed point minus the measured height (mm).
    distance_residuals : ndarray, shape (D,)
        The firmware's distance between the two ends minus the measured one (mm).
    cost : float
        ``height_weight sum(height_residuals^2) + distance_weight sum(distance_residuals^2)`` (mm^2):
        Klipper's ``delta_errorfunc`` for its weights.
    evaluations : int
        Evaluations of all the residuals at once (the finite-difference Jacobian's included).
    notes : tuple of str
    """

    settings: dict[str, Any]
    layout: ParameterLayout
    values: FloatArray
    std: FloatArray
    height_residuals: FloatArray
    distance_residuals: FloatArray
    cost: float
    evaluations: int
    notes: tuple[str, ...] = ()

    @property
    def height_rms_mm(self) -> float:
        """RMS of the height residuals (mm)."""
        h = self.height_residuals
        return float(np.sqrt(np.mean(h**2))) if h.size else 0.0


def fit_probe(
    firmware: Firmware,
    robot: Robot,
    heights_q: ArrayLike,
    heights_z: ArrayLike,
    keys: Sequence[str],
    *,
    distances: tuple[ArrayLike, ArrayLike, ArrayLike] | None = None,
    start: Mapping[str, Any] | None = None,
    height_weight: float = 1.0,
    distance_weight: float = 1.0,
) -> ProbeFit:
    """The settings ``keys`` that best explain probe data in the firmware's own kinematics.

    Residuals: at each height, the firmware's nozzle height at the joints (:meth:`Firmware.nozzle_of`,
    the carriages where the steps put them whatever the settings) minus the measured height; at each
    distance, the firmware's distance between its two ends minus the measured one. Minimises
    ``height_weight sum(dz^2) + distance_weight sum(dd^2)`` by least squares (trust region, Jacobian by
    finite differences of the closed-form kinematics). Klipper's calibration fits ``delta_radius, angle_a,
    angle_b, position_endstop_a/b/c`` to heights (its ``DELTA_CALIBRATE``), and the arm lengths too with
    distances (``DELTA_ANALYZE``), with ``height_weight = D / (0.5 H_probe)`` when there are distances.

    Parameters
    ----------
    firmware : Firmware
    robot : Robot
        The robot; its ``[firmware]`` table holds where the carriages home (``q_home_mm``).
    heights_q : array_like, shape (H, 3)
        Joints of the probed points (mm).
    heights_z : array_like, shape (H,)
        Measured nozzle heights there (mm).
    keys : sequence of str
        Settings to fit; the others are held at ``start``.
    distances : (q_a, q_b, distance), optional
        Joints (D, 3) of both ends (mm) and the measured distances (D,) (mm).
    start : mapping, optional
        Starting settings, default the robot's ``[firmware]`` settings when it has them for this firmware,
        else ``firmware.nominal_settings(robot)``.
    height_weight, distance_weight : float
        Weights of the squared height and distance residuals (> 0).

    Raises
    ------
    PkmcalError
        For bad shapes or weights, too few data for the keys, points out of the firmware's reach, or a fit
        that does not converge.
    """
    from scipy.optimize import least_squares  # imported here: registering the kind stays cheap

    keys = tuple(keys)
    lay = settings_layout(firmware, keys)
    if start is None:
        ref = firmware.reference(robot).settings
        start = ref if all(k in ref for k in firmware.FIT_KEYS) else None
    conv = _Settings(firmware, _start(firmware, robot, keys, start), keys)
    hq = as_points(heights_q, "height joints")
    hz = np.asarray(heights_z, dtype=float).reshape(-1)
    if hz.shape != (hq.shape[0],) or not np.all(np.isfinite(hz)):
        raise PkmcalError(f"heights z must be {hq.shape[0]} finite numbers (mm), got shape {hz.shape}")
    qa: FloatArray = np.zeros((0, 3))
    qb: FloatArray = np.zeros((0, 3))
    dd: FloatArray = np.zeros(0)
    if distances is not None:
        qa = as_points(distances[0], "distance joints q_a")
        qb = as_points(distances[1], "distance joints q_b")
        dd = np.asarray(distances[2], dtype=float).reshape(-1)
        if qa.shape != qb.shape or dd.shape != (qa.shape[0],):
            raise PkmcalError(
                f"distances: q_a {qa.shape}, q_b {qb.shape} and distance {dd.shape} do not match (D, 3), (D,)"
            )
    for name, w in (("height_weight", height_weight), ("distance_weight", distance_weight)):
        if not (math.isfinite(w) and w > 0):
            raise PkmcalError(f"{name} must be a finite number > 0, got {w!r}")
    m = hq.shape[0] + qa.shape[0]
    if m < len(keys):
        raise PkmcalError(
            f"{m} heights and distances cannot determine {len(keys)} settings ({', '.join(keys)})"
        )
    wh, wd = math.sqrt(height_weight), math.sqrt(distance_weight)
    q_all = np.concatenate([hq, qa, qb])
    H, D = hq.shape[0], qa.shape[0]
    count = [0]

    def residual(p: FloatArray) -> FloatArray:
        count[0] += 1
        pos = firmware.nozzle_of(q_all, conv.settings(p), robot)
        dz = pos[:H, 2] - hz
        d = np.linalg.norm(pos[H : H + D] - pos[H + D :], axis=1) - dd
        out: FloatArray = np.concatenate([wh * dz, wd * d])
        return out

    p0 = conv.vector(conv.base)
    lo, hi = conv.bounds()
    res = least_squares(
        residual, np.clip(p0, lo, hi), jac="2-point", bounds=(lo, hi), method="trf", x_scale="jac",
        ftol=1e-12, xtol=1e-12, gtol=1e-12, max_nfev=200,
    )  # fmt: skip
    if res.status == 0:
        raise PkmcalError(
            f"the {firmware.title} probe fit did not converge within {res.nfev} evaluations ({res.message})"
        )
    p = res.x
    r = residual(p)
    J = _settings_jacobian(residual, p)
    std, notes = _std(J, r, keys)
    notes += conv.bound_notes(p)
    return ProbeFit(
        settings=conv.settings(p),
        layout=lay,
        values=p,
        std=std,
        height_residuals=r[:H] / wh,
        distance_residuals=r[H:] / wd,
        cost=float(r @ r),
        evaluations=count[0],
        notes=tuple(notes),
    )
