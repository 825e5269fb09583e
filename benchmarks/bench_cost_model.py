"""The run-time model of ``fptmpc show`` (fptmpc.studies.runner.cost_units) against measured
scenario times on one core.

Each case is the paper scenario fast-loose-sharp with a few fields changed (horizon length,
solver method, eigenvalues on/off, T shortened where a run would be long), run warm in the
one-kernel loop (IPOPT: its Python loop); the best of ``--repeat`` runs.  The model's
seconds per unit are the geometric mean of measured ÷ units over all cases, so the ratio
column shows how well the model's *shape* follows the measurements (1 = exact; the
absolute speed is what ``fptmpc show --calibrate`` measures).

    taskset -c 1 python benchmarks/bench_cost_model.py --repeat 3
"""

from __future__ import annotations

import argparse
import math
import os

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

from bench_common import best_scenario_time  # noqa: E402

from fptmpc.engine.closed_loop import run_scenario  # noqa: E402
from fptmpc.engine.config import config_replace  # noqa: E402
from fptmpc.engine.presets import paper_scenario  # noqa: E402
from fptmpc.engine.result import horizon_count  # noqa: E402
from fptmpc.studies.runner import SECONDS_PER_UNIT, cost_units  # noqa: E402

CASES: list[tuple[str, dict]] = [
    ("paper (N = 6, fpt 100, eigenvalues)", {}),
    ("eigenvalues off", {"eigenvalues": False}),
    ("N = 30", {"N": 30}),
    ("N = 82 (dense eig, 240 unknowns)", {"N": 82}),
    ("N = 100 (banded eig)", {"N": 100}),
    ("N = 100, eigenvalues off", {"N": 100, "eigenvalues": False}),
    ("N = 300", {"N": 300}),
    ("N = 1000, T = 0.3 s", {"N": 1000, "T": 0.3}),
    ("N = 1000, eigenvalues off, T = 1 s", {"N": 1000, "eigenvalues": False, "T": 1.0}),
    ("newton", {"solver.method": "newton"}),
    ("newton, N = 100", {"solver.method": "newton", "N": 100}),
    ("fpt-newton", {"solver.method": "fpt-newton"}),
    ("fpt-newton, N = 100, eigenvalues off", {"solver.method": "fpt-newton", "N": 100,
                                              "eigenvalues": False}),
    ("anderson", {"solver.method": "anderson"}),
    ("fpt-scaled", {"solver.method": "fpt-scaled"}),
    ("fpt 1000 iterations, T = 2 s", {"solver.iterations": 1000, "T": 2.0}),
    ("ipopt, T = 2 s", {"solver.method": "ipopt", "T": 2.0}),
    ("ipopt, N = 100, eigenvalues off, T = 1 s", {"solver.method": "ipopt", "N": 100,
                                                  "eigenvalues": False, "T": 1.0}),
    ("dt_h = 1 ms, T = 1 s", {"dt_h": 0.001, "T": 1.0}),
    ("fixed A_opt", {"solver.A_opt_mode": "fixed"}),
    ("fixed A_opt, N = 100, eigenvalues off", {"solver.A_opt_mode": "fixed", "N": 100,
                                               "eigenvalues": False}),
]


def previous_units(cfg) -> float:
    """The model before this one: horizons x iterations x unknowns + steps (newton: up to
    10 iterations, each worth 8), with no eigenvalue, start, IPOPT or per-scenario term."""
    H = horizon_count(cfg.n_steps, cfg.steps_per_interval, cfg.N, cfg.chaining)
    if cfg.solver.method == "newton":
        iters = min(cfg.solver.newton_max_iter, 10) * 8
    else:
        iters = cfg.solver.iterations
    return float(H * iters * 3 * (cfg.N - 2) + cfg.n_steps)


def geometric_fit(rows, col: int) -> tuple[float, list[float]]:
    spu = math.exp(sum(math.log(r[1] / r[col]) for r in rows) / len(rows))
    return spu, [r[1] / (r[col] * spu) for r in rows]


def best_run(cfg, repeat: int) -> float:
    run_scenario(cfg)  # compile / warm
    return best_scenario_time(cfg, repeat)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    base = paper_scenario("fast-loose-sharp")
    rows = []
    for name, changes in CASES:
        cfg = config_replace(base, changes) if changes else base
        rows.append((name, best_run(cfg, args.repeat), cost_units(cfg), previous_units(cfg)))
    spu, ratios = geometric_fit(rows, 2)
    _, old_ratios = geometric_fit(rows, 3)
    print(f"load average {os.getloadavg()[0]:.2f}; best of {args.repeat}; seconds per unit "
          f"(geometric mean over the cases): {spu:.2e} (built-in {SECONDS_PER_UNIT:.0e}); "
          f"measured ÷ model {min(ratios):.2f}-{max(ratios):.2f} "
          f"(previous model, fitted the same way: {min(old_ratios):.2f}-{max(old_ratios):.2f})\n")
    print("| case | measured | model | measured ÷ model | measured ÷ previous model |")
    print("|---|---|---|---|---|")
    for (name, t, units, _), r, r_old in zip(rows, ratios, old_ratios, strict=True):
        print(f"| {name} | {t * 1e3:,.1f} ms | {units * spu * 1e3:,.1f} ms | {r:.2f} | "
              f"{r_old:.2f} |")


if __name__ == "__main__":
    main()
