"""Expression plants: the whitelist parser, parameter/unit rules, and their error messages
from the Python API and from a study file."""

import math

import pytest

from fptmpc import engine
from fptmpc.engine.expression_tree import FUNCTIONS, parse_expression
from fptmpc.studies.spec import StudyError, parse_study

PARAMS = {"k": 2.0, "b": 0.5, "m": 1.5}

# (expression, a piece of the message naming the offending token)
FORBIDDEN = [
    ("np.sin(x) + u", "attribute access"),
    ("x.real + u", "(x.real)"),
    ("__import__('os') + u", "unknown function '__import__'"),
    ("eval('1') + u", "unknown function 'eval'"),
    ("foo(x) + u", "unknown function 'foo'"),
    ("k(x) + u", "unknown function 'k'"),
    ("(lambda: 1)() + u", "the call"),
    ("lambda x: x", "a lambda"),
    ("th[0]*x + u", "a subscript"),
    ("'x' + u", "a string"),
    ("x < 1", "a comparison"),
    ("x and u", "a boolean operator"),
    ("not x", "'not'"),
    ("u if x > 0 else -u", "a conditional expression"),
    ("max(x, v, key=u)", "keyword arguments"),
    ("sin(*x) + u", "a starred argument"),
    ("x % 2 + u", "'%'"),
    ("x // 2 + u", "'//'"),
    ("x ^ 2 + u", "use ** for powers"),
    ("[x] + u", "a list"),
    ("(x, u)", "a tuple"),
    ("{x: u}", "a dict"),
    ("(y := 1) + u", "an assignment"),
    ("[x for x in v]", "a comprehension"),
    ("f'{x}' + u", "a string"),
    ("True * u", "the constant True"),
    ("1j * u", "the constant 1j"),
    ("sin + u", "'sin' is a function"),
    ("sin(x, v) + u", "sin takes 1 argument, got 2"),
    ("min(x) + u", "min takes 2 arguments, got 1"),
    ("x +", "not a valid expression"),
    ("", "expression plants need f"),
    ("q*x + u", "unknown name 'q'"),
    ("-k*x - b*v", "does not use u"),
    ("1/0 + u", "is not a finite number"),
    ("9.0**9**9 + u", "is not a finite number"),
]


@pytest.mark.parametrize("text, token", FORBIDDEN)
def test_forbidden_construct_is_refused_from_python(text, token):
    with pytest.raises(ValueError) as info:
        engine.ExpressionPlant(text, params=PARAMS)
    msg = str(info.value)
    assert msg.startswith("f: ")
    assert token in msg
    assert "\n" not in msg
    if token not in ("expression plants need f", "does not use u"):
        assert "allowed:" in msg and "sin(a)" in msg and "x, v, u" in msg


_STUDY = """
[study]
name = "bad"
[base.generator]
kind = "expression"
f = {f!r}
params = {{ k = 2.0, b = 0.5, m = 1.5 }}
"""


@pytest.mark.parametrize("text, token", [t for t in FORBIDDEN if t[0]])
def test_forbidden_construct_is_refused_from_a_study_file(text, token):
    with pytest.raises(StudyError) as info:
        parse_study(_STUDY.format(f=text), source="bad.toml").expand()
    msg = str(info.value)
    assert msg.startswith("bad.toml: [base]")
    assert "generator.f: " in msg
    assert token in msg
    assert "\n" not in msg


def test_the_allowed_set_parses_and_every_function_is_listed():
    text = ("sin(x) + cos(v) + tan(0.1*x) + asin(0.1*x) + acos(0.1*v) + atan(x) + sinh(v) "
            "+ cosh(x) + tanh(v) + exp(-x**2) + log(2 + x**2) + sqrt(1 + v**2) + abs(x) "
            "+ sign(v) + atan2(x, 2) + min(x, v) + max(x, v) + pi*u/k - +x")
    expr = parse_expression(text)
    used = {n[1] for n in _walk(expr.tree) if n[0] == "fn"}
    assert used == set(FUNCTIONS)
    assert expr.params == ("k",)
    assert expr.variables == {"x", "v", "u"}


def _walk(node):
    yield node
    children = node[2] if node[0] == "fn" else node[1:] if node[0] not in ("n", "var", "par") \
        else ()
    for c in children:
        yield from _walk(c)


def test_canonical_text_ignores_spacing_and_redundant_parentheses():
    a = engine.ExpressionPlant("(-k*x - b*v + u)/m", params=PARAMS)
    b = engine.ExpressionPlant("( ( -k * x )-b*v+(u) ) / m", params={"m": 3.0, "b": 1.0,
                                                                     "k": 0.0})
    assert a.canonical == b.canonical == "(-k * x - b * v + u) / m"
    assert type(a) is type(b)          # one class, one generated kernel per expression
    c = engine.ExpressionPlant("(-k*x - b*v + u)/m", params={**PARAMS, "extra": 1.0})
    assert type(c) is not type(a)      # another parameter set: another theta layout


def test_constants_are_folded_in_float_arithmetic():
    expr = parse_expression("(2*pi/4)*x + 1/3*u")
    assert expr.tree == ("+", ("*", ("n", 2 * math.pi / 4), ("var", "x")),
                         ("*", ("n", 1 / 3), ("var", "u")))


def test_theta_is_sorted_by_name_whatever_the_dict_order():
    a = engine.ExpressionPlant("(-k*x - b*v + u)/m", params={"m": 1.5, "k": 2.0, "b": 0.5})
    b = engine.ExpressionPlant("(-k*x - b*v + u)/m", params={"b": 0.5, "k": 2.0, "m": 1.5})
    assert list(a.params) == list(b.params) == ["b", "k", "m"]
    assert a.theta.tolist() == b.theta.tolist() == [0.5, 2.0, 1.5]


@pytest.mark.parametrize("name, token", [
    ("x", "is a variable"), ("u", "is a variable"), ("v", "is a variable"),
    ("sin", "is a function"), ("max", "is a function"), ("pi", "is a constant"),
    ("2k", "must be an identifier"), ("lambda", "must be an identifier"),
])
def test_bad_parameter_names_are_refused(name, token):
    with pytest.raises(ValueError, match=token) as info:
        engine.ExpressionPlant("u + k*x", params={"k": 1.0, name: 1.0})
    assert str(info.value).startswith(f"{name}: ")


def test_parameter_values_must_be_finite_numbers():
    for bad in (math.nan, math.inf, "1.0", None):
        with pytest.raises(ValueError, match=r"^k: ") as info:
            engine.ExpressionPlant("u + k*x", params={"k": bad})
        assert "finite" in str(info.value) or "number" in str(info.value)


@pytest.mark.slow
def test_unused_parameters_are_allowed_and_kept():
    p = engine.ExpressionPlant("u - k*x", params={"k": 1.0, "spare": 7.0})
    assert p.params == {"k": 1.0, "spare": 7.0}
    assert p.partials(0.5, 0.0, 1.0)[0] == pytest.approx(0.5)


def test_units_rules():
    p = engine.ExpressionPlant("u - k*x", params={"k": 1.0},
                               units={"x": "rad", "u": "N m", "k": "1/s^2"})
    assert p.units == {"x": "rad", "v": "rad/s", "u": "N m", "k": "1/s^2"}
    assert engine.ExpressionPlant("u - k*x", params={"k": 1.0}).units == \
        {"x": "m", "v": "m/s", "u": "N", "k": ""}
    with pytest.raises(ValueError, match=r"^units\.v: v's unit is x's unit per second"):
        engine.ExpressionPlant("u - k*x", params={"k": 1.0}, units={"v": "rad/s"})
    with pytest.raises(ValueError, match=r"^units\.q: 'q' is neither x, u nor a parameter"):
        engine.ExpressionPlant("u - k*x", params={"k": 1.0}, units={"q": "m"})
    with pytest.raises(ValueError, match=r"^units\.x: expected a string"):
        engine.ExpressionPlant("u - k*x", params={"k": 1.0}, units={"x": 3})


def test_config_messages_name_the_role_and_key():
    cfg = engine.ScenarioConfig()
    base = {"approximate.kind": "expression", "approximate.params.k": 1.0}
    cases = [
        ({"approximate.f": "u - k*y"}, "approximate.f: unknown name 'y'"),
        ({"approximate.f": "u - k*x", "approximate.params.sin": 1.0},
         "approximate.params.sin: 'sin' is a function"),
        ({"approximate.f": "u - k*x", "approximate.units.v": "m/s"}, "approximate.units.v:"),
        ({}, "approximate.f: expression plants need f"),
    ]
    for extra, start in cases:
        with pytest.raises(ValueError) as info:
            engine.config_replace(cfg, {**base, **extra})
        assert str(info.value).startswith(start), str(info.value)


def test_a_built_in_plant_refuses_an_expression():
    with pytest.raises(ValueError, match="only kind = 'expression' plants take an expression"):
        engine.config_replace(engine.ScenarioConfig(), {"exact.f": "u - x"})


def test_plants_pickle_by_their_inputs():
    import pickle

    p = engine.ExpressionPlant("u - k*x", params={"k": 1.0}, units={"x": "rad", "u": "N m"})
    q = pickle.loads(pickle.dumps(p))
    assert type(q) is type(p) and q.params == p.params and q.units == p.units


def test_the_kind_is_built_in_and_cannot_be_replaced():
    assert "expression" in engine.plant_kinds()
    assert engine.plant_class("expression") is engine.ExpressionPlant
    with pytest.raises(ValueError, match="built-in"):
        engine.register_plant("expression", engine.Duffing)


@pytest.mark.parametrize("params,folded", [({"ℓ": 10.0, "l": 2.0}, "'l'"),
                                           ({"𝑢": 5.0}, "'u'"), ({"µ": 1.0}, "'μ'")])
def test_parameter_names_python_folds_are_refused_naming_the_folded_form(params, folded):
    """Python reads identifiers in NFKC form: ``ℓ`` in f is ``l``; a parameter declared
    as ``ℓ`` would silently be another name (here another parameter or the input u)."""
    name = next(iter(params))
    with pytest.raises(ValueError, match=rf"^{name}: Python reads the name .* as {folded}"):
        engine.ExpressionPlant(f"u + x*{name}", params=params)
    assert engine.ExpressionPlant("u*μ", params={"μ": 2.0}).f(0.0, 0.0, 1.0) == 2.0


@pytest.mark.parametrize("text,match", [
    ("x**1e300 + u", r"the exponent in x\*\*1e300 is beyond ±1000"),
    ("u + (-1)**x", r"a power with a varying exponent needs a positive base"),
])
def test_powers_that_cannot_be_generated_are_refused(text, match):
    with pytest.raises(ValueError, match=match):
        engine.ExpressionPlant(text)


def test_extreme_constants_generate_or_are_refused_by_name():
    from fptmpc.engine.expression_codegen import generate_source
    from fptmpc.engine.expression_tree import parse_expression

    tiny = engine.ExpressionPlant("u*1e-320 + u")
    assert tiny.partials(1.0, 1.0, 1.0)[3] == 1.0  # f_u = 1 + 1e-320 rounds to 1
    assert len(generate_source(parse_expression("u*(x + v)**1000"), ())) < 2000  # fast
    with pytest.raises(ValueError, match=r"^f: a coefficient .* beyond the range of a float"):
        generate_source(parse_expression("(1e200*x)**2 + u"), ())
    with pytest.raises(ValueError, match=r"^f: the derivatives of .* are complex"):
        generate_source(parse_expression("u + sqrt(-1 - x**2)"), ())
    with pytest.raises(ValueError, match=r"^a: must be finite"):
        engine.ExpressionPlant("u*a", params={"a": 10**400})


def test_validation_does_not_depend_on_what_was_built_before():
    engine.ExpressionPlant("u*a", params={"a": 1})
    with pytest.raises(ValueError, match=r"^a: expected a number, got True"):
        engine.ExpressionPlant("u*a", params={"a": True})
