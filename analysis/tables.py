"""Study summaries for any grid: the scenario table (CSV, Markdown) and
small-multiple plots of every metric across the grid axes.

All values come from ``/scenarios`` of the study file (parameters, status,
metrics); nothing is recomputed.
"""

from __future__ import annotations

import csv
import itertools
import math
import textwrap
import warnings
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from fptmpc.analysis.reader import Study

__all__ = [
    "summary_columns",
    "summary_rows",
    "write_summary_csv",
    "summary_markdown",
    "plot_metric_grid",
    "write_summary",
    "METRIC_UNITS",
    "figure_metrics",
    "metric_title",
    "TIMING_METRICS",
    "MAX_LEGEND_LINES",
]

#: units of the metrics of engine/result.py METRIC_NAMES (docs/hdf5-schema.md)
METRIC_UNITS = {
    "rms_realized_nominal": "m",
    "rms_optimized_nominal": "m",
    "rms_realized_optimized": "m",
    "max_abs_realized_nominal": "m",
    "max_abs_optimized_nominal": "m",
    "max_abs_realized_optimized": "m",
    "max_abs_force": "N",
    "rms_force": "N",
    "final_grad_norm_median": "–",
    "final_grad_norm_max": "–",
    "constraint_residual_max": "m",
    "wall_time_s": "s",
}


def summary_columns(study: Study) -> list[str]:
    """Column order of the summary: name, status, the varying parameters (grid
    axes first), the metrics, then reason/diverged_step/id, then every constant
    parameter."""
    varying = [p for p in study.varying_params() if p != "name"]
    head = ["name", "status"] + varying + [f"metrics/{m}" for m in study.metric_names]
    tail = [c for c in ("reason", "diverged_step", "wall_time_s", "id") if c in
            study.file["scenarios"]]
    rest = [p for p in study.param_names if p not in head and p not in tail and p != "name"]
    return head + tail + rest


def summary_rows(study: Study, columns: list[str] | None = None) -> list[list[Any]]:
    """One list of plain Python values per scenario, in ``columns`` order."""
    columns = columns or summary_columns(study)
    cols = [study.column(c) for c in columns]
    return [[_plain(col[i]) for col in cols] for i in range(len(study))]


def _plain(v: Any) -> Any:
    if isinstance(v, bytes):
        return v.decode()
    if isinstance(v, np.generic):
        return v.item()
    return v


def write_summary_csv(study: Study, path: str | Path) -> Path:
    """Every scenario's parameters (all of them, varying axes first) and metrics as
    CSV (comma separated, header row, floats with full precision, NaN as "nan").
    Metric columns carry the metric's name (``metrics/<name>`` where it clashes
    with a table column, i.e. ``metrics/wall_time_s``); units: METRIC_UNITS."""
    path = Path(path)
    columns = summary_columns(study)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([c[len("metrics/"):] if c.startswith("metrics/")
                    and c[len("metrics/"):] not in columns else c for c in columns])
        for row in summary_rows(study, columns):
            w.writerow([repr(v) if isinstance(v, float) else v for v in row])
    return path


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        if math.isnan(v):
            return "–"
        return f"{v:.4g}"
    text = str(v)
    return text.replace("|", "\\|").replace("\n", " ")


def metric_unit(study: Study | None, metric: str) -> str:
    """Unit of ``metric`` as the file stores it (the plant's units: rad for a pendulum),
    else the Duffing default of METRIC_UNITS."""
    if study is not None:
        try:
            unit = study.units(f"metrics/{metric}")
        except (ValueError, KeyError):
            unit = ""
        if unit:
            return "–" if unit == "1" else unit
    return METRIC_UNITS.get(metric, "")


def column_unit(study: Study | None, column: str) -> str:
    """Unit of a table column as the file stores it ("" for text, flags, counts and
    dimensionless columns)."""
    if column.startswith("metrics/"):
        unit = metric_unit(study, column[len("metrics/"):])
        return "" if unit == "–" else unit
    if study is None:
        return ""
    try:
        unit = study.units(column)
    except (ValueError, KeyError):
        return ""
    return "" if unit in ("1", "–") else unit


def _header(column: str, study: Study | None = None) -> str:
    """Column title with its unit; metrics lose their ``metrics/`` prefix."""
    name = column[len("metrics/"):] if column.startswith("metrics/") else column
    unit = column_unit(study, column)
    return f"{name} [{unit}]" if unit else name


def summary_markdown(study: Study, max_rows: int | None = None) -> str:
    """Markdown summary: a table with name, status, the varying parameters and the
    metrics of every scenario (4 significant digits), a status count, and the
    constant parameters listed once below."""
    varying = [p for p in study.varying_params() if p != "name"]
    columns = ["name", "status"] + varying + [f"metrics/{m}" for m in study.metric_names]
    rows = summary_rows(study, columns)
    status = [str(s) for s in study.column("status")]
    counts = {s: status.count(s) for s in dict.fromkeys(status)}
    title = study.name or "study"
    lines = [f"## Summary of study `{title}`", "",
             f"{len(study)} scenarios: " + ", ".join(f"{n} {s}" for s, n in counts.items())
             + f"; grid axes: {', '.join(f'`{a}`' for a in study.axes) or 'none'}.", ""]
    lines.append("| " + " | ".join(_header(c, study) for c in columns) + " |")
    lines.append("|" + "|".join("---" if i < 2 else "---:" for i in range(len(columns))) + "|")
    shown = rows if max_rows is None else rows[:max_rows]
    for row in shown:
        lines.append("| " + " | ".join(_fmt(v) for v in row) + " |")
    if len(shown) < len(rows):
        lines.append(f"\n… {len(rows) - len(shown)} more rows in the CSV.")
    failed = [(r[0], str(study.column("reason")[i])) for i, r in enumerate(rows)
              if status[i] in ("diverged", "failed")]
    if failed:
        lines += ["", "Diverged or failed scenarios:", ""]
        lines += [f"- `{n}`: {reason or '(no reason recorded)'}" for n, reason in failed]
    const = [p for p in study.param_names if p not in varying and p != "name"]
    if const and len(study):
        lines += ["", "Parameters common to every scenario: "
                  + ", ".join(f"`{p}` = {_fmt(_plain(study.column(p)[0]))}"
                              + (f" {u}" if (u := column_unit(study, p)) else "")
                              for p in const)
                  + "."]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------- plots
def _is_numeric(col: np.ndarray) -> bool:
    return col.dtype.kind in "iuf"


def _axis_values(col: np.ndarray) -> list[Any]:
    vals = list(dict.fromkeys(_plain(v) for v in col))
    try:
        return sorted(vals)
    except TypeError:
        return vals


#: metrics the study figure leaves out by default: timings of the machine, not results
TIMING_METRICS = ("wall_time_s",)
#: more lines than this get a colour scale instead of legend entries
MAX_LEGEND_LINES = 10
_DIVERGED = dict(marker="X", color="tab:red", s=46, edgecolors="k", linewidths=0.5, zorder=5)
_FAILED = dict(marker="v", color="k", s=34, zorder=5, clip_on=False)
DIVERGED_LABEL = "diverged (metrics up to the divergence)"
FAILED_LABEL = "failed (no metrics; drawn at the bottom)"


def figure_metrics(study: Study) -> tuple[list[str], list[str]]:
    """The metrics the study figure draws by default and notes on those it leaves out:
    timings (``wall_time_s``, in summary.csv) and metrics with one value in every finished
    scenario (e.g. a saturation share of 0 without actuator limits)."""
    shown, timing, constant = [], [], []
    for m in study.metric_names:
        if "[" in m:  # d > 1: per-coordinate copies stay in the table, not the figure
            continue
        v = study.metric_column(m).astype(float)
        v = v[np.isfinite(v)]
        if m in TIMING_METRICS:
            timing.append(m)
        elif v.size > 1 and float(v.max()) == float(v.min()):
            constant.append(f"{m} = {_fmt(float(v[0]))}")
        else:
            shown.append(m)
    notes = []
    if timing:
        notes.append(f"not drawn: {', '.join(timing)} (timing; in summary.csv)")
    if constant:
        notes.append(f"the same in every finished scenario: {', '.join(constant)}")
    return shown, notes


def metric_title(study: Study | None, metric: str) -> str:
    """Readable name of a metric with its unit ("RMS of the applied force [N]"): the
    file's ``long_name`` attribute, else the metric's name."""
    name = metric
    if study is not None:
        ds = study.file["scenarios/metrics"].get(metric)
        if ds is not None and "long_name" in ds.attrs:
            raw = ds.attrs["long_name"]
            name = raw.decode() if isinstance(raw, bytes) else str(raw)
    if name == metric:
        from fptmpc.store.format import METRIC_META

        name = METRIC_META.get(metric, ("", metric))[1]
    unit = metric_unit(study, metric)
    return f"{name} [{unit}]" if unit and unit != "–" else name


def _status_masks(study: Study) -> dict[str, np.ndarray]:
    status = np.array([str(s) for s in study.column("status")])
    return {s: status == s for s in ("ok", "diverged", "failed")}


def _mark_status(ax, xs: np.ndarray, y: np.ndarray, masks: dict[str, np.ndarray]) -> None:
    """Diverged scenarios as red crosses at their metric (at the bottom edge if it is
    NaN), failed ones as black triangles at the bottom edge; gids name the status."""
    from matplotlib.transforms import blended_transform_factory

    edge = blended_transform_factory(ax.transData, ax.transAxes)
    div = masks["diverged"]
    finite = np.isfinite(y)
    if (div & finite).any():
        ax.scatter(xs[div & finite], y[div & finite], gid="diverged", **_DIVERGED)
    if (div & ~finite).any():
        ax.scatter(xs[div & ~finite], np.full((div & ~finite).sum(), 0.03), transform=edge,
                   gid="diverged", **{**_DIVERGED, "clip_on": False})
    fail = masks["failed"]
    if fail.any():
        ax.scatter(xs[fail], np.full(fail.sum(), 0.03), transform=edge, gid="failed",
                   **_FAILED)


def plot_metric_grid(study: Study, metrics: list[str] | None = None, *,
                     x_axis: str | None = None, line_axis: str | None = None,
                     ncols: int = 4, max_lines: int = 12) -> tuple[Figure, np.ndarray]:
    """Small multiples: one panel per metric, x = one grid axis, one line per value
    combination of the other axes (or, with more than ``max_lines`` combinations,
    one line per value of ``line_axis`` showing the median over the remaining
    axes with a min–max band).  Lines and bands use the scenarios with status ok only;
    diverged scenarios are red crosses at their metrics (computed up to the divergence),
    failed ones black triangles at the panel's bottom edge, each with a legend entry.
    More than MAX_LEGEND_LINES lines get a colour scale (colorbar) instead of legend
    entries.  A study without axes plots the metrics against the scenario index.

    ``metrics=None`` draws :func:`figure_metrics` (no timing, no constant metric; the
    figure notes what it left out).  Panel titles are the metric's name with its unit
    (:func:`metric_title`); each panel's ``get_gid()`` is its metric.  Returns
    ``(fig, axes)``.
    """
    notes: list[str] = []
    if metrics is None:
        metrics, notes = figure_metrics(study)
        if not metrics:  # every metric constant or timing: draw them anyway
            metrics = [m for m in study.metric_names
                       if m not in TIMING_METRICS and "[" not in m] or \
                study.metric_names
    for m in metrics:
        if m not in study.metric_names:
            raise ValueError(f"metric {m!r} not in the study; metrics: "
                             f"{', '.join(study.metric_names)}")
    axes_names = [p for p in study.varying_params() if p != "name"]
    if x_axis is not None and x_axis not in axes_names:
        raise ValueError(f"x_axis={x_axis!r}: not a varying parameter; choose from "
                         f"{', '.join(axes_names) or '(none)'}")
    if line_axis is not None and (line_axis not in axes_names or line_axis == x_axis):
        raise ValueError(f"line_axis={line_axis!r}: must be a varying parameter other than "
                         f"the x axis; choose from {', '.join(axes_names)}")
    masks = _status_masks(study)
    ok = masks["ok"]
    n = len(metrics)
    ncols = max(1, min(ncols, n))
    nrows = math.ceil(n / ncols)
    fig = Figure(figsize=(3.3 * ncols, 2.7 * nrows + 1.1), layout="constrained")
    panels = np.atleast_1d(fig.subplots(nrows, ncols, squeeze=False).ravel())
    for ax in panels[n:]:
        ax.set_visible(False)

    if not axes_names:
        idx = np.arange(len(study), dtype=float)
        for ax, m in zip(panels, metrics, strict=False):
            y = study.metric_column(m).astype(float)
            ax.plot(idx, np.where(ok, y, np.nan), marker="o", lw=1.0, label="ok")
            _mark_status(ax, idx, y, masks)
            _style_panel(ax, m, y, "scenario index", study)
        _finish(fig, panels[:n], [], None, None, masks, notes,
                f"Metrics of study {study.name!r} per scenario")
        return fig, panels[:n]

    x_axis = x_axis or max(axes_names, key=lambda a: len(_axis_values(study.column(a))))
    others = [a for a in axes_names if a != x_axis]
    xcol = study.column(x_axis)
    xvals = _axis_values(xcol)
    # few values (a typical grid axis, often log-spaced): evenly spaced categories
    numeric_x = _is_numeric(xcol) and len(xvals) > 8
    xpos = {v: (v if numeric_x else i) for i, v in enumerate(xvals)}
    x_of_row = np.full(len(study), np.nan)
    for v in xvals:
        x_of_row[_eq(xcol, v)] = xpos[v]
    short = _short_names(axes_names)
    # only the combinations some scenario has (named scenarios need not span a product)
    cols = [study.column(a) for a in others]
    present = [c for c in itertools.product(*(_axis_values(col) for col in cols))
               if np.logical_and.reduce([_eq(col, v) for col, v in zip(cols, c, strict=True)]
                                        + [np.ones(len(study), bool)]).any()]
    combos = present or [()]
    aggregate = len(combos) > max_lines
    if aggregate:
        line_axis = line_axis or (others[0] if others else None)
        groups = _axis_values(study.column(line_axis)) if line_axis else [None]
    else:
        groups = combos
    scale = _line_colours(groups, study.column(line_axis) if aggregate and line_axis else None)
    for ax, m in zip(panels, metrics, strict=False):
        y = study.metric_column(m).astype(float)
        y_ok = np.where(ok, y, np.nan)
        for gi, key in enumerate(groups):
            if aggregate:
                mask = (np.ones(len(study), bool) if line_axis is None
                        else _eq(study.column(line_axis), key))
                label = f"{short[line_axis]} = {_fmt(key)}" if line_axis else "all"
            else:
                mask = np.ones(len(study), bool)
                for a, v in zip(others, key, strict=True):
                    mask &= _eq(study.column(a), v)
                label = ", ".join(f"{short[a]} = {_fmt(v)}"
                                  for a, v in zip(others, key, strict=True))
            xs, ys, lo, hi = [], [], [], []
            for xv in xvals:
                sel = mask & _eq(xcol, xv)
                vals = y_ok[sel]
                vals = vals[np.isfinite(vals)]
                xs.append(xpos[xv])
                if vals.size:
                    ys.append(float(np.median(vals)) if aggregate else float(vals[0]))
                    lo.append(float(vals.min()))
                    hi.append(float(vals.max()))
                else:
                    ys.append(np.nan)
                    lo.append(np.nan)
                    hi.append(np.nan)
            color = scale["colors"][gi]
            ax.plot(xs, ys, marker="o", ms=4, lw=1.2, color=color, label=label or "all")
            if aggregate:
                ax.fill_between(xs, lo, hi, color=color, alpha=0.15, lw=0)
        _mark_status(ax, x_of_row, y, masks)
        _style_panel(ax, m, y, _with_unit(x_axis, study), study)
        if not numeric_x:
            ax.set_xticks(range(len(xvals)), [_fmt(v) for v in xvals])
            ax.set_xlim(-0.3, len(xvals) - 0.7)
    title = (f"median (band: min–max) over {', '.join(a for a in others if a != line_axis)}"
             if aggregate and len(others) > 1 else None)
    what = (_with_unit(line_axis, study) if aggregate and line_axis else
            ", ".join(short[a] for a in others))
    _finish(fig, panels[:n], groups, scale, what, masks, notes,
            f"Metrics of study {study.name!r} across its grid axes (x = {x_axis})",
            legend_title=title)
    return fig, panels[:n]


def _line_colours(groups: list[Any], column: np.ndarray | None) -> dict[str, Any]:
    """Colours of the lines: tab10 up to MAX_LEGEND_LINES lines, else viridis by value
    (numeric line axis) or by position, with the norm and ticks of its colour scale."""
    from matplotlib import colors

    k = len(groups)
    if k <= MAX_LEGEND_LINES:
        cmap = _cmap("tab10")
        return {"colors": [cmap(i % cmap.N) for i in range(k)], "legend": True}
    cmap = _cmap("viridis")
    numeric = column is not None and _is_numeric(column) and all(
        isinstance(g, (int, float)) for g in groups)
    if numeric:
        vals = np.array(groups, dtype=float)
        norm = colors.Normalize(float(vals.min()), float(vals.max()))
        return {"colors": [cmap(norm(v)) for v in vals], "legend": False, "norm": norm,
                "cmap": cmap, "ticks": None, "labels": None}
    norm = colors.BoundaryNorm(np.arange(-0.5, k + 0.5), cmap.N)
    step = max(1, math.ceil(k / 12))
    ticks = list(range(0, k, step))
    labels = [", ".join(_fmt(v) for v in g) if isinstance(g, tuple) else _fmt(g)
              for g in (groups[t] for t in ticks)]
    return {"colors": [cmap(norm(i)) for i in range(k)], "legend": False, "norm": norm,
            "cmap": cmap, "ticks": ticks, "labels": labels}


def _finish(fig: Figure, panels: np.ndarray, groups: list[Any], scale: dict | None,
            what: str | None, masks: dict[str, np.ndarray], notes: list[str], title: str,
            legend_title: str | None = None) -> None:
    """Legend (at most MAX_LEGEND_LINES lines plus the status entries), the colour scale
    of many lines, the title and the notes on what the figure leaves out."""
    from matplotlib.cm import ScalarMappable
    from matplotlib.lines import Line2D

    handles, labels = [], []
    if groups and scale is not None and scale["legend"]:
        handles, labels = panels[0].get_legend_handles_labels()
        handles, labels = handles[:len(groups)], labels[:len(groups)]
    elif scale is not None and not scale["legend"]:
        sm = ScalarMappable(norm=scale["norm"], cmap=scale["cmap"])
        cbar = fig.colorbar(sm, ax=list(panels), location="right", shrink=0.9, pad=0.01,
                            ticks=scale["ticks"])
        if scale["labels"] is not None:
            cbar.ax.set_yticklabels(scale["labels"], fontsize=7)
        cbar.set_label(f"line colour: {what}" + (" (median over the rest)" if legend_title
                                                 else ""), fontsize=8)
    n_div, n_fail = int(masks["diverged"].sum()), int(masks["failed"].sum())
    if n_div:
        handles.append(Line2D([], [], ls="none", marker=_DIVERGED["marker"],
                              color=_DIVERGED["color"], markeredgecolor="k", ms=7))
        labels.append(f"{n_div} {DIVERGED_LABEL}")
    if n_fail:
        handles.append(Line2D([], [], ls="none", marker=_FAILED["marker"], color="k", ms=6))
        labels.append(f"{n_fail} {FAILED_LABEL}")
    if labels:
        width = max(len(lb) for lb in labels)  # characters; ~6 px each at fontsize 8
        ncols = int(max(1, min(len(labels), (fig.get_figwidth() * 100) // (width * 6 + 40))))
        fig.legend(handles, labels, loc="outside lower center", ncols=ncols,
                   fontsize=8, title=legend_title if scale is None or scale["legend"] else None,
                   title_fontsize=8)
    lines = [title]
    if n_div or n_fail:
        counts = " and ".join(f"{k} {s}" for k, s in ((n_div, "diverged"), (n_fail, "failed"))
                              if k)
        pending = len(masks["ok"]) - int(sum(m.sum() for m in masks.values()))
        lines.append(f"{counts} of {len(masks['ok'])} scenarios"
                     + (f" ({pending} pending)" if pending else "")
                     + ": lines and bands use the ok scenarios only")
    width = max(60, int(fig.get_figwidth() * 72 / (9 * 0.55)))
    lines += [textwrap.fill(note, width) for note in notes]
    fig.suptitle("\n".join(lines), fontsize=10)


def _with_unit(path: str, study: Study) -> str:
    """``exact.params.c [1/s]``: an axis label with the parameter column's unit."""
    try:
        unit = study.units(path)
    except (KeyError, ValueError):
        unit = ""
    return f"{path} [{unit}]" if unit and unit != "1" else path


def _short_names(paths: list[str]) -> dict[str, str]:
    """Last component of each dotted path ("cost.A_x" -> "A_x") where unambiguous."""
    last = [p.rsplit(".", 1)[-1] for p in paths]
    return {p: (s if last.count(s) == 1 else p) for p, s in zip(paths, last, strict=True)}


def _eq(col: np.ndarray, value: Any) -> np.ndarray:
    if _is_numeric(col) and isinstance(value, (int, float)) and not isinstance(value, bool):
        return np.isclose(col.astype(float), float(value), rtol=1e-12, atol=0.0)
    return np.array([_plain(v) == value for v in col], dtype=bool)


def _style_panel(ax, metric: str, values: np.ndarray, xlabel: str,
                 study: Study | None = None) -> None:
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size and (v > 0).all() and v.max() / v.min() > 30:
        ax.set_yscale("log")
    unit = metric_unit(study, metric)
    unit = "" if unit == "–" else unit
    ax.set_gid(metric)
    ax.set_title(textwrap.fill(metric_title(study, metric), 40), fontsize=8.5)
    ax.set_ylabel(f"{metric} [{unit}]" if unit else metric, fontsize=7)
    ax.set_xlabel(xlabel, fontsize=8)
    ax.tick_params(labelsize=7)
    ax.grid(True, lw=0.4, alpha=0.5)
    if not v.size:
        ax.text(0.5, 0.5, "no finished scenarios", ha="center", va="center",
                transform=ax.transAxes, color="0.4", fontsize=8)


def _cmap(name: str):
    import matplotlib

    return matplotlib.colormaps[name]


def write_summary(study: Study, out_dir: str | Path, *, formats: tuple[str, ...] = ("png", "pdf"),
                  dpi: int = 110) -> list[Path]:
    """Write ``summary.csv``, ``summary.md`` and ``summary_metrics.<fmt>`` into
    ``out_dir``; returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [write_summary_csv(study, out / "summary.csv")]
    md = out / "summary.md"
    md.write_text(summary_markdown(study))
    paths.append(md)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # log axes on constant data
        fig, _ = plot_metric_grid(study)
        for ext in formats:
            p = out / f"summary_metrics.{ext}"
            fig.savefig(p, dpi=dpi)
            paths.append(p)
    return paths
