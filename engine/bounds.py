"""Box bounds of the horizon NLP: u_min ≤ u_i ≤ u_max (i = 1..N−2) and
x_min ≤ q_j ≤ x_max (j = 3..N; q_1, q_2 are given), λ free (docs/bounds.md).

A bound is a number for every input/coordinate or, for a plant with d coordinates, d
numbers (one per input or coordinate); −inf/inf (the defaults) mean none.  The solvers
see the bounds as two arrays ``lo``, ``hi`` in z's interleaved layout (λ entries
−inf/inf); a problem whose every bound is infinite is *unbounded* and every solver runs
exactly the code it ran before bounds existed.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["BOUND_NAMES", "bound_vector", "z_box", "active_bounds", "clip_to_box",
           "ACTIVE_TOL", "planner_bounds", "loop_params"]

#: the bound keywords of HorizonProblem, in this order
BOUND_NAMES = ("u_min", "u_max", "x_min", "x_max")
#: an entry counts as at its bound when within ACTIVE_TOL·max(1, |bound|) of it
ACTIVE_TOL = 1e-7


def bound_vector(name: str, value: Any, d: int, default: float) -> np.ndarray:
    """``value`` (a number or d numbers; None = ``default``) as a float64 array (d,).

    NaN, strings, booleans and a wrong length are refused with a ValueError naming
    ``name``; ±inf is allowed (no bound)."""
    if value is None:
        value = default
    if isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name}: expected a number or {d} numbers, got {value!r}")
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a number or {d} numbers, got {value!r}") from None
    if arr.dtype.kind not in "iuf":
        raise ValueError(f"{name}: expected real numbers, got {value!r}")
    arr = arr.astype(np.float64)
    if arr.ndim == 0:
        arr = np.full(d, float(arr))
    elif arr.ndim != 1 or arr.shape[0] != d:
        raise ValueError(f"{name}: expected a number or a list of {d} numbers (one per "
                         f"{'input' if name.startswith('u') else 'coordinate'}), got shape "
                         f"{arr.shape}")
    if np.any(np.isnan(arr)):
        raise ValueError(f"{name}: NaN is not a bound (use -inf/inf for none)")
    return np.ascontiguousarray(arr)


def check_pair(lo_name: str, lo: np.ndarray, hi_name: str, hi: np.ndarray) -> None:
    """Refuse lo ≥ hi (an empty box), naming both fields."""
    bad = np.nonzero(~(lo < hi))[0]
    if bad.size:
        k = int(bad[0])
        at = f"[{k}]" if lo.shape[0] > 1 else ""
        raise ValueError(f"{lo_name}{at} = {lo[k]:g} must be < {hi_name}{at} = {hi[k]:g} "
                         f"(the box is empty)")


def z_box(n: int, d: int, u_min: np.ndarray, u_max: np.ndarray, x_min: np.ndarray,
          x_max: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi), each (3dn,) in z's layout (blocks (q, u, λ) of d entries per time index);
    λ entries are −inf/inf."""
    lo = np.empty((n, 3, d))
    hi = np.empty((n, 3, d))
    lo[:, 0], hi[:, 0] = x_min, x_max
    lo[:, 1], hi[:, 1] = u_min, u_max
    lo[:, 2], hi[:, 2] = -np.inf, np.inf
    return lo.ravel(), hi.ravel()


def clip_to_box(z: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """z clipped into [lo, hi] (a new array)."""
    return np.minimum(np.maximum(z, lo), hi)


def active_bounds(z: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                  tol: float = ACTIVE_TOL) -> np.ndarray:
    """Active set of z: +1 where z is at its upper bound, −1 at its lower, 0 elsewhere
    (within tol·max(1, |bound|)), shape like z."""
    out = np.zeros(z.shape[0], dtype=np.int8)
    with np.errstate(invalid="ignore"):
        at_lo = np.isfinite(lo) & (z - lo <= tol * np.maximum(1.0, np.abs(lo)))
        at_hi = np.isfinite(hi) & (hi - z <= tol * np.maximum(1.0, np.abs(hi)))
    out[at_lo] = -1
    out[at_hi] = 1
    return out


def planner_bounds(cfg: Any) -> dict[str, Any]:
    """The HorizonProblem bound keywords of a ScenarioConfig: ``bounds.*``, with u_min and
    u_max taken from ``exact.u_min/u_max`` when ``bounds.u_from_actuator``."""
    b = cfg.bounds
    u_min, u_max = (cfg.exact.u_min, cfg.exact.u_max) if b.u_from_actuator \
        else (b.u_min, b.u_max)

    def value(v: Any) -> Any:
        return list(v) if isinstance(v, tuple) else float(v)

    return {"u_min": value(u_min), "u_max": value(u_max), "x_min": value(b.x_min),
            "x_max": value(b.x_max)}


def loop_params(params: np.ndarray, cfg: Any) -> np.ndarray:
    """Write the planner's box and the anti-windup rule of a d = 1 ScenarioConfig into the
    controller parameter array (fptmpc.engine.loop_kernels P_PLAN_*, P_ANTIWINDUP), in
    place; returns ``params``."""
    from fptmpc.engine import loop_kernels as lk

    pb = planner_bounds(cfg)
    params[lk.P_PLAN_U_MIN], params[lk.P_PLAN_U_MAX] = pb["u_min"], pb["u_max"]
    params[lk.P_PLAN_X_MIN], params[lk.P_PLAN_X_MAX] = pb["x_min"], pb["x_max"]
    params[lk.P_ANTIWINDUP] = 1.0 if cfg.controller.antiwindup == "on" else 0.0
    return params
