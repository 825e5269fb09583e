"""Cost of the embedded cluster's TLS: the same study on 2 workers with and without it.

Runs ``studies/sensitivity.toml`` (1,080 paper-size scenarios, T SHORTENED to 2 s) into a
fresh HDF5 file on the embedded LocalCluster, once with its default temporary TLS
credentials and once over plain TCP, in ``--rounds`` interleaved rounds (this VM's speed
drifts with other tenants).  Kernels are compiled on every worker before timing.

Reported per round and mode: wall time of the run (submit to last write), compute (sum of
the per-scenario run times on the workers), overhead = (workers x wall - compute) /
compute (everything that is not scenario computation, as a fraction of compute; each run
normalised by its own compute, so it holds while the machine's speed drifts between
runs), client CPU per scenario.  The TLS cost is overhead_tls - overhead_tcp of the same
round; its median over rounds is the headline number.

    python benchmarks/bench_cluster_tls.py [--study studies/sensitivity.toml] [--rounds R]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

from fptmpc.store.writer import StudyStore
from fptmpc.studies.cluster import open_client
from fptmpc.studies.runner import run_study, warm_up
from fptmpc.studies.spec import load_study

ROOT = Path(__file__).resolve().parents[1]


def run_once(study, scenarios, workers: int, secure: bool, tmp: Path) -> dict:
    path = tmp / f"tls-{secure}.h5"
    t0 = time.perf_counter()
    with open_client(None, workers, secure=secure) as client:
        start_s = time.perf_counter() - t0
        assert client.scheduler.address.startswith("tls://" if secure else "tcp://")
        warm_up(client, scenarios)
        with StudyStore.open(path, study, scenarios, overwrite=True) as store, \
                open(os.devnull, "w") as quiet:
            c0 = time.process_time()
            rep = run_study(scenarios, store, client, progress_stream=quiet)
            cpu = time.process_time() - c0
    return {"wall_s": rep.wall_s, "compute_s": rep.compute_s, "start_s": start_s,
            "overhead": (workers * rep.wall_s - rep.compute_s) / rep.compute_s,
            "client_ms": 1e3 * cpu / rep.ran, "tasks": rep.n_tasks}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--study", default=str(ROOT / "studies" / "sensitivity.toml"))
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args(argv)
    study = load_study(args.study)
    scenarios = study.expand()
    print(f"study {args.study}: {len(scenarios)} scenarios, {args.workers} workers, "
          f"{os.cpu_count()} CPUs, load average at start {os.getloadavg()[0]:.2f}", flush=True)
    costs = []
    with tempfile.TemporaryDirectory(prefix="fptmpc-tls-") as tmp:
        for k in range(args.rounds):
            order = (True, False) if k % 2 == 0 else (False, True)
            res = {secure: run_once(study, scenarios, args.workers, secure, Path(tmp))
                   for secure in order}
            for secure in (True, False):
                r = res[secure]
                print(f"round {k + 1}, {'tls' if secure else 'tcp'}: wall {r['wall_s']:.2f} s, "
                      f"compute {r['compute_s']:.2f} s, overhead {100 * r['overhead']:.1f} % "
                      f"of compute, client CPU {r['client_ms']:.2f} ms per scenario, "
                      f"{r['tasks']} tasks, cluster start {r['start_s']:.1f} s", flush=True)
            cost = res[True]["overhead"] - res[False]["overhead"]
            costs.append(cost)
            cpu = res[True]["client_ms"] - res[False]["client_ms"]
            print(f"round {k + 1}: TLS cost {100 * cost:+.1f} % of compute (overhead "
                  f"difference), client CPU {cpu:+.2f} ms per scenario", flush=True)
    print(f"TLS cost: median {100 * statistics.median(costs):+.1f} % of compute over "
          f"{len(costs)} rounds (min {100 * min(costs):+.1f} %, max {100 * max(costs):+.1f} %)")
    print(f"load average at end {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
