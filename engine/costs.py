"""Horizon costs: the paper's tamed power cost and the plain power cost.

Tamed (paper §IV):  h(e) = ln(1 + M (|e|/A)^α)
Power:              h(e) = (|e|/A)^α

In h' and h'' the sign is treated as a constant and softened as
sgn(e) ≈ tanh(e/w) (docs/method.md §2.3).  With s = tanh(e/w), z = s·e/A ≥ 0 and
D = 1 + M z^α::

    tamed:  h'  = (Mα/A) s z^(α−1) / D
            h'' = (Mα(α−1)/A²) s² z^(α−2) / D − (Mα/A)² s² z^(2α−2) / D²
    power:  h'  = (α/A) s z^(α−1),   h'' = (α(α−1)/A²) s² z^(α−2)

For |e| ≫ w these are the exact derivatives; inside |e| ≲ 10 w they differ by
design (e.g. the softened h''(0) is 0 for α = 2).

Kernels see a cost as a float64 parameter vector (see :data:`COST_LAYOUT`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numba import njit

from fptmpc.engine import registry
from fptmpc.engine.config import CostConfig
from fptmpc.engine.fields import declared_fields
from fptmpc.engine.slots import COST_FIELDS, N_COST

__all__ = ["TamedPowerCost", "PowerCost", "cost_from_config", "COST_LAYOUT", "h_derivs",
           "h_d12", "h_value", "soft_sign", "VCOST_FIELDS", "VC_KIND", "VC_M", "VC_W",
           "VC_HEAD", "vcost_slot"]

#: the CostConfig field of each entry in the kernels' cost vector (slots C_*: engine.slots)
COST_LAYOUT = COST_FIELDS
_CHECKS = {name: d.check for name, d in declared_fields(CostConfig)}
TAMED, POWER = 0.0, 1.0
#: a cost field that may differ per coordinate: a number (every coordinate) or one per
#: coordinate (input)
PerCoord = float | Sequence[float]

#: the per-coordinate cost vector of a plant with d > 1 coordinates (``cp`` of the d > 1
#: kernels, fptmpc.engine.vhorizon_kernels): ``cp[VC_KIND]`` (0 tamed, 1 power),
#: ``cp[VC_M]``, ``cp[VC_W]``, then one block of d entries per name of VCOST_FIELDS in
#: that order: field ``f``'s entry for coordinate (or input) c is
#: ``cp[VC_HEAD + vcost_slot(f)·d + c]``; length VC_HEAD + 7d.  The d = 1 vector
#: (COST_LAYOUT, ``cost.params``) is a different layout and does not change.
VCOST_FIELDS = ("A_x", "alpha_x", "B_x", "B_terminal", "A_u", "alpha_u", "B_u")
VC_KIND, VC_M, VC_W, VC_HEAD = 0, 1, 2, 3
#: the per-coordinate fields' names (the others, M and w, are shared by all coordinates)
_PER_COORD = frozenset(VCOST_FIELDS)


def vcost_slot(name: str) -> int:
    """Block index of the per-coordinate field ``name`` in the d > 1 cost vector."""
    return VCOST_FIELDS.index(name)


@njit(cache=True, nogil=True)
def h_value(e, kind, A, alpha, M):
    """h of one cost term at e (the true |e|, no softened sign): h_derivs(...)[0]."""
    z_true = abs(e) / A
    if kind == 0.0:
        return math.log1p(M * z_true**alpha)
    return z_true**alpha


@njit(cache=True, nogil=True)
def soft_sign(x):
    """tanh(x), the softened sgn; exactly ±1 for |x| >= 22 (where libm's tanh rounds to ±1)."""
    if x >= 22.0:
        return 1.0
    if x <= -22.0:
        return -1.0
    return math.tanh(x)


@njit(cache=True, nogil=True)
def h_d12(e, kind, A, alpha, M, w):
    """(h', h'') of one cost term at argument e, the sign softened as tanh(e/w)."""
    s = soft_sign(e / w)
    z = s * e / A
    if z <= 0.0:
        return 0.0, 0.0
    p = alpha - 2.0  # one pow for the three powers (z > 0 here); x^0 = 1, x^1 = x exactly
    za2 = 1.0 if p == 0.0 else (z if p == 1.0 else z**p)
    za1 = za2 * z
    if kind == 0.0:
        D = 1.0 + M * za1 * z
        c1 = M * alpha / A
        d1 = c1 * s * za1 / D
        s2 = s * s
        d2 = (M * alpha * (alpha - 1.0) / (A * A)) * s2 * za2 / D
        d2 -= c1 * c1 * s2 * za1 * za1 / (D * D)
    else:
        d1 = (alpha / A) * s * za1
        d2 = (alpha * (alpha - 1.0) / (A * A)) * s * s * za2
    return d1, d2


@njit(cache=True, nogil=True)
def h_derivs(e, kind, A, alpha, M, w):
    """(h, h', h'') of one cost term at argument e (docs/method.md §2.3)."""
    d1, d2 = h_d12(e, kind, A, alpha, M, w)
    return h_value(e, kind, A, alpha, M), d1, d2


class _Cost:
    kind = TAMED

    def __init__(self, A_x, alpha_x, A_u, alpha_u, B_x, B_u, M, w, B_terminal) -> None:
        values = dict(A_x=A_x, alpha_x=alpha_x, A_u=A_u, alpha_u=alpha_u, B_x=B_x, B_u=B_u,
                      M=M, w=w, B_terminal=B_terminal)
        self._per_coord: dict[str, tuple[float, ...]] = {}
        for name, value in values.items():  # the CostConfig declarations' checks
            if name in _PER_COORD and _is_sequence(value):
                entries = tuple(value)
                if not entries:
                    raise ValueError(f"{name}: expected a number or a non-empty sequence "
                                     f"(one entry per coordinate), got {value!r}")
                for i, item in enumerate(entries):
                    _CHECKS[name].check(f"{name}[{i}]", item)
                self._per_coord[name] = tuple(float(v) for v in entries)
                setattr(self, name, self._per_coord[name])
                continue
            _CHECKS[name].check(name, value)
            setattr(self, name, float(value))
        lengths = {len(v) for v in self._per_coord.values()}
        if len(lengths) > 1:
            given = ", ".join(f"{k} {len(v)}" for k, v in self._per_coord.items())
            raise ValueError(f"cost: the per-coordinate sequences must have one length (one "
                             f"entry per coordinate); got {given}")
        #: number of coordinates the sequences give (None: all scalars, any d)
        self.dof: int | None = lengths.pop() if lengths else None
        self._scalar = {name: (self._per_coord[name][0] if name in self._per_coord
                               else getattr(self, name)) for name in values}
        if self.dof is None or self.dof == 1:
            self.params = np.empty(N_COST, dtype=np.float64)
            for i, name in enumerate(COST_FIELDS):
                self.params[i] = self.kind if name == "kind" else self._scalar[name]

    def vector_params(self, d: int) -> np.ndarray:
        """The d > 1 kernels' cost vector (layout of :data:`VCOST_FIELDS`), scalars
        broadcast to every coordinate; ValueError if a sequence has not d entries."""
        if self.dof is not None and self.dof != d:
            name = next(iter(self._per_coord))
            raise ValueError(f"cost.{name}: has {self.dof} entries but the plant has d = {d} "
                             f"coordinates; give one entry per coordinate or a scalar")
        cp = np.empty(VC_HEAD + len(VCOST_FIELDS) * d, dtype=np.float64)
        cp[VC_KIND], cp[VC_M], cp[VC_W] = self.kind, self.M, self.w
        for s_, name in enumerate(VCOST_FIELDS):
            cp[VC_HEAD + s_ * d:VC_HEAD + (s_ + 1) * d] = self._per_coord.get(
                name, getattr(self, name))
        return cp

    def coordinate(self, name: str, c: int) -> float:
        """The value of the per-coordinate field ``name`` for coordinate (input) c."""
        if name in self._per_coord:
            return self._per_coord[name][c]
        return float(getattr(self, name))

    def tracking(self, e: float, c: int = 0) -> tuple[float, float, float]:
        """(h_q, h_q', h_q'') at tracking error e = x^N − x [m] of coordinate c (unweighted)."""
        return h_derivs(float(e), self.kind, self.coordinate("A_x", c),
                        self.coordinate("alpha_x", c), self.M, self.w)

    def effort(self, u: float, c: int = 0) -> tuple[float, float, float]:
        """(h_u, h_u', h_u'') at input u [N] of input c (unweighted)."""
        return h_derivs(float(u), self.kind, self.coordinate("A_u", c),
                        self.coordinate("alpha_u", c), self.M, self.w)

    def __repr__(self) -> str:
        args = ", ".join(f"{n}={getattr(self, n)!r}" for n in COST_FIELDS if n != "kind")
        return f"{type(self).__name__}({args})"


def _is_sequence(value) -> bool:
    if isinstance(value, (str, bytes)):
        return False
    if isinstance(value, np.ndarray):
        return value.ndim == 1
    return isinstance(value, (list, tuple))


class TamedPowerCost(_Cost):
    """h(e) = ln(1 + M (|e|/A)^α) for tracking (A_x, α_x) and effort (A_u, α_u).

    Defaults are the paper's (§IV) with loose/sharp tracking; B_x = 1 is not in
    the paper (proposed).  B_terminal weights an extra tracking term on x_N.  For a plant
    with d > 1 coordinates A_x, alpha_x, B_x, B_terminal (per coordinate) and A_u,
    alpha_u, B_u (per input) take a number (every coordinate) or d numbers; M and w are
    shared.  ``params`` (the d = 1 kernels' vector) exists unless a sequence has > 1 entry.
    """

    kind = TAMED

    def __init__(self, A_x: PerCoord = 0.1, alpha_x: PerCoord = 6.0, A_u: PerCoord = 1.0,
                 alpha_u: PerCoord = 3.0, B_x: PerCoord = 1.0, B_u: PerCoord = 1.0,
                 M: float = 0.01, w: float = 1e-6, B_terminal: PerCoord = 0.0) -> None:
        super().__init__(A_x, alpha_x, A_u, alpha_u, B_x, B_u, M, w, B_terminal)


class PowerCost(_Cost):
    """The paper's "original form" h(e) = (|e|/A)^α (no taming)."""

    kind = POWER

    def __init__(self, A_x: PerCoord = 0.1, alpha_x: PerCoord = 6.0, A_u: PerCoord = 1.0,
                 alpha_u: PerCoord = 3.0, B_x: PerCoord = 1.0, B_u: PerCoord = 1.0,
                 w: float = 1e-6, B_terminal: PerCoord = 0.0) -> None:
        super().__init__(A_x, alpha_x, A_u, alpha_u, B_x, B_u, 1.0, w, B_terminal)


registry._builtin_cost("tamed", TamedPowerCost)
registry._builtin_cost("power", PowerCost)


def cost_from_config(cc) -> _Cost:
    """Cost from an :class:`fptmpc.engine.config.CostConfig`, through the registry."""
    cls = registry.cost_class(cc.kind)
    kw = {name: getattr(cc, name) for name in COST_FIELDS if name != "kind"}
    if cls is PowerCost:  # no taming constant
        del kw["M"]
    return cls(**kw)
