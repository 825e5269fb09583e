"""Bad arguments raise ValueError naming the argument and the allowed range."""

import math

import numpy as np
import pytest

from fptmpc import engine

GEN = engine.Duffing(m=0.9, k=90.0, l=0.4, b=0.7)
COST = engine.TamedPowerCost()
XN = np.zeros(4)


def make(**kw):
    args = dict(model=GEN, cost=COST, dt=0.05, x_init=(0.0, 0.0), x_nominal=XN)
    args.update(kw)
    return engine.HorizonProblem(**args)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"x_nominal": np.zeros(1)}, r"x_nominal: .*N must be >= 4"),
        ({"dt": 0.0}, r"dt: must be a finite number > 0"),
        ({"dt": -1e-3}, r"dt: must be a finite number > 0"),
        ({"dt": float("nan")}, r"dt: must be a finite number > 0"),
        ({"x_init": (0.0, np.inf)}, r"x_init: all values must be finite"),
        ({"x_init": (0.0,)}, r"x_init: expected length 2"),
        ({"x_nominal": [0.0, np.nan, 0.0, 0.0]}, r"x_nominal: all values must be finite"),
        ({"model": "duffing"}, r"model: expected an engine Plant"),
        ({"cost": None}, r"cost: expected TamedPowerCost or PowerCost"),
    ],
)
def test_horizon_problem_rejects(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make(**kwargs)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"A_x": 0.0}, r"A_x: must be > 0"),
        ({"A_u": -1.0}, r"A_u: must be > 0"),
        ({"alpha_x": 0.5}, r"alpha_x: must be >= 1"),
        ({"alpha_u": float("inf")}, r"alpha_u: must be finite"),
        ({"M": 0.0}, r"M: must be > 0"),
        ({"w": -1e-6}, r"w: must be > 0"),
        ({"B_x": -1.0}, r"B_x: must be >= 0"),
    ],
)
def test_cost_rejects(kwargs, match):
    with pytest.raises(ValueError, match=match):
        engine.TamedPowerCost(**kwargs)


def test_models_reject_bad_mass_and_non_numbers():
    with pytest.raises(ValueError, match=r"m: must be > 0"):
        engine.Duffing(m=0.0)
    with pytest.raises(ValueError, match=r"k: must be finite"):
        engine.VanDerPol(k=float("nan"))
    with pytest.raises(ValueError, match=r"b: expected a number"):
        engine.Duffing(b="1.2")


def test_pack_length_mismatch_names_the_part():
    p = make()
    with pytest.raises(ValueError, match=r"u: expected length 4, got 3"):
        p.pack(np.zeros(4), np.zeros(3), np.zeros(4))
    with pytest.raises(ValueError, match=r"z: expected length 12, got 11"):
        p.gradient(np.zeros(11))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"method": "sqp"}, r"method: must be one of fpt, anderson, fpt-scaled, fpt-newton, "
                            r"newton, ipopt"),
        ({"A_opt": 0.1}, r"A_opt: must be < 0"),
        ({"A_opt": "auto"}, r"A_opt: must be 'safe' or a negative number"),
        ({"kappa": 2.5}, r"kappa: must be in \(0, 2\)"),
        ({"iterations": 0}, r"iterations: must be in \[1, 1000000\]"),
        ({"tol": -1.0}, r"tol: must be >= 0"),
        ({"phi": "sin"}, r"phi: must be one of tanh, algebraic"),
        ({"phi_gain": 1.0}, r"phi_gain: must be > 1"),
        ({"method": "anderson", "memory": 0}, r"memory: must be in \[1, 50\]"),
        ({"method": "newton", "max_iter": 0}, r"max_iter: must be in \[1, 100000\]"),
        ({"z0": np.zeros(5)}, r"z: expected length 12"),
        ({"method": "fpt-newton", "step_norm": "max"}, r"step_norm: must be one of plan, all"),
        ({"method": "fpt-scaled", "certificate": 1}, r"certificate: expected true or false"),
        ({"certificate_tol": 0.0}, r"certificate_tol: must be > 0"),
        ({"method": "newton", "tol": 0.0}, r"tol: must be > 0"),
        ({"method": "newton", "iterations": 3}, r"iterations: not an option of method "
                                                r"'newton'"),
        ({"method": "fpt", "max_iter": 3}, r"max_iter: not an option of method 'fpt'"),
    ],
)
def test_solve_horizon_rejects(kwargs, match):
    with pytest.raises(ValueError, match=match):
        engine.solve_horizon(make(), **kwargs)


@pytest.mark.parametrize(
    "changes, match",
    [
        ({"N": 3}, r"N: must be in \[4, 10000000\]"),
        ({"dt": 0.0}, r"dt: must be > 0"),
        ({"dt_h": 0.0015}, r"dt_h: must be a whole multiple of dt"),
        ({"cost.A_x": -0.1}, r"cost.A_x: must be > 0"),
        ({"cost.alpha_x": 0.5}, r"cost.alpha_x: must be >= 1"),
        ({"controller.A": 3.0}, r"controller.A: must be < 0"),
        ({"solver.method": "sqp"}, r"solver.method: must be one of"),
        ({"solver.kappa": 2.0}, r"solver.kappa: must be in \(0, 2\)"),
        ({"exact.params.m": float("nan")}, r"exact.params.m: must be finite"),
        ({"exact.m": 1.0}, r"exact.m: unknown field .*did you mean exact.params.m"),
        ({"cost.Ax": 0.1}, r"cost.Ax: unknown field"),
        ({"N": 6.5}, r"N: expected int"),
        ({"solver.step_norm": "max"}, r"solver.step_norm: must be one of plan, all"),
        ({"solver.certificate_tol": 0.0}, r"solver.certificate_tol: must be > 0"),
        ({"solver.certificate": 1}, r"solver.certificate: expected bool"),
        ({"solver.ipopt_max_iter": 0}, r"solver.ipopt_max_iter: must be in \[1, 100000\]"),
        ({"solver.ipopt_tol": -1e-9}, r"solver.ipopt_tol: must be > 0"),
    ],
)
def test_scenario_config_rejects(changes, match):
    with pytest.raises(ValueError, match=match):
        engine.config_replace(engine.ScenarioConfig(), changes)


def test_numpy_scalars_are_accepted_and_bad_sequences_name_the_argument():
    """NumPy scalars work wherever Python numbers do; a sequence that is not numbers names
    the argument."""
    prob = engine.HorizonProblem(model=engine.Duffing(m=np.float32(0.9), k=np.int64(90)),
                                 cost=engine.TamedPowerCost(A_x=np.float64(0.1)),
                                 dt=np.float32(0.05), x_init=(0.0, 0.0),
                                 x_nominal=np.zeros(4))
    sol = engine.solve_horizon(prob, method="fpt", iterations=np.int64(5), tol=np.float32(0))
    assert sol.iterations == 5
    cfg = engine.config_replace(engine.ScenarioConfig(), {"N": np.int64(8),
                                                          "cost.A_x": np.float32(0.05)})
    assert cfg.N == 8 and cfg.cost.A_x == pytest.approx(0.05)
    with pytest.raises(ValueError, match=r"^x_init: expected real numbers"):
        engine.HorizonProblem(model=engine.Duffing(), cost=engine.TamedPowerCost(), dt=0.05,
                              x_init=("a", "b"), x_nominal=np.zeros(4))


def test_config_replace_takes_a_table_of_plant_parameters():
    from fptmpc.engine.config import ScenarioConfig, config_replace

    cfg = config_replace(ScenarioConfig(), {"generator.params": {"k": 80.0, "b": 0.5}})
    assert cfg.generator.params["k"] == 80.0 and cfg.generator.params["b"] == 0.5
    assert cfg == config_replace(ScenarioConfig(), {"generator.params.k": 80.0,
                                                    "generator.params.b": 0.5})
    with pytest.raises(ValueError, match=r"^generator.params.zz: "):
        config_replace(ScenarioConfig(), {"generator.params": {"zz": 1.0}})


def test_plant_validation_is_built_once_per_input_and_still_refuses_every_time():
    """Configs build each distinct plant once (a 10,000-scenario study built the same three
    plants 90,000 times); a bad parameter is refused at every build, and two plant classes
    registered under one kind in turn are never mixed up."""
    from fptmpc.engine import registry
    from fptmpc.engine.config import ScenarioConfig, config_replace
    from fptmpc.engine.models import Duffing, Param, Plant

    for _ in range(2):  # the refusal is not remembered as a success
        with pytest.raises(ValueError, match=r"^exact.params.m: must be > 0"):
            config_replace(ScenarioConfig(), {"exact.params.m": -1.0})
    # equal as dict keys, different in a config's JSON and id: each keeps its own sign
    for first, second in ((0.0, -0.0), (-0.0, 0.0)):
        a = config_replace(ScenarioConfig(), {"exact.params.l": first})
        b = config_replace(ScenarioConfig(), {"exact.params.l": second})
        assert math.copysign(1, a.exact.params["l"]) == math.copysign(1, first)
        assert math.copysign(1, b.exact.params["l"]) == math.copysign(1, second)
    built = []

    class Counting(Duffing):
        def __init__(self, **params):
            built.append(params)
            super().__init__(**params)

    class WithC(Plant):
        derivs = Duffing.derivs
        PARAMS = (*Duffing.PARAMS, Param("c", 3.0))

    registry.register_plant("test-counting", Counting)
    try:
        configs = [config_replace(ScenarioConfig(), {"exact.kind": "test-counting",
                                                     "controller.A": a})
                   for a in (-1.0, -0.8, -0.6, -0.4)]
        assert {c.exact.params["k"] for c in configs} == {Duffing().params["k"]}
        assert 1 <= len(built) <= 2  # once per distinct input (a second for exact's start
        registry.register_plant("test-counting", WithC, replace=True)  # check, at most)
        other = config_replace(ScenarioConfig(), {"exact.kind": "test-counting"})
        assert other.exact.params["c"] == 3.0  # the new class, not the remembered one
        assert "c" not in configs[0].exact.params
    finally:
        registry.unregister_plant("test-counting")


def test_frozen_map_views_match_a_dict():
    from fptmpc.engine.config import FrozenMap

    m = FrozenMap({"b": 1.0, "a": 2})
    assert list(m.items()) == [("b", 1.0), ("a", 2)] and list(m.values()) == [1.0, 2]
    assert m.items() == {"a": 2, "b": 1.0}.items() and dict(m) == {"b": 1.0, "a": 2}
    assert "a" in m and "z" not in m and m.get("z") is None and len(m) == 2
