"""The kind ``hexa``: Pierrot's HEXA, six rotary arms and six rods carrying a 6-dof plate (issue 20).

The kinematics are :mod:`pkmcal.robots.hexa.kinematics` (frames, the 72 complete errors, the closures);
this module binds them to :class:`pkmcal.robots.base.RobotModel`. A pose is the full 6-dof pose of the
plate: the model predicts all six rows of ``X``, and a target is ``x, y, z, rx, ry, rz`` (the TCP, mm, and
the plate's rotation vector, degrees in files). Joints ``q1 .. q6``, right-handed about each actuator's
axis, degrees in files.

Robot file (``kind = "hexa"``)::

    [geometry]                      # mm; chains i = 1..6, base frame z up, the plate below the base
    base_points = [[x, y, z], ...]  # where actuator axis i passes
    axes = [[ux, uy, uz], ...]      # actuator axes (normalised when read)
    arm_zero = [[wx, wy, wz], ...]  # arms at q = 0 (made orthogonal to the axis when read)
    arm_length = 250.0              # one number or a list of 6
    rod_length = 650.0              # one number or a list of 6
    plate_points = [[x, y, z], ...] # rod ends on the plate, plate frame; points may coincide (3-2-1)
    tcp = [0.0, 0.0, -100.0]        # tool point, plate frame

The forward model starts Newton from the plate's home pose (identity orientation, centred under the base
points, at the height the rods reach from level arms) and refuses an assembly with a plate point above its
elbow or a chain whose elbow is not out (the inverse's branch). Two models: ``complete`` (72 errors) and
``simplified`` (alias ``321``, the kind's classical model: a 3-2-1 platform's coincident plate points, 63
errors, the forward model in closed form).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from pkmcal.errors import PkmcalError
from pkmcal.params import FloatArray, ParameterLayout, pose_error
from pkmcal.robots.base import ALL_POSE_ROWS, Kind, Pose, Robot, RobotModel, StudyOption, StudySpec
from pkmcal.robots.hexa.kinematics import (
    COMPLETE_LAYOUT,
    N_CHAINS,
    SIMPLIFIED_LAYOUT,
    Chains,
    HexaGeometry,
    chains,
    elbows,
    forward,
    forward_321,
    groups_321,
    inverse,
    inverse_reach,
    joint_jacobian,
    pose_sensitivity,
    simplified_to_complete,
    tcp_rows,
)
from pkmcal.rotations import left_jacobian, rotation_matrix, rotation_vector, skew

NAME = "hexa"
JOINT_LAYOUT = ParameterLayout(names=tuple(f"q{i}" for i in range(1, 7)), units=("rad",) * 6)
GEOMETRY_KEYS = ("base_points", "axes", "arm_zero", "arm_length", "rod_length", "plate_points")
#: The workspace of :meth:`HexaComplete.workspace_joints`: plate positions within these offsets of home
#: (x, y, z, mm) and rotations within this angle (deg) about a random axis.
WORKSPACE_MM = (120.0, 120.0, 80.0)
WORKSPACE_DEG = 8.0
#: A workspace pose is kept when its closure Jacobian's condition number is below this (rows scaled to unit
#: length, the rotation columns divided by the plate's radius: 3.5 at the demo's home).
WORKSPACE_COND = 20.0


def _home(ch: Chains) -> tuple[FloatArray, FloatArray]:
    """The plate's home pose: identity orientation, centred under the base points, at the height where
    the rods, from elbows with level arms, reach the plate on average (the forward model's start)."""
    E0 = elbows(ch, np.zeros((1, N_CHAINS)))[0]
    centre = ch.B.mean(axis=0)
    horizontal = np.linalg.norm(centre[:2] + ch.c[:, :2] - E0[:, :2], axis=1)
    drop = np.sqrt(np.maximum(ch.rod**2 - horizontal**2, 1.0)) - ch.c[:, 2]
    p = np.array([centre[0], centre[1], float(np.mean(E0[:, 2] - drop))])
    return p, np.eye(3)


def _closure_rows(ch: Chains, R: FloatArray, d: FloatArray, radius: float) -> FloatArray:
    """``J_X`` (N, 6, 6) with the rotation columns divided by ``radius`` (a unit-consistent conditioning)."""
    Rc = np.einsum("nij,kj->nki", R, ch.c)
    return np.concatenate([d, np.cross(Rc, d) / radius], axis=-1)


class HexaComplete(RobotModel):
    """The complete model: 12 errors per chain (:data:`~pkmcal.robots.hexa.kinematics.COMPLETE_LAYOUT`)."""

    kind = NAME
    model = "complete"
    layout = COMPLETE_LAYOUT
    joints = JOINT_LAYOUT
    pose_rows = ALL_POSE_ROWS
    operational_rows = ALL_POSE_ROWS
    rod_length_errors = tuple(f"l{i}" for i in range(1, 7))

    def __init__(self, robot: Robot) -> None:
        super().__init__(robot)
        self.geometry: HexaGeometry = robot.geometry
        self._nominal = chains(self.geometry, None)
        self._home_p, self._home_R = _home(self._nominal)
        c = self._nominal.c
        self._radius = max(float(np.linalg.norm(c - c.mean(axis=0), axis=1).max()), 1.0)

    @property
    def target_defaults(self) -> Mapping[str, float]:
        """A target file with ``x, y, z`` only keeps the plate's home orientation (``rx, ry, rz``)."""
        rv = rotation_vector(self._home_R[None])[0]
        return {"rx": float(rv[0]), "ry": float(rv[1]), "rz": float(rv[2])}

    @property
    def characteristic_length(self) -> float:
        """The longest rod (mm)."""
        return float(max(self.geometry.rod_length))

    def _q(self, q: ArrayLike) -> FloatArray:
        qa = np.atleast_2d(np.asarray(q, dtype=float))
        if qa.ndim != 2 or qa.shape[1] != N_CHAINS:
            raise PkmcalError(f"HEXA joints must have shape (N, 6), got {qa.shape}")
        if not np.all(np.isfinite(qa)):
            raise PkmcalError("HEXA joints must be finite numbers")
        return qa

    def _ch(self, dk: ArrayLike | None) -> Chains:
        return self._nominal if dk is None else chains(self.geometry, self.layout.error_vector(dk, "dk"))

    def _solve(self, q: ArrayLike, dk: ArrayLike | None) -> tuple[Chains, FloatArray, Pose]:
        qa = self._q(q)
        ch = self._ch(dk)
        n = qa.shape[0]
        p, R, E, d = self._assemble(ch, qa)
        P = E + d
        above = P[..., 2] >= E[..., 2]
        if np.any(above):
            k, i = (int(x) for x in np.argwhere(above)[0])
            raise pose_error(f"the HEXA's assembly at {{pose}} has plate point {i + 1} above its elbow", k, n)
        q_out = inverse(ch, p, R)
        turned = np.abs(np.angle(np.exp(1j * (q_out - qa)))) > 1e-6
        if np.any(turned):
            k, i = (int(x) for x in np.argwhere(turned)[0])
            raise pose_error(
                f"the HEXA's assembly at {{pose}} has chain {i + 1}'s elbow in (a branch change)", k, n
            )
        tcp = p + np.einsum("nij,j->ni", R, self.robot.tool_vector)
        return ch, qa, Pose(tcp=tcp, R=R, extra=(p, d))

    def _assemble(self, ch: Chains, q: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """The plate's pose ``p, R``, the elbows and ``d = P - E`` at joints ``q``: Newton from home."""
        n = q.shape[0]
        p0 = np.broadcast_to(self._home_p, (n, 3)).copy()
        R0 = np.broadcast_to(self._home_R, (n, 3, 3)).copy()
        return forward(ch, q, p0, R0)

    def forward_pose(self, q: ArrayLike, dk: ArrayLike | None = None) -> Pose:
        return self._solve(q, dk)[2]

    def forward_operational(self, q: ArrayLike, dk: ArrayLike | None = None) -> FloatArray:
        """``[TCP, rotation vector of the plate]`` (N, 6) (mm, rad)."""
        pose = self.forward_pose(q, dk)
        return np.concatenate([pose.tcp, rotation_vector(pose.R)], axis=1)

    def sensitivity(
        self, q: ArrayLike, dk: ArrayLike | None = None, *, pose: Pose | None = None
    ) -> FloatArray:
        """``S_C`` (N, 6, 72): the TCP and the plate's rotation (left perturbation). ``pose``, the forward
        solution at the same joints and errors, saves the solve."""
        if pose is not None and isinstance(pose.extra, tuple) and len(pose.extra) == 2:
            ch, qa, sol = self._ch(dk), self._q(q), pose
        else:
            ch, qa, sol = self._solve(q, dk)
        _, d = sol.extra
        S, _ = pose_sensitivity(ch, qa, sol.R, d)
        return tcp_rows(S, sol.R, self.robot.tool_vector)

    def _plate(self, x: ArrayLike) -> tuple[FloatArray, FloatArray]:
        xa = np.atleast_2d(np.asarray(x, dtype=float))
        if xa.ndim != 2 or xa.shape[1] != 6:
            raise PkmcalError(f"HEXA targets must have shape (N, 6) (x, y, z, rx, ry, rz), got {xa.shape}")
        R = rotation_matrix(xa[:, 3:])
        p = xa[:, :3] - np.einsum("nij,j->ni", R, self.robot.tool_vector)
        return p, R

    def inverse_joints(
        self, x: ArrayLike, dk: ArrayLike | None = None, *, q_start: ArrayLike | None = None
    ) -> FloatArray:
        """Closed form per chain (the elbow out); ``(N, 6) -> (N, 6)``."""
        p, R = self._plate(x)
        return inverse(self._ch(dk), p, R)

    def rod_closure(self, q: ArrayLike, pose: Pose, dk: ArrayLike | None = None) -> FloatArray:
        """``|P_i - E_i| - l_i`` (N, 6) (mm)."""
        qa = self._q(q)
        ch = self._ch(dk)
        p = pose.tcp - np.einsum("nij,j->ni", pose.R, self.robot.tool_vector)
        P = p[:, None, :] + np.einsum("nij,kj->nki", pose.R, ch.c)
        out: FloatArray = np.linalg.norm(P - elbows(ch, qa), axis=-1) - ch.rod
        return out

    def inverse_nominal(self, x: ArrayLike) -> FloatArray:
        return self.inverse_joints(x)

    def inverse_jacobian_nominal(self, q: ArrayLike) -> FloatArray:
        """``dq/dx`` (N, 6, 6) at the nominal robot, ``x = [TCP, rotation vector]``."""
        ch, qa, sol = self._solve(q, None)
        _, d = sol.extra
        Rc = np.einsum("nij,kj->nki", sol.R, ch.c)
        JX = np.concatenate([d, np.cross(Rc, d)], axis=-1)
        Jl = left_jacobian(rotation_vector(sol.R))
        rt = np.einsum("nij,j->ni", sol.R, self.robot.tool_vector)
        M = np.zeros((qa.shape[0], 6, 6))
        M[:, :3, :3] = np.eye(3)
        M[:, :3, 3:] = skew(rt) @ Jl  # dp = dC + [R t]x dphi
        M[:, 3:, 3:] = Jl
        jq = joint_jacobian(ch, qa, d)
        out: FloatArray = -(JX @ M) / jq[..., None]
        return out

    def workspace_joints(
        self, n: int, rng: np.random.Generator, *, progress: Callable[[float], None] | None = None
    ) -> FloatArray:
        """``n`` joints of well-conditioned plate poses around home (:data:`WORKSPACE_MM`,
        :data:`WORKSPACE_DEG`, :data:`WORKSPACE_COND`), within the robot's limits, every plate point below
        its elbow; drawn as plate poses and inverted (batched), then solved forward from home as a check."""
        out: list[FloatArray] = []
        lim = None if self.robot.joint_limits is None else np.asarray(self.robot.joint_limits)
        ch = self._nominal
        for _ in range(200):
            if sum(len(b) for b in out) >= n:
                break
            m = max(2 * n, 64)
            dp = rng.uniform(-1.0, 1.0, (m, 3)) * np.array(WORKSPACE_MM)
            axis = rng.standard_normal((m, 3))
            axis /= np.linalg.norm(axis, axis=1)[:, None]
            ang = np.radians(WORKSPACE_DEG) * rng.uniform(0.0, 1.0, m)
            R = rotation_matrix(axis * ang[:, None]) @ self._home_R
            p = self._home_p + dp
            q, reach = inverse_reach(ch, p, R)
            keep = reach.all(axis=1)
            if lim is not None:
                keep &= np.all((q >= lim[:, 0]) & (q <= lim[:, 1]), axis=1)
            if not np.any(keep):
                continue
            q, p, R = q[keep], p[keep], R[keep]
            E = elbows(ch, q)
            d = p[:, None, :] + np.einsum("nij,kj->nki", R, ch.c) - E
            J = _closure_rows(ch, R, d, self._radius)
            J = J / np.linalg.norm(J, axis=-1, keepdims=True)
            good = (np.linalg.cond(J) <= WORKSPACE_COND) & np.all(d[..., 2] < 0.0, axis=1)
            q = q[good]
            if q.shape[0]:
                try:
                    self._solve(q, None)  # the forward model from home finds these poses
                except PkmcalError:
                    q = np.array([row for row in q if self._solves(row)]).reshape(-1, N_CHAINS)
            out.append(q)
        got = sum(len(b) for b in out)
        if got < n:
            raise PkmcalError(f"the HEXA's workspace gave {got} well-conditioned poses, fewer than {n}")
        result: FloatArray = np.concatenate(out)[:n]
        if progress is not None:
            progress(1.0)
        return result

    def _solves(self, q: FloatArray) -> bool:
        try:
            self._solve(q[None], None)
        except PkmcalError:
            return False
        return True


class HexaSimplified(HexaComplete):
    """The 3-2-1 platform's model: the complete model with each group's plate points one point
    (:data:`~pkmcal.robots.hexa.kinematics.SIMPLIFIED_LAYOUT`, 63 errors) and the forward model in closed
    form (:func:`~pkmcal.robots.hexa.kinematics.forward_321`, three trilaterations; the complete model's
    Newton gives the same poses to 1e-9 mm at the nominal robot, ``tests/test_hexa.py``). For a robot whose
    plate points are not 3-2-1, building it is an error."""

    model = "simplified"
    layout = SIMPLIFIED_LAYOUT

    def __init__(self, robot: Robot) -> None:
        super().__init__(robot)
        self._groups = groups_321(self.geometry.plate_points)
        self._to_complete = simplified_to_complete(self._groups)

    def _ch(self, dk: ArrayLike | None) -> Chains:
        if dk is None:
            return self._nominal
        return chains(self.geometry, self._to_complete @ self.layout.error_vector(dk, "dk"))

    def _assemble(self, ch: Chains, q: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        p, R, E, d, ok = forward_321(ch, q, self._groups, self._home_R)
        if not np.all(ok):
            k = int(np.argmin(ok))
            raise pose_error(
                "the 3-2-1 HEXA does not assemble at {pose} (the rods' spheres do not meet)", k, len(q)
            )
        return p, R, E, d

    def sensitivity(
        self, q: ArrayLike, dk: ArrayLike | None = None, *, pose: Pose | None = None
    ) -> FloatArray:
        """The complete model's sensitivity at this geometry, through the map of the 63 errors to the 72."""
        out: FloatArray = super().sensitivity(q, dk, pose=pose) @ self._to_complete
        return out


def read_geometry(table: Mapping[str, Any], source: str) -> HexaGeometry:
    """The ``[geometry]`` table (without ``tcp``); errors name ``source`` and the key."""
    unknown = sorted(set(table) - set(GEOMETRY_KEYS))
    if unknown:
        keys = ", ".join(GEOMETRY_KEYS)
        raise PkmcalError(f"{source}: unknown key(s) {', '.join(unknown)} in [geometry] (expected {keys})")
    missing = [k for k in GEOMETRY_KEYS if k not in table]
    if missing:
        raise PkmcalError(f"{source}: [geometry] needs {', '.join(missing)}")
    try:
        return HexaGeometry(**{k: table[k] for k in GEOMETRY_KEYS})
    except (TypeError, ValueError) as exc:
        raise PkmcalError(f"{source}: {exc}") from exc
    except PkmcalError as exc:
        raise PkmcalError(f"{source}: {exc}") from exc


def write_geometry(g: HexaGeometry) -> dict[str, Any]:
    """The ``[geometry]`` table of ``g`` (lists; one length when all six are equal)."""

    def length(v: tuple[float, ...]) -> float | list[float]:
        return v[0] if len(set(v)) == 1 else list(v)

    return {
        "base_points": [list(r) for r in g.base_points],
        "axes": [list(r) for r in g.axes],
        "arm_zero": [list(r) for r in g.arm_zero],
        "arm_length": length(g.arm_length),
        "rod_length": length(g.rod_length),
        "plate_points": [list(r) for r in g.plate_points],
    }


def check_robot(robot: Robot, source: str) -> None:
    """The HEXA reaches its home pose (the plate level, centred under the base), elbows out."""
    try:
        model = HexaComplete(robot)
        q = inverse(model._nominal, model._home_p[None], model._home_R[None])
        model.forward_pose(q)
    except PkmcalError as exc:
        raise PkmcalError(
            f"{source}: the HEXA does not reach its home pose (the plate level): {exc}"
        ) from exc


def demo_geometry() -> HexaGeometry:
    """A 321-HEXA: three pairs of actuators on a 200 mm circle (azimuths 90, 210, 330 deg, the pair's two
    at -+20 deg), axes along the pair's tangent, arms 250 mm outward at ``q = 0``, rods 650 mm; plate points
    on a 60 mm circle at 90, 210 and 330 deg: three rods meet at the third (chains 2, 3, 6), two at the first
    (1, 4), one at the second (5). Of the 60 ways to group the chains 3-2-1 on these points, this one has
    the best conditioned closures at home (condition number 3.5, the rotation columns over the plate
    radius)."""
    B, u, w = [], [], []
    for k in range(3):
        psi = np.radians(90.0 + 120.0 * k)
        t = (-np.sin(psi), np.cos(psi), 0.0)
        for s in (-1.0, 1.0):
            a = psi + s * np.radians(20.0)
            B.append((200.0 * np.cos(a), 200.0 * np.sin(a), 0.0))
            u.append(t)
            w.append((np.cos(a), np.sin(a), 0.0))
    r = 60.0
    A, Bp, C = ((r * np.cos(np.radians(t)), r * np.sin(np.radians(t)), 0.0) for t in (90.0, 210.0, 330.0))
    return HexaGeometry(
        base_points=tuple(B),
        axes=tuple(u),
        arm_zero=tuple(w),
        arm_length=(250.0,) * 6,
        rod_length=(650.0,) * 6,
        plate_points=(A, C, C, A, Bp, C),
    )


def default_robot() -> Robot:
    """:func:`demo_geometry` with a tool 100 mm below the plate, joints within -60 .. 90 deg."""
    lim = (float(np.radians(-60.0)), float(np.radians(90.0)))
    return Robot(kind=NAME, geometry=demo_geometry(), tool=(0.0, 0.0, -100.0), joint_limits=(lim,) * 6)


KIND = Kind(
    name=NAME,
    geometry_type=HexaGeometry,
    models={"complete": HexaComplete, "simplified": HexaSimplified},
    read_geometry=read_geometry,
    write_geometry=write_geometry,
    check_robot=check_robot,
    default_robot=default_robot,
    joint_display="deg",
    aliases={"321": "simplified"},
    classical_model="simplified",
    study=StudySpec(
        command="hexa",
        module="pkmcal.studies.hexa",
        help="The same comparison on the 321-HEXA: no calibration, the 321 model, the complete model at "
        "first order and nonlinear, at two tools.",
        title="the HEXA",
        options=(
            StudyOption("seed", 0, "Seed of errors, poses and noise."),
            StudyOption("poses", 60, "Identification poses."),
            StudyOption("noise_mm", 0.01, "Position noise, std per axis (mm)."),
            StudyOption("noise_deg", 0.002, "Orientation noise, std per axis (deg)."),
            StudyOption("errors_mm", 0.1, "Std of the length and position errors (mm)."),
            StudyOption("errors_deg", 0.01, "Std of the actuator axes' and joints' errors (deg)."),
        ),
    ),
)

__all__ = [
    "COMPLETE_LAYOUT",
    "KIND",
    "SIMPLIFIED_LAYOUT",
    "HexaComplete",
    "HexaGeometry",
    "HexaSimplified",
    "default_robot",
    "demo_geometry",
]
