"""Validation of an identification on observations not used to fit it (k-fold or hold-out).

Part of :func:`pkmcal.identification.workflow.identify` (``--validate``). Pure computation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from pkmcal.data import Measurements
from pkmcal.errors import PkmcalError, shown
from pkmcal.identification.problem import (
    DISTANCE_UNIT,
    HEIGHT_UNIT,
)
from pkmcal.identification.result import (
    ValidationPoints,
    ValidationResult,
    ValidationScores,
)
from pkmcal.identification.stages import FIT_SHARE, Fit, Spec, build_problem, solve
from pkmcal.params import FloatArray

#: What the validation's ``poses_used`` says (the training and the scored poses).
POSES_USED = "trained on the poses of the fit, scored on the poses not flagged as outliers"


@dataclass(frozen=True)
class Validation:
    """How to validate on poses not used for identification: ``("kfold", k)`` or ``("holdout", fraction)``."""

    kind: Literal["kfold", "holdout", "none"] = "kfold"
    value: float = 5

    @classmethod
    def parse(cls, text: str) -> Validation:
        """``"kfold:5"``, ``"holdout:0.2"`` or ``"none"``."""
        t = text.strip().lower()
        if t == "none":
            return cls("none", 0)
        kind, _, val = t.partition(":")
        try:
            v = float(val)
        except ValueError:
            v = float("nan")
        if kind == "kfold" and math.isfinite(v) and v == int(v) and v >= 2:
            return cls("kfold", int(v))
        if kind == "holdout" and 0 < v < 1:
            return cls("holdout", v)
        raise PkmcalError(
            f"validation must be kfold:K (K >= 2), holdout:F (0 < F < 1) or none, got {shown(text)}"
        )


def run_validation(
    spec: Spec,
    m: Measurements,
    val: Validation,
    loss: str,
    whole: Fit,
    train_pool: np.ndarray,
    test_pool: np.ndarray,
) -> ValidationResult:
    """Cross-validation: identify without some poses, predict their measured points, compare.

    The poses are split into folds (seeded); each fold is identified on the poses of ``train_pool`` outside
    it, and scored on its poses that are in ``test_pool``. Each training fold is fitted from scratch to
    first order and, for the nonlinear method, from the solution on all poses (``whole``) to the exact
    optimum of the fold's own data.
    """
    if val.kind == "none":
        return ValidationResult.not_run()
    n = m.n_observations
    order = np.random.default_rng(0).permutation(n)
    if val.kind == "kfold" and int(val.value) > n:  # some folds would be empty (and 1e20 of them endless)
        return ValidationResult.skipped(
            val.kind, val.value, f"too few {_observation_noun(m)} ({n}) for this validation"
        )
    if val.kind == "kfold":
        folds = [order[f :: int(val.value)] for f in range(int(val.value))]
    else:
        folds = [order[: max(1, round(val.value * n))]]
    in_test = np.isin(np.arange(n), test_pool)
    in_train = np.isin(np.arange(n), train_pool)
    pairs = []
    for f in folds:
        held = np.isin(np.arange(n), f)
        pairs.append((np.nonzero(in_train & ~held)[0], np.nonzero(in_test & held)[0]))
    if any(tr.size == 0 or te.size == 0 for tr, te in pairs):
        return ValidationResult.skipped(
            val.kind, val.value, f"too few {_observation_noun(m)} ({n}) for this validation"
        )
    achieved: list[FloatArray] = []
    model_var: list[FloatArray] = []
    noise_var: list[FloatArray] = []
    labels: list[str] = []
    share = (1.0 - FIT_SHARE) / len(pairs)
    for k, (train, test) in enumerate(pairs):
        fold_spec = spec.in_span(FIT_SHARE + k * share, FIT_SHARE + (k + 1) * share)
        try:
            fit = solve(fold_spec, m.select(train), loss=loss, warm=whole)
        except PkmcalError as exc:
            return ValidationResult.skipped(
                val.kind, val.value, f"a training fold could not be identified: {exc}"
            )
        tm = m.select(test)
        tp, _, _ = build_problem(spec, tm)
        theta = fit.theta_for(tp)
        pose, _, _, _ = tp.point_rows()
        npts = pose.size
        sig, units, owner = tp.rows()
        touch = np.nonzero(np.isin(np.asarray(units), (HEIGHT_UNIT, DISTANCE_UNIT)))[0]
        residual = tp.residual(theta)
        tm_labels = tm.observation_labels
        achieved.append(np.linalg.norm(residual[: 3 * npts].reshape(npts, 3), axis=1))
        achieved.append(np.abs(residual[touch]))
        labels += [tm_labels[int(k)] for k in pose] + [tm_labels[int(k)] for k in owner[touch]]
        base, cov = fit.final.floor_parameters()
        Jall = tp.jacobian(theta)[:, list(fit.allowed)][:, list(base)]
        J = Jall[: 3 * npts].reshape(npts, 3, Jall.shape[1])
        floor2 = np.maximum(np.einsum("pij,jk,pik->p", J, cov, J), 0.0)
        Jt = Jall[touch]
        floor2_t = np.maximum(np.einsum("pj,jk,pk->p", Jt, cov, Jt), 0.0)
        model_var.append(floor2)
        model_var.append(floor2_t)
        noise_var.append(np.full(npts, 3 * spec.sigma_mm**2))
        noise_var.append(sig[touch] ** 2)
    res_all = np.concatenate(achieved)
    floor = np.sqrt(np.concatenate(model_var))
    pred = np.sqrt(np.concatenate(noise_var) + floor**2)
    scores = ValidationScores(
        folds=len(folds),
        points=int(res_all.size),
        achieved_rms_mm=float(np.sqrt(np.mean(res_all**2))),
        achieved_max_mm=float(np.max(res_all)),
        predicted_rms_mm=float(np.sqrt(np.mean(pred**2))),
        floor_rms_mm=float(np.sqrt(np.mean(floor**2))),
        ratio=float(np.sqrt(np.mean(res_all**2)) / np.sqrt(np.mean(pred**2))),
        note="achieved: distance between each held-out measured point and the identified model's "
        "prediction; predicted: sqrt(3 sigma^2 + floor^2) (measurement noise plus model uncertainty)"
        + (
            "; a held-out height or distance: |measured - predicted|, predicted sqrt(sigma^2 + floor^2) "
            "with its own sigma"
            if m.heights is not None or m.distances is not None
            else ""
        ),
        per_point=ValidationPoints(poses=tuple(labels), achieved_mm=res_all, predicted_mm=pred),
    )
    return ValidationResult.scored(val.kind, val.value, scores)


def _observation_noun(m: Measurements) -> str:
    """``"poses"`` for poses alone, else ``"observations"`` (poses, heights, distances)."""
    return "poses" if m.heights is None and m.distances is None else "observations"
