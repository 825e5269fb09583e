"""Closed-loop benchmark for plants with d > 1 coordinates (engine.closed_loop_vec).

Times, warm (the first run, which compiles the arm's vector kernels in this process, is
reported apart), best of --repeat, by the wall clock and by the CPU time of this thread (on
a shared machine the latter leaves out other jobs' time slices):
  * one two-link arm scenario of 10 s (examples/two_link_arm.py's: Table-1-like mismatch,
    Newton-KKT horizons, Δt = 1 ms, Δt_h = 50 ms, N = 6, eigenvalues on), split by
    simulate's timings into solver, eigenvalues, controller/plant tracking and the rest
    (the Python loop around them);
  * the same with the paper's fpt (100 iterations per horizon);
  * the d = 1 paper scenario (fast-loose-sharp, 10 s) in its compiled kernel, to compare
    against main (run this script there with --d1-only).

Run:  taskset -c 0 python benchmarks/bench_multidof_loop.py [--repeat 5] [--d1-only]
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import time  # noqa: E402

from fptmpc import engine  # noqa: E402
from fptmpc.engine.presets import paper_scenario  # noqa: E402

EXACT = {"m1": 1.0, "m2": 1.0, "I1": 1.0 / 12.0, "I2": 1.0 / 12.0}


def arm(T: float = 10.0, **changes) -> engine.ScenarioConfig:
    ch = {f"{r}.kind": "arm2" for r in ("exact", "approximate", "generator")}
    ch.update({"T": T, "solver.method": "newton", "controller.Lambda": 5.0,
               "controller.A": -1.0, "controller.phi_gain": 2.0,
               "nominal.amplitude": [0.3, 0.2], "nominal.omega": [2.0, 3.0],
               "cost.A_x": 0.05, "cost.A_u": [50.0, 20.0]})
    for k, v in EXACT.items():
        ch[f"approximate.params.{k}"] = 1.2 * v
        ch[f"generator.params.{k}"] = 0.9 * v
    ch.update(changes)
    return engine.config_replace(engine.ScenarioConfig(), ch)


def best(fn, repeat: int, clock=time.perf_counter) -> float:
    out = []
    for _ in range(repeat):
        t0 = clock()
        fn()
        out.append(clock() - t0)
    return min(out)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--d1-only", action="store_true")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()}")
    paper = paper_scenario("fast-loose-sharp")
    engine.run_scenario(paper)
    print(f"d = 1 paper scenario fast-loose-sharp (10 s): "
          f"{best(lambda: engine.run_scenario(paper), args.repeat):.3f} s (CPU "
          f"{best(lambda: engine.run_scenario(paper), args.repeat, time.thread_time):.3f} s)")
    if args.d1_only:
        return
    for label, cfg in (("arm, newton", arm()), ("arm, fpt 100 it", arm(**{
            "solver.method": "fpt"}))):
        t0 = time.perf_counter()
        r = engine.run_scenario(cfg)
        first = time.perf_counter() - t0
        wall = best(lambda cfg=cfg: engine.run_scenario(cfg), args.repeat)
        cpu = best(lambda cfg=cfg: engine.run_scenario(cfg), args.repeat, time.thread_time)
        timings: dict[str, float] = {}
        t0 = time.perf_counter()
        engine.simulate(cfg, timings=timings)
        total = time.perf_counter() - t0
        rest = total - sum(timings.values())
        H = r.arrays["t_horizon"].shape[0]
        print(f"{label} (10 s, {H} horizons, status {r.status}): first run {first:.1f} s, "
              f"warm {wall:.3f} s (CPU {cpu:.3f} s); split of one run {total:.3f} s: solver "
              f"{timings['solver']:.3f}, eigenvalues {timings['eigenvalues']:.3f}, tracking "
              f"{timings['controller']:.3f}, Python loop {rest:.3f} s "
              f"({rest / H * 1e6:.0f} us per horizon)")


if __name__ == "__main__":
    main()
