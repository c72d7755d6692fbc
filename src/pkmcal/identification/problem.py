"""The identification problem of a robot built from measurements: rows, residuals and Jacobians.

Written once against the contract :class:`pkmcal.robots.base.RobotModel`, for every kind and error model.
Observations are *points* (the TCP of the robot file's tool, or named targets on the plate) and, where
measured and predicted by the model, *plate orientations*, *heights* (the TCP touched a surface) and
*distances* (between the TCP at two joint configurations). Each point gives three rows, each orientation
three, each height and each distance one. Points and orientations may be in the base frame or in the
measuring instrument's (tracker's) frame; then six frame parameters (the base-from-tracker rigid
transform, as a small rotation and a translation about an initial estimate) may be identified with the
geometry. Prior knowledge enters as pseudo-measurements (one row per prior), fixed parameters and subsets
by the choice of free columns.

The parameter vector is the model's errors (its :attr:`~pkmcal.robots.base.RobotModel.layout`: 51
complete or 33 classical errors for the rotary Delta, 54 or 12 for the linear one) followed, for
``frame="tracker"`` with the frame estimated, by :data:`FRAME_LAYOUT`, and, with ``bed="plane"``, by
:data:`BED_LAYOUT`. Convention of the whole module:
``residual(theta)`` is measured minus predicted (mm, rad), ``jacobian(theta)`` is the derivative of the
*predicted* side, so the residual's Jacobian is ``-jacobian``.

Heights and distances (base frame only; ``docs/measurement-types.md``). A height row is
``z - (z_tcp - bed_z - tan(bed_tilt_x) y_tcp + tan(bed_tilt_y) x_tcp)``: the surface the TCP touched is the
plane

.. math:: z_s(x, y) = z + b_z + \\tan(\\theta_x)\\, y - \\tan(\\theta_y)\\, x

(``z`` the file's height, ``b_z = bed_z`` mm; ``theta_x = bed_tilt_x``, ``theta_y = bed_tilt_y`` rad, the
bed turned about the base ``x`` and ``y`` axes, right-handed: to first order the rotation ``Rot_x(theta_x)
Rot_y(theta_y)`` of a level bed), and the row is ``z_s(x_tcp, y_tcp) - z_tcp``; without a bed model
(``bed="none"``) the three are 0 and the surface is exactly ``z``. A distance row is
``d - |TCP(q_a) - TCP(q_b)|``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from pkmcal.data import Measurements
from pkmcal.errors import PkmcalError
from pkmcal.params import FloatArray, ParameterLayout
from pkmcal.robots import as_model, as_robot, get_kind
from pkmcal.robots.base import Pose, Robot, RobotModel
from pkmcal.rotations import left_jacobian, rotation_matrix, rotation_vector, skew

#: A model name of the robot's kind (``"complete"``, ``"simplified"``, ``"classical"``, ...).
Model = str

#: Poses per block when the Jacobian is assembled (bounds the intermediate per-pose sensitivities).
CHUNK_POSES = 8192

#: The six parameters of the base-from-tracker transform, increments about the initial estimate:
#: a rotation vector (base frame, left) and a translation (mm, base frame).
FRAME_LAYOUT = ParameterLayout(
    names=("frame_rx", "frame_ry", "frame_rz", "frame_x", "frame_y", "frame_z"),
    units=("rad", "rad", "rad", "mm", "mm", "mm"),
)

#: The bed models of heights: ``"none"`` (the surface is exactly the file's ``z``) or ``"plane"``.
BED_MODELS = ("none", "plane")
#: The bed plane's parameters (``bed="plane"``): its height (mm) and its tilts about the base x and y axes
#: (rad), see the module notes.
BED_LAYOUT = ParameterLayout(names=("bed_z", "bed_tilt_x", "bed_tilt_y"), units=("mm", "rad", "rad"))
#: Row units of the heights and distances (for the residual statistics; both in mm).
HEIGHT_UNIT = "height:mm"
DISTANCE_UNIT = "distance:mm"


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
class Problem:
    """Rows, residuals and Jacobians of one identification, for any kind and error model.

    Attributes
    ----------
    robot : Robot
        Nominal geometry, tool and plate targets. A :class:`~pkmcal.robots.base.RobotModel` or a kind's
        geometry that carries its tool (the rotary Delta's ``DeltaGeometry``) is accepted and stored as
        its :class:`~pkmcal.robots.base.Robot` (:func:`pkmcal.robots.as_robot`).
    measurements : Measurements
        Joints in the kind's internal units (rad or mm).
    model : str
        The kind's error model (an alias is stored as its canonical name: ``"classical"`` becomes the
        rotary Delta's ``"simplified"``).
    use_orientation : bool
        Whether measured orientations are used; only for a model that predicts the plate's rotation
        (:attr:`~pkmcal.robots.base.RobotModel.predicts_orientation`).
    frame : RigidTransform or None
        Initial base-from-tracker transform for tracker-frame data; ``None`` for base-frame data.
    estimate_frame : bool
        Whether the six frame parameters are identified with the geometry.
    sigma_mm, sigma_rad : float
        Measurement noise.
    priors : dict
        ``{parameter index: Prior}``.
    sigma_height_mm, sigma_distance_mm : float, optional
        Noise of the heights and of the distances (mm); ``sigma_mm`` when not given.
    bed : {"none", "plane"}
        The surface the heights touched: exactly the file's ``z``, or ``z`` plus the plane of
        :data:`BED_LAYOUT` (identified with the geometry; needs heights).

    Notes
    -----
    The predictions are those of the model bound to the robot with the tool at the plate origin
    (:attr:`robot_model`): a measured point ``p`` (the tool or a target, plate frame) is at
    ``O_p + R p``. The forward solution at the last errors is kept and handed to the model's
    :meth:`~pkmcal.robots.base.RobotModel.sensitivity` (``pose=``): a least-squares fit asks for the
    Jacobian at the parameters whose residual it has just evaluated.
    """

    robot: Robot
    measurements: Measurements
    model: Model
    use_orientation: bool
    frame: RigidTransform | None
    estimate_frame: bool
    sigma_mm: float
    sigma_rad: float
    priors: dict[int, Prior] = field(default_factory=dict)
    sigma_height_mm: float | None = None
    sigma_distance_mm: float | None = None
    bed: str = "none"
    #: The model bound to the robot with the tool at the plate origin (set from ``robot`` and ``model``).
    robot_model: RobotModel = field(init=False, repr=False, compare=False)
    #: The last forward solution, keyed by the errors it was solved at.
    _forward_cache: dict[bytes, Pose] = field(default_factory=dict, init=False, repr=False, compare=False)
    #: The TCP of the heights' and distances' joints and its sensitivity, keyed by the errors.
    _touch_cache: dict[bytes, tuple[FloatArray, Pose, FloatArray | None]] = field(
        default_factory=dict, init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        robot = as_robot(self.robot)
        kind = get_kind(robot.kind)
        name = kind.model_name(self.model)
        bound = as_model(robot, name).with_tool(np.zeros(3))
        object.__setattr__(self, "robot", robot)
        object.__setattr__(self, "model", name)
        object.__setattr__(self, "robot_model", bound)
        if self.use_orientation and not self.predicts_orientation:
            raise PkmcalError(
                f"the {name} model of the {robot.kind} kind does not predict the plate's orientation: "
                "identify it from positions only"
            )
        m = self.measurements
        if self.bed not in BED_MODELS:
            raise PkmcalError(f"bed must be one of {', '.join(BED_MODELS)}, got {self.bed!r}")
        if self.bed == "plane" and m.n_heights == 0:
            raise PkmcalError(
                "a bed plane (bed = plane) needs heights: it is the surface the heights touched"
            )
        if self.frame is not None and m.heights is not None:
            # A distance is the same in every frame: its rows do not depend on the frame parameters.
            raise PkmcalError(
                "heights are measured in the robot's base frame (the surface the TCP touched): they cannot "
                "be used with tracker-frame data (frame = tracker); distances can"
            )
        for what, sigma in (("height", self.sigma_height_mm), ("distance", self.sigma_distance_mm)):
            if sigma is not None and not sigma > 0:
                raise PkmcalError(f"the {what} noise must be > 0 mm, got {sigma}")
        if m.n_observations == 0:
            raise PkmcalError(f"{m.sources}: no poses, heights or distances to identify from")

    @property
    def predicts_orientation(self) -> bool:
        """Whether the model predicts the plate's rotation (the model's ``predicts_orientation``)."""
        return self.robot_model.predicts_orientation

    @property
    def _rotation(self) -> slice | list[int]:
        """The components of the orientation residual the model predicts (its ``rotation_rows``, counted
        from the first rotation row): every component (a slice: no copy) or the listed ones."""
        rows = [r - 3 for r in self.robot_model.rotation_rows]
        return slice(None) if rows == [0, 1, 2] else rows

    @property
    def _n_rotation(self) -> int:
        """How many orientation rows a pose gives (the model's ``rotation_rows``)."""
        return len(self.robot_model.rotation_rows)

    @property
    def _turns(self) -> bool:
        """Whether the model's plate may turn (any rotation row predicted): points then move with it."""
        return self.robot_model.plate_turns

    @property
    def model_layout(self) -> ParameterLayout:
        """The robot's error layout (the model's ``layout``)."""
        return self.robot_model.layout

    @property
    def layout(self) -> ParameterLayout:
        """The robot's errors, then the frame parameters when they are estimated, then the bed plane's."""
        lay = self.model_layout
        names, units = lay.names, lay.units
        if self.estimate_frame:
            names, units = names + FRAME_LAYOUT.names, units + FRAME_LAYOUT.units
        if self.bed == "plane":
            names, units = names + BED_LAYOUT.names, units + BED_LAYOUT.units
        if len(names) == lay.size:
            return lay
        return ParameterLayout(names=names, units=units)

    @property
    def height_sigma(self) -> float:
        """Noise of a height (mm)."""
        return self.sigma_mm if self.sigma_height_mm is None else self.sigma_height_mm

    @property
    def distance_sigma(self) -> float:
        """Noise of a distance (mm)."""
        return self.sigma_mm if self.sigma_distance_mm is None else self.sigma_distance_mm

    # ----------------------------------------------------------------------------------------- points
    def point_rows(self) -> tuple[np.ndarray, FloatArray, FloatArray, tuple[str, ...]]:
        """Measured points: ``(pose index (P,), plate point (P, 3), measured (P, 3), label (P,))``."""
        m, r = self.measurements, self.robot
        if m.has_targets:
            if m.target_pose is None or m.target_position is None:
                raise PkmcalError(f"{m.source}: target measurements without their poses or positions")
            points = np.array([r.target(n) for n in m.target_names]).reshape(-1, 3)
            return m.target_pose, points, m.target_position, m.target_names
        n = m.n_poses
        if n == 0:
            return np.zeros(0, dtype=int), np.zeros((0, 3)), np.zeros((0, 3)), ()
        if m.position is None:
            raise PkmcalError(f"{m.source}: no positions measured")
        return np.arange(n), np.tile(r.tool_vector, (n, 1)), m.position, ("tcp",) * n

    def rows(self) -> tuple[FloatArray, tuple[str, ...], np.ndarray]:
        """Per row: noise sigma (M,), unit (M,), observation index (M,; -1 for prior rows).

        Observations are numbered as :attr:`Measurements.observation_labels`: poses, heights, distances.
        """
        pose, _, _, _ = self.point_rows()
        m = self.measurements
        sig = [np.full(3 * pose.size, self.sigma_mm)]
        units: list[str] = ["mm"] * (3 * pose.size)
        owner = [np.repeat(pose, 3)]
        if self.use_orientation:
            n, k = m.n_poses, self._n_rotation
            sig.append(np.full(k * n, self.sigma_rad))
            units += ["rad"] * (k * n)
            owner.append(np.repeat(np.arange(n), k))
        n_p, n_h, n_d = m.n_poses, m.n_heights, m.n_distances
        sig += [np.full(n_h, self.height_sigma), np.full(n_d, self.distance_sigma)]
        units += [HEIGHT_UNIT] * n_h + [DISTANCE_UNIT] * n_d
        owner.append(np.arange(n_p, n_p + n_h + n_d))
        lay = self.layout
        for j, prior in self.priors.items():
            sig.append(np.array([prior.std]))
            units.append(f"prior:{lay.units[j]}")
            owner.append(np.array([-1]))
        return np.concatenate(sig), tuple(units), np.concatenate(owner)

    def _split(self, theta: ArrayLike) -> tuple[FloatArray, FloatArray]:
        th = self.layout.check_vector(theta, "parameter vector")
        nk = self.model_layout.size
        return th[:nk], (th[nk : nk + 6] if self.estimate_frame else np.zeros(6))

    def _bed(self, theta: ArrayLike) -> FloatArray:
        """The bed plane's ``[bed_z, bed_tilt_x, bed_tilt_y]`` (mm, rad); zeros without a bed model."""
        if self.bed != "plane":
            return np.zeros(3)
        th = self.layout.check_vector(theta, "parameter vector")
        return th[-3:]

    def _transform(self, frame: FloatArray) -> RigidTransform | None:
        return None if self.frame is None else self.frame.perturbed(frame)

    def predicted_points(self, sol: Pose, pose: np.ndarray, points: FloatArray) -> FloatArray:
        """Base-frame positions (P, 3) of plate points ``points`` (P, 3) at the poses ``pose`` of ``sol``."""
        if not self._turns:
            out: FloatArray = sol.tcp[pose] + points
            return out
        return sol.tcp[pose] + np.einsum("pij,pj->pi", sol.R[pose], points)

    def residual(self, theta: ArrayLike) -> FloatArray:
        """Measured minus predicted, stacked: point rows, orientation rows, prior rows; shape (M,)."""
        dk, fr = self._split(theta)
        pose, points, measured, _ = self.point_rows()
        T = self._transform(fr)
        meas_base = measured if T is None else T.apply(measured)
        sol = self.forward(dk)
        parts: list[FloatArray] = [(meas_base - self.predicted_points(sol, pose, points)).ravel()]
        if self.use_orientation:
            parts.append(self._orientation_residual(sol.R, T)[:, self._rotation].ravel())
        th = self.layout.check_vector(theta, "parameter vector")
        if self.measurements.heights is not None or self.measurements.distances is not None:
            tcp, _ = self.touch(dk)
            parts += self._touch_residuals(tcp, self._bed(th))
        parts.append(np.array([self.priors[j].value - th[j] for j in self.priors]))
        return np.concatenate(parts)

    def forward(self, dk: FloatArray) -> Pose:
        """The model's forward solution (tool at the plate origin) at errors ``dk``, reused when repeated."""
        key = np.ascontiguousarray(dk, dtype=float).tobytes()
        sol = self._forward_cache.get(key)
        if sol is None:
            q = self.measurements.q
            if q.shape[0] == 0:
                sol = Pose(tcp=np.zeros((0, 3)), R=np.zeros((0, 3, 3)))
            else:
                sol = self.robot_model.forward_pose(q, dk)
            self._forward_cache.clear()
            self._forward_cache[key] = sol
        return sol

    # ------------------------------------------------------------------------- heights and distances
    def touch_joints(self) -> FloatArray:
        """The joints of the heights, then of the distances' ends ``a``, then ``b``: shape (H + 2 D, n)."""
        m = self.measurements
        parts: list[FloatArray] = [np.zeros((0, m.q.shape[1]))]
        if m.heights is not None:
            parts.append(m.heights.q)
        if m.distances is not None:
            parts += [m.distances.q_a, m.distances.q_b]
        return np.concatenate(parts, axis=0)

    def touch(self, dk: FloatArray, *, sensitivity: bool = False) -> tuple[FloatArray, FloatArray | None]:
        """The TCP (robot file's tool, base frame, mm) at :meth:`touch_joints`, shape (K, 3), and with
        ``sensitivity`` its derivative with respect to the model's errors, shape (K, 3, nk); reused when
        repeated at the same errors.

        The TCP is ``O_p + R t`` (``t`` the tool), its derivative ``dO_p - [R t]x dalpha`` from the model's
        sensitivity (eq. 21) at the forward solution.
        """
        key = np.ascontiguousarray(dk, dtype=float).tobytes()
        hit = self._touch_cache.get(key)
        if hit is not None and (hit[2] is not None or not sensitivity):
            return hit[0], hit[2]
        q = self.touch_joints()
        t = self.robot.tool_vector
        if hit is None:
            sol = self.robot_model.forward_pose(q, dk)
            tcp = self.predicted_points(sol, np.arange(q.shape[0]), np.tile(t, (q.shape[0], 1)))
        else:
            tcp, sol = hit[0], hit[1]
        S: FloatArray | None = None
        if sensitivity:
            S0 = self.robot_model.sensitivity(q, dk, pose=sol)
            if self._turns:
                Rt = np.einsum("pij,j->pi", sol.R, t)
                S = S0[:, :3, :] - skew(Rt) @ S0[:, 3:, :]
            else:
                S = S0[:, :3, :]
        self._touch_cache.clear()
        self._touch_cache[key] = (tcp, sol, S)
        return tcp, S

    def _touch_parts(self, tcp: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The TCP of the heights (H, 3) and of the distances' ends a and b (D, 3 each)."""
        m = self.measurements
        h, d = m.n_heights, m.n_distances
        return tcp[:h], tcp[h : h + d], tcp[h + d : h + 2 * d]

    def _touch_residuals(self, tcp: FloatArray, bed: FloatArray) -> list[FloatArray]:
        """Height rows (H,) and distance rows (D,): measured minus predicted (module notes)."""
        m = self.measurements
        ph, pa, pb = self._touch_parts(tcp)
        out: list[FloatArray] = []
        if m.heights is not None:
            out.append(m.heights.z - self.predicted_heights(ph, bed))
        if m.distances is not None:
            out.append(m.distances.distance - np.linalg.norm(pa - pb, axis=1))
        return out

    @staticmethod
    def predicted_heights(tcp: FloatArray, bed: FloatArray) -> FloatArray:
        """What a height row predicts for the file's ``z`` at the TCP ``tcp`` (H, 3) and bed plane ``bed``
        ``[bed_z, bed_tilt_x, bed_tilt_y]`` (mm, rad): ``z_tcp - bed_z - tan(tilt_x) y + tan(tilt_y) x``."""
        out: FloatArray = tcp[:, 2] - bed[0] - np.tan(bed[1]) * tcp[:, 1] + np.tan(bed[2]) * tcp[:, 0]
        return out

    def _touch_jacobian(self, dk: FloatArray, bed: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Derivatives of the predicted heights and distances: w.r.t. the model's errors ((H + D), nk)
        and the bed plane ((H + D), 3)."""
        m = self.measurements
        tcp, S = self.touch(dk, sensitivity=True)
        assert S is not None  # asked for
        h, d = m.n_heights, m.n_distances
        ph, pa, pb = self._touch_parts(tcp)
        Sh, Sa, Sb = S[:h], S[h : h + d], S[h + d : h + 2 * d]
        tx, ty = np.tan(bed[1]), np.tan(bed[2])
        Jh = Sh[:, 2, :] - tx * Sh[:, 1, :] + ty * Sh[:, 0, :]
        Bh = np.stack([-np.ones(h), -ph[:, 1] * (1.0 + tx**2), ph[:, 0] * (1.0 + ty**2)], axis=1).reshape(
            h, 3
        )
        diff = pa - pb
        u = diff / np.linalg.norm(diff, axis=1)[:, None]
        Jd = np.einsum("pi,pij->pj", u, Sa - Sb).reshape(d, S.shape[2])
        return np.concatenate([Jh, Jd]), np.concatenate([Bh, np.zeros((d, 3))])

    def _orientation_residual(self, R_pred: FloatArray, T: RigidTransform | None) -> FloatArray:
        Rm = self._measured_rotation(slice(None), T)
        return rotation_vector(Rm @ np.swapaxes(R_pred, -1, -2))

    def _measured_rotation(self, poses: slice, T: RigidTransform | None) -> FloatArray:
        """Measured plate rotations of ``poses`` in the base frame, shape (K, 3, 3)."""
        rv = self.measurements.rotvec
        if rv is None:
            raise PkmcalError(f"{self.measurements.source}: orientation asked for but not measured")
        Rm = rotation_matrix(rv[poses])
        if T is not None:
            Rm = T.R @ Rm
        return Rm

    def jacobian(self, theta: ArrayLike) -> FloatArray:
        """Derivative of the predicted side with respect to ``theta``, shape (M, n).

        Built into one (M, n) array by blocks of :data:`CHUNK_POSES` poses, so that the intermediate
        per-pose sensitivities (6 x n per pose) never exist for all poses at once: the memory is the
        result (8 M n bytes) plus a block.
        """
        dk, fr = self._split(theta)
        pose, points, measured, _ = self.point_rows()
        q = self.measurements.q
        nk = self.model_layout.size
        n = self.layout.size
        n_poses, n_pts = q.shape[0], pose.size
        n_or = self._n_rotation * n_poses if self.use_orientation else 0
        m = self.measurements
        n_touch = m.n_heights + m.n_distances
        out = np.zeros((3 * n_pts + n_or + n_touch + len(self.priors), n))
        pts = out[: 3 * n_pts].reshape(n_pts, 3, n)
        k_or = max(self._n_rotation, 1)
        ori = out[3 * n_pts : 3 * n_pts + n_or].reshape(n_or // k_or, k_or, n)
        T = self._transform(fr)
        r_or = np.empty((n_poses, 3)) if n_or else None
        sequential = bool(np.all(pose == np.arange(n_pts))) if n_pts == n_poses else False
        sol = self.forward(dk)
        for a in range(0, n_poses, CHUNK_POSES):
            b = min(n_poses, a + CHUNK_POSES)
            block = sol if (a, b) == (0, n_poses) else _pose_block(sol, a, b, n_poses)
            try:
                self._jacobian_block(dk, block, q, a, b, pose, points, T, pts, ori, r_or, sequential)
            except PkmcalError:
                # Name the pose among all of them, not within the block.
                self.robot_model.sensitivity(q, dk, pose=sol)
                raise
        if self.estimate_frame:
            out[: 3 * n_pts + n_or, nk : nk + 6] = self._frame_jacobian(fr, measured, n_poses, r_or)
        if n_touch:
            Jk, Jb = self._touch_jacobian(dk, self._bed(theta))
            rows = slice(3 * n_pts + n_or, 3 * n_pts + n_or + n_touch)
            out[rows, :nk] = Jk
            if self.bed == "plane":
                out[rows, -3:] = Jb
        for row, j in enumerate(self.priors):
            out[3 * n_pts + n_or + n_touch + row, j] = 1.0
        return out

    def _jacobian_block(
        self,
        dk: FloatArray,
        sol: Pose,
        q: FloatArray,
        a: int,
        b: int,
        pose: np.ndarray,
        points: FloatArray,
        T: RigidTransform | None,
        pts: FloatArray,
        ori: FloatArray,
        r_or: FloatArray | None,
        sequential: bool,
    ) -> None:
        """Fill the point rows (``pts``, (P, 3, n)), orientation rows (``ori``, (N, k, n): the model's
        :attr:`_rotation` rows) and orientation residuals (``r_or``, (N, 3)) of poses ``a:b``; ``sol`` is the
        forward solution of those poses."""
        nk = self.model_layout.size
        if sequential:
            mine: np.ndarray | slice = slice(a, b)
            local: np.ndarray | slice = slice(None)
        else:
            mine = np.nonzero((pose >= a) & (pose < b))[0]
            local = pose[mine] - a
        S0 = self.robot_model.sensitivity(q[a:b], dk, pose=sol)  # (B, 6, nk), eq. (21)
        if self._turns:
            # A plate point p moves with the plate: d(O_p + R p) = dO_p - [R p]x dalpha.
            Rt = np.einsum("pij,pj->pi", sol.R[local], points[mine])
            pts[mine, :, :nk] = S0[local, :3, :] - skew(Rt) @ S0[local, 3:, :]
        else:
            pts[mine, :, :nk] = S0[local, :3, :]
        if r_or is not None:
            # r = rotvec(R_meas R^T) and R -> Rot(da) R: dr = -J_r(r)^-1 da, J_r(r) = J_l(r)^T.
            Rm = self._measured_rotation(slice(a, b), T)
            r = rotation_vector(Rm @ np.swapaxes(sol.R, -1, -2))
            r_or[a:b] = r
            Jr_inv = np.swapaxes(np.linalg.inv(left_jacobian(r)), -1, -2)
            ori[a:b, :, :nk] = (Jr_inv @ S0[:, 3:, :])[:, self._rotation, :]

    def _frame_jacobian(
        self, fr: FloatArray, measured: FloatArray, n_poses: int, r_or: FloatArray | None
    ) -> FloatArray:
        """Minus the derivative of the measured side (transformed to the base) w.r.t. the frame."""
        if self.frame is None:
            raise PkmcalError("the frame parameters need an initial base-from-tracker transform")
        T = self.frame.perturbed(fr)
        Jl = left_jacobian(fr[:3])
        v = measured @ T.R.T  # R p, (P, 3)
        d_rot = -skew(v) @ Jl  # d(R p)/dw, (P, 3, 3)
        d_pos = np.concatenate([d_rot, np.broadcast_to(np.eye(3), d_rot.shape)], axis=-1)  # (P, 3, 6)
        rows = [-d_pos.reshape(-1, 6)]
        if r_or is not None:
            # r = rotvec(Rot(w) R0 R_meas R^T): dr = J_l(r)^-1 J_l(w) dw.
            d_w = np.linalg.inv(left_jacobian(r_or)) @ Jl
            d_or = np.concatenate([d_w, np.zeros((n_poses, 3, 3))], axis=-1)[:, self._rotation, :]
            rows.append(-d_or.reshape(-1, 6))
        return np.concatenate(rows, axis=0)


#: The former name, kept for old callers.
DeltaProblem = Problem


def _pose_block(sol: Pose, a: int, b: int, n: int) -> Pose:
    """Poses ``a:b`` of ``sol`` (``n`` poses), its ``extra`` sliced where it holds per-pose arrays.

    ``extra`` is the kind's own record (:class:`~pkmcal.robots.base.Pose`); a dataclass whose array
    fields have ``n`` rows (the rotary Delta's ``DeltaPose``), or one such array, is sliced the same way;
    anything else is dropped and the kind solves the block again.
    """
    return Pose(tcp=sol.tcp[a:b], R=sol.R[a:b], extra=_slice_extra(sol.extra, a, b, n))


def _slice_extra(extra: Any, a: int, b: int, n: int) -> Any:
    def rows(v: Any) -> bool:
        return isinstance(v, np.ndarray) and v.ndim >= 1 and v.shape[0] == n

    if extra is None:
        return None
    if rows(extra):
        return extra[a:b]
    if dataclasses.is_dataclass(extra) and not isinstance(extra, type):
        values = {f.name: getattr(extra, f.name) for f in dataclasses.fields(extra) if f.init}
        if any(rows(v) for v in values.values()):
            return dataclasses.replace(extra, **{k: v[a:b] for k, v in values.items() if rows(v)})
    return None
