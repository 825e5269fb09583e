"""The horizon NLP of plants with d > 1 coordinates (issue 20): the banded ∇Φ and J
against CasADi's automatic derivatives and against the dense NumPy reference, every solver
checked by a residual computed outside the solver, newton against IPOPT, the JᵀJ
spectrum, d = 6, and the per-coordinate cost (d = 1 unchanged)."""

from __future__ import annotations

import numpy as np
import pytest
from multidof_chain import DuffingChain, random_chain

from fptmpc import engine
from fptmpc.engine.reference import VectorReference

#: each process compiles the d > 1 kernels (not cached on disk): slow
pytestmark = pytest.mark.slow

ca = pytest.importorskip("casadi")

DT = 0.05


def _horizon(rng, d, N, plant=None, **cost_kw):
    plant = plant or random_chain(rng, d)
    kw = dict(A_x=rng.uniform(0.05, 0.3, d), alpha_x=rng.choice([2.0, 4.0, 6.0], d),
              B_x=rng.uniform(0.5, 2, d), B_terminal=rng.uniform(0, 1, d),
              A_u=rng.uniform(0.5, 2, d), alpha_u=3.0, B_u=rng.uniform(0.5, 1.5, d))
    kw.update(cost_kw)
    cost = engine.TamedPowerCost(**kw)
    xn = rng.normal(size=(N - 2, d)) * 0.3
    xi = rng.normal(size=(2, d)) * 0.2
    prob = engine.HorizonProblem(model=plant, cost=cost, dt=DT, x_init=xi, x_nominal=xn)
    return prob, VectorReference(plant, cost, DT, xi[0], xi[1], xn)


def _random_z(rng, prob):
    n, d = prob.n, prob.d
    return prob.pack(prob.x_nominal + 0.15 * rng.normal(size=(n, d)),
                     rng.normal(size=(n, d)) * 3, rng.normal(size=(n, d)))


def _casadi_phi(prob, f=None):
    """Φ(z) built in CasADi from the plant's vf (traced, unless ``f`` is given as a CasADi
    Function of (q, v, u, θ)) and the exact |e|: the test's own construction, in the
    engine's interleaved order."""
    from fptmpc.engine.ipopt import casadi_vf

    d, n, dt = prob.d, prob.n, prob.dt
    f = casadi_vf(ca, prob.model) if f is None else f
    z = ca.SX.sym("z", prob.size)
    blk = [(z[3 * d * k:3 * d * k + d], z[3 * d * k + d:3 * d * k + 2 * d],
            z[3 * d * k + 2 * d:3 * d * (k + 1)]) for k in range(n)]
    grid = [ca.DM(prob.x1), ca.DM(prob.x2)] + [b[0] for b in blk]
    c = prob.cost
    phi = 0
    for k, (_, u, lam) in enumerate(blk):
        qa, qb, qc = grid[k], grid[k + 1], grid[k + 2]
        g = dt * dt * f(qa, (qb - qa) / dt, u, prob.model.theta) - (qc - 2 * qb + qa)
        phi += ca.dot(lam, g)
        for j in range(d):
            wq = c.coordinate("B_x", j) + (c.coordinate("B_terminal", j) if k == n - 1 else 0)
            e = prob.x_nominal[k, j] - grid[k + 2][j]
            phi += wq * ca.log1p(c.M * (ca.fabs(e) / c.coordinate("A_x", j))
                                 ** c.coordinate("alpha_x", j))
            phi += c.coordinate("B_u", j) * ca.log1p(
                c.M * (ca.fabs(u[j]) / c.coordinate("A_u", j)) ** c.coordinate("alpha_u", j))
    H, gr = ca.hessian(phi, z)
    return ca.Function("phi", [z], [phi, gr, H])


@pytest.mark.parametrize("d", [2, 3])
def test_gradient_and_jacobian_equal_casadi_automatic_derivatives(d):
    rng = np.random.default_rng(100 + d)
    bw = 9 * d - 1
    for N in (4, 5, 9, int(rng.integers(10, 31)), 30):
        prob, _ = _horizon(rng, d, N)
        fn = _casadi_phi(prob)
        for _ in range(2):
            z = _random_z(rng, prob)
            phi_c, g_c, H_c = (np.asarray(v) for v in fn(z))
            phi_c = phi_c.item()
            g_c, H_c = g_c.ravel(), np.asarray(H_c)
            g, J = prob.gradient(z), prob.jacobian(z)
            assert abs(prob.phi(z) - phi_c) <= 1e-10 * max(1.0, abs(phi_c))
            assert np.max(np.abs(g - g_c)) <= 1e-10 * max(1.0, np.max(np.abs(g_c)))
            assert np.max(np.abs(J - H_c)) <= 1e-10 * max(1.0, np.max(np.abs(H_c)))
            assert np.array_equal(J, J.T)
            i, j = np.nonzero(H_c)
            assert np.all(np.abs(i - j) <= bw)  # the band holds every nonzero
            band = prob.jacobian_band(z)
            assert band.shape == (bw + 1, prob.size)
            if d == 2 and prob.size > bw:  # the last diagonal (q_i,0 with λ_i,1) is used
                off = np.abs(np.subtract.outer(np.arange(prob.size), np.arange(prob.size)))
                assert np.abs(H_c[off == bw]).max() > 0


def test_kernels_equal_the_numpy_reference():
    rng = np.random.default_rng(7)
    for d, N in ((2, 6), (3, 11), (2, 25)):
        prob, ref = _horizon(rng, d, N)
        z = _random_z(rng, prob)
        X = ref.from_interleaved(z)
        assert np.allclose(ref.to_interleaved(X), z)
        gr = ref.to_interleaved(ref.gradient(X))
        assert np.max(np.abs(prob.gradient(z) - gr)) <= 1e-12 * max(1, np.abs(gr).max())
        P = np.array([ref.to_interleaved(r) for r in np.eye(prob.size)]).T
        Jr = P @ ref.jacobian(X) @ P.T
        assert np.max(np.abs(prob.jacobian(z) - Jr)) <= 1e-12 * max(1, np.abs(Jr).max())
        assert abs(prob.phi(z) - ref.phi(X)) <= 1e-12 * max(1, abs(ref.phi(X)))
        z0 = z.copy()
        z0.reshape(N - 2, 3, d)[:, 2] = 0.0  # λ = 0: Φ is the cost
        assert prob.cost_value(z) == pytest.approx(ref.phi(ref.from_interleaved(z0)), rel=1e-12)
        q, u, lam = prob.unpack(z)
        assert q.shape == u.shape == lam.shape == (N - 2, d)
        assert np.allclose(prob.constraints(z).ravel(), ref.gradient(X)[2 * (N - 2) * d:])


def _independent_residual(ref, z):
    """‖∇Φ‖ and the inertia of J at z, from the NumPy reference (dense eigenvalues)."""
    X = ref.from_interleaved(z)
    ev = np.linalg.eigvalsh(ref.jacobian(X))
    tol = 1e-9 * np.abs(ev).max()
    return np.linalg.norm(ref.gradient(X)), (int(np.sum(ev > tol)), int(np.sum(ev < -tol)),
                                             int(np.sum(np.abs(ev) <= tol)))


@pytest.mark.parametrize("method", ["fpt", "anderson", "fpt-scaled", "fpt-newton", "newton"])
def test_every_method_checked_by_an_independent_residual(method):
    rng = np.random.default_rng(11)
    for d, N in ((2, 6), (3, 9)):
        prob, ref = _horizon(rng, d, N, alpha_x=2.0)
        kw = {"u_ini": 0.5}
        if method != "newton":
            kw["certificate"] = True
        if method in ("fpt-newton", "anderson"):
            kw.update(tol=1e-10, iterations=200)
        res = engine.HorizonSolver(prob, method, **kw).solve()
        assert res.x.shape == res.u.shape == res.lam.shape == (N - 2, d)
        gn, inertia = _independent_residual(ref, res.z)
        assert abs(gn - res.grad_norm[-1]) <= 1e-9 * max(1.0, gn)
        z0 = prob.initial_guess(0.5)
        assert res.grad_norm[0] == pytest.approx(_independent_residual(ref, z0)[0], rel=1e-12)
        if method in ("newton", "fpt-newton"):
            assert res.converged and gn < 1e-9
            assert inertia == (2 * d * (N - 2), d * (N - 2), 0)
            assert res.is_minimum is True and res.inertia == inertia
        else:
            assert gn < res.grad_norm[0]  # descent on ½‖∇Φ‖²
            assert 0.0 < res.contraction <= 1.0 + 1e-12


def test_fpt_equals_the_reference_iteration():
    rng = np.random.default_rng(5)
    prob, ref = _horizon(rng, 2, 7)
    res = engine.HorizonSolver(prob, "fpt", iterations=30, A_opt=-0.002, u_ini=2.0).solve()
    X, hist = ref.fpt(ref.from_interleaved(prob.initial_guess(2.0)), 30, -0.002)
    assert np.max(np.abs(res.z - ref.to_interleaved(X))) <= 1e-9
    assert np.allclose(res.grad_norm, hist, rtol=1e-9)


def test_safe_A_opt_uses_lambda_max_of_jtj():
    rng = np.random.default_rng(6)
    prob, _ = _horizon(rng, 2, 8)
    res = engine.HorizonSolver(prob, "fpt", iterations=1, u_ini=2.0).solve()
    z0 = prob.initial_guess(2.0)
    _, lam_max = engine.extreme_jtj_eigenvalues(prob, z0)
    _, dphi = engine.phi_fixed_point("tanh", 2.0)
    # A = −1/(φ'(ξ*)·λ) with λ the power estimate of λ_max(JᵀJ) (from below), doubled
    # while the first step would raise ‖∇Φ‖
    r = -res.A_opt * dphi * lam_max
    assert 2.0**-20 <= r <= 1.0 + 1e-6
    assert abs(np.log2(r) - np.round(np.log2(r))) < 1e-3


def test_newton_minimum_equals_ipopt():
    """On 12 random d = 2 horizons, wherever IPOPT ends at a verified minimum (inertia):
    newton from the same start ends at the same z where it converges (at a minimum) and
    finds that minimum; where the non-convex NLP has two minima, or newton's globalisation
    does not converge from the start, newton started at IPOPT's point stays there."""
    rng = np.random.default_rng(21)
    plant = random_chain(rng, 2)
    agree = verified = 0
    for _ in range(12):
        N = int(rng.integers(4, 14))
        prob, ref = _horizon(rng, 2, N, plant=plant, alpha_x=2.0)
        rn = engine.HorizonSolver(prob, "newton", u_ini=0.5).solve()
        ri = engine.HorizonSolver(prob, "ipopt", u_ini=0.5).solve()
        if not (ri.converged and ri.is_minimum):
            continue
        gn, inertia = _independent_residual(ref, ri.z)
        assert inertia == (4 * (N - 2), 2 * (N - 2), 0) and gn < 1e-6
        verified += 1
        if rn.converged:
            assert rn.is_minimum
        if rn.converged and np.max(np.abs(rn.z - ri.z)) <= 1e-7 * max(1.0, np.abs(ri.z).max()):
            agree += 1
        else:
            again = engine.HorizonSolver(prob, "newton").solve(z0=ri.z)
            assert again.is_minimum
            assert np.max(np.abs(again.z - ri.z)) <= 1e-7 * max(1.0, np.abs(ri.z).max())
    assert verified >= 8 and agree >= verified // 2


def test_spectrum_and_certificate():
    rng = np.random.default_rng(8)
    prob, ref = _horizon(rng, 3, 7)
    z = _random_z(rng, prob)
    ev = np.sort(np.linalg.eigvalsh(ref.jacobian(ref.from_interleaved(z))) ** 2)
    got = engine.jtj_eigenvalues(prob, z)
    assert got.shape == (prob.size,)
    assert np.allclose(got, ev, rtol=1e-9, atol=1e-12 * ev.max())
    lo, hi = engine.extreme_jtj_eigenvalues(prob, z)
    assert lo == pytest.approx(ev[0], rel=1e-8) and hi == pytest.approx(ev[-1], rel=1e-8)
    rho = engine.contraction_factor(prob, z, -1e-3)
    _, dphi = engine.phi_fixed_point()
    assert rho == pytest.approx(max(abs(1 - dphi * 1e-3 * ev[0]), abs(1 - dphi * 1e-3 * ev[-1])))


def test_six_coordinates():
    rng = np.random.default_rng(9)
    prob, ref = _horizon(rng, 6, 8, plant=DuffingChain(6, kc=10.0, l=0.5, b=1.0),
                         alpha_x=2.0)
    assert prob.jacobian_band(prob.initial_guess()).shape == (54, 3 * 6 * 6)
    z = _random_z(rng, prob)
    X = ref.from_interleaved(z)
    assert np.allclose(prob.gradient(z), ref.to_interleaved(ref.gradient(X)), atol=1e-12)
    res = engine.HorizonSolver(prob, "newton", u_ini=0.5).solve()
    gn, inertia = _independent_residual(ref, res.z)
    assert res.converged and res.is_minimum and gn < 1e-9
    assert inertia == (72, 36, 0)
    fpt = engine.HorizonSolver(prob, "fpt", u_ini=0.5).solve()
    assert fpt.grad_norm[-1] < fpt.grad_norm[0]


def test_inputs_and_cost_vectors():
    rng = np.random.default_rng(1)
    plant = random_chain(rng, 2)
    cost = engine.TamedPowerCost(A_x=[0.1, 0.2])
    with pytest.raises(ValueError, match=r"x_nominal: expected shape \(N − 2, 2\)"):
        engine.HorizonProblem(model=plant, cost=cost, dt=DT, x_init=np.zeros((2, 2)),
                              x_nominal=np.zeros(4))
    with pytest.raises(ValueError, match=r"x_init: expected shape \(2, 2\)"):
        engine.HorizonProblem(model=plant, cost=cost, dt=DT, x_init=(0.0, 0.0),
                              x_nominal=np.zeros((4, 2)))
    with pytest.raises(ValueError, match="cost.A_x: has 2 entries but the plant has d = 3"):
        engine.HorizonProblem(model=random_chain(rng, 3), cost=cost, dt=DT,
                              x_init=np.zeros((2, 3)), x_nominal=np.zeros((4, 3)))
    with pytest.raises(ValueError, match="one length"):
        engine.TamedPowerCost(A_x=[0.1, 0.2], B_u=[1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match=r"A_x\[1\]"):
        engine.TamedPowerCost(A_x=[0.1, -0.2])
    # d = 1: the scalar cost vector is the one the d = 1 kernels always read
    c1 = engine.TamedPowerCost(A_x=0.05, alpha_x=2.0)
    assert c1.params.tolist() == [0.0, 0.05, 2.0, 1.0, 1.0, 3.0, 1.0, 0.01, 1e-6, 0.0]
    vp = engine.PowerCost(A_x=[0.1, 0.2], B_u=2.0).vector_params(2)
    assert vp.tolist() == [1.0, 1.0, 1e-6, 0.1, 0.2, 6, 6, 1, 1, 0, 0, 1, 1, 3, 3, 2, 2]


def test_power_cost_and_pinned_api():
    rng = np.random.default_rng(2)
    plant = DuffingChain(2, kc=15.0, l=[0.5, 1.0], b=[1.0, 2.0])
    cost = engine.PowerCost(A_x=[0.5, 0.6], alpha_x=2.0, alpha_u=2.0, A_u=5.0)
    xn = rng.normal(size=(5, 2)) * 0.2
    prob = engine.HorizonProblem(model=plant, cost=cost, dt=DT, x_init=np.zeros((2, 2)),
                                 x_nominal=xn)
    ref = VectorReference(plant, cost, DT, np.zeros(2), np.zeros(2), xn)
    z = _random_z(rng, prob)
    X = ref.from_interleaved(z)
    assert np.allclose(prob.gradient(z), ref.to_interleaved(ref.gradient(X)), atol=1e-12)
    z0 = prob.initial_guess(u_ini=[1.0, 2.0])
    q, u, lam = prob.unpack(z0)
    assert np.array_equal(q, xn) and np.array_equal(u, np.tile([1.0, 2.0], (5, 1)))
    assert not lam.any() and prob.grid(z0).shape == (7, 2)
    prob.set_boundary(np.ones((2, 2)), xn * 2)
    assert np.array_equal(prob.x1, [1, 1]) and np.array_equal(prob.x_nominal, xn * 2)
    res = engine.solve_horizon(prob, "newton", u_ini=0.5)
    assert res.converged and res.is_minimum


def _random_expression_plant(rng, d):
    """A fully actuated expression plant (generated vf/vderivs) with random parameters,
    and its f as a CasADi Function of (q, v, u, θ) built from the same text by the test
    (CasADi's sin/cos on symbols): springs, sin/cos coupling, cubic and cross terms, an
    input gain that depends on q, and terms in u² and u·q̇ (not affine in u: every
    Hessian block of λᵀf is nonzero).  The text is the same for every call with the same
    d (one generated module)."""
    q = [f"q{i + 1}" for i in range(d)]
    params, f = {}, []
    for i in range(d):
        j, k = (i + 1) % d, (i + 2) % d
        for n in ("k", "c", "s", "b", "g", "h"):
            params[f"{n}{i + 1}"] = float(rng.uniform(0.2, 2.0))
        f.append(f"-k{i + 1}*{q[i]} + c{i + 1}*sin({q[j]} - {q[i]})*{q[k]}_dot "
                 f"- s{i + 1}*{q[i]}**3 - b{i + 1}*{q[i]}_dot*cos({q[k]}) "
                 f"+ 0.1*{q[j]}_dot*{q[k]}_dot + u{i + 1}*(1 + 0.3*cos({q[j]}))/g{i + 1} "
                 f"+ 0.01*h{i + 1}*u{i + 1}**2 + 0.02*u{i + 1}*{q[i]}_dot")
    plant = engine.ExpressionPlant(f=f, coords=q, inputs=[f"u{i + 1}" for i in range(d)],
                                   params=params)
    sq, sv, su = ca.SX.sym("q", d), ca.SX.sym("v", d), ca.SX.sym("u", d)
    sth = ca.SX.sym("theta", plant.theta.shape[0])
    names = {"sin": ca.sin, "cos": ca.cos}
    for i in range(d):
        names[q[i]], names[f"{q[i]}_dot"], names[f"u{i + 1}"] = sq[i], sv[i], su[i]
    # θ's order: the plant's parameters, located by their values (all distinct)
    for name, value in params.items():
        names[name] = sth[int(np.flatnonzero(plant.theta == value)[0])]
    F = ca.vertcat(*(eval(text, {"__builtins__": {}}, names) for text in f))  # noqa: S307
    return plant, ca.Function("f", [sq, sv, su, sth], [F])


@pytest.mark.parametrize("d", [2, 3])
def test_expression_plant_gradient_and_jacobian_equal_casadi(d):
    """The same check on expression plants (SymPy-generated vderivs), random parameters
    for every horizon, N from 4 to 30."""
    rng = np.random.default_rng(300 + d)
    for N in (4, int(rng.integers(5, 16)), int(rng.integers(16, 30)), 30):
        plant, f = _random_expression_plant(rng, d)
        prob, _ = _horizon(rng, d, N, plant=plant)
        fn = _casadi_phi(prob, f)
        for _ in range(2):
            z = _random_z(rng, prob)
            phi_c, g_c, H_c = (np.asarray(v) for v in fn(z))
            g_c, H_c = g_c.ravel(), np.asarray(H_c)
            g, J = prob.gradient(z), prob.jacobian(z)
            assert abs(prob.phi(z) - phi_c.item()) <= 1e-10 * max(1.0, abs(phi_c.item()))
            assert np.max(np.abs(g - g_c)) <= 1e-10 * max(1.0, np.max(np.abs(g_c)))
            assert np.max(np.abs(J - H_c)) <= 1e-10 * max(1.0, np.max(np.abs(H_c)))
            assert np.count_nonzero(H_c) > 0
