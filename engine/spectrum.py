"""Spectrum of JᵀJ (paper Figs. 4, 7, …) and the fpt contraction certificate.

J = ∂∇Φ/∂X is symmetric, so JᵀJ = J² and eig(JᵀJ) = eig(J)²: the eigenvalues
come from a symmetric eigensolver applied to J itself (never by forming JᵀJ,
which squares the condition number).  Small problems use the dense LAPACK
solver; large ones the banded one (O(n² b), ANCHORS §4.1); for very large N
:func:`extreme_jtj_eigenvalues` gives only λ_min and λ_max at O(n b) per
Lanczos step (shift-invert at 0 with a banded LU for λ_min).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla
import scipy.sparse.linalg as spla

from engine.horizon import BANDWIDTH, HorizonProblem, band_matvec, band_to_dense
from engine.solvers import phi_fixed_point

__all__ = ["jtj_eigenvalues", "extreme_jtj_eigenvalues", "contraction_factor"]

_DENSE_MAX = 240


def jtj_eigenvalues(prob: HorizonProblem, z: np.ndarray) -> np.ndarray:
    """All eigenvalues of JᵀJ at z, ascending, real, ≥ 0; shape (3(N−2),)."""
    band = prob.jacobian_band(z)
    if prob.size <= _DENSE_MAX:
        ev = np.linalg.eigvalsh(band_to_dense(band))
    else:
        ev = sla.eigvals_banded(band, lower=True, check_finite=False)
    return np.sort(ev * ev)


def _operator(band: np.ndarray) -> spla.LinearOperator:
    n = band.shape[1]
    out = np.empty(n)

    def mv(v):
        band_matvec(band, np.ascontiguousarray(v, dtype=np.float64).ravel(), out)
        return out.copy()

    return spla.LinearOperator((n, n), matvec=mv, dtype=np.float64)


def _general_band(band: np.ndarray) -> np.ndarray:
    """Symmetric lower band (b+1, n) -> LAPACK general band (2b+1, n) for solve_banded."""
    b = band.shape[0] - 1
    n = band.shape[1]
    ab = np.zeros((2 * b + 1, n))
    for d in range(b + 1):
        ab[b + d, : n - d] = band[d, : n - d]  # sub-diagonal d: J[j+d, j]
        ab[b - d, d:] = band[d, : n - d]  # super-diagonal d: J[j, j+d]
    return ab


def extreme_jtj_eigenvalues(prob: HorizonProblem, z: np.ndarray, tol: float = 1e-8,
                            ) -> tuple[float, float]:
    """(λ_min, λ_max) of JᵀJ at z without a full eigendecomposition.

    λ_max = (largest |eig J|)² by Lanczos on the banded J; λ_min = (smallest
    |eig J|)² by shift-invert Lanczos at σ = 0 with a banded LU of J (O(n b²)).
    """
    band = prob.jacobian_band(z)
    n = prob.size
    if n <= 12:  # ARPACK needs k < n; tiny problems go dense
        ev = jtj_eigenvalues(prob, z)
        return float(ev[0]), float(ev[-1])
    op = _operator(band)
    v0 = np.ones(n)
    big = spla.eigsh(op, k=1, which="LM", tol=tol, v0=v0, return_eigenvectors=False)
    ab = _general_band(band)
    lu_solve = lambda v: sla.solve_banded((BANDWIDTH, BANDWIDTH), ab, v, check_finite=False)
    opinv = spla.LinearOperator((n, n), matvec=lu_solve, dtype=np.float64)
    small = spla.eigsh(op, k=1, sigma=0.0, which="LM", OPinv=opinv, tol=tol, v0=v0,
                       return_eigenvectors=False)
    return float(small[0] ** 2), float(big[0] ** 2)


def contraction_factor(prob: HorizonProblem, z: np.ndarray, A_opt: float, phi: str = "tanh",
                       phi_gain: float = 2.0) -> float:
    """Linearised contraction factor of the fpt map at z: max |1 + φ'(ξ*) A_opt μ| over
    μ ∈ {λ_min, λ_max} of JᵀJ (METHOD.md §1.6). < 1 certifies local convergence;
    close to 1 means slow modes."""
    if isinstance(A_opt, bool) or not isinstance(A_opt, (int, float)) or not A_opt < 0:
        raise ValueError(f"A_opt: must be a negative number, got {A_opt!r}")
    _, dphi = phi_fixed_point(phi, phi_gain)
    lo, hi = extreme_jtj_eigenvalues(prob, z)
    c = dphi * float(A_opt)
    return float(max(abs(1.0 + c * lo), abs(1.0 + c * hi)))
