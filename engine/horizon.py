"""One horizon NLP: unknown layout, Φ, ∇Φ and the banded J = ∂∇Φ/∂X.

Grid points x_1..x_N with step Δt; x_1, x_2 are the fixed initial state.
Constraints (paper eq. 8), i = 1..n with n = N−2::

    g_i = Δt²·f(x_i, v_i, u_i) − (x_{i+2} − 2 x_{i+1} + x_i),   v_i = (x_{i+1} − x_i)/Δt

Auxiliary function (eq. 8)::

    Φ = Σ_{j=3..N} B_x h_q(x^N_j − x_j) + B_T h_q(x^N_N − x_N) + Σ_i B_u h_u(u_i) + Σ_i λ_i g_i

Unknowns are interleaved per time index, z = (x_3, u_1, λ_1, x_4, u_2, λ_2, …),
length 3n, so that J is banded with half-bandwidth 8.  J is stored in LAPACK
lower symmetric band form: ``band[d, c] = J[c + d, c]``, shape (9, 3n) — the
layout ``scipy.linalg.eigvals_banded(lower=True)`` takes.

The kernels (fptmpc.engine.horizon_kernels) are specialised to the plant and
cached on disk (fptmpc.engine.kernels): the plant is a compile-time constant,
never a runtime argument.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from typing import Any

import numpy as np

from fptmpc.engine.bounds import bound_vector, check_pair, z_box
from fptmpc.engine.costs import _Cost
from fptmpc.engine.horizon_kernels import BANDWIDTH
from fptmpc.engine.kernels import plan_kernels, vplan_kernels
from fptmpc.engine.linalg import band_to_dense
from fptmpc.engine.loop_common import finite_all
from fptmpc.engine.models import Plant

__all__ = ["HorizonProblem", "VectorHorizonProblem", "BANDWIDTH", "bandwidth"]


def bandwidth(d: int) -> int:
    """Half-bandwidth of J for a plant with d coordinates: 9d − 1 (8 for d = 1)."""
    return 9 * int(d) - 1


def plant_dof(model: Plant) -> int:
    """The plant's number of coordinates d (1 for a plant that does not declare it)."""
    d = getattr(model, "d", 1)
    if isinstance(d, (bool, np.bool_)) or not isinstance(d, numbers.Integral) or d < 1:
        raise ValueError(f"model.d: the number of coordinates must be an integer >= 1, got "
                         f"{d!r}")
    return int(d)


def _real_array(name: str, value: Any) -> np.ndarray:
    """``value`` as a float64 array, refusing what a float conversion would silently
    change: complex numbers (their imaginary part), strings, booleans and objects."""
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected numbers, got {value!r} ({exc})") from None
    if raw.dtype.kind == "c":
        raise ValueError(f"{name}: expected real numbers, got complex values ({value!r}); "
                         f"pass the real part explicitly if that is meant")
    if raw.dtype.kind not in "iuf":
        raise ValueError(f"{name}: expected real numbers, got {raw.dtype.name} values "
                         f"({value!r})")
    return raw.astype(np.float64, copy=False)


def _as_finite_array(name: str, value, length: int | None = None) -> np.ndarray:
    if type(value) is np.ndarray and value.dtype == np.float64 and value.ndim == 1 \
            and (length is None or value.shape[0] == length):  # the loops' case: no copy
        arr = np.ascontiguousarray(value)
        if not finite_all(arr):
            raise ValueError(f"{name}: all values must be finite")
        return arr
    arr = _real_array(name, value)
    if arr.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D sequence, got shape {arr.shape}")
    if length is not None and arr.shape[0] != length:
        raise ValueError(f"{name}: expected length {length}, got {arr.shape[0]}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: all values must be finite")
    return np.ascontiguousarray(arr)


class HorizonProblem:
    """The NLP of one horizon of N grid points (N ≥ 4, n = N − 2 constraints).

    Parameters
    ----------
    model : Plant used in the constraints (the "Traj. Generator" model).
    cost : TamedPowerCost or PowerCost.
    dt : horizon grid step Δt [s] > 0.
    x_init : (x_1, x_2) [m], the fixed initial state (x_2 = x_1 + Δt·ẋ_1).
    x_nominal : x^N_3..x^N_N [m], length N − 2.
    u_min, u_max : bounds on u_1..u_{N−2} [u]; x_min, x_max : bounds on x_3..x_N [m]
        (docs/bounds.md); −inf/inf (the defaults) for none.  Refused: min ≥ max and a
        start (x_1, x_2) outside [x_min, x_max].  ``lo``, ``hi`` hold them in z's layout.

    A plant with d > 1 coordinates (``model.d``) gives a :class:`VectorHorizonProblem`
    (q_1, q_2 of shape (d,), x_nominal (N − 2, d)); d = 1 is this class, unchanged.
    """

    d = 1

    def __new__(cls, model: Plant, *args: Any, **kwargs: Any) -> HorizonProblem:
        if cls is HorizonProblem and isinstance(model, Plant) and plant_dof(model) > 1:
            cls = VectorHorizonProblem
        return super().__new__(cls)

    def __init__(self, model: Plant, cost: _Cost, dt: float, x_init: Sequence[float],
                 x_nominal: Sequence[float], u_min: Any = -np.inf, u_max: Any = np.inf,
                 x_min: Any = -np.inf, x_max: Any = np.inf) -> None:
        if not isinstance(model, Plant):
            raise ValueError(f"model: expected an engine Plant (e.g. Duffing), got {model!r}")
        if not isinstance(cost, _Cost):
            raise ValueError(f"cost: expected TamedPowerCost or PowerCost, got {cost!r}")
        if isinstance(dt, (bool, np.bool_)) or not isinstance(dt, numbers.Real) \
                or not float(dt) > 0 or not np.isfinite(float(dt)):
            raise ValueError(f"dt: must be a finite number > 0, got {dt!r}")
        xn = _as_finite_array("x_nominal", x_nominal)
        if xn.shape[0] + 2 < 4:
            raise ValueError(
                f"x_nominal: gives N = {xn.shape[0] + 2} grid points; N must be >= 4 "
                "(x_nominal holds grid points 3..N)"
            )
        self.model = model
        self.cost = cost
        self.dt = float(dt)
        self.N = xn.shape[0] + 2
        self.n = self.N - 2
        self.size = 3 * self.n
        self._k = plan_kernels(model.derivs)
        self._cp = cost.params
        self._th = model.theta
        self.grad_buf = np.zeros(self.size)
        self.band_buf = np.zeros((BANDWIDTH + 1, self.size))
        self.x_nominal = xn.copy()  # the problem's own (solve(x_nominal=...) writes it)
        self.set_boundary(x_init, xn)
        self._set_bounds(u_min, u_max, x_min, x_max)

    # -- bounds -------------------------------------------------------------
    def _set_bounds(self, u_min: Any, u_max: Any, x_min: Any, x_max: Any) -> None:
        """Validate and store the box (docs/bounds.md): ``u_min``… as given (floats for
        d = 1, arrays (d,) otherwise), ``lo``/``hi`` in z's layout, ``has_bounds``."""
        d = self.d
        v = {name: bound_vector(name, val, d, default)
             for name, val, default in (("u_min", u_min, -np.inf), ("u_max", u_max, np.inf),
                                        ("x_min", x_min, -np.inf), ("x_max", x_max, np.inf))}
        check_pair("u_min", v["u_min"], "u_max", v["u_max"])
        check_pair("x_min", v["x_min"], "x_max", v["x_max"])
        start = np.vstack((np.atleast_1d(self.x1), np.atleast_1d(self.x2)))
        outside = (start < v["x_min"]) | (start > v["x_max"])
        if np.any(outside):
            j, k = (int(a[0]) for a in np.nonzero(outside))
            at = f"[{k}]" if d > 1 else ""
            raise ValueError(f"x_init: the start q_{j + 1}{at} = {start[j, k]:g} is outside "
                             f"the state bounds [x_min, x_max] = [{v['x_min'][k]:g}, "
                             f"{v['x_max'][k]:g}]")
        for name, arr in v.items():
            setattr(self, name, float(arr[0]) if d == 1 else arr)
        self.lo, self.hi = z_box(self.n, d, v["u_min"], v["u_max"], v["x_min"], v["x_max"])
        self.has_bounds = bool(np.any(np.isfinite(self.lo)) or np.any(np.isfinite(self.hi)))

    # -- boundary data ------------------------------------------------------
    def set_boundary(self, x_init: Sequence[float], x_nominal: Sequence[float]) -> None:
        """Re-target the problem in place: new (x_1, x_2) and nominal (length N − 2)."""
        if type(x_init) is tuple and len(x_init) == 2 and type(x_init[0]) is float \
                and type(x_init[1]) is float:  # the loops' case, checked without numpy
            if not (math.isfinite(x_init[0]) and math.isfinite(x_init[1])):
                raise ValueError("x_init: all values must be finite")
            xi = x_init
        else:
            xi = _as_finite_array("x_init", x_init, 2)
        xn = _as_finite_array("x_nominal", x_nominal, self.n)
        self.x1, self.x2 = float(xi[0]), float(xi[1])
        self.x_nominal[:] = xn

    # -- layout -------------------------------------------------------------
    def pack(self, x: Sequence[float], u: Sequence[float], lam: Sequence[float]) -> np.ndarray:
        """Interleave x_3..x_N, u_1..u_{N−2}, λ_1..λ_{N−2} into z (3(N−2),)."""
        z = np.empty(self.size)
        z[0::3] = _as_finite_array("x", x, self.n)
        z[1::3] = _as_finite_array("u", u, self.n)
        z[2::3] = _as_finite_array("lam", lam, self.n)
        return z

    def unpack(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x_3..x_N, u_1..u_{N−2}, λ_1..λ_{N−2}) from z."""
        z = self._check_z(z)
        return z[0::3].copy(), z[1::3].copy(), z[2::3].copy()

    def initial_guess(self, u_ini: float = 10.0) -> np.ndarray:
        """Paper start: x = nominal, u = u_ini (paper: 10), λ = 0."""
        return self.pack(self.x_nominal, np.full(self.n, float(u_ini)), np.zeros(self.n))

    def grid(self, z: np.ndarray) -> np.ndarray:
        """All N grid points (x_1, x_2, x_3..x_N) [m]."""
        z = self._check_z(z)
        return np.concatenate(([self.x1, self.x2], z[0::3]))

    def _check_z(self, z) -> np.ndarray:
        return _as_finite_array("z", z, self.size)

    # -- values -------------------------------------------------------------
    def phi(self, z: np.ndarray) -> float:
        """Φ(z) (Lagrangian auxiliary function, eq. 8)."""
        z = self._check_z(z)
        return float(self._k.evaluate(z, self.x1, self.x2, self.x_nominal, self._cp, self._th,
                                         self.dt, self.grad_buf, self.band_buf, False))

    def gradient(self, z: np.ndarray) -> np.ndarray:
        """∇Φ(z), shape (3(N−2),), interleaved like z."""
        z = self._check_z(z)
        g = np.zeros(self.size)
        self._k.evaluate(z, self.x1, self.x2, self.x_nominal, self._cp, self._th, self.dt, g,
                            self.band_buf, False)
        return g

    def jacobian_band(self, z: np.ndarray) -> np.ndarray:
        """J = ∂∇Φ/∂z in lower band form, shape (9, 3(N−2)): band[d, c] = J[c+d, c]."""
        z = self._check_z(z)
        band = np.zeros((BANDWIDTH + 1, self.size))
        self._k.evaluate(z, self.x1, self.x2, self.x_nominal, self._cp, self._th, self.dt,
                            self.grad_buf, band, True)
        return band

    def jacobian(self, z: np.ndarray) -> np.ndarray:
        """Dense J (3(N−2), 3(N−2)), symmetric, for inspection and small N."""
        return band_to_dense(self.jacobian_band(z))

    def constraints(self, z: np.ndarray) -> np.ndarray:
        """g_1..g_{N−2} [m] (eq. 8 brackets); zero on a dynamically consistent plan."""
        z = self._check_z(z)
        out = np.empty(self.n)
        self._k.constraints(z, self.x1, self.x2, self.x_nominal, self._th, self.dt, out)
        return out

    def cost_value(self, z: np.ndarray) -> float:
        """The cost part of Φ (without the λ·g terms)."""
        z = self._check_z(z)
        return float(self._k.objective(z, self.x1, self.x2, self.x_nominal, self._cp,
                                          self._th, self.dt)[0])


def _as_finite_matrix(name: str, value: Any, shape: tuple[int, int]) -> np.ndarray:
    arr = _real_array(name, value)
    if arr.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: all values must be finite")
    return np.ascontiguousarray(arr)


class VectorHorizonProblem(HorizonProblem):
    """The NLP of one horizon of a plant with d > 1 coordinates (docs/method.md §2 with
    every grid value a vector in R^d; built by ``HorizonProblem(model=...)``).

    Parameters
    ----------
    model : plant with ``d`` coordinates and jitted ``vf``/``vderivs`` (the multi-DOF
        interface); the kernels are compiled once per (vf, vderivs, d).
    cost : TamedPowerCost or PowerCost; per-coordinate fields as scalars or d numbers.
    dt : horizon grid step Δt [s] > 0.
    x_init : (q_1, q_2), each of shape (d,) (q_2 = q_1 + Δt·q̇_1).
    x_nominal : q^N_3..q^N_N, shape (N − 2, d).
    u_min, u_max, x_min, x_max : bounds on the inputs u_i and the free coordinates
        q_3..q_N, each a number for all or d numbers (docs/bounds.md).

    z has 3d(N − 2) entries in blocks of d per time index, z = (q_3, u_1, λ_1, q_4, …);
    J has half-bandwidth 9d − 1 and is stored as band (9d, 3d(N − 2)).
    """

    def __init__(self, model: Plant, cost: _Cost, dt: float, x_init: Any,
                 x_nominal: Any, u_min: Any = -np.inf, u_max: Any = np.inf,
                 x_min: Any = -np.inf, x_max: Any = np.inf) -> None:
        if not isinstance(model, Plant):
            raise ValueError(f"model: expected an engine Plant, got {model!r}")
        if not isinstance(cost, _Cost):
            raise ValueError(f"cost: expected TamedPowerCost or PowerCost, got {cost!r}")
        if isinstance(dt, (bool, np.bool_)) or not isinstance(dt, numbers.Real) \
                or not float(dt) > 0 or not np.isfinite(float(dt)):
            raise ValueError(f"dt: must be a finite number > 0, got {dt!r}")
        d = plant_dof(model)
        for attr in ("vf", "vderivs"):
            if getattr(type(model), attr, None) is None:
                raise ValueError(f"model: a plant with d = {d} coordinates needs a jitted "
                                 f"{attr} (the multi-DOF plant interface); "
                                 f"{type(model).__name__} has none")
        xn = _real_array("x_nominal", x_nominal)
        if xn.ndim != 2 or xn.shape[1] != d:
            raise ValueError(f"x_nominal: expected shape (N − 2, {d}) (one row per grid point "
                             f"3..N, one column per coordinate), got {np.shape(xn)}")
        if xn.shape[0] + 2 < 4:
            raise ValueError(f"x_nominal: gives N = {xn.shape[0] + 2} grid points; N must be "
                             ">= 4 (x_nominal holds grid points 3..N)")
        self.model = model
        self.cost = cost
        self.d = d
        self.dt = float(dt)
        self.N = xn.shape[0] + 2
        self.n = self.N - 2
        self.size = 3 * d * self.n
        self._cp = cost.vector_params(d)
        self._k = vplan_kernels(type(model).vf, type(model).vderivs, d)
        self._th = model.theta
        self.grad_buf = np.zeros(self.size)
        self.band_buf = np.zeros((bandwidth(d) + 1, self.size))
        self.x_nominal = np.zeros((self.n, d))
        self.x1 = np.zeros(d)
        self.x2 = np.zeros(d)
        self.set_boundary(x_init, xn)
        self._set_bounds(u_min, u_max, x_min, x_max)

    def set_boundary(self, x_init: Any, x_nominal: Any) -> None:
        """Re-target the problem in place: new (q_1, q_2) ((2, d)) and nominal ((N − 2, d))."""
        xi = _as_finite_matrix("x_init", x_init, (2, self.d))
        xn = _as_finite_matrix("x_nominal", x_nominal, (self.n, self.d))
        self.x1[:] = xi[0]
        self.x2[:] = xi[1]
        self.x_nominal[:] = xn

    def _blocks(self, z: np.ndarray) -> np.ndarray:
        return z.reshape(self.n, 3, self.d)

    def pack(self, x: Any, u: Any, lam: Any) -> np.ndarray:
        """Interleave q_3..q_N, u_1..u_{N−2}, λ_1..λ_{N−2} (each (N−2, d)) into z."""
        z = np.empty(self.size)
        b = self._blocks(z)
        shape = (self.n, self.d)
        b[:, 0] = _as_finite_matrix("x", x, shape)
        b[:, 1] = _as_finite_matrix("u", u, shape)
        b[:, 2] = _as_finite_matrix("lam", lam, shape)
        return z

    def unpack(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, u, λ) from z, each (N−2, d)."""
        b = self._blocks(self._check_z(z))
        return b[:, 0].copy(), b[:, 1].copy(), b[:, 2].copy()

    def initial_guess(self, u_ini: Any = 10.0) -> np.ndarray:
        """x = nominal, u = u_ini (a number or d numbers), λ = 0."""
        u = np.broadcast_to(np.asarray(u_ini, dtype=np.float64), (self.d,))
        return self.pack(self.x_nominal, np.tile(u, (self.n, 1)), np.zeros((self.n, self.d)))

    def grid(self, z: np.ndarray) -> np.ndarray:
        """All N grid points (q_1, q_2, q_3..q_N), shape (N, d)."""
        q = self._blocks(self._check_z(z))[:, 0]
        return np.vstack((self.x1, self.x2, q))

    def jacobian_band(self, z: np.ndarray) -> np.ndarray:
        """J = ∂∇Φ/∂z in lower band form, shape (9d, 3d(N−2)): band[r, c] = J[c+r, c]."""
        z = self._check_z(z)
        band = np.zeros((bandwidth(self.d) + 1, self.size))
        self._k.evaluate(z, self.x1, self.x2, self.x_nominal, self._cp, self._th, self.dt,
                         self.grad_buf, band, True)
        return band

    def constraints(self, z: np.ndarray) -> np.ndarray:
        """g_1..g_{N−2}, shape (N−2, d); zero on a dynamically consistent plan."""
        z = self._check_z(z)
        out = np.empty(self.n * self.d)
        self._k.constraints(z, self.x1, self.x2, self.x_nominal, self._th, self.dt, out)
        return out.reshape(self.n, self.d)
