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
import numbers
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, fields, is_dataclass
from types import MappingProxyType
from typing import Any

from fptmpc.engine import registry

__all__ = [
    "FrozenMap",
    "PlantConfig",
    "ExactConfig",
    "ModelConfig",
    "CostConfig",
    "SolverConfig",
    "ControllerConfig",
    "NominalConfig",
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
]

#: the three plant roles of a scenario
PLANT_ROLES = ("exact", "approximate", "generator")

#: largest horizon length and number of controller steps a config may ask for (beyond
#: them arrays cannot even be indexed on a 64-bit machine; practical limits are the
#: run's resource limits)
MAX_N = 10_000_000
MAX_STEPS = 10**12


# ----------------------------------------------------------------------------- values


def _is_real(value: Any) -> bool:
    if type(value) is float:  # the common case, without the ABC check
        return True
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and \
        type(value).__name__ != "bool_"


def _is_int(value: Any) -> bool:
    if type(value) is int:
        return True
    return isinstance(value, numbers.Integral) and not isinstance(value, bool) and \
        type(value).__name__ != "bool_"


def _finite(path: str, value: Any) -> float:
    if not _is_real(value):
        raise ValueError(f"{path}: expected a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{path}: must be finite, got {value!r}")
    return v


def _positive(path: str, value: Any) -> float:
    v = _finite(path, value)
    if v <= 0.0:
        raise ValueError(f"{path}: must be > 0, got {value!r}")
    return v


def _choice(path: str, value: Any, allowed: tuple[str, ...]) -> str:
    if value not in allowed:
        raise ValueError(f"{path}: must be one of {', '.join(allowed)}; got {value!r}")
    return value


def _integer(path: str, value: Any, lo: int, hi: int | None = None) -> int:
    if not _is_int(value):
        raise ValueError(f"{path}: expected an integer, got {value!r}")
    if value < lo or (hi is not None and value > hi):
        rng = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise ValueError(f"{path}: must be {rng}, got {value!r}")
    return int(value)


def _boolean(path: str, value: Any) -> bool:
    if not isinstance(value, bool) and type(value).__name__ != "bool_":
        raise ValueError(f"{path}: expected true or false, got {value!r}")
    return bool(value)


def _f(default: Any = dataclasses.MISSING, *, unit: str = "", doc: str = "", rng: str = "",
       paper: bool = False, factory: Any = dataclasses.MISSING) -> Any:
    """A dataclass field with its metadata: unit, allowed range, meaning, paper source."""
    meta = {"unit": unit, "doc": doc, "range": rng, "paper": paper}
    if factory is not dataclasses.MISSING:
        return field(default_factory=factory, metadata=meta)
    return field(default=default, metadata=meta)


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

    kind: str = _f("duffing", doc="registered plant kind: duffing, vanderpol, expression, "
                   "or one registered with fptmpc.engine.register_plant")
    params: FrozenMap = _f(factory=FrozenMap, doc="the plant's own parameters by name "
                           "(see `fptmpc fields` for each kind's)")
    f: str = _f("", doc="expression plants only: ẍ = f(x, v, u; params), e.g. "
                "\"(-k*x - b*v + u)/m\"")
    units: FrozenMap = _f(factory=FrozenMap, doc="expression plants only: unit of each "
                          "parameter and of x and u, e.g. {x = \"rad\", u = \"N m\"}")

    def __post_init__(self) -> None:
        params = self.params if isinstance(self.params, Mapping) else None
        units = self.units if isinstance(self.units, Mapping) else None
        if params is None:
            raise ValueError(f"params: expected a table of name = number, got {self.params!r}")
        if units is None:
            raise ValueError(f"units: expected a table of name = \"unit\", got {self.units!r}")
        object.__setattr__(self, "params", FrozenMap(params))
        object.__setattr__(self, "units", FrozenMap(units))

    def plant_class(self) -> type:
        return registry.plant_class(self.kind)

    def validate(self, prefix: str) -> None:
        if not isinstance(self.kind, str):
            raise ValueError(f"{prefix}.kind: expected a string, got {self.kind!r}")
        try:
            cls = registry.plant_class(self.kind)
        except ValueError as exc:
            raise ValueError(f"{prefix}.{exc}") from None
        if not isinstance(self.f, str):
            raise ValueError(f"{prefix}.f: expected a string, got {self.f!r}")
        for name, unit in self.units.items():
            if not isinstance(unit, str):
                raise ValueError(f"{prefix}.units.{name}: expected a string, got {unit!r}")
        for name, value in self.params.items():
            if not _is_real(value):
                raise ValueError(f"{prefix}.params.{name}: expected a number, got {value!r}")
        try:
            _, full = _built_plant(cls, self)
        except ValueError as exc:
            raise ValueError(_prefixed(prefix, str(exc))) from None
        # the config holds the complete parameter set, in the plant's order
        object.__setattr__(self, "params", full)

    def units_of(self) -> dict[str, str]:
        """Units of x, v, u and every parameter of this plant."""
        return _built_plant(registry.plant_class(self.kind), self)[0].units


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
           pc.units._items)
    hit = _BUILT_PLANTS.get(key)
    if hit is None:
        plant = cls.from_config(pc.params, pc.f, pc.units)
        hit = (plant, FrozenMap(plant.params))
        if len(_BUILT_PLANTS) >= _BUILT_MAX:
            _BUILT_PLANTS.clear()
        _BUILT_PLANTS[key] = hit
    return hit


def _prefixed(prefix: str, msg: str) -> str:
    """``"k: must be ..."`` -> ``"exact.params.k: must be ..."`` (plant messages name the
    parameter or field without the role)."""
    head, sep, rest = msg.partition(":")
    if sep and " " not in head:
        if head in ("f", "units", "kind") or head.startswith("units."):
            return f"{prefix}.{head}:{rest}"
        return f"{prefix}.params.{head}:{rest}"
    return f"{prefix}: {msg}"


@dataclass(frozen=True)
class ExactConfig(PlantConfig):
    """The Exact plant (the simulated real system): a plant plus how it is stepped and
    the actuator limits of the force it receives."""

    integrator: str = _f("euler", doc="plant integration over one controller step: "
                         "\"euler\" (explicit, the horizon constraints' scheme) or \"rk4\"")
    u_min: float = _f(-math.inf, unit="[u]", doc="actuator lower limit: the plant receives "
                      "min(max(u, u_min), u_max); -inf = none", rng="< u_max")
    u_max: float = _f(math.inf, unit="[u]", doc="actuator upper limit: the plant receives "
                      "min(max(u, u_min), u_max); inf = none", rng="> u_min")

    def validate(self, prefix: str) -> None:
        super().validate(prefix)
        _choice(f"{prefix}.integrator", self.integrator, ("euler", "rk4"))
        for name in ("u_min", "u_max"):
            v = getattr(self, name)
            if not _is_real(v) or math.isnan(float(v)):
                raise ValueError(f"{prefix}.{name}: expected a number (or inf), got {v!r}")
        if float(self.u_max) == -math.inf or float(self.u_min) == math.inf:
            name = "u_max" if float(self.u_max) == -math.inf else "u_min"
            raise ValueError(f"{prefix}.{name}: {getattr(self, name)!r} leaves no admissible "
                             f"input; use a finite limit (or {'inf' if name == 'u_max' else '-inf'}"
                             f" for none)")
        if not float(self.u_min) < float(self.u_max):
            raise ValueError(f"{prefix}.u_min: must be < {prefix}.u_max, got "
                             f"u_min = {self.u_min!r}, u_max = {self.u_max!r}")


#: the v0.1 name of a plant config
ModelConfig = PlantConfig


# ----------------------------------------------------------------------------- groups


@dataclass(frozen=True)
class CostConfig:
    """Horizon cost (paper §IV): tracking term h_q(x^N − x), effort term h_u(u).

    ``kind="tamed"``: h(e) = ln(1 + M (|e|/A)^α); ``kind="power"``: (|e|/A)^α.
    The sign in h', h'' is softened as tanh(e/w).
    """

    kind: str = _f("tamed", doc="\"tamed\": ln(1 + M (|e|/A)^α); \"power\": (|e|/A)^α "
                   "(the paper's original form)", paper=True)
    A_x: float = _f(0.1, unit="[x]", rng="> 0", paper=True,
                    doc="tracking cost width: 0.1 \"loose\", 0.05 \"strict\"")
    alpha_x: float = _f(6.0, rng=">= 1", paper=True,
                        doc="tracking cost exponent: 6 \"sharp\", 2 \"soft\"")
    B_x: float = _f(1.0, rng=">= 0", doc="tracking weight (eq. 8 has none; proposed 1)")
    A_u: float = _f(1.0, unit="[u]", rng="> 0", paper=True, doc="effort cost width")
    alpha_u: float = _f(3.0, rng=">= 1", paper=True, doc="effort cost exponent")
    B_u: float = _f(1.0, rng=">= 0", paper=True, doc="effort weight")
    M: float = _f(0.01, rng="> 0", paper=True, doc="taming constant of the tamed cost")
    w: float = _f(1e-6, unit="[x] or [u]", rng="> 0", paper=True,
                  doc="softening width of sgn(e) ≈ tanh(e/w) in h' and h''")
    B_terminal: float = _f(0.0, rng=">= 0",
                           doc="extra weight on the last grid point's tracking term (paper: "
                           "none)")

    def validate(self, prefix: str) -> None:
        _choice(f"{prefix}.kind", self.kind, tuple(registry.cost_kinds()))
        for name in ("A_x", "A_u", "M", "w"):
            _positive(f"{prefix}.{name}", getattr(self, name))
        for name in ("alpha_x", "alpha_u"):
            if _finite(f"{prefix}.{name}", getattr(self, name)) < 1.0:
                raise ValueError(f"{prefix}.{name}: must be >= 1, got {getattr(self, name)!r}")
        for name in ("B_x", "B_u", "B_terminal"):
            if _finite(f"{prefix}.{name}", getattr(self, name)) < 0.0:
                raise ValueError(f"{prefix}.{name}: must be >= 0, got {getattr(self, name)!r}")


SOLVER_METHODS = ("fpt", "anderson", "fpt-scaled", "fpt-newton", "newton", "ipopt")


@dataclass(frozen=True)
class SolverConfig:
    """Horizon solver: "fpt" (paper eq. 44 on Jᵀ∇Φ), "anderson" (Anderson-accelerated
    fpt), "fpt-scaled" (eq. 44 in Jacobi-scaled unknowns), "fpt-newton" (eq. 44 on the
    Newton direction), "newton" (inertia-corrected Newton-KKT), "ipopt" (CasADi + IPOPT,
    optional extra).  Fields a method does not use are ignored by it (docs/solvers.md)."""

    method: str = _f("fpt", doc="horizon solver: fpt (the paper's), anderson, fpt-scaled, "
                     "fpt-newton, newton, ipopt (needs pip install 'fptmpc[ipopt]')",
                     paper=True)
    iterations: int = _f(100, rng="[1, 1000000]", paper=True,
                         doc="fixed-point methods (fpt, anderson, fpt-scaled, fpt-newton): "
                         "iterations per horizon")
    tol: float = _f(0.0, rng=">= 0", doc="fixed-point methods: stop when ‖∇Φ‖ < tol; 0 runs "
                    "the fixed count (paper)")
    phi: str = _f("tanh", doc="φ family of eq. 44: \"tanh\" (g·tanh ξ) or \"algebraic\" "
                  "(g·ξ/(1+|ξ|))")
    phi_gain: float = _f(2.0, rng="> 1", doc="g in φ; > 1 so that φ has an attractive "
                         "fixed point ξ* > 0")
    A_opt_mode: str = _f("safe", doc="\"safe\": A_opt from the method's convergence "
                         "condition (fpt: −κ/(φ'(ξ*) λ_max(JᵀJ)), tracked along the "
                         "iterations; fpt-newton: −κ/φ'(ξ*)); \"fixed\": use A_opt")
    A_opt: float = _f(-0.05, rng="< 0", doc="fixed optimizer A (A_opt_mode = \"fixed\"); "
                      "fpt: locally convergent for −2/(φ'(ξ*) λ_max(JᵀJ)) < A_opt < 0")
    kappa: float = _f(1.0, rng="(0, 2)", doc="safety factor of the safe A_opt")
    u_ini: float = _f(10.0, unit="[u]", paper=True, doc="starting value of every u")
    warm_start: bool = _f(False, doc="start each horizon from the previous solution, "
                          "shifted")
    anderson_memory: int = _f(5, rng="[1, 50]", doc="anderson: depth of the mixing memory")
    step_norm: str = _f("plan", doc="fpt-newton: norm of h in eq. 44, \"plan\" (over x and "
                        "u; the multipliers follow unbounded) or \"all\" (every unknown)")
    certificate: bool = _f(False, doc="fixed-point methods: record each horizon's "
                           "contraction certificate (predicted factor, iterations to "
                           "certificate_tol) from the extreme eigenvalues of the linearised "
                           "map at the final iterate; costly (~140 banded factorisations)")
    certificate_tol: float = _f(1e-8, rng="> 0", doc="‖∇Φ‖ the certificate's predicted "
                                "iteration count aims at")
    newton_tol: float = _f(1e-10, rng="> 0", doc="newton: stop when ‖∇Φ‖ < newton_tol")
    newton_max_iter: int = _f(100, rng="[1, 100000]", doc="newton: iteration budget")
    ipopt_tol: float = _f(1e-10, rng="> 0", doc="ipopt: IPOPT's tol (its scaled KKT error)")
    ipopt_max_iter: int = _f(100, rng="[1, 100000]", doc="ipopt: IPOPT's max_iter")

    def validate(self, prefix: str) -> None:
        _choice(f"{prefix}.method", self.method, SOLVER_METHODS)
        _integer(f"{prefix}.iterations", self.iterations, 1, 1_000_000)
        if _finite(f"{prefix}.tol", self.tol) < 0:
            raise ValueError(f"{prefix}.tol: must be >= 0, got {self.tol!r}")
        _choice(f"{prefix}.phi", self.phi, ("tanh", "algebraic"))
        if _finite(f"{prefix}.phi_gain", self.phi_gain) <= 1.0:
            raise ValueError(f"{prefix}.phi_gain: must be > 1, got {self.phi_gain!r}")
        _choice(f"{prefix}.A_opt_mode", self.A_opt_mode, ("safe", "fixed"))
        if _finite(f"{prefix}.A_opt", self.A_opt) >= 0:
            raise ValueError(f"{prefix}.A_opt: must be < 0, got {self.A_opt!r}")
        k = _finite(f"{prefix}.kappa", self.kappa)
        if not 0.0 < k < 2.0:
            raise ValueError(f"{prefix}.kappa: must be in (0, 2), got {self.kappa!r}")
        _finite(f"{prefix}.u_ini", self.u_ini)
        _boolean(f"{prefix}.warm_start", self.warm_start)
        _integer(f"{prefix}.anderson_memory", self.anderson_memory, 1, 50)
        _choice(f"{prefix}.step_norm", self.step_norm, ("plan", "all"))
        _boolean(f"{prefix}.certificate", self.certificate)
        _positive(f"{prefix}.certificate_tol", self.certificate_tol)
        _positive(f"{prefix}.newton_tol", self.newton_tol)
        _integer(f"{prefix}.newton_max_iter", self.newton_max_iter, 1, 100_000)
        _positive(f"{prefix}.ipopt_tol", self.ipopt_tol)
        _integer(f"{prefix}.ipopt_max_iter", self.ipopt_max_iter, 1, 100_000)
        if self.method == "ipopt":
            from fptmpc.engine.ipopt import INSTALL_HINT, available

            if not available():
                raise ValueError(f"{prefix}.method: 'ipopt' needs CasADi, which is not "
                                 f"installed; install the optional extra: {INSTALL_HINT}")

    @property
    def budget(self) -> int:
        """Iterations the method may take per horizon (its history has budget + 1 entries)."""
        if self.method == "newton":
            return self.newton_max_iter
        if self.method == "ipopt":
            return self.ipopt_max_iter
        return self.iterations


@dataclass(frozen=True)
class ControllerConfig:
    """FPT-based adaptive tracking controller (paper §IV, eqs. 44/45)."""

    Lambda: float = _f(1.0, unit="1/s", rng="> 0", paper=True,
                       doc="kinematic-block time exponent Λ (eq. 45)")
    A: float = _f(-3.0, rng="< 0", paper=True,
                  doc="deformation parameter: −3 \"fast\", −0.3 \"slow\"")
    phi: str = _f("tanh", doc="φ family of the deformation: \"tanh\" or \"algebraic\"")
    phi_gain: float = _f(2.0, rng="> 1", doc="gain g of φ (presets: 3, φ = 3 tanh, "
                         "ξ* = 2.985)")
    deform_from_step: int = _f(11, rng=">= 1", doc="first controller step (1-based) with "
                               "deformation; before it the desired acceleration is applied")
    adaptive: bool = _f(True, doc="deformation on; off gives the plain approximate-model "
                        "computed torque")
    accel_source: str = _f("second-difference", doc="optimized acceleration fed forward: "
                           "\"second-difference\" of the plan, or \"model\" (the generator's "
                           "f at the plan)")

    def validate(self, prefix: str) -> None:
        _positive(f"{prefix}.Lambda", self.Lambda)
        if _finite(f"{prefix}.A", self.A) >= 0:
            raise ValueError(f"{prefix}.A: must be < 0, got {self.A!r}")
        _choice(f"{prefix}.phi", self.phi, ("tanh", "algebraic"))
        if _finite(f"{prefix}.phi_gain", self.phi_gain) <= 1.0:
            raise ValueError(f"{prefix}.phi_gain: must be > 1, got {self.phi_gain!r}")
        _integer(f"{prefix}.deform_from_step", self.deform_from_step, 1)
        _boolean(f"{prefix}.adaptive", self.adaptive)
        _choice(f"{prefix}.accel_source", self.accel_source, ("second-difference", "model"))


@dataclass(frozen=True)
class NominalConfig:
    """Nominal trajectory x^N(t) (not in the paper; default 0.4 sin(5 t)).

    ``kind="sine"``: offset + amplitude·sin(omega·t + phase).
    ``kind="samples"``: linear interpolation of ``values`` taken every ``sample_dt``
    seconds from t = 0 (held constant after the last sample).
    """

    kind: str = _f("sine", doc="\"sine\" or \"samples\"")
    amplitude: float = _f(0.4, unit="[x]", doc="sine amplitude")
    omega: float = _f(5.0, unit="rad/s", doc="sine angular frequency")
    phase: float = _f(0.0, unit="rad", doc="sine phase")
    offset: float = _f(0.0, unit="[x]", doc="constant offset")
    values: tuple[float, ...] = _f((), unit="[x]", doc="samples of x^N (kind = \"samples\")")
    sample_dt: float = _f(0.01, unit="s", rng="> 0", doc="sample spacing of values")

    def validate(self, prefix: str) -> None:
        _choice(f"{prefix}.kind", self.kind, ("sine", "samples"))
        for name in ("amplitude", "omega", "phase", "offset"):
            _finite(f"{prefix}.{name}", getattr(self, name))
        _positive(f"{prefix}.sample_dt", self.sample_dt)
        if self.kind == "samples" and len(self.values) < 2:
            raise ValueError(f"{prefix}.values: kind='samples' needs at least 2 values")
        for i, v in enumerate(self.values):
            _finite(f"{prefix}.values[{i}]", v)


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

    name: str = _f("scenario", doc="scenario name (set by the study)")
    exact: ExactConfig = _f(factory=_exact_default, paper=True,
                            doc="the simulated real plant (Table 1, Exact)")
    approximate: PlantConfig = _f(factory=_approximate_default, paper=True,
                                  doc="the controller's model (Table 1, Approximate)")
    generator: PlantConfig = _f(factory=_generator_default, paper=True,
                                doc="the horizon optimizer's model (Table 1, Traj. Generator)")
    cost: CostConfig = _f(factory=CostConfig)
    solver: SolverConfig = _f(factory=SolverConfig)
    controller: ControllerConfig = _f(factory=ControllerConfig)
    nominal: NominalConfig = _f(factory=NominalConfig)
    dt: float = _f(1e-3, unit="s", rng="> 0", doc="controller and plant step")
    dt_h: float = _f(5e-2, unit="s", rng="whole multiple of dt",
                     doc="horizon grid step; dt_h = dt with chaining = \"block\" is the "
                     "literal one-Δt reading (diverges)")
    T: float = _f(10.0, unit="s", rng=">= dt_h", doc="simulated time")
    N: int = _f(6, rng=f"[4, {MAX_N}]", paper=True, doc="horizon grid points (x_1, x_2 fixed; "
                "3(N−2) unknowns)")
    chaining: str = _f("first-interval", doc="\"first-interval\": re-plan every dt_h from "
                       "the realized state, track the plan's first interval; \"block\": track "
                       "N−2 intervals, then re-plan")
    q0: float = _f(0.0, unit="[x]", doc="initial position")
    v0: float = _f(0.0, unit="[x]/s", doc="initial velocity")
    eigenvalues: bool = _f(True, doc="compute the JᵀJ spectrum at each horizon's final "
                           "iterate (paper Figs. 4, 7, …)")
    bound_x: float = _f(100.0, unit="[x]", rng="> 0",
                        doc="divergence bound on |q| and on the plan")

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError("name: must be a non-empty string")
        for part in PLANT_ROLES:
            group = getattr(self, part)
            want = ExactConfig if part == "exact" else PlantConfig
            if not isinstance(group, want):
                raise ValueError(f"{part}: expected a {want.__name__}, got {group!r}")
            group.validate(part)
        self.cost.validate("cost")
        self.solver.validate("solver")
        self.controller.validate("controller")
        self.nominal.validate("nominal")
        dt = _positive("dt", self.dt)
        dt_h = _positive("dt_h", self.dt_h)
        T = _positive("T", self.T)
        ratio = dt_h / dt
        if not math.isfinite(ratio) or ratio > MAX_STEPS:
            raise ValueError(f"dt_h: dt_h/dt = {ratio:.3g} controller steps per horizon "
                             f"interval; at most {MAX_STEPS:g}")
        if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio) or round(ratio) < 1:
            raise ValueError(f"dt_h: must be a whole multiple of dt (dt={dt}), got {dt_h!r}")
        if T < dt_h:
            raise ValueError(f"T: must be >= dt_h ({dt_h}), got {T!r}")
        steps = T / dt
        if not math.isfinite(steps) or steps > MAX_STEPS:
            raise ValueError(f"T: T/dt = {steps:.3g} controller steps; at most {MAX_STEPS:g} "
                             f"(shorten T or lengthen dt)")
        _integer("N", self.N, 4, MAX_N)
        _choice("chaining", self.chaining, ("first-interval", "block"))
        _finite("q0", self.q0)
        _finite("v0", self.v0)
        _boolean("eigenvalues", self.eigenvalues)
        _positive("bound_x", self.bound_x)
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


def _shared_state_meaning(cfg: ScenarioConfig) -> None:
    """The three plants must agree on what x and u are (their units)."""
    units = {part: getattr(cfg, part).units_of() for part in PLANT_ROLES}
    for what in ("x", "u"):
        seen = {part: u[what] for part, u in units.items()}
        if len(set(seen.values())) > 1:
            listing = ", ".join(f"{p} ({getattr(cfg, p).kind}) in {u!r}"
                                for p, u in seen.items())
            raise ValueError(
                f"{'exact' if seen['exact'] != seen['generator'] else 'approximate'}.units."
                f"{what}: the plants disagree on the unit of {what}: {listing}; the three "
                f"roles must share one state meaning (set units.{what} of the expression "
                f"plants to match)")


def _usable_at_start(cfg: ScenarioConfig) -> None:
    """Each plant must be finite at the start: (q0, v0) with u = 0, and the generator also
    at the optimizer's starting force u_ini."""
    for part in PLANT_ROLES:
        pc = getattr(cfg, part)
        cls = registry.plant_class(pc.kind)
        plant = _built_plant(cls, pc)[0]
        forces = (0.0, cfg.solver.u_ini) if part == "generator" else (0.0,)
        for u in forces:
            cls.check_start(plant, part, float(cfg.q0), float(cfg.v0), u)


# ----------------------------------------------------------------------------- paths

_GROUPS: dict[str, type] = {
    "exact": ExactConfig,
    "approximate": PlantConfig,
    "generator": PlantConfig,
    "cost": CostConfig,
    "solver": SolverConfig,
    "controller": ControllerConfig,
    "nominal": NominalConfig,
}
_MAP_FIELDS = ("params", "units")


def is_plant_path(path: str) -> bool:
    """True for a plant's dynamic paths: ``<role>.params.<name>`` or ``<role>.units.<name>``."""
    parts = path.split(".")
    return len(parts) == 3 and parts[0] in PLANT_ROLES and parts[1] in _MAP_FIELDS \
        and bool(parts[2])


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
    return "list[float]" if typ is tuple else typ.__name__


def _py_type(annotation: Any) -> type:
    text = str(annotation)
    if text.startswith("tuple"):
        return tuple
    return {"float": float, "int": int, "str": str, "bool": bool}[text]


def _coerce(path: str, value: Any, typ: type) -> Any:
    bad = ValueError(f"{path}: expected {typ.__name__}, got {value!r}")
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
        return tuple(_coerce(f"{path}[{i}]", v, float) for i, v in enumerate(value))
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
            raise ValueError(f"{key}: unknown field{hint}")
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


def _unknown(key: str, paths: Mapping[str, type]) -> ValueError:
    head = key.split(".")[0]
    if head in PLANT_ROLES and len(key.split(".")) == 2:
        name = key.split(".")[1]
        return ValueError(f"{key}: unknown field (plant parameters live under "
                          f"{head}.params; did you mean {head}.params.{name}?)")
    return ValueError(f"{key}: unknown field")


def _replace_plant(group: PlantConfig, sub: dict[str, Any], prefix: str) -> PlantConfig:
    """``group`` with the changes ``sub`` (keys: kind, f, params.NAME, units.NAME, and the
    exact plant's integrator/u_min/u_max).  A change of kind starts from the new kind's
    defaults (the exact plant keeps its integrator and limits)."""
    kind = sub.get("kind", group.kind)
    same = kind == group.kind
    params = dict(group.params) if same else {}
    units = dict(group.units) if same else {}
    f = group.f if same else ""
    plain: dict[str, Any] = {}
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
                raise ValueError(f"{key}: expected float, got {value!r}")
            if typ is str and not isinstance(value, str):
                raise ValueError(f"{key}: expected str, got {value!r}")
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


def config_to_flat(cfg: ScenarioConfig) -> dict[str, Any]:
    """Dotted-path dict of every field (tuples become lists), JSON-serialisable.

    Plants contribute ``kind``, their ``params.<name>`` (all of them), and, for
    expression plants, ``f`` and ``units.<name>``; the exact plant also its
    integrator and actuator limits."""
    out: dict[str, Any] = {}
    for name in _field_names(type(cfg)):
        v = getattr(cfg, name)
        if name in PLANT_ROLES:
            out[f"{name}.kind"] = v.kind
            if v.f:
                out[f"{name}.f"] = v.f
            for pname, value in v.params.items():
                out[f"{name}.params.{pname}"] = float(value)
            for uname, unit in v.units.items():
                out[f"{name}.units.{uname}"] = unit
            for sub in _field_names(type(v)):
                if sub not in ("kind", "f") + _MAP_FIELDS:
                    out[f"{name}.{sub}"] = getattr(v, sub)
        elif is_dataclass(v):
            for sub in _field_names(type(v)):
                sv = getattr(v, sub)
                out[f"{name}.{sub}"] = list(sv) if isinstance(sv, tuple) else sv
        else:
            out[name] = v
    return out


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
                m = sub.metadata
                value = getattr(group_default, sub.name)
                out.append(FieldInfo(f"{f.name}.{sub.name}", _type_name(_py_type(sub.type)),
                                     list(value) if isinstance(value, tuple) else value,
                                     _unit_text(m.get("unit", ""), cfg), m.get("range", ""),
                                     m.get("doc", ""), bool(m.get("paper", False))))
        else:
            m = f.metadata
            out.append(FieldInfo(f.name, _type_name(_py_type(f.type)), getattr(default, f.name),
                                 _unit_text(m.get("unit", ""), cfg), m.get("range", ""),
                                 m.get("doc", ""), bool(m.get("paper", False))))
    return out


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
    raise ValueError(f"{path}: unknown field")
