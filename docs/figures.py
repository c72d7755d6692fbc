"""Draw the convention figures of docs/conventions.md: `python docs/figures.py` (writes docs/img/)."""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from pkmcal.robots import h4, hexa
from pkmcal.robots.h4 import kinematics as h4kin
from pkmcal.robots.hexa import kinematics as kin
from pkmcal.robots.linear_delta import complete as linear
from pkmcal.robots.rodplate import plate_points
from pkmcal.robots.rotary_delta import complete as delta
from pkmcal.robots.rotary_delta.classical import CHAIN_ANGLES, DeltaGeometry


def delta_figure() -> None:
    """The rotary Delta: docs/img/delta_conventions.png."""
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


LINEAR_TARGET = (50.0, -30.0, 60.0)  # nozzle target of the linear-Delta figure (mm)


def linear_delta_figure() -> None:
    """The linear Delta: docs/img/linear_delta_conventions.png (nominal printer, nozzle at LINEAR_TARGET)."""
    g = linear.LinearDeltaGeometry()
    q = linear.inverse_nominal(np.array([LINEAR_TARGET]), g)
    p = linear.parts(g)
    pose = linear.forward_pose(q, g)
    A, _ = linear.rod_ends(q, p)
    B = plate_points(pose.tcp, pose.R, p.b, p.tool)
    A, B, C, qv = A[0], B[0], pose.tcp[0], q[0]
    Op = C - p.tool
    u, t = linear.tower_frames()
    rail_top = 1.2 * float(np.max(qv))
    fig, (top, side) = plt.subplots(1, 2, figsize=(13, 6.5), constrained_layout=True)
    ring = np.linspace(0.0, 2.0 * np.pi, 200)
    top.fill(g.print_radius * np.cos(ring), g.print_radius * np.sin(ring), color="0.93", zorder=0)
    top.text(
        0, -g.print_radius + 8, f"print disc, radius {g.print_radius:g}", fontsize=8, color="0.4", ha="center"
    )
    for k, (i, _) in enumerate(linear.RODS):
        for ax, (a, b) in ((top, (0, 1)), (side, (0, 2))):
            ax.plot([A[k, a], B[k, a]], [A[k, b], B[k, b]], color=f"C{i - 1}", lw=1.5)
    for i in range(3):
        P, name = p.P[i], "ABC"[i]
        top.plot(*P[:2], "ks", ms=6)
        top.plot(*A[[2 * i, 2 * i + 1]][:, :2].T, color=f"C{i}", lw=4, alpha=0.6)
        top.annotate("", P[:2] + 60 * u[i, :2], P[:2], arrowprops={"arrowstyle": "->", "color": "k"})
        top.annotate("", P[:2] + 60 * t[i, :2], P[:2], arrowprops={"arrowstyle": "->", "color": "0.5"})
        top.text(*(P[:2] + 68 * u[i, :2]), f"$u_{i + 1}$", fontsize=11, ha="center", va="center")
        top.text(*(P[:2] + 70 * t[i, :2]), f"$t_{i + 1}$", fontsize=11, color="0.4", ha="center", va="center")
        top.text(
            *(P[:2] + 122 * u[i, :2]),
            f"tower {name}: $P_{i + 1}$\n$\\theta_{i + 1}$ = {np.degrees(linear.TOWER_ANGLES[i]):.0f}°",
            fontsize=9,
            ha="center",
            va="center",
        )
        for j in (0, 1):
            k = 2 * i + j
            top.text(*A[k, :2], f" $A_{{{i + 1}{j + 1}}}$", fontsize=8)
            top.text(*B[k, :2], f" $B_{{{i + 1}{j + 1}}}$", fontsize=8)
        # Side view: the rail from the bed up, the carriage's joint midpoint at height q_i.
        mid = 0.5 * (A[2 * i] + A[2 * i + 1])
        side.plot([P[0], P[0]], [0.0, rail_top], color="0.3", lw=3, alpha=0.4)
        side.plot(*mid[[0, 2]], "ks", ms=6)
        side.text(P[0] + 6, mid[2] + 10, f"tower {name}: $q_{i + 1}$ = {qv[i]:.1f}", fontsize=8)
    # The firmware's delta radius R - r: from the centre to a virtual column (tower B's).
    V = g.delta_radius * u[1]
    top.plot([0, V[0]], [0, V[1]], color="0.45", lw=1, ls=":")
    top.plot(*V[:2], "o", mfc="white", mec="0.45", ms=5)
    top.text(*(0.62 * V[:2] + [6, -16]), f"R - r = {g.delta_radius:g}", fontsize=8, color="0.3")
    top.plot(*B[[0, 1, 2, 3, 4, 5, 0]][:, :2].T, color="0.3", lw=0.8)
    top.plot(*C[:2], "r*", ms=10)
    top.annotate("", (90, 0), (0, 0), arrowprops={"arrowstyle": "->", "lw": 2})
    top.annotate("", (0, 90), (0, 0), arrowprops={"arrowstyle": "->", "lw": 2})
    top.text(95, -12, "x")
    top.text(-14, 95, "y")
    top.set_xlim(-300, 300)
    top.set_ylim(-210, 320)
    top.set_title(
        "top view, z towards the reader: tower i at theta_i, radial u_i,\n"
        f"tangential t_i; rail through P_i = R u_i (R = {g.tower_radius:g}, r = {g.effector_radius:g})",
        fontsize=10,
    )
    k = 3  # label one rod with its length
    m = 0.5 * (A[k] + B[k])
    side.text(m[0] + 8, m[2], f"L = {g.rod_length:g}", fontsize=8, color="C1")
    side.plot(*C[[0, 2]], "r*", ms=12, label="nozzle C = O_p + Rot(alpha) t, t = (0, 0, -h)")
    side.plot(*Op[[0, 2]], "ko", ms=5, label="effector centre O_p")
    side.plot([Op[0], C[0]], [Op[2], C[2]], "r--", lw=1)
    side.axhline(0, color="0.3", lw=1.2)
    side.text(-150, 8, "bed z = 0", fontsize=8)
    side.set_title(
        f"side view (x-z), nozzle at {LINEAR_TARGET} mm, h = {-g.tcp[2]:g}:\n"
        "q_i = height above the bed of carriage i's joint midpoint",
        fontsize=10,
    )
    side.legend(loc="upper center", bbox_to_anchor=(0.5, -0.09), fontsize=8, ncol=2)
    for ax, lab in ((top, ("x (mm)", "y (mm)")), (side, ("x (mm)", "z (mm)"))):
        ax.set_aspect("equal")
        ax.set_xlabel(lab[0])
        ax.set_ylabel(lab[1])
        ax.grid(True, alpha=0.3)
    out = Path(__file__).parent / "img" / "linear_delta_conventions.png"
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")


def hexa_figure() -> None:
    """The 321-HEXA: docs/img/hexa_conventions.png, drawn from the model at its home pose."""
    robot = hexa.default_robot()
    model = hexa.HexaComplete(robot)
    ch = model._nominal
    q = kin.inverse(ch, model._home_p[None], model._home_R[None])
    pose = model.forward_pose(q)
    E = kin.elbows(ch, q)[0]
    p = pose.tcp[0] - robot.tool_vector
    P = p + ch.c
    C = pose.tcp[0]
    fig, (top, side) = plt.subplots(1, 2, figsize=(12, 6), constrained_layout=True)
    for i in range(kin.N_CHAINS):
        for ax, (a, b) in ((top, (0, 1)), (side, (0, 2))):
            ax.plot([ch.B[i, a], E[i, a]], [ch.B[i, b], E[i, b]], color=f"C{i}", lw=4, alpha=0.6)
            ax.plot([E[i, a], P[i, a]], [E[i, b], P[i, b]], color=f"C{i}", lw=1.5)
            ax.plot(*ch.B[i, [a, b]], "ko", ms=4)
        top.annotate("", ch.B[i, :2] + 80 * ch.u[i, :2], ch.B[i, :2], arrowprops={"arrowstyle": "->"})
        top.text(*(ch.B[i, :2] + 90 * ch.u[i, :2]), f"$u_{i + 1}$", fontsize=10)
        top.text(*(ch.B[i, :2] - 40 * ch.w[i, :2]), f"$B_{i + 1}$", fontsize=9)
        top.text(*E[i, :2], f"  $E_{i + 1}$", fontsize=8)
    groups = kin.groups_321(robot.geometry.plate_points)
    offsets = ((10, -14), (10, 6), (-150, -14))  # points: keep the three labels apart
    for g, chains_of, off in zip(("three rods", "two rods", "one rod"), groups, offsets, strict=True):
        label = f"{g}: chain{'s' if len(chains_of) > 1 else ''} {', '.join(str(i + 1) for i in chains_of)}"
        top.annotate(label, P[chains_of[0], :2], xytext=off, textcoords="offset points", fontsize=8)
    top.plot(*P[[groups[0][0], groups[1][0], groups[2][0], groups[0][0]]].T[:2], color="0.3", lw=1.0)
    top.set_title(
        "top view, z towards the reader: axes u_i through B_i,\n"
        "arms (thick) to the elbows E_i, rods to the plate",
        fontsize=10,
    )
    side.plot(*C[[0, 2]], "r*", ms=12, label="TCP = p + R tcp")
    side.plot(*p[[0, 2]], "ks", ms=6, label="plate origin p (home: level, centred)")
    side.plot([p[0], C[0]], [p[2], C[2]], "r--", lw=1)
    side.axhline(0, color="0.6", lw=0.8)
    q_deg = ", ".join(f"{v:.1f}" for v in np.degrees(q[0]))
    side.set_title(f"side view (x-z), home: q = ({q_deg}) deg", fontsize=10)
    side.legend(loc="lower left", fontsize=8)
    for ax, lab in ((top, ("x (mm)", "y (mm)")), (side, ("x (mm)", "z (mm)"))):
        ax.set_aspect("equal")
        ax.set_xlabel(lab[0])
        ax.set_ylabel(lab[1])
        ax.grid(True, alpha=0.3)
    out = Path(__file__).parent / "img" / "hexa_conventions.png"
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")


def h4_figure() -> None:
    """The H4: docs/img/h4_conventions.png, drawn from the model: a workspace pose from above, and the
    singularity measure of the plate's closures across the mirror plane x = 0."""
    robot = h4.default_robot()
    model = h4.H4Complete(robot)
    ch = model._nominal
    x = np.array([[300.0, 40.0, -820.0, np.radians(20.0)]])
    q = model.inverse_nominal(x)
    s = model.forward_pose(q).extra
    A, _, _ = h4kin.arm_ends(ch, q)
    u, t = h4kin.chain_frames()
    E = ch.P + robot.geometry.arm_length * (
        np.cos(q[0])[:, None] * u + np.sin(q[0])[:, None] * [0.0, 0.0, 1.0]
    )
    fig, (top, curve) = plt.subplots(1, 2, figsize=(13, 6), constrained_layout=True)
    for i in range(h4kin.N_CHAINS):
        k = h4kin.BODY_OF_CHAIN[i]
        top.plot([ch.P[i, 0], E[i, 0]], [ch.P[i, 1], E[i, 1]], color=f"C{i}", lw=4, alpha=0.6)
        for j in range(2):
            B = s.p[0, k] + s.R[0, k] @ ch.b[i, j]
            top.plot([A[0, i, j, 0], B[0]], [A[0, i, j, 1], B[1]], color=f"C{i}", lw=1.0)
        top.annotate("", ch.P[i, :2] + 70 * t[i, :2], ch.P[i, :2], arrowprops={"arrowstyle": "->"})
        top.text(*(ch.P[i, :2] + 78 * t[i, :2]), f"$t_{i + 1}$", fontsize=10)
        top.text(*(ch.P[i, :2] - 60 * u[i, :2]), f"$P_{i + 1}$ ({h4kin.AZIMUTHS_DEG[i]:.0f} deg)", fontsize=9)
    for k, name in enumerate("AB"):
        pts = np.array([s.p[0, k] + s.R[0, k] @ ch.b[i, j] for i in range(4) if h4kin.BODY_OF_CHAIN[i] == k
                        for j in range(2)])  # fmt: skip
        mid = pts.mean(axis=0)
        order = np.argsort(np.arctan2(pts[:, 1] - mid[1], pts[:, 0] - mid[0]))
        top.fill(*pts[order].T[:2], color="0.8", alpha=0.8)
        top.text(*s.p[0, k, :2], f"  body {name}", fontsize=9)
    ja, jb = s.p[0, 0], s.p[0, 1]
    top.plot([ja[0], jb[0]], [ja[1], jb[1]], "k-", lw=3, label="central bar (revolutes at both ends)")
    tcp = s.tcp(ch)[0]
    top.plot(*tcp[:2], "r*", ms=12, label="TCP (below the bar's centre)")
    top.axvline(0.0, color="r", lw=0.8, ls=":", label="singular plane x = 0")
    top.set_title(
        "top view, z towards the reader: x = (300, 40, -820) mm, theta = 20 deg\n"
        "arms (thick) from P_i to the elbows, rod pairs to bodies A (chains 1, 2) and B (3, 4)",
        fontsize=10,
    )
    top.legend(loc="lower left", fontsize=8)
    top.set_aspect("equal")
    top.set_xlabel("x (mm)")
    top.set_ylabel("y (mm)")
    top.grid(True, alpha=0.3)
    xs = np.linspace(-400.0, 400.0, 161)
    for theta in (0.0, 15.0, 30.0):
        xx = np.stack(
            [xs, np.full_like(xs, 40.0), np.full_like(xs, -820.0), np.full_like(xs, np.radians(theta))], 1
        )
        qq = model.inverse_nominal(xx)
        centre, th, _ = h4kin.forward_simplified(model._simple, qq)
        st = h4kin.home_state(len(qq), centre, th, ch)
        sig = h4kin.scaled_sigma_min(h4kin.jacobians(ch, qq, st)[0], model._plate)
        curve.semilogy(xs, np.maximum(sig, 1e-17), label=f"theta = {theta:.0f} deg")
    curve.axhline(h4.NEAR_SINGULAR_SIGMA, color="k", ls="--", lw=0.8, label="compensation refuses below")
    curve.axvspan(
        h4.WORKSPACE_X[0] * 250.0, h4.WORKSPACE_X[1] * 250.0, color="g", alpha=0.1, label="sampled workspace"
    )
    curve.set_xlabel("TCP x (mm), y = 40, z = -820 mm")
    curve.set_ylabel("smallest singular value of the scaled closure Jacobian")
    curve.set_title("the plate's internal singularity: the mirror plane x = 0", fontsize=10)
    curve.legend(fontsize=8)
    curve.grid(True, which="both", alpha=0.3)
    out = Path(__file__).parent / "img" / "h4_conventions.png"
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")


def main() -> None:
    delta_figure()
    linear_delta_figure()
    hexa_figure()
    h4_figure()


if __name__ == "__main__":
    main()
