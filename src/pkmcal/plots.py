"""Figures (Matplotlib, Agg backend). Plotting only: no computation, no file naming policy."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from pkmcal.io.files import write_with
from pkmcal.params import FloatArray

#: Colours of the strategies, as in the paper's figures (red: none, blue: classical, green: improved);
#: ``ls``: line style in the cumulative curves (dashed: positions only).
STRATEGY_STYLE: dict[str, dict[str, str]] = {
    "none": {"color": "tab:red", "label": "no calibration"},
    "classical": {"color": "tab:blue", "label": "classical calibration (virtual rods)"},
    "classical_tilt": {"color": "tab:cyan", "label": "classical + tower tilt (virtual rods)", "ls": "-."},
    "improved": {"color": "tab:green", "label": "improved calibration (paper, first order)"},
    "improved_position_only": {"color": "tab:olive", "label": "improved, positions only", "ls": "--"},
    "nonlinear": {"color": "tab:purple", "label": "nonlinear identification + exact compensation"},
    "nonlinear_position_only": {
        "color": "tab:brown",
        "label": "nonlinear + exact, positions only",
        "ls": "--",
    },
}


def strategy_error_figure(
    q_deg: FloatArray,
    errors: Mapping[str, FloatArray],
    title: str,
    xlabel: str = "joint value q (deg)",
    zoom_on: tuple[str, ...] = ("improved", "nonlinear"),
    floor: FloatArray | None = None,
) -> Figure:
    """TCP error against joint value, one curve per strategy, and a zoomed panel of the best strategies.

    Parameters
    ----------
    q_deg : ndarray, shape (K,)
        Joint values (deg).
    errors : mapping of str to ndarray, shape (K,)
        TCP error (mm) per strategy name (keys of :data:`STRATEGY_STYLE`).
    title : str
    xlabel : str
    zoom_on : tuple of str
        Strategies drawn again in the lower panel, on their own scale.
    floor : ndarray, shape (K,), optional
        Predicted 1-sigma TCP error (mm): drawn in the lower panel as bands of +-1 and +-3 sigma.
    """
    fig, (ax, zoom) = plt.subplots(2, 1, figsize=(7.5, 7.0), sharex=True, constrained_layout=True)
    for name, err in errors.items():
        style = STRATEGY_STYLE.get(name, {"color": "black", "label": name})
        ax.plot(q_deg, err, color=style["color"], label=style["label"], lw=1.8)
        if name in zoom_on:
            zoom.plot(q_deg, err, color=style["color"], label=style["label"], lw=1.8)
    if floor is not None and np.any(floor > 0):
        zoom.fill_between(q_deg, -3 * floor, 3 * floor, color="0.85", label="noise floor, +-3 sigma")
        zoom.fill_between(q_deg, -floor, floor, color="0.65", label="noise floor, +-1 sigma")
    for a in (ax, zoom):
        a.axhline(0.0, color="0.5", lw=0.8)
        a.grid(True, alpha=0.3)
        a.set_ylabel("TCP error x_real - x_target (mm)")
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    shown = [s for s in zoom_on if s in errors]
    if shown:
        peak = max(float(np.max(np.abs(errors[s]))) for s in shown)
        zoom.set_title(f"zoom: {', '.join(shown)} (max |error| {peak:.3g} mm)", fontsize=9)
        zoom.legend(loc="best", fontsize=8)
    zoom.set_xlabel(xlabel)
    return fig


def save_figure(fig: Figure, path: Path, dpi: int = 120) -> None:
    """Save ``fig`` as PNG to ``path`` atomically and close it."""
    try:
        write_with(path, lambda fh: fig.savefig(fh, format="png", dpi=dpi), binary=True)
    finally:
        plt.close(fig)


def _grid(n: int) -> tuple[int, int]:
    """Rows and columns of a grid of ``n`` small multiples (at most 3 columns)."""
    cols = min(n, 3) if n != 4 else 2
    return -(-n // cols), cols


def _rms(err: FloatArray) -> float:
    return float(np.sqrt(np.mean(err**2)))


def workspace_error_figure(targets: FloatArray, errors: Mapping[str, FloatArray], title: str) -> Figure:
    """TCP error over the workspace: small multiples, one per strategy, targets seen from above.

    All panels share one logarithmic colour scale (errors range from micrometres to millimetres), so a
    colour means the same error in every panel; each panel's title gives its maximum and RMS.

    Parameters
    ----------
    targets : ndarray, shape (K, 3)
        TCP targets (mm), base frame.
    errors : mapping of str to ndarray, shape (K,)
        TCP position error norm (mm) per strategy.
    title : str
    """
    names = list(errors)
    rows, cols = _grid(len(names))
    fig, axes = plt.subplots(
        rows, cols, figsize=(3.9 * cols + 1.4, 3.7 * rows + 0.9), sharex=True, sharey=True, squeeze=False,
        layout="constrained",
    )  # fmt: skip
    every = np.concatenate([np.asarray(errors[s], dtype=float) for s in names])
    positive = every[every > 0]
    hi = float(positive.max()) if positive.size else 1.0
    lo = max(float(positive.min()), hi * 1e-4) if positive.size else 0.1
    norm = LogNorm(vmin=lo, vmax=max(hi, lo * 10))
    sc = None
    for k, ax in enumerate(axes.flat):
        if k >= len(names):
            ax.set_visible(False)
            continue
        name = names[k]
        err = np.asarray(errors[name], dtype=float)
        sc = ax.scatter(
            targets[:, 0], targets[:, 1], c=np.clip(err, lo, None), s=14, cmap="viridis", norm=norm,
            linewidths=0,
        )  # fmt: skip
        ax.set_aspect("equal")
        ax.grid(True, alpha=0.25)
        style = STRATEGY_STYLE.get(name, {"label": name})
        ax.set_title(f"{style['label']}\nmax {np.max(err):.3g} mm, RMS {_rms(err):.3g} mm", fontsize=10)
        if k % cols == 0:
            ax.set_ylabel("y (mm)")
        if k // cols == rows - 1 or k + cols >= len(names):
            ax.set_xlabel("x (mm)")
            ax.xaxis.set_tick_params(labelbottom=True)
    if sc is not None:
        fig.colorbar(sc, ax=axes, label="TCP position error (mm, log scale)", shrink=0.9, aspect=30)
    fig.suptitle(title, fontsize=12)
    return fig


def error_histogram_figure(
    errors: Mapping[str, Mapping[str, FloatArray]],
    title: str,
    floor: Mapping[str, float] | None = None,
) -> Figure:
    """Distribution of the TCP error as cumulative curves, one panel per tool, one curve per strategy.

    A curve gives, for each error (log scale, mm), the fraction of the targets with at most that error; a
    curve further left is better. The curves do not hide one another as overlapping histograms do, and the
    legend is below the panels, outside the data.

    Parameters
    ----------
    errors : mapping
        ``errors[tool label][strategy]``: TCP position error norm (mm), shape (K,).
    title : str
    floor : mapping, optional
        ``floor[tool label]``: predicted 1-sigma TCP error (mm), drawn with its 3-sigma value as lines.
    """
    tools = list(errors)
    rows, cols = _grid(len(tools))
    fig, axes = plt.subplots(
        rows, cols, figsize=(5.6 * cols, 3.4 * rows + 1.6), sharex=True, sharey=True, squeeze=False,
        layout="constrained",
    )  # fmt: skip
    every = np.concatenate([np.asarray(e, dtype=float) for per in errors.values() for e in per.values()])
    positive = every[every > 0]
    lo = max(float(positive.min()), 1e-6) if positive.size else 1e-6
    hi = max(float(every.max()), lo * 10)
    for k, ax in enumerate(axes.flat):
        if k >= len(tools):
            ax.set_visible(False)
            continue
        tool = tools[k]
        for name, err in errors[tool].items():
            style = STRATEGY_STYLE.get(name, {"color": "black", "label": name})
            e = np.sort(np.maximum(np.asarray(err, dtype=float), lo))
            frac = np.arange(1, e.size + 1) / e.size
            ax.step(
                np.concatenate([[lo], e]), np.concatenate([[0.0], frac]), where="post", color=style["color"],
                ls=style.get("ls", "-"), lw=2.0, label=style["label"],
            )  # fmt: skip
        if floor is not None and floor.get(tool, 0.0) > 0:
            f = floor[tool]
            ax.axvline(f, color="0.25", ls="--", lw=1.2, label="noise floor (max over targets), 1 sigma")
            ax.axvline(3 * f, color="0.25", ls=":", lw=1.4, label="noise floor, 3 sigma")
        ax.set_xscale("log")
        ax.set_xlim(lo, hi * 1.2)
        ax.set_ylim(0.0, 1.02)
        ax.set_title(f"tool {tool}", fontsize=11)
        ax.grid(True, which="major", alpha=0.3)
        if k % cols == 0:
            ax.set_ylabel("fraction of targets with\nerror at most x")
        if k // cols == rows - 1 or k + cols >= len(tools):
            ax.set_xlabel("TCP position error x (mm, log scale)")
            ax.xaxis.set_tick_params(labelbottom=True)
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=min(3, len(labels)), fontsize=9.5)
    fig.suptitle(title, fontsize=12)
    return fig


def how_many_figure(
    poses: FloatArray,
    rms_mm: FloatArray,
    max_mm: FloatArray,
    *,
    chosen_poses: int,
    chosen_rms_mm: float,
    chosen_max_mm: float,
    bound_rms_mm: float | None = None,
    target_mm: float | None = None,
    title: str = "",
) -> Figure:
    """Predicted TCP accuracy against the number of poses (``pkmcal plan``'s how-many figure).

    Parameters
    ----------
    poses : ndarray, shape (K,)
        Pose counts of the nested plans (the included poses counted).
    rms_mm, max_mm : ndarray, shape (K,)
        Their predicted TCP RMS and largest 1-sigma value over the region and tools (mm); ``inf`` or NaN
        below full rank (not drawn).
    chosen_poses : int
        Poses of the plan (with the included ones).
    chosen_rms_mm, chosen_max_mm : float
        Its prediction (mm).
    bound_rms_mm : float, optional
        The relaxed bound at ``chosen_poses``: the RMS below which no plan of that size from the pool can
        go (mm).
    target_mm : float, optional
        The requested accuracy (mm), drawn as a horizontal line.
    title : str
    """
    n = np.asarray(poses, dtype=float)
    rms = np.asarray(rms_mm, dtype=float)
    mx = np.asarray(max_mm, dtype=float)
    fig, ax = plt.subplots(figsize=(7.0, 4.4), layout="constrained")
    for y, label, ls in ((rms, "RMS", "-"), (mx, "max (1 sigma)", "--")):
        ok = np.isfinite(y) & (y > 0)
        ax.plot(n[ok], y[ok], ls=ls, marker=".", color="tab:blue", lw=1.6,
                label=f"greedy nested plans, {label}")  # fmt: skip
    ax.plot([chosen_poses], [chosen_rms_mm], "o", color="tab:green", ms=8,
            label=f"the plan: {chosen_poses} poses, RMS {chosen_rms_mm:.3g} mm")  # fmt: skip
    ax.plot([chosen_poses], [chosen_max_mm], "s", color="tab:green", ms=7, mfc="none",
            label=f"the plan, max {chosen_max_mm:.3g} mm")  # fmt: skip
    if bound_rms_mm is not None and math.isfinite(bound_rms_mm) and bound_rms_mm > 0:
        ax.plot([chosen_poses], [bound_rms_mm], "v", color="tab:red", ms=8,
                label=f"relaxed bound at {chosen_poses} poses: RMS {bound_rms_mm:.3g} mm")  # fmt: skip
    if target_mm is not None:
        ax.axhline(target_mm, color="0.3", ls=":", lw=1.4, label=f"target {target_mm:g} mm")
    ax.axvline(chosen_poses, color="tab:green", lw=0.8, alpha=0.5)
    ax.set_yscale("log")
    ax.set_xlabel("number of poses measured")
    ax.set_ylabel("predicted TCP error after compensation (mm, log scale)")
    ax.grid(True, which="both", alpha=0.3)
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.legend(loc="best", fontsize=8.5)
    if title:
        ax.set_title(title, fontsize=10)
    return fig
