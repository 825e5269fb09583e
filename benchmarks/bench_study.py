"""Study throughput on the embedded LocalCluster: 1 vs 2 workers, overhead, storage cost.

Runs ``studies/sensitivity.toml`` (1,080 paper-size scenarios: dt = 1 ms, dt_h = 50 ms,
N = 6/8, 100 iterations per horizon; duration SHORTENED to T = 2 s from the paper's
10 s) into a fresh HDF5 file once per worker count, after compiling the kernels on every
worker (compile time is reported separately, not counted as run time).

Reported per worker count:
  * throughput [scenarios/s] = scenarios / wall time of the run (submit to last write);
  * compute = sum of the per-scenario run times measured on the workers;
  * overhead = (workers x wall - compute) / compute: everything that is not scenario
    computation (scheduling, transfer, the client's HDF5 writes competing for the cores,
    idle tails), as a fraction of compute (target < 5 %);
  * write time per scenario (client, inside StudyStore.write) and file size per scenario.
  * client CPU per scenario: CPU seconds of this process (Dask client, scheduler,
    nannies and the HDF5 writes all live here) during the run, per scenario.
Parallel speed-up = throughput(2 workers) / throughput(1 worker) (target >= 1.8).

This VM's speed drifts by up to +-20 % over tens of seconds (other tenants), so the
worker counts are measured in ``--rounds`` interleaved rounds (1, 2, 1, 2, ...): the
speed-up is the median over rounds of the ratio within a round, and every round is
printed.

    python benchmarks/bench_study.py [--study studies/sensitivity.toml] [--limit K] [--rounds R]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

from fptmpc.store.writer import StudyStore
from fptmpc.studies.runner import open_client, run_study, warm_up
from fptmpc.studies.spec import load_study

ROOT = Path(__file__).resolve().parents[1]


def bench(scenarios, study, workers: int, tmp: Path, batch_size: int | None) -> dict:
    path = tmp / f"bench-{workers}w.h5"
    t0 = time.perf_counter()
    with open_client(None, workers) as client:
        t_cluster = time.perf_counter() - t0
        warm = warm_up(client, scenarios)
        with StudyStore.open(path, study, scenarios, overwrite=True) as store, \
                open(os.devnull, "w") as quiet:
            c0 = time.process_time()
            rep = run_study(scenarios, store, client, batch_size=batch_size,
                            progress_stream=quiet)
            client_cpu = time.process_time() - c0
    n = rep.ran
    size = path.stat().st_size
    return {
        "workers": workers, "n": n, "wall_s": rep.wall_s, "rate": n / rep.wall_s,
        "compute_s": rep.compute_s,
        "overhead": (workers * rep.wall_s - rep.compute_s) / rep.compute_s,
        "write_ms": 1e3 * rep.write_s / n, "write_frac": rep.write_s / rep.compute_s,
        "size_kib": size / n / 1024, "file_mib": size / 2**20,
        "tasks": rep.n_tasks, "mean_batch": n / rep.n_tasks,
        "cluster_s": t_cluster, "warm_s": max(warm.values()), "counts": rep.counts,
        "scn_ms": 1e3 * rep.compute_s / n, "client_ms": 1e3 * client_cpu / n,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--study", default=str(ROOT / "studies" / "sensitivity.toml"))
    ap.add_argument("--limit", type=int, help="only the first K scenarios (quick check)")
    ap.add_argument("--batch-size", type=int, help="fixed batch size (default: adaptive)")
    ap.add_argument("--workers", default="1,2", help="comma-separated worker counts")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds (default 3)")
    args = ap.parse_args(argv)

    study = load_study(args.study)
    scenarios = study.expand()[: args.limit] if args.limit else study.expand()
    T = sorted({s.config.T for s in scenarios})
    print(f"study {args.study}: {len(scenarios)} scenarios, T = {T} s, "
          f"python {platform.python_version()}, {os.cpu_count()} CPUs, "
          f"load average at start {os.getloadavg()[0]:.2f}", flush=True)
    ap_workers = [int(x) for x in args.workers.split(",")]
    rounds = []
    with tempfile.TemporaryDirectory(prefix="fptmpc-bench-") as tmp:
        for k in range(args.rounds):
            rows = []
            for w in ap_workers:
                r = bench(scenarios, study, w, Path(tmp), args.batch_size)
                rows.append(r)
                print(f"round {k + 1}, {w} worker(s): {r['rate']:.1f} scenarios/s ({r['n']} in "
                      f"{r['wall_s']:.1f} s; {r['scn_ms']:.1f} ms compute per scenario), overhead "
                      f"{100 * r['overhead']:.1f} % of compute, client CPU "
                      f"{r['client_ms']:.2f} ms per scenario, write {r['write_ms']:.2f} ms per "
                      f"scenario ({100 * r['write_frac']:.1f} % of compute), file "
                      f"{r['size_kib']:.0f} KiB per scenario ({r['file_mib']:.0f} MiB), "
                      f"{r['tasks']} tasks (mean batch {r['mean_batch']:.1f}), cluster start "
                      f"{r['cluster_s']:.1f} s, compile {r['warm_s']:.1f} s per worker, "
                      f"{r['counts']}", flush=True)
            rounds.append(rows)
            if len(rows) >= 2:
                print(f"round {k + 1} speed-up {rows[-1]['workers']} vs {rows[0]['workers']} "
                      f"worker(s): {rows[-1]['rate'] / rows[0]['rate']:.2f}x", flush=True)
    if len(ap_workers) >= 2:
        ratios = sorted(rs[-1]["rate"] / rs[0]["rate"] for rs in rounds)
        print(f"speed-up {ap_workers[-1]} vs {ap_workers[0]} worker(s): median "
              f"{statistics.median(ratios):.2f}x over {len(ratios)} rounds "
              f"(min {ratios[0]:.2f}x, max {ratios[-1]:.2f}x)")
        for j, w in enumerate(ap_workers):
            best = max(rs[j]["rate"] for rs in rounds)
            ov = statistics.median(rs[j]["overhead"] for rs in rounds)
            print(f"{w} worker(s): best {best:.1f} scenarios/s, median overhead "
                  f"{100 * ov:.1f} % of compute")
    print(f"load average at end {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
