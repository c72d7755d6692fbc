"""The 9 null directions of the complete Delta model with full-pose measurements, in closed form.

With the TCP position and the plate orientation measured, 51 - 42 = 9 combinations of errors leave every pose
unchanged (``S_C n = 0`` at every configuration). They follow from the geometry (docs/conventions.md, the
layout of :mod:`pkmcal.robots.rotary_delta.complete`):

* per rod (6): shifting both of its ends by the same amount along the actuator axis ``u_i``. The base-side
  end ``A_ij = P_i + R_i(q_i) (a_ij + da_ij)`` moves by ``R_i e_x = u_i`` for ``da_ij = (eps, 0, 0)`` (the arm
  rotates about its own x axis, ``u_i``) at every joint value; the plate-side end moves by ``u_i`` for
  ``dbp_ij = eps u_i`` (plate frame = base frame at the nominal, untilted plate). The rod keeps its direction
  and its length, so nothing moves;
* per chain (3): a rotation ``delta`` of actuator ``i`` about its own axis (``dbeta_i = delta u_i``, base
  frame) is a joint offset: it moves each arm end by ``delta u_i x (R_i a_ij) = R_i (delta e_x x a_ij) =
  delta L_A R_i e_z``, which the arm-frame offsets ``da_i1_z = da_i2_z = -delta L_A`` undo.
"""

from __future__ import annotations

import numpy as np
import pytest

from pkmcal.identification.calibration import workspace_joints
from pkmcal.identification.linear import analyse_identifiability, global_sensitivity
from pkmcal.robots.rotary_delta.classical import DeltaGeometry, chain_frames
from pkmcal.robots.rotary_delta.complete import COMPLETE_LAYOUT, RODS, sensitivity_complete

GEOM = DeltaGeometry()
LAYOUT = COMPLETE_LAYOUT


def rod_shift(i: int, j: int) -> np.ndarray:
    """Both ends of rod (i, j) shifted by 1 mm along ``u_i``."""
    u, _ = chain_frames()
    n = np.zeros(LAYOUT.size)
    n[LAYOUT.index(f"a{i}{j}_x")] = 1.0
    for c, name in enumerate("xyz"):
        n[LAYOUT.index(f"bp{i}{j}_{name}")] = u[i - 1, c]
    return n


def joint_offset(i: int) -> np.ndarray:
    """Actuator i turned by 1 mrad about its axis, undone by the arm-frame z offsets of its two rods."""
    u, _ = chain_frames()
    n = np.zeros(LAYOUT.size)
    delta = 1e-3
    for c, name in enumerate("xyz"):
        n[LAYOUT.index(f"beta{i}_{name}")] = delta * u[i - 1, c]
    for j in (1, 2):
        n[LAYOUT.index(f"a{i}{j}_z")] = -delta * GEOM.arm_length
    return n


NULL = {f"rod {i}{j} along u_{i}": rod_shift(i, j) for i, j in RODS} | {
    f"joint offset {i} with a{i}1_z, a{i}2_z": joint_offset(i) for i in (1, 2, 3)
}


@pytest.fixture(scope="module")
def S() -> np.ndarray:
    q = workspace_joints(GEOM, 40, np.random.default_rng(90))
    return sensitivity_complete(q, GEOM)


@pytest.mark.parametrize("name", list(NULL))
def test_each_closed_form_direction_moves_no_pose(S: np.ndarray, name: str) -> None:
    n = NULL[name]
    moved = np.einsum("kij,j->ki", S, n)
    # A single non-zero term of n moves the pose by about |S| |n|; the combination must cancel to round-off.
    single = np.max(np.abs(S * n), axis=(0, 1))
    assert single.max() > 1e-2, "the direction must involve parameters the pose does see"
    assert np.max(np.abs(moved)) < 1e-9 * single.max(), name


def test_the_nine_directions_span_the_whole_null_space(S: np.ndarray) -> None:
    N = np.stack(list(NULL.values()), axis=1)  # (51, 9)
    # Independent ...
    assert np.linalg.matrix_rank(N / np.linalg.norm(N, axis=0)) == 9
    # ... and the data identify exactly the other 42, so nothing else is invisible.
    sigma = np.tile([0.01] * 3 + [np.radians(0.002)] * 3, S.shape[0])
    assert analyse_identifiability(global_sensitivity(S), LAYOUT, sigma).rank == LAYOUT.size - 9


def test_a_wrong_direction_is_not_null(S: np.ndarray) -> None:
    """The check discriminates: base end shifted along the arm, plate end along v_i: the plate moves."""
    _, v = chain_frames()
    n = np.zeros(LAYOUT.size)
    n[LAYOUT.index("a11_y")] = 1.0
    for c, name in enumerate("xyz"):
        n[LAYOUT.index(f"bp11_{name}")] = v[0, c]
    assert np.max(np.abs(np.einsum("kij,j->ki", S, n))) > 1e-3
