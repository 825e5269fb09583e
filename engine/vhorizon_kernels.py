"""Template: the horizon kernels of one plant with d > 1 coordinates (Φ, ∇Φ, banded J,
constraints, cost), the counterpart of fptmpc.engine.horizon_kernels (d = 1).

A *template* like horizon_kernels: its kernels call the plant's jitted
``vf(q, v, u, theta, F)`` and ``vderivs(q, v, u, lam, theta, F, Fq, Fv, Fu, Hqq, Hqv,
Hqu, Hvv, Hvu, Huu)`` (the multi-DOF plant interface, docs/plants.md) as the module
globals ``vf`` and ``vderivs``, and the number of coordinates as the compile-time
constant ``DOF``; fptmpc.engine.kernels.vplan_kernels writes one copy per (plant, d)
with the binding block replaced.  Imported directly the module has no plant.

Grid points q_1..q_N ∈ R^d with step Δt; q_1, q_2 are the fixed initial state.
Constraints, i = 1..n with n = N − 2::

    g_i = Δt²·f(q_i, v_i, u_i) − (q_{i+2} − 2 q_{i+1} + q_i) ∈ R^d,   v_i = (q_{i+1} − q_i)/Δt

Auxiliary function::

    Φ = Σ_j Σ_c (B_x[c] + B_T[c]·[j = N]) h_q,c(q^N_{j,c} − q_{j,c})
        + Σ_i Σ_c B_u[c] h_u,c(u_{i,c}) + Σ_i λ_iᵀ g_i

Unknowns are interleaved per time index in blocks of d, z = (q_3, u_1, λ_1, q_4, u_2,
λ_2, …), length 3dn: block k (0-based) holds q_{k+3} at 3dk + c, u_{k+1} at 3dk + d + c
and λ_{k+1} at 3dk + 2d + c.  The farthest coupling, q_{k+1} with λ_{k+1}, is 9d − 1
apart: J is stored in lower band form ``band[r, c] = J[c + r, c]``, shape (9d, 3dn).
``cp`` is the per-coordinate cost vector (fptmpc.engine.costs.VCOST_FIELDS), ``th`` the
plant's theta.  Second derivatives of f enter through the plant's λ-weighted Hessians
(Hqq[j, m] = Σ_i λ_i ∂²f_i/∂q_j∂q_m, …), so one call per constraint gives all of J.

Each evaluation allocates one (10, d, d) scratch array for the plant's outputs and
one (5, d) for q_i, q_{i+1}, v_i, u_i, λ_i (views of it are made once, and each
constraint copies its values in, so no array is made per constraint); everything else
is written into the given buffers.
"""

import math

import numpy as np
from numba import njit

from fptmpc.engine.costs import VC_HEAD, VC_KIND, VC_M, VC_W, soft_sign

# isort: split
# >>> plant binding: generated modules replace this block
vf = None  # the plant's jitted vf (bound per plant)
vderivs = None  # the plant's jitted vderivs (bound per plant)
DOF = 2
CACHE = True
# <<< plant binding

#: half-bandwidth of J in the interleaved layout (8 for d = 1)
BANDWIDTH = 9 * DOF - 1
# blocks of the cost vector: cp[VC_HEAD + slot·DOF + c] (costs.VCOST_FIELDS order)
_AX, _ALX, _BX, _BT, _AU, _ALU, _BU = (VC_HEAD + s * DOF for s in range(7))


@njit(cache=CACHE, nogil=True, inline="always")
def _pw(z, a):
    # z**a for z > 0 (h_value: z >= 0); small integer exponents (the usual α = 2, 4, 6)
    # by products instead of libm's pow, which dominated the cost terms' time
    if a == 2.0:
        return z * z
    if a == 0.0:
        return 1.0
    if a == 1.0:
        return z
    if a == 3.0:
        return z * z * z
    if a == 4.0:
        z2 = z * z
        return z2 * z2
    if a == 6.0:
        z2 = z * z
        return z2 * z2 * z2
    return z**a


@njit(cache=CACHE, nogil=True, inline="always")
def h_value(e, kind, A, alpha, M):
    """costs.h_value with :func:`_pw` (the same value up to round-off)."""
    z_true = abs(e) / A
    if kind == 0.0:
        return math.log1p(M * _pw(z_true, alpha))
    return _pw(z_true, alpha)


@njit(cache=CACHE, nogil=True, inline="always")
def h_d12(e, kind, A, alpha, M, w):
    """costs.h_d12 with :func:`_pw` (the same values up to round-off)."""
    s = soft_sign(e / w)
    z = s * e / A
    if z <= 0.0:
        return 0.0, 0.0
    za2 = _pw(z, alpha - 2.0)
    za1 = za2 * z
    if kind == 0.0:
        D = 1.0 + M * za1 * z
        c1 = M * alpha / A
        d1 = c1 * s * za1 / D
        s2 = s * s
        d2 = (M * alpha * (alpha - 1.0) / (A * A)) * s2 * za2 / D
        d2 -= c1 * c1 * s2 * za1 * za1 / (D * D)
    else:
        d1 = (alpha / A) * s * za1
        d2 = (alpha * (alpha - 1.0) / (A * A)) * s * s * za2
    return d1, d2


@njit(cache=CACHE, nogil=True, inline="always")
def _qval(z, x1, x2, p, c):
    # coordinate c of grid point p (1-based)
    if p == 1:
        return x1[c]
    if p == 2:
        return x2[c]
    return z[3 * DOF * (p - 3) + c]


@njit(cache=CACHE, nogil=True, inline="always")
def _badd(band, r, c, val):
    if r < c:
        r, c = c, r
    band[r - c, c] += val


@njit(cache=CACHE, nogil=True)
def band_ldlt(band, shift_x, shift_l, W, piv_tol):
    """J + diag(shift_x on q/u rows, −shift_l on λ rows (index mod 3d ≥ 2d)) = L D Lᵀ into
    W in linalg.band_ldlt's layout (W[0, j] = D_j, W[r, j] = L[j + r, j]), the pivots
    clamped and counted as there; returns (n_pos, n_neg, n_small).  Modified: W.

    Right-looking on a column-major copy of the band (C[j, r] = J[j + r, j]): column j's
    rank-one update of the columns below is a contiguous, vectorisable loop without a
    reduction chain, and a zero multiplier (the band's structural zeros) skips its
    column.  The same pivots as linalg.band_ldlt_blocks up to round-off (the updates are
    summed in another order)."""
    nb = band.shape[0] - 1
    n = band.shape[1]
    b3 = 3 * DOF
    b2 = 2 * DOF
    C = np.empty((n, nb + 1))
    for j in range(n):
        for r in range(nb + 1):
            C[j, r] = band[r, j]
        C[j, 0] += shift_x if j % b3 < b2 else -shift_l
    lcol = np.empty(nb + 1)
    npos = 0
    nneg = 0
    nsmall = 0
    for j in range(n):
        s = C[j, 0]
        if abs(s) <= piv_tol:
            nsmall += 1
            s = piv_tol if s >= 0 else -piv_tol
        if s > 0:
            npos += 1
        else:
            nneg += 1
        W[0, j] = s
        m = min(nb, n - 1 - j)
        for r in range(1, m + 1):
            lr = C[j, r] / s
            lcol[r] = lr
            W[r, j] = lr
        for r2 in range(1, m + 1):
            a = C[j, r2]
            if a != 0.0:
                c2 = j + r2
                for r1 in range(r2, m + 1):
                    C[c2, r1 - r2] -= a * lcol[r1]
    return npos, nneg, nsmall


@njit(cache=CACHE, nogil=True, inline="always")
def _grid3(z, x1, x2, k, qv, dt):
    # qv[0] = q_{k+1}, qv[1] = q_{k+2}, qv[2] = v_{k+1} = (q_{k+2} − q_{k+1})/Δt
    for c in range(DOF):
        qa = _qval(z, x1, x2, k + 1, c)
        qb = _qval(z, x1, x2, k + 2, c)
        qv[0, c] = qa
        qv[1, c] = qb
        qv[2, c] = (qb - qa) / dt


@njit(cache=CACHE, nogil=True)
def evaluate(z, x1, x2, xn, cp, th, dt, grad, band, want_band, want_phi=True):
    """Φ(z) (0 unless want_phi); writes ∇Φ into ``grad`` (3dn,) and, if want_band, J into
    ``band`` (9d, 3dn).  x1, x2 (d,); xn (n, d).  Modified in place: grad, band.
    """
    d = DOF
    n = xn.shape[0]
    n3 = 3 * d * n
    for i in range(n3):
        grad[i] = 0.0
    if want_band:
        for r in range(band.shape[0]):
            for c in range(n3):
                band[r, c] = 0.0
    kind, M, w = cp[VC_KIND], cp[VC_M], cp[VC_W]
    dt2 = dt * dt
    idt = 1.0 / dt
    fw = np.empty((10, d, d))
    qv = np.empty((5, d))
    F = fw[0, 0]
    Fq, Fv, Fu = fw[1], fw[2], fw[3]
    Hqq, Hqv, Hqu, Hvv, Hvu, Huu = fw[4], fw[5], fw[6], fw[7], fw[8], fw[9]
    # the plant's arguments are views made once; each constraint copies its values in
    qa, qb, va, u, lam = qv[0], qv[1], qv[2], qv[3], qv[4]
    phi = 0.0
    for k in range(n):
        ic = 3 * d * k  # q_{k+3}
        iu = ic + d  # u_{k+1}
        il = ic + 2 * d  # λ_{k+1}
        ib = ic - 3 * d  # q_{k+2} (valid if k >= 1)
        ia = ic - 6 * d  # q_{k+1} (valid if k >= 2)
        _grid3(z, x1, x2, k, qv, dt)
        for c in range(d):
            u[c] = z[iu + c]
            lam[c] = z[il + c]
        vderivs(qa, va, u, lam, th, F, Fq, Fv, Fu, Hqq, Hqv, Hqu, Hvv, Hvu, Huu)
        for i in range(d):
            g = dt2 * F[i] - (z[ic + i] - 2.0 * qb[i] + qa[i])
            phi += lam[i] * g
            grad[il + i] = g
        for j in range(d):
            sa = 0.0
            sb = 0.0
            su = 0.0
            for i in range(d):
                sa += lam[i] * (dt2 * Fq[i, j] - dt * Fv[i, j])
                sb += lam[i] * (dt * Fv[i, j])
                su += lam[i] * (dt2 * Fu[i, j])
            if k >= 2:
                grad[ia + j] += sa - lam[j]
            if k >= 1:
                grad[ib + j] += sb + 2.0 * lam[j]
            grad[ic + j] -= lam[j]
            grad[iu + j] += su
        if want_band:
            for i in range(d):  # the rows of λ_i: ∂g_i/∂(q_a, q_b, q_c, u)
                for j in range(d):
                    eye = 1.0 if i == j else 0.0
                    if k >= 2:
                        _badd(band, il + i, ia + j, dt2 * Fq[i, j] - dt * Fv[i, j] - eye)
                    if k >= 1:
                        _badd(band, il + i, ib + j, dt * Fv[i, j] + 2.0 * eye)
                    _badd(band, il + i, iu + j, dt2 * Fu[i, j])
                _badd(band, il + i, ic + i, -1.0)
            # Δt² × Hessian of λᵀf in (q_a, q_b, u) through v = (q_b − q_a)/Δt; blocks of
            # one variable group add their lower triangle only (m ≤ j)
            for j in range(d):
                for m in range(d):
                    if k >= 2:
                        if m <= j:
                            band[ia + j - (ia + m), ia + m] += dt2 * (
                                Hqq[j, m] - (Hqv[j, m] + Hqv[m, j]) * idt
                                + Hvv[j, m] * idt * idt)
                        _badd(band, ia + j, ib + m, dt2 * (Hqv[j, m] * idt
                                                         - Hvv[j, m] * idt * idt))
                        _badd(band, ia + j, iu + m, dt2 * (Hqu[j, m] - Hvu[j, m] * idt))
                    if k >= 1:
                        if m <= j:
                            band[j - m, ib + m] += dt2 * (Hvv[j, m] * idt * idt)
                        _badd(band, ib + j, iu + m, dt2 * (Hvu[j, m] * idt))
                    if m <= j:
                        band[j - m, iu + m] += dt2 * Huu[j, m]
        # tracking cost of q_{k+3}; the derivative of h(q^N − q) in q brings a minus
        for c in range(d):
            wq = cp[_BX + c] + (cp[_BT + c] if k == n - 1 else 0.0)
            e = xn[k, c] - z[ic + c]
            hq1, hq2 = h_d12(e, kind, cp[_AX + c], cp[_ALX + c], M, w)
            grad[ic + c] -= wq * hq1
            uc = z[iu + c]
            hu1, hu2 = h_d12(uc, kind, cp[_AU + c], cp[_ALU + c], M, w)
            grad[iu + c] += cp[_BU + c] * hu1
            if want_phi:
                phi += wq * h_value(e, kind, cp[_AX + c], cp[_ALX + c], M)
                phi += cp[_BU + c] * h_value(uc, kind, cp[_AU + c], cp[_ALU + c], M)
            if want_band:
                band[0, ic + c] += wq * hq2
                band[0, iu + c] += cp[_BU + c] * hu2
    return phi


@njit(cache=CACHE, nogil=True)
def constraints(z, x1, x2, xn, th, dt, out):
    """g_i, i = 1..n, into ``out`` (≥ dn,): g_{k+1, c} at out[d·k + c].  Modified: out."""
    d = DOF
    n = xn.shape[0]
    dt2 = dt * dt
    qv = np.empty((4, d))
    qa, qb, va, u = qv[0], qv[1], qv[2], qv[3]
    F = np.empty(d)
    for k in range(n):
        ic = 3 * d * k
        _grid3(z, x1, x2, k, qv, dt)
        for c in range(d):
            u[c] = z[ic + d + c]
        vf(qa, va, u, th, F)
        for i in range(d):
            out[d * k + i] = dt2 * F[i] - (z[ic + i] - 2.0 * qb[i] + qa[i])


@njit(cache=CACHE, nogil=True)
def objective(z, x1, x2, xn, cp, th, dt):
    """(cost, ‖g‖₁, ‖g‖₂) at z — the parts of the ℓ1 merit function."""
    d = DOF
    n = xn.shape[0]
    kind, M = cp[VC_KIND], cp[VC_M]
    dt2 = dt * dt
    qv = np.empty((4, d))
    qa, qb, va, u = qv[0], qv[1], qv[2], qv[3]
    F = np.empty(d)
    cost = 0.0
    g1 = 0.0
    g2 = 0.0
    for k in range(n):
        ic = 3 * d * k
        iu = ic + d
        _grid3(z, x1, x2, k, qv, dt)
        for c in range(d):
            u[c] = z[iu + c]
        vf(qa, va, u, th, F)
        for c in range(d):
            g = dt2 * F[c] - (z[ic + c] - 2.0 * qb[c] + qa[c])
            g1 += abs(g)
            g2 += g * g
            wq = cp[_BX + c] + (cp[_BT + c] if k == n - 1 else 0.0)
            cost += wq * h_value(xn[k, c] - z[ic + c], kind, cp[_AX + c], cp[_ALX + c], M)
            cost += cp[_BU + c] * h_value(z[iu + c], kind, cp[_AU + c], cp[_ALU + c], M)
    return cost, g1, np.sqrt(g2)


@njit(cache=CACHE, nogil=True)
def cost_gradient(z, xn, cp, out):
    """Gradient of the cost part of Φ (zero in λ slots) into ``out`` (3dn,)."""
    d = DOF
    n = xn.shape[0]
    kind, M, w = cp[VC_KIND], cp[VC_M], cp[VC_W]
    for k in range(n):
        ic = 3 * d * k
        for c in range(d):
            wq = cp[_BX + c] + (cp[_BT + c] if k == n - 1 else 0.0)
            out[ic + c] = -wq * h_d12(xn[k, c] - z[ic + c], kind, cp[_AX + c], cp[_ALX + c],
                                      M, w)[0]
            out[ic + d + c] = cp[_BU + c] * h_d12(z[ic + d + c], kind, cp[_AU + c],
                                                  cp[_ALU + c], M, w)[0]
            out[ic + 2 * d + c] = 0.0


@njit(cache=CACHE, nogil=True)
def convexify(band, z, xn, cp, K):
    """K = J with the negative curvature of every cost term flipped (h'' → |h''|); the
    cost Hessian is diagonal, one entry per coordinate and input.  Modified: K."""
    d = DOF
    n = xn.shape[0]
    kind, M, w = cp[VC_KIND], cp[VC_M], cp[VC_W]
    for r in range(band.shape[0]):
        for c in range(band.shape[1]):
            K[r, c] = band[r, c]
    for k in range(n):
        ic = 3 * d * k
        for c in range(d):
            wq = cp[_BX + c] + (cp[_BT + c] if k == n - 1 else 0.0)
            hq2 = h_d12(xn[k, c] - z[ic + c], kind, cp[_AX + c], cp[_ALX + c], M, w)[1]
            hu2 = h_d12(z[ic + d + c], kind, cp[_AU + c], cp[_ALU + c], M, w)[1]
            if hq2 < 0.0:
                K[0, ic + c] -= 2.0 * wq * hq2
            if hu2 < 0.0:
                K[0, ic + d + c] -= 2.0 * cp[_BU + c] * hu2
