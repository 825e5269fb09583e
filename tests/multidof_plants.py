"""A hand-written d > 1 test plant with the multi-DOF contract's interface, for the tests
of the vector controller and the per-coordinate config fields until the vector plants
(engine.ExpressionPlant with a list f, engine.TwoLinkArm) are merged.

A chain of d Duffing oscillators between two walls, coupled by springs kc and by a mass
coupling mc (a tridiagonal mass matrix, so that the input matrix B = Mass⁻¹ is dense)::

    Mass q̈ = g(q, q̇) + u,   Mass = diag(m) + mc·(off-diagonals),
    g_i = −k_i q_i − kc (2q_i − q_{i−1} − q_{i+1}) − l_i q_i³ − b_i q̇_i   (q_0 = q_{d+1} = 0)

so f = a + B u with a = Mass⁻¹g, B = Mass⁻¹ (control-affine).  theta = (m_1..m_d,
k_1..k_d, l_1..l_d, b_1..b_d, kc, mc).  Not a test module (pytest collects test_*.py).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numba import njit

from fptmpc.engine.adaptive_vec import lu_factor, lu_solve
from fptmpc.engine.fields import ConfigError
from fptmpc.engine.models import Param, Plant


@njit(cache=False, nogil=True)
def _g(q, v, th, out):
    d = q.shape[0]
    kc = th[4 * d]
    for i in range(d):
        left = q[i - 1] if i > 0 else 0.0
        right = q[i + 1] if i < d - 1 else 0.0
        out[i] = (-th[d + i] * q[i] - kc * (2.0 * q[i] - left - right)
                  - th[2 * d + i] * q[i] * q[i] * q[i] - th[3 * d + i] * v[i])


@njit(cache=False, nogil=True)
def _mass_lu(th, d):
    M = np.zeros((d, d))
    mc = th[4 * d + 1]
    for i in range(d):
        M[i, i] = th[i]
        if i > 0:
            M[i, i - 1] = mc
            M[i - 1, i] = mc
    piv = np.zeros(d, dtype=np.int64)
    lu_factor(M, piv)
    return M, piv


@njit(cache=False, nogil=True)
def chain_vf(q, v, u, th, F):
    d = q.shape[0]
    _g(q, v, th, F)
    for i in range(d):
        F[i] += u[i]
    LU, piv = _mass_lu(th, d)
    lu_solve(LU, piv, F)


@njit(cache=False, nogil=True)
def chain_affine(q, v, th, a, B):
    d = q.shape[0]
    _g(q, v, th, a)
    LU, piv = _mass_lu(th, d)
    lu_solve(LU, piv, a)
    col = np.empty(d)
    for j in range(d):
        for i in range(d):
            col[i] = 0.0
        col[j] = 1.0
        lu_solve(LU, piv, col)
        for i in range(d):
            B[i, j] = col[i]


@njit(cache=False, nogil=True)
def chain_vderivs(q, v, u, lam, th, F, Fq, Fv, Fu, Hqq, Hqv, Hqu, Hvv, Hvu, Huu):
    d = q.shape[0]
    chain_vf(q, v, u, th, F)
    LU, piv = _mass_lu(th, d)
    kc = th[4 * d]
    gq = np.zeros((d, d))
    for i in range(d):
        gq[i, i] = -th[d + i] - 2.0 * kc - 3.0 * th[2 * d + i] * q[i] * q[i]
        if i > 0:
            gq[i, i - 1] = kc
        if i < d - 1:
            gq[i, i + 1] = kc
    col = np.empty(d)
    for j in range(d):  # Fq = Mass⁻¹ gq, Fv = Mass⁻¹ diag(−b), Fu = Mass⁻¹
        for i in range(d):
            col[i] = gq[i, j]
        lu_solve(LU, piv, col)
        for i in range(d):
            Fq[i, j] = col[i]
        for i in range(d):
            col[i] = -th[3 * d + j] if i == j else 0.0
        lu_solve(LU, piv, col)
        for i in range(d):
            Fv[i, j] = col[i]
        for i in range(d):
            col[i] = 1.0 if i == j else 0.0
        lu_solve(LU, piv, col)
        for i in range(d):
            Fu[i, j] = col[i]
    # μ = Mass⁻ᵀ λ (Mass is symmetric): Hqq[j, j] = μ_j ∂²g_j/∂q_j²
    mu = lam.copy()
    lu_solve(LU, piv, mu)
    for a in range(d):
        for b in range(d):
            Hqq[a, b] = 0.0
            Hqv[a, b] = 0.0
            Hqu[a, b] = 0.0
            Hvv[a, b] = 0.0
            Hvu[a, b] = 0.0
            Huu[a, b] = 0.0
        Hqq[a, a] = mu[a] * (-6.0 * th[2 * d + a] * q[a])


@njit(cache=False, nogil=True)
def _no_scalar_derivs(x, v, u, th):  # the SISO interface does not apply to d > 1
    nan = np.nan
    return (nan, nan, nan, nan, nan, nan, nan, nan, nan, nan)


class Chain2(Plant):
    """Two coupled Duffing oscillators (d = 2) with the multi-DOF interface."""

    kind = "chain2"
    d = 2
    COORDS = ("q1", "q2")
    INPUTS = ("u1", "u2")
    coords = COORDS
    inputs = INPUTS
    is_affine = True
    derivs = staticmethod(_no_scalar_derivs)
    vf = staticmethod(chain_vf)
    vderivs = staticmethod(chain_vderivs)
    affine = staticmethod(chain_affine)
    PARAMS = (
        Param("m1", 1.0, "kg", "mass 1", lo=0.0, lo_open=True),
        Param("m2", 1.5, "kg", "mass 2", lo=0.0, lo_open=True),
        Param("k1", 100.0, "N/m"), Param("k2", 80.0, "N/m"),
        Param("l1", 0.5, "N/m^3"), Param("l2", 0.3, "N/m^3"),
        Param("b1", 1.2, "N s/m"), Param("b2", 0.8, "N s/m"),
        Param("kc", 20.0, "N/m", "coupling spring"),
        Param("mc", 0.2, "kg", "mass coupling"),
    )

    @classmethod
    def from_config(cls, params: Mapping[str, float], f: object = "",
                    units: Mapping[str, str] | None = None, *, coords: tuple = (),
                    inputs: tuple = ()) -> Plant:
        plant = super().from_config(params, f, units)
        if coords:
            if len(coords) != cls.d:
                raise ConfigError("coords", f"{cls.__name__} has {cls.d} coordinates, got "
                                  f"{len(coords)} names")
            plant.coords = tuple(coords)
        if inputs:
            if len(inputs) != cls.d:
                raise ConfigError("inputs", f"{cls.__name__} has {cls.d} inputs, got "
                                  f"{len(inputs)} names")
            plant.inputs = tuple(inputs)
        return plant

    @property
    def units(self) -> dict[str, str]:
        out = super().units
        for c in self.coords:
            out[c] = "m"
        for c in self.inputs:
            out[c] = "N"
        return out


class Chain2NonAffine(Chain2):
    """The same chain declared not control-affine (to test the config's refusal)."""

    kind = "chain2-nonaffine"
    is_affine = False


def chain_theta(m=(1.0, 1.5), k=(100.0, 80.0), l=(0.5, 0.3), b=(1.2, 0.8), kc=20.0,
                mc=0.2) -> np.ndarray:
    """theta of a chain of len(m) oscillators."""
    return np.array([*m, *k, *l, *b, kc, mc], dtype=np.float64)


def chain(theta: np.ndarray) -> Chain2:
    """A Chain2 carrying ``theta`` (any d: the kernels read d from the state)."""
    p = Chain2()
    p.theta = np.asarray(theta, dtype=np.float64)
    d = (p.theta.shape[0] - 2) // 4
    p.d = d
    p.coords = tuple(f"q{i + 1}" for i in range(d))
    p.inputs = tuple(f"u{i + 1}" for i in range(d))
    return p
