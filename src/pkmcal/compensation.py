"""Generic compensation: the paper's approximated complete inverse position relationship.

Section II-C of the paper, eqs. (29)-(33) and Fig. 2. Any model that implements :class:`CompensableModel`
(the planar mechanism, the Delta robot, ...) is compensated by the same code.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike

from pkmcal.errors import PkmcalError
from pkmcal.params import FloatArray, ParameterLayout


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

    def inverse_simplified(self, x: FloatArray) -> FloatArray:
        """``IPR_S(x, k_S)`` with the nominal simplified parameters, eq. (29); ``(N, n_op) -> (N, n_q)``."""
        ...

    def inverse_jacobian_simplified(self, q: FloatArray) -> FloatArray:
        """``J_S^m(q, k_S)``, ``dq = J_S^m dx``, eq. (32); shape ``(N, n_q, n_op)``."""
        ...

    def sensitivity_complete(self, q: FloatArray) -> FloatArray:
        """``S_C(q, k_C)`` at the nominal geometry, eq. (21); shape ``(N, n_X, n)``."""
        ...


def predicted_pose_error(model: CompensableModel, q: ArrayLike, dk: ArrayLike) -> FloatArray:
    """First-order pose error of the real robot at joints ``q``, eq. (30): ``dX = S_C(q) dk``.

    Parameters
    ----------
    model : CompensableModel
    q : array_like, shape (N, n_q)
        Joint values (rad or mm).
    dk : array_like, shape (n,)
        Complete error vector, identified base values in place and zero elsewhere
        (:meth:`~pkmcal.identification.LinearIdentification.full_vector`), so that ``S_C dk = S_C^b dk^b``.

    Returns
    -------
    dX : ndarray, shape (N, n_X)
    """
    dkv = model.layout.check_vector(dk, "dk")
    S = model.sensitivity_complete(np.asarray(q, dtype=float))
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
    q = model.inverse_simplified(x)
    dX = predicted_pose_error(model, q, dk)
    dx = dX[:, list(model.operational_rows)]
    Jm = model.inverse_jacobian_simplified(q)
    dq = np.einsum("nij,nj->ni", Jm, dx)
    return q - dq
