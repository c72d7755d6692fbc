"""Where the rotary Delta works: the pose sampler and the assembly check of a robot file."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from pkmcal.errors import PkmcalError
from pkmcal.params import FloatArray
from pkmcal.robots.rotary_delta import classical as delta_simplified
from pkmcal.robots.rotary_delta.classical import DeltaGeometry, forward_simplified, jacobian_simplified

#: Joint range sampled for poses spread over the workspace (deg).
WORKSPACE_Q_DEG = (-45.0, 30.0)
#: Poses whose simplified Jacobian is worse conditioned than this are not used.
WORKSPACE_COND_MAX = 10.0


def workspace_joints(
    geometry: DeltaGeometry,
    n: int,
    rng: np.random.Generator,
    *,
    progress: Callable[[float], None] | None = None,
) -> FloatArray:
    """``n`` joint configurations spread over the workspace, shape (n, 3) (rad).

    Joints are drawn uniformly in :data:`WORKSPACE_Q_DEG` for each arm; configurations where the simplified
    model has no solution or its Jacobian has a condition number above :data:`WORKSPACE_COND_MAX` (near a
    singularity) are drawn again. Batched: the Jacobians and condition numbers of a whole draw at once.

    Parameters
    ----------
    progress : callable, optional
        Called with the fraction of the ``n`` configurations found so far, in [0, 1].
    """
    if n < 1:
        raise PkmcalError(f"number of poses must be >= 1, got {n}")
    lo, hi = np.radians(WORKSPACE_Q_DEG)
    out = np.empty((0, 3))
    for _ in range(100):
        q = rng.uniform(lo, hi, size=(2 * (n - out.shape[0]) + 8, 3))
        ok = np.zeros(q.shape[0], dtype=bool)
        for a in range(0, q.shape[0], WORKSPACE_BLOCK):
            _mark_well_conditioned(q, geometry, a, min(q.shape[0], a + WORKSPACE_BLOCK), ok)
            if progress is not None:
                progress(min(1.0, (out.shape[0] + int(np.count_nonzero(ok))) / n))
        out = np.concatenate([out, q[ok]])[:n]
        if out.shape[0] == n:
            return out
    raise PkmcalError(
        f"could not find {n} well-conditioned poses in q = {WORKSPACE_Q_DEG} deg for this geometry"
    )


#: Configurations per batch in :func:`workspace_joints`.
WORKSPACE_BLOCK = 8192


def _mark_well_conditioned(q: FloatArray, geometry: DeltaGeometry, a: int, b: int, ok: np.ndarray) -> None:
    """Set ``ok[a:b]`` for the configurations where the simplified model is solvable and well conditioned.

    The batched Jacobian raises for a whole batch when one configuration fails: then the batch is split
    in two, down to that configuration, so a few failures cost a few extra batches.
    """
    try:
        J = delta_simplified.jacobian_simplified(q[a:b], geometry)
    except PkmcalError:
        if b - a == 1:
            ok[a] = False
            return
        mid = (a + b) // 2
        _mark_well_conditioned(q, geometry, a, mid, ok)
        _mark_well_conditioned(q, geometry, mid, b, ok)
        return
    ok[a:b] = np.linalg.cond(J) < WORKSPACE_COND_MAX


def check_assembly(geometry: DeltaGeometry, source: str = "robot") -> None:
    """Refuse a nominal robot that cannot be assembled at the reference pose ``q = 0`` (arms horizontal).

    At ``q = 0`` the arm ends are ``R + L_A`` from the axis of symmetry and the plate's rod ends ``r``:
    the rods reach only when ``L_B > R + L_A - r`` (and the pose must not be singular). A rod length or
    an arm length mistyped (``rod_length = 100``) is blamed on the robot file here rather than on the
    measurements later.

    Raises
    ------
    PkmcalError
        Naming ``source`` and the keys involved.
    """
    g = geometry
    reach = g.base_radius + g.arm_length - g.platform_radius
    try:
        q0 = np.zeros((1, 3))
        forward_simplified(q0, g)
        jacobian_simplified(q0, g)
    except PkmcalError as exc:
        if g.rod_length <= abs(reach):
            why = (
                f"rod_length = {g.rod_length:g} mm is not longer than base_radius + arm_length - "
                f"platform_radius = {reach:g} mm, the horizontal distance the rods must span"
            )
        else:
            why = str(exc)
        raise PkmcalError(
            f"{source}: the robot of [geometry] cannot be assembled at q = 0 (arms horizontal): {why}; "
            "check rod_length, arm_length, base_radius and platform_radius (mm)"
        ) from exc
