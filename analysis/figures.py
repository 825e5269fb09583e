"""The paper's figure set (Figs. 2–25) from stored results.

Every plotting function takes stored data — a :class:`fptmpc.analysis.reader.Scenario`
or any mapping of array name -> ndarray with the shapes of engine/result.py —
never runs a solver, and returns ``(fig, axes)``.  Figures are plain
:class:`matplotlib.figure.Figure` objects (no pyplot state), so batch use
leaks nothing and notebooks display them with ``display(fig)``.

Per paper scenario (docs/method.md §8, numbering of the §1.3 scenario table):
(a) trajectories and differences, (b) gradient norm over the iterations of
every horizon, (c) the eigenvalues of JᵀJ over time.  A file of store level summary keeps
(b) and (c) only as per-horizon summaries (final ‖∇Φ‖, smallest and largest eigenvalue):
those figures are then drawn from them and say so in their titles, and the sampled
trajectories say what their samples are.  A plant with d > 1 coordinates gets (a) as one
row of panels per coordinate (trajectories, tracking error), labelled by the file's
coordinate names and units; (b) and (c) are drawn as for d = 1.
"""

from __future__ import annotations

import math
import re
import textwrap
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import colors, ticker
from matplotlib.cm import ScalarMappable
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure

__all__ = [
    "PAPER_SCENARIOS",
    "FIGURE_KINDS",
    "paper_figure_number",
    "paper_caption",
    "plot_trajectories",
    "plot_gradient_norm",
    "plot_jtj_eigenvalues",
    "plot_gradient_norm_summary",
    "plot_jtj_eigenvalue_summary",
    "sampling_note",
    "uses_summaries",
    "SUMMARY_KIND_ARRAYS",
    "figure_set",
    "figure_filename",
    "missing_kinds",
    "KIND_ARRAYS",
    "save_figure_set",
    "final_grad_norm",
    "coordinate_labels",
]

#: the 8 paper scenarios in the paper's figure order (= engine.presets.PAPER_SCENARIOS)
PAPER_SCENARIOS = (
    "fast-loose-sharp",
    "fast-loose-soft",
    "fast-strict-sharp",
    "fast-strict-soft",
    "slow-loose-sharp",
    "slow-loose-soft",
    "slow-strict-sharp",
    "slow-strict-soft",
)
#: the three figures of a scenario, in the paper's order (a), (b), (c)
FIGURE_KINDS = ("trajectories", "gradient-norm", "jtj-eigenvalues")

_NOMINAL = dict(color="0.35", lw=2.6, alpha=0.55)
_OPTIMIZED = dict(color="tab:blue", lw=1.4)
_REALIZED = dict(color="tab:red", lw=1.0, ls=(0, (4, 2)))


def paper_figure_number(name: str, kind: str) -> int:
    """Paper figure number of ``kind`` for paper scenario ``name`` (2 … 25)."""
    if name not in PAPER_SCENARIOS:
        raise ValueError(f"{name!r}: not a paper scenario; paper scenarios: "
                         f"{', '.join(PAPER_SCENARIOS)}")
    if kind not in FIGURE_KINDS:
        raise ValueError(f"kind: must be one of {', '.join(FIGURE_KINDS)}, got {kind!r}")
    return 2 + 3 * PAPER_SCENARIOS.index(name) + FIGURE_KINDS.index(kind)


def _words(name: str) -> str:
    a, b, c = name.split("-")
    return f"{a}, {b}, and {c}"


def paper_caption(name: str, kind: str, iterations: int | None = 100) -> str:
    """The paper's caption of that figure, with the typos of docs/method.md §7 item 20
    corrected (Fig. 4 "JᵀJ", Fig. 9/10, and Figs. 24/25 "slow, strict, and soft")."""
    n = paper_figure_number(name, kind)
    what = {
        "trajectories": "The Nominal, Optimized, and Realized Trajectory and Difference",
        "gradient-norm": "The Norm of the Gradient: Iterations="
        + (str(iterations) if iterations is not None else "?"),
        "jtj-eigenvalues": "The Real Part of the JᵀJ Eigenvalues",
    }[kind]
    return f"Fig. {n}. {what} for {_words(name)} tracking"


def _meta(data: Any) -> dict[str, Any]:
    """Name/status of a Scenario (empty for plain mappings)."""
    out = {}
    for key in ("name", "status", "reason", "diverged_step"):
        v = getattr(data, key, None) if not isinstance(data, Mapping) else None
        if v is not None and not isinstance(v, np.ndarray):
            out[key] = v
    return out


def _array(data: Any, name: str) -> np.ndarray:
    try:
        return np.asarray(data[name], dtype=float)
    except KeyError as exc:
        if type(exc).__name__ == "LevelError":  # the file's store level lacks it
            raise ValueError(str(exc)) from None
        raise ValueError(f"stored data lacks the array {name!r} (engine/result.py)") from exc


#: the arrays each figure kind reads
KIND_ARRAYS = {
    "trajectories": ("t", "x_nominal", "x_optimized", "x_realized"),
    "gradient-norm": ("grad_norm", "t_horizon"),
    "jtj-eigenvalues": ("jtj_eigenvalues", "t_horizon"),
}


#: the per-horizon summaries the summary store level keeps, from which the gradient-norm
#: and eigenvalue figures are drawn when the full arrays are not stored
SUMMARY_KIND_ARRAYS = {
    "gradient-norm": ("final_grad_norm", "t_horizon"),
    "jtj-eigenvalues": ("jtj_eigenvalue_min", "jtj_eigenvalue_max", "t_horizon"),
}


def _keys(scn: Any) -> set[str]:
    return set(scn.keys()) if hasattr(scn, "keys") else set()


def uses_summaries(scn: Any, kind: str) -> bool:
    """True if ``kind`` is drawn from the stored per-horizon summaries of ``scn`` (its
    file's level keeps those but not the full arrays)."""
    have = _keys(scn)
    return kind in SUMMARY_KIND_ARRAYS and not all(n in have for n in KIND_ARRAYS[kind]) \
        and all(n in have for n in SUMMARY_KIND_ARRAYS[kind])


def missing_kinds(scn: Any) -> dict[str, str]:
    """Figure kinds that ``scn`` cannot be drawn for because its file's store level keeps
    neither their arrays nor their per-horizon summaries, mapped to the reason (which
    level they need)."""
    if isinstance(scn, Mapping):
        return {}
    have = _keys(scn)
    out = {}
    for kind, names in KIND_ARRAYS.items():
        lacking = [n for n in names if n not in have]
        if lacking and not uses_summaries(scn, kind):
            try:
                scn[lacking[0]]
            except KeyError as exc:
                out[kind] = str(exc).strip("'\"")
    return out


def _unit(data: Any, name: str, default: str) -> str:
    """Unit of array ``name`` of a stored Scenario (the plant's), else ``default``."""
    get = getattr(data, "units", None)
    if callable(get) and not isinstance(data, Mapping):
        try:
            return get(name) or default
        except (KeyError, ValueError):
            return default
    return default


def _replan_period(data: Any) -> float | None:
    """Seconds between re-plans of a stored scenario (dt_h, or (N−2)·dt_h with block
    chaining), None if its parameters do not say."""
    try:
        params = data.params
        dt_h = float(params["dt_h"])
    except (AttributeError, KeyError, TypeError, ValueError):
        return None
    if params.get("chaining", "first-interval") == "block":
        return dt_h * (int(params.get("N", 6)) - 2)
    return dt_h


def sampling_note(data: Any) -> str:
    """What the samples of summary-level trajectories are ("" at full resolution): the
    step, and, when every sample falls on a re-plan instant, that realized − optimized is
    ≈ 0 there by construction (the new plan starts at the measured state)."""
    step = getattr(data, "trajectory_step", None) if not isinstance(data, Mapping) else None
    if not step:
        return ""
    note = f"store level summary: trajectories sampled every {step:g} s"
    period = _replan_period(data)
    if period and abs(step / period - round(step / period)) < 1e-9 and round(step / period):
        note += (f"; every sample is a re-plan instant (every {period:g} s), where the new "
                 f"plan starts at the measured state, so realized − optimized ≈ 0 at each "
                 f"sample by construction; the error between samples is not shown (the "
                 f"metrics are exact; the full level or a step that is not a multiple of "
                 f"dt_h shows it)")
    else:
        note += "; the error between samples is not shown (the metrics are exact)"
    return note


def _status_note(data: Any, sampled_arrays: bool = False) -> str:
    meta = _meta(data)
    status = meta.get("status", "ok")
    sampled = sampling_note(data) if sampled_arrays else ""
    if status in ("ok", ""):
        return sampled
    note = f"status: {status}"
    if meta.get("reason"):
        note += f" ({meta['reason']})"
    return f"{note}\n{sampled}" if sampled else note


def _title(fig: Figure, title: str | None, data: Any, sampled_arrays: bool = False) -> None:
    """Suptitle: ``title`` (or the scenario's name), its status and reason, and, for a
    figure of sampled trajectories (``sampled_arrays``), what the samples are."""
    note = _status_note(data, sampled_arrays)
    text = title or _meta(data).get("name", "")
    if note:
        text = f"{text}\n{note}" if text else note
    if text:
        # wrap (never cut) a caption wider than the figure (~0.55 em per character)
        size = 11 if len(text) < 200 else 9
        width = max(20, int(fig.get_figwidth() * 72 / (size * 0.55)))
        text = "\n".join(textwrap.fill(line, width) for line in text.split("\n"))
        fig.suptitle(text, fontsize=size)


def _no_data(ax, what: str) -> None:
    ax.text(0.5, 0.5, f"no finite {what} stored", ha="center", va="center",
            transform=ax.transAxes, color="0.4")


# ---------------------------------------------------------------------------- (a)
def plot_trajectories(data: Any, *, title: str | None = None,
                      figsize: tuple[float, float] = (8.0, 6.0)) -> tuple[Figure, np.ndarray]:
    """(a) Nominal, optimized and realized position over time (top) and their
    differences x^N − x^O, x^N − x, x − x^O (bottom).

    Uses ``t`` (S+1,) [s] and ``x_nominal``, ``x_optimized``, ``x_realized``
    (S+1,) [m].  Returns ``(fig, axes)`` with ``axes = [top, bottom]``.

    A plant with d > 1 coordinates (arrays (S+1, d)) gets one row of panels per
    coordinate: its trajectories (left) and its tracking errors (right), labelled by the
    file's coordinate names and units (:func:`coordinate_labels`); ``axes`` is then
    (d, 2) and ``figsize`` is ignored (the figure grows with d).
    """
    t = _array(data, "t")
    xn, xo, xr = (_array(data, k) for k in ("x_nominal", "x_optimized", "x_realized"))
    if xr.ndim == 2:
        return _plot_coordinate_trajectories(data, t, xn, xo, xr, title=title)
    fig = Figure(figsize=figsize, layout="constrained")
    top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=(3, 2))
    top.plot(t, xn, label="nominal xᴺ", **_NOMINAL)
    top.plot(t, xo, label="optimized xᴼ", **_OPTIMIZED)
    top.plot(t, xr, label="realized x", **_REALIZED)
    unit = _unit(data, "x_realized", "m")
    top.set_ylabel(f"position x [{unit}]")
    top.legend(loc="upper right", ncols=3, fontsize=8, framealpha=0.85)
    bottom.plot(t, xn - xo, color="tab:blue", lw=1.2, label="xᴺ − xᴼ (nominal − optimized)")
    bottom.plot(t, xn - xr, color="tab:red", lw=0.9, ls=(0, (4, 2)),
                label="xᴺ − x (nominal − realized)")
    bottom.plot(t, xr - xo, color="tab:green", lw=1.0, label="x − xᴼ (realized − optimized)")
    bottom.axhline(0.0, color="0.6", lw=0.6)
    bottom.set_ylabel(f"difference [{unit}]")
    bottom.set_xlabel("time t [s]")
    bottom.legend(loc="upper right", fontsize=8, framealpha=0.85)
    for ax in (top, bottom):
        ax.grid(True, lw=0.4, alpha=0.5)
    finite_t = t[np.isfinite(t)]
    if finite_t.size:
        top.set_xlim(finite_t[0], finite_t[-1])
    step = _meta(data).get("diverged_step", -1)
    if isinstance(step, (int, np.integer)) and 0 <= step < t.size and np.isfinite(t[step]):
        for ax in (top, bottom):
            ax.axvline(t[step], color="k", lw=0.8, ls=":")
        top.annotate("diverged", (t[step], 1.0), xycoords=("data", "axes fraction"),
                     ha="right", va="top", fontsize=8)
    if not np.isfinite(xr).any():
        _no_data(top, "trajectories")
    _title(fig, title, data, sampled_arrays=True)
    return fig, np.array([top, bottom])


def coordinate_labels(data: Any, d: int) -> tuple[list[str], list[str]]:
    """(names, units) of the d coordinates of stored data: a stored Scenario's ``coord``
    and ``coord_units`` axes, else ``q1 … qd`` and the arrays' common unit."""
    names = list(getattr(data, "coords", None) or []) if not isinstance(data, Mapping) else []
    units = list(getattr(data, "coord_units", None) or []) if names else []
    if len(names) != d:
        names = [f"q{c + 1}" for c in range(d)]
    if len(units) != d:
        units = [_unit(data, "x_realized", "")] * d
    return names, units


def _plot_coordinate_trajectories(data: Any, t: np.ndarray, xn: np.ndarray, xo: np.ndarray,
                                  xr: np.ndarray, *, title: str | None
                                  ) -> tuple[Figure, np.ndarray]:
    """plot_trajectories for d > 1: row c holds coordinate c's trajectories (left) and
    tracking errors xᴺ − xᴼ, xᴺ − x, x − xᴼ (right)."""
    d = xr.shape[1]
    names, units = coordinate_labels(data, d)
    fig = Figure(figsize=(11.0, 1.2 + 2.4 * d), layout="constrained")
    axes = np.asarray(fig.subplots(d, 2, sharex=True, squeeze=False))
    step = _meta(data).get("diverged_step", -1)
    diverged = isinstance(step, (int, np.integer)) and 0 <= step < t.size \
        and np.isfinite(t[step])
    for c in range(d):
        left, right = axes[c]
        unit = f" [{units[c]}]" if units[c] else ""
        left.plot(t, xn[:, c], label="nominal xᴺ", **_NOMINAL)
        left.plot(t, xo[:, c], label="optimized xᴼ", **_OPTIMIZED)
        left.plot(t, xr[:, c], label="realized x", **_REALIZED)
        left.set_ylabel(f"{names[c]}{unit}")
        left.set_title(f"{names[c]}: trajectories", fontsize=9, loc="left")
        right.plot(t, xn[:, c] - xo[:, c], color="tab:blue", lw=1.2,
                   label="xᴺ − xᴼ (nominal − optimized)")
        right.plot(t, xn[:, c] - xr[:, c], color="tab:red", lw=0.9, ls=(0, (4, 2)),
                   label="xᴺ − x (nominal − realized)")
        right.plot(t, xr[:, c] - xo[:, c], color="tab:green", lw=1.0,
                   label="x − xᴼ (realized − optimized)")
        right.axhline(0.0, color="0.6", lw=0.6)
        right.set_ylabel(f"error in {names[c]}{unit}")
        right.set_title(f"{names[c]}: tracking error", fontsize=9, loc="left")
        if c == 0:
            left.legend(loc="upper right", ncols=3, fontsize=7, framealpha=0.85)
            right.legend(loc="upper right", fontsize=7, framealpha=0.85)
        for ax in (left, right):
            ax.grid(True, lw=0.4, alpha=0.5)
            if diverged:
                ax.axvline(t[step], color="k", lw=0.8, ls=":")
        if diverged:
            left.annotate("diverged", (t[step], 1.0), xycoords=("data", "axes fraction"),
                          ha="right", va="top", fontsize=8)
        if not np.isfinite(xr[:, c]).any():
            _no_data(left, "trajectories")
    for ax in axes[-1]:
        ax.set_xlabel("time t [s]")
    finite_t = t[np.isfinite(t)]
    if finite_t.size:
        axes[0, 0].set_xlim(finite_t[0], finite_t[-1])
    _title(fig, title, data, sampled_arrays=True)
    return fig, axes


# ---------------------------------------------------------------------------- (b)
def final_grad_norm(grad_norm: np.ndarray) -> np.ndarray:
    """‖∇Φ‖ at each horizon's final iterate: the last finite entry of every row of
    ``grad_norm`` (H, K) (rows are NaN-padded); NaN for an all-NaN row.  (H,)."""
    g = np.asarray(grad_norm, dtype=float)
    finite = np.isfinite(g)
    last = np.where(finite.any(axis=1), g.shape[1] - 1 - np.argmax(finite[:, ::-1], axis=1), 0)
    out = g[np.arange(g.shape[0]), last]
    out[~finite.any(axis=1)] = np.nan
    return out


_SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def _power_label(v: float, _pos: Any = None) -> str:
    """Tick label 10ⁿ in plain Unicode (mathtext is slow and not needed)."""
    if v <= 0 or not math.isfinite(v):
        return ""
    e = math.log10(v)
    if abs(e - round(e)) < 1e-9:
        return "10" + str(int(round(e))).translate(_SUPERSCRIPT)
    return f"{v:.3g}"


def _log_axis(ax, lims: tuple[float, float] | None) -> None:
    """Log y axis with limits ``lims``: decade ticks labelled 10ⁿ, or, when the data
    span less than a decade, ~5 plainly labelled ticks."""
    ax.set_yscale("log")
    if not lims:
        return
    lo, hi = lims
    ax.set_ylim(lo, hi)
    if math.log10(hi / lo) < 1.0:
        ticks = [v for v in ticker.MaxNLocator(5).tick_values(lo, hi) if lo <= v <= hi]
        ax.yaxis.set_major_locator(ticker.FixedLocator(ticks))
        ax.yaxis.set_major_formatter(ticker.FuncFormatter(lambda v, _p: f"{v:.4g}"))
    else:
        ax.yaxis.set_major_locator(ticker.LogLocator(base=10.0, numticks=12))
        ax.yaxis.set_major_formatter(ticker.FuncFormatter(_power_label))
    ax.yaxis.set_minor_formatter(ticker.NullFormatter())


def _final_norm_panel(ax, th: np.ndarray, final: np.ndarray, label: str, title: str) -> None:
    """The final ‖∇Φ‖ of each horizon against its start time th [s], on a log axis (the
    full-level figure's right panel and the summary-level figure's left one)."""
    ax.plot(th, final, color="tab:purple", lw=0.9, marker=".", ms=3, label=label)
    lims = _log_limits(final)
    _log_axis(ax, lims)
    if not lims:
        _no_data(ax, "final norms")
    ax.set_xlabel("horizon start time t [s]")
    ax.set_ylabel("final ‖∇Φ‖ [–]")
    ax.set_title(title, fontsize=9)
    ax.legend(loc="upper right", fontsize=8)


def _log_limits(values: np.ndarray) -> tuple[float, float] | None:
    v = values[np.isfinite(values) & (values > 0)]
    if v.size == 0:
        return None
    lo, hi = float(v.min()), float(v.max())
    if lo == hi:
        return lo / 2.0, hi * 2.0
    pad = (math.log10(hi) - math.log10(lo)) * 0.05
    return lo / 10**pad, hi * 10**pad


def plot_gradient_norm(data: Any, *, title: str | None = None, cmap: str = "viridis",
                       figsize: tuple[float, float] = (11.0, 4.6)) -> tuple[Figure, np.ndarray]:
    """(b) ‖∇Φ‖ over the iterations of every horizon, overlaid and coloured by the
    horizon's start time (log y), with the median over horizons (left); the
    final norm of each horizon over time (right).

    Uses ``grad_norm`` (H, K) and ``t_horizon`` (H,) [s].  The left axes hold one
    :class:`LineCollection` (segments = the finite, positive part of each row;
    ``get_array()`` = their start times) and the median line; returns
    ``(fig, axes)`` with ``axes = [iterations, final]``.
    """
    g = _array(data, "grad_norm")
    th = _array(data, "t_horizon")
    if g.ndim != 2 or th.shape != (g.shape[0],):
        raise ValueError(f"grad_norm must be (H, K) and t_horizon (H,); got {g.shape}, {th.shape}")
    H, K = g.shape
    it = np.arange(K, dtype=float)
    fig = Figure(figsize=figsize, layout="constrained")
    left, right = fig.subplots(1, 2, width_ratios=(1.35, 1.0))
    segments, times = [], []
    for h in range(H):
        ok = np.isfinite(g[h]) & (g[h] > 0)
        if ok.sum() >= 1 and np.isfinite(th[h]):
            segments.append(np.column_stack([it[ok], g[h, ok]]))
            times.append(th[h])
    finite_t = th[np.isfinite(th)]
    norm = colors.Normalize(vmin=float(finite_t.min()) if finite_t.size else 0.0,
                            vmax=float(finite_t.max()) if finite_t.size else 1.0)
    lines = LineCollection(segments, cmap=cmap, norm=norm, linewidths=0.7, alpha=0.55)
    lines.set_array(np.asarray(times, dtype=float))
    left.add_collection(lines)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        median = np.nanmedian(np.where(g > 0, g, np.nan), axis=0) if H else np.full(K, np.nan)
    left.plot(it, median, color="k", lw=2.0, label="median over horizons")
    left.set_xlim(0, max(K - 1, 1))
    lims = _log_limits(g)
    _log_axis(left, lims)
    if not lims:
        _no_data(left, "gradient norms")
    left.set_xlabel("iteration within the horizon")
    left.set_ylabel("gradient norm ‖∇Φ‖ [–]")
    left.set_title(f"{len(segments)} horizons overlaid", fontsize=9)
    left.legend(loc="upper right", fontsize=8)
    cbar = fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), ax=left, pad=0.01)
    cbar.set_label("horizon start time t [s]")

    final = final_grad_norm(g) if H else np.zeros(0)
    _final_norm_panel(right, th, final, "‖∇Φ‖ at the final iterate", "final norm per horizon")
    if finite_t.size:
        right.set_xlim(finite_t[0], finite_t[-1] if finite_t[-1] > finite_t[0] else
                       finite_t[0] + 1.0)
    for ax in (left, right):
        ax.grid(True, which="major", lw=0.4, alpha=0.5)
    _title(fig, title, data)
    return fig, np.array([left, right])


# ---------------------------------------------------------------------------- (c)
def plot_jtj_eigenvalues(data: Any, *, title: str | None = None, cmap: str = "plasma",
                         figsize: tuple[float, float] = (8.5, 4.8)
                         ) -> tuple[Figure, np.ndarray]:
    """(c) The n eigenvalues of JᵀJ (real, ≥ 0) at each horizon's final iterate
    over time, log y, one line per eigenvalue index (ascending order, colour =
    index).

    Uses ``jtj_eigenvalues`` (H, n) and ``t_horizon`` (H,) [s]; line ``j`` of
    ``axes[0].get_lines()`` is column ``j``.  Returns ``(fig, axes)``.
    """
    ev = _array(data, "jtj_eigenvalues")
    th = _array(data, "t_horizon")
    if ev.ndim != 2 or th.shape != (ev.shape[0],):
        raise ValueError(f"jtj_eigenvalues must be (H, n) and t_horizon (H,); got "
                         f"{ev.shape}, {th.shape}")
    n = ev.shape[1]
    fig = Figure(figsize=figsize, layout="constrained")
    ax = fig.subplots()
    cm = colors.ListedColormap(
        [colors.to_hex(c) for c in _cmap(cmap)(np.linspace(0.0, 0.9, max(n, 1)))])
    for j in range(n):
        ax.plot(th, ev[:, j], color=cm(j), lw=1.0, marker="." if ev.shape[0] < 40 else None)
    lims = _log_limits(ev)
    _log_axis(ax, lims)
    if not lims:
        _no_data(ax, "eigenvalues (run with eigenvalues = true)")
    finite_t = th[np.isfinite(th)]
    if finite_t.size and finite_t[-1] > finite_t[0]:
        ax.set_xlim(finite_t[0], finite_t[-1])
    ax.set_xlabel("horizon start time t [s]")
    ax.set_ylabel("Re λᵢ(JᵀJ) [–]")
    ax.grid(True, which="major", lw=0.4, alpha=0.5)
    if n:
        bounds = np.arange(0.5, n + 1.5)
        sm = ScalarMappable(norm=colors.BoundaryNorm(bounds, cm.N), cmap=cm)
        cbar = fig.colorbar(sm, ax=ax, pad=0.01, ticks=np.arange(1, n + 1))
        cbar.set_label("eigenvalue index i (1 = smallest)")
    _title(fig, title, data)
    return fig, np.array([ax])


# ----------------------------------------------------------- (b), (c) from summaries
_SUMMARY_NOTE = ("store level summary: per-horizon summaries only; the {what} needs the "
                 "full level")


def plot_gradient_norm_summary(data: Any, *, title: str | None = None,
                               figsize: tuple[float, float] = (11.0, 4.6)
                               ) -> tuple[Figure, np.ndarray]:
    """(b) from the summary level: ‖∇Φ‖ at each horizon's final iterate over time (left,
    log y) and the solver iterations each horizon used (right, if stored).

    Uses ``final_grad_norm`` (H,), ``t_horizon`` (H,) [s] and ``solver_iterations``
    (H,).  Line 0 of ``axes[0]`` is ``final_grad_norm``; returns ``(fig, axes)``."""
    g = _array(data, "final_grad_norm")
    th = _array(data, "t_horizon")
    if g.shape != th.shape:
        raise ValueError(f"final_grad_norm and t_horizon must be (H,); got {g.shape}, "
                         f"{th.shape}")
    fig = Figure(figsize=figsize, layout="constrained")
    left, right = fig.subplots(1, 2, width_ratios=(1.35, 1.0))
    _final_norm_panel(left, th, g, "‖∇Φ‖ at the final iterate (stored per horizon)",
                      "final norm per horizon (summary)")
    try:
        its = _array(data, "solver_iterations")
    except ValueError:
        its = None
    if its is not None and its.shape == th.shape:
        right.plot(th, its, color="tab:green", lw=0.9, marker=".", ms=3,
                   label="iterations used")
        right.set_ylabel("solver iterations [–]")
        right.set_title("iterations per horizon (summary)", fontsize=9)
        right.legend(loc="upper right", fontsize=8)
    else:
        right.set_visible(False)
    right.set_xlabel("horizon start time t [s]")
    finite_t = th[np.isfinite(th)]
    for ax in (left, right):
        ax.grid(True, which="major", lw=0.4, alpha=0.5)
        if finite_t.size and finite_t[-1] > finite_t[0]:
            ax.set_xlim(finite_t[0], finite_t[-1])
    _title(fig, _join(title, _SUMMARY_NOTE.format(
        what="norm at every iteration (Figs. 3, 6, …)")), data)
    return fig, np.array([left, right])


def plot_jtj_eigenvalue_summary(data: Any, *, title: str | None = None,
                                figsize: tuple[float, float] = (8.5, 4.8)
                                ) -> tuple[Figure, np.ndarray]:
    """(c) from the summary level: the smallest and largest eigenvalue of JᵀJ at each
    horizon's final iterate over time (log y); every eigenvalue lies in the shaded band.

    Uses ``jtj_eigenvalue_min``, ``jtj_eigenvalue_max`` and ``t_horizon`` (H,); lines 0
    and 1 of ``axes[0]`` are the smallest and the largest.  Returns ``(fig, axes)``."""
    lo = _array(data, "jtj_eigenvalue_min")
    hi = _array(data, "jtj_eigenvalue_max")
    th = _array(data, "t_horizon")
    if lo.shape != th.shape or hi.shape != th.shape:
        raise ValueError(f"jtj_eigenvalue_min/_max and t_horizon must be (H,); got "
                         f"{lo.shape}, {hi.shape}, {th.shape}")
    fig = Figure(figsize=figsize, layout="constrained")
    ax = fig.subplots()
    cm = _cmap("plasma")
    ax.plot(th, lo, color=cm(0.0), lw=1.0, label="smallest λ(JᵀJ)")
    ax.plot(th, hi, color=cm(0.9), lw=1.0, label="largest λ(JᵀJ)")
    ax.fill_between(th, lo, hi, color="0.5", alpha=0.15, lw=0,
                    label="the other eigenvalues lie in here")
    lims = _log_limits(np.concatenate([lo, hi]))
    _log_axis(ax, lims)
    if not lims:
        _no_data(ax, "eigenvalues (run with eigenvalues = true)")
    finite_t = th[np.isfinite(th)]
    if finite_t.size and finite_t[-1] > finite_t[0]:
        ax.set_xlim(finite_t[0], finite_t[-1])
    ax.set_xlabel("horizon start time t [s]")
    ax.set_ylabel("Re λ(JᵀJ) [–]")
    ax.grid(True, which="major", lw=0.4, alpha=0.5)
    ax.legend(loc="best", fontsize=8)
    _title(fig, _join(title, _SUMMARY_NOTE.format(what="whole spectrum (Figs. 4, 7, …)")),
           data)
    return fig, np.array([ax])


def _join(title: str | None, note: str) -> str:
    return f"{title}\n{note}" if title else note


def _cmap(name: str):
    import matplotlib

    return matplotlib.colormaps[name]


# ---------------------------------------------------------------------------- sets
_PLOTTERS = {
    "trajectories": plot_trajectories,
    "gradient-norm": plot_gradient_norm,
    "jtj-eigenvalues": plot_jtj_eigenvalues,
}
_PLAIN_TITLES = {
    "trajectories": "Nominal, optimized and realized trajectory and differences",
    "gradient-norm": "Norm of the gradient over the iterations",
    "jtj-eigenvalues": "Real part of the JᵀJ eigenvalues",
}
_SUMMARY_PLOTTERS = {
    "gradient-norm": plot_gradient_norm_summary,
    "jtj-eigenvalues": plot_jtj_eigenvalue_summary,
}
_SUMMARY_TITLES = {
    "gradient-norm": "Final norm of the gradient per horizon (summary)",
    "jtj-eigenvalues": "Smallest and largest JᵀJ eigenvalue per horizon (summary)",
}


def _iterations(scn: Any) -> int | None:
    try:
        return int(np.asarray(scn["grad_norm"]).shape[1]) - 1
    except (KeyError, IndexError, TypeError):
        return None


def figure_set(scn: Any, *, paper: bool | None = None,
               kinds: tuple[str, ...] = FIGURE_KINDS) -> dict[str, tuple[Figure, np.ndarray]]:
    """The figures (a), (b), (c) of one stored scenario (or those in ``kinds``), keyed
    by kind.

    ``paper=None`` uses the paper's captions when the scenario's name is a paper
    scenario; otherwise titles are "<what> — <name>".  A kind whose arrays the file's
    store level does not keep raises ValueError naming the level it needs.
    """
    name = getattr(scn, "name", "") if not isinstance(scn, Mapping) else ""
    use_paper = (name in PAPER_SCENARIOS) if paper is None else paper
    out = {}
    for kind, plot in _PLOTTERS.items():
        if kind not in kinds:
            continue
        if not isinstance(scn, Mapping) and uses_summaries(scn, kind):
            what = _SUMMARY_TITLES[kind]
            if use_paper:
                what += f", in place of Fig. {paper_figure_number(name, kind)}"
            out[kind] = _SUMMARY_PLOTTERS[kind](scn, title=f"{what} — {name}" if name
                                                else what)
            continue
        if use_paper:
            title = paper_caption(name, kind, _iterations(scn) if kind == "gradient-norm" else 100)
        else:
            title = f"{_PLAIN_TITLES[kind]} — {name}" if name else _PLAIN_TITLES[kind]
        out[kind] = plot(scn, title=title)
    return out


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._+-]+", "_", name).strip("_") or "scenario"


def figure_filename(name: str, kind: str, ext: str = "png", *, paper: bool = True) -> str:
    """``fig02_fast-loose-sharp_trajectories.png`` for paper scenarios, else
    ``<name>_<kind>.<ext>``."""
    if paper and name in PAPER_SCENARIOS:
        return f"fig{paper_figure_number(name, kind):02d}_{name}_{kind}.{ext}"
    return f"{_safe(name)}_{kind}.{ext}"


def save_figure_set(scn: Any, out_dir: str | Path, *, formats: tuple[str, ...] = ("png", "pdf"),
                    dpi: int = 110, paper: bool | None = None,
                    skipped: list[tuple[str, str, str]] | None = None) -> list[Path]:
    """Draw and write the three figures of ``scn`` into ``out_dir``; returns the paths.

    Kinds the file's store level cannot draw (e.g. the gradient-norm history at the
    summary level) raise ValueError naming the level they need, or, if ``skipped`` is
    a list, are left out and appended to it as (scenario name, kind, reason)."""
    out = Path(out_dir)
    name = getattr(scn, "name", "scenario")
    use_paper = (name in PAPER_SCENARIOS) if paper is None else paper
    missing = missing_kinds(scn)
    if missing and skipped is None:
        kind, why = next(iter(missing.items()))
        raise ValueError(f"{name}: cannot draw the {kind} figure: {why}")
    for kind, why in missing.items():
        skipped.append((name, kind, why))
    kinds = tuple(k for k in FIGURE_KINDS if k not in missing)
    if not kinds:
        return []
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for kind, (fig, _axes) in figure_set(scn, paper=use_paper, kinds=kinds).items():
        for i, ext in enumerate(formats):
            path = out / figure_filename(name, kind, ext, paper=use_paper)
            fig.savefig(path, dpi=dpi)
            if i == 0:  # keep the constrained layout of the first save for the others
                fig.set_layout_engine("none")
            paths.append(path)
    return paths
