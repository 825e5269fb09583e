"""A study's kernels, compiled in independent parts so that several processes share the work.

A scenario kernel set (one per :func:`fptmpc.engine.closed_loop.kernel_key`: the three
plants, the solver method, the certificate on/off, the features used) is compiled in up to
three parts:

* ``"solver"``: eig(JᵀJ) (when the scenario records it inside the kernel), then the
  horizon solver ``solve_box`` of the generator plant for the scenario's method and
  features only (fptmpc.engine.closed_loop.kernel_variant_of), with every kernel it calls;
* ``"loop"``: first the plant-independent linear-algebra kernels solve_box calls (the
  solver part, busy with eig(JᵀJ) meanwhile, then loads them from the cache), then the
  kernels the scenario loop calls besides the solver (tracking and the controller, the
  constraint residual, the metrics): the two parts take about equal times and the plant's
  ``evaluate`` is compiled by one of them only;
* ``"scenario"``: the whole-scenario kernel ``run_loop_signals`` (a two-horizon copy of the
  scenario runs), which then loads the parts from the on-disk cache instead of compiling
  them.

"solver" and "loop" are independent: two processes (the workers of ``fptmpc run``) compile
them at the same time into the shared kernel cache, and the scenario part follows.  Each
part is given the same argument types the scenario kernel passes, so the cache entries it
writes are the ones the scenario kernel looks up.  A plant with d > 1 coordinates has a
"solver" part (its horizon solver) and the scenario part; method "ipopt" (d = 1) only the
scenario part (CasADi builds its NLP in each process).

:func:`alive` is the heartbeat of a long compile: after 2 s, and every 5 s after, it tells
``notify`` what is compiling and for how long.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from fptmpc.engine.config import ScenarioConfig, config_replace

__all__ = ["PartReport", "kernel_groups", "parts_of", "compile_part", "short_config",
           "describe", "alive", "is_cached", "HEARTBEAT_S", "HEARTBEAT_EVERY_S"]

#: a compile longer than this [s] says that it is alive, and again every HEARTBEAT_EVERY_S
HEARTBEAT_S = 2.0
HEARTBEAT_EVERY_S = 5.0


@dataclass
class PartReport:
    """One compiled (or loaded) part: which, of what, seconds it took in its process,
    kernels compiled (cache misses) and loaded from the on-disk cache (hits), the pid, and
    why it could not be compiled ("" if it was)."""

    part: str
    label: str
    seconds: float
    compiled: int
    loaded: int
    pid: int = 0
    error: str = ""


def kernel_groups(configs: Iterable[ScenarioConfig]) -> list[ScenarioConfig]:
    """One representative config per kernel set (:func:`closed_loop.kernel_key`), in order
    of first appearance."""
    from fptmpc.engine.closed_loop import kernel_key

    seen: dict[tuple, ScenarioConfig] = {}
    for cfg in configs:
        seen.setdefault(kernel_key(cfg), cfg)
    return list(seen.values())


def describe(cfg: ScenarioConfig) -> str:
    """A short label of a kernel set: method, certificate, the features it compiles
    (fptmpc.engine.closed_loop.kernel_variant_of), the three plants' kinds."""
    from fptmpc.engine.closed_loop import kernel_variant_of

    kinds = "/".join(getattr(cfg, role).kind for role in ("generator", "approximate", "exact"))
    cert = ", certificate" if cfg.solver.certificate else ""
    feats = "".join(f", {f}" for f in kernel_variant_of(cfg)[2]) if cfg.d == 1 else ""
    return f"{cfg.solver.method}{cert}{feats}; plants {kinds}"


def parts_of(cfg: ScenarioConfig) -> tuple[str, ...]:
    """The independent parts of ``cfg``'s kernel set (before its "scenario" part)."""
    if cfg.solver.method == "ipopt":
        return ()
    if cfg.d > 1:
        return ("solver",)
    return ("solver", "loop")


def is_cached(cfg: ScenarioConfig) -> bool:
    """True if the on-disk cache holds ``cfg``'s compiled scenario kernel (d = 1, not
    ipopt): its machine code includes every kernel it calls, so loading it is all a process
    needs and the other parts can be skipped.  Checked without loading or compiling."""
    if cfg.d > 1 or cfg.solver.method == "ipopt":
        return False
    from fptmpc.engine.closed_loop import kernel_variant_of, loop_inputs
    from fptmpc.engine.kernels import loop_kernels

    try:
        inp = loop_inputs(short_config(cfg))
        lk = loop_kernels(inp.gen.derivs, inp.approx.derivs, inp.exact.derivs,
                          *kernel_variant_of(cfg))
        return bool(lk.run_loop_signals._cache._cache_file._load_index())
    except Exception:  # noqa: BLE001 - an in-memory kernel (no disk cache), a bad plant
        return False


def short_config(cfg: ScenarioConfig) -> ScenarioConfig:
    """The two-horizon copy of ``cfg`` a warm-up runs."""
    span = cfg.dt_h * (1 if cfg.chaining == "first-interval" else cfg.N - 2)
    return config_replace(cfg, {"T": min(cfg.T, 2 * span)})


@contextlib.contextmanager
def alive(label: str, notify: Callable[[str], None] | None, first_s: float = HEARTBEAT_S,
          every_s: float = HEARTBEAT_EVERY_S) -> Iterator[None]:
    """While the block runs, call ``notify("<label>: <n> s")`` from a background thread
    after ``first_s`` seconds and every ``every_s`` seconds after (nothing if ``notify`` is
    None or the block ends first)."""
    if notify is None:
        yield
        return
    done = threading.Event()
    t0 = time.perf_counter()

    def beat() -> None:
        wait = first_s
        while not done.wait(wait):
            wait = every_s
            try:
                notify(f"{label}: {time.perf_counter() - t0:.0f} s")
            except Exception:  # noqa: BLE001 - a heartbeat never breaks a compile
                return

    thread = threading.Thread(target=beat, name="fptmpc-heartbeat", daemon=True)
    thread.start()
    try:
        yield
    finally:
        done.set()


_REPORTED: dict[int, tuple[int, int]] = {}


def _stats(modules: Iterable) -> tuple[int, int]:
    """(cache hits, cache misses) of the jitted functions defined in ``modules`` since the
    last report of this process."""
    hits = misses = 0
    for module in set(modules):
        for name in dir(module):
            obj = getattr(module, name)
            st = getattr(obj, "stats", None)
            if st is None or not hasattr(st, "cache_hits") or \
                    getattr(getattr(obj, "py_func", None), "__module__", "") != module.__name__:
                continue
            h, m = sum(st.cache_hits.values()), sum(st.cache_misses.values())
            h0, m0 = _REPORTED.get(id(obj), (0, 0))
            _REPORTED[id(obj)] = (h, m)
            hits, misses = hits + h - h0, misses + m - m0
    return hits, misses


def _compile(dispatcher, args: tuple) -> None:
    """Compile (or load) ``dispatcher`` for the numba types of ``args``."""
    import numba

    dispatcher.compile(tuple(numba.typeof(a) for a in args))


def _jtj_args(inp, n3: int) -> tuple:
    """The types _loop passes to jtj_spectrum_into (fptmpc.engine.loop_kernels)."""
    z = np.empty(n3)
    return (z, 0.0, 0.0, inp.xn_h[0], inp.cost_params, inp.gen.theta, 0.0,
            np.empty((2, n3))[0], np.zeros((2, 9, n3))[1], np.empty((n3, n3)), z)


def _solver_part(short: ScenarioConfig) -> list:
    from fptmpc.engine import solver_kernels as sk
    from fptmpc.engine.closed_loop import kernel_variant_of, loop_inputs
    from fptmpc.engine.kernels import loop_kernels, plan_kernels

    if short.d > 1:  # the d > 1 loop plans through a HorizonSolver: build one (compiles)
        from fptmpc.engine.closed_loop_vec import VectorPlanner

        planner = VectorPlanner(short)
        return [planner.solver._sk]
    inp = loop_inputs(short)
    mod = plan_kernels(inp.gen.derivs, *kernel_variant_of(short))
    n3 = 3 * (short.N - 2)
    lk = None
    if inp.scalars.want_eig:  # first eig(JᵀJ), which shares evaluate with the solver; the
        # loop part meanwhile compiles the linear-algebra kernels solve_box calls
        lk = loop_kernels(inp.gen.derivs, inp.approx.derivs, inp.exact.derivs,
                          *kernel_variant_of(short))
        _compile(lk.jtj_spectrum_into, _jtj_args(inp, n3))
    mem = int(inp.solver_opts[sk.O_MEMORY])
    K = inp.out.grad_norm.shape[1]
    # the types _loop passes to solve_box, its one entry point (fptmpc.engine.loop_kernels:
    # ``boxed`` a runtime bool, so this entry is the one it uses)
    args = (int(inp.scalars.method), np.empty(n3), 0.0, 0.0, inp.xn_h[0], inp.cost_params,
            inp.gen.theta, 0.0, inp.solver_opts, np.empty(K),
            np.empty((sk.N_WORK + 2 * mem, n3)), np.zeros((sk.N_BANDS, 9, n3)),
            np.empty((mem, mem + 1)), np.empty(sk.N_INFO), np.empty(n3), np.empty(n3), True,
            np.empty(n3))
    _compile(mod.solve_box, args)
    return [mod] + ([lk] if lk is not None else [])


def _loop_part(short: ScenarioConfig) -> list:
    from fptmpc.engine import linalg, loop_common
    from fptmpc.engine.closed_loop import kernel_variant_of, loop_inputs
    from fptmpc.engine.kernels import loop_kernels, plan_kernels
    from fptmpc.engine.loop_noise import EXT_STATE_SIZE

    inp = loop_inputs(short)
    lk = loop_kernels(inp.gen.derivs, inp.approx.derivs, inp.exact.derivs,
                      *kernel_variant_of(short))
    mod = plan_kernels(inp.gen.derivs, *kernel_variant_of(short))
    r = inp.out
    N, n = short.N, short.N - 2
    n3 = 3 * n
    sc = inp.scalars
    z, vec = np.empty(n3), np.empty(N)
    # first, the plant-independent kernels the solver part's solve_box calls: that part
    # compiles eig(JᵀJ) first (when the scenario records it) and then loads these from the
    # disk cache, so evaluate is compiled once and the two parts take about equal times
    band, v = np.empty((9, n3)), np.empty(n3)
    if sc.want_eig:
        _compile(linalg.band_matvec, (band, v, v))
        _compile(linalg.band_matvec2, (band, v, v, v, v))
        _compile(linalg.power_steps, (band, v, v, 2))
        _compile(linalg.power_lambda_max, (band, v, v, 2, True))
    _compile(linalg.band_ldlt, (band, 0.0, 0.0, band, 0.0))
    _compile(mod.observed_contraction, (np.empty(3), 0))
    # the types run_loop and _loop pass (fptmpc.engine.loop_kernels)
    _compile(lk.track_plan_signals, (vec, r.u_plan[0], sc.n_int, sc.spi, sc.dt_h,
                                     sc.accel_mode, inp.gen.theta, 0, sc.n_steps,
                                     np.zeros(EXT_STATE_SIZE), inp.params, inp.approx.theta,
                                     inp.exact.theta, sc.bound, r.x_optimized, r.x_realized,
                                     r.v_realized, r.acc_desired, r.acc_deformed,
                                     r.force_requested, r.acc_realized, r.force,
                                     inp.signals))
    _compile(lk.constraints, (z, 0.0, 0.0, inp.xn_h[0], inp.gen.theta, 0.0, np.empty(n)))
    _compile(loop_common.loop_metrics, (r.x_realized, r.x_optimized, r.x_nominal, r.force,
                                        r.force_requested, r.grad_norm,
                                        r.constraint_residual,
                                        np.empty(loop_common.N_METRICS)))
    _compile(loop_common.shift_iterate_into, (z, sc.n_int, z))
    _compile(loop_common.finite_all, (z,))
    return [lk, mod, linalg, loop_common]


def _scenario_part(short: ScenarioConfig) -> list:
    from fptmpc.engine.closed_loop import kernel_variant_of, loop_inputs, run_scenario

    run_scenario(short)  # never raises: a failing scenario records its reason when it runs
    if short.d > 1:
        from fptmpc.engine.closed_loop_vec import _TRACK

        return list(_TRACK.values())
    if short.solver.method == "ipopt":
        return []
    from fptmpc.engine.kernels import loop_kernels

    inp = loop_inputs(short)
    return [loop_kernels(inp.gen.derivs, inp.approx.derivs, inp.exact.derivs,
                         *kernel_variant_of(short))]


def compile_part(cfg: ScenarioConfig, part: str,
                 notify: Callable[[str], None] | None = None) -> PartReport:
    """Compile (or load from the on-disk cache) one part ("solver", "loop", "scenario") of
    ``cfg``'s kernel set in this process; ``notify`` gets the heartbeat of :func:`alive`.
    Never raises for the scenario's own failures (a plant whose kernels cannot be built):
    the report's ``error`` names it, and the scenario records it when it runs."""
    import os

    fn = {"solver": _solver_part, "loop": _loop_part, "scenario": _scenario_part}[part]
    label = f"{part} kernels ({describe(cfg)})"
    t0 = time.perf_counter()
    error = ""
    with alive(f"compiling {label}", notify):
        try:
            modules = fn(short_config(cfg))
        except Exception as exc:  # noqa: BLE001 - the scenario's run says why, in its row
            modules, error = [], f"{type(exc).__name__}: {exc}"
    hits, misses = _stats(modules)
    return PartReport(part, describe(cfg), time.perf_counter() - t0, misses, hits,
                      os.getpid(), error)
