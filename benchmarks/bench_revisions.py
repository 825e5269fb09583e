"""The 8 paper scenarios' time under two or more git revisions, in alternating fresh processes.

Each revision is exported (``git archive``) into a temporary directory, laid out as the
``fptmpc`` package and given its own numba and kernel caches; a first process per revision
compiles its kernels.  Then every round starts one process per revision in turn, pinned to
the core this script runs on; each runs the 8 presets warm, best of ``--repeat`` each, and
reports the mean over the presets of the wall-clock and of the CPU time of its thread (on a
machine shared with other jobs the CPU time leaves out their time slices).  Printed last:
each revision's best round, and the median over the rounds of the baseline's time / the
revision's time in the same round, for both clocks.  On a shared
VM whose speed changes by tens of percent within minutes, alternating rounds (and comparing
within a round) is what makes two revisions comparable.  The arrays of the presets are
compared too: a speed-up must not change them.

    taskset -c 1 python benchmarks/bench_revisions.py --rounds 6 --repeat 15 6adbe89 HEAD
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import hashlib, json, sys, time
src, repeat = sys.argv[1], int(sys.argv[2])


def _elsewhere(finder):
    # a development install's meta-path finder (from a .pth file) that maps the package
    # to another checkout; dropped, so that the exported tree on PYTHONPATH is imported
    if isinstance(finder, type):
        return False
    try:
        spec = finder.find_spec("fptmpc", None)
    except Exception:
        return False
    return spec is not None and not str(spec.origin).startswith(src)


sys.meta_path[:] = [f for f in sys.meta_path if not _elsewhere(f)]
import numpy as np
from fptmpc.engine.closed_loop import run_scenario
from fptmpc.engine.presets import PAPER_SCENARIOS, paper_scenario
import fptmpc.engine
assert fptmpc.engine.__file__.startswith(src), fptmpc.engine.__file__
times, cpus, digest = [], [], hashlib.sha256()
for name in PAPER_SCENARIOS:
    cfg = paper_scenario(name)
    res = run_scenario(cfg)
    for key in sorted(res.arrays):
        digest.update(key.encode())
        digest.update(np.ascontiguousarray(res.arrays[key]).tobytes())
    best = cpu = float("inf")
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.thread_time()
        run_scenario(cfg)
        best = min(best, time.perf_counter() - t0)
        cpu = min(cpu, time.thread_time() - c0)
    times.append(best)
    cpus.append(cpu)
print(json.dumps({"mean_ms": 1e3 * sum(times) / len(times),
                  "cpu_ms": 1e3 * sum(cpus) / len(cpus), "arrays": digest.hexdigest()}))
"""


def export(rev: str, dest: Path) -> Path:
    """The package tree of ``rev`` under ``dest`` (``dest/src/fptmpc/...``)."""
    archive = dest / "rev.tar"
    with open(archive, "wb") as f:
        subprocess.run(["git", "-C", str(ROOT), "archive", rev], stdout=f, check=True)
    tree = dest / "tree"
    with tarfile.open(archive) as tar:
        tar.extractall(tree, filter="data")
    pkg = dest / "src" / "fptmpc"
    pkg.parent.mkdir(parents=True)
    (tree / "fptmpc").rename(pkg)  # fptmpc/__init__.py and the packages kept there (store, cli)
    for sub in ("engine", "studies", "analysis"):
        if (tree / sub).is_dir():
            (tree / sub).rename(pkg / sub)
    return dest / "src"


def run(src: Path, caches: Path, repeat: int, cpu: int) -> dict:
    env = dict(os.environ, PYTHONPATH=str(src), NUMBA_CACHE_DIR=str(caches / "numba"),
               FPTMPC_CACHE_DIR=str(caches / "kernels"), NUMBA_NUM_THREADS="1",
               OMP_NUM_THREADS="1")
    out = subprocess.run(["taskset", "-c", str(cpu), sys.executable, "-c", CHILD, str(src),
                          str(repeat)], env=env, cwd=caches, check=True,
                         capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("revisions", nargs="+", help="git revisions (first: the baseline)")
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--repeat", type=int, default=15)
    args = ap.parse_args()
    cpu = max(os.sched_getaffinity(0))
    with tempfile.TemporaryDirectory() as tmp:
        trees = {}
        for rev in args.revisions:
            commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", rev],
                                    check=True, capture_output=True, text=True).stdout.strip()
            d = Path(tmp) / hashlib.sha1(rev.encode()).hexdigest()[:8]
            d.mkdir()
            trees[rev] = (commit, export(rev, d), d)
            run(trees[rev][1], d, 1, cpu)  # compile this revision's kernels
        print(f"load average {os.getloadavg()[0]:.2f}; core {cpu}; mean over the 8 presets "
              f"of the best of {args.repeat} [ms]")
        times: dict[str, list[float]] = {rev: [] for rev in trees}
        cpus: dict[str, list[float]] = {rev: [] for rev in trees}
        arrays: dict[str, str] = {}
        for r in range(args.rounds):
            cells = []
            for rev, (commit, src, d) in trees.items():
                res = run(src, d, args.repeat, cpu)
                times[rev].append(res["mean_ms"])
                cpus[rev].append(res["cpu_ms"])
                arrays[rev] = res["arrays"]
                cells.append(f"{rev} ({commit}) {res['mean_ms']:.2f} (CPU {res['cpu_ms']:.2f})")
            print(f"round {r + 1}: " + ", ".join(cells))
        base = args.revisions[0]
        for rev in args.revisions:
            same = "same arrays as" if arrays[rev] == arrays[base] else "DIFFERENT arrays from"
            for what, series in (("wall", times), ("CPU", cpus)):
                paired = statistics.median(b / t for b, t in zip(series[base], series[rev],
                                                                  strict=True))
                print(f"{what}: best {rev} ({trees[rev][0]}): {min(series[rev]):.2f} ms, "
                      f"{min(series[base]) / min(series[rev]):.3f}x the baseline's best; "
                      f"median of the rounds' ratios {paired:.3f}x")
            print(f"{rev}: {same} {base}")


if __name__ == "__main__":
    main()
