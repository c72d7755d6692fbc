"""The paper's comparison on the 321-HEXA (issue 20), in the spirit of its Table 2: no calibration, the
simplified (321) model, the complete model at first order (the paper's method) and nonlinear, at two tools.

The built-in HEXA (:func:`pkmcal.robots.hexa.default_robot`) with every complete error drawn (0.1 mm,
0.01 deg), measured at 60 full poses with the 100 mm tool (noise 0.01 mm, 0.002 deg), evaluated at 300
other poses with that tool and a 300 mm one. The error at a pose is the TCP's position error (mm) after
compensation, on the simulated robot; the noise floor is the predicted 1-sigma TCP error after
compensation from the covariance of the nonlinear identification (as in the Delta study).

Pure computation; ``pkmcal reproduce hexa`` writes the figures and ``summary.json``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from pkmcal.compensation import compensation_accuracy, tcp_standard_deviation
from pkmcal.errors import PkmcalError
from pkmcal.identification.calibration import Calibration, CompensationMethod, Method, Model
from pkmcal.identification.nonlinear import NOISELESS_SIGMA
from pkmcal.identification.workflow import Validation, identify
from pkmcal.params import FloatArray
from pkmcal.robots.hexa import HexaComplete, default_robot
from pkmcal.simulation import random_errors, simulate_measurements
from pkmcal.studies.summary import Reproduced, identification_block, record_of, stats_of

#: The strategies, in plotting order: (model, method, compensation) of each calibrated one.
STRATEGIES = ("none", "simplified", "improved", "nonlinear")
RECIPES: dict[str, tuple[Model, Method, CompensationMethod]] = {
    "simplified": ("simplified", "nonlinear", "exact"),
    "improved": ("complete", "first-order", "approx"),
    "nonlinear": ("complete", "nonlinear", "exact"),
}


@dataclass(frozen=True)
class HexaStudyConfig:
    """Scenario of ``pkmcal reproduce hexa``: seed, error sizes (mm, deg), poses, noise (mm, deg), the
    evaluation poses and the tools ``(0, 0, -h)`` (mm; the first is the measured one)."""

    seed: int = 0
    errors_mm: float = 0.1
    errors_deg: float = 0.01
    poses: int = 60
    noise_mm: float = 0.01
    noise_deg: float = 0.002
    eval_poses: int = 300
    tool_lengths: tuple[float, ...] = (100.0, 300.0)

    def __post_init__(self) -> None:
        if self.poses < 1 or self.eval_poses < 1:
            raise PkmcalError(f"poses must be >= 1, got {self.poses} and {self.eval_poses}")
        if min(self.noise_mm, self.noise_deg, self.errors_mm, self.errors_deg) < 0:
            raise PkmcalError("noise and error sizes must be >= 0")
        if not self.tool_lengths:
            raise PkmcalError("give at least one tool length")


@dataclass(frozen=True)
class HexaStudyResult:
    """Calibrations and TCP errors (``errors[h][strategy]``, mm, shape (K,)), the targets at each tool
    (``targets[h]``, (K, 3)), the noise floor (``floor[h]["full"]``, mm, (K,)) and the nonlinear
    calibration's :func:`~pkmcal.compensation.compensation_accuracy` at the longest tool."""

    config: HexaStudyConfig
    dk_true: FloatArray
    calibrations: dict[str, Calibration]
    targets: dict[float, FloatArray]
    errors: dict[float, dict[str, FloatArray]]
    floor: dict[float, dict[str, FloatArray]]
    compensation: dict[str, object]


def run_hexa_study(config: HexaStudyConfig | None = None) -> HexaStudyResult:
    """Simulate, identify with each strategy and evaluate at every tool."""
    cfg = config or HexaStudyConfig()
    rng = np.random.default_rng(cfg.seed)
    robot = default_robot().with_tool((0.0, 0.0, -cfg.tool_lengths[0]))
    truth = HexaComplete(robot)
    dk = random_errors(truth.layout, cfg.errors_mm, cfg.errors_deg, rng)
    meas = simulate_measurements(
        robot, dk, truth.workspace_joints(cfg.poses, rng), cfg.noise_mm, cfg.noise_deg, rng
    )
    sigma_mm, sigma_deg = max(cfg.noise_mm, NOISELESS_SIGMA), max(cfg.noise_deg, NOISELESS_SIGMA)
    cal = {
        name: identify(
            robot,
            meas,
            model=model,
            method=method,
            sigma_mm=sigma_mm,
            sigma_deg=sigma_deg,
            validation=Validation("none"),
        )
        for name, (model, method, _) in RECIPES.items()
    }
    q_eval = truth.workspace_joints(cfg.eval_poses, rng)
    noiseless = cfg.noise_mm == 0 and cfg.noise_deg == 0
    targets: dict[float, FloatArray] = {}
    errors: dict[float, dict[str, FloatArray]] = {}
    floor: dict[float, dict[str, FloatArray]] = {}
    for h in cfg.tool_lengths:
        at = robot.with_tool((0.0, 0.0, -h))
        model = HexaComplete(at)
        x = model.forward_operational(q_eval)  # the nominal robot's poses: the targets
        joints = {"none": q_eval} | {
            n: cal[n].compensate(x, at, method=c) for n, (_, _, c) in RECIPES.items()
        }
        targets[h] = x[:, :3]
        errors[h] = {
            s: np.linalg.norm(model.forward_pose(joints[s], dk).tcp - x[:, :3], axis=1) for s in STRATEGIES
        }
        ident = cal["nonlinear"].identification
        assert ident is not None
        sd = tcp_standard_deviation(
            model, joints["nonlinear"], cal["nonlinear"].dk, *ident.floor_parameters()
        )
        floor[h] = {"full": np.zeros_like(sd) if noiseless else sd}
    h_long = max(cfg.tool_lengths)
    long = robot.with_tool((0.0, 0.0, -h_long))
    compensation = compensation_accuracy(
        HexaComplete(long), HexaComplete(long).forward_operational(q_eval), cal["nonlinear"].dk
    ) | {"tool_mm": h_long}
    return HexaStudyResult(cfg, dk, cal, targets, errors, floor, compensation)


def study_summary(result: HexaStudyResult) -> dict[str, object]:
    """The ``summary.json`` of ``pkmcal reproduce hexa`` (``docs/formats.md``)."""
    cfg = result.config
    nl = record_of(result.calibrations["nonlinear"])
    return {
        "mechanism": "hexa",
        "seed": cfg.seed,
        "noise": {"mm": cfg.noise_mm, "deg": cfg.noise_deg},
        "scenario": {
            "errors_std": {"mm": cfg.errors_mm, "deg": cfg.errors_deg},
            "identification_poses": cfg.poses,
            "evaluation_poses": cfg.eval_poses,
            "measured_tool_mm": cfg.tool_lengths[0],
            "tool_lengths_mm": list(cfg.tool_lengths),
            "workspace": "plate poses within 120 / 120 / 80 mm and 8 deg of home, condition number <= 20",
        },
        "rank": nl.identifiability.rank,
        "identification": {name: identification_block(c) for name, c in result.calibrations.items()},
        "compensation": result.compensation,
        "floor_mm": {f"{h:g}": float(np.max(f["full"])) for h, f in result.floor.items()},
        "evaluation": {
            f"{h:g}": {s: stats_of(e, float(np.max(result.floor[h]["full"]))) for s, e in per.items()}
            for h, per in result.errors.items()
        },
    }


def reproduce(**options: Any) -> Reproduced:
    """``pkmcal reproduce hexa``: :func:`run_hexa_study` of :class:`HexaStudyConfig` with these
    ``options`` (its fields; the others keep their defaults), its summary, and the figures' words."""
    cfg = HexaStudyConfig(**options)
    result = run_hexa_study(cfg)
    return Reproduced(result, dict(study_summary(result)), cfg.tool_lengths[0], "HEXA")
