"""Plants with d coordinates: q̈ = f(q, q̇, u; θ), q, q̇, u ∈ R^d, fully actuated.

Two routes, both giving a :class:`VectorPlant` (a :class:`fptmpc.engine.Plant` with
``d``, ``coords``, ``inputs``, ``units``, ``theta``, ``params``):

* **By expressions**: ``engine.ExpressionPlant(f=[...], coords=[...], inputs=[...],
  params={...}, units={...})`` with one expression per coordinate; velocities are
  written ``<coord>_dot``.  SymPy derives every partial, numba compiles them once per
  machine (:mod:`fptmpc.engine.vector_codegen`).
* **By hand** (experts): a subclass of :class:`VectorPlant` with class attributes
  ``COORDS``, ``INPUTS``, ``UNITS`` (per coordinate and input), ``PARAMS`` and jitted
  ``vf``, ``vderivs`` (and ``affine`` with ``is_affine = True``), registered with
  :func:`fptmpc.engine.register_plant`.  :class:`fptmpc.engine.TwoLinkArm` is the
  worked example.

The jitted functions (all arrays float64, preallocated by the caller, written in place)::

    vf(q, v, u, theta, F)                 F (d,) = f
    vderivs(q, v, u, lam, theta, F, Fq, Fv, Fu, Hqq, Hqv, Hqu, Hvv, Hvu, Huu)
        F (d,) = f;  Fq[i, j] = ∂f_i/∂q_j, Fv, Fu likewise (d, d);
        Hxy[j, k] = Σ_i lam_i ∂²f_i/∂x_j∂y_k for xy in qq, qv, qu, vv, vu, uu (d, d)
    affine(q, v, theta, a, B)             f = a + B u: a (d,), B (d, d)

Only fully actuated plants (as many inputs as coordinates) are supported; underactuated
plants are a later step.
"""

from __future__ import annotations

import keyword
import math
import threading
import unicodedata
from collections.abc import Callable, Mapping, Sequence
from typing import Any, ClassVar

import numpy as np

from fptmpc.engine.expression_tree import (
    CONSTANTS,
    FUNCTIONS,
    ExpressionTree,
    check_derivative_size,
    parse_expression,
)
from fptmpc.engine.fields import ConfigError
from fptmpc.engine.models import Plant
from fptmpc.engine.registry import Param

__all__ = ["VectorPlant", "VectorExpressionPlant", "vector_expression_plant",
           "check_vector_derivatives", "vector_partials", "DEFAULT_COORD_UNIT",
           "DEFAULT_INPUT_UNIT"]

#: unit of a coordinate / an input that ``units`` does not name
DEFAULT_COORD_UNIT = "m"
DEFAULT_INPUT_UNIT = "N"
#: names no coordinate, input or parameter may take
_RESERVED = frozenset(FUNCTIONS) | frozenset(CONSTANTS)


class VectorPlant(Plant):
    """A plant with ``d = len(COORDS)`` coordinates and as many inputs (module docstring).

    Subclasses set ``COORDS`` and ``INPUTS`` (names), ``UNITS`` (unit of each coordinate
    and input; velocities are the coordinate's unit per second; default "m" and "N"),
    ``PARAMS`` (:class:`Param`), the jitted ``vf`` and ``vderivs`` and, for a plant affine
    in its inputs, ``is_affine = True`` and a jitted ``affine``.
    """

    COORDS: ClassVar[tuple[str, ...]] = ()
    INPUTS: ClassVar[tuple[str, ...]] = ()
    UNITS: ClassVar[Mapping[str, str]] = {}
    is_affine: ClassVar[bool] = False
    vf: Callable
    vderivs: Callable

    @classmethod
    def expression_source(cls) -> tuple[tuple[tuple, ...], tuple[str, ...]] | None:
        """(the expression trees of f_1..f_d, the parameter names in θ's order) when the
        plant's f is written in the expression language (expression plants, the two-link
        arm): method "ipopt" builds its CasADi f from them.  None (a plant written only
        as numba code): the Python body of ``vf`` is traced on CasADi symbols instead.
        Velocities are named ``<coord>_dot`` in the trees."""
        return None

    def __init_subclass__(cls, **kw: Any) -> None:
        super().__init_subclass__(**kw)
        if cls.COORDS:
            cls.d = len(cls.COORDS)

    @property
    def coords(self) -> tuple[str, ...]:
        """Names of the coordinates q (d,)."""
        return tuple(type(self).COORDS)

    @property
    def inputs(self) -> tuple[str, ...]:
        """Names of the inputs u (d,)."""
        return tuple(type(self).INPUTS)

    @property
    def velocities(self) -> tuple[str, ...]:
        """Names of the velocities q̇: ``<coord>_dot``."""
        return tuple(f"{c}_dot" for c in self.coords)

    @classmethod
    def units_of_class(cls) -> dict[str, str]:
        """Units of every coordinate, velocity, input and declared parameter."""
        out: dict[str, str] = {}
        for c in cls.COORDS:
            unit = cls.UNITS.get(c, DEFAULT_COORD_UNIT)
            out[c] = unit
            out[f"{c}_dot"] = f"{unit}/s"
        out.update({i: cls.UNITS.get(i, DEFAULT_INPUT_UNIT) for i in cls.INPUTS})
        out.update({p.name: p.unit for p in cls.param_specs()})
        return out

    @property
    def units(self) -> dict[str, str]:
        """Units of every coordinate, velocity (``<coord>_dot``), input and parameter."""
        return type(self).units_of_class()

    @classmethod
    def from_config(cls, params: Mapping[str, float], f: Any = "",
                    units: Mapping[str, str] | None = None, **kw: Any) -> Plant:
        """The plant of a config's ``params`` (hand-written plants take no f or units)."""
        if kw:
            raise ConfigError(next(iter(kw)), f"{cls.__name__} declares its own coordinates "
                              f"and inputs ({', '.join(cls.COORDS)}; {', '.join(cls.INPUTS)})")
        return super().from_config(params, f, units)

    @classmethod
    def check_start(cls, plant: Plant, role: str, x: Any, v: Any, u: Any) -> None:
        """Refuse (ConfigError naming ``role``) a plant whose f is not finite at the start
        (q, q̇, u; scalars are taken for every coordinate)."""
        assert isinstance(plant, VectorPlant)
        q, qd, uu = (_vec(t, plant.d) for t in (x, v, u))
        F = plant.f(q, qd, uu)
        if not np.all(np.isfinite(F)):
            raise ConfigError(f"{role}.f", f"not finite at the scenario's start (q = "
                              f"{q.tolist()}, q_dot = {qd.tolist()}, u = {uu.tolist()}): "
                              f"f = {F.tolist()}")

    def f(self, q: Any, v: Any, u: Any) -> np.ndarray:  # type: ignore[override]
        """q̈ (d,) [coordinate units/s²] at q, q̇, u (each (d,))."""
        F = np.empty(self.d)
        type(self).vf(*(_vec(t, self.d) for t in (q, v, u)), self.theta, F)
        return F

    def partials(self, q: Any, v: Any, u: Any,  # type: ignore[override]
                 lam: Any = None) -> dict[str, np.ndarray]:
        """f, its Jacobians and the Hessian blocks of λᵀf at one point, as a dict
        (``F``, ``Fq``, ``Fv``, ``Fu``, ``Hqq``, ... ``Huu``); ``lam`` defaults to ones."""
        return vector_partials(self, q, v, u, lam)

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.params.items())
        return f"{type(self).__name__}({args})"


def _vec(t: Any, d: int) -> np.ndarray:
    a = np.asarray(t, dtype=np.float64)
    if a.ndim == 0:
        return np.full(d, float(a))
    if a.shape != (d,):
        raise ValueError(f"expected {d} values (one per coordinate), got shape {a.shape}")
    return np.ascontiguousarray(a)


_NAMES = ("F", "Fq", "Fv", "Fu", "Hqq", "Hqv", "Hqu", "Hvv", "Hvu", "Huu")


def vector_partials(plant: VectorPlant, q: Any, v: Any, u: Any,
                    lam: Any = None) -> dict[str, np.ndarray]:
    """``vderivs`` of ``plant`` at one point, as a dict of fresh arrays (F (d,), the rest
    (d, d)); ``lam`` (d,) defaults to ones."""
    d = plant.d
    out = {n: np.full(d if n == "F" else (d, d), np.nan) for n in _NAMES}
    lam_v = np.ones(d) if lam is None else _vec(lam, d)
    type(plant).vderivs(_vec(q, d), _vec(v, d), _vec(u, d), lam_v, plant.theta,
                        *(out[n] for n in _NAMES))
    return out


def check_vector_derivatives(plant: VectorPlant, points: np.ndarray | None = None,
                             h: float = 1e-5) -> float:
    """Largest relative error of ``vderivs`` against central differences of ``vf`` (F and
    the Jacobians) and of the Jacobians (the Hessians of λᵀf, random λ), and of ``affine``
    (a + B u against f) where the plant declares it.

    ``points``: (P, 3d) array of (q, q̇, u); default 10 random points in [−1, 1]^{3d}."""
    d = plant.d
    rng = np.random.default_rng(0)
    if points is None:
        points = rng.uniform(-1.0, 1.0, size=(10, 3 * d))
    worst = 0.0

    def err(a: np.ndarray, b: np.ndarray) -> float:
        return float(np.max(np.abs(a - b) / np.maximum(1.0, np.abs(b))))

    for row in np.asarray(points, dtype=np.float64):
        x = row.copy()
        lam = rng.uniform(-1.0, 1.0, size=d)
        p = vector_partials(plant, x[:d], x[d:2 * d], x[2 * d:], lam)
        worst = max(worst, err(p["F"], plant.f(x[:d], x[d:2 * d], x[2 * d:])))

        def at(dx: np.ndarray, x: np.ndarray = x, lam: np.ndarray = lam) -> dict:
            y = x + dx
            return vector_partials(plant, y[:d], y[d:2 * d], y[2 * d:], lam)

        for a, g in enumerate("qvu"):
            for j in range(d):
                e = np.zeros(3 * d)
                e[a * d + j] = h
                hi, lo = at(e), at(-e)
                # ∂f/∂g_j: column j of Fg
                worst = max(worst, err(p[f"F{g}"][:, j], (hi["F"] - lo["F"]) / (2 * h)))
                # ∂/∂g_j of λᵀF_x[:, k] = H_{xg}[k, j] (x before g) or H_{gx}[j, k]
                for b, x_ in enumerate("qvu"):
                    fd = lam @ (hi[f"F{x_}"] - lo[f"F{x_}"]) / (2 * h)   # (d,) over k
                    got = p[f"H{x_}{g}"][:, j] if b <= a else p[f"H{g}{x_}"][j, :]
                    worst = max(worst, err(got, fd))
        if getattr(plant, "is_affine", False):
            a_v, B = np.full(d, np.nan), np.full((d, d), np.nan)
            type(plant).affine(x[:d], x[d:2 * d], plant.theta, a_v, B)
            worst = max(worst, err(a_v + B @ x[2 * d:], p["F"]), err(B, p["Fu"]))
    return worst


# ----------------------------------------------------------------------------- expressions


class _LazyVector:
    """A class attribute (``vf``, ``vderivs``, ``affine``, ``is_affine``) of a class built
    from expressions: its module is generated (or loaded) on first access, then the
    attribute is replaced by the function (or the bool).  ``affine`` of a plant that is
    not affine in u is an AttributeError (``hasattr(plant, "affine")`` is False)."""

    def __init__(self, attr: str) -> None:
        self.attr = attr

    def __get__(self, obj: Any, owner: type) -> Any:
        module = owner._vector_module()
        if self.attr == "is_affine":
            owner.is_affine = bool(module.IS_AFFINE)
            return owner.is_affine
        if self.attr == "affine" and not module.IS_AFFINE:
            raise AttributeError(f"{owner.__name__} is not affine in its inputs (∂²f/∂u² is "
                                 f"not identically 0), so it has no affine(q, v, theta, a, B)")
        fn = getattr(module, self.attr)
        setattr(owner, self.attr, staticmethod(fn))
        return fn


class VectorExpressionPlant(VectorPlant):
    """A plant with d ≥ 2 coordinates given as one expression per coordinate.

    Build it with ``ExpressionPlant(f=[...], coords=[...], inputs=[...], params=...,
    units=...)`` (see :class:`fptmpc.engine.ExpressionPlant`); every plant with the same
    canonical expressions and names shares one class and one compiled module.  ``kind`` is
    ``"expression"``; ``expression`` is the tuple of texts."""

    kind: ClassVar[str] = "expression"
    vf = _LazyVector("vf")
    vderivs = _LazyVector("vderivs")
    affine = _LazyVector("affine")
    is_affine = _LazyVector("is_affine")  # type: ignore[assignment]
    _exprs: ClassVar[tuple[ExpressionTree, ...]] = ()
    _names: ClassVar[tuple[str, ...]] = ()
    _module: ClassVar[Any] = None
    _lock: ClassVar[threading.Lock] = threading.Lock()

    def __init__(self, f: Sequence[str], params: Mapping[str, float] | None = None,
                 units: Mapping[str, str] | None = None, *, coords: Sequence[str] | None = None,
                 inputs: Sequence[str] | None = None) -> None:
        cls, values, unit_items = _validated_vector(f, params, units, coords, inputs)
        if type(self) is not cls:
            raise TypeError("build vector expression plants with ExpressionPlant(f=[...], ...)")
        self.params = dict(values)
        self.theta = np.array([v for _, v in values], dtype=np.float64)
        self.expression = tuple(f)
        self._units = dict(unit_items)

    @classmethod
    def _vector_module(cls) -> Any:
        if not cls._exprs:
            raise AttributeError("VectorExpressionPlant has no kernels of its own; build a "
                                 "plant with ExpressionPlant(f=[...], coords=..., inputs=...)")
        with cls._lock:
            if cls.__dict__.get("_module") is None:
                from fptmpc.engine.vector_codegen import vector_module

                velocities = tuple(f"{c}_dot" for c in cls.COORDS)
                cls._module = vector_module(cls._exprs, cls.COORDS, velocities, cls.INPUTS,
                                            cls._names)
        return cls._module

    @classmethod
    def expression_source(cls) -> tuple[tuple[tuple, ...], tuple[str, ...]] | None:
        """The plant's own expression trees and parameter names (VectorPlant's method)."""
        if not cls._exprs:
            return None
        return tuple(e.tree for e in cls._exprs), tuple(cls._names)

    @classmethod
    def param_specs(cls) -> tuple[Param, ...]:
        """The parameters (no defaults: every one is given)."""
        return tuple(Param(n, math.nan, "", "expression parameter") for n in cls._names)

    @property
    def units(self) -> dict[str, str]:
        """Units of every coordinate, velocity, input and parameter ("" where not given)."""
        out: dict[str, str] = {}
        for c in self.coords:
            unit = self._units.get(c, DEFAULT_COORD_UNIT)
            out[c] = unit
            out[f"{c}_dot"] = f"{unit}/s"
        out.update({i: self._units.get(i, DEFAULT_INPUT_UNIT) for i in self.inputs})
        out.update({n: self._units.get(n, "") for n in type(self)._names})
        return out

    @classmethod
    def from_config(cls, params: Mapping[str, float], f: Any = "",
                    units: Mapping[str, str] | None = None, **kw: Any) -> Plant:
        from fptmpc.engine.expression import ExpressionPlant

        return ExpressionPlant.from_config(params, f, units, **kw)

    @property
    def canonical(self) -> tuple[str, ...]:
        """The expressions in canonical form."""
        return tuple(e.canonical for e in type(self)._exprs)

    def __reduce__(self) -> tuple:
        return (vector_expression_plant, (self.expression, dict(self.params),
                                          dict(self._units), self.coords, self.inputs))

    def __repr__(self) -> str:
        return (f"ExpressionPlant(f={list(self.expression)!r}, coords={list(self.coords)!r}, "
                f"inputs={list(self.inputs)!r}, params={self.params!r}, units={self._units!r})")


def vector_expression_plant(f: Sequence[str], params: Mapping[str, float] | None = None,
                            units: Mapping[str, str] | None = None,
                            coords: Sequence[str] | None = None,
                            inputs: Sequence[str] | None = None) -> VectorExpressionPlant:
    """The plant of ``f`` (d ≥ 2 expressions); ConfigError naming the field if refused."""
    cls = _validated_vector(f, params, units, coords, inputs)[0]
    plant = object.__new__(cls)
    plant.__init__(f, params, units, coords=coords, inputs=inputs)
    return plant


def _hashable(m: Any) -> Any:
    if m is None:
        return None
    if isinstance(m, Mapping):
        return tuple((k, v, type(v)) for k, v in m.items())
    if isinstance(m, (list, tuple)):
        return tuple(m)
    raise TypeError


def _validated_vector(f: Any, params: Any, units: Any, coords: Any, inputs: Any
                      ) -> tuple[type, tuple, tuple]:
    try:
        key = tuple(_hashable(a) for a in (f, params, units, coords, inputs))
        hash(key)
    except TypeError:
        return _validate_vector(f, params, units, coords, inputs)
    return _validated_cached(key, f, params, units, coords, inputs)


_CACHE: dict[tuple, tuple[type, tuple, tuple]] = {}


def _validated_cached(key: tuple, *args: Any) -> tuple[type, tuple, tuple]:
    hit = _CACHE.get(key)
    if hit is None:
        hit = _validate_vector(*args)
        if len(_CACHE) > 16384:
            _CACHE.clear()
        _CACHE[key] = hit
    return hit


def _check_name(field: str, name: Any, what: str) -> str:
    if not isinstance(name, str) or not name.isidentifier() or keyword.iskeyword(name):
        raise ConfigError(field, f"a {what} name must be an identifier (letters, digits, _), "
                          f"got {name!r}")
    folded = unicodedata.normalize("NFKC", name)
    if folded != name:
        raise ConfigError(field, f"Python reads the name {name!r} in an expression as "
                          f"{folded!r} (it folds look-alike characters); use {folded!r}")
    if name in _RESERVED:
        kind = "a constant" if name in CONSTANTS else "a function"
        raise ConfigError(field, f"{name!r} is {kind} of the expression language; rename the "
                          f"{what}")
    return name


def _names_list(field: str, value: Any, d: int, default: tuple[str, ...], what: str
                ) -> tuple[str, ...]:
    if value is None:
        return default
    if isinstance(value, str) or not isinstance(value, Sequence):
        raise ConfigError(field, f"expected a list of {what} names, got {value!r}")
    return tuple(_check_name(field, n, what) for n in value)


def _validate_vector(f: Any, params: Any, units: Any, coords: Any, inputs: Any
                     ) -> tuple[type, tuple, tuple]:
    if isinstance(f, str) or not isinstance(f, Sequence) or not f:
        raise ConfigError("f", f"expected a list of expressions, one per coordinate, got {f!r}")
    for i, text in enumerate(f):
        if not isinstance(text, str):
            raise ConfigError("f", f"expression {i} is not a string: {text!r}")
    d = len(f)
    coords_t = _names_list("coords", coords, d, tuple(f"q{i + 1}" for i in range(d)),
                           "coordinate")
    if len(coords_t) != d:
        raise ConfigError("coords", f"{len(coords_t)} coordinates ({', '.join(coords_t)}) but f "
                          f"has {d} expressions; give one expression per coordinate")
    inputs_t = _names_list("inputs", inputs, d, tuple(f"u{i + 1}" for i in range(d)), "input")
    if len(inputs_t) != d:
        raise ConfigError("inputs", f"{len(inputs_t)} inputs for {d} coordinates; only fully "
                          f"actuated plants (one input per coordinate) are supported, "
                          f"underactuated plants are not supported (yet)")
    if params is None:
        params = {}
    if not isinstance(params, Mapping):
        raise ConfigError("params", f"expected a mapping of name -> number, got {params!r}")
    velocities = tuple(f"{c}_dot" for c in coords_t)
    seen: dict[str, str] = {}
    for field, names in (("coords", coords_t), ("coords", velocities), ("inputs", inputs_t),
                         ("params", tuple(params))):
        for n in names:
            if field == "params":
                _check_name(n if isinstance(n, str) else "params", n, "parameter")
            if n in seen:
                other = seen[n]
                raise ConfigError(n if field == "params" else field,
                                  f"the name {n!r} is used twice (as {other} and as "
                                  f"{_role(field, n, velocities)}); every coordinate, "
                                  f"velocity (<coord>_dot), input and parameter needs its "
                                  f"own name")
            seen[n] = _role(field, n, velocities)
    names = tuple(sorted(params))
    trees = []
    known = set(coords_t) | set(velocities) | set(inputs_t) | set(params)
    used: set[str] = set()
    for i, text in enumerate(f):
        try:
            expr = parse_expression(text)
        except ConfigError as exc:
            raise ConfigError(f"f[{i}]", exc.problem) from None
        except ValueError as exc:
            msg = str(exc)
            raise ConfigError(f"f[{i}]", msg[3:] if msg.startswith("f: ") else msg) from None
        leaves = set(expr.params) | set(expr.variables)
        unknown = sorted(leaves - known)
        if unknown:
            raise ConfigError(f"f[{i}]", _unknown(unknown[0], text, coords_t, inputs_t, names))
        used |= leaves
        trees.append(expr)
    for n in inputs_t:
        if n not in used:
            raise ConfigError("inputs", f"the input {n!r} is used by no expression; every "
                              f"input must act on the plant (the controller inverts ∂f/∂u)")
    check_derivative_size(tuple(t.tree for t in trees), frozenset(known - set(params)))
    values = tuple((n, Param(n, 0.0).check(n, params[n])) for n in names)
    unit_items = tuple(_check_vector_units(units, coords_t, inputs_t, names).items())
    return _vector_class(tuple(trees), coords_t, inputs_t, names), values, unit_items


def _role(field: str, name: str, velocities: tuple[str, ...]) -> str:
    if field == "coords":
        return "a velocity" if name in velocities else "a coordinate"
    return "an input" if field == "inputs" else "a parameter"


def _unknown(name: str, text: str, coords: tuple[str, ...], inputs: tuple[str, ...],
             params: tuple[str, ...]) -> str:
    allowed = (f"coordinates {', '.join(coords)}, their velocities "
               f"{', '.join(c + '_dot' for c in coords)}, inputs {', '.join(inputs)}"
               + (f", parameters {', '.join(params)}" if params else ""))
    if name.endswith("_dot") or name in ("x", "v", "u"):
        stem = name[:-4] if name.endswith("_dot") else name
        return (f"{name!r} in {text!r} names no coordinate ({stem!r} has no expression in f); "
                f"list it in coords with its own expression, or use the {allowed}")
    return f"unknown name {name!r} in {text!r}; declare it under params or use the {allowed}"


def _check_vector_units(units: Any, coords: tuple[str, ...], inputs: tuple[str, ...],
                        names: tuple[str, ...]) -> dict[str, str]:
    if units is None:
        return {}
    if not isinstance(units, Mapping):
        raise ConfigError("units", f"expected a mapping of name -> unit text, got {units!r}")
    allowed = coords + inputs + names
    out = {}
    for name, unit in units.items():
        if isinstance(name, str) and name.endswith("_dot") and name[:-4] in coords:
            raise ConfigError(f"units.{name}", f"a velocity's unit is its coordinate's unit per "
                              f"second; set units.{name[:-4]}")
        if name not in allowed:
            raise ConfigError(f"units.{name}", f"{name!r} is neither a coordinate, an input nor "
                              f"a parameter; units may name {', '.join(allowed)}")
        if not isinstance(unit, str):
            raise ConfigError(f"units.{name}", f"expected a string, got {unit!r}")
        out[name] = unit
    return out


_CLASSES: dict[tuple, type] = {}
_CLASSES_LOCK = threading.Lock()


def _vector_class(trees: tuple[ExpressionTree, ...], coords: tuple[str, ...],
                  inputs: tuple[str, ...], names: tuple[str, ...]) -> type:
    """The one class of these canonical expressions and names."""
    key = (tuple(t.canonical for t in trees), coords, inputs, names)
    with _CLASSES_LOCK:
        cls = _CLASSES.get(key)
        if cls is None:
            from fptmpc.engine import codegen

            tag = codegen.source_hash(*key[0], ",".join(coords), ",".join(inputs),
                                      ",".join(names))
            cls = type(f"VectorExpressionPlant_{tag}", (VectorExpressionPlant,), {
                "_exprs": trees, "_names": names, "COORDS": coords, "INPUTS": inputs,
                "_lock": threading.Lock(), "_module": None, "__module__": __name__,
                "__qualname__": f"VectorExpressionPlant_{tag}"})
            _CLASSES[key] = cls
    return cls
