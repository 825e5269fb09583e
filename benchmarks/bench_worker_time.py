"""Where a scenario's time goes inside a Dask worker, against the same scenarios in one process.

Runs the first ``--n`` scenarios of benchmarks/grid10k.toml twice through ``run_study``: on
the embedded 2-worker cluster and in-process (``synchronous``, pinned by the caller to one
core), with a ``run_fn`` that records per scenario its wall time, the CPU time of its
thread, and the time the thread spent runnable but waiting for a core (Linux
``/proc/thread-self/schedstat``).  Wall − CPU − run-queue wait is time the thread was
blocked (e.g. waiting for the GIL).

    python benchmarks/bench_worker_time.py --n 2000
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

GRID = Path(__file__).with_name("grid10k.toml")
LOG_ENV = "FPTMPC_BENCH_WORKER_LOG"


def _schedstat() -> tuple[float, float]:
    with open("/proc/thread-self/schedstat") as f:
        on_cpu, waiting = f.read().split()[:2]
    return int(on_cpu) * 1e-9, int(waiting) * 1e-9


def timed_run(cfg):
    """run_scenario with its wall, thread CPU and run-queue wait appended to a per-process
    log in the directory named by $FPTMPC_BENCH_WORKER_LOG."""
    from fptmpc.engine.closed_loop import run_scenario

    t0, c0, (_, q0) = time.perf_counter(), time.thread_time(), _schedstat()
    res = run_scenario(cfg)
    t1, c1, (_, q1) = time.perf_counter(), time.thread_time(), _schedstat()
    with open(Path(os.environ[LOG_ENV]) / f"{os.getpid()}.txt", "a") as f:
        f.write(f"{t1 - t0:.6f} {c1 - c0:.6f} {q1 - q0:.6f}\n")
    return res


def _summary(label: str, logdir: Path, run_s: float) -> None:
    rows = []
    for path in logdir.glob("*.txt"):
        lines = path.read_text().split("\n")
        rows += [tuple(map(float, ln.split())) for ln in lines[1:] if ln]  # first: warm-up
    wall, cpu, wait = (sorted(c) for c in zip(*rows, strict=True))
    blocked = [w - c - q for w, c, q in rows]

    def ms(v: list[float]) -> str:
        return f"{statistics.median(v) * 1e3:.1f} / {statistics.fmean(v) * 1e3:.1f}"

    print(f"| {label} | {len(rows)} | {run_s:.1f} | {ms(wall)} | {ms(cpu)} | {ms(wait)} | "
          f"{statistics.fmean(blocked) * 1e3:.2f} | {wall[int(0.99 * len(wall))] * 1e3:.1f} |")


def _run(n: int, scheduler: str | None, tmp: Path, label: str) -> None:
    from fptmpc.store.writer import StudyStore
    from fptmpc.studies.cluster import open_client
    from fptmpc.studies.runner import run_study
    from fptmpc.studies.spec import load_study

    logdir = tmp / label
    logdir.mkdir()
    os.environ[LOG_ENV] = str(logdir)  # inherited by the workers the cluster spawns
    study = load_study(GRID)
    scenarios = study.expand()[:n]
    store = StudyStore.open(tmp / f"{label}.h5", study, scenarios)
    try:
        with open_client(scheduler, 2) as client:
            t0 = time.perf_counter()
            run_study(scenarios, store, client, run_fn=timed_run, progress_stream=open(
                os.devnull, "w"))
            run_s = time.perf_counter() - t0
    finally:
        store.close()
    _summary(label, logdir, run_s)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=2000)
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f}; first {args.n} scenarios of {GRID.name}; "
          f"times per scenario, median / mean [ms]")
    print("| where | scenarios | run [s] | wall | thread CPU | run-queue wait | blocked "
          "(mean) | wall p99 |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    with tempfile.TemporaryDirectory() as tmp:
        _run(args.n, None, Path(tmp), "2 Dask workers")
        os.sched_setaffinity(0, {max(os.sched_getaffinity(0))})
        _run(args.n, "synchronous", Path(tmp), "in-process, 1 core")


if __name__ == "__main__":
    main()
