"""The paper's comparison on the rotary Delta: no, classical and improved calibration, several tools.

Pure computation; :mod:`pkmcal.cli` writes the figures and ``summary.json``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from pkmcal.compensation import compensation_accuracy, tcp_standard_deviation
from pkmcal.errors import PkmcalError
from pkmcal.identification.calibration import WORKSPACE_REPORT_POSES as WORKSPACE_REPORT_POSES
from pkmcal.identification.calibration import Calibration, CompensationMethod, Method, Model
from pkmcal.identification.calibration import WorkspaceError as WorkspaceError
from pkmcal.identification.calibration import calibration_workspace_error as calibration_workspace_error
from pkmcal.identification.nonlinear import NOISELESS_SIGMA
from pkmcal.identification.workflow import Validation, identify
from pkmcal.params import FloatArray
from pkmcal.robots.rotary_delta import RotaryDeltaComplete
from pkmcal.robots.rotary_delta import complete as delta
from pkmcal.robots.rotary_delta.classical import DeltaGeometry
from pkmcal.simulation import random_errors, simulate_measurements, workspace_joints
from pkmcal.studies.summary import Reproduced, identification_block, record_of, stats_of

#: Strategies compared, in plotting order. ``improved*``: the paper's method (first-order identification,
#: approximated compensation); ``nonlinear*``: nonlinear identification and exact compensation.
STRATEGIES = (
    "none",
    "classical",
    "improved",
    "nonlinear",
    "improved_position_only",
    "nonlinear_position_only",
)
#: Which identification and compensation each calibrated strategy uses: (model, data, method, compensation).
RECIPES: dict[str, tuple[Model, str, Method, CompensationMethod]] = {
    "classical": ("simplified", "positions", "nonlinear", "exact"),
    "improved": ("complete", "full", "first-order", "approx"),
    "nonlinear": ("complete", "full", "nonlinear", "exact"),
    "improved_position_only": ("complete", "positions", "first-order", "approx"),
    "nonlinear_position_only": ("complete", "positions", "nonlinear", "exact"),
}


@dataclass(frozen=True)
class DeltaStudyConfig:
    """Scenario of ``pkmcal reproduce delta`` (defaults documented in ``docs/formats.md``).

    Attributes
    ----------
    seed : int
        Seed of the errors, the poses and the noise.
    geometry : DeltaGeometry
        Nominal robot; its tool is the one measured.
    errors_mm, errors_deg : float
        Standard deviation of the simulated length/position errors (mm) and actuator rotation errors (deg).
    poses : int
        Identification poses spread over the workspace.
    noise_mm, noise_deg : float
        Measurement noise: position per axis (mm), plate rotation per axis (deg).
    eval_poses : int
        Evaluation targets (other poses than those measured).
    tool_lengths : tuple of float
        Evaluated tools ``tcp = (0, 0, -h)`` (mm); should include the measured one.
    """

    seed: int = 0
    geometry: DeltaGeometry = field(default_factory=DeltaGeometry)
    errors_mm: float = 0.3
    errors_deg: float = 0.03
    poses: int = 60
    noise_mm: float = 0.01
    noise_deg: float = 0.002
    eval_poses: int = 500
    tool_lengths: tuple[float, ...] = (0.0, 100.0, 250.0, 400.0)

    def __post_init__(self) -> None:
        if self.poses < 1 or self.eval_poses < 1:
            raise PkmcalError(f"poses must be >= 1, got {self.poses} and {self.eval_poses}")
        if min(self.noise_mm, self.noise_deg, self.errors_mm, self.errors_deg) < 0:
            raise PkmcalError("noise and error sizes must be >= 0")


@dataclass(frozen=True)
class DeltaStudyResult:
    """Calibrations and TCP errors of each strategy at each tool.

    Attributes
    ----------
    errors : dict
        ``errors[h][strategy]``: TCP position error norm (mm) at each evaluation target, shape (K,).
    floor : dict
        ``floor[h]["full" | "positions"]``: predicted 1-sigma TCP error (RMS of the error norm, mm) at each
        target, from the covariance of the nonlinear identification with full poses or positions only;
        ``"full_crb"``, ``"positions_crb"``: the same with every numerically identifiable parameter.
    compensation : dict
        :func:`pkmcal.compensation.compensation_accuracy` of the nonlinear calibration at the longest tool.
    targets : ndarray, shape (K, 3)
        Evaluation targets for the measured tool (mm); each tool uses the targets of the same joints.
    """

    config: DeltaStudyConfig
    dk_true: FloatArray
    calibrations: dict[str, Calibration]
    targets: dict[float, FloatArray]
    errors: dict[float, dict[str, FloatArray]]
    floor: dict[float, dict[str, FloatArray]]
    compensation: dict[str, object]


def run_delta_study(config: DeltaStudyConfig | None = None) -> DeltaStudyResult:
    """Simulate, identify with each model and evaluate at every tool (the scheme of the paper's Fig. 4)."""
    cfg = config or DeltaStudyConfig()
    rng = np.random.default_rng(cfg.seed)
    g = cfg.geometry
    dk = random_errors(delta.COMPLETE_LAYOUT, cfg.errors_mm, cfg.errors_deg, rng)
    q_id = workspace_joints(g, cfg.poses, rng)
    meas = simulate_measurements(g, dk, q_id, cfg.noise_mm, cfg.noise_deg, rng)
    sigma_mm, sigma_deg = max(cfg.noise_mm, NOISELESS_SIGMA), max(cfg.noise_deg, NOISELESS_SIGMA)
    data = {"full": meas, "positions": replace(meas, rotvec=None)}
    cal: dict[str, Calibration] = {}
    for name, (model, kind, method, _) in RECIPES.items():
        cal[name] = identify(
            g,
            data[kind],
            model=model,
            method=method,
            sigma_mm=sigma_mm,
            sigma_deg=sigma_deg,
            validation=Validation("none"),
        )
    q_eval = workspace_joints(g, cfg.eval_poses, rng)
    noiseless = cfg.noise_mm == 0 and cfg.noise_deg == 0
    targets: dict[float, FloatArray] = {}
    errors: dict[float, dict[str, FloatArray]] = {}
    floor: dict[float, dict[str, FloatArray]] = {}
    for h in cfg.tool_lengths:
        gh = replace(g, tcp=(0.0, 0.0, -h))
        x_t = delta.forward_complete(q_eval, gh).tcp
        joints = {"none": q_eval}
        for name, (_, _, _, comp) in RECIPES.items():
            joints[name] = cal[name].compensate(x_t, gh, method=comp)
        targets[h] = x_t
        errors[h] = {
            s: np.linalg.norm(delta.forward_complete(joints[s], gh, dk).tcp - x_t, axis=1) for s in STRATEGIES
        }
        floor[h] = {}
        for name in ("nonlinear", "nonlinear_position_only"):
            ident = cal[name].identification
            assert ident is not None
            kind = "full" if name == "nonlinear" else "positions"
            for key, pars in ((kind, ident.floor_parameters()), (f"{kind}_crb", ident.crb_parameters())):
                sd = tcp_standard_deviation(
                    RotaryDeltaComplete.from_geometry(gh), joints[name], cal[name].dk, *pars
                )
                floor[h][key] = np.zeros_like(sd) if noiseless else sd
    h_long = max(cfg.tool_lengths)
    compensation = compensation_accuracy(
        RotaryDeltaComplete.from_geometry(replace(g, tcp=(0.0, 0.0, -h_long))),
        targets[h_long],
        cal["nonlinear"].dk,
    ) | {"tool_mm": h_long}
    return DeltaStudyResult(
        config=cfg,
        dk_true=dk,
        calibrations=cal,
        targets=targets,
        errors=errors,
        floor=floor,
        compensation=compensation,
    )


def _floor_of(strategy: str) -> str:
    return "positions" if strategy.endswith("position_only") or strategy == "classical" else "full"


def study_summary(result: DeltaStudyResult) -> dict[str, object]:
    """The ``summary.json`` of ``pkmcal reproduce delta`` (see ``docs/formats.md``)."""
    cfg = result.config
    imp = record_of(result.calibrations["improved"])
    lay = delta.COMPLETE_LAYOUT
    true_display = lay.to_display(result.dk_true)
    identified = {
        p.name: {"value": p.value, "std": p.std, "unit": p.unit} for p in imp.parameters if p.identifiable
    }
    return {
        "mechanism": "delta",
        "seed": cfg.seed,
        "noise": {"mm": cfg.noise_mm, "deg": cfg.noise_deg},
        "scenario": {
            "errors_std": {"mm": cfg.errors_mm, "deg": cfg.errors_deg},
            "identification_poses": cfg.poses,
            "evaluation_poses": cfg.eval_poses,
            "measured_tcp_mm": list(cfg.geometry.tcp),
            "tool_lengths_mm": list(cfg.tool_lengths),
            "workspace": "joints uniform in [-45, 30] deg, Jacobian condition number < 10",
        },
        "rank": imp.identifiability.rank,
        "base": list(imp.identifiability.base),
        "combinations": dict(imp.identifiability.combinations),
        "identified": identified,
        "true_errors": dict(zip(lay.names, map(float, true_display), strict=True)),
        "identification": {name: identification_block(c) for name, c in result.calibrations.items()},
        "compensation": result.compensation,
        "floor_mm": {f"{h:g}": float(np.max(f["full"])) for h, f in result.floor.items()},
        "floor_position_only_mm": {f"{h:g}": float(np.max(f["positions"])) for h, f in result.floor.items()},
        "crb_mm": {f"{h:g}": float(np.max(f["full_crb"])) for h, f in result.floor.items()},
        "crb_position_only_mm": {
            f"{h:g}": float(np.max(f["positions_crb"])) for h, f in result.floor.items()
        },
        "evaluation": {
            f"{h:g}": {s: stats_of(e, float(np.max(result.floor[h][_floor_of(s)]))) for s, e in per.items()}
            for h, per in result.errors.items()
        },
    }


def reproduce(**options: Any) -> Reproduced:
    """``pkmcal reproduce delta``: :func:`run_delta_study` of :class:`DeltaStudyConfig` with these
    ``options`` (its fields; the others keep their defaults), its summary, and the figures' words."""
    cfg = DeltaStudyConfig(**options)
    result = run_delta_study(cfg)
    return Reproduced(result, dict(study_summary(result)), -cfg.geometry.tcp[2], "Delta")
