"""The kind ``h4``: LIRMM's H4, four Delta legs on an articulated plate (x, y, z, the tool's turn) (issue 21).

Not registered yet (docs/conventions.md, "The H4"): the models are complete and tested
(``tests/test_h4.py``), the generic identification does not yet meet the conformance suite on them.

The kinematics are :mod:`pkmcal.robots.h4.kinematics` (frames, the 82 complete and 48 simplified errors,
the closures of the three-body plate, the simplified model's eighth-degree polynomial); this module binds
them to :class:`pkmcal.robots.base.RobotModel`. A pose is the TCP and the rotation of the central bar (the
tool is fixed to it): the complete model predicts all six rows of ``X`` (the bar tilts with real rods),
the simplified one the TCP and the bar's turn about ``z`` (``rz``; it keeps the bar level). A target is
``x, y, z, theta``: the TCP (mm) and the azimuth of the bar's ``y`` axis (degrees in files), which is not a
row of ``X``: :meth:`H4Complete.forward_operational` computes it. Joints ``q1 .. q4`` as for the rotary
Delta (0 = arm horizontal and outward, below horizontal negative; degrees in files).

Robot file (``kind = "h4"``)::

    [geometry]             # mm
    base_radius = 250.0
    arm_length = 375.0
    rod_length = 800.0
    rod_spacing = 60.0
    plate_offset = 60.0
    bar_length = 120.0
    tcp = [0.0, 0.0, -50.0]   # tool point in the bar frame

Plate targets (``[targets]``) are points on the bar (bar frame), the body the tool is on.

The central-bar plate has an internal singularity on the mirror plane ``x_TCP = 0`` (the two bodies' free
rotations are parallel there: docs/conventions.md): the forward and inverse models refuse a pose whose
scaled closure Jacobian is singular (:data:`~pkmcal.robots.h4.kinematics.SINGULAR_SIGMA`), compensation
refuses a target closer to it than :data:`NEAR_SINGULAR_SIGMA`, and :meth:`H4Complete.workspace_joints`
samples a workspace off it (:data:`WORKSPACE_X`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from pkmcal.errors import PkmcalError
from pkmcal.params import FloatArray, ParameterLayout, pose_error
from pkmcal.robots.base import ALL_POSE_ROWS, CompensationMethod, Kind, Pose, Robot, RobotModel
from pkmcal.robots.h4.kinematics import (
    BODY_OF_CHAIN,
    COMPLETE_LAYOUT,
    N_CHAINS,
    ROD_NAMES,
    SIMPLIFIED_LAYOUT,
    Chains,
    H4Geometry,
    SimpleChains,
    State,
    arm_ends,
    chains,
    forward,
    forward_simplified,
    home_state,
    inverse,
    inverse_simplified,
    jacobians,
    pose_sensitivity,
    scaled_sigma_min,
    simple_body_points,
    simple_chains,
    simple_elbows,
    simple_sensitivity,
    turned_tool,
)
from pkmcal.rotations import rotation_matrix

NAME = "h4"
JOINT_LAYOUT = ParameterLayout(names=tuple(f"q{i}" for i in range(1, 5)), units=("rad",) * 4)
OPERATIONAL = ParameterLayout(names=("x", "y", "z", "theta"), units=("mm", "mm", "mm", "rad"))
#: The rows of ``X`` a target stands for: the TCP and the turn about ``z`` (``theta`` is the bar's azimuth,
#: equal to ``rz`` to first order at a level bar, which is where the paper's first-order compensation
#: evaluates the sensitivity).
H4_OPERATIONAL_ROWS = (0, 1, 2, 5)
#: The rows the simplified model predicts (its bar is level).
SIMPLIFIED_POSE_ROWS = (0, 1, 2, 5)
GEOMETRY_KEYS = ("base_radius", "arm_length", "rod_length", "rod_spacing", "plate_offset", "bar_length")
#: The workspace of :meth:`H4Complete.workspace_joints`, as fractions of ``base_radius``: TCP ``x`` in this
#: range (off the singular plane ``x = 0``: 250 .. 400 mm for the example), ``y`` within this, ``z`` within
#: this below and above the height of the arms' level pose; the bar's azimuth within :data:`WORKSPACE_DEG`.
WORKSPACE_X = (1.0, 1.6)
WORKSPACE_Y = 0.4
WORKSPACE_Z = (-0.8, 0.2)
WORKSPACE_DEG = 30.0
#: A pose whose scaled closure Jacobian's smallest singular value
#: (:func:`~pkmcal.robots.h4.kinematics.scaled_sigma_min`) is below this is too close to the singular
#: plane: compensation refuses it and the workspace leaves it out (over the example's workspace the value
#: is 0.04-0.07; it falls as ``|x|`` towards the plane ``x = 0``, 0.01 at about 50 mm from it).
NEAR_SINGULAR_SIGMA = 0.01


def _q(q: ArrayLike) -> FloatArray:
    qa = np.atleast_2d(np.asarray(q, dtype=float))
    if qa.ndim != 2 or qa.shape[1] != N_CHAINS:
        raise PkmcalError(f"H4 joints must have shape (N, 4), got {qa.shape}")
    if not np.all(np.isfinite(qa)):
        raise PkmcalError("H4 joints must be finite numbers")
    return qa


def _x(x: ArrayLike) -> FloatArray:
    xa = np.atleast_2d(np.asarray(x, dtype=float))
    if xa.ndim != 2 or xa.shape[1] != 4 or not np.all(np.isfinite(xa)):
        raise PkmcalError(
            f"H4 targets must be finite numbers of shape (N, 4) (x, y, z, theta), got {xa.shape}"
        )
    return xa


class H4Complete(RobotModel):
    """The complete model: 82 errors (:data:`~pkmcal.robots.h4.kinematics.COMPLETE_LAYOUT`), the plate as
    three bodies, solved by Newton from the simplified model's solution."""

    kind = NAME
    model = "complete"
    layout: ClassVar[ParameterLayout] = COMPLETE_LAYOUT
    joints = JOINT_LAYOUT
    pose_rows: ClassVar[tuple[int, ...]] = ALL_POSE_ROWS
    operational_rows = H4_OPERATIONAL_ROWS
    rod_length_errors: ClassVar[tuple[str, ...]] = tuple(f"l{ij}" for ij in ROD_NAMES)

    def __init__(self, robot: Robot) -> None:
        super().__init__(robot)
        self.geometry: H4Geometry = robot.geometry
        g = self.geometry
        self._nominal = chains(g, robot.tool_vector)
        self._simple = simple_chains(g, robot.tool_vector)
        #: The plate's size (mm): the rotation columns' scale in the singularity measure.
        self._plate = g.plate_offset + g.rod_spacing / 2.0 + g.bar_length / 2.0

    @property
    def operational(self) -> ParameterLayout:
        """``x, y, z`` (mm) and ``theta`` (rad inside, degrees in files)."""
        return OPERATIONAL

    @property
    def characteristic_length(self) -> float:
        """The rods (mm)."""
        return self.geometry.rod_length

    def _ch(self, dk: ArrayLike | None) -> Chains:
        if dk is None:
            return self._nominal
        return chains(self.geometry, self.robot.tool_vector, self.layout.error_vector(dk, "dk"))

    def _start(self, q: FloatArray, ch: Chains) -> State:
        centre, theta, ok = forward_simplified(self._simple, q)
        if not np.all(ok):
            k = int(np.argmin(ok))
            raise pose_error("the H4 does not assemble at {pose} (the rods' spheres do not meet)", k, len(q))
        return home_state(q.shape[0], centre, theta, ch)

    def _state(self, q: ArrayLike, dk: ArrayLike | None) -> tuple[Chains, FloatArray, State]:
        qa = _q(q)
        ch = self._ch(dk)
        return ch, qa, forward(ch, qa, self._start(qa, ch), self._plate)

    def forward_pose(self, q: ArrayLike, dk: ArrayLike | None = None) -> Pose:
        """The TCP and the bar's rotation; ``extra`` the three bodies' :class:`State`."""
        ch, _, s = self._state(q, dk)
        return Pose(tcp=s.tcp(ch), R=s.R[:, 2].copy(), extra=s)

    def forward_operational(self, q: ArrayLike, dk: ArrayLike | None = None) -> FloatArray:
        """``[TCP, theta]`` (N, 4) (mm, rad)."""
        ch, _, s = self._state(q, dk)
        return np.concatenate([s.tcp(ch), s.theta()[:, None]], axis=1)

    def sensitivity(
        self, q: ArrayLike, dk: ArrayLike | None = None, *, pose: Pose | None = None
    ) -> FloatArray:
        """``S_C`` (N, 6, 82): ``-J_X^-1 J_k`` for the bar's centre and rotation, moved to the TCP."""
        if pose is not None and isinstance(pose.extra, State):
            ch, qa, s = self._ch(dk), _q(q), pose.extra
        else:
            ch, qa, s = self._state(q, dk)
        return pose_sensitivity(ch, qa, s, self._plate)

    def inverse_joints(
        self, x: ArrayLike, dk: ArrayLike | None = None, *, q_start: ArrayLike | None = None
    ) -> FloatArray:
        """Newton on the 18 closures and the 4 targets in the joints and the plate's 18 unknowns (from
        ``q_start``, the nominal inverse by default, and the plate of the simplified model at the target);
        ``(N, 4) -> (N, 4)``."""
        xa = _x(x)
        ch = self._ch(dk)
        q0 = self.inverse_nominal(xa) if q_start is None else _q(q_start).copy()
        n = xa.shape[0]
        Rz = rotation_matrix(np.stack([np.zeros(n), np.zeros(n), xa[:, 3]], axis=1))
        centre = xa[:, :3] - Rz @ ch.tool
        q, _ = inverse(ch, xa, q0, home_state(n, centre, xa[:, 3], ch), self._plate)
        return q

    def rod_closure(self, q: ArrayLike, pose: Pose, dk: ArrayLike | None = None) -> FloatArray:
        """``|B_ij - A_ij| - l_ij`` (N, 8) (mm) at the bodies of ``pose`` (a pose this model solved: its
        ``extra`` holds the bodies; another pose is solved forward first)."""
        qa = _q(q)
        ch = self._ch(dk)
        s = pose.extra if isinstance(pose.extra, State) else self._state(qa, dk)[2]
        A, _, _ = arm_ends(ch, qa)
        out = np.zeros((qa.shape[0], 2 * N_CHAINS))
        for i in range(N_CHAINS):
            k = BODY_OF_CHAIN[i]
            B = s.p[:, k, None, :] + np.einsum("nij,mj->nmi", s.R[:, k], ch.b[i])
            out[:, 2 * i : 2 * i + 2] = np.linalg.norm(B - A[:, i], axis=-1) - ch.rod[i]
        return out

    def inverse_nominal(self, x: ArrayLike) -> FloatArray:
        """The simplified model's closed-form inverse at the nominal geometry."""
        xa = _x(x)
        q, reach = inverse_simplified(self._simple, xa)
        if not np.all(reach):
            k, i = (int(v) for v in np.argwhere(~reach)[0])
            raise pose_error(f"{{pose}} is out of reach of chain {i + 1}", k, xa.shape[0], "target")
        return q

    def inverse_jacobian_nominal(self, q: ArrayLike) -> FloatArray:
        """``dq/dx`` (N, 4, 4) of the nominal simplified model, ``x = [TCP, theta]``: ``-(df/dq)^-1 df/dx``
        with ``f`` its four virtual rods."""
        qa = _q(q)
        sc = self._simple
        centre, theta, ok = forward_simplified(sc, qa)
        if not np.all(ok):
            k = int(np.argmin(ok))
            raise pose_error("the H4 does not assemble at {pose}", k, len(qa))
        # df/d[c, theta] from the simplified sensitivity's closure Jacobian; c = TCP - Rz(theta) t
        _, JX = simple_sensitivity(sc, qa, centre, theta)
        c, s = np.cos(theta), np.sin(theta)
        t = sc.tool
        dRt = np.stack([-s * t[0] - c * t[1], c * t[0] - s * t[1], np.zeros_like(c)], axis=1)
        Jx = JX.copy()
        Jx[:, :, 3] = JX[:, :, 3] - np.einsum("nki,ni->nk", JX[:, :, :3], dRt)
        th = qa + sc.q0
        E = simple_elbows(sc, qa)
        x = np.concatenate([centre + turned_tool(sc, theta), theta[:, None]], axis=1)
        e = simple_body_points(sc, x) - E
        dE = sc.arm[:, None] * (-np.sin(th)[..., None] * sc.w + np.cos(th)[..., None] * sc.v)
        dfdq = -np.einsum("nki,nki->nk", e, dE)
        if np.any(np.abs(dfdq) < 1e-9 * sc.rod * sc.arm):
            k = int(np.argmax((np.abs(dfdq) < 1e-9 * sc.rod * sc.arm).any(axis=1)))
            raise pose_error("the H4's arms are singular at {pose} (an arm in line with its rod)", k, len(qa))
        out: FloatArray = -Jx / dfdq[:, :, None]
        return out

    def check_near_singular(self, q: FloatArray, x: FloatArray, dk: ArrayLike | None, what: str) -> None:
        """Raise for joints whose plate is within :data:`NEAR_SINGULAR_SIGMA` of the singular plane (the
        complete model's plate, with the errors ``dk`` of a complete model, nominal for the simplified one:
        the real robot's plate is the complete model's)."""
        ch, qa, s = H4Complete._state(self, q, dk if self.layout is COMPLETE_LAYOUT else None)
        JX, _, _ = jacobians(ch, qa, s, errors=False)
        sig = scaled_sigma_min(JX, self._plate)
        bad = sig < NEAR_SINGULAR_SIGMA
        if np.any(bad):
            k = int(np.argmax(bad))
            which = f"target {k + 1} " if x.shape[0] > 1 else "target "
            raise PkmcalError(
                f"{what}: {which}({self._target_text(x[k])}) is too close to the H4's singular plane "
                f"(TCP x = 0: the plate swings sideways there; scaled smallest singular value {sig[k]:.3g}, "
                f"below {NEAR_SINGULAR_SIGMA}): move it off the plane"
            )

    def compensate(self, x: ArrayLike, dk: ArrayLike, method: CompensationMethod = "exact") -> FloatArray:
        """The generic compensation (eqs. 29-33, or Newton), refused near the singular plane."""
        q = super().compensate(x, dk, method)
        self.check_near_singular(q, np.asarray(x, dtype=float), dk, "compensation")
        return q

    def workspace_joints(
        self, n: int, rng: np.random.Generator, *, progress: Callable[[float], None] | None = None
    ) -> FloatArray:
        """``n`` joints of targets drawn in the workspace (:data:`WORKSPACE_X`, :data:`WORKSPACE_Y`,
        :data:`WORKSPACE_Z`, :data:`WORKSPACE_DEG`) within the robot's limits, every chain in reach and the
        plate at least :data:`NEAR_SINGULAR_SIGMA` from the singular plane (batched)."""
        R = self.geometry.base_radius
        level, _, ok = forward_simplified(self._simple, np.zeros((1, N_CHAINS)))
        if not ok[0]:
            raise PkmcalError("the H4 does not assemble with its arms level")
        z0 = float(level[0, 2] + self._simple.tool[2])
        lim = None if self.robot.joint_limits is None else np.asarray(self.robot.joint_limits)
        out: list[FloatArray] = []
        for _ in range(100):
            if sum(len(b) for b in out) >= n:
                break
            m = max(2 * n, 64)
            x = np.stack(
                [
                    rng.uniform(WORKSPACE_X[0] * R, WORKSPACE_X[1] * R, m),
                    rng.uniform(-WORKSPACE_Y * R, WORKSPACE_Y * R, m),
                    z0 + rng.uniform(WORKSPACE_Z[0] * R, WORKSPACE_Z[1] * R, m),
                    np.radians(rng.uniform(-WORKSPACE_DEG, WORKSPACE_DEG, m)),
                ],
                axis=1,
            )
            q, reach = inverse_simplified(self._simple, x)
            keep = reach.all(axis=1)
            if lim is not None:
                keep &= np.all((q >= lim[:, 0]) & (q <= lim[:, 1]), axis=1)
            q = q[keep]
            if not q.shape[0]:
                continue
            ch = self._nominal
            s = self._start(q, ch)
            JX, _, _ = jacobians(ch, q, s, errors=False)
            out.append(q[scaled_sigma_min(JX, self._plate) >= 2.0 * NEAR_SINGULAR_SIGMA])
        got = sum(len(b) for b in out)
        if got < n:
            raise PkmcalError(f"the H4's workspace gave {got} poses off its singular plane, fewer than {n}")
        result: FloatArray = np.concatenate(out)[:n]
        if progress is not None:
            progress(1.0)
        return result


class H4Simplified(H4Complete):
    """The simplified model (alias ``classical``): perfect parallelograms, one virtual rod per chain, the
    bodies translate and the bar stays level (:data:`~pkmcal.robots.h4.kinematics.SIMPLIFIED_LAYOUT`, 48
    errors); its forward model is the eighth-degree polynomial's root, its inverse closed form."""

    model = "simplified"
    layout: ClassVar[ParameterLayout] = SIMPLIFIED_LAYOUT
    pose_rows: ClassVar[tuple[int, ...]] = SIMPLIFIED_POSE_ROWS
    rod_length_errors: ClassVar[tuple[str, ...]] = tuple(f"LB_{i}" for i in range(1, 5))

    def _sc(self, dk: ArrayLike | None) -> SimpleChains:
        if dk is None:
            return self._simple
        return simple_chains(self.geometry, self.robot.tool_vector, self.layout.error_vector(dk, "dk"))

    def _solve(
        self, q: ArrayLike, dk: ArrayLike | None
    ) -> tuple[SimpleChains, FloatArray, FloatArray, FloatArray]:
        qa = _q(q)
        sc = self._sc(dk)
        centre, theta, ok = forward_simplified(sc, qa)
        if not np.all(ok):
            k = int(np.argmin(ok))
            raise pose_error("the H4 does not assemble at {pose} (the rods' spheres do not meet)", k, len(qa))
        return sc, qa, centre, theta

    def forward_pose(self, q: ArrayLike, dk: ArrayLike | None = None) -> Pose:
        sc, _, centre, theta = self._solve(q, dk)
        n = theta.shape[0]
        R = rotation_matrix(np.stack([np.zeros(n), np.zeros(n), theta], axis=1))
        return Pose(tcp=centre + turned_tool(sc, theta), R=R, extra=(centre, theta))

    def forward_operational(self, q: ArrayLike, dk: ArrayLike | None = None) -> FloatArray:
        sc, _, centre, theta = self._solve(q, dk)
        return np.concatenate([centre + turned_tool(sc, theta), theta[:, None]], axis=1)

    def sensitivity(
        self, q: ArrayLike, dk: ArrayLike | None = None, *, pose: Pose | None = None
    ) -> FloatArray:
        """``S`` (N, 6, 48): the TCP and the bar's turn (rows 0-2, 5)."""
        if pose is not None and isinstance(pose.extra, tuple) and len(pose.extra) == 2:
            sc, qa = self._sc(dk), _q(q)
            centre, theta = pose.extra
        else:
            sc, qa, centre, theta = self._solve(q, dk)
        S, _ = simple_sensitivity(sc, qa, centre, theta)
        return S

    def inverse_joints(
        self, x: ArrayLike, dk: ArrayLike | None = None, *, q_start: ArrayLike | None = None
    ) -> FloatArray:
        """Closed form per chain (the elbow out); ``(N, 4) -> (N, 4)``."""
        xa = _x(x)
        q, reach = inverse_simplified(self._sc(dk), xa)
        if not np.all(reach):
            k, i = (int(v) for v in np.argwhere(~reach)[0])
            raise pose_error(f"{{pose}} is out of reach of chain {i + 1}", k, xa.shape[0], "target")
        return q

    def rod_closure(self, q: ArrayLike, pose: Pose, dk: ArrayLike | None = None) -> FloatArray:
        """``|W_i - E_i| - l_i`` (N, 4) (mm) of the virtual rods, the bar's centre ``TCP - R t``."""
        qa = _q(q)
        sc = self._sc(dk)
        theta = np.arctan2(pose.R[:, 1, 0], pose.R[:, 0, 0])
        x = np.concatenate([pose.tcp, theta[:, None]], axis=1)
        e = simple_body_points(sc, x) - simple_elbows(sc, qa)
        out: FloatArray = np.linalg.norm(e, axis=-1) - sc.rod
        return out


def read_geometry(table: Mapping[str, Any], source: str) -> H4Geometry:
    """The ``[geometry]`` table (without ``tcp``); errors name ``source`` and the key."""
    unknown = sorted(set(table) - set(GEOMETRY_KEYS))
    if unknown:
        keys = ", ".join(GEOMETRY_KEYS)
        raise PkmcalError(f"{source}: unknown key(s) {', '.join(unknown)} in [geometry] (expected {keys})")
    missing = [k for k in GEOMETRY_KEYS if k not in table]
    if missing:
        raise PkmcalError(f"{source}: [geometry] needs {', '.join(missing)}")
    try:
        return H4Geometry(**{k: table[k] for k in GEOMETRY_KEYS})
    except PkmcalError as exc:
        raise PkmcalError(f"{source}: {exc}") from exc


def write_geometry(g: H4Geometry) -> dict[str, Any]:
    """The ``[geometry]`` table of ``g``."""
    return {k: getattr(g, k) for k in GEOMETRY_KEYS}


def check_robot(robot: Robot, source: str) -> None:
    """The H4 assembles in its workspace (with its arms level the plate sits on the singular plane)."""
    try:
        model = H4Complete(robot)
        model.forward_pose(model.workspace_joints(1, np.random.default_rng(0)))
    except PkmcalError as exc:
        raise PkmcalError(f"{source}: the H4 does not assemble in its workspace: {exc}") from exc


def demo_geometry() -> H4Geometry:
    """The issue's example H4 (``examples/h4.toml``)."""
    return H4Geometry(
        base_radius=250.0,
        arm_length=375.0,
        rod_length=800.0,
        rod_spacing=60.0,
        plate_offset=60.0,
        bar_length=120.0,
    )


def default_robot() -> Robot:
    """:func:`demo_geometry` with a tool 50 mm below the bar."""
    return Robot(kind=NAME, geometry=demo_geometry(), tool=(0.0, 0.0, -50.0))


KIND = Kind(
    name=NAME,
    geometry_type=H4Geometry,
    models={"complete": H4Complete, "simplified": H4Simplified},
    read_geometry=read_geometry,
    write_geometry=write_geometry,
    check_robot=check_robot,
    default_robot=default_robot,
    joint_display="deg",
    aliases={"classical": "simplified"},
    classical_model="simplified",
)

__all__ = [
    "COMPLETE_LAYOUT",
    "KIND",
    "SIMPLIFIED_LAYOUT",
    "H4Complete",
    "H4Geometry",
    "H4Simplified",
    "default_robot",
    "demo_geometry",
]
