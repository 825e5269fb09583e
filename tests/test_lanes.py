"""Scenarios in SIMD lanes (issue 23): the lanes kernels give every lane the scalar
kernels' bits — the horizon solve, whole scenarios in any lane position, lanes that stop
early, diverge or fail mid-group — and the grouping never changes a study file."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from test_paper_bits import HASHES, result_digest

from fptmpc import engine
from fptmpc.engine import lanes
from fptmpc.engine.closed_loop import loop_inputs
from fptmpc.engine.costs import cost_from_config
from fptmpc.engine.horizon import HorizonProblem
from fptmpc.engine.lane_expand import expand_lanes
from fptmpc.engine.models import _duffing_derivs, model_from_config
from fptmpc.engine.random_horizons import random_horizons
from fptmpc.engine.solvers import HorizonSolver

pytestmark = pytest.mark.slow  # compiles the lanes kernels (L = 4 and 8)


def same_result(a, b) -> bool:
    """Status, reason, diverged step, every array and every metric but the wall time."""
    if (a.status, a.reason, a.diverged_step) != (b.status, b.reason, b.diverged_step):
        return False
    if set(a.arrays) != set(b.arrays) or set(a.metrics) != set(b.metrics):
        return False
    for k in a.arrays:
        x, y = np.asarray(a.arrays[k]), np.asarray(b.arrays[k])
        if x.shape != y.shape or x.tobytes() != y.tobytes():
            return False
    return all(np.float64(a.metrics[k]).tobytes() == np.float64(b.metrics[k]).tobytes()
               for k in a.metrics if k != "wall_time_s")


# ------------------------------------------------------------------------- expansion



@pytest.fixture(autouse=True)
def _lanes_on(monkeypatch):
    """By default lanes run only where their kernels are already compiled
    (fptmpc.engine.lanes.lanes_mode); these tests turn them on everywhere (a test that
    sets FPTMPC_LANES itself overrides this)."""
    monkeypatch.setenv("FPTMPC_LANES", "4")


def test_lane_blocks_unroll_with_loads_before_stores():
    text = ("def f(w, nw, v):\n"
            "    for l in range(L):\n"
            "        a = w[0, l] / nw[l]\n"
            "        v[0, l] = a * 2.0\n"
            "    for l in range(L):\n"
            "        v[1, l] += a\n")
    out = expand_lanes(text, 2)
    lines = [ln.strip() for ln in out.splitlines()]
    assert "a__0 = w[0, 0] / nw[0]" in lines and "a__1 = w[0, 1] / nw[1]" in lines
    stores = [i for i, ln in enumerate(lines) if ln.startswith("v[0, ")]
    loads = [i for i, ln in enumerate(lines) if ln.startswith("_s1__")]
    assert max(loads) < min(stores)  # every lane's value before the first store
    assert "_s2__1 = v[1, 1] + a__1" in lines  # lane-local names flow to later blocks
    ns: dict = {"L": 2}
    exec(out, ns)
    w, v = np.array([[1.0, 4.0]]), np.zeros((2, 2))
    ns["f"](w, np.array([2.0, 8.0]), v)
    assert v.tolist() == [[1.0, 1.0], [0.5, 0.5]]


def test_conditionals_in_lane_blocks_become_branch_free_selects():
    """x if c else y -> lane_select (no branch to split the packed block), and/or -> &/|;
    the compiled result equals the plain semantics on every combination of the inputs."""
    from numba import njit

    from fptmpc.engine.lane_select import lane_select

    text = ("def f(x, y, out):\n"
            "    for l in range(L):\n"
            "        c = x[l] > 0.0 and not (y[l] >= 1.0 or y[l] <= -1.0)\n"
            "        out[0, l] = x[l] if c else (-1.0 if y[l] > 0.0 else 2)\n"
            "        out[1, l] = 1.0 if (c or x[l] == -3.0) else 0.0\n")
    out = expand_lanes(text, 2)
    assert " if " not in out and " and " not in out and " or " not in out
    assert out.count("lane_select(") == 6  # 3 per lane
    ns: dict = {"L": 2, "lane_select": lane_select}
    exec(out, ns)
    f = njit(ns["f"])
    vals = [-3.0, -1.0, 0.0, 0.5, 1.0, 2.0, np.nan]
    for a in vals:
        for b in vals:
            got = np.zeros((2, 2))
            f(np.array([a, b]), np.array([b, a]), got)
            for lane, (x, y) in enumerate(((a, b), (b, a))):
                c = x > 0.0 and not (y >= 1.0 or y <= -1.0)
                want0 = x if c else (-1.0 if y > 0.0 else 2)
                want1 = 1.0 if (c or x == -3.0) else 0.0
                assert np.array_equal(got[:, lane], [want0, want1], equal_nan=True)


def test_a_lane_block_it_cannot_rewrite_is_refused():
    with pytest.raises(ValueError, match="lane block at line 2"):
        expand_lanes("def f(a):\n    for l in range(L):\n        if a[l]:\n            pass\n", 4)


# ------------------------------------------------------------------------- horizons


def _preset_horizons(name: str, count: int) -> list[HorizonProblem]:
    cfg = engine.paper_scenario(name)
    res = engine.run_scenario(cfg)
    inp = loop_inputs(cfg)
    xp = res.arrays["x_plan"]
    return [HorizonProblem(model=model_from_config(cfg.generator),
                           cost=cost_from_config(cfg.cost), dt=cfg.dt_h,
                           x_init=(xp[h, 0], xp[h, 1]), x_nominal=inp.xn_h[h])
            for h in range(count)]


def _check_lanes(probs, L, **options):
    got = lanes.solve_lanes(probs, lanes=L, **options)
    kw = {"iterations": options.get("iterations", 100), "A_opt": options.get("A_opt", "safe"),
          "tol": options.get("tol", 0.0)}
    for p, g in zip(probs, got, strict=True):
        sol = HorizonSolver(p, "fpt", **kw).solve()
        assert g["status"] == int(sol.status)
        assert g["iterations"] == sol.iterations
        assert g["z"].tobytes() == sol.z.tobytes()
        hist = g["grad_norm"][:sol.iterations + 1]
        assert hist.tobytes() == np.asarray(sol.grad_norm).tobytes()
        assert np.isnan(g["grad_norm"][sol.iterations + 1:]).all()
        assert np.float64(g["A_opt"]).tobytes() == np.float64(sol.A_opt).tobytes()
    return got


@pytest.mark.parametrize("name", ["fast-loose-sharp", "slow-strict-soft"])
def test_lane_solve_equals_scalar_solve_on_paper_horizons(name):
    probs = _preset_horizons(name, 16)
    for g in range(0, 16, 4):
        _check_lanes(probs[g:g + 4], 4)
    for g in range(0, 16, 8):
        _check_lanes(probs[g:g + 8], 8)


def test_lane_solve_equals_scalar_solve_on_random_horizons():
    for N in (6, 11):
        probs = [r.problem for r in random_horizons(16, seed=N, N=(N, N))]
        for g in range(0, 16, 8):
            _check_lanes(probs[g:g + 8], 8)


def test_lanes_that_stop_at_different_iterations_keep_their_values():
    """tol > 0: lanes converge at the start, in the middle or never; a lane whose start
    overflows the plant stops non-finite while the others go on."""
    probs = [r.problem for r in random_horizons(8, seed=5, N=(6, 6))]
    for tol in (0.925, 0.26):
        got = _check_lanes(probs, 8, tol=tol, iterations=200)
        assert len({g["iterations"] for g in got}) > 1
        assert {g["status"] for g in got} == {engine.STATUS_CONVERGED, engine.STATUS_MAX_ITER}
    probs[2].set_boundary((1e103, 1e103), probs[2].x_nominal)
    probs[5].set_boundary((1e60, -1e60), probs[5].x_nominal)
    got = _check_lanes(probs, 8, tol=0.925, iterations=200)
    assert got[2]["status"] == engine.STATUS_NONFINITE
    assert {g["status"] for g in got} >= {engine.STATUS_CONVERGED, engine.STATUS_MAX_ITER}


# ------------------------------------------------------------------------- scenarios


def test_paper_scenarios_in_lanes_keep_their_hashes():
    cfgs = [engine.paper_scenario(n) for n in engine.PAPER_SCENARIOS]
    want = json.loads(HASHES.read_text())
    for res, name in zip(engine.run_scenarios(cfgs), engine.PAPER_SCENARIOS, strict=True):
        assert result_digest(res) == want[name], name


def _short(name: str, **changes) -> engine.ScenarioConfig:
    return engine.config_replace(engine.paper_scenario(name), {"T": 0.5, **changes})


def test_a_scenario_alone_in_lane_0_and_in_lane_7_is_the_same(monkeypatch):
    monkeypatch.setenv("FPTMPC_LANES", "8")
    target = _short("fast-strict-sharp", q0=0.01)
    others = [_short(n) for n in engine.PAPER_SCENARIOS[:7]]
    alone = engine.run_scenario(target)
    first = engine.run_scenarios([target] + others)[0]
    last = engine.run_scenarios(others + [target])[7]
    mid = engine.run_scenarios(others[:2] + [target])[2]  # a padded group of 3
    for res in (first, last, mid):
        assert same_result(alone, res)


def test_lanes_that_diverge_or_fail_mid_group(monkeypatch):
    """One group of 4: a lane whose plan leaves the region (diverged), one whose generator
    overflows (failed: solver non-finite), two that run to the end; then the same with the
    fixed A_opt."""
    monkeypatch.setenv("FPTMPC_LANES", "4")
    for mode in ({}, {"solver.A_opt_mode": "fixed", "solver.A_opt": -0.05}):
        group = [_short("fast-loose-sharp", **mode),
                 _short("fast-loose-soft", bound_x=0.05, **mode),
                 _short("slow-loose-sharp", **{"generator.params.l": 1e200, **mode}),
                 _short("slow-strict-soft", **mode)]
        assert len({lanes.lane_key(c) for c in group}) == 1
        got = engine.run_scenarios(group)
        assert [r.status for r in got] == ["ok", "diverged", "failed", "ok"]
        for c, res in zip(group, got, strict=True):
            assert same_result(engine.run_scenario(c), res)


def test_random_configs_in_lanes_equal_their_scalar_runs(monkeypatch):
    """Property test over the lane-covered fields: 16 random configs of one shape."""
    monkeypatch.setenv("FPTMPC_LANES", "8")
    rng = np.random.default_rng(23)
    cfgs = []
    for i in range(16):
        changes = {"T": 0.4, "controller.A": float(-rng.uniform(0.1, 5.0)),
                   "controller.Lambda": float(rng.uniform(0.5, 3.0)),
                   "cost.A_x": float(rng.uniform(0.03, 0.2)),
                   "cost.alpha_x": float(rng.choice([2.0, 3.0, 6.0])),
                   "cost.B_terminal": float(rng.choice([0.0, 2.0])),
                   "q0": float(rng.normal(0, 0.05)), "v0": float(rng.normal(0, 0.3)),
                   "solver.u_ini": float(rng.uniform(0.0, 12.0)),
                   "solver.warm_start": bool(rng.integers(2)),
                   "solver.phi_gain": float(rng.uniform(1.5, 3.0)),
                   "solver.tol": float(rng.choice([0.0, 1e-6])),
                   "exact.integrator": str(rng.choice(["euler", "rk4"])),
                   "exact.u_max": float(rng.choice([np.inf, 30.0])),
                   "generator.params.k": float(rng.uniform(60.0, 120.0)),
                   "nominal.amplitude": float(rng.uniform(0.1, 0.6)),
                   "name": f"r{i}"}
        cfgs.append(engine.config_replace(engine.ScenarioConfig(), changes))
    assert len({lanes.lane_key(c) for c in cfgs}) == 1
    got = engine.run_scenarios(cfgs)
    for c, res in zip(cfgs, got, strict=True):
        assert same_result(engine.run_scenario(c), res), c.name


def test_lane_key_covers_only_listed_fields():
    base = engine.paper_scenario("fast-loose-sharp")
    assert lanes.lane_key(base) is not None
    assert lanes.lane_key(engine.config_replace(base, {"cost.A_x": 0.3})) == \
        lanes.lane_key(base)
    assert lanes.lane_key(engine.config_replace(base, {"N": 8})) not in (
        None, lanes.lane_key(base))
    for change in ({"solver.method": "newton"}, {"solver.newton_tol": 1e-6},
                   {"solver.certificate": True}, {"solver.anderson_memory": 3}):
        assert lanes.lane_key(engine.config_replace(base, change)) is None, change


def test_lanes_off_runs_each_scenario_alone(monkeypatch):
    monkeypatch.setenv("FPTMPC_LANES", "0")
    assert not lanes.lanes_enabled()
    cfgs = [_short("fast-loose-sharp"), _short("slow-loose-sharp")]
    for a, b in zip(engine.run_scenarios(cfgs), [engine.run_scenario(c) for c in cfgs],
                    strict=True):
        assert same_result(a, b)


def test_auto_mode_runs_lanes_only_where_their_kernels_are_ready(monkeypatch):
    """Unset FPTMPC_LANES = auto: a batch uses lanes where their kernels are compiled or on
    disk, never waiting for a compile; either way each result is the scalar one."""
    from fptmpc.engine.batch import run_scenarios

    monkeypatch.delenv("FPTMPC_LANES")
    assert lanes.lanes_mode() == "auto" and lanes.lane_count() == 8
    cfgs = [_short(name) for name in engine.PAPER_SCENARIOS[:6]]  # 6 of 8 lanes: a group
    want = [engine.run_scenario(c) for c in cfgs]
    groups = []
    real = lanes.run_lane_group
    monkeypatch.setattr(lanes, "run_lane_group", lambda c, L: groups.append(len(c)) or
                        real(c, L))
    for ready in (False, True):
        monkeypatch.setattr(lanes, "lanes_ready", lambda *a, r=ready: r)
        got = run_scenarios(cfgs)
        assert groups == ([6] if ready else [])
        assert all(same_result(a, b) for a, b in zip(got, want, strict=True))


def test_a_group_too_empty_to_pay_runs_alone(monkeypatch):
    """A lane group costs about L lanes however many are filled: fewer than
    ceil(MIN_FILL * L) scenarios of one shape run alone."""
    from fptmpc.engine import batch

    monkeypatch.setenv("FPTMPC_LANES", "8")
    groups = []
    monkeypatch.setattr(lanes, "run_lane_group", lambda c, L: groups.append(len(c)) or
                        [engine.run_scenario(x) for x in c])
    names = engine.PAPER_SCENARIOS
    k = math.ceil(batch.MIN_FILL * 8)
    batch.run_scenarios([_short(names[i % 8]) for i in range(8 + k - 1)])
    assert groups == [8]  # the remaining k - 1 ran alone
    groups.clear()
    batch.run_scenarios([_short(names[i % 8]) for i in range(8 + k)])
    assert groups == [8, k]


def test_lanes_ready_sees_the_disk_cache(monkeypatch):
    """A shape whose lanes kernels were never compiled is not ready; after compile_lanes
    (here or in another process: the on-disk cache) it is."""
    monkeypatch.delenv("FPTMPC_LANES")
    cfg = _short("fast-loose-sharp")
    key = lanes.lane_key(cfg)
    assert lanes.compile_lanes(cfg, 4) > 0.0
    lanes._READY.clear()
    assert lanes.lanes_ready(key, cfg, 4)
    fresh = engine.config_replace(cfg, {  # a plant no process compiled: a new expression
        "exact.kind": "expression", "exact.f": f"u - {np.random.default_rng().random():.12f}*x"})
    assert not lanes.lanes_ready(lanes.lane_key(fresh), fresh, 4)


def test_large_studies_compile_their_lanes_kernels_in_the_background(monkeypatch):
    from fptmpc.studies import runner
    from fptmpc.studies.spec import parse_study

    study = parse_study(STUDY, source="lanes.toml")
    sc = study.expand()  # 16 scenarios, one lane shape
    calls = []
    monkeypatch.setattr(runner, "_compile_lanes_task",
                        lambda cfg, plants, notify=None: calls.append(cfg))
    monkeypatch.setattr(lanes, "lanes_ready", lambda *a: False)
    monkeypatch.delenv("FPTMPC_LANES")
    pending = list(range(len(sc)))
    monkeypatch.setattr(lanes, "LANES_COMPILE_MIN", 17)
    assert runner.start_lanes_compile(sc, pending, runner.InProcess(), None) is None
    monkeypatch.setattr(lanes, "LANES_COMPILE_MIN", 16)
    assert runner.start_lanes_compile(sc, pending, runner.InProcess(), None) is not None
    assert len(calls) == 1 and lanes.lane_key(calls[0]) == lanes.lane_key(sc[0].config)
    monkeypatch.setattr(lanes, "lanes_ready", lambda *a: True)  # already compiled
    assert runner.start_lanes_compile(sc, pending, runner.InProcess(), None) is None
    monkeypatch.setattr(lanes, "lanes_ready", lambda *a: False)
    monkeypatch.setenv("FPTMPC_LANES", "0")  # off: never
    assert runner.start_lanes_compile(sc, pending, runner.InProcess(), None) is None
    assert len(calls) == 1


_BACKGROUND: list = []  # what the fake background compile task received


def _fake_compile_task(cfg, plants, notify=None):
    _BACKGROUND.append((lanes.lane_key(cfg), plants))
    return 0.0


def test_a_serial_lanes_compile_says_it_is_alive(monkeypatch):
    """In one process the lanes compile runs before the scenarios: a compile over 2 s
    prints what it compiles and for how long."""
    import time

    from fptmpc.engine import prepare
    from fptmpc.studies import runner
    from fptmpc.studies.spec import parse_study

    sc = parse_study(STUDY, source="lanes.toml").expand()
    monkeypatch.delenv("FPTMPC_LANES")
    monkeypatch.setattr(lanes, "lanes_ready", lambda *a: False)
    monkeypatch.setattr(lanes, "LANES_COMPILE_MIN", 4)
    monkeypatch.setattr(lanes, "compile_lanes", lambda cfg: time.sleep(0.5) or 0.5)
    said: list[str] = []
    orig = prepare.alive
    monkeypatch.setattr(prepare, "alive", lambda label, notify: orig(label, notify, 0.1, 0.1))
    assert runner.start_lanes_compile(sc, list(range(len(sc))), runner.InProcess(), None,
                                      notify=said.append) is not None
    assert said and said[0].startswith("compiling lanes kernels"), said


@pytest.mark.cluster
def test_on_a_cluster_the_lanes_compile_is_one_background_task(monkeypatch):
    """The compile runs as a task on a worker while run_study goes on (not awaited); the
    task gets the shape's scenario and the study's plants."""
    import time

    from distributed import Client, LocalCluster

    from fptmpc.studies import runner
    from fptmpc.studies.spec import parse_study

    sc = parse_study(STUDY, source="lanes.toml").expand()
    _BACKGROUND.clear()
    monkeypatch.delenv("FPTMPC_LANES")
    monkeypatch.setattr(runner, "_compile_lanes_task", _fake_compile_task)
    monkeypatch.setattr(lanes, "lanes_ready", lambda *a: False)
    monkeypatch.setattr(lanes, "LANES_COMPILE_MIN", 4)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        assert runner.start_lanes_compile(sc, list(range(len(sc))), client, {}) is not None
        t0 = time.monotonic()
        while not _BACKGROUND and time.monotonic() - t0 < 30:
            time.sleep(0.05)
    assert _BACKGROUND == [(lanes.lane_key(sc[0].config), {})]


def test_lanes_module_is_cached_per_triple_and_width():
    d = _duffing_derivs
    assert lanes.lanes_module(d, d, d, 4) is lanes.lanes_module(d, d, d, 4)
    assert lanes.lanes_module(d, d, d, 4) is not lanes.lanes_module(d, d, d, 8)


# ------------------------------------------------------------------------- studies


STUDY = """
[study]
name = "lanes"
[store]
level = "full"
[base]
T = 0.3
[grid]
"controller.A" = [-3.0, -0.3]
"cost.A_x" = [0.1, 0.05]
"cost.alpha_x" = [6.0, 2.0]
bound_x = [100.0, 0.05]
"""


def test_a_study_with_lanes_on_and_off_has_identical_arrays(tmp_path, monkeypatch):
    import h5py

    from fptmpc.store.writer import StudyStore
    from fptmpc.studies.runner import InProcess, run_study
    from fptmpc.studies.spec import parse_study

    study = parse_study(STUDY, source="lanes.toml")
    sc = study.expand()
    paths = {}
    for mode in ("0", "4"):
        monkeypatch.setenv("FPTMPC_LANES", mode)
        paths[mode] = tmp_path / f"lanes{mode}.h5"
        with StudyStore.open(paths[mode], study, sc) as store:
            run_study(sc, store, InProcess(), batch_size=8, progress_every_s=1e9)

    def arrays(path):
        out = {}
        with h5py.File(path, "r") as f:
            def visit(name, obj):
                if isinstance(obj, h5py.Dataset) and "wall_time" not in name \
                        and not name.startswith("runs/"):  # the run log: its times
                    out[name] = obj[()]
            f.visititems(visit)
        return out

    a, b = arrays(paths["0"]), arrays(paths["4"])
    assert set(a) == set(b)
    for name in a:
        x, y = np.asarray(a[name]), np.asarray(b[name])
        if x.dtype.kind in "fiub":
            assert x.tobytes() == y.tobytes(), name
        else:  # text, object
            assert x.tolist() == y.tolist(), name
