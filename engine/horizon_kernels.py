"""Template: the horizon kernels of one plant (Φ, ∇Φ, banded J, constraints, cost).

This module is a *template*.  Its kernels call the plant's jitted
``derivs(x, v, u, theta)`` as the module global ``derivs``; fptmpc.engine.kernels
writes one copy of this text per plant into the kernel cache directory with the
binding block below replaced, so numba compiles (and caches on disk) one
specialisation per plant.  Imported directly, the module is the Duffing copy.

Grid points x_1..x_N with step Δt; x_1, x_2 are the fixed initial state.
Constraints (paper eq. 8), i = 1..n with n = N−2::

    g_i = Δt²·f(x_i, v_i, u_i) − (x_{i+2} − 2 x_{i+1} + x_i),   v_i = (x_{i+1} − x_i)/Δt

Auxiliary function (eq. 8)::

    Φ = Σ_{j=3..N} B_x h_q(x^N_j − x_j) + B_T h_q(x^N_N − x_N) + Σ_i B_u h_u(u_i) + Σ_i λ_i g_i

Unknowns are interleaved per time index, z = (x_3, u_1, λ_1, x_4, u_2, λ_2, …),
length 3n, so that J is banded with half-bandwidth 8; J is stored in lower
band form ``band[d, c] = J[c + d, c]``, shape (9, 3n).  ``cp`` is the cost
vector (fptmpc.engine.costs.COST_LAYOUT), ``th`` the plant's theta.
"""

import numpy as np
from numba import njit

from fptmpc.engine.costs import h_d12, h_value
from fptmpc.engine.linalg import band_ldlt  # noqa: F401 (the solvers' LDLᵀ, see DOF)
from fptmpc.engine.slots import (
    C_A_U,
    C_A_X,
    C_ALPHA_U,
    C_ALPHA_X,
    C_B_TERMINAL,
    C_B_U,
    C_B_X,
    C_KIND,
    C_M,
    C_W,
)

# isort: split
# >>> plant binding: generated modules replace this block
from fptmpc.engine.models import _duffing_derivs as derivs

CACHE = True
# <<< plant binding

#: half-bandwidth of J in the interleaved layout
BANDWIDTH = 8
#: coordinates per block of z: the solver template (fptmpc.engine.solver_kernels) reads
#: its layout from DOF, and takes band_ldlt (λ rows: index mod 3 = 2) and convexify from
#: here; the d > 1 kernels (fptmpc.engine.vhorizon_kernels) supply their own
DOF = 1


@njit(cache=CACHE, nogil=True, inline="always")
def _xval(z, x1, x2, p):
    # grid point p (1-based) -> value
    if p == 1:
        return x1
    if p == 2:
        return x2
    return z[3 * (p - 3)]

@njit(cache=CACHE, nogil=True, inline="always")
def _badd(band, r, c, val):
    if r < c:
        r, c = c, r
    band[r - c, c] += val

@njit(cache=CACHE, nogil=True)
def evaluate(z, x1, x2, xn, cp, th, dt, grad, band, want_band, want_phi=True):
    """Φ(z) (0 unless want_phi); writes ∇Φ into ``grad`` (3n,) and, if want_band, J into
    ``band`` (9, 3n).  The fixed-point iterations need no Φ and skip its logs and powers.

    Modified in place: grad, band.
    """
    n = xn.shape[0]
    n3 = 3 * n
    for i in range(n3):
        grad[i] = 0.0
    if want_band:
        for d in range(BANDWIDTH + 1):
            for c in range(n3):
                band[d, c] = 0.0
    kind, A_x, al_x, B_x = cp[C_KIND], cp[C_A_X], cp[C_ALPHA_X], cp[C_B_X]
    A_u, al_u, B_u, M = cp[C_A_U], cp[C_ALPHA_U], cp[C_B_U], cp[C_M]
    w, B_T = cp[C_W], cp[C_B_TERMINAL]
    dt2 = dt * dt
    phi = 0.0
    for k in range(n):
        # constraint i = k+1 couples grid points k+1, k+2, k+3 and u_{k+1}
        iu = 3 * k + 1
        il = 3 * k + 2
        ia = 3 * (k - 2)  # z index of x_{k+1} (valid if k >= 2)
        ib = 3 * (k - 1)  # z index of x_{k+2} (valid if k >= 1)
        ic = 3 * k
        xa = _xval(z, x1, x2, k + 1)
        xb = _xval(z, x1, x2, k + 2)
        xc = z[ic]
        u = z[iu]
        lam = z[il]
        v = (xb - xa) / dt
        f, fx, fv, fu, fxx, fxv, fxu, fvv, fvu, fuu = derivs(xa, v, u, th)
        g = dt2 * f - (xc - 2.0 * xb + xa)
        phi += lam * g
        ga = dt2 * fx - dt * fv - 1.0
        gb = dt * fv + 2.0
        gu = dt2 * fu
        grad[il] = g
        if k >= 2:
            grad[ia] += lam * ga
        if k >= 1:
            grad[ib] += lam * gb
        grad[ic] -= lam
        grad[iu] += lam * gu
        if want_band:
            if k >= 2:
                _badd(band, il, ia, ga)
            if k >= 1:
                _badd(band, il, ib, gb)
            _badd(band, il, ic, -1.0)
            _badd(band, il, iu, gu)
            # λ Δt² × Hessian of f in (x_a, x_b, u) through v = (x_b − x_a)/Δt
            s = lam * dt2
            idt = 1.0 / dt
            h_aa = fxx - 2.0 * fxv * idt + fvv * idt * idt
            h_ab = fxv * idt - fvv * idt * idt
            h_bb = fvv * idt * idt
            h_au = fxu - fvu * idt
            h_bu = fvu * idt
            if k >= 2:
                band[0, ia] += s * h_aa
                _badd(band, ib, ia, s * h_ab)
                _badd(band, iu, ia, s * h_au)
            if k >= 1:
                band[0, ib] += s * h_bb
                _badd(band, iu, ib, s * h_bu)
            band[0, iu] += s * fuu
        # tracking cost of x_{k+3}; the derivative of h(x^N − x) in x brings a minus
        wq = B_x + (B_T if k == n - 1 else 0.0)
        hq1, hq2 = h_d12(xn[k] - xc, kind, A_x, al_x, M, w)
        grad[ic] -= wq * hq1
        hu1, hu2 = h_d12(u, kind, A_u, al_u, M, w)
        grad[iu] += B_u * hu1
        if want_phi:
            phi += wq * h_value(xn[k] - xc, kind, A_x, al_x, M)
            phi += B_u * h_value(u, kind, A_u, al_u, M)
        if want_band:
            band[0, ic] += wq * hq2
            band[0, iu] += B_u * hu2
    return phi

@njit(cache=CACHE, nogil=True)
def objective(z, x1, x2, xn, cp, th, dt):
    """(cost, ‖g‖₁, ‖g‖₂) at z — the parts of the ℓ1 merit function."""
    n = xn.shape[0]
    kind, A_x, al_x, B_x = cp[C_KIND], cp[C_A_X], cp[C_ALPHA_X], cp[C_B_X]
    A_u, al_u, B_u, M = cp[C_A_U], cp[C_ALPHA_U], cp[C_B_U], cp[C_M]
    B_T = cp[C_B_TERMINAL]
    dt2 = dt * dt
    cost = 0.0
    g1 = 0.0
    g2 = 0.0
    for k in range(n):
        xa = _xval(z, x1, x2, k + 1)
        xb = _xval(z, x1, x2, k + 2)
        xc = z[3 * k]
        u = z[3 * k + 1]
        f = derivs(xa, (xb - xa) / dt, u, th)[0]
        g = dt2 * f - (xc - 2.0 * xb + xa)
        g1 += abs(g)
        g2 += g * g
        wq = B_x + (B_T if k == n - 1 else 0.0)
        cost += wq * h_value(xn[k] - xc, kind, A_x, al_x, M)
        cost += B_u * h_value(u, kind, A_u, al_u, M)
    return cost, g1, np.sqrt(g2)

@njit(cache=CACHE, nogil=True)
def constraints(z, x1, x2, xn, th, dt, out):
    """g_i, i = 1..n, into ``out`` (n,). Modified in place: out."""
    n = xn.shape[0]
    dt2 = dt * dt
    for k in range(n):
        xa = _xval(z, x1, x2, k + 1)
        xb = _xval(z, x1, x2, k + 2)
        xc = z[3 * k]
        f = derivs(xa, (xb - xa) / dt, z[3 * k + 1], th)[0]
        out[k] = dt2 * f - (xc - 2.0 * xb + xa)

@njit(cache=CACHE, nogil=True)
def cost_gradient(z, xn, cp, out):
    """Gradient of the cost part of Φ (zero in λ slots) into ``out`` (3n,)."""
    n = xn.shape[0]
    kind, A_x, al_x, B_x = cp[C_KIND], cp[C_A_X], cp[C_ALPHA_X], cp[C_B_X]
    A_u, al_u, B_u, M = cp[C_A_U], cp[C_ALPHA_U], cp[C_B_U], cp[C_M]
    w, B_T = cp[C_W], cp[C_B_TERMINAL]
    for k in range(n):
        wq = B_x + (B_T if k == n - 1 else 0.0)
        out[3 * k] = -wq * h_d12(xn[k] - z[3 * k], kind, A_x, al_x, M, w)[0]
        out[3 * k + 1] = B_u * h_d12(z[3 * k + 1], kind, A_u, al_u, M, w)[0]
        out[3 * k + 2] = 0.0

@njit(cache=CACHE, nogil=True)
def convexify(band, z, xn, cp, K):
    """K = J with the negative curvature of every cost term flipped (h'' → |h''|).

    The cost's Hessian is diagonal (one h_q'' per x, one h_u'' per u), so this is the
    exact "absolute value" modification of its indefinite part; the constraint rows
    and the constraint curvature λ·Δt²·f'' are J's.  Modified in place: K.
    """
    n = xn.shape[0]
    kind, A_x, al_x, B_x = cp[C_KIND], cp[C_A_X], cp[C_ALPHA_X], cp[C_B_X]
    A_u, al_u, B_u, M = cp[C_A_U], cp[C_ALPHA_U], cp[C_B_U], cp[C_M]
    w, B_T = cp[C_W], cp[C_B_TERMINAL]
    for d in range(band.shape[0]):
        for c in range(band.shape[1]):
            K[d, c] = band[d, c]
    for k in range(n):
        wq = B_x + (B_T if k == n - 1 else 0.0)
        hq2 = h_d12(xn[k] - z[3 * k], kind, A_x, al_x, M, w)[1]
        hu2 = h_d12(z[3 * k + 1], kind, A_u, al_u, M, w)[1]
        if hq2 < 0.0:
            K[0, 3 * k] -= 2.0 * wq * hq2
        if hu2 < 0.0:
            K[0, 3 * k + 1] -= 2.0 * B_u * hu2
