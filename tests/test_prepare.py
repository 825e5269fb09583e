"""A study's kernels compiled only for what it runs, in parts that processes share
(fptmpc.engine.prepare), with a heartbeat of long compiles."""

from __future__ import annotations

import time

import numpy as np
import pytest

from fptmpc import engine
from fptmpc.engine import kernels, prepare
from fptmpc.engine.closed_loop import compile_kernels, kernel_key, kernel_variant_of
from fptmpc.engine.config import config_replace
from fptmpc.engine.models import Duffing
from fptmpc.engine.solvers import STATUS_FAILED, HorizonSolver
from fptmpc.studies.runner import InProcess, prepare_kernels


def _prob() -> engine.HorizonProblem:
    xn = 0.4 * np.sin(5 * 0.05 * np.arange(3, 7))
    return engine.HorizonProblem(model=Duffing(m=0.9, k=90.0, l=0.4, b=0.7),
                                 cost=engine.TamedPowerCost(A_x=0.1, alpha_x=6.0), dt=0.05,
                                 x_init=(0.01, 0.02), x_nominal=xn)


def test_kernel_variant_normalises_and_refuses_unknown_methods():
    assert kernels.kernel_variant(None) == (kernels.ALL_METHODS, True)
    assert kernels.kernel_variant(["newton", "fpt"], False) == (("fpt", "newton"), False)
    assert kernels.kernel_variant(["ipopt"]) == ((), True)
    with pytest.raises(ValueError, match="methods: unknown solver method"):
        kernels.kernel_variant(["gauss-seidel"])


def test_a_solver_compiles_its_own_method_only_and_solves_as_the_full_kernel():
    prob = _prob()
    own = HorizonSolver(prob, "fpt", iterations=40)
    sol = own.solve()
    assert own._sk is kernels.plan_kernels(prob.model.derivs, ("fpt",), False)
    for other in ("newton", "anderson", "fpt_scaled", "fpt_newton", "certificate"):
        assert getattr(own._sk, other).signatures == [], other  # pruned before typing
    # the all-methods kernel gives the same bits
    full = kernels.plan_kernels(prob.model.derivs)
    z = prob.initial_guess(own._u_ini)
    hist = np.empty(41)
    ws, wb, wm, info = own._ws.copy(), own._wb.copy(), own._wm.copy(), own._info.copy()
    status, its = full.solve(own._code, z, prob.x1, prob.x2, prob.x_nominal, prob._cp,
                             prob._th, prob.dt, own._opts, hist, ws, wb, wm, info)
    assert (z == sol.z).all() and (hist[:its + 1] == sol.grad_norm).all()
    assert int(status) == sol.status
    # a method the module leaves out answers STATUS_FAILED instead of running
    z2 = prob.initial_guess(own._u_ini)
    status, its = own._sk.solve(2, z2, prob.x1, prob.x2, prob.x_nominal, prob._cp, prob._th,
                                prob.dt, own._opts, hist, ws, wb, wm, info)
    assert (int(status), int(its)) == (STATUS_FAILED, 0)


def test_kernel_key_and_parts_follow_method_and_certificate():
    cfg = engine.paper_scenario("fast-loose-sharp")
    newton = config_replace(cfg, {"solver.method": "newton"})
    assert kernel_key(cfg) != kernel_key(newton)
    assert kernel_variant_of(cfg) == (("fpt",), False, ())
    assert prepare.parts_of(cfg) == ("solver", "loop")
    assert prepare.parts_of(config_replace(cfg, {"solver.method": "ipopt"})) == ()
    assert len(prepare.kernel_groups([cfg, cfg, newton])) == 2


@pytest.mark.slow
def test_the_parts_compile_what_the_scenario_kernel_looks_up():
    """After the solver and loop parts, the scenario part adds no specialisation to any of
    their kernels: their argument types are the ones run_loop_signals passes (a mismatch would
    compile a second copy at the scenario part)."""
    from fptmpc.engine import loop_common

    cfg = config_replace(engine.paper_scenario("slow-strict-soft"), {"T": 0.2})
    reports = [prepare.compile_part(cfg, part) for part in ("solver", "loop")]
    inp = engine.closed_loop.loop_inputs(cfg)
    lk = kernels.loop_kernels(inp.gen.derivs, inp.approx.derivs, inp.exact.derivs,
                              *kernel_variant_of(cfg))
    watched = [lk.solve_box, lk.track_plan_signals, lk.constraints, lk.jtj_spectrum_into,
               loop_common.loop_metrics, loop_common.shift_iterate_into, loop_common.finite_all]
    before = [len(d.signatures) for d in watched]
    assert all(before)
    reports.append(prepare.compile_part(cfg, "scenario"))
    assert [len(d.signatures) for d in watched] == before
    # no specialisation on a literal argument (each would compile the kernel once more),
    # and solve (solve_box without a box) is not on the scenario path
    for d in (lk.solve_box, lk.evaluate):
        assert not any("Literal" in str(sig) for sig in d.signatures), d.signatures
    assert len(lk.solve_box.signatures) == 1 and lk.solve.signatures == []
    assert [r.part for r in reports] == ["solver", "loop", "scenario"]
    res = engine.run_scenario(cfg)
    assert res.status == "ok"


def test_compile_kernels_and_prepare_in_process_report_their_parts():
    """Cold: the solver, loop and scenario parts; once the scenario kernel is in the disk
    cache (is_cached), loading it is all (its machine code holds every callee)."""
    cfg = config_replace(engine.paper_scenario("slow-strict-soft"), {"T": 0.2})
    rep = compile_kernels([cfg, cfg])
    assert [p.part for p in rep.parts] in (["solver", "loop", "scenario"], ["scenario"])
    assert rep.compiled + rep.loaded >= 0 and rep.seconds >= 0
    assert prepare.is_cached(cfg)
    assert not prepare.is_cached(config_replace(cfg, {"solver.method": "ipopt"}))
    rep2 = prepare_kernels(InProcess(), [cfg])
    assert [p.part for p in rep2.parts] == ["scenario"]
    assert rep2.parts[0].label == "fpt; plants duffing/duffing/duffing"


def test_alive_beats_while_a_block_runs_and_not_after():
    said: list[str] = []
    with prepare.alive("compiling x", said.append, first_s=0.05, every_s=0.05):
        time.sleep(0.3)
    n = len(said)
    assert n >= 2 and said[0].startswith("compiling x: ") and said[0].endswith(" s")
    time.sleep(0.15)
    assert len(said) == n
    quiet: list[str] = []
    with prepare.alive("fast", quiet.append, first_s=5.0):
        pass
    assert quiet == []
    with prepare.alive("nobody listens", None):
        pass


@pytest.mark.slow
@pytest.mark.cluster
def test_a_workers_compile_heartbeat_reaches_the_client(monkeypatch):
    """prepare_kernels on a Dask cluster: the parts run as tasks, and what a part says while
    it compiles (fptmpc.engine.prepare.alive on the worker) is forwarded to the client."""
    from distributed import Client, LocalCluster

    def fake_part(cfg, part, notify=None):
        notify(f"compiling {part} kernels: 3 s")
        time.sleep(0.5)  # the event reaches the client while the task still runs
        return prepare.PartReport(part, prepare.describe(cfg), 3.0, 1, 0)

    monkeypatch.setattr(prepare, "compile_part", fake_part)
    monkeypatch.setattr(prepare, "is_cached", lambda cfg: False)
    cfg = engine.paper_scenario("fast-loose-sharp")
    said: list[str] = []
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                      dashboard_address=None) as cluster, Client(cluster) as client:
        rep = prepare_kernels(client, [cfg], said.append)
    assert [p.part for p in rep.parts] == ["solver", "loop", "scenario"]
    assert rep.compiled == 3
    assert said, "no heartbeat reached the client"
    assert said[0].split(": 3 s (worker ")[0] in ("compiling solver kernels",
                                                  "compiling loop kernels"), said


def test_a_part_that_cannot_compile_reports_instead_of_raising(monkeypatch):
    """A plant whose kernels cannot be built must not stop the preparation: the part says
    why, and the scenario records the reason when it runs."""
    def broken(short):
        raise TypeError("no kernel for this plant")

    monkeypatch.setattr(prepare, "_solver_part", broken)
    cfg = config_replace(engine.paper_scenario("slow-strict-soft"), {"T": 0.2})
    rep = prepare.compile_part(cfg, "solver")
    assert rep.error == "TypeError: no kernel for this plant" and rep.compiled == 0


def test_kernel_features_follow_the_config():
    """A scenario's kernels compile only the features it uses (bounds, noise, mpc-hold), so
    the defaults' kernel set leaves their paths out; an unknown feature is refused."""
    cfg = engine.paper_scenario("fast-loose-sharp")
    assert kernel_variant_of(cfg)[2] == ()
    cases = {"bounds": [{"bounds.u_max": 5.0}, {"bounds.x_min": -1.0},
                        {"exact.u_max": 3.0, "bounds.u_from_actuator": True}],
             "noise": [{"noise.x_std": 0.01}, {"noise.accel_filter_tau": 0.01},
                       {"disturbance.kind": "step", "disturbance.amplitude": 1.0}],
             "mpc-hold": [{"controller.kind": "mpc-hold"}]}
    for feature, changes in cases.items():
        for ch in changes:
            other = config_replace(cfg, ch)
            assert kernel_variant_of(other)[2] == (feature,), ch
            assert kernel_key(other) != kernel_key(cfg)
            assert feature in prepare.describe(other)
    # actuator limits alone (clipping, anti-windup) run in every variant
    assert kernel_variant_of(config_replace(cfg, {"exact.u_max": 3.0}))[2] == ()
    assert kernels.kernel_features(None) == kernels.ALL_FEATURES
    assert kernels.kernel_features(["mpc-hold", "bounds"]) == ("bounds", "mpc-hold")
    with pytest.raises(ValueError, match="features: unknown kernel feature"):
        kernels.kernel_features(["friction"])


@pytest.mark.slow
def test_a_kernel_variant_without_a_feature_refuses_a_config_that_needs_it():
    """The defaults' kernel set (no features) asked to run bounds, noise or mpc-hold raises
    instead of ignoring them (run_scenario would record the reason); its solver answers
    STATUS_FAILED to a box; run_scenario itself always picks a variant with the feature."""
    from fptmpc.engine.closed_loop import loop_inputs
    from fptmpc.engine.loop_common import N_METRICS

    base = config_replace(engine.paper_scenario("fast-loose-sharp"), {"T": 0.2})
    for ch, what in (({"bounds.u_max": 5.0}, "planner's bounds"),
                     ({"noise.x_std": 0.01}, "noise and disturbance"),
                     ({"disturbance.kind": "step", "disturbance.amplitude": 1.0},
                      "noise and disturbance"),
                     ({"controller.kind": "mpc-hold"}, "mpc-hold")):
        cfg = config_replace(base, ch)
        inp = loop_inputs(cfg)
        bare = kernels.loop_kernels(inp.gen.derivs, inp.approx.derivs, inp.exact.derivs,
                                    ("fpt",), False, ())
        with pytest.raises(ValueError, match=what):
            bare.run_loop_signals(inp.scalars, inp.solver_opts, inp.cost_params,
                                  inp.gen.theta, inp.approx.theta, inp.exact.theta,
                                  inp.params, inp.xn_h, inp.out,
                                  np.empty((0, 3 * (cfg.N - 2))), np.empty(N_METRICS),
                                  np.empty(2), inp.signals)
        assert engine.run_scenario(cfg).status == "ok", ch
    prob = _prob()
    solver = HorizonSolver(prob, "fpt", iterations=40)
    bare_sk = kernels.plan_kernels(prob.model.derivs, ("fpt",), False, ())
    assert bare_sk.WITH_BOX == 0 and solver._sk.WITH_BOX == 1
    n3 = prob.initial_guess(solver._u_ini).shape[0]
    lo, hi = np.full(n3, -np.inf), np.full(n3, np.inf)
    lo[1::3] = -1.0
    status, its = bare_sk.solve_box(0, prob.initial_guess(solver._u_ini), prob.x1, prob.x2,
                                    prob.x_nominal, prob._cp, prob._th, prob.dt,
                                    solver._opts, np.empty(41), solver._ws.copy(),
                                    solver._wb.copy(), solver._wm.copy(),
                                    solver._info.copy(), lo, hi, True, np.empty(n3))
    assert (int(status), int(its)) == (STATUS_FAILED, 0)
