"""Template: adaptive controller, exact plant and the whole closed loop in one kernel.

A *template* like fptmpc.engine.horizon_kernels: the binding block names the three
plants (``gen_derivs`` in the horizon constraints, ``approx_derivs`` in the
controller, ``exact_derivs`` the simulated plant) and the generator's horizon
solver; fptmpc.engine.kernels writes one copy per triple of plants.

One controller step n (Δt [s], reference xO [x], vO [x/s], aO [x/s²]), paper §IV:

* kinematic block (eq. 45): q̈Des = aO + 2Λ(vO − q̇) + Λ²(xO − q)
* deformation (eq. 44, SISO), from step ``deform_from_step`` (1-based) on::

      h = f_prev − q̈Des,   q̈Def = r_prev + [φ(A|h| + ξ*) − ξ*]·sgn(h)

  before it (or with adaptation off) q̈Def = q̈Des; f_prev is the previous realized
  acceleration, r_prev the previous q̈Def;
* approximate-model inverse (one Newton step on f̂(q, q̇, u) = q̈Def from u = 0, exact
  for control-affine plants): u = (q̈Def − f̂(q, q̇, 0)) / f̂_u(q, q̇, 0);
* actuator: the plant receives u clipped to [u_min, u_max];
* exact plant q̈ = f(q, q̇, u) over one step: explicit Euler (the horizon
  constraints' scheme: q ← q + Δt·q̇_old, q̇ ← q̇ + Δt·q̈) or classical RK4 with u
  held over the step; the realized acceleration fed back is f at the step's start.

With measurement noise (fptmpc.engine.loop_noise, docs/method.md §11) the controller
uses the measured q, q̇ and the observed acceleration (filtered finite difference of the
measured velocity) in place of q, q̇ and f_prev; a disturbance force d is added to the
input the plant receives, f(q, q̇, u + d).  controller.kind = "mpc-hold" replaces the
controller by the plan's input held over each interval (:func:`hold_step`).

:func:`run_loop` (:func:`run_loop_signals` with noise and disturbance) is one whole
scenario: re-plan on the horizon grid from the
realized state, solve the horizon NLP (fptmpc.engine.solver_kernels.solve), record
the JᵀJ spectrum, track the plan, step the plant, and compute the metrics.
"""

import math

import numpy as np
from numba import njit

from fptmpc.engine.linalg import jtj_eigenvalues_of_band, norm2
from fptmpc.engine.loop_common import finite_all, loop_metrics, shift_iterate_into
from fptmpc.engine.loop_noise import (
    EXT_STATE_SIZE,
    KIND_MPC_HOLD,
    P_DISTURBED,
    P_KIND,
    P_MEASURED,
    S_FORCE,
    S_NV,
    S_NX,
    measure,
)
from fptmpc.engine.phi import phi_value
from fptmpc.engine.solver_kernels import (
    I_ITERS_TO_TOL,
    I_OBSERVED,
    I_RHO,
    N_BANDS,
    N_INFO,
    N_WORK,
    O_MEMORY,
    O_U_INI,
    OFF,
    ON,
)
from fptmpc.engine.status import (
    LOOP_OK,
    LOOP_PLAN_DIVERGED,
    LOOP_SOLVER_NONFINITE,
    LOOP_STATE_DIVERGED,
    STATUS_NONFINITE,
    STATUS_NOT_SOLVED,
)

# isort: split
# >>> plant binding: generated modules replace this block
from fptmpc.engine.models import _duffing_derivs as approx_derivs
from fptmpc.engine.models import _duffing_derivs as exact_derivs
from fptmpc.engine.models import _duffing_derivs as gen_derivs
from fptmpc.engine.solver_kernels import (  # noqa: F401 (solve: re-exported)
    WITH_BOX,
    constraints,
    evaluate,
    solve,
    solve_box,
)

CACHE = True
# the scenario features this copy compiles (1) or leaves out (0), fptmpc.engine.kernels
# writes them (the planner's box, WITH_BOX, comes with the solver module): the noise and
# disturbance signals (noise.*, disturbance.*) and controller.kind = "mpc-hold"; numba prunes
# a left-out feature's branches before typing, and a kernel asked to run one refuses
WITH_SIGNALS = WITH_HOLD = 1
# <<< plant binding

# layout of the controller parameter array (fptmpc.engine.adaptive.controller_params)
P_LAMBDA, P_A, P_PHI_KIND, P_GAIN, P_XI, P_FROM, P_ADAPT, P_DT = range(8)
P_INTEGRATOR, P_U_MIN, P_U_MAX = 8, 9, 10
#: the planner's box (docs/bounds.md; ±inf: none) and the anti-windup rule (1 on, 0 off)
P_PLAN_U_MIN, P_PLAN_U_MAX, P_PLAN_X_MIN, P_PLAN_X_MAX, P_ANTIWINDUP = 11, 12, 13, 14, 15
# slots 16..23: controller kind, measurement and disturbance (fptmpc.engine.loop_noise)
N_PARAMS = 24
EULER, RK4 = 0, 1
ACCEL_SECOND_DIFFERENCE, ACCEL_MODEL = 0, 1
#: controller/plant state vector: q [x], q̇ [x/s], r_prev [x/s²], f_prev [x/s²]
STATE_SIZE = 4
#: per-step outputs of controller_step: q̈Des, q̈Def, requested u, q̈, applied u
OUT_SIZE = 5
#: run_loop's outcome codes (LOOP_*) and the solver status codes it reads (STATUS_*) are
#: fptmpc.engine.status's, imported above


@njit(cache=CACHE, nogil=True)
def plant_step(q, qd, u, dt, e_th, integrator):
    """(q, q̇) after one step of the exact plant with input u held, and q̈ at the start."""
    a1 = exact_derivs(q, qd, u, e_th)[0]
    if integrator == EULER:
        return q + dt * qd, qd + dt * a1, a1
    h2 = 0.5 * dt
    q2, v2 = q + h2 * qd, qd + h2 * a1
    a2 = exact_derivs(q2, v2, u, e_th)[0]
    q3, v3 = q + h2 * v2, qd + h2 * a2
    a3 = exact_derivs(q3, v3, u, e_th)[0]
    q4, v4 = q + dt * v3, qd + dt * a3
    a4 = exact_derivs(q4, v4, u, e_th)[0]
    qn = q + dt / 6.0 * (qd + 2.0 * v2 + 2.0 * v3 + v4)
    vn = qd + dt / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
    return qn, vn, a1


@njit(cache=CACHE, nogil=True)
def controller_step(n, xo, vo, ao, state, params, a_th, e_th, out):
    """Advance controller + plant by one step n (0-based global index).

    ``state`` (q, q̇, r_prev, f_prev) is updated in place; ``out`` (OUT_SIZE,) receives
    (q̈Des, q̈Def, requested u, q̈, applied u) of this step.
    """
    q = state[0]
    qd = state[1]
    qm, vm, f_obs = q, qd, state[3]
    if WITH_SIGNALS == 1 and params[P_MEASURED] != 0.0:  # measured signals (loop_noise)
        qm, vm, f_obs = measure(state, params)
    lam = params[P_LAMBDA]
    acc_des = ao + 2.0 * lam * (vo - vm) + lam * lam * (xo - qm)
    if params[P_ADAPT] != 0.0 and n + 1 >= params[P_FROM]:
        h = f_obs - acc_des
        kind = int(params[P_PHI_KIND])
        gain = params[P_GAIN]
        xi = params[P_XI]
        sgn = 1.0 if h > 0.0 else (-1.0 if h < 0.0 else 0.0)
        acc_def = state[2] + (phi_value(kind, gain, params[P_A] * abs(h) + xi) - xi) * sgn
    else:
        acc_def = acc_des
    d = approx_derivs(qm, vm, 0.0, a_th)
    u = (acc_def - d[0]) / d[3]
    ua = min(max(u, params[P_U_MIN]), params[P_U_MAX])
    u_in = ua
    if WITH_SIGNALS == 1 and params[P_DISTURBED] != 0.0:
        u_in = ua + state[S_FORCE]
    qn, vn, acc = plant_step(q, qd, u_in, params[P_DT], e_th, int(params[P_INTEGRATOR]))
    state[0] = qn
    state[1] = vn
    state[2] = acc_def
    if params[P_ANTIWINDUP] != 0.0 and (ua < u or ua > u):
        # anti-windup: the actuator clipped u, so the next deformation starts from the
        # acceleration the approximate model predicts for the applied input (f̂ is affine
        # in u), not from the q̈Def it could not deliver (docs/bounds.md)
        state[2] = d[0] + d[3] * ua
    state[3] = acc
    out[0] = acc_des
    out[1] = acc_def
    out[2] = u
    out[3] = acc
    out[4] = ua


@njit(cache=CACHE, nogil=True)
def hold_step(u, ao, state, params, e_th, out):
    """controller.kind = "mpc-hold": the plan's input ``u`` (clipped to the actuator limits,
    plus the disturbance) applied to the exact plant for one step, no tracking controller.
    ``out`` as controller_step's, with q̈Des = q̈Def = ``ao`` (the plan's acceleration of
    this interval); state[2] = ao, state[3] = q̈."""
    ua = min(max(u, params[P_U_MIN]), params[P_U_MAX])
    u_in = ua
    if WITH_SIGNALS == 1 and params[P_DISTURBED] != 0.0:
        u_in = ua + state[S_FORCE]
    qn, vn, acc = plant_step(state[0], state[1], u_in, params[P_DT], e_th,
                             int(params[P_INTEGRATOR]))
    state[0] = qn
    state[1] = vn
    state[2] = ao
    state[3] = acc
    out[0] = ao
    out[1] = ao
    out[2] = u
    out[3] = acc
    out[4] = ua


@njit(cache=CACHE, nogil=True)
def _bad(value, bound):
    return not (math.isfinite(value) and abs(value) <= bound)


@njit(cache=CACHE, nogil=True)
def _step_bad(state, out, bound):
    return (_bad(state[0], bound) or _bad(state[1], np.inf) or _bad(out[2], np.inf)
            or _bad(out[3], np.inf))


@njit(cache=CACHE, nogil=True, inline="always")
def _record_step(n, state, out, bound, q_out, v_out, acc_des_out, acc_def_out, force_req_out,
                 acc_out, force_out):
    """Store step n's signals (``out``) and the state after it; True if it diverged."""
    acc_des_out[n] = out[0]
    acc_def_out[n] = out[1]
    force_req_out[n] = out[2]
    acc_out[n] = out[3]
    force_out[n] = out[4]
    q_out[n + 1] = state[0]
    v_out[n + 1] = state[1]
    return _step_bad(state, out, bound)


@njit(cache=CACHE, nogil=True)
def track_reference(x_ref, v_ref, a_ref, state, params, a_th, e_th, bound, q_out, v_out,
                    acc_des_out, acc_def_out, force_req_out, acc_out, force_out):
    """Track a sampled reference (x_ref, v_ref, a_ref, each (S,)) for S steps.

    Writes q, q̇ at steps 0..S into q_out, v_out ((S+1,)) and the per-step signals into
    the (S,) arrays.  Returns −1, or the step at which the state left |q| <= bound or
    became non-finite (outputs after it untouched).
    """
    out = np.empty(OUT_SIZE)
    q_out[0] = state[0]
    v_out[0] = state[1]
    for n in range(x_ref.shape[0]):
        controller_step(n, x_ref[n], v_ref[n], a_ref[n], state, params, a_th, e_th, out)
        if _record_step(n, state, out, bound, q_out, v_out, acc_des_out, acc_def_out,
                        force_req_out, acc_out, force_out):
            return n
    return -1


@njit(cache=CACHE, nogil=True)
def track_plan(plan_x, plan_u, n_intervals, steps_per_interval, dt_h, accel_mode, g_th, n0,
               n_total, state, params, a_th, e_th, bound, x_opt, q_out, v_out, acc_des_out,
               acc_def_out, force_req_out, acc_out, force_out):
    """:func:`track_plan_signals` of a scenario without noise or disturbance."""
    return track_plan_signals(plan_x, plan_u, n_intervals, steps_per_interval, dt_h,
                              accel_mode, g_th, n0, n_total, state, params, a_th, e_th, bound,
                              x_opt, q_out, v_out, acc_des_out, acc_def_out, force_req_out,
                              acc_out, force_out, np.empty((3, 0)))


@njit(cache=CACHE, nogil=True)
def track_plan_signals(plan_x, plan_u, n_intervals, steps_per_interval, dt_h, accel_mode,
                       g_th, n0, n_total, state, params, a_th, e_th, bound, x_opt, q_out,
                       v_out, acc_des_out, acc_def_out, force_req_out, acc_out, force_out,
                       sig):
    """Track the first ``n_intervals`` intervals of a horizon plan, from global step n0.

    plan_x (N,) [x] is the optimized grid x_1..x_N on step dt_h, plan_u (N−2,) [u].
    On interval j (0-based) the reference has constant acceleration
    aO = (x_{j+2} − 2x_{j+1} + x_j)/dt_h² (accel_mode 0) or f_gen(x_j, v_j, u_j)
    (accel_mode 1), with v_j = (x_{j+1} − x_j)/dt_h, and
    vO(τ) = v_j + aO τ, xO(τ) = x_j + v_j τ + aO τ²/2, τ ∈ [0, dt_h).

    Steps stop at n_total.  Full-run arrays are written at the global indices:
    x_opt, q_out, v_out ((n_total+1,)) and the (n_total,) per-step signals; x_opt[n_total]
    receives xO at the end of the run.  ``sig`` (3, n_total) is the scenario's noise and
    disturbance (fptmpc.engine.noise; (3, 0): none, ``state`` then needs only STATE_SIZE
    entries, else EXT_STATE_SIZE).  controller.kind = "mpc-hold" applies plan_u[j] over
    interval j (:func:`hold_step`).  Returns the next global step (≥ 0) or −(n+1) when
    step n diverged (|q| > bound or non-finite).
    """
    if WITH_SIGNALS == 0 and (sig.shape[1] != 0 or params[P_MEASURED] != 0.0 or
                              params[P_DISTURBED] != 0.0):
        raise ValueError("this loop kernel was compiled without noise and disturbance "
                         "(fptmpc.engine.kernels.loop_kernels features)")
    if WITH_HOLD == 0 and params[P_KIND] == KIND_MPC_HOLD:
        raise ValueError("this loop kernel was compiled without controller.kind = mpc-hold "
                         "(fptmpc.engine.kernels.loop_kernels features)")
    out = np.empty(OUT_SIZE)
    dt = params[P_DT]
    hold = params[P_KIND] == KIND_MPC_HOLD
    n = n0
    for j in range(n_intervals):
        if n >= n_total:
            break
        xj = plan_x[j]
        vj = (plan_x[j + 1] - xj) / dt_h
        if accel_mode == ACCEL_MODEL:
            aj = gen_derivs(xj, vj, plan_u[j], g_th)[0]
        else:
            aj = (plan_x[j + 2] - 2.0 * plan_x[j + 1] + xj) / (dt_h * dt_h)
        for s in range(steps_per_interval):
            if n >= n_total:
                break
            tau = s * dt
            xo = xj + vj * tau + 0.5 * aj * tau * tau
            vo = vj + aj * tau
            x_opt[n] = xo
            if WITH_SIGNALS == 1 and sig.shape[1] != 0:  # this step's noise, disturbance
                state[S_NX] = sig[0, n]
                state[S_NV] = sig[1, n]
                state[S_FORCE] = sig[2, n]
            if WITH_HOLD == 1 and hold:
                hold_step(plan_u[j], aj, state, params, e_th, out)
            else:
                controller_step(n, xo, vo, aj, state, params, a_th, e_th, out)
            if _record_step(n, state, out, bound, q_out, v_out, acc_des_out, acc_def_out,
                            force_req_out, acc_out, force_out):
                return -(n + 1)
            n += 1
            if n == n_total:
                tau = (s + 1) * dt
                x_opt[n] = xj + vj * tau + 0.5 * aj * tau * tau
    return n


@njit(cache=CACHE, nogil=True)
def jtj_spectrum_into(z, x1, x2, xn, cp, g_th, dt_h, grad, band, dense, out):
    """eig(JᵀJ) = eig(J)² at z, ascending, into ``out`` (3n,).  Modified: grad, band, dense."""
    for d in range(band.shape[0]):
        for c in range(band.shape[1]):
            band[d, c] = 0.0
    evaluate(z, x1, x2, xn, cp, g_th, dt_h, grad, band, ON, OFF)
    jtj_eigenvalues_of_band(band, dense, out)


@njit(cache=CACHE, nogil=True)
def run_loop(sc, sopts, cp, g_th, a_th, e_th, params, xn_h, res, z_hist, metrics, info):
    """:func:`run_loop_signals` of a scenario without noise or disturbance."""
    return run_loop_signals(sc, sopts, cp, g_th, a_th, e_th, params, xn_h, res, z_hist,
                            metrics, info, np.empty((3, 0)))


@njit(cache=CACHE, nogil=True)
def run_loop_signals(sc, sopts, cp, g_th, a_th, e_th, params, xn_h, res, z_hist, metrics,
                     info, sig):
    """One closed-loop scenario and its metrics, in place on the (NaN-initialised) result
    arrays ``res``; see :func:`_loop` for the arguments.  ``res.x_nominal`` (n_steps+1,) is
    x^N on the controller grid, ``metrics`` (N_METRICS,) receives loop_metrics.  Returns
    _loop's code.
    """
    code = _loop(sc, sopts, cp, g_th, a_th, e_th, params, xn_h, res, z_hist, info, sig)
    loop_metrics(res.x_realized, res.x_optimized, res.x_nominal, res.force,
                 res.force_requested, res.grad_norm, res.constraint_residual, metrics)
    return code


@njit(cache=CACHE, nogil=True, inline="always")
def _loop(sc, sopts, cp, g_th, a_th, e_th, params, xn_h, res, z_hist, info, sig):
    """One closed-loop scenario, in place on the (NaN-initialised) result arrays ``res``.

    sc : the scalar set-up (fptmpc.engine.loop_common.LoopScalars: solver code ``method``,
    horizon grid step ``dt_h`` [s], ``n_steps`` controller steps in all, ``N`` grid points,
    ``spi`` = dt_h/dt, ``n_int`` intervals tracked per plan (1: first-interval chaining,
    N−2: block), ``warm`` start, ``want_eig`` record eig(JᵀJ), ``bound`` [x],
    ``accel_mode``, initial state ``q0``, ``v0``); sopts : solver options
    (fptmpc.engine.solver_kernels); cp : cost vector; g_th, a_th, e_th : theta of the
    generator, approximate and exact plant; params : controller parameters (layout P_*);
    xn_h (H, N−2) nominal at each horizon's grid points 3..N.  Outputs: ``res``, the
    ScenarioResult arrays by name (fptmpc.engine.result.ResultArrays; t, t_horizon and
    x_nominal are read only by the caller and loop_metrics), ``z_hist`` (H, 3n) the final
    iterate of every horizon (or a (0, 3n) array: not kept) and ``info`` (2,): (index of
    the horizon or step where the run stopped, −1).  ``sig`` (3, n_steps): the noise and
    disturbance (fptmpc.engine.noise; (3, 0): none); with measurement noise each horizon
    is planned from the measured state.  Returns LOOP_OK, LOOP_PLAN_DIVERGED,
    LOOP_STATE_DIVERGED or LOOP_SOLVER_NONFINITE (fptmpc.engine.status).
    """
    method, dt_h, n_steps, N = sc.method, sc.dt_h, sc.n_steps, sc.N
    spi, n_int, warm, want_eig = sc.spi, sc.n_int, sc.warm, sc.want_eig
    bound, accel_mode, q0, v0 = sc.bound, sc.accel_mode, sc.q0, sc.v0
    x_opt, xq, vq = res.x_optimized, res.x_realized, res.v_realized
    acc_des, acc_def, force_req = res.acc_desired, res.acc_deformed, res.force_requested
    acc, force = res.acc_realized, res.force
    x_plan, u_plan, grad_norm = res.x_plan, res.u_plan, res.grad_norm
    eigs, g_res = res.jtj_eigenvalues, res.constraint_residual
    status_h, iters_h = res.solver_status, res.solver_iterations
    rho_h, k_tol_h = res.contraction_predicted, res.iterations_to_tol
    obs_h = res.contraction_observed
    H = xn_h.shape[0]
    n = N - 2
    n3 = 3 * n
    K = grad_norm.shape[1]
    mem = int(sopts[O_MEMORY])
    ws = np.empty((N_WORK + 2 * mem, n3))
    wb = np.zeros((N_BANDS, 9, n3))
    wm = np.empty((mem, mem + 1))
    sinfo = np.empty(N_INFO)
    hist = np.empty(K)
    z = np.empty(n3)
    z_prev = np.empty(n3)
    g = np.empty(n)
    plan_x = np.empty(N)
    dense = np.empty((n3, n3)) if want_eig else np.empty((1, 1))
    ev = np.empty(n3)
    state = np.zeros(EXT_STATE_SIZE)
    state[0], state[1], state[2], state[3] = q0, v0, 0.0, 0.0
    xq[0], vq[0] = q0, v0
    u_ini = sopts[O_U_INI]
    boxed = OFF  # typed bool from the start: a literal False would compile solve_box once more
    lo = np.empty(n3)
    hi = np.empty(n3)
    for k in range(n):
        lo[3 * k], hi[3 * k] = params[P_PLAN_X_MIN], params[P_PLAN_X_MAX]
        lo[3 * k + 1], hi[3 * k + 1] = params[P_PLAN_U_MIN], params[P_PLAN_U_MAX]
        lo[3 * k + 2], hi[3 * k + 2] = -np.inf, np.inf
    for k in range(n3):
        if math.isfinite(lo[k]) or math.isfinite(hi[k]):
            boxed = True
    if WITH_BOX == 0 and boxed:
        raise ValueError("this loop kernel was compiled without the planner's bounds "
                         "(bounds.*; fptmpc.engine.kernels.loop_kernels features)")
    mult = np.empty(n3)
    span = spi * n_int
    have_prev = False
    info[0] = -1.0
    info[1] = -1.0
    for h in range(H):
        status_h[h] = STATUS_NOT_SOLVED
    for h in range(H):
        n0 = h * span
        q = state[0]
        qd = state[1]
        if WITH_SIGNALS == 1 and params[P_MEASURED] != 0.0:  # planned from the measured state
            q = q + sig[0, n0]
            qd = qd + sig[1, n0]
        x1 = q
        x2 = q + dt_h * qd
        xn = xn_h[h]
        if warm and have_prev:
            shift_iterate_into(z_prev, n_int, z)
        else:
            for k in range(n):
                z[3 * k] = xn[k]
                z[3 * k + 1] = u_ini
                z[3 * k + 2] = 0.0
        # the planner's bounds (docs/bounds.md) when ``boxed``; without them solve_box is
        # solve (one compiled entry point for both)
        status, its = solve_box(method, z, x1, x2, xn, cp, g_th, dt_h, sopts, hist, ws, wb,
                                wm, sinfo, lo, hi, boxed, mult)
        plan_x[0] = x1
        plan_x[1] = x2
        for k in range(n):
            plan_x[2 + k] = z[3 * k]
        for k in range(N):
            x_plan[h, k] = plan_x[k]
        for k in range(n):
            u_plan[h, k] = z[3 * k + 1]
        kk = min(its + 1, K)
        for k in range(kk):
            grad_norm[h, k] = hist[k]
        if z_hist.shape[0] > 0:
            for k in range(n3):
                z_hist[h, k] = z[k]
        z_ok = finite_all(z)
        if z_ok:
            constraints(z, x1, x2, xn, g_th, dt_h, g)
            g_res[h] = norm2(g)
            if want_eig:
                jtj_spectrum_into(z, x1, x2, xn, cp, g_th, dt_h, ws[0], wb[1], dense, ev)
                for k in range(n3):
                    eigs[h, k] = ev[k]
        else:
            g_res[h] = np.nan
        status_h[h] = status
        iters_h[h] = its
        rho_h[h] = sinfo[I_RHO]
        k_tol_h[h] = sinfo[I_ITERS_TO_TOL]
        obs_h[h] = sinfo[I_OBSERVED]
        if status == STATUS_NONFINITE:
            info[0] = h
            return LOOP_SOLVER_NONFINITE
        plan_ok = finite_all(plan_x)
        if plan_ok:
            for k in range(N):
                if abs(plan_x[k]) > bound:
                    plan_ok = False
        for k in range(n):
            if not math.isfinite(z[3 * k + 1]):
                plan_ok = False
        if not plan_ok:
            info[0] = h
            return LOOP_PLAN_DIVERGED
        nxt = track_plan_signals(plan_x, u_plan[h], n_int, spi, dt_h, accel_mode, g_th, n0,
                                 n_steps, state, params, a_th, e_th, bound, x_opt, xq, vq,
                                 acc_des, acc_def, force_req, acc, force, sig)
        if nxt < 0:
            info[0] = -nxt - 1
            return LOOP_STATE_DIVERGED
        for k in range(n3):
            z_prev[k] = z[k]
        have_prev = True
    return LOOP_OK
