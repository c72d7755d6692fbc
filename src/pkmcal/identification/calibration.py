"""Calibration of a robot of any kind: the identified robot, its compensation, and its file.

Pure computation (no files): :mod:`pkmcal.cli` reads and writes. A :class:`Calibration` is what
``pkmcal identify`` writes and ``pkmcal compensate`` reads; identification itself is in
:mod:`pkmcal.identification.workflow`, simulation in :mod:`pkmcal.simulation` (re-exported here for old
callers). Written once against the contract :class:`pkmcal.robots.base.RobotModel`: no kind is imported.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from pkmcal.errors import PkmcalError
from pkmcal.identification.linear import LinearIdentification
from pkmcal.params import FloatArray, ParameterLayout
from pkmcal.robots import as_model, as_robot, get_kind, kinds
from pkmcal.robots.base import COMPENSATION_METHODS, CompensationMethod, Robot, RobotModel
from pkmcal.simulation import random_errors as random_errors
from pkmcal.simulation import simulate_measurements as simulate_measurements
from pkmcal.simulation import workspace_joints as workspace_joints

#: A model name of the robot's kind (``"complete"``, ``"simplified"``, ``"classical"``, ...).
Model = str
#: The rotary Delta's model names, for old callers; a kind's own are ``pkmcal.robots.get_kind(k).models``.
MODELS: tuple[str, ...] = ("complete", "simplified")

#: Default measurement noise assumed by identification when none is given.
DEFAULT_SIGMA_MM = 0.01
DEFAULT_SIGMA_DEG = 0.002

Method = Literal["first-order", "nonlinear"]
METHODS: tuple[Method, ...] = ("first-order", "nonlinear")

__all__ = [
    "COMPENSATION_METHODS",
    "DEFAULT_SIGMA_DEG",
    "DEFAULT_SIGMA_MM",
    "MAX_CALIBRATION_VALUE",
    "METHODS",
    "MODELS",
    "Calibration",
    "CompensationMethod",
    "Method",
    "Model",
    "calibration_from_dict",
    "layout_of",
    "random_errors",
    "simulate_measurements",
    "workspace_joints",
]


def layout_of(model: str, kind: str = "delta") -> ParameterLayout:
    """Parameter layout of the error model ``model`` of ``kind`` (the rotary Delta by default, for old
    callers: its 51 complete errors or its 33 classical ones)."""
    k = get_kind(kind)
    if model not in k.models:
        raise PkmcalError(f"model must be one of {', '.join(k.models)}, got {model!r}")
    return k.models[model].layout


def _geometry_table(robot: Robot) -> dict[str, Any]:
    """The robot's nominal geometry as its kind writes it (the ``[geometry]`` table without the tool)."""
    return dict(get_kind(robot.kind).write_geometry(robot.geometry))


def _value_text(v: object) -> str:
    if isinstance(v, int | float) and not isinstance(v, bool):
        return f"{v:g} mm"
    return repr(v)


def robot_differences(calibrated: Robot, other: Robot) -> list[str]:
    """What differs between the nominal robot of a calibration and ``other`` (the tool may differ).

    Compares the kinds, then the kind's ``[geometry]`` table (lengths in mm), key by key; the tool, the
    plate targets, the name and the joint limits are not the nominal geometry.
    """
    if other.kind != calibrated.kind:
        return [f"kind {calibrated.kind!r} in the calibration, {other.kind!r} in the robot file"]
    a, b = _geometry_table(calibrated), _geometry_table(other)
    return [
        f"{key} {_value_text(a.get(key))} in the calibration, {_value_text(b.get(key))} in the robot file"
        for key in dict.fromkeys([*a, *b])
        if a.get(key) != b.get(key)
    ]


@dataclass(frozen=True)
class Calibration:
    """An identified robot: what ``identify`` writes and ``compensate`` uses.

    Attributes
    ----------
    model : str
        The kind's error model, canonical name (the rotary Delta: ``"complete"`` 51 errors or
        ``"simplified"``, the classical 33-error virtual-rod model; an alias given is stored resolved).
    robot : Robot
        Nominal robot (geometry, tool, targets, limits) the errors refer to. A
        :class:`~pkmcal.robots.base.RobotModel` or a kind's geometry that carries its tool (a
        ``DeltaGeometry``) is accepted and stored as its :class:`~pkmcal.robots.base.Robot`.
    dk : ndarray, shape (n,)
        Identified errors in the layout of ``model`` (internal units: mm, rad, 1): base values in place,
        zero elsewhere.
    identification : LinearIdentification or None
        The full result (``None`` for a calibration read back from a file).
    info : dict
        JSON-ready description (the calibration file, see ``docs/formats.md``).
    """

    model: Model
    robot: Robot
    dk: FloatArray
    identification: LinearIdentification | None = field(default=None, repr=False)
    info: dict[str, Any] = field(default_factory=dict, repr=False)
    #: The error model bound to ``robot`` (set from ``robot`` and ``model``).
    robot_model: RobotModel = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        robot = as_robot(self.robot)
        name = get_kind(robot.kind).model_name(self.model)
        bound = as_model(robot, name)
        object.__setattr__(self, "robot", robot)
        object.__setattr__(self, "model", name)
        object.__setattr__(self, "robot_model", bound)
        object.__setattr__(self, "dk", bound.layout.error_vector(self.dk, "identified errors dk"))

    @property
    def layout(self) -> ParameterLayout:
        """Layout of ``dk``."""
        return self.robot_model.layout

    @property
    def geometry(self) -> Any:
        """The kind's geometry object of the robot (with its tool), for old callers."""
        return self.robot_model.geometry

    def check_robot(self, robot: object) -> None:
        """Raise unless ``robot`` (a Robot, a model or a kind's geometry) is the robot of this calibration
        (any tool), naming what differs."""
        differ = robot_differences(self.robot, as_robot(robot))
        if differ:
            raise PkmcalError(
                "the robot's nominal geometry differs from the one the calibration was identified for: "
                f"{'; '.join(differ)}; only the tool (tcp) may change"
            )

    def check_frame(self) -> None:
        """Raise unless this calibration's base frame is the robot's (see ``accept_frame_shift``)."""
        fe = self.info.get("frame_estimate") or {}
        # Files written before "base_frame_determined" existed: a joint estimate is never determined.
        if fe.get("base_frame_determined", fe.get("source") != "joint") is False:
            raise PkmcalError(
                "this calibration cannot compensate targets given in the base frame: "
                f"{fe.get('base_frame_reason') or 'its base frame was estimated with the geometry'}. "
                "Identify again with a registration (--registration), or accept the shift "
                "(--accept-frame-shift) if the targets do not depend on where the base frame is"
            )

    def compensate(
        self,
        targets: ArrayLike,
        robot: object | None = None,
        *,
        method: CompensationMethod = "exact",
        accept_frame_shift: bool = False,
    ) -> FloatArray:
        """Corrected joints for TCP targets.

        Parameters
        ----------
        targets : array_like, shape (N, n_op)
            TCP targets (mm), base frame, for the tool of ``robot`` (``n_op`` = 3 for the Deltas).
        robot : Robot, RobotModel or a kind's geometry, optional
            The robot as it is now: same nominal geometry as at identification, any tool (and its joint
            limits). A tool change needs no new calibration. Defaults to the robot at identification.
        method : {"exact", "approx"}
            ``"exact"`` (default): the exact inverse of the identified robot (Newton on its complete
            equations, from the approximation). ``"approx"``: the paper's approximated ``IPR_C`` (eqs.
            29-33). A classical virtual-rod model is compensated by its own closed-form inverse, exact for
            it, either way. The kind's model does it (:meth:`~pkmcal.robots.base.RobotModel.compensate`:
            the rotary Delta's fast path).
        accept_frame_shift : bool
            Compensate even when the calibration's base frame is not the robot's (tracker frame
            estimated without a registration: see :meth:`check_frame`).

        Returns
        -------
        q : ndarray, shape (N, n_q)
            Joint values in the kind's internal units (rad or mm).

        Raises
        ------
        PkmcalError
            Another robot, a base frame not determined (unless accepted), a target out of reach (for the
            rotary Delta: above the base), at a singular pose, or needing joints outside the robot's joint
            limits.
        """
        if method not in COMPENSATION_METHODS:
            raise PkmcalError(f"method must be one of {', '.join(COMPENSATION_METHODS)}, got {method!r}")
        now = self.robot if robot is None else as_robot(robot)
        self.check_robot(now)
        if not accept_frame_shift:
            self.check_frame()
        x = np.asarray(targets, dtype=float)
        n_op = len(self.robot_model.operational_rows)
        if x.ndim != 2 or x.shape[1] != n_op:
            raise PkmcalError(f"targets must have shape (N, {n_op}), got {x.shape}")
        return self.robot_model.with_robot(now).compensate(x, self.dk, method)


#: Largest error value (display units) a calibration file may hold: beyond it the file is damaged.
MAX_CALIBRATION_VALUE = 1e6


def _model_names() -> list[str]:
    """Every registered kind's model names (canonical), in registration order."""
    return list(dict.fromkeys(m for k in kinds() for m in get_kind(k).models))


def calibration_from_dict(data: dict[str, Any], source: str = "calibration") -> Calibration:
    """Read back a calibration file written by ``pkmcal identify``
    (``pkmcal.identification.workflow.identify``), for any kind.

    The ``robot`` table is read by :func:`pkmcal.io.robot_file.robot_from_dict`; ``model`` must be one of
    its kind's models (canonical name) and ``parameters`` must hold each of its errors once, in its
    display unit.
    """
    from pkmcal.io.robot_file import robot_from_dict

    try:
        model = data["model"]
        robot_table = data["robot"]
        plist = data["parameters"]
    except KeyError as exc:
        raise PkmcalError(
            f"{source}: missing key {exc.args[0]!r} (is this a pkmcal calibration file?)"
        ) from None
    known = _model_names()
    if not isinstance(model, str) or model not in known:
        raise PkmcalError(f"{source}: model must be one of {', '.join(known)}, got {model!r}")
    robot = as_robot(robot_from_dict(robot_table, source=f"{source} (robot)"))
    kind = get_kind(robot.kind)
    if model not in kind.models:
        raise PkmcalError(
            f"{source}: model must be one of {', '.join(kind.models)} for a {kind.name} robot, got {model!r}"
        )
    layout = kind.models[model].layout
    if not isinstance(plist, list):
        raise PkmcalError(f"{source}: 'parameters' must be a list")
    values: dict[str, float] = {}
    for k, p in enumerate(plist):
        try:
            name, value, unit = p["name"], p["value"], p["unit"]
        except (KeyError, TypeError):
            raise PkmcalError(f"{source}: parameters[{k}] needs name, value and unit") from None
        if not isinstance(name, str) or name not in layout.names:
            raise PkmcalError(
                f"{source}: parameters[{k}] has name {name!r}, which is not a parameter of the {model} model"
            )
        if name in values:
            raise PkmcalError(f"{source}: parameter {name!r} is given twice (parameters[{k}])")
        if isinstance(value, bool) or not isinstance(value, int | float) or not np.isfinite(value):
            raise PkmcalError(f"{source}: parameter {name!r} has value {value!r}, expected a finite number")
        i = layout.index(name)
        if unit != layout.display_units[i]:
            raise PkmcalError(
                f"{source}: parameter {name!r} has unit {unit!r}, expected {layout.display_units[i]!r}"
            )
        if abs(value) > MAX_CALIBRATION_VALUE:
            raise PkmcalError(
                f"{source}: parameter {name!r} = {value!r} {unit} is not a plausible error "
                f"(at most {MAX_CALIBRATION_VALUE:g} {unit} in size)"
            )
        values[name] = float(value)
    missing = [n for n in layout.names if n not in values]
    if missing:
        raise PkmcalError(f"{source}: parameters missing: {', '.join(missing)}")
    dk = layout.from_display(np.array([values[n] for n in layout.names]))
    return Calibration(model=model, robot=robot, dk=dk, identification=None, info=data)
