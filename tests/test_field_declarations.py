"""Every config field is declared once; validation, ranges, kernel slots and solver options
derive from the declaration.  The boundary probes are generated from the declarations:
the validator must refuse each value just outside a documented boundary (a ConfigError
whose .path names the field) and accept each value just inside it."""

from __future__ import annotations

import dataclasses
import math
import pickle

import numpy as np
import pytest

from fptmpc import engine
from fptmpc.engine import config, registry
from fptmpc.engine.config import (
    ConfigError,
    ScenarioConfig,
    SolverConfig,
    config_replace,
    field_declaration,
    field_info,
    field_paths,
)
from fptmpc.engine.fields import Real, declared_fields

PATHS = sorted(field_paths())


def test_every_static_field_is_declared_with_a_range_or_choice_set():
    for path in PATHS:
        decl = field_declaration(path)
        assert decl is not None, f"{path} has no declaration"
        assert decl.check.describe(), f"{path}: its check says nothing"
        assert decl.doc, f"{path}: no one-line meaning"
        assert field_info(path).range == decl.range_text()


@pytest.mark.parametrize("path", PATHS)
def test_the_validator_refuses_just_outside_and_accepts_just_inside(path):
    decl = field_declaration(path)
    inside, outside = decl.check.boundaries()
    base = ScenarioConfig()
    for value in outside:
        with pytest.raises(ConfigError) as info:
            config_replace(base, {path: value})
        got = info.value.path  # a list's element is named with its index
        assert got == path or got.startswith(path + "["), (path, value, str(info.value))
    for value in inside:
        try:
            config_replace(base, {path: value})
        except ConfigError as exc:
            # only a documented rule between fields may refuse a value its own check admits
            assert exc.path != path or decl.also, (path, value, str(exc))


def test_plant_parameters_are_refused_at_their_declared_bounds():
    base = ScenarioConfig()
    for kind in ("duffing", "vanderpol"):
        for p in registry.plant_class(kind).param_specs():
            if p.lo is None:
                continue
            cfg = config_replace(base, {"generator.kind": kind})
            path = f"generator.params.{p.name}"
            bad = p.lo if p.lo_open else p.lo - 1e-6 * max(abs(p.lo), 1.0)
            with pytest.raises(ConfigError) as info:
                config_replace(cfg, {path: bad})
            assert info.value.path == path


def test_config_errors_carry_the_path_and_travel_to_workers():
    with pytest.raises(ConfigError) as info:
        config_replace(ScenarioConfig(), {"cost.B_x": -1.0})
    err = info.value
    assert (err.path, err.problem) == ("cost.B_x", "must be >= 0, got -1.0")
    assert str(err) == "cost.B_x: must be >= 0, got -1.0" and isinstance(err, ValueError)
    back = pickle.loads(pickle.dumps(err))
    assert (back.path, back.problem) == (err.path, err.problem)
    with pytest.raises(ConfigError) as info:
        config_replace(ScenarioConfig(), {"exact.params.m": 0.0})
    assert info.value.path == "exact.params.m"
    with pytest.raises(ConfigError) as info:
        config_replace(ScenarioConfig(), {"exact.kind": "nope"})
    assert info.value.path == "exact.kind" and "unknown plant 'nope'" in info.value.problem
    with pytest.raises(ConfigError) as info:
        config_replace(ScenarioConfig(), {"dt_h": 0.0015})
    assert info.value.path == "dt_h"
    assert engine.config.ConfigError is ConfigError


def test_cost_slots_are_generated_from_the_declaration_order():
    from fptmpc.engine import slots
    from fptmpc.engine.costs import COST_LAYOUT, TamedPowerCost

    names = [n for n, d in declared_fields(config.CostConfig) if d.slot is not None]
    assert list(COST_LAYOUT) == names == list(slots.COST_FIELDS)
    cost = TamedPowerCost(A_x=0.05, alpha_x=2.0, B_x=3.0, B_u=0.5, B_terminal=7.0)
    p = cost.params
    assert p.shape == (slots.N_COST,)
    assert p[slots.C_KIND] == 0.0 and p[slots.C_A_X] == 0.05 and p[slots.C_ALPHA_X] == 2.0
    assert p[slots.C_B_X] == 3.0 and p[slots.C_B_U] == 0.5 and p[slots.C_B_TERMINAL] == 7.0
    assert p[slots.C_M] == 0.01 and p[slots.C_W] == 1e-6 and p[slots.C_A_U] == 1.0
    with pytest.raises(ConfigError, match=r"^B_x: must be >= 0"):
        TamedPowerCost(B_x=-1.0)


def test_no_kernel_indexes_the_cost_vector_by_number():
    import re
    from pathlib import Path

    folder = Path(engine.__file__).parent
    for path in folder.glob("*.py"):
        text = path.read_text()
        assert not re.search(r"\bcp\[\d", text), f"{path.name} indexes cp by number"


def test_solver_keywords_derive_from_the_declarations():
    from fptmpc.engine.solvers import config_options, method_options

    for method in config.SOLVER_METHODS:
        keywords = set(method_options(method))
        used = {d.api or n for n, d in declared_fields(SolverConfig)
                if d.methods and method in d.methods}
        assert keywords == used
        sc = dataclasses.replace(SolverConfig(), method=method)
        assert set(config_options(sc)) == keywords
        budget = sc.budget
        assert budget == getattr(sc, config.budget_field(method))
    assert set(method_options("anderson")) - set(method_options("fpt")) == {"memory"}
    assert set(method_options("newton")) == {"u_ini", "tol", "max_iter"}


@pytest.mark.parametrize("keyword,field,value", [
    ("kappa", "kappa", 2.0), ("phi_gain", "phi_gain", 1.0), ("iterations", "iterations", 0),
    ("certificate_tol", "certificate_tol", 0.0), ("tol", "tol", -1e-9)])
def test_keyword_and_config_forms_refuse_the_same_values(keyword, field, value):
    prob = engine.HorizonProblem(model=engine.Duffing(), cost=engine.TamedPowerCost(),
                                 dt=0.05, x_init=(0.0, 0.0), x_nominal=np.zeros(4))
    with pytest.raises(ConfigError) as a:
        engine.HorizonSolver(prob, "fpt", **{keyword: value})
    with pytest.raises(ConfigError) as b:
        config_replace(ScenarioConfig(), {f"solver.{field}": value})
    assert a.value.problem == b.value.problem
    assert (a.value.path, b.value.path) == (keyword, f"solver.{field}")


def test_real_checks_describe_their_bounds():
    assert Real(lo=0.0, lo_open=True).describe() == "> 0"
    assert Real(lo=0.0, hi=2.0, lo_open=True, hi_open=True).describe() == "(0, 2)"
    assert Real(hi=0.0, hi_open=True).describe() == "< 0"
    assert Real().describe() == "finite"
    with pytest.raises(ConfigError, match=r"must be finite"):
        Real().check("q0", math.inf)
