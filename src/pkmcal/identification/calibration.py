"""Calibration of the rotary Delta: simulation, identification (complete or classical), compensation.

Pure computation (no files): :mod:`pkmcal.cli` reads and writes. A :class:`Calibration` is what
``pkmcal identify`` writes and ``pkmcal compensate`` reads; identification itself is in
:mod:`pkmcal.identification.workflow`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from pkmcal.errors import PkmcalError
from pkmcal.identification.linear import LinearIdentification
from pkmcal.io.measurements import Measurements
from pkmcal.params import FloatArray, ParameterLayout, as_points
from pkmcal.robots.rotary_delta import classical as delta_simplified
from pkmcal.robots.rotary_delta import complete as delta
from pkmcal.robots.rotary_delta import fast as delta_fast
from pkmcal.robots.rotary_delta.classical import CLASSICAL_LAYOUT, DeltaGeometry
from pkmcal.robots.rotary_delta.workspace import WORKSPACE_BLOCK
from pkmcal.robots.rotary_delta.workspace import WORKSPACE_Q_DEG as WORKSPACE_Q_DEG
from pkmcal.robots.rotary_delta.workspace import workspace_joints as workspace_joints
from pkmcal.rotations import rotation_matrix, rotation_vector

Model = Literal["complete", "simplified"]
MODELS: tuple[Model, ...] = ("complete", "simplified")

#: Default measurement noise assumed by identification when none is given.
DEFAULT_SIGMA_MM = 0.01
DEFAULT_SIGMA_DEG = 0.002


#: The fields of the nominal geometry a calibration belongs to (the tool may change).
ROBOT_FIELDS = ("base_radius", "arm_length", "rod_length", "platform_radius", "rod_spacing")

Method = Literal["first-order", "nonlinear"]
METHODS: tuple[Method, ...] = ("first-order", "nonlinear")
CompensationMethod = Literal["approx", "exact"]
COMPENSATION_METHODS: tuple[CompensationMethod, ...] = ("approx", "exact")


def layout_of(model: Model) -> ParameterLayout:
    """Parameter layout of ``model``: the 51 complete errors or the 33 classical ones."""
    if model == "complete":
        return delta.COMPLETE_LAYOUT
    if model == "simplified":
        return CLASSICAL_LAYOUT
    raise PkmcalError(f"model must be one of {', '.join(MODELS)}, got {model!r}")


def random_errors(
    layout: ParameterLayout, sigma_mm: float, sigma_deg: float, rng: np.random.Generator
) -> FloatArray:
    """Gaussian errors: ``sigma_mm`` for lengths, ``sigma_deg`` (degrees) for angles; shape (n,) (mm, rad)."""
    if sigma_mm < 0 or sigma_deg < 0:
        raise PkmcalError(f"error sizes must be >= 0, got {sigma_mm} mm and {sigma_deg} deg")
    scale = np.where(np.array(layout.units) == "rad", np.radians(sigma_deg), sigma_mm)
    return rng.standard_normal(layout.size) * scale


def simulate_measurements(
    geometry: DeltaGeometry,
    dk: ArrayLike,
    q: FloatArray,
    noise_mm: float,
    noise_deg: float,
    rng: np.random.Generator,
    *,
    position_only: bool = False,
    targets: tuple[str, ...] | None = None,
    tracker_from_base: tuple[FloatArray, FloatArray] | None = None,
    progress: Callable[[float], None] | None = None,
) -> Measurements:
    """Measurements of the real robot ``geometry + dk`` (complete model) at joints ``q``, with noise.

    Position noise is isotropic Gaussian (``noise_mm`` per axis); the orientation noise is a Gaussian
    rotation vector (``noise_deg`` per axis) applied on the left of the true plate rotation.

    Parameters
    ----------
    targets : tuple of str, optional
        Measure these plate targets of ``geometry`` (one row per pose and target) instead of the TCP and
        the orientation.
    tracker_from_base : (R, t), optional
        Express the measurements in a tracker frame: ``p_tracker = R p_base + t``, orientations
        ``R R_plate``.
    progress : callable, optional
        Called with the fraction of the poses solved so far, in [0, 1] (the forward model is solved by
        blocks of :data:`WORKSPACE_BLOCK` poses).
    """
    if noise_mm < 0 or noise_deg < 0:
        raise PkmcalError(f"noise must be >= 0, got {noise_mm} mm and {noise_deg} deg")
    Rt, tt = (np.eye(3), np.zeros(3)) if tracker_from_base is None else tracker_from_base
    n = q.shape[0]
    if targets is not None:
        g0 = replace(geometry, tcp=(0.0, 0.0, 0.0))
        tcp, R = _forward_blocks(q, g0, dk, progress)
        tools = np.array([geometry.target(t) for t in targets])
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
    tcp, R = _forward_blocks(q, geometry, dk, progress)
    pos = tcp @ Rt.T + tt + rng.standard_normal(tcp.shape) * noise_mm
    rot = None
    if not position_only:
        noise = rotation_matrix(rng.standard_normal(tcp.shape) * np.radians(noise_deg))
        rot = rotation_vector(noise @ Rt @ R)
    return Measurements(q=q.copy(), position=pos, rotvec=rot, source="simulation")


def _forward_blocks(
    q: FloatArray, geometry: DeltaGeometry, dk: ArrayLike, progress: Callable[[float], None] | None
) -> tuple[FloatArray, FloatArray]:
    """TCP positions (N, 3) and plate rotations (N, 3, 3) of the complete model, by blocks of poses.

    Each pose's Newton iterations are its own, so the blocks give the same numbers as one batch.
    """
    n = q.shape[0]
    if n == 0:
        sol = delta.forward_complete(q, geometry, dk)
        return sol.tcp, sol.R
    tcp = np.empty((n, 3))
    R = np.empty((n, 3, 3))
    for a in range(0, n, WORKSPACE_BLOCK):
        b = min(n, a + WORKSPACE_BLOCK)
        try:
            sol = delta.forward_complete(q[a:b], geometry, dk)
        except PkmcalError:
            delta.forward_complete(q, geometry, dk)  # names the pose among all of them
            raise
        tcp[a:b], R[a:b] = sol.tcp, sol.R
        if progress is not None:
            progress(b / n)
    return tcp, R


@dataclass(frozen=True)
class Calibration:
    """An identified robot: what ``identify`` writes and ``compensate`` uses.

    Attributes
    ----------
    model : {"complete", "simplified"}
        Complete 51-error model or classical 33-error virtual-rod model.
    geometry : DeltaGeometry
        Nominal geometry (and tool) the errors refer to.
    dk : ndarray, shape (n,)
        Identified errors in the layout of ``model`` (mm, rad): base values in place, zero elsewhere.
    identification : LinearIdentification or None
        The full result (``None`` for a calibration read back from a file).
    info : dict
        JSON-ready description (see :meth:`to_dict`).
    """

    model: Model
    geometry: DeltaGeometry
    dk: FloatArray
    identification: LinearIdentification | None = field(default=None, repr=False)
    info: dict[str, Any] = field(default_factory=dict, repr=False)

    @property
    def layout(self) -> ParameterLayout:
        """Layout of ``dk``."""
        return layout_of(self.model)

    def check_robot(self, geometry: DeltaGeometry) -> None:
        """Raise unless ``geometry`` is the robot of this calibration (any tool), naming what differs."""
        differ = [
            f"{name} {getattr(self.geometry, name):g} mm in the calibration, {getattr(geometry, name):g} mm "
            "in the robot file"
            for name in ROBOT_FIELDS
            if getattr(geometry, name) != getattr(self.geometry, name)
        ]
        if differ:
            raise PkmcalError(
                "the robot's nominal geometry differs from the one the calibration was identified for: "
                f"{'; '.join(differ)}; only the tool (tcp) may change"
            )

    def check_frame(self) -> None:
        """Raise unless this calibration's base frame is the robot's (see ``accept_frame_shift``)."""
        fe = self.info.get("frame_estimate") or {}
        # Files written before "base_frame_determined" existed: a joint estimate is never determined.
        if fe.get("base_frame_determined", fe.get("source") != "joint") is False:
            raise PkmcalError(
                "this calibration cannot compensate targets given in the base frame: "
                f"{fe.get('base_frame_reason') or 'its base frame was estimated with the geometry'}. "
                "Identify again with a registration (--registration), or accept the shift "
                "(--accept-frame-shift) if the targets do not depend on where the base frame is"
            )

    def compensate(
        self,
        targets: ArrayLike,
        geometry: DeltaGeometry | None = None,
        *,
        method: CompensationMethod = "exact",
        accept_frame_shift: bool = False,
    ) -> FloatArray:
        """Corrected joints for TCP targets.

        Parameters
        ----------
        targets : array_like, shape (N, 3)
            TCP targets (mm), base frame, for the tool of ``geometry``.
        geometry : DeltaGeometry, optional
            The robot as it is now: same nominal geometry as at identification, any tool. A tool change
            needs no new calibration. Defaults to the geometry at identification.
        method : {"exact", "approx"}
            Complete model only. ``"exact"`` (default): Newton on the complete equations of the identified
            robot, from the approximation. ``"approx"``: the paper's approximated ``IPR_C`` (eqs. 29-33).
            The classical model is compensated by its own closed-form ``IPR_S``, which is exact for it.
        accept_frame_shift : bool
            Compensate even when the calibration's base frame is not the robot's (tracker frame
            estimated without a registration: see :meth:`check_frame`).

        Returns
        -------
        q : ndarray, shape (N, 3)
            Joint values (rad).

        Raises
        ------
        PkmcalError
            Another robot, a base frame not determined (unless accepted), a target out of reach, above
            the base, at a singular pose, or needing joints outside the robot's joint limits.
        """
        if method not in COMPENSATION_METHODS:
            raise PkmcalError(f"method must be one of {', '.join(COMPENSATION_METHODS)}, got {method!r}")
        g = self.geometry if geometry is None else geometry
        self.check_robot(g)
        if not accept_frame_shift:
            self.check_frame()
        x = np.asarray(targets, dtype=float)
        if x.ndim != 2 or x.shape[1] != 3:
            raise PkmcalError(f"targets must have shape (N, 3), got {x.shape}")
        if self.model == "complete":
            # The Delta-specific fast path (closed form / compiled); the generic
            # pkmcal.compensation functions are its reference in the tests.
            if method == "approx":
                return delta_fast.compensate_approximate(x, g, self.dk)
            return delta_fast.compensate_exact(x, g, self.dk)
        x = as_points(x, "TCP targets")
        delta_fast.check_targets(x, g, "compensation")
        q = delta_simplified.inverse_simplified(x, g, self.dk)
        delta_fast.check_joint_limits(q, x, g, "compensation")
        return q


#: Largest error value (mm or deg) a calibration file may hold: beyond it the file is damaged, not a robot.
MAX_CALIBRATION_VALUE = 1e6


def calibration_from_dict(data: dict[str, Any], source: str = "calibration") -> Calibration:
    """Read back a calibration file written by ``pkmcal identify``
    (``pkmcal.identification.workflow.identify``)."""
    from pkmcal.io.robot_file import robot_from_dict

    try:
        model = data["model"]
        robot_table = data["robot"]
        plist = data["parameters"]
    except KeyError as exc:
        raise PkmcalError(
            f"{source}: missing key {exc.args[0]!r} (is this a pkmcal calibration file?)"
        ) from None
    if not isinstance(model, str) or model not in MODELS:
        raise PkmcalError(f"{source}: model must be one of {', '.join(MODELS)}, got {model!r}")
    layout = layout_of(model)
    robot = robot_from_dict(robot_table, source=f"{source} (robot)")
    if not isinstance(plist, list):
        raise PkmcalError(f"{source}: 'parameters' must be a list")
    values: dict[str, float] = {}
    for k, p in enumerate(plist):
        try:
            name, value, unit = p["name"], p["value"], p["unit"]
        except (KeyError, TypeError):
            raise PkmcalError(f"{source}: parameters[{k}] needs name, value and unit") from None
        if not isinstance(name, str) or name not in layout.names:
            raise PkmcalError(
                f"{source}: parameters[{k}] has name {name!r}, which is not a parameter of the {model} model"
            )
        if name in values:
            raise PkmcalError(f"{source}: parameter {name!r} is given twice (parameters[{k}])")
        if isinstance(value, bool) or not isinstance(value, int | float) or not np.isfinite(value):
            raise PkmcalError(f"{source}: parameter {name!r} has value {value!r}, expected a finite number")
        i = layout.index(name)
        if unit != layout.display_units[i]:
            raise PkmcalError(
                f"{source}: parameter {name!r} has unit {unit!r}, expected {layout.display_units[i]!r}"
            )
        if abs(value) > MAX_CALIBRATION_VALUE:
            raise PkmcalError(
                f"{source}: parameter {name!r} = {value!r} {unit} is not a plausible error "
                f"(at most {MAX_CALIBRATION_VALUE:g} {unit} in size)"
            )
        values[name] = float(value)
    missing = [n for n in layout.names if n not in values]
    if missing:
        raise PkmcalError(f"{source}: parameters missing: {', '.join(missing)}")
    dk = layout.from_display(np.array([values[n] for n in layout.names]))
    return Calibration(model=model, geometry=robot, dk=dk, identification=None, info=data)
