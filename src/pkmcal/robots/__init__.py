"""Robot kinds: the registry.

Each kind is one module (or subpackage) of this package that exports a :class:`~pkmcal.robots.base.Kind`;
it is registered by one line below. The robot file's ``kind`` picks it (:func:`get_kind`). Generic code
imports this registry and :mod:`pkmcal.robots.base`, never a kind's module.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from typing import Any

from pkmcal.errors import PkmcalError
from pkmcal.robots.base import Kind, Pose, Robot, RobotModel

_KINDS: dict[str, Kind] = {}


def register(kind: Kind, *, firmware: Mapping[str, Any] | None = None) -> Kind:
    """Register ``kind`` under its name (once), with its ``firmware`` when given.

    A kind's firmware package imports the kind's modules, so the kind's module cannot import it to build
    its :class:`Kind`: the registration line attaches it (:attr:`Kind.firmware`).
    """
    if firmware is not None:
        kind = replace(kind, firmware=dict(firmware))
    if kind.name in _KINDS and _KINDS[kind.name] != kind:
        raise PkmcalError(f"robot kind {kind.name!r} is registered twice")
    _KINDS[kind.name] = kind
    return kind


def kinds() -> tuple[str, ...]:
    """Names of the registered kinds, in registration order."""
    return tuple(_KINDS)


def default_kind() -> Kind:
    """The kind of the built-in robot (``simulate`` without ``--robot``): the first registered (the
    rotary Delta of ``examples/irb360.toml``)."""
    return next(iter(_KINDS.values()))


def firmware_kind(name: str) -> Kind:
    """The registered kind whose robots run the firmware ``name`` (``"klipper"``: the linear Delta).

    Raises
    ------
    PkmcalError
        When no kind, or more than one, has a firmware of that name.
    """
    have = [k for k in _KINDS.values() if name in k.firmware]
    if len(have) != 1:
        known = sorted({f for k in _KINDS.values() for f in k.firmware})
        why = "no registered kind runs" if not have else "more than one kind runs"
        raise PkmcalError(f"{why} the firmware {name!r} (firmware: {', '.join(known) or 'none'})")
    return have[0]


def get_kind(name: object, source: str = "robot") -> Kind:
    """The kind registered as ``name``, or an error naming ``source`` and the known kinds."""
    if not isinstance(name, str) or name not in _KINDS:
        raise PkmcalError(f"{source}: kind = {name!r} is not supported (expected one of {', '.join(_KINDS)})")
    return _KINDS[name]


def model_of(robot: Robot, model: str = "complete") -> RobotModel:
    """The error model ``model`` of ``robot``'s kind, bound to ``robot``."""
    return get_kind(robot.kind).model(robot, model)


def as_robot(obj: object) -> Robot:
    """``obj`` as a :class:`Robot`: a Robot, a model's robot, or a kind's geometry that carries its tool.

    Raises
    ------
    PkmcalError
        For anything else, naming what was given.
    """
    if isinstance(obj, Robot):
        return obj
    if isinstance(obj, RobotModel):
        return obj.robot
    for kind in _KINDS.values():
        if kind.robot_of is not None and isinstance(obj, kind.geometry_type):
            return kind.robot_of(obj)
    raise PkmcalError(f"expected a robot (pkmcal.robots.Robot), got {type(obj).__name__}")


def as_model(obj: object, model: str = "complete") -> RobotModel:
    """``obj`` (a :class:`RobotModel`, a :class:`Robot` or a kind's geometry) as the model ``model``."""
    if isinstance(obj, RobotModel) and obj.model == get_kind(obj.kind).model_name(model):
        return obj
    return model_of(as_robot(obj), model)


# The kinds: one registration line each.
from pkmcal.robots import rotary_delta  # noqa: E402

register(rotary_delta.KIND)
from pkmcal.robots import linear_delta  # noqa: E402
from pkmcal.robots.linear_delta.firmware import FIRMWARE  # noqa: E402

register(linear_delta.KIND, firmware=FIRMWARE)

from pkmcal.robots import hexa  # noqa: E402

register(hexa.KIND)
from pkmcal.robots import planar  # noqa: E402

register(planar.KIND)

__all__ = [
    "Kind",
    "Pose",
    "Robot",
    "RobotModel",
    "as_model",
    "as_robot",
    "default_kind",
    "firmware_kind",
    "get_kind",
    "kinds",
    "model_of",
    "register",
]
