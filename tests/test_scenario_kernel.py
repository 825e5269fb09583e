"""The one-kernel scenario (run_scenario) against the Python reference loop (simulate).

Both run the same horizon-solver and controller kernels; what the kernel adds is the
orchestration (re-planning, chaining, warm starts, divergence handling, eigenvalue
recording, metrics).  Arrays must agree bit for bit; metrics to 1e-12 (the kernel sums
sequentially, NumPy pairwise).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fptmpc.engine.closed_loop import run_scenario, simulate
from fptmpc.engine.config import config_replace
from fptmpc.engine.presets import PAPER_SCENARIOS, paper_scenario
from fptmpc.engine.result import METRIC_NAMES
from fptmpc.engine.status import SolverStatus


def _same(cfg):
    fast, ref = run_scenario(cfg), simulate(cfg)
    assert (fast.status, fast.reason, fast.diverged_step) == \
        (ref.status, ref.reason, ref.diverged_step)
    assert set(fast.arrays) == set(ref.arrays)
    for name in ref.arrays:
        np.testing.assert_array_equal(fast.arrays[name], ref.arrays[name], err_msg=name)
    for m in METRIC_NAMES[:-1]:
        a, b = fast.metrics[m], ref.metrics[m]
        assert (math.isnan(a) and math.isnan(b)) or a == pytest.approx(b, rel=1e-12, abs=0), m
    return fast


@pytest.mark.parametrize("name", PAPER_SCENARIOS)
def test_kernel_equals_reference_on_the_paper_presets(name):
    res = _same(paper_scenario(name))
    assert res.status == "ok"


@pytest.mark.parametrize("changes", [
    {"solver.method": "anderson"},
    {"solver.method": "newton"},
    {"dt_h": 0.001, "chaining": "block"},                      # the literal reading: diverges
    {"dt_h": 0.001, "chaining": "block", "controller.accel_source": "model"},
    {"chaining": "block"},
    {"solver.warm_start": True},
    {"controller.adaptive": False},                             # diverges (k̂ − k > Λ² m̂)
    {"solver.A_opt_mode": "fixed", "solver.A_opt": -0.01, "solver.tol": 0.5},
    {"exact.integrator": "rk4", "exact.u_min": -40.0, "exact.u_max": 40.0},
    {"N": 9, "eigenvalues": False},
])
def test_kernel_equals_reference_on_variants(changes):
    _same(config_replace(paper_scenario("fast-strict-soft"), {"T": 3.0, **changes}))


def test_actuator_limits_are_recorded_in_the_metrics():
    cfg = config_replace(paper_scenario("fast-loose-sharp"),
                         {"T": 2.0, "exact.u_min": -30.0, "exact.u_max": 30.0})
    res = run_scenario(cfg)
    f, req = res.arrays["force"], res.arrays["force_requested"]
    assert np.max(np.abs(f)) <= 30.0 and np.max(np.abs(req)) > 30.0
    assert res.metrics["saturation_fraction"] == pytest.approx(np.mean(f != req), rel=1e-15)
    assert 0.0 < res.metrics["saturation_fraction"] < 1.0


def test_a_generator_that_cannot_be_evaluated_fails_the_scenario():
    """generator.m = 1e-300: ‖∇Φ‖ is not finite at the start of every horizon.  v0.1 tracked
    the nominal and reported "ok"; the scenario is failed with the reason."""
    cfg = config_replace(paper_scenario("fast-loose-sharp"), {"T": 1.0,
                                                              "generator.params.m": 1e-300})
    for res in (run_scenario(cfg), simulate(cfg)):
        assert res.status == "failed"
        assert "horizon 0" in res.reason and "non-finite" in res.reason
        assert res.arrays["solver_status"][0] == SolverStatus.NONFINITE
