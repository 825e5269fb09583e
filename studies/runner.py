"""Run a study's pending scenarios on a dask.distributed cluster; the client writes results.

* Cluster: an embedded ``LocalCluster``, an external scheduler or this process
  (:func:`open_client`, from :mod:`fptmpc.studies.cluster`).
* Batches: several scenarios per task.  A scenario's cost is estimated from its size
  (horizons x solver iterations x unknowns, eigenvalues, steps: :func:`cost_units`);
  seconds per unit are measured from the finished scenarios, and batches are sized so one
  task computes for ``target_task_s`` (default 3 s: the scheduler's and the client's
  cost per task, ~5-7 ms each on the 2-core development machine, then stays under
  ~35 µs per 10 ms scenario; benchmarks/RESULTS.md, "Scale-out"), at most
  :data:`MAX_TASK_RESULT_BYTES` of raw results per task.
* Results are reduced and packed on the worker into batch blocks (one array per field,
  fptmpc/store/block.py); the client writes the blocks that arrived within
  ``write_every_s`` as one hyperslab per field and run of consecutive rows.
* A bounded window of tasks in flight (``as_completed(...).add``); ``retries=2`` for tasks
  that raise; on the embedded cluster the scheduler allows 5 worker deaths per task.  A
  batch that still errs (e.g. it keeps killing workers) is split into single scenarios,
  and a single scenario that errs is recorded as ``failed`` with the error.
* Each task carries the study's user-registered plant classes, active only while it
  runs, and the client's package fingerprint, which the worker checks.
* Kernels: compiled once per machine into the on-disk kernel cache (fptmpc.engine.kernels;
  ``fptmpc run`` fills it before the run with :func:`prepare_kernels`: the independent
  parts of each kernel set, fptmpc.engine.prepare, compile at the same time on the
  embedded cluster's workers).  Each worker loads (or, on another machine, compiles) the
  kernels of a kernel set in a warm-up run before timing its first scenario of that set; a
  compile longer than 2 s sends a heartbeat to the client (:data:`COMPILE_TOPIC`).
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import pickle
import sys
import time
from collections import deque
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from operator import attrgetter
from pathlib import Path
from typing import Any

import numpy as np
from distributed import Client, as_completed

from fptmpc.engine import registry
from fptmpc.engine.config import PLANT_ROLES, ScenarioConfig, config_replace
from fptmpc.engine.result import METRIC_NAMES, ScenarioResult, horizon_count, result_shapes
from fptmpc.store.block import Batch, pack_batch
from fptmpc.store.writer import StudyStore
from fptmpc.studies.cluster import (
    ClusterError,
    InProcess,
    WorkerVersionError,
    check_package,
    open_client,
    package_fingerprint,
    version_mismatch,
)
from fptmpc.studies.spec import ScenarioSpec, check_store_level, load_study

__all__ = ["open_client", "run_study", "run_study_file", "run_batch", "warm_up", "RunReport",
           "prepare_kernels", "COMPILE_TOPIC",
           "Progress", "InProcess", "cost_units", "estimate_seconds", "study_plants",
           "SECONDS_PER_UNIT", "RUN_START_S", "SCENARIO_OVERHEAD_S", "COMPILE_S", "calibrate"]

log = logging.getLogger("fptmpc")


# ---------------------------------------------------------------------- worker side


_WARMED: set[tuple] = set()


def _warm_key(cfg: ScenarioConfig) -> tuple:
    """Scenarios with one key share their compiled kernels (one per triple of plants)."""
    from fptmpc.engine.closed_loop import kernel_key

    return kernel_key(cfg)


def _default_run_fn() -> Callable[[ScenarioConfig], ScenarioResult]:
    from fptmpc.engine.closed_loop import run_scenario

    return run_scenario


def _guarded(fn: Callable[[ScenarioConfig], ScenarioResult],
             cfg: ScenarioConfig) -> ScenarioResult:
    try:
        return fn(cfg)
    except Exception as exc:  # noqa: BLE001 - a scenario never takes the batch down
        arrays = {k: np.full(s, np.nan) for k, s in result_shapes(cfg).items()}
        metrics = {m: math.nan for m in METRIC_NAMES}
        return ScenarioResult("failed", f"{type(exc).__name__}: {exc}", -1, arrays, metrics)


#: the Dask event topic of the workers' compile heartbeats (fptmpc.engine.prepare.alive)
COMPILE_TOPIC = "fptmpc-compile"
#: seconds between two of the client's lines of the workers' compile heartbeats
COMPILE_LINE_S = 5.0


def _worker_notify() -> Callable[[str], None] | None:
    """In a Dask worker: a function that sends a text to the client (the event topic
    :data:`COMPILE_TOPIC`, thread-safe); elsewhere None."""
    try:
        from distributed import get_worker

        worker = get_worker()
    except (ImportError, ValueError):
        return None
    name = worker.name

    def send(text: str) -> None:
        worker.loop.add_callback(worker.log_event, COMPILE_TOPIC, f"{text} (worker {name})")

    return send


def _ensure_warm(cfg: ScenarioConfig, fn: Callable[[ScenarioConfig], ScenarioResult]) -> float:
    """Run a two-horizon copy of ``cfg`` the first time this process sees its kind of
    scenario, so numba compiles outside timed runs (a compile longer than 2 s is said to
    the client, fptmpc.engine.prepare.alive); returns the seconds it took."""
    from fptmpc.engine.prepare import alive, describe

    key = _warm_key(cfg)
    if key in _WARMED:
        return 0.0
    t0 = time.perf_counter()
    short = min(cfg.T, 2 * cfg.dt_h * (1 if cfg.chaining == "first-interval" else cfg.N - 2))
    try:
        warm_cfg = config_replace(cfg, {"T": short})
    except ValueError:  # e.g. a plant kind this process does not know: the scenario's own
        return 0.0      # run records the reason; a warm-up never takes the batch down
    with alive(f"compiling or loading kernels ({describe(cfg)})", _worker_notify()):
        _guarded(fn, warm_cfg)
        from fptmpc.engine import lanes

        if _lanes_for(fn) and lanes.lanes_mode() == "on":  # these plants' lanes kernels too
            from fptmpc.engine.batch import run_scenarios

            if lanes.lane_key(warm_cfg) is not None:
                run_scenarios([warm_cfg, warm_cfg])
    _WARMED.add(key)
    return time.perf_counter() - t0


def _lanes_for(fn: Callable[[ScenarioConfig], ScenarioResult]) -> bool:
    """Whether a batch run by ``fn`` goes through :func:`fptmpc.engine.batch.run_scenarios`
    (lane groups where lanes are on): ``fn`` is the engine's run_scenario (a custom run
    function runs scenario by scenario)."""
    from fptmpc.engine.closed_loop import run_scenario

    return fn is run_scenario


def _compile_lanes_task(cfg: ScenarioConfig, plants: Mapping[str, type] | None,
                        notify: Callable[[str], None] | None = None) -> float:
    """Dask task: compile the lanes kernels of ``cfg``'s shape into the on-disk cache
    (fptmpc.engine.lanes.compile_lanes); the workers' batches take them up as soon as they
    are there.  A compile longer than 2 s says so every 5 s (to the client from a worker,
    else through ``notify``).  Never raises: without them the scenarios run alone, bit for
    bit the same."""
    from fptmpc.engine.lanes import compile_lanes
    from fptmpc.engine.prepare import alive

    label = "compiling lanes kernels (the study's scenarios meanwhile run without lanes)"
    try:
        with registry.scope(plants), alive(label, _worker_notify() or notify):
            return compile_lanes(cfg)
    except Exception:  # noqa: BLE001 - lanes are an optimisation only
        return 0.0


def start_lanes_compile(scenarios: list[ScenarioSpec], pending: list[int],
                        client: Client | InProcess, plants: Mapping[str, type] | None,
                        sample: int = 256, notify: Callable[[str], None] | None = None
                        ) -> ScenarioConfig | None:
    """In the default lanes mode ("auto", fptmpc.engine.lanes.lanes_mode): when about
    :data:`fptmpc.engine.lanes.LANES_COMPILE_MIN` or more of the pending scenarios share one
    lane shape (estimated from up to ``sample`` of them spread over the study) and that
    shape's lanes kernels are not compiled yet, compile them while the study runs: one
    task on a cluster (its batches switch to lanes when the kernels are on disk), or here,
    before the run, in this process.  Returns the scenario whose shape is compiled, or
    None."""
    from fptmpc.engine import lanes

    if not pending or lanes.lanes_mode() != "auto":
        return None
    step = max(1, len(pending) // sample)
    picked = pending[::step][:sample]
    counts: dict[tuple, list[int]] = {}
    with registry.scope(plants):
        for i in picked:
            key = lanes.lane_key(scenarios[i].config)
            if key is not None:
                counts.setdefault(key, []).append(i)
        if not counts:
            return None
        key, idxs = max(counts.items(), key=lambda kv: len(kv[1]))
        if len(idxs) / len(picked) * len(pending) < lanes.LANES_COMPILE_MIN:
            return None
        cfg = scenarios[idxs[0]].config
        if lanes.lanes_ready(key, cfg, lanes.lane_count()):
            return None
        if isinstance(client, InProcess):  # ``notify`` hears a compile over 2 s
            _compile_lanes_task(cfg, None, notify)
            return cfg
    from distributed import fire_and_forget

    fire_and_forget(client.submit(_compile_lanes_task, cfg, plants, pure=False,
                                  priority=10))
    return cfg


def _execute(items: list[tuple[int, ScenarioConfig]],
             fn: Callable[[ScenarioConfig], ScenarioResult]
             ) -> list[tuple[int, ScenarioResult, float]]:
    """Run a batch's ``(index, cfg)`` items; rows ``(index, result, wall_time_s)`` in their
    order.  With the engine's run_scenario the whole batch goes through
    :func:`fptmpc.engine.batch.run_scenarios` (scenarios of one shape in SIMD lanes, bit
    for bit as alone), and a row's wall time is its result's ``wall_time_s``: a lane group's
    wall time divided equally among its scenarios.  Otherwise each item runs alone under
    ``fn``, timed around the call."""
    if _lanes_for(fn):
        from fptmpc.engine.batch import run_scenarios

        try:
            results = run_scenarios([cfg for _, cfg in items])
        except Exception:  # noqa: BLE001 - never expected; the items then run one by one
            results = None
        if results is not None:
            return [(idx, res, float(res.metrics.get("wall_time_s", math.nan)))
                    for (idx, _), res in zip(items, results, strict=True)]
    rows = []
    for idx, cfg in items:
        t0 = time.perf_counter()
        res = _guarded(fn, cfg)
        wall = time.perf_counter() - t0
        rows.append((idx, res, wall))
    return rows


def run_batch(items: list[tuple[int, ScenarioConfig]] | bytes,
              run_fn: Callable[[ScenarioConfig], ScenarioResult] | None = None,
              plants: Mapping[str, type] | None = None, expected: str | None = None,
              store: Any = None,
              ) -> tuple[list[tuple[int, ScenarioResult, float]] | Batch, float, int]:
    """Dask task: run ``(index, cfg)`` items; returns ``(rows or batch, warmup_s, pid)``.

    ``items`` may come pickled (bytes, :func:`_pack_items`).
    ``plants`` is the study's :func:`fptmpc.engine.registry.snapshot` of user-registered
    plant kinds: visible only while this task runs (nothing a study registers outlives
    it in a worker).  ``expected`` is the client's :func:`package_fingerprint`; a worker
    running another fptmpc refuses with :class:`WorkerVersionError`.  The first time a
    worker sees a kind of scenario it runs a two-horizon copy first so that numba
    compiles outside the timed runs (``warmup_s``).  ``store`` (the file's StoreOptions):
    the results are reduced here to what the file keeps at its level and packed into a
    :class:`fptmpc.store.block.Batch` of contiguous arrays, one per field
    (:func:`fptmpc.store.block.pack_batch`), so only that crosses the network (≈ 25 kB
    instead of ≈ 900 kB for a 10 s scenario at the summary level) and the client writes
    it without per-scenario work.  Without ``store`` the rows ``(index, result,
    wall_time_s)`` come back as they are.
    """
    check_package(expected)
    fn = run_fn or _default_run_fn()
    with registry.scope(plants):
        if isinstance(items, bytes):  # pickled by the client (see _pack_items)
            items = pickle.loads(items)
        warm = sum(_ensure_warm(cfg, fn) for _, cfg in items)
        rows = _execute(items, fn)
        if store is None:
            return rows, warm, os.getpid()
        return pack_batch(rows, dict(items), store), warm, os.getpid()


def _warm_only(configs: list[ScenarioConfig],
               run_fn: Callable[[ScenarioConfig], ScenarioResult] | None = None,
               plants: Mapping[str, type] | None = None) -> float:
    fn = run_fn or _default_run_fn()
    with registry.scope(plants):
        return sum(_ensure_warm(cfg, fn) for cfg in configs)


def warm_up(client: Client, scenarios: list[ScenarioSpec],
            run_fn: Callable[[ScenarioConfig], ScenarioResult] | None = None
            ) -> dict[str, float]:
    """Compile the kernels every kind of scenario in ``scenarios`` needs on every current
    worker (one pinned task per worker); returns seconds per worker address.  Optional:
    :func:`run_batch` warms up by itself; this just moves the cost before a timed run."""
    kinds: dict[tuple, ScenarioConfig] = {}
    for s in scenarios:
        kinds.setdefault(_warm_key(s.config), s.config)
    plants = study_plants(scenarios)
    futs = {addr: client.submit(_warm_only, list(kinds.values()), run_fn, plants,
                                workers=[addr], allow_other_workers=False, pure=False)
            for addr in client.nthreads()}
    return {addr: f.result() for addr, f in futs.items()}


def _compile_part_task(cfg: ScenarioConfig, part: str, plants: Mapping[str, type] | None,
                       *after: Any) -> Any:
    """Dask task: one part of a kernel set (fptmpc.engine.prepare.compile_part), after the
    tasks ``after`` (the parts it loads from the cache); heartbeats go to the client."""
    from fptmpc.engine.prepare import compile_part

    with registry.scope(plants):
        return compile_part(cfg, part, _worker_notify())


def prepare_kernels(client: Client | InProcess, configs: list[ScenarioConfig],
                    notify: Callable[[str], None] | None = None,
                    plants: Mapping[str, type] | None = None) -> Any:
    """Compile (or load) the kernel sets of ``configs`` before a run: on a cluster the
    independent parts of every set (fptmpc.engine.prepare) run as tasks at the same time
    on the workers, each set's scenario part after its own parts (a set already in the
    on-disk cache is left to the workers' warm-ups, which load it); in this process
    (:class:`InProcess`) one after another.  ``notify`` hears what compiles for longer than
    2 s (a worker's heartbeat, forwarded) and is the caller's line printer.  Returns a
    :class:`fptmpc.engine.closed_loop.KernelReport`; raises the ValueError of a plant whose
    kernels cannot be generated."""
    from fptmpc.engine.closed_loop import KernelReport, compile_kernels
    from fptmpc.engine.prepare import is_cached, kernel_groups, parts_of

    if isinstance(client, InProcess):
        with registry.scope(plants):
            return compile_kernels(configs, notify)
    t0 = time.perf_counter()
    with registry.scope(plants):  # cached sets: each worker's warm-up loads them in the run
        groups = [cfg for cfg in kernel_groups(configs) if not is_cached(cfg)]
    if not groups:
        return KernelReport(time.perf_counter() - t0, 0, 0, [])
    handler = None
    if notify is not None:
        latest: dict[str, str] = {}
        said = [0.0]

        def handler(event: Any) -> None:  # one line for all workers, at most every 5 s
            text = str(event[1])
            latest[text.rsplit(" (worker ", 1)[-1]] = text
            now = time.monotonic()
            if now - said[0] >= COMPILE_LINE_S or len(latest) == 1 and said[0] == 0.0:
                said[0] = now
                notify("; ".join(latest.values()))
                latest.clear()

        client.subscribe_topic(COMPILE_TOPIC, handler)
    try:
        futures = []
        for cfg in groups:
            deps = [client.submit(_compile_part_task, cfg, part, plants, pure=False)
                    for part in parts_of(cfg)]
            futures += deps
            futures.append(client.submit(_compile_part_task, cfg, "scenario", plants, *deps,
                                         pure=False))
        parts = client.gather(futures)
    finally:
        if handler is not None:
            client.unsubscribe_topic(COMPILE_TOPIC)
    return KernelReport(time.perf_counter() - t0, sum(p.compiled for p in parts),
                        sum(p.loaded for p in parts), parts)


# ---------------------------------------------------------------------- client side


#: seconds per cost unit (:func:`cost_units`) for run-time estimates before anything has
#: run: a warm 10 s paper scenario (534,000 units) took 20-44 ms in the one-kernel loop on
#: the 2-core development machine, from day to day; this is its typical speed.
#: ``fptmpc show --calibrate`` measures the machine at hand.
SECONDS_PER_UNIT = 6e-8
#: fixed cost [s] of an `fptmpc run` command beyond the scenarios' compute: Python and the
#: engine imports, the embedded cluster's start, every worker loading the cached kernels,
#: the file's creation and closing (benchmarks/bench_show.py, a 200-scenario study on the
#: 2-core development machine while other jobs loaded it; benchmarks/RESULTS.md, "Outputs
#: and `fptmpc show` estimates")
RUN_START_S = 14.0
#: cost [s] per scenario beyond its compute on a worker: the task's transfer, the client's
#: write and progress bookkeeping (same measurement)
SCENARIO_OVERHEAD_S = 0.03
#: a cold compile [s] of one scenario kernel set (one per distinct triple of plants,
#: :func:`fptmpc.engine.closed_loop.kernel_key`): what `fptmpc run` prints as "compiled in
#: X s" on a machine with an empty kernel cache; later runs load the kernels in seconds
#: (same measurement; 36-152 s in four runs on the loaded 2-core machine)
COMPILE_S = 60.0
#: cost of one Newton iteration per unknown, in units (a banded factorisation, an inertia
#: count and a line search)
NEWTON_ITERATION_UNITS = 8
#: the other terms of :func:`cost_units`, fitted to one-core timings of 8-horizon and
#: 200-horizon scenarios (N = 6 ... 1000, every method) on the development machine
_UNITS_SCENARIO = 4000.0         # inputs, outputs, metrics (0.3 ms)
_UNITS_STEP = 6.5                # one plant + controller step
_UNITS_ITERATION_EXTRA = 6.0     # per fpt iteration, beyond one unit per unknown
_UNITS_START_PER_UNKNOWN = 5.0   # each horizon's 60 power steps (safe A_opt)
_UNITS_FPT_NEWTON = 4.5          # an fpt-newton iteration, in fpt iterations
_UNITS_FIXED_A = 0.55            # an fpt iteration with a fixed A_opt (no power steps)
_UNITS_IPOPT_HORIZON = 70000.0   # one CasADi/IPOPT horizon solve from Python (N = 6) ...
_UNITS_IPOPT_PER_UNKNOWN = 600.0  # ... and its growth with the horizon's unknowns


def _eigenvalue_units(n3: int) -> float:
    """Units of eig(JᵀJ) for ``n3`` unknowns: dense in the kernel up to 240 unknowns,
    banded (all eigenvalues) from Python beyond; both grow as n3²."""
    if n3 <= 240:
        return 0.8 * n3 * n3 + 350.0
    return 0.35 * n3 * n3 + 20000.0


def cost_units(cfg: ScenarioConfig) -> float:
    """Relative compute cost of one scenario (one unit: one fpt iteration per unknown).

    Per horizon: the solver's iterations (fpt-type: iterations x (unknowns + 6), plus the
    safe A_opt's start; about half that with a fixed A_opt; newton: up to 10 iterations x
    8 x unknowns; ipopt: a Python call per horizon) and, if recorded, the JᵀJ eigenvalues;
    plus every plant/controller step and a fixed cost per scenario.  Within about 2x of
    measured times on one machine; the seconds per unit differ between machines
    (``fptmpc show --calibrate``).  The run remembers it by the fields read here
    (:func:`_units`): a new field read here belongs in that key too.
    """
    H = horizon_count(cfg.n_steps, cfg.steps_per_interval, cfg.N, cfg.chaining)
    n3 = 3 * (cfg.N - 2)
    method = cfg.solver.method
    if method == "newton":
        per_horizon = min(cfg.solver.newton_max_iter, 10) * NEWTON_ITERATION_UNITS * n3
    elif method == "ipopt":
        per_horizon = _UNITS_IPOPT_HORIZON + _UNITS_IPOPT_PER_UNKNOWN * n3
    else:
        iteration = n3 + _UNITS_ITERATION_EXTRA
        start = _UNITS_START_PER_UNKNOWN * n3
        if method == "fpt-newton":
            iteration *= _UNITS_FPT_NEWTON
        elif cfg.solver.A_opt_mode == "fixed":  # no λ_max(JᵀJ) to track
            iteration *= _UNITS_FIXED_A
            start = 0.0
        per_horizon = cfg.solver.iterations * iteration + start
    if cfg.eigenvalues:
        per_horizon += _eigenvalue_units(n3)
    return float(_UNITS_SCENARIO + H * per_horizon + _UNITS_STEP * cfg.n_steps)


def estimate_seconds(configs: list[ScenarioConfig], n_workers: int = 1,
                     seconds_per_unit: float = SECONDS_PER_UNIT) -> float:
    """Compute time [s] of ``configs`` spread over ``n_workers`` (cost model, no overheads)."""
    return sum(cost_units(c) for c in configs) * seconds_per_unit / max(n_workers, 1)


def calibrate(cfg: ScenarioConfig, horizons: int = 20,
              run_fn: Callable[[ScenarioConfig], ScenarioResult] | None = None) -> float:
    """Seconds per cost unit on this machine: ``cfg`` shortened to about ``horizons``
    horizons, run once to compile, then the best of three timed runs (one core)."""
    fn = run_fn or _default_run_fn()
    span = cfg.dt_h * (1 if cfg.chaining == "first-interval" else cfg.N - 2)
    short = config_replace(cfg, {"T": min(cfg.T, horizons * span)})
    _ensure_warm(short, fn)
    best = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        _guarded(fn, short)
        best = min(best, time.perf_counter() - t0)
    return best / cost_units(short)


@dataclass
class RunReport:
    """What one :func:`run_study` call did (times in seconds).

    ``warmup_s`` is the kernel compile/warm-up time summed over the workers; it is kept
    out of ``compute_s`` and out of the progress rate.
    """

    total: int
    skipped: int
    ran: int = 0
    counts: dict[str, int] = field(default_factory=dict)
    wall_s: float = 0.0
    compute_s: float = 0.0
    warmup_s: float = 0.0
    write_s: float = 0.0
    n_tasks: int = 0
    retried_batches: int = 0
    batch_sizes: list[int] = field(default_factory=list)
    #: workers found running another fptmpc during the run (address -> message); they
    #: got no further tasks, their batches ran elsewhere
    excluded_workers: dict[str, str] = field(default_factory=dict)


#: largest raw results [bytes] a task holds on its worker before they are packed (its
#: scenarios' arrays at full resolution, all alive at once when a batch is run as one)
MAX_TASK_RESULT_BYTES = 256 << 20
#: most scenarios in one task
MAX_TASK_SCENARIOS = 20000


class _Sizer:
    """Batch sizes from measured seconds per cost unit (``target_s`` per task), at most
    :data:`MAX_TASK_SCENARIOS` and :data:`MAX_TASK_RESULT_BYTES` of raw results."""

    def __init__(self, target_s: float, fixed: int | None) -> None:
        self.target_s = target_s
        self.fixed = fixed
        self.units = 0.0
        self.secs = 0.0

    def observe(self, units: float, secs: float) -> None:
        self.units += units
        self.secs += secs

    def size(self, next_units: float, remaining: int, n_workers: int,
             result_bytes: int = 0) -> int:
        if self.fixed:
            return self.fixed
        if self.secs <= 0:
            return 1  # first tasks probe the speed
        per = self.secs / max(self.units, 1.0) * next_units
        k = max(1, int(self.target_s / max(per, 1e-6)))
        cap = min(MAX_TASK_SCENARIOS, MAX_TASK_RESULT_BYTES // max(result_bytes, 1))
        return max(1, min(k, cap, math.ceil(remaining / (2 * max(n_workers, 1)))))


def _result_bytes(cfg: ScenarioConfig) -> int:
    """Bytes of one scenario's raw result arrays (float64)."""
    return 8 * sum(math.prod(s) for s in result_shapes(cfg).values())


_COST_KEYS: dict[tuple, float] = {}
#: the fields cost_units reads, as plain attributes in one call (n_steps and
#: steps_per_interval follow from T, dt and dt_h)
_COST_KEY = attrgetter("T", "dt", "dt_h", "N", "chaining", "solver.method",
                       "solver.iterations", "solver.newton_max_iter", "solver.A_opt_mode",
                       "eigenvalues")


def _units(cfg: ScenarioConfig) -> float:
    """:func:`cost_units` of ``cfg``, remembered by the fields it reads (a study's
    scenarios share a few values, and the client computes this for every one)."""
    key = _COST_KEY(cfg)
    units = _COST_KEYS.get(key)
    if units is None:
        units = _COST_KEYS[key] = cost_units(cfg)
    return units


STATUSES = ("ok", "diverged", "failed")


#: shortest kernel warm-up [s] worth a mention (a warm on-disk cache loads in less)
WARMUP_SHOWN_S = 0.05


class Progress:
    """Progress of a run: a tqdm bar on a TTY, otherwise a line every ``every_s`` seconds.

    Counts ok / diverged / failed apart.  The rate clock starts when the first result
    arrives, so the workers' kernel compile (reported apart, as ``warm-up``) stays out of
    the rate and the ETA.  ``clock`` returns seconds (monotonic; injectable for tests).
    """

    def __init__(self, total: int, stream=None, every_s: float = 10.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.total, self.done = total, 0
        self.counts = dict.fromkeys(STATUSES, 0)
        self.warmup_s = 0.0
        self.stream = stream or sys.stderr
        self.every_s = every_s
        self.clock = clock
        self.t_first: float | None = None
        self.n_first = 0
        self.last = -math.inf
        self.bar = None
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def rate(self, now: float) -> float | None:
        """Scenarios per second since the first result (None before a second one)."""
        if self.t_first is None or now <= self.t_first or self.done == self.n_first:
            return None
        return (self.done - self.n_first) / (now - self.t_first)

    def eta(self, now: float) -> float:
        rate = self.rate(now)
        return (self.total - self.done) / rate if rate else math.inf

    def counts_text(self) -> str:
        return ", ".join(f"{s} {self.counts[s]}" for s in STATUSES)

    def line(self, now: float) -> str:
        rate = self.rate(now)
        rate_text = f"{rate:.2f} scenarios/s" if rate else "rate pending"
        warm = f"; warm-up {self.warmup_s:.1f} s (not in the rate)" \
            if self.warmup_s >= WARMUP_SHOWN_S else ""
        return (f"fptmpc: {self.done}/{self.total} done ({self.counts_text()}), {rate_text}, "
                f"ETA {_fmt(self.eta(now))}{warm}")

    def update(self, statuses: list[str], warmup_s: float = 0.0) -> None:
        """Record finished scenarios (their statuses) and the warm-up their task took."""
        counts: dict[str, int] = {}
        for s in statuses:
            counts[s] = counts.get(s, 0) + 1
        self.update_counts(counts, warmup_s)

    def update_counts(self, counts: Mapping[str, int], warmup_s: float = 0.0) -> None:
        """:meth:`update` from per-status counts of finished scenarios (one batch)."""
        now = self.clock()
        n = sum(counts.values())
        self.done += n
        for s, c in counts.items():
            self.counts[s] = self.counts.get(s, 0) + c
        self.warmup_s += warmup_s
        if self.t_first is None:
            self.t_first, self.n_first = now, self.done
        if self.tty:
            self._bar_update(n)
            return
        if now - self.last >= self.every_s or self.done == self.total:
            self.last = now
            self.stream.write(self.line(now) + "\n")
            self.stream.flush()

    def _bar_update(self, n: int) -> None:
        if self.bar is None:  # created at the first result: its rate starts there too
            from tqdm import tqdm

            self.bar = tqdm(total=self.total, initial=self.done, unit="scn",
                            file=self.stream, dynamic_ncols=True)
        else:
            self.bar.update(n)
        warm = f", warm-up {self.warmup_s:.1f} s" if self.warmup_s >= WARMUP_SHOWN_S else ""
        self.bar.set_postfix_str(self.counts_text() + warm, refresh=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _fmt(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    m, s = divmod(int(round(seconds)), 60)
    h, m = divmod(m, 60)
    return f"{h}h{m:02d}m" if h else f"{m}m{s:02d}s"


# ------------------------------------------------------------------ task execution


class _Done:
    """A finished in-process task (the parts of a Dask future run_study uses)."""

    def __init__(self, key: str, value: Any = None, error: BaseException | None = None):
        self.key, self._value, self._error = key, value, error

    def result(self) -> Any:
        if self._error is not None:
            raise self._error
        return self._value

    def release(self) -> None:
        pass


class _InProcessTasks:
    """Tasks run here, in submission order, when the result loop asks for the next one."""

    def __init__(self) -> None:
        self.queue: deque[tuple[str, tuple]] = deque()

    def workers(self) -> int:
        return 1

    def submit(self, key: str, args: tuple) -> _Done:
        self.queue.append((key, args))
        return _Done(key)

    def __iter__(self) -> Iterator[_Done]:
        while self.queue:
            key, args = self.queue.popleft()
            try:
                value = run_batch(*args)
            except Exception as exc:  # noqa: BLE001 - handled like a failed Dask task
                yield _Done(key, error=exc)
            else:
                yield _Done(key, value)

    def cancel(self, handles: list) -> None:
        self.queue.clear()


#: seconds between two questions to the scheduler for its current workers
WORKERS_REFRESH_S = 1.0


class _DaskTasks:
    """Tasks submitted to a Dask client, results in completion order.

    Every worker is checked once, when it is first seen (also one that joins during the
    run), to run the client's fptmpc (``expected``); one that does not is *excluded*:
    ``on_exclude(address, message)`` is called and it gets no new tasks.  Once any worker
    is excluded, tasks name the others (a loose restriction, so a task is not stranded
    if those leave; one that still lands on an excluded worker fails and is
    resubmitted)."""

    def __init__(self, client: Client, expected: str | None = None,
                 on_exclude: Callable[[str, str], None] | None = None) -> None:
        self.client = client
        self.completed = as_completed(loop=client.loop)
        self.expected = expected
        self.on_exclude = on_exclude
        self.verified: set[str] = set()
        self.excluded: set[str] = set()
        self._current: dict[str, int] | None = None
        self._asked = -math.inf

    def exclude(self, address: str, message: str) -> None:
        if address not in self.excluded:
            self.excluded.add(address)
            self.verified.discard(address)
            if self.on_exclude is not None:
                self.on_exclude(address, message)

    def _check_new(self, current: dict[str, int]) -> None:
        new = [a for a in current if a not in self.verified and a not in self.excluded]
        if not new or self.expected is None:
            return
        try:
            found = self.client.run(package_fingerprint, workers=new, on_error="return")
        except Exception:  # noqa: BLE001 - e.g. it left meanwhile: its first task checks it
            return
        for address, got in found.items():
            why = version_mismatch(address, got, self.expected)
            if why is None:
                self.verified.add(address)
            else:
                self.exclude(address, why)

    def usable(self) -> dict[str, int]:
        """Threads of the current workers that are not excluded (new ones checked); the
        scheduler is asked at most every :data:`WORKERS_REFRESH_S` (a round trip per
        result was a large part of the scheduler's work per task)."""
        now = time.monotonic()
        if self._current is None or now - self._asked >= WORKERS_REFRESH_S:
            self._current, self._asked = self.client.nthreads(), now
            self._check_new(self._current)
        return {a: n for a, n in self._current.items() if a not in self.excluded}

    def workers(self) -> int:
        """Usable threads (at least 1 while there are no workers at all); raises
        :class:`ClusterError` when every worker is excluded."""
        usable = self.usable()
        if not usable and self.excluded:
            raise ClusterError(f"no worker runs the client's fptmpc ({self.expected}): "
                               f"{len(self.excluded)} excluded ("
                               f"{', '.join(sorted(self.excluded))}); install the client's "
                               f"fptmpc on every worker machine and restart the workers")
        return max(1, sum(usable.values()))

    def submit(self, key: str, args: tuple):
        args = (_pack_items(args[0]), *args[1:])
        where = {}
        if self.excluded:
            where = {"workers": sorted(self.usable()), "allow_other_workers": True}
        fut = self.client.submit(run_batch, *args, key=key, retries=2, pure=False, **where)
        self.completed.add(fut)
        return fut

    def __iter__(self):
        return iter(self.completed)

    def cancel(self, handles: list) -> None:
        with contextlib.suppress(Exception):
            self.client.cancel(handles)


def _pack_items(items: list[tuple[int, ScenarioConfig]]) -> list | bytes:
    """A task's ``(index, cfg)`` items pickled into one bytes object, so neither this
    client's graph building nor the scheduler walks the configs' fields (that walk was
    most of the scheduler's work per scenario); the items as they are if a config does
    not pickle by reference (Dask's cloudpickle then sends it)."""
    try:
        return pickle.dumps(items, protocol=pickle.HIGHEST_PROTOCOL)
    except (pickle.PicklingError, AttributeError, TypeError):
        return items


def study_plants(scenarios: list[ScenarioSpec]) -> dict[str, type]:
    """Snapshot of the user-registered plant kinds the scenarios' three roles use."""
    kinds_of = attrgetter(*(f"{role}.kind" for role in PLANT_ROLES))  # one call each
    kinds = {k for s in scenarios for k in kinds_of(s.config)}
    return registry.snapshot(sorted(kinds))


def run_study(scenarios: list[ScenarioSpec], store: StudyStore, client: Client | InProcess, *,
              run_fn: Callable[[ScenarioConfig], ScenarioResult] | None = None,
              target_task_s: float = 3.0, batch_size: int | None = None,
              progress_stream=None, progress_every_s: float = 10.0,
              write_every_s: float = 1.0,
              on_batch: Callable[[RunReport], None] | None = None) -> RunReport:
    """Run every pending row of ``store`` on ``client`` and write results as they arrive.

    ``client`` is a ``distributed.Client`` or :class:`InProcess` (every task in this
    process, one after another; same batches, same results).  Each task carries the study's
    registered plant kinds (:func:`study_plants`) and the client's package fingerprint: a
    worker found running another fptmpc (e.g. one that joined during the run) gets no more
    tasks and its batch runs on the others; the run stops with a :class:`ClusterError` only
    when no worker with the client's fptmpc is left. Finished rows (ok/diverged/failed) are
    skipped.  Arriving results are written in groups, at most every ``write_every_s``
    seconds (0: every batch at once), and always before returning or raising (also on Ctrl-C
    or SIGTERM): each write costs two HDF5 flushes (arrays, then status), a fixed ~4 ms that
    per-batch writes made the client's largest CPU cost on two cores
    (benchmarks/RESULTS.md).  A SIGKILL loses at most the last ``write_every_s`` of results,
    which a resume recomputes.  ``on_batch`` is called after each batch arrives
    (used by tests to disturb a run).  Returns a :class:`RunReport`.
    """
    t_start = time.perf_counter()
    for k, s in enumerate(scenarios):  # rows are addressed by position: a reordered list
        if s.index != k:               # would write results into other scenarios' rows
            raise ValueError(f"scenarios: entry {k} is row {s.index} of its study; pass the "
                             "study's scenarios in row order (study.expand())")
    todo = deque(store.pending())
    report = RunReport(total=len(scenarios), skipped=len(scenarios) - len(todo))
    sizer = _Sizer(target_task_s, batch_size)
    progress = Progress(len(todo), progress_stream, progress_every_s)
    expected = package_fingerprint()

    def excluded(address: str, message: str) -> None:
        report.excluded_workers[address] = message
        print(f"fptmpc: {message}; it gets no more tasks of this run", file=progress.stream,
              flush=True)

    tasks = _InProcessTasks() if isinstance(client, InProcess) else \
        _DaskTasks(client, expected, excluded)
    if not isinstance(client, InProcess):  # a worker's compile heartbeat (warm-ups)
        client.subscribe_topic(COMPILE_TOPIC, lambda event: print(
            f"fptmpc: {event[1]}", file=progress.stream, flush=True))
    plants = study_plants([scenarios[i] for i in todo])
    if run_fn is None or _lanes_for(run_fn):  # big studies compile their lanes kernels
        start_lanes_compile(scenarios, list(todo), client, plants, notify=lambda text: print(
            f"fptmpc: {text}", file=progress.stream, flush=True))
    options = getattr(store, "options", None)  # results packed on the workers
    in_flight: dict = {}
    counter = 0

    def submit(idxs: list[int], attempt: int = 0) -> None:
        nonlocal counter
        counter += 1
        items = [(i, scenarios[i].config) for i in idxs]
        key = f"fptmpc-{scenarios[idxs[0]].id}-n{len(idxs)}-{counter}"
        handle = tasks.submit(key, (items, run_fn, plants, expected, options))
        units = sum(map(_units, [cfg for _, cfg in items]))
        in_flight[key] = (idxs, attempt, handle, units)
        report.n_tasks += 1
        report.batch_sizes.append(len(idxs))

    def fill() -> None:
        n = tasks.workers()
        while todo and len(in_flight) < 2 * n:
            first = scenarios[todo[0]].config
            k = sizer.size(_units(first), len(todo), n, _result_bytes(first))
            submit([todo.popleft() for _ in range(min(k, len(todo)))])

    buffered: list[Batch] = []
    last_write = time.monotonic()

    def flush_rows() -> None:
        nonlocal last_write
        if buffered:
            t0 = time.perf_counter()
            loose = [row for b in buffered for row in b.loose]
            blocks = [blk for b in buffered for blk in b.blocks]
            refused = store.write(loose, blocks) if blocks else store.write(loose)
            for _, given in refused or []:  # recorded as failed instead
                report.counts[given] -= 1
                report.counts["failed"] = report.counts.get("failed", 0) + 1
            report.write_s += time.perf_counter() - t0
            buffered.clear()
        last_write = time.monotonic()

    fill()
    try:
        for fut in tasks:
            idxs, attempt, _, units = in_flight.pop(fut.key)
            try:
                out, warm, _pid = fut.result()
            except WorkerVersionError as exc:
                fut.release()
                _exclude_worker(tasks, exc)
                submit(idxs, attempt)  # the same batch, on the other workers
                continue
            except Exception as exc:  # noqa: BLE001 - lost workers beyond allowed-failures
                fut.release()
                if len(idxs) > 1:
                    report.retried_batches += 1
                    for i in idxs:
                        submit([i], attempt + 1)
                    continue
                out = [(idxs[0], _failed_result(scenarios[idxs[0]].config, exc), math.nan)]
                warm, units = 0.0, 0.0
            fut.release()
            batch = out if isinstance(out, Batch) else _rows_batch(out)
            buffered.append(batch)
            report.warmup_s += warm
            for status, count in batch.counts.items():
                report.counts[status] = report.counts.get(status, 0) + count
            report.compute_s += batch.wall_s
            if units and batch.wall_s > 0:
                sizer.observe(units, batch.wall_s)
            report.ran += len(batch)
            progress.update_counts(batch.counts, warm)
            fill()
            if not in_flight or time.monotonic() - last_write >= write_every_s:
                flush_rows()
            if on_batch is not None:
                on_batch(report)
    finally:
        try:
            flush_rows()
        finally:
            progress.close()
            if not isinstance(client, InProcess):
                with contextlib.suppress(Exception):
                    client.unsubscribe_topic(COMPILE_TOPIC)
        if in_flight:
            tasks.cancel([h for _, _, h, _ in in_flight.values()])
    report.wall_s = time.perf_counter() - t_start
    return report


def _rows_batch(rows: list[tuple[int, ScenarioResult, float]]) -> Batch:
    """Rows ``(index, result, wall_s)`` (a task without a store) as a :class:`Batch`."""
    counts: dict[str, int] = {}
    for _, res, _ in rows:
        counts[res.status] = counts.get(res.status, 0) + 1
    return Batch(loose=list(rows), counts=counts,
                 wall_s=float(sum(w for _, _, w in rows if math.isfinite(w))))


def _exclude_worker(tasks: Any, exc: WorkerVersionError) -> None:
    """A task found its worker running another fptmpc: leave that worker out of the rest
    of the run (:meth:`_DaskTasks.workers` raises once none is left)."""
    if not isinstance(tasks, _DaskTasks) or not exc.address:
        raise ClusterError(str(exc)) from None
    tasks.exclude(exc.address, str(exc))
    tasks.workers()


def run_study_file(study_file: str | Path, output: str | Path, client: Client | InProcess,
                   **options: Any) -> RunReport:
    """Run (or resume) the study file ``study_file`` into ``output`` on ``client``: the
    Python route for users who build their own ``Client`` (e.g. on a dask-jobqueue
    cluster).  ``options`` go to :func:`run_study`."""
    study = load_study(study_file)
    check_store_level(study)
    scenarios = study.expand()
    with StudyStore.open(output, study, scenarios) as store:
        return run_study(scenarios, store, client, **options)


def _failed_result(cfg: ScenarioConfig, exc: BaseException) -> ScenarioResult:
    arrays = {k: np.full(s, np.nan) for k, s in result_shapes(cfg).items()}
    metrics = {m: math.nan for m in METRIC_NAMES}
    reason = f"task failed on the cluster: {type(exc).__name__}: {exc}"
    return ScenarioResult("failed", reason, -1, arrays, metrics)
