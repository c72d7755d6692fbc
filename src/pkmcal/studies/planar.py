"""The paper's simulation study on the planar mechanism (section III-B, Fig. 4, Table 2, Figs 5-7).

Pure computation: builds the real mechanism, simulates the measurements, identifies with the complete and
the simplified models, and evaluates the TCP error of three strategies over the workspace. Plotting and
files live in :mod:`pkmcal.plots` and :mod:`pkmcal.cli`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pkmcal.compensation import (
    compensate_approximate,
    compensate_exact,
    compensation_accuracy,
    tcp_standard_deviation,
)
from pkmcal.errors import PkmcalError
from pkmcal.identification.linear import LinearIdentification, global_sensitivity, identify_linear
from pkmcal.identification.nonlinear import NOISELESS_SIGMA, NonlinearIdentification, identify_nonlinear
from pkmcal.params import FloatArray
from pkmcal.robots.planar import (
    COMPLETE_LAYOUT,
    PAPER_BASE_PRIORITY,
    POSE_UNITS,
    SIMPLIFIED_LAYOUT,
    TABLE2_ERRORS,
    PlanarGeometry,
    PlanarModel,
    forward_complete,
    forward_simplified,
    inverse_simplified,
    sensitivity_complete,
    sensitivity_simplified,
)

#: Strategies compared, in plotting order: no calibration, classical (virtual rod), the paper's improved
#: method (first-order identification, approximated compensation), and nonlinear identification with
#: exact compensation.
STRATEGIES = ("none", "classical", "improved", "nonlinear")


@dataclass(frozen=True)
class PlanarStudyConfig:
    """Scenario of the planar study; defaults are the paper's (section III-B).

    Attributes
    ----------
    seed : int
        Seed of the measurement noise.
    noise_mm, noise_deg : float
        Standard deviation of the position (mm) and plate-angle (deg) measurement noise.
    step_deg : float
        Step between identification configurations over ``q_range_deg`` (5 deg: 19 configurations).
    q_range_deg : tuple of float
        Range of joint values for identification and evaluation (deg).
    eval_step_deg : float
        Step between evaluation configurations (deg).
    h_identification : float
        Tool length during measurement (mm).
    h_evaluation : tuple of float
        Tool lengths at which the TCP error is evaluated (mm).
    errors : ndarray, shape (9,)
        Errors of the real mechanism (mm, rad), Table 2 by default.
    """

    seed: int = 0
    noise_mm: float = 0.003
    noise_deg: float = 0.003
    step_deg: float = 5.0
    q_range_deg: tuple[float, float] = (-45.0, 45.0)
    eval_step_deg: float = 1.0
    h_identification: float = 100.0
    h_evaluation: tuple[float, ...] = (0.0, 200.0)
    errors: FloatArray = field(default_factory=lambda: TABLE2_ERRORS.copy())

    def __post_init__(self) -> None:
        if self.noise_mm < 0 or self.noise_deg < 0:
            raise PkmcalError(f"noise must be >= 0, got {self.noise_mm} mm and {self.noise_deg} deg")
        if self.step_deg <= 0 or self.eval_step_deg <= 0:
            raise PkmcalError(f"steps must be > 0 deg, got {self.step_deg} and {self.eval_step_deg}")
        lo, hi = self.q_range_deg
        if not lo < hi:
            raise PkmcalError(f"q range must be increasing, got {self.q_range_deg}")


def joint_grid(lo_deg: float, hi_deg: float, step_deg: float) -> FloatArray:
    """Joint values from ``lo_deg`` to ``hi_deg`` inclusive by ``step_deg`` (returned in rad)."""
    n = int(np.floor((hi_deg - lo_deg) / step_deg + 1e-9)) + 1
    return np.radians(lo_deg + step_deg * np.arange(n))


@dataclass(frozen=True)
class PlanarStudyResult:
    """Identification results and TCP errors of the three strategies.

    Attributes
    ----------
    config : PlanarStudyConfig
    nominal, real : PlanarGeometry
    improved : LinearIdentification
        Complete model, full pose measurements.
    classical : LinearIdentification
        Simplified model ``k_S = [q0, l]``, measured x only.
    nonlinear : NonlinearIdentification
        Complete model fitted exactly, started from ``improved``.
    q_eval : ndarray, shape (K,)
        Evaluation joint values (rad).
    errors : dict
        ``errors[h][strategy]``: TCP x error (real minus target, mm), shape (K,).
    floor : dict
        ``floor[h]``: predicted 1-sigma TCP x error at each evaluation target (mm), shape (K,), from the
        covariance of the identified (free) parameters; zero for noiseless data.
    crb : dict
        ``crb[h]``: the same from every numerically identifiable parameter, held ones included.
    compensation : dict
        :func:`pkmcal.compensation.compensation_accuracy` of the nonlinear calibration at the longest tool.
    """

    config: PlanarStudyConfig
    nominal: PlanarGeometry
    real: PlanarGeometry
    improved: LinearIdentification
    classical: LinearIdentification
    nonlinear: NonlinearIdentification
    q_eval: FloatArray
    errors: dict[float, dict[str, FloatArray]]
    floor: dict[float, FloatArray]
    crb: dict[float, FloatArray]
    compensation: dict[str, object]


def run_planar_study(config: PlanarStudyConfig | None = None) -> PlanarStudyResult:
    """Run the study of Fig. 4 for one scenario.

    1. Real mechanism = nominal + ``config.errors``.
    2. Measure ``X = [x, y, alpha]`` of the TCP at ``h_identification`` in the identification
       configurations, with Gaussian noise.
    3. Improved: identify the base of ``dk_C`` with the complete sensitivity (67) at the nominal geometry.
       Classical: identify ``dk_S = [dq0, dl]`` from the measured x only with (38).
    4. For each evaluation tool length ``h``: targets ``x_t = FPR_S(q)`` with nominal parameters; joints
       from each strategy (none: nominal ``IPR_S``; classical: ``IPR_S`` with identified ``k_S``; improved:
       eqs. (29)-(33) with ``S_C`` at the new ``h`` and the errors identified at ``h_identification``);
       TCP error = real x (``FPR_C`` of the real mechanism) minus ``x_t``.
    """
    cfg = config or PlanarStudyConfig()
    rng = np.random.default_rng(cfg.seed)
    nominal = PlanarGeometry()
    real = nominal.perturbed(cfg.errors)
    ks_nom = nominal.simplified()

    q_id = joint_grid(*cfg.q_range_deg, cfg.step_deg)
    m = q_id.size
    sigma = np.array([cfg.noise_mm, cfg.noise_mm, np.radians(cfg.noise_deg)])
    X_meas = forward_complete(q_id, real, cfg.h_identification).as_array()
    X_meas = X_meas + rng.standard_normal(X_meas.shape) * sigma
    X_nom = forward_complete(q_id, nominal, cfg.h_identification).as_array()

    w_sigma = np.where(sigma > 0, sigma, NOISELESS_SIGMA * np.array([1.0, 1.0, np.radians(1.0)]))
    S = sensitivity_complete(q_id, nominal, cfg.h_identification)
    improved = identify_linear(
        global_sensitivity(S),
        (X_meas - X_nom).ravel(),
        COMPLETE_LAYOUT,
        np.tile(w_sigma, m),
        POSE_UNITS * m,
        priority=PAPER_BASE_PRIORITY,
    )
    Ss = sensitivity_simplified(q_id, ks_nom)
    classical = identify_linear(
        global_sensitivity(Ss),
        X_meas[:, 0] - forward_simplified(q_id, ks_nom),
        SIMPLIFIED_LAYOUT,
        np.full(m, w_sigma[0]),
        ("mm",) * m,
    )

    def residual(dk: FloatArray) -> FloatArray:
        return (
            X_meas - forward_complete(q_id, nominal.perturbed(dk), cfg.h_identification).as_array()
        ).ravel()

    def jacobian(dk: FloatArray) -> FloatArray:
        return global_sensitivity(sensitivity_complete(q_id, nominal.perturbed(dk), cfg.h_identification))

    nonlinear = identify_nonlinear(
        residual,
        jacobian,
        COMPLETE_LAYOUT,
        np.tile(w_sigma, m),
        POSE_UNITS * m,
        improved.full_vector(),
        priority=PAPER_BASE_PRIORITY,
    )

    q_eval = joint_grid(*cfg.q_range_deg, cfg.eval_step_deg)
    x_t = forward_simplified(q_eval, ks_nom)
    dk = improved.full_vector()
    dk_nl = nonlinear.full_vector()
    ks_id = ks_nom + classical.full_vector()
    noiseless = cfg.noise_mm == 0 and cfg.noise_deg == 0
    errors: dict[float, dict[str, FloatArray]] = {}
    floor: dict[float, FloatArray] = {}
    crb: dict[float, FloatArray] = {}
    for h in cfg.h_evaluation:
        model = PlanarModel(nominal, h)
        joints = {
            "none": inverse_simplified(x_t, ks_nom),
            "classical": inverse_simplified(x_t, ks_id),
            "improved": compensate_approximate(model, x_t[:, None], dk)[:, 0],
            "nonlinear": compensate_exact(model, x_t[:, None], dk_nl)[:, 0],
        }
        errors[h] = {s: forward_complete(joints[s], real, h).x - x_t for s in STRATEGIES}
        qn = joints["nonlinear"][:, None]
        sd = tcp_standard_deviation(model, qn, dk_nl, *nonlinear.floor_parameters())
        bound = tcp_standard_deviation(model, qn, dk_nl, *nonlinear.crb_parameters())
        floor[h] = np.zeros_like(sd) if noiseless else sd
        crb[h] = np.zeros_like(sd) if noiseless else bound
    h_long = max(cfg.h_evaluation)
    compensation = compensation_accuracy(PlanarModel(nominal, h_long), x_t[:, None], dk_nl) | {
        "tool_mm": h_long
    }
    return PlanarStudyResult(
        config=cfg,
        nominal=nominal,
        real=real,
        improved=improved,
        classical=classical,
        nonlinear=nonlinear,
        q_eval=q_eval,
        errors=errors,
        floor=floor,
        crb=crb,
        compensation=compensation,
    )


def true_base_values(ident: LinearIdentification, errors: FloatArray) -> FloatArray:
    """What the base should be identified as, to first order: ``dk_b + sum_j c_bj dk_j``, shape (b,)."""
    lay = ident.layout
    out = np.array([errors[i] for i in ident.identifiability.base], dtype=float)
    names = ident.identifiability.base_names
    for other, coeffs in ident.identifiability.absorbed.items():
        for base_name, c in coeffs.items():
            out[names.index(base_name)] += c * errors[lay.index(other)]
    return out


def error_stats(err: FloatArray, floor_mm: float | None = None) -> dict[str, float | None]:
    """``{"max_abs_mm", "rms_mm"}`` of a TCP error array (mm), and ``ratio_to_floor`` given the floor.

    ``ratio_to_floor`` is the maximum error over the maximum predicted 1-sigma floor (``None`` when the
    floor is zero: noiseless data).
    """
    peak = float(np.max(np.abs(err)))
    out: dict[str, float | None] = {"max_abs_mm": peak, "rms_mm": float(np.sqrt(np.mean(err**2)))}
    if floor_mm is not None:
        out["ratio_to_floor"] = peak / floor_mm if floor_mm > 0 else None
    return out


def _h_key(h: float) -> str:
    return f"{h:g}"


def identification_summary(ident: LinearIdentification, truth: FloatArray | None) -> dict[str, object]:
    """JSON-ready identification block: rank, base, combinations, values in display units."""
    lay = ident.layout
    iden = ident.identifiability
    units = lay.display_units
    scale = lay.display_scale()
    identified = {}
    for k, i in enumerate(iden.base):
        identified[lay.names[i]] = {
            "value": float(ident.base_values[k] * scale[i]),
            "std": float(ident.base_std[k] * scale[i]),
            "unit": units[i],
        }
    out: dict[str, object] = {
        "rank": iden.rank,
        "n_parameters": lay.size,
        "base": list(iden.base_names),
        "unidentifiable": list(iden.unidentifiable),
        "combinations": iden.combinations,
        "condition_number": iden.condition_number,
        "sigma0": ident.sigma0,
        "identified": identified,
    }
    if truth is not None:
        tb = true_base_values(ident, truth)
        out["truth"] = {lay.names[i]: float(tb[k] * scale[i]) for k, i in enumerate(iden.base)}
    return out


def study_summary(result: PlanarStudyResult) -> dict[str, object]:
    """The ``summary.json`` block of one scenario (see ``docs/formats.md``)."""
    cfg = result.config
    imp = identification_summary(result.improved, cfg.errors)
    ks_err = np.array([cfg.errors[COMPLETE_LAYOUT.index("q0")], 0.5 * (cfg.errors[7] + cfg.errors[8])])
    cls = identification_summary(result.classical, ks_err)
    summary: dict[str, object] = {
        "mechanism": "planar",
        "seed": cfg.seed,
        "noise": {"mm": cfg.noise_mm, "deg": cfg.noise_deg},
        "configurations": {
            "identification": int(joint_grid(*cfg.q_range_deg, cfg.step_deg).size),
            "step_deg": cfg.step_deg,
            "q_range_deg": list(cfg.q_range_deg),
            "h_identification_mm": cfg.h_identification,
            "evaluation": int(result.q_eval.size),
            "eval_step_deg": cfg.eval_step_deg,
        },
        "true_errors": dict(
            zip(COMPLETE_LAYOUT.names, map(float, COMPLETE_LAYOUT.to_display(cfg.errors)), strict=True)
        ),
    }
    summary.update({k: imp[k] for k in ("rank", "base", "combinations", "identified", "truth")})
    summary["improved_identification"] = {
        k: imp[k] for k in ("unidentifiable", "condition_number", "sigma0", "n_parameters")
    }
    summary["classical_identification"] = cls
    nl = result.nonlinear
    summary["nonlinear_identification"] = nonlinear_summary(nl)
    summary["compensation"] = result.compensation
    floor_max = {h: float(np.max(f)) for h, f in result.floor.items()}
    summary["floor_mm"] = {_h_key(h): v for h, v in floor_max.items()}
    summary["crb_mm"] = {_h_key(h): float(np.max(f)) for h, f in result.crb.items()}
    summary["evaluation"] = {
        _h_key(h): {s: error_stats(e, floor_max[h]) for s, e in per.items()}
        for h, per in result.errors.items()
    }
    return summary


def nonlinear_summary(nl: NonlinearIdentification) -> dict[str, object]:
    """JSON block of a nonlinear identification: free set, values, convergence."""
    lay = nl.layout
    scale = lay.display_scale()
    conv = nl.convergence
    return {
        "method": "nonlinear",
        "n_free": nl.identifiability.rank,
        "free": list(nl.identifiability.base_names),
        "held": list(nl.identifiability.unidentifiable),
        "identified": {
            lay.names[i]: {
                "value": float(nl.base_values[k] * scale[i]),
                "std": float(nl.base_std[k] * scale[i]),
                "unit": lay.display_units[i],
            }
            for k, i in enumerate(nl.identifiability.base)
        },
        "sigma0": nl.sigma0,
        "convergence": None if conv is None else conv.as_dict(),
    }


def monte_carlo_floor(
    config: PlanarStudyConfig, draws: int, h: float, seed: int = 1
) -> tuple[FloatArray, FloatArray]:
    """Spread of the nonlinear strategy's TCP error over noise draws, beside the predicted floor.

    The real mechanism, the configurations and the evaluation targets are those of ``config``; only the
    measurement noise is drawn again ``draws`` times (seeded by ``seed``). Each draw is identified
    (first order, then nonlinear) and compensated exactly at tool ``h``.

    Returns
    -------
    errors : ndarray, shape (draws, K)
        TCP x error (mm) of each draw at each evaluation target.
    floor : ndarray, shape (K,)
        Predicted 1-sigma TCP error at each target, from the first draw's covariance.
    """
    if draws < 2:
        raise PkmcalError(f"a Monte-Carlo needs at least 2 draws, got {draws}")
    errors = []
    floor: FloatArray = np.zeros(0)
    for k in range(draws):
        cfg = PlanarStudyConfig(
            seed=seed * 1_000_003 + k,
            noise_mm=config.noise_mm,
            noise_deg=config.noise_deg,
            step_deg=config.step_deg,
            q_range_deg=config.q_range_deg,
            eval_step_deg=config.eval_step_deg,
            h_identification=config.h_identification,
            h_evaluation=(h,),
            errors=config.errors,
        )
        result = run_planar_study(cfg)
        errors.append(result.errors[h]["nonlinear"])
        if k == 0:
            floor = result.floor[h]
    return np.array(errors), floor
