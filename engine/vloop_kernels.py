"""Template: the controller, exact-plant step and plan tracking of plants with d > 1
coordinates (docs/method.md §10; the mathematics is in fptmpc.engine.adaptive_vec).

A *template* like fptmpc.engine.loop_kernels: the binding block names the plants' jitted
functions (``approx_affine`` of the controller's approximate model, ``exact_vf`` of the
simulated plant, ``gen_vf`` of the horizon's generator, used by ``track_plan`` for the
model acceleration); fptmpc.engine.kernels.vloop_kernels writes one copy per triple into
the kernel cache, so numba keeps their machine code on disk like the d = 1 kernels'.
Imported directly the module is unbound (its plants are None) and not for running.

* ``plant_step``: the exact plant over one step, Euler or RK4 (the d = 1 ``plant_step``
  per coordinate);
* ``controller_step``: one step of the vector controller (kinematic block, deformation,
  u = B̂⁻¹(q̈Def − â) by LU with κ₁(B̂), actuator clipping, the plant step);
* ``antiwindup``: the anti-windup rule after a controller step (docs/bounds.md);
* ``track_reference``: a sampled reference for S steps;
* ``track_plan``: the first intervals of a horizon plan, from a global step (with
  controller.kind = "mpc-hold" and measured signals, docs/method.md §11).
"""

import math

import numpy as np
from numba import njit

from fptmpc.engine.adaptive import ACCEL_MODEL
from fptmpc.engine.adaptive_vec import (
    B_COND_MAX,
    TRACK_DIVERGED,
    TRACK_ILL_CONDITIONED,
    TRACK_OK,
    cond1,
    deform_into,
    lu_factor,
    lu_solve,
)
from fptmpc.engine.loop_kernels import (
    EULER,
    P_A,
    P_ADAPT,
    P_ANTIWINDUP,
    P_DT,
    P_FROM,
    P_GAIN,
    P_INTEGRATOR,
    P_LAMBDA,
    P_PHI_KIND,
    P_XI,
)
from fptmpc.engine.loop_noise import KIND_MPC_HOLD, P_KIND, P_MEASURED, measure_vec

# isort: split
# >>> plant binding: generated modules replace this block
approx_affine = exact_vf = gen_vf = None

CACHE = False
# <<< plant binding

#: outcome codes of track_plan (info[0] when it returns a negative step)
TRACKED_DIVERGED, TRACKED_ILL_CONDITIONED = 1.0, 2.0


@njit(cache=CACHE, nogil=True)
def plant_step(q, v, u, dt, e_th, integrator, w, qn, vn, a1):
    """(qn, vn) after one step of the exact plant with u held, a1 = f at the start;
    the d = 1 plant_step's operations per coordinate.  w (7, d) work space."""
    d = q.shape[0]
    exact_vf(q, v, u, e_th, a1)
    if integrator == EULER:
        for c in range(d):
            qn[c] = q[c] + dt * v[c]
            vn[c] = v[c] + dt * a1[c]
        return
    h2 = 0.5 * dt
    qs, v2, v3, v4, a2, a3, a4 = w[0], w[1], w[2], w[3], w[4], w[5], w[6]
    for c in range(d):
        qs[c] = q[c] + h2 * v[c]
        v2[c] = v[c] + h2 * a1[c]
    exact_vf(qs, v2, u, e_th, a2)
    for c in range(d):
        qs[c] = q[c] + h2 * v2[c]
        v3[c] = v[c] + h2 * a2[c]
    exact_vf(qs, v3, u, e_th, a3)
    for c in range(d):
        qs[c] = q[c] + dt * v3[c]
        v4[c] = v[c] + dt * a3[c]
    exact_vf(qs, v4, u, e_th, a4)
    for c in range(d):
        qn[c] = q[c] + dt / 6.0 * (v[c] + 2.0 * v2[c] + 2.0 * v3[c] + v4[c])
        vn[c] = v[c] + dt / 6.0 * (a1[c] + 2.0 * a2[c] + 2.0 * a3[c] + a4[c])


@njit(cache=CACHE, nogil=True)
def controller_step(n, xo, vo, ao, q, v, r_prev, f_prev, params, u_lo, u_hi, a_th, e_th,
                    w, Bw, LU, piv, acc_des, acc_def, u, acc, ua, qn, vn):
    """One step n (0-based): writes q̈Des, q̈Def, requested u, q̈, applied u and the
    state after the step (qn, vn); returns κ₁(B̂), and leaves the plant unstepped
    (qn, vn, acc, ua untouched) when κ₁ > B_COND_MAX or is not finite."""
    d = q.shape[0]
    lam = params[P_LAMBDA]
    for c in range(d):
        acc_des[c] = ao[c] + 2.0 * lam * (vo[c] - v[c]) + lam * lam * (xo[c] - q[c])
    if params[P_ADAPT] != 0.0 and n + 1 >= params[P_FROM]:
        h = w[0]
        for c in range(d):
            h[c] = f_prev[c] - acc_des[c]
        deform_into(h, r_prev, params[P_A], int(params[P_PHI_KIND]), params[P_GAIN],
                    params[P_XI], acc_def)
    else:
        for c in range(d):
            acc_def[c] = acc_des[c]
    a_hat = w[1]
    approx_affine(q, v, a_th, a_hat, Bw)
    for i in range(d):
        for j in range(d):
            LU[i, j] = Bw[i, j]
    if not lu_factor(LU, piv):
        return np.inf
    kappa = cond1(Bw, LU, piv, w[2])
    if not (kappa <= B_COND_MAX):
        return kappa
    for c in range(d):
        u[c] = acc_def[c] - a_hat[c]
    lu_solve(LU, piv, u)
    for c in range(d):
        ua[c] = min(max(u[c], u_lo[c]), u_hi[c])
    plant_step(q, v, ua, params[P_DT], e_th, int(params[P_INTEGRATOR]), w[3:10], qn, vn,
               acc)
    return kappa


@njit(cache=CACHE, nogil=True)
def antiwindup(params, ua, u, a_hat, B, r_prev):
    """The anti-windup rule (docs/bounds.md), after a controller_step: if any input was
    clipped (ua ≠ u) and the rule is on, r_prev ← â + B̂·ua, the approximate model's
    acceleration for the applied input (â, B̂: the step's w[1], Bw).  Modified: r_prev."""
    if params[P_ANTIWINDUP] == 0.0:
        return
    d = ua.shape[0]
    clipped = False
    for c in range(d):
        if ua[c] < u[c] or ua[c] > u[c]:
            clipped = True
    if not clipped:
        return
    for c in range(d):
        s = a_hat[c]
        for j in range(d):
            s += B[c, j] * ua[j]
        r_prev[c] = s


@njit(cache=CACHE, nogil=True)
def after_step(n, bound, params, q_out, v_out, acc_def, force_req, acc_out, force, w, Bw,
               r_prev, f_prev):
    """After controller step n: r_prev, f_prev ← step n's q̈Def, q̈ (then the anti-windup
    rule); True if the state left |q_c| <= bound or a signal became non-finite."""
    d = r_prev.shape[0]
    bad = False
    for c in range(d):
        r_prev[c] = acc_def[n, c]
        f_prev[c] = acc_out[n, c]
        qc = q_out[n + 1, c]
        if not (math.isfinite(qc) and abs(qc) <= bound) or \
                not math.isfinite(v_out[n + 1, c]) or \
                not math.isfinite(force_req[n, c]) or \
                not math.isfinite(acc_out[n, c]):
            bad = True
    antiwindup(params, force[n], force_req[n], w[1], Bw, r_prev)
    return bad


@njit(cache=CACHE, nogil=True)
def track_reference(x_ref, v_ref, a_ref, q0, v0, params, u_lo, u_hi, a_th, e_th, bound,
                    q_out, v_out, acc_des, acc_def, force_req, acc_out, force, kappa_out,
                    info):
    """Track a sampled reference (x_ref, v_ref, a_ref, each (S, d)) for S steps from
    (q0, v0).  Writes q, q̇ at steps 0..S into q_out, v_out ((S+1, d)), the per-step
    signals into the (S, d) arrays and κ₁(B̂) into kappa_out (S,).  Returns TRACK_OK,
    TRACK_DIVERGED (state non-finite or |q_c| > bound after step info[0]) or
    TRACK_ILL_CONDITIONED (κ₁(B̂) = info[1] at step info[0]); outputs after the
    stopping step stay untouched."""
    S, d = x_ref.shape[0], x_ref.shape[1]
    w = np.zeros((10, d))
    Bw = np.zeros((d, d))
    LU = np.zeros((d, d))
    piv = np.zeros(d, dtype=np.int64)
    r_prev = np.zeros(d)
    f_prev = np.zeros(d)
    for c in range(d):
        q_out[0, c] = q0[c]
        v_out[0, c] = v0[c]
    info[0] = -1.0
    info[1] = np.nan
    for n in range(S):
        kappa = controller_step(n, x_ref[n], v_ref[n], a_ref[n], q_out[n], v_out[n],
                                r_prev, f_prev, params, u_lo, u_hi, a_th, e_th, w, Bw,
                                LU, piv, acc_des[n], acc_def[n], force_req[n],
                                acc_out[n], force[n], q_out[n + 1], v_out[n + 1])
        kappa_out[n] = kappa
        if not (kappa <= B_COND_MAX):
            info[0] = n
            info[1] = kappa
            return TRACK_ILL_CONDITIONED
        if after_step(n, bound, params, q_out, v_out, acc_def, force_req, acc_out, force, w,
                      Bw, r_prev, f_prev):
            info[0] = n
            return TRACK_DIVERGED
    return TRACK_OK


@njit(cache=CACHE, nogil=True)
def track_plan(plan_x, plan_u, n_intervals, steps_per_interval, dt_h, accel_mode, g_th,
               n0, n_total, r_prev, f_prev, params, u_lo, u_hi, a_th, e_th, bound, x_opt,
               q_out, v_out, acc_des, acc_def, force_req, acc_out, force, info, sig, mem):
    """Track the first ``n_intervals`` intervals of a plan (plan_x (N, d), plan_u
    (N−2, d)) from global step n0; the state is q_out[n0], v_out[n0], r_prev and
    f_prev (d,) run on (modified in place).  The d = 1 track_plan per coordinate.
    controller.kind = "mpc-hold" (params[P_KIND]) applies plan_u[j] (clipped) over
    interval j instead of the controller, q̈Des = q̈Def = the plan's acceleration.
    With params[P_MEASURED] the controller sees q + n_x, q̇ + n_v (sig (3, n_total, d))
    and the observed acceleration of loop_noise.measure_vec (memory ``mem`` (3, d)),
    and the plant is stepped from the true state.
    Returns the next global step (≥ 0), or −(n+1) when step n stopped the run:
    info[0] = TRACKED_DIVERGED or TRACKED_ILL_CONDITIONED, info[1] = κ₁(B̂)."""
    d = plan_x.shape[1]
    w = np.zeros((10, d))
    Bw = np.zeros((d, d))
    LU = np.zeros((d, d))
    piv = np.zeros(d, dtype=np.int64)
    xj = np.empty(d)
    vj = np.empty(d)
    aj = np.empty(d)
    xo = np.empty(d)
    vo = np.empty(d)
    dt = params[P_DT]
    hold = params[P_KIND] == KIND_MPC_HOLD
    measured = params[P_MEASURED] != 0.0
    qm = np.empty(d)
    vm = np.empty(d)
    n = n0
    for j in range(n_intervals):
        if n >= n_total:
            break
        for c in range(d):
            xj[c] = plan_x[j, c]
            vj[c] = (plan_x[j + 1, c] - xj[c]) / dt_h
        if accel_mode == ACCEL_MODEL:
            gen_vf(xj, vj, plan_u[j], g_th, aj)
        else:
            for c in range(d):
                aj[c] = (plan_x[j + 2, c] - 2.0 * plan_x[j + 1, c] + xj[c]) / (dt_h * dt_h)
        for s in range(steps_per_interval):
            if n >= n_total:
                break
            tau = s * dt
            for c in range(d):
                xo[c] = xj[c] + vj[c] * tau + 0.5 * aj[c] * tau * tau
                vo[c] = vj[c] + aj[c] * tau
                x_opt[n, c] = xo[c]
            if hold:
                for c in range(d):
                    force_req[n, c] = plan_u[j, c]
                    force[n, c] = min(max(plan_u[j, c], u_lo[c]), u_hi[c])
                    acc_des[n, c] = aj[c]
                    acc_def[n, c] = aj[c]
                plant_step(q_out[n], v_out[n], force[n], dt, e_th, int(params[P_INTEGRATOR]),
                           w[3:10], q_out[n + 1], v_out[n + 1], acc_out[n])
                kappa = 0.0
            elif measured:
                measure_vec(q_out[n], v_out[n], sig[0, n], sig[1, n], mem, params, qm, vm)
                kappa = controller_step(n, xo, vo, aj, qm, vm, r_prev, mem[1], params, u_lo,
                                        u_hi, a_th, e_th, w, Bw, LU, piv, acc_des[n],
                                        acc_def[n], force_req[n], acc_out[n], force[n],
                                        q_out[n + 1], v_out[n + 1])
                if kappa <= B_COND_MAX:  # the plant moves from its true state
                    plant_step(q_out[n], v_out[n], force[n], dt, e_th,
                               int(params[P_INTEGRATOR]), w[3:10], q_out[n + 1],
                               v_out[n + 1], acc_out[n])
            else:
                kappa = controller_step(n, xo, vo, aj, q_out[n], v_out[n], r_prev, f_prev,
                                        params, u_lo, u_hi, a_th, e_th, w, Bw, LU, piv,
                                        acc_des[n], acc_def[n], force_req[n], acc_out[n],
                                        force[n], q_out[n + 1], v_out[n + 1])
            if not (kappa <= B_COND_MAX):
                info[0] = TRACKED_ILL_CONDITIONED
                info[1] = kappa
                return -(n + 1)
            if after_step(n, bound, params, q_out, v_out, acc_def, force_req, acc_out, force,
                          w, Bw, r_prev, f_prev):
                info[0] = TRACKED_DIVERGED
                info[1] = kappa
                return -(n + 1)
            n += 1
            if n == n_total:
                tau = (s + 1) * dt
                for c in range(d):
                    x_opt[n, c] = xj[c] + vj[c] * tau + 0.5 * aj[c] * tau * tau
    return n
