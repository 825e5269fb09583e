"""Study summaries for any grid: the scenario table (CSV, Markdown) and
small-multiple plots of every metric across the grid axes.

All values come from ``/scenarios`` of the study file (parameters, status,
metrics); nothing is recomputed.
"""

from __future__ import annotations

import csv
import itertools
import math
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


def plot_metric_grid(study: Study, metrics: list[str] | None = None, *,
                     x_axis: str | None = None, line_axis: str | None = None,
                     ncols: int = 4, max_lines: int = 12) -> tuple[Figure, np.ndarray]:
    """Small multiples: one panel per metric, x = one grid axis, one line per value
    combination of the other axes (or, with more than ``max_lines`` combinations,
    one line per value of ``line_axis`` showing the median over the remaining
    axes with a min–max band).  Only scenarios with status ok or diverged carry
    metrics; missing values leave gaps.  A study without axes plots the metrics
    against the scenario index.  Returns ``(fig, axes)``; the panel of metric
    ``m`` has title ``m``.
    """
    metrics = metrics or study.metric_names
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
    n = len(metrics)
    ncols = max(1, min(ncols, n))
    nrows = math.ceil(n / ncols)
    fig = Figure(figsize=(3.3 * ncols, 2.7 * nrows + 0.9), layout="constrained")
    panels = np.atleast_1d(fig.subplots(nrows, ncols, squeeze=False).ravel())
    for ax in panels[n:]:
        ax.set_visible(False)

    if not axes_names:
        idx = np.arange(len(study))
        for ax, m in zip(panels, metrics, strict=False):
            ax.plot(idx, study.metric_column(m), marker="o", lw=1.0)
            _style_panel(ax, m, study.metric_column(m), "scenario index", study)
        fig.suptitle(f"Metrics of study {study.name!r} per scenario", fontsize=11)
        return fig, panels[:n]

    x_axis = x_axis or max(axes_names, key=lambda a: len(_axis_values(study.column(a))))
    others = [a for a in axes_names if a != x_axis]
    xcol = study.column(x_axis)
    xvals = _axis_values(xcol)
    # few values (a typical grid axis, often log-spaced): evenly spaced categories
    numeric_x = _is_numeric(xcol) and len(xvals) > 8
    xpos = {v: (v if numeric_x else i) for i, v in enumerate(xvals)}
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
    cmap = _cmap("tab10" if len(groups) <= 10 else "viridis")
    for ax, m in zip(panels, metrics, strict=False):
        y = study.metric_column(m).astype(float)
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
                vals = y[sel]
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
            color = cmap(gi % cmap.N if len(groups) <= 10 else gi / max(len(groups) - 1, 1))
            ax.plot(xs, ys, marker="o", ms=4, lw=1.2, color=color, label=label or "all")
            if aggregate:
                ax.fill_between(xs, lo, hi, color=color, alpha=0.15, lw=0)
        _style_panel(ax, m, y, _with_unit(x_axis, study), study)
        if not numeric_x:
            ax.set_xticks(range(len(xvals)), [_fmt(v) for v in xvals])
            ax.set_xlim(-0.3, len(xvals) - 0.7)
    handles, labels = panels[0].get_legend_handles_labels()
    if labels:
        title = (f"median (band: min–max) over {', '.join(a for a in others if a != line_axis)}"
                 if aggregate and len(others) > 1 else None)
        width = max(len(lb) for lb in labels)  # characters; ~6 px each at fontsize 8
        ncols = int(max(1, min(len(labels), (fig.get_figwidth() * 100) // (width * 6 + 40))))
        fig.legend(handles, labels, loc="outside lower center", ncols=ncols,
                   fontsize=8, title=title, title_fontsize=8)
    fig.suptitle(f"Metrics of study {study.name!r} across its grid axes "
                 f"(x = {x_axis})", fontsize=11)
    return fig, panels[:n]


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
    ax.set_title(metric, fontsize=9)
    ax.set_ylabel(f"[{unit}]" if unit else "", fontsize=8)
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
