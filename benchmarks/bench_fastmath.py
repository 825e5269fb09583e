"""Would LLVM's fast-math flags make the scenario kernel faster, and what do they change?

Builds a copy of the package in a temporary directory whose engine kernels are compiled
with ``fastmath={"nsz", "arcp", "contract", "afn", "reassoc"}`` (everything but ``nnan``
and ``ninf``, which would remove the divergence checks), then runs the 8 paper presets
warm on one core in two fresh processes, the installed package and the copy, and prints
each preset's best time and how far the copy's trajectories moved (max |difference| /
max |value| of the installed run).  The copy compiles from scratch (about a minute).

    taskset -c 1 python benchmarks/bench_fastmath.py --repeat 7
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from fptmpc.engine.presets import PAPER_SCENARIOS

ROOT = Path(__file__).resolve().parents[1]
FLAGS = '{"nsz", "arcp", "contract", "afn", "reassoc"}'
COMPARED = ("x_realized", "x_optimized", "u_plan", "force", "grad_norm", "jtj_eigenvalues")

CHILD = r"""
import json, os, sys, time
import numpy as np
from fptmpc.engine.closed_loop import run_scenario
from fptmpc.engine.presets import PAPER_SCENARIOS, paper_scenario
import fptmpc.engine
out, repeat = sys.argv[1], int(sys.argv[2])
times = {}
for name in PAPER_SCENARIOS:
    cfg = paper_scenario(name)
    res = run_scenario(cfg)
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        res = run_scenario(cfg)
        best = min(best, time.perf_counter() - t0)
    times[name] = best
    np.savez(os.path.join(out, name + ".npz"), **res.arrays)
json.dump({"times": times, "engine": fptmpc.engine.__file__},
          open(os.path.join(out, "times.json"), "w"))
"""


def fastmath_copy(dest: Path) -> Path:
    """A source tree of fptmpc under ``dest`` whose engine kernels use the fast-math flags."""
    pkg = dest / "fptmpc"
    shutil.copytree(ROOT / "fptmpc", pkg, ignore=shutil.ignore_patterns("__pycache__"))
    for sub in ("engine", "studies", "analysis"):
        shutil.copytree(ROOT / sub, pkg / sub, ignore=shutil.ignore_patterns("__pycache__"))
    n = 0
    for path in (pkg / "engine").glob("*.py"):
        text, k = re.subn(r"nogil=True", f"nogil=True, fastmath={FLAGS}", path.read_text())
        path.write_text(text)
        n += k
    if n == 0:
        raise SystemExit("no jitted kernel found to change")
    return dest


def run_child(out: Path, repeat: int, env: dict[str, str]) -> dict:
    """Run the presets in a fresh process started in ``out`` (not in the repository, whose
    ``fptmpc`` folder would shadow the copy on PYTHONPATH)."""
    out.mkdir(parents=True, exist_ok=True)
    subprocess.run([sys.executable, "-c", CHILD, str(out), str(repeat)], check=True, env=env,
                   cwd=out)
    return json.loads((out / "times.json").read_text())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args()
    base_env = dict(os.environ, NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        src = fastmath_copy(tmp / "src")
        fm_env = dict(base_env, PYTHONPATH=str(src), NUMBA_CACHE_DIR=str(tmp / "ncache"),
                      FPTMPC_CACHE_DIR=str(tmp / "kcache"))
        base = run_child(tmp / "base", args.repeat, base_env)
        fm = run_child(tmp / "fastmath", args.repeat, fm_env)
        if not fm["engine"].startswith(str(src)):
            raise SystemExit(f"the fast-math child imported {fm['engine']}, not the copy")
        print(f"load average {os.getloadavg()[0]:.2f}; best of {args.repeat}, one process each")
        print("| preset | installed [ms] | fast-math [ms] | ratio | "
              + " | ".join(f"{k} moved" for k in COMPARED) + " |")
        print("|---|---:|---:|---:|" + "---:|" * len(COMPARED))
        for name in PAPER_SCENARIOS:
            a = np.load(tmp / "base" / f"{name}.npz")
            b = np.load(tmp / "fastmath" / f"{name}.npz")
            moved = []
            for k in COMPARED:
                x, y = a[k], b[k]
                m = np.isfinite(x) & np.isfinite(y)
                scale = np.max(np.abs(x[m])) if m.any() else 1.0
                moved.append(f"{np.max(np.abs(x[m] - y[m])) / scale:.1e}" if m.any() else "-")
            tb, tf = base["times"][name] * 1e3, fm["times"][name] * 1e3
            print(f"| {name} | {tb:.2f} | {tf:.2f} | {tf / tb:.2f} | " + " | ".join(moved)
                  + " |")


if __name__ == "__main__":
    main()
