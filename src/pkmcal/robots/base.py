"""The contract every robot kind implements, and the generic robot a robot file describes.

A *kind* (the rotary Delta, the linear Delta, ...) is one module under :mod:`pkmcal.robots` that exports a
:class:`Kind`: its name, its geometry dataclass (which reads and writes its own ``[geometry]`` table of the
robot file) and its error models, each a subclass of :class:`RobotModel`. The generic code
(identification, compensation, simulation, the files, the report, the command line) is written once
against :class:`RobotModel` and :class:`Robot` and never imports a kind: it asks the registry
(:mod:`pkmcal.robots`) for one by name.

Conventions of the contract (docs/architecture.md):

* Arrays are batched, poses first: joints ``q`` ``(N, n_q)`` in the units of :attr:`RobotModel.joints`
  (``rad`` for a revolute actuator, ``mm`` for a prismatic one), targets ``x`` ``(N, n_op)`` (mm),
  errors ``dk`` ``(n,)`` in the order and internal units of :attr:`RobotModel.layout`.
* The complete pose is ``X = [x, y, z, alpha_x, alpha_y, alpha_z]``: the TCP (mm) and the plate
  rotation vector (rad), base frame. :meth:`RobotModel.sensitivity` returns all six rows, ``(N, 6, n)``;
  the rows a model does not predict (:attr:`RobotModel.pose_rows`: the classical virtual-rod models
  predict positions only) are zero.
* The tool ``t`` (plate frame, mm) and the named plate targets belong to the :class:`Robot`, not to the
  kind: the TCP of a pose is ``C = O_p + R t`` and a target ``p`` on the plate is at ``C + R (p - t)``.
"""

from __future__ import annotations

import abc
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar, Literal

import numpy as np
from numpy.typing import ArrayLike

from pkmcal.errors import PkmcalError
from pkmcal.params import FloatArray, ParameterLayout
from pkmcal.rotations import skew

CompensationMethod = Literal["approx", "exact"]
COMPENSATION_METHODS: tuple[CompensationMethod, ...] = ("approx", "exact")

#: The six rows of a complete pose ``X`` and their units.
POSE_NAMES = ("x", "y", "z", "alpha_x", "alpha_y", "alpha_z")
POSE_UNITS = ("mm", "mm", "mm", "rad", "rad", "rad")
POSITION_ROWS = (0, 1, 2)
#: The rows of ``X`` that are the plate's rotation vector.
ROTATION_ROWS = (3, 4, 5)
#: What the files call each row of ``X`` (the measurement files' columns; a target file's, for the rows
#: a target gives): ``x, y, z`` (mm) and ``rx, ry, rz`` (the rotation vector, degrees in files).
POSE_COLUMNS = ("x", "y", "z", "rx", "ry", "rz")
ALL_POSE_ROWS = (0, 1, 2, 3, 4, 5)

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Robot:
    """One robot as its robot file describes it: a kind's nominal geometry and the generic parts.

    Attributes
    ----------
    kind : str
        Registered kind name (``"delta"``, ``"linear_delta"``, ...), see :func:`pkmcal.robots.get_kind`.
    geometry : object
        The kind's geometry dataclass (frozen; nominal dimensions, mm). A geometry that keeps the tool
        for its kernels defines ``with_tool(tool) -> geometry`` (itself when it holds that tool already):
        it is then given :attr:`tool`.
    tool : tuple of 3 float
        Tool vector ``t`` from the plate origin to the TCP, plate frame (mm).
    targets : tuple of (str, (x, y, z))
        Named measurement targets on the plate, plate frame (mm); may be empty.
    name, serial : str
        For reports; empty when not given.
    joint_limits : tuple of (min, max) per joint, or None
        Joint range in the joints' internal units (rad or mm); ``None`` when not given.
    firmware : mapping
        The robot file's ``[firmware]`` table (empty when not given): the firmware the robot runs
        (``name``) and what ties its carriage coordinates to the joints (the kind's
        :class:`~pkmcal.robots.firmware.Firmware` reads it). Keys are the firmware's.
    """

    kind: str
    geometry: Any
    tool: Vec3 = (0.0, 0.0, 0.0)
    targets: tuple[tuple[str, Vec3], ...] = ()
    name: str = ""
    serial: str = ""
    joint_limits: tuple[tuple[float, float], ...] | None = None
    firmware: Mapping[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        t = np.asarray(self.tool, dtype=float)
        if t.shape != (3,) or not np.all(np.isfinite(t)):
            raise PkmcalError(f"the tool must be 3 finite numbers (mm, plate frame), got {self.tool!r}")
        object.__setattr__(self, "tool", (float(t[0]), float(t[1]), float(t[2])))
        # One source of truth for the tool: a kind geometry that keeps a tool of its own (for its kernels)
        # defines ``with_tool(tool)`` and is given this robot's tool.
        with_tool = getattr(self.geometry, "with_tool", None)
        if callable(with_tool):
            object.__setattr__(self, "geometry", with_tool(self.tool))
        names = [n for n, _ in self.targets]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise PkmcalError(f"duplicated target name(s) {', '.join(dup)}")

    @property
    def tool_vector(self) -> FloatArray:
        """The tool ``t``, shape (3,) (mm, plate frame)."""
        return np.array(self.tool, dtype=float)

    def target(self, name: str) -> FloatArray:
        """Position of the named plate target, plate frame (mm), shape (3,)."""
        for n, p in self.targets:
            if n == name:
                return np.array(p, dtype=float)
        known = ", ".join(n for n, _ in self.targets) or "none defined"
        raise PkmcalError(f"unknown target {name!r} (the robot file's [targets]: {known})")

    def with_tool(self, tool: ArrayLike) -> Robot:
        """The same robot with another tool (plate frame, mm)."""
        t = np.asarray(tool, dtype=float).reshape(-1)
        if t.shape != (3,):
            raise PkmcalError(f"the tool must be 3 numbers (mm, plate frame), got {tool!r}")
        return replace(self, tool=(float(t[0]), float(t[1]), float(t[2])))


@dataclass(frozen=True)
class Pose:
    """Solved poses of a model.

    Attributes
    ----------
    tcp : ndarray, shape (N, 3)
        TCP position (mm), base frame.
    R : ndarray, shape (N, 3, 3)
        Plate rotation (plate to base); the identity for models that do not predict it.
    extra : object, optional
        Whatever the kind wants back in :meth:`RobotModel.sensitivity` (``pose=``) to save work.
    """

    tcp: FloatArray
    R: FloatArray
    extra: Any = field(default=None, repr=False, compare=False)


class RobotModel(abc.ABC):
    """One error model of one kind, bound to a robot (nominal geometry, tool, targets, limits).

    Subclasses set the class attributes and implement the abstract methods; the others have generic
    defaults a kind may override for speed. Instances are immutable.
    """

    #: Registered kind name.
    kind: ClassVar[str]
    #: Model name within the kind (``"complete"``, ``"classical"``, ...).
    model: ClassVar[str]
    #: The error vector ``dk``.
    layout: ClassVar[ParameterLayout]
    #: The joints ``q1 .. q_nq``, units ``"rad"`` or ``"mm"``.
    joints: ClassVar[ParameterLayout]
    #: Rows of ``X`` the model predicts (the classical virtual-rod models: positions only).
    pose_rows: ClassVar[tuple[int, ...]] = ALL_POSE_ROWS
    #: Rows of ``X`` a target gives (eq. 31): 3 for the Deltas, 4 for an H4, 6 for a hexapod.
    operational_rows: ClassVar[tuple[int, ...]] = POSITION_ROWS
    #: Names of the :attr:`layout`'s rod length errors, one per rod, in the order of the rods (the effects
    #: that act on the rods, e.g. the payload's sag in a Monte-Carlo study, use them); empty for a model
    #: without them.
    rod_length_errors: ClassVar[tuple[str, ...]] = ()

    #: The kind's own geometry object for its kinematics (with the robot's tool), set by the kind.
    geometry: Any

    def __init__(self, robot: Robot) -> None:
        if robot.kind != self.kind:
            raise PkmcalError(f"a {self.kind} model cannot hold a {robot.kind} robot")
        self._robot = robot

    @property
    def robot(self) -> Robot:
        """The robot this model is bound to."""
        return self._robot

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self._robot!r})"

    def __eq__(self, other: object) -> bool:
        return type(other) is type(self) and other.robot == self.robot

    def __hash__(self) -> int:
        return hash((type(self), self._robot))

    @property
    def n_joints(self) -> int:
        """Number of joints."""
        return self.joints.size

    @property
    def operational(self) -> ParameterLayout:
        """Names and internal units of a target's coordinates, in order (``(N, n_op)`` targets): the
        target files' columns (angles in degrees there).

        By default the :attr:`operational_rows`, named as the files name the rows of ``X``
        (:data:`POSE_COLUMNS`): ``x, y, z`` in mm for the Deltas. A kind whose targets are not rows of
        ``X`` (an H4's turn of the tool) overrides it with :meth:`forward_operational`.
        """
        rows = self.operational_rows
        return ParameterLayout(
            names=tuple(POSE_COLUMNS[r] for r in rows), units=tuple(POSE_UNITS[r] for r in rows)
        )

    @property
    def target_defaults(self) -> Mapping[str, float]:
        """Target coordinates a target file may leave out, and the value each then takes (internal units):
        none by default (the HEXA's orientation keeps its home value)."""
        return {}

    @property
    def rotation_rows(self) -> tuple[int, ...]:
        """The rows of :data:`ROTATION_ROWS` in :attr:`pose_rows`: the parts of the plate's rotation the
        model predicts (all three for a plate that turns freely, ``(5,)`` for one that turns about the
        base's z only, none for a plate that never turns)."""
        return tuple(r for r in ROTATION_ROWS if r in self.pose_rows)

    @property
    def predicts_orientation(self) -> bool:
        """Whether the model predicts any part of the plate's rotation (:attr:`rotation_rows`): a measured
        orientation can then be used, on those rows."""
        return bool(self.rotation_rows)

    @property
    def plate_turns(self) -> bool:
        """Whether the model's plate may turn (any of :data:`ROTATION_ROWS` predicted): a point on the
        plate then moves with the rotation."""
        return bool(self.rotation_rows)

    def with_robot(self, robot: Robot) -> RobotModel:
        """The same model bound to another robot of the same kind."""
        return type(self)(robot)

    def with_tool(self, tool: ArrayLike) -> RobotModel:
        """The same model with another tool (plate frame, mm)."""
        return self.with_robot(self._robot.with_tool(tool))

    @property
    @abc.abstractmethod
    def characteristic_length(self) -> float:
        """A length of the robot (mm) that bounds plausible errors and tools (the Deltas: the rods): see
        the sanity checks and the tool checks of the command line."""

    # ------------------------------------------------------------------------------------- kinematics
    @abc.abstractmethod
    def forward_pose(self, q: ArrayLike, dk: ArrayLike | None = None) -> Pose:
        """Exact forward model with errors ``dk`` (zero by default): joints ``(N, n_q)`` to poses.

        Raises :class:`~pkmcal.errors.PkmcalError` naming the pose for one that cannot be assembled, is
        singular or does not converge.
        """

    @abc.abstractmethod
    def sensitivity(
        self, q: ArrayLike, dk: ArrayLike | None = None, *, pose: Pose | None = None
    ) -> FloatArray:
        """``S_C = dX/dk`` at joints ``q`` and errors ``dk``, eq. (21), analytic; shape ``(N, 6, n)``.

        ``pose``, when given, is :meth:`forward_pose` at the same ``q`` and ``dk`` (to save a solve).
        Rows not in :attr:`pose_rows` are zero.
        """

    @abc.abstractmethod
    def inverse_joints(
        self, x: ArrayLike, dk: ArrayLike | None = None, *, q_start: ArrayLike | None = None
    ) -> FloatArray:
        """Exact inverse of the model with errors ``dk``: targets ``(N, n_op)`` (mm) to joints ``(N, n_q)``.

        Raises for a target out of reach, a singular pose or a solver that did not converge.
        """

    @abc.abstractmethod
    def rod_closure(self, q: ArrayLike, pose: Pose, dk: ArrayLike | None = None) -> FloatArray:
        """How far each rod of the model is from its length at joints ``q`` and plate ``pose`` (mm).

        ``|A B| - l`` per rod (the virtual rods of a classical model), shape ``(N, n_rods)``: zero at a pose
        the model solved (forward or inverse), to the solver's tolerance.
        """

    @abc.abstractmethod
    def inverse_nominal(self, x: ArrayLike) -> FloatArray:
        """``IPR_S(x, k_S)`` of the nominal (error-free) robot, eq. (29); ``(N, n_op) -> (N, n_q)``."""

    @abc.abstractmethod
    def inverse_jacobian_nominal(self, q: ArrayLike) -> FloatArray:
        """``J_S^m(q)`` of the nominal robot, ``dq = J_S^m dx``, eq. (32); shape ``(N, n_q, n_op)``."""

    @abc.abstractmethod
    def workspace_joints(
        self, n: int, rng: np.random.Generator, *, progress: Callable[[float], None] | None = None
    ) -> FloatArray:
        """``n`` well-conditioned joint configurations spread over the workspace, shape ``(n, n_q)``."""

    # ------------------------------------------------------------------------------- generic defaults
    def forward_operational(self, q: ArrayLike, dk: ArrayLike | None = None) -> FloatArray:
        """Operational coordinates of the exact model, ``(N, n_q) -> (N, n_op)`` (TCP for the Deltas)."""
        pose = self.forward_pose(q, dk)
        if self.operational_rows == POSITION_ROWS:
            return pose.tcp
        raise NotImplementedError(f"{type(self).__name__} must give its operational coordinates")

    def point_sensitivity(
        self, q: ArrayLike, points: ArrayLike, dk: ArrayLike | None = None, *, pose: Pose | None = None
    ) -> FloatArray:
        """Sensitivity of plate points ``p`` (plate frame, shape (N, 3)): ``S_pos - [R (p - t)]x S_rot``.

        Returns shape ``(N, 3, n)``.
        """
        sol = self.forward_pose(q, dk) if pose is None else pose
        S = self.sensitivity(q, dk, pose=sol)
        rel = np.asarray(points, dtype=float) - self._robot.tool_vector
        v = np.einsum("nij,nj->ni", sol.R, rel)
        return S[:, :3, :] - skew(v) @ S[:, 3:, :]

    def plate_points(self, pose: Pose, points: ArrayLike) -> FloatArray:
        """Base-frame positions of plate points ``p`` (plate frame, (N, 3)) at ``pose``: ``C + R (p - t)``."""
        rel = np.asarray(points, dtype=float) - self._robot.tool_vector
        return pose.tcp + np.einsum("nij,nj->ni", pose.R, rel)

    def check_targets(self, x: FloatArray, what: str) -> None:  # noqa: B027 - optional hook
        """Raise for targets the kind knows are out of its workspace (e.g. above the base); none by
        default.
        """

    def check_joints(self, q: FloatArray, x: FloatArray, what: str) -> None:
        """Raise for joints outside the robot's ``[limits]``, naming the target."""
        limits = self._robot.joint_limits
        if limits is None:
            return
        lim = np.asarray(limits, dtype=float)
        bad = (q < lim[:, 0]) | (q > lim[:, 1])
        if np.any(bad):
            k, j = (int(v) for v in np.argwhere(bad)[0])
            unit = self.joints.display_units[j]
            scale = float(self.joints.display_scale()[j])
            # A batch of one names no number (the caller names the file row).
            which = f"target {k + 1} " if x.shape[0] > 1 else "target "
            raise PkmcalError(
                f"{what}: {which}({self._target_text(x[k])}) needs "
                f"{self.joints.names[j]} = {q[k, j] * scale:.6g} {unit}, outside the robot's joint limits "
                f"[{lim[j, 0] * scale:.6g}, {lim[j, 1] * scale:.6g}] {unit}"
            )

    def _target_text(self, x: FloatArray) -> str:
        """One target in words: ``"1, 2, 3 mm"`` for positions, each coordinate named with its unit when
        the target holds an angle (degrees)."""
        op = self.operational
        if x.shape != (op.size,) or all(u == "mm" for u in op.units):
            return f"{', '.join(f'{c:.6g}' for c in x)} mm"
        shown = x * op.display_scale()
        return ", ".join(
            f"{n} {v:.6g} {u}" for n, v, u in zip(op.names, shown, op.display_units, strict=True)
        )

    def compensate(self, x: ArrayLike, dk: ArrayLike, method: CompensationMethod = "exact") -> FloatArray:
        """Joints that put the TCP of the robot with errors ``dk`` on targets ``x`` (eqs. 29-33).

        ``"approx"``: the paper's first-order approximated complete inverse; ``"exact"``: Newton on the
        complete model from it. Generic (:mod:`pkmcal.compensation`); a kind may override it for speed.
        """
        from pkmcal import compensation

        if method not in COMPENSATION_METHODS:
            raise PkmcalError(f"method must be one of {', '.join(COMPENSATION_METHODS)}, got {method!r}")
        xa = np.asarray(x, dtype=float)
        self.check_targets(xa, "compensation")
        if method == "approx":
            q = compensation.compensate_approximate(self, xa, dk)
        else:
            q = compensation.compensate_exact(self, xa, dk)
        self.check_joints(q, xa, "compensation")
        return q


GeometryReader = Callable[[Mapping[str, Any], str], Any]


@dataclass(frozen=True)
class StudyOption:
    """One option of a kind's ``reproduce`` study: ``--name`` (underscores as hyphens) on the command line.

    Attributes
    ----------
    name : str
        The keyword of the study's ``reproduce`` function (``noise_mm``).
    default : int or float
        Its default (the study config's; a test checks they agree); its type is the option's.
    help : str
        The option's help, units named.
    """

    name: str
    default: int | float
    help: str


@dataclass(frozen=True)
class StudySpec:
    """A kind's ``pkmcal reproduce`` study, found through the registry (:attr:`Kind.study`).

    The command line builds ``pkmcal reproduce <command>`` from it without importing the study (whose
    module is imported when the command runs): ``--out`` (default ``out/<command>``) and the
    :attr:`options`. The study module's ``reproduce(**options)`` returns a
    :class:`pkmcal.studies.summary.Reproduced` (its result, summary and figure labels).

    Attributes
    ----------
    command : str
        The command's name (``"delta"``, ``"linear-delta"``, ``"hexa"``).
    module : str
        The study module (``"pkmcal.studies.rotary_delta"``).
    help : str
        The command's help.
    title : str
        What is simulated, in the progress line (``"the Delta"``).
    options : tuple of StudyOption
        The study's options, in the order of ``--help``.
    """

    command: str
    module: str
    help: str
    title: str
    options: tuple[StudyOption, ...] = ()


@dataclass(frozen=True)
class Kind:
    """A registered robot kind.

    Attributes
    ----------
    name : str
        The robot file's ``kind``.
    geometry_type : type
        Its geometry dataclass.
    models : mapping of str to RobotModel subclass
        Its error models by name; the first is the default (``"complete"``).
    read_geometry : callable
        ``(table, source) -> geometry``: the ``[geometry]`` table of a robot file without ``tcp``, keys
        named in its errors.
    write_geometry : callable
        ``geometry -> dict``: the same table (TOML-ready numbers).
    check_robot : callable
        ``(robot, source) -> None``: raise for a robot that cannot be assembled or looks like metres.
    default_robot : callable
        ``() -> Robot``: the built-in nominal robot of the kind (studies, ``simulate`` without a file).
    aliases : mapping of str to str
        Other accepted model names (``"classical"`` for ``"simplified"``, ...).
    joint_display : str
        Unit of the joints in the measurement files: ``"deg"`` or ``"mm"``.
    robot_of : callable, optional
        ``geometry -> Robot`` for a kind whose geometry object also carries a tool and targets (the
        rotary Delta's :class:`~pkmcal.robots.rotary_delta.classical.DeltaGeometry`), so that library calls
        may pass that object where a :class:`Robot` is expected.
    firmware : mapping of str to Firmware, optional
        The controller firmware this kind's robots run, by name (``"klipper"``, ``"reprap"``,
        ``"marlin"`` for the linear Delta; none for the rotary Delta): import, export and G-code filtering
        reach them here (:class:`pkmcal.robots.firmware.Firmware`).
    probe_model : str, optional
        The model identification uses by default for data without a measured position (heights and
        distances only), when it is not the default model: the linear Delta's ``"classical"`` (its
        firmware's virtual rods; heights and distances do not see per-rod errors well enough to fit them).
    classical_model : str, optional
        The kind's classical model, the one the calibration the paper improves on identifies (the
        Deltas' virtual rods): the Monte-Carlo study's ``classical`` strategy identifies it. ``None``
        for a kind without one.
    config_tolerances : mapping of str to mapping of str to float
        Per model, how well a robot file's values are known for some parameters (display units): the
        identification holds such a parameter at the file's value where the data determine it worse than
        that, and uses the tolerance as a prior otherwise
        (:mod:`pkmcal.identification.config_priors`).
    study : StudySpec, optional
        The kind's ``pkmcal reproduce`` study (the paper's comparison on a robot of the kind).
    """

    name: str
    geometry_type: type
    models: Mapping[str, type[RobotModel]]
    read_geometry: GeometryReader
    write_geometry: Callable[[Any], dict[str, Any]]
    check_robot: Callable[[Robot, str], None]
    default_robot: Callable[[], Robot]
    aliases: Mapping[str, str] = field(default_factory=dict)
    joint_display: str = "deg"
    robot_of: Callable[[Any], Robot] | None = None
    firmware: Mapping[str, Any] = field(default_factory=dict)
    probe_model: str | None = None
    classical_model: str | None = None
    config_tolerances: Mapping[str, Mapping[str, float]] = field(default_factory=dict)
    study: StudySpec | None = None

    def __post_init__(self) -> None:
        if not self.models:
            raise PkmcalError(f"the {self.name} kind has no error model")
        for what, name in (("probe_model", self.probe_model), ("classical_model", self.classical_model)):
            if name is not None and name not in self.models:
                have = ", ".join(self.models)
                raise PkmcalError(f"the {self.name} kind's {what} {name!r} is not one of its models ({have})")

    def model_for(self, has_positions: bool) -> str:
        """The model identification uses when none is asked for: the default one (the first), or
        :attr:`probe_model` for data without a measured position."""
        if not has_positions and self.probe_model is not None:
            return self.probe_model
        return next(iter(self.models))

    def firmware_named(self, name: str) -> Any:
        """The firmware ``name`` of this kind, or a clear error naming those it has."""
        if name not in self.firmware:
            have = ", ".join(self.firmware) or "none"
            raise PkmcalError(
                f"the {self.name} kind has no firmware {name!r} (its firmware: {have}); firmware import, "
                "export and G-code filtering are for printer-like kinds such as linear_delta"
            )
        return self.firmware[name]

    def model_name(self, name: str) -> str:
        """The canonical model name of ``name`` (an alias resolved), or a clear error."""
        canon = self.aliases.get(name, name)
        if canon not in self.models:
            names = ", ".join([*self.models, *self.aliases])
            raise PkmcalError(f"the {self.name} kind has no model {name!r} (expected one of {names})")
        return canon

    def model(self, robot: Robot, name: str = "complete") -> RobotModel:
        """The error model ``name`` bound to ``robot``."""
        return self.models[self.model_name(name)](robot)
