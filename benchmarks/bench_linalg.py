"""Banded J·v (fptmpc.engine.linalg.band_matvec, band_matvec2) against the kernels it replaced.

All run in this process on the same random band of half-bandwidth 8 (the engine's) and give
the same bits.  The baselines are the v0.2.0 column loop and the 2026-12-17 kernels (scalar
window for the full columns, column loop for the last eight; J a and J b in one column pass
for n <= 64).  Each product is timed inside a compiled loop in which every call depends on
the previous one (as the power iteration's do), so small n measure the kernel and not
Python's call into numba.  Then the fpt solve (100 iterations, safe A_opt: four J·v per
iteration) of paper-like horizons of N grid points.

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

from fptmpc.engine.linalg import band_matvec, band_matvec2  # noqa: E402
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


@njit(cache=False, nogil=True)
def band_matvec_window_then_columns(band, v, out):
    """The 2026-12-17 kernel: the scalar window for full columns, then the last
    eight columns with their partial sums in ``out`` (the column loop)."""
    n = v.shape[0]
    nb = band.shape[0] - 1
    c = 0
    if nb == 8 and n > 8:
        s0 = band[0, 0] * v[0]
        s1 = band[0, 1] * v[1]
        s2 = band[0, 2] * v[2]
        s3 = band[0, 3] * v[3]
        s4 = band[0, 4] * v[4]
        s5 = band[0, 5] * v[5]
        s6 = band[0, 6] * v[6]
        s7 = band[0, 7] * v[7]
        while c + 8 < n:  # rows c..c+7 in s0..s7; row c+8 enters the window
            vc = v[c]
            a1, a2, a3, a4 = band[1, c], band[2, c], band[3, c], band[4, c]
            a5, a6, a7, a8 = band[5, c], band[6, c], band[7, c], band[8, c]
            acc = 0.0
            acc += a1 * v[c + 1]
            acc += a2 * v[c + 2]
            acc += a3 * v[c + 3]
            acc += a4 * v[c + 4]
            acc += a5 * v[c + 5]
            acc += a6 * v[c + 6]
            acc += a7 * v[c + 7]
            acc += a8 * v[c + 8]
            out[c] = s0 + acc
            s0 = s1 + a1 * vc
            s1 = s2 + a2 * vc
            s2 = s3 + a3 * vc
            s3 = s4 + a4 * vc
            s4 = s5 + a5 * vc
            s5 = s6 + a6 * vc
            s6 = s7 + a7 * vc
            s7 = band[0, c + 8] * v[c + 8] + a8 * vc
            c += 1
        out[c] = s0
        out[c + 1] = s1
        out[c + 2] = s2
        out[c + 3] = s3
        out[c + 4] = s4
        out[c + 5] = s5
        out[c + 6] = s6
        out[c + 7] = s7
    else:
        for i in range(n):
            out[i] = band[0, i] * v[i]
    for cc in range(c, n):  # the last columns (all of them for other bandwidths)
        vc = v[cc]
        acc = 0.0
        for d in range(1, nb + 1):
            r = cc + d
            if r >= n:
                break
            a = band[d, cc]
            out[r] += a * vc
            acc += a * v[r]
        out[cc] += acc


@njit(cache=False, nogil=True)
def band_matvec2_one_pass(band, a, out_a, b, out_b):
    """The 2026-12-17 pair: for n <= 64 both products in one column pass, partial
    sums in memory."""
    n = a.shape[0]
    if n > 64:
        band_matvec_window_then_columns(band, a, out_a)
        band_matvec_window_then_columns(band, b, out_b)
        return
    nb = band.shape[0] - 1
    for i in range(n):
        out_a[i] = band[0, i] * a[i]
        out_b[i] = band[0, i] * b[i]
    for c in range(n):
        ac = a[c]
        bc = b[c]
        acc_a = 0.0
        acc_b = 0.0
        for d in range(1, nb + 1):
            r = c + d
            if r >= n:
                break
            w = band[d, c]
            out_a[r] += w * ac
            acc_a += w * a[r]
            out_b[r] += w * bc
            acc_b += w * b[r]
        out_a[c] += acc_a
        out_b[c] += acc_b


@njit(cache=False, nogil=True)
def _chain(kernel, band, v, out, reps):
    """``reps`` products, each starting from the previous one's first entry."""
    for _ in range(reps):
        kernel(band, v, out)
        v[0] = 0.5 + 1e-3 * out[0]
    return out[1]


@njit(cache=False, nogil=True)
def _chain2(kernel2, band, v, out, w, out_w, reps):
    for _ in range(reps):
        kernel2(band, v, out, w, out_w)
        v[0] = 0.5 + 1e-3 * out[0]
        w[0] = 0.5 + 1e-3 * out_w[0]
    return out[1] + out_w[1]


def _time_chain(kernel, band, v, out, repeat: int) -> float:
    """Seconds per product of ``kernel`` in :func:`_chain` (best of ``repeat``)."""
    reps = max(1, 2_000_000 // v.shape[0])
    x = v.copy()
    _chain(kernel, band, x, out, 10)
    return best_time(lambda: _chain(kernel, band, x, out, reps), repeat) / reps


def _time_chain2(kernel2, band, v, w, out, out_w, repeat: int) -> float:
    """Seconds per pair of products of ``kernel2`` in :func:`_chain2`."""
    reps = max(1, 2_000_000 // v.shape[0])
    x, y = v.copy(), w.copy()
    _chain2(kernel2, band, x, out, y, out_w, 10)
    return best_time(lambda: _chain2(kernel2, band, x, out, y, out_w, reps), repeat) / reps


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    print(f"load average {os.getloadavg()[0]:.2f}; best of {args.repeat}")
    print("| n (3(N−2) unknowns) | column loop | 2026-12-17 | band_matvec | vs 2026-12-17 | "
          "J a, J b: one pass | band_matvec2 | vs one pass | same bits |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---|")
    for n in (9, 12, 24, 48, 300, 3000, 300_000):
        band = rng.standard_normal((9, n))
        v, w = rng.standard_normal(n), rng.standard_normal(n)
        outs = [np.empty(n) for _ in range(6)]
        band_matvec_columns(band, v, outs[0])
        band_matvec_window_then_columns(band, v, outs[1])
        band_matvec(band, v, outs[2])
        band_matvec2_one_pass(band, v, outs[3], w, outs[4])
        band_matvec2(band, v, outs[5], w, outs[4])
        same = all(np.array_equal(o.view(np.int64), outs[0].view(np.int64))
                   for o in (outs[1], outs[2], outs[3], outs[5]))
        t = [_time_chain(k, band, v, outs[0], args.repeat)
             for k in (band_matvec_columns, band_matvec_window_then_columns, band_matvec)]
        t2 = [_time_chain2(k, band, v, w, outs[3], outs[4], args.repeat)
              for k in (band_matvec2_one_pass, band_matvec2)]
        print(f"| {n:,} | {t[0] * 1e9:,.0f} ns | {t[1] * 1e9:,.0f} ns | {t[2] * 1e9:,.0f} ns | "
              f"{t[1] / t[2]:.2f}× | {t2[0] * 1e9:,.0f} ns | {t2[1] * 1e9:,.0f} ns | "
              f"{t2[0] / t2[1]:.2f}× | {same} |")
    print()
    print("| N | fpt solve, 100 iterations | per iteration |")
    print("|---|---|---|")
    for N in (6, 1000, 100_000):
        solver = HorizonSolver(paper_problem(N), method="fpt")
        t = best_time(solver.solve, max(2, args.repeat // (1 if N < 10_000 else 3)))
        print(f"| {N:,} | {t * 1e3:,.3f} ms | {t / 100 * 1e9:,.0f} ns |")


if __name__ == "__main__":
    main()
