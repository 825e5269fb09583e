"""A hand-written plant with d coordinates for the multi-DOF tests and benchmarks: a chain
of d Duffing-type oscillators between two walls, with extra terms so that every block
of the plant interface (Fq, Fv, Fu and the six λ-weighted Hessians) is nonzero.

Not a test module; tests and benchmarks import it as ``multidof_chain`` (``tests/`` is on
the test path).  Its ``vf``/``vderivs`` follow the multi-DOF plant interface
(docs/plants.md, issue 20): in place into preallocated float64 arrays.

    m_i q̈_i = −k_i q_i − k_c (2 q_i − q_{i−1} − q_{i+1}) − l_i q_i³ − b_i v_i − e_i q_i² v_i
              − c_i v_i³ + u_i + s_i u_i v_i + h_i u_i² + p q_{i−1} u_i      (q_0 = q_{d+1} = 0)

theta = (k_c, p, then per coordinate m, k, l, b, e, c, s, h): length 2 + 8d.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from fptmpc.engine.models import Plant

_PER = ("m", "k", "l", "b", "e", "c", "s", "h")


@njit(cache=True, nogil=True)
def chain_vf(q, v, u, th, F):
    d = q.shape[0]
    kc, p = th[0], th[1]
    for i in range(d):
        o = 2 + 8 * i
        m, k, l, b, e, c, s, h = (th[o], th[o + 1], th[o + 2], th[o + 3], th[o + 4],
                                  th[o + 5], th[o + 6], th[o + 7])
        left = q[i - 1] if i > 0 else 0.0
        right = q[i + 1] if i < d - 1 else 0.0
        acc = (-k * q[i] - kc * (2.0 * q[i] - left - right) - l * q[i] * q[i] * q[i]
               - b * v[i] - e * q[i] * q[i] * v[i] - c * v[i] * v[i] * v[i] + u[i]
               + s * u[i] * v[i] + h * u[i] * u[i] + p * left * u[i])
        F[i] = acc / m


@njit(cache=True, nogil=True)
def chain_vderivs(q, v, u, lam, th, F, Fq, Fv, Fu, Hqq, Hqv, Hqu, Hvv, Hvu, Huu):
    d = q.shape[0]
    kc, p = th[0], th[1]
    chain_vf(q, v, u, th, F)
    for A in (Fq, Fv, Fu, Hqq, Hqv, Hqu, Hvv, Hvu, Huu):
        for i in range(d):
            for j in range(d):
                A[i, j] = 0.0
    for i in range(d):
        o = 2 + 8 * i
        m, k, l, b, e, c, s, h = (th[o], th[o + 1], th[o + 2], th[o + 3], th[o + 4],
                                  th[o + 5], th[o + 6], th[o + 7])
        left = q[i - 1] if i > 0 else 0.0
        Fq[i, i] = (-k - 2.0 * kc - 3.0 * l * q[i] * q[i] - 2.0 * e * q[i] * v[i]) / m
        if i > 0:
            Fq[i, i - 1] = (kc + p * u[i]) / m
        if i < d - 1:
            Fq[i, i + 1] = kc / m
        Fv[i, i] = (-b - e * q[i] * q[i] - 3.0 * c * v[i] * v[i] + s * u[i]) / m
        Fu[i, i] = (1.0 + s * v[i] + 2.0 * h * u[i] + p * left) / m
        w = lam[i] / m
        Hqq[i, i] += w * (-6.0 * l * q[i] - 2.0 * e * v[i])
        Hqv[i, i] += w * (-2.0 * e * q[i])
        Hvv[i, i] += w * (-6.0 * c * v[i])
        Hvu[i, i] += w * s
        Huu[i, i] += w * 2.0 * h
        if i > 0:
            Hqu[i - 1, i] += w * p


class DuffingChain(Plant):
    """The chain above with d coordinates; per-coordinate parameters as length-d arrays."""

    kind = "duffing_chain_test"
    vf = staticmethod(chain_vf)
    vderivs = staticmethod(chain_vderivs)
    is_affine = False

    def __init__(self, d: int, kc: float = 20.0, p: float = 0.0, **per: np.ndarray) -> None:
        defaults = {"m": 1.0, "k": 100.0, "l": 0.5, "b": 1.2, "e": 0.0, "c": 0.0, "s": 0.0,
                    "h": 0.0}
        params = {"kc": float(kc), "p": float(p)}
        vals = {name: np.broadcast_to(np.asarray(per.get(name, defaults[name]), float), (d,))
                for name in _PER}
        for i in range(d):
            for name in _PER:
                params[f"{name}_{i + 1}"] = float(vals[name][i])
        super().__init__(**params)
        self.d = int(d)
        self.coords = tuple(f"q{i + 1}" for i in range(d))
        self.inputs = tuple(f"u{i + 1}" for i in range(d))


def random_chain(rng: np.random.Generator, d: int) -> DuffingChain:
    """A chain with random parameters (every term present, the input terms small enough
    that f stays monotone in u over |u| < 100)."""
    return DuffingChain(d, kc=rng.uniform(5, 40), p=rng.uniform(-0.3, 0.3),
                        m=rng.uniform(0.6, 1.6, d), k=rng.uniform(50, 150, d),
                        l=rng.uniform(0.1, 2.0, d), b=rng.uniform(0.2, 2.0, d),
                        e=rng.uniform(-0.3, 0.3, d), c=rng.uniform(0.0, 0.2, d),
                        s=rng.uniform(-0.05, 0.05, d), h=rng.uniform(-0.002, 0.002, d))
