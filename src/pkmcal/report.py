"""One self-contained HTML report of a calibration file (the dict ``pkmcal identify`` writes).

Reads the calibration dict only (no computation beyond display statistics such as correlations); figures are
drawn with Matplotlib into PNG data URIs and the CSS is inline, so the report is one file that refers to
nothing outside itself. Every text taken from the file is HTML-escaped.
"""

from __future__ import annotations

import base64
import html
import io
import math
import shlex
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

import matplotlib
import numpy as np
import scipy.stats
from matplotlib.figure import Figure

from pkmcal.errors import PkmcalError
from pkmcal.files import write_with
from pkmcal.params import FloatArray

#: Keys every calibration file written by ``identify`` has and the report cannot do without.
REQUIRED_KEYS: tuple[str, ...] = (
    "model", "method", "n_poses", "n_equations", "sigma", "sigma0", "residuals", "pose_residuals", "rank",
    "n_parameters", "parameters", "base", "unidentifiable", "no_effect", "combinations", "condition_number",
    "covariance",
)  # fmt: skip
#: Rows of the residual statistics table: key in ``residuals.before`` / ``after``, label.
_RESIDUAL_ROWS = {
    "position_rms_mm": "position RMS (mm)",
    "position_max_mm": "position max (mm)",
    "orientation_rms_deg": "orientation RMS (deg)",
    "orientation_max_deg": "orientation max (deg)",
}
#: Rows of the validation table: key in ``validation``, label.
_VALIDATION_ROWS = {
    "folds": "folds",
    "points": "held-out points",
    "achieved_rms_mm": "achieved RMS (mm)",
    "achieved_max_mm": "achieved max (mm)",
    "predicted_rms_mm": "predicted RMS (mm)",
    "floor_rms_mm": "floor RMS (mm)",
    "ratio": "ratio achieved / predicted",
    "poses_used": "poses used",
}

_CSS = """
body{font-family:system-ui,sans-serif;margin:2em auto;max-width:1100px;color:#222;line-height:1.4}
h1{font-size:1.5em}h2{border-bottom:1px solid #ccc;margin-top:1.8em}
table{border-collapse:collapse;margin:.6em 0;font-size:.9em}
th,td{border:1px solid #ddd;padding:.2em .6em;text-align:left;vertical-align:top}
th{background:#f3f3f3}td.num{text-align:right;font-variant-numeric:tabular-nums}
tr.held td{color:#888}code{background:#f5f5f5;padding:.1em .3em;word-break:break-all}
.warning{background:#fff3cd;border:2px solid #e0a800;padding:.6em 1em;margin:1em 0;font-weight:600}
figure{margin:1em 0}img{max-width:100%}.note{color:#555;font-size:.9em}
"""


class _Html(str):
    """Text that is already HTML (not escaped again by :func:`_cell`)."""


def _e(text: object) -> str:
    return html.escape(str(text))


def _num(x: object, digits: int = 4) -> str:
    """A value from the file as escaped display text: floats to ``digits`` significant digits."""
    if x is None:
        return "–"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, float):
        return f"{x:.{digits}g}"
    if isinstance(x, list | tuple):
        return _e(", ".join(str(v) for v in x)) if x else "none"
    return _e(x)


def _cell(x: object) -> str:
    if isinstance(x, _Html):
        return f"<td>{x}</td>"
    cls = ' class="num"' if isinstance(x, int | float) and not isinstance(x, bool) else ""
    return f"<td{cls}>{_num(x)}</td>"


def _table(header: Sequence[str], rows: Iterable[Sequence[object]], row_class: Sequence[str] = ()) -> str:
    head = "".join(f"<th>{_e(h)}</th>" for h in header)
    body = []
    for k, row in enumerate(rows):
        cls = f' class="{row_class[k]}"' if k < len(row_class) and row_class[k] else ""
        body.append(f"<tr{cls}>" + "".join(_cell(c) for c in row) + "</tr>")
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def _kv(pairs: Iterable[tuple[str, object]]) -> str:
    rows = "".join(f"<tr><th>{_e(k)}</th>{_cell(v)}</tr>" for k, v in pairs)
    return f"<table><tbody>{rows}</tbody></table>"


def _img(fig: Figure, alt: str) -> str:
    """The figure as an embedded PNG (the figure is not registered with pyplot: nothing to close)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    data = base64.b64encode(buf.getvalue()).decode("ascii")
    return f'<figure><img alt="{_e(alt)}" src="data:image/png;base64,{data}"></figure>'


def _check(cal: object) -> None:
    if not isinstance(cal, Mapping):
        raise PkmcalError(f"calibration must be a dict (a calibration file), got {type(cal).__name__}")
    missing = [k for k in REQUIRED_KEYS if k not in cal]
    if missing:
        raise PkmcalError(f"calibration needs the keys of a calibration file; missing: {', '.join(missing)}")
    for k, p in enumerate(cal["parameters"]):
        if not isinstance(p, Mapping) or "name" not in p or "value" not in p:
            raise PkmcalError(f"calibration parameters[{k}] needs 'name' and 'value', got {p!r}")


def _pose_residuals(cal: Mapping[str, Any]) -> tuple[list[str], FloatArray, FloatArray]:
    """Pose labels and RMS standardised residuals (sigma units) before and after, shapes (N,)."""
    pr = cal["pose_residuals"]
    labels = [str(s) for s in pr.get("labels", [])]
    before = np.asarray(pr.get("before_sigma", []), dtype=float)
    after = np.asarray(pr.get("after_sigma", []), dtype=float)
    n_labels = len(labels)
    if n_labels != after.size:
        # Poses dropped from the fit may be listed in labels but have no statistics.
        flagged = {str(p["pose"]) for p in (cal.get("outliers") or {}).get("poses", [])}
        labels = [s for s in labels if s not in flagged]
    if before.shape != after.shape or len(labels) != after.size:
        raise PkmcalError(
            f"calibration pose_residuals: {n_labels} labels, {before.size} before_sigma and "
            f"{after.size} after_sigma values do not match"
        )
    return labels, before, after


def _threshold_sigma(cal: Mapping[str, Any], after: FloatArray) -> float | None:
    """The outlier limit in sigma units: ``limit_sigma`` of the file, else ``threshold`` times the typical
    pose residual recomputed from the residuals after identification (3 rows per pose).
    """
    outl = cal.get("outliers") or {}
    if "limit_sigma" in outl:
        return float(outl["limit_sigma"])
    threshold = outl.get("threshold")
    if threshold is None or after.size == 0:
        return None
    typical = max(1.0, float(np.median(after)) / math.sqrt(float(scipy.stats.chi2.median(3)) / 3))
    return float(threshold) * typical


def _pose_figure(
    labels: list[str], before: FloatArray, after: FloatArray, flagged: set[str], limit: float | None
) -> Figure:
    n = len(labels)
    fig = Figure(figsize=(min(max(7.0, 0.16 * n + 2.0), 16.0), 4.4), layout="constrained")
    ax = fig.add_subplot()
    x = np.arange(n)
    bad = np.array([s in flagged for s in labels], dtype=bool)
    ax.bar(x - 0.2, before, 0.4, color="0.7", label="before identification")
    ax.bar(x[~bad] + 0.2, after[~bad], 0.4, color="tab:blue", label="after identification")
    if bad.any():
        ax.bar(x[bad] + 0.2, after[bad], 0.4, color="tab:red", label="after, flagged as outlier")
    ax.axhline(1.0, color="k", ls="--", lw=0.9, label="1 σ (residual = stated noise)")
    if limit is not None:
        ax.axhline(limit, color="tab:red", ls=":", lw=1.3, label=f"outlier threshold ≈ {limit:.3g} σ")
    if np.any(np.concatenate([before, after]) > 0):
        ax.set_yscale("log")
    step = max(1, math.ceil(n / 60))
    ax.set_xticks(x[::step], labels[::step], rotation=90, fontsize=6)
    for tick in ax.get_xticklabels():
        if tick.get_text() in flagged:
            tick.set_color("tab:red")
    ax.set_xlabel("pose label (flagged poses in red)")
    ax.set_ylabel("RMS standardised residual (σ, log scale)")
    ax.set_title("Residual of each pose before and after identification")
    ax.grid(True, axis="y", which="both", alpha=0.3)
    fig.legend(loc="outside lower center", ncols=5, fontsize=7)
    return fig


def _histogram_figure(cal: Mapping[str, Any], after: FloatArray) -> Figure:
    fig = Figure(figsize=(7.0, 3.9), layout="constrained")
    ax = fig.add_subplot()
    n = after.size
    positive = after[after > 0]
    lo = min(0.1, 0.9 * float(positive.min())) if positive.size else 0.1
    hi = max(10.0, 1.1 * float(after.max())) if n else 10.0
    bins = np.geomspace(lo, hi, 41)
    ax.hist(np.clip(after, lo, hi), bins=bins.tolist(), color="tab:blue", alpha=0.7, label=f"poses ({n})")
    rows = (int(cal["n_equations"]) - len(cal.get("priors") or {})) / max(n, 1)
    if n and rows == int(rows) and rows >= 1:
        # Pure noise of the stated sigma: each pose's RMS is chi(k)/sqrt(k), shrunk by the fitted dof.
        k, m = int(rows), int(rows) * n
        p = int(cal.get("nonlinear", {}).get("n_free", cal["rank"]))
        shrink = math.sqrt(max(m - p, 1) / m)
        expected = n * np.diff(scipy.stats.chi.cdf(bins * math.sqrt(k) / shrink, k))
        ax.stairs(
            expected, bins, color="k", lw=1.4, label=f"expected for noise of the stated σ ({k} rows/pose)"
        )
    ax.axvline(1.0, color="k", ls="--", lw=0.9, label="1 σ")
    sigma0 = cal["sigma0"]
    if isinstance(sigma0, int | float) and math.isfinite(sigma0) and sigma0 > 0:
        ax.axvline(float(sigma0), color="tab:orange", lw=1.3, label=f"σ0 = {sigma0:.3g} (a posteriori)")
    ax.set_xscale("log")
    ax.set_xlabel("RMS standardised residual of a pose after identification (σ, log scale)")
    ax.set_ylabel("number of poses")
    ax.set_title("Distribution of the pose residuals after identification")
    ax.legend(fontsize=7, loc="best")
    return fig


def correlation_matrix(covariance: Sequence[Sequence[float]] | FloatArray) -> FloatArray:
    """Correlation coefficients of a covariance matrix; NaN in rows and columns of zero variance.

    Parameters
    ----------
    covariance : array-like, shape (n, n)

    Returns
    -------
    ndarray, shape (n, n)
        Values in [-1, 1], NaN where a variance is zero, negative or not finite.
    """
    c = np.asarray(covariance, dtype=float).reshape(len(covariance), -1)
    d = np.sqrt(np.clip(np.nan_to_num(np.diag(c), nan=0.0, posinf=0.0), 0.0, None))
    ok = d > 0
    out = np.full(c.shape, np.nan)
    out[np.ix_(ok, ok)] = c[np.ix_(ok, ok)] / np.outer(d[ok], d[ok])
    return np.clip(out, -1.0, 1.0)


def _correlation_figure(names: list[str], corr: FloatArray) -> Figure:
    n = len(names)
    size = min(max(5.0, 0.17 * n + 2.5), 14.0)
    fig = Figure(figsize=(size + 1.2, size), layout="constrained")
    ax = fig.add_subplot()
    cmap = matplotlib.colormaps["RdBu_r"].with_extremes(bad="0.8")
    im = ax.imshow(np.ma.masked_invalid(corr), cmap=cmap, vmin=-1.0, vmax=1.0, interpolation="nearest")
    font = max(4.0, min(8.0, 320.0 / max(n, 1)))
    ax.set_xticks(np.arange(n), names, rotation=90, fontsize=font)
    ax.set_yticks(np.arange(n), names, fontsize=font)
    ax.set_xlabel("estimated parameter")
    ax.set_ylabel("estimated parameter")
    ax.set_title("Correlation of the estimated parameters")
    fig.colorbar(im, ax=ax, shrink=0.8, label="correlation coefficient (grey: zero variance)")
    return fig


def _parameter_table(params: Sequence[Mapping[str, Any]]) -> str:
    rows, classes = [], []
    for p in params:
        if p.get("fixed"):
            note: object = "fixed"
        elif "absorbed_into" in p:
            note = p["absorbed_into"] or "–"
        else:
            note = ""
        keys = ("std", "unit", "identifiable", "estimated")
        rows.append([p["name"], p["value"], *(p.get(k) for k in keys), note])
        classes.append("" if p.get("estimated", True) else "held")
    header = ["name", "value", "std", "unit", "identifiable", "estimated", "absorbed into / fixed"]
    return _table(header, rows, classes)


def _residual_section(res: Mapping[str, Any]) -> str:
    before, after = res.get("before", {}), res.get("after", {})
    rows = [
        [label, before.get(k), after.get(k)]
        for k, label in _RESIDUAL_ROWS.items()
        if k in before or k in after
    ]
    return _table(["residual", "before", "after"], rows)


def _identifiability(cal: Mapping[str, Any]) -> str:
    combos = cal["combinations"]
    pairs: list[tuple[str, object]] = [
        ("rank", f"{cal['rank']} of {cal['n_parameters']}"),
        (f"base ({len(cal['base'])})", list(cal["base"])),
        (f"unidentifiable ({len(cal['unidentifiable'])})", list(cal["unidentifiable"])),
        ("no effect", list(cal["no_effect"])),
        ("condition number", cal["condition_number"]),
        ("observability index", cal.get("observability_index")),
        ("fixed", [f"{k} = {v}" for k, v in (cal.get("fixed") or {}).items()]),
        ("priors", [f"{k} = {v['value']} ± {v['std']}" for k, v in (cal.get("priors") or {}).items()]),
        ("only", cal.get("only") or "all"),
    ]
    out = _kv(pairs)
    nl = cal.get("nonlinear")
    if nl:
        conv = nl.get("convergence") or {}
        held = list(nl.get("held", []))
        rows = [
            ("free / held", f"{nl.get('n_free', len(nl.get('free', [])))} free, {len(held)} held"),
            ("held", held),
            ("numerical rank at solution", nl.get("numerical_rank_at_solution")),
            *((f"convergence: {k}", v) for k, v in conv.items()),
        ]
        out += "<h3>Nonlinear fit</h3>" + _kv(rows)
    out += "<h3>Absorbed combinations</h3>"
    return out + (
        _table(["base parameter", "identified combination"], combos.items()) if combos else "<p>none</p>"
    )


def _outliers(cal: Mapping[str, Any]) -> str:
    out = cal.get("outliers")
    if not out:
        return "<p>No outlier check in this file.</p>"
    text = f"<p>mode {_e(out.get('mode'))}, threshold {_num(out.get('threshold'))} × typical"
    text += f", flagged poses used in the fit: {_num(out.get('used_in_fit'))}. The residual is the statistic"
    text += " the check used (first-order fit of a forward search, or the robust fit), not the final one.</p>"
    rows = [[p["pose"], p["residual_sigma"], p["reason"]] for p in out.get("poses", [])]
    return text + (_table(["pose", "residual (σ)", "reason"], rows) if rows else "<p>none flagged</p>")


def _validation(val: Mapping[str, Any] | None) -> str:
    if not val or val.get("kind") == "none":
        return "<p>not run</p>"
    if "skipped" in val:
        return f"<p>{_e(val.get('kind'))} {_num(val.get('value'))}: skipped: {_e(val['skipped'])}</p>"
    pairs = [(label, val.get(k)) for k, label in _VALIDATION_ROWS.items() if k in val]
    return (
        _kv([("kind", f"{val.get('kind')} {_num(val.get('value'))}"), *pairs])
        + f'<p class="note">{_e(val.get("note", ""))}</p>'
    )


def _frame(fe: Mapping[str, Any]) -> str:
    warn = f'<div class="warning">⚠ {_e(fe["warning"])}</div>' if fe.get("warning") else ""
    rot = [f"{v:.4g}" for v in fe.get("base_from_tracker_rotation_deg", [])]
    shift = [f"{v:.4g}" for v in fe.get("base_from_tracker_translation_mm", [])]
    pairs: list[tuple[str, object]] = [
        ("source", fe.get("source")),
        ("separable", fe.get("separable", [])),
        ("not separable", fe.get("not_separable", [])),
        ("base from tracker rotation vector (deg)", rot),
        ("base from tracker translation (mm)", shift),
    ]
    return warn + _kv(pairs) + _parameter_table(fe.get("parameters", []))


def render_report(calibration: Mapping[str, Any], *, title: str | None = None) -> str:
    """The HTML report of a calibration, as one self-contained document.

    Parameters
    ----------
    calibration : dict
        A calibration file as ``pkmcal identify`` writes it (see ``docs/formats.md``); needs at least the
        keys in :data:`REQUIRED_KEYS`.
    title : str, optional
        Title of the document; by default names the model and the method.

    Returns
    -------
    str
        The HTML document: inline CSS, figures as base64 PNG data URIs, no external resources.

    Raises
    ------
    PkmcalError
        If ``calibration`` is not a dict or misses required keys (named in the message).
    """
    _check(calibration)
    cal = calibration
    title = title or f"pkmcal calibration report: {cal['model']} model, {cal['method']}"
    sigma = cal["sigma"]
    command = cal.get("command")
    header: list[tuple[str, object]] = [
        (k.replace("_", " "), cal.get(k)) for k in ("model", "method", "measured", "position_only", "frame")
    ]
    header += [
        ("poses / equations", f"{cal['n_poses']} poses, {cal['n_equations']} equations"),
        ("sigma (stated noise)", f"{sigma.get('mm')} mm, {sigma.get('deg')} deg"),
        ("sigma0 (a posteriori)", cal["sigma0"]),
        ("measurements", cal.get("measurements")),
        ("pkmcal version", cal.get("pkmcal_version")),
        ("command", _Html(f"<code>{_e(shlex.join(command))}</code>") if command else None),
    ]
    labels, before, after = _pose_residuals(cal)
    flagged = {str(p["pose"]) for p in (cal.get("outliers") or {}).get("poses", [])}
    parts = [f"<h1>{_e(title)}</h1>"]
    fe = cal.get("frame_estimate")
    if fe and fe.get("warning"):
        parts.append(f'<div class="warning">⚠ frame estimate: {_e(fe["warning"])}</div>')
    parts += ["<h2>Summary</h2>", _kv(header), "<h2>Residuals</h2>", _residual_section(cal["residuals"])]
    if labels:
        limit = _threshold_sigma(cal, after)
        parts.append(_img(_pose_figure(labels, before, after, flagged, limit), "residual of each pose"))
        parts.append(_img(_histogram_figure(cal, after), "histogram of the pose residuals"))
    else:
        parts.append("<p>No per-pose residuals in this file.</p>")
    parts += [
        "<h2>Flagged poses</h2>",
        _outliers(cal),
        "<h2>Validation</h2>",
        _validation(cal.get("validation")),
    ]
    parts += ["<h2>Parameters</h2>", _parameter_table(cal["parameters"])]
    parts += ["<h2>Identifiability</h2>", _identifiability(cal), "<h2>Correlation of the estimates</h2>"]
    cov = cal["covariance"]
    names = [str(s) for s in cov.get("parameters", [])]
    if names:
        parts.append(
            _img(_correlation_figure(names, correlation_matrix(cov["matrix"])), "correlation matrix")
        )
    else:
        parts.append("<p>No parameter estimated.</p>")
    if fe:
        parts += ["<h2>Frame estimate</h2>", _frame(fe)]
    body = "\n".join(parts)
    return (
        f'<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n<title>{_e(title)}</title>\n'
        f"<style>{_CSS}</style>\n</head>\n<body>\n{body}\n</body>\n</html>\n"
    )


def write_report(calibration: Mapping[str, Any], path: Path) -> None:
    """Render :func:`render_report` of ``calibration`` and write it to ``path`` atomically.

    Parameters
    ----------
    calibration : dict
        A calibration file as ``pkmcal identify`` writes it.
    path : Path
        The HTML file to write (its folder must exist); left untouched if rendering fails.
    """
    text = render_report(calibration)

    def write(fh: IO[str]) -> None:
        fh.write(text)

    write_with(Path(path), write)
