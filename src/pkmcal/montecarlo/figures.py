"""Figures of a Monte-Carlo study (Matplotlib, Agg backend): plotting only, from a study's draws and
summary (:mod:`pkmcal.montecarlo.results`).

``cdf_rms.png``: the empirical distribution of the RMS TCP error per strategy (log x);
``histogram_max.png``: histograms of the maximum TCP error per strategy (log bins);
``sensitivity.png``: the Spearman rank correlation of the post-calibration RMS with each sample, bars per
sample and strategy (the significant ones solid).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import numpy as np
from matplotlib.figure import Figure

from pkmcal.io.files import write_with
from pkmcal.montecarlo.results import SIGNIFICANT_P, DrawTable

#: Colours and labels of the strategies of :mod:`pkmcal.montecarlo.draw`.
STYLE: dict[str, tuple[str, str]] = {
    "none": ("tab:red", "no calibration"),
    "classical": ("tab:blue", "classical"),
    "first-order": ("tab:green", "complete, first order"),
    "nonlinear": ("tab:purple", "complete, nonlinear"),
}
_OTHER = ("tab:gray", "tab:olive", "tab:cyan", "tab:brown", "tab:pink", "tab:orange")


def _style(strategies: tuple[str, ...]) -> dict[str, tuple[str, str]]:
    out = {}
    extra = iter(_OTHER * (1 + len(strategies) // len(_OTHER)))
    for s in strategies:
        out[s] = STYLE.get(s) or (next(extra), s)
    return out


def _ok(table: DrawTable, s: str, which: str) -> np.ndarray:
    """The strategy's finite positive values of ``rms`` or ``max`` (failed draws left out)."""
    v = (table.rms_mm if which == "rms" else table.max_mm)[s]
    failed = np.array([f is not None for f in table.failure[s]], dtype=bool)
    out = v[~failed]
    return out[out > 0]


def cdf_figure(table: DrawTable, title: str) -> Figure:
    """Empirical CDF of the RMS TCP error (mm, log scale) per strategy, with the 50/95/99 % lines."""
    fig = Figure(figsize=(7.5, 4.8), layout="constrained")
    ax = fig.add_subplot()
    style = _style(table.layout.strategies)
    drawn = False
    for s in table.layout.strategies:
        x = np.sort(_ok(table, s, "rms"))
        if not x.size:
            continue
        drawn = True
        color, label = style[s]
        y = np.arange(1, x.size + 1) / x.size
        ax.step(x, y, where="post", color=color, label=f"{label} ({x.size} draws)", lw=1.6)
    for p in (0.5, 0.95, 0.99):
        ax.axhline(p, color="0.6", lw=0.7, ls=":")
    ax.set_xscale("log")
    ax.set_ylim(0, 1.01)
    ax.set_xlabel("RMS TCP error over the region and tools, after calibration (mm)")
    ax.set_ylabel("share of the draws")
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="both", alpha=0.25)
    _legend_or_note(ax, drawn, "lower right")
    return fig


def histogram_figure(table: DrawTable, title: str) -> Figure:
    """Histograms of the maximum TCP error (mm) per strategy, log-spaced bins shared by all."""
    fig = Figure(figsize=(7.5, 4.8), layout="constrained")
    ax = fig.add_subplot()
    style = _style(table.layout.strategies)
    values = {s: _ok(table, s, "max") for s in table.layout.strategies}
    every = np.concatenate([v for v in values.values() if v.size] or [np.array([1.0])])
    lo, hi = float(every.min()), float(every.max())
    if hi <= lo:
        lo, hi = lo / 1.5, hi * 1.5
    bins = np.geomspace(lo, hi, 41).tolist()
    drawn = False
    for s, v in values.items():
        if v.size:
            drawn = True
            color, label = style[s]
            ax.hist(v, bins=bins, color=color, alpha=0.45, label=f"{label} ({v.size} draws)")
            ax.hist(v, bins=bins, color=color, histtype="step", lw=1.2)
    ax.set_xscale("log")
    ax.set_xlabel("maximum TCP error over the region and tools, after calibration (mm)")
    ax.set_ylabel("draws")
    ax.set_title(title, fontsize=10)
    ax.grid(True, which="both", alpha=0.25)
    _legend_or_note(ax, drawn, "best")
    return fig


def sensitivity_figure(summary: Mapping[str, Any], title: str) -> Figure:
    """Bars of the Spearman rank correlation of each strategy's post-calibration RMS with each sample
    (``summary["strategies"][s]["sensitivity"]``); solid when p < 0.05, hatched otherwise."""
    per = summary["strategies"]
    strategies = tuple(per)
    samples = tuple(next(iter(per.values()))["sensitivity"]) if per else ()
    fig = Figure(figsize=(max(6.0, 0.9 * len(samples) + 3.0), 4.8), layout="constrained")
    ax = fig.add_subplot()
    style = _style(strategies)
    width = 0.8 / max(1, len(strategies))
    pos = np.arange(len(samples))
    labelled: set[str] = set()
    for k, s in enumerate(strategies):
        color, label = style[s]
        for j, name in enumerate(samples):
            entry = per[s]["sensitivity"][name]
            rho = entry["spearman"]
            if rho is None:
                continue
            significant = entry["p_value"] is not None and entry["p_value"] < SIGNIFICANT_P
            ax.bar(
                pos[j] + (k - (len(strategies) - 1) / 2) * width,
                rho,
                width,
                color=color if significant else "none",
                edgecolor=color,
                hatch=None if significant else "///",
                label=None if s in labelled else label,
            )
            labelled.add(s)
    ax.axhline(0.0, color="0.4", lw=0.8)
    ax.set_xticks(pos, samples, rotation=30, ha="right", fontsize=8)
    ax.set_ylim(-1.05, 1.05)
    ax.set_ylabel("Spearman rank correlation with the RMS TCP error")
    ax.set_title(title + f"\n(solid: p < {SIGNIFICANT_P:g}; hatched: not significant)", fontsize=10)
    ax.grid(True, axis="y", alpha=0.25)
    _legend_or_note(ax, bool(labelled), "best", "no correlation: fewer than 3 draws or constant samples")
    return fig


def _legend_or_note(ax: Any, drawn: bool, loc: str, note: str = "no successful draw to show") -> None:
    """The legend, or ``note`` in the middle of an empty panel (a legend of nothing would warn)."""
    if drawn:
        ax.legend(loc=loc, fontsize=8)
    else:
        ax.text(0.5, 0.5, note, transform=ax.transAxes, ha="center", va="center", color="0.4")


def save(fig: Figure, path: Path, dpi: int = 100) -> None:
    """Save ``fig`` as PNG to ``path``, atomically."""
    write_with(path, lambda fh: fig.savefig(fh, format="png", dpi=dpi), binary=True)


def write_figures(out_dir: Path, table: DrawTable, summary: Mapping[str, Any], name: str) -> list[str]:
    """``cdf_rms.png``, ``histogram_max.png`` and ``sensitivity.png`` in ``out_dir``; their names."""
    d = summary["draws"]
    what = f"{name}: {d['done']} draws"
    save(cdf_figure(table, f"{what}, RMS TCP error after calibration"), Path(out_dir) / "cdf_rms.png")
    save(histogram_figure(table, f"{what}, maximum TCP error"), Path(out_dir) / "histogram_max.png")
    save(
        sensitivity_figure(summary, f"{what}, what the RMS after calibration is sensitive to"),
        Path(out_dir) / "sensitivity.png",
    )
    return ["cdf_rms.png", "histogram_max.png", "sensitivity.png"]
