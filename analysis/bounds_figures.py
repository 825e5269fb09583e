"""Figures and the table of the saturation study (studies/saturation.toml, docs/bounds.md).

Reads the study file only.  Per scenario: the force limit (as a fraction of the 61.2 N peak
of the unconstrained run), adaptation, method, planner unaware/aware, anti-windup, status,
RMS(x − xᴺ), the fraction of the stored (every Δt_h) samples at which the applied force
differs from the requested one (the saturated fraction on the summary level's samples),
max |q̈Def| on those samples and the wall time per horizon (the scenario's wall time over
its horizons: planning, tracking and plant).  Run:

    python -m fptmpc.analysis.bounds_figures data/saturation.h5 -o docs/figures
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from fptmpc.analysis.reader import open_study

PEAK = 61.2  # [N] peak force of the unconstrained fast-loose-sharp run (the study's 100 %)


def rows(path: str) -> list[dict]:
    """One dict per scenario of the saturation study file ``path``."""
    out = []
    with open_study(path) as st:
        for name in st.names:
            sc = st.scenario(name)
            cfg = sc.config
            force, req = np.asarray(sc["force"]), np.asarray(sc["force_requested"])
            done = np.isfinite(force) & np.isfinite(req)
            acc_def = np.asarray(sc["acc_deformed"])
            n_h = np.count_nonzero(np.isfinite(np.asarray(sc["solver_iterations"], float)))
            out.append({
                "name": name,
                "limit": round(float(cfg["exact.u_max"]) / PEAK, 2),
                "A": float(cfg["controller.A"]),
                "method": cfg["solver.method"],
                "aware": bool(cfg.get("bounds.u_from_actuator", False)),
                "antiwindup": cfg.get("controller.antiwindup", "on"),
                "status": sc.status,
                "rms": float(sc.metrics["rms_realized_nominal"]),
                "saturated": float(np.mean(force[done] != req[done])) if done.any()
                else math.nan,
                "acc_def_max": float(np.nanmax(np.abs(acc_def))),
                "ms_per_horizon": 1e3 * sc.wall_time_s / max(n_h, 1),
            })
    return out


def markdown(table: list[dict]) -> str:
    head = ("| limit | A | method | planner | anti-windup | status | RMS(x − xᴺ) [mm] | "
            "saturated | max abs q̈Def [m/s²] | ms per horizon |")
    lines = [head, "|" + "---|" * 10]
    for r in sorted(table, key=lambda r: (-r["limit"], r["antiwindup"] != "on", r["A"],
                                          r["method"], r["aware"])):
        lines.append(f"| {r['limit']:.0%} | {r['A']:g} | {r['method']} | "
                     f"{'aware' if r['aware'] else 'unaware'} | {r['antiwindup']} | "
                     f"{r['status']} | {1e3 * r['rms']:.1f} | {r['saturated']:.0%} | "
                     f"{r['acc_def_max']:.0f} | {r['ms_per_horizon']:.2f} |")
    return "\n".join(lines)


def figures(path: str, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    table = rows(path)
    made = []
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharey=True)
    for ax, A in zip(axes, (-3.0, -0.3), strict=True):
        for method, color in (("fpt", "C0"), ("newton", "C1"), ("ipopt", "C2")):
            for aware, style in ((False, "--"), (True, "-")):
                pts = sorted((r["limit"], r["rms"]) for r in table
                             if r["A"] == A and r["method"] == method and r["aware"] == aware
                             and r["antiwindup"] == "on")
                if pts:
                    ax.plot([100 * p[0] for p in pts], [1e3 * p[1] for p in pts], style,
                            marker="o", color=color,
                            label=f"{method}, planner {'aware' if aware else 'unaware'}")
        ax.set_xlabel("force limit [% of the unconstrained peak, 61.2 N]")
        ax.set_title(f"{'fast' if A == -3.0 else 'slow'} adaptation (A = {A:g})")
        ax.set_yscale("log")
        ax.invert_xaxis()
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("RMS(x − xᴺ) [mm]")
    axes[1].legend(fontsize=7)
    fig.suptitle("Tracking error under a force limit (studies/saturation.toml)")
    fig.tight_layout()
    p = out / "bounds_tracking.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    made.append(p)

    pick = {r["antiwindup"]: r for r in table if r["limit"] == 0.3 and r["A"] == -3.0
            and r["method"] == "fpt" and not r["aware"]}
    fig, axes = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    for key, color in (("on", "C0"), ("off", "C3")):
        if key not in pick:
            continue
        with open_study(path) as st:
            s = st.scenario(pick[key]["name"])
            t = np.asarray(s["t"])[:np.asarray(s["force"]).shape[0]] \
                if np.asarray(s["t"]).shape[0] == np.asarray(s["force"]).shape[0] \
                else np.linspace(0, 10, np.asarray(s["force"]).shape[0])
            axes[0].plot(t, np.asarray(s["force_requested"]), color=color, lw=0.8,
                         label=f"requested u, anti-windup {key}")
            axes[1].plot(t, np.asarray(s["acc_deformed"]), color=color, lw=0.8,
                         label=f"q̈Def, anti-windup {key}")
    axes[0].axhline(18.4, color="k", lw=0.6, ls=":")
    axes[0].axhline(-18.4, color="k", lw=0.6, ls=":", label="force limit ±18.4 N")
    axes[0].set_ylabel("u [N]")
    axes[1].set_ylabel("q̈Def [m/s²]")
    axes[1].set_xlabel("t [s]")
    for ax in axes:
        ax.set_yscale("symlog", linthresh=50)
        ax.legend(fontsize=7, loc="upper right")
        ax.grid(alpha=0.3)
    fig.suptitle("Wind-up at a 30 % force limit (fast, fpt, planner unaware)")
    fig.tight_layout()
    p = out / "bounds_windup.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    made.append(p)
    return made


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study")
    ap.add_argument("-o", "--out", default="docs/figures")
    args = ap.parse_args()
    print(markdown(rows(args.study)))
    for p in figures(args.study, Path(args.out)):
        print(p)


if __name__ == "__main__":
    main()
