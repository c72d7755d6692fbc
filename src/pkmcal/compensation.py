"""Generic compensation: the paper's approximated complete inverse position relationship.

Section II-C of the paper, eqs. (29)-(33) and Fig. 2. Any model that implements :class:`CompensableModel`
(every :class:`pkmcal.robots.base.RobotModel`, and the planar mechanism) is compensated by the same code.
"""

from __future__ import annotations

import time
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike

from pkmcal.errors import PkmcalError
from pkmcal.params import FloatArray, ParameterLayout
from pkmcal.rotations import rotation_matrix, rotation_vector


class CompensableModel(Protocol):
    """What the approximated inverse relationship needs from a model with a fixed nominal geometry and tool.

    Operational coordinates ``x`` have shape ``(N, n_op)``, joints ``q`` shape ``(N, n_q)``, full pose errors
    ``dX`` shape ``(N, n_X)`` and the complete error vector ``dk`` shape ``(n,)`` in the order of ``layout``.
    """

    @property
    def layout(self) -> ParameterLayout:
        """Layout of the complete error vector ``dk_C``."""
        ...

    @property
    def operational_rows(self) -> tuple[int, ...]:
        """Rows of ``dX`` that are the operational coordinates, eq. (31)."""
        ...

    def inverse_nominal(self, x: FloatArray) -> FloatArray:
        """``IPR_S(x, k_S)`` with the nominal simplified parameters, eq. (29); ``(N, n_op) -> (N, n_q)``."""
        ...

    def inverse_jacobian_nominal(self, q: FloatArray) -> FloatArray:
        """``J_S^m(q, k_S)``, ``dq = J_S^m dx``, eq. (32); shape ``(N, n_q, n_op)``."""
        ...

    def sensitivity(self, q: FloatArray, dk: FloatArray | None = None) -> FloatArray:
        """``S_C(q, k_C + dk)``, eq. (21), at the nominal geometry by default; shape ``(N, n_X, n)``."""
        ...

    def forward_operational(self, q: FloatArray, dk: FloatArray | None = None) -> FloatArray:
        """Operational coordinates of the exact model with errors ``dk``; ``(N, n_q) -> (N, n_op)``."""
        ...

    def inverse_joints(
        self, x: FloatArray, dk: FloatArray | None = None, *, q_start: FloatArray | None = None
    ) -> FloatArray:
        """Exact inverse of the model with errors ``dk``, Newton from ``q_start``; ``(N, n_op) -> (N, n_q)``.

        Raises :class:`~pkmcal.errors.PkmcalError` for a target out of reach or a solver that did not
        converge.
        """
        ...


def position_columns(model: CompensableModel) -> list[int]:
    """The operational coordinates that are TCP positions (rows 0-2 of ``X``), by their column: an accuracy
    in mm is over these, never over an angle (the HEXA's rotation vector)."""
    return [k for k, r in enumerate(model.operational_rows) if r < 3]


def rotation_columns(model: CompensableModel) -> list[int]:
    """The operational coordinates that are the plate's rotation vector (rows 3-5 of ``X``, all three or
    none), by their column."""
    cols = [k for k, r in enumerate(model.operational_rows) if r >= 3]
    return cols if len(cols) == 3 else []


def predicted_pose_error(model: CompensableModel, q: ArrayLike, dk: ArrayLike) -> FloatArray:
    """First-order pose error of the real robot at joints ``q``, eq. (30): ``dX = S_C(q) dk``.

    Parameters
    ----------
    model : CompensableModel
    q : array_like, shape (N, n_q)
        Joint values (rad or mm).
    dk : array_like, shape (n,)
        Complete error vector, identified base values in place and zero elsewhere
        (:meth:`~pkmcal.identification.linear.LinearIdentification.full_vector`), so that ``S_C dk = S_C^b
        dk^b``.

    Returns
    -------
    dX : ndarray, shape (N, n_X)
    """
    dkv = model.layout.check_vector(dk, "dk")
    S = model.sensitivity(np.asarray(q, dtype=float))
    return np.einsum("nij,j->ni", S, dkv)


def compensate_approximate(model: CompensableModel, targets: ArrayLike, dk: ArrayLike) -> FloatArray:
    """Corrected joints by the paper's approximated complete inverse relationship, eqs. (29)-(33).

    1. ``q = IPR_S(x, k_S)`` with nominal parameters, eq. (29);
    2. ``dX = S_C^b(q, k_C) dk^b``, eq. (30);
    3. ``dx`` = the operational rows of ``dX``, eq. (31);
    4. ``dq = J_S^m(q, k_S) dx``, eq. (32);
    5. ``q_corrected = q - dq``, eq. (33).

    Parameters
    ----------
    model : CompensableModel
        Nominal geometry and the tool in use now (which may differ from the tool at identification).
    targets : array_like, shape (N, n_op)
        Operational targets (mm).
    dk : array_like, shape (n,)
        Identified complete errors (zero outside the base).

    Returns
    -------
    q_corrected : ndarray, shape (N, n_q)
    """
    x = np.asarray(targets, dtype=float)
    if x.ndim != 2:
        raise PkmcalError(f"targets must have shape (N, n_op), got {x.shape}")
    q = model.inverse_nominal(x)
    dX = predicted_pose_error(model, q, dk)
    dx = dX[:, list(model.operational_rows)]
    Jm = model.inverse_jacobian_nominal(q)
    dq = np.einsum("nij,nj->ni", Jm, dx)
    return q - dq


def compensate_exact(model: CompensableModel, targets: ArrayLike, dk: ArrayLike) -> FloatArray:
    """Corrected joints by the exact complete inverse of the identified model (Newton).

    Starts from the paper's approximation (:func:`compensate_approximate`) and solves the complete
    equations of the robot with errors ``dk`` exactly (to the model's Newton tolerance), so that the
    identified model reaches the target; what is left is the identification error alone.

    Parameters
    ----------
    model : CompensableModel
    targets : array_like, shape (N, n_op)
    dk : array_like, shape (n,)
        Identified errors (complete vector).

    Returns
    -------
    q : ndarray, shape (N, n_q)
    """
    dkv = model.layout.check_vector(dk, "dk")
    x = np.asarray(targets, dtype=float)
    q0 = compensate_approximate(model, x, dkv)
    return model.inverse_joints(x, dkv, q_start=q0)


def tcp_standard_deviation(
    model: CompensableModel, q: ArrayLike, dk: ArrayLike, base: tuple[int, ...], covariance: ArrayLike
) -> FloatArray:
    """Predicted 1-sigma TCP error after compensation, from the covariance of the identified parameters.

    After compensation the TCP error is, to first order, ``S_C,op(q) (dk_true - dk_identified)`` (the
    operational rows), so its covariance is ``S_b C S_b^T`` with ``C = sigma^2 (S^T W S)^-1`` the
    covariance of the identified base. This is the accuracy no method can beat with these data.

    Parameters
    ----------
    model : CompensableModel
        Nominal geometry and the tool at which to predict.
    q : array_like, shape (N, n_q)
        Joints at which the robot is used (the compensated ones).
    dk : array_like, shape (n,)
        Identified errors: where ``S_C`` is evaluated.
    base : tuple of int
        Indices of the identified parameters (the columns ``covariance`` refers to).
    covariance : array_like, shape (b, b)

    Returns
    -------
    sigma : ndarray, shape (N,)
        ``sqrt(trace(S_b C S_b^T))`` over the operational rows that are positions (mm,
        :func:`position_columns`): the standard deviation of the operational coordinate for a 1-dof
        mechanism, the RMS of the TCP position error norm for the Delta and the HEXA (its angles apart).
    """
    S = model.sensitivity(np.asarray(q, dtype=float), model.layout.check_vector(dk, "dk"))
    rows = [model.operational_rows[k] for k in position_columns(model)]
    Sb = S[:, rows, :][:, :, list(base)]
    C = np.asarray(covariance, dtype=float)
    var = np.einsum("nij,jk,nik->n", Sb, C, Sb)
    return np.sqrt(np.maximum(var, 0.0))


def compensation_accuracy(model: CompensableModel, targets: ArrayLike, dk: ArrayLike) -> dict[str, object]:
    """Accuracy and cost of the approximated and the exact compensation against the identified model.

    The error is that of the identified model itself (its exact forward model with errors ``dk``) at the
    joints each method returns, so only the approximation shows, not the identification error. The cost is
    the wall-clock time of one batched call over all targets, per target (indicative: benchmarks under
    ``bench/`` measure it properly).

    Returns
    -------
    dict
        ``{"approx": {...}, "exact": {...}}`` with ``model_error_max_mm``, ``model_error_rms_mm`` (the TCP's
        position) and ``microseconds_per_target``; for targets with the plate's orientation (the HEXA)
        also ``model_error_max_deg`` and ``model_error_rms_deg``, the angle between the orientation reached
        and the target's.
    """
    x = np.asarray(targets, dtype=float)
    dkv = model.layout.check_vector(dk, "dk")
    out: dict[str, object] = {}
    for name, method in (("approx", compensate_approximate), ("exact", compensate_exact)):
        t0 = time.perf_counter()
        q = method(model, x, dkv)
        seconds = time.perf_counter() - t0
        pos = position_columns(model)
        reached = model.forward_operational(q, dkv)
        err = np.linalg.norm((reached - x)[:, pos], axis=-1)
        block: dict[str, float] = {
            "model_error_max_mm": float(np.max(err)),
            "model_error_rms_mm": float(np.sqrt(np.mean(err**2))),
            "microseconds_per_target": 1e6 * seconds / x.shape[0],
        }
        rot = rotation_columns(model)
        if rot:
            # The angle between the orientation reached and the target's (not a difference of vectors).
            turn = rotation_matrix(reached[:, rot]) @ np.swapaxes(rotation_matrix(x[:, rot]), -1, -2)
            angle = np.degrees(np.linalg.norm(rotation_vector(turn), axis=-1))
            block["model_error_max_deg"] = float(np.max(angle))
            block["model_error_rms_deg"] = float(np.sqrt(np.mean(angle**2)))
        out[name] = block
    return out
