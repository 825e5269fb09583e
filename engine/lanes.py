"""Scenarios in SIMD lanes: L closed loops of one shape in one compiled kernel.

:func:`lane_key` says whether a scenario can run in lanes and with which others (same
key); :func:`run_lane_group` runs up to :func:`lane_count` such scenarios at once
(fptmpc.engine.lanes_kernels.run_lanes: every horizon's fpt solve advances the L
horizons in lockstep in packed SIMD instructions, the rest per lane with the scalar
kernels).  Each lane's result equals ``run_scenario(cfg)`` bit for bit (``wall_time_s``
aside: a lane group's wall time is shared equally by its scenarios);
fptmpc.engine.batch.run_scenarios is the caller.

Lane-covered fields (:data:`LANE_FIELDS`) may differ between the lanes of a group; the
shape fields (:data:`SHAPE_FIELDS`) and the plants' kinds and expressions must agree
(they are the group key); every other field must equal its declared default, else the
scenario runs alone through ``run_scenario`` — so fields added later never enter a lane
unnoticed.  Where lanes run is :func:`lanes_mode`'s choice (``FPTMPC_LANES``; by default
where their kernels are already compiled, so no run waits for their compile).
"""

from __future__ import annotations

import contextlib
import fnmatch
import os
import time
from collections.abc import Iterator, Sequence
from types import ModuleType
from typing import Any

import numpy as np

from fptmpc.engine import codegen
from fptmpc.engine.config import ScenarioConfig, config_to_flat

__all__ = ["LANES_COMPILE_MIN", "LANE_FIELDS", "SHAPE_FIELDS", "compile_lanes", "lane_count",
           "lane_key", "lanes_enabled", "lanes_mode", "lanes_module", "lanes_ready",
           "run_lane_group", "solve_lanes", "slp_vectorize"]

#: fields that may take any value and differ between the lanes of one group
LANE_FIELDS: tuple[str, ...] = (
    "name",
    "exact.params.*", "approximate.params.*", "generator.params.*",
    "exact.integrator", "exact.u_min", "exact.u_max",
    "cost.kind", "cost.A_x", "cost.alpha_x", "cost.B_x", "cost.A_u", "cost.alpha_u",
    "cost.B_u", "cost.M", "cost.w", "cost.B_terminal",
    "solver.tol", "solver.phi", "solver.phi_gain", "solver.A_opt", "solver.kappa",
    "solver.u_ini", "solver.warm_start",
    "controller.Lambda", "controller.A", "controller.phi", "controller.phi_gain",
    "controller.deform_from_step", "controller.adaptive", "controller.accel_source",
    "nominal.*",
    "q0", "v0", "bound_x",
)
#: fields that may take any value but must agree within a group (with the plants'
#: kinds, expressions, units and names: fptmpc.engine.closed_loop.kernel_key)
SHAPE_FIELDS: tuple[str, ...] = (
    "exact.kind", "approximate.kind", "generator.kind",
    "exact.f", "approximate.f", "generator.f",
    "exact.units.*", "approximate.units.*", "generator.units.*",
    "exact.coords", "approximate.coords", "generator.coords",
    "exact.inputs", "approximate.inputs", "generator.inputs",
    "solver.method", "solver.iterations", "solver.A_opt_mode",
    "dt", "dt_h", "T", "N", "chaining", "eigenvalues",
)
_EIG_DENSE_MAX = 240  # as closed_loop: larger horizons record eigenvalues from Python
_DEFAULTS: list[dict[str, Any]] = []
_MODULES: dict[tuple, ModuleType | None] = {}
_KINDS: dict[str, str] = {}  # flat path -> 'shape', 'lane' or 'other' (fnmatch once)


#: scenarios of one lane key from which a study compiles the lanes kernels (``auto``
#: mode): at L = 8 they cost about 48 s of CPU to compile and save about 8.7 ms per
#: paper-size scenario (benchmarks/RESULTS.md, "Scenarios in SIMD lanes"), so below some
#: 5,500 scenarios the compile costs more than it saves
LANES_COMPILE_MIN = 6000
#: seconds between two looks at the disk cache for a key's lanes kernels (``auto``)
_READY_RECHECK_S = 5.0
_READY: dict[tuple, tuple[bool, float]] = {}


def lanes_mode() -> str:
    """``FPTMPC_LANES``: "on" (2, 4, 8, on, yes, true, 1: lanes wherever shapes agree,
    compiled on first use), "off" (0, off, no, false) or "auto" (unset: lanes where their
    kernels are compiled in this process or found in the on-disk cache; a study of at least
    :data:`LANES_COMPILE_MIN` scenarios of one shape compiles them in the background,
    fptmpc.studies.runner).  "off" wherever numba uses Intel's SVML (its vector tanh and
    pow are not libm's, so packed lanes could differ from the scalar kernels)."""
    from numba.core import config

    if config.USING_SVML:
        return "off"
    value = os.environ.get("FPTMPC_LANES", "").strip().lower()
    if value in ("1", "2", "4", "8", "on", "yes", "true"):
        return "on"
    if value in ("0", "off", "no", "false"):
        return "off"
    return "auto"


def lanes_enabled() -> bool:
    """True unless lanes are off (:func:`lanes_mode`)."""
    return lanes_mode() != "off"


def lanes_ready(key: tuple, cfg: ScenarioConfig, lanes: int) -> bool:
    """True if the lanes kernels of ``cfg``'s plants (lane key ``key``) are compiled in this
    process or in the on-disk cache, so a lane group costs no compile; looks at the disk at
    most every :data:`_READY_RECHECK_S` seconds per key (a study's background compile may
    put them there meanwhile)."""
    memo = (key, lanes)
    now = time.monotonic()
    seen = _READY.get(memo)
    if seen is not None and (seen[0] or now - seen[1] < _READY_RECHECK_S):
        return seen[0]
    ready = False
    try:
        from fptmpc.engine.closed_loop import loop_inputs

        inp = loop_inputs(cfg)
        mod = lanes_module(inp.gen.derivs, inp.approx.derivs, inp.exact.derivs, lanes)
        if mod is not None:
            run = mod.run_lanes
            ready = bool(run.overloads) or bool(run._cache._cache_file._load_index())
    except Exception:  # noqa: BLE001 - no lanes for this key: its scenarios run alone
        ready = False
    _READY[memo] = (ready, now)
    return ready


def compile_lanes(cfg: ScenarioConfig, lanes: int | None = None) -> float:
    """Compile (or load) the lanes kernels of ``cfg``'s shape in this process, into the
    on-disk cache, by running a two-horizon lane group; seconds it took (0.0 if ``cfg``
    cannot run in lanes)."""
    from fptmpc.engine.config import config_replace

    if lane_key(cfg) is None:
        return 0.0
    t0 = time.perf_counter()
    short = config_replace(cfg, {"T": min(cfg.T, 2 * cfg.dt_h * (
        1 if cfg.chaining == "first-interval" else cfg.N - 2))})
    run_lane_group([short, short], lanes or lane_count())
    return time.perf_counter() - t0


def lane_count() -> int:
    """Lanes per group L: ``FPTMPC_LANES`` if it is 2, 4 or 8, else the machine's choice
    (:func:`_machine_lanes`)."""
    value = os.environ.get("FPTMPC_LANES", "").strip()
    if value in ("2", "4", "8"):
        return int(value)
    return _machine_lanes()


def _machine_lanes() -> int:
    """8, two AVX2 registers of doubles per operation: on the development machine (Zen 2)
    the paper presets ran 1.65x the scalar scenarios per core at L = 8 and 1.52x at L = 4,
    for 48 s of CPU to compile against 29 s (benchmarks/RESULTS.md, "Scenarios in SIMD
    lanes")."""
    return 8


def _matches(path: str, patterns: Sequence[str]) -> bool:
    return any(fnmatch.fnmatchcase(path, p) for p in patterns)


def _defaults() -> dict[str, Any]:
    if not _DEFAULTS:
        _DEFAULTS.append(config_to_flat(ScenarioConfig()))
    return _DEFAULTS[0]


def _same(a: Any, b: Any) -> bool:
    try:
        return bool(a == b) and type(a) is type(b) or (
            isinstance(a, float) and isinstance(b, float) and a == b)
    except Exception:  # noqa: BLE001 - e.g. arrays: not a default we can compare
        return False


def lane_key(cfg: ScenarioConfig) -> tuple | None:
    """The group key of ``cfg`` (scenarios with equal keys may share a lane group), or
    None when it must run alone: another solver method than fpt, a plant with d > 1
    coordinates, the certificate, eigenvalues of large horizons, or any field outside
    :data:`LANE_FIELDS` and :data:`SHAPE_FIELDS` that is not at its declared default."""
    try:
        if not isinstance(cfg, ScenarioConfig) or cfg.d != 1:
            return None
        if cfg.solver.method != "fpt":
            return None
        if cfg.eigenvalues and 3 * (cfg.N - 2) > _EIG_DENSE_MAX:
            return None
        flat = config_to_flat(cfg)
    except Exception:  # noqa: BLE001 - run_scenario reports what is wrong
        return None
    defaults = _defaults()
    key = []
    for path, value in flat.items():
        kind = _KINDS.get(path)
        if kind is None:
            kind = _KINDS[path] = ("shape" if _matches(path, SHAPE_FIELDS) else
                                   "lane" if _matches(path, LANE_FIELDS) else "other")
        if kind == "shape":
            key.append((path, repr(value)))
        elif kind == "other" and (path not in defaults or not _same(value, defaults[path])):
            return None
    return tuple(key)


@contextlib.contextmanager
def slp_vectorize() -> Iterator[None]:
    """numba's SLP vectorizer on while the lanes kernels compile (it packs the unrolled
    lane blocks; it never reorders floating-point operations).  Other kernels compiled
    meanwhile get the same pass, which changes no bit of theirs either."""
    from numba.core import config

    old = config.SLP_VECTORIZE
    config.SLP_VECTORIZE = 1
    try:
        yield
    finally:
        config.SLP_VECTORIZE = old


def lanes_module(gen_derivs: Any, approx_derivs: Any, exact_derivs: Any,
                 lanes: int) -> ModuleType | None:
    """The lanes kernels (fptmpc.engine.lanes_kernels) of a triple of plants, unrolled for
    ``lanes`` lanes and cached on disk; None when a plant's derivs cannot be imported by
    name (those scenarios run alone)."""
    from fptmpc.engine import kernels
    from fptmpc.engine.lane_expand import expand_lanes

    memo = (gen_derivs, approx_derivs, exact_derivs, lanes)
    if memo in _MODULES:
        return _MODULES[memo]
    refs = [kernels.plant_binding(d) for d in (gen_derivs, approx_derivs, exact_derivs)]
    # the loop module of the lanes' own scenarios (method fpt, no certificate, no bounds,
    # noise or mpc-hold: lane_key admits those fields only at their defaults)
    lk = kernels.loop_kernels(gen_derivs, approx_derivs, exact_derivs, ("fpt",), False, ())
    module = None
    if all(r is not None for r in refs) and not lk.__name__.startswith("fptmpc_lk_mem"):
        key = (f"engine {kernels.engine_source_hash()}; lanes {lanes}; plants "
               + "; ".join(f"{r[0]} {r[1]}" for r in refs))
        binding = "\n".join([
            f"from {lk.__name__} import constraints, jtj_spectrum_into, track_plan",
            kernels._import_line(refs[0][0], "derivs"),
            f"L = {int(lanes)}",
        ])
        text = kernels._bind(kernels._template("lanes_kernels"),
                             f"# key {key}\n{binding}\nCACHE = True")
        text = expand_lanes(text, lanes)
        module = codegen.load_module(f"fptmpc_lanes_{codegen.source_hash(text)}", text)
    _MODULES[memo] = module
    return module


# ----------------------------------------------------------------------------- horizons


def solve_lanes(problems: Sequence[Any], iterations: int = 100, A_opt: float | str = "safe",
                tol: float = 0.0, phi: str = "tanh", phi_gain: float = 2.0,
                kappa: float = 1.0, u_ini: float = 10.0,
                z0: Sequence[np.ndarray] | None = None, lanes: int | None = None,
                module: ModuleType | None = None) -> list[dict[str, Any]]:
    """The fpt solve of L horizon problems (fptmpc.engine.horizon.HorizonProblem, one plant
    class, one N; L = len(problems)) in lockstep: per problem a dict with z (3n,),
    grad_norm (iterations+1,), status, iterations, A_opt — each equal to the scalar
    ``solver_kernels.solve`` of that problem bit for bit.  Options as HorizonSolver's
    (the same for every lane); ``z0`` start iterates (default: the paper's start)."""
    from fptmpc.engine import lanes_kernels as lk_template  # noqa: F401 (layout names)
    from fptmpc.engine.phi import PHI_KINDS, phi_fixed_point

    L = len(problems) if lanes is None else lanes
    if len(problems) != L:
        raise ValueError(f"problems: expected {L} horizon problems, got {len(problems)}")
    p0 = problems[0]
    n = p0.n
    if any(p.n != n for p in problems):
        raise ValueError("problems: every horizon must have the same N")
    derivs = type(p0.model).derivs
    mod = module or lanes_module(derivs, derivs, derivs, L)
    if mod is None:
        raise ValueError("problems: the plant's derivs is not importable by name")
    n3 = 3 * n
    z = np.empty((n3, L))
    for j, p in enumerate(problems):
        z[:, j] = p.initial_guess(u_ini) if z0 is None else z0[j]
    xs = np.zeros((n + 2, L))
    xs[0] = [p.x1 for p in problems]
    xs[1] = [p.x2 for p in problems]
    xn = np.ascontiguousarray(np.stack([p.x_nominal for p in problems], axis=1))
    cp = np.ascontiguousarray(np.stack([p._cp for p in problems], axis=1))
    th = np.ascontiguousarray(np.stack([p._th for p in problems], axis=1))
    dt = np.array([p.dt for p in problems], dtype=np.float64)
    xi, dphi = phi_fixed_point(phi, phi_gain)
    full = np.full
    safe = isinstance(A_opt, str)
    K = iterations + 1
    ws, wb, wl, hist = mod.lane_workspace(n3, K)
    status = np.zeros(L, dtype=np.int64)
    its = np.zeros(L, dtype=np.int64)
    A_out = np.zeros(L)
    err = np.zeros(1, dtype=np.int64)
    with slp_vectorize():
        mod.lane_fpt(z, xs, xn, cp, th, dt, iterations, full(L, float(tol)),
                     full(L, PHI_KINDS[phi], dtype=np.int64), full(L, float(phi_gain)),
                     full(L, xi), full(L, 1.0 if safe else float(A_opt)),
                     full(L, float(kappa)), full(L, dphi), safe, np.ones(L, dtype=np.bool_),
                     hist, status, its, A_out, ws, wb, wl, err)
    if err[0]:
        raise ZeroDivisionError("division by zero in a lane (the scalar solver raises here)")
    return [dict(z=z[:, j].copy(), grad_norm=hist[:, j].copy(), status=int(status[j]),
                 iterations=int(its[j]), A_opt=float(A_out[j])) for j in range(L)]


# ----------------------------------------------------------------------------- scenarios


def run_lane_group(configs: Sequence[ScenarioConfig], lanes: int | None = None) -> list:
    """Results of 2..L scenarios of one :func:`lane_key` run in one lane group (fewer than
    L are padded with copies of the first, whose results are dropped), each equal to
    ``run_scenario(cfg)`` bit for bit but for ``wall_time_s``, the group's wall time
    divided by ``len(configs)``.  Raises (the caller then runs them alone) if the group
    cannot run in lanes."""
    from fptmpc.engine.closed_loop import _outcome, loop_inputs
    from fptmpc.engine.kernels import loop_kernels  # noqa: F401 (imported by lanes_module)
    from fptmpc.engine.loop_common import N_METRICS
    from fptmpc.engine.result import METRIC_NAMES, ScenarioResult
    from fptmpc.engine.solver_kernels import (
        O_A_OPT,
        O_DPHI,
        O_GAIN,
        O_KAPPA,
        O_PHI_KIND,
        O_TOL,
        O_U_INI,
        O_XI,
    )

    t0 = time.perf_counter()
    L = lanes or lane_count()
    m = len(configs)
    if not 1 <= m <= L:
        raise ValueError(f"configs: a lane group takes 1..{L} scenarios, got {m}")
    inputs = [loop_inputs(cfg) for cfg in configs]
    inputs += [loop_inputs(configs[0]) for _ in range(L - m)]
    first = inputs[0]
    mod = lanes_module(first.gen.derivs, first.approx.derivs, first.exact.derivs, L)
    if mod is None:
        raise ValueError("plants: a derivs is not importable by name; no lanes")
    shapes = {(i.xn_h.shape, i.arrays["grad_norm"].shape, i.gen.theta.shape,
               i.approx.theta.shape, i.exact.theta.shape, i.scalars.want_eig)
              for i in inputs}
    if len(shapes) != 1:
        raise ValueError("configs: the lanes' shapes differ")
    lo = mod
    lopts = np.empty((lo.N_LOPTS, L))
    for j, inp in enumerate(inputs):
        o = inp.solver_opts
        lopts[lo.LO_TOL, j] = o[O_TOL]
        lopts[lo.LO_A_OPT, j] = o[O_A_OPT]
        lopts[lo.LO_KAPPA, j] = o[O_KAPPA]
        lopts[lo.LO_DPHI, j] = o[O_DPHI]
        lopts[lo.LO_GAIN, j] = o[O_GAIN]
        lopts[lo.LO_XI, j] = o[O_XI]
        lopts[lo.LO_U_INI, j] = o[O_U_INI]
        lopts[lo.LO_PHI_KIND, j] = o[O_PHI_KIND]
    if len({bool(v > 0.0) for v in lopts[lo.LO_A_OPT]}) != 1:
        raise ValueError("configs: safe and fixed A_opt in one group")
    cps = np.ascontiguousarray(np.stack([i.cost_params for i in inputs]))
    cpl = np.ascontiguousarray(cps.T)
    g_ths = np.ascontiguousarray(np.stack([i.gen.theta for i in inputs]))
    a_ths = np.ascontiguousarray(np.stack([i.approx.theta for i in inputs]))
    e_ths = np.ascontiguousarray(np.stack([i.exact.theta for i in inputs]))
    params = np.ascontiguousarray(np.stack([i.params for i in inputs]))
    xn_hs = np.ascontiguousarray(np.stack([i.xn_h for i in inputs]))
    xnl = np.ascontiguousarray(np.moveaxis(xn_hs, 0, -1))
    metrics = np.empty((L, N_METRICS))
    infos = np.empty((L, 2))
    codes = np.empty(L, dtype=np.int64)
    err = np.zeros(1, dtype=np.int64)
    with slp_vectorize():
        mod.run_lanes(tuple(i.scalars for i in inputs), lopts, cpl, cps,
                      np.ascontiguousarray(g_ths.T), g_ths, a_ths, e_ths,
                      params, xnl, xn_hs, tuple(i.out for i in inputs), metrics, infos, codes,
                      err)
    if err[0]:
        raise ZeroDivisionError("division by zero in a lane (the scalar kernel raises here)")
    wall = (time.perf_counter() - t0) / m
    out = []
    for j in range(m):
        mvals = dict(zip(METRIC_NAMES[:-1], (float(v) for v in metrics[j]), strict=True))
        mvals["wall_time_s"] = wall
        status, reason, dstep = _outcome(inputs[j], int(codes[j]), int(infos[j, 0]), mvals)
        out.append(ScenarioResult(status=status, reason=reason, diverged_step=dstep,
                                  arrays=inputs[j].arrays, metrics=mvals))
    return out


