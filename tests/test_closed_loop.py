"""run_scenario, the paper presets and ``fptmpc scenario`` (issue 3)."""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest

from fptmpc.cli.scenario import add_scenario_parser
from fptmpc.engine import closed_loop
from fptmpc.engine.closed_loop import EnginePlanner, run_scenario, simulate
from fptmpc.engine.config import ScenarioConfig, config_replace
from fptmpc.engine.horizon import HorizonProblem
from fptmpc.engine.presets import PAPER_SCENARIOS, paper_scenario
from fptmpc.engine.result import METRIC_NAMES, result_shapes
from fptmpc.engine.status import SolverStatus, solved


@pytest.fixture(scope="module")
def paper_results():
    """All 8 paper scenarios with the preset defaults over the full T = 10 s."""
    return {name: run_scenario(paper_scenario(name)) for name in PAPER_SCENARIOS}


def test_presets_names_and_axes():
    assert PAPER_SCENARIOS[0] == "fast-loose-sharp" and len(PAPER_SCENARIOS) == 8
    cfg = paper_scenario("slow-strict-soft")
    assert (cfg.controller.A, cfg.cost.A_x, cfg.cost.alpha_x) == (-0.3, 0.05, 2.0)
    cfg = paper_scenario("fast-loose-sharp")
    assert (cfg.controller.A, cfg.cost.A_x, cfg.cost.alpha_x) == (-3.0, 0.1, 6.0)
    assert cfg.name == "fast-loose-sharp" and cfg.T == 10.0 and cfg.dt_h == 0.05


def test_unknown_preset_lists_valid_names():
    with pytest.raises(ValueError, match="fast-loose-sharp.*slow-strict-soft"):
        paper_scenario("fast-loose")


def test_run_scenario_rejects_non_config():
    with pytest.raises(ValueError, match="cfg"):
        run_scenario({"T": 1.0})


def test_result_follows_the_contract(paper_results):
    cfg = paper_scenario("fast-loose-sharp")
    res = paper_results["fast-loose-sharp"]
    assert res.status == "ok" and res.reason == "" and res.diverged_step == -1
    shapes = result_shapes(cfg)
    assert set(res.arrays) == set(shapes)
    for name, shape in shapes.items():
        assert res.arrays[name].shape == shape, name
        assert res.arrays[name].dtype == np.float64, name
    assert tuple(res.metrics) == METRIC_NAMES
    assert res.metrics["wall_time_s"] > 0
    for name in ("x_realized", "x_optimized", "force", "grad_norm", "jtj_eigenvalues"):
        assert np.all(np.isfinite(res.arrays[name])), name
    # the plan of each horizon starts at the realized state: x_1 = q, x_2 = q + Δt_h q̇
    n0 = (np.arange(shapes["t_horizon"][0]) * cfg.steps_per_interval)
    np.testing.assert_array_equal(res.x_plan[:, 0], res.x_realized[n0])
    np.testing.assert_allclose(res.x_plan[:, 1], res.x_realized[n0] + cfg.dt_h * res.v_realized[n0],
                               rtol=0, atol=1e-15)
    # x_optimized at the horizon starts is x_1; the eigenvalues are those of the final iterate
    np.testing.assert_array_equal(res.x_optimized[n0], res.x_plan[:, 0])
    assert np.all(res.jtj_eigenvalues >= 0) and np.all(np.diff(res.jtj_eigenvalues, axis=1) >= 0)
    # metrics recomputed from the arrays
    d = res.x_realized - res.x_nominal
    assert res.metrics["rms_realized_nominal"] == pytest.approx(np.sqrt(np.mean(d * d)))
    assert res.metrics["max_abs_force"] == pytest.approx(np.max(np.abs(res.force)))
    assert res.metrics["final_grad_norm_max"] == pytest.approx(np.max(res.grad_norm[:, -1]))


def test_constraint_residual_is_that_of_the_plan(paper_results):
    """‖g‖ per horizon equals the dynamics residual of the stored plan (generator model)."""
    cfg = paper_scenario("fast-strict-soft")
    res = paper_results["fast-strict-soft"]
    m, k, l, b = 0.9, 90.0, 0.4, 0.7
    X, U, dt = res.x_plan, res.u_plan, cfg.dt_h
    xa, xb, xc = X[:, :-2], X[:, 1:-1], X[:, 2:]
    f = (-k * xa - l * xa**3 - b * (xb - xa) / dt + U) / m
    g = dt * dt * f - (xc - 2 * xb + xa)
    np.testing.assert_allclose(res.constraint_residual, np.linalg.norm(g, axis=1), rtol=1e-9)


def test_paper_scenarios_bounded_with_the_paper_orderings(paper_results):
    """All 8 bounded over T = 10 s; strict tighter than loose on optimized−nominal; fast
    tighter than slow on realized−optimized; realized follows optimized closely; after the
    initial jump the realized curve stays within the cost width of the nominal."""
    for name, res in paper_results.items():
        assert res.status == "ok", (name, res.reason)
        m = res.metrics
        assert m["max_abs_realized_nominal"] < 0.2, name
        assert m["rms_realized_optimized"] < 0.2 * m["rms_realized_nominal"], name
        # after the initial transient the realized motion stays within the cost width A_x of
        # the nominal, and the realized−optimized error is well below its initial jump
        cfg = paper_scenario(name)
        late = np.abs(res.x_realized[2000:] - res.x_nominal[2000:]).max()
        assert late < cfg.cost.A_x, name
        d_ro = np.abs(res.x_realized - res.x_optimized)
        assert d_ro[2000:].max() < 0.7 * d_ro[:1000].max(), name
    for speed in ("fast", "slow"):
        for shape in ("sharp", "soft"):
            strict = paper_results[f"{speed}-strict-{shape}"].metrics["rms_optimized_nominal"]
            loose = paper_results[f"{speed}-loose-{shape}"].metrics["rms_optimized_nominal"]
            assert strict < loose, (speed, shape, strict, loose)
    for tol in ("loose", "strict"):
        for shape in ("sharp", "soft"):
            fast = paper_results[f"fast-{tol}-{shape}"].metrics["rms_realized_optimized"]
            slow = paper_results[f"slow-{tol}-{shape}"].metrics["rms_realized_optimized"]
            assert fast < slow, (tol, shape, fast, slow)


def test_exact_model_without_adaptation_realizes_the_desired_acceleration():
    """Approximate = Exact and deformation off: realized q̈ = q̈Des to round-off, and the
    realized trajectory is the Euler integral of the desired accelerations."""
    base = paper_scenario("fast-loose-sharp")
    cfg = config_replace(base, {"T": 1.0, "approximate.params.m": 1.0,
                                "approximate.params.k": 100.0, "approximate.params.l": 0.5,
                                "approximate.params.b": 1.2, "controller.adaptive": False})
    res = run_scenario(cfg)
    assert res.status == "ok"
    np.testing.assert_allclose(res.acc_realized, res.acc_desired, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(res.acc_deformed, res.acc_desired)
    q, v = res.x_realized, res.v_realized
    np.testing.assert_allclose(q[1:], q[:-1] + cfg.dt * v[:-1], rtol=0, atol=1e-15)
    np.testing.assert_allclose(v[1:], v[:-1] + cfg.dt * res.acc_desired, rtol=0, atol=1e-12)


def test_adaptation_beats_no_adaptation_on_tracking_error():
    """Paper mismatch (Table 1): the controller tracks the optimized trajectory tighter with
    the deformation on than with the plain approximate-model inverse (same nominal)."""
    for name in ("fast-loose-sharp", "fast-strict-soft"):
        on = run_scenario(paper_scenario(name))
        off = run_scenario(config_replace(paper_scenario(name), {"controller.adaptive": False}))
        assert on.status == "ok"
        if off.status == "ok":
            assert (on.metrics["rms_realized_optimized"]
                    < 0.5 * off.metrics["rms_realized_optimized"]), name
        else:
            assert off.status == "diverged"


def test_same_config_gives_bit_identical_results():
    cfg = config_replace(paper_scenario("slow-strict-sharp"), {"T": 1.0})
    a, b = run_scenario(cfg), run_scenario(cfg)
    assert a.status == b.status
    for name in a.arrays:
        assert a.arrays[name].tobytes() == b.arrays[name].tobytes(), name
    for name in METRIC_NAMES[:-1]:
        assert a.metrics[name] == b.metrics[name] or (math.isnan(a.metrics[name])
                                                      and math.isnan(b.metrics[name]))


@pytest.mark.parametrize("name, sensitive", [("fast-loose-sharp", True),
                                             ("fast-strict-soft", True),
                                             ("slow-loose-sharp", False)])
def test_fast_presets_amplify_a_tiny_perturbation_and_slow_ones_do_not(name, sensitive):
    """docs/method.md §5.6: v0 = 1e-12 m/s instead of 0 moves a fast preset's motion by
    percent within 10 s, a slow preset's by round-off (why the kernel keeps the reference's
    operations bit for bit: any reordering would move the fast figures)."""
    cfg = paper_scenario(name)
    a = run_scenario(cfg).arrays["x_realized"]
    b = run_scenario(config_replace(cfg, {"v0": cfg.v0 + 1e-12})).arrays["x_realized"]
    moved = np.max(np.abs(a - b)) / np.max(np.abs(a))
    if sensitive:
        assert moved > 1e-3
    else:
        assert moved < 1e-9


def test_literal_one_dt_reading_diverges_and_is_reported():
    """Δt_h = Δt with block chaining (docs/method.md §6.1, the literal reading): status "diverged"
    with the step and reason; arrays keep their shapes, NaN after the divergence."""
    cfg = config_replace(paper_scenario("fast-loose-sharp"),
                         {"dt_h": 1e-3, "chaining": "block", "T": 1.0})
    res = run_scenario(cfg)
    assert res.status == "diverged"
    n = res.diverged_step
    assert 0 < n < cfg.n_steps and "bound_x" in res.reason
    for name, shape in result_shapes(cfg).items():
        assert res.arrays[name].shape == shape
    assert np.all(np.isfinite(res.x_realized[:n + 1]))
    assert np.all(np.isnan(res.x_realized[n + 2:])) and np.all(np.isnan(res.force[n + 1:]))
    assert not (abs(res.x_realized[n + 1]) <= cfg.bound_x)
    done = solved(res.solver_status)
    assert done.sum() < res.solver_status.shape[0]
    assert np.all(res.solver_status[~done] == closed_loop.STATUS_NOT_SOLVED)
    assert np.all(np.isnan(res.x_plan[~done]))
    assert math.isfinite(res.metrics["rms_realized_nominal"])


def test_small_bound_reports_divergence_at_the_first_exceeding_step():
    cfg = config_replace(paper_scenario("fast-loose-sharp"), {"bound_x": 0.05, "T": 1.0})
    res = run_scenario(cfg)
    assert res.status == "diverged"
    n = res.diverged_step
    assert np.all(np.abs(res.x_realized[:n + 1]) <= 0.05)
    assert np.abs(res.x_realized[n + 1]) > 0.05 or "plan" in res.reason


def test_unexpected_error_gives_failed_status(monkeypatch):
    def boom(*args, **kwargs):
        raise RuntimeError("solver exploded")

    monkeypatch.setattr(closed_loop, "loop_kernels", boom)
    cfg = config_replace(paper_scenario("fast-loose-sharp"), {"T": 0.2})
    res = run_scenario(cfg)
    assert res.status == "failed" and "RuntimeError: solver exploded" in res.reason
    assert set(res.arrays) == set(result_shapes(cfg))
    assert tuple(res.metrics) == METRIC_NAMES and res.metrics["wall_time_s"] >= 0


class _RecordingPlanner(EnginePlanner):
    def __init__(self, cfg):
        super().__init__(cfg)
        self.records = []

    def plan(self, x1, x2, xn, z0):
        out = super().plan(x1, x2, xn, z0)
        prob = HorizonProblem(self.model, self.cost, self.cfg.dt_h, (x1, x2), xn)
        n_neg = int(np.sum(np.linalg.eigvalsh(prob.jacobian(out.z)) < 0))
        self.records.append((out.status, out.is_minimum, n_neg))
        return out


@pytest.mark.slow
def test_newton_in_the_loop_reports_its_kkt_points():
    """Newton either keeps the loop bounded, or the run reports the divergence; every horizon
    it calls converged is a minimum (exactly N−2 negative eigenvalues of J, i.e. a positive
    definite reduced Hessian), and a non-minimum KKT point is flagged, never passed as ok."""
    for name in ("fast-loose-sharp", "fast-loose-soft"):
        cfg = config_replace(paper_scenario(name), {"solver.method": "newton", "T": 7.0})
        planner = _RecordingPlanner(cfg)
        res = simulate(cfg, planner)
        assert res.status in ("ok", "diverged")
        if res.status == "diverged":
            assert res.diverged_step >= 0 and res.reason
        assert res.arrays["grad_norm"].shape[1] == cfg.solver.newton_max_iter + 1
        for code, is_min, n_neg in planner.records:
            if code == SolverStatus.CONVERGED:
                assert is_min is True and n_neg == cfg.N - 2
            if is_min is False:
                assert code != SolverStatus.CONVERGED
        stat = res.solver_status[solved(res.solver_status)]
        np.testing.assert_array_equal(stat, [r[0] for r in planner.records])


@pytest.mark.parametrize("changes", [
    {"chaining": "block"}, {"controller.accel_source": "model"}, {"solver.warm_start": True},
    {"solver.method": "anderson"}, {"eigenvalues": False},
    {"nominal.kind": "samples", "nominal.values": (0.0, 0.1, 0.2, 0.1), "nominal.sample_dt": 0.1},
])
def test_options_run_with_contract_shapes(changes):
    cfg = config_replace(paper_scenario("slow-loose-soft"), {"T": 0.5, **changes})
    res = run_scenario(cfg)
    assert res.status == "ok", res.reason
    for name, shape in result_shapes(cfg).items():
        assert res.arrays[name].shape == shape
    if cfg.eigenvalues:
        assert np.all(np.isfinite(res.jtj_eigenvalues))
    else:
        assert np.all(np.isnan(res.jtj_eigenvalues))
    if cfg.nominal.kind == "samples":
        np.testing.assert_allclose(res.x_nominal[::100], [0.0, 0.1, 0.2, 0.1, 0.1, 0.1])


def test_preset_is_the_default_config_plus_axes_and_overrides():
    from fptmpc.engine.presets import PRESET_OVERRIDES

    cfg = paper_scenario("slow-strict-sharp")
    expect = config_replace(ScenarioConfig(), {"name": "slow-strict-sharp", "controller.A": -0.3,
                                               "cost.A_x": 0.05, "cost.alpha_x": 6.0,
                                               **PRESET_OVERRIDES})
    assert cfg == expect


def _cli(argv):
    parser = argparse.ArgumentParser(prog="fptmpc")
    add_scenario_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


def test_cli_scenario_json(capsys, paper_results):
    rc = _cli(["scenario", "slow-loose-sharp", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["status"] == "ok" and out["name"] == "slow-loose-sharp"
    for key in ("rms_realized_nominal", "rms_optimized_nominal", "rms_realized_optimized",
                "max_abs_force", *METRIC_NAMES):
        assert isinstance(out[key], float), key
    ref = paper_results["slow-loose-sharp"].metrics
    assert out["rms_realized_nominal"] == ref["rms_realized_nominal"]


def test_cli_scenario_text_and_bad_name(capsys):
    rc = _cli(["scenario", "fast-strict-sharp"])
    text = capsys.readouterr().out
    assert rc == 0 and text.startswith("scenario fast-strict-sharp: ok")
    assert "rms_realized_optimized" in text
    with pytest.raises(SystemExit) as exc:
        _cli(["scenario", "medium-loose-sharp"])
    assert exc.value.code == 2
    assert "invalid choice" in capsys.readouterr().err


def _vanderpol(cfg, approx_equals_exact=False):
    ch = {}
    params = {"exact": (1.0, 4.0, 1.0), "approximate": (1.2, 5.0, 1.3),
              "generator": (0.9, 3.5, 0.8)}
    if approx_equals_exact:
        params["approximate"] = params["exact"]
    for part, (m, k, mu) in params.items():
        ch.update({f"{part}.kind": "vanderpol", f"{part}.params.m": m,
                   f"{part}.params.k": k, f"{part}.params.mu": mu})
    return config_replace(cfg, {"nominal.omega": 2.0, **ch})


@pytest.mark.slow
def test_loop_is_generic_over_the_plant():
    """Van der Pol plant, controller model and generator: bounded, and with Approximate =
    Exact and adaptation off the realized acceleration is the desired one to round-off."""
    base = config_replace(paper_scenario("slow-loose-soft"), {"T": 2.0})
    res = run_scenario(_vanderpol(base))
    assert res.status == "ok", res.reason
    assert res.metrics["rms_realized_optimized"] < 0.2 * res.metrics["rms_realized_nominal"]
    exact = run_scenario(_vanderpol(config_replace(base, {"controller.adaptive": False}),
                                    approx_equals_exact=True))
    assert exact.status == "ok"
    np.testing.assert_allclose(exact.acc_realized, exact.acc_desired, rtol=0, atol=1e-9)
