"""Reading the Monte-Carlo input files (tolerances, instrument, effects): TOML tables and checked numbers.

Every message names the file, the key (dotted, as in the file), the value and what was expected.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from pkmcal.errors import PkmcalError
from pkmcal.io.files import read_toml

__all__ = ["check_keys", "number", "read_toml", "sub_table", "vector3"]


def check_keys(table: Mapping[str, Any], allowed: set[str], source: str, where: str) -> None:
    """Raise for a key of ``table`` (at ``where``, dotted; ``""`` for the top) not in ``allowed``."""
    unknown = sorted(set(table) - allowed)
    if unknown:
        at = f"[{where}]" if where else "the top level"
        raise PkmcalError(
            f"{source}: unknown key(s) {', '.join(unknown)} in {at} (expected {', '.join(sorted(allowed))})"
        )


def sub_table(table: Mapping[str, Any], key: str, source: str, where: str = "") -> Mapping[str, Any]:
    """``table[key]`` as a table (empty when absent), or an error naming ``where.key``."""
    v = table.get(key, {})
    if not isinstance(v, Mapping):
        raise PkmcalError(f"{source}: {_dotted(where, key)} must be a table, got {v!r}")
    return v


def number(
    table: Mapping[str, Any],
    key: str,
    source: str,
    where: str = "",
    *,
    default: float | None = None,
    minimum: float | None = None,
    positive: bool = False,
    unit: str = "",
) -> float:
    """``table[key]`` as a finite float (``default`` when absent and given), checked against the bounds.

    Raises
    ------
    PkmcalError
        Naming ``source``, the dotted key, the value and what was expected.
    """
    name = _dotted(where, key)
    unit_text = f" ({unit})" if unit else ""
    if key not in table:
        if default is None:
            raise PkmcalError(f"{source}: missing key {name}, a number{unit_text}")
        return default
    v = table[key]
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise PkmcalError(f"{source}: {name} must be a finite number{unit_text}, got {v!r}")
    f = float(v)
    if positive and not f > 0:
        raise PkmcalError(f"{source}: {name} must be > 0{unit_text}, got {v!r}")
    if minimum is not None and f < minimum:
        raise PkmcalError(f"{source}: {name} must be >= {minimum:g}{unit_text}, got {v!r}")
    return f


def vector3(table: Mapping[str, Any], key: str, source: str, where: str = "") -> tuple[float, float, float]:
    """``table[key]`` as three finite numbers (mm)."""
    v = table[key]
    name = _dotted(where, key)
    if (
        not isinstance(v, list)
        or len(v) != 3
        or any(isinstance(c, bool) or not isinstance(c, int | float) or not math.isfinite(c) for c in v)
    ):
        raise PkmcalError(f"{source}: {name} must be 3 finite numbers (mm), got {v!r}")
    return (float(v[0]), float(v[1]), float(v[2]))


def _dotted(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key
