"""Typed, validated scenario configuration.

A :class:`ScenarioConfig` is a tree of frozen dataclasses.  Every field is
addressable by a dotted path (``"cost.A_x"``, ``"controller.A"``,
``"exact.params.k"``) so that study grids and HDF5 tables can name it.  Each
field carries its unit, allowed range, one-line meaning and whether the paper
gives it (``field_info``; ``fptmpc fields`` prints the table).  Fields the
paper does not give carry a proposed default and say so.

Plants (``exact``, ``approximate``, ``generator``) have a ``kind`` looked up in
:mod:`fptmpc.engine.registry` and parameters of their own under ``params``
(``exact.params.k``); nothing of one plant is stored in another plant's fields.

Validation happens on construction: a bad value raises ``ValueError`` naming
the dotted field and the allowed range.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, fields, is_dataclass
from types import MappingProxyType
from typing import Any

from fptmpc.engine import registry
from fptmpc.engine.fields import (
    Choice,
    ConfigError,
    Declaration,
    Flag,
    Integer,
    Names,
    PerCoordinate,
    Real,
    Reals,
    Text,
    check_fields,
    declaration,
    declare,
    declared_fields,
    is_int,
    is_real,
)

__all__ = [
    "FrozenMap",
    "PlantConfig",
    "ExactConfig",
    "ConfigError",
    "field_declaration",
    "SOLVER_METHODS",
    "FIXED_POINT_METHODS",
    "budget_field",
    "solver_fields",
    "CostConfig",
    "SolverConfig",
    "ControllerConfig",
    "NominalConfig",
    "NoiseConfig",
    "DisturbanceConfig",
    "CONTROLLER_KINDS",
    "DISTURBANCE_KINDS",
    "ScenarioConfig",
    "FieldInfo",
    "PLANT_ROLES",
    "config_from_dict",
    "config_to_flat",
    "config_replace",
    "field_paths",
    "field_info",
    "describe_fields",
    "is_plant_path",
    "plant_shape",
    "plant_coordinates",
    "ScalarOrList",
    "NameList",
    "TextOrList",
]

#: the three plant roles of a scenario
PLANT_ROLES = ("exact", "approximate", "generator")

#: largest horizon length and number of controller steps a config may ask for (beyond
#: them arrays cannot even be indexed on a 64-bit machine; practical limits are the
#: run's resource limits)
MAX_N = 10_000_000
MAX_STEPS = 10**12


# ----------------------------------------------------------------------------- values

_is_real = is_real
_is_int = is_int


def _finite(path: str, value: Any) -> float:
    Real().check(path, value)
    return float(value)


def _positive(path: str, value: Any) -> float:
    Real(lo=0.0, lo_open=True).check(path, value)
    return float(value)


#: checks used by several declarations
_POSITIVE = Real(lo=0.0, lo_open=True)
_NONNEGATIVE = Real(lo=0.0)
_NEGATIVE = Real(hi=0.0, hi_open=True)
_ANY = Real()
_GAIN = Real(lo=1.0, lo_open=True)
#: the φ families of eq. 44 (fptmpc.engine.phi gives each its kernel code)
PHI_FAMILIES = ("tanh", "algebraic")
_PHI = Choice(PHI_FAMILIES)


class ScalarOrList:
    """Type of a per-coordinate number field in :func:`field_paths`: a float (every
    coordinate or input) or a list of floats (one each)."""


class NameList:
    """Type of a list-of-names field (``<role>.coords``, ``<role>.inputs``) in
    :func:`field_paths`."""


class TextOrList:
    """Type of ``<role>.f`` in :func:`field_paths`: one expression, or a list of them (one
    per coordinate)."""


def _per_coord(check: Real, over: str = "coordinate") -> PerCoordinate:
    return PerCoordinate(check, over)


_PER_COORD_RULE = "a list has one entry per coordinate (d)"
_PER_INPUT_RULE = "a list has one entry per input (d)"


class FrozenMap(Mapping):
    """An immutable, hashable, picklable ``str -> value`` mapping (keeps insertion order)."""

    __slots__ = ("_items",)

    def __init__(self, data: Mapping[str, Any] | None = None, **kw: Any) -> None:
        items = dict(data or {})
        items.update(kw)
        object.__setattr__(self, "_items", tuple(items.items()))

    def __getitem__(self, key: str) -> Any:
        for k, v in self._items:
            if k == key:
                return v
        raise KeyError(key)

    def __iter__(self) -> Iterator[str]:
        return (k for k, _ in self._items)

    def __len__(self) -> int:
        return len(self._items)

    def items(self):  # Mapping's mixin looks every key up again (quadratic)
        return dict(self._items).items()

    def values(self):
        return dict(self._items).values()

    def __hash__(self) -> int:
        return hash(self._items)

    def __eq__(self, other: object) -> bool:
        if isinstance(other, Mapping):
            return dict(self._items) == dict(other)
        return NotImplemented

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError("FrozenMap is immutable")

    def __reduce__(self):
        return (FrozenMap, (dict(self._items),))

    def __repr__(self) -> str:
        return repr(dict(self._items))


# ----------------------------------------------------------------------------- plants


@dataclass(frozen=True)
class PlantConfig:
    """A second-order SISO plant ẍ = f(x, v, u; θ) in one role.

    ``kind`` names a registered plant (``duffing``: paper eq. 7, ``vanderpol``,
    ``expression``, or one registered from Python).  ``params`` are that plant's own
    parameters (missing ones take the plant's defaults).  For ``kind = "expression"``
    ``f`` is the right-hand side in x, v, u and the parameters, and ``units`` may name
    the unit of every parameter and of ``x`` and ``u`` (defaults m and N).
    """

    kind: str = declare("duffing", Choice(values_of=registry.plant_kinds),
                        doc="registered plant kind: duffing, vanderpol, expression, "
                        "or one registered with fptmpc.engine.register_plant")
    params: FrozenMap = field(default_factory=FrozenMap, metadata={
        "doc": "the plant's own parameters by name (see `fptmpc fields` for each kind's)"})
    f: str | tuple[str, ...] = declare(
        "", PerCoordinate(Text(empty=True)), also="only with kind = \"expression\"; a "
        "list needs coords, one expression per coordinate",
        doc="expression plants only: ẍ = f(x, v, u; params), e.g. \"(-k*x - b*v + u)/m\"; "
        "for d > 1 a list [f_1, …] in the coordinates, their <coord>_dot and the inputs")
    units: FrozenMap = field(default_factory=FrozenMap, metadata={
        "doc": "expression plants only: unit of each parameter and of x and u, e.g. "
               "{x = \"rad\", u = \"N m\"}"})
    coords: tuple[str, ...] = declare((), Names(), also="empty: one coordinate x; "
                                      "len(inputs) = len(coords)",
                                      doc="names of the plant's d coordinates (d > 1), "
                                      "e.g. [\"q1\", \"q2\"]; empty: the SISO x")
    inputs: tuple[str, ...] = declare((), Names(), also="len(inputs) = len(coords) "
                                      "(fully actuated)",
                                      doc="names of the plant's d inputs (d > 1), e.g. "
                                      "[\"u1\", \"u2\"]; empty: the SISO u")

    def __post_init__(self) -> None:
        params = self.params if isinstance(self.params, Mapping) else None
        units = self.units if isinstance(self.units, Mapping) else None
        if params is None:
            raise ConfigError("params", f"expected a table of name = number, got "
                                        f"{self.params!r}")
        if units is None:
            raise ConfigError("units", f"expected a table of name = \"unit\", got "
                                       f"{self.units!r}")
        object.__setattr__(self, "params", FrozenMap(params))
        object.__setattr__(self, "units", FrozenMap(units))

    def plant_class(self) -> type:
        return registry.plant_class(self.kind)

    def validate(self, prefix: str) -> None:
        if not isinstance(self.kind, str):
            raise ConfigError(f"{prefix}.kind", f"expected a string, got {self.kind!r}")
        try:
            cls = registry.plant_class(self.kind)
        except ConfigError as exc:
            raise exc.under(prefix) from None
        check_fields(self, prefix)
        if (self.coords or self.inputs) and len(self.inputs) != len(self.coords):
            raise ConfigError(f"{prefix}.inputs", f"{len(self.inputs)} inputs for "
                              f"{len(self.coords)} coordinates; underactuated plants are not "
                              f"supported yet: name one input per coordinate")
        _check_f_names(self, prefix)
        for name, unit in self.units.items():
            if not isinstance(unit, str):
                raise ConfigError(f"{prefix}.units.{name}", f"expected a string, got {unit!r}")
        for name, value in self.params.items():
            if not _is_real(value):
                raise ConfigError(f"{prefix}.params.{name}", f"expected a number, got {value!r}")
        try:
            _, full = _built_plant(cls, self)
        except ConfigError as exc:
            raise _in_plant(prefix, exc) from None
        except ValueError as exc:  # a plant class of the user's: its message as it is
            raise ConfigError(prefix, str(exc)) from None
        # the config holds the complete parameter set, in the plant's order
        object.__setattr__(self, "params", full)

    def units_of(self) -> dict[str, str]:
        """Units of x, v, u and every parameter of this plant.  A plant with d > 1
        coordinates gives its own names' units, and under "x" and "u" the unit of a
        coordinate and of an input (what the norm metrics are in): the one they share,
        else their units listed per name ("q1: m, q2: rad")."""
        plant = _built_plant(registry.plant_class(self.kind), self)[0]
        units = plant.units
        if int(getattr(plant, "d", 1)) == 1:
            return units
        out = dict(units)
        for key, names in (("x", plant.coords), ("u", plant.inputs)):
            if key not in names:
                seen = [units.get(n, "") for n in names]
                out[key] = seen[0] if len(set(seen)) == 1 else \
                    ", ".join(f"{n}: {u}" for n, u in zip(names, seen, strict=True))
        return out


#: plants already built from a config, keyed by (plant class, params with their types, f,
#: units) -> (plant, its complete parameter set): validating a 10,000-scenario study built
#: the same three plants 90,000 times otherwise (most of its expansion time).  The plants
#: are only read here (units, start check), never handed out.
_BUILT_PLANTS: dict[tuple, tuple[Any, FrozenMap]] = {}
_BUILT_MAX = 1024


def _built_plant(cls: type, pc: PlantConfig) -> tuple[Any, FrozenMap]:
    """``(cls.from_config(pc.params, pc.f, pc.units), FrozenMap of its params)``, built
    once per distinct input (raises what from_config raises; failures are not kept)."""
    # repr tells -0.0 from 0.0 (equal as keys, but not in the config's JSON and id)
    key = (cls, tuple((k, type(v), repr(v)) for k, v in pc.params._items), pc.f,
           pc.units._items, pc.coords, pc.inputs)
    hit = _BUILT_PLANTS.get(key)
    if hit is None:
        if pc.coords or pc.inputs or isinstance(pc.f, tuple):  # d > 1: names travel along
            try:
                plant = cls.from_config(pc.params, pc.f, pc.units, coords=pc.coords,
                                        inputs=pc.inputs)
            except TypeError:
                raise ConfigError("coords", f"{cls.__name__} plants name their own "
                                  f"coordinates and inputs; remove coords and inputs (or use "
                                  f"a plant kind that takes them)") from None
        else:
            plant = cls.from_config(pc.params, pc.f, pc.units)
        hit = (plant, FrozenMap(plant.params))
        if len(_BUILT_PLANTS) >= _BUILT_MAX:
            _BUILT_PLANTS.clear()
        _BUILT_PLANTS[key] = hit
    return hit


def _in_plant(prefix: str, exc: ConfigError) -> ConfigError:
    """A plant's error (path ``k``, ``f``, ``units.x``: relative to the plant) put under
    its role: ``exact.params.k``, ``exact.f``, ``exact.units.x``."""
    head = exc.path.split(".")[0]
    if not exc.path or head in ("f", "units", "kind", "params", "coords", "inputs"):
        return exc.under(prefix)
    return exc.under(f"{prefix}.params")


@dataclass(frozen=True)
class ExactConfig(PlantConfig):
    """The Exact plant (the simulated real system): a plant plus how it is stepped and
    the actuator limits of the force it receives."""

    integrator: str = declare("euler", Choice(("euler", "rk4")),
                              doc="plant integration over one controller step: \"euler\" "
                              "(explicit, the horizon constraints' scheme) or \"rk4\"")
    u_min: float | tuple[float, ...] = declare(
        -math.inf, _per_coord(Real(allow_inf=True), "input"), unit="[u]",
        also=f"< u_max; {_PER_INPUT_RULE}", doc="actuator lower limit: the plant receives "
        "min(max(u, u_min), u_max); -inf = none")
    u_max: float | tuple[float, ...] = declare(
        math.inf, _per_coord(Real(allow_inf=True), "input"), unit="[u]",
        also=f"> u_min; {_PER_INPUT_RULE}", doc="actuator upper limit: the plant receives "
        "min(max(u, u_min), u_max); inf = none")

    def validate(self, prefix: str) -> None:
        super().validate(prefix)
        lows, highs = _paired(self.u_min, self.u_max)
        for i, (lo, hi) in enumerate(zip(lows, highs, strict=True)):
            at = "" if len(lows) == 1 else f"[{i}]"
            if float(hi) == -math.inf or float(lo) == math.inf:
                name = "u_max" if float(hi) == -math.inf else "u_min"
                value = hi if name == "u_max" else lo
                raise ConfigError(f"{prefix}.{name}{at}" if isinstance(
                    getattr(self, name), tuple) else f"{prefix}.{name}",
                    f"{value!r} leaves no admissible input; use a finite limit (or "
                    f"{'inf' if name == 'u_max' else '-inf'} for none)")
            if not float(lo) < float(hi):
                if len(lows) == 1:
                    raise ConfigError(f"{prefix}.u_min", f"must be < {prefix}.u_max, got "
                                      f"u_min = {self.u_min!r}, u_max = {self.u_max!r}")
                raise ConfigError(f"{prefix}.u_min", f"must be < {prefix}.u_max for every "
                                  f"input, got u_min = {lo!r}, u_max = {hi!r} for input "
                                  f"{i + 1}")


@dataclass(frozen=True)
class BoundsConfig:
    """Box bounds the horizon planner knows (docs/bounds.md): on the planned inputs u_i and
    the free grid positions q_3..q_N of every horizon; ±inf (the defaults) for none."""

    u_min: float | tuple[float, ...] = declare(
        -math.inf, _per_coord(Real(allow_inf=True), "input"), unit="[u]",
        also=f"< u_max; {_PER_INPUT_RULE}", doc="planner's lower bound on u; -inf = none")
    u_max: float | tuple[float, ...] = declare(
        math.inf, _per_coord(Real(allow_inf=True), "input"), unit="[u]",
        also=f"> u_min; {_PER_INPUT_RULE}", doc="planner's upper bound on u; inf = none")
    x_min: float | tuple[float, ...] = declare(
        -math.inf, _per_coord(Real(allow_inf=True)), unit="[x]",
        also=f"< x_max, <= q0; {_PER_COORD_RULE}", doc="planner's lower bound on the "
        "planned positions q_3..q_N; -inf = none")
    x_max: float | tuple[float, ...] = declare(
        math.inf, _per_coord(Real(allow_inf=True)), unit="[x]",
        also=f"> x_min, >= q0; {_PER_COORD_RULE}", doc="planner's upper bound on the "
        "planned positions q_3..q_N; inf = none")
    u_from_actuator: bool = declare(False, Flag(), also="not with u_min/u_max set",
                                    doc="take the planner's u bounds from the exact plant's "
                                    "actuator limits exact.u_min/u_max")

    def validate(self, prefix: str) -> None:
        check_fields(self, prefix)
        for lo_name, hi_name in (("u_min", "u_max"), ("x_min", "x_max")):
            lows, highs = _paired(getattr(self, lo_name), getattr(self, hi_name))
            for i, (lo, hi) in enumerate(zip(lows, highs, strict=True)):
                if not float(lo) < float(hi) or float(lo) == math.inf \
                        or float(hi) == -math.inf:
                    at = "" if len(lows) == 1 else f" for entry {i + 1}"
                    raise ConfigError(f"{prefix}.{lo_name}", f"must be < {prefix}.{hi_name} "
                                      f"(finite or ±inf for none), got {lo_name} = {lo!r}, "
                                      f"{hi_name} = {hi!r}{at}")
        if self.u_from_actuator and (_any_finite(self.u_min) or _any_finite(self.u_max)):
            raise ConfigError(f"{prefix}.u_from_actuator", "takes the u bounds from "
                              "exact.u_min/u_max; do not also set bounds.u_min/u_max")


def _any_finite(value: Any) -> bool:
    return any(math.isfinite(float(v)) for v in (value if isinstance(value, tuple)
                                                  else (value,)))


#: fields added after scenario ids were pinned: left out of config_to_flat (and so of the
#: scenario id) while at their defaults, so every existing id stays what it was
_NEW_AT_DEFAULT = ("bounds.u_min", "bounds.u_max", "bounds.x_min", "bounds.x_max",
                   "bounds.u_from_actuator", "controller.antiwindup")


# ----------------------------------------------------------------------------- groups


@dataclass(frozen=True)
class CostConfig:
    """Horizon cost (paper §IV): tracking term h_q(x^N − x), effort term h_u(u).

    ``kind="tamed"``: h(e) = ln(1 + M (|e|/A)^α); ``kind="power"``: (|e|/A)^α.
    The sign in h', h'' is softened as tanh(e/w).
    """

    kind: str = declare("tamed", Choice(values_of=registry.cost_kinds), paper=True,
                        slot="C_KIND", doc="\"tamed\": ln(1 + M (|e|/A)^α); \"power\": "
                        "(|e|/A)^α (the paper's original form)")
    A_x: float | tuple[float, ...] = declare(
        0.1, _per_coord(_POSITIVE), unit="[x]", paper=True, slot="C_A_X",
        also=_PER_COORD_RULE, doc="tracking cost width: 0.1 \"loose\", 0.05 \"strict\"")
    alpha_x: float | tuple[float, ...] = declare(
        6.0, _per_coord(Real(lo=1.0)), paper=True, slot="C_ALPHA_X", also=_PER_COORD_RULE,
        doc="tracking cost exponent: 6 \"sharp\", 2 \"soft\"")
    B_x: float | tuple[float, ...] = declare(
        1.0, _per_coord(_NONNEGATIVE), slot="C_B_X", also=_PER_COORD_RULE,
        doc="tracking weight (eq. 8 has none; proposed 1)")
    A_u: float | tuple[float, ...] = declare(
        1.0, _per_coord(_POSITIVE, "input"), unit="[u]", paper=True, slot="C_A_U",
        also=_PER_INPUT_RULE, doc="effort cost width")
    alpha_u: float | tuple[float, ...] = declare(
        3.0, _per_coord(Real(lo=1.0), "input"), paper=True, slot="C_ALPHA_U",
        also=_PER_INPUT_RULE, doc="effort cost exponent")
    B_u: float | tuple[float, ...] = declare(
        1.0, _per_coord(_NONNEGATIVE, "input"), paper=True, slot="C_B_U",
        also=_PER_INPUT_RULE, doc="effort weight")
    M: float = declare(0.01, _POSITIVE, paper=True, slot="C_M",
                       doc="taming constant of the tamed cost")
    w: float = declare(1e-6, _POSITIVE, unit="[x] or [u]", paper=True, slot="C_W",
                       doc="softening width of sgn(e) ≈ tanh(e/w) in h' and h''")
    B_terminal: float = declare(0.0, _NONNEGATIVE, slot="C_B_TERMINAL",
                                doc="extra weight on the last grid point's tracking term "
                                "(paper: none)")

    def validate(self, prefix: str) -> None:
        check_fields(self, prefix)


#: the horizon solvers (kernel codes: fptmpc.engine.solver_kernels; options: the
#: ``methods`` of each SolverConfig declaration)
SOLVER_METHODS = ("fpt", "anderson", "fpt-scaled", "fpt-newton", "newton", "ipopt")
#: the methods that iterate eq. (44) (budget ``iterations``, contraction certificate)
FIXED_POINT_METHODS = ("fpt", "anderson", "fpt-scaled", "fpt-newton")
_FP = FIXED_POINT_METHODS


@dataclass(frozen=True)
class SolverConfig:
    """Horizon solver: "fpt" (paper eq. 44 on Jᵀ∇Φ), "anderson" (Anderson-accelerated
    fpt), "fpt-scaled" (eq. 44 in Jacobi-scaled unknowns), "fpt-newton" (eq. 44 on the
    Newton direction), "newton" (inertia-corrected Newton-KKT), "ipopt" (CasADi + IPOPT,
    optional extra).  Fields a method does not use are ignored by it (docs/solvers.md);
    each declaration's ``methods`` says which use it and ``api`` its keyword name in
    ``HorizonSolver``."""

    method: str = declare("fpt", Choice(SOLVER_METHODS), paper=True,
                          doc="horizon solver: fpt (the paper's), anderson, fpt-scaled, "
                          "fpt-newton, newton, ipopt (needs pip install 'fptmpc[ipopt]')")
    iterations: int = declare(100, Integer(1, 1_000_000), paper=True, methods=_FP,
                              budget=True, doc="fixed-point methods (fpt, anderson, "
                              "fpt-scaled, fpt-newton): iterations per horizon")
    tol: float = declare(0.0, _NONNEGATIVE, methods=_FP, doc="fixed-point methods: stop "
                         "when ‖∇Φ‖ < tol; 0 runs the fixed count (paper)")
    phi: str = declare("tanh", _PHI, methods=_FP, doc="φ family of eq. 44: \"tanh\" "
                       "(g·tanh ξ) or \"algebraic\" (g·ξ/(1+|ξ|))")
    phi_gain: float = declare(2.0, _GAIN, methods=_FP, doc="g in φ; > 1 so that φ has an "
                              "attractive fixed point ξ* > 0")
    A_opt_mode: str = declare("safe", Choice(("safe", "fixed")), methods=_FP, api="A_opt",
                              doc="\"safe\": A_opt from the method's convergence "
                              "condition (fpt: −κ/(φ'(ξ*) λ_max(JᵀJ)), tracked along the "
                              "iterations; fpt-newton: −κ/φ'(ξ*)); \"fixed\": use A_opt")
    A_opt: float = declare(-0.05, _NEGATIVE, methods=_FP, doc="fixed optimizer A "
                           "(A_opt_mode = \"fixed\"); fpt: locally convergent for "
                           "−2/(φ'(ξ*) λ_max(JᵀJ)) < A_opt < 0")
    kappa: float = declare(1.0, Real(lo=0.0, hi=2.0, lo_open=True, hi_open=True),
                           methods=_FP, doc="safety factor of the safe A_opt")
    u_ini: float = declare(10.0, _ANY, unit="[u]", paper=True, methods=SOLVER_METHODS,
                           doc="starting value of every u")
    warm_start: bool = declare(False, Flag(), doc="start each horizon from the previous "
                               "solution, shifted")
    anderson_memory: int = declare(5, Integer(1, 50), methods=("anderson",), api="memory",
                                   doc="anderson: depth of the mixing memory")
    step_norm: str = declare("plan", Choice(("plan", "all")), methods=("fpt-newton",),
                             doc="fpt-newton: norm of h in eq. 44, \"plan\" (over x and "
                             "u; the multipliers follow unbounded) or \"all\" (every "
                             "unknown)")
    certificate: bool = declare(False, Flag(), methods=_FP, doc="fixed-point methods: "
                                "record each horizon's contraction certificate (predicted "
                                "factor, iterations to certificate_tol) from the extreme "
                                "eigenvalues of the linearised map at the final iterate; "
                                "costly (~140 banded factorisations)")
    certificate_tol: float = declare(1e-8, _POSITIVE, methods=_FP, doc="‖∇Φ‖ the "
                                     "certificate's predicted iteration count aims at")
    newton_tol: float = declare(1e-10, _POSITIVE, methods=("newton",), api="tol",
                                doc="newton: stop when ‖∇Φ‖ < newton_tol")
    newton_max_iter: int = declare(100, Integer(1, 100_000), methods=("newton",),
                                   api="max_iter", budget=True,
                                   doc="newton: iteration budget")
    ipopt_tol: float = declare(1e-10, _POSITIVE, methods=("ipopt",), api="tol",
                               doc="ipopt: IPOPT's tol (its scaled KKT error)")
    ipopt_max_iter: int = declare(100, Integer(1, 100_000), methods=("ipopt",),
                                  api="max_iter", budget=True, doc="ipopt: IPOPT's max_iter")
    ipopt_history: bool = declare(True, Flag(), methods=("ipopt",), api="history",
                                  doc="ipopt: record ‖∇Φ‖ at every IPOPT iterate (a Python "
                                  "callback per iterate); off: IPOPT runs without a "
                                  "callback and the history holds the start's and the "
                                  "final iterate's ‖∇Φ‖ only (NaN between)")
    ipopt_warm_multipliers: bool = declare(False, Flag(), methods=("ipopt",),
                                           api="warm_multipliers",
                                           doc="ipopt: with warm_start, IPOPT also starts "
                                           "from the previous horizon's multipliers λ, "
                                           "shifted (its warm_start_init_point); off: its "
                                           "own least-squares estimate")

    def validate(self, prefix: str) -> None:
        check_fields(self, prefix)
        if self.method == "ipopt":
            from fptmpc.engine.ipopt import INSTALL_HINT, available

            if not available():
                raise ConfigError(f"{prefix}.method", f"'ipopt' needs CasADi, which is not "
                                  f"installed; install the optional extra: {INSTALL_HINT}")

    @property
    def budget(self) -> int:
        """Iterations the method may take per horizon (its history has budget + 1 entries):
        the field declared as the budget of this method."""
        return getattr(self, budget_field(self.method))


def budget_field(method: str) -> str:
    """The SolverConfig field that is ``method``'s iteration budget."""
    for name, decl in declared_fields(SolverConfig):
        if decl.budget and method in (decl.methods or ()):
            return name
    raise ConfigError("solver.method", f"must be one of {', '.join(SOLVER_METHODS)}; got "
                      f"{method!r}")


def solver_fields(method: str) -> dict[str, str]:
    """The SolverConfig fields that ``method`` uses, by their ``HorizonSolver`` keyword:
    keyword -> field name (``A_opt`` stands for A_opt_mode and A_opt together)."""
    out: dict[str, str] = {}
    for name, decl in declared_fields(SolverConfig):
        if decl.methods is not None and method in decl.methods:
            out.setdefault(decl.api or name, name)
    return out


#: controller.kind values (fptmpc.engine.adaptive gives each its kernel code)
CONTROLLER_KINDS = ("fpt", "computed-torque", "mpc-hold")


@dataclass(frozen=True)
class ControllerConfig:
    """FPT-based adaptive tracking controller (paper §IV, eqs. 44/45)."""

    Lambda: float = declare(1.0, _POSITIVE, unit="1/s", paper=True,
                            doc="kinematic-block time exponent Λ (eq. 45)")
    A: float = declare(-3.0, _NEGATIVE, paper=True,
                       doc="deformation parameter: −3 \"fast\", −0.3 \"slow\"")
    phi: str = declare("tanh", _PHI, doc="φ family of the deformation: \"tanh\" or "
                       "\"algebraic\"")
    phi_gain: float = declare(2.0, _GAIN, doc="gain g of φ (presets: 3, φ = 3 tanh, "
                              "ξ* = 2.985)")
    deform_from_step: int = declare(11, Integer(1), doc="first controller step (1-based) "
                                    "with deformation; before it the desired acceleration "
                                    "is applied")
    adaptive: bool = declare(True, Flag(), doc="deformation on; off gives the plain "
                             "approximate-model computed torque")
    accel_source: str = declare("second-difference", Choice(("second-difference", "model")),
                                doc="optimized acceleration fed forward: "
                                "\"second-difference\" of the plan, or \"model\" (the "
                                "generator's f at the plan)")
    kind: str = declare("fpt", Choice(CONTROLLER_KINDS), also="adaptive is read only by "
                        "kind = \"fpt\"", doc="tracking: \"fpt\" (the adaptive FPT "
                        "controller), \"computed-torque\" (the approximate-model inverse "
                        "without deformation, = fpt with adaptive = false), \"mpc-hold\" "
                        "(plain receding horizon: the plan's input of each interval held "
                        "over dt_h, no tracking controller)")
    antiwindup: str = declare("on", Choice(("on", "off")), doc="when the actuator clipped "
                              "the input, the deformation's r_prev becomes the acceleration "
                              "the approximate model predicts for the applied input "
                              "(docs/bounds.md); no effect without actuator limits")

    def validate(self, prefix: str) -> None:
        check_fields(self, prefix)


@dataclass(frozen=True)
class NominalConfig:
    """Nominal trajectory x^N(t) (not in the paper; default 0.4 sin(5 t)).

    ``kind="sine"``: offset + amplitude·sin(omega·t + phase).
    ``kind="samples"``: linear interpolation of ``values`` taken every ``sample_dt``
    seconds from t = 0 (held constant after the last sample).
    """

    kind: str = declare("sine", Choice(("sine", "samples")), doc="\"sine\" or \"samples\"")
    amplitude: float | tuple[float, ...] = declare(0.4, _per_coord(_ANY), unit="[x]",
                                                   also=_PER_COORD_RULE, doc="sine amplitude")
    omega: float | tuple[float, ...] = declare(5.0, _per_coord(_ANY), unit="rad/s",
                                               also=_PER_COORD_RULE,
                                               doc="sine angular frequency")
    phase: float | tuple[float, ...] = declare(0.0, _per_coord(_ANY), unit="rad",
                                               also=_PER_COORD_RULE, doc="sine phase")
    offset: float | tuple[float, ...] = declare(0.0, _per_coord(_ANY), unit="[x]",
                                                also=_PER_COORD_RULE, doc="constant offset")
    values: tuple[float, ...] | tuple[tuple[float, ...], ...] = declare(
        (), PerCoordinate(Reals()), unit="[x]", also="at least 2 for kind = \"samples\"; a "
        "list of lists has one list per coordinate (d), all of one length",
        doc="samples of x^N (kind = \"samples\"): one list for every coordinate, or one "
        "list per coordinate")
    sample_dt: float = declare(0.01, _POSITIVE, unit="s", doc="sample spacing of values")

    def validate(self, prefix: str) -> None:
        check_fields(self, prefix)
        rows = self.values if _NOMINAL_VALUES.is_list(self.values) else (self.values,)
        if self.kind == "samples" and min(len(r) for r in rows) < 2:
            raise ConfigError(f"{prefix}.values", "kind='samples' needs at least 2 values")
        if len({len(r) for r in rows}) > 1:
            raise ConfigError(f"{prefix}.values", f"the per-coordinate sample lists differ "
                              f"in length ({', '.join(str(len(r)) for r in rows)}); give "
                              f"every coordinate the same number of samples")


# ----------------------------------------------------------------------------- uncertainty
#: disturbance.kind values
DISTURBANCE_KINDS = ("none", "step", "sine", "white")


@dataclass(frozen=True)
class NoiseConfig:
    """Measurement noise of the loop (not in the paper; default none): the controller and
    the re-planning see q + n_x, q̇ + n_v (white Gaussian, drawn per controller step), and
    the controller's observed acceleration is the finite difference of the measured
    velocity, optionally low-pass filtered (docs/method.md §11).  All zero: exact state
    feedback and the exact acceleration, as without this group."""

    x_std: float = declare(
        0.0, _NONNEGATIVE, unit="[x]", doc="standard deviation of the position measurement "
        "noise (0 = exact)")
    v_std: float = declare(
        0.0, _NONNEGATIVE, unit="[x]/s", doc="standard deviation of the velocity measurement "
        "noise (0 = exact)")
    accel_filter_tau: float = declare(
        0.0, _NONNEGATIVE, unit="s", doc="time constant of the first-order filter on the "
        "observed acceleration (finite difference of the measured velocity); 0 = unfiltered")
    seed: int = declare(0, Integer(0), doc="seed of the scenario's noise and white "
                        "disturbance (with a number derived from the rest of the config)")

    def validate(self, prefix: str) -> None:
        check_fields(self, prefix)

    @property
    def active(self) -> bool:
        """True when the loop measures with noise or filters the observed acceleration."""
        return self.x_std > 0.0 or self.v_std > 0.0 or self.accel_filter_tau > 0.0


@dataclass(frozen=True)
class DisturbanceConfig:
    """A disturbance force d(t) on the exact plant (not in the paper; default none), added
    to the input the plant receives after the actuator limits: q̈ = f(q, q̇, u + d), d held
    over each controller step; d = 0 before ``onset``."""

    kind: str = declare("none", Choice(DISTURBANCE_KINDS), doc="\"none\", \"step\" "
                        "(amplitude from onset on), \"sine\" (amplitude·sin(2π·frequency·"
                        "(t − onset))), \"white\" (band-limited Gaussian, std amplitude, "
                        "first-order spectrum of bandwidth; seeded by noise.seed)")
    amplitude: float = declare(1.0, _ANY, unit="[u]", also="white: >= 0",
                               doc="step height, sine amplitude, or white standard deviation")
    frequency: float = declare(1.0, _POSITIVE, unit="Hz", doc="sine frequency")
    onset: float = declare(0.0, _NONNEGATIVE, unit="s", doc="time the disturbance starts")
    bandwidth: float = declare(10.0, _POSITIVE, unit="Hz", doc="white: −3 dB bandwidth of "
                               "the first-order filter that shapes the noise")

    def validate(self, prefix: str) -> None:
        check_fields(self, prefix)
        if self.kind == "white" and self.amplitude < 0.0:
            raise ConfigError(f"{prefix}.amplitude", f"is the standard deviation of a white "
                              f"disturbance and must be >= 0, got {self.amplitude!r}")


#: fields added after the v0.3 scenario ids were fixed: config_to_flat leaves each out while
#: it holds its default, so every existing scenario keeps its JSON and id (readers take the
#: declared default for a missing key)
FLAT_AT_DEFAULT_OMITTED = ("controller.kind", "noise.x_std", "noise.v_std",
                           "noise.accel_filter_tau", "noise.seed", "disturbance.kind",
                           "disturbance.amplitude", "disturbance.frequency",
                           "disturbance.onset", "disturbance.bandwidth")


def _uncertainty_rules(cfg: Any) -> None:
    """What the d > 1 loop does not have yet: disturbances."""
    if cfg.d == 1:
        return
    if cfg.disturbance.kind != "none":
        raise ConfigError("disturbance.kind", "disturbances are implemented for d = 1 "
                          "plants only; use \"none\" for this d > 1 plant")
# ----------------------------------------------------------------------------- end uncertainty


def _exact_default() -> ExactConfig:
    return ExactConfig(kind="duffing", params=FrozenMap(m=1.0, k=100.0, l=0.5, b=1.2))


def _approximate_default() -> PlantConfig:
    return PlantConfig(kind="duffing", params=FrozenMap(m=1.2, k=120.0, l=0.6, b=1.5))


def _generator_default() -> PlantConfig:
    return PlantConfig(kind="duffing", params=FrozenMap(m=0.9, k=90.0, l=0.4, b=0.7))


@dataclass(frozen=True)
class ScenarioConfig:
    """One closed-loop scenario: plant (exact), controller model (approximate),
    optimizer model (generator), cost, solver, controller, timing.

    Defaults reproduce the paper's "fast, loose, sharp" scenario on the stable
    reading documented in docs/method.md (Δt = 1 ms, Δt_h = 50 ms, T = 10 s).
    """

    name: str = declare("scenario", Text(), doc="scenario name (set by the study)")
    exact: ExactConfig = field(default_factory=_exact_default, metadata={
        "paper": True, "doc": "the simulated real plant (Table 1, Exact)"})
    approximate: PlantConfig = field(default_factory=_approximate_default, metadata={
        "paper": True, "doc": "the controller's model (Table 1, Approximate)"})
    generator: PlantConfig = field(default_factory=_generator_default, metadata={
        "paper": True, "doc": "the horizon optimizer's model (Table 1, Traj. Generator)"})
    cost: CostConfig = field(default_factory=CostConfig)
    solver: SolverConfig = field(default_factory=SolverConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    nominal: NominalConfig = field(default_factory=NominalConfig)
    bounds: BoundsConfig = field(default_factory=BoundsConfig)
    dt: float = declare(1e-3, _POSITIVE, unit="s", doc="controller and plant step")
    dt_h: float = declare(5e-2, _POSITIVE, unit="s", also="a whole multiple of dt",
                          doc="horizon grid step; dt_h = dt with chaining = \"block\" is "
                          "the literal one-Δt reading (diverges)")
    T: float = declare(10.0, _POSITIVE, unit="s", also=">= dt_h", doc="simulated time")
    N: int = declare(6, Integer(4, MAX_N), paper=True, doc="horizon grid points (x_1, x_2 "
                     "fixed; 3(N−2) unknowns)")
    chaining: str = declare("first-interval", Choice(("first-interval", "block")),
                            doc="\"first-interval\": re-plan every dt_h from the realized "
                            "state, track the plan's first interval; \"block\": track N−2 "
                            "intervals, then re-plan")
    q0: float | tuple[float, ...] = declare(0.0, _per_coord(_ANY), unit="[x]",
                                            also=_PER_COORD_RULE, doc="initial position")
    v0: float | tuple[float, ...] = declare(0.0, _per_coord(_ANY), unit="[x]/s",
                                            also=_PER_COORD_RULE, doc="initial velocity")
    eigenvalues: bool = declare(True, Flag(), doc="compute the JᵀJ spectrum at each "
                                "horizon's final iterate (paper Figs. 4, 7, …)")
    bound_x: float = declare(100.0, _POSITIVE, unit="[x]",
                             doc="divergence bound on |q| and on the plan")
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)

    def __post_init__(self) -> None:
        Text().check("name", self.name)
        for part in PLANT_ROLES:
            group = getattr(self, part)
            want = ExactConfig if part == "exact" else PlantConfig
            if not isinstance(group, want):
                raise ConfigError(part, f"expected a {want.__name__}, got {group!r}")
            group.validate(part)
        self.cost.validate("cost")
        self.solver.validate("solver")
        self.controller.validate("controller")
        self.nominal.validate("nominal")
        self.noise.validate("noise")
        self.disturbance.validate("disturbance")
        self.bounds.validate("bounds")
        check_fields(self)
        dt, dt_h, T = float(self.dt), float(self.dt_h), float(self.T)
        ratio = dt_h / dt
        if not math.isfinite(ratio) or ratio > MAX_STEPS:
            raise ConfigError("dt_h", f"dt_h/dt = {ratio:.3g} controller steps per horizon "
                              f"interval; at most {MAX_STEPS:g}")
        if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio) or round(ratio) < 1:
            raise ConfigError("dt_h", f"must be a whole multiple of dt (dt={dt}), got "
                              f"{self.dt_h!r}")
        if T < dt_h:
            raise ConfigError("T", f"must be >= dt_h ({dt_h}), got {self.T!r}")
        steps = T / dt
        if not math.isfinite(steps) or steps > MAX_STEPS:
            raise ConfigError("T", f"T/dt = {steps:.3g} controller steps; at most "
                              f"{MAX_STEPS:g} (shorten T or lengthen dt)")
        _coordinate_rules(self)
        _uncertainty_rules(self)
        _bounds_hold_at_start(self)
        _shared_state_meaning(self)
        _usable_at_start(self)

    @property
    def steps_per_interval(self) -> int:
        """Controller steps per horizon grid interval, dt_h / dt."""
        return int(round(self.dt_h / self.dt))

    @property
    def n_steps(self) -> int:
        """Controller steps in the whole run, round(T / dt)."""
        return int(round(self.T / self.dt))

    @property
    def d(self) -> int:
        """The plants' number of coordinates (= inputs); 1 for the SISO plants."""
        return plant_shape(self.exact)[0]


#: the nominal's values check (its per-coordinate form is a list of lists)
_NOMINAL_VALUES = PerCoordinate(Reals())


def _paired(lo: Any, hi: Any) -> tuple[list[Any], list[Any]]:
    """Two per-input values as equal-length lists (a number repeated to the other's
    length; lengths that differ are the length rule's to refuse)."""
    lows = list(lo) if isinstance(lo, tuple) else [lo]
    highs = list(hi) if isinstance(hi, tuple) else [hi]
    n = max(len(lows), len(highs))
    lows = lows * n if len(lows) == 1 else lows
    highs = highs * n if len(highs) == 1 else highs
    m = min(len(lows), len(highs))
    return lows[:m], highs[:m]


def _check_f_names(pc: PlantConfig, prefix: str) -> None:
    """A list f (d > 1): one expression per named coordinate, each in the coordinates,
    their ``<coord>_dot``, the inputs and the declared parameters only."""
    if not isinstance(pc.f, tuple):
        return
    from fptmpc.engine.expression_tree import parse_expression

    coords, inputs = pc.coords, pc.inputs
    if not coords:
        raise ConfigError(f"{prefix}.f", "a list of expressions needs the coordinates named: "
                          "set coords (and inputs), one name per expression")
    if len(pc.f) != len(coords):
        raise ConfigError(f"{prefix}.f", f"{len(pc.f)} expressions for {len(coords)} "
                          f"coordinates ({', '.join(coords)}); give one expression per "
                          f"coordinate")
    known = set(coords) | {f"{c}_dot" for c in coords} | set(inputs) | set(pc.params)
    for i, text in enumerate(pc.f):
        at = f"{prefix}.f[{i}]"
        try:
            tree = parse_expression(text)
        except ConfigError as exc:
            raise ConfigError(at, exc.problem) from None
        except ValueError as exc:
            raise ConfigError(at, str(exc).removeprefix("f: ")) from None
        if tree.variables:
            used = ", ".join(sorted(tree.variables))
            raise ConfigError(at, f"uses {used}, the SISO variables; this plant's coordinates "
                              f"are {', '.join(coords)} (velocities {coords[0]}_dot, …) and "
                              f"its inputs {', '.join(inputs) or '(none named)'}")
        for name in tree.params:
            if name in known:
                continue
            if name.endswith("_dot"):
                raise ConfigError(at, f"unknown coordinate {name[:-4]!r} in {name!r}; the "
                                  f"coordinates are {', '.join(coords)}")
            raise ConfigError(at, f"unknown name {name!r}: not a coordinate "
                              f"({', '.join(coords)}), a velocity (<coord>_dot), an input "
                              f"({', '.join(inputs) or 'none named'}) or a parameter under "
                              f"{prefix}.params")


def plant_shape(pc: PlantConfig) -> tuple[int, tuple[str, ...], tuple[str, ...]]:
    """(d, coordinate names, input names) of the plant a PlantConfig builds: (1, ("x",),
    ("u",)) for the SISO plants."""
    plant = _built_plant(registry.plant_class(pc.kind), pc)[0]
    d = int(getattr(plant, "d", 1))
    coords = tuple(getattr(plant, "coords", ()) or ()) or (("x",) if d == 1 else ())
    inputs = tuple(getattr(plant, "inputs", ()) or ()) or (("u",) if d == 1 else ())
    return d, coords, inputs


#: groups with per-coordinate fields, in ScenarioConfig order ("" = the top level)
_PER_COORD_GROUPS = ("exact", "approximate", "generator", "cost", "solver", "controller",
                     "nominal", "bounds", "")


def _bounds_hold_at_start(cfg: ScenarioConfig) -> None:
    """The start q0 (and q0 + dt_h·v0, the horizon's second grid point) inside the
    planner's state bounds, and actuator-derived u bounds usable."""
    b = cfg.bounds
    lows, highs = _paired(b.x_min, b.x_max)
    q0 = list(cfg.q0) if isinstance(cfg.q0, tuple) else [cfg.q0] * len(lows)
    v0 = list(cfg.v0) if isinstance(cfg.v0, tuple) else [cfg.v0] * len(lows)
    for i, (lo, hi) in enumerate(zip(lows, highs, strict=True)):
        for what, q in (("q0", q0[i % len(q0)]),
                        ("q0 + dt_h·v0", q0[i % len(q0)] + cfg.dt_h * v0[i % len(v0)])):
            if not float(lo) <= float(q) <= float(hi):
                at = "" if len(lows) == 1 else f" (coordinate {i + 1})"
                raise ConfigError("bounds.x_min" if float(q) < float(lo) else "bounds.x_max",
                                  f"the start {what} = {q:g}{at} is outside the planner's "
                                  f"state bounds [{lo}, {hi}]; widen them or move q0/v0")
    if b.u_from_actuator and not (_any_finite(cfg.exact.u_min)
                                  or _any_finite(cfg.exact.u_max)):
        raise ConfigError("bounds.u_from_actuator", "the exact plant has no actuator limits "
                          "(exact.u_min/u_max are ±inf): set them, or leave this false")


def _coordinate_rules(cfg: ScenarioConfig) -> None:
    """The rules between the plants' coordinates and the per-coordinate fields: fully
    actuated plants, one d for the three roles, list lengths = d, an affine approximate
    model for d > 1; for d = 1 a one-entry list is stored as its value."""
    shapes = {}
    for part in PLANT_ROLES:
        pc = getattr(cfg, part)
        d, coords, inputs = shapes[part] = plant_shape(pc)
        if len(inputs) != d:
            raise ConfigError(f"{part}.inputs", f"the {pc.kind} plant has {len(inputs)} inputs "
                              f"for {d} coordinates; underactuated plants are not supported "
                              f"yet")
    dims = {part: sh[0] for part, sh in shapes.items()}
    if len(set(dims.values())) > 1:
        odd = next(p for p in PLANT_ROLES if dims[p] != dims["exact"])
        listing = ", ".join(f"{p} {dims[p]} ({', '.join(shapes[p][1])})" for p in PLANT_ROLES)
        raise ConfigError(f"{odd}.coords", f"the plants disagree on the number of "
                          f"coordinates: {listing}; the three roles must model one plant")
    d, coords, inputs = shapes["exact"]
    for g in _PER_COORD_GROUPS:
        obj = getattr(cfg, g) if g else cfg
        for name, decl in declared_fields(type(obj)):
            check = decl.check
            if name == "f" or not isinstance(check, PerCoordinate):
                continue
            value = getattr(obj, name)
            if not check.is_list(value):
                continue
            names = inputs if check.over == "input" else coords
            path = f"{g}.{name}" if g else name
            if len(value) != d:
                raise ConfigError(path, f"a list of {len(value)} values, but the plants have "
                                  f"{d} {check.over}s ({', '.join(names)}); give one value per "
                                  f"{check.over}, or one value for all")
            if d == 1:
                object.__setattr__(obj, name, value[0])
    if d > 1:
        pc = cfg.approximate
        plant = _built_plant(registry.plant_class(pc.kind), pc)[0]
        if not getattr(plant, "is_affine", False):
            raise ConfigError("approximate.f" if pc.f else "approximate.kind",
                              "the controller for d > 1 inverts the approximate model as "
                              "u = B̂⁻¹(q̈Def − â) and needs it affine in the inputs, "
                              "f = a(q, q̇) + B(q, q̇)·u; write f so that no input is "
                              "multiplied by another or inside a function")


def plant_coordinates(cfg: ScenarioConfig) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(coordinate names, input names) of the scenario's plants: (("x",), ("u",)) for d = 1."""
    _, coords, inputs = plant_shape(cfg.exact)
    return coords, inputs


def _shared_state_meaning(cfg: ScenarioConfig) -> None:
    """The three plants must agree on what x and u are (their units)."""
    units = {part: getattr(cfg, part).units_of() for part in PLANT_ROLES}
    for what in ("x", "u"):
        seen = {part: u.get(what, "") for part, u in units.items()}
        if len(set(seen.values())) > 1:
            listing = ", ".join(f"{p} ({getattr(cfg, p).kind}) in {u!r}"
                                for p, u in seen.items())
            raise ConfigError(
                f"{'exact' if seen['exact'] != seen['generator'] else 'approximate'}.units."
                f"{what}", f"the plants disagree on the unit of {what}: {listing}; the three "
                f"roles must share one state meaning (set units.{what} of the expression "
                f"plants to match)")


def _usable_at_start(cfg: ScenarioConfig) -> None:
    """Each plant must be finite at the start: (q0, v0) with u = 0, and the generator also
    at the optimizer's starting force u_ini."""
    d = cfg.d
    for part in PLANT_ROLES:
        pc = getattr(cfg, part)
        cls = registry.plant_class(pc.kind)
        plant = _built_plant(cls, pc)[0]
        forces = (0.0, cfg.solver.u_ini) if part == "generator" else (0.0,)
        for u in forces:
            if d == 1:
                cls.check_start(plant, part, float(cfg.q0), float(cfg.v0), u)
            else:  # a d > 1 plant receives the start as tuples of d floats
                cls.check_start(plant, part, _of_d(cfg.q0, d), _of_d(cfg.v0, d), (u,) * d)


def _of_d(value: Any, d: int) -> tuple[float, ...]:
    return tuple(float(v) for v in value) if isinstance(value, tuple) else (float(value),) * d


# ----------------------------------------------------------------------------- paths

_GROUPS: dict[str, type] = {
    "exact": ExactConfig,
    "approximate": PlantConfig,
    "generator": PlantConfig,
    "cost": CostConfig,
    "solver": SolverConfig,
    "controller": ControllerConfig,
    "nominal": NominalConfig,
    "noise": NoiseConfig,
    "disturbance": DisturbanceConfig,
    "bounds": BoundsConfig,
}
_MAP_FIELDS = ("params", "units")


def is_plant_path(path: str) -> bool:
    """True for a plant's dynamic paths: ``<role>.params.<name>`` or ``<role>.units.<name>``."""
    parts = path.split(".")
    return len(parts) == 3 and parts[0] in PLANT_ROLES and parts[1] in _MAP_FIELDS \
        and bool(parts[2])


def field_declaration(path: str) -> Declaration | None:
    """The :class:`Declaration` of a static dotted field path (None for plant parameters,
    units and unknown paths)."""
    group, _, name = path.rpartition(".")
    cls = _GROUPS.get(group) if group else ScenarioConfig
    if cls is None:
        return None
    for fname, decl in declared_fields(cls):
        if fname == name:
            return decl
    return None


def field_paths() -> Mapping[str, type]:
    """Every static dotted field path of ScenarioConfig mapped to its Python type
    (read-only; built once).

    Plant parameters (``exact.params.k``) and units depend on the plant's kind and are
    not listed here; :func:`is_plant_path` recognises them."""
    if not _FIELD_PATHS:
        _FIELD_PATHS.append(MappingProxyType(_build_field_paths()))
    return _FIELD_PATHS[0]


_FIELD_PATHS: list[Mapping[str, type]] = []


def _build_field_paths() -> dict[str, type]:
    out: dict[str, type] = {}
    for f in fields(ScenarioConfig):
        if f.name in _GROUPS:
            for sub in fields(_GROUPS[f.name]):
                if sub.name in _MAP_FIELDS:
                    continue
                out[f"{f.name}.{sub.name}"] = _py_type(sub.type)
        else:
            out[f.name] = _py_type(f.type)
    return out


def _type_name(typ: type) -> str:
    return {tuple: "list[float]", ScalarOrList: "float", NameList: "list[str]",
            TextOrList: "str"}.get(typ, typ.__name__)


def _py_type(annotation: Any) -> type:
    text = str(annotation)
    if text == "str | tuple[str, ...]":
        return TextOrList
    if text == "tuple[str, ...]":
        return NameList
    if text.startswith("float | tuple"):
        return ScalarOrList
    if text.startswith("tuple"):
        return tuple
    return {"float": float, "int": int, "str": str, "bool": bool}[text]


def _is_list(value: Any) -> bool:
    return not isinstance(value, (str, bytes)) and hasattr(value, "__iter__") and \
        not isinstance(value, Mapping)


def _coerce(path: str, value: Any, typ: type) -> Any:
    if typ is ScalarOrList:
        if _is_list(value):
            return tuple(_coerce(f"{path}[{i}]", v, float) for i, v in enumerate(value))
        return _coerce(path, value, float)
    if typ is NameList:
        if not _is_list(value):
            raise ConfigError(path, f"expected a list of names, got {value!r}")
        return tuple(value)
    if typ is TextOrList:
        if isinstance(value, str):
            return value
        if not _is_list(value):
            raise ConfigError(path, f"expected a string or a list of strings, got {value!r}")
        for i, v in enumerate(value):
            if not isinstance(v, str):
                raise ConfigError(f"{path}[{i}]", f"expected a string, got {v!r}")
        return tuple(value)
    bad = ConfigError(path, f"expected {typ.__name__}, got {value!r}")
    if typ is float:
        if not _is_real(value):
            raise bad
        return float(value)
    if typ is int:
        if not _is_int(value):
            raise bad
        return int(value)
    if typ is bool:
        if not isinstance(value, bool) and type(value).__name__ != "bool_":
            raise bad
        return bool(value)
    if typ is tuple:
        if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
            raise bad
        return tuple(_coerce(f"{path}[{i}]", v, tuple if _is_list(v) else float)
                     for i, v in enumerate(value))
    if not isinstance(value, typ):
        raise bad
    return value


def config_from_dict(data: dict[str, Any], base: ScenarioConfig | None = None) -> ScenarioConfig:
    """Build a ScenarioConfig from a nested and/or dotted dict, on top of ``base``.

    Unknown keys raise ``ValueError`` naming the key and listing the valid ones.
    """
    flat = _flatten(data)
    paths = field_paths()
    for key in flat:
        if key not in paths and not is_plant_path(key):
            close = [p for p in paths if p.split(".")[-1] == key.split(".")[-1]]
            hint = f" (did you mean {' or '.join(close)}?)" if close else ""
            raise ConfigError(key, f"unknown field{hint}")
    return config_replace(base or ScenarioConfig(), flat)


def _flatten(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in data.items():
        path = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(_flatten(v, path + "."))
        else:
            out[path] = v
    return out


def _unknown(key: str, paths: Mapping[str, type]) -> ConfigError:
    head = key.split(".")[0]
    if head in PLANT_ROLES and len(key.split(".")) == 2:
        name = key.split(".")[1]
        return ConfigError(key, f"unknown field (plant parameters live under {head}.params; "
                                f"did you mean {head}.params.{name}?)")
    return ConfigError(key, "unknown field")


def _replace_plant(group: PlantConfig, sub: dict[str, Any], prefix: str) -> PlantConfig:
    """``group`` with the changes ``sub`` (keys: kind, f, params.NAME, units.NAME, and the
    exact plant's integrator/u_min/u_max).  A change of kind starts from the new kind's
    defaults (the exact plant keeps its integrator and limits)."""
    kind = sub.get("kind", group.kind)
    same = kind == group.kind
    params = dict(group.params) if same else {}
    units = dict(group.units) if same else {}
    f = group.f if same else ""
    plain: dict[str, Any] = {} if same else {"coords": (), "inputs": ()}
    for key, value in sub.items():
        if key.startswith("params."):
            params[key[len("params."):]] = value
        elif key.startswith("units."):
            units[key[len("units."):]] = value
        elif key == "f":
            f = value
        elif key != "kind":
            plain[key] = value
    new = dataclasses.replace(group, kind=kind, params=FrozenMap(params), f=f,
                              units=FrozenMap(units), **plain)
    new.validate(prefix)
    return new


def config_replace(cfg: ScenarioConfig, changes: Mapping[str, Any]) -> ScenarioConfig:
    """Return a copy of ``cfg`` with dotted-path ``changes`` applied and validated (a
    table value is a group of them: ``{"generator.params": {"k": 90.0}}`` is
    ``{"generator.params.k": 90.0}``)."""
    changes = _flatten(changes)
    paths = field_paths()
    top: dict[str, Any] = {}
    groups: dict[str, dict[str, Any]] = {}
    for key, value in changes.items():
        if is_plant_path(key):
            typ = float if key.split(".")[1] == "params" else str
            if typ is float and not _is_real(value):
                raise ConfigError(key, f"expected float, got {value!r}")
            if typ is str and not isinstance(value, str):
                raise ConfigError(key, f"expected str, got {value!r}")
            value = float(value) if typ is float else value
        elif key not in paths:
            raise _unknown(key, paths)
        else:
            value = _coerce(key, value, paths[key])
        if "." in key:
            g, name = key.split(".", 1)
            groups.setdefault(g, {})[name] = value
        else:
            top[key] = value
    for g, sub in groups.items():
        group = getattr(cfg, g)
        if g in PLANT_ROLES:
            group = _replace_plant(group, sub, g)
        else:
            group = dataclasses.replace(group, **sub)
            group.validate(g)
        top[g] = group
    return dataclasses.replace(cfg, **top)


#: fields written by :func:`config_to_flat` only when they differ from these defaults, so
#: that adding them kept the ids (content hashes) of every existing scenario
_FLAT_ONLY_IF_SET = {"solver.ipopt_history": True, "solver.ipopt_warm_multipliers": False}


def config_to_flat(cfg: ScenarioConfig) -> dict[str, Any]:
    """Dotted-path dict of every field (tuples become lists), JSON-serialisable.

    Plants contribute ``kind``, their ``params.<name>`` (all of them), and, for
    expression plants, ``f`` and ``units.<name>``; the exact plant also its
    integrator and actuator limits.  Fields added after scenario ids were first
    published are left out at their defaults (``_FLAT_ONLY_IF_SET``)."""
    out = _config_to_flat(cfg)
    for key, default in _FLAT_ONLY_IF_SET.items():
        if key in out and out[key] == default:
            del out[key]
    return out


def _config_to_flat(cfg: ScenarioConfig) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name in _field_names(type(cfg)):
        v = getattr(cfg, name)
        if name in PLANT_ROLES:
            out[f"{name}.kind"] = v.kind
            if v.f:
                out[f"{name}.f"] = list(v.f) if isinstance(v.f, tuple) else v.f
            for sub in ("coords", "inputs"):  # d > 1 only: d = 1 JSON stays as it was
                if getattr(v, sub):
                    out[f"{name}.{sub}"] = list(getattr(v, sub))
            for pname, value in v.params.items():
                out[f"{name}.params.{pname}"] = float(value)
            for uname, unit in v.units.items():
                out[f"{name}.units.{uname}"] = unit
            for sub in _field_names(type(v)):
                if sub not in ("kind", "f", "coords", "inputs") + _MAP_FIELDS:
                    out[f"{name}.{sub}"] = _listed(getattr(v, sub))
        elif is_dataclass(v):
            for sub in _field_names(type(v)):
                sv = getattr(v, sub)
                path = f"{name}.{sub}"
                if path in _OMITTED and sv == _OMITTED[path]:
                    continue
                out[path] = _listed(sv)
        else:
            out[name] = _listed(v)
    for path in _NEW_AT_DEFAULT:
        group, sub = path.split(".")
        if out.get(path) == _listed(getattr(type(getattr(cfg, group))(), sub)):
            del out[path]
    return out


#: default of each FLAT_AT_DEFAULT_OMITTED path
_OMITTED = {p: getattr(_GROUPS[p.split(".")[0]](), p.split(".")[1])
            for p in FLAT_AT_DEFAULT_OMITTED}


def _listed(value: Any) -> Any:
    """Tuples (also nested) as lists, for JSON; anything else as it is."""
    return [_listed(v) for v in value] if isinstance(value, tuple) else value


_FIELD_NAMES: dict[type, tuple[str, ...]] = {}


def _field_names(cls: type) -> tuple[str, ...]:
    """The dataclass field names of ``cls``, in order (``dataclasses.fields`` rebuilds
    them at every call, a third of config_to_flat's time)."""
    names = _FIELD_NAMES.get(cls)
    if names is None:
        names = _FIELD_NAMES[cls] = tuple(f.name for f in fields(cls))
    return names


# ----------------------------------------------------------------------------- reference


@dataclass(frozen=True)
class FieldInfo:
    """What one configuration field is: dotted path, type, default, unit, allowed range,
    one-line meaning and whether the paper gives its value."""

    path: str
    type: str
    default: Any
    unit: str
    range: str
    doc: str
    paper: bool


def _unit_text(unit: str, cfg: ScenarioConfig | None) -> str:
    """Resolve the placeholders [x] and [u] with the generator plant's units."""
    if "[" not in unit:
        return unit
    units = (cfg or ScenarioConfig()).generator.units_of()
    return unit.replace("[x]", units["x"]).replace("[u]", units["u"])


def _static_infos(cfg: ScenarioConfig | None = None) -> list[FieldInfo]:
    out: list[FieldInfo] = []
    default = ScenarioConfig()
    for f in fields(ScenarioConfig):
        if f.name in _GROUPS:
            group_default = getattr(default, f.name)
            for sub in fields(_GROUPS[f.name]):
                if sub.name in _MAP_FIELDS:
                    continue
                unit, rng, doc, paper = _described(sub)
                value = getattr(group_default, sub.name)
                out.append(FieldInfo(f"{f.name}.{sub.name}", _type_name(_py_type(sub.type)),
                                     list(value) if isinstance(value, tuple) else value,
                                     _unit_text(unit, cfg), rng, doc, paper))
        else:
            unit, rng, doc, paper = _described(f)
            out.append(FieldInfo(f.name, _type_name(_py_type(f.type)), getattr(default, f.name),
                                 _unit_text(unit, cfg), rng, doc, paper))
    return out


def _described(f: dataclasses.Field) -> tuple[str, str, str, bool]:
    """(unit, range, meaning, paper) of a field, from its declaration."""
    d = declaration(f)
    if d is None:  # a group or a plant's parameter table: only a meaning
        return "", "", f.metadata.get("doc", ""), bool(f.metadata.get("paper", False))
    return d.unit, d.range_text(), d.doc, d.paper


def _param_range(p: registry.Param) -> str:
    if p.lo is None:
        return ""
    return f"{'>' if p.lo_open else '>='} {p.lo:g}"


def describe_fields(kinds: list[str] | None = None) -> list[FieldInfo]:
    """The field reference: every static field, then the parameters of every plant kind
    (``<role>.params.<name>`` shown once per kind as ``<role>.params.<name> (kind)``)."""
    out = _static_infos()
    for kind in kinds or registry.plant_kinds():
        cls = registry.plant_class(kind)
        for p in cls.param_specs():
            paper = kind == "duffing"
            doc = p.doc or "parameter"
            out.append(FieldInfo(f"<role>.params.{p.name} ({kind})", "float", p.default,
                                 p.unit, _param_range(p), doc, paper))
        if kind == "expression":  # its parameters are the names its f uses
            out.append(FieldInfo(
                "<role>.params.NAME (expression)", "float", None, "<role>.units.NAME",
                "finite", "every name f uses besides x, v, u and pi, declared with its value "
                "(no default; names that f does not use are allowed but cannot be swept)",
                False))
            out.append(FieldInfo(
                "<role>.units.NAME (expression)", "str", None, "", "",
                "unit text of x (default \"m\"), u (default \"N\") or a parameter; v's unit "
                "is x's per second; stored in the HDF5 file and used in figure labels",
                False))
    return out


def field_info(path: str, cfg: ScenarioConfig | None = None) -> FieldInfo:
    """The :class:`FieldInfo` of one dotted path, for ``cfg`` (default: the defaults).

    Plant parameters are described by ``cfg``'s plant in that role (units from the
    plant's declaration or, for expression plants, from ``units``)."""
    cfg = cfg or ScenarioConfig()
    if is_plant_path(path):
        role, what, name = path.split(".")
        pc = getattr(cfg, role)
        if what == "units":
            return FieldInfo(path, "str", None, "", "", f"unit of {name} ({role} plant)", False)
        cls = registry.plant_class(pc.kind)
        spec = {p.name: p for p in cls.param_specs()}.get(name)
        units = pc.units_of()
        return FieldInfo(path, "float", spec.default if spec else None, units.get(name, ""),
                         _param_range(spec) if spec else "",
                         (spec.doc if spec and spec.doc else f"{pc.kind} parameter {name}"),
                         pc.kind == "duffing")
    for info in _static_infos(cfg):
        if info.path == path:
            return info
    raise ConfigError(path, "unknown field")
