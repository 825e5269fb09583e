"""Study-file cost: write time and bytes per scenario at each store level, the size of a
10,000-scenario grid, the time to load its table into pandas, and (optionally) a real
study end to end.

Parts (each prints a table; ``--part`` picks one, default all but ``e2e``):

* ``levels``: 40 distinct real results of 10 s paper-size scenarios (computed once
  here) are repeated to ``--rows`` rows (row i = result i mod 40, so no chunk holds a
  repeated row) and written the way the runner writes them (groups of ``--group`` rows
  per ``StudyStore.write``) at each level x compression x float32 choice.  Reported:
  write time per scenario (client wall time inside ``write``), file bytes per scenario
  (file / rows, and what the rows added to the freshly created file), and the ratio to
  today's schema 1 size (850 kB).
* ``grid``: a 10,000-scenario grid of 10 s paper scenarios at the default level
  (summary) written the same way: file size, and write time per scenario against the
  measured compute time per scenario of the same scenarios (``storage / compute``).
* ``table``: loading the 10,000-row table into pandas, ``open_study(p).to_dataframe()``,
  in a fresh interpreter (imports included) and again warm; whether numba was loaded.
* ``e2e``: a real study of ``--e2e-n`` paper-size 10 s scenarios run by ``run_study``
  on an embedded LocalCluster of ``--workers`` workers at the default level:
  throughput, compute, client write time (``RunReport.write_s``) / compute, file size.

    python benchmarks/bench_store.py [--part levels|grid|table|e2e] [--rows 400]
                                     [--group 20] [--e2e-n 200] [--workers 2]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from fptmpc.engine.closed_loop import run_scenario
from fptmpc.engine.config import config_replace
from fptmpc.engine.presets import PAPER_SCENARIOS, paper_scenario
from fptmpc.engine.result import ScenarioResult
from fptmpc.store.inputs import StoreOptions
from fptmpc.store.writer import StudyStore
from fptmpc.studies.spec import parse_study

ROOT = Path(__file__).resolve().parents[1]
SCHEMA1_BYTES = 850e3  # a 10 s paper scenario in a schema 1 file (the measurement)


def distinct_results() -> tuple[list[ScenarioResult], float]:
    """40 distinct real results of 10 s paper-size scenarios (the 8 paper scenarios'
    settings crossed with 5 values of controller.A and 2 of controller.Lambda, so that
    they share the nominal) and the mean compute seconds per scenario, measured after a
    warm-up run that compiles the kernels."""
    run_scenario(paper_scenario(PAPER_SCENARIOS[0]))
    out, secs = [], []
    for A in (-3.0, -2.0, -1.0, -0.6, -0.3):
        for A_x in (0.1, 0.05):
            for alpha in (6.0, 2.0):
                for lam in (1.0, 2.0):
                    cfg = config_replace(paper_scenario("fast-loose-sharp"), {
                        "controller.A": A, "cost.A_x": A_x, "cost.alpha_x": alpha,
                        "controller.Lambda": lam})
                    t0 = time.perf_counter()
                    out.append(run_scenario(cfg))
                    secs.append(time.perf_counter() - t0)
    return out, float(np.mean(secs))


def study_text(rows: int) -> str:
    text = (ROOT / "studies" / "paper.toml").read_text()
    reps = max(1, rows // 8)
    return text.replace('name = "paper"', f'name = "bench"\nrepeats = {reps}')


def write_rows(path: Path, rows: int, group: int, results: list[ScenarioResult],
               options: StoreOptions, compression: str) -> dict:
    """Write ``rows`` rows, row i = results[i % len(results)], ``group`` rows per write.
    With 40 distinct results every 40 consecutive rows differ, so no chunk (at most
    64 KiB: 40 summary rows) holds a repeated row."""
    st = parse_study(study_text(rows), source="bench.toml")
    sc = st.expand()
    if path.exists():
        path.unlink()
    with StudyStore.open(path, st, sc, options=options, compression=compression) as store:
        empty = path.stat().st_size
        spent = 0.0
        for lo in range(0, len(sc), group):
            batch = [(i, results[i % len(results)], 0.1)
                     for i in range(lo, min(lo + group, len(sc)))]
            t0 = time.perf_counter()
            store.write(batch)
            spent += time.perf_counter() - t0
    size = path.stat().st_size
    return {"rows": len(sc), "write_ms": 1e3 * spent / len(sc), "file_bytes": size,
            "bytes_per_scenario": size / len(sc),
            "added_per_scenario": (size - empty) / len(sc)}


def part_levels(args, results, compute_s, tmp: Path) -> list[dict]:
    choices = [("metrics", False, "auto"),
               ("summary", False, "auto"), ("summary", False, "none"),
               ("summary", True, "auto"),
               ("full", False, "auto"), ("full", False, "none"), ("full", False, "gzip"),
               ("full", True, "auto"), ("full", True, "gzip")]
    out = []
    print(f"\n## levels: {args.rows} rows (40 distinct 10 s paper-size results, repeated), "
          f"written {args.group} rows per write; compute {1e3 * compute_s:.0f} ms/scenario")
    print("| level | float32 | compression | write [ms/scenario] | file bytes/scenario | "
          "added by the rows | vs schema 1 | write / compute |")
    print("|---|---|---|---:|---:|---:|---:|---:|")
    for level, f32, comp in choices:
        r = write_rows(tmp / "levels.h5", args.rows, args.group, results,
                       StoreOptions(level=level, float32=f32), comp)
        r.update(level=level, float32=f32, compression=comp)
        out.append(r)
        print(f"| {level} | {'yes' if f32 else 'no'} | {comp} | {r['write_ms']:.2f} | "
              f"{r['bytes_per_scenario'] / 1e3:.1f} kB | "
              f"{r['added_per_scenario'] / 1e3:.1f} kB | "
              f"{r['bytes_per_scenario'] / SCHEMA1_BYTES:.3f} | "
              f"{r['write_ms'] / 1e3 / compute_s:.2%} |")
    return out


def part_grid(args, results, compute_s, tmp: Path) -> dict:
    path = tmp / "grid10k.h5"
    r = write_rows(path, 10_000, args.group, results, StoreOptions(), "auto")
    print(f"\n## grid: {r['rows']} scenarios of 10 s at the default level (summary)")
    print(f"file {r['file_bytes'] / 1e9:.3f} GB ({r['bytes_per_scenario'] / 1e3:.1f} kB "
          f"per scenario); write {r['write_ms']:.2f} ms per scenario = "
          f"{r['write_ms'] / 1e3 / compute_s:.2%} of the {1e3 * compute_s:.0f} ms compute "
          f"per scenario measured here (one core)")
    r["path"] = str(path)
    r["compute_ms"] = 1e3 * compute_s
    return r


_TABLE = """
import json, sys, time
t0 = time.perf_counter()
import pandas
t1 = time.perf_counter()
from fptmpc.analysis import open_study
t2 = time.perf_counter()
df = open_study(sys.argv[1]).to_dataframe()
t3 = time.perf_counter()
df = open_study(sys.argv[1]).to_dataframe()
t4 = time.perf_counter()
print(json.dumps({"pandas_s": t1 - t0, "import_s": t2 - t1, "first_s": t3 - t2,
                  "cold_s": t3 - t0, "warm_s": t4 - t3, "rows": len(df),
                  "cols": df.shape[1], "numba": "numba" in sys.modules}))
"""


def part_table(path: str) -> dict:
    res = subprocess.run([sys.executable, "-c", _TABLE, path], capture_output=True, text=True,
                         check=True)
    r = json.loads(res.stdout.strip().splitlines()[-1])
    print(f"\n## table: {r['rows']} rows x {r['cols']} columns into pandas")
    print(f"fresh interpreter: {r['cold_s']:.2f} s = import pandas {r['pandas_s']:.2f} s + "
          f"import fptmpc.analysis {r['import_s']:.2f} s + open and to_dataframe "
          f"{r['first_s']:.2f} s; again in the same interpreter: {r['warm_s']:.3f} s; "
          f"numba loaded: {r['numba']}")
    return r


def part_e2e(args, tmp: Path) -> dict:
    from fptmpc.studies.runner import open_client, run_study, warm_up

    text = study_text(args.e2e_n)
    st = parse_study(text, source="e2e.toml")
    st = dataclasses.replace(st, store=StoreOptions())  # the default level
    sc = st.expand()
    path = tmp / "e2e.h5"
    with open_client(None, args.workers) as client:
        warm_up(client, sc)
        with StudyStore.open(path, st, sc) as store, open(os.devnull, "w") as quiet:
            rep = run_study(sc, store, client, progress_stream=quiet)
    size = path.stat().st_size
    r = {"n": rep.ran, "wall_s": rep.wall_s, "compute_s": rep.compute_s,
         "write_s": rep.write_s, "file_bytes": size}
    print(f"\n## e2e: {rep.ran} scenarios of 10 s, {args.workers} workers, level summary")
    print(f"wall {rep.wall_s:.1f} s ({rep.ran / rep.wall_s:.2f} scenarios/s), compute "
          f"{rep.compute_s:.1f} s, client writes {rep.write_s:.2f} s = "
          f"{rep.write_s / rep.compute_s:.2%} of compute, file {size / 1e6:.1f} MB "
          f"({size / rep.ran / 1e3:.1f} kB per scenario)")
    return r


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--part", choices=("levels", "grid", "table", "e2e", "all"), default="all")
    ap.add_argument("--rows", type=int, default=400)
    ap.add_argument("--group", type=int, default=20)
    ap.add_argument("--e2e-n", type=int, default=200)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    print(f"# bench_store on {platform.node()} ({os.cpu_count()} CPUs), "
          f"python {platform.python_version()}")
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        if args.part in ("levels", "grid", "table", "all"):
            results, compute_s = distinct_results()
        if args.part in ("levels", "all"):
            part_levels(args, results, compute_s, tmp)
        if args.part in ("grid", "table", "all"):
            grid = part_grid(args, results, compute_s, tmp)
            part_table(grid["path"])
        if args.part == "e2e":
            part_e2e(args, tmp)


if __name__ == "__main__":
    main()
