"""Calibration of the rotary Delta: simulation, identification (complete or classical), compensation.

Pure computation (no files): :mod:`pkmcal.cli` reads and writes. A :class:`Calibration` is what
``pkmcal identify`` writes and ``pkmcal compensate`` reads.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from pkmcal import delta, delta_simplified
from pkmcal.compensation import compensate_approximate, compensate_exact
from pkmcal.delta_simplified import CLASSICAL_LAYOUT, DeltaGeometry
from pkmcal.errors import PkmcalError
from pkmcal.identification import LinearIdentification, global_sensitivity, identify_linear
from pkmcal.measurements import Measurements
from pkmcal.nonlinear import NonlinearIdentification, identify_nonlinear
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
) -> Measurements:
    """Measurements of the real robot ``geometry + dk`` (complete model) at joints ``q``, with noise.

    Position noise is isotropic Gaussian (``noise_mm`` per axis); the orientation noise is a Gaussian
    rotation vector (``noise_deg`` per axis) applied on the left of the true plate rotation.
    """
    if noise_mm < 0 or noise_deg < 0:
        raise PkmcalError(f"noise must be >= 0, got {noise_mm} mm and {noise_deg} deg")
    pose = delta.forward_complete(q, geometry, dk)
    pos = pose.tcp + rng.standard_normal(pose.tcp.shape) * noise_mm
    rot = None
    if not position_only:
        noise = rotation_matrix(rng.standard_normal(pose.tcp.shape) * np.radians(noise_deg))
        rot = rotation_vector(noise @ pose.R)
    return Measurements(q=q.copy(), position=pos, rotvec=rot, source="simulation")


def pose_deviation(geometry: DeltaGeometry, m: Measurements) -> FloatArray:
    """Measured minus nominal pose, ``dX`` of eq. (23), shape (N, 6) or (N, 3) for position-only data.

    The orientation part is the rotation vector of ``R_measured R_nominal^T`` (base frame), which is the
    left perturbation the sensitivity matrix predicts.
    """
    nominal = delta.forward_complete(m.q, geometry)
    dpos = m.position - nominal.tcp
    if m.rotvec is None:
        return dpos
    drot = rotation_vector(rotation_matrix(m.rotvec) @ np.swapaxes(nominal.R, -1, -2))
    return np.concatenate([dpos, drot], axis=-1)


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
        if replace(geometry, tcp=(0.0, 0.0, 0.0)) != replace(self.geometry, tcp=(0.0, 0.0, 0.0)):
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
            if method == "approx":
                return compensate_approximate(delta.DeltaModel(g), x, self.dk)
            return compensate_exact(delta.DeltaModel(g), x, self.dk)
        return delta_simplified.inverse_simplified(x, g, self.dk)


Method = Literal["first-order", "nonlinear"]
METHODS: tuple[Method, ...] = ("first-order", "nonlinear")
CompensationMethod = Literal["approx", "exact"]
COMPENSATION_METHODS: tuple[CompensationMethod, ...] = ("approx", "exact")


def identify(
    geometry: DeltaGeometry,
    measurements: Measurements,
    *,
    model: Model = "complete",
    method: Method = "nonlinear",
    sigma_mm: float = DEFAULT_SIGMA_MM,
    sigma_deg: float = DEFAULT_SIGMA_DEG,
) -> Calibration:
    """Identify the errors of a Delta from measurements.

    Parameters
    ----------
    geometry : DeltaGeometry
        Nominal geometry, with the tool that was measured.
    measurements : Measurements
        Joints and measured TCP positions, with plate orientations or without (position-only).
    model : {"complete", "simplified"}
        ``"complete"``: the 51 errors of eq. (20) with the sensitivity (21), full pose or position rows.
        ``"simplified"``: the classical 33-error virtual-rod model, from positions only.
    method : {"nonlinear", "first-order"}
        ``"first-order"``: the paper's one linear least-squares step at the nominal geometry (eq. 26).
        ``"nonlinear"`` (default): that step, then the exact model fitted by iterated least squares
        (:func:`pkmcal.nonlinear.identify_nonlinear`).
    sigma_mm, sigma_deg : float
        Measurement noise (standard deviations) used as weights and for the standard deviations.

    Returns
    -------
    Calibration
    """
    layout = layout_of(model)
    if method not in METHODS:
        raise PkmcalError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    if sigma_mm <= 0 or sigma_deg <= 0:
        raise PkmcalError(f"sigma must be > 0, got {sigma_mm} mm and {sigma_deg} deg")
    m = measurements
    dX = pose_deviation(geometry, m)
    use_orientation = model == "complete" and not m.position_only
    rows = (0, 1, 2, 3, 4, 5) if use_orientation else (0, 1, 2)
    units = tuple(delta.POSE_UNITS[r] for r in rows)
    sig = np.tile([sigma_mm if u == "mm" else np.radians(sigma_deg) for u in units], m.n_poses)
    row_units = units * m.n_poses

    def jacobian(dk: FloatArray | None) -> FloatArray:
        if model == "complete":
            return global_sensitivity(delta.sensitivity_complete(m.q, geometry, dk), rows)
        return global_sensitivity(delta_simplified.sensitivity_classical(m.q, geometry, dk))

    res: LinearIdentification
    try:
        linear = identify_linear(jacobian(None), dX[:, list(rows)].ravel(), layout, sig, row_units)
        res = linear
        if method == "nonlinear":
            res = identify_nonlinear(
                lambda dk: _residual(geometry, m, model, rows, dk),
                jacobian,
                layout,
                sig,
                row_units,
                linear.full_vector(),
            )
    except PkmcalError as exc:
        raise PkmcalError(f"{m.source}: {exc}") from exc
    info = calibration_info(linear, res, model, geometry, m, sigma_mm, sigma_deg)
    return Calibration(model=model, geometry=geometry, dk=res.full_vector(), identification=res, info=info)


def _residual(
    geometry: DeltaGeometry, m: Measurements, model: Model, rows: tuple[int, ...], dk: FloatArray
) -> FloatArray:
    """Measured minus predicted pose of the exact model with errors ``dk``, stacked like ``S_G``.

    The orientation part is the rotation vector of ``R_measured R(dk)^T``; its derivative is the
    negative orientation rows of ``S_C`` up to the left Jacobian of that (small) residual rotation.
    """
    if model == "simplified":
        return (m.position - delta_simplified.forward_simplified(m.q, geometry, dk)).ravel()
    pose = delta.forward_complete(m.q, geometry, dk)
    parts: list[FloatArray] = [m.position - pose.tcp]
    if len(rows) == 6 and m.rotvec is not None:
        parts.append(rotation_vector(rotation_matrix(m.rotvec) @ np.swapaxes(pose.R, -1, -2)))
    return np.concatenate(parts, axis=-1).ravel()


def _residual_block(stats_rms: dict[str, float], stats_max: dict[str, float]) -> dict[str, float]:
    out = {"position_rms_mm": stats_rms["mm"], "position_max_mm": stats_max["mm"]}
    if "rad" in stats_rms:
        out["orientation_rms_deg"] = float(np.degrees(stats_rms["rad"]))
        out["orientation_max_deg"] = float(np.degrees(stats_max["rad"]))
    return out


def calibration_info(
    linear: LinearIdentification,
    res: LinearIdentification,
    model: Model,
    geometry: DeltaGeometry,
    m: Measurements,
    sigma_mm: float,
    sigma_deg: float,
) -> dict[str, Any]:
    """The JSON description of an identification (the calibration file, see ``docs/formats.md``).

    Parameters
    ----------
    linear : LinearIdentification
        The first-order identification: its rank, base and combinations describe what the data identify.
    res : LinearIdentification
        The final result (``linear`` itself, or a :class:`NonlinearIdentification` started from it): its
        values, standard deviations and residuals are written.
    """
    from pkmcal.robotfile import robot_to_dict

    iden = linear.identifiability
    lay = res.layout
    scale = lay.display_scale()
    absorbed_into: dict[str, list[str]] = {n: list(c) for n, c in iden.absorbed.items()}
    estimated = res.identifiability.base
    params = []
    full = res.full_vector()
    for i, name in enumerate(lay.names):
        s = res.std(name)
        in_base = i in iden.base
        params.append(
            {
                "name": name,
                # Outside the estimated set: 0 after a first-order fit (absorbed), the held first-order
                # value after a nonlinear one. Either way the value compensation must use.
                "value": float(full[i] * scale[i]),
                "std": None if s is None else float(s * scale[i]),
                "unit": lay.display_units[i],
                "identifiable": in_base,
                "estimated": i in estimated,
                **({} if in_base else {"absorbed_into": absorbed_into.get(name, [])}),
            }
        )
    before, after = res.stats_before(), res.stats_after()
    est_names = [lay.names[i] for i in estimated]
    est_scale = scale[list(estimated)]
    extra: dict[str, Any] = {}
    if isinstance(res, NonlinearIdentification):
        extra["nonlinear"] = {
            "n_free": len(estimated),
            "free": est_names,
            "held": [lay.names[i] for i in range(lay.size) if i not in estimated],
            "numerical_rank_at_solution": len(res.crb_base),
            "convergence": None if res.convergence is None else res.convergence.as_dict(),
        }
    return {
        "model": model,
        "method": "nonlinear" if isinstance(res, NonlinearIdentification) else "first-order",
        "position_only": bool(m.position_only or model == "simplified"),
        "n_poses": m.n_poses,
        "n_equations": int(res.residuals_before.size),
        "rank": iden.rank,
        "n_parameters": lay.size,
        "parameters": params,
        "base": list(iden.base_names),
        "unidentifiable": list(iden.unidentifiable),
        "no_effect": list(iden.no_effect),
        "combinations": iden.combinations,
        "condition_number": iden.condition_number,
        **extra,
        "sigma": {"mm": sigma_mm, "deg": sigma_deg},
        "sigma0": res.sigma0,
        "residuals": {
            "before": _residual_block(before.rms, before.max_abs),
            "after": _residual_block(after.rms, after.max_abs),
        },
        "covariance": {
            "parameters": est_names,
            "units": [lay.display_units[i] for i in estimated],
            "matrix": (res.covariance * np.outer(est_scale, est_scale)).tolist(),
        },
        "robot": robot_to_dict(geometry),
        "measurements": m.source,
    }


def calibration_from_dict(data: dict[str, Any], source: str = "calibration") -> Calibration:
    """Read back a calibration written by :func:`calibration_info` (the ``identify`` output)."""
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
