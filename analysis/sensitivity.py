"""Global sensitivity indices of a metric to the sampled fields of a study.

For any sampled design (random, lhs, sobol, halton) the indices need only the drawn
values X (rows × sampled fields) and the metric y of each row:

* ``spearman``: Spearman rank correlation ρ of y with each field and its p-value (SciPy;
  a monotone association, signed; no SALib needed);
* ``rbd-fast``: first-order (variance share) indices by random balance designs FAST;
* ``delta``: Borgonovo's moment-independent δ (SALib's ``delta_raw``, a confidence interval
  from :data:`DELTA_RESAMPLES` bootstrap resamples) and SALib's first-order estimate;
* ``pawn``: PAWN's Kolmogorov–Smirnov distances (minimum, mean, median, maximum, CV);
* ``sobol``: Sobol first-order and total-order indices, only for a design made for
  them (``[sample] method = "saltelli"``, rows A, AB^(1..D), B per base point).

The last four use SALib (``pip install 'fptmpc[sensitivity]'``); without it they are
refused with that install line (:class:`SALibMissing`).  Confidence intervals are SALib's
bootstrap 95 % intervals with a fixed bootstrap seed (the design's), so a report is the
same every time.  Columns: ``first_order``, ``total_order`` (SALib's first- and total-order
indices), ``delta``, ``pawn_<statistic>``, each interval as ``<index>_conf``.

Rows: only scenarios with status ``ok`` enter (a diverged scenario's metrics cover the
run up to the divergence); for ``sobol`` a base point enters only when all its D + 2 rows
are ok.  A study with grid axes, zip or named scenarios is analysed per group of equal
axis values (each group holds the same draws).  A choice field enters as the position of
its value in ``values``.
"""

from __future__ import annotations

import importlib
import warnings
from typing import Any

import numpy as np

from fptmpc.analysis.design import SampledDesign, sample_design
from fptmpc.analysis.reader import Study, open_study

__all__ = ["sensitivity", "sensitivity_indices", "spearman_indices", "salib_indices",
           "sobol_indices", "sampled_matrix", "require_salib", "SALibMissing", "METHODS",
           "INSTALL"]

METHODS = ("spearman", "rbd-fast", "delta", "pawn", "sobol")
#: bootstrap resamples of the delta method's confidence interval (SALib's kernel-density
#: estimate costs about 1 s per resample and 1,000 rows)
DELTA_RESAMPLES = 10
#: what to run to get SALib
INSTALL = "pip install 'fptmpc[sensitivity]' (or pip install 'SALib>=1.4')"


class SALibMissing(ImportError):
    """SALib is not installed; the message says how to install it."""


def require_salib(method: str) -> Any:
    """The ``SALib.analyze`` module of ``method`` (rbd-fast, delta, pawn, sobol), or
    :class:`SALibMissing` with the install line."""
    name = {"rbd-fast": "rbd_fast"}.get(method, method)
    try:
        return importlib.import_module(f"SALib.analyze.{name}")
    except ImportError:
        raise SALibMissing(f"--method {method} needs SALib, which is not installed: "
                           f"{INSTALL}; --method spearman needs nothing more") from None


def _problem(X: np.ndarray, names: list[str]) -> dict[str, Any]:
    lo, hi = X.min(axis=0), X.max(axis=0)
    hi = np.where(hi > lo, hi, lo + 1.0)
    return {"num_vars": len(names), "names": list(names),
            "bounds": [[float(a), float(b)] for a, b in zip(lo, hi, strict=True)]}


def spearman_indices(X: np.ndarray, y: np.ndarray) -> dict[str, np.ndarray]:
    """Spearman ρ of ``y`` (shape (n,)) with each column of ``X`` (shape (n, D)) and the
    two-sided p-values: ``{"spearman": (D,), "spearman_p": (D,)}``."""
    from scipy import stats

    X, y = np.asarray(X, dtype=np.float64), np.asarray(y, dtype=np.float64)
    rho = np.full(X.shape[1], np.nan)
    p = np.full(X.shape[1], np.nan)
    for j in range(X.shape[1]):
        if np.ptp(X[:, j]) > 0 and np.ptp(y) > 0:
            r = stats.spearmanr(X[:, j], y)
            rho[j], p[j] = float(r.statistic), float(r.pvalue)
    return {"spearman": rho, "spearman_p": p}


def salib_indices(method: str, X: np.ndarray, y: np.ndarray, names: list[str],
                  seed: int = 0) -> dict[str, np.ndarray]:
    """SALib's ``rbd-fast`` (first_order, first_order_conf), ``delta`` (delta, delta_conf,
    first_order, first_order_conf) or ``pawn`` (pawn_minimum, pawn_mean, pawn_median,
    pawn_maximum, pawn_CV) indices of ``y`` (n,) on arbitrary samples ``X`` (n, D); each
    value an array of D."""
    mod = require_salib(method)
    X, y = np.asarray(X, dtype=np.float64), np.asarray(y, dtype=np.float64)
    problem = _problem(X, names)
    with warnings.catch_warnings():  # SALib's 0/0 on a constant bootstrap resample
        warnings.simplefilter("ignore", RuntimeWarning)
        return _salib(mod, method, problem, X, y, seed)


def _salib(mod: Any, method: str, problem: dict[str, Any], X: np.ndarray, y: np.ndarray,
           seed: int) -> dict[str, np.ndarray]:
    if method == "rbd-fast":
        res = mod.analyze(problem, X, y, M=min(10, max(1, (len(y) - 1) // 2)), seed=seed)
        keys = {"S1": "first_order", "S1_conf": "first_order_conf"}
    elif method == "delta":  # SALib's kernel-density delta is slow: few resamples
        res = mod.analyze(problem, X, y, seed=seed, num_resamples=DELTA_RESAMPLES)
        keys = {"delta_raw": "delta", "delta_raw_conf": "delta_conf", "S1": "first_order",
                "S1_conf": "first_order_conf"}
    elif method == "pawn":
        res = mod.analyze(problem, X, y, S=min(10, max(2, len(y) // 10)), seed=seed)
        keys = {k: f"pawn_{k}" for k in ("minimum", "mean", "median", "maximum", "CV")}
    else:
        raise ValueError(f"method {method!r}: salib_indices takes rbd-fast, delta or pawn")
    return {ours: np.asarray(res[theirs], dtype=np.float64) for theirs, ours in keys.items()}


def sobol_indices(y: np.ndarray, names: list[str], seed: int = 0) -> dict[str, np.ndarray]:
    """Sobol first_order, first_order_conf, total_order, total_order_conf (each (D,)) from
    ``y`` in saltelli order: n base points × (D + 2) rows (A, AB^(1..D), B),
    D = len(names)."""
    mod = require_salib("sobol")
    d = len(names)
    y = np.asarray(y, dtype=np.float64)
    if y.size % (d + 2):
        raise ValueError(f"a saltelli design has n x (D + 2) = n x {d + 2} rows; got "
                         f"{y.size}")
    problem = {"num_vars": d, "names": list(names), "bounds": [[0.0, 1.0]] * d}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        res = mod.analyze(problem, y, calc_second_order=False, seed=seed)
    names_of = {"S1": "first_order", "S1_conf": "first_order_conf", "ST": "total_order",
                "ST_conf": "total_order_conf"}
    return {ours: np.asarray(res[theirs], dtype=np.float64)
            for theirs, ours in names_of.items()}


def _encode(values: np.ndarray, dist: dict[str, Any]) -> np.ndarray:
    if dist.get("dist") == "choice":
        choices = list(dist.get("values", []))
        if all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in choices):
            return np.asarray(values, dtype=np.float64)
        return np.asarray([choices.index(v) if v in choices else np.nan for v in values],
                          dtype=np.float64)
    return np.asarray(values, dtype=np.float64)


def sampled_matrix(study: Study, design: SampledDesign) -> np.ndarray:
    """The drawn values of every row, shape (scenarios, D), fields in [sample] order
    (a choice of text values as its position in ``values``)."""
    cols = []
    for key, dist in design.fields.items():
        col = study.column(design.columns[key])
        cols.append(_encode(np.asarray(col), dist))
    return np.column_stack(cols) if cols else np.empty((len(study), 0))


def _groups(study: Study, design: SampledDesign) -> list[tuple[dict[str, Any], np.ndarray]]:
    """(axis values, row indices in table order) per group of equal non-sampled axes."""
    sampled = set(design.columns.values()) | set(design.fields)
    axes = [a for a in study.axes if a in study.param_names and a not in sampled]
    first = _first_repeats(study)
    if not axes:
        return [({}, first)]
    cols = [study.column(a) for a in axes]
    keys: dict[tuple, list[int]] = {}
    for i in first:
        keys.setdefault(tuple(str(c[i]) for c in cols), []).append(i)
    out = []
    for rows in keys.values():
        top = rows[0]
        out.append(({a: _plain(c[top]) for a, c in zip(axes, cols, strict=True)},
                    np.asarray(rows)))
    return out


def _first_repeats(study: Study) -> np.ndarray:
    """Row indices of the first repeat of each configuration ([study] repeats)."""
    if "repeat" not in study.file["scenarios"]:
        return np.arange(len(study))
    return np.flatnonzero(np.asarray(study.column("repeat")) == 0)


def _plain(v: Any) -> Any:
    if isinstance(v, bytes):
        return v.decode()
    return v.item() if isinstance(v, np.generic) else v


def sensitivity_indices(X: np.ndarray, y: np.ndarray, names: list[str], method: str, *,
                        saltelli: bool = False, seed: int = 0) -> dict[str, np.ndarray]:
    """Indices of one group: ``method`` (one of :data:`METHODS`) on rows ``X`` (n, D),
    ``y`` (n,) with NaN where the row does not count; Spearman ρ is always included."""
    ok = np.isfinite(y) & np.all(np.isfinite(X), axis=1)
    if method == "sobol":
        if not saltelli:
            raise ValueError('--method sobol needs a design made for it: [sample] method = '
                             '"saltelli"; for this design use rbd-fast, delta, pawn or '
                             'spearman')
        d = len(names)
        blocks = ok.reshape(-1, d + 2).all(axis=1)
        keep = np.repeat(blocks, d + 2)
        out = spearman_indices(X[keep], y[keep])
        if blocks.sum() < 2:
            raise ValueError(f"only {int(blocks.sum())} base point(s) have all their "
                             f"{d + 2} rows ok; Sobol indices need more")
        out.update(sobol_indices(y[keep], names, seed=seed))
        out["rows"] = np.full(d, float(keep.sum()))
        return out
    if ok.sum() < 3:
        raise ValueError(f"only {int(ok.sum())} row(s) with status ok and a finite metric; "
                         f"sensitivity indices need more")
    out = spearman_indices(X[ok], y[ok])
    if method != "spearman":
        out.update(salib_indices(method, X[ok], y[ok], names, seed=seed))
    out["rows"] = np.full(len(names), float(ok.sum()))
    return out


def sensitivity(study: Study | str, metric: str, method: str | None = None):
    """Sensitivity indices of ``metric`` to every sampled field of ``study`` (a Study or
    a path): a :class:`pandas.DataFrame` with one row per sampled field (its dotted name,
    column ``field``) and group of axis values (their columns), then ``rows`` (the rows
    used) and the indices (``spearman``, ``spearman_p`` and those of ``method``).

    ``method`` None: ``sobol`` for a saltelli design, else ``rbd-fast``; each needs
    SALib (:func:`require_salib`)."""
    import pandas as pd

    if isinstance(study, (str, bytes)) or hasattr(study, "__fspath__"):
        with open_study(study) as s:
            return sensitivity(s, metric, method)
    design = sample_design(study)
    if design is None or not design.fields:
        raise ValueError(f"{study.path}: the study has no [sample] table, so no sampled "
                         f"fields to rank; sample fields in the study file ([sample] "
                         f"n, method, seed and one distribution per field)")
    saltelli = design.method == "saltelli"
    method = method or ("sobol" if saltelli else "rbd-fast")
    if method not in METHODS:
        raise ValueError(f"--method {method!r}: use one of {', '.join(METHODS)}")
    if method != "spearman":
        require_salib(method)  # refused before any data is read
    y_all = study.metric_column(metric).astype(np.float64)
    status = study.column("status")
    y_all = np.where(np.asarray([str(s) for s in status]) == "ok", y_all, np.nan)
    X_all = sampled_matrix(study, design)
    names = list(design.fields)
    records = []
    for axes, rows in _groups(study, design):
        res = sensitivity_indices(X_all[rows], y_all[rows], names, method,
                                  saltelli=saltelli, seed=design.seed)
        rows_used = int(res.pop("rows")[0])
        for j, name in enumerate(names):
            rec: dict[str, Any] = {"field": name, **axes, "rows": rows_used}
            rec.update({k: float(v[j]) for k, v in res.items()})
            records.append(rec)
    df = pd.DataFrame.from_records(records)
    df.attrs.update(metric=metric, method=method, design=design.method, n=design.n)
    return df
