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
}


def strategy_error_figure(
    q_deg: FloatArray,
    errors: Mapping[str, FloatArray],
    title: str,
    xlabel: str = "joint value q (deg)",
    zoom_on: tuple[str, ...] = ("improved",),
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
    """
    fig, (ax, zoom) = plt.subplots(2, 1, figsize=(7.5, 7.0), sharex=True, constrained_layout=True)
    for name, err in errors.items():
        style = STRATEGY_STYLE.get(name, {"color": "black", "label": name})
        ax.plot(q_deg, err, color=style["color"], label=style["label"], lw=1.8)
        if name in zoom_on:
            zoom.plot(q_deg, err, color=style["color"], label=style["label"], lw=1.8)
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
