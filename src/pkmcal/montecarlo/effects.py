"""Effects beyond the model: what a Monte-Carlo study adds to the modelled errors (docs/montecarlo-inputs.md).

Each is off by default and named in the results when on.

* **Ball-joint play** (``play``): at every pose, at calibration and at use, the plate is displaced by a
  random vector uniform in the ball of radius ``play_mm`` (independent per pose; a translation, so every
  point of the plate moves by it and the orientation does not change). It is the clearance of the rod
  ends taken up in a direction the previous motion left, which the controller does not know.
* **Temperature** (``temperature``): between calibration and use the structure warms by ``delta_t_k``
  and every length of the robot, nominal and error alike, scales by ``s = 1 + expansion_per_k *
  delta_t_k`` about the base frame's origin; angles do not change. For the rotary Delta (revolute joints
  read by encoders, lengths only in the structure) this is exactly ``x_use(q) = s x(q)``: the scaled robot
  at the same joint angles. For the linear Delta it is the same map if the carriage travel counted by the
  steps (belt or screw) expands with the frame; a drive that does not expand with its tower would instead
  move the carriage by ``q (1 - s)`` against the frame, which is not modelled. The targets (base frame, the
  workpiece) do not scale.
* **Payload sag** (``sag``): each rod lengthens by ``compliance_mm_per_n`` (mm per N of tension) times its
  axial force. The forces balance the payload's weight ``m g`` (``g`` = :data:`GRAVITY`, along the base
  frame's -z) at the TCP; by virtual work they are ``T = S_l^T W`` (:func:`rod_tensions`), with ``S_l`` the
  sensitivity of the pose to the rod lengths (the ``l{ij}`` errors of the complete model) and ``W`` the
  payload's wrench (force and moment about the robot's TCP). The pose then moves by ``S_l c T``: first order
  in the compliance, forces and sensitivities at the nominal robot (the neglected terms are the sag times
  the relative geometry error, nanometres). ``calibration_payload_kg`` is on the plate while it is measured
  (the reflector or 6-dof probe), ``payload_kg`` at use. Only for kinds whose complete model has rod lengths.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from pkmcal.errors import PkmcalError
from pkmcal.montecarlo.tomlinput import check_keys, number, read_toml, sub_table
from pkmcal.params import FloatArray
from pkmcal.robots.base import RobotModel
from pkmcal.rotations import skew

#: Standard gravity (m/s^2): a payload of ``m`` kg weighs ``m * GRAVITY`` N.
GRAVITY = 9.80665
#: Linear expansion coefficient (1/K) when a temperature change is given without one: steel.
DEFAULT_EXPANSION_PER_K = 11.5e-6
#: The effects' names, in the order of the results.
EFFECT_NAMES = ("play", "temperature", "sag")


@dataclass(frozen=True)
class Effects:
    """The effects beyond the model (see the module notes); all off by default.

    Attributes
    ----------
    play_mm : float
        Radius of the ball of the plate's random offset per pose (mm).
    delta_t_k : float
        Temperature change from calibration to use (K).
    expansion_per_k : float
        Linear expansion coefficient of the structure (1/K).
    compliance_mm_per_n : float
        Axial compliance of each rod (mm/N).
    payload_kg, calibration_payload_kg : float
        Payload at the TCP at use and while measuring (kg).
    source : str
    """

    play_mm: float = 0.0
    delta_t_k: float = 0.0
    expansion_per_k: float = DEFAULT_EXPANSION_PER_K
    compliance_mm_per_n: float = 0.0
    payload_kg: float = 0.0
    calibration_payload_kg: float = 0.0
    source: str = "options"

    def __post_init__(self) -> None:
        for name in ("play_mm", "compliance_mm_per_n", "payload_kg", "calibration_payload_kg"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise PkmcalError(f"{self.source}: the effect's {name} must be a number >= 0, got {v!r}")
        for name in ("delta_t_k", "expansion_per_k"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v)):
                raise PkmcalError(f"{self.source}: the effect's {name} must be a finite number, got {v!r}")

    @property
    def active(self) -> tuple[str, ...]:
        """The effects switched on, in :data:`EFFECT_NAMES` order."""
        on = {
            "play": self.play_mm > 0,
            "temperature": self.delta_t_k != 0 and self.expansion_per_k != 0,
            "sag": self.compliance_mm_per_n > 0 and (self.payload_kg > 0 or self.calibration_payload_kg > 0),
        }
        return tuple(n for n in EFFECT_NAMES if on[n])

    @property
    def scale(self) -> float:
        """``s = 1 + expansion_per_k * delta_t_k``: the structure's scale at use."""
        return 1.0 + self.expansion_per_k * self.delta_t_k

    def describe(self) -> dict[str, Any]:
        """JSON-able form (for ``summary.json``)."""
        return {
            "source": self.source,
            "active": list(self.active),
            "play_mm": self.play_mm,
            "delta_t_k": self.delta_t_k,
            "expansion_per_k": self.expansion_per_k,
            "compliance_mm_per_n": self.compliance_mm_per_n,
            "payload_kg": self.payload_kg,
            "calibration_payload_kg": self.calibration_payload_kg,
        }


def load_effects(path: str | Path | None) -> Effects:
    """Read an effects file (TOML: ``[play]``, ``[temperature]``, ``[sag]``); no effect for ``None``.

    Command-line options map one to one onto the fields of :class:`Effects`
    (``dataclasses.replace(load_effects(path), play_mm=...)``).

    Raises
    ------
    PkmcalError
        Naming the file, the key, the value and what was expected.
    """
    if path is None:
        return Effects(source="defaults")
    src = str(path)
    data = read_toml(path, "effects")
    check_keys(data, set(EFFECT_NAMES), src, "")
    play = sub_table(data, "play", src)
    check_keys(play, {"radius_mm"}, src, "play")
    temp = sub_table(data, "temperature", src)
    check_keys(temp, {"delta_k", "expansion_per_k"}, src, "temperature")
    sag = sub_table(data, "sag", src)
    check_keys(sag, {"compliance_mm_per_n", "payload_kg", "calibration_payload_kg"}, src, "sag")
    return Effects(
        play_mm=number(play, "radius_mm", src, "play", default=0.0, minimum=0.0, unit="mm"),
        delta_t_k=number(temp, "delta_k", src, "temperature", default=0.0, unit="K"),
        expansion_per_k=number(
            temp, "expansion_per_k", src, "temperature", default=DEFAULT_EXPANSION_PER_K, unit="1/K"
        ),
        compliance_mm_per_n=number(
            sag, "compliance_mm_per_n", src, "sag", default=0.0, minimum=0.0, unit="mm/N"
        ),
        payload_kg=number(sag, "payload_kg", src, "sag", default=0.0, minimum=0.0, unit="kg"),
        calibration_payload_kg=number(
            sag, "calibration_payload_kg", src, "sag", default=0.0, minimum=0.0, unit="kg"
        ),
        source=src,
    )


def rod_length_indices(model: RobotModel) -> tuple[int, ...]:
    """Indices in ``model``'s layout of its rod length errors
    (:attr:`~pkmcal.robots.base.RobotModel.rod_length_errors`, the kind's); empty for a model without."""
    return tuple(model.layout.index(n) for n in model.rod_length_errors)


def payload_wrench(model: RobotModel, q: ArrayLike, tool: ArrayLike, mass_kg: float) -> FloatArray:
    """The wrench (N, N mm) of a payload ``mass_kg`` hanging at the plate point ``tool`` (plate frame, mm),
    expressed at the TCP of ``model``'s robot: ``[F, (R (tool - t0)) x F]`` with ``F = (0, 0, -m g)``,
    at the nominal poses of ``q`` (N, n_q); shape (N, 6)."""
    sol = model.forward_pose(np.asarray(q, dtype=float))
    F = np.array([0.0, 0.0, -mass_kg * GRAVITY])
    lever = np.einsum("nij,j->ni", sol.R, np.asarray(tool, dtype=float) - model.robot.tool_vector)
    return np.concatenate([np.broadcast_to(F, lever.shape), np.cross(lever, F)], axis=1)


def rod_tensions(
    model: RobotModel, q: ArrayLike, wrench: ArrayLike, dk: ArrayLike | None = None
) -> FloatArray:
    """Axial force of each rod (N, tension > 0) holding the plate against ``wrench`` (N, 6) at joints ``q``.

    Virtual work: lengthening rod ``r`` by ``dl`` at fixed joints moves the pose by ``dX = S_r dl`` (the
    sensitivity's column of the rod length error), so the work of the external wrench is ``W . S_r dl`` and
    the rod's tension is ``T_r = S_r^T W``. ``W`` is ``[F; M]`` with the moment about the model's TCP, the
    point whose motion the rows 0-2 of the sensitivity are.

    Returns
    -------
    ndarray, shape (N, n_rods)
        In the order of :func:`rod_length_indices`.

    Raises
    ------
    PkmcalError
        For a model without rod length errors.
    """
    rods = _rods(model)
    qa = np.asarray(q, dtype=float)
    S = model.sensitivity(qa, dk)[:, :, list(rods)]  # (N, 6, n_rods)
    out: FloatArray = np.einsum("nir,ni->nr", S, np.asarray(wrench, dtype=float))
    return out


def sag_displacement(
    model: RobotModel, q: ArrayLike, mass_kg: float, compliance_mm_per_n: float, tools: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """The payload sag at joints ``q`` (N, n_q) of the nominal robot, for each tool that carries it.

    The payload hangs at the tool point; the pose moves by ``S_l c T`` (module notes).

    Returns
    -------
    dC : ndarray, shape (N, T, 3)
        The displacement (mm) of each tool's TCP (with that tool's payload).
    dtheta : ndarray, shape (N, T, 3)
        The plate's small rotation (rad, left, base frame).
    """
    rods = _rods(model)
    qa = np.asarray(q, dtype=float)
    T_ = np.asarray(tools, dtype=float).reshape(-1, 3)
    sol = model.forward_pose(qa)
    S = model.sensitivity(qa, pose=sol)[:, :, list(rods)]  # (N, 6, r)
    dC = np.zeros((qa.shape[0], T_.shape[0], 3))
    dth = np.zeros_like(dC)
    for k, tool in enumerate(T_):
        W = payload_wrench(model, qa, tool, mass_kg)
        tension = np.einsum("nir,ni->nr", S, W)
        dX = np.einsum("nir,nr->ni", S, compliance_mm_per_n * tension)
        lever = np.einsum("nij,j->ni", sol.R, tool - model.robot.tool_vector)
        dC[:, k] = dX[:, :3] - np.einsum("nij,nj->ni", skew(lever), dX[:, 3:])
        dth[:, k] = dX[:, 3:]
    return dC, dth


def ball_offsets(rng: np.random.Generator, n: int, radius_mm: float) -> FloatArray:
    """``n`` random vectors uniform in the ball of radius ``radius_mm``, shape (n, 3).

    The random numbers, in order: ``rng.standard_normal((n, 3))`` (the directions) then
    ``rng.uniform(0, 1, n)`` (the radii, ``radius * u^(1/3)``).
    """
    z = rng.standard_normal((n, 3))
    u = rng.uniform(0.0, 1.0, n)
    norm = np.linalg.norm(z, axis=1)
    norm[norm == 0.0] = 1.0
    out: FloatArray = z / norm[:, None] * (radius_mm * np.cbrt(u))[:, None]
    return out


def _rods(model: RobotModel) -> tuple[int, ...]:
    rods = rod_length_indices(model)
    if not rods:
        raise PkmcalError(
            f"the payload sag needs rod length errors (rod_length_errors) in the {model.model} model of the "
            f"{model.kind} kind: it has none"
        )
    return rods


__all__ = [
    "DEFAULT_EXPANSION_PER_K",
    "EFFECT_NAMES",
    "GRAVITY",
    "Effects",
    "ball_offsets",
    "load_effects",
    "payload_wrench",
    "rod_length_indices",
    "rod_tensions",
    "sag_displacement",
]
