"""Banded J·v (fptmpc.engine.linalg.band_matvec) against the plain column loop it replaced.

Both kernels run in this process on the same random band of half-bandwidth 8 (the engine's),
and give the same bits; the plain loop is the baseline.  Then the fpt solve (100 iterations,
safe A_opt: four J·v per iteration) of paper-like horizons of N grid points, whose time the
matvec dominates for large N.

    taskset -c 1 python benchmarks/bench_linalg.py --repeat 7
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from bench_common import best_time, paper_problem  # noqa: E402
from numba import njit  # noqa: E402

from fptmpc.engine.linalg import band_matvec  # noqa: E402
from fptmpc.engine.solvers import HorizonSolver  # noqa: E402


@njit(cache=False, nogil=True)
def band_matvec_columns(band, v, out):
    """The v0.2.0 kernel: partial sums of the rows below the column kept in ``out``."""
    n = v.shape[0]
    nb = band.shape[0] - 1
    for i in range(n):
        out[i] = band[0, i] * v[i]
    for c in range(n):
        vc = v[c]
        acc = 0.0
        for d in range(1, nb + 1):
            r = c + d
            if r >= n:
                break
            a = band[d, c]
            out[r] += a * vc
            acc += a * v[r]
        out[c] += acc


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    print(f"load average {os.getloadavg()[0]:.2f}; best of {args.repeat}")
    print("| n (3(N−2) unknowns) | column loop | band_matvec | ratio | same bits |")
    print("|---|---|---|---|---|")
    for n in (12, 300, 3000, 300_000):
        band = rng.standard_normal((9, n))
        v = rng.standard_normal(n)
        a, b = np.empty(n), np.empty(n)
        band_matvec_columns(band, v, a)
        band_matvec(band, v, b)
        same = bool(np.array_equal(a, b))
        t_old = best_time(lambda band=band, v=v, a=a: band_matvec_columns(band, v, a),
                          args.repeat)
        t_new = best_time(lambda band=band, v=v, b=b: band_matvec(band, v, b), args.repeat)
        print(f"| {n:,} | {t_old * 1e9:,.0f} ns | {t_new * 1e9:,.0f} ns | "
              f"{t_old / t_new:.2f}× | {same} |")
    print()
    print("| N | fpt solve, 100 iterations | per iteration |")
    print("|---|---|---|")
    for N in (6, 1000, 100_000):
        solver = HorizonSolver(paper_problem(N), method="fpt")
        t = best_time(solver.solve, max(2, args.repeat // (1 if N < 10_000 else 3)))
        print(f"| {N:,} | {t * 1e3:,.3f} ms | {t / 100 * 1e9:,.0f} ns |")


if __name__ == "__main__":
    main()
