"""Template: the horizon solvers of one plant (fpt and its variants, Newton-KKT).

A *template* like fptmpc.engine.horizon_kernels: the binding block imports the
horizon kernels of the plant; fptmpc.engine.kernels writes one copy per plant.  The same
text serves plants with d > 1 coordinates (kernels.vplan_kernels binds it to
fptmpc.engine.vhorizon_kernels): the binding supplies the block size DOF (z is blocks
(q, u, λ) of DOF entries each; 1 for the d = 1 kernels), the LDLᵀ ``band_ldlt`` that
shifts the λ rows of that layout, and the cost's ``convexify``; every index below is
written in DOF, every floating-point operation is the same for DOF = 1.
:func:`solve` is the one entry point, used by ``HorizonSolver``/``solve_horizon``
and by the scenario kernel alike, so both run the same machine code.

fpt (paper eq. 44 with the Jᵀ trick)::

    h = Jᵀ∇Φ = J∇Φ        (J symmetric)
    X ← X + [φ(A_opt‖h‖ + ξ*) − ξ*] · h/‖h‖

With A_opt < 0 and φ increasing this is a saturated descent step on ½‖∇Φ‖²;
linearised, X − X* contracts by I + φ'(ξ*) A_opt JᵀJ.  The "safe" A_opt is
−κ/(φ'(ξ*) λ_max(JᵀJ)), λ_max by power iteration on the banded J (60 steps at
the start, 3 warm steps per iteration after it, the largest value seen kept).

anderson: Anderson mixing (type II, memory m) of the same map G(X), restarted
whenever the accelerated iterate raises ‖∇Φ‖.

fpt-scaled: the same iteration in scaled unknowns y = S⁻¹X, S = diag(JᵀJ)^(−1/4) from
J at the start (symmetric Jacobi scaling, fixed for the horizon): h_y = J̃ S∇Φ with
J̃ = S J S, X ← X + [φ(A‖h_y‖ + ξ*) − ξ*]·S h_y/‖h_y‖.  It is gradient descent on
½‖S∇Φ‖² (same zeros as ∇Φ); linearised it contracts by I + φ'(ξ*) A J̃², the safe A
comes from λ_max(J̃²), and a step that would raise ‖S∇Φ‖ is retried with A halved.

fpt-newton: h = K⁻¹∇Φ with K the inertia-corrected KKT matrix of newton (below),
X ← X + [φ(A‖h‖_P + ξ*) − ξ*]·h/‖h‖_P, the norm over the plan's unknowns (x, u) by
default; linearised at a minimum (K = J) it contracts by (1 + φ'(ξ*) A), so the safe
A is −κ/φ'(ξ*) (κ = 1: Newton's step near the solution).  Where φ's curvature would
stretch the step beyond the linearised κ‖h‖, |A| is reduced to give exactly κ‖h‖ (the
saturation at ξ* + g stays).  The step is kept only if it lowers the ℓ1 merit of
newton (else A is halved).

newton: Newton on ∇Φ = 0 with IPOPT-style inertia correction.  K = J, or, if J's
inertia is wrong, J with the negative curvature of the cost terms flipped (the cost
Hessian is diagonal, so this is exact and O(n)); then K + diag(δ I_xu, −δ_c I_λ) is
factored by a banded LDLᵀ and δ is raised until it has exactly N−2 negative pivots
(Sylvester: then the step is a descent direction of a local minimiser, not a saddle
or maximum); the step is globalised by backtracking on the ℓ1 merit cost + ν‖g‖₁,
with one second-order correction of a rejected full step.  Where J itself has the
right inertia K = J, so the local convergence is Newton's.
"""

import math

import numpy as np
from numba import njit

from fptmpc.engine.linalg import (
    band_ldlt_solve,
    band_matvec,
    band_matvec2,
    extreme_abs_eigs,
    norm2,
    power_lambda_max,
    power_steps,
    solve_small,
)
from fptmpc.engine.phi import phi_value
from fptmpc.engine.status import (
    STATUS_CONVERGED,
    STATUS_FAILED,
    STATUS_LINESEARCH,
    STATUS_MAX_ITER,
    STATUS_NONFINITE,
    STATUS_NOT_MINIMUM,
    STATUS_STATIONARY,
)

# isort: split
# >>> plant binding: generated modules replace this block
from fptmpc.engine.horizon_kernels import (
    BANDWIDTH,  # noqa: F401 (part of the binding kernels.py writes)
    DOF,
    band_ldlt,
    constraints,  # noqa: F401 (re-exported to the loop kernels)
    convexify,
    cost_gradient,
    evaluate,
    objective,
)

CACHE = True
# which methods this copy compiles (1) or leaves out (0): fptmpc.engine.kernels writes them;
# numba prunes the branches of a left-out method before typing, so it is never compiled
WITH_FPT = WITH_ANDERSON = WITH_NEWTON = WITH_FPT_SCALED = WITH_FPT_NEWTON = 1
WITH_CERTIFICATE = 1
# the box bounds (solve_box's ``boxed``: projection, newton's interior point); without them
# solve_box refuses a box (STATUS_FAILED)
WITH_BOX = 1
# <<< plant binding

#: solver method codes (fptmpc.engine.solvers.METHODS maps names to them); IPOPT has no
#: kernel (it runs through CasADi, fptmpc.engine.ipopt): :func:`solve` refuses its code
FPT, ANDERSON, NEWTON, FPT_SCALED, FPT_NEWTON, IPOPT = 0, 1, 2, 3, 4, 5
#: layout of the float64 options vector ``opts`` of :func:`solve`
O_ITERATIONS, O_TOL, O_PHI_KIND, O_GAIN, O_XI, O_A_OPT, O_KAPPA, O_DPHI = range(8)
O_MEMORY, O_NEWTON_TOL, O_MAX_ITER, O_U_INI = 8, 9, 10, 11
#: contraction certificate on (1) / off (0), its tolerance; fpt-newton's norm (0: plan, 1: all)
O_CERTIFICATE, O_CERT_TOL, O_STEP_NORM = 12, 13, 14
N_OPTS = 15
#: rows of the work vectors ``ws`` (n3 columns each); Anderson's 2·memory rows follow
W_GRAD, W_HV, W_WORK, W_PV, W_ZT, W_GT, W_P, W_CG, W_FPREV, W_GPREV, W_GZ = range(11)
W_SCALE, W_SG = 11, 12  # fpt-scaled: S and S·∇Φ
N_WORK = 13
#: bands of ``wb`` ((9, n3) each): J, J at a trial point, LDLᵀ factor, an auxiliary
#: band (fpt-scaled: S J S; newton/fpt-newton: the convexified K)
B_J, B_TRIAL, B_FACTOR, B_AUX = range(4)
N_BANDS = 4
#: entries of ``info``: A_opt used, inertia (n_pos, n_neg, n_small) of J at the final
#: iterate, Newton's last δ, the certificate's predicted contraction factor and
#: iterations to its tolerance, the observed contraction of ‖∇Φ‖ per iteration
I_A_OPT, I_NPOS, I_NNEG, I_NSMALL, I_DELTA = range(5)
I_RHO, I_ITERS_TO_TOL, I_OBSERVED = 5, 6, 7
N_INFO = 8
#: evaluate's flags, solve_box's ``boxed`` and power_steps' count as the kernels pass them:
#: numpy scalars, which numba types as plain bool/int64 (a literal True, False or 2 at a call
#: site would compile the callee once more for that literal: evaluate costs about 1 s of CPU)
ON, OFF, TWO = np.bool_(True), np.bool_(False), np.int64(2)


@njit(cache=CACHE, nogil=True)
def project(z, lo, hi):
    """z ← min(max(z, lo), hi) entry by entry (the box's projection).  Modified: z."""
    for i in range(z.shape[0]):
        if z[i] < lo[i]:
            z[i] = lo[i]
        elif z[i] > hi[i]:
            z[i] = hi[i]


@njit(cache=CACHE, nogil=True, inline="always")
def safe_lambda(z, x1, x2, xn, cp, th, dt, band, gn, hv, hn, pkind, gain, xi, kappa, dphi,
                it, lam_seen, pv, work, zt, gt, bt):
    """λ_max(JᵀJ) for the safe A_opt, tracked along the iteration and never relaxed.

    J changes with z: at the paper's start (e = 0) the softened h_q'' is 0 and
    grows at once, so the first step is checked once: while it would raise ‖∇Φ‖
    the λ estimate is doubled (A_opt halved).  Modified in place: pv, work, zt, gt, bt.
    """
    lam = max(lam_seen, power_lambda_max(band, pv, work, 60 if it == 0 else 3, it > 0),
              1e-300)
    if it > 0:
        return lam
    for _ in range(60):
        A = -kappa / (dphi * lam)
        step = (phi_value(pkind, gain, A * hn + xi) - xi) / hn
        for i in range(z.shape[0]):
            zt[i] = z[i] + step * hv[i]
        evaluate(zt, x1, x2, xn, cp, th, dt, gt, bt, OFF, OFF)
        if norm2(gt) <= gn:
            break
        lam *= 2.0
    return lam

@njit(cache=CACHE, nogil=True, inline="always")
def fpt(z, x1, x2, xn, cp, th, dt, iters, tol, pkind, gain, xi, A_opt, kappa, dphi,
        hist, grad, band, hv, work, pv, zt, gt, bt, lo, hi, boxed):
    """Paper eq. (44) on J∇Φ, in place on z. Returns (status, iterations, A_used).

    hist (iters+1,) receives ‖∇Φ‖ at every iterate (NaN after an early stop).
    A_opt > 0 requests the safe choice −kappa/(dphi·λ_max(JᵀJ)).  ``boxed``: every step
    is projected onto the box [lo, hi] (docs/bounds.md; never entered without bounds).
    """
    for i in range(hist.shape[0]):
        hist[i] = np.nan
    A = A_opt
    lam_seen = 0.0
    for it in range(iters + 1):
        evaluate(z, x1, x2, xn, cp, th, dt, grad, band, it < iters, OFF)
        gn = norm2(grad)
        hist[it] = gn
        if not math.isfinite(gn):
            return STATUS_NONFINITE, it, A
        if gn < tol:
            return STATUS_CONVERGED, it, A
        if it == iters:
            break
        if A_opt > 0.0 and it > 0:
            # J∇Φ and the first of the 3 warm power steps of safe_lambda in one call
            # (independent products; same operations as apart, so the same bits)
            nv = norm2(pv)
            for i in range(pv.shape[0]):
                pv[i] /= nv
            band_matvec2(band, grad, hv, pv, work)
            hn = norm2(hv)
            if hn == 0.0:
                return STATUS_STATIONARY, it, A
            nw = norm2(work)
            lam = 0.0  # power_lambda_max's value: 0 if any step's J v vanishes
            if nw != 0.0:
                for i in range(pv.shape[0]):
                    pv[i] = work[i] / nw
                lam = power_steps(band, pv, work, TWO)
            lam_seen = max(lam_seen, lam, 1e-300)
            A = -kappa / (dphi * lam_seen)
        else:
            band_matvec(band, grad, hv)
            hn = norm2(hv)
            if hn == 0.0:
                return STATUS_STATIONARY, it, A
            if A_opt > 0.0:
                lam_seen = safe_lambda(z, x1, x2, xn, cp, th, dt, band, gn, hv, hn, pkind,
                                       gain, xi, kappa, dphi, it, lam_seen, pv, work, zt, gt,
                                       bt)
                A = -kappa / (dphi * lam_seen)
        step = (phi_value(pkind, gain, A * hn + xi) - xi) / hn
        for i in range(z.shape[0]):
            z[i] += step * hv[i]
        if WITH_BOX == 1 and boxed:
            project(z, lo, hi)
    return STATUS_MAX_ITER, iters, A

@njit(cache=CACHE, nogil=True)
def anderson(z, x1, x2, xn, cp, th, dt, iters, tol, pkind, gain, xi, A_opt, kappa, dphi,
             mem, hist, grad, band, hv, work, pv, zt, gt, bt, Fh, Gh, fprev, gprev, gz, M,
             rhs, lo, hi, boxed):
    """Anderson-accelerated eq. (44) map, in place on z. Returns (status, iters, A_used).

    Fh, Gh (mem, n) hold differences of residuals f = G(z) − z and of G(z).
    """
    n = z.shape[0]
    for i in range(hist.shape[0]):
        hist[i] = np.nan
    A = A_opt
    lam_seen = 0.0
    cnt = 0  # stored differences
    head = 0
    have_prev = False
    last_gn = np.inf
    for it in range(iters + 1):
        evaluate(z, x1, x2, xn, cp, th, dt, grad, band, it < iters, OFF)
        gn = norm2(grad)
        if have_prev and cnt > 0 and gn > last_gn:
            # accelerated point worse: fall back to the plain map value, restart memory
            for i in range(n):
                z[i] = gprev[i]
            cnt = 0
            head = 0
            have_prev = False
            evaluate(z, x1, x2, xn, cp, th, dt, grad, band, it < iters, OFF)
            gn = norm2(grad)
        hist[it] = gn
        if not math.isfinite(gn):
            return STATUS_NONFINITE, it, A
        if gn < tol:
            return STATUS_CONVERGED, it, A
        if it == iters:
            break
        last_gn = gn
        band_matvec(band, grad, hv)
        hn = norm2(hv)
        if hn == 0.0:
            return STATUS_STATIONARY, it, A
        if A_opt > 0.0:
            lam_seen = safe_lambda(z, x1, x2, xn, cp, th, dt, band, gn, hv, hn, pkind, gain,
                                   xi, kappa, dphi, it, lam_seen, pv, work, zt, gt, bt)
            A = -kappa / (dphi * lam_seen)
        step = (phi_value(pkind, gain, A * hn + xi) - xi) / hn
        # gz = G(z), f = gz − z = step·hv
        for i in range(n):
            gz[i] = z[i] + step * hv[i]
        if WITH_BOX == 1 and boxed:  # the projected map G(z) = P(z + step·h) and its residual
            project(gz, lo, hi)
            for i in range(n):
                hv[i] = (gz[i] - z[i]) / step
        if have_prev:
            for i in range(n):
                Fh[head, i] = step * hv[i] - fprev[i]
                Gh[head, i] = gz[i] - gprev[i]
            head = (head + 1) % mem
            cnt = min(cnt + 1, mem)
        for i in range(n):
            fprev[i] = step * hv[i]
            gprev[i] = gz[i]
        have_prev = True
        ok = False
        if cnt > 0:
            # normal equations (ΔFᵀΔF + εI) γ = ΔFᵀ f
            tr = 0.0
            for a in range(cnt):
                for b in range(cnt):
                    s = 0.0
                    for i in range(n):
                        s += Fh[a, i] * Fh[b, i]
                    M[a, b] = s
                tr += M[a, a]
                s = 0.0
                for i in range(n):
                    s += Fh[a, i] * fprev[i]
                rhs[a] = s
            for a in range(cnt):
                M[a, a] += 1e-10 * tr / cnt + 1e-300
            ok = solve_small(M, rhs, cnt)
        if ok:
            for i in range(n):
                s = gz[i]
                for a in range(cnt):
                    s -= Gh[a, i] * rhs[a]
                z[i] = s
            if WITH_BOX == 1 and boxed:
                project(z, lo, hi)
        else:
            for i in range(n):
                z[i] = gz[i]
    return STATUS_MAX_ITER, iters, A

# --------------------------------------------------------------------------- KKT matrix
@njit(cache=CACHE, nogil=True)
def band_scale(band):
    """max |J| over the band (the pivot tolerance's scale)."""
    scale = 0.0
    for d in range(band.shape[0]):
        for c in range(band.shape[1]):
            scale = max(scale, abs(band[d, c]))
    return scale


@njit(cache=CACHE, nogil=True)
def kkt_factor(band, z, xn, cp, K, W, delta_last, piv_tol):
    """Factor the inertia-corrected KKT matrix into W; returns (δ, code).

    K = J if J has exactly n negative and no small pivots; else J convexified
    (:func:`convexify`, into K) and, while its inertia is still wrong,
    + diag(δ on x/u rows, −δ_c on λ rows) with δ from 1e-4 (or a third of the last δ)
    raised ×100 the first time and ×8 after.  code: 0 K = J, 1 convexified, 2 with δ > 0,
    −1 δ exceeded 1e40 (no usable factor).  Modified in place: K, W.
    """
    nc = z.shape[0] // 3
    a, b, c0 = band_ldlt(band, 0.0, 0.0, W, piv_tol)
    if b == nc and c0 == 0:
        return 0.0, 0
    convexify(band, z, xn, cp, K)
    a, b, c0 = band_ldlt(K, 0.0, 0.0, W, piv_tol)
    if b == nc and c0 == 0:
        return 0.0, 1
    delta_c = 1e-8 * max(band_scale(band), 1.0) if c0 > 0 else 0.0
    delta = 1e-4 if delta_last == 0.0 else max(1e-20, delta_last / 3.0)
    while True:
        a, b, c0 = band_ldlt(K, delta, delta_c, W, piv_tol)
        if b == nc and c0 == 0:
            return delta, 2
        delta *= 100.0 if delta_last == 0.0 else 8.0
        if delta > 1e40:
            return delta, -1


@njit(cache=CACHE, nogil=True)
def final_inertia(z, x1, x2, xn, cp, th, dt, grad, band, W, inertia):
    """Pivot signs (n_pos, n_neg, n_small) of the unregularised J at z into ``inertia``.
    Modified in place: grad, band, W, inertia."""
    evaluate(z, x1, x2, xn, cp, th, dt, grad, band, ON, OFF)
    a, b, c0 = band_ldlt(band, 0.0, 0.0, W, 1e-13 * max(band_scale(band), 1.0))
    inertia[0], inertia[1], inertia[2] = a, b, c0


@njit(cache=CACHE, nogil=True)
def merit_parts(z, p, x1, x2, xn, cp, th, dt, nu, cg):
    """(ν, merit m0 = cost + ν‖g‖₁ at z, directional derivative of the merit along p).

    ν is raised to 1.1·max|λ + p_λ| when below (Nocedal-Wright 18.3).  Modified: cg.
    """
    n3 = z.shape[0]
    nc = n3 // 3
    lam_max = 0.0
    for k in range(nc // DOF):  # λ of block k: z[3·DOF·k + 2·DOF + c]
        for c in range(DOF):
            i = 3 * DOF * k + 2 * DOF + c
            lam_max = max(lam_max, abs(z[i] + p[i]))
    if nu < 1.1 * lam_max:
        nu = 1.1 * lam_max + 1e-8
    cost0, g10, _ = objective(z, x1, x2, xn, cp, th, dt)
    cost_gradient(z, xn, cp, cg)
    dd = 0.0
    for i in range(n3):
        dd += cg[i] * p[i]
    dd -= nu * g10
    return nu, cost0 + nu * g10, dd


# --------------------------------------------------------------------------- newton
@njit(cache=CACHE, nogil=True)
def second_order_correction(z, zt, x1, x2, xn, cp, th, dt, W, nu, m0, dd, corr, gc):
    """zt ← zt + d, d = −K⁻¹(0; g(zt)) (W: K's factor), if the corrected full step passes
    the Armijo test of the ℓ1 merit; returns whether it did (zt unchanged if not).
    Modified in place: zt (on success), corr, gc."""
    n3 = z.shape[0]
    nc = n3 // 3
    constraints(zt, x1, x2, xn, th, dt, gc)
    for k in range(nc // DOF):  # g of block k: gc[DOF·k + c]
        for c in range(DOF):
            corr[3 * DOF * k + c] = 0.0
            corr[3 * DOF * k + DOF + c] = 0.0
            corr[3 * DOF * k + 2 * DOF + c] = -gc[DOF * k + c]
    band_ldlt_solve(W, corr)
    for i in range(n3):
        corr[i] += zt[i]
    c2, g12, _ = objective(corr, x1, x2, xn, cp, th, dt)
    m2 = c2 + nu * g12
    if math.isfinite(m2) and m2 <= m0 + 1e-4 * min(dd, 0.0):
        for i in range(n3):
            zt[i] = corr[i]
        return True
    return False


@njit(cache=CACHE, nogil=True)
def newton(z, x1, x2, xn, cp, th, dt, max_iter, tol, hist, grad, band, W, K, p, cg, zt,
           corr, gc, inertia):
    """Inertia-corrected Newton-KKT with ℓ1-merit backtracking, in place on z.

    Returns (status, iterations, last δ). ``inertia`` (3,) receives the pivot
    signs (n_pos, n_neg, n_small) of the unregularised J at the final iterate.
    hist (max_iter+1,) receives ‖∇Φ‖ per iterate (NaN after the last).  A rejected full
    step gets one second-order correction (Nocedal-Wright §18.3): z + p + d with
    K d = −(0; g(z + p)) on the constraint rows, kept if it passes the merit test
    (curved constraints otherwise shrink every step, the Maratos effect).  Work: corr
    (3n,), gc (≥ n,).
    """
    n3 = z.shape[0]
    nc = n3 // 3
    for i in range(hist.shape[0]):
        hist[i] = np.nan
    nu = 1.0
    delta_last = 0.0
    delta = 0.0
    fresh = False  # grad, band already hold ∇Φ, J at z (from the accepted full step)
    for it in range(max_iter + 1):
        if not fresh:
            evaluate(z, x1, x2, xn, cp, th, dt, grad, band, ON, OFF)
        fresh = False
        gn = norm2(grad)
        hist[it] = gn
        if not math.isfinite(gn):
            return STATUS_NONFINITE, it, delta
        piv_tol = 1e-13 * max(band_scale(band), 1.0)
        if gn < tol:
            a, b, c0 = band_ldlt(band, 0.0, 0.0, W, piv_tol)
            inertia[0], inertia[1], inertia[2] = a, b, c0
            if b == nc and c0 == 0:
                return STATUS_CONVERGED, it, delta
            return STATUS_NOT_MINIMUM, it, delta
        if it == max_iter:
            break
        delta, code = kkt_factor(band, z, xn, cp, K, W, delta_last, piv_tol)
        if code < 0:  # no usable KKT factor (δ > 1e40): the solver gives up
            return STATUS_FAILED, it, delta
        if code == 2:
            delta_last = delta
        for i in range(n3):
            p[i] = -grad[i]
        band_ldlt_solve(W, p)
        nu, m0, dd = merit_parts(z, p, x1, x2, xn, cp, th, dt, nu, cg)
        alpha = 1.0
        accepted = False
        for _ls in range(60):
            for i in range(n3):
                zt[i] = z[i] + alpha * p[i]
            c1, g11, _ = objective(zt, x1, x2, xn, cp, th, dt)
            m1 = c1 + nu * g11
            merit_ok = math.isfinite(m1) and m1 <= m0 + 1e-4 * alpha * min(dd, 0.0)
            if _ls == 0:
                # ∇Φ and J at the full step: the next iteration's if it is accepted.
                # Near a solution the merit test drowns in round-off; a full step that
                # halves ‖∇Φ‖ is accepted as well (filter-style second criterion).
                evaluate(zt, x1, x2, xn, cp, th, dt, grad, band, ON, OFF)
                if merit_ok or norm2(grad) <= 0.5 * gn:
                    accepted = True
                    fresh = True
                    break
                if second_order_correction(z, zt, x1, x2, xn, cp, th, dt, W, nu, m0, dd,
                                           corr, gc):
                    accepted = True
                    break
            elif merit_ok:
                accepted = True
                break
            alpha *= 0.5
        if not accepted:
            # merit stagnates at round-off near a solution: accept a step that lowers ‖∇Φ‖
            for i in range(n3):
                zt[i] = z[i] + p[i]
            evaluate(zt, x1, x2, xn, cp, th, dt, grad, band, ON, OFF)
            if norm2(grad) < gn:
                fresh = True
            else:
                final_inertia(z, x1, x2, xn, cp, th, dt, grad, band, W, inertia)
                return STATUS_LINESEARCH, it, delta
        for i in range(n3):
            z[i] = zt[i]
    final_inertia(z, x1, x2, xn, cp, th, dt, grad, band, W, inertia)
    return STATUS_MAX_ITER, max_iter, delta


# --------------------------------------------------------------------------- interior point
@njit(cache=CACHE, nogil=True)
def barrier_value(z, lo, hi, mu):
    """−μ Σ ln(z − lo) − μ Σ ln(hi − z) over the finite bounds (+inf outside the box)."""
    s = 0.0
    for i in range(z.shape[0]):
        if lo[i] > -np.inf:
            d = z[i] - lo[i]
            if d <= 0.0:
                return np.inf
            s -= mu * math.log(d)
        if hi[i] < np.inf:
            d = hi[i] - z[i]
            if d <= 0.0:
                return np.inf
            s -= mu * math.log(d)
    return s


@njit(cache=CACHE, nogil=True)
def kkt_errors(z, grad, lo, hi, vl, vu, mu):
    """(E_0, E_μ): max(‖∇Φ − v_L + v_U‖₂, max_i |s_i v_i − μ|) with μ = 0 and with μ
    (s_i = z_i − lo_i, hi_i − z_i over the finite bounds)."""
    sd = 0.0
    c0 = 0.0
    cm = 0.0
    for i in range(z.shape[0]):
        r = grad[i] - vl[i] + vu[i]
        sd += r * r
        if lo[i] > -np.inf:
            c = (z[i] - lo[i]) * vl[i]
            c0 = max(c0, abs(c))
            cm = max(cm, abs(c - mu))
        if hi[i] < np.inf:
            c = (hi[i] - z[i]) * vu[i]
            c0 = max(c0, abs(c))
            cm = max(cm, abs(c - mu))
    sd = math.sqrt(sd)
    return max(sd, c0), max(sd, cm)


@njit(cache=CACHE, nogil=True)
def barrier_band(band, z, lo, hi, vl, vu, out):
    """out = J + Σ, Σ = diag(v_L/(z − lo) + v_U/(hi − z)): the barrier KKT matrix (the
    bounds add only diagonal terms, so the band and its LDLᵀ stay).  Modified: out."""
    for d in range(band.shape[0]):
        for c in range(band.shape[1]):
            out[d, c] = band[d, c]
    for i in range(z.shape[0]):
        if lo[i] > -np.inf:
            out[0, i] += vl[i] / (z[i] - lo[i])
        if hi[i] < np.inf:
            out[0, i] += vu[i] / (hi[i] - z[i])


@njit(cache=CACHE, nogil=True)
def interior_point(z, x1, x2, xn, cp, th, dt, lo, hi, max_iter, tol, hist, grad, band, W,
                   K, p, cg, zt, gt, bt, inertia, mult):
    """Primal-dual interior point on the bounded horizon NLP, in place on z
    (docs/bounds.md).  Returns (status, iterations, last δ).

    Log barrier −μ Σ ln(z − lo) − μ Σ ln(hi − z) on the bounded entries, bound
    multipliers v_L, v_U ≥ 0; the Newton step of the perturbed KKT conditions
    ∇Φ − v_L + v_U = 0, (z − lo) v_L = μ, (hi − z) v_U = μ is (J + Σ) p = −(∇Φ − μ/(z − lo)
    + μ/(hi − z)), Σ diagonal, factored with newton's inertia correction (kkt_factor on
    J + Σ: exactly N − 2 negative pivots).  Fraction to the boundary τ = max(0.99, 1 − μ)
    for z and (separately) for v; backtracking on the barrier ℓ1 merit; μ ← max(μ_min,
    min(μ/5, μ^1.5)) once E_μ ≤ 10μ; stop at E_0 < tol (μ_min = tol/10) with the inertia
    of J + Σ checked.  hist receives E_0 per iterate, mult v_L − v_U at the end.
    """
    n3 = z.shape[0]
    nc = n3 // 3
    for i in range(hist.shape[0]):
        hist[i] = np.nan
    vl = np.zeros(n3)
    vu = np.zeros(n3)
    dvl = np.zeros(n3)
    dvu = np.zeros(n3)
    mu = 0.1
    mu_min = max(tol / 10.0, 1e-300)
    # push the start into the box's interior (and the bound multipliers to μ / slack)
    for i in range(n3):
        has_lo, has_hi = lo[i] > -np.inf, hi[i] < np.inf
        pl = 1e-2 * max(1.0, abs(lo[i])) if has_lo else 0.0
        pu = 1e-2 * max(1.0, abs(hi[i])) if has_hi else 0.0
        if has_lo and has_hi:
            pl = min(pl, 1e-2 * (hi[i] - lo[i]))
            pu = min(pu, 1e-2 * (hi[i] - lo[i]))
        if has_lo and z[i] < lo[i] + pl:
            z[i] = lo[i] + pl
        if has_hi and z[i] > hi[i] - pu:
            z[i] = hi[i] - pu
        if has_lo:
            vl[i] = mu / (z[i] - lo[i])
        if has_hi:
            vu[i] = mu / (hi[i] - z[i])
    nu = 1.0
    delta_last = 0.0
    delta = 0.0
    status = STATUS_MAX_ITER
    its = max_iter
    for it in range(max_iter + 1):
        evaluate(z, x1, x2, xn, cp, th, dt, grad, band, ON, OFF)
        e0, emu = kkt_errors(z, grad, lo, hi, vl, vu, mu)
        hist[it] = e0
        if not math.isfinite(e0):
            status, its = STATUS_NONFINITE, it
            break
        barrier_band(band, z, lo, hi, vl, vu, bt)
        # the pivot tolerance from J, not J + Σ: Σ of an active bound grows like 1/μ
        piv_tol = 1e-13 * max(band_scale(band), 1.0)
        if e0 < tol:
            a, b, c0 = band_ldlt(bt, 0.0, 0.0, W, piv_tol)
            inertia[0], inertia[1], inertia[2] = a, b, c0
            status = STATUS_CONVERGED if (b == nc and c0 == 0) else STATUS_NOT_MINIMUM
            its = it
            break
        if it == max_iter:
            break
        while mu > mu_min and emu <= 10.0 * mu:
            mu = max(mu_min, min(0.2 * mu, mu ** 1.5))
            e0, emu = kkt_errors(z, grad, lo, hi, vl, vu, mu)
        delta, code = kkt_factor(bt, z, xn, cp, K, W, delta_last, piv_tol)
        if code < 0:
            status, its = STATUS_FAILED, it
            break
        if code == 2:
            delta_last = delta
        for i in range(n3):
            r = grad[i]
            if lo[i] > -np.inf:
                r -= mu / (z[i] - lo[i])
            if hi[i] < np.inf:
                r += mu / (hi[i] - z[i])
            p[i] = -r
        band_ldlt_solve(W, p)
        # fraction to the boundary, primal and dual; the dual step of the bound multipliers
        tau = max(0.99, 1.0 - mu)
        a_max = 1.0
        ad_max = 1.0
        for i in range(n3):
            if lo[i] > -np.inf:
                s = z[i] - lo[i]
                if p[i] < 0.0:
                    a_max = min(a_max, -tau * s / p[i])
                dvl[i] = mu / s - vl[i] - vl[i] / s * p[i]
                if dvl[i] < 0.0:
                    ad_max = min(ad_max, -tau * vl[i] / dvl[i])
            if hi[i] < np.inf:
                s = hi[i] - z[i]
                if p[i] > 0.0:
                    a_max = min(a_max, tau * s / p[i])
                dvu[i] = mu / s - vu[i] + vu[i] / s * p[i]
                if dvu[i] < 0.0:
                    ad_max = min(ad_max, -tau * vu[i] / dvu[i])
        nu, m0, dd = merit_parts(z, p, x1, x2, xn, cp, th, dt, nu, cg)
        m0 += barrier_value(z, lo, hi, mu)
        for i in range(n3):
            if lo[i] > -np.inf:
                dd -= mu * p[i] / (z[i] - lo[i])
            if hi[i] < np.inf:
                dd += mu * p[i] / (hi[i] - z[i])
        alpha = a_max
        accepted = False
        for ls in range(60):
            for i in range(n3):
                zt[i] = z[i] + alpha * p[i]
            c1, g11, _ = objective(zt, x1, x2, xn, cp, th, dt)
            m1 = c1 + nu * g11 + barrier_value(zt, lo, hi, mu)
            if math.isfinite(m1) and m1 <= m0 + 1e-4 * alpha * min(dd, 0.0):
                accepted = True
                break
            if ls == 0:
                # near a solution the merit test drowns in round-off: a full step that
                # halves the barrier problem's KKT error is kept as well
                evaluate(zt, x1, x2, xn, cp, th, dt, gt, bt, OFF, OFF)
                for i in range(n3):
                    cg[i] = vl[i] + ad_max * dvl[i]
                    W[0, i] = vu[i] + ad_max * dvu[i]  # W's diagonal is free until the
                _, emu_t = kkt_errors(zt, gt, lo, hi, cg, W[0], mu)  # next factor
                if math.isfinite(emu_t) and emu_t <= 0.5 * emu:
                    accepted = True
                    break
            alpha *= 0.5
        if not accepted:
            status, its = STATUS_LINESEARCH, it
            break
        for i in range(n3):
            z[i] = zt[i]
            if lo[i] > -np.inf:
                v = vl[i] + ad_max * dvl[i]
                s = z[i] - lo[i]  # keep v_L s within [μ/10¹⁰, 10¹⁰ μ] (IPOPT's safeguard)
                vl[i] = min(max(v, mu / (1e10 * s)), 1e10 * mu / s)
            if hi[i] < np.inf:
                v = vu[i] + ad_max * dvu[i]
                s = hi[i] - z[i]
                vu[i] = min(max(v, mu / (1e10 * s)), 1e10 * mu / s)
    if status != STATUS_CONVERGED and status != STATUS_NOT_MINIMUM \
            and status != STATUS_NONFINITE:
        evaluate(z, x1, x2, xn, cp, th, dt, grad, band, ON, OFF)
        barrier_band(band, z, lo, hi, vl, vu, bt)
        a, b, c0 = band_ldlt(bt, 0.0, 0.0, W, 1e-13 * max(band_scale(band), 1.0))
        inertia[0], inertia[1], inertia[2] = a, b, c0
    for i in range(n3):
        mult[i] = vl[i] - vu[i]
    return status, its, delta


# --------------------------------------------------------------------------- fpt-newton
@njit(cache=CACHE, nogil=True)
def plan_norm(h, all_unknowns):
    """‖h‖ over the plan's unknowns (x, u) (or all of z); the full norm if that is 0."""
    if all_unknowns:
        return norm2(h)
    s = 0.0
    for i in range(h.shape[0]):
        if i % (3 * DOF) < 2 * DOF:  # not a λ
            s += h[i] * h[i]
    return math.sqrt(s) if s > 0.0 else norm2(h)


@njit(cache=CACHE, nogil=True)
def phi_inverse(kind, gain, y):
    """ξ with φ(ξ) = y, |y| < gain (tanh: atanh(y/g); algebraic: y/(g − |y|))."""
    if kind == 0:
        return math.atanh(y / gain)
    return y / (gain - abs(y))


@njit(cache=CACHE, nogil=True)
def linear_step_A(pkind, gain, xi, dphi, A0, hn):
    """A for a step of ‖h‖ = hn: A0, or, where φ's curvature would make the step
    ξ* − φ(ξ* + A0·hn) longer than the linearised one τ = φ'(ξ*)|A0|·hn (φ is steeper
    below ξ*, up to g/φ'(ξ*) times), the A whose step is exactly τ.  Saturation
    (steps near ξ* + g) is kept: there the step is shorter than τ and A0 stays."""
    tau = dphi * abs(A0) * hn
    if xi - phi_value(pkind, gain, A0 * hn + xi) <= tau or xi - tau <= -gain:
        return A0
    return (phi_inverse(pkind, gain, xi - tau) - xi) / hn


@njit(cache=CACHE, nogil=True)
def fpt_newton(z, x1, x2, xn, cp, th, dt, iters, tol, pkind, gain, xi, A_opt, kappa, dphi,
               all_norm, hist, grad, band, W, K, h, cg, zt, gt, bt, lo, hi, boxed):
    """Eq. (44) on h = K⁻¹∇Φ (K: newton's inertia-corrected KKT matrix), in place on z.

    Returns (status, iterations, A (the safe or fixed A), last δ).  A_opt > 0 requests the
    safe A = −κ/φ'(ξ*).  A step whose ℓ1 merit does not decrease (and that does not halve
    ‖∇Φ‖ at full length) is retried with A halved, up to 60 times.
    """
    n3 = z.shape[0]
    for i in range(hist.shape[0]):
        hist[i] = np.nan
    A0 = -kappa / dphi if A_opt > 0.0 else A_opt
    nu = 1.0
    delta_last = 0.0
    delta = 0.0
    fresh = False
    for it in range(iters + 1):
        if not fresh:
            evaluate(z, x1, x2, xn, cp, th, dt, grad, band, ON, OFF)
        fresh = False
        gn = norm2(grad)
        hist[it] = gn
        if not math.isfinite(gn):
            return STATUS_NONFINITE, it, A0, delta
        if gn < tol or gn == 0.0:
            return STATUS_CONVERGED, it, A0, delta
        if it == iters:
            break
        piv_tol = 1e-13 * max(band_scale(band), 1.0)
        delta, code = kkt_factor(band, z, xn, cp, K, W, delta_last, piv_tol)
        if code < 0:  # no usable KKT factor (δ > 1e40): the solver gives up
            return STATUS_FAILED, it, A0, delta
        if code == 2:
            delta_last = delta
        for i in range(n3):
            h[i] = grad[i]
        band_ldlt_solve(W, h)
        hn = plan_norm(h, all_norm)
        if hn == 0.0:
            return STATUS_STATIONARY, it, A0, delta
        for i in range(n3):
            zt[i] = -h[i]  # the Newton step p, for the merit's parts
        nu, m0, dd = merit_parts(z, zt, x1, x2, xn, cp, th, dt, nu, cg)
        A = linear_step_A(pkind, gain, xi, dphi, A0, hn)
        accepted = False
        for ls in range(60):
            step = (phi_value(pkind, gain, A * hn + xi) - xi) / hn  # < 0: z + step·h
            for i in range(n3):
                zt[i] = z[i] + step * h[i]
            if WITH_BOX == 1 and boxed:
                project(zt, lo, hi)
            c1, g11, _ = objective(zt, x1, x2, xn, cp, th, dt)
            m1 = c1 + nu * g11
            merit_ok = math.isfinite(m1) and m1 <= m0 + 1e-4 * (-step) * min(dd, 0.0)
            if ls == 0:
                # ∇Φ and J at the first trial: the next iteration's if it is kept; a first
                # step that halves ‖∇Φ‖ is kept as well (newton's second criterion)
                evaluate(zt, x1, x2, xn, cp, th, dt, gt, bt, ON, OFF)
                if merit_ok or norm2(gt) <= 0.5 * gn:
                    grad, gt = gt, grad
                    band, bt = bt, band
                    accepted = True
                    fresh = True
                    break
            elif merit_ok:
                accepted = True
                break
            A *= 0.5
        if not accepted:
            return STATUS_LINESEARCH, it, A0, delta
        for i in range(n3):
            z[i] = zt[i]
    return STATUS_MAX_ITER, iters, A0, delta


# --------------------------------------------------------------------------- fpt-scaled
@njit(cache=CACHE, nogil=True)
def jacobi_scale(band, S):
    """S_i = ‖J e_i‖^(−1/2) = diag(JᵀJ)_ii^(−1/4) (1 for an empty column).  Modified: S."""
    nb1 = band.shape[0]
    n = band.shape[1]
    for i in range(n):
        S[i] = 0.0
    for d in range(nb1):
        for c in range(n - d):
            v = band[d, c] * band[d, c]
            S[c] += v
            if d > 0:
                S[c + d] += v
    for i in range(n):
        S[i] = S[i] ** -0.25 if S[i] > 0.0 else 1.0


@njit(cache=CACHE, nogil=True)
def scale_band(band, S, out):
    """out = S J S in lower band form.  Modified in place: out."""
    n = band.shape[1]
    for d in range(band.shape[0]):
        for c in range(n):
            out[d, c] = S[c + d] * band[d, c] * S[c] if c + d < n else 0.0


@njit(cache=CACHE, nogil=True)
def scaled_norm(S, v):
    s = 0.0
    for i in range(v.shape[0]):
        t = S[i] * v[i]
        s += t * t
    return math.sqrt(s)


@njit(cache=CACHE, nogil=True)
def fpt_scaled(z, x1, x2, xn, cp, th, dt, iters, tol, pkind, gain, xi, A_opt, kappa, dphi,
               hist, grad, band, S, sg, bs, hv, work, pv, zt, gt, bt, lo, hi, boxed):
    """Eq. (44) in the scaled unknowns y = S⁻¹z, in place on z.  Returns (status, its, A).

    S (3n,) receives the Jacobi scale of J at the start; A_opt > 0 requests the safe
    A = −κ/(φ'(ξ*) λ_max(J̃²)), J̃ = S J S, λ_max tracked as in fpt and never relaxed.
    A step that raises ‖S∇Φ‖ is retried with A halved (the safe rule's λ doubled), up to
    60 times; status "stationary" if none lowers it.
    """
    n3 = z.shape[0]
    for i in range(hist.shape[0]):
        hist[i] = np.nan
    evaluate(z, x1, x2, xn, cp, th, dt, grad, band, ON, OFF)
    jacobi_scale(band, S)
    A = A_opt
    lam_seen = 0.0
    for it in range(iters + 1):
        gn = norm2(grad)
        hist[it] = gn
        if not math.isfinite(gn):
            return STATUS_NONFINITE, it, A
        if gn < tol or gn == 0.0:
            return STATUS_CONVERGED, it, A
        if it == iters:
            break
        scale_band(band, S, bs)
        for i in range(n3):
            sg[i] = S[i] * grad[i]
        band_matvec(bs, sg, hv)
        hn = norm2(hv)
        if hn == 0.0:
            return STATUS_STATIONARY, it, A
        if A_opt > 0.0:
            lam_seen = max(lam_seen, power_lambda_max(bs, pv, work, 60 if it == 0 else 3,
                                                      it > 0), 1e-300)
        res = norm2(sg)
        accepted = False
        for _ in range(61):
            if A_opt > 0.0:
                A = -kappa / (dphi * lam_seen)
            step = (phi_value(pkind, gain, A * hn + xi) - xi) / hn
            for i in range(n3):
                zt[i] = z[i] + step * S[i] * hv[i]
            if WITH_BOX == 1 and boxed:
                project(zt, lo, hi)
            evaluate(zt, x1, x2, xn, cp, th, dt, gt, bt, ON, OFF)
            if scaled_norm(S, gt) <= res:
                accepted = True
                break
            if A_opt > 0.0:
                lam_seen *= 2.0
            else:
                A *= 0.5
        if not accepted:
            return STATUS_STATIONARY, it, A
        for i in range(n3):
            z[i] = zt[i]
        grad, gt = gt, grad
        band, bt = bt, band
    return STATUS_MAX_ITER, iters, A


# --------------------------------------------------------------------------- certificate
@njit(cache=CACHE, nogil=True)
def observed_contraction(hist, its):
    """(‖∇Φ‖_its / ‖∇Φ‖_(its−m))^(1/m), m = min(10, its): the observed factor per iteration
    over the last m iterations (NaN for its = 0 or a zero/non-finite entry)."""
    m = min(10, its)
    if m <= 0:
        return np.nan
    a, b = hist[its - m], hist[its]
    if not (math.isfinite(a) and math.isfinite(b)) or a <= 0.0 or b <= 0.0:
        return np.nan
    return (b / a) ** (1.0 / m)


@njit(cache=CACHE, nogil=True)
def ipopt_answer(rows, z, x1, x2, xn, cp, th, dt, grad, band, W, hist, out):
    """What the engine computes at IPOPT's answer z, in one call: ‖∇Φ‖₂ at each row of
    ``rows`` (iterates in z's layout: the start, or every recorded iterate) into
    hist[:len(rows)] and at z into hist[-1] (sums of squares as numpy's ``g @ g`` takes
    them); out = (z finite, n_pos, n_neg, n_small of J at z (if z and its ‖∇Φ‖ are
    finite), the cost at z (if z is finite), the observed contraction of hist).
    Modified in place: grad, band, W, hist, out."""
    for k in range(rows.shape[0]):
        evaluate(rows[k], x1, x2, xn, cp, th, dt, grad, band, False, False)
        hist[k] = math.sqrt(np.dot(grad, grad))
    its = hist.shape[0] - 1
    evaluate(z, x1, x2, xn, cp, th, dt, grad, band, True, False)
    hist[its] = math.sqrt(np.dot(grad, grad))
    finite = True
    for i in range(z.shape[0]):
        if not math.isfinite(z[i]):
            finite = False
            break
    out[0] = 1.0 if finite else 0.0
    out[1] = out[2] = out[3] = out[4] = np.nan
    if finite and math.isfinite(hist[its]):
        a, b, c0 = band_ldlt(band, 0.0, 0.0, W, 1e-13 * max(band_scale(band), 1.0))
        out[1], out[2], out[3] = a, b, c0
    if finite:
        out[4] = objective(z, x1, x2, xn, cp, th, dt)[0]
    out[5] = observed_contraction(hist, its)


@njit(cache=CACHE, nogil=True)
def newton_map_radius(band, W, v, w, c, steps):
    """Spectral radius of M = I + c·K⁻¹J (W: the LDLᵀ factor of K) by ``steps`` power
    steps, (‖M^k v‖/‖v‖)^(1/k).  Modified in place: v, w."""
    n = v.shape[0]
    for i in range(n):
        v[i] = 1.0 + 0.5 * math.sin(1.7 * i + 0.3)
    nv = norm2(v)
    for i in range(n):
        v[i] /= nv
    log_growth = 0.0
    for _ in range(steps):
        band_matvec(band, v, w)
        band_ldlt_solve(W, w)
        for i in range(n):
            w[i] = v[i] + c * w[i]
        nw = norm2(w)
        if nw == 0.0:
            return 0.0
        log_growth += math.log(nw)
        for i in range(n):
            v[i] = w[i] / nw
    return math.exp(log_growth / steps)


@njit(cache=CACHE, nogil=True)
def certificate(method, z, x1, x2, xn, cp, th, dt, opts, A, ws, wb):
    """(ρ, iterations to tol): the linearised contraction factor of the method's map at z
    and the iterations that factor needs from ‖∇Φ(z)‖ to opts[O_CERT_TOL] (0 if already
    below, inf if ρ >= 1).

    fpt, anderson (its underlying map): ρ = max |1 + φ'(ξ*)A μ| over the extreme
    eigenvalues μ of JᵀJ; fpt-scaled: of J̃² = (S J S)²; fpt-newton: the spectral radius of
    I + φ'(ξ*)A K⁻¹J, which is |1 + φ'(ξ*)A| where K = J.  NaN for newton.
    """
    grad = ws[W_GT]
    band = wb[B_TRIAL]
    W = wb[B_FACTOR]
    evaluate(z, x1, x2, xn, cp, th, dt, grad, band, ON, OFF)
    gn = norm2(grad)
    c = opts[O_DPHI] * A
    if (WITH_FPT == 1 and method == FPT) or (WITH_ANDERSON == 1 and method == ANDERSON) or \
            (WITH_FPT_SCALED == 1 and method == FPT_SCALED):
        if WITH_FPT_SCALED == 1 and method == FPT_SCALED:
            scale_band(band, ws[W_SCALE], wb[B_AUX])
            band = wb[B_AUX]
        lo, hi = extreme_abs_eigs(band, W, 1e-10)
        rho = max(abs(1.0 + c * lo * lo), abs(1.0 + c * hi * hi))
    elif WITH_FPT_NEWTON == 1 and method == FPT_NEWTON:
        piv_tol = 1e-13 * max(band_scale(band), 1.0)
        delta, code = kkt_factor(band, z, xn, cp, wb[B_AUX], W, 0.0, piv_tol)
        if code == 0:
            rho = abs(1.0 + c)
        elif code < 0:
            rho = np.nan
        else:
            rho = newton_map_radius(band, W, ws[W_PV], ws[W_WORK], c, 60)
    else:
        return np.nan, np.nan
    tolc = opts[O_CERT_TOL]
    if not math.isfinite(rho):
        return rho, np.nan
    if gn <= tolc:
        return rho, 0.0
    if rho >= 1.0:
        return rho, np.inf
    if rho == 0.0:
        return rho, 1.0
    return rho, math.ceil(math.log(tolc / gn) / math.log(rho))


# --------------------------------------------------------------------------- entry point
@njit(cache=CACHE, nogil=True)
def solve(method, z, x1, x2, xn, cp, th, dt, opts, hist, ws, wb, wm, info):
    """Solve one horizon in place on z with ``method`` (FPT, ANDERSON, NEWTON, FPT_SCALED,
    FPT_NEWTON; IPOPT's code, and a method this copy leaves out (its ``WITH_*`` flag 0),
    give status STATUS_FAILED: IPOPT has no kernel), no bounds.

    opts (N_OPTS,) : options (layout O_*); hist (budget+1,) : receives ‖∇Φ‖ per iterate
    (NaN after the last); ws (N_WORK + 2·memory, 3n) work vectors; wb (N_BANDS, 9, 3n)
    bands; wm (memory, memory + 1) Anderson's small system; info (N_INFO,) receives
    A_opt, the inertia of J at the final iterate (newton always; the fpt family when
    converged), δ, and the certificate (when opts[O_CERTIFICATE]) and the observed
    contraction.  Returns (status, iterations).  Modified in place: z, hist, ws, wb, wm,
    info.
    """
    none = ws[W_GRAD][:0]
    return solve_box(method, z, x1, x2, xn, cp, th, dt, opts, hist, ws, wb, wm, info, none,
                     none, OFF, none)


@njit(cache=CACHE, nogil=True)
def solve_box(method, z, x1, x2, xn, cp, th, dt, opts, hist, ws, wb, wm, info, lo, hi,
              boxed, mult):
    """:func:`solve` with the box lo ≤ z ≤ hi when ``boxed`` (lo, hi (3n,) in z's
    layout, ±inf where unbounded; docs/bounds.md): the start is projected into the box;
    the fpt family projects every step onto it, newton is the primal-dual interior point
    :func:`interior_point` (mult (3n,) receives its bound multipliers v_L − v_U, hist its
    KKT error).  Without ``boxed`` it is :func:`solve` (lo, hi, mult unused).
    """
    if WITH_BOX == 0 and boxed:  # a module without the box: refuse, never ignore it
        for i in range(hist.shape[0]):
            hist[i] = np.nan
        return STATUS_FAILED, 0
    if WITH_BOX == 1 and boxed:
        project(z, lo, hi)
    for i in range(info.shape[0]):
        info[i] = np.nan
    grad = ws[W_GRAD]
    band = wb[B_J]
    iters = int(opts[O_ITERATIONS])
    pkind = int(opts[O_PHI_KIND])
    inertia = np.zeros(3, dtype=np.int64)
    A = np.nan
    if WITH_NEWTON == 1 and WITH_BOX == 1 and method == NEWTON and boxed:
        status, its, delta = interior_point(z, x1, x2, xn, cp, th, dt, lo, hi,
                                            int(opts[O_MAX_ITER]), opts[O_NEWTON_TOL], hist,
                                            grad, band, wb[B_FACTOR], wb[B_AUX], ws[W_P],
                                            ws[W_CG], ws[W_ZT], ws[W_GT], wb[B_TRIAL],
                                            inertia, mult)
        info[I_DELTA] = delta
        info[I_NPOS] = inertia[0]
        info[I_NNEG] = inertia[1]
        info[I_NSMALL] = inertia[2]
    elif WITH_NEWTON == 1 and method == NEWTON:
        status, its, delta = newton(z, x1, x2, xn, cp, th, dt, int(opts[O_MAX_ITER]),
                                    opts[O_NEWTON_TOL], hist, grad, band, wb[B_FACTOR],
                                    wb[B_AUX], ws[W_P], ws[W_CG], ws[W_ZT], ws[W_HV],
                                    ws[W_GT], inertia)
        info[I_DELTA] = delta
        info[I_NPOS] = inertia[0]
        info[I_NNEG] = inertia[1]
        info[I_NSMALL] = inertia[2]
    elif WITH_FPT == 1 and method == FPT:
        status, its, A = fpt(z, x1, x2, xn, cp, th, dt, iters, opts[O_TOL], pkind,
                             opts[O_GAIN], opts[O_XI], opts[O_A_OPT], opts[O_KAPPA],
                             opts[O_DPHI], hist, grad, band, ws[W_HV], ws[W_WORK], ws[W_PV],
                             ws[W_ZT], ws[W_GT], wb[B_TRIAL], lo, hi, boxed)
    elif WITH_ANDERSON == 1 and method == ANDERSON:
        mem = int(opts[O_MEMORY])
        status, its, A = anderson(z, x1, x2, xn, cp, th, dt, iters, opts[O_TOL], pkind,
                                  opts[O_GAIN], opts[O_XI], opts[O_A_OPT], opts[O_KAPPA],
                                  opts[O_DPHI], mem, hist, grad, band, ws[W_HV], ws[W_WORK],
                                  ws[W_PV], ws[W_ZT], ws[W_GT], wb[B_TRIAL],
                                  ws[N_WORK:N_WORK + mem], ws[N_WORK + mem:N_WORK + 2 * mem],
                                  ws[W_FPREV], ws[W_GPREV], ws[W_GZ], wm[:, :mem], wm[:, mem],
                                  lo, hi, boxed)
    elif WITH_FPT_SCALED == 1 and method == FPT_SCALED:
        status, its, A = fpt_scaled(z, x1, x2, xn, cp, th, dt, iters, opts[O_TOL], pkind,
                                    opts[O_GAIN], opts[O_XI], opts[O_A_OPT], opts[O_KAPPA],
                                    opts[O_DPHI], hist, grad, band, ws[W_SCALE], ws[W_SG],
                                    wb[B_AUX], ws[W_HV], ws[W_WORK], ws[W_PV], ws[W_ZT],
                                    ws[W_GT], wb[B_TRIAL], lo, hi, boxed)
    elif WITH_FPT_NEWTON == 1 and method == FPT_NEWTON:
        status, its, A, delta = fpt_newton(z, x1, x2, xn, cp, th, dt, iters, opts[O_TOL],
                                           pkind, opts[O_GAIN], opts[O_XI], opts[O_A_OPT],
                                           opts[O_KAPPA], opts[O_DPHI],
                                           opts[O_STEP_NORM] != 0.0, hist, grad, band,
                                           wb[B_FACTOR], wb[B_AUX], ws[W_HV], ws[W_CG],
                                           ws[W_ZT], ws[W_GT], wb[B_TRIAL], lo, hi, boxed)
        info[I_DELTA] = delta
    else:
        for i in range(hist.shape[0]):
            hist[i] = np.nan
        return STATUS_FAILED, 0
    if method != NEWTON:
        info[I_A_OPT] = A
        if status == STATUS_CONVERGED:
            final_inertia(z, x1, x2, xn, cp, th, dt, ws[W_GT], wb[B_TRIAL], wb[B_FACTOR],
                          inertia)
            info[I_NPOS] = inertia[0]
            info[I_NNEG] = inertia[1]
            info[I_NSMALL] = inertia[2]
    info[I_OBSERVED] = observed_contraction(hist, its)
    if WITH_CERTIFICATE == 1 and opts[O_CERTIFICATE] != 0.0 and method != NEWTON and \
            status != STATUS_NONFINITE:
        rho, k = certificate(method, z, x1, x2, xn, cp, th, dt, opts, A, ws, wb)
        info[I_RHO] = rho
        info[I_ITERS_TO_TOL] = k
    return status, its
