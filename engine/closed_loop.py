"""One closed-loop scenario: receding horizon + FPT adaptive tracking + exact plant.

``run_scenario(cfg)`` runs the whole scenario in one compiled kernel
(fptmpc.engine.loop_kernels.run_loop, specialised to the scenario's three plants):

* every horizon is planned on the grid step Δt_h from the *realized* state,
  x_1 = q, x_2 = q + Δt_h·q̇, against the nominal x^N at t_h + (j−1)Δt_h, with the
  Traj.-Generator model in the constraints;
* the plan is tracked by the adaptive controller that only knows the Approximate
  model; the plant is the Exact model, stepped on Δt by explicit Euler or RK4, with
  its input clipped to the actuator limits;
* ``chaining="first-interval"`` (default) tracks only the plan's first interval
  and re-plans every Δt_h; ``chaining="block"`` tracks N−2 intervals, then
  re-plans (with Δt_h = Δt the literal one-Δt reading).

:func:`simulate` is the same loop written in Python around a :class:`Planner` (by
default :class:`EnginePlanner`, i.e. ``solve_horizon`` per horizon): the readable
reference the kernel is tested against, and the way to plug in a planner that is
not a kernel.

A run whose plan or plant state leaves ``|x| <= cfg.bound_x`` or becomes
non-finite stops with status "diverged" and keeps what it computed (NaN after);
a solver whose iterate or ‖∇Φ‖ becomes non-finite, a horizon the solver gave up on
(IPOPT's ``solver_failed``), a non-finite constraint residual or a NaN metric gives
status "failed" with the reason, as does any exception.  Neither raises.
"""

from __future__ import annotations

import math
import time
import traceback
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from fptmpc.engine.adaptive import ACCEL_MODEL, ACCEL_SECOND_DIFFERENCE, controller_params
from fptmpc.engine.bounds import loop_params, planner_bounds
from fptmpc.engine.config import (
    NominalConfig,
    ScenarioConfig,
    plant_coordinates,
)
from fptmpc.engine.costs import cost_from_config
from fptmpc.engine.kernels import loop_kernels
from fptmpc.engine.linalg import norm2
from fptmpc.engine.loop_common import N_METRICS, LoopScalars, finite_all, record_plan
from fptmpc.engine.loop_common import plan_within as _within
from fptmpc.engine.loop_noise import EXT_STATE_SIZE
from fptmpc.engine.models import model_from_config
from fptmpc.engine.noise import N_SIGNALS, loop_signals, needs_signals
from fptmpc.engine.result import (
    METRIC_NAMES,
    ResultArrays,
    ScenarioResult,
    metric_names,
    result_arrays,
    result_shapes,
)
from fptmpc.engine.status import (
    STATUS_FAILED,
    STATUS_NONFINITE,
    STATUS_NOT_SOLVED,
    LoopStatus,
)

__all__ = ["run_scenario", "run_scenario_timed", "simulate", "nominal_trajectory",
           "PlanOutput", "Planner", "EnginePlanner", "STATUS_NOT_SOLVED", "shift_iterate",
           "scenario_metrics", "LoopInputs", "loop_inputs", "compile_kernels", "KernelReport",
           "kernel_key"]

_EIG_DENSE_MAX = 240  # unknowns up to which the kernel records eig(JᵀJ) itself


def nominal_trajectory(nc: NominalConfig, t: np.ndarray) -> np.ndarray:
    """x^N(t) at times t [s] (any shape): sine, or linear interpolation of samples
    (held constant outside the sampled span)."""
    t = np.asarray(t, dtype=np.float64)
    if nc.kind == "sine":
        return nc.offset + nc.amplitude * np.sin(nc.omega * t + nc.phase)
    values = np.asarray(nc.values, dtype=np.float64)
    ts = np.arange(values.shape[0]) * nc.sample_dt
    return np.interp(t, ts, values)


# ----------------------------------------------------------------------------- inputs


@dataclass
class LoopInputs:
    """Everything the loop needs, built once from a config: the plants, the packed
    solver/cost/controller vectors, the kernel's scalar set-up, the time grids and the
    NaN-initialised result arrays (``out``; ``arrays`` is the same arrays as a dict);
    ``signals`` (3, n_steps) the noise and disturbance drawn before the run
    (fptmpc.engine.noise.loop_signals; (3, 0): none)."""

    cfg: ScenarioConfig
    gen: object
    approx: object
    exact: object
    cost_params: np.ndarray
    solver_opts: np.ndarray
    method: int
    params: np.ndarray
    accel_mode: int
    n_int: int
    xn_h: np.ndarray
    scalars: LoopScalars
    out: ResultArrays
    arrays: dict[str, np.ndarray]
    signals: np.ndarray = field(default_factory=lambda: np.zeros((N_SIGNALS, 0)))


def loop_inputs(cfg: ScenarioConfig) -> LoopInputs:
    """The :class:`LoopInputs` of ``cfg`` (plants through the registry)."""
    from fptmpc.engine.solvers import METHODS, config_options, solver_options

    out = result_arrays(cfg)
    arrays = out._asdict()
    S, N, dt, dt_h = cfg.n_steps, cfg.N, cfg.dt, cfg.dt_h
    n_int = 1 if cfg.chaining == "first-interval" else N - 2
    span = cfg.steps_per_interval * n_int
    H = out.t_horizon.shape[0]
    t = np.arange(S + 1) * dt
    arrays["t"][:] = t
    arrays["x_nominal"][:] = nominal_trajectory(cfg.nominal, t)
    t_h = np.arange(H) * span * dt
    arrays["t_horizon"][:] = t_h
    xn_h = nominal_trajectory(cfg.nominal, t_h[:, None] + dt_h * np.arange(2, N)[None, :])
    s = cfg.solver
    opts = solver_options(s.method, **config_options(s))
    c, e = cfg.controller, cfg.exact
    params = controller_params(dt, c.Lambda, c.A, c.phi, c.phi_gain, c.deform_from_step,
                               c.adaptive, e.integrator, e.u_min, e.u_max, kind=c.kind,
                               measured=cfg.noise.active,
                               accel_filter_tau=cfg.noise.accel_filter_tau,
                               disturbed=cfg.disturbance.kind != "none")
    loop_params(params, cfg)  # the planner's box, anti-windup (docs/bounds.md)
    accel = ACCEL_MODEL if c.accel_source == "model" else ACCEL_SECOND_DIFFERENCE
    eig_inside = cfg.eigenvalues and 3 * (N - 2) <= _EIG_DENSE_MAX
    # exact types: numba compiles one kernel per combination of the fields' types
    scalars = LoopScalars(method=int(METHODS[s.method]), dt_h=float(dt_h), n_steps=int(S),
                          N=int(N), spi=int(cfg.steps_per_interval), n_int=int(n_int),
                          warm=bool(s.warm_start), want_eig=bool(eig_inside),
                          bound=float(cfg.bound_x), accel_mode=int(accel), q0=float(cfg.q0),
                          v0=float(cfg.v0))
    return LoopInputs(cfg=cfg, gen=model_from_config(cfg.generator),
                      approx=model_from_config(cfg.approximate),
                      exact=model_from_config(cfg.exact),
                      cost_params=cost_from_config(cfg.cost).params, solver_opts=opts,
                      method=METHODS[s.method], params=params, accel_mode=accel, n_int=n_int,
                      xn_h=np.ascontiguousarray(xn_h), scalars=scalars, out=out,
                      arrays=arrays, signals=np.ascontiguousarray(loop_signals(cfg)))


# ----------------------------------------------------------------------------- outcome


def _outcome(inp: LoopInputs, code: int, where: int, metrics: dict[str, float]
             ) -> tuple[str, str, int]:
    """(status, reason, diverged_step) of a finished loop (shared by kernel and reference)."""
    cfg = inp.cfg
    bound = cfg.bound_x
    span = cfg.steps_per_interval * inp.n_int
    if code == LoopStatus.PLAN_DIVERGED:
        n0 = where * span
        return ("diverged", f"plan of horizon {where} (t = {n0 * cfg.dt:.4g} s) is non-finite "
                f"or leaves the region |x| <= bound_x = {bound:g}", n0)
    if code == LoopStatus.STATE_DIVERGED:
        return ("diverged", f"plant state at step {where} (t = {(where + 1) * cfg.dt:.4g} s) "
                f"is non-finite or leaves the region |q| <= bound_x = {bound:g}", where)
    if code == LoopStatus.SOLVER_NONFINITE:
        t0 = where * span * cfg.dt
        return ("failed", f"horizon {where} (t = {t0:.4g} s): the {cfg.solver.method} solver's "
                f"iterate or gradient norm became non-finite (solver status nonfinite); the "
                f"generator plant or the cost cannot be evaluated there (check "
                f"generator.params and cost)", -1)
    g_res = inp.arrays["constraint_residual"]
    done = inp.arrays["solver_status"] != STATUS_NOT_SOLVED
    # ipopt: another IPOPT return status; newton, fpt-newton: no usable KKT factor
    broken = np.flatnonzero(inp.arrays["solver_status"] == STATUS_FAILED)
    if broken.size:  # ipopt gave up on a horizon: its plan is not a solution of anything
        h = int(broken[0])
        return ("failed", f"horizon {h} (t = {h * span * cfg.dt:.4g} s): the "
                f"{cfg.solver.method} solver failed (solver status solver_failed) on "
                f"{broken.size} of {int(done.sum())} horizons", -1)
    bad = np.flatnonzero(done & ~np.isfinite(g_res))
    if bad.size:
        return ("failed", f"constraint residual of horizon {int(bad[0])} is not finite", -1)
    nan = [m for m, v in metrics.items() if not math.isfinite(v)]
    if nan:
        return ("failed", f"metric {nan[0]} is not finite although every horizon was solved "
                f"and the plant stayed bounded", -1)
    return "ok", "", -1


def _eigs_after(inp: LoopInputs, z_hist: np.ndarray, solved: int) -> None:
    """eig(JᵀJ) of the first ``solved`` horizons from their final iterates (large N)."""
    from fptmpc.engine.horizon import HorizonProblem
    from fptmpc.engine.spectrum import jtj_eigenvalues

    cfg, a = inp.cfg, inp.arrays
    prob = HorizonProblem(model=inp.gen, cost=cost_from_config(cfg.cost), dt=cfg.dt_h,
                          x_init=(0.0, 0.0), x_nominal=inp.xn_h[0])
    for h in range(solved):
        if np.all(np.isfinite(z_hist[h])):
            prob.set_boundary(a["x_plan"][h, :2], inp.xn_h[h])
            a["jtj_eigenvalues"][h] = jtj_eigenvalues(prob, z_hist[h])


# ----------------------------------------------------------------------------- kernel path


def run_scenario(cfg: ScenarioConfig) -> ScenarioResult:
    """Run one closed-loop scenario end to end on one core in the compiled kernel; never
    raises for a diverging or failing scenario (see the module docstring).  Raises
    ValueError only when ``cfg`` is not a ScenarioConfig."""
    if not isinstance(cfg, ScenarioConfig):
        raise ValueError(f"cfg: expected a fptmpc.engine.config.ScenarioConfig, got "
                         f"{type(cfg).__name__}")
    t0 = time.perf_counter()
    try:
        vector = cfg.d > 1
    except Exception as exc:  # noqa: BLE001 - recorded, never raised into a batch
        return _failed(cfg, exc, time.perf_counter() - t0)
    if vector or cfg.solver.method == "ipopt":
        return _run_python_loop(cfg, t0)
    try:
        inp = loop_inputs(cfg)
        kern = loop_kernels(inp.gen.derivs, inp.approx.derivs, inp.exact.derivs,
                            *kernel_variant_of(cfg))
        a = inp.arrays
        n3 = 3 * (cfg.N - 2)
        z_hist = np.full((inp.xn_h.shape[0], n3), np.nan) if (cfg.eigenvalues and
                                                               not inp.scalars.want_eig) \
            else np.empty((0, n3))
        info = np.empty(2)
        mvec = np.empty(N_METRICS)
        code = kern.run_loop_signals(inp.scalars, inp.solver_opts, inp.cost_params,
                                     inp.gen.theta, inp.approx.theta, inp.exact.theta,
                                     inp.params, inp.xn_h, inp.out, z_hist, mvec, info,
                                     inp.signals)
        if z_hist.shape[0]:
            _eigs_after(inp, z_hist, int(np.sum(a["solver_status"] != STATUS_NOT_SOLVED)))
        wall = time.perf_counter() - t0
        metrics = dict(zip(METRIC_NAMES[:-1], (float(v) for v in mvec), strict=True))
        metrics["wall_time_s"] = wall
        status, reason, dstep = _outcome(inp, int(code), int(info[0]), metrics)
        return ScenarioResult(status=status, reason=reason, diverged_step=dstep, arrays=a,
                              metrics=metrics)
    except Exception as exc:  # noqa: BLE001 - recorded, never raised into a batch
        return _failed(cfg, exc, time.perf_counter() - t0)


@dataclass
class KernelReport:
    """What :func:`compile_kernels` did: seconds spent, kernels compiled (cache misses) and
    kernels loaded from the on-disk cache (hits), and the parts
    (fptmpc.engine.prepare.PartReport) in the order they ran."""

    seconds: float
    compiled: int
    loaded: int
    parts: list = field(default_factory=list)


def kernel_variant_of(cfg: ScenarioConfig) -> tuple[tuple[str, ...], bool, tuple[str, ...]]:
    """(methods, certificate, features) the scenario's kernels compile (fptmpc.engine.
    kernels.kernel_variant and kernel_features): its own solver method only, the
    certificate only if it asks for one, and of the features only those it uses: "bounds"
    when a planner bound is finite, "noise" with measurement noise or a disturbance,
    "mpc-hold" for that controller kind.  Paths the defaults never enter stay uncompiled."""
    features = []
    if any(np.isfinite(np.asarray(v, dtype=np.float64)).any()
           for v in planner_bounds(cfg).values()):
        features.append("bounds")
    if needs_signals(cfg):
        features.append("noise")
    if cfg.controller.kind == "mpc-hold":
        features.append("mpc-hold")
    return (cfg.solver.method,), bool(cfg.solver.certificate), tuple(features)


def kernel_key(cfg: ScenarioConfig) -> tuple:
    """Scenarios with the same key run the same compiled scenario kernel (one per triple of
    plant derivs, solver method, certificate on/off and features used; the other solver
    options are runtime arguments)."""
    return tuple((pc.kind, pc.f) for pc in (cfg.generator, cfg.approximate, cfg.exact)) + \
        kernel_variant_of(cfg)


def compile_kernels(configs: Iterable[ScenarioConfig],
                    notify: Callable[[str], None] | None = None) -> KernelReport:
    """Compile, or load from the on-disk cache, every kernel the scenarios ``configs`` need,
    in this process: per kernel set (:func:`kernel_key`) its parts
    (fptmpc.engine.prepare: the solver, the loop, then the scenario kernel).  Cheap when
    the cache is warm.  ``notify(text)`` hears from a compile longer than 2 s (what, how
    long), then every 5 s."""
    from fptmpc.engine.prepare import compile_part, is_cached, kernel_groups, parts_of

    t0 = time.perf_counter()
    parts = []
    for cfg in kernel_groups(configs):
        before = () if is_cached(cfg) else parts_of(cfg)  # cached: one load is all
        for part in before + ("scenario",):
            parts.append(compile_part(cfg, part, notify))
    return KernelReport(time.perf_counter() - t0, sum(p.compiled for p in parts),
                        sum(p.loaded for p in parts), parts)


def _run_python_loop(cfg: ScenarioConfig, t0: float) -> ScenarioResult:
    """A scenario whose planner cannot run in numba (solver.method = "ipopt"), or of a
    plant with d > 1 coordinates (the Python loop around compiled pieces of
    fptmpc.engine.closed_loop_vec): the reference loop :func:`simulate`; never raises."""
    try:
        return simulate(cfg)
    except Exception as exc:  # noqa: BLE001 - recorded, never raised into a batch
        return _failed(cfg, exc, time.perf_counter() - t0)


def run_scenario_timed(cfg: ScenarioConfig) -> tuple[ScenarioResult, dict[str, float]]:
    """:func:`run_scenario` plus its wall time in seconds under "total"."""
    t0 = time.perf_counter()
    res = run_scenario(cfg)
    return res, {"total": time.perf_counter() - t0}


# ----------------------------------------------------------------------------- reference


@dataclass
class PlanOutput:
    """One solved horizon: x_3..x_N, u_1..u_{N−2}, λ, the iterate z, the ‖∇Φ‖ history
    (one entry per iterate incl. the start), solver status and iteration count, ‖g‖₂ at
    the final iterate, eig(JᵀJ) (or None), is_minimum, and the contraction certificate
    (predicted factor, iterations to tolerance; NaN when off) and the observed factor."""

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


class Planner(Protocol):
    """What the reference loop needs from a horizon solver."""

    def plan(self, x1: float, x2: float, x_nominal: np.ndarray,
             z0: np.ndarray | None) -> PlanOutput: ...

    def shifted(self, z: np.ndarray, intervals: int) -> np.ndarray: ...


def shift_iterate(z: np.ndarray, intervals: int) -> np.ndarray:
    """Warm start: the interleaved iterate moved ``intervals`` grid steps forward,
    the last time index repeated to fill the end."""
    n = z.shape[0] // 3
    zz = z.reshape(n, 3)
    idx = np.minimum(np.arange(n) + intervals, n - 1)
    return np.ascontiguousarray(zz[idx].reshape(-1))


class EnginePlanner:
    """Horizon planning with one :class:`fptmpc.engine.solvers.HorizonSolver` built for the
    scenario's solver and reused for every horizon (any method, ipopt included).

    ``timings`` (if given) accumulates seconds under "solver" and "eigenvalues".
    """

    def __init__(self, cfg: ScenarioConfig, timings: dict[str, float] | None = None) -> None:
        from fptmpc.engine.horizon import HorizonProblem
        from fptmpc.engine.solvers import HorizonSolver, config_options
        from fptmpc.engine.spectrum import jtj_eigenvalues

        self.cfg = cfg
        self._eig = jtj_eigenvalues
        self.model = model_from_config(cfg.generator)
        self.cost = cost_from_config(cfg.cost)
        n = cfg.N - 2
        self.prob = HorizonProblem(model=self.model, cost=self.cost, dt=cfg.dt_h,
                                   x_init=(cfg.q0, cfg.q0 + cfg.dt_h * cfg.v0),
                                   x_nominal=np.zeros(n), **planner_bounds(cfg))
        self.solver = HorizonSolver(self.prob, cfg.solver.method, **config_options(cfg.solver))
        self.timings = timings if timings is not None else {}
        self.timings.setdefault("solver", 0.0)
        self.timings.setdefault("eigenvalues", 0.0)

    def shifted(self, z: np.ndarray, intervals: int) -> np.ndarray:
        return shift_iterate(z, intervals)

    def plan(self, x1: float, x2: float, x_nominal: np.ndarray,
             z0: np.ndarray | None) -> PlanOutput:
        t0 = time.perf_counter()
        sol = self.solver.solve(x_init=(x1, x2), x_nominal=x_nominal, z0=z0)
        finite = bool(finite_all(sol.z))
        g = self.prob.constraints(sol.z) if finite else np.full(1, np.nan)
        t1 = time.perf_counter()
        eig = None
        if self.cfg.eigenvalues and finite:
            eig = self._eig(self.prob, sol.z)
        self.timings["solver"] += t1 - t0
        self.timings["eigenvalues"] += time.perf_counter() - t1
        return PlanOutput(x=sol.x, u=sol.u, lam=sol.lam, z=sol.z,
                          grad_norm=np.asarray(sol.grad_norm, dtype=np.float64),
                          status=int(sol.status), iterations=int(sol.iterations),
                          g_norm=float(norm2(g)), eigenvalues=eig, is_minimum=sol.is_minimum,
                          contraction=sol.contraction,
                          iterations_to_tol=sol.iterations_to_tol,
                          contraction_observed=sol.contraction_observed)


def simulate(cfg: ScenarioConfig, planner: Planner | None = None,
             timings: dict[str, float] | None = None) -> ScenarioResult:
    """The receding-horizon loop in Python around ``planner`` (default: an
    :class:`EnginePlanner`); the readable reference of :func:`run_scenario`.  Raises on
    unexpected errors.  ``timings`` (if given) accumulates the controller time under
    "controller".  A plant with d > 1 coordinates runs
    fptmpc.engine.closed_loop_vec.simulate_vec (``planner`` then plans (d,) starts)."""
    if cfg.d > 1:
        from fptmpc.engine.closed_loop_vec import simulate_vec

        return simulate_vec(cfg, planner, timings)  # type: ignore[arg-type]
    t_start = time.perf_counter()
    timings = timings if timings is not None else {}
    timings.setdefault("controller", 0.0)
    planner = planner if planner is not None else EnginePlanner(cfg, timings)
    inp = loop_inputs(cfg)
    arrays = inp.arrays
    S, N, dt_h = cfg.n_steps, cfg.N, cfg.dt_h
    spi, n_int = cfg.steps_per_interval, inp.n_int
    span = spi * n_int
    H, K = arrays["grad_norm"].shape
    kern = loop_kernels(inp.gen.derivs, inp.approx.derivs, inp.exact.derivs,
                        *kernel_variant_of(cfg))
    a = arrays
    state = np.zeros(EXT_STATE_SIZE)
    state[0], state[1] = cfg.q0, cfg.v0
    sig = inp.signals
    measured = cfg.noise.active
    a["x_realized"][0], a["v_realized"][0] = cfg.q0, cfg.v0
    plan_x = np.empty(N)
    bound = cfg.bound_x
    warm = cfg.solver.warm_start
    code, where = LoopStatus.OK, -1
    z_prev: np.ndarray | None = None
    for h in range(H):
        n0 = h * span
        q, qd = float(state[0]), float(state[1])
        if measured:  # planned from the measured state
            q, qd = q + float(sig[0, n0]), qd + float(sig[1, n0])
        x1, x2 = q, q + dt_h * qd
        z0 = planner.shifted(z_prev, n_int) if (warm and z_prev is not None) else None
        out = planner.plan(x1, x2, inp.xn_h[h], z0)
        plan_x[0], plan_x[1] = x1, x2
        plan_x[2:] = out.x
        record_plan(a, h, plan_x, out)
        if out.status == STATUS_NONFINITE:
            code, where = LoopStatus.SOLVER_NONFINITE, h
            break
        if not (_within(plan_x, bound) and finite_all(out.u)):
            code, where = LoopStatus.PLAN_DIVERGED, h
            break
        tc = time.perf_counter()
        nxt = kern.track_plan_signals(plan_x, np.ascontiguousarray(out.u), n_int, spi, dt_h,
                                      inp.accel_mode, inp.gen.theta, n0, S, state, inp.params,
                                      inp.approx.theta, inp.exact.theta, bound,
                                      a["x_optimized"], a["x_realized"], a["v_realized"],
                                      a["acc_desired"], a["acc_deformed"],
                                      a["force_requested"], a["acc_realized"], a["force"], sig)
        timings["controller"] += time.perf_counter() - tc
        if nxt < 0:
            code, where = LoopStatus.STATE_DIVERGED, -nxt - 1
            break
        z_prev = out.z
    metrics = scenario_metrics(arrays, time.perf_counter() - t_start)
    status, reason, dstep = _outcome(inp, code, where, metrics)
    return ScenarioResult(status=status, reason=reason, diverged_step=dstep, arrays=arrays,
                          metrics=metrics)


def _rms(d: np.ndarray) -> float:
    d = d[np.isfinite(d)]
    return float(np.sqrt(np.mean(d * d))) if d.size else math.nan


def _maxabs(d: np.ndarray) -> float:
    d = d[~np.isnan(d)]
    return float(np.max(np.abs(d))) if d.size else math.nan


def scenario_metrics(arrays: dict[str, np.ndarray], wall_time_s: float) -> dict[str, float]:
    """Summary metrics (fptmpc.engine.result.METRIC_NAMES) over the computed (non-NaN)
    part, in NumPy (the reference of the kernel's loop_metrics).

    Errors are taken on the controller grid t_0..t_S; the final gradient norm of a
    horizon is the last entry of its ‖∇Φ‖ history; saturation_fraction is the share of
    computed steps where the applied force differs from the requested one.
    """
    xr, xo, xn = arrays["x_realized"], arrays["x_optimized"], arrays["x_nominal"]
    ok = ~(np.isnan(xr) | np.isnan(xo))
    d_rn, d_on, d_ro = (xr - xn)[ok], (xo - xn)[ok], (xr - xo)[ok]
    gn = arrays["grad_norm"]
    seen = ~np.isnan(gn)  # the last non-NaN entry of each row that has one
    rows = np.flatnonzero(seen.any(axis=1))
    final = gn[rows, gn.shape[1] - 1 - np.argmax(seen[rows, ::-1], axis=1)]
    final = final[np.isfinite(final)]
    gres = arrays["constraint_residual"]
    gres = gres[np.isfinite(gres)]
    force, req = arrays["force"], arrays["force_requested"]
    done = ~np.isnan(force)
    m = {
        "rms_realized_nominal": _rms(d_rn),
        "rms_optimized_nominal": _rms(d_on),
        "rms_realized_optimized": _rms(d_ro),
        "max_abs_realized_nominal": _maxabs(d_rn),
        "max_abs_optimized_nominal": _maxabs(d_on),
        "max_abs_realized_optimized": _maxabs(d_ro),
        "max_abs_force": _maxabs(force),
        "rms_force": _rms(force),
        "final_grad_norm_median": float(np.median(final)) if final.size else math.nan,
        "final_grad_norm_max": float(np.max(final)) if final.size else math.nan,
        "constraint_residual_max": float(np.max(gres)) if gres.size else math.nan,
        "saturation_fraction": (float(np.mean(force[done] != req[done])) if done.any()
                                else math.nan),
        "wall_time_s": float(wall_time_s),
    }
    assert tuple(m) == METRIC_NAMES
    return m


def _failed(cfg: ScenarioConfig, exc: BaseException, wall: float) -> ScenarioResult:
    tb = traceback.extract_tb(exc.__traceback__)
    where = f" at {tb[-1].filename.rsplit('/', 1)[-1]}:{tb[-1].lineno} in {tb[-1].name}" if tb \
        else ""
    reason = f"{type(exc).__name__}: {exc}{where}"
    try:
        shapes = result_shapes(cfg)
        arrays = {name: np.full(shape, np.nan) for name, shape in shapes.items()}
    except Exception:  # noqa: BLE001 - a config the shapes cannot even be computed for
        arrays = {}
    try:
        names = metric_names(*plant_coordinates(cfg))
    except Exception:  # noqa: BLE001 - a config whose plants cannot even be built
        names = METRIC_NAMES
    metrics = {name: math.nan for name in names}
    metrics["wall_time_s"] = wall
    return ScenarioResult(status="failed", reason=reason, diverged_step=-1, arrays=arrays,
                          metrics=metrics)
