"""Per-scenario compute of the 10,000-scenario grid (benchmarks/grid10k.toml) on one core:
``--n`` configurations drawn at random (seeded), each run warm in ``run_scenario``, best of
``--repeat``; the fast-loose-sharp preset in the same process as the baseline.  With two
workers the grid cannot run faster than n_scenarios x mean / 2.

    taskset -c 1 python benchmarks/bench_grid_sample.py --n 60 --repeat 2
"""

from __future__ import annotations

import argparse
import os
import random
import statistics
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

from bench_common import best_scenario_time  # noqa: E402

from fptmpc.engine.closed_loop import run_scenario  # noqa: E402
from fptmpc.engine.presets import paper_scenario  # noqa: E402
from fptmpc.studies.spec import load_study  # noqa: E402

GRID = Path(__file__).with_name("grid10k.toml")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=60)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    scenarios = load_study(GRID).expand()
    pick = random.Random(args.seed).sample(scenarios, args.n)
    preset = paper_scenario("fast-loose-sharp")
    run_scenario(preset)  # compile or load the kernels
    t_preset = best_scenario_time(preset, 5)
    times = [best_scenario_time(s.config, args.repeat) for s in pick]
    mean = statistics.fmean(times)
    print(f"load average {os.getloadavg()[0]:.2f}; fast-loose-sharp {t_preset * 1e3:.1f} ms; "
          f"{args.n} grid scenarios: mean {mean * 1e3:.1f} ms (min {min(times) * 1e3:.1f}, "
          f"max {max(times) * 1e3:.1f}); floor for {len(scenarios)} on 2 workers: "
          f"{len(scenarios) * mean / 2:.1f} s")


if __name__ == "__main__":
    main()
