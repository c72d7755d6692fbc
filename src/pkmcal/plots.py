"""Figures (Matplotlib, Agg backend). Plotting only: no computation, no file naming policy."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from pkmcal.files import write_with
from pkmcal.params import FloatArray

#: Colours of the strategies, as in the paper's figures (red: none, blue: classical, green: improved).
STRATEGY_STYLE: dict[str, dict[str, str]] = {
    "none": {"color": "tab:red", "label": "no calibration"},
    "classical": {"color": "tab:blue", "label": "classical calibration (virtual rods)"},
    "improved": {"color": "tab:green", "label": "improved calibration (paper, first order)"},
    "improved_position_only": {"color": "tab:olive", "label": "improved, positions only"},
    "nonlinear": {"color": "tab:purple", "label": "nonlinear identification + exact compensation"},
    "nonlinear_position_only": {"color": "tab:brown", "label": "nonlinear + exact, positions only"},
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


def workspace_error_figure(targets: FloatArray, errors: Mapping[str, FloatArray], title: str) -> Figure:
    """TCP error over the workspace: one panel per strategy, targets seen from above, colour = error.

    Parameters
    ----------
    targets : ndarray, shape (K, 3)
        TCP targets (mm), base frame.
    errors : mapping of str to ndarray, shape (K,)
        TCP position error norm (mm) per strategy.
    """
    names = list(errors)
    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 4.4), constrained_layout=True)
    axes = np.atleast_1d(axes)
    for ax, name in zip(axes, names, strict=True):
        err = errors[name]
        sc = ax.scatter(targets[:, 0], targets[:, 1], c=err, s=12, cmap="viridis", vmin=0.0)
        ax.set_aspect("equal")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        style = STRATEGY_STYLE.get(name, {"label": name})
        ax.set_title(
            f"{style['label']}\nmax {np.max(err):.3g} mm, RMS {np.sqrt(np.mean(err**2)):.3g} mm", fontsize=9
        )
        fig.colorbar(sc, ax=ax, label="TCP position error (mm)", shrink=0.8)
    fig.suptitle(title)
    return fig


def error_histogram_figure(
    errors: Mapping[str, Mapping[str, FloatArray]],
    title: str,
    floor: Mapping[str, float] | None = None,
) -> Figure:
    """Histograms of the TCP error, one panel per tool length, one colour per strategy (log scale in mm).

    Parameters
    ----------
    errors : mapping
        ``errors[tool label][strategy]``: TCP position error norm (mm), shape (K,).
    floor : mapping, optional
        ``floor[tool label]``: predicted 1-sigma TCP error (mm), drawn with its 3-sigma value as lines.
    """
    tools = list(errors)
    fig, axes = plt.subplots(len(tools), 1, figsize=(7.5, 2.3 * len(tools) + 0.8), constrained_layout=True)
    axes = np.atleast_1d(axes)
    every = np.concatenate([e for per in errors.values() for e in per.values()])
    lo = max(float(np.min(every[every > 0])), 1e-6) if np.any(every > 0) else 1e-6
    bins = np.geomspace(lo, max(float(np.max(every)), lo * 10), 60)
    for ax, tool in zip(axes, tools, strict=True):
        for name, err in errors[tool].items():
            style = STRATEGY_STYLE.get(name, {"color": "black", "label": name})
            ax.hist(np.maximum(err, lo), bins=bins, color=style["color"], alpha=0.55, label=style["label"])
        if floor is not None and floor.get(tool, 0.0) > 0:
            f = floor[tool]
            ax.axvline(f, color="0.3", ls="--", lw=1.2, label="noise floor, 1 sigma")
            ax.axvline(3 * f, color="0.3", ls=":", lw=1.2, label="noise floor, 3 sigma")
        ax.set_xscale("log")
        ax.set_ylabel("targets")
        ax.set_title(f"tool {tool}", fontsize=9)
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("TCP position error (mm, log scale)")
    fig.suptitle(title)
    return fig
