"""Plants defined by an expression: ẍ = f(x, v, u; θ) from text, partials generated.

::

    from fptmpc.engine import ExpressionPlant
    pendulum = ExpressionPlant("-(g/l)*sin(x) - c*v + u/(m*l**2)",
                               params={"g": 9.81, "l": 0.5, "c": 0.2, "m": 1.0},
                               units={"x": "rad", "u": "N m", "g": "m/s^2", "l": "m"})

An :class:`ExpressionPlant` is a :class:`fptmpc.engine.Plant` like the
hand-written ones (``f``, ``partials``, ``theta``, ``params``, ``units``,
``derivs``), registered as the built-in kind ``"expression"``; in a study file::

    [base.generator]
    kind = "expression"
    f = "-(g/l)*sin(x) - c*v + u/(m*l**2)"
    params = { g = 9.81, l = 0.5, c = 0.2, m = 1.0 }
    units = { x = "rad", u = "N m", g = "m/s^2", l = "m", c = "1/s", m = "kg" }

Rules (what is refused raises ``ValueError`` starting with the key: ``f:``,
``units.<name>:`` or the parameter's name):

* ``f`` is parsed by a whitelist (:mod:`fptmpc.engine.expression_tree`), never
  evaluated as Python;
* ``f`` must use ``u`` (the horizon and the controller need ∂f/∂u); every name
  in ``f`` other than x, v, u and pi must be a declared parameter; declared
  parameters that ``f`` does not use are allowed (they are kept, stored and can
  be swept, and change nothing);
* parameters are finite numbers named like identifiers, not x, v, u, pi or a
  function name; ``theta`` holds them sorted by name;
* ``units`` may name x (default "m"), u (default "N") and the parameters; v's
  unit is always x's unit per second.

Cost: constructing a plant only parses (cached per text) and checks.  SymPy
and numba run once per canonical expression and parameter-name set, when
``derivs`` is first needed: every such plant shares one class, one generated
module and one compiled ``derivs`` in the process (and numba's disk cache
across processes), so the horizon kernels compile once per expression, never
per scenario.
"""

from __future__ import annotations

import keyword
import math
import threading
import unicodedata
from collections.abc import Callable, Mapping, Sequence
from functools import lru_cache
from typing import Any, ClassVar

import numpy as np

from fptmpc.engine import registry
from fptmpc.engine.config import FrozenMap
from fptmpc.engine.expression_tree import (
    PARTIAL_NAMES,
    RESERVED,
    VARIABLES,
    ExpressionTree,
    allowed_text,
    check_derivative_size,
    evaluate_partials,
    parse_expression,
)
from fptmpc.engine.fields import ConfigError
from fptmpc.engine.models import Plant
from fptmpc.engine.registry import Param
from fptmpc.engine.vector_plants import _LazyVector

__all__ = ["ExpressionPlant", "DEFAULT_UNITS"]

#: units of x and u when ``units`` does not name them
DEFAULT_UNITS = {"x": "m", "u": "N"}


class _LazyDerivs:
    """Class attribute ``derivs`` of an expression class: generated and compiled on first
    access (``type(plant).derivs`` or ``plant.derivs``), then replaced by the function."""

    def __get__(self, obj: Any, owner: type) -> Callable:
        expr: ExpressionTree | None = owner.__dict__.get("_expr")
        if expr is None:
            raise AttributeError("ExpressionPlant has no derivs of its own; build a plant "
                                 "with ExpressionPlant(f, params=...)")
        with owner._lock:
            if isinstance(owner.__dict__.get("derivs"), _LazyDerivs):
                from fptmpc.engine.expression_codegen import load_derivs

                fn = load_derivs(expr, owner._names)
                owner.derivs = staticmethod(fn)
        return owner.__dict__["derivs"].__func__


class ExpressionPlant(Plant):
    """A plant ẍ = f(x, v, u; params) given as an expression (see the module docstring).

    ``ExpressionPlant(f, params, units)`` returns an instance of the class shared by all
    plants with the same canonical expression and parameter names.

    Several coordinates (d ≥ 2): ``ExpressionPlant(f=[f1, ..., fd], params=..., units=...,
    coords=[...], inputs=[...])``, one expression per coordinate, velocities written
    ``<coord>_dot``, returns a :class:`fptmpc.engine.vector_plants.VectorExpressionPlant`
    (kind ``"expression"``, jitted ``vf``/``vderivs``/``affine``; docs/plants.md section 3);
    the config layer calls ``ExpressionPlant.from_config(params, f, units, coords=[...],
    inputs=[...])`` with ``f`` a list.  ``coords`` defaults to q1 … qd and ``inputs`` to
    u1 … ud; fewer inputs than coordinates (underactuated) is refused.  A scalar ``f`` (or a
    list of one, with coords ["x"] and inputs ["u"] if given) is the plant above.
    """

    kind: ClassVar[str] = "expression"
    derivs = _LazyDerivs()
    # the d-coordinate kernels (vf, vderivs, affine) for d = 1, generated on first access
    # by fptmpc.engine.vector_codegen; derivs above is unaffected by them
    vf = _LazyVector("vf")
    vderivs = _LazyVector("vderivs")
    affine = _LazyVector("affine")
    is_affine = _LazyVector("is_affine")
    _module: ClassVar[Any] = None
    _expr: ClassVar[ExpressionTree | None] = None
    _names: ClassVar[tuple[str, ...]] = ()
    _lock: ClassVar[threading.Lock] = threading.Lock()

    def __new__(cls, f: str | Sequence[str] = "", params: Mapping[str, float] | None = None,
                units: Mapping[str, str] | None = None, *, coords: Sequence[str] | None = None,
                inputs: Sequence[str] | None = None) -> Any:
        scalar = _scalar_form(f, coords, inputs)
        if scalar is None:   # d >= 2: a VectorExpressionPlant (not an ExpressionPlant)
            from fptmpc.engine.vector_plants import vector_expression_plant

            return vector_expression_plant(f, params, units, coords, inputs)
        return object.__new__(_validated(scalar, params, units)[0])

    def __init__(self, f: str | Sequence[str] = "", params: Mapping[str, float] | None = None,
                 units: Mapping[str, str] | None = None, *, coords: Sequence[str] | None = None,
                 inputs: Sequence[str] | None = None) -> None:
        f = _scalar_form(f, coords, inputs)
        _, values, unit_items = _validated(f, params, units)
        self.params = dict(values)
        self.theta = np.array([v for _, v in values], dtype=np.float64)
        self.expression = f
        self._units = dict(unit_items)

    @classmethod
    def _vector_module(cls) -> Any:
        """The module of vf/vderivs/affine (coordinate x, velocity v, input u)."""
        expr = cls.__dict__.get("_expr")
        if expr is None:
            raise AttributeError("ExpressionPlant has no kernels of its own; build a plant "
                                 "with ExpressionPlant(f, params=...)")
        with cls._lock:
            if cls.__dict__.get("_module") is None:
                from fptmpc.engine.vector_codegen import vector_module

                cls._module = vector_module((expr,), ("x",), ("v",), ("u",), cls._names)
        return cls._module

    @classmethod
    def param_specs(cls) -> tuple[Param, ...]:
        """The parameters of this expression class (no defaults: every one is given)."""
        return tuple(Param(n, math.nan, "", "expression parameter") for n in cls._names)

    @classmethod
    def from_config(cls, params: Mapping[str, float], f: str | Sequence[str] = "",
                    units: Mapping[str, str] | None = None, *,
                    coords: Sequence[str] | None = None,
                    inputs: Sequence[str] | None = None) -> Plant:
        """The plant of a config's ``f``, ``params`` and ``units`` (and, for d ≥ 2, the
        keyword arguments ``coords``/``inputs``: ``f`` is then a list, one per coordinate)."""
        return ExpressionPlant(f, params, units, coords=coords, inputs=inputs)

    @classmethod
    def check_start(cls, plant: Plant, role: str, x: float, v: float, u: float) -> None:
        """Refuse a plant whose f or a partial is not finite at (x, v, u), and an
        approximate model whose ∂f/∂u is 0 there (the controller divides by it)."""
        if getattr(plant, "d", 1) != 1:
            type(plant).check_start(plant, role, x, v, u)
            return
        if not isinstance(plant, ExpressionPlant):
            raise TypeError(f"{role}: expected an ExpressionPlant, got {plant!r}")
        values = _partials_at(plant.expression, tuple(plant.params.items()), float(x),
                              float(v), float(u))
        bad = [f"{n} = {p!r}" for n, p in zip(PARTIAL_NAMES, values, strict=True)
               if not math.isfinite(p)]
        at = f"x = {x:g}, v = {v:g}, u = {u:g}"
        if bad:
            raise ConfigError(f"{role}.f", f"not finite at the scenario's start ({at}): "
                             f"{', '.join(bad)}; change {role}.f, its parameters or q0/v0"
                             f"{'/solver.u_ini' if role == 'generator' else ''}")
        if role == "approximate" and values[3] == 0.0:
            raise ConfigError(f"{role}.f", f"∂f/∂u = 0 at the scenario's start ({at}); the "
                             f"controller inverts the approximate model through ∂f/∂u")

    @property
    def units(self) -> dict[str, str]:
        """Units of x, v, u and every parameter (empty string where not given)."""
        ux = self._units.get("x", DEFAULT_UNITS["x"])
        out = {"x": ux, "v": f"{ux}/s", "u": self._units.get("u", DEFAULT_UNITS["u"])}
        out.update({n: self._units.get(n, "") for n in type(self)._names})
        return out

    @property
    def canonical(self) -> str:
        """The expression in canonical form (the key of its generated kernel)."""
        expr = type(self)._expr
        assert expr is not None
        return expr.canonical

    def __reduce__(self) -> tuple:
        return (ExpressionPlant, (self.expression, dict(self.params), dict(self._units)))

    def __repr__(self) -> str:
        return (f"ExpressionPlant({self.expression!r}, params={self.params!r}, "
                f"units={self._units!r})")


def _scalar_form(f: Any, coords: Any, inputs: Any) -> Any:
    """``f`` as today's one-coordinate text (x, v, u), or None for d >= 2 (a list of two or
    more expressions).  A list of one expression is the one-coordinate plant; its coords
    and inputs, if given, must be ["x"] and ["u"]."""
    if isinstance(f, (list, tuple)):
        if len(f) != 1:
            return None
        f = f[0]
    elif coords is None and inputs is None:
        return f
    for field, value, name in (("coords", coords, "x"), ("inputs", inputs, "u")):
        if value is not None and (isinstance(value, str) or list(value) != [name]):
            raise ConfigError(field, f"a plant with one coordinate is written in x, v, u "
                             f"(coords = ['x'], inputs = ['u']), got {value!r}; name the "
                             f"coordinates of plants with two or more")
    return f


def _items(m: Any) -> tuple:
    """A mapping's items as a hashable tuple of (name, value, type of value) triples (the
    type too: ``True == 1``, so a bool must not find 1's cache entry); TypeError if ``m``
    is not a mapping (it is then validated uncached, for the right message)."""
    if m is None:
        return ()
    if isinstance(m, FrozenMap):
        items = m._items
    elif isinstance(m, Mapping):
        items = tuple(m.items())
    else:
        raise TypeError("not a mapping")
    return tuple((k, v, type(v)) for k, v in items)


def _validated(f: Any, params: Any, units: Any) -> tuple[type, tuple, tuple]:
    """(class, sorted (name, value) pairs, (name, unit) pairs) of a plant's inputs, or
    ValueError; cached, so that the 10^4-10^5 scenarios of a study validate quickly."""
    try:
        return _validated_cached(f, _items(params), _items(units))
    except TypeError:   # not a mapping or unhashable: validate uncached for the message
        return _validate(f, params, units)


@lru_cache(maxsize=65536)
def _validated_cached(f: Any, params: tuple, units: tuple) -> tuple[type, tuple, tuple]:
    return _validate(f, {k: v for k, v, _ in params}, {k: v for k, v, _ in units})


def _validate(f: Any, params: Any, units: Any) -> tuple[type, tuple, tuple]:
    if not isinstance(f, str):
        raise ConfigError("f", f"expected the expression as a string, got {f!r}")
    expr = parse_expression(f)
    names = _check_names(expr, params)
    check_derivative_size((expr.tree,), frozenset(VARIABLES))  # before SymPy ever runs
    values = tuple((n, Param(n, 0.0).check(n, params[n])) for n in names)
    unit_items = tuple(_check_units(units, names).items())
    return _expression_class(expr, names), values, unit_items


def _check_names(expr: ExpressionTree, params: Mapping[str, float] | None) -> tuple[str, ...]:
    """The sorted parameter names; ValueError for a bad or missing name or a missing u."""
    if params is None:
        params = {}
    if not isinstance(params, Mapping):
        raise ConfigError("params", f"expected a mapping of name -> number, got {params!r}")
    for name in params:
        if not isinstance(name, str) or not name.isidentifier() or keyword.iskeyword(name):
            raise ConfigError(f"{name}", f"a parameter name must be an identifier "
                             f"(letters, digits, _), got {name!r}")
        folded = unicodedata.normalize("NFKC", name)
        if folded != name:  # Python reads identifiers in f in NFKC form ("ℓ" is "l")
            raise ConfigError(f"{name}", f"Python reads the name {name!r} in an expression as "
                             f"{folded!r} (it folds look-alike characters); name the "
                             f"parameter {folded!r}")
        if name in RESERVED:
            what = "a variable" if name in VARIABLES else \
                "a constant" if name == "pi" else "a function"
            raise ConfigError(f"{name}", f"{name!r} is {what} of the expression language; "
                             f"rename the parameter")
    names = tuple(sorted(params))
    missing = [p for p in expr.params if p not in params]
    if missing:
        raise ConfigError("f", f"unknown name {missing[0]!r} in {expr.text!r}; declare it under "
                         f"params or use x, v, u, pi ({allowed_text(names)})")
    if "u" not in expr.variables:
        raise ConfigError("f", f"{expr.text!r} does not use u; the horizon and the controller "
                         f"need ∂f/∂u (write the input into f, e.g. '... + u/m')")
    return names


def _check_units(units: Mapping[str, str] | None, names: tuple[str, ...]) -> dict[str, str]:
    if units is None:
        return {}
    if not isinstance(units, Mapping):
        raise ConfigError("units", f"expected a mapping of name -> unit text, got {units!r}")
    out = {}
    allowed = ("x", "u") + names
    for name, unit in units.items():
        if name == "v":
            raise ConfigError("units.v", "v's unit is x's unit per second; set units.x")
        if name not in allowed:
            raise ConfigError(f"units.{name}", f"{name!r} is neither x, u nor a parameter; "
                             f"units may name {', '.join(allowed)}")
        if not isinstance(unit, str):
            raise ConfigError(f"units.{name}", f"expected a string, got {unit!r}")
        out[name] = unit
    return out


_CLASSES: dict[tuple[str, tuple[str, ...]], type] = {}
_CLASSES_LOCK = threading.Lock()


def _expression_class(expr: ExpressionTree, names: tuple[str, ...]) -> type:
    """The one class of this canonical expression and parameter-name set."""
    canonical = expr.canonical
    key = (canonical, names)
    cls = _CLASSES.get(key)
    if cls is not None:
        return cls
    with _CLASSES_LOCK:
        cls = _CLASSES.get(key)
        if cls is None:
            from fptmpc.engine import codegen

            tag = codegen.source_hash(canonical, ",".join(names))
            cls = type(f"ExpressionPlant_{tag}", (ExpressionPlant,),
                       {"_expr": expr, "_names": names, "_lock": threading.Lock(),
                        "derivs": _LazyDerivs(), "__module__": __name__,
                        "__qualname__": f"ExpressionPlant_{tag}"})
            _CLASSES[key] = cls
    return cls


@lru_cache(maxsize=8192)
def _partials_at(f: str, params: tuple[tuple[str, float], ...], x: float, v: float,
                 u: float) -> tuple[float, ...]:
    return evaluate_partials(parse_expression(f), x, v, u, dict(params))


registry._builtin("expression", ExpressionPlant)
