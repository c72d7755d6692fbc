"""Robot files (TOML): the nominal geometry of a robot and its tool.

```
kind = "delta"
name = "picker 3"    # optional: the robot's name and serial number, for reports
serial = "D-0042"
[geometry]           # mm
base_radius = 200.0
arm_length = 500.0
rod_length = 1105.93
platform_radius = 48.02
rod_spacing = 100.0
tcp = [0.0, 0.0, -100.0]   # tool point in the plate frame
[targets]            # optional: measurement targets on the plate, plate frame, mm
T1 = [60.0, 0.0, -20.0]
[limits]             # optional: joint range (deg), one number for all three joints or a list of 3
q_min_deg = -60.0
q_max_deg = [80.0, 80.0, 80.0]
```

A file may start with a UTF-8 byte order mark. Every length of ``[geometry]`` is in millimetres: a file
whose lengths are all below :data:`METRES_LIKE_MM` looks like metres and is refused, and so is a robot that
cannot be assembled at the reference pose ``q = 0`` (arms horizontal).
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

from pkmcal.errors import PkmcalError
from pkmcal.robots.rotary_delta.classical import (
    LENGTH_FIELDS,
    DeltaGeometry,
)
from pkmcal.robots.rotary_delta.workspace import check_assembly

#: Robot kinds this version reads.
KINDS = ("delta",)

#: Top-level keys of a robot file.
TOP_KEYS = ("kind", "name", "serial", "geometry", "targets", "limits")

#: A robot file whose lengths are all below this (mm) looks like it was written in metres.
METRES_LIKE_MM = 5.0
#: Largest magnitude accepted for a length or a coordinate of a robot file (mm): 1 km.
MAX_ABS_MM = 1e6


def load_robot(path: str | Path) -> DeltaGeometry:
    """Read a robot file.

    Parameters
    ----------
    path : str or Path
        TOML file with ``kind`` and a ``[geometry]`` table (mm), see ``docs/formats.md``.

    Returns
    -------
    DeltaGeometry

    Raises
    ------
    PkmcalError
        Naming the file and the key, for a missing file, a file that is not UTF-8 text, bad TOML, an
        unknown kind, a missing, unknown or non-numeric key, a non-positive length, lengths that look
        like metres, a robot that cannot be assembled at ``q = 0``, or bad ``[limits]``.
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise PkmcalError(f"cannot read robot file {p}: {exc.strerror or exc}") from exc
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise PkmcalError(
            f"robot file {p} is not UTF-8 text (line {line}: byte {raw[exc.start]:#04x}); save it as UTF-8"
        ) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise PkmcalError(f"robot file {p} is not valid TOML: {exc}") from exc
    return robot_from_dict(data, source=str(p))


def robot_from_dict(data: dict[str, Any], source: str = "robot") -> DeltaGeometry:
    """Build the geometry from the parsed robot file ``data`` (see :func:`load_robot`).

    The robot must look like millimetres and be assemblable at ``q = 0`` (see :func:`check_assembly`).
    """
    if not isinstance(data, dict):
        raise PkmcalError(f"{source}: a robot must be a table of keys, got {type(data).__name__}")
    kind = data.get("kind")
    if kind is None:
        raise PkmcalError(f"{source}: missing key 'kind' (expected one of {', '.join(KINDS)})")
    if kind not in KINDS:
        raise PkmcalError(f"{source}: kind = {kind!r} is not supported (expected one of {', '.join(KINDS)})")
    geo = data.get("geometry")
    if not isinstance(geo, dict):
        raise PkmcalError(f"{source}: missing table [geometry]")
    known = {*LENGTH_FIELDS, "tcp"}
    unknown = sorted(set(geo) - known)
    if unknown:
        raise PkmcalError(
            f"{source}: unknown key(s) in [geometry]: {', '.join(unknown)} "
            f"(expected {', '.join(sorted(known))})"
        )
    missing = sorted(known - set(geo))
    if missing:
        raise PkmcalError(f"{source}: missing key(s) in [geometry]: {', '.join(missing)}")
    values: dict[str, Any] = {}
    for name in (*LENGTH_FIELDS, "tcp"):
        v = geo[name]
        if name == "tcp":
            if not (isinstance(v, list) and len(v) == 3 and all(_is_number(c) for c in v)):
                raise PkmcalError(f"{source}: geometry.tcp must be a list of 3 numbers (mm), got {v!r}")
            values[name] = tuple(_plausible(c, "geometry.tcp", source) for c in v)
        else:
            if not _is_number(v):
                raise PkmcalError(f"{source}: geometry.{name} must be a number (mm), got {v!r}")
            values[name] = _plausible(v, f"geometry.{name}", source)
            if values[name] <= 0:
                raise PkmcalError(f"{source}: geometry.{name} must be a positive length in mm, got {v!r}")
    _check_millimetres(values, source)
    targets = data.get("targets", {})
    if not isinstance(targets, dict):
        raise PkmcalError(f"{source}: [targets] must be a table of name = [x, y, z] (mm, plate frame)")
    tlist = []
    for name, v in targets.items():
        if not (isinstance(v, list) and len(v) == 3 and all(_is_number(c) for c in v)):
            raise PkmcalError(
                f"{source}: targets.{name} must be a list of 3 numbers (mm, plate frame), got {v!r}"
            )
        tlist.append((str(name), tuple(_plausible(c, f"targets.{name}", source) for c in v)))
    unknown_top = sorted(set(data) - set(TOP_KEYS))
    if unknown_top:
        raise PkmcalError(
            f"{source}: unknown key(s) {', '.join(unknown_top)} "
            "(expected kind, name, serial, [geometry], [targets], [limits])"
        )
    for key in ("name", "serial"):
        if key in data:
            if not isinstance(data[key], str):
                raise PkmcalError(f"{source}: {key} must be a string (in quotes), got {data[key]!r}")
            values[key] = data[key]
    if "limits" in data:
        values["joint_limits"] = _limits(data["limits"], source)
    values["targets"] = tuple(tlist)
    try:
        geometry = DeltaGeometry(**values)
    except PkmcalError as exc:
        raise PkmcalError(f"{source}: {exc}") from exc
    check_assembly(geometry, source)
    return geometry


def _is_number(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _plausible(v: float, key: str, source: str) -> float:
    """``v`` as a float, or an error for NaN, inf or a magnitude beyond :data:`MAX_ABS_MM`."""
    x = float(v)
    if not math.isfinite(x) or abs(x) > MAX_ABS_MM:
        raise PkmcalError(
            f"{source}: {key} = {v!r} is not a plausible value (a finite number of mm, at most "
            f"{MAX_ABS_MM:g} in magnitude)"
        )
    return x


def _check_millimetres(values: dict[str, Any], source: str) -> None:
    """Refuse a [geometry] whose lengths are all below METRES_LIKE_MM (metres written as mm)."""
    lengths = {k: values[k] for k in LENGTH_FIELDS if _is_number(values.get(k))}
    if len(lengths) == len(LENGTH_FIELDS) and all(0 < v < METRES_LIKE_MM for v in lengths.values()):
        longest = max(lengths, key=lambda k: lengths[k])
        raise PkmcalError(
            f"{source}: every length in [geometry] is below {METRES_LIKE_MM:g} mm (the longest is "
            f"{longest} = {lengths[longest]:g}); robot files are in millimetres: these look like metres, "
            "multiply them (and tcp) by 1000"
        )


def _limits(table: object, source: str) -> tuple[tuple[float, float], ...]:
    """``[limits]`` (deg) as three ``(min, max)`` pairs in rad."""
    if not isinstance(table, dict):
        raise PkmcalError(f"{source}: [limits] must be a table with q_min_deg and q_max_deg (deg)")
    unknown = sorted(set(table) - {"q_min_deg", "q_max_deg"})
    if unknown:
        raise PkmcalError(
            f"{source}: unknown key(s) in [limits]: {', '.join(unknown)} (expected q_min_deg, q_max_deg)"
        )
    bounds = []
    for key in ("q_min_deg", "q_max_deg"):
        if key not in table:
            raise PkmcalError(f"{source}: [limits] needs both q_min_deg and q_max_deg; missing: {key}")
        v = table[key]
        if _is_number(v):
            v = [v, v, v]
        if not (isinstance(v, list) and len(v) == 3 and all(_is_number(c) for c in v)):
            raise PkmcalError(
                f"{source}: limits.{key} must be a number (deg) for all three joints or a list of 3 numbers, "
                f"got {v!r}"
            )
        for i, c in enumerate(v):
            if not math.isfinite(c) or not -180.0 <= c <= 180.0:
                raise PkmcalError(
                    f"{source}: limits.{key} of joint {i + 1} must be a finite angle within -180 to 180 deg, "
                    f"got {c!r}"
                )
        bounds.append([float(c) for c in v])
    for i, (lo, hi) in enumerate(zip(*bounds, strict=True)):
        if not lo < hi:
            raise PkmcalError(
                f"{source}: [limits] of joint {i + 1}: q_min_deg = {lo:g} must be below q_max_deg = {hi:g}"
            )
    return tuple((math.radians(lo), math.radians(hi)) for lo, hi in zip(*bounds, strict=True))


def _degrees(angle: float) -> float:
    """``angle`` (rad) in degrees for a file, 12 significant digits (a limit typed in degrees reads back)."""
    return float(f"{math.degrees(angle):.12g}")


def robot_to_dict(geometry: DeltaGeometry) -> dict[str, Any]:
    """The robot file content of ``geometry`` as a dict.

    ``kind`` and ``geometry``; ``name``, ``serial``, ``targets`` and ``limits`` (deg) only when set.
    """
    g: dict[str, Any] = {k: float(getattr(geometry, k)) for k in LENGTH_FIELDS}
    g["tcp"] = list(geometry.tcp)
    out: dict[str, Any] = {"kind": "delta"}
    for key in ("name", "serial"):
        if getattr(geometry, key):
            out[key] = getattr(geometry, key)
    out["geometry"] = g
    if geometry.targets:
        out["targets"] = {name: list(p) for name, p in geometry.targets}
    if geometry.joint_limits is not None:
        out["limits"] = {
            "q_min_deg": [_degrees(lo) for lo, _ in geometry.joint_limits],
            "q_max_deg": [_degrees(hi) for _, hi in geometry.joint_limits],
        }
    return out


def _toml_string(text: str) -> str:
    """``text`` as a TOML basic string."""
    escaped = text.replace("\\", "\\\\").replace('"', '\\"')
    escaped = "".join(c if c.isprintable() else f"\\U{ord(c):08x}" for c in escaped)
    return f'"{escaped}"'


def robot_to_toml(geometry: DeltaGeometry) -> str:
    """The robot file text of ``geometry``."""
    d = robot_to_dict(geometry)
    g = d["geometry"]
    lines = ['kind = "delta"']
    lines += [f"{key} = {_toml_string(d[key])}" for key in ("name", "serial") if key in d]
    lines += ["", "[geometry]  # mm"]
    lines += [f"{name} = {g[name]!r}" for name in LENGTH_FIELDS]
    lines.append(f"tcp = [{', '.join(repr(float(c)) for c in g['tcp'])}]  # tool point, plate frame")
    if geometry.targets:
        lines += ["", "[targets]  # plate frame, mm"]
        lines += [f"{_key(name)} = [{', '.join(repr(float(c)) for c in p)}]" for name, p in geometry.targets]
    if "limits" in d:
        lines += ["", "[limits]  # joint range, deg"]
        lines += [
            f"{key} = [{', '.join(repr(c) for c in d['limits'][key])}]" for key in ("q_min_deg", "q_max_deg")
        ]
    return "\n".join(lines) + "\n"


def _key(name: str) -> str:
    """``name`` as a TOML key: bare when it can be, quoted otherwise."""
    ok = name and all(c.isascii() and (c.isalnum() or c in "-_") for c in name)
    return name if ok else _toml_string(name)
