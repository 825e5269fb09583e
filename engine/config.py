"""Typed, validated scenario configuration (METHOD.md §2).

A :class:`ScenarioConfig` is a tree of frozen dataclasses.  Every field is
addressable by a dotted path (``"cost.A_x"``, ``"controller.A"``) so that
study grids and HDF5 tables can name it.  Fields the paper does not give carry
the proposed default of METHOD.md and say so ("not in the paper").

Validation happens in ``__post_init__``: a bad value raises ``ValueError``
naming the dotted field and the allowed range.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, fields, is_dataclass
from typing import Any

__all__ = [
    "ModelConfig",
    "CostConfig",
    "SolverConfig",
    "ControllerConfig",
    "NominalConfig",
    "ScenarioConfig",
    "config_from_dict",
    "config_to_flat",
    "config_replace",
    "field_paths",
]


def _finite(path: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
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
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{path}: expected an integer, got {value!r}")
    if value < lo or (hi is not None and value > hi):
        rng = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise ValueError(f"{path}: must be {rng}, got {value!r}")
    return value


def _boolean(path: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise ValueError(f"{path}: expected true or false, got {value!r}")
    return value


@dataclass(frozen=True)
class ModelConfig:
    """Parameters of a second-order SISO plant.

    ``kind="duffing"``: m ẍ = −k x − l x³ − b ẋ + u  (paper eq. 7; uses m, k, l, b).
    ``kind="vanderpol"``: m ẍ = −k x + mu (1 − x²) ẋ + u  (uses m, k, mu).
    Units: m [kg], k [N/m], l [N/m³], b [N s/m], mu [N s/m].
    """

    kind: str = "duffing"
    m: float = 1.0
    k: float = 100.0
    l: float = 0.5
    b: float = 1.2
    mu: float = 0.0

    def validate(self, prefix: str) -> None:
        _choice(f"{prefix}.kind", self.kind, ("duffing", "vanderpol"))
        _positive(f"{prefix}.m", self.m)
        for name in ("k", "l", "b", "mu"):
            _finite(f"{prefix}.{name}", getattr(self, name))


@dataclass(frozen=True)
class CostConfig:
    """Horizon cost (paper §IV, METHOD.md §1.3).

    ``kind="tamed"``: h(e) = ln(1 + M (|e|/A)^α); ``kind="power"``: (|e|/A)^α.
    The sign in h', h'' is softened as tanh(e/w).
    """

    kind: str = "tamed"
    A_x: float = 0.1
    alpha_x: float = 6.0
    B_x: float = 1.0
    """Tracking weight. Not in the paper (eq. 8 has none); proposed default 1."""
    A_u: float = 1.0
    alpha_u: float = 3.0
    B_u: float = 1.0
    M: float = 0.01
    w: float = 1e-6
    B_terminal: float = 0.0
    """Extra weight on the last grid point's tracking term. The paper uses none."""

    def validate(self, prefix: str) -> None:
        _choice(f"{prefix}.kind", self.kind, ("tamed", "power"))
        for name in ("A_x", "A_u", "M", "w"):
            _positive(f"{prefix}.{name}", getattr(self, name))
        for name in ("alpha_x", "alpha_u"):
            if _finite(f"{prefix}.{name}", getattr(self, name)) < 1.0:
                raise ValueError(f"{prefix}.{name}: must be >= 1, got {getattr(self, name)!r}")
        for name in ("B_x", "B_u", "B_terminal"):
            if _finite(f"{prefix}.{name}", getattr(self, name)) < 0.0:
                raise ValueError(f"{prefix}.{name}: must be >= 0, got {getattr(self, name)!r}")


@dataclass(frozen=True)
class SolverConfig:
    """Horizon solver (METHOD.md §1.6).

    ``method``: "fpt" (paper eq. 44 on Jᵀ∇Φ), "anderson" (Anderson-accelerated fpt),
    "newton" (inertia-corrected Newton-KKT).
    """

    method: str = "fpt"
    iterations: int = 100
    """fpt/anderson iterations per horizon (paper: 100)."""
    tol: float = 0.0
    """Stop when ‖∇Φ‖ < tol; 0 runs the fixed count (paper)."""
    phi: str = "tanh"
    """φ family: "tanh" (φ = g·tanh ξ) or "algebraic" (φ = g·ξ/(1+|ξ|)). Not in the paper."""
    phi_gain: float = 2.0
    """g in φ; must be > 1 so that φ has an attractive fixed point ξ* > 0. Not in the paper."""
    A_opt_mode: str = "safe"
    """"safe": A_opt = −κ/(φ'(ξ*) λ_max(JᵀJ)) at the horizon's start; "fixed": use A_opt."""
    A_opt: float = -0.05
    """Fixed optimizer A (used when A_opt_mode="fixed"); must be < 0. Not in the paper."""
    kappa: float = 1.0
    """Safety factor of the safe A_opt, in (0, 2). Not in the paper."""
    u_ini: float = 10.0
    """Starting value of every u (paper §IV)."""
    warm_start: bool = False
    """Start each horizon from the previous solution (shifted). Not in the paper."""
    anderson_memory: int = 5
    newton_tol: float = 1e-10
    newton_max_iter: int = 100

    def validate(self, prefix: str) -> None:
        _choice(f"{prefix}.method", self.method, ("fpt", "anderson", "newton"))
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
        _positive(f"{prefix}.newton_tol", self.newton_tol)
        _integer(f"{prefix}.newton_max_iter", self.newton_max_iter, 1, 100_000)


@dataclass(frozen=True)
class ControllerConfig:
    """FPT-based adaptive tracking controller (paper §IV, eq. 44/45, METHOD.md §1.8)."""

    Lambda: float = 1.0
    """Kinematic-block time exponent Λ [1/s] (paper)."""
    A: float = -3.0
    """Deformation parameter: −3 "fast", −0.3 "slow" (paper)."""
    phi: str = "tanh"
    """φ family of the deformation (see SolverConfig.phi). Not in the paper."""
    phi_gain: float = 2.0
    """Gain of φ; default φ = 2 tanh, ξ* = 1.915. Not in the paper."""
    deform_from_step: int = 11
    """First controller step (1-based) with deformation; before it q̈Def = q̈Des (S5)."""
    adaptive: bool = True
    """Deformation on; off gives the plain approximate-model computed torque."""
    accel_source: str = "second-difference"
    """Optimized acceleration fed forward: "second-difference" of the plan, or "model"
    (the generator model's f at the plan). Not in the paper (METHOD.md §5 Q6)."""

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
    """Nominal trajectory x^N(t) [m]. Not in the paper: default 0.4 sin(5 t) (S5).

    ``kind="sine"``: offset + amplitude·sin(omega·t + phase).
    ``kind="samples"``: linear interpolation of ``values`` taken every ``sample_dt``
    seconds from t = 0 (held constant after the last sample).
    """

    kind: str = "sine"
    amplitude: float = 0.4
    omega: float = 5.0
    phase: float = 0.0
    offset: float = 0.0
    values: tuple[float, ...] = ()
    sample_dt: float = 0.01

    def validate(self, prefix: str) -> None:
        _choice(f"{prefix}.kind", self.kind, ("sine", "samples"))
        for name in ("amplitude", "omega", "phase", "offset"):
            _finite(f"{prefix}.{name}", getattr(self, name))
        _positive(f"{prefix}.sample_dt", self.sample_dt)
        if self.kind == "samples" and len(self.values) < 2:
            raise ValueError(f"{prefix}.values: kind='samples' needs at least 2 values")
        for i, v in enumerate(self.values):
            _finite(f"{prefix}.values[{i}]", v)


@dataclass(frozen=True)
class ScenarioConfig:
    """One closed-loop scenario: plant (exact), controller model (approximate),
    optimizer model (generator), cost, solver, controller, timing.

    Defaults reproduce the paper's "fast, loose, sharp" scenario on the stable
    reading of METHOD.md §6 (Δt = 1 ms, Δt_h = 50 ms, T = 10 s).
    """

    name: str = "scenario"
    exact: ModelConfig = field(default_factory=ModelConfig)
    approximate: ModelConfig = field(
        default_factory=lambda: ModelConfig(m=1.2, k=120.0, l=0.6, b=1.5)
    )
    generator: ModelConfig = field(
        default_factory=lambda: ModelConfig(m=0.9, k=90.0, l=0.4, b=0.7)
    )
    cost: CostConfig = field(default_factory=CostConfig)
    solver: SolverConfig = field(default_factory=SolverConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    nominal: NominalConfig = field(default_factory=NominalConfig)
    dt: float = 1e-3
    """Controller and plant step [s]. Not in the paper; proposed 1 ms (S5)."""
    dt_h: float = 5e-2
    """Horizon grid step [s]. Not in the paper; 5e-2 stays bounded (METHOD.md §6).
    dt_h = dt with chaining="block" is the literal one-Δt reading (diverges)."""
    T: float = 10.0
    """Simulated time [s]. Not in the paper; proposed 10 s."""
    N: int = 6
    """Horizon grid points (paper: 6)."""
    chaining: str = "first-interval"
    """"first-interval": re-plan every dt_h from the realized state and track the
    plan's first interval (METHOD.md §6); "block": track N−2 plan intervals, then
    re-plan (METHOD.md §1.7 option A). Not in the paper."""
    q0: float = 0.0
    """Initial position [m]. Not in the paper."""
    v0: float = 0.0
    """Initial velocity [m/s]. Not in the paper."""
    eigenvalues: bool = True
    """Compute the JᵀJ spectrum at each horizon's final iterate (paper Figs. 4, 7, …)."""
    bound_x: float = 100.0
    """Divergence bound on |q| [m] (also applied to the plan)."""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError("name: must be a non-empty string")
        for part in ("exact", "approximate", "generator"):
            getattr(self, part).validate(part)
        self.cost.validate("cost")
        self.solver.validate("solver")
        self.controller.validate("controller")
        self.nominal.validate("nominal")
        dt = _positive("dt", self.dt)
        dt_h = _positive("dt_h", self.dt_h)
        T = _positive("T", self.T)
        ratio = dt_h / dt
        if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio) or round(ratio) < 1:
            raise ValueError(f"dt_h: must be a whole multiple of dt (dt={dt}), got {dt_h!r}")
        if T < dt_h:
            raise ValueError(f"T: must be >= dt_h ({dt_h}), got {T!r}")
        _integer("N", self.N, 4)
        _choice("chaining", self.chaining, ("first-interval", "block"))
        _finite("q0", self.q0)
        _finite("v0", self.v0)
        _boolean("eigenvalues", self.eigenvalues)
        _positive("bound_x", self.bound_x)

    @property
    def steps_per_interval(self) -> int:
        """Controller steps per horizon grid interval, dt_h / dt."""
        return int(round(self.dt_h / self.dt))

    @property
    def n_steps(self) -> int:
        """Controller steps in the whole run, round(T / dt)."""
        return int(round(self.T / self.dt))


_GROUPS = {
    "exact": ModelConfig,
    "approximate": ModelConfig,
    "generator": ModelConfig,
    "cost": CostConfig,
    "solver": SolverConfig,
    "controller": ControllerConfig,
    "nominal": NominalConfig,
}


def field_paths() -> dict[str, type]:
    """Every dotted field path of ScenarioConfig mapped to its Python type."""
    out: dict[str, type] = {}
    hints = {f.name: f for f in fields(ScenarioConfig)}
    for name, f in hints.items():
        if name in _GROUPS:
            for sub in fields(_GROUPS[name]):
                out[f"{name}.{sub.name}"] = _py_type(sub.type)
        else:
            out[name] = _py_type(f.type)
    return out


def _py_type(annotation: Any) -> type:
    text = str(annotation)
    if text.startswith("tuple"):
        return tuple
    return {"float": float, "int": int, "str": str, "bool": bool}[text]


def _coerce(path: str, value: Any, typ: type) -> Any:
    bad = ValueError(f"{path}: expected {typ.__name__}, got {value!r}")
    if typ is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad
        return float(value)
    if typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise bad
        return value
    if typ is tuple:
        if not isinstance(value, (list, tuple)):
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
        if key not in paths:
            close = [p for p in paths if p.split(".")[-1] == key.split(".")[-1]]
            hint = f" (did you mean {' or '.join(close)}?)" if close else ""
            raise ValueError(f"{key}: unknown field{hint}")
    base = base or ScenarioConfig()
    return config_replace(base, flat)


def _flatten(data: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in data.items():
        path = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, path + "."))
        else:
            out[path] = v
    return out


def config_replace(cfg: ScenarioConfig, changes: dict[str, Any]) -> ScenarioConfig:
    """Return a copy of ``cfg`` with dotted-path ``changes`` applied and validated."""
    paths = field_paths()
    top: dict[str, Any] = {}
    groups: dict[str, dict[str, Any]] = {}
    for key, value in changes.items():
        if key not in paths:
            raise ValueError(f"{key}: unknown field")
        value = _coerce(key, value, paths[key])
        if "." in key:
            g, name = key.split(".", 1)
            groups.setdefault(g, {})[name] = value
        else:
            top[key] = value
    for g, sub in groups.items():
        group = getattr(cfg, g)
        group = dataclasses.replace(group, **sub)
        group.validate(g)
        top[g] = group
    return dataclasses.replace(cfg, **top)


def config_to_flat(cfg: ScenarioConfig) -> dict[str, Any]:
    """Dotted-path dict of every field (tuples become lists), JSON-serialisable."""
    out: dict[str, Any] = {}
    for f in fields(cfg):
        v = getattr(cfg, f.name)
        if is_dataclass(v):
            for sub in fields(v):
                sv = getattr(v, sub.name)
                out[f"{f.name}.{sub.name}"] = list(sv) if isinstance(sv, tuple) else sv
        else:
            out[f.name] = v
    return out
