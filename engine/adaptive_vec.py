"""The adaptive controller and its closed loop for plants with d > 1 coordinates.

docs/method.md §10 is the mathematics; this module is its code.  d = 1 never comes
here: the scalar controller of fptmpc.engine.loop_kernels stays the one the paper's
scenarios run.  A d > 1 plant has the interface of the multi-DOF contract
(``d``, ``coords``, ``inputs``, jitted ``vf(q, v, u, theta, F)`` and, for the
approximate model, ``is_affine = True`` and jitted ``affine(q, v, theta, a, B)`` with
f = a + B u).

One controller step n (Δt [s], reference xO, vO, aO ∈ R^d), the d = 1 step of
loop_kernels.controller_step in vector form and in the same order:

* kinematic block (eq. 45), per coordinate: q̈Des = aO + 2Λ(vO − q̇) + Λ²(xO − q)
* deformation (eq. 44), from step ``deform_from_step`` (1-based) on::

      h = f_prev − q̈Des ∈ R^d,
      q̈Def = r_prev + [φ(A‖h‖ + ξ*) − ξ*]·h/‖h‖      (q̈Def = r_prev where h = 0)

  before it (or with adaptation off) q̈Def = q̈Des; f_prev is the exact plant's
  acceleration at the start of the previous step, r_prev the previous q̈Def (both 0 at
  the start);
* approximate-model inverse u = B̂⁻¹(q̈Def − â) with â, B̂ at (q, q̇): LU with partial
  pivoting; the 1-norm condition number κ₁(B̂) = ‖B̂‖₁‖B̂⁻¹‖₁ is computed every step and
  a B̂ with κ₁ > :data:`B_COND_MAX` (or singular, κ₁ = inf) stops the run (status
  "failed", the step's time and κ₁ in the reason);
* actuator: input c receives u_c clipped to [u_min_c, u_max_c];
* exact plant q̈ = f(q, q̇, u) over one step, explicit Euler or classical RK4 with u
  held (as for d = 1); f at the step's start is the next f_prev.

The kernels are the template fptmpc.engine.vloop_kernels bound to the plants' jitted
functions and kept in the on-disk kernel cache (:func:`vector_kernels`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numba import njit

from fptmpc.engine import loop_kernels as lk
from fptmpc.engine.phi import phi_fixed_point, phi_value

__all__ = ["B_COND_MAX", "TRACK_OK", "TRACK_DIVERGED", "TRACK_ILL_CONDITIONED",
           "plant_dimension", "per_coordinate", "vector_kernels", "VectorTrack",
           "track_reference_vec", "deformation_factor", "deformation_A_range",
           "phi_chord_max"]

#: largest 1-norm condition number of the approximate model's input matrix B̂ the
#: controller inverts: beyond it u = B̂⁻¹(q̈Def − â) may have lost all of its ~16 digits
#: but 6 to rounding, and the run is stopped as "failed"
B_COND_MAX = 1e10

#: outcome codes of the vector tracking kernel
TRACK_OK, TRACK_DIVERGED, TRACK_ILL_CONDITIONED = 0, 1, 2


def plant_dimension(plant: Any) -> int:
    """d, the coordinate count of a plant (1 for the SISO plants without ``d``)."""
    return int(getattr(plant, "d", 1))


def per_coordinate(value: Any, d: int, name: str = "value") -> np.ndarray:
    """A config value of a per-coordinate field as a float64 array (d,): a scalar applies
    to every coordinate, a sequence must have length d (ValueError naming ``name``)."""
    if np.ndim(value) == 0:
        return np.full(d, float(value))
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape[0] != d:
        raise ValueError(f"{name}: expected a number or a list of {d}, got {len(arr)} values")
    return arr.copy()


# ----------------------------------------------------------------------------- dense algebra


@njit(cache=True, nogil=True)
def lu_factor(A, piv):
    """In place LU with partial pivoting of the square A (row swaps in piv); returns False
    if a pivot is exactly zero (A singular)."""
    d = A.shape[0]
    for k in range(d):
        p = k
        big = abs(A[k, k])
        for i in range(k + 1, d):
            if abs(A[i, k]) > big:
                big = abs(A[i, k])
                p = i
        piv[k] = p
        if big == 0.0:
            return False
        if p != k:
            for j in range(d):
                t = A[k, j]
                A[k, j] = A[p, j]
                A[p, j] = t
        for i in range(k + 1, d):
            m = A[i, k] / A[k, k]
            A[i, k] = m
            for j in range(k + 1, d):
                A[i, j] -= m * A[k, j]
    return True


@njit(cache=True, nogil=True)
def lu_solve(LU, piv, b):
    """Solve A x = b in place on b with the factors of :func:`lu_factor`."""
    d = LU.shape[0]
    for k in range(d):
        p = piv[k]
        if p != k:
            t = b[k]
            b[k] = b[p]
            b[p] = t
    for i in range(d):
        s = b[i]
        for j in range(i):
            s -= LU[i, j] * b[j]
        b[i] = s
    for i in range(d - 1, -1, -1):
        s = b[i]
        for j in range(i + 1, d):
            s -= LU[i, j] * b[j]
        b[i] = s / LU[i, i]


@njit(cache=True, nogil=True)
def cond1(A, LU, piv, col):
    """κ₁(A) = ‖A‖₁‖A⁻¹‖₁ from the LU factors of A (d solves; exact for the small d of a
    plant, no estimator needed).  ``col`` (d,) is work space."""
    d = A.shape[0]
    na = 0.0
    for j in range(d):
        s = 0.0
        for i in range(d):
            s += abs(A[i, j])
        na = max(na, s)
    ni = 0.0
    for j in range(d):
        for i in range(d):
            col[i] = 0.0
        col[j] = 1.0
        lu_solve(LU, piv, col)
        s = 0.0
        for i in range(d):
            s += abs(col[i])
        ni = max(ni, s)
    return na * ni


@njit(cache=True, nogil=True)
def deform_into(h, r_prev, A, kind, gain, xi, out):
    """out = r_prev + [φ(A‖h‖ + ξ*) − ξ*]·h/‖h‖ (eq. 44), out = r_prev where h = 0."""
    d = h.shape[0]
    s = 0.0
    for c in range(d):
        s += h[c] * h[c]
    nh = math.sqrt(s)
    if nh > 0.0:
        step = phi_value(kind, gain, A * nh + xi) - xi
        for c in range(d):
            out[c] = r_prev[c] + step * (h[c] / nh)
    else:
        for c in range(d):
            out[c] = r_prev[c]


# ----------------------------------------------------------------------------- kernels

def vector_kernels(approx_affine: Any, exact_vf: Any) -> Any:
    """The compiled vector controller for the approximate plant's jitted ``affine`` and
    the exact plant's jitted ``vf``: a module (the template fptmpc.engine.vloop_kernels,
    cached on disk) with ``plant_step``, ``controller_step``, ``antiwindup`` and
    ``track_reference``."""
    from fptmpc.engine.kernels import vloop_kernels

    return vloop_kernels(approx_affine, exact_vf, exact_vf)


# ----------------------------------------------------------------------------- Python API


@dataclass
class VectorTrack:
    """The outcome of :func:`track_reference_vec`: status "ok", "diverged" or "failed",
    the reason ("" when ok), the stopping step (−1 when ok) and the arrays
    (q, v: (S+1, d); acc_desired, acc_deformed, force_requested, acc_realized, force:
    (S, d); b_condition: (S,) κ₁(B̂) per step), NaN after the stop."""

    status: str
    reason: str
    step: int
    arrays: dict[str, np.ndarray] = field(default_factory=dict)


def track_reference_vec(approx: Any, exact: Any, x_ref: np.ndarray, v_ref: np.ndarray,
                        a_ref: np.ndarray, params: np.ndarray, q0: Any = 0.0, v0: Any = 0.0,
                        u_min: Any = -math.inf, u_max: Any = math.inf,
                        bound: float = 100.0) -> VectorTrack:
    """Track the reference (x_ref, v_ref, a_ref: (S, d) [x], [x/s], [x/s²]) with the
    vector controller on the approximate plant ``approx`` (control-affine) driving the
    exact plant ``exact``, both d > 1 plants of the same d.

    ``params``: fptmpc.engine.adaptive.controller_params (its scalar u_min/u_max are not
    used here); q0, v0, u_min, u_max: a number (every coordinate/input) or a sequence of
    d; bound [x] the divergence bound on every |q_c|.  Never raises for a run that
    diverges or meets an ill-conditioned B̂; raises ValueError for unusable arguments.
    """
    d = plant_dimension(exact)
    if d != plant_dimension(approx):
        raise ValueError(f"approx: has {plant_dimension(approx)} coordinates, exact has {d}")
    if not getattr(approx, "is_affine", False):
        raise ValueError("approx: the controller inverts u = B̂⁻¹(q̈Def − â) and needs a "
                         "control-affine approximate model (is_affine with affine(q, v, "
                         "theta, a, B))")
    refs = [np.ascontiguousarray(np.asarray(r, dtype=np.float64)) for r in (x_ref, v_ref,
                                                                            a_ref)]
    S = refs[0].shape[0]
    for name, r in zip(("x_ref", "v_ref", "a_ref"), refs, strict=True):
        if r.shape != (S, d):
            raise ValueError(f"{name}: expected shape ({S}, {d}), got {r.shape}")
    q0a, v0a = per_coordinate(q0, d, "q0"), per_coordinate(v0, d, "v0")
    lo, hi = per_coordinate(u_min, d, "u_min"), per_coordinate(u_max, d, "u_max")
    if not np.all(lo < hi):
        raise ValueError(f"u_min: must be < u_max for every input, got {lo} and {hi}")
    kern = vector_kernels(type(approx).affine, type(exact).vf)
    arrays = {"q": np.full((S + 1, d), np.nan), "v": np.full((S + 1, d), np.nan)}
    for name in ("acc_desired", "acc_deformed", "force_requested", "acc_realized", "force"):
        arrays[name] = np.full((S, d), np.nan)
    arrays["b_condition"] = np.full(S, np.nan)
    info = np.empty(2)
    code = kern.track_reference(refs[0], refs[1], refs[2], q0a, v0a,
                                np.asarray(params, dtype=np.float64), lo, hi,
                                np.asarray(approx.theta, dtype=np.float64),
                                np.asarray(exact.theta, dtype=np.float64), float(bound),
                                arrays["q"], arrays["v"], arrays["acc_desired"],
                                arrays["acc_deformed"], arrays["force_requested"],
                                arrays["acc_realized"], arrays["force"],
                                arrays["b_condition"], info)
    step = int(info[0])
    dt = float(params[lk.P_DT])
    if code == TRACK_OK:
        return VectorTrack("ok", "", -1, arrays)
    if code == TRACK_DIVERGED:
        return VectorTrack("diverged", f"plant state at step {step} (t = {(step + 1) * dt:.4g}"
                           f" s) is non-finite or leaves the region |q| <= bound = {bound:g}",
                           step, arrays)
    return VectorTrack("failed", f"step {step} (t = {step * dt:.4g} s): the approximate "
                       f"model's input matrix B̂ is {_cond_text(info[1])}; u = B̂⁻¹(q̈Def − â) "
                       f"cannot be computed reliably (limit κ₁ <= {B_COND_MAX:g}; check "
                       f"approximate.params and the state)", step, arrays)


def _cond_text(kappa: float) -> str:
    if math.isnan(kappa):
        return "not finite (condition number κ₁ = nan)"
    if math.isinf(kappa):
        return "singular (condition number κ₁ = inf)"
    return f"ill-conditioned (condition number κ₁ = {kappa:.3g})"


# ----------------------------------------------------------------------------- theory


def deformation_factor(A: float, M: np.ndarray, phi: str = "tanh", phi_gain: float = 2.0
                       ) -> float:
    """Spectral radius of the linearised deformation map h ← (I + φ'(ξ*)·A·M) h
    (docs/method.md §10.3), M = B B̂⁻¹ the exact over approximate input matrix (d, d);
    below 1: locally convergent."""
    _, dphi = phi_fixed_point(phi, phi_gain)
    M = np.atleast_2d(np.asarray(M, dtype=np.float64))
    G = np.eye(M.shape[0]) + dphi * A * M
    return float(np.max(np.abs(np.linalg.eigvals(G))))


def phi_chord_max(phi: str = "tanh", phi_gain: float = 2.0) -> float:
    """c_max = sup over s > 0 of (ξ* − φ(ξ* − s))/s, the largest chord slope of φ below
    its fixed point (docs/method.md §10.3): 1.1952 for 2·tanh, 1.3227 for 3·tanh."""
    xi, dphi = phi_fixed_point(phi, phi_gain)
    s = np.geomspace(1e-6, 1e3, 200_001)
    g = float(phi_gain)
    low = g * np.tanh(xi - s) if phi == "tanh" else g * (xi - s) / (1.0 + np.abs(xi - s))
    return float(max(dphi, np.max((xi - low) / s)))


def deformation_A_range(M: np.ndarray, phi: str = "tanh", phi_gain: float = 2.0,
                        everywhere: bool = False) -> tuple[float, float]:
    """(A_lo, 0): the open interval of A in which the deformation converges when the
    eigenvalues μ of M = B B̂⁻¹ are real and positive (docs/method.md §10.3):
    locally (``everywhere`` False) A_lo = −2/(φ'(ξ*) μ_max); from any ‖h‖, i.e. without a
    period-2 cycle (``everywhere`` True), A_lo = −2/(c_max μ_max) with c_max of
    :func:`phi_chord_max`.  ValueError if some μ is not real and positive."""
    _, dphi = phi_fixed_point(phi, phi_gain)
    if everywhere:
        dphi = phi_chord_max(phi, phi_gain)
    mu = np.linalg.eigvals(np.atleast_2d(np.asarray(M, dtype=np.float64)))
    if np.any(np.abs(mu.imag) > 1e-12 * np.max(np.abs(mu))) or np.any(mu.real <= 0.0):
        raise ValueError(f"M: eigenvalues {mu} are not all real and positive; use "
                         f"deformation_factor for the general condition")
    return -2.0 / (dphi * float(np.max(mu.real))), 0.0
