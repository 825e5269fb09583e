"""Sampled studies: the time to read and expand a 10,000-draw study file (draws included),
beside the 10,000-point grid of benchmarks/grid10k.toml, and the time to compute the
sensitivity indices of 10,000 rows; with ``--run``, the 10,000 scenarios of 10 s run by
``fptmpc run --workers 2`` (wall time, file size at the summary level) and ``fptmpc
sensitivity`` on the file.

    python benchmarks/bench_sampling.py                  # expansion and indices only
    python benchmarks/bench_sampling.py --run --out /tmp/draws10k.h5
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from fptmpc.analysis.sensitivity import sensitivity_indices
from fptmpc.studies.spec import load_study, parse_study

HERE = Path(__file__).resolve().parent
STUDY = """
[study]
name = "draws10k"
description = "10,000 exact plants drawn around Table 1 (bench_sampling.py)"
[base]
T = 10.0
controller.phi_gain = 3.0
[store]
level = "summary"
[sample]
n = {n}
method = "lhs"
seed = 1
"exact.params.m" = {{ dist = "uniform", low = 0.8, high = 1.2 }}
"exact.params.k" = {{ dist = "normal", mean = 100.0, std = 10.0, low = 70.0, high = 130.0 }}
"exact.params.l" = {{ dist = "uniform", low = 0.4, high = 0.6 }}
"exact.params.b" = {{ dist = "uniform", low = 0.96, high = 1.44 }}
"""
FIELDS = ["exact.params.m", "exact.params.k", "exact.params.l", "exact.params.b"]


def timed(fn, *args, **kw):
    t = time.perf_counter()
    out = fn(*args, **kw)
    return out, time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=10_000)
    ap.add_argument("--run", action="store_true", help="also run the study on 2 workers")
    ap.add_argument("--out", default=None, help="study file of --run (default: a temp dir)")
    ap.add_argument("--no-delta", action="store_true", help="skip the slow delta index")
    args = ap.parse_args()
    text = STUDY.format(n=args.n)
    study, t_parse = timed(parse_study, text, "draws10k.toml")
    sc, t_expand = timed(study.expand)
    grid, t_grid_parse = timed(load_study, HERE / "grid10k.toml")
    gsc, t_grid_expand = timed(grid.expand)
    print(f"{args.n:,}-draw study: read + draw {t_parse:.2f} s (with the engine's first "
          f"import), expand {t_expand:.2f} s ({1e3 * t_expand / len(sc):.2f} ms per scenario)")
    for method in ("random", "lhs", "sobol", "halton", "saltelli"):
        design = dataclasses.replace(study.sample, method=method)
        _, t = timed(design.draws)
        print(f"  the draws alone, method {method:<8}: {design.size:,} rows x "
              f"{len(FIELDS)} fields in {t:.3f} s")
    print(f"grid10k.toml ({len(gsc):,} scenarios): read {t_grid_parse:.2f} s, expand "
          f"{t_grid_expand:.2f} s ({1e3 * t_grid_expand / len(gsc):.2f} ms per scenario)")
    draws = study.sample.draws()
    X = np.column_stack([draws[k] for k in FIELDS])
    # a stand-in metric with a known ranking (k, then m; l and b do nothing)
    y = 0.04 - 1e-4 * (X[:, 1] - 100.0) - 5e-3 * (X[:, 0] - 1.0) ** 2
    methods = ["spearman", "rbd-fast", "pawn"] + ([] if args.no_delta else ["delta"])
    for m in methods:
        res, t = timed(sensitivity_indices, X, y, FIELDS, m)
        keys = [k for k in res if k not in ("rows", "spearman_p")][:2]
        print(f"  indices {m:<9} on {len(y):,} rows: {t:.2f} s  "
              + ", ".join(f"{k} {np.round(res[k], 3).tolist()}" for k in keys))
    if not args.run:
        return
    with tempfile.TemporaryDirectory() as tmp:
        f = Path(tmp) / "draws10k.toml"
        f.write_text(text)
        out = Path(args.out) if args.out else Path(tmp) / "draws10k.h5"
        cli = [sys.executable, "-m", "fptmpc.cli"]
        t = time.perf_counter()
        subprocess.run(cli + ["run", str(f), "-o", str(out), "--workers", "2", "--overwrite"],
                       check=True, env=dict(os.environ))
        wall = time.perf_counter() - t
        size = out.stat().st_size
        print(f"fptmpc run --workers 2: {wall:.1f} s for {len(sc):,} scenarios of 10 s "
              f"({len(sc) / wall:.0f} scenarios/s); file {size / 1e6:.1f} MB at level summary")
        for m in ("spearman", "rbd-fast"):
            t = time.perf_counter()
            subprocess.run(cli + ["sensitivity", str(out), "--metric", "rms_realized_nominal",
                                  "--method", m], check=True)
            print(f"fptmpc sensitivity --method {m}: {time.perf_counter() - t:.2f} s "
                  f"(the whole command)")


if __name__ == "__main__":
    main()
