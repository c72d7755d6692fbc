"""The plan summary file (JSON, ``pkmcal plan``'s ``plan.json``): the only module that knows its keys.

:func:`plan_to_dict` turns a :class:`~pkmcal.planning.summary.PlanSummary` into the JSON-ready dict
``pkmcal plan`` writes (keys in docs/formats.md); :func:`plan_from_dict` turns a parsed file back into a
validated record; :func:`read_plan` does it with a file (``pkmcal identify --plan``).

A summary written by an earlier version may lack keys added since: the reader needs ``measure``,
``poses``, ``sigma`` (``mm``, ``deg``) and ``predicted`` (``tcp_rms_mm``, ``tcp_max_mm`` and ``per_tool``
with its ``rms_mm`` and ``max_mm``), and reads ``None`` (or empty) for the others. Every error names the
source and the key: ``p.json: missing key predicted.tcp_rms_mm (is it the summary pkmcal plan writes?)``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from pkmcal.errors import PkmcalError
from pkmcal.params import FloatArray
from pkmcal.planning.summary import HowManyRow, PlanPrediction, PlanSummary, ToolPrediction

__all__ = ["plan_from_dict", "plan_to_dict", "read_plan"]

#: Keys of the provenance every output file carries (``pkmcal_version``, ``command``, ``created``).
PROVENANCE_KEYS = ("pkmcal_version", "command", "created")


def _rows(q: FloatArray | None) -> list[list[float]] | None:
    return None if q is None else np.asarray(q, dtype=float).tolist()


def plan_to_dict(summary: PlanSummary) -> dict[str, Any]:
    """The JSON-ready dict of ``summary``, in the order ``pkmcal plan`` writes its keys."""
    s = summary
    p = s.predicted
    return {
        "robot": s.robot,
        "kind": s.kind,
        "model": s.model,
        "measure": s.measure,
        "plate_targets": list(s.plate_targets),
        "surface_mm": s.surface_mm,
        "tools_mm": [list(t) for t in s.tools_mm],
        "sigma": {"mm": s.sigma_mm, "deg": s.sigma_deg},
        "criterion": s.criterion,
        "candidates": s.candidates,
        "region_poses": s.region_poses,
        "seed": s.seed,
        "from_calibration": s.from_calibration,
        "target_mm": s.target_mm,
        "line_of_sight": None if s.line_of_sight is None else dict(s.line_of_sight),
        "poses": s.poses,
        "included": s.included,
        "joint_units": list(s.joint_units),
        "joints": _rows(s.joints),
        "included_joints": _rows(s.included_joints),
        "rank": s.rank,
        "n_base": s.n_base,
        "base": list(s.base),
        "rows_per_pose": s.rows_per_pose,
        "min_poses_full_rank": s.min_poses_full_rank,
        "greedy_full_rank_poses": s.greedy_full_rank_poses,
        "predicted": {
            "tcp_rms_mm": p.tcp_rms_mm,
            "tcp_max_mm": p.tcp_max_mm,
            "per_tool": [
                {
                    "tool_mm": list(t.tool_mm),
                    "rms_mm": t.rms_mm,
                    "max_mm": t.max_mm,
                    "unseen_rms_mm": t.unseen_rms_mm,
                }
                for t in p.per_tool
            ],
            "unseen_error_sizes": dict(p.unseen_error_sizes),
        },
        "observability": None if s.observability is None else dict(s.observability),
        "efficiency": None if s.efficiency is None else dict(s.efficiency),
        "path": None if s.path is None else dict(s.path),
        "how_many": [
            {"poses": r.poses, "tcp_rms_mm": r.tcp_rms_mm, "tcp_max_mm": r.tcp_max_mm} for r in s.how_many
        ],
        **dict(s.provenance),
    }


def _get(d: Any, source: str, keys: tuple[str | int, ...]) -> Any:
    v: Any = d
    for k in keys:
        try:
            v = v[k]
        except (KeyError, IndexError, TypeError):
            raise PkmcalError(
                f"{source}: missing key {'.'.join(map(str, keys))} (is it the summary pkmcal plan writes?)"
            ) from None
    return v


def _key(keys: tuple[str | int, ...]) -> str:
    return ".".join(map(str, keys))


def _number(d: Any, source: str, *keys: str | int) -> float:
    v = _get(d, source, keys)
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise PkmcalError(f"{source}: {_key(keys)} must be a finite number, got {v!r}")
    return float(v)


def _optional_number(d: Mapping[str, Any], source: str, key: str) -> float | None:
    return None if d.get(key) is None else _number(d, source, key)


def _count(d: Any, source: str, *keys: str | int) -> int:
    v = _number(d, source, *keys)
    if v != int(v) or v < 0:
        raise PkmcalError(f"{source}: {_key(keys)} must be a whole number >= 0, got {v!r}")
    return int(v)


def _optional_count(d: Mapping[str, Any], source: str, key: str) -> int | None:
    return None if d.get(key) is None else _count(d, source, key)


def _text(d: Mapping[str, Any], source: str, key: str) -> str | None:
    v = d.get(key)
    if v is not None and not isinstance(v, str):
        raise PkmcalError(f"{source}: {key} must be a text, got {v!r}")
    return v


def _texts(d: Mapping[str, Any], source: str, key: str) -> tuple[str, ...]:
    v = d.get(key) or []
    if not isinstance(v, list) or not all(isinstance(t, str) for t in v):
        raise PkmcalError(f"{source}: {key} must be a list of texts, got {v!r}")
    return tuple(v)


def _block(d: Mapping[str, Any], source: str, key: str) -> dict[str, Any] | None:
    v = d.get(key)
    if v is not None and not isinstance(v, Mapping):
        raise PkmcalError(f"{source}: {key} must be a JSON object, got {v!r}")
    return None if v is None else dict(v)


def _joint_rows(d: Mapping[str, Any], source: str, key: str) -> FloatArray | None:
    """Rows of joints (display units), one length each, or ``None`` when the key is absent."""
    if d.get(key) is None:
        return None
    rows = d[key]
    try:
        q = np.array(rows, dtype=float)
    except (TypeError, ValueError):
        q = np.empty(0)
    if not isinstance(rows, list) or (q.ndim != 2 and len(rows) > 0):
        raise PkmcalError(f"{source}: {key} must be rows of numbers, one per joint")
    q = q.reshape(len(rows), -1) if len(rows) else np.zeros((0, 0))
    if not np.all(np.isfinite(q)):
        raise PkmcalError(f"{source}: {key} must be finite numbers")
    return q


def _vector(v: Any, source: str, key: str) -> tuple[float, ...]:
    if not isinstance(v, list) or not all(
        isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) for x in v
    ):
        raise PkmcalError(f"{source}: {key} must be a list of finite numbers (mm), got {v!r}")
    return tuple(float(x) for x in v)


def plan_from_dict(data: object, source: str = "plan summary") -> PlanSummary:
    """The :class:`PlanSummary` of a parsed plan file (``source`` names it in errors).

    Raises
    ------
    PkmcalError
        For anything but a JSON object, a missing required key, or a value of the wrong type, naming
        ``source`` and the key.
    """
    if not isinstance(data, Mapping):
        raise PkmcalError(f"{source}: expected a JSON object (pkmcal plan's summary)")
    d = data
    measure = d.get("measure")
    if not isinstance(measure, str):
        raise PkmcalError(f"{source}: missing key measure (is it the summary pkmcal plan writes?)")
    per_tool_rows = _get(d, source, ("predicted", "per_tool"))
    if not isinstance(per_tool_rows, list) or not per_tool_rows:
        raise PkmcalError(f"{source}: predicted.per_tool must be a non-empty list (one entry per tool)")
    per_tool = []
    for k, row in enumerate(per_tool_rows):
        at = ("predicted", "per_tool", k)
        unseen = row.get("unseen_rms_mm") if isinstance(row, Mapping) else None
        per_tool.append(
            ToolPrediction(
                tool_mm=_vector(row.get("tool_mm", []), source, f"{_key(at)}.tool_mm")
                if isinstance(row, Mapping)
                else (),
                rms_mm=_number(d, source, *at, "rms_mm"),
                max_mm=_number(d, source, *at, "max_mm"),
                unseen_rms_mm=None if unseen is None else _number(d, source, *at, "unseen_rms_mm"),
            )
        )
    sizes = _block(d["predicted"], f"{source} predicted", "unseen_error_sizes") or {}
    predicted = PlanPrediction(
        tcp_rms_mm=_number(d, source, "predicted", "tcp_rms_mm"),
        tcp_max_mm=_number(d, source, "predicted", "tcp_max_mm"),
        per_tool=tuple(per_tool),
        unseen_error_sizes=sizes,
    )
    how_many = []
    rows = d.get("how_many") or []
    if not isinstance(rows, list):
        raise PkmcalError(f"{source}: how_many must be a list, got {rows!r}")
    for k, row in enumerate(rows):
        if not isinstance(row, Mapping):
            raise PkmcalError(f"{source}: how_many[{k}] must be a JSON object, got {row!r}")
        how_many.append(
            HowManyRow(
                poses=_count(d, source, "how_many", k, "poses"),
                tcp_rms_mm=None if row.get("tcp_rms_mm") is None else _number(row, source, "tcp_rms_mm"),
                tcp_max_mm=None if row.get("tcp_max_mm") is None else _number(row, source, "tcp_max_mm"),
            )
        )
    tools = d.get("tools_mm") or []
    if not isinstance(tools, list):
        raise PkmcalError(f"{source}: tools_mm must be a list of tools, got {tools!r}")
    return PlanSummary(
        measure=measure,
        poses=_count(d, source, "poses"),
        sigma_mm=_number(d, source, "sigma", "mm"),
        sigma_deg=_number(d, source, "sigma", "deg"),
        predicted=predicted,
        included=_count(d, source, "included") if "included" in d else 0,
        robot=_text(d, source, "robot"),
        kind=_text(d, source, "kind"),
        model=_text(d, source, "model"),
        plate_targets=_texts(d, source, "plate_targets"),
        surface_mm=_optional_number(d, source, "surface_mm"),
        tools_mm=tuple(_vector(t, source, f"tools_mm[{k}]") for k, t in enumerate(tools)),
        criterion=_text(d, source, "criterion"),
        candidates=_optional_count(d, source, "candidates"),
        region_poses=_optional_count(d, source, "region_poses"),
        seed=None if d.get("seed") is None else int(_number(d, source, "seed")),
        from_calibration=_text(d, source, "from_calibration"),
        target_mm=_optional_number(d, source, "target_mm"),
        line_of_sight=_block(d, source, "line_of_sight"),
        joint_units=_texts(d, source, "joint_units"),
        joints=_joint_rows(d, source, "joints"),
        included_joints=_joint_rows(d, source, "included_joints"),
        rank=_optional_count(d, source, "rank"),
        n_base=_optional_count(d, source, "n_base"),
        base=_texts(d, source, "base"),
        rows_per_pose=_optional_count(d, source, "rows_per_pose"),
        min_poses_full_rank=_optional_count(d, source, "min_poses_full_rank"),
        greedy_full_rank_poses=_optional_count(d, source, "greedy_full_rank_poses"),
        observability=_block(d, source, "observability"),
        efficiency=_block(d, source, "efficiency"),
        path=_block(d, source, "path"),
        how_many=tuple(how_many),
        provenance={k: d[k] for k in PROVENANCE_KEYS if k in d},
    )


def read_plan(path: Path, what: str = "--plan") -> PlanSummary:
    """The plan summary in the file ``path`` (``what`` names the option in errors).

    Raises
    ------
    PkmcalError
        For a file that cannot be read or is not JSON, one that is not a plan summary (no ``predicted``),
        and every error of :func:`plan_from_dict` (naming the file).
    """
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8-sig"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise PkmcalError(f"{what} {path}: not a readable JSON plan summary ({exc})") from None
    if not isinstance(data, dict) or "predicted" not in data:
        raise PkmcalError(f"{what} {path}: not a plan summary (pkmcal plan's .json: no key 'predicted')")
    return plan_from_dict(data, str(path))
