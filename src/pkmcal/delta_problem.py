"""The identification problem of a Delta built from measurements: rows, residuals and Jacobians.

Observations are *points* (the TCP of the robot file's tool, or named targets on the plate) and, where
measured, *plate orientations*. Each point gives three rows, each orientation three. Points and
orientations may be in the base frame or in the measuring instrument's (tracker's) frame; then six frame
parameters (the base-from-tracker rigid transform, as a small rotation and a translation about an initial
estimate) may be identified with the geometry. Prior knowledge enters as pseudo-measurements (one row per
prior), fixed parameters and subsets by the choice of free columns.

The parameter vector is the model's errors (51 complete or 33 classical) followed, for ``frame="tracker"``
with the frame estimated, by :data:`FRAME_LAYOUT`. Convention of the whole module: ``residual(theta)`` is
measured minus predicted (mm, rad), ``jacobian(theta)`` is the derivative of the *predicted* side, so the
residual's Jacobian is ``-jacobian``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from pkmcal import delta, delta_simplified
from pkmcal.delta_simplified import CLASSICAL_LAYOUT, DeltaGeometry
from pkmcal.errors import PkmcalError
from pkmcal.measurements import Measurements
from pkmcal.params import FloatArray, ParameterLayout
from pkmcal.rotations import left_jacobian, rotation_matrix, rotation_vector, skew

Model = Literal["complete", "simplified"]

#: The six parameters of the base-from-tracker transform, increments about the initial estimate:
#: a rotation vector (base frame, left) and a translation (mm, base frame).
FRAME_LAYOUT = ParameterLayout(
    names=("frame_rx", "frame_ry", "frame_rz", "frame_x", "frame_y", "frame_z"),
    units=("rad", "rad", "rad", "mm", "mm", "mm"),
)


@dataclass(frozen=True)
class RigidTransform:
    """``p_base = R p_tracker + t``.

    Attributes
    ----------
    R : ndarray, shape (3, 3)
    t : ndarray, shape (3,)
        Translation (mm).
    """

    R: FloatArray = field(default_factory=lambda: np.eye(3))
    t: FloatArray = field(default_factory=lambda: np.zeros(3))

    def apply(self, p: FloatArray) -> FloatArray:
        """Transform points ``p`` (shape (..., 3)) from the tracker frame to the base frame."""
        return p @ self.R.T + self.t

    def perturbed(self, frame: FloatArray) -> RigidTransform:
        """``Rot(w) R``, ``t + dt`` for the six frame parameters ``[w, dt]``."""
        return RigidTransform(R=rotation_matrix(frame[:3]) @ self.R, t=self.t + frame[3:])


def fit_rigid(base: ArrayLike, tracker: ArrayLike) -> tuple[RigidTransform, FloatArray]:
    """Least-squares rigid transform with ``base ~ R tracker + t`` (Kabsch / Horn, SVD).

    Parameters
    ----------
    base, tracker : array_like, shape (K, 3)
        The same points in the base frame and as the tracker measured them (mm), ``K >= 3`` not collinear.

    Returns
    -------
    transform : RigidTransform
    residuals : ndarray, shape (K,)
        Distance (mm) between each base point and its transformed tracker point.
    """
    b = np.asarray(base, dtype=float)
    a = np.asarray(tracker, dtype=float)
    if b.shape != a.shape or b.ndim != 2 or b.shape[1] != 3:
        raise PkmcalError(f"registration needs matching (K, 3) point sets, got {b.shape} and {a.shape}")
    if b.shape[0] < 3:
        raise PkmcalError(f"registration needs at least 3 points, got {b.shape[0]}")
    cb, ca = b.mean(axis=0), a.mean(axis=0)
    H = (a - ca).T @ (b - cb)
    U, s, Vt = np.linalg.svd(H)
    if s[1] < 1e-9 * max(s[0], 1e-300):
        raise PkmcalError("registration points are collinear: the rotation is not determined")
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    T = RigidTransform(R=R, t=cb - R @ ca)
    return T, np.linalg.norm(T.apply(a) - b, axis=1)


@dataclass(frozen=True)
class Prior:
    """``value +- std`` for one parameter (internal units)."""

    value: float
    std: float


@dataclass(frozen=True)
class DeltaProblem:
    """Rows, residuals and Jacobians of one identification.

    Attributes
    ----------
    geometry : DeltaGeometry
        Nominal geometry, tool and targets.
    measurements : Measurements
    model : {"complete", "simplified"}
    use_orientation : bool
        Whether measured orientations are used (complete model only).
    frame : RigidTransform or None
        Initial base-from-tracker transform for tracker-frame data; ``None`` for base-frame data.
    estimate_frame : bool
        Whether the six frame parameters are identified with the geometry.
    sigma_mm, sigma_rad : float
        Measurement noise.
    priors : dict
        ``{parameter index: Prior}``.
    """

    geometry: DeltaGeometry
    measurements: Measurements
    model: Model
    use_orientation: bool
    frame: RigidTransform | None
    estimate_frame: bool
    sigma_mm: float
    sigma_rad: float
    priors: dict[int, Prior] = field(default_factory=dict)

    @property
    def model_layout(self) -> ParameterLayout:
        """The robot's error layout (51 or 33)."""
        return delta.COMPLETE_LAYOUT if self.model == "complete" else CLASSICAL_LAYOUT

    @property
    def layout(self) -> ParameterLayout:
        """The robot's errors, then the frame parameters when they are estimated."""
        lay = self.model_layout
        if not self.estimate_frame:
            return lay
        return ParameterLayout(names=lay.names + FRAME_LAYOUT.names, units=lay.units + FRAME_LAYOUT.units)

    # ----------------------------------------------------------------------------------------- points
    def point_rows(self) -> tuple[np.ndarray, FloatArray, FloatArray, tuple[str, ...]]:
        """Measured points: ``(pose index (P,), tool in plate frame (P, 3), measured (P, 3), label (P,))``."""
        m, g = self.measurements, self.geometry
        if m.has_targets:
            assert m.target_pose is not None and m.target_position is not None
            tools = np.array([g.target(n) for n in m.target_names]).reshape(-1, 3)
            return m.target_pose, tools, m.target_position, m.target_names
        if m.position is None:
            raise PkmcalError(f"{m.source}: no positions measured")
        n = m.n_poses
        return np.arange(n), np.tile(g.tool, (n, 1)), m.position, ("tcp",) * n

    def rows(self) -> tuple[FloatArray, tuple[str, ...], np.ndarray]:
        """Per row: noise sigma (M,), unit (M,), pose index (M,; -1 for prior rows)."""
        pose, _, _, _ = self.point_rows()
        sig = [np.full(3 * pose.size, self.sigma_mm)]
        units: list[str] = ["mm"] * (3 * pose.size)
        owner = [np.repeat(pose, 3)]
        if self.use_orientation:
            n = self.measurements.n_poses
            sig.append(np.full(3 * n, self.sigma_rad))
            units += ["rad"] * (3 * n)
            owner.append(np.repeat(np.arange(n), 3))
        lay = self.layout
        for j, prior in self.priors.items():
            sig.append(np.array([prior.std]))
            units.append(f"prior:{lay.units[j]}")
            owner.append(np.array([-1]))
        return np.concatenate(sig), tuple(units), np.concatenate(owner)

    def _split(self, theta: ArrayLike) -> tuple[FloatArray, FloatArray]:
        th = self.layout.check_vector(theta, "parameter vector")
        nk = self.model_layout.size
        return th[:nk], (th[nk:] if self.estimate_frame else np.zeros(6))

    def _transform(self, frame: FloatArray) -> RigidTransform | None:
        return None if self.frame is None else self.frame.perturbed(frame)

    def residual(self, theta: ArrayLike) -> FloatArray:
        """Measured minus predicted, stacked: point rows, orientation rows, prior rows; shape (M,)."""
        dk, fr = self._split(theta)
        pose, tools, measured, _ = self.point_rows()
        T = self._transform(fr)
        meas_base = measured if T is None else T.apply(measured)
        q = self.measurements.q
        parts: list[FloatArray] = []
        if self.model == "simplified":
            op = delta_simplified.forward_simplified(q, replace(self.geometry, tcp=(0.0, 0.0, 0.0)), dk)
            parts.append((meas_base - (op[pose] + tools)).ravel())
        else:
            sol = delta.forward_complete(q, replace(self.geometry, tcp=(0.0, 0.0, 0.0)), dk)
            pred = sol.tcp[pose] + np.einsum("pij,pj->pi", sol.R[pose], tools)
            parts.append((meas_base - pred).ravel())
            if self.use_orientation:
                parts.append(self._orientation_residual(sol.R, T).ravel())
        th = self.layout.check_vector(theta, "parameter vector")
        parts.append(np.array([self.priors[j].value - th[j] for j in self.priors]))
        return np.concatenate(parts)

    def _orientation_residual(self, R_pred: FloatArray, T: RigidTransform | None) -> FloatArray:
        rv = self.measurements.rotvec
        if rv is None:
            raise PkmcalError(f"{self.measurements.source}: orientation asked for but not measured")
        Rm = rotation_matrix(rv)
        if T is not None:
            Rm = T.R @ Rm
        return rotation_vector(Rm @ np.swapaxes(R_pred, -1, -2))

    def jacobian(self, theta: ArrayLike) -> FloatArray:
        """Derivative of the predicted side with respect to ``theta``, shape (M, n)."""
        dk, fr = self._split(theta)
        pose, tools, measured, _ = self.point_rows()
        q = self.measurements.q
        g0 = replace(self.geometry, tcp=(0.0, 0.0, 0.0))
        nk = self.model_layout.size
        blocks: list[FloatArray] = []
        if self.model == "simplified":
            S = delta_simplified.sensitivity_classical(q, g0, dk)
            blocks.append(S[pose].reshape(-1, nk))
        else:
            JX, Jk, sol = delta.constraint_jacobians(q, g0, dk)
            S0 = np.linalg.solve(JX, Jk)
            Rt = np.einsum("pij,pj->pi", sol.R[pose], tools)
            Sp = S0[pose, :3, :] - skew(Rt) @ S0[pose, 3:, :]
            blocks.append(Sp.reshape(-1, nk))
            if self.use_orientation:
                # r = rotvec(R_meas R^T) and R -> Rot(da) R: dr = -J_r(r)^-1 da, J_r(r) = J_l(r)^T.
                r = self._orientation_residual(sol.R, self._transform(fr))
                Jl_r_inv = np.linalg.inv(left_jacobian(r))
                Jr_inv = np.swapaxes(Jl_r_inv, -1, -2)
                blocks.append((Jr_inv @ S0[:, 3:, :]).reshape(-1, nk))
        J = np.concatenate(blocks, axis=0)
        if self.estimate_frame:
            r_or = None
            if self.use_orientation and self.model == "complete":
                r_or = self._orientation_residual(sol.R, self._transform(fr))
            J = np.concatenate([J, self._frame_jacobian(fr, measured, q.shape[0], r_or)], axis=1)
        n = self.layout.size
        P = np.zeros((len(self.priors), n))
        for row, j in enumerate(self.priors):
            P[row, j] = 1.0
        return np.concatenate([J, P], axis=0)

    def _frame_jacobian(
        self, fr: FloatArray, measured: FloatArray, n_poses: int, r_or: FloatArray | None
    ) -> FloatArray:
        """Minus the derivative of the measured side (transformed to the base) w.r.t. the frame."""
        assert self.frame is not None
        T = self.frame.perturbed(fr)
        Jl = left_jacobian(fr[:3])
        v = measured @ T.R.T  # R p, (P, 3)
        d_rot = -skew(v) @ Jl  # d(R p)/dw, (P, 3, 3)
        d_pos = np.concatenate([d_rot, np.broadcast_to(np.eye(3), d_rot.shape)], axis=-1)  # (P, 3, 6)
        rows = [-d_pos.reshape(-1, 6)]
        if r_or is not None:
            # r = rotvec(Rot(w) R0 R_meas R^T): dr = J_l(r)^-1 J_l(w) dw.
            d_w = np.linalg.inv(left_jacobian(r_or)) @ Jl
            d_or = np.concatenate([d_w, np.zeros((n_poses, 3, 3))], axis=-1)
            rows.append(-d_or.reshape(-1, 6))
        return np.concatenate(rows, axis=0)
