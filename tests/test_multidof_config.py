"""Per-coordinate config fields, the rules between them and the d > 1 result layout
(docs/method.md §10.4–§10.5), with the two-mass test plant of tests/multidof_plants.py."""

from __future__ import annotations

import json

import numpy as np
import pytest
from multidof_plants import Chain2, Chain2NonAffine

from fptmpc.engine import registry
from fptmpc.engine.closed_loop import scenario_metrics
from fptmpc.engine.config import (
    ConfigError,
    ScenarioConfig,
    config_from_dict,
    config_replace,
    config_to_flat,
    describe_fields,
    plant_coordinates,
)
from fptmpc.engine.presets import PAPER_SCENARIOS, paper_scenario
from fptmpc.engine.result import METRIC_NAMES, error_metrics, metric_names, result_shapes

ROLES = ("exact", "approximate", "generator")


@pytest.fixture(autouse=True)
def chain_kinds():
    registry.register_plant("chain2", Chain2, replace=True)
    registry.register_plant("chain2-nonaffine", Chain2NonAffine, replace=True)
    yield
    registry.unregister_plant("chain2")
    registry.unregister_plant("chain2-nonaffine")


def two_dof(**changes) -> ScenarioConfig:
    base = {f"{r}.kind": "chain2" for r in ROLES}
    base.update(changes)
    return config_replace(ScenarioConfig(), base)


def err(changes, base=None) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        config_replace(base or two_dof(), changes)
    assert "\n" not in str(info.value)
    return info.value


def test_scalars_apply_to_every_coordinate_and_lists_are_kept():
    cfg = two_dof(**{"cost.A_x": [0.1, 0.05], "cost.alpha_u": 2.0, "q0": [0.1, -0.2],
                     "exact.u_min": [-5.0, -3.0], "exact.u_max": 4.0,
                     "nominal.amplitude": [0.4, 0.2], "nominal.omega": 5.0})
    assert cfg.d == 2 and plant_coordinates(cfg) == (("q1", "q2"), ("u1", "u2"))
    assert cfg.cost.A_x == (0.1, 0.05) and cfg.cost.alpha_u == 2.0 and cfg.q0 == (0.1, -0.2)
    flat = config_to_flat(cfg)
    assert flat["cost.A_x"] == [0.1, 0.05] and flat["exact.u_min"] == [-5.0, -3.0]
    back = config_from_dict(json.loads(json.dumps(flat)))
    assert back == cfg and config_to_flat(back) == flat
    named = two_dof(**{f"{r}.coords": ["a", "b"] for r in ROLES},
                    **{f"{r}.inputs": ["fa", "fb"] for r in ROLES})
    assert plant_coordinates(named) == (("a", "b"), ("fa", "fb"))
    assert config_to_flat(named)["exact.coords"] == ["a", "b"]


def test_d1_configs_their_json_and_ids_are_as_before():
    cfg = ScenarioConfig()
    flat = config_to_flat(cfg)
    assert not any(k.endswith((".coords", ".inputs")) for k in flat)
    assert cfg.d == 1 and plant_coordinates(cfg) == (("x",), ("u",))
    # a one-entry list for d = 1 is stored as its value: same config, same JSON
    one = config_replace(cfg, {"cost.A_x": [0.1], "q0": [0.0], "exact.u_max": [np.inf]})
    assert one == cfg and json.dumps(config_to_flat(one), sort_keys=True) == \
        json.dumps(flat, sort_keys=True)
    assert isinstance(one.cost.A_x, float) and isinstance(one.q0, float)
    for name in PAPER_SCENARIOS:  # scalars stay floats in the JSON of every preset
        flat = config_to_flat(paper_scenario(name))
        assert all(not isinstance(v, list) for k, v in flat.items() if k != "nominal.values")


@pytest.mark.parametrize("path,value", [
    ("cost.A_x", [0.1, 0.2, 0.3]), ("cost.B_u", [1.0]), ("q0", [0.0, 0.0, 0.0]),
    ("exact.u_min", [-1.0]), ("nominal.phase", [0.0, 0.1, 0.2]), ("v0", [1.0])])
def test_a_list_must_have_one_entry_per_coordinate(path, value):
    e = err({path: value})
    assert e.path == path and f"a list of {len(value)} values" in e.problem
    assert "2 " in e.problem and ("q1, q2" in e.problem or "u1, u2" in e.problem)


def test_a_list_on_a_one_coordinate_plant_is_refused_naming_the_field():
    e = err({"cost.A_x": [0.1, 0.05]}, ScenarioConfig())
    assert e.path == "cost.A_x" and "1 coordinates (x)" in e.problem


def test_elements_are_checked_by_the_fields_own_check():
    e = err({"cost.A_x": [0.1, -0.05]})
    assert e.path == "cost.A_x[1]" and e.problem == "must be > 0, got -0.05"
    e = err({"cost.A_x": []})
    assert e.path == "cost.A_x" and "empty list" in e.problem
    e = err({"exact.u_min": [-1.0, 2.0], "exact.u_max": [1.0, 1.0]})
    assert e.path == "exact.u_min" and "input 2" in e.problem


def test_the_roles_must_agree_on_d_and_be_fully_actuated():
    e = err({"approximate.kind": "duffing"})
    assert e.path == "approximate.coords" and "disagree on the number of coordinates" in \
        e.problem and "exact 2 (q1, q2)" in e.problem and "approximate 1 (x)" in e.problem
    e = err({"exact.coords": ["a", "b"], "exact.inputs": ["f"]})
    assert e.path == "exact.inputs" and "underactuated" in e.problem
    e = err({"exact.coords": ["a", "a"]})
    assert e.path == "exact.coords[1]" and "twice" in e.problem
    e = err({"exact.coords": ["a", "b", "c"], "exact.inputs": ["f", "g", "h"]})
    assert e.path == "exact.coords" and "2 coordinates" in e.problem
    e = err({"exact.coords": ["a"], "exact.inputs": ["f"]}, ScenarioConfig())
    assert e.path == "exact.coords" and "name their own coordinates" in e.problem


def test_a_non_affine_approximate_model_is_refused_for_d_gt_1():
    e = err({"approximate.kind": "chain2-nonaffine"})
    assert e.path == "approximate.kind" and "affine in the inputs" in e.problem
    cfg = two_dof(**{"exact.kind": "chain2-nonaffine", "generator.kind": "chain2-nonaffine"})
    assert cfg.d == 2  # only the controller's model must be affine


def test_list_f_names_are_checked():
    base = {"generator.kind": "expression", "generator.coords": ["q1", "q2"],
            "generator.inputs": ["u1", "u2"], "generator.params": {"k": 1.0}}
    e = err({**base, "generator.f": ["-k*q1 + u1", "-k*q3 + u2"]})
    assert e.path == "generator.f[1]" and "unknown name 'q3'" in e.problem
    e = err({**base, "generator.f": ["-k*q1 + u1", "-k*q3_dot + u2"]})
    assert e.path == "generator.f[1]" and "unknown coordinate 'q3'" in e.problem
    e = err({**base, "generator.f": ["-k*x + u1", "u2"]})
    assert e.path == "generator.f[0]" and "SISO variables" in e.problem
    e = err({**base, "generator.f": ["u1"]})
    assert e.path == "generator.f" and "1 expressions for 2 coordinates" in e.problem
    e = err({"generator.kind": "expression", "generator.f": ["u", "u"]}, ScenarioConfig())
    assert e.path == "generator.f" and "set coords" in e.problem


def test_fields_reference_shows_the_per_coordinate_fields():
    info = {f.path: f for f in describe_fields()}
    for path in ("cost.A_x", "cost.B_u", "exact.u_min", "q0", "nominal.offset"):
        assert "(or a list, one per " in info[path].range, path
        assert "one entry per" in info[path].range
    assert info["exact.coords"].type == "list[str]" and info["exact.coords"].default == []
    assert info["cost.A_x"].type == "float" and info["cost.A_x"].default == 0.1


def test_result_shapes_for_d_gt_1():
    cfg = two_dof(T=0.2)
    sh, sh1 = result_shapes(cfg), result_shapes(ScenarioConfig(T=0.2))
    S, H, N = cfg.n_steps, sh["t_horizon"][0], cfg.N
    assert sh["x_realized"] == (S + 1, 2) and sh["force"] == (S, 2)
    assert sh["x_plan"] == (H, N, 2) and sh["u_plan"] == (H, N - 2, 2)
    assert sh["jtj_eigenvalues"] == (H, 6 * (N - 2)) and sh["t"] == (S + 1,)
    assert sh["grad_norm"] == sh1["grad_norm"] and sh1["x_realized"] == (S + 1,)
    assert sh1["u_plan"] == (H, N - 2)


def test_norm_metrics_are_todays_metrics_bit_for_bit_for_d1():
    rng = np.random.default_rng(3)
    S = 400
    a = {k: rng.normal(size=S + 1) for k in ("x_realized", "x_optimized", "x_nominal")}
    a["x_realized"][300:] = np.nan
    a["force"] = rng.normal(size=S) * 10
    a["force_requested"] = a["force"].copy()
    a["force_requested"][::7] += 1.0
    a["force"][299:] = np.nan
    a["grad_norm"] = np.ones((2, 3))
    a["constraint_residual"] = np.ones(2)
    ref = scenario_metrics(a, 0.0)
    got = error_metrics(a)
    assert set(got) <= set(METRIC_NAMES)
    for k, v in got.items():
        assert v == ref[k] or (np.isnan(v) and np.isnan(ref[k])), k
    assert metric_names() == METRIC_NAMES


def test_vector_metrics_are_norms_over_time_plus_one_per_coordinate():
    S = 100
    t = np.arange(S + 1)
    e = np.stack([3.0 * np.ones(S + 1), 4.0 * np.ones(S + 1)], axis=1)
    a = {"x_nominal": np.zeros((S + 1, 2)), "x_optimized": np.zeros((S + 1, 2)),
         "x_realized": e.copy(), "force": np.ones((S, 2)), "force_requested": np.ones((S, 2))}
    a["x_realized"][0, 1] = 12.0  # ‖(3, 12)‖ = 12.37
    a["force_requested"][5, 1] = 2.0
    m = error_metrics(a, ("q1", "q2"), ("u1", "u2"))
    names = metric_names(("q1", "q2"), ("u1", "u2"))
    assert set(m) == set(names) - {"final_grad_norm_median", "final_grad_norm_max",
                                    "constraint_residual_max", "wall_time_s"}
    assert m["max_abs_realized_nominal"] == pytest.approx(np.hypot(3.0, 12.0))
    ss = np.full(S + 1, 25.0)
    ss[0] = 9.0 + 144.0
    assert m["rms_realized_nominal"] == pytest.approx(np.sqrt(ss.mean()))
    assert m["rms_realized_nominal[q1]"] == 3.0 and m["max_abs_realized_nominal[q2]"] == 12.0
    assert m["rms_force"] == pytest.approx(np.sqrt(2.0)) and m["rms_force[u2]"] == 1.0
    assert m["saturation_fraction"] == 1 / S
    assert len(t) == S + 1
