"""Plain-NumPy references of the horizon (Duffing; any plant with d > 1 coordinates) and
the paper's fpt iteration.

Written independently of the jitted kernels, straight from docs/method.md §2.5–§3.1
in the paper's (non-interleaved) order X = (x_3..x_N, u_1..u_{N−2},
λ_1..λ_{N−2}) with a dense J.  It is slow on purpose: tests cross-check the
kernels against it and benchmarks measure the kernels' speed-up over it.
"""

from __future__ import annotations

import numpy as np

__all__ = ["DuffingReference", "VectorReference"]


class DuffingReference:
    """Dense NumPy Φ, ∇Φ, J and fpt for the Duffing horizon (tamed cost).

    m, k, l, b : generator model; A_x, alpha_x, A_u, alpha_u, B_x, B_u, M, w : cost;
    dt [s]; x1, x2 [m]; xn (N−2,) nominal at grid points 3..N.
    """

    def __init__(self, m, k, l, b, A_x, alpha_x, A_u, alpha_u, B_x, B_u, M, w, dt, x1, x2, xn):
        self.m, self.k, self.l, self.b = m, k, l, b
        self.A_x, self.al_x, self.A_u, self.al_u = A_x, alpha_x, A_u, alpha_u
        self.B_x, self.B_u, self.M, self.w = B_x, B_u, M, w
        self.dt, self.x1, self.x2 = dt, x1, x2
        self.xn = np.asarray(xn, dtype=float)
        self.n = self.xn.size

    # h' and h'' with the softened sign (docs/method.md §2.3)
    def _dh(self, e, A, al):
        s = np.tanh(e / self.w)
        z = s * e / A
        D = 1.0 + self.M * z**al
        with np.errstate(divide="ignore", invalid="ignore"):
            d1 = np.where(z > 0, self.M * al / A * s * z ** (al - 1) / D, 0.0)
            d2 = np.where(
                z > 0,
                self.M * al * (al - 1) / A**2 * s**2 * z ** (al - 2) / D
                - (self.M * al / A) ** 2 * s**2 * z ** (2 * al - 2) / D**2,
                0.0,
            )
        return d1, d2

    def split(self, X):
        n = self.n
        return X[:n], X[n : 2 * n], X[2 * n :]

    def gradient(self, X):
        """∇Φ in the paper's order (eqs. 10–22 for N = 6)."""
        n, dt, m = self.n, self.dt, self.m
        x, u, lam = self.split(X)
        a, c, beta, d = self.k * dt**2 / m, self.l * dt**2 / m, self.b * dt / m, dt**2 / m
        xg = np.concatenate(([self.x1, self.x2], x))  # grid points 1..N
        hq1, _ = self._dh(self.xn - x, self.A_x, self.al_x)
        hu1, _ = self._dh(u, self.A_u, self.al_u)
        gx = -self.B_x * hq1 - lam  # −B_x h_q' − λ_{j−2}
        gx[:-1] += (2.0 - beta) * lam[1:]  # (2 − β) λ_{j−1}
        Dj = -a - 3 * c * x[:-2] ** 2 + beta - 1.0
        gx[:-2] += Dj * lam[2:]  # D_j(x_j) λ_j
        gu = self.B_u * hu1 + d * lam
        xi, xi1, xi2 = xg[:n], xg[1 : n + 1], xg[2:]
        g = -a * xi - c * xi**3 - beta * (xi1 - xi) + d * u - xi2 + 2 * xi1 - xi
        return np.concatenate((gx, gu, g))

    def jacobian(self, X):
        """Dense J in the paper's order (eqs. 23–42 for N = 6, corrected)."""
        n, dt, m = self.n, self.dt, self.m
        x, u, lam = self.split(X)
        a, c, beta, d = self.k * dt**2 / m, self.l * dt**2 / m, self.b * dt / m, dt**2 / m
        _, hq2 = self._dh(self.xn - x, self.A_x, self.al_x)
        _, hu2 = self._dh(u, self.A_u, self.al_u)
        J = np.zeros((3 * n, 3 * n))
        ix = np.arange(n)
        J[ix, ix] = self.B_x * hq2
        J[ix[:-2], ix[:-2]] -= 6 * c * x[:-2] * lam[2:]
        J[n + ix, n + ix] = self.B_u * hu2
        J[n + ix, 2 * n + ix] = J[2 * n + ix, n + ix] = d
        J[ix, 2 * n + ix] = J[2 * n + ix, ix] = -1.0  # ∂g_{j−2}/∂x_j
        J[ix[:-1], 2 * n + ix[1:]] = J[2 * n + ix[1:], ix[:-1]] = 2.0 - beta
        Dj = -a - 3 * c * x[:-2] ** 2 + beta - 1.0
        J[ix[:-2], 2 * n + ix[2:]] = J[2 * n + ix[2:], ix[:-2]] = Dj
        return J

    def fpt(self, X0, iterations, A_opt, gain=2.0, xi_star=None):
        """The paper's eq. (44) on Jᵀ∇Φ with a fixed A_opt < 0 and φ = gain·tanh.

        Returns (X, history of ‖∇Φ‖ with iterations + 1 entries).
        """
        if xi_star is None:
            xi_star = float(gain)
            for _ in range(100):
                t = np.tanh(xi_star)
                xi_star -= (xi_star - gain * t) / (1 - gain * (1 - t * t))
        X = np.array(X0, dtype=float)
        hist = np.empty(iterations + 1)
        for it in range(iterations):
            psi = self.gradient(X)
            hist[it] = np.linalg.norm(psi)
            h = self.jacobian(X).T @ psi
            nh = np.linalg.norm(h)
            X = X + (gain * np.tanh(A_opt * nh + xi_star) - xi_star) * h / nh
        hist[iterations] = np.linalg.norm(self.gradient(X))
        return X, hist

    def to_interleaved(self, X):
        """Paper order -> the engine's interleaved z."""
        x, u, lam = self.split(X)
        z = np.empty(3 * self.n)
        z[0::3], z[1::3], z[2::3] = x, u, lam
        return z


class VectorReference:
    """Dense NumPy Φ, ∇Φ, J and fpt of the horizon of a plant with d > 1 coordinates.

    Written from docs/method.md §2 in matrix form, independently of the banded kernels
    (fptmpc.engine.vhorizon_kernels): per constraint the plant's own partials (its jitted
    ``vderivs``) give the d×d blocks ∂g/∂(q_i, q_{i+1}, q_{i+2}, u_i) of the constraint
    Jacobian C and the Hessian Pᵀ Δt² H P of λᵀg through the map P: (q_i, q_{i+1}, u_i) →
    (q, v, u); J = [[H_xu, Cᵀ], [C, 0]].  Order X = (q_3..q_N, u_1..u_n, λ_1..λ_n), each
    block (n·d,) with coordinate fastest.

    model : the plant (``d``, ``theta``, ``vderivs``); cost : TamedPowerCost/PowerCost;
    dt [s]; x1, x2 (d,); xn (n, d).
    """

    def __init__(self, model, cost, dt, x1, x2, xn):
        self.model, self.d = model, int(model.d)
        self.dt = float(dt)
        self.x1, self.x2 = np.asarray(x1, float), np.asarray(x2, float)
        self.xn = np.asarray(xn, float)
        self.n = self.xn.shape[0]
        d, n = self.d, self.n
        per = {name: np.broadcast_to(np.asarray(getattr(cost, name), float), (d,))
               for name in ("A_x", "alpha_x", "B_x", "B_terminal", "A_u", "alpha_u", "B_u")}
        self.c = per
        self.M, self.w, self.power = cost.M, cost.w, cost.kind == 1.0
        self.wq = np.tile(per["B_x"], (n, 1))
        self.wq[-1] += per["B_terminal"]

    def _h(self, e, A, al):
        """(h, h', h'') with the softened sign (h itself with the true |e|)."""
        s = np.tanh(e / self.w)
        z = s * e / A
        zt = np.abs(e) / A
        M = self.M
        with np.errstate(divide="ignore", invalid="ignore"):
            if self.power:
                h = zt**al
                d1 = np.where(z > 0, al / A * s * z ** (al - 1), 0.0)
                d2 = np.where(z > 0, al * (al - 1) / A**2 * s**2 * z ** (al - 2), 0.0)
            else:
                h = np.log1p(M * zt**al)
                D = 1.0 + M * z**al
                d1 = np.where(z > 0, M * al / A * s * z ** (al - 1) / D, 0.0)
                d2 = np.where(z > 0, M * al * (al - 1) / A**2 * s**2 * z ** (al - 2) / D
                              - (M * al / A) ** 2 * s**2 * z ** (2 * al - 2) / D**2, 0.0)
        return h, d1, d2

    def split(self, X):
        m = self.n * self.d
        return (X[:m].reshape(self.n, self.d), X[m:2 * m].reshape(self.n, self.d),
                X[2 * m:].reshape(self.n, self.d))

    def _parts(self, X):
        """Φ, the cost gradient and diagonal Hessian, C (nd × 2nd) and g, H of λᵀg."""
        d, n, dt = self.d, self.n, self.dt
        q, u, lam = self.split(X)
        grid = np.vstack((self.x1, self.x2, q))
        m = n * d
        C = np.zeros((m, 2 * m))  # columns: q (m), u (m)
        H = np.zeros((2 * m, 2 * m))
        g = np.zeros((n, d))
        eye = np.eye(d)
        buf = [np.zeros(d)] + [np.zeros((d, d)) for _ in range(9)]
        for k in range(n):
            qa, qb, qc = grid[k], grid[k + 1], grid[k + 2]
            v = (qb - qa) / dt
            self.model.vderivs(qa, v, u[k], lam[k], self.model.theta, *buf)
            F, Fq, Fv, Fu, Hqq, Hqv, Hqu, Hvv, Hvu, Huu = (b.copy() for b in buf)
            g[k] = dt * dt * F - (qc - 2 * qb + qa)
            # columns of (q_a, q_b, q_c, u) in (q, u), None where fixed
            cols = [self._qcols(k + 1), self._qcols(k + 2), self._qcols(k + 3),
                    m + k * d + np.arange(d)]
            blocks = [dt * dt * Fq - dt * Fv - eye, dt * Fv + 2 * eye, -eye, dt * dt * Fu]
            rows = k * d + np.arange(d)
            for cc, B in zip(cols, blocks, strict=True):
                if cc is not None:
                    C[np.ix_(rows, cc)] += B
            Hk = np.block([[Hqq, Hqv, Hqu], [Hqv.T, Hvv, Hvu], [Hqu.T, Hvu.T, Huu]])
            Z = np.zeros((d, d))
            P = np.block([[eye, Z, Z], [-eye / dt, eye / dt, Z], [Z, Z, eye]])
            Hl = dt * dt * P.T @ Hk @ P  # in (q_a, q_b, u)
            sel = [cols[0], cols[1], cols[3]]
            for a in range(3):
                for b in range(3):
                    if sel[a] is not None and sel[b] is not None:
                        H[np.ix_(sel[a], sel[b])] += Hl[a * d:(a + 1) * d, b * d:(b + 1) * d]
        c = self.c
        hq, hq1, hq2 = self._h(self.xn - q, c["A_x"], c["alpha_x"])
        hu, hu1, hu2 = self._h(u, c["A_u"], c["alpha_u"])
        phi = float(np.sum(self.wq * hq) + np.sum(c["B_u"] * hu) + np.sum(lam * g))
        cg = np.concatenate(((-self.wq * hq1).ravel(), (c["B_u"] * hu1).ravel()))
        ch = np.concatenate(((self.wq * hq2).ravel(), (c["B_u"] * hu2).ravel()))
        return phi, cg, ch, C, g.ravel(), H

    def _qcols(self, p):
        return None if p <= 2 else (p - 3) * self.d + np.arange(self.d)

    def phi(self, X):
        return self._parts(X)[0]

    def gradient(self, X):
        """∇Φ in the order (q, u, λ)."""
        _, cg, _, C, g, _ = self._parts(X)
        lam = X[2 * self.n * self.d:]
        return np.concatenate((cg + C.T @ lam, g))

    def jacobian(self, X):
        """Dense J = [[diag(cost'') + H, Cᵀ], [C, 0]]."""
        _, _, ch, C, _, H = self._parts(X)
        m = self.n * self.d
        J = np.zeros((3 * m, 3 * m))
        J[:2 * m, :2 * m] = np.diag(ch) + H
        J[:2 * m, 2 * m:] = C.T
        J[2 * m:, :2 * m] = C
        return J

    def to_interleaved(self, X):
        q, u, lam = self.split(X)
        return np.stack((q, u, lam), axis=1).ravel()

    def from_interleaved(self, z):
        b = np.asarray(z, float).reshape(self.n, 3, self.d)
        return np.concatenate((b[:, 0].ravel(), b[:, 1].ravel(), b[:, 2].ravel()))

    def fpt(self, X0, iterations, A_opt, gain=2.0):
        """Eq. (44) on Jᵀ∇Φ with a fixed A_opt < 0 and φ = gain·tanh (as DuffingReference)."""
        xi_star = float(gain)
        for _ in range(100):
            t = np.tanh(xi_star)
            xi_star -= (xi_star - gain * t) / (1 - gain * (1 - t * t))
        X = np.array(X0, dtype=float)
        hist = np.empty(iterations + 1)
        for it in range(iterations):
            psi = self.gradient(X)
            hist[it] = np.linalg.norm(psi)
            h = self.jacobian(X).T @ psi
            nh = np.linalg.norm(h)
            X = X + (gain * np.tanh(A_opt * nh + xi_star) - xi_star) * h / nh
        hist[iterations] = np.linalg.norm(self.gradient(X))
        return X, hist
