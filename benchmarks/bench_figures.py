"""Benchmark: the paper's whole figure set (Figs. 2-25, PNG + PDF) and summary from
the paper study file.  Target: < 30 s on this machine.

    python benchmarks/bench_figures.py [data/paper.h5] [--repeat 2]

Make the file first with ``fptmpc run studies/paper.toml -o data/paper.h5``.
Reports, in the same run: the baseline of reading every array of the 8 paper
scenarios (I/O only), the figure set PNG only, and the full
``write_paper_outputs`` (24 figures PNG + PDF + summary CSV/Markdown/plots);
times are the best of ``--repeat`` runs, ratios are against the read baseline.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import matplotlib

from fptmpc.analysis.figures import PAPER_SCENARIOS, save_figure_set
from fptmpc.analysis.reader import open_study
from fptmpc.cli.analysis import write_paper_outputs


def read_all(path: Path) -> int:
    """Read every array of the 8 paper scenarios; returns the number of values."""
    n = 0
    with open_study(path) as study:
        for name in PAPER_SCENARIOS:
            scn = study.scenario(name)
            n += sum(scn[k].size for k in scn.keys())
    return n


def png_only(path: Path, out: Path) -> int:
    with open_study(path) as study:
        return sum(len(save_figure_set(study.scenario(n), out, formats=("png",)))
                   for n in PAPER_SCENARIOS)


def best(fn, repeat: int) -> tuple[float, object]:
    times, result = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return min(times), result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("file", nargs="?", default="data/paper.h5", type=Path)
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args(argv)
    if not args.file.exists():
        print(f"{args.file}: missing; run `fptmpc run studies/paper.toml -o {args.file}` first",
              file=sys.stderr)
        return 2
    with open_study(args.file) as study:
        scn = study.scenario(PAPER_SCENARIOS[0])
        shapes = {k: scn[k].shape for k in ("t", "grad_norm", "jtj_eigenvalues")}
    with tempfile.TemporaryDirectory() as tmp:
        t_read, n_values = best(lambda: read_all(args.file), args.repeat)
        t_png, n_png = best(lambda: png_only(args.file, Path(tmp) / "png"), args.repeat)
        t_full, paths = best(lambda: write_paper_outputs(args.file, Path(tmp) / "full"),
                             args.repeat)
    n_fig = sum(1 for p in paths if p.name.startswith("fig"))
    rows = [
        ("read all arrays of the 8 scenarios (baseline)", t_read, 1.0),
        (f"figure set, PNG only ({n_png} files)", t_png, t_png / t_read),
        (f"write_paper_outputs: PNG+PDF ({n_fig} files) + summary ({len(paths) - n_fig})",
         t_full, t_full / t_read),
    ]
    print(f"file {args.file} ({os.path.getsize(args.file) / 1e6:.1f} MB), per scenario "
          f"{shapes}, {n_values} values read; matplotlib {matplotlib.__version__}, "
          f"best of {args.repeat}")
    print(f"{'step':<72} {'time [s]':>9} {'x read':>8}")
    for label, t, ratio in rows:
        print(f"{label:<72} {t:9.2f} {ratio:8.0f}")
    verdict = "meets" if t_full < 30.0 else "MISSES"
    print(f"whole paper set {t_full:.2f} s: {verdict} the < 30 s target "
          f"({t_full / 24:.2f} s per figure incl. PDF and summary share)")
    print(json.dumps({"read_s": t_read, "png_s": t_png, "full_s": t_full,
                      "files": len(paths)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
