"""The calibration file (JSON): the only module that knows its keys.

:func:`read_calibration` turns the parsed JSON object of a file into a validated
:class:`~pkmcal.identification.result.CalibrationRecord`; :func:`write_calibration` turns a record into the
JSON-ready dict ``pkmcal identify`` writes (keys in ``docs/formats.md``). :func:`read_identified_model` reads
only what compensation needs, from a full file or a minimal one (``model``, ``robot``, ``parameters`` with
name, value and unit). :func:`load_calibration` and :func:`save_calibration` do the same with files.

Format versions (``format_version``; ``docs/formats.md``, "Calibration file format versions"): a file without
the key is version 1, the format ``identify`` has written from the start, keys added since included (they are
optional here: a file written before one of them was added reads with ``None`` in its place). The writer
writes :data:`FORMAT_VERSION`. A file of a newer version is refused with a message naming both versions.

Unknown keys (a newer pkmcal of the same format version may add keys that older readers can ignore) are
kept, at any depth, in :attr:`CalibrationRecord.unknown_keys` by their path, and written back unchanged:
``write_calibration(read_calibration(d)) == d`` for every file the current ``identify`` writes (with
``format_version`` added to a file that had none).

Every error names the source (``"calibration"``, or ``"calibration file c.json"``), the key
(``parameters[3].unit``, ``validation.per_point``) and what was expected:
``calibration file c.json rank: expected a whole number, got the text '42'``.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Callable, Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from pkmcal.errors import PkmcalError, shown
from pkmcal.identification.calibration import Calibration, calibration_from_model
from pkmcal.identification.nonlinear import Convergence
from pkmcal.identification.registration import (
    COVARIANCE_UNITS,
    RegistrationCovariance,
    registration_info,
)
from pkmcal.identification.result import (
    VALIDATION_KINDS,
    BedEstimate,
    CalibrationRecord,
    CalibrationWarning,
    CovarianceEstimate,
    FitOptions,
    FlaggedPose,
    FrameEstimate,
    IdentifiabilitySummary,
    IdentifiedModel,
    MeasurementSummary,
    NonlinearFit,
    OutlierCheck,
    ParameterEstimate,
    ParameterPrior,
    PlanComparison,
    PoseResiduals,
    Provenance,
    RegistrationRecord,
    Residuals,
    ResidualStatistics,
    StatedNoise,
    ValidationPoints,
    ValidationResult,
    ValidationScores,
)

__all__ = [
    "FORMAT_VERSION",
    "REQUIRED_KEYS",
    "calibration_from_dict",
    "calibration_info",
    "load_calibration",
    "read_calibration",
    "read_calibration_json",
    "read_identified_model",
    "save_calibration",
    "write_calibration",
    "write_part",
]

#: The format version this module writes, and the newest it reads.
FORMAT_VERSION = 1
#: Keys every calibration file has (``identify`` has written them from the start).
REQUIRED_KEYS: tuple[str, ...] = (
    "model", "method", "position_only", "measured", "frame", "n_poses", "n_equations", "rank",
    "n_parameters", "parameters", "base", "unidentifiable", "no_effect", "poorly_determined", "combinations",
    "condition_number", "observability_index", "fixed", "priors", "only", "sigma", "sigma0", "residuals",
    "pose_residuals", "covariance", "measurements", "outliers", "validation",
)  # fmt: skip
#: The six frame parameters of a registration's covariance, in order (units :data:`COVARIANCE_UNITS`).
REGISTRATION_PARAMETERS = ("frame_rx", "frame_ry", "frame_rz", "frame_x", "frame_y", "frame_z")

Path_ = tuple[str | int, ...]
T = TypeVar("T")
_ABSENT = object()


# ------------------------------------------------------------------------------------------------ reading
def _where(path: Path_) -> str:
    text = ""
    for p in path:
        text += f"[{p}]" if isinstance(p, int) else (f".{p}" if text else p)
    return text


def _json_type(value: object) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return f"{str(value).lower()} (a boolean)"
    if isinstance(value, Mapping):
        return "an object"
    if isinstance(value, list):
        return "a list"
    if isinstance(value, str):
        return f"the text {shown(value)}"
    return repr(value)


def _is_number(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


class _SourcedError(PkmcalError):
    """An error of the read whose message names the source already (turned into a plain
    :class:`PkmcalError` by :func:`read_calibration`)."""


class _Reader:
    """State of one read: the source named in errors, and the unknown keys found."""

    def __init__(self, source: str) -> None:
        self.source = source
        self.unknown: dict[Path_, Any] = {}

    def error(self, path: Path_, message: str) -> PkmcalError:
        where = f" {_where(path)}" if path else ""
        return _SourcedError(f"{self.source}{where}: {message}")

    def build(self, make: Callable[[], T]) -> T:
        """``make()`` (a record's constructor), with the source put before the key its error names."""
        try:
            return make()
        except _SourcedError:
            raise
        except PkmcalError as exc:
            raise _SourcedError(f"{self.source} {exc}") from None

    # Values: each checks the JSON type and names the key.
    def string(self, v: object, path: Path_) -> str:
        if not isinstance(v, str):
            raise self.error(path, f"expected text, got {_json_type(v)}")
        return v

    def integer(self, v: object, path: Path_) -> int:
        if not isinstance(v, int) or isinstance(v, bool):
            raise self.error(path, f"expected a whole number, got {_json_type(v)}")
        return v

    def number(self, v: object, path: Path_) -> float:
        if not _is_number(v):
            raise self.error(path, f"expected a number, got {_json_type(v)}")
        return v  # type: ignore[return-value]  # int or float, kept as written

    def boolean(self, v: object, path: Path_) -> bool:
        if not isinstance(v, bool):
            raise self.error(path, f"expected true or false, got {_json_type(v)}")
        return v

    def strings(self, v: object, path: Path_) -> tuple[str, ...]:
        if not isinstance(v, list):
            raise self.error(path, f"expected a list of names, got {_json_type(v)}")
        return tuple(self.string(s, (*path, k)) for k, s in enumerate(v))

    def numbers(self, v: object, path: Path_) -> list[float]:
        if not isinstance(v, list):
            raise self.error(path, f"expected a list of numbers, got {_json_type(v)}")
        return [self.number(x, (*path, k)) for k, x in enumerate(v)]

    def matrix(self, v: object, path: Path_) -> list[list[float]]:
        if not isinstance(v, list):
            raise self.error(path, f"expected a list of rows of numbers, got {_json_type(v)}")
        return [self.numbers(row, (*path, k)) for k, row in enumerate(v)]

    def table(self, v: object, path: Path_) -> _Table:
        return _Table(self, path, v)


class _Table:
    """One JSON object of the file: typed access to its keys; the keys never asked for are unknown."""

    def __init__(self, reader: _Reader, path: Path_, data: object) -> None:
        if not isinstance(data, Mapping):
            raise reader.error(path, f"expected an object, got {_json_type(data)}")
        self.r = reader
        self.path = path
        self.data = data
        self.seen: set[str] = set()

    def raw(self, key: str) -> object:
        """The value of ``key``, or ``_ABSENT``."""
        self.seen.add(key)
        return self.data.get(key, _ABSENT)

    def req(self, key: str, read: Callable[[object, Path_], T]) -> T:
        """A key that must be there and not null."""
        v = self.raw(key)
        if v is _ABSENT:
            raise self.r.error(self.path, f"missing key {key!r}")
        if v is None:
            raise self.r.error((*self.path, key), "expected a value, got null")
        return read(v, (*self.path, key))

    def opt(self, key: str, read: Callable[[object, Path_], T]) -> T | None:
        """A key that may be absent or null (``None``)."""
        v = self.raw(key)
        if v is _ABSENT or v is None:
            return None
        return read(v, (*self.path, key))

    def sub(self, key: str) -> _Table:
        return self.req(key, self.r.table)

    def finish(self) -> None:
        """Keep the keys nobody asked for (forward compatibility)."""
        for key, value in self.data.items():
            if key not in self.seen:
                self.r.unknown[(*self.path, key)] = copy.deepcopy(value)


def _items(r: _Reader, v: object, path: Path_) -> list[tuple[Path_, object]]:
    if not isinstance(v, list):
        raise r.error(path, f"expected a list, got {_json_type(v)}")
    return [((*path, k), item) for k, item in enumerate(v)]


#: Keys of the truth file ``pkmcal simulate --truth`` writes that no calibration file has.
TRUTH_KEYS = ("seed", "errors_std", "noise")


def _refuse_truth(data: Mapping[str, Any], source: str) -> None:
    """A ``simulate`` truth file (the simulated errors) given as a calibration: an error saying so. It has
    the keys of a minimal calibration (model, robot, parameters), so it would otherwise be read as one."""
    if "format_version" not in data and all(k in data for k in TRUTH_KEYS):
        raise PkmcalError(
            f"{source} is a pkmcal simulate truth file (the simulated errors, keys {', '.join(TRUTH_KEYS)}), "
            "not a calibration: give the calibration file pkmcal identify writes"
        )


def _check_version(data: Mapping[str, Any], source: str) -> int:
    v = data.get("format_version", 1)
    if not isinstance(v, int) or isinstance(v, bool) or v < 1:
        raise PkmcalError(f"{source} format_version: expected a whole number >= 1, got {_json_type(v)}")
    if v > FORMAT_VERSION:
        from pkmcal import __version__

        raise PkmcalError(
            f"{source} has format_version {v}; this pkmcal ({__version__}) reads calibration files up to "
            f"format version {FORMAT_VERSION}: upgrade pkmcal to read it"
        )
    return v


def _parameter(r: _Reader, path: Path_, v: object) -> ParameterEstimate:
    t = r.table(v, path)
    name = t.req("name", r.string)
    value = t.req("value", r.number)
    if not abs(value) < float("inf"):
        raise r.error((*path, "value"), f"expected a finite number, got {shown(value)}")
    out = r.build(
        lambda: ParameterEstimate(
            name=name,
            value=value,
            unit=t.req("unit", r.string),
            std=t.opt("std", r.number),
            identifiable=t.opt("identifiable", r.boolean),
            estimated=t.opt("estimated", r.boolean),
            status=t.opt("status", r.string),  # type: ignore[arg-type]  # checked by the dataclass
            reason=t.opt("reason", r.string),
            absorbed_into=t.opt("absorbed_into", r.strings),
            fixed=bool(t.opt("fixed", r.boolean)),
            std_given_held=t.opt("std_given_held", r.number),
        )
    )
    t.finish()
    return out


def _parameters(r: _Reader, v: object, path: Path_) -> tuple[ParameterEstimate, ...]:
    return tuple(_parameter(r, p, item) for p, item in _items(r, v, path))


def _convergence(r: _Reader, v: object, path: Path_) -> Convergence:
    t = r.table(v, path)
    out = Convergence(
        outer_iterations=t.req("outer_iterations", r.integer),
        evaluations=t.req("evaluations", r.integer),
        jacobians=t.req("jacobians", r.integer),
        cost=t.req("cost", r.number),
        status=t.req("status", r.integer),
        message=t.req("message", r.string),
    )
    t.finish()
    return out


def _nonlinear(r: _Reader, v: object, path: Path_) -> NonlinearFit:
    t = r.table(v, path)
    out = NonlinearFit(
        n_free=t.req("n_free", r.integer),
        free=t.req("free", r.strings),
        held=t.req("held", r.strings),
        numerical_rank_at_solution=t.req("numerical_rank_at_solution", r.integer),
        convergence=t.opt("convergence", lambda x, p: _convergence(r, x, p)),
    )
    t.finish()
    return out


def _frame_estimate(r: _Reader, v: object, path: Path_) -> FrameEstimate:
    t = r.table(v, path)
    out = r.build(
        lambda: FrameEstimate(
            source=t.req("source", r.string),  # type: ignore[arg-type]  # checked by the dataclass
            separable=t.req("separable", r.strings),
            not_separable=t.req("not_separable", r.strings),
            warning=t.opt("warning", r.string),
            base_frame_determined=t.opt("base_frame_determined", r.boolean),
            base_frame_reason=t.opt("base_frame_reason", r.string),
            rotation_std_all_free_deg=t.opt("rotation_std_all_free_deg", r.numbers),  # type: ignore[arg-type]
            base_from_tracker_rotation_deg=t.req("base_from_tracker_rotation_deg", r.numbers),  # type: ignore[arg-type]
            base_from_tracker_translation_mm=t.req("base_from_tracker_translation_mm", r.numbers),  # type: ignore[arg-type]
            parameters=t.req("parameters", lambda x, p: _parameters(r, x, p)),
        )
    )
    t.finish()
    return out


def _bed(r: _Reader, v: object, path: Path_) -> BedEstimate:
    t = r.table(v, path)
    out = r.build(
        lambda: BedEstimate(
            model=t.req("model", r.string),
            surface=t.req("surface", r.string),
            parameters=t.req("parameters", lambda x, p: _parameters(r, x, p)),
        )
    )
    t.finish()
    return out


def _plan(r: _Reader, v: object, path: Path_) -> PlanComparison:
    t = r.table(v, path)
    out = r.build(
        lambda: PlanComparison(
            file=t.req("file", r.string),
            measure=t.req("measure", r.string),
            poses=t.req("poses", r.integer),
            sigma_mm=t.req("sigma_mm", r.number),
            sigma_deg=t.req("sigma_deg", r.number),
            predicted_tcp_rms_mm=t.req("predicted_tcp_rms_mm", r.number),
            predicted_tcp_max_mm=t.req("predicted_tcp_max_mm", r.number),
            predicted_tool_rms_mm=t.req("predicted_tool_rms_mm", r.number),
            predicted_tool_max_mm=t.req("predicted_tool_max_mm", r.number),
            achieved_tcp_rms_mm=t.opt("achieved_tcp_rms_mm", r.number),
            achieved_tcp_max_mm=t.opt("achieved_tcp_max_mm", r.number),
            poses_match=t.opt("poses_match", r.boolean),
            joint_mismatch=t.opt("joint_mismatch", r.number),
            joint_unit=t.req("joint_unit", r.string),
            joint_tolerance=t.req("joint_tolerance", r.number),
        )
    )
    t.finish()
    return out


def _plan_dict(plan: PlanComparison) -> dict[str, Any]:
    return {
        "file": plan.file,
        "measure": plan.measure,
        "poses": plan.poses,
        "sigma_mm": plan.sigma_mm,
        "sigma_deg": plan.sigma_deg,
        "predicted_tcp_rms_mm": plan.predicted_tcp_rms_mm,
        "predicted_tcp_max_mm": plan.predicted_tcp_max_mm,
        "predicted_tool_rms_mm": plan.predicted_tool_rms_mm,
        "predicted_tool_max_mm": plan.predicted_tool_max_mm,
        "achieved_tcp_rms_mm": plan.achieved_tcp_rms_mm,
        "achieved_tcp_max_mm": plan.achieved_tcp_max_mm,
        "poses_match": plan.poses_match,
        "joint_mismatch": plan.joint_mismatch,
        "joint_unit": plan.joint_unit,
        "joint_tolerance": plan.joint_tolerance,
    }


def _registration(r: _Reader, v: object, path: Path_) -> RegistrationRecord:
    t = r.table(v, path)
    cov = None
    matrix = t.opt("covariance", r.matrix)
    if matrix is not None:
        units = t.opt("covariance_units", r.strings)
        if units is not None and units != COVARIANCE_UNITS:
            raise r.error((*path, "covariance_units"), f"must be {list(COVARIANCE_UNITS)}, got {list(units)}")
        names = t.opt("covariance_parameters", r.strings)
        if names is not None and names != REGISTRATION_PARAMETERS:
            raise r.error(
                (*path, "covariance_parameters"),
                f"must be {list(REGISTRATION_PARAMETERS)}, got {list(names)}",
            )
        about = t.opt("rotation_about_mm", r.numbers)
        if about is None:
            raise r.error(
                (*path, "covariance"),
                "needs registration.rotation_about_mm (the point in the base frame, mm, its rotation turns "
                "about)",
            )
        if any(len(row) != 6 for row in matrix) or len(matrix) != 6:
            raise r.error((*path, "covariance"), "expected a 6x6 matrix (rad, mm)")
        cov = RegistrationCovariance(
            matrix=np.array(matrix, dtype=float),
            sigma_mm=t.req("sigma_mm", r.number),
            sigma_source=t.req("sigma_source", r.string),  # type: ignore[arg-type]  # checked by the record
            degrees_of_freedom=t.req("degrees_of_freedom", r.integer),
            rotation_about_mm=np.array(about, dtype=float),
        )
    out = r.build(
        lambda: RegistrationRecord(
            file=t.req("file", r.string),
            points=t.req("points", r.integer),
            residual_rms_mm=t.req("residual_rms_mm", r.number),
            residual_max_mm=t.req("residual_max_mm", r.number),
            residuals_mm=t.req("residuals_mm", r.numbers),  # type: ignore[arg-type]
            covariance=cov,
        )
    )
    t.finish()
    return out


def _residual_statistics(r: _Reader, v: object, path: Path_, points: bool) -> ResidualStatistics:
    """``points``: the file measured points (poses), so that it has their position statistics."""
    t = r.table(v, path)
    position = t.req if points else t.opt
    out = ResidualStatistics(
        position_rms_mm=position("position_rms_mm", r.number),
        position_max_mm=position("position_max_mm", r.number),
        orientation_rms_deg=t.opt("orientation_rms_deg", r.number),
        orientation_max_deg=t.opt("orientation_max_deg", r.number),
        height_rms_mm=t.opt("height_rms_mm", r.number),
        height_max_mm=t.opt("height_max_mm", r.number),
        distance_rms_mm=t.opt("distance_rms_mm", r.number),
        distance_max_mm=t.opt("distance_max_mm", r.number),
    )
    t.finish()
    return out


def _residuals(r: _Reader, v: object, path: Path_, points: bool = True) -> Residuals:
    t = r.table(v, path)
    out = Residuals(
        before=t.req("before", lambda x, p: _residual_statistics(r, x, p, points)),
        after=t.req("after", lambda x, p: _residual_statistics(r, x, p, points)),
    )
    t.finish()
    return out


def _pose_residuals(r: _Reader, v: object, path: Path_) -> PoseResiduals:
    t = r.table(v, path)
    out = r.build(
        lambda: PoseResiduals(
            labels=t.req("labels", r.strings),
            before_sigma=t.req("before_sigma", r.numbers),  # type: ignore[arg-type]
            after_sigma=t.req("after_sigma", r.numbers),  # type: ignore[arg-type]
            before_mm=t.opt("before_mm", r.numbers),  # type: ignore[arg-type]
            after_mm=t.opt("after_mm", r.numbers),  # type: ignore[arg-type]
        )
    )
    t.finish()
    return out


def _covariance(r: _Reader, v: object, path: Path_) -> CovarianceEstimate:
    t = r.table(v, path)
    out = r.build(
        lambda: CovarianceEstimate(
            parameters=t.req("parameters", r.strings),
            units=t.req("units", r.strings),
            matrix=t.req("matrix", r.matrix),  # type: ignore[arg-type]
        )
    )
    t.finish()
    return out


def _names_to(r: _Reader, v: object, path: Path_, read: Callable[[object, Path_], T]) -> dict[str, T]:
    t = r.table(v, path)
    out = {str(k): t.req(str(k), read) for k in t.data}
    t.finish()
    return out


def _prior(r: _Reader, v: object, path: Path_) -> ParameterPrior:
    t = r.table(v, path)
    out = ParameterPrior(value=t.req("value", r.number), std=t.req("std", r.number))
    t.finish()
    return out


def _outliers(r: _Reader, v: object, path: Path_) -> OutlierCheck:
    t = r.table(v, path)

    def pose(v: object, p: Path_) -> FlaggedPose:
        u = r.table(v, p)
        out = FlaggedPose(
            pose=u.req("pose", r.string),
            residual_sigma=u.req("residual_sigma", r.number),
            reason=u.req("reason", r.string),
        )
        u.finish()
        return out

    out = r.build(
        lambda: OutlierCheck(
            mode=t.req("mode", r.string),  # type: ignore[arg-type]  # checked by the dataclass
            threshold=t.req("threshold", r.number),
            limit_sigma=t.opt("limit_sigma", r.number),
            poses=t.req("poses", lambda x, p: tuple(pose(item, q) for q, item in _items(r, x, p))),
            used_in_fit=t.req("used_in_fit", r.boolean),
        )
    )
    t.finish()
    return out


def _validation_points(r: _Reader, v: object, path: Path_) -> ValidationPoints:
    t = r.table(v, path)
    out = r.build(
        lambda: ValidationPoints(
            poses=t.req("pose", r.strings),
            achieved_mm=t.req("achieved_mm", r.numbers),  # type: ignore[arg-type]
            predicted_mm=t.req("predicted_mm", r.numbers),  # type: ignore[arg-type]
        )
    )
    t.finish()
    return out


def _validation(r: _Reader, v: object, path: Path_) -> ValidationResult:
    """Scored, skipped (key ``skipped``) or not run (kind ``none``): the one place key presence decides."""
    t = r.table(v, path)
    kind = t.req("kind", r.string)
    if kind not in VALIDATION_KINDS:
        raise r.error((*path, "kind"), f"must be one of {', '.join(VALIDATION_KINDS)}, got {kind!r}")
    value = t.opt("value", r.number)
    poses_used = t.opt("poses_used", r.string)
    if kind == "none":
        out = ValidationResult("none", value, "not-run", poses_used=poses_used)
    elif (reason := t.opt("skipped", r.string)) is not None:
        out = ValidationResult(kind, value, "skipped", skipped_reason=reason, poses_used=poses_used)
    else:
        scores = ValidationScores(
            folds=t.req("folds", r.integer),
            points=t.req("points", r.integer),
            achieved_rms_mm=t.req("achieved_rms_mm", r.number),
            achieved_max_mm=t.req("achieved_max_mm", r.number),
            predicted_rms_mm=t.req("predicted_rms_mm", r.number),
            floor_rms_mm=t.req("floor_rms_mm", r.number),
            ratio=t.req("ratio", r.number),
            note=t.req("note", r.string),
            per_point=t.opt("per_point", lambda x, p: _validation_points(r, x, p)),
        )
        out = ValidationResult(kind, value, "scored", scores=scores, poses_used=poses_used)
    t.finish()
    return out


def _warning(r: _Reader, v: object, path: Path_) -> CalibrationWarning:
    t = r.table(v, path)
    out = CalibrationWarning(code=t.req("code", r.string), message=t.req("message", r.string))
    t.finish()
    return out


def read_calibration(data: object, source: str = "calibration") -> CalibrationRecord:
    """A calibration file's JSON object as a validated record.

    Parameters
    ----------
    data : mapping
        The parsed JSON object of a calibration file (``json.load``), any format version up to
        :data:`FORMAT_VERSION`.
    source : str
        What to call it in errors: ``"calibration"`` or ``"calibration file c.json"``.

    Returns
    -------
    CalibrationRecord
        Keys this version does not know in :attr:`~CalibrationRecord.unknown_keys`. The robot table is kept
        as written; :func:`pkmcal.robots.table.robot_from_dict` validates it when a robot is needed.

    Raises
    ------
    PkmcalError
        Naming ``source`` and the key: not an object, a newer format version, a missing key of
        :data:`REQUIRED_KEYS`, a value of the wrong type, lists whose lengths disagree, an unknown status,
        mode or kind.
    """
    if not isinstance(data, Mapping):
        raise PkmcalError(
            f"{source} must be a dict (a calibration file: the JSON object pkmcal identify writes), got "
            f"{type(data).__name__}"
        )
    _refuse_truth(data, source)
    _check_version(data, source)
    missing = [k for k in REQUIRED_KEYS if k not in data]
    if missing:
        raise PkmcalError(f"{source} needs the keys of a calibration file; missing: {', '.join(missing)}")
    r = _Reader(source)
    try:
        return _record(r, data)
    except _SourcedError as exc:
        raise PkmcalError(str(exc)) from None


def _record(r: _Reader, data: Mapping[str, Any]) -> CalibrationRecord:
    t = r.table(data, ())
    t.raw("format_version")
    record = r.build(
        lambda: CalibrationRecord(
            model=t.req("model", r.string),
            method=t.req("method", r.string),  # type: ignore[arg-type]  # checked by the dataclass
            measurement=r.build(
                lambda: MeasurementSummary(
                    measured=t.req("measured", r.string),  # type: ignore[arg-type]
                    position_only=t.req("position_only", r.boolean),
                    frame=t.req("frame", r.string),  # type: ignore[arg-type]
                    n_poses=t.req("n_poses", r.integer),
                    n_equations=t.req("n_equations", r.integer),
                    n_heights=t.opt("n_heights", r.integer) or 0,
                    n_distances=t.opt("n_distances", r.integer) or 0,
                )
            ),
            parameters=t.req("parameters", lambda x, p: _parameters(r, x, p)),
            identifiability=IdentifiabilitySummary(
                rank=t.req("rank", r.integer),
                n_parameters=t.req("n_parameters", r.integer),
                base=t.req("base", r.strings),
                unidentifiable=t.req("unidentifiable", r.strings),
                no_effect=t.req("no_effect", r.strings),
                poorly_determined=t.req("poorly_determined", r.strings),
                combinations=t.req("combinations", lambda x, p: _names_to(r, x, p, r.string)),
                condition_number=t.req("condition_number", r.number),
                observability_index=t.req("observability_index", r.number),
                excluded=t.opt("excluded", r.strings),
                held=t.opt("held", r.strings),
                status_counts=t.opt("status_counts", lambda x, p: _names_to(r, x, p, r.integer)),
                first_order_rank=t.opt("first_order_rank", r.integer),
            ),
            sigma=_sigma(r, t),
            sigma0=t.req("sigma0", r.number),
            residuals=t.req("residuals", lambda x, p: _residuals(r, x, p, data.get("measured") != "none")),
            pose_residuals=t.req("pose_residuals", lambda x, p: _pose_residuals(r, x, p)),
            covariance=t.req("covariance", lambda x, p: _covariance(r, x, p)),
            options=FitOptions(
                fixed=t.req("fixed", lambda x, p: _names_to(r, x, p, r.number)),
                priors=t.req("priors", lambda x, p: _names_to(r, x, p, lambda y, q: _prior(r, y, q))),
                only=t.opt("only", r.strings),
                config=t.opt("config", lambda x, p: _names_to(r, x, p, r.string)) or {},
            ),
            outliers=t.req("outliers", lambda x, p: _outliers(r, x, p)),
            validation=t.req("validation", lambda x, p: _validation(r, x, p)),
            provenance=Provenance(
                measurements=t.req("measurements", r.string),
                pkmcal_version=t.opt("pkmcal_version", r.string),
                command=t.opt("command", r.strings),
                created=t.opt("created", r.string),
                heights=t.opt("heights", r.string),
                distances=t.opt("distances", r.string),
            ),
            nonlinear=t.opt("nonlinear", lambda x, p: _nonlinear(r, x, p)),
            frame_estimate=t.opt("frame_estimate", lambda x, p: _frame_estimate(r, x, p)),
            registration=t.opt("registration", lambda x, p: _registration(r, x, p)),
            bed=t.opt("bed", lambda x, p: _bed(r, x, p)),
            robot=t.opt("robot", lambda x, p: copy.deepcopy(dict(r.table(x, p).data))),
            warnings=t.opt(
                "warnings", lambda x, p: tuple(_warning(r, item, q) for q, item in _items(r, x, p))
            ),
            verdict=t.opt("verdict", r.string),
            plan=t.opt("plan", lambda x, p: _plan(r, x, p)),
        )
    )
    t.finish()
    # A pose table that cannot be matched to its labels is an error now, not when the report draws it.
    r.build(lambda: record.pose_labels)
    return replace(record, unknown_keys=dict(r.unknown)) if r.unknown else record


def _sigma(r: _Reader, t: _Table) -> StatedNoise:
    s = t.sub("sigma")
    out = StatedNoise(
        mm=s.req("mm", r.number),
        deg=s.req("deg", r.number),
        height_mm=s.opt("height_mm", r.number),
        distance_mm=s.opt("distance_mm", r.number),
    )
    s.finish()
    return out


# ------------------------------------------------------------------------------------------------ writing
def _parameter_dict(p: ParameterEstimate) -> dict[str, Any]:
    out: dict[str, Any] = {"name": p.name, "value": p.value, "std": p.std, "unit": p.unit}
    if p.identifiable is not None:
        out["identifiable"] = p.identifiable
    if p.estimated is not None:
        out["estimated"] = p.estimated
    if p.fixed:
        out["fixed"] = True
    if p.status is not None:
        out["status"] = p.status
    if p.reason is not None:
        out["reason"] = p.reason
    if p.absorbed_into is not None:
        out["absorbed_into"] = list(p.absorbed_into)
    if p.std_given_held is not None:
        out["std_given_held"] = p.std_given_held
    return out


def _statistics_dict(s: ResidualStatistics) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key in (
        "position_rms_mm",
        "position_max_mm",
        "orientation_rms_deg",
        "orientation_max_deg",
        "height_rms_mm",
        "height_max_mm",
        "distance_rms_mm",
        "distance_max_mm",
    ):
        value = getattr(s, key)
        if value is not None:
            out[key] = value
    return out


def _residuals_dict(res: Residuals) -> dict[str, Any]:
    return {"before": _statistics_dict(res.before), "after": _statistics_dict(res.after)}


def _nonlinear_dict(nl: NonlinearFit) -> dict[str, Any]:
    return {
        "n_free": nl.n_free,
        "free": list(nl.free),
        "held": list(nl.held),
        "numerical_rank_at_solution": nl.numerical_rank_at_solution,
        "convergence": None if nl.convergence is None else nl.convergence.as_dict(),
    }


def _pose_residuals_dict(pr: PoseResiduals) -> dict[str, Any]:
    out: dict[str, Any] = {
        "labels": list(pr.labels),
        "before_sigma": pr.before_sigma.tolist(),
        "after_sigma": pr.after_sigma.tolist(),
    }
    if pr.before_mm is not None and pr.after_mm is not None:
        out |= {"before_mm": pr.before_mm.tolist(), "after_mm": pr.after_mm.tolist()}
    return out


def _covariance_dict(cov: CovarianceEstimate) -> dict[str, Any]:
    return {"parameters": list(cov.parameters), "units": list(cov.units), "matrix": cov.matrix.tolist()}


def _outliers_dict(outl: OutlierCheck) -> dict[str, Any]:
    out: dict[str, Any] = {"mode": outl.mode, "threshold": outl.threshold}
    if outl.limit_sigma is not None:
        out["limit_sigma"] = outl.limit_sigma
    out["poses"] = [
        {"pose": p.pose, "residual_sigma": p.residual_sigma, "reason": p.reason} for p in outl.poses
    ]
    out["used_in_fit"] = outl.used_in_fit
    return out


def _frame_dict(fe: FrameEstimate) -> dict[str, Any]:
    out: dict[str, Any] = {
        "source": fe.source,
        "separable": list(fe.separable),
        "not_separable": list(fe.not_separable),
        "warning": fe.warning,
    }
    if fe.base_frame_determined is not None:
        out["base_frame_determined"] = fe.base_frame_determined
        out["base_frame_reason"] = fe.base_frame_reason
    elif fe.base_frame_reason is not None:
        out["base_frame_reason"] = fe.base_frame_reason
    if fe.rotation_std_all_free_deg is not None:
        out["rotation_std_all_free_deg"] = fe.rotation_std_all_free_deg.tolist()
    out["base_from_tracker_rotation_deg"] = fe.base_from_tracker_rotation_deg.tolist()
    out["base_from_tracker_translation_mm"] = fe.base_from_tracker_translation_mm.tolist()
    out["parameters"] = [_parameter_dict(p) for p in fe.parameters]
    return out


def _bed_dict(bed: BedEstimate) -> dict[str, Any]:
    return {
        "model": bed.model,
        "surface": bed.surface,
        "parameters": [_parameter_dict(p) for p in bed.parameters],
    }


def _sigma_dict(record: CalibrationRecord) -> dict[str, Any]:
    sigma = record.sigma
    out: dict[str, Any] = {"mm": sigma.mm, "deg": sigma.deg}
    if sigma.height_mm is not None:
        out["height_mm"] = sigma.height_mm
    if sigma.distance_mm is not None:
        out["distance_mm"] = sigma.distance_mm
    return out


def _registration_dict(reg: RegistrationRecord) -> dict[str, Any]:
    out: dict[str, Any] = {
        "file": reg.file,
        "points": reg.points,
        "residual_rms_mm": reg.residual_rms_mm,
        "residual_max_mm": reg.residual_max_mm,
        "residuals_mm": reg.residuals_mm.tolist(),
    }
    if reg.covariance is not None:
        out |= registration_info(reg.covariance)
    return out


def _validation_dict(v: ValidationResult) -> dict[str, Any]:
    out: dict[str, Any] = {"kind": v.kind}
    if v.value is not None:
        out["value"] = v.value
    if v.skipped_reason is not None:
        out["skipped"] = v.skipped_reason
    s = v.scores
    if s is not None:
        out |= {
            "folds": s.folds,
            "points": s.points,
            "achieved_rms_mm": s.achieved_rms_mm,
            "achieved_max_mm": s.achieved_max_mm,
            "predicted_rms_mm": s.predicted_rms_mm,
            "floor_rms_mm": s.floor_rms_mm,
            "ratio": s.ratio,
            "note": s.note,
        }
        if s.per_point is not None:
            out["per_point"] = {
                "pose": list(s.per_point.poses),
                "achieved_mm": s.per_point.achieved_mm.tolist(),
                "predicted_mm": s.per_point.predicted_mm.tolist(),
            }
    if v.poses_used is not None:
        out["poses_used"] = v.poses_used
    return out


def _insert(out: dict[str, Any], path: Path_, value: Any) -> None:
    """Put an unknown key back at ``path``, if its table is still there and does not have the key."""
    node: Any = out
    for p in path[:-1]:
        in_table = isinstance(node, dict) and isinstance(p, str) and p in node
        in_list = isinstance(node, list) and isinstance(p, int) and 0 <= p < len(node)
        if not (in_table or in_list):
            return
        node = node[p]
    if isinstance(node, dict) and isinstance(path[-1], str) and path[-1] not in node:
        node[path[-1]] = copy.deepcopy(value)


def write_calibration(record: CalibrationRecord) -> dict[str, Any]:
    """The calibration file of ``record``: a JSON-ready dict (``json.dump(..., allow_nan=False)``).

    Keys in the order ``identify`` has always written them, :data:`FORMAT_VERSION` first; optional parts
    (``nonlinear``, ``frame_estimate``, ``registration``, ``robot``, ``warnings``, ``verdict``, ``plan``, the
    provenance of the command line, keys added after version 1 began) only when the record has them;
    :attr:`~CalibrationRecord.unknown_keys` put back where they were.

    Parameters
    ----------
    record : CalibrationRecord

    Returns
    -------
    dict
        See ``docs/formats.md``.
    """
    ident = record.identifiability
    meas = record.measurement
    out: dict[str, Any] = {
        "format_version": FORMAT_VERSION,
        "model": record.model,
        "method": record.method,
        "position_only": meas.position_only,
        "measured": meas.measured,
        "frame": meas.frame,
        "n_poses": meas.n_poses,
    }
    if meas.n_heights:
        out["n_heights"] = meas.n_heights
    if meas.n_distances:
        out["n_distances"] = meas.n_distances
    out |= {
        "n_equations": meas.n_equations,
        "rank": ident.rank,
        "n_parameters": ident.n_parameters,
        "parameters": [_parameter_dict(p) for p in record.parameters],
        "base": list(ident.base),
        "unidentifiable": list(ident.unidentifiable),
    }
    if ident.excluded is not None:
        out["excluded"] = list(ident.excluded)
    if ident.held is not None:
        out["held"] = list(ident.held)
    if ident.status_counts is not None:
        out["status_counts"] = dict(ident.status_counts)
    if ident.first_order_rank is not None:
        out["first_order_rank"] = ident.first_order_rank
    out |= {
        "no_effect": list(ident.no_effect),
        "poorly_determined": list(ident.poorly_determined),
        "combinations": dict(ident.combinations),
        "condition_number": ident.condition_number,
        "observability_index": ident.observability_index,
    }
    if record.nonlinear is not None:
        out["nonlinear"] = _nonlinear_dict(record.nonlinear)
    if record.frame_estimate is not None:
        out["frame_estimate"] = _frame_dict(record.frame_estimate)
    if record.bed is not None:
        out["bed"] = _bed_dict(record.bed)
    opts = record.options
    out |= {
        "fixed": dict(opts.fixed),
        "priors": {n: {"value": p.value, "std": p.std} for n, p in opts.priors.items()},
        "only": None if opts.only is None else list(opts.only),
        **({"config": dict(opts.config)} if opts.config else {}),
        "sigma": _sigma_dict(record),
        "sigma0": record.sigma0,
        "residuals": _residuals_dict(record.residuals),
        "pose_residuals": _pose_residuals_dict(record.pose_residuals),
        "covariance": _covariance_dict(record.covariance),
    }
    if record.robot is not None:
        out["robot"] = copy.deepcopy(dict(record.robot))
    prov = record.provenance
    out["measurements"] = prov.measurements
    if prov.heights is not None:
        out["heights"] = prov.heights
    if prov.distances is not None:
        out["distances"] = prov.distances
    out |= {
        "outliers": _outliers_dict(record.outliers),
        "validation": _validation_dict(record.validation),
    }
    if record.warnings is not None:
        out["warnings"] = [{"code": w.code, "message": w.message} for w in record.warnings]
    if record.verdict is not None:
        out["verdict"] = record.verdict
    if prov.pkmcal_version is not None:
        out["pkmcal_version"] = prov.pkmcal_version
    if prov.command is not None:
        out["command"] = list(prov.command)
    if prov.created is not None:
        out["created"] = prov.created
    if record.registration is not None:
        out["registration"] = _registration_dict(record.registration)
    if record.plan is not None:
        out["plan"] = _plan_dict(record.plan)
    for path, value in record.unknown_keys.items():
        _insert(out, path, value)
    return out


#: The JSON form of each part of a record, as it is written into the calibration file.
_PART_WRITERS: dict[type, Callable[[Any], dict[str, Any]]] = {
    ParameterEstimate: _parameter_dict,
    ResidualStatistics: _statistics_dict,
    Residuals: _residuals_dict,
    NonlinearFit: _nonlinear_dict,
    PoseResiduals: _pose_residuals_dict,
    CovarianceEstimate: _covariance_dict,
    OutlierCheck: _outliers_dict,
    FrameEstimate: _frame_dict,
    BedEstimate: _bed_dict,
    RegistrationRecord: _registration_dict,
    ValidationResult: _validation_dict,
    PlanComparison: _plan_dict,
}


def write_part(part: object) -> dict[str, Any]:
    """The JSON form of one part of a record, as the calibration file holds it (for other files that embed
    it, such as the ``identification`` blocks of ``pkmcal reproduce delta``'s ``summary.json``).

    Parameters
    ----------
    part : ParameterEstimate, ResidualStatistics, Residuals, NonlinearFit, PoseResiduals, CovarianceEstimate,
        OutlierCheck, FrameEstimate, RegistrationRecord, ValidationResult or PlanComparison

    Returns
    -------
    dict
        The part's table of the calibration file (``write_part(record.residuals)`` is the file's
        ``residuals``).
    """
    writer = _PART_WRITERS.get(type(part))
    if writer is None:
        known = ", ".join(t.__name__ for t in _PART_WRITERS)
        raise PkmcalError(f"write_part: no calibration-file form for {type(part).__name__} (known: {known})")
    return writer(part)


# ----------------------------------------------------------------------------------------- compensation
def read_identified_model(data: object, source: str = "calibration") -> IdentifiedModel:
    """What compensation needs from a calibration file: model, robot table, parameter values and units.

    Reads a full file or a minimal one (``model``, ``robot``, ``parameters`` with ``name``, ``value`` and
    ``unit``); the base frame (``frame_estimate``) and the ``verdict`` when the file has them. Whether the
    names and units are those of the model, and the robot table, are checked by the caller that knows the
    model (:func:`pkmcal.identification.calibration.calibration_from_dict`).

    Parameters
    ----------
    data : mapping
        The parsed JSON object.
    source : str
        Named in errors (the file).

    Returns
    -------
    IdentifiedModel

    Raises
    ------
    PkmcalError
        A newer format version, a missing key, a parameter without name, value or unit, a parameter
        given twice, a value that is not a finite number.
    """
    if not isinstance(data, Mapping):
        raise PkmcalError(f"{source}: a calibration must be a JSON object, got {type(data).__name__}")
    _refuse_truth(data, source)
    _check_version(data, source)
    for key in ("model", "robot", "parameters"):
        if key not in data:
            raise PkmcalError(f"{source}: missing key {key!r} (is this a pkmcal calibration file?)")
    model = data["model"]
    if not isinstance(model, str):
        raise PkmcalError(f"{source}: model must be the name of a model, got {model!r}")
    robot = data["robot"]
    if not isinstance(robot, Mapping):
        raise PkmcalError(f"{source} (robot): a robot must be a table of keys, got {type(robot).__name__}")
    plist = data["parameters"]
    if not isinstance(plist, list):
        raise PkmcalError(f"{source}: 'parameters' must be a list")
    values: dict[str, float] = {}
    units: dict[str, str] = {}
    for k, p in enumerate(plist):
        try:
            name, value, unit = p["name"], p["value"], p["unit"]
        except (KeyError, TypeError):
            raise PkmcalError(f"{source}: parameters[{k}] needs name, value and unit") from None
        if not isinstance(name, str):
            raise PkmcalError(f"{source}: parameters[{k}] has name {name!r}, expected text")
        if name in values:
            raise PkmcalError(f"{source}: parameter {name!r} is given twice (parameters[{k}])")
        if not _is_number(value) or not abs(value) < float("inf"):
            raise PkmcalError(
                f"{source}: parameter {shown(name)} has value {shown(value)}, expected a finite number"
            )
        if not isinstance(unit, str):
            raise PkmcalError(f"{source}: parameter {name!r} has unit {unit!r}, expected text")
        values[name] = float(value)
        units[name] = unit
    determined, reason = True, None
    fe = data.get("frame_estimate")
    if isinstance(fe, Mapping):
        det = fe.get("base_frame_determined")
        # Files written before "base_frame_determined" existed: a joint estimate is never determined.
        determined = det if isinstance(det, bool) else fe.get("source") != "joint"
        text = fe.get("base_frame_reason")
        reason = text if isinstance(text, str) else None
    verdict = data.get("verdict")
    return IdentifiedModel(
        model=model,
        robot=copy.deepcopy(dict(robot)),
        values=values,
        units=units,
        base_frame_determined=determined,
        base_frame_reason=reason,
        verdict=verdict if isinstance(verdict, str) else None,
    )


# -------------------------------------------------------------------------------------------------- files
def read_calibration_json(path: str | Path) -> dict[str, Any]:
    """The JSON object of a calibration file, or a clear error naming the file.

    Raises
    ------
    PkmcalError
        A file that cannot be read, is not UTF-8 (the line named), is not JSON, or holds no JSON object.
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise PkmcalError(f"cannot read calibration file {p}: {exc.strerror or exc}") from exc
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        raise PkmcalError(
            f"calibration file {p}, line {line}: byte 0x{raw[exc.start]:02x} is not UTF-8 text; "
            "a calibration file is the UTF-8 JSON that pkmcal identify writes"
        ) from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise PkmcalError(f"calibration file {p} is not valid JSON: {exc}") from exc
    if not isinstance(data, dict):
        raise PkmcalError(f"calibration file {p} must hold a JSON object")
    return data


def load_calibration(path: str | Path) -> CalibrationRecord:
    """Read a calibration file: :func:`read_calibration_json` then :func:`read_calibration` (errors name the
    file as ``calibration file <path>``)."""
    return read_calibration(read_calibration_json(path), source=f"calibration file {path}")


def save_calibration(record: CalibrationRecord, path: str | Path) -> None:
    """Write :func:`write_calibration` of ``record`` to ``path`` as indented JSON, atomically."""
    from pkmcal.io.files import write_json

    write_json(Path(path), write_calibration(record))


def calibration_from_dict(data: Mapping[str, Any], source: str = "calibration") -> Calibration:
    """Read back a calibration file written by ``pkmcal identify``
    (``pkmcal.identification.workflow.identify``), for any kind.

    What compensation needs is read by :func:`pkmcal.io.calibration_file.read_identified_model` (a full
    file or a minimal one: ``model``, ``robot``, ``parameters``) and checked by
    :func:`calibration_from_model`: the ``robot`` table is read by
    :func:`pkmcal.robots.table.robot_from_dict`; ``model`` must be one of its kind's models (canonical
    name) and ``parameters`` must hold each of its errors once, in its display unit. A full file (every
    key of :data:`pkmcal.io.calibration_file.REQUIRED_KEYS`) is also read whole
    (:func:`pkmcal.io.calibration_file.read_calibration`) into :attr:`Calibration.record`.

    Raises
    ------
    PkmcalError
        Naming ``source`` and the key: see :func:`read_identified_model`, :func:`calibration_from_model`
        and, for a full file, :func:`read_calibration`.
    """
    identified = read_identified_model(data, source)
    record = read_calibration(data, source) if all(k in data for k in REQUIRED_KEYS) else None
    return calibration_from_model(identified, source, record=record)


def calibration_info(calibration: Calibration) -> dict[str, Any]:
    """The calibration file's content of ``calibration`` (``docs/formats.md``): :func:`write_calibration` of
    its record (``{}`` without one). What ``Calibration.info`` gave before the codec left
    :mod:`pkmcal.identification`."""
    return {} if calibration.record is None else write_calibration(calibration.record)
