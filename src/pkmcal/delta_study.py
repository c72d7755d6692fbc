"""The paper's comparison on the rotary Delta: no, classical and improved calibration, several tools.

Pure computation; :mod:`pkmcal.cli` writes the figures and ``summary.json``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from pkmcal import delta
from pkmcal.delta_calibration import (
    Calibration,
    identify,
    random_errors,
    simulate_measurements,
    workspace_joints,
)
from pkmcal.delta_simplified import DeltaGeometry
from pkmcal.errors import PkmcalError
from pkmcal.params import FloatArray

#: Strategies compared, in plotting order.
STRATEGIES = ("none", "classical", "improved", "improved_position_only")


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
    targets : ndarray, shape (K, 3)
        Evaluation targets for the measured tool (mm); each tool uses the targets of the same joints.
    """

    config: DeltaStudyConfig
    dk_true: FloatArray
    calibrations: dict[str, Calibration]
    targets: dict[float, FloatArray]
    errors: dict[float, dict[str, FloatArray]]


def run_delta_study(config: DeltaStudyConfig | None = None) -> DeltaStudyResult:
    """Simulate, identify with each model and evaluate at every tool (the scheme of the paper's Fig. 4)."""
    cfg = config or DeltaStudyConfig()
    rng = np.random.default_rng(cfg.seed)
    g = cfg.geometry
    dk = random_errors(delta.COMPLETE_LAYOUT, cfg.errors_mm, cfg.errors_deg, rng)
    q_id = workspace_joints(g, cfg.poses, rng)
    meas = simulate_measurements(g, dk, q_id, cfg.noise_mm, cfg.noise_deg, rng)
    sig = {"sigma_mm": max(cfg.noise_mm, 1e-6), "sigma_deg": max(cfg.noise_deg, 1e-6)}
    pos_only = replace(meas, rotvec=None)
    cal = {
        "classical": identify(g, pos_only, model="simplified", **sig),
        "improved": identify(g, meas, model="complete", **sig),
        "improved_position_only": identify(g, pos_only, model="complete", **sig),
    }
    q_eval = workspace_joints(g, cfg.eval_poses, rng)
    targets: dict[float, FloatArray] = {}
    errors: dict[float, dict[str, FloatArray]] = {}
    for h in cfg.tool_lengths:
        gh = replace(g, tcp=(0.0, 0.0, -h))
        x_t = delta.forward_complete(q_eval, gh).tcp
        joints = {"none": q_eval} | {name: c.compensate(x_t, gh) for name, c in cal.items()}
        targets[h] = x_t
        errors[h] = {
            s: np.linalg.norm(delta.forward_complete(joints[s], gh, dk).tcp - x_t, axis=1) for s in STRATEGIES
        }
    return DeltaStudyResult(config=cfg, dk_true=dk, calibrations=cal, targets=targets, errors=errors)


def _stats(err: FloatArray) -> dict[str, float]:
    return {"max_abs_mm": float(np.max(err)), "rms_mm": float(np.sqrt(np.mean(err**2)))}


def _ident_block(c: Calibration) -> dict[str, object]:
    keys = ("model", "position_only", "rank", "n_parameters", "base", "unidentifiable", "combinations")
    out = {k: c.info[k] for k in keys}
    out |= {k: c.info[k] for k in ("condition_number", "sigma0", "residuals")}
    return out


def study_summary(result: DeltaStudyResult) -> dict[str, object]:
    """The ``summary.json`` of ``pkmcal reproduce delta`` (see ``docs/formats.md``)."""
    cfg = result.config
    imp = result.calibrations["improved"]
    lay = delta.COMPLETE_LAYOUT
    true_display = lay.to_display(result.dk_true)
    identified = {
        p["name"]: {"value": p["value"], "std": p["std"], "unit": p["unit"]}
        for p in imp.info["parameters"]
        if p["identifiable"]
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
        "rank": imp.info["rank"],
        "base": imp.info["base"],
        "combinations": imp.info["combinations"],
        "identified": identified,
        "true_errors": dict(zip(lay.names, map(float, true_display), strict=True)),
        "identification": {name: _ident_block(c) for name, c in result.calibrations.items()},
        "evaluation": {f"{h:g}": {s: _stats(e) for s, e in per.items()} for h, per in result.errors.items()},
    }
