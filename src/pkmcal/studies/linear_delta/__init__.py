"""The paper's comparison on the linear Delta (a 3D printer): no, classical and complete calibration.

The same study as :mod:`pkmcal.studies.rotary_delta`, on the linear Delta of
:mod:`pkmcal.robots.linear_delta` (conventions: docs/conventions.md, "The linear Delta"): a printer with
the 54 complete errors is measured at poses spread over its print cylinder with the nozzle it has, then
identified with each model and compensated at several nozzle offsets ``h`` (nozzle ``t = (0, 0, -h)``).
The classical strategies are what printer firmware does: the virtual-rod model identified from nozzle
positions, compensated through its own closed-form inverse. The complete ones are the paper's: the
complete model identified from full poses (nozzle position and effector orientation), compensated through
the first-order approximation of the complete inverse (eqs. 29-33); or identified by nonlinear least
squares on the exact model and compensated exactly; and the same from nozzle positions only.

Pure computation, through the generic API (:mod:`pkmcal.simulation`, :func:`pkmcal.identification.
workflow.identify`, :meth:`pkmcal.identification.calibration.Calibration.compensate`); :mod:`pkmcal.cli`
writes the figures and ``summary.json``. The result has the fields of the rotary study's, so the same
figures and tables apply.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from pkmcal.compensation import compensation_accuracy, tcp_standard_deviation
from pkmcal.errors import PkmcalError
from pkmcal.identification.calibration import Calibration, Method
from pkmcal.identification.nonlinear import NOISELESS_SIGMA
from pkmcal.identification.workflow import Validation, identify
from pkmcal.params import FloatArray
from pkmcal.robots import as_model
from pkmcal.robots import linear_delta as kind
from pkmcal.robots.base import CompensationMethod, Robot, RobotModel
from pkmcal.robots.linear_delta import complete as linear
from pkmcal.simulation import random_errors, simulate_measurements, workspace_joints
from pkmcal.studies.summary import Reproduced, identification_block, record_of, stats_of

#: Strategies compared, in plotting order, named as in :mod:`pkmcal.studies.rotary_delta` so that the
#: command line's figures and tables apply unchanged. ``classical``: the firmware's 12 virtual-rod errors
#: (endstop, tower angle, tower radius, diagonal rod per tower); ``classical_tilt``: the same with the
#: towers' tilt (18, as some firmware have); ``improved*``: the paper's method on the complete model
#: (first-order identification, approximated compensation); ``nonlinear*``: the complete model identified
#: by nonlinear least squares and compensated exactly.
STRATEGIES = (
    "none",
    "classical",
    "classical_tilt",
    "improved",
    "nonlinear",
    "improved_position_only",
    "nonlinear_position_only",
)
#: Which identification and compensation each calibrated strategy uses: (model, data, method, compensation).
RECIPES: dict[str, tuple[str, str, Method, CompensationMethod]] = {
    "classical": ("classical", "positions", "nonlinear", "exact"),
    "classical_tilt": ("classical-tilt", "positions", "nonlinear", "exact"),
    "improved": ("complete", "full", "first-order", "approx"),
    "nonlinear": ("complete", "full", "nonlinear", "exact"),
    "improved_position_only": ("complete", "positions", "first-order", "approx"),
    "nonlinear_position_only": ("complete", "positions", "nonlinear", "exact"),
}
#: Workspace of the identification and evaluation poses (:func:`pkmcal.robots.linear_delta.complete.
#: workspace_joints`), in words for ``summary.json``.
WORKSPACE = (
    "nozzle targets uniform in the print cylinder (radius print_radius, z from 0 to print_radius), "
    f"condition number of the rod equations <= {linear.WORKSPACE_COND_MAX:g}"
)


@dataclass(frozen=True)
class LinearDeltaStudyConfig:
    """Scenario of ``pkmcal reproduce linear-delta``: a kit printer and the nozzles it may carry.

    The sizes are those of a common kit printer (``LinearDeltaGeometry`` defaults: towers 180 mm from the
    centre, effector radius 40 mm, 300 mm rods, 120 mm print radius):

    * ``errors_mm = 0.1``: rods matched in pairs to about 0.1 mm, ball-joint centres placed to about 0.1 mm
      by moulded carriages and effector, endstops as left by the firmware's own endstop calibration (every
      length error of the 54, and the joint offsets, draw from it);
    * ``errors_deg = 0.05``: towers of aluminium extrusion squared in printed corners, about 0.3 mm over a
      350 mm tower (the two tilts of each rail);
    * ``errors_ratio = 1e-4``: the step distance of a belt drive off by 0.01 % (0.04 mm over the 400 mm of
      carriage travel);
    * noise of a laser tracker or a CMM touching the nozzle (0.01 mm) and of an orientation measurement of
      the effector (0.002 deg), as in the rotary study;
    * ``tool_lengths``: nozzle offsets ``h`` below the effector (mm): 0 (the effector's joint plane, e.g. a
      probe on the effector), 30 (the measured hot end, the ``tcp`` of the default printer), 60 (a long
      "volcano" hot end or a probe that deploys below the nozzle) and 100 (a tool on an extension: a pen,
      a laser or a small spindle). A classical calibration is only valid at the nozzle it was measured
      with; the longer the offset, the more the effector's tilt, which it does not model, shows.

    Attributes
    ----------
    seed : int
        Seed of the errors, the poses and the noise.
    robot : Robot
        Nominal printer (``kind = "linear_delta"``); its tool is the nozzle that is measured.
    errors_mm, errors_deg, errors_ratio : float
        Standard deviation of the simulated length and offset errors (mm), rail tilts (deg) and joint
        scales (dimensionless).
    poses : int
        Identification poses spread over the print cylinder.
    noise_mm, noise_deg : float
        Measurement noise: nozzle position per axis (mm), effector rotation per axis (deg).
    eval_poses : int
        Evaluation targets (other poses than those measured).
    tool_lengths : tuple of float
        Evaluated nozzles ``t = (0, 0, -h)`` (mm); should include the measured one.
    """

    seed: int = 0
    robot: Robot = field(default_factory=kind.default_robot)
    errors_mm: float = 0.1
    errors_deg: float = 0.05
    errors_ratio: float = 1e-4
    poses: int = 60
    noise_mm: float = 0.01
    noise_deg: float = 0.002
    eval_poses: int = 500
    tool_lengths: tuple[float, ...] = (0.0, 30.0, 60.0, 100.0)

    def __post_init__(self) -> None:
        if not isinstance(self.robot, Robot) or self.robot.kind != kind.NAME:
            got = getattr(self.robot, "kind", type(self.robot).__name__)
            raise PkmcalError(f"robot must be a {kind.NAME} Robot, got {got!r}")
        if self.poses < 1 or self.eval_poses < 1:
            raise PkmcalError(f"poses must be >= 1, got {self.poses} and {self.eval_poses}")
        sizes = (self.noise_mm, self.noise_deg, self.errors_mm, self.errors_deg, self.errors_ratio)
        if not all(np.isfinite(v) and v >= 0 for v in sizes):
            raise PkmcalError(f"noise and error sizes must be finite and >= 0, got {sizes}")
        if not self.tool_lengths or not all(np.isfinite(h) for h in self.tool_lengths):
            raise PkmcalError(f"tool_lengths must be finite nozzle offsets (mm), got {self.tool_lengths!r}")

    @property
    def measured_h(self) -> float:
        """The nozzle offset ``h`` (mm) of the measured nozzle, ``-tcp_z``."""
        return -self.robot.tool[2]

    def robot_with(self, h: float) -> Robot:
        """The printer with the nozzle ``t = (0, 0, -h)`` (mm)."""
        return self.robot.with_tool((0.0, 0.0, -h))


@dataclass(frozen=True)
class LinearDeltaStudyResult:
    """Calibrations and nozzle errors of each strategy at each nozzle offset.

    Attributes
    ----------
    config : LinearDeltaStudyConfig
    dk_true : ndarray, shape (54,)
        The simulated printer's complete errors (mm, rad, dimensionless), order of ``COMPLETE_LAYOUT``.
    calibrations : dict
        ``calibrations[strategy]`` for every calibrated strategy (the keys of :data:`RECIPES`).
    targets : dict
        ``targets[h]``, shape (K, 3): nozzle targets (mm) at offset ``h``, the nominal printer's nozzle at
        the evaluation joints (each offset uses the same joints).
    errors : dict
        ``errors[h][strategy]``: nozzle position error norm (mm) at each target, shape (K,).
    floor : dict
        ``floor[h]["full" | "positions"]``: predicted 1-sigma nozzle error (RMS of the error norm, mm) at
        each target, from the covariance of the nonlinear identification with full poses or positions only;
        ``"full_crb"``, ``"positions_crb"``: the same with every numerically identifiable parameter.
    compensation : dict
        :func:`pkmcal.compensation.compensation_accuracy` of the nonlinear calibration at the longest
        offset, with ``tool_mm``.
    """

    config: LinearDeltaStudyConfig
    dk_true: FloatArray
    calibrations: dict[str, Calibration]
    targets: dict[float, FloatArray]
    errors: dict[float, dict[str, FloatArray]]
    floor: dict[float, dict[str, FloatArray]]
    compensation: dict[str, object]


def run_linear_delta_study(config: LinearDeltaStudyConfig | None = None) -> LinearDeltaStudyResult:
    """Simulate a printer, identify it with each model and evaluate every nozzle (the paper's Fig. 4 scheme).

    Raises
    ------
    PkmcalError
        Where an identification or a compensation fails (e.g. a nozzle target out of reach).
    """
    cfg = config or LinearDeltaStudyConfig()
    rng = np.random.default_rng(cfg.seed)
    robot = cfg.robot
    truth = as_model(robot, "complete")
    dk = random_errors(truth.layout, cfg.errors_mm, cfg.errors_deg, rng, sigma_ratio=cfg.errors_ratio)
    q_id = workspace_joints(robot, cfg.poses, rng)
    meas = simulate_measurements(robot, dk, q_id, cfg.noise_mm, cfg.noise_deg, rng)
    sigma_mm, sigma_deg = max(cfg.noise_mm, NOISELESS_SIGMA), max(cfg.noise_deg, NOISELESS_SIGMA)
    data = {"full": meas, "positions": replace(meas, rotvec=None)}
    cal: dict[str, Calibration] = {}
    for name, (model, kind_of_data, method, _) in RECIPES.items():
        cal[name] = identify(
            robot,
            data[kind_of_data],
            model=model,
            method=method,
            sigma_mm=sigma_mm,
            sigma_deg=sigma_deg,
            validation=Validation("none", 0),
        )
    q_eval = workspace_joints(robot, cfg.eval_poses, rng)
    noiseless = cfg.noise_mm == 0 and cfg.noise_deg == 0
    targets: dict[float, FloatArray] = {}
    errors: dict[float, dict[str, FloatArray]] = {}
    floor: dict[float, dict[str, FloatArray]] = {}
    for h in cfg.tool_lengths:
        robot_h = cfg.robot_with(h)
        model_h = truth.with_robot(robot_h)
        x_t = model_h.forward_pose(q_eval).tcp
        joints = {"none": q_eval}
        for name, (_, _, _, comp) in RECIPES.items():
            joints[name] = cal[name].compensate(x_t, robot_h, method=comp)
        targets[h] = x_t
        errors[h] = {s: _miss(model_h, joints[s], dk, x_t) for s in STRATEGIES}
        floor[h] = _floor(model_h, cal, joints, noiseless)
    h_long = max(cfg.tool_lengths)
    compensation = compensation_accuracy(
        truth.with_robot(cfg.robot_with(h_long)), targets[h_long], cal["nonlinear"].dk
    ) | {"tool_mm": h_long}
    return LinearDeltaStudyResult(
        config=cfg,
        dk_true=dk,
        calibrations=cal,
        targets=targets,
        errors=errors,
        floor=floor,
        compensation=compensation,
    )


def _miss(model: RobotModel, q: FloatArray, dk: FloatArray, x: FloatArray) -> FloatArray:
    """Distance (mm) between the real printer's nozzle at joints ``q`` and the targets ``x``, shape (K,)."""
    out: FloatArray = np.linalg.norm(model.forward_pose(q, dk).tcp - x, axis=1)
    return out


def _floor(
    model: RobotModel, cal: dict[str, Calibration], joints: dict[str, FloatArray], noiseless: bool
) -> dict[str, FloatArray]:
    """Predicted 1-sigma nozzle errors of the nonlinear calibrations at their compensated joints."""
    out: dict[str, FloatArray] = {}
    for name, data in (("nonlinear", "full"), ("nonlinear_position_only", "positions")):
        ident = cal[name].identification
        if ident is None:
            raise PkmcalError(f"the {name} calibration carries no identification to predict its accuracy")
        for key, pars in ((data, ident.floor_parameters()), (f"{data}_crb", ident.crb_parameters())):
            sd = tcp_standard_deviation(model, joints[name], cal[name].dk, *pars)
            out[key] = np.zeros_like(sd) if noiseless else sd
    return out


def _floor_of(strategy: str) -> str:
    return "positions" if strategy.endswith("position_only") or strategy.startswith("classical") else "full"


def _h_key(h: float) -> str:
    return f"{h:g}"


def study_summary(result: LinearDeltaStudyResult) -> dict[str, object]:
    """The ``summary.json`` of ``pkmcal reproduce linear-delta``: the rotary study's keys, for the printer.

    ``evaluation[h][strategy]`` has ``max_abs_mm``, ``rms_mm`` and ``ratio_to_floor`` (the maximum over
    the full-pose floor, or the positions-only floor for the strategies identified from positions).
    """
    cfg = result.config
    imp = record_of(result.calibrations["improved"])
    lay = linear.COMPLETE_LAYOUT
    true_display = lay.to_display(result.dk_true)
    identified = {
        p.name: {"value": p.value, "std": p.std, "unit": p.unit} for p in imp.parameters if p.identifiable
    }
    return {
        "mechanism": kind.NAME,
        "seed": cfg.seed,
        "noise": {"mm": cfg.noise_mm, "deg": cfg.noise_deg},
        "scenario": {
            "errors_std": {"mm": cfg.errors_mm, "deg": cfg.errors_deg, "ratio": cfg.errors_ratio},
            "identification_poses": cfg.poses,
            "evaluation_poses": cfg.eval_poses,
            "measured_tcp_mm": list(cfg.robot.tool),
            "tool_lengths_mm": list(cfg.tool_lengths),
            "workspace": WORKSPACE,
        },
        "rank": imp.identifiability.rank,
        "base": list(imp.identifiability.base),
        "combinations": dict(imp.identifiability.combinations),
        "identified": identified,
        "true_errors": dict(zip(lay.names, map(float, true_display), strict=True)),
        "identification": {name: identification_block(c) for name, c in result.calibrations.items()},
        "compensation": result.compensation,
        "floor_mm": {_h_key(h): float(np.max(f["full"])) for h, f in result.floor.items()},
        "floor_position_only_mm": {_h_key(h): float(np.max(f["positions"])) for h, f in result.floor.items()},
        "crb_mm": {_h_key(h): float(np.max(f["full_crb"])) for h, f in result.floor.items()},
        "crb_position_only_mm": {
            _h_key(h): float(np.max(f["positions_crb"])) for h, f in result.floor.items()
        },
        "evaluation": {
            _h_key(h): {s: stats_of(e, float(np.max(result.floor[h][_floor_of(s)]))) for s, e in per.items()}
            for h, per in result.errors.items()
        },
    }


def reproduce(**options: Any) -> Reproduced:
    """``pkmcal reproduce linear-delta``: :func:`run_linear_delta_study` of :class:`LinearDeltaStudyConfig`
    with these ``options`` (its fields; the others keep their defaults), its summary, and the figures'
    words."""
    cfg = LinearDeltaStudyConfig(**options)
    result = run_linear_delta_study(cfg)
    return Reproduced(
        result, dict(study_summary(result)), cfg.measured_h, "Linear Delta", "nozzle", "print area", "nozzle"
    )
