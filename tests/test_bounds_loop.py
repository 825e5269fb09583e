"""Bounds in the closed loop (issue 22): the bounds.* fields, the planner's box in the
compiled loop and the Python reference, and the anti-windup rule of the controller at a
saturated actuator (a test that fails with the rule switched off)."""

from __future__ import annotations

import numpy as np
import pytest

from fptmpc import engine
from fptmpc.engine.bounds import planner_bounds
from fptmpc.engine.config import config_to_flat
from fptmpc.engine.fields import ConfigError


def saturated_fraction(res) -> float:
    """The table's saturation_fraction metric, checked against the arrays it comes from."""
    f, r = np.asarray(res["force"]), np.asarray(res["force_requested"])
    done = np.isfinite(f) & np.isfinite(r)
    if f.ndim > 1:
        frac = np.count_nonzero((f != r).any(axis=-1) & done.all(axis=-1)) / np.count_nonzero(
            done.all(axis=-1))
    else:
        frac = np.count_nonzero((f != r) & done) / np.count_nonzero(done)
    assert res.metrics["saturation_fraction"] == pytest.approx(frac, abs=1e-12)
    return res.metrics["saturation_fraction"]


def _base(T: float = 2.0, **changes):
    return engine.config_replace(engine.paper_scenario("fast-loose-sharp"), {"T": T, **changes})


def test_defaults_leave_the_scenario_json_and_ids_unchanged():
    flat = config_to_flat(engine.paper_scenario("fast-loose-sharp"))
    assert not any(k.startswith("bounds.") or k == "controller.antiwindup" for k in flat)
    flat = config_to_flat(_base(**{"bounds.u_max": 30.0, "controller.antiwindup": "off"}))
    assert flat["bounds.u_max"] == 30.0 and flat["controller.antiwindup"] == "off"


@pytest.mark.parametrize("changes, field", [
    ({"bounds.u_min": 5.0, "bounds.u_max": 1.0}, "bounds.u_min"),
    ({"bounds.x_min": 0.2, "bounds.x_max": 0.1}, "bounds.x_min"),
    ({"bounds.x_min": 0.1}, "bounds.x_min"),           # q0 = 0 outside
    ({"bounds.x_max": -0.1}, "bounds.x_max"),
    ({"bounds.x_max": 0.05, "v0": 2.0}, "bounds.x_max"),  # q0 + dt_h·v0 = 0.1 outside
    ({"bounds.u_from_actuator": True}, "bounds.u_from_actuator"),  # no actuator limits
    ({"bounds.u_from_actuator": True, "exact.u_max": 5.0, "bounds.u_max": 4.0},
     "bounds.u_from_actuator"),
    ({"bounds.u_max": "high"}, "bounds.u_max"),
    ({"controller.antiwindup": "maybe"}, "controller.antiwindup"),
])
def test_bad_bounds_refused_before_any_work(changes, field):
    with pytest.raises(ConfigError) as err:
        _base(**changes)
    assert err.value.path == field and "\n" not in str(err.value)


def test_u_from_actuator_takes_the_exact_limits():
    cfg = _base(**{"exact.u_min": -7.0, "exact.u_max": 9.0, "bounds.u_from_actuator": True})
    assert planner_bounds(cfg) == {"u_min": -7.0, "u_max": 9.0, "x_min": -np.inf,
                                   "x_max": np.inf}


def _peak() -> float:
    return float(np.nanmax(np.abs(engine.run_scenario(_base()).arrays["force"])))


@pytest.mark.slow
def test_antiwindup_prevents_windup_at_a_saturated_actuator():
    """Force limit 30 % of the unconstrained peak: with the rule the deformed acceleration
    stays at the unconstrained run's size; switched off it winds up against the limit
    (tens of times larger) and the tracking error triples."""
    peak = _peak()
    free = engine.run_scenario(_base())
    ref = float(np.nanmax(np.abs(free.arrays["acc_deformed"])))
    lim = {"exact.u_min": -0.3 * peak, "exact.u_max": 0.3 * peak}
    on = engine.run_scenario(_base(**lim))
    off = engine.run_scenario(_base(**lim, **{"controller.antiwindup": "off"}))
    assert saturated_fraction(on) > 0.2
    assert np.nanmax(np.abs(on.arrays["acc_deformed"])) < 2.0 * ref
    assert np.nanmax(np.abs(off.arrays["acc_deformed"])) > 10.0 * ref  # wind-up, rule off
    assert on.metrics["rms_realized_nominal"] < 0.5 * off.metrics["rms_realized_nominal"]


def test_antiwindup_changes_nothing_without_saturation():
    """Limits above every requested input: on and off give the same bits, and the same
    as no limits at all."""
    peak = _peak()
    lim = {"exact.u_min": -1.5 * peak, "exact.u_max": 1.5 * peak}
    a = engine.run_scenario(_base(**lim))
    b = engine.run_scenario(_base(**lim, **{"controller.antiwindup": "off"}))
    c = engine.run_scenario(_base())
    assert saturated_fraction(a) == 0.0
    for name in a.arrays:
        assert np.array_equal(a.arrays[name], b.arrays[name], equal_nan=True), name
        assert np.array_equal(a.arrays[name], c.arrays[name], equal_nan=True), name


@pytest.mark.slow
@pytest.mark.parametrize("method", ["fpt", "newton"])
def test_planner_bounds_in_the_kernel_equal_the_python_reference(method):
    """A planner box with active u bounds: the compiled loop and engine.simulate agree bit
    for bit, and every plan is inside the box."""
    cfg = _base(T=0.5, **{"solver.method": method, "bounds.u_min": -15.0,
                          "bounds.u_max": 15.0, "bounds.x_min": -0.6, "bounds.x_max": 0.6})
    a = engine.run_scenario(cfg)
    b = engine.simulate(cfg)
    assert a.status == b.status
    for name in ("x_realized", "x_plan", "u_plan", "force", "grad_norm"):
        assert np.array_equal(a.arrays[name], b.arrays[name], equal_nan=True), name
    u = a.arrays["u_plan"]
    assert np.nanmax(u) <= 15.0 and np.nanmin(u) >= -15.0
    x = a.arrays["x_plan"][:, 2:]
    assert np.nanmax(x) <= 0.6 and np.nanmin(x) >= -0.6
    if method == "newton":
        assert np.nanmax(np.abs(u)) == pytest.approx(15.0, abs=1e-6)  # some bound active


@pytest.mark.slow
def test_two_link_arm_antiwindup_and_aware_planner():
    """d = 2 (the arm of tests/test_multidof_loop.py, Newton-KKT): torques limited to 50 %
    of the unconstrained peaks per joint.  Without the rule the deformation winds up and the
    arm leaves the nominal by metres; with it the error stays at centimetres; the aware
    planner (the same limits as per-input bounds) plans within them and tracks better."""
    from test_multidof_loop import arm

    free = engine.run_scenario(arm())
    lim = list(0.5 * np.nanmax(np.abs(free.arrays["force"]), axis=0))
    limits = {"exact.u_min": [-v for v in lim], "exact.u_max": lim}
    on = engine.run_scenario(arm(**limits))
    off = engine.run_scenario(arm(**limits, **{"controller.antiwindup": "off"}))
    aware = engine.run_scenario(arm(**limits, **{"bounds.u_from_actuator": True}))
    assert on.status == off.status == aware.status == "ok"
    assert saturated_fraction(on) > 0.02
    assert on.metrics["rms_realized_nominal"] < 0.1
    assert off.metrics["rms_realized_nominal"] > 1.0  # wind-up with the rule off
    u = aware.arrays["u_plan"]
    assert np.all(np.abs(u[..., 0]) <= lim[0]) and np.all(np.abs(u[..., 1]) <= lim[1])
    assert aware.metrics["rms_realized_nominal"] < on.metrics["rms_realized_nominal"]
