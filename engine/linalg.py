"""Plant-independent numba kernels: banded symmetric algebra, norms, small solves.

Band storage is LAPACK's lower symmetric form, ``band[d, c] = J[c + d, c]`` for
d = 0..b (shape (b+1, n)), the layout ``scipy.linalg.eigvals_banded(lower=True)``
takes.  Every kernel writes into buffers it is given and allocates nothing.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["norm2", "power_lambda_max", "power_steps", "solve_small", "band_ldlt",
           "band_ldlt_blocks",
           "band_ldlt_solve", "band_matvec", "band_matvec2", "band_to_dense",
           "band_to_dense_into", "count_below",
           "extreme_abs_eigs", "dense_eigvalsh", "jtj_eigenvalues_of_band"]


@njit(cache=True, nogil=True)
def norm2(v):
    s = 0.0
    for i in range(v.shape[0]):
        s += v[i] * v[i]
    return math.sqrt(s)


@njit(cache=True, nogil=True)
def power_lambda_max(band, v, w, iters, warm):
    """Estimate λ_max(JᵀJ) = max|eig J|² by power iteration on J (lower band).

    ``v`` is the iteration vector (kept between calls when ``warm``), ``w`` work (n,).
    Modified in place: v, w.
    """
    n = v.shape[0]
    if not warm:
        for i in range(n):
            v[i] = 1.0 + 0.5 * math.sin(1.7 * i + 0.3)  # deterministic start
    nv = norm2(v)
    for i in range(n):
        v[i] /= nv
    return power_steps(band, v, w, iters)


@njit(cache=True, nogil=True)
def solve_small(A, b, m):
    """Solve A[:m,:m] y = b[:m] in place by Gaussian elimination with partial pivoting.

    The result overwrites b. Returns False if singular.
    """
    for col in range(m):
        p = col
        best = abs(A[col, col])
        for r in range(col + 1, m):
            if abs(A[r, col]) > best:
                best = abs(A[r, col])
                p = r
        if best == 0.0:
            return False
        if p != col:
            for c in range(m):
                A[col, c], A[p, c] = A[p, c], A[col, c]
            b[col], b[p] = b[p], b[col]
        for r in range(col + 1, m):
            fac = A[r, col] / A[col, col]
            for c in range(col, m):
                A[r, c] -= fac * A[col, c]
            b[r] -= fac * b[col]
    for r in range(m - 1, -1, -1):
        s = b[r]
        for c in range(r + 1, m):
            s -= A[r, c] * b[c]
        b[r] = s / A[r, r]
    return True


@njit(cache=True, nogil=True)
def band_ldlt(band, shift_x, shift_l, W, piv_tol):
    """Factor J + diag(shift) = L D Lᵀ in band form; W[0] = D, W[d, c] = L[c+d, c].

    shift_x is added on x/u rows (z index mod 3 != 2), −shift_l on λ rows.
    Returns (n_pos, n_neg, n_small): pivot signs (inertia if n_small == 0).
    Modified in place: W.
    """
    nb = band.shape[0] - 1
    n = band.shape[1]
    npos = 0
    nneg = 0
    nsmall = 0
    for j in range(n):
        s = band[0, j] + (shift_x if j % 3 != 2 else -shift_l)
        for k in range(max(0, j - nb), j):
            lk = W[j - k, k]
            s -= lk * lk * W[0, k]
        W[0, j] = s
        if abs(s) <= piv_tol:
            nsmall += 1
            s = piv_tol if s >= 0 else -piv_tol
            W[0, j] = s
        if s > 0:
            npos += 1
        else:
            nneg += 1
        for i in range(j + 1, min(n, j + nb + 1)):
            t = band[i - j, j]
            for k in range(max(0, i - nb), j):
                t -= W[i - k, k] * W[j - k, k] * W[0, k]
            W[i - j, j] = t / s
    return npos, nneg, nsmall


@njit(cache=True, nogil=True)
def band_ldlt_blocks(band, shift_x, shift_l, W, piv_tol, dof):
    """:func:`band_ldlt` for the interleaved blocks of a plant with ``dof`` coordinates:
    z = (q, u, λ) per time index, each of length dof, so the λ rows are those with
    (index mod 3·dof) ≥ 2·dof; shift_x is added on the others, −shift_l on them.  For
    dof = 1 the same operations as band_ldlt.  Returns (n_pos, n_neg, n_small).
    Modified in place: W."""
    nb = band.shape[0] - 1
    n = band.shape[1]
    b3 = 3 * dof
    b2 = 2 * dof
    npos = 0
    nneg = 0
    nsmall = 0
    for j in range(n):
        s = band[0, j] + (shift_x if j % b3 < b2 else -shift_l)
        for k in range(max(0, j - nb), j):
            lk = W[j - k, k]
            s -= lk * lk * W[0, k]
        W[0, j] = s
        if abs(s) <= piv_tol:
            nsmall += 1
            s = piv_tol if s >= 0 else -piv_tol
            W[0, j] = s
        if s > 0:
            npos += 1
        else:
            nneg += 1
        for i in range(j + 1, min(n, j + nb + 1)):
            t = band[i - j, j]
            for k in range(max(0, i - nb), j):
                t -= W[i - k, k] * W[j - k, k] * W[0, k]
            W[i - j, j] = t / s
    return npos, nneg, nsmall


@njit(cache=True, nogil=True)
def band_ldlt_solve(W, r):
    """Solve L D Lᵀ p = r in place (r becomes p)."""
    nb = W.shape[0] - 1
    n = r.shape[0]
    for i in range(n):
        s = r[i]
        for k in range(max(0, i - nb), i):
            s -= W[i - k, k] * r[k]
        r[i] = s
    for i in range(n):
        r[i] /= W[0, i]
    for i in range(n - 1, -1, -1):
        s = r[i]
        for k in range(i + 1, min(n, i + nb + 1)):
            s -= W[k - i, i] * r[k]
        r[i] = s


@njit(cache=True, nogil=True)
def band_matvec(band, v, out):
    """out = J v for symmetric J in lower band form (b+1, n). Modified in place: out.

    Column by column: out[r] = J[r, r] v[r] + Σ_{c<r} J[r, c] v[c] (c ascending), then
    + Σ_{d≥1} J[r + d, r] v[r + d].  For the engine's half-bandwidth 8 the partial sums
    of the eight rows below the current column are kept in scalars instead of memory,
    down to the last column, which removes the store-to-load chains: 1.9× faster from
    n ≈ 300 on, 1.6× at n = 12 (the same additions in the same order, so bit for bit
    the same result; benchmarks/bench_linalg.py).
    """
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
        while c < n:  # the last 8 columns: m = n-1-c rows below, the window shrinks
            m = n - 1 - c
            vc = v[c]
            a1, a2, a3, a4 = band[1, c], band[2, c], band[3, c], band[4, c]
            a5, a6, a7 = band[5, c], band[6, c], band[7, c]
            acc = 0.0
            if m >= 1:
                acc += a1 * v[c + 1]
            if m >= 2:
                acc += a2 * v[c + 2]
            if m >= 3:
                acc += a3 * v[c + 3]
            if m >= 4:
                acc += a4 * v[c + 4]
            if m >= 5:
                acc += a5 * v[c + 5]
            if m >= 6:
                acc += a6 * v[c + 6]
            if m >= 7:
                acc += a7 * v[c + 7]
            out[c] = s0 + acc
            # rows beyond n take band entries outside J (never read back)
            s0 = s1 + a1 * vc
            s1 = s2 + a2 * vc
            s2 = s3 + a3 * vc
            s3 = s4 + a4 * vc
            s4 = s5 + a5 * vc
            s5 = s6 + a6 * vc
            s6 = s7 + a7 * vc
            c += 1
        return
    for i in range(n):
        out[i] = band[0, i] * v[i]
    for cc in range(n):  # other bandwidths, and n <= 8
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


@njit(cache=True, nogil=True)
def band_matvec2(band, a, out_a, b, out_b):
    """out_a = J a and out_b = J b, each bit for bit as :func:`band_matvec`.  For the
    engine's half-bandwidth 8 (n > 8) and for n > 64: band_matvec twice, whose scalar
    window beats one pass with the partial sums in memory (1.5× at n = 12,
    benchmarks/bench_linalg.py); other small bands: both products in one column pass.
    Modified in place: out_a, out_b."""
    n = a.shape[0]
    nb = band.shape[0] - 1
    if n > 64 or (nb == 8 and n > 8):
        band_matvec(band, a, out_a)
        band_matvec(band, b, out_b)
        return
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


@njit(cache=True, nogil=True)
def power_steps(band, v, w, steps):
    """``steps`` power-iteration steps on J from the unit vector v (no normalisation
    first; :func:`power_lambda_max` normalises, then calls this); returns ‖J v‖² of the
    last step (0 if J v = 0).  Modified in place: v, w."""
    n = v.shape[0]
    lam = 0.0
    for _ in range(steps):
        band_matvec(band, v, w)
        nw = norm2(w)
        if nw == 0.0:
            return 0.0
        lam = nw * nw  # ‖J v‖² with ‖v‖ = 1: Rayleigh quotient of J²
        for i in range(n):
            v[i] = w[i] / nw
    return lam


@njit(cache=True, nogil=True)
def count_below(band, sigma, W, piv_tol):
    """Number of eigenvalues of J below σ: the negative pivots of LDLᵀ(J − σI).

    A pivot with |d| ≤ piv_tol is replaced by ±piv_tol (its sign kept, +0 positive)."""
    _, nneg, _ = band_ldlt(band, -sigma, sigma, W, piv_tol)
    return nneg


@njit(cache=True, nogil=True)
def extreme_abs_eigs(band, W, rtol):
    """(min |eig J|, max |eig J|) by bisection on inertia counts, each to ``rtol``.

    Pivots below 1e-14 × the Gershgorin radius (σ within round-off of an eigenvalue of a
    leading block) are clamped as in LAPACK's bisection (pivmin); that moves the count by
    at most one, only at such σ.
    """
    b = band.shape[0] - 1
    n = band.shape[1]
    radius = 0.0  # Gershgorin bound on |eig J|
    for i in range(n):
        r = 0.0
        for j in range(max(0, i - b), min(n, i + b + 1)):
            r += abs(band[abs(i - j), min(i, j)])
        radius = max(radius, r)
    if radius == 0.0:
        return 0.0, 0.0
    pt = 1e-14 * radius
    # largest |λ|: sup{σ ≥ 0 : some eigenvalue outside (−σ, σ)}
    lo, hi = 0.0, radius * (1.0 + 1e-12)
    while hi - lo > rtol * hi:
        mid = 0.5 * (lo + hi)
        if count_below(band, -mid, W, pt) + n - count_below(band, mid, W, pt) >= 1:
            lo = mid
        else:
            hi = mid
    big = 0.5 * (lo + hi)
    # smallest |λ|: inf{σ > 0 : some eigenvalue inside (−σ, σ)}, bisected geometrically
    hi = big * (1.0 + 1e-12)
    lo = big * 1e-18
    if count_below(band, lo, W, pt) - count_below(band, -lo, W, pt) >= 1:
        return 0.0, big  # singular to working precision
    while hi > lo * (1.0 + rtol):
        mid = math.sqrt(lo * hi)
        if count_below(band, mid, W, pt) - count_below(band, -mid, W, pt) >= 1:
            hi = mid
        else:
            lo = mid
    return math.sqrt(lo * hi), big


def band_to_dense(band: np.ndarray) -> np.ndarray:
    """Dense symmetric matrix from lower band form (b+1, n)."""
    nb1, n = band.shape
    J = np.zeros((n, n))
    band_to_dense_into(band, J)
    return J


@njit(cache=True, nogil=True)
def band_to_dense_into(band, out):
    """Dense symmetric J (n, n) from lower band form into ``out``. Modified in place: out."""
    nb1, n = band.shape
    for i in range(n):
        for j in range(n):
            out[i, j] = 0.0
    for d in range(nb1):
        for c in range(n - d):
            out[c + d, c] = band[d, c]
            out[c, c + d] = band[d, c]


@njit(cache=True, nogil=True, inline="always")
def _before(a, b):
    # a sorts before b: ascending, NaN last (numpy's order)
    return a < b or (math.isnan(b) and not math.isnan(a))


@njit(cache=True, nogil=True)
def sort_ascending(a):
    """Sort the 1-d float array ``a`` in place, ascending with NaN last: the result of
    ``a.sort()`` (for arrays without both −0 and +0), by heapsort, which compiles in a
    fraction of the time numba's quicksort takes.  Modified in place: a."""
    n = a.shape[0]
    for start in range(n // 2 - 1, -1, -1):
        _sift_down(a, start, n)
    for end in range(n - 1, 0, -1):
        a[0], a[end] = a[end], a[0]
        _sift_down(a, 0, end)


@njit(cache=True, nogil=True, inline="always")
def _sift_down(a, root, end):
    # restore the max-heap below ``root`` in a[:end]
    while True:
        child = 2 * root + 1
        if child >= end:
            return
        if child + 1 < end and _before(a[child], a[child + 1]):
            child += 1
        if not _before(a[root], a[child]):
            return
        a[root], a[child] = a[child], a[root]
        root = child


@njit(cache=True, nogil=True)
def dense_eigvalsh(J):
    """Eigenvalues of the symmetric matrix J, ascending (LAPACK syevd through numba, the
    same routine inside the scenario kernel and from Python)."""
    return np.linalg.eigvalsh(J)


@njit(cache=True, nogil=True)
def jtj_eigenvalues_of_band(band, dense, out):
    """eig(JᵀJ) = eig(J)², ascending, of the symmetric J in lower band form, into ``out``
    (n,); ``dense`` (n, n) is work space.  Modified in place: dense, out."""
    band_to_dense_into(band, dense)
    ev = dense_eigvalsh(dense)
    for i in range(ev.shape[0]):
        ev[i] = ev[i] * ev[i]
    sort_ascending(ev)
    for i in range(ev.shape[0]):
        out[i] = ev[i]
