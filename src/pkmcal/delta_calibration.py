"""Calibration of the rotary Delta: simulation, identification (complete or classical), compensation.

Pure computation (no files): :mod:`pkmcal.cli` reads and writes. A :class:`Calibration` is what
``pkmcal identify`` writes and ``pkmcal compensate`` reads; identification itself is in
:mod:`pkmcal.delta_identify`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from pkmcal import delta, delta_fast, delta_simplified
from pkmcal.delta_simplified import CLASSICAL_LAYOUT, DeltaGeometry
from pkmcal.errors import PkmcalError
from pkmcal.identification import LinearIdentification
from pkmcal.measurements import Measurements
from pkmcal.params import FloatArray, ParameterLayout
from pkmcal.rotations import rotation_matrix, rotation_vector

Model = Literal["complete", "simplified"]
MODELS: tuple[Model, ...] = ("complete", "simplified")

#: Joint range sampled for poses spread over the workspace (deg).
WORKSPACE_Q_DEG = (-45.0, 30.0)
#: Poses whose simplified Jacobian is worse conditioned than this are not used.
WORKSPACE_COND_MAX = 10.0

#: Default measurement noise assumed by identification when none is given.
DEFAULT_SIGMA_MM = 0.01
DEFAULT_SIGMA_DEG = 0.002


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


def workspace_joints(geometry: DeltaGeometry, n: int, rng: np.random.Generator) -> FloatArray:
    """``n`` joint configurations spread over the workspace, shape (n, 3) (rad).

    Joints are drawn uniformly in :data:`WORKSPACE_Q_DEG` for each arm; configurations where the simplified
    model has no solution or its Jacobian has a condition number above :data:`WORKSPACE_COND_MAX` (near a
    singularity) are drawn again.
    """
    if n < 1:
        raise PkmcalError(f"number of poses must be >= 1, got {n}")
    lo, hi = np.radians(WORKSPACE_Q_DEG)
    out = np.empty((0, 3))
    for _ in range(100):
        q = rng.uniform(lo, hi, size=(2 * (n - out.shape[0]) + 8, 3))
        ok = np.ones(q.shape[0], dtype=bool)
        for k in range(q.shape[0]):
            try:
                J = delta_simplified.jacobian_simplified(q[k : k + 1], geometry)
                ok[k] = np.linalg.cond(J[0]) < WORKSPACE_COND_MAX
            except PkmcalError:
                ok[k] = False
        out = np.concatenate([out, q[ok]])[:n]
        if out.shape[0] == n:
            return out
    raise PkmcalError(
        f"could not find {n} well-conditioned poses in q = {WORKSPACE_Q_DEG} deg for this geometry"
    )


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
    """
    if noise_mm < 0 or noise_deg < 0:
        raise PkmcalError(f"noise must be >= 0, got {noise_mm} mm and {noise_deg} deg")
    Rt, tt = (np.eye(3), np.zeros(3)) if tracker_from_base is None else tracker_from_base
    n = q.shape[0]
    if targets is not None:
        g0 = replace(geometry, tcp=(0.0, 0.0, 0.0))
        pose = delta.forward_complete(q, g0, dk)
        tools = np.array([geometry.target(t) for t in targets])
        pts = pose.tcp[:, None, :] + np.einsum("nij,tj->nti", pose.R, tools)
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
    sol = delta.forward_complete(q, geometry, dk)
    pos = sol.tcp @ Rt.T + tt + rng.standard_normal(sol.tcp.shape) * noise_mm
    rot = None
    if not position_only:
        noise = rotation_matrix(rng.standard_normal(sol.tcp.shape) * np.radians(noise_deg))
        rot = rotation_vector(noise @ Rt @ sol.R)
    return Measurements(q=q.copy(), position=pos, rotvec=rot, source="simulation")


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
        """Raise unless ``geometry`` is the robot of this calibration (any tool)."""
        a, b = geometry, self.geometry
        same = (a.base_radius, a.arm_length, a.rod_length, a.platform_radius, a.rod_spacing) == (
            b.base_radius,
            b.arm_length,
            b.rod_length,
            b.platform_radius,
            b.rod_spacing,
        )
        if not same:
            raise PkmcalError(
                "the robot's nominal geometry differs from the one the calibration was identified for "
                f"(calibration: {self.geometry}, robot: {geometry}); only the tool (tcp) may change"
            )

    def compensate(
        self,
        targets: ArrayLike,
        geometry: DeltaGeometry | None = None,
        *,
        method: CompensationMethod = "exact",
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

        Returns
        -------
        q : ndarray, shape (N, 3)
            Joint values (rad).
        """
        if method not in COMPENSATION_METHODS:
            raise PkmcalError(f"method must be one of {', '.join(COMPENSATION_METHODS)}, got {method!r}")
        g = self.geometry if geometry is None else geometry
        self.check_robot(g)
        x = np.asarray(targets, dtype=float)
        if x.ndim != 2 or x.shape[1] != 3:
            raise PkmcalError(f"targets must have shape (N, 3), got {x.shape}")
        if self.model == "complete":
            # The Delta-specific fast path (closed form / compiled); the generic
            # pkmcal.compensation functions are its reference in the tests.
            if method == "approx":
                return delta_fast.compensate_approximate(x, g, self.dk)
            return delta_fast.compensate_exact(x, g, self.dk)
        return delta_simplified.inverse_simplified(x, g, self.dk)


def calibration_from_dict(data: dict[str, Any], source: str = "calibration") -> Calibration:
    """Read back a calibration file written by ``pkmcal identify`` (``pkmcal.delta_identify.identify``)."""
    from pkmcal.robotfile import robot_from_dict

    try:
        model = data["model"]
        layout = layout_of(model)
        robot = robot_from_dict(data["robot"], source=f"{source} (robot)")
        plist = data["parameters"]
    except KeyError as exc:
        raise PkmcalError(
            f"{source}: missing key {exc.args[0]!r} (is this a pkmcal calibration file?)"
        ) from None
    if not isinstance(plist, list):
        raise PkmcalError(f"{source}: 'parameters' must be a list")
    values = {}
    for k, p in enumerate(plist):
        try:
            name, value, unit = p["name"], p["value"], p["unit"]
        except (KeyError, TypeError):
            raise PkmcalError(f"{source}: parameters[{k}] needs name, value and unit") from None
        if not isinstance(value, int | float) or not np.isfinite(value):
            raise PkmcalError(f"{source}: parameter {name!r} has value {value!r}, expected a finite number")
        i = layout.index(name)
        if unit != layout.display_units[i]:
            raise PkmcalError(
                f"{source}: parameter {name!r} has unit {unit!r}, expected {layout.display_units[i]!r}"
            )
        values[name] = float(value)
    missing = [n for n in layout.names if n not in values]
    if missing:
        raise PkmcalError(f"{source}: parameters missing: {', '.join(missing)}")
    dk = layout.from_display(np.array([values[n] for n in layout.names]))
    return Calibration(model=model, geometry=robot, dk=dk, identification=None, info=data)
