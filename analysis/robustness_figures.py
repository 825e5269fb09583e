"""Figures of a sampled study's robustness: ECDFs of a metric per group, and the metric
against each sampled field.

* :func:`plot_ecdf`: the empirical CDF of one metric over the scenarios with status ok,
  one step line per value of ``by``, the share that diverged or failed in the legend;
* :func:`plot_scatter`: one panel per sampled field, the metric against the drawn value,
  coloured by ``by``; diverged scenarios as red crosses at their metric (computed up to
  the divergence), failed ones as black triangles at the panel's bottom edge;
* :func:`write_robustness`: both figures for each metric plus ``robustness.csv`` and
  ``robustness.md`` (:func:`fptmpc.analysis.robustness.robustness_table`) into a folder.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from fptmpc.analysis.design import sample_design
from fptmpc.analysis.reader import Study
from fptmpc.analysis.robustness import (
    default_metrics,
    group_rows,
    robustness_markdown,
    robustness_table,
)
from fptmpc.analysis.tables import column_unit, metric_unit

__all__ = ["plot_ecdf", "plot_scatter", "write_robustness"]


def _label(by: str | None, value) -> str:
    return "all scenarios" if by is None else f"{by} = {value}"


def _status(study: Study) -> np.ndarray:
    return np.asarray([str(s) for s in study.column("status")])


def plot_ecdf(study: Study, metric: str, by: str | None = None) -> Figure:
    """ECDF of ``metric`` (status ok) per value of ``by``; returns the Figure."""
    y_all = study.metric_column(metric).astype(np.float64)
    status = _status(study)
    fig = Figure(figsize=(6.0, 4.0), layout="constrained")
    ax = fig.subplots()
    for value, rows in group_rows(study, by):
        st = status[rows]
        y = np.sort(y_all[rows][(st == "ok") & np.isfinite(y_all[rows])])
        bad = int(((st == "diverged") | (st == "failed")).sum())
        done = int((st != "pending").sum())
        label = f"{_label(by, value)} ({bad}/{done} diverged or failed)"
        if y.size:
            ax.step(y, np.arange(1, y.size + 1) / done, where="post", label=label)
        else:
            ax.plot([], [], label=label)
    unit = metric_unit(study, metric)
    ax.set_xlabel(f"{metric} [{unit}]" if unit else metric)
    ax.set_ylabel("fraction of finished scenarios ≤ x (ok only)")
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    fig.suptitle(f"ECDF of {metric}, study {study.name!r}", fontsize=10)
    return fig


def plot_scatter(study: Study, metric: str, by: str | None = None,
                 ncols: int = 3) -> Figure:
    """``metric`` against each sampled field (one panel each) coloured by ``by``;
    ValueError for a study without a [sample] table."""
    design = sample_design(study)
    if design is None or not design.fields:
        raise ValueError(f"{study.path}: no [sample] table, so no sampled fields to plot "
                         f"against")
    fields = list(design.fields)
    ncols = max(1, min(ncols, len(fields)))
    nrows = -(-len(fields) // ncols)
    fig = Figure(figsize=(3.6 * ncols, 3.0 * nrows + 0.6), layout="constrained")
    panels = np.atleast_1d(fig.subplots(nrows, ncols, squeeze=False).ravel())
    for ax in panels[len(fields):]:
        ax.set_visible(False)
    y_all = study.metric_column(metric).astype(np.float64)
    status = _status(study)
    groups = group_rows(study, by)
    unit = metric_unit(study, metric)
    for ax, key in zip(panels, fields, strict=False):
        col = design.columns[key]
        x_all = np.asarray(study.column(col))
        numeric = np.issubdtype(x_all.dtype, np.number)
        if not numeric:  # a choice of text values: its position in values
            values = list(design.fields[key].get("values", []))
            x_all = np.asarray([values.index(v) if v in values else np.nan for v in x_all],
                               dtype=np.float64)
            ax.set_xticks(range(len(values)), [str(v) for v in values], fontsize=7)
        ok_y = y_all[(status == "ok") & np.isfinite(y_all)]
        bottom = float(np.min(ok_y)) if ok_y.size else 0.0
        for g, (value, rows) in enumerate(groups):
            st = status[rows]
            x, y = x_all[rows].astype(np.float64), y_all[rows]
            ok = st == "ok"
            ax.scatter(x[ok], y[ok], s=6, alpha=0.6, color=f"C{g % 10}",
                       label=_label(by, value) if ax is panels[0] else None)
            div = st == "diverged"
            if div.any():
                ax.scatter(x[div], y[div], s=14, marker="x", color="red",
                           label="diverged" if ax is panels[0] and g == 0 else None)
            fail = st == "failed"
            if fail.any():
                ax.scatter(x[fail], np.full(int(fail.sum()), bottom), s=14, marker="v",
                           color="black",
                           label="failed" if ax is panels[0] and g == 0 else None)
        cu = column_unit(study, col)
        ax.set_xlabel(f"{key} [{cu}]" if cu else key, fontsize=8)
        ax.set_ylabel(f"{metric} [{unit}]" if unit else metric, fontsize=8)
        ax.grid(alpha=0.3)
    if len(groups) > 1 or any((status == s).any() for s in ("diverged", "failed")):
        fig.legend(loc="outside lower center", ncols=min(4, len(groups) + 2), fontsize=7)
    fig.suptitle(f"{metric} against the sampled fields, study {study.name!r}", fontsize=10)
    return fig


def write_robustness(study: Study, out_dir: str | Path, by: str | None = None,
                     metrics: list[str] | None = None,
                     formats: tuple[str, ...] = ("png",), dpi: int = 110) -> list[Path]:
    """Write robustness.csv, robustness.md, and ``ecdf_<metric>.<fmt>`` and (for a
    sampled study) ``scatter_<metric>.<fmt>`` per metric into ``out_dir``; returns the
    paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    metrics = metrics or default_metrics(study)
    df = robustness_table(study, by, metrics)
    paths = [out / "robustness.csv", out / "robustness.md"]
    df.to_csv(paths[0])
    paths[1].write_text(robustness_markdown(df))
    sampled = sample_design(study) is not None
    for m in metrics:
        figs = [("ecdf", plot_ecdf(study, m, by))]
        if sampled:
            figs.append(("scatter", plot_scatter(study, m, by)))
        for kind, fig in figs:
            for ext in formats:
                path = out / f"{kind}_{m}.{ext}"
                fig.savefig(path, dpi=dpi)
                paths.append(path)
    return paths
