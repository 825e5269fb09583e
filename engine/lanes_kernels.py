"""Template: L horizons (and L closed-loop scenarios) of one plant in lockstep.

A *template* like fptmpc.engine.loop_kernels, and more: fptmpc.engine.lanes binds it to a
triple of plants and a lane count L, then unrolls its lane blocks
(fptmpc.engine.lane_expand: ``for l in range(L):`` with assignments only) into L
side-by-side copies that LLVM packs into SIMD instructions.  The raw text is never run as
it stands: read as plain loops its lane-local names would mix lanes.

Data layout: struct of arrays, lane last and contiguous: z (3n, L), ∇Φ (3n, L), the band
of J (9, 3n, L), per-lane scalars (L,).  Every lane runs exactly the operations of the
scalar solver (fptmpc.engine.solver_kernels.fpt: the same evaluation of ∇Φ and J, the same
column-by-column J·v, norms, power steps, φ and step), in the same order, so each lane's
z, ‖∇Φ‖ history, status and iteration count equal the scalar solve's bit for bit.  Lanes
advance in lockstep; a lane that stops (converged, non-finite, stationary) keeps its
final values (predicated stores) while the others go on.  Branches that depend on a
lane's values are selects (``x if mask else y``) inside lane blocks; branches on the
iteration or the grid index are shared by all lanes.  Calls of libm (pow, tanh) and of
the plant stay one scalar call per lane.

Where the scalar kernels would raise (a float division by zero under numba's Python
error model), the lanes kernels, compiled with ``error_model="numpy"``, set ``err[0]``
instead; the caller then runs the lanes' scenarios one by one (fptmpc.engine.lanes).
"""

# ruff: noqa: B007 (a lane block's copies differ by l even where its body does not read it)
import math

import numpy as np
from numba import njit

from fptmpc.engine.lane_select import lane_select
from fptmpc.engine.linalg import norm2
from fptmpc.engine.loop_common import finite_all, loop_metrics, shift_iterate_into
from fptmpc.engine.phi import phi_value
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
from fptmpc.engine.status import (
    LOOP_OK,
    LOOP_PLAN_DIVERGED,
    LOOP_SOLVER_NONFINITE,
    LOOP_STATE_DIVERGED,
    STATUS_CONVERGED,
    STATUS_MAX_ITER,
    STATUS_NONFINITE,
    STATUS_NOT_SOLVED,
    STATUS_STATIONARY,
)

# isort: split
# >>> plant binding: generated modules replace this block
from fptmpc.engine.loop_kernels import constraints, jtj_spectrum_into, track_plan
from fptmpc.engine.models import _duffing_derivs as derivs

L = 4
CACHE = True
# <<< plant binding

#: rows of run_lanes' per-lane fpt options ``lopts`` (A_opt > 0: the safe rule, shared
#: by all lanes)
LO_TOL, LO_A_OPT, LO_KAPPA, LO_DPHI, LO_GAIN, LO_XI, LO_U_INI, LO_PHI_KIND = range(8)
N_LOPTS = 8
#: numba options of every lanes kernel (error_model: no zero-division branch in the
#: lane blocks, see the module docstring)
_JIT = dict(cache=CACHE, nogil=True, error_model="numpy", boundscheck=False)


@njit(inline="always", **_JIT)
def _h_d12_tail(s, z, za2, off, kind, A, alpha, M):
    """costs.h_d12 after its sign and power, without a branch (inlined into a lane
    block, a branch would split it): both cost kinds' (h', h'') in its operations and
    order, then the one ``kind`` and ``off`` (z <= 0) choose."""
    za1 = za2 * z
    D = 1.0 + M * za1 * z
    c1 = M * alpha / A
    s2 = s * s
    t1 = c1 * s * za1 / D
    t2 = (M * alpha * (alpha - 1.0) / (A * A)) * s2 * za2 / D
    t2 = t2 - c1 * c1 * s2 * za1 * za1 / (D * D)
    p1 = (alpha / A) * s * za1
    p2 = (alpha * (alpha - 1.0) / (A * A)) * s * s * za2
    tamed = kind == 0.0
    return (lane_select(off, 0.0, lane_select(tamed, t1, p1)),
            lane_select(off, 0.0, lane_select(tamed, t2, p2)))


@njit(**_JIT)
def _raise_if(flags, err):
    """err[0] = 1 if any lane's flag is set (a division the scalar kernel refuses)."""
    for j in range(L):
        if flags[j]:
            err[0] = 1


@njit(**_JIT)
def lane_norm(v, out):
    """out[l] = ‖v[:, l]‖₂ (norm2's sum order).  v (m, L), out (L,)."""
    for l in range(L):
        s = 0.0
    for i in range(v.shape[0]):
        for l in range(L):
            s = s + v[i, l] * v[i, l]
    for l in range(L):
        out[l] = math.sqrt(s)


@njit(**_JIT)
def lane_matvec(band, v, out):
    """out[:, l] = J_l v[:, l] for the symmetric J_l in lower band form band[:, :, l];
    linalg.band_matvec's operations in its order (diagonal term, then the columns left
    of the row in ascending order, then the rows below as one sum from 0).
    band (b+1, m, L), v and out (m, L)."""
    n = v.shape[0]
    nb = band.shape[0] - 1
    for i in range(n):
        for l in range(L):
            out[i, l] = band[0, i, l] * v[i, l]
    for c in range(n):
        for l in range(L):
            acc = 0.0
        for d in range(1, nb + 1):
            r = c + d
            if r >= n:
                break
            for l in range(L):
                out[r, l] += band[d, c, l] * v[c, l]
                acc = acc + band[d, c, l] * v[r, l]
        for l in range(L):
            out[c, l] += acc


@njit(**_JIT)
def lane_power_steps(band, v, w, steps, alive, lam, nw):
    """linalg.power_steps per lane: ``steps`` steps from the unit vectors v; lam[l]
    receives ‖J v‖² of lane l's last step, 0 where a J v vanished (that lane's v then
    stays).  Only lanes with alive[l] > 0 move (masks are floats, 1.0 or 0.0, so that the
    selects pack); alive, lam, v, w, nw modified in place."""
    n = v.shape[0]
    for _ in range(steps):
        lane_matvec(band, v, w)
        lane_norm(w, nw)
        for l in range(L):
            pa = alive[l] > 0.0
            zero = nw[l] == 0.0
            lam[l] = (0.0 if zero else nw[l] * nw[l]) if pa else lam[l]
            alive[l] = 1.0 if (pa and not zero) else 0.0
        for i in range(n):
            for l in range(L):
                q = w[i, l] / nw[l]
                v[i, l] = q if alive[l] > 0.0 else v[i, l]


@njit(**_JIT)
def lane_evaluate(z, xs, xn, cp, th, dt, grad, band, want_band):
    """∇Φ into grad (3n, L) and, if want_band, J into band (9, 3n, L) of L horizons at z
    (3n, L): horizon_kernels.evaluate per lane (want_phi off).  xs (n+2, L): rows 0, 1
    hold each lane's x_1, x_2 (the caller's), rows 2.. receive z's x entries; xn (n, L)
    nominal; cp (N_COST, L) costs; th (n_theta, L) plant parameters; dt (L,) grid steps."""
    n = xn.shape[0]
    n3 = 3 * n
    for i in range(n3):
        for l in range(L):
            grad[i, l] = 0.0
    if want_band:
        for d in range(band.shape[0]):
            for c in range(n3):
                for l in range(L):
                    band[d, c, l] = 0.0
    for l in range(L):
        thl = th[:, l]  # one view per lane and call: a view per use costs a refcount call
    for k in range(n):
        for l in range(L):
            xs[k + 2, l] = z[3 * k, l]
    for k in range(n):
        iu = 3 * k + 1
        il = 3 * k + 2
        ia = 3 * (k - 2)
        ib = 3 * (k - 1)
        ic = 3 * k
        last = k == n - 1
        for l in range(L):
            xa = xs[k, l]
            xb = xs[k + 1, l]
            xc = z[ic, l]
            u = z[iu, l]
            lam = z[il, l]
            dtl = dt[l]
            dt2 = dtl * dtl
            v = (xb - xa) / dtl
        for l in range(L):
            f, fx, fv, fu, fxx, fxv, fxu, fvv, fvu, fuu = derivs(xa, v, u, thl)
        for l in range(L):
            g = dt2 * f - (xc - 2.0 * xb + xa)
            ga = dt2 * fx - dtl * fv - 1.0
            gb = dtl * fv + 2.0
            gu = dt2 * fu
            grad[il, l] = g
        if k >= 2:
            for l in range(L):
                grad[ia, l] += lam * ga
        if k >= 1:
            for l in range(L):
                grad[ib, l] += lam * gb
        for l in range(L):
            grad[ic, l] -= lam
            grad[iu, l] += lam * gu
        if want_band:
            if k >= 2:
                for l in range(L):
                    band[il - ia, ia, l] += ga
            if k >= 1:
                for l in range(L):
                    band[il - ib, ib, l] += gb
            for l in range(L):
                band[il - ic, ic, l] += -1.0
                band[il - iu, iu, l] += gu
                s = lam * dt2
                idt = 1.0 / dtl
                h_aa = fxx - 2.0 * fxv * idt + fvv * idt * idt
                h_ab = fxv * idt - fvv * idt * idt
                h_bb = fvv * idt * idt
                h_au = fxu - fvu * idt
                h_bu = fvu * idt
            if k >= 2:
                for l in range(L):
                    band[0, ia, l] += s * h_aa
                    band[ib - ia, ia, l] += s * h_ab
                    band[iu - ia, ia, l] += s * h_au
            if k >= 1:
                for l in range(L):
                    band[0, ib, l] += s * h_bb
                    band[iu - ib, ib, l] += s * h_bu
            for l in range(L):
                band[0, iu, l] += s * fuu
        # costs.h_d12 of the tracking (q) and effort (u) terms, per lane: its operations
        # in its order, its branches as selects; tanh and pow stay one call per lane
        for l in range(L):
            wq = cp[C_B_X, l] + (cp[C_B_TERMINAL, l] if last else 0.0)
            kind = cp[C_KIND, l]
            M = cp[C_M, l]
            w = cp[C_W, l]
            eq = xn[k, l] - xc
            xq = eq / w
            xu = u / w
            # libm is called on every lane (tanh(0.0) and 1.0 ** 0.0 where the scalar
            # kernel does not call it, values then not used; libm returns both at once):
            # a call under a per-lane condition would split the block and stop packing
            aq_in = xq if not (xq >= 22.0 or xq <= -22.0) else 0.0
            au_in = xu if not (xu >= 22.0 or xu <= -22.0) else 0.0
        for l in range(L):
            tq = math.tanh(aq_in)
        for l in range(L):
            tu = math.tanh(au_in)
        for l in range(L):
            sq = 1.0 if xq >= 22.0 else (-1.0 if xq <= -22.0 else tq)
            su = 1.0 if xu >= 22.0 else (-1.0 if xu <= -22.0 else tu)
            Aq = cp[C_A_X, l]
            aq = cp[C_ALPHA_X, l]
            Au = cp[C_A_U, l]
            au = cp[C_ALPHA_U, l]
            zq = sq * eq / Aq
            zu = su * u / Au
            pq = aq - 2.0
            pu = au - 2.0
            offq = zq <= 0.0
            offu = zu <= 0.0
            pw_q = not (offq or pq == 0.0 or pq == 1.0)
            pw_u = not (offu or pu == 0.0 or pu == 1.0)
            bq_in = zq if pw_q else 1.0
            bu_in = zu if pw_u else 1.0
            eq_in = pq if pw_q else 0.0
            eu_in = pu if pw_u else 0.0
        for l in range(L):
            powq = bq_in ** eq_in
        for l in range(L):
            powu = bu_in ** eu_in
        for l in range(L):
            za2q = 1.0 if pq == 0.0 else (zq if pq == 1.0 else powq)
            hq1, hq2 = _h_d12_tail(sq, zq, za2q, offq, kind, Aq, aq, M)
            za2u = 1.0 if pu == 0.0 else (zu if pu == 1.0 else powu)
            hu1, hu2 = _h_d12_tail(su, zu, za2u, offu, kind, Au, au, M)
        for l in range(L):
            grad[ic, l] -= wq * hq1
            grad[iu, l] += cp[C_B_U, l] * hu1
        if want_band:
            for l in range(L):
                band[0, ic, l] += wq * hq2
                band[0, iu, l] += cp[C_B_U, l] * hu2


@njit(**_JIT)
def lane_safe_lambda(z, xs, xn, cp, th, dt, band, gn, hv, hn, pkind, gain, xi, kappa, dphi,
                     live, pv, work, zt, gt, bt, lam, srch, nv, tn, err):
    """solver_kernels.safe_lambda at the first iteration, per lane: λ_max(JᵀJ) from 60
    cold power steps, doubled while the first step would raise ‖∇Φ‖ (at most 60 times).
    Lanes search only while live[l] > 0; lam (L,) receives every lane's λ.  Modified in
    place: pv, work, zt, gt, bt, lam, srch, nv, tn, err."""
    n3 = z.shape[0]
    eflag = np.zeros(L, dtype=np.bool_)
    for i in range(n3):
        start = 1.0 + 0.5 * math.sin(1.7 * i + 0.3)
        for l in range(L):
            pv[i, l] = start
    lane_norm(pv, nv)
    for l in range(L):
        eflag[l] = live[l] > 0.0 and nv[l] == 0.0
    _raise_if(eflag, err)
    for i in range(n3):
        for l in range(L):
            pv[i, l] = pv[i, l] / nv[l]
    for l in range(L):
        srch[l] = 1.0
        lam[l] = 0.0
    lane_power_steps(band, pv, work, 60, srch, lam, nv)
    for l in range(L):
        lam_l = max(0.0, lam[l], 1e-300)
        srch[l] = live[l]
    for _ in range(60):
        anyl = False
        for j in range(L):
            anyl = anyl or srch[j] > 0.0
        if not anyl:
            break
        for l in range(L):
            den = dphi[l] * lam_l
            eflag[l] = srch[l] > 0.0 and den == 0.0
            A = -kappa[l] / den
            step = (phi_value(pkind[l], gain[l], A * hn[l] + xi[l]) - xi[l]) / hn[l]
        _raise_if(eflag, err)
        for i in range(n3):
            for l in range(L):
                zt[i, l] = z[i, l] + step * hv[i, l]
        lane_evaluate(zt, xs, xn, cp, th, dt, gt, bt, False)
        lane_norm(gt, tn)
        for l in range(L):
            more = srch[l] > 0.0 and not (tn[l] <= gn[l])
            lam_l = lam_l * 2.0 if more else lam_l
            srch[l] = 1.0 if more else 0.0
    for l in range(L):
        lam[l] = lam_l


@njit(**_JIT)
def lane_fpt(z, xs, xn, cp, th, dt, iters, tol, pkind, gain, xi, A_opt, kappa, dphi, safe,
             act, hist, status, its, A_out, ws, wb, wl, err):
    """solver_kernels.fpt on L horizons in lockstep, in place on z (3n, L).

    Lanes with act[l] are solved (the others' outputs are left as they are): hist
    (iters+1, L) receives ‖∇Φ‖ per iterate (NaN after a lane's stop), status, its (L,)
    int64 and A_out (L,) each lane's return values.  tol, pkind (int64), gain, xi, A_opt,
    kappa, dphi (L,) per-lane options; ``safe`` (shared): the safe A_opt, else A_opt[l].
    Work: ws (8, 3n, L), wb (2, 9, 3n, L), wl (12, L), err (1,) int64 (set to 1 where the
    scalar solver would divide by zero).  xs as lane_evaluate (rows 0, 1 set)."""
    n3 = z.shape[0]
    grad, hv, work, pv, zt, gt = ws[0], ws[1], ws[2], ws[3], ws[4], ws[5]
    band, bt = wb[0], wb[1]
    gn, hn, nv, nw, lamv, tn = wl[0], wl[1], wl[2], wl[3], wl[4], wl[5]
    live = np.empty(L)  # masks: 1.0 or 0.0
    eflag = np.zeros(L, dtype=np.bool_)
    alive = np.empty(L)
    srch = np.empty(L)
    for i in range(hist.shape[0]):
        for l in range(L):
            hist[i, l] = np.nan if act[l] else hist[i, l]
    for l in range(L):
        A = A_opt[l]
        lam_seen = 0.0
        live[l] = 1.0 if act[l] else 0.0
    for it in range(iters + 1):
        lane_evaluate(z, xs, xn, cp, th, dt, grad, band, it < iters)
        lane_norm(grad, gn)
        for l in range(L):
            lv = live[l] > 0.0
            g = gn[l]
            hist[it, l] = g if lv else hist[it, l]
            bad = not math.isfinite(g)
            stop = lv and (bad or g < tol[l])
            status[l] = (STATUS_NONFINITE if bad else STATUS_CONVERGED) if stop else status[l]
            its[l] = it if stop else its[l]
            A_out[l] = A if stop else A_out[l]
            live[l] = 1.0 if (lv and not stop) else 0.0
        if it == iters:
            break
        anyl = False
        for j in range(L):
            anyl = anyl or live[j] > 0.0
        if not anyl:
            return
        warm = safe and it > 0
        if warm:
            lane_norm(pv, nv)
            for l in range(L):
                eflag[l] = live[l] > 0.0 and nv[l] == 0.0
            _raise_if(eflag, err)
            for i in range(n3):
                for l in range(L):
                    pv[i, l] = pv[i, l] / nv[l]
            lane_matvec(band, grad, hv)
            lane_matvec(band, pv, work)
        else:
            lane_matvec(band, grad, hv)
        lane_norm(hv, hn)
        for l in range(L):
            lv = live[l] > 0.0
            stop = lv and hn[l] == 0.0
            status[l] = STATUS_STATIONARY if stop else status[l]
            its[l] = it if stop else its[l]
            A_out[l] = A if stop else A_out[l]
            live[l] = 1.0 if (lv and not stop) else 0.0
        if warm:
            lane_norm(work, nw)
            for l in range(L):
                alive[l] = 1.0 if nw[l] != 0.0 else 0.0
                lamv[l] = 0.0
            for i in range(n3):
                for l in range(L):
                    q = work[i, l] / nw[l]
                    pv[i, l] = q if alive[l] > 0.0 else pv[i, l]
            lane_power_steps(band, pv, work, 2, alive, lamv, nw)
            for l in range(L):
                lam_seen = max(lam_seen, lamv[l], 1e-300)
                den = dphi[l] * lam_seen
                eflag[l] = live[l] > 0.0 and den == 0.0
                A = -kappa[l] / den
            _raise_if(eflag, err)
        elif safe:
            lane_safe_lambda(z, xs, xn, cp, th, dt, band, gn, hv, hn, pkind, gain, xi, kappa,
                             dphi, live, pv, work, zt, gt, bt, lamv, srch, nv, tn, err)
            for l in range(L):
                lam_seen = lamv[l]
                den = dphi[l] * lam_seen
                eflag[l] = live[l] > 0.0 and den == 0.0
                A = -kappa[l] / den
            _raise_if(eflag, err)
        for l in range(L):
            step = (phi_value(pkind[l], gain[l], A * hn[l] + xi[l]) - xi[l]) / hn[l]
        for i in range(n3):
            for l in range(L):
                zn = z[i, l] + step * hv[i, l]
                z[i, l] = zn if live[l] > 0.0 else z[i, l]
    for l in range(L):
        lv = live[l] > 0.0
        status[l] = STATUS_MAX_ITER if lv else status[l]
        its[l] = iters if lv else its[l]
        A_out[l] = A if lv else A_out[l]


@njit(**_JIT)
def lane_workspace(n3, K):
    """(ws, wb, wl, hist) work arrays of lane_fpt for 3n unknowns and K = iterations + 1."""
    return (np.zeros((8, n3, L)), np.zeros((2, 9, n3, L)), np.zeros((12, L)),
            np.empty((K, L)))


@njit(**_JIT)
def run_lanes(scs, lopts, cpl, cps, g_thl, g_ths, a_ths, e_ths, params, xnl, xn_hs, ress,
              metrics, infos, codes, err):
    """L closed-loop scenarios of one shape in lockstep: loop_kernels._loop per lane, every
    horizon's fpt solve laned (lane_fpt), everything else (start, plan record, residual,
    eigenvalues, tracking, metrics) per lane with the scalar kernels.

    scs : tuple of L LoopScalars (shared: method fpt, dt_h, n_steps, N, spi, n_int,
    want_eig; per lane: warm, bound, accel_mode, q0, v0); lopts (N_LOPTS, L) per-lane fpt
    options (rows LO_*); cpl (N_COST, L) and cps (L, N_COST) costs; g_thl (n_theta, L)
    the generator's parameters lane last; g_ths, a_ths, e_ths
    (L, n_theta) plant parameters; params (L, N_PARAMS) controller parameters; xnl
    (H, n, L) and xn_hs (L, H, n) nominal at each horizon's grid; ress : tuple of L
    ResultArrays (NaN-initialised, filled in place); metrics (L, N_METRICS); infos (L, 2);
    codes (L,) receive each lane's loop code; err (1,) as lane_fpt.  A lane that stops
    (diverged, non-finite) is left out of the later horizons."""
    sc0 = scs[0]
    dt_h, n_steps, N, spi, n_int = sc0.dt_h, sc0.n_steps, sc0.N, sc0.spi, sc0.n_int
    want_eig = sc0.want_eig
    H = xnl.shape[0]
    n = N - 2
    n3 = 3 * n
    K = ress[0].grad_norm.shape[1]
    iters = K - 1
    ws, wb, wl, hist = lane_workspace(n3, K)
    z = np.empty((n3, L))
    z_prev = np.empty((n3, L))
    xs = np.empty((n + 2, L))
    dt = np.full(L, dt_h)
    tol, A_opt, kappa, dphi = lopts[LO_TOL], lopts[LO_A_OPT], lopts[LO_KAPPA], lopts[LO_DPHI]
    gain, xi, u_ini = lopts[LO_GAIN], lopts[LO_XI], lopts[LO_U_INI]
    pkind = np.empty(L, dtype=np.int64)
    for j in range(L):
        pkind[j] = int(lopts[LO_PHI_KIND, j])
    safe = lopts[LO_A_OPT, 0] > 0.0
    status = np.empty(L, dtype=np.int64)
    its = np.empty(L, dtype=np.int64)
    A_out = np.empty(L)
    run = np.ones(L, dtype=np.bool_)
    have_prev = False
    states = np.empty((L, 4))
    zj = np.empty(n3)
    g = np.empty(n)
    plan_x = np.empty(N)
    dense = np.empty((n3, n3)) if want_eig else np.empty((1, 1))
    ev = np.empty(n3)
    gbuf = np.empty(n3)
    bbuf = np.zeros((9, n3))
    for j in range(L):
        sc = scs[j]
        res = ress[j]
        states[j, 0], states[j, 1], states[j, 2], states[j, 3] = sc.q0, sc.v0, 0.0, 0.0
        res.x_realized[0], res.v_realized[0] = sc.q0, sc.v0
        infos[j, 0] = -1.0
        infos[j, 1] = -1.0
        codes[j] = LOOP_OK
        for h in range(H):
            res.solver_status[h] = STATUS_NOT_SOLVED
    span = spi * n_int
    for h in range(H):
        n0 = h * span
        for j in range(L):
            q = states[j, 0]
            xs[0, j] = q
            xs[1, j] = q + dt_h * states[j, 1]
            if not run[j]:
                continue
            if scs[j].warm and have_prev:
                shift_iterate_into(z_prev[:, j], n_int, zj)
                for k in range(n3):
                    z[k, j] = zj[k]
            else:
                for k in range(n):
                    z[3 * k, j] = xnl[h, k, j]
                    z[3 * k + 1, j] = u_ini[j]
                    z[3 * k + 2, j] = 0.0
        lane_fpt(z, xs, xnl[h], cpl, g_thl, dt, iters, tol, pkind, gain, xi, A_opt, kappa,
                 dphi, safe, run, hist, status, its, A_out, ws, wb, wl, err)
        if err[0] != 0:
            return
        for j in range(L):
            if not run[j]:
                continue
            res = ress[j]
            x1 = xs[0, j]
            x2 = xs[1, j]
            xn = xn_hs[j, h]
            for k in range(n3):
                zj[k] = z[k, j]
            plan_x[0] = x1
            plan_x[1] = x2
            for k in range(n):
                plan_x[2 + k] = zj[3 * k]
            for k in range(N):
                res.x_plan[h, k] = plan_x[k]
            for k in range(n):
                res.u_plan[h, k] = zj[3 * k + 1]
            st = status[j]
            it_j = its[j]
            for k in range(min(it_j + 1, K)):
                res.grad_norm[h, k] = hist[k, j]
            if finite_all(zj):
                constraints(zj, x1, x2, xn, g_ths[j], dt_h, g)
                res.constraint_residual[h] = norm2(g)
                if want_eig:
                    jtj_spectrum_into(zj, x1, x2, xn, cps[j], g_ths[j], dt_h, gbuf, bbuf,
                                      dense, ev)
                    for k in range(n3):
                        res.jtj_eigenvalues[h, k] = ev[k]
            else:
                res.constraint_residual[h] = np.nan
            res.solver_status[h] = st
            res.solver_iterations[h] = it_j
            res.contraction_predicted[h] = np.nan
            res.iterations_to_tol[h] = np.nan
            res.contraction_observed[h] = _observed(hist, j, it_j)
            if st == STATUS_NONFINITE:
                infos[j, 0] = h
                codes[j] = LOOP_SOLVER_NONFINITE
                run[j] = False
                continue
            plan_ok = finite_all(plan_x)
            if plan_ok:
                for k in range(N):
                    if abs(plan_x[k]) > scs[j].bound:
                        plan_ok = False
            for k in range(n):
                if not math.isfinite(zj[3 * k + 1]):
                    plan_ok = False
            if not plan_ok:
                infos[j, 0] = h
                codes[j] = LOOP_PLAN_DIVERGED
                run[j] = False
                continue
            nxt = track_plan(plan_x, res.u_plan[h], n_int, spi, dt_h, scs[j].accel_mode,
                             g_ths[j], n0, n_steps, states[j], params[j], a_ths[j], e_ths[j],
                             scs[j].bound, res.x_optimized, res.x_realized, res.v_realized,
                             res.acc_desired, res.acc_deformed, res.force_requested,
                             res.acc_realized, res.force)
            if nxt < 0:
                infos[j, 0] = -nxt - 1
                codes[j] = LOOP_STATE_DIVERGED
                run[j] = False
                continue
            for k in range(n3):
                z_prev[k, j] = zj[k]
        have_prev = True
        anyl = False
        for j in range(L):
            anyl = anyl or run[j]
        if not anyl:
            break
    for j in range(L):
        res = ress[j]
        loop_metrics(res.x_realized, res.x_optimized, res.x_nominal, res.force,
                     res.force_requested, res.grad_norm, res.constraint_residual, metrics[j])


@njit(**_JIT)
def _observed(hist, j, its):
    """solver_kernels.observed_contraction of lane j's history."""
    m = min(10, its)
    if m <= 0:
        return np.nan
    a, b = hist[its - m, j], hist[its, j]
    if not (math.isfinite(a) and math.isfinite(b)) or a <= 0.0 or b <= 0.0:
        return np.nan
    return (b / a) ** (1.0 / m)
