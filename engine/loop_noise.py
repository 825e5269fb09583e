"""The loop's measurement and controller-kind slots, and the measured-signal kernel.

Plant-independent, so compiled once per machine; the loop template
(fptmpc.engine.loop_kernels) imports the names.  Controller parameter slots 16..23
(fptmpc.engine.adaptive.controller_params):

* ``P_KIND``: the controller kind (KIND_FPT, KIND_COMPUTED_TORQUE, KIND_MPC_HOLD);
* ``P_MEASURED``: 1 when the controller sees measured signals (noise.x_std, noise.v_std
  or noise.accel_filter_tau > 0), 0: the exact state and acceleration (default);
* ``P_DISTURBED``: 1 when the exact plant receives a disturbance force;
* ``P_ACC_ALPHA``: the observed-acceleration filter's coefficient α = 1 − exp(−Δt/τ)
  (1 without a filter);
* 20..23 unused (0).

With P_MEASURED the state vector has :data:`EXT_STATE_SIZE` entries: after q, q̇,
r_prev, f_prev (fptmpc.engine.loop_kernels.STATE_SIZE) come this step's noise and
disturbance (filled by track_plan from the scenario's signal array,
fptmpc.engine.noise) and the measurement memory of :func:`measure`.
"""

from __future__ import annotations

from numba import njit

__all__ = ["P_KIND", "P_MEASURED", "P_DISTURBED", "P_ACC_ALPHA", "KIND_FPT",
           "KIND_COMPUTED_TORQUE", "KIND_MPC_HOLD", "KIND_CODES", "S_NX", "S_NV", "S_FORCE",
           "S_VM_PREV", "S_ACC_OBS", "S_N_MEAS", "EXT_STATE_SIZE", "measure", "measure_vec"]

P_KIND, P_MEASURED, P_DISTURBED, P_ACC_ALPHA = 16, 17, 18, 19
KIND_FPT, KIND_COMPUTED_TORQUE, KIND_MPC_HOLD = 0, 1, 2
#: controller.kind -> kernel code
KIND_CODES = {"fpt": KIND_FPT, "computed-torque": KIND_COMPUTED_TORQUE,
              "mpc-hold": KIND_MPC_HOLD}
#: state entries: this step's position noise [x], velocity noise [x/s], disturbance [u]
S_NX, S_NV, S_FORCE = 4, 5, 6
#: measurement memory: previous measured velocity [x/s], observed acceleration [x/s²],
#: number of measurements taken so far
S_VM_PREV, S_ACC_OBS, S_N_MEAS = 7, 8, 9
EXT_STATE_SIZE = 10
_P_DT = 7  # fptmpc.engine.loop_kernels.P_DT


@njit(cache=True, nogil=True)
def measure(state, params):
    """(q_m, v_m, a_obs) the controller sees at this step, and the memory updated.

    q_m = q + n_x, v_m = q̇ + n_v; a_obs is the finite difference of the measured
    velocity, (v_m[n] − v_m[n−1])/Δt (0 at the first step, as the exact loop's f_prev),
    passed through a first-order filter a_f ← a_f + α·(a_fd − a_f) that starts at the
    first difference (α = 1: no filter).  Modified in place: state[S_VM_PREV..S_N_MEAS].
    """
    qm = state[0] + state[S_NX]
    vm = state[1] + state[S_NV]
    k = state[S_N_MEAS]
    if k == 0.0:
        a_obs = 0.0
    else:
        fd = (vm - state[S_VM_PREV]) / params[_P_DT]
        alpha = params[P_ACC_ALPHA]
        if k == 1.0 or alpha == 1.0:
            a_obs = fd
        else:
            a_obs = state[S_ACC_OBS] + alpha * (fd - state[S_ACC_OBS])
    state[S_VM_PREV] = vm
    state[S_ACC_OBS] = a_obs
    state[S_N_MEAS] = k + 1.0
    return qm, vm, a_obs


@njit(cache=True, nogil=True)
def measure_vec(q, v, nx, nv, mem, params, qm, vm):
    """:func:`measure` per coordinate for d > 1: q_m, v_m (d,) into ``qm``, ``vm``; ``mem``
    (3, d) holds the previous measured velocity, the observed acceleration a_obs (row 1,
    the controller's f_prev) and the number of measurements so far (row 2)."""
    dt = params[_P_DT]
    alpha = params[P_ACC_ALPHA]
    for c in range(q.shape[0]):
        qm[c] = q[c] + nx[c]
        vm[c] = v[c] + nv[c]
        k = mem[2, c]
        if k == 0.0:
            a_obs = 0.0
        else:
            fd = (vm[c] - mem[0, c]) / dt
            a_obs = fd if (k == 1.0 or alpha == 1.0) else mem[1, c] + alpha * (fd - mem[1, c])
        mem[0, c] = vm[c]
        mem[1, c] = a_obs
        mem[2, c] = k + 1.0
