"""The Delta study figures: a readable size, readable text, one colour scale, legends outside the data."""

from typing import Any

import numpy as np
import pytest
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure
from matplotlib.text import Text

from pkmcal.plots import STRATEGY_STYLE, error_histogram_figure, workspace_error_figure
from pkmcal.studies.rotary_delta import STRATEGIES

DPI = 120  # what save_figure writes
TOOLS = ("h = 0 mm", "h = 100 mm", "h = 250 mm", "h = 400 mm")


@pytest.fixture(scope="module")
def errors() -> dict[str, dict[str, Any]]:
    """Errors spanning micrometres to millimetres, as in the study: one scale per strategy."""
    rng = np.random.default_rng(3)
    scale = dict(zip(STRATEGIES, (2.0, 1.5, 0.02, 0.006, 0.5, 0.5), strict=True))
    return {t: {s: scale[s] * rng.chisquare(3, 200) ** 0.5 for s in STRATEGIES} for t in TOOLS}


@pytest.fixture(scope="module")
def targets() -> Any:
    rng = np.random.default_rng(4)
    return np.column_stack([rng.uniform(-500, 500, (200, 2)), np.full(200, -900.0)])


def pixel_size(fig: Figure) -> tuple[float, float]:
    w, h = fig.get_size_inches()
    return w * DPI, h * DPI


def texts_of(fig: Figure) -> list[Text]:
    fig.canvas.draw()
    return [t for t in fig.findobj(Text) if t.get_visible() and t.get_text().strip()]


def overlaps(a: Any, b: Any) -> bool:
    return bool(a.x0 < b.x1 and b.x0 < a.x1 and a.y0 < b.y1 and b.y0 < a.y1)


def test_workspace_figure_is_a_grid_with_one_shared_log_scale(errors: Any, targets: Any) -> None:
    per = errors["h = 400 mm"]
    fig = workspace_error_figure(targets, per, "title")
    w, h = pixel_size(fig)
    assert 1000 <= w <= 2000 and 600 <= h <= 1400  # not a 3024 x 528 strip
    assert 0.5 <= h / w <= 1.0
    panels = [ax for ax in fig.axes if ax.get_label() != "<colorbar>" and ax.collections]
    assert len(panels) == len(STRATEGIES)
    norms = [ax.collections[0].norm for ax in panels]
    assert all(isinstance(n, LogNorm) for n in norms)
    assert {(n.vmin, n.vmax) for n in norms} == {(norms[0].vmin, norms[0].vmax)}
    every = np.concatenate(list(per.values()))
    assert norms[0].vmin <= np.min(every) * 1.0001 and norms[0].vmax >= np.max(every) * 0.9999
    assert sum(ax.get_label() == "<colorbar>" for ax in fig.axes) == 1
    for ax, name in zip(panels, STRATEGIES, strict=True):
        np.testing.assert_allclose(
            np.asarray(ax.collections[0].get_array()), np.clip(per[name], norms[0].vmin, None)
        )
        assert STRATEGY_STYLE[name]["label"] in ax.get_title()
        assert f"max {np.max(per[name]):.3g} mm" in ax.get_title()
    assert min(float(t.get_fontsize()) for t in texts_of(fig)) >= 9


def test_histogram_figure_has_cumulative_curves_and_the_legend_outside(errors: Any) -> None:
    floor = {t: 0.01 for t in TOOLS}
    fig = error_histogram_figure(errors, "title", floor)
    w, h = pixel_size(fig)
    assert 1000 <= w <= 2000 and 600 <= h <= 1400
    assert min(float(t.get_fontsize()) for t in texts_of(fig)) >= 9
    panels = [ax for ax in fig.axes if ax.get_visible()]
    assert len(panels) == len(TOOLS)
    assert all(ax.get_legend() is None for ax in panels)  # no legend inside a panel
    (legend,) = fig.legends
    box = legend.get_window_extent()
    assert not any(overlaps(box, ax.get_window_extent()) for ax in panels)
    labels = [t.get_text() for t in legend.get_texts()]
    assert [STRATEGY_STYLE[s]["label"] for s in STRATEGIES] == labels[: len(STRATEGIES)]
    assert any("1 sigma" in s for s in labels) and any("3 sigma" in s for s in labels)
    for ax, tool in zip(panels, TOOLS, strict=True):
        assert tool in ax.get_title()
        lines = {ln.get_label(): ln for ln in ax.get_lines()}
        for s in STRATEGIES:
            x, y = (np.asarray(v, dtype=float) for v in lines[STRATEGY_STYLE[s]["label"]].get_data())
            np.testing.assert_allclose(x[1:], np.sort(errors[tool][s]))  # the empirical CDF itself
            np.testing.assert_allclose(y[1:], np.arange(1, 201) / 200)
        assert [np.asarray(ln.get_xdata())[0] for ln in ax.get_lines() if "sigma" in str(ln.get_label())] == [
            0.01,
            0.03,
        ]
