"""The closed loop for plants with d > 1 coordinates: receding horizon + vector FPT
tracking + exact plant (docs/method.md §10.6).

The d = 1 loop (fptmpc.engine.closed_loop: the compiled ``run_loop`` and its Python
reference ``simulate``) read per coordinate, choice for choice:

* every horizon is planned on the grid step Δt_h from the *realized* state,
  q_1 = q, q_2 = q + Δt_h·q̇ (each (d,)), against the per-coordinate nominal q^N at
  t_h + (j−1)Δt_h, with the Traj.-Generator model in the constraints: one
  :class:`fptmpc.engine.solvers.HorizonSolver` built per scenario and re-targeted per
  horizon (``solve(x_init=..., x_nominal=..., z0=...)``);
* ``solver.warm_start`` starts a horizon from the previous final iterate moved
  ``n_int`` time blocks forward (the last block repeated), else from x = nominal,
  u = u_ini, λ = 0;
* the plan is tracked by the vector controller (fptmpc.engine.adaptive_vec) that only
  knows the Approximate model; the plant is the Exact model, stepped on Δt with u held,
  each input clipped to its actuator limits; the controller's r_prev and f_prev run on
  across horizons, as for d = 1;
* ``chaining`` and ``controller.accel_source`` as for d = 1 (the reference acceleration
  of interval j is the plan's second difference or the generator's f at the plan);
* divergence: a plan that is non-finite or has some |q_c| > bound_x, or a plant state
  that does (or a non-finite velocity, input or acceleration), stops the run with status
  "diverged" and the step; a solver whose iterate became non-finite, a horizon the
  solver gave up on, a non-finite residual or metric, or an approximate input matrix B̂
  too ill-conditioned to invert stops it as "failed", with the reason;
* ``eigenvalues``: eig(JᵀJ) at each horizon's final iterate (3d(N−2) values).
* ``controller.kind``: "computed-torque" is the controller with adaptation off, "mpc-hold"
  applies the plan's input of each tracked interval, clipped, instead of the controller
  (docs/method.md §11.4); measurement noise as for d = 1, per coordinate (§11.1);
  disturbances are d = 1 only so far.

This is a Python loop around compiled pieces (the horizon solver kernel, one per plant
and d; a tracking kernel per triple of plant functions): one Python iteration per
horizon, a few tens of microseconds beside the solve (benchmarks/RESULTS.md).  It never
raises for a diverging or failing scenario.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from fptmpc.engine.adaptive import ACCEL_MODEL, ACCEL_SECOND_DIFFERENCE, controller_params
from fptmpc.engine.adaptive_vec import B_COND_MAX, _cond_text, per_coordinate
from fptmpc.engine.bounds import planner_bounds
from fptmpc.engine.config import NominalConfig, ScenarioConfig, plant_coordinates
from fptmpc.engine.costs import cost_from_config
from fptmpc.engine.loop_common import plan_within as _within
from fptmpc.engine.loop_common import record_plan
from fptmpc.engine.loop_kernels import P_ANTIWINDUP
from fptmpc.engine.noise import loop_signals
from fptmpc.engine.result import (
    ScenarioResult,
    error_metrics,
    metric_names,
    result_arrays,
)
from fptmpc.engine.status import STATUS_NONFINITE, LoopStatus
from fptmpc.engine.vloop_kernels import TRACKED_ILL_CONDITIONED

__all__ = ["nominal_trajectory_vec", "plant_from_config", "VectorPlanner", "VectorPlanOutput",
           "VectorPlannerLike", "shift_iterate_vec", "simulate_vec", "vector_metrics",
           "track_kernels", "VectorLoopInputs", "vector_loop_inputs"]

#: outcome codes of the tracking kernel (info[0] when it returns a negative step):
#: TRACKED_DIVERGED, TRACKED_ILL_CONDITIONED of fptmpc.engine.vloop_kernels


def nominal_trajectory_vec(nc: NominalConfig, t: np.ndarray, d: int) -> np.ndarray:
    """q^N(t) at times t [s] (any shape), shape t.shape + (d,): per coordinate the sine
    offset_c + amplitude_c·sin(omega_c·t + phase_c), or linear interpolation of that
    coordinate's samples (one list for every coordinate, or one per coordinate; held
    constant outside the sampled span)."""
    t = np.asarray(t, dtype=np.float64)[..., None]
    if nc.kind == "sine":
        amp, om = per_coordinate(nc.amplitude, d), per_coordinate(nc.omega, d)
        ph, off = per_coordinate(nc.phase, d), per_coordinate(nc.offset, d)
        return off + amp * np.sin(om * t + ph)
    values = np.asarray(nc.values, dtype=np.float64)
    rows = np.broadcast_to(values, (d, values.shape[-1])) if values.ndim == 1 else values
    ts = np.arange(rows.shape[1]) * nc.sample_dt
    out = np.empty(t.shape[:-1] + (d,))
    for c in range(d):
        out[..., c] = np.interp(t[..., 0], ts, rows[c])
    return out


def plant_from_config(pc: Any) -> Any:
    """The plant of a PlantConfig with its coordinate and input names (a list f of an
    expression plant needs them; plant classes that name their own take none)."""
    from fptmpc.engine import registry

    cls = registry.plant_class(pc.kind)
    if pc.coords or pc.inputs or isinstance(pc.f, tuple):
        return cls.from_config(pc.params, pc.f, pc.units, coords=pc.coords, inputs=pc.inputs)
    return cls.from_config(pc.params, pc.f, pc.units)


def shift_iterate_vec(z: np.ndarray, intervals: int, d: int) -> np.ndarray:
    """Warm start: the interleaved iterate (blocks of 3d per time index) moved
    ``intervals`` time indices forward, the last block repeated to fill the end."""
    n = z.shape[0] // (3 * d)
    zz = z.reshape(n, 3 * d)
    idx = np.minimum(np.arange(n) + intervals, n - 1)
    return np.ascontiguousarray(zz[idx].reshape(-1))


# ----------------------------------------------------------------------------- tracking

_TRACK: dict[tuple, Any] = {}


def track_kernels(approx_affine: Any, exact_vf: Any, gen_vf: Any) -> Any:
    """The compiled ``track_plan`` for the approximate plant's ``affine``, the exact
    plant's ``vf`` and the generator's ``vf``: a module of the template
    fptmpc.engine.vloop_kernels, cached on disk (memoized per triple and process)."""
    from fptmpc.engine.kernels import vloop_kernels

    key = (approx_affine, exact_vf, gen_vf)
    hit = _TRACK.get(key)
    if hit is None:
        hit = _TRACK[key] = vloop_kernels(approx_affine, exact_vf, gen_vf)
    return hit


# ----------------------------------------------------------------------------- planning


@dataclass
class VectorPlanOutput:
    """One solved horizon of a d > 1 plant: q_3..q_N, u, λ ((N−2, d) each), the iterate z
    (3d(N−2),), the ‖∇Φ‖ history, solver status and iterations, ‖g‖₂ at the final
    iterate, eig(JᵀJ) (or None) and the certificate figures (NaN when off)."""

    x: np.ndarray
    u: np.ndarray
    lam: np.ndarray
    z: np.ndarray
    grad_norm: np.ndarray
    status: int
    iterations: int
    g_norm: float
    eigenvalues: np.ndarray | None
    is_minimum: bool | None = None
    contraction: float = math.nan
    iterations_to_tol: float = math.nan
    contraction_observed: float = math.nan


class VectorPlannerLike(Protocol):
    """What the d > 1 loop needs from a horizon planner (x1, x2 (d,), x_nominal
    (N−2, d))."""

    def plan(self, x1: np.ndarray, x2: np.ndarray, x_nominal: np.ndarray,
             z0: np.ndarray | None) -> VectorPlanOutput: ...

    def shifted(self, z: np.ndarray, intervals: int) -> np.ndarray: ...


class VectorPlanner:
    """Horizon planning for a d > 1 scenario with one HorizonSolver (any method) built
    for the scenario's generator model and reused for every horizon.  ``timings`` (if
    given) accumulates seconds under "solver" and "eigenvalues"."""

    def __init__(self, cfg: ScenarioConfig, timings: dict[str, float] | None = None) -> None:
        from fptmpc.engine.horizon import HorizonProblem
        from fptmpc.engine.solvers import HorizonSolver, config_options
        from fptmpc.engine.spectrum import jtj_eigenvalues

        self.cfg = cfg
        self.d = d = cfg.d
        self._eig = jtj_eigenvalues
        self.model = plant_from_config(cfg.generator)
        n = cfg.N - 2
        q1 = per_coordinate(cfg.q0, d, "q0")
        q2 = q1 + cfg.dt_h * per_coordinate(cfg.v0, d, "v0")
        self.prob = HorizonProblem(model=self.model, cost=cost_from_config(cfg.cost),
                                   dt=cfg.dt_h, x_init=(q1, q2), x_nominal=np.zeros((n, d)),
                                   **planner_bounds(cfg))
        self.solver = HorizonSolver(self.prob, cfg.solver.method, **config_options(cfg.solver))
        self.timings = timings if timings is not None else {}
        self.timings.setdefault("solver", 0.0)
        self.timings.setdefault("eigenvalues", 0.0)

    def shifted(self, z: np.ndarray, intervals: int) -> np.ndarray:
        return shift_iterate_vec(z, intervals, self.d)

    def plan(self, x1: np.ndarray, x2: np.ndarray, x_nominal: np.ndarray,
             z0: np.ndarray | None) -> VectorPlanOutput:
        t0 = time.perf_counter()
        sol = self.solver.solve(x_init=(x1, x2), x_nominal=x_nominal, z0=z0)
        finite = bool(np.all(np.isfinite(sol.z)))
        g = self.prob.constraints(sol.z).reshape(-1) if finite else np.full(1, np.nan)
        t1 = time.perf_counter()
        eig = self._eig(self.prob, sol.z) if (self.cfg.eigenvalues and finite) else None
        self.timings["solver"] += t1 - t0
        self.timings["eigenvalues"] += time.perf_counter() - t1
        return VectorPlanOutput(x=sol.x, u=sol.u, lam=sol.lam, z=sol.z,
                                grad_norm=np.asarray(sol.grad_norm, dtype=np.float64),
                                status=int(sol.status), iterations=int(sol.iterations),
                                g_norm=float(math.sqrt(float(g @ g))), eigenvalues=eig,
                                is_minimum=sol.is_minimum, contraction=sol.contraction,
                                iterations_to_tol=sol.iterations_to_tol,
                                contraction_observed=sol.contraction_observed)


# ----------------------------------------------------------------------------- the loop


def vector_metrics(arrays: dict[str, np.ndarray], coords: tuple[str, ...],
                   inputs: tuple[str, ...], wall_time_s: float) -> dict[str, float]:
    """Every metric of :func:`fptmpc.engine.result.metric_names` for a d > 1 result, in
    that order: the error/force metrics of result.error_metrics, the solver figures as for
    d = 1 (last ‖∇Φ‖ of each horizon, largest residual) and the wall time."""
    m = error_metrics(arrays, coords, inputs)
    gn = arrays["grad_norm"]
    final = np.array([row[~np.isnan(row)][-1] for row in gn if np.any(~np.isnan(row))])
    final = final[np.isfinite(final)]
    gres = arrays["constraint_residual"]
    gres = gres[np.isfinite(gres)]
    m["final_grad_norm_median"] = float(np.median(final)) if final.size else math.nan
    m["final_grad_norm_max"] = float(np.max(final)) if final.size else math.nan
    m["constraint_residual_max"] = float(np.max(gres)) if gres.size else math.nan
    m["wall_time_s"] = float(wall_time_s)
    return {name: m[name] for name in metric_names(coords, inputs)}


def simulate_vec(cfg: ScenarioConfig, planner: VectorPlannerLike | None = None,
                 timings: dict[str, float] | None = None) -> ScenarioResult:
    """The receding-horizon loop of a d > 1 scenario (module docstring) around ``planner``
    (default: a :class:`VectorPlanner`).  Raises only on unexpected errors (the callers,
    run_scenario and simulate, decide what to do with them); ``timings`` (if given)
    accumulates the controller time under "controller"."""
    from fptmpc.engine.closed_loop import _outcome

    t_start = time.perf_counter()
    timings = timings if timings is not None else {}
    timings.setdefault("controller", 0.0)
    planner = planner if planner is not None else VectorPlanner(cfg, timings)
    inp = vector_loop_inputs(cfg)
    a = inp.arrays
    d, N, dt_h, S = cfg.d, cfg.N, cfg.dt_h, cfg.n_steps
    spi, n_int = cfg.steps_per_interval, inp.n_int
    span = spi * n_int
    H, K = a["grad_norm"].shape
    e = cfg.exact
    lo, hi = per_coordinate(e.u_min, d, "exact.u_min"), per_coordinate(e.u_max, d, "exact.u_max")
    gen, approx, exact = inp.gen, inp.approx, inp.exact
    kern = track_kernels(type(approx).affine, type(exact).vf, type(gen).vf)
    g_th, a_th, e_th = (np.asarray(p.theta, dtype=np.float64) for p in (gen, approx, exact))
    a["x_realized"][0] = per_coordinate(cfg.q0, d, "q0")
    a["v_realized"][0] = per_coordinate(cfg.v0, d, "v0")
    r_prev, f_prev = np.zeros(d), np.zeros(d)
    sig, mem, measured = inp.signals, np.zeros((3, d)), cfg.noise.active
    plan_x = np.empty((N, d))
    info = np.empty(2)
    bound = cfg.bound_x
    warm = cfg.solver.warm_start
    code, where, ill = LoopStatus.OK, -1, math.nan
    z_prev: np.ndarray | None = None
    for h in range(H):
        n0 = h * span
        q, qd = a["x_realized"][n0], a["v_realized"][n0]
        if measured:  # planned from the measured state
            q, qd = q + sig[0, n0], qd + sig[1, n0]
        x1, x2 = q.copy(), q + dt_h * qd
        z0 = planner.shifted(z_prev, n_int) if (warm and z_prev is not None) else None
        out = planner.plan(x1, x2, inp.xn_h[h], z0)
        plan_x[0], plan_x[1] = x1, x2
        plan_x[2:] = out.x
        record_plan(a, h, plan_x, out)
        if out.status == STATUS_NONFINITE:
            code, where = LoopStatus.SOLVER_NONFINITE, h
            break
        if not (_within(plan_x, bound) and np.all(np.isfinite(out.u))):
            code, where = LoopStatus.PLAN_DIVERGED, h
            break
        tc = time.perf_counter()
        nxt = kern.track_plan(plan_x, np.ascontiguousarray(out.u), n_int, spi, dt_h,
                              inp.accel_mode, g_th, n0, S, r_prev, f_prev, inp.params, lo, hi,
                              a_th, e_th, bound, a["x_optimized"], a["x_realized"],
                              a["v_realized"], a["acc_desired"], a["acc_deformed"],
                              a["force_requested"], a["acc_realized"], a["force"], info, sig,
                              mem)
        timings["controller"] += time.perf_counter() - tc
        if nxt < 0:
            where = -nxt - 1
            if info[0] == TRACKED_ILL_CONDITIONED:
                code, ill = -1, float(info[1])
            else:
                code = LoopStatus.STATE_DIVERGED
            break
        z_prev = out.z
    coords, inputs = plant_coordinates(cfg)
    metrics = vector_metrics(a, coords, inputs, time.perf_counter() - t_start)
    if code == -1:
        status, dstep = "failed", -1
        reason = (f"step {where} (t = {where * cfg.dt:.4g} s): the approximate model's input "
                  f"matrix B̂ is {_cond_text(ill)}; u = B̂⁻¹(q̈Def − â) cannot be computed "
                  f"reliably (limit κ₁ <= {B_COND_MAX:g}; check approximate.params and the "
                  f"state)")
    else:
        status, reason, dstep = _outcome(inp, int(code), where, metrics)
    return ScenarioResult(status=status, reason=reason, diverged_step=dstep, arrays=a,
                          metrics=metrics)


@dataclass
class VectorLoopInputs:
    """What the d > 1 loop needs, built once from a config: the plants, the controller
    parameters, the accel mode, intervals per plan, the nominal at the horizons' grid
    points ((H, N−2, d)) and the NaN-initialised result arrays (``arrays`` by name)."""

    cfg: ScenarioConfig
    gen: Any
    approx: Any
    exact: Any
    params: np.ndarray
    accel_mode: int
    n_int: int
    xn_h: np.ndarray
    arrays: dict[str, np.ndarray]
    signals: np.ndarray | None = None


def vector_loop_inputs(cfg: ScenarioConfig) -> VectorLoopInputs:
    """The :class:`VectorLoopInputs` of a d > 1 ``cfg``."""
    d = cfg.d
    arrays = result_arrays(cfg)._asdict()
    S, N, dt, dt_h = cfg.n_steps, cfg.N, cfg.dt, cfg.dt_h
    n_int = 1 if cfg.chaining == "first-interval" else N - 2
    span = cfg.steps_per_interval * n_int
    H = arrays["t_horizon"].shape[0]
    t = np.arange(S + 1) * dt
    arrays["t"][:] = t
    arrays["x_nominal"][:] = nominal_trajectory_vec(cfg.nominal, t, d)
    t_h = np.arange(H) * span * dt
    arrays["t_horizon"][:] = t_h
    xn_h = nominal_trajectory_vec(cfg.nominal, t_h[:, None] + dt_h * np.arange(2, N)[None, :],
                                  d)
    c, e = cfg.controller, cfg.exact
    # the scalar actuator limits are not read by the vector controller (per-input arrays are)
    params = controller_params(dt, c.Lambda, c.A, c.phi, c.phi_gain, c.deform_from_step,
                               c.adaptive, e.integrator, kind=c.kind,
                               measured=cfg.noise.active,
                               accel_filter_tau=cfg.noise.accel_filter_tau)
    params[P_ANTIWINDUP] = 1.0 if c.antiwindup == "on" else 0.0  # docs/bounds.md
    accel = ACCEL_MODEL if c.accel_source == "model" else ACCEL_SECOND_DIFFERENCE
    return VectorLoopInputs(cfg=cfg, gen=plant_from_config(cfg.generator),
                            approx=plant_from_config(cfg.approximate),
                            exact=plant_from_config(cfg.exact), params=params,
                            accel_mode=accel, n_int=n_int, xn_h=np.ascontiguousarray(xn_h),
                            arrays=arrays, signals=np.ascontiguousarray(loop_signals(cfg)))

