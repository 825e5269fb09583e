"""Bounded expression work (issue 24): expressions whose derivatives SymPy would take minutes
or hours on (N5), or whose nesting exhausts the recursion limit (N7), are refused with one
line naming f, the size or depth and the limit; normal plants generate the same code."""

from __future__ import annotations

import hashlib
import time
from importlib import metadata

import pytest

from fptmpc import engine
from fptmpc.engine import expression_codegen as ec
from fptmpc.engine.expression_tree import MAX_DEPTH, parse_expression
from fptmpc.engine.fields import ConfigError
from fptmpc.studies.spec import StudyError, parse_study

#: issue 24's N5: 2,393 characters, under the 4,000-character limit; hung "preparing kernels"
PRODUCT = "*".join(f"(1+x/{i})" for i in range(1, 251)) + "*u"
#: the same product grouped by ten: shallow enough, but its derivatives are ~10^6 nodes
GROUPED = "*".join("(" + "*".join(f"(1+x/{i})" for i in range(k, k + 10)) + ")"
                   for k in range(1, 251, 10)) + "*u"
SIN150 = "sin(" * 150 + "x" + ")" * 150 + " + u"
CFRAC120 = "1/(1 + " * 120 + "x" + ")" * 120 + " + u"


def _refused(text: str) -> str:
    t0 = time.perf_counter()
    with pytest.raises(ValueError) as info:
        engine.config_replace(engine.ScenarioConfig(), {"exact.kind": "expression",
                                                        "exact.f": text})
    assert time.perf_counter() - t0 < 10.0, "refused before any SymPy work"
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith("exact.f: "), msg
    return msg


def test_the_long_product_is_refused_at_once_naming_its_size():
    assert len(PRODUCT) == 2393
    msg = _refused(PRODUCT)
    assert "nested 252 levels deep; at most 100" in msg and "nodes" in msg
    msg = _refused(GROUPED)
    assert "derivatives would have about" in msg and "limit of 50,000" in msg
    assert "fewer factors" in msg


def test_generate_source_refuses_before_sympy():
    expr = parse_expression(GROUPED)
    t0 = time.perf_counter()
    with pytest.raises(ConfigError, match=r"^f: the expression has \d+ nodes"):
        ec.generate_source(expr, ())
    assert time.perf_counter() - t0 < 1.0


def test_a_study_with_the_long_product_is_refused_when_parsed():
    text = f"""
[study]
name = "n5"
[base.exact]
kind = "expression"
f = "{GROUPED}"
"""
    with pytest.raises(StudyError) as info:
        parse_study(text, source="n5.toml").expand()
    msg = str(info.value)
    assert "\n" not in msg and "exact.f: the expression has" in msg


@pytest.mark.parametrize("text,depth", [(SIN150, 151), (CFRAC120, 241),
                                        ("+".join(["x"] * 300) + " + u", 300)])
def test_deep_nesting_is_refused_by_the_parser(text, depth):
    msg = _refused(text)
    assert f"nested {depth} levels deep; at most {MAX_DEPTH}" in msg


def test_the_depth_limit_itself_is_accepted():
    text = "+".join(["x"] * MAX_DEPTH) + " + u"   # MAX_DEPTH - 1 + 1 levels
    assert engine.ExpressionPlant(text).partials(0.1, 0.0, 1.0)[1] == MAX_DEPTH
    with pytest.raises(ValueError, match="nested 101 levels"):
        parse_expression("x + " + text)


def test_a_recursion_error_inside_sympy_is_one_line(monkeypatch):
    def deep(*args, **kw):
        raise RecursionError("maximum recursion depth exceeded")

    monkeypatch.setattr(ec, "_partials", deep)
    with pytest.raises(ConfigError, match=r"^f: SymPy ran out of recursion depth on f "
                                          r"\(nested 3 levels"):
        ec.generate_source(parse_expression("sin(x)*v + u"), ())
    from fptmpc.engine import vector_codegen as vc

    monkeypatch.setattr(vc, "_shortest", deep)
    with pytest.raises(ConfigError, match=r"^f: SymPy ran out of recursion depth"):
        vc.generate_vector_source([parse_expression("-q1 + u1*sin(q2)").tree,
                                   parse_expression("-q2 + u2").tree],
                                  ("q1", "q2"), ("q1_dot", "q2_dot"), ("u1", "u2"), ())


def test_the_wall_clock_budget_and_the_built_size_stop_sympy(monkeypatch):
    expr = parse_expression("-(g/l)*sin(x) - c*v + u/(m*l**2)")
    with pytest.raises(ConfigError, match=r"^f: deriving the partials of f took more than "
                                          r"0 s .*FPTMPC_SYMPY_SECONDS"):
        ec.generate_source(expr, ("c", "g", "l", "m"), budget=ec.SympyBudget(seconds=0.0))
    monkeypatch.setenv("FPTMPC_SYMPY_SECONDS", "0")
    assert ec.SympyBudget().seconds == 0.0
    monkeypatch.delenv("FPTMPC_SYMPY_SECONDS")
    monkeypatch.setattr(ec, "MAX_BUILT_NODES", 5)
    with pytest.raises(ConfigError, match=r"^f: the partials of f grew beyond 5 nodes"):
        ec.generate_source(expr, ("c", "g", "l", "m"))


#: sha256[:16] of the generated sources before the bounds (SymPy 1.14 was used to record them)
_SOURCES = {
    "-(g/l)*sin(x) - c*v + u/(m*l**2)": (("c", "g", "l", "m"), "c58d80f18e4b5a4f"),
    "(-k*x - l*x**3 - b*v + u)/m": (("b", "k", "l", "m"), "6a3a2d134767c442"),
    "mu*(1 - x**2)*v - x + u": (("mu",), "783c390552f0124c"),
}


@pytest.mark.skipif(not metadata.version("sympy").startswith("1.14"),
                    reason="the recorded sources are SymPy 1.14's")
@pytest.mark.slow
def test_normal_plants_generate_the_same_code():
    for text, (names, digest) in _SOURCES.items():
        src = ec.generate_source(parse_expression(text), names)
        assert hashlib.sha256(src.encode()).hexdigest()[:16] == digest, text
    from fptmpc.engine import vector_codegen as vc
    from fptmpc.engine.arm import ARM_EQUATIONS, TwoLinkArm

    exprs = [parse_expression(t) for t in ARM_EQUATIONS]
    title = "\n".join(f"{c}'' = {e.canonical}" for c, e in zip(TwoLinkArm.COORDS, exprs,
                                                               strict=True))
    src = vc.generate_vector_source([e.tree for e in exprs], TwoLinkArm.COORDS,
                                    ("q1_dot", "q2_dot"), TwoLinkArm.INPUTS,
                                    tuple(p.name for p in TwoLinkArm.PARAMS), title=title)
    assert hashlib.sha256(src.encode()).hexdigest()[:16] == "a6b8fd3d934a1f96"


# ----------------------------------------------------------------------------- [plants]

PEND = '"-(g/l)*sin(x) - c*v + u/(m*l**2)"'
UNITS = '{ x = "rad", u = "N m", g = "m/s^2", l = "m", c = "1/s", m = "kg" }'
OLD_WAY = f"""
[study]
name = "p"
[base]
T = 1.0
[base.exact]
kind = "expression"
f = {PEND}
params = {{ g = 9.81, l = 0.5, c = 0.2, m = 1.0 }}
units = {UNITS}
[base.approximate]
kind = "expression"
f = {PEND}
params = {{ g = 9.81, l = 0.6, c = 0.3, m = 1.25 }}
units = {UNITS}
[base.generator]
kind = "expression"
f = {PEND}
params = {{ g = 9.81, l = 0.5, c = 0.2, m = 1.0 }}
units = {UNITS}
[grid]
"exact.params.c" = [0.1, 0.4]
"""
SHARED = f"""
[study]
name = "p"
[plants.pendulum]
kind = "expression"
f = {PEND}
params = {{ g = 9.81, l = 0.5, c = 0.2, m = 1.0 }}
units = {UNITS}
[base]
T = 1.0
exact.plant = "pendulum"
generator.plant = "pendulum"
[base.approximate]
plant = "pendulum"
params = {{ l = 0.6, c = 0.3, m = 1.25 }}
[grid]
"exact.params.c" = [0.1, 0.4]
"""


def _one_line(text: str, *needles: str) -> str:
    with pytest.raises(StudyError) as info:
        parse_study(text, source="s.toml").expand()
    msg = str(info.value)
    assert "\n" not in msg, msg
    for n in needles:
        assert n in msg, msg
    return msg


def test_a_shared_plant_gives_the_configs_and_ids_of_the_study_written_out():
    old, new = parse_study(OLD_WAY).expand(), parse_study(SHARED).expand()
    assert [s.config_json for s in old] == [s.config_json for s in new]
    assert [s.id for s in old] == [s.id for s in new]
    assert parse_study(SHARED).axes == parse_study(OLD_WAY).axes == ["exact.params.c"]
    assert new[1].config.exact.params["c"] == 0.4 and new[1].config.approximate.params["m"] == 1.25


def test_the_pendulum_study_file_is_the_old_one():
    from pathlib import Path

    from fptmpc.studies.spec import load_study

    root = Path(__file__).resolve().parents[1]
    new = load_study(root / "studies" / "pendulum.toml")
    assert set(new.plants) == {"pendulum"}
    assert new.plant_refs == ({"exact": "pendulum", "approximate": "pendulum",
                               "generator": "pendulum"},)
    cfg = new.expand()[0].config
    assert (cfg.approximate.params["l"], cfg.generator.params["l"], cfg.exact.params["l"]) == \
        (0.6, 0.55, 0.5)


def test_an_axis_over_the_shared_plant_sets_every_role_that_does_not_set_it_itself():
    text = SHARED.replace('"exact.params.c" = [0.1, 0.4]',
                          '"plants.pendulum.params.c" = [0.1, 0.4]')
    study = parse_study(text)
    assert study.axes == ["exact.params.c", "generator.params.c"]
    s = study.expand()
    assert [(x.config.exact.params["c"], x.config.generator.params["c"],
             x.config.approximate.params["c"]) for x in s] == [(0.1, 0.1, 0.3), (0.4, 0.4, 0.3)]
    _one_line(text.replace('params.c" = [0.1', 'params.k" = [0.1'),
              "[grid] plants.pendulum.params.k: plants.pendulum.f uses no parameter 'k'")
    _one_line(text + '"exact.params.c" = [1.0, 2.0]\n', "also sets exact.params.c")
    _one_line(text.replace('"plants.pendulum.params.c"', '"plants.pendel.params.c"'),
              "no [plants.pendel] table (did you mean pendulum?)")
    _one_line(text.replace('"plants.pendulum.params.c"', '"exact.plant"').replace(
        "[0.1, 0.4]", '["pendulum", "other"]'), "exact.plant: a plant reference cannot be an axis")


def test_a_named_scenario_may_reference_a_plant_and_a_grid_sweep_its_role():
    text = SHARED + """
[plants.duff]
kind = "expression"
f = "(-k*x - b*v + u)/m"
params = { k = 100.0, b = 1.0, m = 1.0 }
[[scenario]]
name = "pend"
[[scenario]]
name = "duff"
exact.plant = "duff"
exact.params.b = 2.0
"""
    study = parse_study(text)
    s = study.expand()
    assert len(s) == 4 and s[2].config.exact.f == "(-k*x - b*v + u)/m"
    assert s[3].config.exact.params["b"] == 2.0 and s[3].config.exact.params["c"] == 0.4
    assert study.plant_refs[1]["exact"] == "duff"


@pytest.mark.parametrize("edit,needles", [
    (lambda t: t.replace('exact.plant = "pendulum"', 'exact.plant = "pendel"'),
     ("[base] exact.plant: no plant 'pendel' (did you mean pendulum?)", "[plants.pendulum]")),
    (lambda t: t.replace('exact.plant = "pendulum"', 'exact.plant = "pendulum"\nexact.f = "u"'),
     ('[base] exact.f: exact takes its f from [plants.pendulum]', "remove exact.f")),
    (lambda t: t.replace('exact.plant = "pendulum"',
                         'exact.plant = "pendulum"\nexact.kind = "duffing"'),
     ("[base] exact.kind: exact takes its kind from [plants.pendulum]",)),
    (lambda t: t.replace("[plants.pendulum]\n", "[plants.pendulum]\nintegrator = \"rk4\"\n"),
     ("[plants.pendulum] integrator: belongs to the exact role", "set exact.integrator")),
    (lambda t: t.replace("[plants.pendulum]\n", "[plants.pendulum]\nmass = 1.0\n"),
     ("[plants.pendulum] mass: not a plant key", "params.<name>")),
    (lambda t: t.replace('kind = "expression"\nf = ', 'f = '),
     ('[plants.pendulum] kind: missing; add kind = "expression"',)),
    (lambda t: t.replace(PEND, '"u + x[0]"', 1),
     ("[plants.pendulum] plants.pendulum.f: ", "a subscript")),
    (lambda t: t.replace('exact.plant = "pendulum"', "exact.plant = 3"),
     ("[base] exact.plant: expected the name of a [plants.NAME] table",)),
])
def test_bad_plant_definitions_and_references_are_one_line(edit, needles):
    _one_line(edit(SHARED), *needles)


def test_a_reference_without_any_plants_table_says_so():
    _one_line(OLD_WAY.replace('[base.exact]\nkind = "expression"', '[base.exact]\nplant = "p"'),
              "no plant 'p'", "the study defines no [plants] tables")


def test_show_lists_the_plants():
    from fptmpc.cli.show import _render, study_overview

    o = study_overview(parse_study(SHARED))
    assert o["plants"]["pendulum"]["used_by"] == ["exact", "approximate", "generator"]
    assert "plant pendulum: kind expression f = " in _render(o)
