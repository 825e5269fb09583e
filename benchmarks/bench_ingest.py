"""Ingest capacity of one client and one scheduler: how many worker cores they can feed.

Workers here do not compute: they replay precomputed results of real 10 s paper-size
scenarios (dt = 1 ms, dt_h = 50 ms, N = 6, 100 fpt iterations, eigenvalues every horizon;
20 distinct results computed once by this script, ``Replay``), so the client and the
scheduler receive results as fast as a large cluster would deliver them.  Everything
after the scenario's run is the real code: the worker's reduction into batch blocks,
the transfer, the scheduler, the client's HDF5 writes, progress and status.

Parts (``--part``):

* ``marginal``: the client's and the scheduler's CPU per scenario, measured as a
  1,000-scenario run against a 10-scenario run (the difference, so start-up costs
  cancel) on an external ``dask scheduler`` with ``--workers`` ``dask worker``
  processes on loopback.  Client CPU: the client process's own (``resource``), split
  into the whole process (study expansion, file creation, run, close) and the run loop
  (``run_study``); scheduler CPU: ``/proc/<pid>/stat`` of the scheduler process.
* ``ingest``: a simulated large cluster, ``--workers`` replaying worker processes on an
  external scheduler, ``--n`` scenarios per store level: ingest scenarios/s and MB/s
  (bytes the file gained / wall time of the run), the client's and the scheduler's CPU
  per scenario, and "worker cores one client can feed" = the scenario cost divided by the
  larger of the two CPU costs per scenario.
* ``write``: the client's HDF5 writes alone, without Dask (:func:`write_only`).
* ``bigfile``: a 100,000-scenario summary-level file built through the real writer from
  the precomputed results (no scenario is run), then the times to open it, report its
  status, build its table (``open_study(f).to_dataframe()``) and check it, and two
  resumes (each in a fresh interpreter, the study's expansion timed apart): of the file
  as its writer closed it, and after a client killed in the middle of a write.

    python benchmarks/bench_ingest.py --part marginal [--workers 2]
    python benchmarks/bench_ingest.py --part ingest [--workers 8] [--n 4000]
    python benchmarks/bench_ingest.py --part bigfile [--n 100000] [--out F.h5 [--reuse]]
    python benchmarks/bench_ingest.py --part write [--n 4000] [--level summary]

This VM has 2 cores shared with other jobs: replaying workers, the scheduler and the
client compete for them, so every rate here is a lower bound of what one client core
and one scheduler core do on a machine of their own (the CPU figures per scenario are
the transferable numbers).
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import resource
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = Path(tempfile.gettempdir()) / f"fptmpc-bench-ingest-{os.getuid()}.pkl"


#: grid axes of the benchmark studies (each of at most 50 values)
AXES = (("controller.A", -3.0, -0.3), ("controller.Lambda", 0.5, 2.75),
        ("cost.A_x", 0.05, 0.2), ("cost.alpha_x", 2.0, 6.5))


def _axis_lengths(n: int) -> list[int]:
    out = []
    while n > 1:
        k = next(d for d in range(min(n, 50), 0, -1) if n % d == 0)
        if k == 1:
            raise ValueError(f"--n {n}: needs factors of at most 50")
        out.append(k)
        n //= k
    if len(out) > len(AXES):
        raise ValueError(f"--n: at most {len(AXES)} axes of 50 values")
    return out or [1]


def study_text(n: int, level: str = "summary") -> str:
    """A study of ``n`` distinct 10 s paper-size scenarios (a grid of short axes)."""
    lines = []
    for (key, lo, hi), k in zip(AXES, _axis_lengths(n), strict=False):
        values = ", ".join(f"{lo + (hi - lo) * i / max(k - 1, 1):.9f}" for i in range(k))
        lines.append(f'"{key}" = [{values}]')
    return (f'[study]\nname = "ingest{n}"\n[store]\nlevel = "{level}"\n[base]\nT = 10.0\n'
            f'controller.phi_gain = 3.0\n[grid]\n' + "\n".join(lines) + "\n")


def precompute(path: Path = RESULTS, k: int = 20) -> list:
    """``k`` distinct real results of 10 s scenarios (computed once, kept in ``path``)."""
    if path.exists():
        with open(path, "rb") as fh:
            return pickle.load(fh)
    from fptmpc.engine.closed_loop import run_scenario
    from fptmpc.studies.spec import parse_study

    out = [run_scenario(s.config) for s in parse_study(study_text(k)).expand()]
    with open(path, "wb") as fh:
        pickle.dump(out, fh)
    return out


class Replay:
    """A run function that returns one of the precomputed results (no compute)."""

    def __init__(self, path: str, secs: float = 0.0) -> None:
        self.path, self.secs = path, secs
        self._results = None

    def __call__(self, cfg):
        if self._results is None:
            with open(self.path, "rb") as fh:
                self._results = pickle.load(fh)
        if self.secs:
            time.sleep(self.secs)
        key = (cfg.controller.A, cfg.controller.Lambda, cfg.cost.A_x, cfg.cost.alpha_x)
        return self._results[sum(int(abs(v) * 1e6) for v in key) % len(self._results)]

    def __getstate__(self):
        return {"path": self.path, "secs": self.secs}

    def __setstate__(self, state):
        self.path, self.secs, self._results = state["path"], state["secs"], None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def proc_cpu(pid: int) -> float:
    """CPU seconds (user + system) of process ``pid`` and its reaped children so far."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return sum(int(fields[i]) for i in (11, 12)) / os.sysconf("SC_CLK_TCK")


class ExternalCluster:
    """``dask scheduler`` + ``dask worker --nworkers W --nthreads 1`` on 127.0.0.1."""

    def __init__(self, workers: int) -> None:
        self.workers = workers
        port = _free_port()
        self.address = f"tcp://127.0.0.1:{port}"
        env = {**os.environ, "OMP_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}
        py = sys.executable
        self.sched = subprocess.Popen(
            [py, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port",
             str(port), "--no-dashboard"], env=env, stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL)
        self.work = subprocess.Popen(
            [py, "-m", "distributed.cli.dask_worker", self.address, "--nworkers",
             str(workers), "--nthreads", "1", "--no-dashboard", "--no-nanny"
             if workers == 1 else "--nanny"], env=env, stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL)

    def wait(self) -> None:
        from distributed import Client

        with Client(self.address, timeout=60) as c:
            c.wait_for_workers(self.workers, timeout=120)

    def close(self) -> None:
        for p in (self.work, self.sched):
            p.terminate()
        for p in (self.work, self.sched):
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


def client_run(address: str, n: int, level: str, out: str, batch_size: int | None,
               scenario_s: float = 0.0) -> dict:
    """One client process: expand, create, run, close; its own CPU split by phase."""
    from distributed import Client

    from fptmpc.store.writer import StudyStore
    from fptmpc.studies.runner import run_study
    from fptmpc.studies.spec import parse_study

    def cpu() -> float:
        r = resource.getrusage(resource.RUSAGE_SELF)
        return r.ru_utime + r.ru_stime

    c0 = cpu()
    study = parse_study(study_text(n, level), source=f"ingest{n}.toml")
    scenarios = study.expand()
    c1 = cpu()
    with Client(address, timeout=60) as client:
        c2 = cpu()
        with StudyStore.open(out, study, scenarios, overwrite=True) as store, \
                open(os.devnull, "w") as quiet:
            c3 = cpu()
            prof = None
            if os.environ.get("FPTMPC_BENCH_PROFILE"):  # cProfile of the run loop
                import cProfile

                prof = cProfile.Profile(time.thread_time)  # the main thread's CPU
                prof.enable()
            w0 = time.perf_counter()
            m0 = time.thread_time()
            rep = run_study(scenarios, store, client, run_fn=Replay(str(RESULTS), scenario_s),
                            batch_size=batch_size, progress_stream=quiet)
            wall = time.perf_counter() - w0
            run_main = time.thread_time() - m0
            if prof is not None:
                prof.disable()
                prof.dump_stats(os.environ["FPTMPC_BENCH_PROFILE"] + f".{n}")
            c4 = cpu()
            main_cpu = _thread_cpu(True)
        c5 = cpu()
    size = os.path.getsize(out)
    return {"n": n, "expand": c1 - c0, "connect": c2 - c1, "open": c3 - c2, "run": c4 - c3,
            "run_main": run_main, "close": c5 - c4, "total": c5 - c0,
            "main_thread": main_cpu, "wall": wall,
            "tasks": rep.n_tasks, "bytes": size, "write_s": rep.write_s, "counts": rep.counts}


def _thread_cpu(main: bool) -> float:
    """CPU seconds of this process's main thread (``main``) or of its other threads
    (the Dask client's communication thread among them)."""
    import threading

    import psutil

    me = threading.main_thread().native_id
    return sum(t.user_time + t.system_time for t in psutil.Process().threads()
               if (t.id == me) == main)


def _client_subprocess(address: str, n: int, level: str, out: Path,
                       batch_size: int | None, sched_pid: int, scenario_s: float) -> dict:
    s0 = proc_cpu(sched_pid)
    args = [sys.executable, __file__, "--client-run", address, "--n", str(n), "--level",
            level, "--out", str(out), "--scenario-s", str(scenario_s)]
    if batch_size:
        args += ["--batch-size", str(batch_size)]
    res = subprocess.run(args, capture_output=True, text=True, timeout=1800)
    if res.returncode != 0:
        raise RuntimeError(res.stderr[-3000:])
    row = json.loads(res.stdout.strip().splitlines()[-1])
    row["sched"] = proc_cpu(sched_pid) - s0
    return row


def idle_rate(pid: int, secs: float = 3.0) -> float:
    """CPU seconds per second process ``pid`` uses meanwhile (e.g. an idle scheduler's
    heartbeats and bookkeeping)."""
    c0 = proc_cpu(pid)
    time.sleep(secs)
    return (proc_cpu(pid) - c0) / secs


def marginal(workers: int, sizes: tuple[int, int], level: str, rounds: int,
             batch_size: int | None, scenario_s: float) -> None:
    precompute()
    cl = ExternalCluster(workers)
    try:
        cl.wait()
        with tempfile.TemporaryDirectory(prefix="fptmpc-ingest-") as tmp:
            _client_subprocess(cl.address, sizes[0], level, Path(tmp) / "w.h5",
                               batch_size, cl.sched.pid, 0.0)  # workers load the results
            for r in range(rounds):
                idle = idle_rate(cl.sched.pid)
                small, big = (_client_subprocess(cl.address, n, level, Path(tmp) / f"m{n}.h5",
                                                 batch_size, cl.sched.pid, scenario_s)
                              for n in sizes)
                dn = big["n"] - small["n"]
                per = {k: 1e6 * (big[k] - small[k]) / dn
                       for k in ("expand", "open", "run", "close", "total", "sched", "main_thread")}
                beyond = per["sched"] - 1e6 * idle * (big["wall"] - small["wall"]) / dn
                print(f"round {r + 1}, level {level}, {workers} workers: marginal CPU per "
                      f"scenario [us]: client total {per['total']:.0f} (expand "
                      f"{per['expand']:.0f}, file creation {per['open']:.0f}, run loop "
                      f"{per['run']:.0f}, close {per['close']:.0f}; main thread over the whole "
                      f"process {per['main_thread']:.0f}), scheduler "
                      f"{per['sched']:.0f} ({beyond:.0f} beyond its idle {1e3 * idle:.0f} ms/s); "
                      f"{big['tasks']} tasks for {big['n']}, wall "
                      f"{big['wall']:.2f} s ({big['n'] / big['wall']:.0f} scenarios/s), "
                      f"{big['counts']}", flush=True)
    finally:
        cl.close()


def build_big_file(path: Path, n: int, level: str = "summary", block: int = 500,
                   leave: int = 0) -> dict:
    """A study file of ``n`` scenarios written through the real writer: the results
    (precomputed, row i = result i mod 20) packed into blocks as workers pack them and
    written 20 blocks per write, as the client groups them; the last ``leave`` rows
    stay pending.  Every block of ``block`` rows holds the same results (``block`` is a
    multiple of 20), so one block is packed and written under each block's indices."""
    import dataclasses

    from fptmpc.store.block import pack_batch
    from fptmpc.store.writer import StudyStore
    from fptmpc.studies.spec import parse_study

    results = precompute()
    t0 = time.perf_counter()
    study = parse_study(study_text(n, level), source=f"ingest{n}.toml")
    scenarios = study.expand()
    t1 = time.perf_counter()
    configs = {s.index: s.config for s in scenarios}
    pack = write = 0.0
    upto = n - leave
    with StudyStore.open(path, study, scenarios, overwrite=True) as store:
        t2 = time.perf_counter()
        p0 = time.perf_counter()
        one = pack_batch([(i, results[i % len(results)], 0.01) for i in range(block)],
                         configs, study.store).blocks
        pack = time.perf_counter() - p0
        for a in range(0, upto, 20 * block):
            blocks = [dataclasses.replace(blk, index=blk.index + b)
                      for b in range(a, min(upto, a + 20 * block), block) for blk in one]
            p1 = time.perf_counter()
            store.write_blocks(blocks)
            write += time.perf_counter() - p1
    return {"expand_s": t1 - t0, "create_s": t2 - t1, "pack_s": pack, "write_s": write,
            "bytes": path.stat().st_size}


#: a client killed in the middle of a write: resumes ``P`` (its last ``LEAVE`` rows
#: pending) and dies in the write of those rows, half way through its arrays
KILLED_WRITE = """
import dataclasses, os, signal, sys
sys.path.insert(0, {bench!r})
import bench_ingest as B
import fptmpc.store.writer as W
from fptmpc.store.block import pack_batch
from fptmpc.studies.spec import parse_study
n, leave, block = {n}, {leave}, 500
study = parse_study(B.study_text(n), source=f"ingest{{n}}.toml")
scenarios = study.expand()
configs = {{s.index: s.config for s in scenarios}}
results = B.precompute()
one = pack_batch([(i, results[i % len(results)], 0.01) for i in range(block)], configs,
                 study.store).blocks
calls = [0]
put = W._put_runs
def dying(ds, idx, values):
    calls[0] += 1
    if calls[0] == 8:
        os.kill(os.getpid(), signal.SIGKILL)
    put(ds, idx, values)
W._put_runs = dying
store = W.StudyStore.open({path!r}, study, scenarios)
store.write_blocks([dataclasses.replace(blk, index=blk.index + b)
                    for b in range(n - leave, n, block) for blk in one])
"""

#: a resume in a fresh interpreter: the study's expansion, then ``StudyStore.open`` (the
#: resume's check) timed apart
RESUME = """
import sys, time
sys.path.insert(0, {bench!r})
import bench_ingest as B
from fptmpc.store.writer import StudyStore
from fptmpc.studies.spec import parse_study
e0 = time.perf_counter()
study = parse_study(B.study_text({n}), source="ingest{n}.toml")
scenarios = study.expand()
e1 = time.perf_counter()
with StudyStore.open({path!r}, study, scenarios) as store:
    t1 = time.perf_counter()
    pending = len(store.pending())
print(e1 - e0, t1 - e1, pending)
"""


def write_only(n: int, level: str, per_write: int, reps: int = 3, block: int = 250) -> None:
    """The client's HDF5 writes alone (no Dask): ``n`` precomputed results packed into
    blocks of ``block`` rows as workers pack them, written ``per_write`` blocks per
    write in the order they arrive from 8 workers (shuffled within each 8), into a new
    file ``reps`` times; the main thread's CPU per scenario of ``write_blocks``."""
    import random

    from fptmpc.store.block import pack_batch
    from fptmpc.store.writer import StudyStore
    from fptmpc.studies.spec import parse_study

    results = precompute()
    study = parse_study(study_text(n, level), source=f"ingest{n}.toml")
    scenarios = study.expand()
    configs = {s.index: s.config for s in scenarios}
    blocks = [blk for b in range(0, n, block) for blk in pack_batch(
        [(i, results[i % len(results)], 0.01) for i in range(b, min(n, b + block))],
        configs, study.store).blocks]
    order = list(range(len(blocks)))
    rng = random.Random(1)
    for i in range(0, len(order), 8):
        seg = order[i:i + 8]
        rng.shuffle(seg)
        order[i:i + 8] = seg
    per = []
    with tempfile.TemporaryDirectory(prefix="fptmpc-write-") as tmp:
        for _ in range(reps):
            with StudyStore.open(Path(tmp) / "w.h5", study, scenarios, overwrite=True) as st:
                t0 = time.thread_time()
                for i in range(0, len(order), per_write):
                    st.write_blocks([blocks[j] for j in order[i:i + per_write]])
                per.append(1e6 * (time.thread_time() - t0) / n)
    print(f"{level}: writes of {per_write} blocks of {block} rows, {n} scenarios: "
          f"{', '.join(f'{p:.1f}' for p in per)} us CPU per scenario (min "
          f"{min(per):.1f})", flush=True)


#: scenario costs [s] of the capacity table: a paper scenario with lanes and today, and
#: longer scenarios
COSTS = (0.010, 0.019, 0.1, 1.0)


def ingest(workers: int, sizes: dict[str, int], scenario_s: float,
           batch_size: int | None) -> None:
    """Every store level on one simulated cluster: rates, CPU per scenario, capacity."""
    precompute()
    cl = ExternalCluster(workers)
    rows = []
    try:
        cl.wait()
        with tempfile.TemporaryDirectory(prefix="fptmpc-ingest-") as tmp:
            _client_subprocess(cl.address, 10, "summary", Path(tmp) / "w.h5", None,
                               cl.sched.pid, 0.0)  # workers load the results
            for level, n in sizes.items():
                idle = idle_rate(cl.sched.pid)
                out = Path(tmp) / f"{level}.h5"
                small = _client_subprocess(cl.address, 10, level, out, batch_size,
                                           cl.sched.pid, scenario_s)
                big = _client_subprocess(cl.address, n, level, out, batch_size,
                                         cl.sched.pid, scenario_s)
                dn = big["n"] - small["n"]
                r = {"level": level, "n": n, "rate": n / big["wall"],
                     "mb_s": (big["bytes"] - small["bytes"]) / big["wall"] / 1e6,
                     "kb": (big["bytes"] - small["bytes"]) / dn / 1e3,
                     "client_us": 1e6 * (big["run"] - small["run"]) / dn,
                     "main_us": 1e6 * (big["run_main"] - small["run_main"]) / dn,
                     "sched_us": 1e6 * (big["sched"] - small["sched"]) / dn,
                     "idle_us": 1e6 * idle * (big["wall"] - small["wall"]) / dn,
                     "tasks": big["tasks"], "write_us": 1e6 * big["write_s"] / n}
                rows.append(r)
                print(f"{level}: {n} scenarios on {workers} replaying workers "
                      f"({1e3 * scenario_s:g} ms each): {r['rate']:.0f} scenarios/s, "
                      f"{r['mb_s']:.1f} MB/s into the file ({r['kb']:.1f} kB per scenario), "
                      f"client run loop {r['client_us']:.0f} us CPU per scenario (main thread "
                      f"{r['main_us']:.0f}, HDF5 writes "
                      f"{r['write_us']:.0f} us wall), scheduler {r['sched_us']:.0f} us "
                      f"({r['sched_us'] - r['idle_us']:.0f} beyond its idle rate), "
                      f"{r['tasks']} tasks, {big['counts']}", flush=True)
    finally:
        cl.close()
    print("\nworker cores one client (and one scheduler) can feed, from the CPU per "
          "scenario above (the larger of the client's run loop and the scheduler's "
          "beyond-idle cost)")
    print("| level | " + " | ".join(f"{1e3 * c:g} ms scenario" for c in COSTS) + " |")
    print("|---|" + "---:|" * len(COSTS))
    for r in rows:
        per = max(r["client_us"], r["sched_us"] - r["idle_us"], 1.0) * 1e-6
        print(f"| {r['level']} | " + " | ".join(f"{c / per:,.0f}" for c in COSTS) + " |")


#: timed in a fresh interpreter each: what a user does with a finished large file
BIG_STEPS = {
    "open": "from fptmpc.analysis import open_study\nst = open_study(P)\n",
    "status": "from fptmpc.store.read import read_status\nread_status(P)\n",
    "table": "from fptmpc.analysis import open_study\nopen_study(P).to_dataframe()\n",
    "check": "from fptmpc.store.read import check_study\ncheck_study(P, thorough=False)\n",
    "check_thorough": "from fptmpc.store.read import check_study\ncheck_study(P)\n",
}


def time_fresh(code: str, path: Path) -> tuple[float, float]:
    """(seconds of ``code`` alone, seconds of the whole fresh interpreter)."""
    script = ("import time\nt0 = time.perf_counter()\nP = " + repr(str(path)) + "\n" + code
              + "print(time.perf_counter() - t0)\n")
    w0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=600)
    wall = time.perf_counter() - w0
    if res.returncode != 0:
        raise RuntimeError(res.stderr[-2000:])
    return float(res.stdout.strip().splitlines()[-1]), wall


def _resume(path: Path, n: int) -> tuple[float, float, int]:
    """(expansion s, StudyStore.open s, pending rows) of a resume in a fresh interpreter."""
    res = subprocess.run([sys.executable, "-c", RESUME.format(
        bench=str(Path(__file__).parent), n=n, path=str(path))], capture_output=True,
        text=True, timeout=3600)
    if res.returncode != 0:
        raise RuntimeError(res.stderr[-2000:])
    e, t, p = res.stdout.split()
    return float(e), float(t), int(p)


def bigfile(n: int, keep: str | None, reuse: bool = False, leave: int = 1000) -> None:
    """The big file's steps, then two resumes: of the file as its last writer closed it
    (``leave`` rows pending) and after a client killed in the middle of the write of
    those rows."""
    with tempfile.TemporaryDirectory(prefix="fptmpc-big-") as tmp:
        path = Path(keep) if keep else Path(tmp) / f"big{n}.h5"
        b = None if reuse and path.exists() else build_big_file(path, n, leave=leave)
        if b is not None:
            print(f"built {n} scenarios at the summary level ({leave} left pending): "
                  f"{b['bytes'] / 1e9:.2f} GB ({b['bytes'] / n / 1e3:.1f} kB per scenario); "
                  f"expand {b['expand_s']:.1f} s, create {b['create_s']:.1f} s, pack one "
                  f"block (worker side) {b['pack_s']:.1f} s, write {b['write_s']:.1f} s "
                  f"({1e6 * b['write_s'] / n:.0f} us per scenario, "
                  f"{b['bytes'] / b['write_s'] / 1e6:.0f} MB/s)", flush=True)
        for name, code in BIG_STEPS.items():
            inner, whole = time_fresh(code, path)
            print(f"{name}: {inner:.2f} s ({whole:.2f} s for the fresh interpreter, imports "
                  f"included)", flush=True)
        e, t, p = _resume(path, n)
        print(f"resume of the closed file: study expansion {e:.1f} s, resume check "
              f"(StudyStore.open) {t:.2f} s, {p} pending", flush=True)
        kill = subprocess.run([sys.executable, "-c", KILLED_WRITE.format(
            bench=str(Path(__file__).parent), n=n, leave=leave, path=str(path))],
            capture_output=True, text=True, timeout=3600)
        if kill.returncode != -9:
            raise RuntimeError(f"the writer was to be killed: {kill.stderr[-2000:]}")
        e, t, p = _resume(path, n)
        print(f"resume after a client killed in a write: study expansion {e:.1f} s, resume "
              f"check (StudyStore.open) {t:.2f} s, {p} pending", flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--part", choices=("marginal", "ingest", "bigfile", "write"),
                    default="marginal")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--level", default="summary")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--batch-size", type=int)
    ap.add_argument("--scenario-s", type=float, default=0.019,
                    help="seconds each replayed scenario takes on its worker (a sleep; "
                         "default 0.019, a paper scenario's cost before lanes)")
    ap.add_argument("--reuse", action="store_true",
                    help="bigfile: time the file given by --out without building it again")
    ap.add_argument("--client-run")
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    if args.client_run:
        print(json.dumps(client_run(args.client_run, args.n, args.level, args.out,
                                    args.batch_size, args.scenario_s)))
        return 0
    print(f"python {sys.version.split()[0]}, {os.cpu_count()} CPUs, load average at start "
          f"{os.getloadavg()[0]:.2f}", flush=True)
    if args.part == "ingest":
        ingest(args.workers, {"metrics": args.n, "summary": args.n,
                              "full": max(20, args.n // 8)}, args.scenario_s, args.batch_size)
    if args.part == "bigfile":
        bigfile(args.n, args.out, args.reuse)
    if args.part == "write":
        write_only(args.n, args.level, 4)
    if args.part == "marginal":
        marginal(args.workers, (10, args.n), args.level, args.rounds, args.batch_size,
                 args.scenario_s)
    print(f"load average at end {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
