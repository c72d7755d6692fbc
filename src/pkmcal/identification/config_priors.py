"""What the robot file's values are known to: what the data cannot determine keeps them (docs/firmware.md).

A robot file written by ``pkmcal import`` holds the values the printer runs now. A kind may say, per error
model, how well a config knows some of its values (:attr:`pkmcal.robots.base.Kind.config_tolerances`: the
linear Delta's classical rods, made in a jig and measured, to 0.1 mm). The firmware's own calibration never
moves those values from probe heights; the data decide here:

* the data's own standard deviation of each such parameter is computed first, at the nominal robot, with
  every other free parameter free (:func:`data_std`: the Schur complement of the parameter in the
  information matrix of the measurements, priors and fixed values left out);
* a parameter the data determine worse than :data:`HOLD_FACTOR` times its tolerance (or not at all) is
  **held at the config's value** (error 0): the data would move it by less than a fifth of what they
  say, and what they say is then mostly noise or the bed's shape;
* the others are fitted with the tolerance as a **prior** centred on the config's value (a
  pseudo-measurement: the fit weighs the data against what the config knows).

Parameters the user fixed, gave a prior or left out (``--fix``, ``--prior``, ``--only``) are the user's.
Pure computation.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from pkmcal.data import Measurements
from pkmcal.identification.problem import Problem
from pkmcal.robots import get_kind
from pkmcal.robots.base import Robot

__all__ = ["HOLD_FACTOR", "ConfigDecision", "config_decisions", "data_std"]

#: A parameter whose data standard deviation exceeds this multiple of its config tolerance is held: with a
#: prior of that tolerance the fit would move it by less than 1 / (1 + HOLD_FACTOR**2) = 20 % of the data's
#: estimate.
HOLD_FACTOR = 2.0
#: Relative size below which a Schur complement counts as zero (the parameter is not determined).
_RANK_TOL = 1e-10


@dataclass(frozen=True)
class ConfigDecision:
    """What the identification does with one parameter the config knows.

    Attributes
    ----------
    name : str
    tolerance : float
        How well the config knows it (display unit).
    unit : str
        Its display unit.
    data_std : float or None
        The data's own standard deviation of it (display unit; ``None``: not determined at all).
    action : {"held", "prior"}
        Held at the config's value, or fitted with the prior ``0 +- tolerance``.
    """

    name: str
    tolerance: float
    unit: str
    data_std: float | None
    action: str

    @property
    def reason(self) -> str:
        """The decision in words."""
        known = f"{self.tolerance:g} {self.unit}"
        if self.action == "held" and self.data_std is None:
            return (
                f"kept at the config's value: the data do not determine it (the config knows it to {known})"
            )
        seen = f"the data determine it to {self.data_std:.3g} {self.unit}"
        if self.action == "held":
            worse = f"worse than {HOLD_FACTOR:g} x what the config knows ({known})"
            return f"kept at the config's value: {seen}, {worse}"
        return f"fitted with the config's value as a prior (0 +- {known}): {seen}"


def data_std(problem: Problem, indices: Sequence[int], free: Sequence[int]) -> list[float | None]:
    """The data's standard deviation of each parameter of ``indices`` (internal units), the parameters
    ``free`` free too, at the nominal robot; ``None`` for one the data do not determine.

    ``1 / sqrt(S_jj)`` with ``S_jj`` the Schur complement of parameter ``j`` in ``J^T W J`` over the free
    columns (columns scaled to unit length first, so that millimetres and radians mix).
    """
    J = problem.jacobian(np.zeros(problem.layout.size))
    sig, _, obs = problem.rows()
    data_rows = np.asarray(obs) >= 0
    Jw = J[data_rows][:, list(free)] / np.asarray(sig)[data_rows, None]
    norms = np.linalg.norm(Jw, axis=0)
    norms[norms == 0] = 1.0
    Jn = Jw / norms
    out: list[float | None] = []
    for j in indices:
        if j not in free:
            out.append(None)
            continue
        k = list(free).index(j)
        a = Jn[:, k]
        rest = np.delete(Jn, k, axis=1)
        # The part of column j the other free columns cannot explain.
        if rest.shape[1]:
            coef, *_ = np.linalg.lstsq(rest, a, rcond=None)
            a = a - rest @ coef
        s = float(a @ a)
        out.append(None if s <= _RANK_TOL else 1.0 / (np.sqrt(s) * norms[k]))
    return out


def config_decisions(
    robot: Robot,
    measurements: Measurements,
    model: str,
    *,
    sigma_mm: float,
    sigma_rad: float,
    sigma_height_mm: float | None,
    sigma_distance_mm: float | None,
    user_fixed: Mapping[str, float],
    user_priors: Mapping[str, tuple[float, float]],
    only: Sequence[str] | None,
    bed: str = "none",
) -> list[ConfigDecision]:
    """The :class:`ConfigDecision` of every parameter of ``model`` that the kind's config tolerances list
    and the user left to the data (module docstring); empty for a model without tolerances."""
    kind = get_kind(robot.kind)
    tolerances = dict(kind.config_tolerances.get(model, {}))
    if not tolerances:
        return []
    problem = Problem(
        robot=robot,
        measurements=measurements,
        model=model,
        use_orientation=False,
        frame=None,
        estimate_frame=False,
        sigma_mm=sigma_mm,
        sigma_rad=sigma_rad,
        sigma_height_mm=sigma_height_mm,
        sigma_distance_mm=sigma_distance_mm,
        bed=bed,
    )
    lay = problem.layout
    scale = lay.display_scale()
    chosen = set(lay.names) if only is None else set(only) | {n for n in lay.names if n.startswith("bed_")}
    user = set(user_fixed) | set(user_priors)
    mine = [n for n in tolerances if n in lay.names and n in chosen and n not in user]
    free = [j for j, n in enumerate(lay.names) if n in chosen and n not in user_fixed]
    idx = [lay.index(n) for n in mine]
    stds = data_std(problem, idx, free)
    out = []
    for name, j, s in zip(mine, idx, stds, strict=True):
        tol = float(tolerances[name])
        shown = None if s is None else float(s * scale[j])
        action = "held" if shown is None or shown > HOLD_FACTOR * tol else "prior"
        out.append(ConfigDecision(name, tol, lay.display_units[j], shown, action))
    return out
