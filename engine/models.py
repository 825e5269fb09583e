"""Second-order SISO plants ẍ = f(x, v, u; θ) with the partials the horizon needs.

A plant is a :class:`Plant` subclass that carries its parameters ``theta``
(float64 array) and a numba-jitted ``derivs(x, v, u, theta)`` returning the
10-tuple ``(f, f_x, f_v, f_u, f_xx, f_xv, f_xu, f_vv, f_vu, f_uu)``.  The
horizon kernels (engine.horizon) are compiled once per ``derivs`` function, so
adding a plant is one small class::

    from numba import njit
    import numpy as np
    from fptmpc.engine.models import Plant

    @njit(cache=False, nogil=True)
    def _pendulum_derivs(x, v, u, th):
        g_l, c = th[0], th[1]            # ẍ = −(g/l) sin x − c v + u
        s, co = np.sin(x), np.cos(x)
        return (-g_l * s - c * v + u, -g_l * co, -c, 1.0,
                g_l * s, 0.0, 0.0, 0.0, 0.0, 0.0)

    class Pendulum(Plant):
        derivs = staticmethod(_pendulum_derivs)
        def __init__(self, g_over_l=9.81, c=0.1):
            super().__init__(g_over_l=g_over_l, c=c)

``engine.check_derivatives(plant)`` compares a new plant's partials against
central finite differences.

Without writing any derivative: ``engine.ExpressionPlant("-(g/l)*sin(x) - c*v + u",
params={...})`` (:mod:`fptmpc.engine.expression`, kind ``"expression"``) generates
``derivs`` from the text (docs/plants.md).
"""

from __future__ import annotations

import inspect
import numbers
from collections.abc import Callable, Mapping
from typing import Any, ClassVar

import numpy as np
from numba import njit

from fptmpc.engine import registry
from fptmpc.engine.fields import ConfigError
from fptmpc.engine.registry import Param

__all__ = ["Plant", "Param", "Duffing", "VanDerPol", "check_derivatives", "model_from_config"]


class Plant:
    """Base class: named float parameters packed into ``theta`` (in declaration order).

    Subclasses set ``derivs`` (jitted ``(x, v, u, theta) -> 10-tuple``) and declare their
    parameters in ``PARAMS`` (:class:`Param`: name, default, unit, meaning, bound) or as
    keyword defaults of ``__init__``; ``X_UNIT``/``U_UNIT`` name the units of position
    and input (velocity is X_UNIT/s).  Missing parameters take their defaults; unknown
    ones are refused.
    """

    derivs: Callable  # jitted (x, v, u, theta) -> 10-tuple
    PARAMS: ClassVar[tuple[Param, ...]] = ()
    X_UNIT: ClassVar[str] = "m"
    U_UNIT: ClassVar[str] = "N"
    kind: ClassVar[str] = ""
    #: number of coordinates (1: ẍ = f(x, v, u); d > 1: engine.vector_plants.VectorPlant)
    d: ClassVar[int] = 1
    COORDS: ClassVar[tuple[str, ...]] = ("x",)
    INPUTS: ClassVar[tuple[str, ...]] = ("u",)

    @property
    def coords(self) -> tuple[str, ...]:
        """Names of the coordinates (``("x",)`` for d = 1; the class's ``COORDS`` unless
        an instance whose d is its own, such as a chain of any length, sets them)."""
        return self.__dict__.get("_coords") or tuple(type(self).COORDS)

    @coords.setter
    def coords(self, names: tuple[str, ...]) -> None:
        self.__dict__["_coords"] = tuple(names)

    @property
    def inputs(self) -> tuple[str, ...]:
        """Names of the inputs (``("u",)`` for d = 1; like :attr:`coords`)."""
        return self.__dict__.get("_inputs") or tuple(type(self).INPUTS)

    @inputs.setter
    def inputs(self, names: tuple[str, ...]) -> None:
        self.__dict__["_inputs"] = tuple(names)

    def __init__(self, **params: float) -> None:
        specs = {p.name: p for p in self.param_specs()}
        declared = bool(type(self).PARAMS)
        values: dict[str, float] = {}
        for name, value in params.items():
            spec = specs.get(name)
            if spec is None and declared:
                raise ConfigError(f"{name}", f"{type(self).__name__} has no parameter {name!r}; "
                                 f"its parameters are {', '.join(specs)}")
            values[name] = (spec or Param(name, 0.0)).check(name, value)
        if declared:
            for name, spec in specs.items():
                values.setdefault(name, float(spec.default))
            values = {name: values[name] for name in specs}  # declaration order
        self.params = values
        self.theta = np.array(list(self.params.values()), dtype=np.float64)

    @classmethod
    def param_specs(cls) -> tuple[Param, ...]:
        """The declared parameters (``PARAMS``, else the keyword defaults of ``__init__``)."""
        if cls.PARAMS:
            return tuple(cls.PARAMS)
        if cls.__init__ is Plant.__init__:
            return ()
        out = []
        for p in inspect.signature(cls.__init__).parameters.values():
            if p.name == "self" or p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD):
                continue
            default = p.default if isinstance(p.default, numbers.Real) else 0.0
            out.append(Param(p.name, float(default)))
        return tuple(out)

    @classmethod
    def from_config(cls, params: Mapping[str, float], f: str = "",
                    units: Mapping[str, str] | None = None) -> Plant:
        """The plant of a config's ``params`` (``f``/``units`` are for expression plants)."""
        if f:
            raise ConfigError("f", f"only kind = 'expression' plants take an expression; "
                             f"{cls.__name__} is defined by its derivs kernel")
        if units:
            own = ", ".join(f"{k} [{v}]" for k, v in cls.units_of_class().items())
            raise ConfigError("units", f"{cls.__name__} declares its own units ({own}); "
                             f"only expression plants take units")
        names = [p.name for p in cls.param_specs()]
        for name in params:
            if name not in names:
                raise ConfigError(f"{name}", f"{cls.__name__} has no parameter {name!r}; its "
                                 f"parameters are {', '.join(names) or '(none)'}")
        return cls(**dict(params))

    @classmethod
    def check_start(cls, plant: Plant, role: str, x: float, v: float, u: float) -> None:
        """Refuse (ValueError naming ``role``) a plant that is not usable at the scenario's
        start (x, v, u).  Built-in plants are finite wherever their inputs are; plants
        defined by expressions override this without compiling anything."""

    @classmethod
    def units_of_class(cls) -> dict[str, str]:
        """Units of x, u and every declared parameter."""
        out = {"x": cls.X_UNIT, "u": cls.U_UNIT}
        out.update({p.name: p.unit for p in cls.param_specs() if p.unit})
        return out

    @property
    def units(self) -> dict[str, str]:
        """Units of x, u and every parameter (empty string where not declared)."""
        out = {"x": self.X_UNIT, "v": f"{self.X_UNIT}/s", "u": self.U_UNIT}
        out.update({p.name: p.unit for p in self.param_specs()})
        return out

    def f(self, x: float, v: float, u: float) -> float:
        """ẍ [X_UNIT/s²] at position x, velocity v and input u."""
        return float(type(self).derivs(float(x), float(v), float(u), self.theta)[0])

    def partials(self, x: float, v: float, u: float) -> tuple[float, ...]:
        """(f, f_x, f_v, f_u, f_xx, f_xv, f_xu, f_vv, f_vu, f_uu) at one point."""
        return tuple(float(t) for t in type(self).derivs(float(x), float(v), float(u), self.theta))

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.params.items())
        return f"{type(self).__name__}({args})"


@njit(cache=True, nogil=True)
def _duffing_derivs(x, v, u, th):
    m, k, l, b = th[0], th[1], th[2], th[3]
    f = (-k * x - l * x * x * x - b * v + u) / m
    return (f, (-k - 3.0 * l * x * x) / m, -b / m, 1.0 / m,
            -6.0 * l * x / m, 0.0, 0.0, 0.0, 0.0, 0.0)


class Duffing(Plant):
    """Duffing oscillator, paper eq. (7): m ẍ = −k x − l x³ − b ẋ + u.

    m [kg] > 0, k [N/m], l [N/m³], b [N s/m]; defaults: the Exact column of Table 1.
    """

    kind = "duffing"
    derivs = staticmethod(_duffing_derivs)
    PARAMS = (
        Param("m", 1.0, "kg", "mass", lo=0.0, lo_open=True),
        Param("k", 100.0, "N/m", "linear spring constant"),
        Param("l", 0.5, "N/m^3", "cubic spring coefficient"),
        Param("b", 1.2, "N s/m", "viscous damping"),
    )

    def __init__(self, m: float = 1.0, k: float = 100.0, l: float = 0.5, b: float = 1.2) -> None:
        super().__init__(m=m, k=k, l=l, b=b)


@njit(cache=True, nogil=True)
def _vanderpol_derivs(x, v, u, th):
    m, k, mu = th[0], th[1], th[2]
    f = (-k * x + mu * (1.0 - x * x) * v + u) / m
    return (f, (-k - 2.0 * mu * x * v) / m, mu * (1.0 - x * x) / m, 1.0 / m,
            -2.0 * mu * v / m, -2.0 * mu * x / m, 0.0, 0.0, 0.0, 0.0)


class VanDerPol(Plant):
    """Forced van der Pol oscillator: m ẍ = −k x + mu (1 − x²) ẋ + u.

    m [kg] > 0, k [N/m], mu [N s/m] (mu > 0 gives the self-excited limit cycle).
    """

    kind = "vanderpol"
    derivs = staticmethod(_vanderpol_derivs)
    PARAMS = (
        Param("m", 1.0, "kg", "mass", lo=0.0, lo_open=True),
        Param("k", 1.0, "N/m", "linear spring constant"),
        Param("mu", 1.0, "N s/m", "nonlinear damping (> 0: self-excited)"),
    )

    def __init__(self, m: float = 1.0, k: float = 1.0, mu: float = 1.0) -> None:
        super().__init__(m=m, k=k, mu=mu)


registry._builtin("duffing", Duffing)
registry._builtin("vanderpol", VanDerPol)


def model_from_config(pc: Any) -> Plant:
    """The plant of a :class:`fptmpc.engine.config.PlantConfig`, through the registry."""
    cls = registry.plant_class(pc.kind)
    return cls.from_config(pc.params, getattr(pc, "f", ""), getattr(pc, "units", None))


def check_derivatives(plant: Plant, points: np.ndarray | None = None, h: float = 1e-5) -> float:
    """Largest relative error of the plant's partials against central differences.

    ``points``: (P, 3) array of (x, v, u); default 20 random points in [−2, 2]³.  For a
    plant with d > 1 coordinates: every first and second partial of ``vderivs`` (and
    ``affine``), :func:`fptmpc.engine.vector_plants.check_vector_derivatives`.
    """
    if getattr(plant, "d", 1) != 1:
        from fptmpc.engine.vector_plants import check_vector_derivatives

        return check_vector_derivatives(plant, points, h)  # type: ignore[arg-type]
    if points is None:
        points = np.random.default_rng(0).uniform(-2.0, 2.0, size=(20, 3))
    worst = 0.0
    for x, v, u in points:
        p = plant.partials(x, v, u)
        def fx(dx, dv, du, x=x, v=v, u=u):
            return plant.partials(x + dx, v + dv, u + du)

        first = [(fx(h, 0, 0)[0] - fx(-h, 0, 0)[0]) / (2 * h),
                 (fx(0, h, 0)[0] - fx(0, -h, 0)[0]) / (2 * h),
                 (fx(0, 0, h)[0] - fx(0, 0, -h)[0]) / (2 * h)]
        second = [(fx(h, 0, 0)[1] - fx(-h, 0, 0)[1]) / (2 * h),   # f_xx
                  (fx(0, h, 0)[1] - fx(0, -h, 0)[1]) / (2 * h),   # f_xv
                  (fx(0, 0, h)[1] - fx(0, 0, -h)[1]) / (2 * h),   # f_xu
                  (fx(0, h, 0)[2] - fx(0, -h, 0)[2]) / (2 * h),   # f_vv
                  (fx(0, 0, h)[2] - fx(0, 0, -h)[2]) / (2 * h),   # f_vu
                  (fx(0, 0, h)[3] - fx(0, 0, -h)[3]) / (2 * h)]   # f_uu
        for a, b in zip(p[1:], first + second, strict=True):
            worst = max(worst, abs(a - b) / max(1.0, abs(b)))
    return worst
