"""The robot table: a robot file's content as a dict, read and written (no files here).

:func:`robot_from_dict` reads the table a robot file holds (``docs/formats.md``; the file itself is read by
:func:`pkmcal.io.robot_file.load_robot`) and checks it: the generic keys (``kind``, ``name``, ``serial``,
``geometry.tcp``, ``[targets]``, ``[limits]``, ``[firmware]``) here, the rest of ``[geometry]`` by the kind
(:attr:`pkmcal.robots.base.Kind.read_geometry`), which then checks the whole robot
(:attr:`~pkmcal.robots.base.Kind.check_robot`). Every length of ``[geometry]`` is in millimetres: a table
whose lengths are all below :data:`METRES_LIKE_MM` looks like metres and is refused.
:func:`robot_to_dict` and :func:`robot_to_toml` write it back. A calibration record carries this table
(its ``robot`` key), so the identification reads and writes it without the file layer.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from pkmcal.errors import PkmcalError, shown
from pkmcal.params import ParameterLayout
from pkmcal.robots import Kind, Robot, as_robot, get_kind, kinds

#: Top-level keys of a robot file.
TOP_KEYS = ("kind", "name", "serial", "geometry", "targets", "limits", "firmware")

#: A robot file whose lengths are all below this (mm) looks like it was written in metres.
METRES_LIKE_MM = 5.0
#: Largest magnitude accepted for a length or a coordinate of a robot file (mm): 1 km.
MAX_ABS_MM = 1e6
#: Largest magnitude accepted for an angular joint limit (deg).
MAX_ABS_LIMIT_DEG = 180.0


def joint_layout(kind: Kind) -> ParameterLayout:
    """The joints ``q1 .. qn`` of ``kind`` (names, internal units): those of its default model."""
    return next(iter(kind.models.values())).joints


def robot_from_dict(data: Mapping[str, Any], source: str = "robot") -> Robot:
    """Build the robot from the parsed robot file ``data`` (see :func:`load_robot`).

    The kind named by ``data["kind"]`` reads its own ``[geometry]`` keys and checks the robot; the
    lengths must look like millimetres.
    """
    if not isinstance(data, Mapping):
        raise PkmcalError(f"{source}: a robot must be a table of keys, got {type(data).__name__}")
    name = data.get("kind")
    if name is None:
        raise PkmcalError(f"{source}: missing key 'kind' (expected one of {', '.join(kinds())})")
    kind = get_kind(name, source)
    geo = data.get("geometry")
    if not isinstance(geo, dict):
        raise PkmcalError(f"{source}: missing table [geometry]")
    table = {k: v for k, v in geo.items() if k != "tcp"}
    for key, v in table.items():
        if _is_number(v):  # every number of [geometry] is mm, whatever the kind; the kind checks the rest
            _plausible(v, f"geometry.{key}", source)
    try:
        geometry = kind.read_geometry(table, source)
    except PkmcalError as exc:
        hint = _metres_hint(table)
        if hint:
            raise PkmcalError(f"{_sourced(exc, source)} ({hint})") from exc
        raise _sourced(exc, source) from exc
    if "tcp" not in geo:
        raise PkmcalError(f"{source}: missing key(s) in [geometry]: tcp")
    tcp = _point(geo["tcp"], "geometry.tcp", source)
    _check_millimetres(kind.write_geometry(geometry), source)
    targets = data.get("targets", {})
    if not isinstance(targets, dict):
        raise PkmcalError(f"{source}: [targets] must be a table of name = [x, y, z] (mm, plate frame)")
    tlist = tuple(
        (str(key), _point(v, f"targets.{key}", source, "mm, plate frame")) for key, v in targets.items()
    )
    unknown_top = sorted(set(data) - set(TOP_KEYS))
    if unknown_top:
        raise PkmcalError(
            f"{source}: unknown key(s) {', '.join(unknown_top)} "
            "(expected kind, name, serial, [geometry], [targets], [limits], [firmware])"
        )
    text: dict[str, str] = {}
    for key in ("name", "serial"):
        if key in data:
            if not isinstance(data[key], str):
                raise PkmcalError(f"{source}: {key} must be a string (in quotes), got {shown(data[key])}")
            text[key] = data[key]
    limits = _limits(data["limits"], kind, source) if "limits" in data else None
    firmware = _firmware(data["firmware"], kind, source) if "firmware" in data else {}
    try:
        robot = Robot(
            kind=kind.name,
            geometry=geometry,
            tool=tcp,
            targets=tlist,
            name=text.get("name", ""),
            serial=text.get("serial", ""),
            joint_limits=limits,
            firmware=firmware,
        )
        kind.check_robot(robot, source)
    except PkmcalError as exc:
        raise _sourced(exc, source) from exc
    return robot


def _firmware(table: object, kind: Kind, source: str) -> dict[str, Any]:
    """``[firmware]``: ``name`` (one of the kind's firmware), ``q_home_mm`` (the joints at the endstops),
    optional ``step_distance_mm``, then the firmware's settings under its own keys (numbers, strings,
    booleans or lists of numbers). The firmware itself checks its keys where it uses them."""
    if not isinstance(table, Mapping):
        raise PkmcalError(f"{source}: [firmware] must be a table (name, q_home_mm, ...)")
    name = table.get("name")
    if not isinstance(name, str):
        raise PkmcalError(f"{source}: [firmware] needs name = one of {', '.join(kind.firmware) or 'none'}")
    try:
        kind.firmware_named(name)
    except PkmcalError as exc:
        raise _sourced(exc, source) from exc
    for key, v in table.items():
        ok = isinstance(v, str | bool) or _is_number(v)
        ok = ok or (isinstance(v, list) and all(_is_number(c) for c in v))
        if not ok:
            raise PkmcalError(
                f"{source}: firmware.{key} must be a number, a string or a list of numbers, got {shown(v)}"
            )
        if _is_number(v):
            _plausible(float(v), f"firmware.{key}", source)
    for key in ("q_home_mm", "step_distance_mm"):
        if key in table or key == "q_home_mm":
            v = table.get(key)
            if not (
                isinstance(v, list) and len(v) == 3 and all(_is_number(c) and math.isfinite(c) for c in v)
            ):
                raise PkmcalError(
                    f"{source}: firmware.{key} must be a list of 3 numbers (mm), got {shown(v)}"
                )
    return {str(k): (list(v) if isinstance(v, list) else v) for k, v in table.items()}


def _sourced(exc: PkmcalError, source: str) -> PkmcalError:
    """``exc`` if its message names ``source`` already, else the same message prefixed with it."""
    return exc if str(exc).startswith(source) else PkmcalError(f"{source}: {exc}")


def _is_number(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _plausible(v: float, key: str, source: str) -> float:
    """``v`` as a float, or an error for NaN, inf or a magnitude beyond :data:`MAX_ABS_MM`."""
    x = float(v)
    if not math.isfinite(x) or abs(x) > MAX_ABS_MM:
        raise PkmcalError(
            f"{source}: {key} = {shown(v)} is not a plausible value (a finite number of mm, at most "
            f"{MAX_ABS_MM:g} in magnitude)"
        )
    return x


def _point(v: object, key: str, source: str, what: str = "mm") -> tuple[float, float, float]:
    """A list of 3 plausible numbers (mm) as a tuple of floats, or an error naming ``key``."""
    if not (isinstance(v, list) and len(v) == 3 and all(_is_number(c) for c in v)):
        raise PkmcalError(f"{source}: {key} must be a list of 3 numbers ({what}), got {shown(v)}")
    x, y, z = (_plausible(c, key, source) for c in v)
    return (x, y, z)


def _metres_text(lengths: Mapping[str, float]) -> str:
    longest = max(lengths, key=lambda k: lengths[k])
    return (
        f"every length in [geometry] is below {METRES_LIKE_MM:g} mm (the longest is {longest} = "
        f"{lengths[longest]:g}); robot files are in millimetres: these look like metres, multiply them "
        "(and tcp) by 1000"
    )


def _looks_like_metres(lengths: Mapping[str, float]) -> bool:
    return bool(lengths) and all(0 < v < METRES_LIKE_MM for v in lengths.values())


def _check_millimetres(table: Mapping[str, Any], source: str) -> None:
    """Refuse a [geometry] whose lengths are all below METRES_LIKE_MM (metres written as mm)."""
    lengths = {k: float(v) for k, v in table.items() if _is_number(v)}
    if _looks_like_metres(lengths):
        raise PkmcalError(f"{source}: {_metres_text(lengths)}")


def _metres_hint(table: Mapping[str, Any]) -> str:
    """For a [geometry] the kind refused: why, when every value is a number below METRES_LIKE_MM."""
    if not table or not all(_is_number(v) for v in table.values()):
        return ""
    lengths = {k: float(v) for k, v in table.items()}
    return _metres_text(lengths) if _looks_like_metres(lengths) else ""


def _limit_unit(kind: Kind) -> str:
    """The unit of ``kind``'s joint limits in a robot file: ``"deg"`` or ``"mm"``."""
    joints = joint_layout(kind)
    units = set(joints.display_units)
    if len(units) != 1 or units != {kind.joint_display}:
        raise PkmcalError(
            f"the {kind.name} kind's joints ({', '.join(joints.units)}) do not share the unit "
            f"{kind.joint_display!r} its robot files use for [limits]"
        )
    return kind.joint_display


def _count(n: int) -> str:
    return {1: "the joint", 2: "both joints", 3: "all three joints"}.get(n, f"all {n} joints")


def _limits(table: object, kind: Kind, source: str) -> tuple[tuple[float, float], ...]:
    """``[limits]`` (the kind's joint unit: deg or mm) as one ``(min, max)`` per joint, internal units."""
    unit = _limit_unit(kind)
    n = joint_layout(kind).size
    keys = (f"q_min_{unit}", f"q_max_{unit}")
    if not isinstance(table, dict):
        raise PkmcalError(f"{source}: [limits] must be a table with {keys[0]} and {keys[1]} ({unit})")
    unknown = sorted(set(table) - set(keys))
    if unknown:
        others = [k for k in unknown if k.startswith(("q_min_", "q_max_"))]
        hint = f"; the joints of a {kind.name} robot are in {unit}" if others else ""
        raise PkmcalError(
            f"{source}: unknown key(s) in [limits]: {', '.join(unknown)} (expected {', '.join(keys)}){hint}"
        )
    bounds = []
    for key in keys:
        if key not in table:
            raise PkmcalError(f"{source}: [limits] needs both {keys[0]} and {keys[1]}; missing: {key}")
        v = table[key]
        if _is_number(v):
            v = [v] * n
        if not (isinstance(v, list) and len(v) == n and all(_is_number(c) for c in v)):
            raise PkmcalError(
                f"{source}: limits.{key} must be a number ({unit}) for {_count(n)} or a list of {n} numbers, "
                f"got {v!r}"
            )
        for i, c in enumerate(v):
            if unit == "deg" and (not math.isfinite(c) or not -MAX_ABS_LIMIT_DEG <= c <= MAX_ABS_LIMIT_DEG):
                raise PkmcalError(
                    f"{source}: limits.{key} of joint {i + 1} must be a finite angle within "
                    f"-{MAX_ABS_LIMIT_DEG:g} to {MAX_ABS_LIMIT_DEG:g} deg, got {c!r}"
                )
            if not math.isfinite(c) or abs(c) > MAX_ABS_MM:
                raise PkmcalError(
                    f"{source}: limits.{key} of joint {i + 1} must be a finite number of {unit} within "
                    f"-{MAX_ABS_MM:g} to {MAX_ABS_MM:g}, got {c!r}"
                )
        bounds.append([float(c) for c in v])
    for i, (lo, hi) in enumerate(zip(*bounds, strict=True)):
        if not lo < hi:
            raise PkmcalError(
                f"{source}: [limits] of joint {i + 1}: {keys[0]} = {lo:g} must be below {keys[1]} = {hi:g}"
            )
    return tuple((_internal(lo, unit), _internal(hi, unit)) for lo, hi in zip(*bounds, strict=True))


def _internal(value: float, unit: str) -> float:
    """A joint limit of a robot file (deg or mm) in internal units (rad or mm)."""
    return math.radians(value) if unit == "deg" else float(value)


def _display(value: float, unit: str) -> float:
    """A joint limit (internal unit) in the file's unit: an angle in degrees rounded to 12 significant
    digits (a limit typed in degrees reads back), a length as it is."""
    return float(f"{math.degrees(value):.12g}") if unit == "deg" else float(value)


def robot_to_dict(robot: object) -> dict[str, Any]:
    """The robot file content of ``robot`` as a dict.

    Parameters
    ----------
    robot : Robot, or a kind's geometry that carries its tool (a ``DeltaGeometry``)

    Returns
    -------
    dict
        ``kind`` and ``geometry`` (the kind's keys, then ``tcp``); ``name``, ``serial``, ``targets`` and
        ``limits`` (the kind's joint unit) only when set.
    """
    r = as_robot(robot)
    kind = get_kind(r.kind)
    g: dict[str, Any] = dict(kind.write_geometry(r.geometry))
    g["tcp"] = list(r.tool)
    out: dict[str, Any] = {"kind": r.kind}
    for key in ("name", "serial"):
        if getattr(r, key):
            out[key] = getattr(r, key)
    out["geometry"] = g
    if r.targets:
        out["targets"] = {name: list(p) for name, p in r.targets}
    if r.joint_limits is not None:
        unit = _limit_unit(kind)
        out["limits"] = {
            f"q_min_{unit}": [_display(lo, unit) for lo, _ in r.joint_limits],
            f"q_max_{unit}": [_display(hi, unit) for _, hi in r.joint_limits],
        }
    if r.firmware:
        out["firmware"] = {k: (list(v) if isinstance(v, list | tuple) else v) for k, v in r.firmware.items()}
    return out


def _toml_string(text: str) -> str:
    """``text`` as a TOML basic string."""
    escaped = text.replace("\\", "\\\\").replace('"', '\\"')
    escaped = "".join(c if c.isprintable() else f"\\U{ord(c):08x}" for c in escaped)
    return f'"{escaped}"'


def _toml_value(v: object) -> str:
    """A number, a string, a boolean or a list of them as TOML."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float | np.floating | np.integer):
        return repr(float(v)) if isinstance(v, float | np.floating) else repr(int(v))
    if isinstance(v, str):
        return _toml_string(v)
    if isinstance(v, list | tuple):
        return f"[{', '.join(_toml_value(c) for c in v)}]"
    raise PkmcalError(f"cannot write {v!r} ({type(v).__name__}) to a robot file")


def robot_to_toml(robot: object) -> str:
    """The robot file text of ``robot`` (a :class:`Robot` or a kind's geometry that carries its tool)."""
    d = robot_to_dict(robot)
    g = d["geometry"]
    lines = [f"kind = {_toml_string(d['kind'])}"]
    lines += [f"{key} = {_toml_string(d[key])}" for key in ("name", "serial") if key in d]
    lines += ["", "[geometry]  # mm"]
    lines += [f"{name} = {_toml_value(v)}" for name, v in g.items() if name != "tcp"]
    lines.append(f"tcp = [{', '.join(repr(float(c)) for c in g['tcp'])}]  # tool point, plate frame")
    if "targets" in d:
        lines += ["", "[targets]  # plate frame, mm"]
        lines += [
            f"{_key(name)} = [{', '.join(repr(float(c)) for c in p)}]" for name, p in d["targets"].items()
        ]
    if "limits" in d:
        unit = get_kind(d["kind"]).joint_display
        lines += ["", f"[limits]  # joint range, {unit}"]
        lines += [f"{key} = [{', '.join(repr(c) for c in values)}]" for key, values in d["limits"].items()]
    if "firmware" in d:
        lines += ["", "[firmware]  # the firmware the joints are tied to (q_home_mm: joints at the endstops)"]
        lines += [f"{_key(key)} = {_toml_value(v)}" for key, v in d["firmware"].items()]
    return "\n".join(lines) + "\n"


def _key(name: str) -> str:
    """``name`` as a TOML key: bare when it can be, quoted otherwise."""
    ok = name and all(c.isascii() and (c.isalnum() or c in "-_") for c in name)
    return name if ok else _toml_string(name)
