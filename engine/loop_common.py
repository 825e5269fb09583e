"""Plant-independent parts of the closed loop: warm-start shift, finiteness, metrics.

Kept out of the loop template (fptmpc.engine.loop_kernels) so they are compiled once per
machine, not once per triple of plants.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from fptmpc.engine.linalg import sort_ascending

__all__ = ["shift_iterate_into", "finite_all", "loop_metrics", "N_METRICS", "LoopScalars"]


class LoopScalars(NamedTuple):
    """The scalar set-up of one closed-loop scenario, one argument of the scenario kernel
    (fptmpc.engine.loop_kernels.run_loop), read there by field name.  Build it with exact
    types (int, float, bool): numba compiles one kernel per combination of field types."""

    method: int  #: solver code (fptmpc.engine.solver_kernels FPT, ANDERSON, ...)
    dt_h: float  #: horizon grid step [s]
    n_steps: int  #: controller steps in all
    N: int  #: grid points per horizon
    spi: int  #: controller steps per grid interval, dt_h / dt
    n_int: int  #: intervals tracked per plan (1: first-interval chaining, N−2: block)
    warm: bool  #: warm start from the previous horizon's shifted iterate
    want_eig: bool  #: record eig(JᵀJ) inside the kernel
    bound: float  #: divergence bound on |x| and |q| [x]
    accel_mode: int  #: reference acceleration: ACCEL_SECOND_DIFFERENCE or ACCEL_MODEL
    q0: float  #: initial position [x]
    v0: float  #: initial velocity [x/s]

#: metric order (fptmpc.engine.result.METRIC_NAMES, without wall_time_s)
N_METRICS = 12


@njit(cache=True, nogil=True)
def shift_iterate_into(z, intervals, out):
    """Warm start: the interleaved iterate moved ``intervals`` grid steps forward, the last
    time index repeated to fill the end.  Modified in place: out."""
    n = z.shape[0] // 3
    for k in range(n):
        src = min(k + intervals, n - 1)
        for c in range(3):
            out[3 * k + c] = z[3 * src + c]


@njit(cache=True, nogil=True)
def finite_all(a):
    for i in range(a.shape[0]):
        if not math.isfinite(a[i]):
            return False
    return True


@njit(cache=True, nogil=True)
def _rms(a, b, mask):
    s = 0.0
    c = 0
    for i in range(a.shape[0]):
        if mask[i]:
            d = a[i] - b[i]
            if math.isfinite(d):
                s += d * d
                c += 1
    return math.sqrt(s / c) if c else np.nan


@njit(cache=True, nogil=True)
def _maxabs(a, b, mask):
    m = -1.0
    for i in range(a.shape[0]):
        if mask[i]:
            d = a[i] - b[i]
            if not math.isnan(d):
                m = max(m, abs(d))
    return m if m >= 0.0 else np.nan


@njit(cache=True, nogil=True)
def loop_metrics(xr, xo, xn, force, force_req, grad_norm, g_res, out):
    """The summary metrics (fptmpc.engine.result.METRIC_NAMES order, without wall time)
    over the computed (non-NaN) part, into ``out`` (N_METRICS,)."""
    S1 = xr.shape[0]
    mask = np.empty(S1, dtype=np.bool_)
    for i in range(S1):
        mask[i] = not (math.isnan(xr[i]) or math.isnan(xo[i]))
    out[0] = _rms(xr, xn, mask)
    out[1] = _rms(xo, xn, mask)
    out[2] = _rms(xr, xo, mask)
    out[3] = _maxabs(xr, xn, mask)
    out[4] = _maxabs(xo, xn, mask)
    out[5] = _maxabs(xr, xo, mask)
    zero = np.zeros(force.shape[0])
    fmask = np.ones(force.shape[0], dtype=np.bool_)
    out[6] = _maxabs(force, zero, fmask)
    out[7] = _rms(force, zero, fmask)
    H = grad_norm.shape[0]
    final = np.empty(H)
    nf = 0
    for h in range(H):
        last = np.nan
        for k in range(grad_norm.shape[1]):
            if not math.isnan(grad_norm[h, k]):
                last = grad_norm[h, k]
        if math.isfinite(last):
            final[nf] = last
            nf += 1
    # np.median and np.max of final[:nf] (finite values), by the sort of
    # fptmpc.engine.linalg: the same numbers, and a smaller kernel to compile
    sort_ascending(final[:nf])
    half = nf >> 1
    out[8] = (final[half] if nf & 1 else (final[half - 1] + final[half]) / 2) if nf else np.nan
    out[9] = final[nf - 1] if nf else np.nan
    gm = -1.0
    for h in range(g_res.shape[0]):
        if math.isfinite(g_res[h]):
            gm = max(gm, g_res[h])
    out[10] = gm if gm >= 0.0 else np.nan
    steps = 0
    sat = 0
    for i in range(force.shape[0]):
        if not math.isnan(force[i]):
            steps += 1
            if force[i] != force_req[i]:
                sat += 1
    out[11] = sat / steps if steps else np.nan


def plan_within(values: np.ndarray, bound: float) -> bool:
    """Every value finite and within ±bound (the divergence test of a plan or a state)."""
    return bool(np.all(np.isfinite(values)) and np.max(np.abs(values)) <= bound)


def record_plan(a: dict, h: int, plan_x: np.ndarray, out) -> None:
    """Write horizon ``h``'s plan and solver record into the result arrays ``a`` (the
    Python loops of d = 1 and d > 1): grid, inputs, the ‖∇Φ‖ history (at most the
    array's width), eigenvalues if computed, residual, status, iterations and the
    certificate entries (NaN where the planner has none)."""
    a["x_plan"][h] = plan_x
    a["u_plan"][h] = out.u
    k = min(out.grad_norm.shape[0], a["grad_norm"].shape[1])
    a["grad_norm"][h, :k] = out.grad_norm[:k]
    if out.eigenvalues is not None:
        a["jtj_eigenvalues"][h] = out.eigenvalues
    a["constraint_residual"][h] = out.g_norm
    a["solver_status"][h] = out.status
    a["solver_iterations"][h] = out.iterations
    a["contraction_predicted"][h] = getattr(out, "contraction", math.nan)
    a["iterations_to_tol"][h] = getattr(out, "iterations_to_tol", math.nan)
    a["contraction_observed"][h] = getattr(out, "contraction_observed", math.nan)
