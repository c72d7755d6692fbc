"""Manufacturing tolerances: how a Monte-Carlo draw makes a robot (docs/montecarlo-inputs.md).

A tolerance file groups the parameters of the kind's *complete* model
(``pkmcal.robots.as_model(robot, "complete").layout.names``) by name patterns (``fnmatch``: ``l*`` for the
rod lengths, ``beta*`` for the rotary Delta's actuator rotations) and gives each group a distribution and a
size in the group's display unit (mm, deg or 1):

* ``normal``: Gaussian, ``size`` is the standard deviation;
* ``uniform``: uniform on ``[-size, +size]``, ``size`` is the half-width (standard deviation
  ``size / sqrt(3)``).

What no group matches takes the ``[default]`` (a distribution and one size per unit). Without a file the
defaults are those ``pkmcal simulate`` draws (:func:`pkmcal.simulation.random_errors`): normal, 0.3 mm,
0.03 deg, 1e-4.
"""

from __future__ import annotations

import fnmatch
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pkmcal.errors import PkmcalError
from pkmcal.montecarlo.tomlinput import check_keys, number, read_toml, sub_table
from pkmcal.params import FloatArray, ParameterLayout

#: The distributions of a tolerance group.
DISTRIBUTIONS = ("normal", "uniform")
#: Display unit of each internal unit (the unit of a group's ``size``).
DISPLAY_UNIT = {"mm": "mm", "rad": "deg", "1": "1"}
#: The ``[default]`` keys of each internal unit, and their values without a file (``pkmcal simulate``'s).
DEFAULT_KEYS = {"mm": "mm", "rad": "deg", "1": "ratio"}
DEFAULT_SIZES = {"mm": 0.3, "rad": 0.03, "1": 1e-4}
#: Prefix of the tolerance groups' keys in :attr:`pkmcal.montecarlo.record.DrawResult.samples`.
SAMPLE_PREFIX = "tolerance:"


@dataclass(frozen=True)
class ToleranceGroup:
    """One group of parameters with one distribution.

    Attributes
    ----------
    name : str
        The group's name (its table in the file).
    patterns : tuple of str
        ``fnmatch`` patterns on the complete model's parameter names (case-sensitive).
    distribution : {"normal", "uniform"}
    size : float
        Standard deviation (normal) or half-width (uniform), in the display unit of the matched
        parameters (mm, deg or 1), >= 0.
    """

    name: str
    patterns: tuple[str, ...]
    distribution: str
    size: float


@dataclass(frozen=True)
class Tolerances:
    """Tolerance groups and the default for the parameters no group matches.

    Attributes
    ----------
    groups : tuple of ToleranceGroup
    default_distribution : {"normal", "uniform"}
    default_sizes : mapping
        Per internal unit (``"mm"``, ``"rad"``, ``"1"``) the default size in its display unit (mm, deg, 1).
    source : str
        The file read, or ``"defaults"``: named in errors.
    """

    groups: tuple[ToleranceGroup, ...] = ()
    default_distribution: str = "normal"
    default_sizes: Mapping[str, float] = field(default_factory=lambda: dict(DEFAULT_SIZES))
    source: str = "defaults"

    def resolve(self, layout: ParameterLayout) -> ResolvedTolerances:
        """The distribution and size of every parameter of ``layout`` (the complete model's).

        Raises
        ------
        PkmcalError
            For a pattern that matches no parameter, a parameter matched by two groups, or a group whose
            parameters have different display units (its size would mean two things).
        """
        n = layout.size
        owner = np.full(n, -1)
        for g, group in enumerate(self.groups):
            for pattern in group.patterns:
                hits = [j for j, name in enumerate(layout.names) if fnmatch.fnmatchcase(name, pattern)]
                if not hits:
                    raise PkmcalError(
                        f"{self.source}: groups.{group.name}.match: pattern {pattern!r} matches no parameter "
                        f"of the complete model (its parameters: {', '.join(layout.names)})"
                    )
                for j in hits:
                    if owner[j] not in (-1, g):
                        raise PkmcalError(
                            f"{self.source}: parameter {layout.names[j]!r} is matched by two groups, "
                            f"{self.groups[owner[j]].name!r} and {group.name!r}: each parameter needs one"
                        )
                    owner[j] = g
            units = {layout.units[j] for j in np.nonzero(owner == g)[0]}
            if len(units) > 1:
                shown = ", ".join(sorted(DISPLAY_UNIT[u] for u in units))
                raise PkmcalError(
                    f"{self.source}: groups.{group.name} matches parameters in different units ({shown}): "
                    "a group's size is in one unit, split it"
                )
        names: list[str] = [g.name for g in self.groups]
        group_of = owner.copy()
        uniform = np.zeros(n, dtype=bool)
        size = np.zeros(n)
        scale = layout.display_scale()
        for j in range(n):
            unit = layout.units[j]
            if owner[j] >= 0:
                group = self.groups[owner[j]]
                dist, s = group.distribution, group.size
            else:
                label = f"default ({DISPLAY_UNIT[unit]})"
                if label not in names:
                    names.append(label)
                group_of[j] = names.index(label)
                dist, s = self.default_distribution, self.default_sizes[unit]
            uniform[j] = dist == "uniform"
            size[j] = s / scale[j]
        return ResolvedTolerances(
            layout=layout,
            group_names=tuple(names),
            group_of=group_of,
            uniform=uniform,
            size=size,
        )

    def describe(self) -> dict[str, Any]:
        """JSON-able form (for ``summary.json``)."""
        return {
            "source": self.source,
            "default": {
                "distribution": self.default_distribution,
                **{DEFAULT_KEYS[u]: v for u, v in self.default_sizes.items()},
            },
            "groups": {
                g.name: {"match": list(g.patterns), "distribution": g.distribution, "size": g.size}
                for g in self.groups
            },
        }


@dataclass(frozen=True)
class ResolvedTolerances:
    """Per parameter of a layout: its group, distribution and size (internal units).

    Attributes
    ----------
    layout : ParameterLayout
    group_names : tuple of str
        The groups that hold at least one parameter: the file's, then ``default (mm)``, ``default (deg)``,
        ``default (1)`` for the units the default covers.
    group_of : ndarray of int, shape (n,)
        Index into ``group_names`` of each parameter.
    uniform : ndarray of bool, shape (n,)
        Uniform (else normal) distribution.
    size : ndarray, shape (n,)
        Standard deviation (normal) or half-width (uniform), internal units (mm, rad, 1).
    """

    layout: ParameterLayout
    group_names: tuple[str, ...]
    group_of: np.ndarray
    uniform: np.ndarray
    size: FloatArray

    @property
    def std(self) -> FloatArray:
        """Standard deviation of each parameter (internal units): ``size``, or ``size / sqrt(3)``."""
        out: FloatArray = np.where(self.uniform, self.size / math.sqrt(3.0), self.size)
        return out

    @property
    def sample_names(self) -> tuple[str, ...]:
        """Keys of the groups' RMS in ``DrawResult.samples``: ``tolerance:<group>``."""
        return tuple(SAMPLE_PREFIX + g for g in self.group_names)

    def draw(self, rng: np.random.Generator) -> FloatArray:
        """One robot's errors, shape (n,), internal units.

        The random numbers, in order: ``rng.standard_normal(n)`` then ``rng.uniform(-1, 1, n)``, both in
        layout order, whatever the groups (parameter ``j`` takes the one of its distribution).
        """
        n = self.layout.size
        z = rng.standard_normal(n)
        u = rng.uniform(-1.0, 1.0, n)
        out: FloatArray = np.where(self.uniform, u, z) * self.size
        return out

    def samples(self, dk: FloatArray) -> dict[str, float]:
        """RMS of the drawn errors ``dk`` of each group, in the group's display unit."""
        shown = dk * self.layout.display_scale()
        return {
            SAMPLE_PREFIX + name: float(np.sqrt(np.mean(shown[self.group_of == g] ** 2)))
            for g, name in enumerate(self.group_names)
        }


def default_tolerances() -> Tolerances:
    """The tolerances without a file: normal, 0.3 mm, 0.03 deg, 1e-4 (``pkmcal simulate``'s)."""
    return Tolerances()


def load_tolerances(path: str | Path | None) -> Tolerances:
    """Read a tolerance file (TOML, docs/montecarlo-inputs.md); the defaults for ``None``.

    Raises
    ------
    PkmcalError
        Naming the file, the key, the value and what was expected: an unknown key, a distribution other
        than normal or uniform, a size that is not a number >= 0, a group without patterns.
        Patterns are checked against a robot's parameters by :meth:`Tolerances.resolve`.
    """
    if path is None:
        return default_tolerances()
    src = str(path)
    data = read_toml(path, "tolerance")
    check_keys(data, {"default", "groups"}, src, "")
    d = sub_table(data, "default", src)
    check_keys(d, {"distribution", *DEFAULT_KEYS.values()}, src, "default")
    default_dist = _distribution(d, src, "default")
    sizes = {
        unit: number(
            d, key, src, "default", default=DEFAULT_SIZES[unit], minimum=0.0, unit=DISPLAY_UNIT[unit]
        )
        for unit, key in DEFAULT_KEYS.items()
    }
    groups: list[ToleranceGroup] = []
    for name, table in sub_table(data, "groups", src).items():
        where = f"groups.{name}"
        if not isinstance(table, Mapping):
            raise PkmcalError(f"{src}: {where} must be a table (match, distribution, size), got {table!r}")
        check_keys(table, {"match", "distribution", "size"}, src, where)
        if "match" not in table:
            raise PkmcalError(f"{src}: {where} needs match, a name pattern or a list of them (e.g. 'l*')")
        raw = table["match"]
        pats = [raw] if isinstance(raw, str) else raw
        if not isinstance(pats, list) or not pats or not all(isinstance(p, str) and p for p in pats):
            raise PkmcalError(
                f"{src}: {where}.match must be a name pattern or a non-empty list of them, got {raw!r}"
            )
        if "distribution" not in table:
            raise PkmcalError(f"{src}: {where} needs distribution ({' or '.join(DISTRIBUTIONS)})")
        groups.append(
            ToleranceGroup(
                name=name,
                patterns=tuple(pats),
                distribution=_distribution(table, src, where),
                size=number(table, "size", src, where, minimum=0.0, unit="mm, deg or 1: the group's unit"),
            )
        )
    return Tolerances(
        groups=tuple(groups), default_distribution=default_dist, default_sizes=sizes, source=src
    )


def _distribution(table: Mapping[str, Any], source: str, where: str) -> str:
    v = table.get("distribution", "normal")
    if v not in DISTRIBUTIONS:
        raise PkmcalError(
            f"{source}: {where}.distribution must be one of {', '.join(DISTRIBUTIONS)}, got {v!r}"
        )
    return str(v)


__all__ = [
    "DISTRIBUTIONS",
    "ResolvedTolerances",
    "ToleranceGroup",
    "Tolerances",
    "default_tolerances",
    "load_tolerances",
]
