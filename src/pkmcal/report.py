"""One self-contained HTML report of a calibration: a
:class:`~pkmcal.identification.result.CalibrationRecord`, or the calibration file's parsed JSON, read first by
:func:`pkmcal.io.calibration_file.read_calibration`.

Reads the record's attributes; the only computation beyond display statistics (correlations) is the TCP error
over the workspace before and after compensation
(:func:`pkmcal.identification.calibration.calibration_workspace_error`),
from the identified parameters and their covariance. Figures are drawn with Matplotlib into PNG data URIs and
the CSS is inline, so the report is one file that refers to nothing outside itself. Every text taken from the
file is HTML-escaped. Parts added by later versions (the verdict, the warnings, the creation time, per-pose
residuals in mm, per-point validation, robot name and serial) are shown when present; older files render
without them.
"""

from __future__ import annotations

import base64
import dataclasses
import datetime
import html
import io
import math
import re
import shlex
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import IO, Any

import matplotlib
import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

from pkmcal.chi2 import chi_cdf, chi_ppf
from pkmcal.errors import PkmcalError
from pkmcal.identification.result import (
    STATUSES,
    CalibrationRecord,
    FrameEstimate,
    ParameterEstimate,
    Residuals,
    ResidualStatistics,
    ValidationResult,
    ValidationScores,
    status_text,
)
from pkmcal.io.calibration_file import read_calibration, write_calibration
from pkmcal.io.files import write_with
from pkmcal.params import FloatArray

#: Rows of the residual statistics table: attribute of :class:`ResidualStatistics`, label.
_RESIDUAL_ROWS = {
    "position_rms_mm": "position RMS (mm)",
    "position_max_mm": "position max (mm)",
    "orientation_rms_deg": "orientation RMS (deg)",
    "orientation_max_deg": "orientation max (deg)",
    "height_rms_mm": "height RMS (mm)",
    "height_max_mm": "height max (mm)",
    "distance_rms_mm": "distance RMS (mm)",
    "distance_max_mm": "distance max (mm)",
}
#: Rows of the validation table: attribute of :class:`ValidationScores`, label.
_VALIDATION_ROWS = {
    "folds": "folds",
    "points": "held-out points",
    "achieved_rms_mm": "achieved RMS (mm)",
    "achieved_max_mm": "achieved max (mm)",
    "predicted_rms_mm": "predicted RMS (mm)",
    "floor_rms_mm": "floor RMS (mm)",
    "ratio": "ratio achieved / predicted",
}

_CSS = """
body{font-family:system-ui,sans-serif;margin:2em auto;max-width:1100px;padding:0 1.5em;color:#222;
line-height:1.45;font-size:16px}
h1{font-size:1.55em;margin-bottom:.3em}h2{border-bottom:1px solid #ccc;margin-top:1.8em}
h3{margin-bottom:.3em}
table{border-collapse:collapse;margin:.6em 0;font-size:.92em}
th,td{border:1px solid #ddd;padding:.25em .6em;text-align:left;vertical-align:top}
th{background:#f3f3f3}td.num{text-align:right;font-variant-numeric:tabular-nums}
tr.held td{color:#888}tr.flagged td{background:#fdecea}
code{background:#f5f5f5;padding:.1em .3em;word-break:break-all}
.verdict{font-size:1.2em;font-weight:700;padding:.7em 1em;margin:1em 0 .5em;border-radius:4px}
.verdict.ok{background:#e6f4ea;border:2px solid #2e7d32;color:#1b5e20}
.verdict.check{background:#fff3cd;border:2px solid #e0a800;color:#5c4400}
.verdict.unknown{background:#f3f3f3;border:2px solid #999;color:#444;font-weight:600;font-size:1em}
.warning{background:#fff3cd;border:2px solid #e0a800;padding:.6em 1em;margin:1em 0;font-weight:600}
.warnings{background:#fff8e1;border-left:6px solid #e0a800;padding:.5em 1em .5em 2.2em;margin:.5em 0 1em}
.warnings li{margin:.35em 0}.warnings code{background:#ffeeba}
.opt{white-space:nowrap;font-family:ui-monospace,monospace}
figure{margin:1em 0}img{max-width:100%;height:auto}.note{color:#555;font-size:.92em}
details{margin:.6em 0}summary{cursor:pointer;font-weight:600}
.scroll{max-height:28em;overflow:auto;display:inline-block;border:1px solid #eee}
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
    """A two-column table of names and values (values left-aligned: one value per row, not a column)."""
    rows = "".join(
        f"<tr><th>{_e(k)}</th><td>{v if isinstance(v, _Html) else _num(v)}</td></tr>" for k, v in pairs
    )
    return f"<table><tbody>{rows}</tbody></table>"


def _img(fig: Figure, alt: str) -> str:
    """The figure as an embedded PNG (the figure is not registered with pyplot: nothing to close)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    data = base64.b64encode(buf.getvalue()).decode("ascii")
    return f'<figure><img alt="{_e(alt)}" src="data:image/png;base64,{data}"></figure>'


#: Widest figure (in at 100 dpi) that fits the report's column without being scaled down.
_MAX_WIDTH_IN = 10.4


def _pose_width(n: int) -> float:
    """Width (in) of a bar figure over ``n`` poses: wider with more poses, never wider than the page."""
    return min(max(7.0, 0.16 * n + 2.0), _MAX_WIDTH_IN)


def _pose_bars(
    labels: list[str],
    before: FloatArray,
    after: FloatArray,
    flagged: set[str],
    *,
    height: float,
    ylabel: str,
    title: str,
    lines: Sequence[tuple[float, str, str, float, str]] = (),
    noun: tuple[str, str] = ("pose", "poses"),
) -> Figure:
    """Bars of a per-pose quantity before and after identification (flagged poses in red), with optional
    horizontal reference ``lines`` given as ``(y, colour, style, width, label)``; ``noun``: what the bars
    are, singular and plural (:func:`_kind_words`)."""
    n = len(labels)
    fig = Figure(figsize=(_pose_width(n), height), layout="constrained")
    ax = fig.add_subplot()
    x = np.arange(n)
    bad = np.array([s in flagged for s in labels], dtype=bool)
    ax.bar(x - 0.2, before, 0.4, color="0.7", label="before identification")
    ax.bar(x[~bad] + 0.2, after[~bad], 0.4, color="tab:blue", label="after identification")
    if bad.any():
        ax.bar(x[bad] + 0.2, after[bad], 0.4, color="tab:red", label="after, flagged as outlier")
    for y, colour, style, width, label in lines:
        ax.axhline(y, color=colour, ls=style, lw=width, label=label)
    if np.any(np.concatenate([before, after]) > 0):
        ax.set_yscale("log")
    step = max(1, math.ceil(n / 64))
    ax.set_xticks(x[::step], labels[::step], rotation=90, fontsize=7.5)
    for tick in ax.get_xticklabels():
        if tick.get_text() in flagged:
            tick.set_color("tab:red")
    ax.set_xlabel(f"{noun[0]} label (flagged {noun[1]} in red)")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, axis="y", which="both", alpha=0.3)
    fig.legend(loc="outside lower center", ncols=3, fontsize=9)
    return fig


def _pose_figure(
    labels: list[str],
    before: FloatArray,
    after: FloatArray,
    flagged: set[str],
    limit: float | None,
    noun: tuple[str, str] = ("pose", "poses"),
) -> Figure:
    lines = [(1.0, "k", "--", 0.9, "1 σ (residual = stated noise)")]
    if limit is not None:
        lines.append((limit, "tab:red", ":", 1.3, f"outlier threshold ≈ {limit:.3g} σ"))
    return _pose_bars(
        labels,
        before,
        after,
        flagged,
        height=4.6,
        ylabel="RMS standardised residual (σ, log scale)",
        title=f"Residual of each {noun[0]} before and after identification, in units of the stated noise",
        lines=lines,
        noun=noun,
    )


def _histogram_figure(rec: CalibrationRecord, after: FloatArray) -> Figure:
    noun = _kind_words(rec)
    fig = Figure(figsize=(8.0, 4.8), layout="constrained")
    ax = fig.add_subplot()
    n = after.size
    positive = after[after > 0]
    lo = min(0.1, 0.9 * float(positive.min())) if positive.size else 0.1
    hi = max(10.0, 1.1 * float(after.max())) if n else 10.0
    bins = np.geomspace(lo, hi, 41)
    ax.hist(np.clip(after, lo, hi), bins=bins.tolist(), color="tab:blue", alpha=0.7, label=f"{noun[1]} ({n})")
    rows = (rec.measurement.n_equations - len(rec.options.priors)) / max(n, 1)
    # With heights or distances (1 row each) beside poses, no one number of rows per observation.
    single = rec.measurement.n_heights + rec.measurement.n_distances in (0, n)
    if n and single and rows == int(rows) and rows >= 1:
        # Pure noise of the stated sigma: each pose's RMS is chi(k)/sqrt(k), shrunk by the fitted dof.
        k, m = int(rows), int(rows) * n
        p = rec.nonlinear.n_free if rec.nonlinear is not None else rec.identifiability.rank
        shrink = math.sqrt(max(m - p, 1) / m)
        expected = n * np.diff(chi_cdf(bins * math.sqrt(k) / shrink, k))
        ax.stairs(
            expected, bins, color="k", lw=1.4, label=f"expected for noise of the stated σ ({k} rows/pose)"
        )
    ax.axvline(1.0, color="k", ls="--", lw=0.9, label="1 σ")
    sigma0 = rec.sigma0
    if math.isfinite(sigma0) and sigma0 > 0:
        ax.axvline(float(sigma0), color="tab:orange", lw=1.3, label=f"σ0 = {sigma0:.3g} (a posteriori)")
    ax.set_xscale("log")
    ax.set_xlabel(f"RMS standardised residual of a {noun[0]} after identification (σ, log scale)")
    ax.set_ylabel(f"number of {noun[1]}")
    ax.set_title(f"Distribution of the {noun[0]} residuals after identification")
    fig.legend(loc="outside lower center", ncols=2, fontsize=9)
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
    size = min(max(5.0, 0.17 * n + 2.5), 9.0)
    fig = Figure(figsize=(size + 1.2, size), layout="constrained")
    ax = fig.add_subplot()
    cmap = matplotlib.colormaps["RdBu_r"].with_extremes(bad="0.8")
    im = ax.imshow(np.ma.masked_invalid(corr), cmap=cmap, vmin=-1.0, vmax=1.0, interpolation="nearest")
    font = max(5.0, min(8.5, 330.0 / max(n, 1)))
    ax.set_xticks(np.arange(n), names, rotation=90, fontsize=font)
    ax.set_yticks(np.arange(n), names, fontsize=font)
    ax.set_xlabel("estimated parameter")
    ax.set_ylabel("estimated parameter")
    ax.set_title("Correlation of the estimated parameters")
    fig.colorbar(im, ax=ax, shrink=0.8, label="correlation coefficient (grey: zero variance)")
    return fig


def _parameter_table(
    params: Sequence[ParameterEstimate], combinations: Mapping[str, str], held: Sequence[str] = ()
) -> str:
    """One row per parameter with its one status in words (:func:`status_text`, as ``identify`` prints it);
    the rows of parameters that were not estimated are greyed."""
    rows, classes = [], []
    for p in params:
        rows.append([p.name, p.value, p.std, p.unit, status_text(p, combinations, held)])
        classes.append("" if p.resolved_status == "identified" else "held")
    return _table(["name", "value", "std", "unit", "status"], rows, classes)


def _kind_words(rec: CalibrationRecord) -> tuple[str, str]:
    """What the record's observations are, singular and plural: ``("pose", "poses")`` for poses alone,
    ``("height", "heights")``, ``("distance", "distances")``, else ``("observation", "observations")``."""
    meas = rec.measurement
    kinds = [
        k
        for k, n in (("pose", meas.n_poses), ("height", meas.n_heights), ("distance", meas.n_distances))
        if n
    ]
    if len(kinds) == 1:
        return kinds[0], kinds[0] + "s"
    return ("pose", "poses") if not kinds else ("observation", "observations")


def _measured_text(rec: CalibrationRecord) -> str:
    """What was measured: the file's ``measured`` for poses, with the heights and distances named."""
    meas = rec.measurement
    parts: list[str] = [] if meas.measured == "none" else [meas.measured]
    parts += [k for k, n in (("heights", meas.n_heights), ("distances", meas.n_distances)) if n]
    return ", ".join(parts) or meas.measured


def _labelled(label: str) -> str:
    """An observation label as a figure names it: ``"pose 3"``, ``"height 3"`` as it is."""
    return label if label.startswith(("height", "distance")) else f"pose {label}"


def _observations(rec: CalibrationRecord) -> str:
    """``"60 poses"``, or with heights and distances ``"0 poses, 40 heights, 10 distances"``."""
    meas = rec.measurement
    text = f"{meas.n_poses} poses"
    for n, noun in ((meas.n_heights, "heights"), (meas.n_distances, "distances")):
        if n:
            text += f", {n} {noun}"
    return text


def _sigma_text(rec: CalibrationRecord) -> str:
    """The stated noise, with the heights' and distances' own when used."""
    sigma = rec.sigma
    parts = []
    if rec.measurement.measured != "none":  # poses: their position (and orientation) noise
        parts.append(f"{sigma.mm} mm" + ("" if rec.measurement.position_only else f", {sigma.deg} deg"))
    if sigma.height_mm is not None:
        parts.append(f"heights {sigma.height_mm} mm")
    if sigma.distance_mm is not None:
        parts.append(f"distances {sigma.distance_mm} mm")
    return "; ".join(parts) or f"{sigma.mm} mm, {sigma.deg} deg"


def _residual_section(res: Residuals) -> str:
    def stat(s: ResidualStatistics, name: str) -> float | None:
        value: float | None = getattr(s, name)
        return value

    rows = [
        [label, stat(res.before, k), stat(res.after, k)]
        for k, label in _RESIDUAL_ROWS.items()
        if stat(res.before, k) is not None or stat(res.after, k) is not None
    ]
    return _table(["residual", "before", "after"], rows)


def _identifiability(rec: CalibrationRecord) -> str:
    ident, opts = rec.identifiability, rec.options
    status = [p.resolved_status for p in rec.parameters]
    counts = ", ".join(f"{status.count(st)} {st}" for st in STATUSES if status.count(st))
    pairs: list[tuple[str, object]] = [
        ("rank", f"{ident.rank} of {ident.n_parameters} ({counts})"),
        (f"identified, the base ({len(ident.base)})", list(ident.base)),
        (f"absorbed ({len(ident.unidentifiable)})", list(ident.unidentifiable)),
        (
            f"held at the nominal value, weakly determined ({len(ident.poorly_determined)})",
            list(ident.poorly_determined),
        ),
        ("no effect", list(ident.no_effect)),
        ("condition number", ident.condition_number),
        ("observability index", ident.observability_index),
        ("fixed", [f"{k} = {v}" for k, v in opts.fixed.items()]),
        ("priors", [f"{k} = {v.value} ± {v.std}" for k, v in opts.priors.items()]),
        ("only", list(opts.only) if opts.only else "all"),
    ]
    out = _kv(pairs)
    nl = rec.nonlinear
    if nl is not None:
        conv = nl.convergence
        rows = [
            ("free (the identified ones)", nl.n_free),
            ("not free (absorbed, held: at their nominal value)", list(nl.held)),
            (
                "numerical rank at the solution (directions the fitted geometry separates, the ones "
                "determined worse than 1 mm / 0.1 deg included)",
                nl.numerical_rank_at_solution,
            ),
            *(
                (f"convergence: {f.name}", getattr(conv, f.name))
                for f in (dataclasses.fields(conv) if conv is not None else ())
            ),
        ]
        out += "<h3>Nonlinear fit</h3>" + _kv(rows)
    out += "<h3>Absorbed combinations</h3>"
    combos = ident.combinations
    return out + (
        _table(["base parameter", "identified combination"], combos.items()) if combos else "<p>none</p>"
    )


def _outliers(rec: CalibrationRecord) -> str:
    out = rec.outliers
    text = f"<p>mode {_e(out.mode)}, threshold {_num(out.threshold)} × typical"
    text += f", flagged poses used in the fit: {_num(out.used_in_fit)}. The residual is the statistic"
    text += " the check used (first-order fit of a forward search, or the robust fit), not the final one.</p>"
    rows = [[p.pose, p.residual_sigma, p.reason] for p in out.poses]
    return text + (_table(["pose", "residual (σ)", "reason"], rows) if rows else "<p>none flagged</p>")


def _validation(val: ValidationResult) -> str:
    if val.outcome == "not-run":
        return "<p>not run</p>"
    if val.scores is None:
        return f"<p>{_e(val.kind)} {_num(val.value)}: skipped: {_e(val.skipped_reason)}</p>"
    scores = val.scores
    pairs: list[tuple[str, object]] = [(label, getattr(scores, k)) for k, label in _VALIDATION_ROWS.items()]
    if val.poses_used is not None:
        pairs.append(("poses used", val.poses_used))
    return _kv([("kind", f"{val.kind} {_num(val.value)}"), *pairs]) + f'<p class="note">{_e(scores.note)}</p>'


def _frame(fe: FrameEstimate) -> str:
    warn = f'<div class="warning">⚠ {_e(fe.warning)}</div>' if fe.warning else ""
    rot = [f"{v:.4g}" for v in fe.base_from_tracker_rotation_deg]
    shift = [f"{v:.4g}" for v in fe.base_from_tracker_translation_mm]
    pairs: list[tuple[str, object]] = [
        ("source", fe.source),
        ("separable", list(fe.separable)),
        ("not separable", list(fe.not_separable)),
        ("base from tracker rotation vector (deg)", rot),
        ("base from tracker translation (mm)", shift),
    ]
    return warn + _kv(pairs) + _parameter_table(fe.parameters, {})


def _options(text: str) -> str:
    """Escaped text with command-line options (``--outliers``) kept whole: browsers break after hyphens."""
    return re.sub(r"(?<![\w-])(--[a-z][a-z0-9-]*)", r'<span class="opt">\1</span>', text)


def _verdict(rec: CalibrationRecord) -> str:
    """The verdict line and the list of warnings, for the top of the report."""
    verdict = rec.verdict
    warnings = list(rec.warnings or ())
    if verdict:
        cls = "ok" if verdict.startswith("ok") and not warnings else "check"
        head = f'<div class="verdict {cls}">{"✔" if cls == "ok" else "⚠"} verdict: {_e(verdict)}</div>'
    elif warnings:
        head = f'<div class="verdict check">⚠ {len(warnings)} warning(s)</div>'
    else:
        head = (
            '<div class="verdict unknown">no verdict in this file (written by a pkmcal version without '
            "sanity checks): read the residuals and the validation below</div>"
        )
    if not warnings:
        return head
    items = "".join(f"<li><code>{_e(w.code)}</code> {_options(_e(w.message))}</li>" for w in warnings)
    return head + f'<ul class="warnings">{items}</ul>'


def _date(rec: CalibrationRecord) -> tuple[str, object]:
    """``(label, value)`` of the date row: the calibration's creation time, else the report's."""
    created = rec.provenance.created
    if created:
        return "calibration created", created
    now = datetime.datetime.now(datetime.UTC).replace(microsecond=0).isoformat()
    return "report written", f"{now} (the calibration file records no creation time)"


def _robot(rec: CalibrationRecord) -> str:
    """Name, serial and the nominal geometry of the robot table recorded in the calibration (the robot
    file's own table, shown as written: these are the nominal values the errors refer to)."""
    robot = rec.robot
    if not isinstance(robot, Mapping) or not isinstance(robot.get("geometry"), Mapping):
        return "<p>No robot recorded in this file.</p>"
    pairs: list[tuple[str, object]] = [(k, robot.get(k)) for k in ("name", "serial") if robot.get(k)]
    pairs.append(("kind", robot.get("kind")))
    for key, value in robot["geometry"].items():
        unit = "mm, plate frame" if key == "tcp" else "mm"
        # As written in the file, every digit: these are the nominal values the errors refer to.
        text = ", ".join(map(str, value)) if isinstance(value, list | tuple) else str(value)
        pairs.append((f"{key} ({unit})", text))
    limits = robot.get("limits")
    if isinstance(limits, Mapping):
        pairs += [(f"{k} (limits)", v) for k, v in limits.items()]
    out = _kv(pairs)
    targets = robot.get("targets")
    if isinstance(targets, Mapping) and targets:
        rows = [
            [name, *(map(str, p) if isinstance(p, list | tuple) else [str(p)])] for name, p in targets.items()
        ]
        out += "<h3>Measurement targets (plate frame, mm)</h3>" + _table(["target", "x", "y", "z"], rows)
    return out


def _pose_mm_figure(
    labels: list[str],
    before: FloatArray,
    after: FloatArray,
    flagged: set[str],
    noun: tuple[str, str] = ("pose", "poses"),
) -> Figure:
    if noun[0] == "pose":
        ylabel = "RMS position residual (mm, log scale)"
        title = "Position residual of each pose in millimetres (RMS over the pose's measured points)"
    else:
        ylabel = "residual (mm, log scale)"
        title = (
            f"Residual of each {noun[0]} in millimetres (a height or a distance: |measured - predicted|"
            + ("; a pose: RMS over its measured points)" if noun[0] == "observation" else ")")
        )
    return _pose_bars(labels, before, after, flagged, height=4.4, ylabel=ylabel, title=title, noun=noun)


def _pose_table(
    labels: list[str], before: FloatArray, after: FloatArray, mm: tuple[FloatArray, FloatArray] | None,
    flagged: set[str], noun: tuple[str, str] = ("pose", "poses"),
) -> str:  # fmt: skip
    header = [noun[0], "before (σ)", "after (σ)"]
    if mm is not None:
        header += ["before (mm)", "after (mm)"]
    rows = []
    for k, label in enumerate(labels):
        row: list[object] = [label, float(before[k]), float(after[k])]
        if mm is not None:
            row += [float(mm[0][k]), float(mm[1][k])]
        rows.append(row)
    classes = ["flagged" if s in flagged else "" for s in labels]
    return (
        f"<details><summary>Residual of each {noun[0]} ({len(labels)} {noun[1]}; flagged {noun[1]} shaded)"
        "</summary>"
        f'<div class="scroll">{_table(header, rows, classes)}</div></details>'
    )


def _validation_points(scores: ValidationScores) -> tuple[list[str], FloatArray, FloatArray] | None:
    """Labels, achieved and predicted errors (mm) of the held-out points, when the record has any."""
    pp = scores.per_point
    if pp is None or pp.achieved_mm.size == 0:
        return None
    return list(pp.poses), pp.achieved_mm, pp.predicted_mm


#: Quantiles of ``|e| / sqrt(E|e|^2)`` for an isotropic 3-D Gaussian error ``e``: chi(3) / sqrt(3).
_CHI3_BAND = tuple(chi_ppf(p, 3) / math.sqrt(3) for p in (0.025, 0.975))


def _validation_figure(val: ValidationScores, noun: tuple[str, str] = ("pose", "poses")) -> Figure:
    """Achieved against predicted error of each held-out point, or the summary figures as bars."""
    points = _validation_points(val)
    if points is not None:
        labels, achieved, predicted = points
        fig = Figure(figsize=(7.2, 6.6), layout="constrained")
        ax = fig.add_subplot()
        shown = np.concatenate([predicted, achieved])
        shown = shown[np.isfinite(shown) & (shown > 0)]
        lo = 0.7 * float(np.min(shown)) if shown.size else 1e-3
        hi = 1.4 * max(float(np.max(shown)) if shown.size else 1.0, float(np.max(predicted)) * _CHI3_BAND[1])
        lo = min(lo, hi / 10)
        line = np.array([lo, hi])
        ax.fill_between(
            line, line * _CHI3_BAND[0], line * _CHI3_BAND[1], color="0.9",
            label="95 % of points if the error is Gaussian as predicted",
        )  # fmt: skip
        ax.plot(line, line, color="k", lw=1.0, label="achieved = predicted")
        outside = achieved > predicted * _CHI3_BAND[1]
        ax.scatter(predicted[~outside], achieved[~outside], s=14, color="tab:blue", label="held-out point")
        if outside.any():
            ax.scatter(
                predicted[outside], achieved[outside], s=22, color="tab:red",
                label=f"above the band ({int(outside.sum())} of {outside.size})",
            )  # fmt: skip
            worst = np.argsort(-(achieved / np.maximum(predicted, 1e-300)))[: min(3, int(outside.sum()))]
            for j, k in enumerate(worst):
                ax.annotate(
                    _labelled(labels[k]), (predicted[k], achieved[k]), fontsize=9, xytext=(12, -4 - 12 * j),
                    textcoords="offset points", arrowprops={"arrowstyle": "-", "color": "0.5", "lw": 0.6},
                )  # fmt: skip
        ax.set_title(f"Validation on held-out {noun[1]}: RMS achieved / predicted = {val.ratio:.3g}")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlim(lo, hi)
        ax.set_ylim(lo, hi)
        for axis in (ax.xaxis, ax.yaxis):
            # Labels at 1, 2 and 5 per decade only: the default labels the minor ticks of a short log range,
            # and they overlap.
            axis.set_major_locator(LogLocator(base=10.0, subs=(1.0, 2.0, 5.0)))
            axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
            axis.set_minor_formatter(NullFormatter())
        ax.set_xlabel("predicted error of the point (mm): noise and model uncertainty")
        ax.set_ylabel("achieved error of the point (mm)")
        ax.grid(True, which="both", alpha=0.3)
        fig.legend(loc="outside lower center", ncols=2, fontsize=9)
        return fig
    keys = (
        ("achieved_rms_mm", "achieved RMS", "tab:blue"),
        ("predicted_rms_mm", "predicted RMS", "0.45"),
        ("floor_rms_mm", "model uncertainty (floor) RMS", "0.7"),
    )
    bars = [(label, float(getattr(val, k)), c) for k, label, c in keys]
    fig = Figure(figsize=(7.0, 2.6), layout="constrained")
    ax = fig.add_subplot()
    y = np.arange(len(bars))[::-1]
    ax.barh(y, [b[1] for b in bars], color=[b[2] for b in bars])
    ax.set_yticks(y, [b[0] for b in bars])
    for yy, (_, v, _) in zip(y, bars, strict=True):
        ax.annotate(f" {v:.3g} mm", (v, yy), va="center", fontsize=9)
    ax.set_xlim(0, 1.25 * max(b[1] for b in bars))
    ax.set_xlabel("error of a held-out measured point (mm)")
    ax.set_title(f"Validation on held-out {noun[1]} (summary; this file has no per-point values)")
    ax.grid(True, axis="x", alpha=0.3)
    return fig


#: Above this, sigma0 or the validation ratio says the fit does not match the stated noise (the covariance,
#: hence the predicted TCP error after compensation, is then too optimistic).
_CONSISTENT_MAX = 1.5


def _tcp_section(rec: CalibrationRecord) -> str:
    """Figure, table and explanation of the TCP error over the workspace before and after compensation."""
    from pkmcal.identification.calibration import WORKSPACE_REPORT_POSES, calibration_workspace_error
    from pkmcal.io.calibration_file import calibration_from_dict

    try:
        calib = calibration_from_dict(write_calibration(rec))
        ws = calibration_workspace_error(calib)
    except PkmcalError as exc:
        return f"<p>Cannot compute the TCP error over the workspace from this file: {_e(exc)}</p>"
    before, after = ws.before_mm, ws.after_sd_mm
    fig = Figure(figsize=(10.4, 4.4), layout="constrained")
    axes = fig.subplots(1, 3, width_ratios=(1.0, 1.0, 1.15))
    for ax, err, name, label in (
        (axes[0], before, "before compensation", "TCP error (mm)"),
        (axes[1], after, "after compensation, predicted 1 σ", "predicted 1 σ TCP error (mm)"),
    ):
        sc = ax.scatter(ws.targets[:, 0], ws.targets[:, 1], c=err, s=10, cmap="viridis", vmin=0.0)
        ax.set_aspect("equal")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.set_title(
            f"{name}, from above\nmax {np.max(err):.3g} mm, RMS {np.sqrt(np.mean(err**2)):.3g} mm",
            fontsize=10,
        )
        fig.colorbar(sc, ax=ax, label=label, shrink=0.85, location="bottom")
    ax = axes[2]
    for err, name, color in ((before, "before", "tab:red"), (after, "after (predicted 1 σ)", "tab:green")):
        e = np.sort(np.maximum(err, 1e-6))
        ax.step(e, np.arange(1, e.size + 1) / e.size, where="post", color=color, lw=2.0, label=name)
    ax.set_xscale("log")
    ax.set_xlabel("TCP error x (mm, log scale)")
    ax.set_ylabel("fraction of targets with error ≤ x")
    ax.set_title("Both on one scale", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.22), fontsize=9)
    rows = [
        ["before compensation", float(np.sqrt(np.mean(before**2))), float(np.max(before))],
        ["after compensation (predicted 1 σ)", float(np.sqrt(np.mean(after**2))), float(np.max(after))],
    ]
    text = (
        f"<p>{WORKSPACE_REPORT_POSES} targets spread over the workspace (drawn by the robot kind's "
        "workspace sampler: for the rotary Delta joints uniform in −45…30 deg, for the linear Delta the "
        "print cylinder; within the robot's joint limits if it has them, away from singularities; the same "
        "targets in every report) "
        "with the tool of the robot file. "
        "<b>Before</b>: the distance between each target and where the robot, as this calibration "
        "identified it, puts its TCP when driven with the nominal joints of the target (no compensation). "
        "<b>After</b>: the predicted 1 σ error left after compensation (RMS of the error's length), from the "
        "covariance of the estimated parameters at the stated noise; it is the part the uncertainty of the "
        "identification leaves, not a measurement.</p>"
    )
    caveats = []
    inconsistent = []
    sigma0 = rec.sigma0
    if math.isfinite(sigma0) and sigma0 > _CONSISTENT_MAX:
        inconsistent.append(f"σ0 = {sigma0:.3g} (the residuals are {sigma0:.3g} times the stated noise)")
    scores = rec.validation.scores
    ratio = scores.ratio if scores is not None else None
    if ratio is not None and math.isfinite(ratio) and ratio > _CONSISTENT_MAX:
        inconsistent.append(
            f"held-out {_kind_words(rec)[1]} are predicted {ratio:.3g} times worse than promised"
        )
    if rec.model != "complete":  # every other model is a classical virtual-rod model
        caveats.append(
            "the classical virtual-rod model cannot represent every error of a real robot: what it cannot "
            "represent remains after compensation and is not in this prediction"
        )
    if rec.method == "first-order":
        caveats.append(
            "first-order identification: its linearisation error adds to this prediction "
            "(the nonlinear method removes it)"
        )
    if not ws.compensated:
        caveats.append(
            "the calibration refused to compensate these targets: the prediction is at nominal joints"
        )
    out = text
    if inconsistent:
        out += (
            '<div class="warning">⚠ The prediction after compensation holds only for a fit consistent with '
            f"the stated noise, and this one is not: {_e('; '.join(inconsistent))}. Expect a larger error "
            "after compensation than shown, possibly by more than these factors; resolve the warnings at the "
            "top first.</div>"
        )
    fe = rec.frame_estimate
    if fe is not None and fe.not_separable:
        out += (
            '<div class="warning">⚠ The base frame is not fully determined by these data (see the frame '
            "estimate): the identified geometry absorbs part of the tracker frame, so targets given in the "
            "base frame can be off by millimetres, far more than shown here; give a registration "
            f"({_options('--registration')}) to compensate in the base frame.</div>"
        )
    out += _img(fig, "TCP error over the workspace before and after compensation")
    out += _table(["TCP error over the workspace", "RMS (mm)", "max (mm)"], rows)
    if caveats:
        out += '<p class="note">Caveats: ' + "; ".join(_e(c) for c in caveats) + ".</p>"
    return out


def _plan_section(rec: CalibrationRecord) -> str:
    """The plan's prediction beside the calibration's own and the validation, each said for what it is."""
    p = rec.plan
    if p is None:
        return ""
    ratio = p.ratio
    rows: list[list[object]] = [
        [
            "plan, measured tool",
            p.predicted_tool_rms_mm,
            p.predicted_tool_max_mm,
            f"predicted by the plan at its poses, noise {p.sigma_mm:g} mm / {p.sigma_deg:g} deg",
        ],
        [
            "plan, all its tools",
            p.predicted_tcp_rms_mm,
            p.predicted_tcp_max_mm,
            "the same over the plan's tools",
        ],
    ]
    if p.achieved_tcp_rms_mm is not None:
        rows.append(
            [
                "this calibration, measured tool",
                p.achieved_tcp_rms_mm,
                p.achieved_tcp_max_mm,
                "predicted from its covariance at the poses measured (the section above)"
                + ("" if ratio is None else f": {ratio:.3g} times the plan's"),
            ]
        )
    sc = rec.validation.scores
    if sc is not None:
        rows.append(
            [
                "validation, held-out poses",
                sc.achieved_rms_mm,
                sc.achieved_max_mm,
                "measured residuals on poses left out of the fit (noise included): another quantity",
            ]
        )
    if p.poses_match is None:
        match = "The plan file holds no joints: only the count of poses was compared"
    else:
        detail = (
            ""
            if p.joint_mismatch is None
            else f" (largest joint difference {p.joint_mismatch:.3g} {p.joint_unit})"
        )
        match = (
            "The measured poses are the plan's" if p.poses_match else "The measured poses are NOT the plan's"
        ) + detail
    text = (
        f"<p>The measurements followed the plan <code>{_e(p.file)}</code> ({p.poses} poses, "
        f"{_e(p.measure)}). The plan predicted the TCP error left after compensation over its working "
        "region; this calibration's covariance predicts the same quantity at the poses actually measured. "
        "The validation figure is the "
        f"measured error on held-out poses, which includes the measurement noise. {_e(match)}.</p>"
    )
    return text + _table(["TCP error after compensation", "RMS (mm)", "max (mm)", "what it is"], rows)


def render_report(calibration: CalibrationRecord | Mapping[str, Any], *, title: str | None = None) -> str:
    """The HTML report of a calibration, as one self-contained document.

    Parameters
    ----------
    calibration : CalibrationRecord or dict
        A calibration record, or a calibration file's parsed JSON as ``pkmcal identify`` writes it (see
        ``docs/formats.md``), read first by :func:`pkmcal.io.calibration_file.read_calibration`.
    title : str, optional
        Title of the document; by default names the model and the method.

    Returns
    -------
    str
        The HTML document: inline CSS, figures as base64 PNG data URIs, no external resources.

    Raises
    ------
    PkmcalError
        If ``calibration`` is not a record or a dict, or is not a valid calibration file (the key named).
    """
    rec = calibration if isinstance(calibration, CalibrationRecord) else read_calibration(calibration)
    meas, prov = rec.measurement, rec.provenance
    noun = _kind_words(rec)
    title = title or f"pkmcal calibration report: {rec.model} model, {rec.method}"
    robot: Mapping[str, Any] = rec.robot or {}
    header: list[tuple[str, object]] = [_date(rec)]
    header += [(f"robot {k}", robot.get(k)) for k in ("name", "serial") if robot.get(k)]
    header += [
        ("model", rec.model),
        ("method", rec.method),
        ("measured", _measured_text(rec)),
        *([("position only", meas.position_only)] if meas.measured != "none" else []),
        ("frame", meas.frame),
        (
            "poses / equations" if noun[0] == "pose" else "measurements / equations",
            f"{_observations(rec)}, {meas.n_equations} equations",
        ),
        ("sigma (stated noise)", _sigma_text(rec)),
        ("sigma0 (a posteriori)", rec.sigma0),
        ("measurements", prov.measurements),
        *[(name, f) for name, f in (("heights", prov.heights), ("distances", prov.distances)) if f],
        ("pkmcal version", prov.pkmcal_version),
        ("command", _Html(f"<code>{_e(shlex.join(prov.command))}</code>") if prov.command else None),
    ]
    labels = list(rec.pose_labels)
    pr = rec.pose_residuals
    before, after = pr.before_sigma, pr.after_sigma
    flagged = set(rec.flagged_poses)
    parts = [f"<h1>{_e(title)}</h1>", _verdict(rec)]
    fe = rec.frame_estimate
    if fe is not None and fe.warning:
        parts.append(f'<div class="warning">⚠ frame estimate: {_e(fe.warning)}</div>')
    parts += ["<h2>Summary</h2>", _kv(header), "<h2>Robot: nominal geometry</h2>", _robot(rec)]
    parts += ["<h2>Residuals</h2>", _residual_section(rec.residuals)]
    if labels:
        mm = None if pr.before_mm is None or pr.after_mm is None else (pr.before_mm, pr.after_mm)
        if mm is not None:
            parts.append(
                _img(
                    _pose_mm_figure(labels, mm[0], mm[1], flagged, noun),
                    "position residual of each pose (mm)"
                    if noun[0] == "pose"
                    else f"residual of each {noun[0]} (mm)",
                )
            )
        else:
            parts.append(
                f'<p class="note">This file has no per-{noun[0]} residuals in millimetres; in σ units:</p>'
            )
        limit = rec.outlier_limit_sigma()
        parts.append(
            _img(_pose_figure(labels, before, after, flagged, limit, noun), f"residual of each {noun[0]}")
        )
        parts.append(_img(_histogram_figure(rec, after), f"histogram of the {noun[0]} residuals"))
        parts.append(_pose_table(labels, before, after, mm, flagged, noun))
    else:
        parts.append(f"<p>No per-{noun[0]} residuals in this file.</p>")
    parts += [
        f"<h2>Flagged {noun[1]}</h2>",
        _outliers(rec),
        "<h2>Validation</h2>",
        _validation(rec.validation),
    ]
    scores = rec.validation.scores
    if scores is not None:
        if _validation_points(scores) is None:
            parts.append('<p class="note">This file has no per-point validation values: the figure shows '
                         "the summary.</p>")  # fmt: skip
        parts.append(_img(_validation_figure(scores, noun), "validation: achieved against predicted error"))
    parts += ["<h2>TCP error over the workspace</h2>", _tcp_section(rec)]
    if rec.plan is not None:
        parts += ["<h2>Against the measurement plan</h2>", _plan_section(rec)]
    parts += [
        "<h2>Parameters</h2>",
        _parameter_table(rec.parameters, rec.identifiability.combinations, rec.identifiability.held or ()),
    ]
    parts += ["<h2>Identifiability</h2>", _identifiability(rec), "<h2>Correlation of the estimates</h2>"]
    cov = rec.covariance
    if cov.parameters:
        names = list(cov.parameters)
        parts.append(_img(_correlation_figure(names, correlation_matrix(cov.matrix)), "correlation matrix"))
    else:
        parts.append("<p>No parameter estimated.</p>")
    if fe is not None:
        parts += ["<h2>Frame estimate</h2>", _frame(fe)]
    if rec.bed is not None:
        parts += [
            "<h2>Bed plane</h2>",
            f"<p>The surface the heights touched: <code>{_e(rec.bed.surface)}</code>.</p>",
            _parameter_table(rec.bed.parameters, rec.identifiability.combinations),
        ]
    body = "\n".join(parts)
    return (
        f'<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n<title>{_e(title)}</title>\n'
        f"<style>{_CSS}</style>\n</head>\n<body>\n{body}\n</body>\n</html>\n"
    )


def write_report(calibration: CalibrationRecord | Mapping[str, Any], path: Path) -> None:
    """Render :func:`render_report` of ``calibration`` and write it to ``path`` atomically.

    Parameters
    ----------
    calibration : CalibrationRecord or dict
        A calibration record, or a calibration file's parsed JSON as ``pkmcal identify`` writes it.
    path : Path
        The HTML file to write (its folder must exist); left untouched if rendering fails.
    """
    text = render_report(calibration)

    def write(fh: IO[str]) -> None:
        fh.write(text)

    write_with(Path(path), write)
