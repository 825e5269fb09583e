"""Figures and the summary table of the solver comparison study (studies/solvers.toml).

Everything here reads a study file (fptmpc.analysis.reader) and never runs a solver.  A
scenario's *method* is its named-scenario label (the study file's ``[[scenario]] name``,
e.g. ``fpt-100``: the expanded name without its ``-NNNNN`` suffix).  Runs with
``solver.certificate`` on feed only the contraction figure (the certificate changes no
iterate but costs time); the other figures and the table use the runs without it.
Figures are plain :class:`matplotlib.figure.Figure` objects:

* :func:`plot_tracking_vs_gradient` — RMS(realized − nominal) against the median final
  ‖∇Φ‖ of the horizons, one panel per tracking weight B_x, one marker per method;
* :func:`plot_time_per_horizon` — the scenario's wall time per solved horizon, by method;
* :func:`plot_contraction` — predicted (certificate) against observed contraction per
  horizon for the fixed-point methods, as 1 − factor on log axes.

Run ``python -m fptmpc.analysis.solver_figures data/solvers.h5 -o DIR`` for the PNG files
and ``solvers_summary.md``.
"""

from __future__ import annotations

import argparse
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from fptmpc.analysis.reader import Study, open_study
from fptmpc.engine.config import FIXED_POINT_METHODS
from fptmpc.engine.status import SolverStatus
from fptmpc.engine.status import solved as horizons_solved

__all__ = ["SolverRow", "solver_rows", "method_order", "plot_tracking_vs_gradient",
           "plot_time_per_horizon", "plot_contraction", "summary_table", "save_solver_figures",
           "main"]

_SUFFIX = re.compile(r"-\d{5}$")
_STYLE = {  # method label -> (colour, marker)
    "fpt-100": ("tab:blue", "o"),
    "fpt-1000": ("tab:cyan", "o"),
    "anderson": ("tab:purple", "s"),
    "fpt-scaled": ("tab:olive", "D"),
    "fpt-newton": ("tab:green", "^"),
    "newton": ("tab:red", "v"),
    "ipopt": ("black", "x"),
}


@dataclass
class SolverRow:
    """One scenario of the study, reduced to what the figures and the table use.

    time_per_horizon [s] : metric wall_time_s / horizons solved; converged : share of the
    solved horizons with solver status 0; certificate : solver.certificate was on.
    """

    index: int
    method: str
    solver_method: str
    B_x: float
    scenario: str
    status: str
    rms_realized_nominal: float
    final_grad_norm_median: float
    wall_time_s: float
    horizons: int
    time_per_horizon: float
    converged: float
    median_iterations: float
    certificate: bool = False


def _paper_name(params: dict[str, Any]) -> str:
    speed = "fast" if params.get("controller.A") == -3.0 else "slow"
    width = "loose" if params.get("cost.A_x") == 0.1 else "strict"
    sharp = "sharp" if params.get("cost.alpha_x") == 6.0 else "soft"
    return f"{speed}-{width}-{sharp}"


def solver_rows(study: Study) -> list[SolverRow]:
    """One :class:`SolverRow` per finished scenario (pending rows are left out)."""
    out = []
    for scn in study:
        if scn.status not in ("ok", "diverged", "failed"):
            continue
        params = scn.params
        status_h = np.asarray(scn["solver_status"])
        solved = horizons_solved(status_h)
        n_solved = int(np.sum(solved))
        m = scn.metrics
        wall = float(m.get("wall_time_s", math.nan))
        its = np.asarray(scn["solver_iterations"])[solved]
        out.append(SolverRow(
            index=scn.index, method=_SUFFIX.sub("", scn.name),
            solver_method=str(params.get("solver.method", "")),
            B_x=float(params.get("cost.B_x", math.nan)), scenario=_paper_name(params),
            status=scn.status, rms_realized_nominal=float(m["rms_realized_nominal"]),
            final_grad_norm_median=float(m["final_grad_norm_median"]), wall_time_s=wall,
            horizons=n_solved, time_per_horizon=wall / n_solved if n_solved else math.nan,
            converged=float(np.mean(status_h[solved] == SolverStatus.CONVERGED)) if n_solved
            else math.nan,
            median_iterations=float(np.median(its)) if its.size else math.nan,
            certificate=bool(params.get("solver.certificate", False))))
    return out


def _plain(rows: Sequence[SolverRow]) -> list[SolverRow]:
    return [r for r in rows if not r.certificate]


def method_order(rows: Sequence[SolverRow]) -> list[str]:
    """The methods in the study's order (first appearance)."""
    seen: list[str] = []
    for r in sorted(rows, key=lambda r: r.index):
        if r.method not in seen:
            seen.append(r.method)
    return seen


def _style(method: str, k: int) -> tuple[str, str]:
    return _STYLE.get(method, (f"C{k % 10}", "o"))


def plot_tracking_vs_gradient(rows: Sequence[SolverRow]) -> tuple[Figure, np.ndarray]:
    """RMS(realized − nominal) against the median final ‖∇Φ‖, a panel per B_x (runs
    without the certificate); scenarios that did not finish "ok" are not drawn, each
    panel lists them."""
    rows = _plain(rows)
    weights = sorted({r.B_x for r in rows})
    methods = method_order(rows)
    ncol = 2 if len(weights) > 1 else 1
    nrow = -(-len(weights) // ncol)
    fig = Figure(figsize=(4.2 * ncol + 1.7, 3.3 * nrow + 0.4), layout="constrained")
    axes = np.atleast_1d(fig.subplots(nrow, ncol, sharey=True, sharex=True, squeeze=False)
                         ).ravel()
    handles = {}
    for ax, B in zip(axes, weights, strict=False):
        missing = []
        for k, method in enumerate(methods):
            sel = [r for r in rows if r.method == method and r.B_x == B]
            ok = [r for r in sel if r.status == "ok"]
            colour, marker = _style(method, k)
            handles[method] = ax.scatter([r.final_grad_norm_median for r in ok],
                                         [r.rms_realized_nominal for r in ok], c=colour,
                                         marker=marker, s=26, label=method,
                                         gid=f"{method}|{B:g}")
            if len(ok) < len(sel):
                missing.append(f"{method} {len(sel) - len(ok)}/{len(sel)}")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(f"B_x = {B:g}", fontsize=10)
        ax.grid(True, which="major", alpha=0.3)
        if missing:
            ax.text(0.02, 0.98, "not ok (diverged): " + ", ".join(missing),
                    transform=ax.transAxes, fontsize=6.5, va="top", wrap=True)
    for ax in axes[len(weights):]:
        ax.set_visible(False)
    for ax in axes[-ncol:]:
        ax.set_xlabel("median final ‖∇Φ‖ of the horizons")
    for ax in axes[::ncol]:
        ax.set_ylabel("RMS(realized − nominal) [m]")
    fig.legend(handles=[handles[m] for m in methods], loc="outside right center",
               fontsize=8)
    fig.suptitle("Tracking error against how far each horizon NLP was solved", fontsize=10)
    return fig, axes[:len(weights)]


def plot_time_per_horizon(rows: Sequence[SolverRow]) -> tuple[Figure, np.ndarray]:
    """Wall time per solved horizon of every scenario (all B_x, runs without the
    certificate), by method; the bar is the median.  Diverged scenarios (their time per
    horizon up to the divergence) are red crosses (gid ``<method>|diverged``) with a legend
    entry; failed scenarios are left out."""
    rows = _plain(rows)
    methods = method_order(rows)
    fig = Figure(figsize=(1.0 * len(methods) + 2.4, 3.8), layout="constrained")
    ax = fig.subplots()
    rng = np.random.default_rng(0)
    n_div = 0
    for k, method in enumerate(methods):
        sel = [r for r in rows if r.method == method and r.status != "failed"
               and math.isfinite(r.time_per_horizon)]
        vals = np.array([r.time_per_horizon for r in sel])
        diverged = np.array([r.status == "diverged" for r in sel], dtype=bool)
        colour, marker = _style(method, k)
        jitter = k + rng.uniform(-0.18, 0.18, vals.size)
        ax.scatter(jitter[~diverged], vals[~diverged] * 1e6, c=colour, marker=marker, s=14,
                   alpha=0.7, gid=f"{method}")
        if diverged.any():
            n_div += int(diverged.sum())
            ax.scatter(jitter[diverged], vals[diverged] * 1e6, c="tab:red", marker="X", s=30,
                       edgecolors="k", linewidths=0.4, gid=f"{method}|diverged",
                       label="diverged (time per horizon up to the divergence)"
                       if n_div == diverged.sum() else None)
        if vals.size:
            med = float(np.median(vals)) * 1e6
            ax.hlines(med, k - 0.3, k + 0.3, colors="0.2", lw=2.0, gid=f"median|{method}")
            ax.annotate(f"{med:.3g}", (k + 0.32, med), fontsize=7, va="center")
    ax.set_xticks(range(len(methods)), methods, rotation=30, ha="right")
    ax.set_yscale("log")
    ax.set_ylabel("scenario wall time / horizons solved [µs]")
    ax.grid(True, axis="y", which="both", alpha=0.3)
    ax.set_title("Time per horizon (planning, tracking and bookkeeping)", fontsize=10)
    if n_div:
        ax.legend(loc="best", fontsize=7)
    return fig, np.array([ax])


def _contraction(study: Study, rows: Sequence[SolverRow], method: str, cap: int
                 ) -> tuple[np.ndarray, np.ndarray, int]:
    pred, obs = [], []
    for r in rows:
        if r.method != method or r.status == "failed":
            continue
        scn = study.at(r.index)
        p = np.asarray(scn["contraction_predicted"])
        o = np.asarray(scn["contraction_observed"])
        keep = np.isfinite(p) & np.isfinite(o)
        pred.append(p[keep])
        obs.append(o[keep])
    p = np.concatenate(pred) if pred else np.empty(0)
    o = np.concatenate(obs) if obs else np.empty(0)
    total = p.size
    if p.size > cap:  # an even subsample keeps the figure light; the order is the file's
        idx = np.linspace(0, p.size - 1, cap).astype(int)
        p, o = p[idx], o[idx]
    return p, o, total


def plot_contraction(study: Study, rows: Sequence[SolverRow], *, cap: int = 4000
                     ) -> tuple[Figure, np.ndarray]:
    """Per horizon of the certified fixed-point runs, one panel per method: 1 − predicted
    factor (the certificate at the final iterate) against 1 − observed factor (‖∇Φ‖ over
    the last ≤ 10 iterations), log axes, with the diagonal; factors ≥ 1 are drawn at the
    bottom/left edge (1e-16).  At most ``cap`` horizons per method (an even subsample)."""
    cert = [r for r in rows if r.certificate and r.solver_method in FIXED_POINT_METHODS]
    methods = method_order(cert)
    ncol = min(3, max(1, len(methods)))
    nrow = max(1, -(-len(methods) // ncol))
    fig = Figure(figsize=(3.2 * ncol + 0.4, 3.1 * nrow + 0.5), layout="constrained")
    axes = fig.subplots(nrow, ncol, sharex=True, sharey=True, squeeze=False).ravel()
    floor = 1e-16
    for k, (ax, method) in enumerate(zip(axes, methods, strict=False)):
        p, o, total = _contraction(study, cert, method, cap)
        colour, marker = _style(method.removesuffix("-cert"), k)
        ax.scatter(np.maximum(1.0 - p, floor), np.maximum(1.0 - o, floor), s=5, alpha=0.4,
                   c=colour, marker=marker, gid=method, rasterized=True)
        ax.plot([floor, 1.0], [floor, 1.0], color="0.4", lw=0.8, ls="--")
        ax.set_xscale("log")
        ax.set_yscale("log")
        shown = f"{p.size} of {total}" if p.size < total else f"{total}"
        ax.set_title(f"{method} ({shown} horizons)", fontsize=9)
        ax.grid(True, which="major", alpha=0.3)
    for ax in axes[len(methods):]:
        ax.set_visible(False)
    for ax in axes[::ncol]:
        ax.set_ylabel("1 − observed factor of ‖∇Φ‖\n(last ≤ 10 iterations)", fontsize=8)
    for ax in axes[max(0, len(methods) - ncol):len(methods)]:
        ax.set_xlabel("1 − predicted factor (certificate)", fontsize=8)
    fig.suptitle("Predicted vs observed contraction per horizon (dashed: equal)", fontsize=10)
    return fig, axes[:len(methods)]


def _fmt(v: float, spec: str = ".3g") -> str:
    return "–" if not math.isfinite(v) else format(v, spec)


def summary_table(rows: Sequence[SolverRow]) -> str:
    """Markdown: per method and B_x (runs without the certificate), scenarios ok /
    diverged / failed, medians over the ok scenarios of RMS(realized − nominal) and of
    the final ‖∇Φ‖, the share of converged horizons, and the median time per horizon (all
    but failed scenarios)."""
    rows = _plain(rows)
    head = ("| method | B_x | ok / diverged / failed | RMS(realized − nominal) [m], median | "
            "final ‖∇Φ‖, median | horizons converged | time per horizon [µs], median |")
    out = [head, "|" + "---|" * 7]
    for method in method_order(rows):
        for B in sorted({r.B_x for r in rows}):
            sel = [r for r in rows if r.method == method and r.B_x == B]
            if not sel:
                continue
            ok = [r for r in sel if r.status == "ok"]
            counts = "/".join(str(sum(r.status == s for r in sel))
                              for s in ("ok", "diverged", "failed"))
            rms = float(np.median([r.rms_realized_nominal for r in ok])) if ok else math.nan
            gn = float(np.median([r.final_grad_norm_median for r in ok])) if ok else math.nan
            done = [r for r in sel if r.status != "failed" and r.horizons]
            conv = (sum(r.converged * r.horizons for r in done) / sum(r.horizons for r in done)
                    if done else math.nan)
            tph = float(np.median([r.time_per_horizon for r in done])) * 1e6 if done \
                else math.nan
            out.append(f"| {method} | {B:g} | {counts} | {_fmt(rms, '.4g')} | {_fmt(gn, '.2e')} "
                       f"| {_fmt(100 * conv, '.0f')} % | {_fmt(tph, '.3g')} |")
    return "\n".join(out) + "\n"


def save_solver_figures(path: str | Path, out_dir: str | Path, *, dpi: int = 130
                        ) -> list[Path]:
    """Write the three figures (PNG) and ``solvers_summary.md`` for the study at ``path``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    with open_study(path) as study:
        rows = solver_rows(study)
        figs = {"solvers_tracking_vs_gradient": plot_tracking_vs_gradient(rows)[0],
                "solvers_time_per_horizon": plot_time_per_horizon(rows)[0],
                "solvers_contraction": plot_contraction(study, rows)[0]}
        for name, fig in figs.items():
            target = out / f"{name}.png"
            fig.savefig(target, dpi=dpi)
            written.append(target)
        table = out / "solvers_summary.md"
        table.write_text(summary_table(rows))
        written.append(table)
    return written


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fptmpc.analysis.solver_figures",
                                 description="Figures of the solver comparison study")
    ap.add_argument("study", help="HDF5 file written by fptmpc run studies/solvers.toml")
    ap.add_argument("-o", "--out", default="data/solver_figures", help="output folder")
    a = ap.parse_args(argv)
    for p in save_solver_figures(a.study, a.out):
        print(p)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

