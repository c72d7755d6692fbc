"""Robot files (TOML): the nominal geometry of a robot and its tool.

```
kind = "delta"
[geometry]           # mm
base_radius = 200.0
arm_length = 500.0
rod_length = 1105.93
platform_radius = 48.02
rod_spacing = 100.0
tcp = [0.0, 0.0, -100.0]   # tool point in the plate frame
[targets]            # optional: measurement targets on the plate, plate frame, mm
T1 = [60.0, 0.0, -20.0]
```
"""

from __future__ import annotations

import tomllib
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

from pkmcal.delta_simplified import DeltaGeometry
from pkmcal.errors import PkmcalError

#: Robot kinds this version reads.
KINDS = ("delta",)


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
        Naming the file and the key, for a missing file, bad TOML, an unknown kind, a missing, unknown
        or non-numeric key, or a non-positive length.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise PkmcalError(f"cannot read robot file {p}: {exc.strerror or exc}") from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise PkmcalError(f"robot file {p} is not valid TOML: {exc}") from exc
    return robot_from_dict(data, source=str(p))


def robot_from_dict(data: dict[str, Any], source: str = "robot") -> DeltaGeometry:
    """Build the geometry from the parsed robot file ``data`` (see :func:`load_robot`)."""
    kind = data.get("kind")
    if kind is None:
        raise PkmcalError(f"{source}: missing key 'kind' (expected one of {', '.join(KINDS)})")
    if kind not in KINDS:
        raise PkmcalError(f"{source}: kind = {kind!r} is not supported (expected one of {', '.join(KINDS)})")
    geo = data.get("geometry")
    if not isinstance(geo, dict):
        raise PkmcalError(f"{source}: missing table [geometry]")
    known = {f.name for f in fields(DeltaGeometry)} - {"targets"}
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
    for name in known:
        v = geo[name]
        if name == "tcp":
            if not (isinstance(v, list) and len(v) == 3 and all(_is_number(c) for c in v)):
                raise PkmcalError(f"{source}: geometry.tcp must be a list of 3 numbers (mm), got {v!r}")
            values[name] = tuple(float(c) for c in v)
        else:
            if not _is_number(v):
                raise PkmcalError(f"{source}: geometry.{name} must be a number (mm), got {v!r}")
            values[name] = float(v)
    targets = data.get("targets", {})
    if not isinstance(targets, dict):
        raise PkmcalError(f"{source}: [targets] must be a table of name = [x, y, z] (mm, plate frame)")
    tlist = []
    for name, v in targets.items():
        if not (isinstance(v, list) and len(v) == 3 and all(_is_number(c) for c in v)):
            raise PkmcalError(
                f"{source}: targets.{name} must be a list of 3 numbers (mm, plate frame), got {v!r}"
            )
        tlist.append((str(name), (float(v[0]), float(v[1]), float(v[2]))))
    unknown_top = sorted(set(data) - {"kind", "geometry", "targets"})
    if unknown_top:
        raise PkmcalError(
            f"{source}: unknown key(s) {', '.join(unknown_top)} (expected kind, [geometry], [targets])"
        )
    values["targets"] = tuple(tlist)
    try:
        return DeltaGeometry(**values)
    except PkmcalError as exc:
        raise PkmcalError(f"{source}: {exc}") from exc


def _is_number(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def robot_to_dict(geometry: DeltaGeometry) -> dict[str, Any]:
    """The robot file content of ``geometry`` as a dict (``kind`` and ``geometry``)."""
    g = asdict(geometry)
    g["tcp"] = list(geometry.tcp)
    del g["targets"]
    out: dict[str, Any] = {"kind": "delta", "geometry": g}
    if geometry.targets:
        out["targets"] = {name: list(p) for name, p in geometry.targets}
    return out


def robot_to_toml(geometry: DeltaGeometry) -> str:
    """The robot file text of ``geometry``."""
    g = robot_to_dict(geometry)["geometry"]
    lines = ['kind = "delta"', "", "[geometry]  # mm"]
    for f in fields(DeltaGeometry):
        if f.name == "tcp":
            lines.append(f"tcp = [{', '.join(repr(float(c)) for c in g['tcp'])}]  # tool point, plate frame")
        elif f.name != "targets":
            lines.append(f"{f.name} = {float(g[f.name])!r}")
    if geometry.targets:
        lines += ["", "[targets]  # plate frame, mm"]
        lines += [f"{name} = [{', '.join(repr(float(c)) for c in p)}]" for name, p in geometry.targets]
    return "\n".join(lines) + "\n"
