"""Benchmark: what a user measures on the study files and figures the README quotes.

    python benchmarks/bench_outputs.py [--repeat 2]

Runs, each as the command a user types (``python -m fptmpc.cli``, in-process ``--serial``
so the sizes do not depend on a cluster), into a temporary folder:

* the paper study (``studies/paper.toml``, 8 scenarios of 10 s) at its own level (full)
  and again with ``--store summary``, and ``benchmarks/study200.toml`` (200 scenarios of
  2 s) at the default level (summary): file bytes and bytes per scenario (the file's size
  over its scenarios, table and metadata included);
* the paper's figure set from the full file: ``write_paper_outputs`` (Figs. 2-25 as PNG
  and PDF plus the summary), best of ``--repeat``, as ``fptmpc figures`` draws it.

Prints a line per item and a JSON line; benchmarks/RESULTS.md ("Outputs") quotes it.
The kernel cache should be warm (any earlier run); compile time is not measured here
(benchmarks/bench_show.py measures it).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _run(study: str, out: Path, *extra: str) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "fptmpc.cli", "run", study, "-o", str(out),
                    "--serial", *extra], cwd=ROOT, check=True, capture_output=True)
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args(argv)
    from fptmpc.analysis.reader import open_study
    from fptmpc.cli.analysis import write_paper_outputs

    print(f"{os.cpu_count()} CPUs, load average at start {os.getloadavg()[0]:.2f}", flush=True)
    res: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="fptmpc-bench-outputs-") as tmp:
        cases = [("paper_full", "studies/paper.toml", ()),
                 ("paper_summary", "studies/paper.toml", ("--store", "summary")),
                 ("study200_summary", "benchmarks/study200.toml", ())]
        for key, study, extra in cases:
            path = Path(tmp) / f"{key}.h5"
            wall = _run(study, path, *extra)
            with open_study(path) as st:
                n, level = len(st), st.level
            size = path.stat().st_size
            res[f"{key}_bytes"] = size
            res[f"{key}_bytes_per_scenario"] = size / n
            print(f"{study} at level {level}: {n} scenarios, file {size / 1e6:.2f} MB, "
                  f"{size / n / 1e3:.1f} kB per scenario (run {wall:.1f} s)", flush=True)
        best = float("inf")
        for i in range(args.repeat):
            t0 = time.perf_counter()
            paths = write_paper_outputs(Path(tmp) / "paper_full.h5", Path(tmp) / f"fig{i}")
            best = min(best, time.perf_counter() - t0)
        res["paper_figures_s"] = best
        res["paper_figure_files"] = len(paths)
        print(f"paper figure set (write_paper_outputs, {len(paths)} files: Figs. 2-25 PNG + "
              f"PDF and the summary): {best:.1f} s, best of {args.repeat}", flush=True)
    print(f"load average at end {os.getloadavg()[0]:.2f}")
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
