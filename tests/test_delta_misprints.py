"""Where the Delta equations of the paper (eqs. 12-16) are printed with a sign we do not use, and why."""

import numpy as np

from pkmcal.robots.rotary_delta import complete as delta
from pkmcal.robots.rotary_delta.classical import DeltaGeometry
from pkmcal.rotations import rotation_vector

G = DeltaGeometry()
Q = np.radians([[-20.0, -5.0, 10.0], [5.0, -30.0, -15.0], [-40.0, 10.0, -10.0]])


def fd_column(j: int, eps: float = 1e-4) -> np.ndarray:
    e = np.zeros(delta.COMPLETE_LAYOUT.size)
    e[j] = eps
    plus, minus = delta.forward_complete(Q, G, e), delta.forward_complete(Q, G, -e)
    rot = rotation_vector(plus.R @ np.swapaxes(minus.R, 1, 2))
    return np.concatenate([plus.tcp - minus.tcp, rot], axis=-1) / (2 * eps)


def test_dbp_block_sign_of_eq_12() -> None:
    JX, Jk, pose = delta.constraint_jacobians(Q, G)
    p = delta.parts(G)
    A, _ = delta.rod_ends(Q, p)
    e = pose.tcp[:, None, :] + np.einsum("nij,mj->nmi", pose.R, p.b - p.tool) - A
    j = delta.COMPLETE_LAYOUT.index("bp11_x")
    # Ours: -A11B11^T (first component); the paper prints +A11B11^T.
    np.testing.assert_allclose(Jk[:, 0, j], -e[:, 0, 0], rtol=1e-12)
    printed = Jk.copy()
    printed[:, :, j] *= -1.0
    S_ours = np.linalg.solve(JX, Jk)[:, :, j]
    S_printed = np.linalg.solve(JX, printed)[:, :, j]
    fd = fd_column(j)
    np.testing.assert_allclose(S_ours, fd, atol=1e-7)
    assert np.max(np.abs(S_printed - fd)) > 0.1


def test_other_blocks_match_eq_12_at_nominal() -> None:
    """da: A B^T R_i, dl: l, dbeta: A B^T hat(A P) (our rows are not divided by anything)."""
    JX, Jk, pose = delta.constraint_jacobians(Q, G)
    p = delta.parts(G)
    A, _ = delta.rod_ends(Q, p)
    B = pose.tcp[:, None, :] + np.einsum("nij,mj->nmi", pose.R, p.b - p.tool)
    e = B - A
    lay = delta.COMPLETE_LAYOUT
    np.testing.assert_allclose(Jk[:, 0, lay.index("l11")], G.rod_length)
    # dbeta: e^T hat(A P) dbeta = e^T ((P - A) x dbeta) = ((A - P) x e)^T dbeta ... sign as printed.
    P1 = p.P[0]
    expected = np.cross(A[:, 0] - P1, e[:, 0])
    cols = [lay.index(f"beta1_{c}") for c in "xyz"]
    np.testing.assert_allclose(Jk[:, 0, cols], expected, rtol=1e-10, atol=1e-9)
    for c in cols:
        np.testing.assert_allclose(np.linalg.solve(JX, Jk)[:, :, c], fd_column(c, 1e-6), atol=1e-6)
