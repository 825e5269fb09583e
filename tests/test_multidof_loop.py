"""The closed loop for plants with d > 1 coordinates (engine.closed_loop_vec,
docs/method.md §10.6): the two-link arm with a Table-1-like mismatch, a three-mass
expression chain, every solver, divergence, and studies of d > 1 plants."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fptmpc import engine
from fptmpc.engine.config import SOLVER_METHODS, config_replace
from fptmpc.engine.result import metric_names, result_shapes

#: each process compiles the d > 1 kernels (not cached on disk): slow
pytestmark = pytest.mark.slow

#: the exact arm's masses and inertias (engine.TwoLinkArm defaults)
EXACT = {"m1": 1.0, "m2": 1.0, "I1": 1.0 / 12.0, "I2": 1.0 / 12.0}


def arm(approx: float = 1.2, gen: float = 0.9, **changes) -> engine.ScenarioConfig:
    """The arm in all three roles: approximate masses/inertias ×``approx``, generator
    ×``gen``, tracking q1 = 0.3 sin 2t, q2 = 0.2 sin 3t [rad] for 2 s with Newton-KKT."""
    ch = {f"{r}.kind": "arm2" for r in ("exact", "approximate", "generator")}
    ch.update({"T": 2.0, "solver.method": "newton", "nominal.amplitude": [0.3, 0.2],
               "nominal.omega": [2.0, 3.0], "controller.Lambda": 5.0, "controller.A": -1.0,
               "controller.phi_gain": 2.0, "cost.A_x": 0.05, "cost.A_u": [50.0, 20.0]})
    for k, v in EXACT.items():
        ch[f"approximate.params.{k}"] = approx * v
        ch[f"generator.params.{k}"] = gen * v
    ch.update(changes)
    return config_replace(engine.ScenarioConfig(), ch)


def test_the_arm_tracks_and_adaptation_beats_computed_torque():
    on, off = engine.run_scenario(arm()), engine.run_scenario(arm(**{
        "controller.adaptive": False}))
    for r in (on, off):
        assert r.status == "ok", r.reason
        assert r.diverged_step == -1
    cfg = arm()
    for name, shape in result_shapes(cfg).items():
        assert on.arrays[name].shape == shape, name
    assert on.arrays["x_realized"].shape == (2001, 2)
    assert tuple(on.metrics) == metric_names(("q1", "q2"), ("tau1", "tau2"))
    m, m0 = on.metrics, off.metrics
    # bounded: the plan stays within 0.05 rad of the nominal, the arm within 2 mrad of the plan
    assert m["max_abs_realized_nominal"] < 0.05
    assert m["max_abs_realized_optimized"] < 2e-3
    # the +20 % model's computed torque alone tracks the plan about ten times worse
    assert m["rms_realized_optimized"] < 0.2 * m0["rms_realized_optimized"]
    assert m["rms_realized_nominal"] < m0["rms_realized_nominal"]
    for c in ("q1", "q2"):
        assert m[f"rms_realized_optimized[{c}]"] < m0[f"rms_realized_optimized[{c}]"]
    assert np.all(on.arrays["solver_status"] == 0)  # every horizon converged
    assert m["constraint_residual_max"] < 1e-9
    # the norm metric is the RMS of the Euclidean norm of the error vector
    e = on.arrays["x_realized"] - on.arrays["x_nominal"]
    assert m["rms_realized_nominal"] == pytest.approx(
        math.sqrt(np.mean(np.sum(e * e, axis=1))), rel=1e-12)


def test_without_mismatch_the_deformation_stays_at_rest():
    """Exact = approximate = generator, holding an off-equilibrium pose against gravity
    from rest there, a quadratic tracking cost and no effort cost: every plan is the pose
    (to the solver's tolerance), q̈Des ≈ 0, the realized acceleration is q̈Des, so h ≈ 0
    and the deformation does not move; u is the approximate model's computed torque
    B̂⁻¹(q̈Des − â)."""
    hold = [0.3, -0.2]
    cfg = arm(approx=1.0, gen=1.0, **{"T": 0.5, "nominal.amplitude": 0.0,
                                      "nominal.offset": hold, "q0": hold, "v0": 0.0,
                                      "cost.kind": "power", "cost.alpha_x": 2.0,
                                      "cost.B_u": 0.0, "controller.A": -3.0})
    r = engine.run_scenario(cfg)
    assert r.status == "ok", r.reason
    a = r.arrays
    assert np.max(np.abs(a["x_plan"] - hold)) < 1e-8
    assert np.max(np.abs(a["x_realized"] - hold)) < 1e-9
    assert np.max(np.abs(a["acc_desired"])) < 1e-6
    assert np.max(np.abs(a["acc_deformed"] - a["acc_desired"])) < 1e-7
    np.testing.assert_allclose(a["acc_realized"], a["acc_deformed"], rtol=0, atol=1e-9)
    plant = engine.TwoLinkArm()
    a_hat, B = np.empty(2), np.empty((2, 2))
    for n in range(0, cfg.n_steps, 37):
        type(plant).affine(a["x_realized"][n], a["v_realized"][n], plant.theta, a_hat, B)
        u_ct = np.linalg.solve(B, a["acc_desired"][n] - a_hat)
        np.testing.assert_allclose(a["force"][n], u_ct, rtol=1e-12, atol=1e-9)


def test_run_scenario_is_simulate_bit_for_bit():
    cfg = arm(**{"T": 0.5, "solver.method": "fpt", "controller.accel_source": "model",
                 "chaining": "block"})
    a, b = engine.run_scenario(cfg), engine.simulate(cfg)
    assert a.status == b.status == "ok"
    for name in a.arrays:
        np.testing.assert_array_equal(a.arrays[name], b.arrays[name], err_msg=name)
    for name in a.metrics:
        if name != "wall_time_s":
            assert a.metrics[name] == b.metrics[name] or (
                math.isnan(a.metrics[name]) and math.isnan(b.metrics[name])), name


def test_warm_start_eigenvalues_and_rk4():
    cfg = arm(**{"T": 0.3, "solver.warm_start": True, "exact.integrator": "rk4"})
    r = engine.run_scenario(cfg)
    assert r.status == "ok", r.reason
    ev = r.arrays["jtj_eigenvalues"]
    assert ev.shape == (r.arrays["t_horizon"].shape[0], 3 * 2 * (cfg.N - 2))
    assert np.all(np.isfinite(ev)) and np.all(np.diff(ev, axis=1) >= 0)
    cold = engine.run_scenario(arm(**{"T": 0.3, "exact.integrator": "rk4"}))
    # warm starts from the last plan: Newton needs fewer iterations after the first horizon
    assert r.arrays["solver_iterations"][1:].sum() < cold.arrays["solver_iterations"][1:].sum()


def _chain_role(masses):
    """An expression-plant role: a chain of len(masses) Duffing oscillators between two
    walls, coupled by springs kc (velocities spelt q1_dot, …)."""
    d = len(masses)
    f = []
    for i in range(1, d + 1):
        left = f" - q{i - 1}" if i > 1 else ""
        right = f" - q{i + 1}" if i < d else ""
        f.append(f"(-k*q{i} - kc*(2*q{i}{left}{right}) - l*q{i}**3 - b*q{i}_dot + u{i})/m{i}")
    params = {"k": 100.0, "kc": 20.0, "l": 0.5, "b": 1.2}
    params.update({f"m{i + 1}": m for i, m in enumerate(masses)})
    return {"kind": "expression", "coords": [f"q{i + 1}" for i in range(d)],
            "inputs": [f"u{i + 1}" for i in range(d)], "f": f, "params": params}


def chain(masses, **changes) -> engine.ScenarioConfig:
    """The chain in all three roles, approximate masses +20 %, generator −10 %."""
    d = len(masses)
    ch = {"T": 1.0, "solver.method": "newton", "nominal.amplitude": [0.3, 0.2, 0.1][:d],
          "nominal.omega": [3.0, 4.0, 5.0][:d], "controller.Lambda": 5.0,
          "controller.A": -1.0, "controller.phi_gain": 2.0}
    for role, s in (("exact", 1.0), ("approximate", 1.2), ("generator", 0.9)):
        for k, v in _chain_role([s * m for m in masses]).items():
            ch[f"{role}.{k}"] = v
    ch.update(changes)
    return config_replace(engine.ScenarioConfig(), ch)


def test_a_three_mass_expression_chain_runs():
    cfg = chain((1.0, 1.5, 0.8))
    assert cfg.d == 3
    r = engine.run_scenario(cfg)
    assert r.status == "ok", r.reason
    assert r.arrays["x_realized"].shape == (1001, 3)
    assert r.metrics["max_abs_realized_optimized"] < 0.01
    assert "rms_realized_nominal[q3]" in r.metrics and "rms_force[u3]" in r.metrics


@pytest.mark.parametrize("method", SOLVER_METHODS)
def test_every_solver_runs_a_short_d2_scenario(method):
    if method == "ipopt":  # CasADi traces expression plants' vf, not the arm's
        pytest.importorskip("casadi")
        cfg = chain((1.0, 1.5), **{"T": 0.2, "solver.method": method})
    else:
        cfg = arm(**{"T": 0.2, "solver.method": method})
    assert cfg.d == 2
    r = engine.run_scenario(cfg)
    assert r.status == "ok", r.reason
    assert np.all(r.arrays["solver_status"] >= 0)
    assert np.all(np.isfinite(r.arrays["x_realized"]))


def test_a_huge_nominal_diverges_with_its_step():
    cfg = arm(**{"T": 1.0, "nominal.amplitude": [150.0, 0.2], "nominal.omega": [2.0, 3.0]})
    r = engine.run_scenario(cfg)
    assert r.status == "diverged" and "bound_x" in r.reason
    assert 0 < r.diverged_step < cfg.n_steps
    a = r.arrays
    assert np.all(np.isnan(a["x_realized"][r.diverged_step + 2:]))
    assert np.isfinite(a["x_realized"][r.diverged_step]).all()
    # simulate tells the same story, without raising
    s = engine.simulate(cfg)
    assert (s.status, s.reason, s.diverged_step) == (r.status, r.reason, r.diverged_step)


def test_a_plant_state_beyond_bound_x_diverges_at_its_step():
    cfg = arm(**{"T": 1.0, "bound_x": 0.25})
    r = engine.run_scenario(cfg)
    assert r.status == "diverged", r.reason
    assert r.reason.startswith(("plant state at step", "plan of horizon"))
    assert r.diverged_step > 0


def test_a_failing_d2_scenario_is_recorded_not_raised(monkeypatch):
    from fptmpc.engine import closed_loop_vec

    def boom(*a, **k):
        raise RuntimeError("planner exploded")

    monkeypatch.setattr(closed_loop_vec, "VectorPlanner", boom)
    r = engine.run_scenario(arm(**{"T": 0.2}))
    assert r.status == "failed" and "planner exploded" in r.reason
    assert tuple(r.metrics) == metric_names(("q1", "q2"), ("tau1", "tau2"))


ARM_STUDY = """
[study]
name = "arm"
[base]
T = 0.2
solver.method = "newton"
nominal.amplitude = [0.3, 0.2]
cost.A_u = [50.0, 20.0]
[base.exact]
kind = "arm2"
[base.approximate]
kind = "arm2"
params = { m1 = 1.2, m2 = 1.2 }
[base.generator]
kind = "arm2"
[grid]
"controller.A" = [-0.3, -1.0]
"""


def test_a_d2_study_runs_at_the_metrics_level(tmp_path):
    from fptmpc.analysis.reader import open_study
    from fptmpc.cli import main

    study = tmp_path / "arm.toml"
    study.write_text(ARM_STUDY + '[store]\nlevel = "metrics"\n')
    out = tmp_path / "arm.h5"
    assert main(["run", str(study), "--serial", "-o", str(out)]) == 0
    with open_study(out) as st:
        assert len(st) == 2
        assert list(st.column("status")) == ["ok", "ok"]
        rms = st.metric_column("rms_realized_nominal")
        assert np.all(np.isfinite(rms)) and np.all(rms > 0)


@pytest.mark.parametrize("level", ["summary", "full"])
def test_a_d2_study_is_accepted_at_the_array_levels(level):
    """Since issue 20 part 5 a study file keeps d > 1 arrays (tests/test_multidof_store.py);
    only a study mixing plants of different coordinates is refused."""
    from fptmpc.studies.spec import check_store_level, parse_study

    st = parse_study(ARM_STUDY, source="arm.toml")
    check_store_level(st, type(st.store)(level=level))
