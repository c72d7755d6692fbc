"""Robot kinds: the registry.

Each kind is one module (or subpackage) of this package that exports a :class:`~pkmcal.robots.base.Kind`;
it is registered by one line below. The robot file's ``kind`` picks it (:func:`get_kind`). Generic code
imports this registry and :mod:`pkmcal.robots.base`, never a kind's module.
"""

from __future__ import annotations

from pkmcal.errors import PkmcalError
from pkmcal.robots.base import Kind, Pose, Robot, RobotModel

_KINDS: dict[str, Kind] = {}


def register(kind: Kind) -> Kind:
    """Register ``kind`` under its name (once)."""
    if kind.name in _KINDS and _KINDS[kind.name] is not kind:
        raise PkmcalError(f"robot kind {kind.name!r} is registered twice")
    _KINDS[kind.name] = kind
    return kind


def kinds() -> tuple[str, ...]:
    """Names of the registered kinds, in registration order."""
    return tuple(_KINDS)


def get_kind(name: object, source: str = "robot") -> Kind:
    """The kind registered as ``name``, or an error naming ``source`` and the known kinds."""
    if not isinstance(name, str) or name not in _KINDS:
        raise PkmcalError(f"{source}: kind = {name!r} is not supported (expected one of {', '.join(_KINDS)})")
    return _KINDS[name]


def model_of(robot: Robot, model: str = "complete") -> RobotModel:
    """The error model ``model`` of ``robot``'s kind, bound to ``robot``."""
    return get_kind(robot.kind).model(robot, model)


# The kinds: one registration line each.
from pkmcal.robots import rotary_delta  # noqa: E402

register(rotary_delta.KIND)
from pkmcal.robots import linear_delta  # noqa: E402

register(linear_delta.KIND)

__all__ = ["Kind", "Pose", "Robot", "RobotModel", "get_kind", "kinds", "model_of", "register"]
