"""Draw the convention figure of docs/conventions.md: `python docs/figures.py` (writes docs/img/)."""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from pkmcal.robots.rodplate import plate_points
from pkmcal.robots.rotary_delta import complete as delta
from pkmcal.robots.rotary_delta.classical import CHAIN_ANGLES, DeltaGeometry


def main() -> None:
    g = DeltaGeometry()
    q = np.radians([[-25.0, -10.0, 5.0]])
    p = delta.parts(g)
    pose = delta.forward_complete(q, g)
    A, _ = delta.rod_ends(q, p)
    B = plate_points(pose.tcp, pose.R, p.b, p.tool)
    A, B, C = A[0], B[0], pose.tcp[0]
    Op = C - p.tool
    fig, (top, side) = plt.subplots(1, 2, figsize=(12, 6), constrained_layout=True)
    for k, (i, _) in enumerate(delta.RODS):
        for ax, (a, b) in ((top, (0, 1)), (side, (0, 2))):
            ax.plot([A[k, a], B[k, a]], [A[k, b], B[k, b]], color=f"C{i - 1}", lw=1.5)
    for i in range(3):
        th = CHAIN_ANGLES[i]
        u = np.array([np.cos(th), np.sin(th), 0.0])
        v = np.array([-np.sin(th), np.cos(th), 0.0])
        P = g.base_radius * v
        mid = 0.5 * (A[2 * i] + A[2 * i + 1])
        for ax, (a, b) in ((top, (0, 1)), (side, (0, 2))):
            ax.plot([P[a], mid[a]], [P[b], mid[b]], color=f"C{i}", lw=4, alpha=0.6)
            ax.plot(*P[[a, b]], "ko", ms=4)
        top.annotate("", P[:2] + 150 * u[:2], P[:2], arrowprops={"arrowstyle": "->", "color": "k"})
        top.annotate("", P[:2] + 150 * v[:2], P[:2], arrowprops={"arrowstyle": "->", "color": "0.5"})
        top.text(*(P[:2] + 165 * u[:2]), f"$u_{i + 1}$", fontsize=11)
        top.text(*(P[:2] + 165 * v[:2]), f"$v_{i + 1}$", fontsize=11, color="0.4")
        top.text(*(P[:2] - 60 * v[:2]), f"$P_{i + 1}$\n$\\theta_{i + 1}$={np.degrees(th):.0f}°", fontsize=9)
        for j in (0, 1):
            k = 2 * i + j
            top.text(*A[k, :2], f"  $A_{{{i + 1}{j + 1}}}$", fontsize=8)
            top.text(*B[k, :2], f" $B_{{{i + 1}{j + 1}}}$", fontsize=8)
    top.plot(*np.vstack([B[[0, 1, 2, 3, 4, 5, 0]]]).T[:2], color="0.3", lw=0.8)
    top.annotate("", (120, 0), (0, 0), arrowprops={"arrowstyle": "->", "lw": 2})
    top.annotate("", (0, 120), (0, 0), arrowprops={"arrowstyle": "->", "lw": 2})
    top.text(125, -20, "x")
    top.text(-20, 125, "y")
    top.set_title("top view, z towards the reader:\nchain i at theta_i, axis u_i, outward v_i", fontsize=10)
    side.plot(*C[[0, 2]], "r*", ms=12, label="TCP C = O_p + Rot(alpha) t")
    side.plot(*Op[[0, 2]], "ks", ms=6, label="plate centre O_p")
    side.plot([Op[0], C[0]], [Op[2], C[2]], "r--", lw=1)
    side.axhline(0, color="0.6", lw=0.8)
    side.text(-700, 15, "base plane z = 0 (actuator axes)", fontsize=8)
    side.set_title("side view (x-z), q = (-25, -10, 5) deg:\nq = 0 arm horizontal, q < 0 below", fontsize=10)
    side.legend(loc="lower left", fontsize=8)
    for ax, lab in ((top, ("x (mm)", "y (mm)")), (side, ("x (mm)", "z (mm)"))):
        ax.set_aspect("equal")
        ax.set_xlabel(lab[0])
        ax.set_ylabel(lab[1])
        ax.grid(True, alpha=0.3)
    out = Path(__file__).parent / "img" / "delta_conventions.png"
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
