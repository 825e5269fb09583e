"""Robustness of a sampled study: per group of one axis, the spread of each metric and how
often the closed loop diverged or failed.

:func:`robustness_table` gives one row per value of the chosen axis ``by`` (a grid axis
such as ``controller.A``; None: the whole study as one group) with

* ``n`` (scenarios of the group), ``ok``, ``diverged``, ``failed``, ``pending``;
* ``diverged_frac`` with its Wilson 95 % interval ``diverged_lo``/``diverged_hi``, the same
  for ``failed`` and for ``not_ok`` (diverged or failed), fractions of the finished
  scenarios (ok + diverged + failed);
* per metric the quantiles ``<metric>:q05``, ``:q25``, ``:q50``, ``:q75``, ``:q95`` over
  the group's scenarios with status ``ok`` (a diverged scenario's metrics cover the run up
  to the divergence only, so they are counted in ``diverged_frac`` instead).

Figures of the same groups: :mod:`fptmpc.analysis.robustness_figures`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from fptmpc.analysis.reader import Study, open_study

__all__ = ["robustness_table", "wilson_interval", "group_rows", "QUANTILES",
           "robustness_markdown", "default_metrics"]

#: quantiles of each metric in the table
QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)
#: the normal quantile of a two-sided 95 % interval
Z95 = 1.959963984540054


def wilson_interval(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion k/n (default 95 %); (nan, nan) for
    n = 0."""
    if n <= 0:
        return (math.nan, math.nan)
    p = k / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    lo = 0.0 if k == 0 else max(0.0, centre - half)  # exact ends (no rounding residue)
    hi = 1.0 if k == n else min(1.0, centre + half)
    return (lo, hi)


def _plain(v: Any) -> Any:
    if isinstance(v, bytes):
        return v.decode()
    return v.item() if isinstance(v, np.generic) else v


def group_rows(study: Study, by: str | None) -> list[tuple[Any, np.ndarray]]:
    """(value of ``by``, row indices) per distinct value in first-seen order; one group
    ``(None, all rows)`` for ``by=None``.  ValueError naming the columns for an unknown
    ``by``."""
    if by is None:
        return [(None, np.arange(len(study)))]
    if by not in study.param_names and by not in ("name", "status"):
        choices = [p for p in study.varying_params() if p != "name"]
        raise ValueError(f"--by {by!r}: not a parameter of the study; choose one of "
                         f"{', '.join(choices) or '(none vary)'}")
    col = study.column(by)
    groups: dict[str, tuple[Any, list[int]]] = {}
    for i, v in enumerate(col):
        groups.setdefault(repr(_plain(v)), (_plain(v), []))[1].append(i)
    return [(v, np.asarray(rows)) for v, rows in groups.values()]


def default_metrics(study: Study) -> list[str]:
    """The tracking and force metrics (no timing, no per-coordinate columns)."""
    return [m for m in study.metric_names if "[" not in m and m != "wall_time_s"]


def robustness_table(study: Study | str, by: str | None = None,
                     metrics: list[str] | None = None,
                     quantiles: tuple[float, ...] = QUANTILES):
    """The robustness table of ``study`` (a Study or a path) as a
    :class:`pandas.DataFrame` indexed by the values of ``by`` (see the module
    docstring)."""
    import pandas as pd

    if isinstance(study, (str, bytes)) or hasattr(study, "__fspath__"):
        with open_study(study) as s:
            return robustness_table(s, by, metrics, quantiles)
    metrics = metrics or default_metrics(study)
    for m in metrics:
        if m not in study.metric_names:
            raise ValueError(f"--metric {m!r}: not in the study; metrics: "
                             f"{', '.join(study.metric_names)}")
    status = np.asarray([str(s) for s in study.column("status")])
    cols = {m: study.metric_column(m).astype(np.float64) for m in metrics}
    records = []
    for value, rows in group_rows(study, by):
        st = status[rows]
        counts = {k: int((st == k).sum()) for k in ("ok", "diverged", "failed", "pending")}
        done = counts["ok"] + counts["diverged"] + counts["failed"]
        rec: dict[str, Any] = {by or "group": value if by else "all", "n": len(rows),
                               **counts}
        for what, k in (("diverged", counts["diverged"]), ("failed", counts["failed"]),
                        ("not_ok", counts["diverged"] + counts["failed"])):
            lo, hi = wilson_interval(k, done)
            rec[f"{what}_frac"] = k / done if done else math.nan
            rec[f"{what}_lo"], rec[f"{what}_hi"] = lo, hi
        ok = rows[st == "ok"]
        for m in metrics:
            y = cols[m][ok]
            y = y[np.isfinite(y)]
            for q in quantiles:
                rec[f"{m}:q{round(100 * q):02d}"] = float(np.quantile(y, q)) if y.size \
                    else math.nan
        records.append(rec)
    df = pd.DataFrame.from_records(records).set_index(by or "group")
    df.attrs.update(study=study.name, by=by, metrics=list(metrics),
                    quantiles=list(quantiles))
    return df


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return "–" if math.isnan(v) else f"{v:.4g}"
    return str(v)


def robustness_markdown(df) -> str:
    """A Markdown table of :func:`robustness_table`'s counts, fractions (with their Wilson
    intervals) and the median and 5–95 % range of each metric."""
    key = df.index.name
    metrics = df.attrs.get("metrics", [])
    head = [key, "n", "ok", "diverged (95 % CI)", "failed (95 % CI)"]
    head += [f"{m} median [q05, q95]" for m in metrics]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for value, r in df.iterrows():
        cells = [_fmt(value), str(int(r["n"])), str(int(r["ok"]))]
        for what in ("diverged", "failed"):
            cells.append(f"{_fmt(r[f'{what}_frac'])} [{_fmt(r[f'{what}_lo'])}, "
                         f"{_fmt(r[f'{what}_hi'])}]")
        for m in metrics:
            cells.append(f"{_fmt(r.get(f'{m}:q50', math.nan))} [{_fmt(r.get(f'{m}:q05'))}, "
                         f"{_fmt(r.get(f'{m}:q95'))}]")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
